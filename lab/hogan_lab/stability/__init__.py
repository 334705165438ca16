"""Stability: the embedded (ROS-free) path, the sampled-data analysis, the criterion and the sweep."""
