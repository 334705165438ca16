#!/usr/bin/env python3
"""A third-party controller for rig_sim: Jacobian-transpose Cartesian stiffness and damping.

    tau = J(q)^T (K (x0 - x) - B x'),   x = L(q),   x' = J(q) q',   q' = wrap(q_k - q_{k-1}) / T

written from docs/controller-interface.md alone: rclpy and the standard message packages,
nothing of this project. It pairs each sample's pots (/rig/joint_pots) and x0
(/virtual_position) by their common stamp t_k and answers the sample once on /rig/torque_cmd,
naming it in layout.dim[0].label = "sample_stamp_ns=<t_k>". The same code serves lockstep and
realtime (it keys on stamps, so use_sim_time is not needed). Its parameters may be changed while it
runs (`ros2 param set`, a sweep's --node-axis); a bad value is refused with the reason, the old one kept.

    python3 examples/jt_controller.py --ros-args -p K_npm:=200.0 -p B_nspm:=10.0
"""
from __future__ import annotations

import json
import math
import sys

import rclpy
from geometry_msgs.msg import PointStamped
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

# name: (default, unit and meaning, check, what the check wants)
PARAMS = {
    "K_npm": (200.0, "Cartesian stiffness K, N/m (isotropic)", lambda v: v >= 0.0, ">= 0"),
    "B_nspm": (10.0, "Cartesian damping B, N s/m (isotropic)", lambda v: v >= 0.0, ">= 0"),
    "l1_m": (0.30, "length of link 1, m", lambda v: v > 0.0, "> 0"),
    "l2_m": (0.30, "length of link 2, m", lambda v: v > 0.0, "> 0"),
    "period_s": (0.009, "nominal sample period T of the velocity estimate, s", lambda v: v > 0.0, "> 0"),
    "torque_limit_nm": (8.5, "each torque is clipped to +- this, N m", lambda v: v > 0.0, "> 0"),
}
QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10)
# The commands kept for a recorder whose match completes after the first ones went out: a reader only
# sees that it matched this writer, not that this writer has matched it, so a volatile command sent in
# between is lost to it. A transient_local reader (a recorder) gets the kept ones on matching; a
# volatile one (the rig) gets none, so no old command is ever replayed to the rig.
TORQUE_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1000,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
LABEL = "sample_stamp_ns="
RESTART_NS = 1_000_000_000  # a stamp this far before the newest one: the rig restarted from t = 0


def wrap(d: float) -> float:
    """An angle difference wrapped to [-pi, pi) (the pots wrap)."""
    return (d + math.pi) % (2.0 * math.pi) - math.pi


class JTController(Node):
    def __init__(self) -> None:
        super().__init__("jt_controller")
        p = {}
        for name, (default, desc, ok, want) in PARAMS.items():
            try:
                v = self.declare_parameter(name, default).value
            except ParameterException as e:  # e.g. an int where a float is declared
                raise ValueError(f"parameter {name} ({desc}): {e}") from None
            why = self.refusal(name, v)
            if why:
                raise ValueError(why)
            p[name] = v
        self.apply(p)
        self.pots: dict[int, tuple[float, float]] = {}  # stamp ns -> (q1, q2), waiting for its x0
        self.x0: dict[int, tuple[float, float]] = {}  # stamp ns -> x0, waiting for its pots
        self.newest = -1  # newest stamp answered
        self.prev: tuple[int, tuple[float, float]] | None = None  # the last answered sample's (stamp, q)
        self.counts = {"pots": 0, "x0": 0, "answered": 0, "repeats_ignored": 0, "refused": 0, "stream_restarts": 0}
        self.pub = self.create_publisher(Float64MultiArray, "/rig/torque_cmd", TORQUE_QOS)
        self.create_subscription(JointState, "/rig/joint_pots", self.on_pots, QOS)
        self.create_subscription(PointStamped, "/virtual_position", self.on_x0, QOS)
        self.add_on_set_parameters_callback(self.on_set)
        self.get_logger().info(f"ready: K={self.K} N/m, B={self.B} N s/m, l=({self.l1}, {self.l2}) m, "
                               f"T={self.T} s; pots + x0 -> /rig/torque_cmd")

    @staticmethod
    def refusal(name: str, v: object) -> str:
        """Why a value of a parameter is refused ('' = accepted)."""
        _default, desc, ok, want = PARAMS[name]
        if not isinstance(v, float) or not math.isfinite(v) or not ok(v):
            return f"parameter {name} ({desc}) = {v!r}: must be a finite float {want}"
        return ""

    def apply(self, p: dict) -> None:
        """The values in p (the others as they were) into the law's fields."""
        self.values = {**getattr(self, "values", {}), **p}
        v = self.values
        self.K, self.B, self.l1, self.l2 = v["K_npm"], v["B_nspm"], v["l1_m"], v["l2_m"]
        self.T, self.limit = v["period_s"], v["torque_limit_nm"]
        self.T_ns = round(self.T * 1e9)

    def on_set(self, params: list) -> SetParametersResult:
        """A change while running: all or nothing; the next answer uses it."""
        new = {}
        for prm in params:
            if prm.name not in PARAMS:
                continue  # use_sim_time and the like: rclpy's own
            why = self.refusal(prm.name, prm.value)
            if why:
                return SetParametersResult(successful=False, reason=why)
            new[prm.name] = prm.value
        self.apply(new)
        return SetParametersResult(successful=True)

    @staticmethod
    def stamp_ns(msg) -> int:
        return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

    def on_pots(self, msg: JointState) -> None:
        self.counts["pots"] += 1
        q = tuple(msg.position[:2])
        if len(q) < 2 or not all(map(math.isfinite, q)):
            self.counts["refused"] += 1
            return
        self.offer(self.pots, self.stamp_ns(msg), q)

    def on_x0(self, msg: PointStamped) -> None:
        self.counts["x0"] += 1
        x0 = (msg.point.x, msg.point.y)
        if not all(map(math.isfinite, x0)):
            self.counts["refused"] += 1
            return
        self.offer(self.x0, self.stamp_ns(msg), x0)

    def offer(self, store: dict, t: int, value: tuple[float, float]) -> None:
        if t < self.newest - RESTART_NS:  # the rig started again from t = 0: forget the old stream
            self.pots.clear(), self.x0.clear()
            self.newest, self.prev = -1, None
            self.counts["stream_restarts"] += 1
        if t <= self.newest or t in store:  # a resent sample, or one older than an answer: answered once
            self.counts["repeats_ignored"] += 1
            return
        store[t] = value
        if len(store) > 1000:  # the other input never comes (no trajectory node?): keep memory bounded
            store.pop(min(store))
        if t in self.pots and t in self.x0:
            self.answer(t, self.pots.pop(t), self.x0.pop(t))
            for s in [s for s in (*self.pots, *self.x0) if s < t]:  # never answered now: the rig moved on
                self.pots.pop(s, None), self.x0.pop(s, None)

    def answer(self, t: int, q: tuple[float, float], x0: tuple[float, float]) -> None:
        c1, s1, c2, s2 = math.cos(q[0]), math.sin(q[0]), math.cos(q[1]), math.sin(q[1])
        x = (self.l1 * c1 + self.l2 * c2, self.l1 * s1 + self.l2 * s2)  # L(q), base frame
        J = ((-self.l1 * s1, -self.l2 * s2), (self.l1 * c1, self.l2 * c2))  # dL/dq, absolute angles
        qd = (0.0, 0.0)  # first sample, or after a gap: no velocity estimate
        if self.prev is not None and abs(t - self.prev[0] - self.T_ns) <= self.T_ns // 2:
            qd = tuple(wrap(a - b) / self.T for a, b in zip(q, self.prev[1]))
        xd = (J[0][0] * qd[0] + J[0][1] * qd[1], J[1][0] * qd[0] + J[1][1] * qd[1])
        F = [self.K * (x0[i] - x[i]) - self.B * xd[i] for i in range(2)]  # N, on the arm's end, base frame
        tau = [J[0][j] * F[0] + J[1][j] * F[1] for j in range(2)]  # J^T F: motor 1, motor 2 (crank)
        msg = Float64MultiArray()
        msg.layout.dim = [MultiArrayDimension(label=f"{LABEL}{t}", size=2, stride=2)]
        msg.data = [max(-self.limit, min(self.limit, v)) for v in tau]
        self.pub.publish(msg)
        self.newest, self.prev = t, (t, q)
        self.counts["answered"] += 1


def main(argv: list[str] | None = None) -> int:
    rclpy.init(args=argv)
    node = None
    try:
        node = JTController()
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        ex.spin()
    except ValueError as e:
        print(f"jt_controller: bad parameter: {e}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            print(f"jt_controller: stats {json.dumps(node.counts)}", file=sys.stderr, flush=True)
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
