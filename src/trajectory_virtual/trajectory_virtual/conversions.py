"""Messages to and from the trajectory core's types (numpy x0, seconds), and nothing else."""
from __future__ import annotations

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped
from rosgraph_msgs.msg import Clock

from rig_bus.stamp import to_s


time_to_seconds = to_s  # builtin_interfaces/Time -> s


def clock_seconds(msg: Clock) -> float:
    """rosgraph_msgs/Clock -> s."""
    return time_to_seconds(msg.clock)


def point_stamped(x0: np.ndarray, stamp: Time, frame_id: str) -> PointStamped:
    """x0 (m, base frame) -> geometry_msgs/PointStamped with z = 0 and the given stamp (copied)."""
    msg = PointStamped()
    msg.header.stamp = Time(sec=stamp.sec, nanosec=stamp.nanosec)
    msg.header.frame_id = frame_id
    msg.point.x = float(x0[0])
    msg.point.y = float(x0[1])
    msg.point.z = 0.0
    return msg
