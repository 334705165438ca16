"""rig_sim node: a thin ROS wrapper around `rig_sim.rig.Rig`.

lockstep (default, docs/architecture.md): the node owns simulated time. For each sample k it
publishes /clock = t_k, then pots, joystick, clipped flag and truth, all stamped t_k; then it
waits (rig_bus.fastpath.spinner: the executor's work without its wait-set rebuild) until a
/rig/torque_cmd arrives (the first one after publishing answers sample k),
publishing the same messages again every lockstep.resend_s of wall time, and giving up after
lockstep.timeout_s (a missed command: the D/A holds). The command goes to the core (validated:
NaN, inf or a wrong length is refused, counted and logged, and counts as a miss); then
/clock = t_{k+1} goes out (before the physics, so that trajectory_virtual computes x0(t_{k+1})
meanwhile: its value does not depend on the physics) and the physics advances to t_{k+1} in the
node's loop, never on timers, so the data do not depend on wall time. After watchdog_cycles
misses in a row the D/A goes to zero (logged), and the next good command resumes.

realtime (the converter clock, docs/architecture.md "Realtime"): once started, the rig waits
(bounded by start.timeout_s) until the controller's /rig/torque_cmd publisher is matched and that
node reads the pots, and until the nodes named in start.wait_for_readers /
start.wait_for_recorders read its topics; then t_0 = the wall clock (ROS system time) now, published
once on the latched /rig/run_start. Sample k is taken at the absolute instant t_k = t_0 + k T
(integer ns; a loop that sleeps to each instant on the monotonic clock, never an rclpy timer), and
every channel of sample k carries the stamp t_k exactly. At t_k the command answering sample k-1
(the one stamped t_{k-1}) goes to the core and sample k goes out; the physics of the cycle after it
then runs at once (Rig.run_ahead: with a delay of at least one cycle no command acts inside its
sample's cycle), so the next sample is out at its instant, not a cycle's physics after it. A
wake-up at or after t_{k+1} is an overrun: it is counted with its lateness, the instants already
passed are skipped (the physics runs over them with the D/A held; no sample, so no command is
due: counted as instants_skipped, not as misses) and the rig serves the latest passed instant, on
the grid; there is never a burst of catch-up samples. No /clock.

Start: the ~/start service (std_srvs/Trigger) or autostart. Stop: after duration_s of simulated
time (0 = never), then exit 0 when exit_when_done. Otherwise the node stays up, and in lockstep the
~/reset service (std_srvs/Trigger) puts it back to its initial state for another run: a fresh core
(arm at rest, barrier mount, converters, the D/A and its watchdog), t = 0 (the next run's /clock starts
there again), its counters at zero, not started (the next run on ~/start, or at once with autostart).
Refused, with the reason, while a run is on, and in realtime. Counters of messages published per topic,
commands received/refused/missed and watchdog trips go out as JSON on /rig_sim/stats every
second of wall time and at shutdown (also logged at shutdown), the same counters as a
diagnostic_msgs/DiagnosticArray on /diagnostics (rig_bus.diagnostics). With `markers` (default on),
each sample also goes out drawn: /rig/markers (rig_sim.markers; docs/watching.md), while the topic
has a reader.

Parameters: every key of config/rig_sim.yaml (dotted names), declared with a description
giving the unit and its range; they are fixed for a run (changes are refused with a reason).
realtime_priority > 0 asks for SCHED_FIFO for every thread of the process (rig_sim.priority); what is granted is logged.
"""
from __future__ import annotations

import sys
import time
from typing import Any, Callable

import numpy as np

import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped, WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rig_bus import diagnostics, fastpath, runner, topics, trace
from rig_bus.qos import LATCHED_QOS, NO_EVENTS, QOS
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray, String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from . import config as rig_config
from . import conversions as conv
from .config import NODE_NAME, RigConfig
from .converters import DomainError
from .markers import RigMarkers
from .mechanism import C_CALLBACK_MODULE
from .priority import ask_priority
from .rig import Rig

FLUSH_TIMEOUT_S = 10.0  # wall time the rig waits, when done, for readers to acknowledge everything
INTERRUPT_FLUSH_S = 3.0  # wall time, on SIGINT/SIGTERM, for readers to acknowledge what was sent
STATS_QOS = RUN_START_QOS = LATCHED_QOS  # a reader that joins late still gets the last stats and the run's start
# The last 2 ms (at most T/4) before an instant are slept, not spun: no callback overshoots it.
SPIN_MARGIN_NS = 2_000_000
ERR_BIN_NS, ERR_BINS = 10_000, 10_000  # sample-instant error histogram: 10 us bins up to 100 ms (then one bin)
OVERRUN_LOG_MAX = 100  # overruns kept one by one in the stats (instant, lateness, instants skipped)
START_LOG_PERIOD_S = 2.0  # how often the start wait says what it still waits for
CLOCK, POTS, JOY, CLIPPED = topics.CLOCK, topics.JOINT_POTS, topics.JOYSTICK, topics.JOYSTICK_CLIPPED
T_JOINTS, T_TIP, T_CONTACT = topics.TRUTH_JOINTS, topics.TRUTH_TIP, topics.TRUTH_CONTACT_FORCE
T_BARRIER = topics.TRUTH_BARRIER
TORQUE, STATS, RUN_START = topics.TORQUE_CMD, topics.RIG_STATS, topics.RUN_START
MARKERS, DIAG = topics.RIG_MARKERS, topics.DIAGNOSTICS
# /diagnostics levels from the stats' counters (rig_bus.diagnostics): a trip in force is an error
DIAG_WARN = ("commands_missed", "commands_late", "commands_refused", "watchdog_trips", "overruns", "instants_skipped")
DIAG_ERROR = ("watchdog_tripped",)
# a signal landing in pymunk's collision callback is raised after the cycle (_apply: raise_pending_interrupt)
runner.register_c_callback_module(C_CALLBACK_MODULE)


class RigNode(runner.LogsRefusals, Node):
    """The rig node. Build, then `run(executor)` (lockstep loop) or spin (realtime)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        flat = runner.declare_parameters(self, rig_config.SPEC, RigConfig.default().to_dict(),
                                         str(RigConfig.default_yaml_path()))
        self.cfg = RigConfig.from_dict(flat)  # ValueError naming the parameter on bad values
        self.add_on_set_parameters_callback(self._refuse_changes)

        self.rig = Rig(self.cfg)
        self._pubs = {
            POTS: self.create_publisher(JointState, POTS, QOS, event_callbacks=NO_EVENTS),
            JOY: self.create_publisher(WrenchStamped, JOY, QOS, event_callbacks=NO_EVENTS),
            CLIPPED: self.create_publisher(Bool, CLIPPED, QOS, event_callbacks=NO_EVENTS),
            T_JOINTS: self.create_publisher(JointState, T_JOINTS, QOS, event_callbacks=NO_EVENTS),
            T_TIP: self.create_publisher(PointStamped, T_TIP, QOS, event_callbacks=NO_EVENTS),
            T_CONTACT: self.create_publisher(WrenchStamped, T_CONTACT, QOS, event_callbacks=NO_EVENTS),
        }
        if self.cfg.barrier.mounted:  # only then does the barrier move (a rigid run's topics stay as they are)
            self._pubs[T_BARRIER] = self.create_publisher(PointStamped, T_BARRIER, QOS, event_callbacks=NO_EVENTS)
        self.lockstep = self.cfg.mode == "lockstep"
        if self.lockstep:
            self._pubs[CLOCK] = self.create_publisher(Clock, CLOCK, QOS, event_callbacks=NO_EVENTS)
            self._run_start_pub = None
        else:
            self._run_start_pub = self.create_publisher(Time, RUN_START, RUN_START_QOS)
        # markers: the truth drawn (markers.py); built once, only the points change per sample
        self._markers = RigMarkers(self.cfg) if self.cfg.markers else None
        if self._markers is not None:
            self._pubs[MARKERS] = self.create_publisher(MarkerArray, MARKERS, QOS, event_callbacks=NO_EVENTS)
        self._stats_pub = self.create_publisher(String, STATS, STATS_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, DIAG, QOS, event_callbacks=NO_EVENTS)
        self._zero_counters()
        self.run_number = 1  # the run the counters are of: 1, then one more per ~/reset
        if not self.lockstep:
            self.counters["commands_before_start"] = 0
        self._inbox: list[list[float]] = []
        # realtime: the converter clock (t_0 on both clocks, ns) and its statistics
        self._t0_ns: int | None = None  # wall (ROS system) time of t_0; the stamps are t_0 + rig.t_ns
        self._m0_ns = 0  # monotonic time of t_0: the schedule, immune to wall-clock steps
        # per published sample, (wall instant of the pots - t_k) in a histogram: its percentiles cost
        # the same at any run length (the stats go out from inside the schedule)
        self._err_hist = np.zeros(ERR_BINS + 1, dtype=np.int64)
        self._err_max_ns = 0
        self.rt_stats: dict[str, Any] = {"overruns": 0, "overrun_lateness_last_s": 0.0,
                                         "overrun_lateness_max_s": 0.0, "instants_skipped": 0,
                                         "start_wait_s": 0.0, "start_missing": [], "overrun_log": []}
        # Test hook: called with k after sample k is published (e.g. to inject a stall into the cycle).
        self.cycle_hook: Callable[[int], None] | None = None
        self.priority_granted = ask_priority(self.cfg.realtime_priority, self.get_logger())
        # HOGAN_TRACE_DIR: the per-cycle trace (rig_bus.trace); None (off): one test per step
        self._trace = trace.open_trace(NODE_NAME) if not self.lockstep else None
        on_torque = self._on_torque if self._trace is None else self._on_torque_traced
        self._sub = self.create_subscription(Float64MultiArray, TORQUE, on_torque, QOS)
        self.create_service(Trigger, "~/start", self._on_start)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.create_timer(1.0, self.publish_stats)
        self.started = self.cfg.autostart
        self._waiter: fastpath.Spinner | fastpath.StockSpinner | None = None  # the loop's (run_lockstep, run_realtime)
        self.done = False
        self._stop_requested = False  # request_stop: another thread ends the realtime loop (hogan-composed)
        self._duration_ns = int(round(self.cfg.duration_s * 1e9))
        self.get_logger().info(
            f"rig_sim ready: mode={self.cfg.mode}, T={self.cfg.timing.cycle_s * 1e3:g} ms, delay="
            f"{self.cfg.timing.delay_s * 1e3:g} ms, {self.cfg.physics.substeps} physics steps/cycle, "
            f"duration={self.cfg.duration_s:g} s, {'autostart' if self.started else 'waiting for ~/start'}")

    def _zero_counters(self) -> None:
        """The run's counters at zero (construction and ~/reset)."""
        self.counts: dict[str, int] = {t: 0 for t in self._pubs}
        self.counters = {"commands_received": 0, "commands_refused": 0, "commands_missed": 0, "commands_late": 0,
                         "watchdog_trips": 0, "resends": 0, "cycles": 0}

    # ---- callbacks ---------------------------------------------------------------------
    def _refuse_changes(self, params: list) -> SetParametersResult:
        fixed = set(rig_config.SPEC.fixed())
        names = [p.name for p in params if p.name in fixed]
        if names:
            return SetParametersResult(successful=False, reason=(
                f"rig_sim parameters are fixed for a run (physics, interface, timing): {names}; "
                "restart the node with new values"))
        return SetParametersResult(successful=True)

    def _on_torque(self, msg: Float64MultiArray) -> None:
        self.counters["commands_received"] += 1
        tau, stamp = conv.torque_cmd(msg)
        if not self.lockstep:
            # Realtime: only the answer to the sample out now (stamped t_k) may go to the D/A; a late
            # answer to an older sample would mix two samples' cycles. None before the start.
            if self._t0_ns is None:
                self.counters["commands_before_start"] += 1  # e.g. a controller's zero torque while it waits
                return
            if stamp is not None and stamp != self._t0_ns + self.rig.sample_ns:
                self.counters["commands_late"] += 1
                return
            self._inbox[:] = [tau]
            return
        if stamp is not None and stamp != self.rig.t_ns:
            # The answer to a sample the rig has given up on (or a resend's duplicate):
            # taking it would shift every later command by one sample.
            self.counters["commands_late"] += 1
            self.get_logger().warn(f"dropped a command for sample t={stamp * 1e-9:.3f} s while at "
                                   f"t={self.rig.t:.3f} s", throttle_duration_sec=1.0)
            return
        self._inbox.append(tau)

    def _on_torque_traced(self, msg: Float64MultiArray, info: dict[str, Any]) -> None:
        """_on_torque, the command's sample and its DDS reception in the trace first."""
        _, stamp = conv.torque_cmd(msg)
        self._trace.event("rig_cmd_rx", -1 if stamp is None else stamp,
                          self._trace.wall_to_mono(info["received_timestamp"]))
        self._on_torque(msg)

    def _on_start(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success = not self.done
        response.message = "already started" if self.started else ("done" if self.done else "started")
        self.started = True
        return response

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """Lockstep, between runs: the rig as the node built it (see the module's docstring)."""
        if not self.lockstep:
            # realtime t_0 is the wall clock and the controller's stream restart keys on stamps going back:
            # a second realtime run on one graph would pair with the first's history
            response.success, response.message = False, "refused: reset is lockstep only; restart the realtime rig"
        elif self.started and not self.done:
            response.success = False
            response.message = (f"refused: a run is on (t = {self.rig.t:.3f} s of duration_s = "
                                f"{self.cfg.duration_s:g} s); reset once it has ended")
        else:
            self.rig = Rig(self.cfg)
            self._zero_counters()
            self.run_number += 1
            self._inbox.clear()
            self.done = False
            self.started = self.cfg.autostart
            response.success = True
            response.message = "reset: t = 0, at rest; " + ("starting" if self.started else "waiting for ~/start")
            self.get_logger().info(response.message)
        return response

    # ---- publishing ----------------------------------------------------------------------
    def _publish(self, topic: str, msg: Any) -> None:
        self._pubs[topic].publish(msg)
        self.counts[topic] += 1

    def _publish_sample(self, target_mono_ns: int | None = None, clock: bool = True) -> None:
        """Sample k on every channel, one stamp: t_k (lockstep, after /clock = t_k unless clock is
        False: it went out already), t_0 + t_k (realtime)."""
        s = self.rig.sample()
        if self.lockstep:
            st = conv.stamp(s.t_ns)
            if clock:
                self._publish(CLOCK, conv.clock(s.t_ns))
        else:
            st = conv.stamp(self._t0_ns + s.t_ns)
            if target_mono_ns is not None:
                err = max(0, time.monotonic_ns() - target_mono_ns)
                self._err_hist[min(err // ERR_BIN_NS, ERR_BINS)] += 1
                self._err_max_ns = max(self._err_max_ns, err)
        if self._trace is not None and target_mono_ns is not None:
            self._trace.event("rig_pub", self._t0_ns + s.t_ns, target_mono_ns)
        self._publish(POTS, conv.joint_pots(s, st))
        self._publish(JOY, conv.joystick(s, st))
        self._publish(CLIPPED, conv.clipped(s))
        tr = self.rig.truth()  # after what the controller waits for (the pots and the joystick) is out
        self._publish(T_JOINTS, conv.truth_joints(tr, st))
        self._publish(T_TIP, conv.truth_tip(tr, st))
        self._publish(T_CONTACT, conv.contact_force(tr, st))
        if tr.barrier_point is not None:
            self._publish(T_BARRIER, conv.truth_barrier(tr, st))
        # drawn only while someone reads them (a viewer, the recorder): the array is the dearest message
        # of the cycle (about 80 us to convert and send, 9 % of a composed lockstep cycle)
        if self._markers is not None and self._pubs[MARKERS].get_subscription_count():
            self._publish(MARKERS, self._markers.update(st, tr.q, tr.tip, s.f, tr.barrier_point))

    def stats(self) -> dict[str, Any]:
        """Messages published per topic and the command counters."""
        out = {"published": dict(self.counts), **self.counters, "t_s": self.rig.t, "run": self.run_number,
               "watchdog_tripped": self.rig.watchdog_tripped, "realtime_priority_granted": self.priority_granted}
        if not self.lockstep:
            n = int(self._err_hist.sum())
            err: dict[str, Any] = {"n": n}
            if n:
                cum = np.cumsum(self._err_hist)
                for name, q in (("p50", 0.5), ("p99", 0.99)):  # the upper edge of the bin holding it
                    err[name] = float(min(int(np.searchsorted(cum, q * n)) + 1, ERR_BINS) * ERR_BIN_NS * 1e-9)
                err["max"] = self._err_max_ns * 1e-9
            out.update(self.rt_stats, t0_ns=self._t0_ns, instant_error_s=err)
        return out

    def publish_stats(self) -> None:
        """The counters as JSON on /rig_sim/stats and, the same values, on /diagnostics."""
        st = self.stats()
        self._stats_pub.publish(conv.stats(st))
        self._diag_pub.publish(diagnostics.array(self.get_clock().now().to_msg(), diagnostics.status(
            NODE_NAME, "commands, overruns, watchdog", st, DIAG_WARN, DIAG_ERROR)))

    # ---- the core ------------------------------------------------------------------------
    def _apply(self, tau: list[float] | None, sampled: bool = True) -> None:
        """Hand the command for the current sample to the core (or none), then advance one cycle
        (sampled=False: an instant passed over by an overrun, no sample was out, no command due)."""
        if tau is not None:
            try:
                self.rig.command(tau, sample_t=self.rig.t)
            except DomainError as exc:
                self.counters["commands_refused"] += 1
                self.get_logger().warn(f"refused torque command at t={self.rig.t:.3f} s: {exc} "
                                       f"({self.counters['commands_refused']} refused so far)",
                                       throttle_duration_sec=1.0)
        missed_before = self.rig.missed_total
        self.rig.advance_cycle(sampled=sampled)
        runner.raise_pending_interrupt()  # a signal that landed in pymunk's collision callback was swallowed there
        self.counters["cycles"] += 1
        if tau is None:
            self.counters["commands_missed"] += self.rig.missed_total - missed_before
        self._log_events()

    def _settle(self, tau: list[float] | None) -> None:
        """Realtime, the cycle ran ahead: the command for its sample (or none) to the core, and its watchdog."""
        missed_before = self.rig.missed_total
        try:
            self.rig.settle(tau)
        except DomainError as exc:
            self.counters["commands_refused"] += 1
            self.get_logger().warn(f"refused torque command at t={self.rig.sample_ns * 1e-9:.3f} s: {exc} "
                                   f"({self.counters['commands_refused']} refused so far)",
                                   throttle_duration_sec=1.0)
        if tau is None:
            self.counters["commands_missed"] += self.rig.missed_total - missed_before
        self._log_events()

    def _log_events(self) -> None:
        for ev in self.rig.pop_events():
            if ev.kind == "watchdog_trip":
                self.counters["watchdog_trips"] += 1
                self.get_logger().error(f"watchdog: {ev.text}")
            elif ev.kind == "watchdog_recover":
                self.get_logger().warn(f"watchdog: {ev.text}")
            else:
                self.get_logger().warn(ev.text, throttle_duration_sec=1.0)

    def _finished(self) -> bool:
        return self._duration_ns > 0 and self.rig.t_ns >= self._duration_ns

    def _finish(self) -> None:
        self.done = True
        self.publish_stats()
        self.flush()
        self.get_logger().info(f"done at t={self.rig.t:.3f} s: {conv.stats(self.stats()).data}")
        if self._waiter is not None:  # wake-ups of the loop (benchmarks/bench_graph.py)
            self.get_logger().info(f"{self.cfg.mode} waiter: {self._waiter.counts}")

    def flush(self, timeout_s: float = FLUSH_TIMEOUT_S) -> bool:
        """Wait (bounded) until every reliable reader has acknowledged every message."""
        ok = runner.wait_all_acked([*self._pubs.values(), self._stats_pub, self._diag_pub], timeout_s)
        if not ok:
            self.get_logger().warn(f"not every reader acknowledged every message within {timeout_s:.0f} s")
        return ok

    # ---- lockstep ------------------------------------------------------------------------
    def run(self, ex: SingleThreadedExecutor) -> None:
        """The run of the configured mode (rig_bus.runner calls it): `run_lockstep` or `run_realtime`. In
        lockstep without exit_when_done, a ~/reset after the end starts over (returns on shutdown)."""
        if not self.lockstep:
            self.run_realtime(ex)
            return
        ctx = self.context
        while True:
            self.run_lockstep(ex)
            if not self.done or self.cfg.exit_when_done:
                return
            while rclpy.ok(context=ctx) and self.done:  # served until ~/reset (or shutdown)
                ex.spin_once(timeout_sec=0.05)
            if not rclpy.ok(context=ctx):
                return

    @property
    def exit_requested(self) -> bool:
        """The run is done and the node exits when done (rig_bus.runner ends the process)."""
        return self.done and self.cfg.exit_when_done

    def flush_at_exit(self, timeout_s: float = INTERRUPT_FLUSH_S) -> None:
        """At shutdown (rig_bus.runner; after SIGTERM with a short timeout_s, s): the last stats out;
        interrupted, the readers get what was sent (a finished run has flushed already)."""
        self.publish_stats()
        if not self.done:
            self.flush(timeout_s)

    def request_stop(self) -> None:
        """End the realtime loop (and its start waits) within a cycle, from another thread: as a shutdown,
        but with the context still up for the flush (hogan-composed, when a node of its other thread fails)."""
        self._stop_requested = True

    def _going(self) -> bool:
        return rclpy.ok(context=self.context) and not self._stop_requested

    def _spin_until_started(self, ex: SingleThreadedExecutor) -> None:
        """Serve callbacks until ~/start (or autostart), shutdown or request_stop."""
        while self._going() and not self.started:
            ex.spin_once(timeout_sec=0.05)

    def _wait_for_controller(self, ex: SingleThreadedExecutor) -> None:
        """Lockstep: wait (at most lockstep.start_wait_s) for a /rig/torque_cmd publisher, and say how many came."""
        ctx = self.context
        t0 = time.monotonic()
        while rclpy.ok(context=ctx) and self._sub.get_publisher_count() == 0 \
                and time.monotonic() - t0 < self.cfg.lockstep.start_wait_s:
            ex.spin_once(timeout_sec=0.02)
        self.get_logger().info(f"start: lockstep, {self._sub.get_publisher_count()} publisher(s) on {TORQUE}")

    def run_lockstep(self, ex: SingleThreadedExecutor) -> None:
        """The lockstep loop (returns when done or on shutdown): per sample, publish it, wait for its
        command, then step the rig one cycle."""
        ctx = self.context
        self._spin_until_started(ex)
        self._wait_for_controller(ex)
        if self.cfg.start.readers or self.cfg.start.recorders:
            self._wait_for_start(ex)  # a recorder started first gets sample 0 of every topic
        # Warm-up: the first round trips of a fresh graph are slow (every node's first callbacks,
        # endpoints still matching; measured under load: 64 and 140 ms for samples 0 and 1). Until
        # one answer has come within timeout_s (and at most start_wait_s after the start) a sample
        # is waited for without a timeout: a cold start is not a missed command.
        t_start, warm = time.monotonic(), False
        waiter = self._waiter = fastpath.spinner(ex)  # the executor's nodes' work, without its wait-set rebuild
        clock_out = False  # /clock = t_k has gone out already (before the physics of the last cycle)
        while rclpy.ok(context=ctx):
            if self._finished():
                self._finish()
                return
            self._inbox.clear()
            self._publish_sample(clock=not clock_out)
            warm = self._await_command(waiter, t_start, warm)
            if not rclpy.ok(context=ctx):
                return
            clock_out = self._step_lockstep()

    def _await_command(self, waiter: fastpath.Spinner | fastpath.StockSpinner, t_start: float, warm: bool) -> bool:
        """Wait for the command answering the sample just published, resending it every lockstep.resend_s;
        once warm, give up after lockstep.timeout_s (the D/A holds). Returns whether the loop is warm now."""
        ctx = self.context
        ls = self.cfg.lockstep
        t_pub = t_last = time.monotonic()
        while rclpy.ok(context=ctx) and not self._inbox:
            now = time.monotonic()
            if not warm and now - t_start >= ls.start_wait_s:
                warm = True
            if warm and now - t_pub >= ls.timeout_s:
                self.get_logger().warn(f"no torque command for t={self.rig.t:.3f} s within "
                                       f"{ls.timeout_s:g} s: holding the D/A", throttle_duration_sec=1.0)
                break
            if now - t_last >= ls.resend_s:
                self._publish_sample()
                self.counters["resends"] += 1
                t_last = now
            waiter.spin_once(min(0.05, ls.resend_s), self._has_command)
        return warm or bool(self._inbox and time.monotonic() - t_pub < ls.timeout_s)

    def _has_command(self) -> bool:
        return bool(self._inbox)

    def _step_lockstep(self) -> bool:
        """/clock = t_{k+1}, then the command (or none) to the core and the physics to t_{k+1}; returns
        whether /clock went out (not past the end: no /clock without its sample)."""
        # /clock = t_{k+1} before the physics of this cycle, not after it: its value does not
        # depend on the physics, and trajectory_virtual answers it with x0(t_{k+1}) while the
        # physics runs (one DDS hop off the critical path; every message, stamp and the rig's
        # own publishing order are unchanged).
        t_next = self.rig.t_ns + self.cfg.cycle_ns
        clock_out = not (self._duration_ns > 0 and t_next >= self._duration_ns)
        if clock_out:
            self._publish(CLOCK, conv.clock(t_next))
        self._apply(self._inbox.pop(0) if self._inbox else None)
        if self.rig.t_ns != t_next:  # the promise /clock made; a bug if broken
            raise RuntimeError(f"rig at t={self.rig.t_ns} ns after a cycle, /clock said {t_next} ns")
        return clock_out

    # ---- realtime ------------------------------------------------------------------------
    def _start_missing(self) -> list[str]:
        """What the start still waits for (empty: go). Realtime: the controller, then the named readers
        (each reading the pots and /rig/run_start) and recorders. Lockstep: the named readers (each
        reading /clock or the pots: what drives it) and recorders; its controller is waited for by
        run_lockstep (lockstep.start_wait_s) and its first answers by the warm-up."""
        missing = []
        if not self.lockstep:
            ctl = {i.node_name for i in self.get_publishers_info_by_topic(TORQUE)}
            if self._sub.get_publisher_count() == 0 or not ctl:
                missing.append(f"a {TORQUE} publisher (the controller)")
            readers = {i.node_name for i in self.get_subscriptions_info_by_topic(POTS)}
            missing += [f"{n} reading {POTS}" for n in sorted(ctl - readers)]
        for name in self.cfg.start.readers:
            if self.lockstep:
                if not any(name in {i.node_name for i in self.get_subscriptions_info_by_topic(t)}
                           for t in (CLOCK, POTS)):
                    missing.append(f"{name} reading {CLOCK} or {POTS}")
                continue
            for topic in (POTS, RUN_START):
                if name not in {i.node_name for i in self.get_subscriptions_info_by_topic(topic)}:
                    missing.append(f"{name} reading {topic}")
        if self.cfg.start.recorders:
            for topic, _types in self.get_topic_names_and_types():
                if not self.get_publishers_info_by_topic(topic):
                    continue
                readers = {i.node_name for i in self.get_subscriptions_info_by_topic(topic)}
                missing += [f"{n} reading {topic}" for n in self.cfg.start.recorders if n not in readers]
        return missing

    def _wait_for_start(self, ex: SingleThreadedExecutor) -> None:
        """Bounded wait (start.timeout_s) for what `_start_missing` names."""
        t0 = time.monotonic()
        next_log = t0
        missing = self._start_missing()
        if missing:
            self.get_logger().info(f"start: waiting up to {self.cfg.start.timeout_s:g} s for: {', '.join(missing)}")
            next_log = t0 + START_LOG_PERIOD_S
        while missing and self._going():
            now = time.monotonic()
            if now - t0 >= self.cfg.start.timeout_s:
                self.get_logger().warn(f"start: after {self.cfg.start.timeout_s:g} s still no {', '.join(missing)}; "
                                       "starting anyway")
                break
            if now >= next_log:
                self.get_logger().info(f"start: still waiting for: {', '.join(missing)}")
                next_log = now + START_LOG_PERIOD_S
            ex.spin_once(timeout_sec=0.05)
            missing = self._start_missing()
        self.rt_stats["start_wait_s"] = time.monotonic() - t0
        self.rt_stats["start_missing"] = missing

    def _sleep_until(self, ex: fastpath.Spinner | fastpath.StockSpinner, target_mono_ns: int) -> None:
        """Serve callbacks until a margin before the instant, then sleep to it exactly; at least one
        executor pass per cycle (stats timer, services), however short the cycle. `ex`: the loop's
        rig_bus.fastpath spinner (the executor's work without its wait-set rebuild per wake-up)."""
        margin = min(SPIN_MARGIN_NS, self.cfg.cycle_ns // 4)
        spun = False
        while True:
            left = target_mono_ns - time.monotonic_ns()
            if left <= 0:
                break
            if left > margin:
                ex.spin_once((left - margin) * 1e-9)
                spun = True
            else:
                time.sleep(left * 1e-9)
        if not spun:
            ex.spin_once(0.0)

    def _take_commands(self) -> None:
        """Take every command already delivered, now (the executor may not have got to them yet)."""
        fastpath.take(self._sub)

    def run_realtime(self, ex: SingleThreadedExecutor) -> None:
        """The converter clock: sample k at t_0 + k T exactly (returns when done or on shutdown)."""
        self._spin_until_started(ex)
        if not self._going():
            return
        self._wait_for_start(ex)
        if not self._going():
            return
        period = self.cfg.cycle_ns
        waiter = self._waiter = fastpath.spinner(ex)
        self._start_clock()
        k = 0  # index of the instant served last (= rig.k)
        self._publish_sample(self._m0_ns)
        self._run_ahead()
        while self._going():
            if self.cycle_hook is not None:
                self.cycle_hook(k)
            target = self._m0_ns + (k + 1) * period
            self._sleep_until(waiter, target)
            if self._trace is not None:
                self._trace.event("rig_wake", self._t0_ns + (k + 1) * period, target)
            skip = self._count_overrun(k, time.monotonic_ns() - target)
            self._serve_instant(skip)
            k = self.rig.k
            if self._finished():
                self._finish()
                return
            self._publish_sample(self._m0_ns + k * period)
            self._run_ahead()

    def _run_ahead(self) -> None:
        """The physics of the cycle after the sample just out, now (Rig.run_ahead: with a delay of at least
        one cycle its command cannot act inside it), so that the next sample goes out at its instant,
        not a cycle's physics after it. A delay under one cycle: the physics runs after the command."""
        if not self.rig.can_run_ahead:
            return
        self.rig.run_ahead()
        runner.raise_pending_interrupt()  # a signal that landed in pymunk's collision callback was swallowed there
        self.counters["cycles"] += 1

    def _start_clock(self) -> None:
        """t_0 now on both clocks, published on the latched /rig/run_start."""
        self._m0_ns, self._t0_ns = time.monotonic_ns(), time.time_ns()  # time_ns: the ROS system clock
        self._inbox.clear()
        self._run_start_pub.publish(conv.stamp(self._t0_ns))
        if self._trace is not None:
            self._trace.meta.update(t0_ns=self._t0_ns, m0_ns=self._m0_ns, cycle_ns=self.cfg.cycle_ns,
                                    delay_ns=self.cfg.delay_ns)
        self.get_logger().info(f"start: realtime, t_0 = {self._t0_ns} ns (wall), T = {self.cfg.cycle_ns} ns, "
                               f"SCHED_FIFO {self.priority_granted or 'not in use'}")

    def _count_overrun(self, k: int, late_ns: int) -> int:
        """The instants after t_{k+1} that have passed as well, woken late_ns after t_{k+1}; an overrun
        (any) is counted, kept in the overrun log and logged."""
        period = self.cfg.cycle_ns
        skip = late_ns // period
        if skip:
            self.rt_stats["overruns"] += 1
            self.rt_stats["overrun_lateness_last_s"] = late_ns * 1e-9
            self.rt_stats["overrun_lateness_max_s"] = max(self.rt_stats["overrun_lateness_max_s"], late_ns * 1e-9)
            self.rt_stats["instants_skipped"] += int(skip)
            if len(self.rt_stats["overrun_log"]) < OVERRUN_LOG_MAX:
                self.rt_stats["overrun_log"].append({"instant_k": k + 1, "lateness_s": late_ns * 1e-9,
                                                     "skipped": int(skip)})
            self.get_logger().warn(f"overrun: instant t={(k + 1) * period * 1e-9:.3f} s served "
                                   f"{late_ns * 1e-6:.1f} ms late; {skip} instant(s) skipped, back on the grid",
                                   throttle_duration_sec=1.0)
        return skip

    def _serve_instant(self, skip: int) -> None:
        """The answer to sample k (stamped t_k, or none) to the core and the physics to the next instant,
        then over the `skip` instants passed (D/A held, no sample), not past the end."""
        self._take_commands()
        tau = self._inbox[-1] if self._inbox else None  # the answer to sample k (stamped t_k)
        self._inbox.clear()
        if self._trace is not None:
            t_k = self.rig.sample_ns
            if tau is None:
                self._trace.event("rig_miss", self._t0_ns + t_k)
            else:
                self._trace.event("rig_da", self._t0_ns + t_k, self._m0_ns + t_k + self.cfg.delay_ns)
        if self.rig.sample_ns != self.rig.t_ns:  # the cycle ran ahead: the command and the watchdog only
            self._settle(tau)
        else:
            self._apply(tau)
        for _ in range(skip):  # the instants passed over: physics on, D/A held, no sample
            if self._finished():
                break
            if self._trace is not None:
                self._trace.event("rig_skip", self._t0_ns + self.rig.t_ns)
            self._apply(None, sampled=False)


def main(args: list[str] | None = None) -> int:
    """Console script `rig_sim` (rig_bus.runner; the lockstep or realtime loop is `RigNode.run`)."""
    return runner.main(RigNode, NODE_NAME, args, spec=rig_config.SPEC, summary=__doc__.splitlines()[0],
                       examples=rig_config.HELP_EXAMPLES)


if __name__ == "__main__":
    sys.exit(main())
