"""Messages to and from the controller core's types (numpy arrays, ns stamps), and nothing else.

Readers raise ValueError naming the topic field for NaN/inf or wrong sizes, so the node
can refuse the message and treat the input as missing.
"""
from __future__ import annotations

import json
import math
from typing import Any, Mapping, Sequence

import numpy as np
from geometry_msgs.msg import PointStamped, WrenchStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String

from rig_bus.stamp import sample_label, to_ns
from rig_bus.state_layout import STATE_FIELDS, STATE_LABEL

JOINT_NAMES = ("q1", "q2")
stamp_ns = to_ns  # builtin_interfaces/Time -> integer ns (exact key for the pairing by stamp)


def _finite2(name: str, a: float, b: float) -> np.ndarray:
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f"{name}: must be finite, got ({a!r}, {b!r})")
    return np.array((a, b))


def joint_pots(msg: JointState) -> np.ndarray:
    """/rig/joint_pots -> q = (q1, q2), rad. Names, if given, pick the values (q1, q2)."""
    pos = list(msg.position)
    names = list(msg.name)
    if names:
        if len(names) != len(pos) or not set(JOINT_NAMES) <= set(names):
            raise ValueError(f"joint_pots.name: expected {list(JOINT_NAMES)} matching position, got {names}")
        pos = [pos[names.index(n)] for n in JOINT_NAMES]
    if len(pos) != 2:
        raise ValueError(f"joint_pots.position: expected 2 values, got {len(pos)}")
    return _finite2("joint_pots.position", float(pos[0]), float(pos[1]))


def joystick(msg: WrenchStamped) -> np.ndarray:
    """/rig/joystick -> f = (fx, fy) in the joystick (link-2) frame, N."""
    return _finite2("joystick.wrench.force", float(msg.wrench.force.x), float(msg.wrench.force.y))


def virtual_position(msg: PointStamped) -> np.ndarray:
    """/virtual_position -> x0 = (x, y), base frame, m."""
    return _finite2("virtual_position.point", float(msg.point.x), float(msg.point.y))


def torque_cmd(tau: Sequence[float], sample_stamp_ns: int | None = None) -> Float64MultiArray:
    """[tau1, tau2] N m -> /rig/torque_cmd (the ros2_control effort-command convention).

    The stamp of the sample the command answers goes into the layout's label
    (``sample_stamp_ns=<int>``), so that the rig can tell a late answer from the answer to
    its current sample; the data stay the plain two torques.
    """
    msg = Float64MultiArray(data=[float(tau[0]), float(tau[1])])
    if sample_stamp_ns is not None:
        msg.layout.dim = [MultiArrayDimension(label=sample_label(sample_stamp_ns), size=2, stride=2)]
    return msg


def state_msg(values: Mapping[str, float]) -> Float64MultiArray:
    """Named values -> /impedance_controller/state in the layout of docs/architecture.md (missing = NaN)."""
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=STATE_LABEL, size=len(STATE_FIELDS), stride=len(STATE_FIELDS))]
    msg.data = [float(values.get(k, math.nan)) for k in STATE_FIELDS]
    return msg


def stats_msg(stats: Mapping[str, Any]) -> String:
    """Counters -> /impedance_controller/stats (JSON, sorted keys)."""
    return String(data=json.dumps(stats, sort_keys=True))
