"""Messages to and from the rig core's types (docs/architecture.md, "Topics"), and nothing else."""
from __future__ import annotations

import json
from typing import Any, Mapping

from builtin_interfaces.msg import Time
from geometry_msgs.msg import PointStamped, WrenchStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from rig_bus.stamp import from_ns, parse_sample_label, to_ns
from std_msgs.msg import Bool, Float64MultiArray, String

from .rig import Sample, Truth

JOINT_NAMES = ["q1", "q2"]
JOYSTICK_FRAME = "joystick"
BASE_FRAME = "base"


stamp = from_ns  # builtin_interfaces/Time from integer nanoseconds (exact)
stamp_ns = to_ns  # integer nanoseconds from builtin_interfaces/Time


def clock(t_ns: int) -> Clock:
    """/clock = t_k."""
    return Clock(clock=stamp(t_ns))


def joint_pots(s: Sample, st: Time) -> JointState:
    """/rig/joint_pots: the 12-bit pot values, rad, wrapped to [-pi, pi)."""
    m = JointState()
    m.header.stamp = st
    m.name = list(JOINT_NAMES)
    m.position = [float(x) for x in s.q]
    return m


def joystick(s: Sample, st: Time) -> WrenchStamped:
    """/rig/joystick: 12-bit force on the environment in link 2's frame (x along link 2), N."""
    m = WrenchStamped()
    m.header.stamp = st
    m.header.frame_id = JOYSTICK_FRAME
    m.wrench.force.x = float(s.f[0])
    m.wrench.force.y = float(s.f[1])
    return m


def clipped(s: Sample) -> Bool:
    """/rig/joystick_clipped: a joystick axis at full scale."""
    return Bool(data=bool(s.clipped))


def truth_joints(tr: Truth, st: Time) -> JointState:
    """/rig/truth/joints: true q (rad), q' (rad/s), D/A torque applied (effort, N m)."""
    m = JointState()
    m.header.stamp = st
    m.name = list(JOINT_NAMES)
    m.position = [float(x) for x in tr.q]
    m.velocity = [float(x) for x in tr.qd]
    m.effort = [float(x) for x in tr.applied_torque]
    return m


def truth_barrier(tr: Truth, st: Time) -> PointStamped:
    """/rig/truth/barrier: where the mounted barrier's barrier.point_m is now, base frame, m."""
    m = PointStamped()
    m.header.stamp = st
    m.header.frame_id = BASE_FRAME
    m.point.x, m.point.y = float(tr.barrier_point[0]), float(tr.barrier_point[1])
    return m


def truth_tip(tr: Truth, st: Time) -> PointStamped:
    """/rig/truth/tip: the tip body's centre, base frame, m."""
    m = PointStamped()
    m.header.stamp = st
    m.header.frame_id = BASE_FRAME
    m.point.x = float(tr.tip[0])
    m.point.y = float(tr.tip[1])
    return m


def contact_force(tr: Truth, st: Time) -> WrenchStamped:
    """/rig/truth/contact_force: force on the barrier, base frame, average over the last cycle, N."""
    m = WrenchStamped()
    m.header.stamp = st
    m.header.frame_id = BASE_FRAME
    m.wrench.force.x = float(tr.contact_force[0])
    m.wrench.force.y = float(tr.contact_force[1])
    return m


def torque_cmd(msg: Float64MultiArray) -> tuple[list[float], int | None]:
    """The raw [tau1, tau2] of /rig/torque_cmd (validated by the core, not here), and the
    stamp of the sample it answers (ns) when the sender put one in the layout's label
    (``sample_stamp_ns=<int>``); None for a plain ros2_control-style command."""
    stamp = parse_sample_label(msg.layout.dim[0].label) if msg.layout.dim else None
    return list(msg.data), stamp


def stats(counts: Mapping[str, Any]) -> String:
    """/rig_sim/stats: JSON counters."""
    return String(data=json.dumps(dict(counts), sort_keys=True))
