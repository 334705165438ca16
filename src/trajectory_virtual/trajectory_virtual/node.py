"""trajectory_virtual node: streams x0 on /virtual_position (geometry_msgs/PointStamped).

Modes (chosen by use_sim_time at start-up):
- lockstep (use_sim_time true): one x0 per /clock message received, repeats
  included, stamped with exactly that clock time (docs/architecture.md, lockstep
  step 2). Stream time t = clock time - first clock time (the rig's clock starts
  at 0, so t is the simulated time).
- realtime (use_sim_time false): one x0 per /rig/joint_pots sample, stamped with exactly
  that sample's stamp t_k, x0 = profile(t_k - t_0), where t_0 is the rig's start, read from
  the latched /rig/run_start (builtin_interfaces/Time) that the realtime rig publishes before
  its first sample. So x0 relative to the arm is the same in any start order. A sample that
  arrives before t_0 is known waits (at most MAX_PENDING) and is answered when it is; a
  sample stamped before t_0 (an older run) is ignored. As in lockstep, x0 is answered, not
  streamed: the rate is the rig's converter clock, and rate_hz is ignored (deprecated).

Every parameter may be changed while running; a valid change moves x0 to the new
profile from the last published t without a jump (profiles.ProfileStream).
"""
from __future__ import annotations

import json
import signal
import sys
import time
from typing import Any

import rclpy
from rig_bus.netcheck import report_dds_bindings
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.clock import Clock as RosClock, ClockType
from rclpy.node import Node
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import String
from geometry_msgs.msg import PointStamped
from rosgraph_msgs.msg import Clock
from builtin_interfaces.msg import Time
from sensor_msgs.msg import JointState

from .conversions import clock_seconds, point_stamped
from .params import NODE_NAME, build_profiles, default_params
from .profiles import ProfileStream

# No default QoS-event handlers on the data publishers: each adds to every executor wait
# (about a third of a lockstep cycle, benchmarks/bench_graph.py); subscriptions keep
# theirs, so an incompatible QoS is still reported.
NO_EVENTS = PublisherEventCallbacks(use_default_callbacks=False)
# Deep history: a recorder that falls behind (lockstep runs faster than real time) still
# gets every sample as long as it is less than 1000 messages behind on a topic.
QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1000)
_BIG = 1e6
# The realtime rig's start t_0 (docs/architecture.md): latched, so a node started later still has it.
RUN_START = "/rig/run_start"
RUN_START_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)
POTS = "/rig/joint_pots"
X0_REALTIME_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1000,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
MAX_PENDING = 1000  # realtime samples held while t_0 is not known yet (9 s at 111 Hz)


def _fr(lo: float, hi: float) -> list[FloatingPointRange]:
    return [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]


# name -> (description with unit, extra descriptor fields)
DESCRIPTORS: dict[str, tuple[str, dict[str, Any]]] = {
    "profile": ("x0 profile: circle | fixed | line", {}),
    "rate_hz": ("deprecated and ignored, Hz: x0 answers each /clock (lockstep) or /rig/joint_pots sample "
                "(realtime), so the rig's clock sets the rate",
                {"floating_point_range": _fr(0.1, 10000.0)}),
    "blend_s": ("time over which a parameter change moves x0 to the new profile, s",
                {"floating_point_range": _fr(0.0, 60.0)}),
    "frame_id": ("frame_id of /virtual_position", {}),
    "stats_period_s": ("period of the JSON counters on /trajectory_virtual/stats, s (wall time)",
                       {"floating_point_range": _fr(0.01, 3600.0)}),
    "circle.center_m": ("circle centre [x, y], m, base frame", {}),
    "circle.radius_m": ("circle radius, m", {"floating_point_range": _fr(1e-6, 10.0)}),
    "circle.direction": ("circle direction: +1 counter-clockwise, -1 clockwise",
                         {"integer_range": [IntegerRange(from_value=-1, to_value=1, step=2)]}),
    "circle.lap_time_s": ("time of one lap at full speed, s", {"floating_point_range": _fr(1e-3, 1e6)}),
    "circle.start_phase_rad": ("phase at t = 0, rad from the base x axis (-pi/2 = bottom)",
                               {"floating_point_range": _fr(-_BIG, _BIG)}),
    "circle.ramp_s": ("angular speed ramps linearly from 0 to full over this time, s",
                      {"floating_point_range": _fr(0.0, 1e6)}),
    "fixed.point_m": ("fixed x0 [x, y], m, base frame", {}),
    "line.start_m": ("line start [x, y] (x0 when the line starts), m, base frame", {}),
    "line.velocity_mps": ("line velocity [vx, vy], m/s", {}),
}


class TrajectoryVirtualNode(Node):
    """Publishes x0(t) of the current profile; lockstep on /clock or realtime on a wall timer."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        defaults = default_params()
        for name, value in defaults.items():
            desc, extra = DESCRIPTORS.get(name, ("", {}))
            self.declare_parameter(name, value, ParameterDescriptor(description=desc, **extra))
        # rclpy silently ignores overrides of undeclared names: a typo would run on the default.
        unknown = sorted(set(self._parameter_overrides) - set(self._parameters))
        if unknown:
            raise ValueError(f"unknown parameter(s) {unknown}; this node has {sorted(defaults)}")
        self._values = {name: self.get_parameter(name).value for name in defaults}
        built = build_profiles(self._values)  # ValueError on bad start-up values
        self.lockstep = bool(self.get_parameter("use_sim_time").value)
        self._stream = ProfileStream(built[self._values["profile"]])
        self._t_last = 0.0  # stream time of the last x0 published, s
        self._t_origin: float | None = None  # lockstep: clock time of t = 0, s
        self._t0_ns: int | None = None  # realtime: the rig's t_0 (wall), ns
        self._pending: list[Time] = []  # realtime: sample stamps that came before t_0
        self._last_stamp_ns: int | None = None
        self.counts = {"clock_received": 0, "x0_published": 0, "profile_changes": 0, "parameter_refusals": 0}
        if not self.lockstep:
            self.counts.update(samples_received=0, samples_before_t0=0, samples_ignored=0)
        # Realtime: latched history (transient_local, the last 1000), so that a reader whose match with this
        # writer completes just after the rig's start (a recorder: the rig can see that it subscribes, not
        # that this writer has matched it) still gets the first x0s. A volatile reader (the controller)
        # gets no history. Lockstep keeps QOS: nothing there may replay.
        self._pub = self.create_publisher(PointStamped, "/virtual_position", QOS if self.lockstep else X0_REALTIME_QOS,
                                          event_callbacks=NO_EVENTS)
        self._pub_stats = self.create_publisher(String, "/trajectory_virtual/stats", QOS, event_callbacks=NO_EVENTS)
        self._stats_timer = self.create_timer(
            float(self._values["stats_period_s"]), self.publish_stats, clock=RosClock(clock_type=ClockType.STEADY_TIME)
        )
        if self.lockstep:
            self._clock_sub = self.create_subscription(Clock, "/clock", self._on_clock, QOS)
        else:
            self.create_subscription(Time, RUN_START, self._on_run_start, RUN_START_QOS)
            self.create_subscription(JointState, POTS, self._on_pots, QOS)
        if self._values["rate_hz"] != defaults["rate_hz"]:
            self.get_logger().warn("rate_hz is deprecated and ignored: x0 answers each sample of the rig "
                                   "(/clock in lockstep, /rig/joint_pots in realtime)")
        self.add_on_set_parameters_callback(self._on_set_parameters)
        mode = "lockstep on /clock" if self.lockstep else f"realtime on {POTS}, t = 0 at the rig's {RUN_START}"
        self.get_logger().info(f"streaming {self._values['profile']} x0 on /virtual_position ({mode})")

    def _publish(self, t: float, stamp) -> None:
        self._t_last = t
        self._pub.publish(point_stamped(self._stream.position(t), stamp, self._values["frame_id"]))
        self.counts["x0_published"] += 1

    def publish_stats(self) -> None:
        """The counters as JSON on /trajectory_virtual/stats."""
        self._pub_stats.publish(String(data=json.dumps(
            {"mode": "lockstep" if self.lockstep else "realtime", "profile": self._values["profile"], **self.counts},
            sort_keys=True)))

    def flush_stats(self, timeout_s: float = 5.0) -> None:
        """Publish the final counters and wait (bounded) until reliable readers have them."""
        self.publish_stats()
        # Every reliable reader (the recorder) must have every message before the node goes.
        deadline = time.monotonic() + timeout_s
        for pub in (self._pub, self._pub_stats):
            left = max(0.0, deadline - time.monotonic())
            pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))

    def _on_clock(self, msg: Clock) -> None:
        self.counts["clock_received"] += 1
        tc = clock_seconds(msg)
        if self._t_origin is None:
            self._t_origin = tc
        self._publish(tc - self._t_origin, msg.clock)

    def _on_run_start(self, msg: Time) -> None:
        t0 = int(msg.sec) * 1_000_000_000 + int(msg.nanosec)
        if t0 != self._t0_ns:
            self.get_logger().info(f"the rig started at t_0 = {t0} ns: x0 from t = 0 there")
        self._t0_ns = t0
        pending, self._pending = self._pending, []
        for st in pending:
            self._answer(st)

    def _on_pots(self, msg: JointState) -> None:
        self.counts["samples_received"] += 1
        st = msg.header.stamp
        if self._t0_ns is None:
            self.counts["samples_before_t0"] += 1
            if len(self._pending) < MAX_PENDING:
                self._pending.append(Time(sec=st.sec, nanosec=st.nanosec))
            return
        self._answer(st)

    def _answer(self, st: Time) -> None:
        """One x0 for the sample stamped st: profile(t_k - t_0), stamped t_k."""
        s = int(st.sec) * 1_000_000_000 + int(st.nanosec)
        if s < self._t0_ns or s == self._last_stamp_ns:  # an older run's sample, or a repeat
            self.counts["samples_ignored"] += 1
            return
        self._last_stamp_ns = s
        self._publish((s - self._t0_ns) * 1e-9, st)

    def _on_set_parameters(self, params: list) -> SetParametersResult:
        new = dict(self._values)
        for p in params:
            if p.name in new:
                new[p.name] = p.value
        try:
            built = build_profiles(new)
        except (ValueError, TypeError) as exc:
            self.counts["parameter_refusals"] += 1
            return SetParametersResult(successful=False, reason=str(exc))
        old = self._values
        self._values = new
        target = built[new["profile"]]
        if target != self._stream.profile:  # a change of an unused profile's fields or of blend_s alone is none
            self._stream.change(target, self._t_last, float(new["blend_s"]))
            self.counts["profile_changes"] += 1
            self.get_logger().info(f"profile now {new['profile']} (blend over {new['blend_s']} s from t = {self._t_last:.3f} s)")
        if new["stats_period_s"] != old["stats_period_s"]:
            self.destroy_timer(self._stats_timer)
            self._stats_timer = self.create_timer(
                float(new["stats_period_s"]), self.publish_stats, clock=RosClock(clock_type=ClockType.STEADY_TIME)
            )
        return SetParametersResult(successful=True)


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def main(args: list[str] | None = None) -> int:
    """Entry point: ros2 run trajectory_virtual trajectory_virtual [--ros-args ...]."""
    # Own signal handling: rclpy's would shut the context down before the final stats go out.
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except RuntimeError as exc:  # rcl's RCLError: e.g. a params file that is not valid YAML
        print(f"trajectory_virtual: bad arguments: {exc}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, _raise_interrupt)
    node = None
    rc = 0
    try:
        try:
            node = TrajectoryVirtualNode()
        except (ValueError, TypeError, FileNotFoundError) as exc:
            print(f"trajectory_virtual: bad parameters: {exc}", file=sys.stderr)
            return 2
        except Exception as exc:  # rclpy's parameter-type errors are not ValueError subclasses
            if type(exc).__name__.startswith(("InvalidParameter", "ParameterUninitialized")):
                print(f"trajectory_virtual: bad parameters: {exc}", file=sys.stderr)
                return 2
            raise
        report_dds_bindings(node)  # log the addresses DDS is bound to; warn if beyond loopback
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)  # bounded wait: SIGINT/SIGTERM are seen within 0.1 s
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            try:
                if rclpy.ok():
                    node.flush_stats()
            finally:
                node.destroy_node()
        rclpy.try_shutdown()
    return rc


if __name__ == "__main__":
    sys.exit(main())
