"""/rig/markers: the rig's truth as a visualization_msgs/MarkerArray in frame `base` (RViz2, Foxglove).

One message, built once; each sample only its points, the stamp and the arrow change (no
allocation per sample). Markers (ns, id):
- "mechanism" 0, LINE_LIST: link 1 (shoulder -> elbow), link 2 (elbow -> link end L(q)), link 2's
  rear extension (elbow -> elbow - a u2), crank (shoulder -> -a u2), coupler (-a u2 -> elbow - a u2).
- "joints" 1, SPHERE_LIST: shoulder, elbow, link end, crank end, coupler end (same points).
- "tip" 2, SPHERE: the joystick tip's true centre (/rig/truth/tip), diameter 2 tip_radius_m.
- "barrier" 3, CUBE: the barrier's solid (face tip_radius_m in front of barrier.point_m, as in the
  physics), where it is at the sample (a barrier on a spring moves: /rig/truth/barrier); absent when
  barrier.enabled is false.
- "force 0.01 m/N" 4, ARROW: the measured force (the /rig/joystick reading, link-2 frame, rotated
  to base by the true q2), from the tip, FORCE_SCALE_M_PER_N metres per newton.
Geometry: docs/conventions.md (u_i = (cos q_i, sin q_i), from the true q of /rig/truth/joints).
"""
from __future__ import annotations

import math

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from .config import RigConfig
from .conversions import BASE_FRAME

FORCE_SCALE_M_PER_N = 0.01  # arrow length per newton of measured force, m/N (in the arrow's ns)
LINE_WIDTH_M = 0.004
JOINT_DIAMETER_M = 0.012
MECHANISM_NS, JOINTS_NS, TIP_NS, BARRIER_NS = "mechanism", "joints", "tip", "barrier"
FORCE_NS = f"force {FORCE_SCALE_M_PER_N:g} m/N"


def joint_points(l1: float, l2: float, a: float, q1: float, q2: float) -> dict[str, tuple[float, float]]:
    """The parallelogram's joints at absolute angles (q1, q2), rad, base frame, m: link lengths l1, l2
    and crank a (pointing away from link 2), m. The one drawing of the mechanism (markers, animation)."""
    c1, s1, c2, s2 = math.cos(q1), math.sin(q1), math.cos(q2), math.sin(q2)
    elbow = (l1 * c1, l1 * s1)
    return {"shoulder": (0.0, 0.0), "elbow": elbow, "link_end": (elbow[0] + l2 * c2, elbow[1] + l2 * s2),
            "crank_end": (-a * c2, -a * s2), "coupler_end": (elbow[0] - a * c2, elbow[1] - a * s2)}


JOINT_ORDER = ("shoulder", "elbow", "link_end", "crank_end", "coupler_end")
SEGMENTS = (("shoulder", "elbow"), ("elbow", "link_end"), ("elbow", "coupler_end"), ("shoulder", "crank_end"),
            ("crank_end", "coupler_end"))


def _marker(ns: int | str, mid: int, kind: int, rgba: tuple[float, float, float, float]) -> Marker:
    m = Marker(ns=str(ns), id=mid, type=kind, action=Marker.ADD)
    m.header.frame_id = BASE_FRAME
    m.pose.orientation.w = 1.0
    m.color = ColorRGBA(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
    m.frame_locked = False
    return m


class RigMarkers:
    """The pre-built MarkerArray; `update(...)` fills in one sample and returns it."""

    def __init__(self, cfg: RigConfig) -> None:
        self.cfg = cfg
        mech = _marker(MECHANISM_NS, 0, Marker.LINE_LIST, (0.2, 0.4, 0.9, 1.0))
        mech.scale.x = LINE_WIDTH_M
        mech.points = [Point() for _ in range(2 * len(SEGMENTS))]
        joints = _marker(JOINTS_NS, 1, Marker.SPHERE_LIST, (0.1, 0.1, 0.1, 1.0))
        joints.scale.x = joints.scale.y = joints.scale.z = JOINT_DIAMETER_M
        joints.points = [Point() for _ in JOINT_ORDER]
        tip = _marker(TIP_NS, 2, Marker.SPHERE, (0.9, 0.5, 0.1, 1.0))
        tip.scale.x = tip.scale.y = tip.scale.z = 2.0 * cfg.joystick.tip_radius_m
        force = _marker(FORCE_NS, 4, Marker.ARROW, (0.9, 0.1, 0.1, 1.0))
        force.scale.x, force.scale.y, force.scale.z = 0.004, 0.008, 0.01  # shaft and head diameters, head length
        force.points = [Point(), Point()]
        self._mech, self._joints, self._tip, self._force = mech, joints, tip, force
        self._pts = {n: joints.points[i] for i, n in enumerate(JOINT_ORDER)}
        ms = [mech, joints, tip, force]
        self._barrier_marker: Marker | None = None
        if cfg.barrier.enabled:
            self._barrier_marker = self._barrier()
            self._barrier_rest = (self._barrier_marker.pose.position.x, self._barrier_marker.pose.position.y)
            ms.insert(3, self._barrier_marker)
        self.msg = MarkerArray(markers=ms)

    def _barrier(self) -> Marker:
        b = self.cfg.barrier
        nx, ny = self.cfg.barrier_normal
        r = self.cfg.joystick.tip_radius_m
        # the solid: face = point - r n, extending depth_m behind it (mechanism.py's polygon)
        cx = b.point_m[0] - (r + b.depth_m / 2.0) * nx
        cy = b.point_m[1] - (r + b.depth_m / 2.0) * ny
        m = _marker(BARRIER_NS, 3, Marker.CUBE, (0.5, 0.5, 0.5, 0.8))
        m.pose.position.x, m.pose.position.y = cx, cy
        ang = math.atan2(ny, nx)  # the cube's x axis along the normal
        m.pose.orientation.z, m.pose.orientation.w = math.sin(ang / 2.0), math.cos(ang / 2.0)
        m.scale.x, m.scale.y, m.scale.z = b.depth_m, 2.0 * b.half_length_m, 0.01
        return m

    def update(self, st: Time, q: tuple[float, float], tip: tuple[float, float],
               f_link2: tuple[float, float], barrier_point: tuple[float, float] | None = None) -> MarkerArray:
        """Sample k: stamp st, true q (rad), true tip (m), measured force in link 2's frame (N), and where a
        mounted barrier's barrier.point_m is (m; None: at its configured place)."""
        q1, q2 = float(q[0]), float(q[1])
        arm = self.cfg.arm
        pts = joint_points(arm.l1_m, arm.l2_m, arm.crank_a_m, q1, q2)
        for name, p in self._pts.items():
            p.x, p.y = pts[name]
        mp = self._mech.points
        for i, (a, b) in enumerate(SEGMENTS):
            mp[2 * i].x, mp[2 * i].y = pts[a]
            mp[2 * i + 1].x, mp[2 * i + 1].y = pts[b]
        tx, ty = float(tip[0]), float(tip[1])
        self._tip.pose.position.x, self._tip.pose.position.y = tx, ty
        c, s = math.cos(q2), math.sin(q2)
        fx, fy = float(f_link2[0]), float(f_link2[1])
        a0, a1 = self._force.points
        a0.x, a0.y = tx, ty
        a1.x = tx + FORCE_SCALE_M_PER_N * (c * fx - s * fy)
        a1.y = ty + FORCE_SCALE_M_PER_N * (s * fx + c * fy)
        if barrier_point is not None and self._barrier_marker is not None:
            px, py = self.cfg.barrier.point_m
            pos = self._barrier_marker.pose.position
            pos.x = self._barrier_rest[0] + (float(barrier_point[0]) - px)
            pos.y = self._barrier_rest[1] + (float(barrier_point[1]) - py)
        for m in self.msg.markers:
            m.header.stamp = st
        return self.msg
