"""impedance_controller node: read -> cycle.ControllerCycle -> publish, in both modes.

Inputs: /rig/joint_pots (JointState), /rig/joystick (WrenchStamped), /virtual_position
(PointStamped). Outputs: /rig/torque_cmd (Float64MultiArray [tau1, tau2], N m, clipped to
+-torque_limit_nm, label sample_stamp_ns=<t_k> naming the sample it answers),
/impedance_controller/state (one per answered or given-up sample, layout of
docs/architecture.md; fields the law did not compute are NaN), /impedance_controller/stats
(JSON counters, every stats_period_s and at shutdown).

The cycle is the pure core `cycle.ControllerCycle` (the embedded path drives the same object);
its docstring and docs/architecture.md state the rules. In short, in both modes:
- inputs are paired by sample stamp: a torque answers one sample and uses exactly that sample's
  pots, joystick and x0 (the first valid message of each with its stamp), never a mix;
- lockstep: the rig waits for each answer; a newer stamp means the rig gave up on older pending
  samples (skipped, no state message);
- realtime: a sample is waited for at most input_deadline_s of steady time from the arrival of
  its first input (a one-shot timer, which first takes every input already in the readers), or
  until a newer sample is answered; then it is given up:
  no torque (the rig's D/A holds), a state message with skipped = 1, counted in
  samples_incomplete / samples_superseded;
- after stale_cycles samples given up in a row: zero torque answered at once (stale = 1) until a
  sample is complete again; realtime also commands zero torque each cycle (a wall timer at
  rate_hz) while no valid pots arrive;
- velocity: wrap(q_k - q_p) / velocity_period_s, p the previous complete sample, if its stamp is
  t_k - T within T / 2, else 0; never the stamps' difference (the LSI-11 divided by its nominal T).
So every torque can be recomputed from a bag: the answered samples' inputs, that rule and the
bag's configuration.

realtime_priority > 0 asks for SCHED_FIFO at that priority for every thread of the process at
start (and on a change); what the OS granted is logged and in the stats; refused, it runs on.
"""
from __future__ import annotations

import math
import sys
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock as RosClock, ClockType
from rclpy.node import Node
from rig_bus import diagnostics, fastpath, runner, topics, trace
from rig_bus.priority import apply_realtime_priority
from rig_bus.qos import KEPT_QOS, NO_EVENTS, QOS, REALTIME_INPUT_QOS
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from . import conversions as conv
from . import params as P
from .cycle import JOY as K_JOY, POTS as K_POTS, X0 as K_X0, Answer, ControllerCycle
from .params import NODE_NAME, ControllerConfig

# Realtime inputs: a short queue (rig_bus.qos); lockstep keeps every input (QOS). Chosen by the mode
# at start-up; a later mode change keeps the queues it started with.
REALTIME_SUB_QOS = REALTIME_INPUT_QOS
LOG_THROTTLE_S = 1.0  # a repeating log line (every cycle) at most this often per level, s
POTS, JOY, X0 = topics.JOINT_POTS, topics.JOYSTICK, topics.VIRTUAL_POSITION
TORQUE, STATE, STATS = topics.TORQUE_CMD, topics.CONTROLLER_STATE, topics.CONTROLLER_STATS
_READERS = {POTS: conv.joint_pots, JOY: conv.joystick, X0: conv.virtual_position}
_KIND = {POTS: K_POTS, JOY: K_JOY, X0: K_X0}  # topic -> the core's input kind
_TRACE_RX = {POTS: "ctl_rx_pots", JOY: "ctl_rx_joy", X0: "ctl_rx_x0"}  # topic -> its rig_bus.trace event
DIAG = topics.DIAGNOSTICS
# /diagnostics levels from the stats' counters (rig_bus.diagnostics; dotted keys for the nested ones)
# stale is a WARN: at the end of every realtime run the inputs stop and the controller is stale
DIAG_ERROR = ("law_errors",)
DIAG_WARN = ("stale", "samples_skipped", "samples_incomplete", "samples_superseded", "zero_torque_stale", "clipped",
             *(f"topics.{t}.refused" for t in _READERS))


class ImpedanceControllerNode(runner.LogsRefusals, Node):
    """Thin node around cycle.ControllerCycle: read, call the core, write."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._values = runner.declare_parameters(self, P.SPEC, P.default_params(), str(P.config_path()))
        self.cfg = ControllerConfig.from_params(self._values)  # ValueError on bad start-up values
        self._log_due: dict[str, float] = {}  # level -> monotonic time the next throttled line may go, s
        self.core = ControllerCycle(self.cfg, log=self._log)
        self._io_counts: dict[str, Any] = {
            "topics": {t: {"received": 0, "refused": 0} for t in _READERS},
            "published": {TORQUE: 0, STATE: 0},
            "realtime_priority_granted": 0,  # SCHED_FIFO priority the OS gave (0 = none)
        }
        # Kept history (transient_local, rig_bus.qos): a recorder matched just after the start gets the first ones.
        self._pub_tau = self.create_publisher(Float64MultiArray, TORQUE, KEPT_QOS, event_callbacks=NO_EVENTS)
        self._pub_state = self.create_publisher(Float64MultiArray, STATE, KEPT_QOS, event_callbacks=NO_EVENTS)
        self._pub_stats = self.create_publisher(String, STATS, QOS, event_callbacks=NO_EVENTS)
        self._pub_diag = self.create_publisher(DiagnosticArray, DIAG, QOS, event_callbacks=NO_EVENTS)
        sub_qos = REALTIME_SUB_QOS if self.cfg.mode == "realtime" else QOS
        # HOGAN_TRACE_DIR, realtime: the per-cycle trace (rig_bus.trace); None (off): one test per step
        self._trace = trace.open_trace(NODE_NAME) if self.cfg.mode == "realtime" else None
        if self._trace is None:
            self._subs = {
                POTS: self.create_subscription(JointState, POTS, lambda m: self._on_input(POTS, m), sub_qos),
                JOY: self.create_subscription(WrenchStamped, JOY, lambda m: self._on_input(JOY, m), sub_qos),
                X0: self.create_subscription(PointStamped, X0, lambda m: self._on_input(X0, m), sub_qos),
            }
        else:  # the same callbacks, with the message's DDS reception first in the trace
            self._subs = {
                POTS: self.create_subscription(JointState, POTS, lambda m, i: self._on_traced(POTS, m, i), sub_qos),
                JOY: self.create_subscription(WrenchStamped, JOY, lambda m, i: self._on_traced(JOY, m, i), sub_qos),
                X0: self.create_subscription(PointStamped, X0, lambda m, i: self._on_traced(X0, m, i), sub_qos),
            }
        # lockstep with use_sim_time: the node's ROS time is the stamp of the latest pots (= the rig's
        # /clock), not read from /clock (one reader less for the rig per cycle; rig_bus.runner)
        self._set_ros_time = fastpath.own_sim_clock(self) if self.cfg.mode == "lockstep" else None
        self._steady = RosClock(clock_type=ClockType.STEADY_TIME)
        # lockstep: after an answer, the next x0 (trajectory_virtual answers the rig's next /clock, which
        # comes before that sample's pots) need not wake this node: it is taken when the pots or the
        # joystick wake it (waiter_quiet; rig_bus.fastpath.Spinner). After a full answer (not stale) the
        # next pots need not either: the rig publishes a sample's joystick after its pots, so one wake-up
        # on the joystick takes all three (one wake-up a cycle, not two). A sample still short of inputs
        # wakes on all.
        self._x0_quiet = False
        self._pots_quiet = False
        self._watchdog = None
        self._stats_timer = None
        # Realtime deadline: one timer, re-armed for the oldest pending sample's deadline.
        self._deadline_timer = self.create_timer(1.0, self._on_deadline, clock=self._steady, autostart=False)
        self._armed_for: float | None = None  # steady time the deadline timer is armed for, s
        self._make_timers()
        self._apply_priority(at_start=True)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        c = self.cfg
        self.get_logger().info(
            f"{c.mode}, law {c.law}: M={c.impedance.M.ravel().tolist()} kg, B={c.impedance.B.ravel().tolist()} N s/m, "
            f"K={c.impedance.K.ravel().tolist()} N/m, force_feedback={c.force_feedback}, T={c.velocity_period_s:.6g} s"
            + (f", input deadline {c.input_deadline_s * 1e3:g} ms" if c.mode == "realtime" else "")
        )

    @property
    def counts(self) -> dict[str, Any]:
        """All counters: the node's (per topic, published) and the core's."""
        return {**self._io_counts, **self.core.counts}

    @property
    def stale(self) -> bool:
        return self.core.stale

    def _log(self, level: str, message: str, throttle: bool) -> None:
        """The core's log lines; repeating ones (every cycle) at most once a second per level.

        Throttled here, not with rclpy's throttle_duration_sec: rclpy inspects the caller's frame
        (inspect.getframeinfo, file stats) on every call, dropped or not, which was most of an idle
        realtime controller's CPU (a line each 9 ms cycle, e.g. a law error on every sample)."""
        if throttle:
            now = time.monotonic()
            if now < self._log_due.get(level, -math.inf):
                return
            self._log_due[level] = now + LOG_THROTTLE_S
        log = self.get_logger()
        if level == "error":
            log.error(message)
        elif level == "warning":
            log.warning(message)
        else:
            log.info(message)

    def _apply_priority(self, at_start: bool = False) -> None:
        if at_start and self.cfg.realtime_priority == 0:
            return  # 0 = leave the scheduling as started (e.g. under chrt): only a change resets it
        got, line = apply_realtime_priority(self.cfg.realtime_priority)
        self._io_counts["realtime_priority_granted"] = got
        if self.cfg.realtime_priority > 0 and got == 0:
            self.get_logger().warning(line)
        elif self.cfg.realtime_priority > 0 or got != 0:
            self.get_logger().info(line)

    def _make_timers(self) -> None:
        if self._watchdog is not None:
            self.destroy_timer(self._watchdog)
            self._watchdog = None
        if self.cfg.mode == "realtime":
            self._watchdog = self.create_timer(1.0 / self.cfg.rate_hz, self._on_watchdog, clock=self._steady)
        if self._stats_timer is not None:
            self.destroy_timer(self._stats_timer)
        self._stats_timer = self.create_timer(self.cfg.stats_period_s, self.publish_stats, clock=self._steady)

    # ---- inputs ----------------------------------------------------------------------------------
    def _on_input(self, topic: str, msg: Any) -> None:
        counts = self._io_counts["topics"][topic]
        counts["received"] += 1
        s = conv.stamp_ns(msg.header.stamp)
        if topic == POTS and self._set_ros_time is not None and self.cfg.mode == "lockstep" and s >= 0:
            self._set_ros_time(Clock(clock=msg.header.stamp))  # (rclpy's Time refuses a negative stamp)
        try:
            value = _READERS[topic](msg)
        except (ValueError, TypeError) as exc:
            counts["refused"] += 1
            self.get_logger().warning(f"refused {topic} (treated as missing): {exc}", throttle_duration_sec=1.0)
            value = None
        answers = self.core.offer(_KIND[topic], s, value, time.monotonic())
        self._publish(answers)
        if self.cfg.mode == "realtime":
            self._arm_deadline()
        elif answers:
            self._x0_quiet = True
            self._pots_quiet = not self.core.stale  # stale: a sample's pots alone are answered at once
        elif topic != X0:
            self._x0_quiet = self._pots_quiet = False  # a sample waits, maybe for its x0 or pots

    def _on_traced(self, topic: str, msg: Any, info: dict[str, Any]) -> None:
        self._trace.event(_TRACE_RX[topic], conv.stamp_ns(msg.header.stamp),
                          self._trace.wall_to_mono(info["received_timestamp"]))
        self._on_input(topic, msg)

    def waiter_quiet(self) -> list[Any]:
        """Subscriptions rig_bus.fastpath.Spinner takes from at each wake-up without waiting on them."""
        if not self._x0_quiet or self.cfg.mode != "lockstep":
            return []
        return [self._subs[X0], self._subs[POTS]] if self._pots_quiet else [self._subs[X0]]

    def _arm_deadline(self) -> None:
        """Realtime: the deadline timer fires at the oldest pending sample's deadline (or not at all)."""
        due = self.core.next_deadline()
        if due == self._armed_for:
            return
        self._armed_for = due
        if due is None:
            self._deadline_timer.cancel()
            return
        left = max(due - time.monotonic(), 1e-5)
        self._deadline_timer.timer_period_ns = int(left * 1e9)
        self._deadline_timer.reset()

    def _on_deadline(self) -> None:
        """Realtime: give up the samples still incomplete at their deadline. First take every input
        that has reached this node's readers: the executor runs due timers before ready
        subscriptions, so after a stall of this process an x0 that came in time would otherwise
        lose to its own sample's deadline."""
        self._armed_for = None
        self._drain_inputs()
        self._publish(self.core.expire(time.monotonic()))
        self._arm_deadline()

    def _drain_inputs(self) -> None:
        """Run _on_input for every message waiting in the input readers (as the executor would)."""
        for sub in self._subs.values():
            fastpath.take(sub)

    def _on_watchdog(self) -> None:
        """Realtime: zero torque each cycle while no valid A/D sample arrives."""
        self._publish(self.core.watchdog(time.monotonic(), self.get_clock().now().nanoseconds))

    def _publish(self, answers: list[Answer]) -> None:
        """The torque (if any) and the state of each answer, in order."""
        published = self._io_counts["published"]
        for a in answers:
            if a.torque is not None:
                self._pub_tau.publish(conv.torque_cmd(a.torque, a.stamp_ns))
                published[TORQUE] += 1
            if self._trace is not None:
                self._trace.event("ctl_tau" if a.torque is not None else "ctl_skip", a.stamp_ns)
            self._pub_state.publish(conv.state_msg(a.state))
            published[STATE] += 1

    # ---- parameters and stats --------------------------------------------------------------------
    def _on_set_parameters(self, params: list) -> SetParametersResult:
        new = dict(self._values)
        for p in params:
            if p.name in new:
                new[p.name] = runner.plain(p.value)
        try:
            cfg = ControllerConfig.from_params(new)
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        old = self.cfg
        self._values, self.cfg = new, cfg
        self.core.set_config(cfg)  # takes effect at the next cycle; a mode change starts afresh
        if cfg.mode != old.mode or cfg.input_deadline_s != old.input_deadline_s:
            self._armed_for = None
            self._deadline_timer.cancel()
            if cfg.mode == "realtime":
                self._arm_deadline()
        if (cfg.mode, cfg.rate_hz, cfg.stats_period_s) != (old.mode, old.rate_hz, old.stats_period_s):
            self._make_timers()
        if cfg.realtime_priority != old.realtime_priority:
            self._apply_priority()
        self.get_logger().info("parameters changed: " + ", ".join(f"{p.name}={p.value!r}" for p in params))
        return SetParametersResult(successful=True)

    def publish_stats(self) -> None:
        """The counters as JSON on /impedance_controller/stats."""
        st = {"mode": self.cfg.mode, "stale": self.stale, **self.counts}
        self._pub_stats.publish(conv.stats_msg(st))
        self._pub_diag.publish(diagnostics.array(self.get_clock().now().to_msg(), diagnostics.status(
            NODE_NAME, "inputs, samples, law", st, DIAG_WARN, DIAG_ERROR)))

    def stats(self) -> dict[str, Any]:
        """The final counters (the runner's stats line)."""
        return self.counts

    def flush_at_exit(self, timeout_s: float = 5.0) -> None:
        """At shutdown (rig_bus.runner; after SIGTERM with a short timeout_s, s): the final stats out, and
        every reliable reader has every message."""
        self.flush_stats(timeout_s)

    def flush_stats(self, timeout_s: float = 5.0) -> None:
        """Publish the final counters and wait (bounded) until reliable readers have them."""
        self.publish_stats()
        # the recorder must have every message before the node goes
        runner.wait_all_acked((self._pub_tau, self._pub_state, self._pub_stats, self._pub_diag), timeout_s)


def main(args: list[str] | None = None) -> int:
    """Entry point: ros2 run impedance_controller impedance_controller [--ros-args ...] (rig_bus.runner)."""
    return runner.main(ImpedanceControllerNode, NODE_NAME, args, spec=P.SPEC, summary=__doc__.splitlines()[0],
                       examples=P.HELP_EXAMPLES)


if __name__ == "__main__":
    sys.exit(main())
