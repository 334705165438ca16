"""trajectory_virtual node: streams x0 on /virtual_position (geometry_msgs/PointStamped).

Modes (chosen by use_sim_time at start-up):
- lockstep (use_sim_time true): one x0 per /clock message received, repeats
  included, stamped with exactly that clock time (docs/architecture.md, lockstep
  step 2). Stream time t = clock time - first clock time (the rig's clock starts
  at 0, so t is the simulated time). A clock that goes back (a lockstep rig reset for its next
  run, /rig_sim/reset) starts the stream again: t = 0 there, on the current profile, as a node
  started afresh would.
- realtime (use_sim_time false): one x0 per /rig/joint_pots sample, stamped with exactly
  that sample's stamp t_k, x0 = profile(t_k - t_0), where t_0 is the rig's start, read from
  the latched /rig/run_start (builtin_interfaces/Time) that the realtime rig publishes before
  its first sample. So x0 relative to the arm is the same in any start order. A sample that
  arrives before t_0 is known waits (at most MAX_PENDING) and is answered when it is; a
  sample stamped before t_0 (an older run) is ignored. As in lockstep, x0 is answered, not
  streamed: the rate is the rig's converter clock, and rate_hz is ignored (deprecated).

Each x0 is also drawn, a Marker on /virtual_position/marker, while that topic has a reader.

Every parameter may be changed while running; a valid change moves x0 to the new
profile from the last published t without a jump (profiles.ProfileStream).
"""
from __future__ import annotations

import json
import sys
from typing import Any

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock as RosClock, ClockType
from rclpy.node import Node
from rig_bus import diagnostics, fastpath, runner, topics, trace
from rig_bus.priority import apply_realtime_priority
from rig_bus.qos import KEPT_QOS, LATCHED_QOS, NO_EVENTS, QOS
from rig_bus.stamp import to_ns
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import ColorRGBA, String
from visualization_msgs.msg import Marker

from . import params as P
from .conversions import clock_seconds, point_stamped
from .params import NODE_NAME, build_profiles
from .profiles import ProfileStream

RUN_START, POTS, X0, STATS = topics.RUN_START, topics.JOINT_POTS, topics.VIRTUAL_POSITION, topics.TRAJECTORY_STATS
RUN_START_QOS = LATCHED_QOS  # the realtime rig's t_0: latched, so a node started later still has it
MAX_PENDING = 1000  # realtime samples held while t_0 is not known yet (9 s at 111 Hz)
X0_MARKER, DIAG = topics.VIRTUAL_POSITION_MARKER, topics.DIAGNOSTICS
X0_MARKER_DIAMETER_M = 0.012  # the x0 sphere on /virtual_position/marker, m
DIAG_WARN = ("parameter_refusals", "samples_ignored")  # /diagnostics level (rig_bus.diagnostics)


class TrajectoryVirtualNode(runner.LogsRefusals, Node):
    """Publishes x0(t) of the current profile; lockstep on /clock or realtime on a wall timer."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        defaults = P.default_params()
        self._values = runner.declare_parameters(self, P.SPEC, defaults, str(P.config_path()))
        built = build_profiles(self._values)  # ValueError on bad start-up values
        self.lockstep = bool(self.get_parameter("use_sim_time").value)
        self._stream = ProfileStream(built[self._values["profile"]])
        self._t_last = 0.0  # stream time of the last x0 published, s
        self._t_origin: float | None = None  # lockstep: clock time of t = 0, s
        self._t_clock: float | None = None  # lockstep: the last clock time received, s
        self._t0_ns: int | None = None  # realtime: the rig's t_0 (wall), ns
        self._pending: list[Time] = []  # realtime: sample stamps that came before t_0
        self._last_stamp_ns: int | None = None
        self.counts = {"clock_received": 0, "x0_published": 0, "profile_changes": 0, "parameter_refusals": 0}
        if not self.lockstep:
            self.counts.update(samples_received=0, samples_before_t0=0, samples_ignored=0)
        # Kept history (transient_local, the last 1000; rig_bus.qos), both modes: a reader whose match with
        # this writer completes just after the rig's start (a recorder: the rig can see that it subscribes,
        # not that this writer has matched it) still gets the first x0s. A volatile reader (the controller)
        # gets no history.
        self._pub = self.create_publisher(PointStamped, X0, KEPT_QOS, event_callbacks=NO_EVENTS)
        self._pub_stats = self.create_publisher(String, STATS, QOS, event_callbacks=NO_EVENTS)
        self._pub_diag = self.create_publisher(DiagnosticArray, DIAG, QOS, event_callbacks=NO_EVENTS)
        # x0 drawn (RViz2, Foxglove): one sphere, built once, moved with every x0 (kept like x0 itself)
        self._pub_marker = self.create_publisher(Marker, X0_MARKER, KEPT_QOS, event_callbacks=NO_EVENTS)
        self._marker = Marker(ns="x0", id=0, type=Marker.SPHERE, action=Marker.ADD,
                              color=ColorRGBA(r=0.1, g=0.7, b=0.2, a=1.0))
        self._marker.pose.orientation.w = 1.0
        self._marker.scale.x = self._marker.scale.y = self._marker.scale.z = X0_MARKER_DIAMETER_M
        self._stats_timer = self.create_timer(
            float(self._values["stats_period_s"]), self.publish_stats, clock=RosClock(clock_type=ClockType.STEADY_TIME)
        )
        self._trace = None
        self._set_ros_time = None  # lockstep: the node's ROS time from the /clock it reads (rig_bus.runner)
        if self.lockstep:
            self._clock_sub = self.create_subscription(Clock, topics.CLOCK, self._on_clock, QOS)
            self._set_ros_time = fastpath.own_sim_clock(self)
        else:
            self.create_subscription(Time, RUN_START, self._on_run_start, RUN_START_QOS)
            # HOGAN_TRACE_DIR: the per-cycle trace (rig_bus.trace); None (off): one test per step
            self._trace = trace.open_trace(NODE_NAME)
            self.create_subscription(JointState, POTS, self._on_pots if self._trace is None else self._on_pots_traced,
                                     QOS)
        if self._values["rate_hz"] != defaults["rate_hz"]:
            self.get_logger().warn("rate_hz is deprecated and ignored: x0 answers each sample of the rig "
                                   "(/clock in lockstep, /rig/joint_pots in realtime)")
        self.add_on_set_parameters_callback(self._on_set_parameters)
        if self._values["realtime_priority"]:
            self._apply_priority(int(self._values["realtime_priority"]))
        mode = "lockstep on /clock" if self.lockstep else f"realtime on {POTS}, t = 0 at the rig's {RUN_START}"
        self.get_logger().info(f"streaming {self._values['profile']} x0 on {X0} ({mode})")

    def _apply_priority(self, priority: int) -> None:
        got, line = apply_realtime_priority(priority)
        (self.get_logger().warn if priority and not got else self.get_logger().info)(line)

    def _publish(self, t: float, stamp) -> None:
        self._t_last = t
        msg = point_stamped(self._stream.position(t), stamp, self._values["frame_id"])
        self._pub.publish(msg)
        if self._trace is not None:
            self._trace.event("trj_pub", to_ns(stamp))
        self.counts["x0_published"] += 1
        if self._pub_marker.get_subscription_count():  # drawn only while someone reads it (as /rig/markers)
            self._marker.header = msg.header
            self._marker.pose.position = msg.point
            self._pub_marker.publish(self._marker)

    def publish_stats(self) -> None:
        """The counters as JSON on /trajectory_virtual/stats."""
        st = self.stats()
        self._pub_stats.publish(String(data=json.dumps(st, sort_keys=True)))
        self._pub_diag.publish(diagnostics.array(self.get_clock().now().to_msg(), diagnostics.status(
            NODE_NAME, "x0 stream, parameter changes", st, DIAG_WARN)))

    def stats(self) -> dict[str, Any]:
        """The final counters (the runner's stats line)."""
        return {"mode": "lockstep" if self.lockstep else "realtime", "profile": self._values["profile"], **self.counts}

    def flush_at_exit(self, timeout_s: float = 5.0) -> None:
        """At shutdown (rig_bus.runner; after SIGTERM with a short timeout_s, s): the final stats out, and
        every reliable reader has every message."""
        self.flush_stats(timeout_s)

    def flush_stats(self, timeout_s: float = 5.0) -> None:
        """Publish the final counters and wait (bounded) until reliable readers have them."""
        self.publish_stats()
        # the recorder must have every message before the node goes
        runner.wait_all_acked((self._pub, self._pub_stats, self._pub_diag, self._pub_marker), timeout_s)

    def _on_clock(self, msg: Clock) -> None:
        self.counts["clock_received"] += 1
        if self._set_ros_time is not None and msg.clock.sec >= 0:  # rclpy's Time refuses a negative one
            self._set_ros_time(msg)
        tc = clock_seconds(msg)
        if self._t_origin is None:
            self._t_origin = tc
        elif tc < self._t_clock:  # the rig started another run: x0 as from a fresh node, no blend
            self._t_origin = tc
            self._stream = ProfileStream(self._stream.profile)
        self._t_clock = tc
        self._publish(tc - self._t_origin, msg.clock)

    def _on_run_start(self, msg: Time) -> None:
        t0 = to_ns(msg)
        if t0 != self._t0_ns:
            self.get_logger().info(f"the rig started at t_0 = {t0} ns: x0 from t = 0 there")
        self._t0_ns = t0
        pending, self._pending = self._pending, []
        for st in pending:
            self._answer(st)

    def _on_pots_traced(self, msg: JointState, info: dict[str, Any]) -> None:
        self._trace.event("trj_rx", to_ns(msg.header.stamp), self._trace.wall_to_mono(info["received_timestamp"]))
        self._on_pots(msg)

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
        s = to_ns(st)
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
            self.get_logger().info(f"profile now {new['profile']} (blend over {new['blend_s']} s "
                                   f"from t = {self._t_last:.3f} s)")
        if new["realtime_priority"] != old["realtime_priority"]:
            self._apply_priority(int(new["realtime_priority"]))
        if new["stats_period_s"] != old["stats_period_s"]:
            self.destroy_timer(self._stats_timer)
            self._stats_timer = self.create_timer(
                float(new["stats_period_s"]), self.publish_stats, clock=RosClock(clock_type=ClockType.STEADY_TIME)
            )
        return SetParametersResult(successful=True)


def main(args: list[str] | None = None) -> int:
    """Entry point: ros2 run trajectory_virtual trajectory_virtual [--ros-args ...] (rig_bus.runner)."""
    return runner.main(TrajectoryVirtualNode, NODE_NAME, args, spec=P.SPEC, summary=__doc__.splitlines()[0],
                       examples=P.HELP_EXAMPLES)


if __name__ == "__main__":
    sys.exit(main())
