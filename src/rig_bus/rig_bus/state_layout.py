"""The field layout of /impedance_controller/state (docs/architecture.md, "Topics"; no rclpy).

Each message's `layout.dim[0].label` is STATE_LABEL: the comma-separated field names, in this order.
stamp = the sample's t_k in s; x, y, xdot, ydot = L(q), m and m/s; fx, fy = F in the base frame, N;
ma = M_actual, kg; g = G = M_actual M^-1 - 1, 1; compute_time in s; singular, skipped, stale as 0/1.
"""
from __future__ import annotations

STATE_FIELDS = (
    "stamp", "x", "y", "xdot", "ydot", "fx", "fy", "ma11", "ma12", "ma21", "ma22",
    "g11", "g12", "g21", "g22", "compute_time", "singular", "skipped", "stale",
)
STATE_LABEL = ",".join(STATE_FIELDS)
STATE_INDEX = {name: i for i, name in enumerate(STATE_FIELDS)}  # field name -> position in data
