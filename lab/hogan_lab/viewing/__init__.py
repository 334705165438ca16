"""Watching a live graph without a ROS install: hogan-view, the Foxglove WebSocket bridge (bridge.py)."""
