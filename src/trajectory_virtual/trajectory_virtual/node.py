"""trajectory_virtual node: streams x0 on /virtual_position (geometry_msgs/PointStamped).

Modes (chosen by use_sim_time at start-up):
- lockstep (use_sim_time true): one x0 per /clock message received, repeats
  included, stamped with exactly that clock time (docs/architecture.md, lockstep
  step 2). Stream time t = clock time - first clock time (the rig's clock starts
  at 0, so t is the simulated time).
- realtime: a wall timer at rate_hz; stamp = wall time now; t = 0 at node start.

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
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import String
from geometry_msgs.msg import PointStamped
from rosgraph_msgs.msg import Clock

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


def _fr(lo: float, hi: float) -> list[FloatingPointRange]:
    return [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]


# name -> (description with unit, extra descriptor fields)
DESCRIPTORS: dict[str, tuple[str, dict[str, Any]]] = {
    "profile": ("x0 profile: circle | fixed | line", {}),
    "rate_hz": ("realtime publishing rate, Hz (lockstep ignores it: one x0 per /clock)",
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
        self._t_origin: float | None = None  # clock (lockstep) or monotonic (realtime) time of t = 0
        self.counts = {"clock_received": 0, "x0_published": 0, "profile_changes": 0, "parameter_refusals": 0}
        self._pub = self.create_publisher(PointStamped, "/virtual_position", QOS, event_callbacks=NO_EVENTS)
        self._pub_stats = self.create_publisher(String, "/trajectory_virtual/stats", QOS, event_callbacks=NO_EVENTS)
        self._stats_timer = self.create_timer(
            float(self._values["stats_period_s"]), self.publish_stats, clock=RosClock(clock_type=ClockType.STEADY_TIME)
        )
        self._timer = None
        if self.lockstep:
            self._clock_sub = self.create_subscription(Clock, "/clock", self._on_clock, QOS)
        else:
            self._t_origin = time.monotonic()
            self._make_timer()
        self.add_on_set_parameters_callback(self._on_set_parameters)
        mode = "lockstep on /clock" if self.lockstep else f"realtime at {self._values['rate_hz']} Hz"
        self.get_logger().info(f"streaming {self._values['profile']} x0 on /virtual_position ({mode})")

    def _make_timer(self) -> None:
        if self._timer is not None:
            self.destroy_timer(self._timer)
        # Steady clock explicitly: in realtime the stream must not follow a stray /clock.
        self._timer = self.create_timer(
            1.0 / float(self._values["rate_hz"]), self._on_timer, clock=RosClock(clock_type=ClockType.STEADY_TIME)
        )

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

    def _on_timer(self) -> None:
        t = time.monotonic() - self._t_origin
        self._publish(t, self.get_clock().now().to_msg())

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
        if not self.lockstep and new["rate_hz"] != old["rate_hz"]:
            self._make_timer()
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
