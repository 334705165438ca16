"""rig_sim node: a thin ROS wrapper around `rig_sim.rig.Rig`.

lockstep (default, docs/architecture.md): the node owns simulated time. For each sample k it
publishes /clock = t_k, then pots, joystick, clipped flag and truth, all stamped t_k; then it
spins until a /rig/torque_cmd arrives (the first one after publishing answers sample k),
publishing the same messages again every lockstep.resend_s of wall time, and giving up after
lockstep.timeout_s (a missed command: the D/A holds). The command goes to the core (validated:
NaN, inf or a wrong length is refused, counted and logged, and counts as a miss); then the
physics advances to t_{k+1} in the node's loop, never on timers, so the data do not depend on
wall time. After watchdog_cycles misses in a row the D/A goes to zero (logged), and the next
good command resumes.

realtime: a wall timer at 1/T advances the physics one cycle with the newest command (for the
last sample) and publishes the next sample stamped with the wall clock; no /clock.

Start: the ~/start service (std_srvs/Trigger) or autostart. Stop: after duration_s of simulated
time (0 = never), then exit 0 when exit_when_done. Counters of messages published per topic,
commands received/refused/missed and watchdog trips go out as JSON on /rig_sim/stats every
second of wall time and at shutdown (also logged at shutdown).

Parameters: every key of config/rig_sim.yaml (dotted names), declared with a description
giving the unit and its range; they are fixed for a run (changes are refused with a reason).
"""
from __future__ import annotations

import math
import signal
import sys
import time
from typing import Any

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from geometry_msgs.msg import PointStamped, WrenchStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64MultiArray, String
from std_srvs.srv import Trigger

from . import conversions as conv
from .config import NODE_NAME, RigConfig
from .interface import DomainError
from .rig import Rig

# No default QoS-event handlers on the data publishers: each adds to every executor wait
# (about a third of a lockstep cycle, benchmarks/bench_graph.py); subscriptions keep
# theirs, so an incompatible QoS is still reported.
NO_EVENTS = PublisherEventCallbacks(use_default_callbacks=False)
# Deep history: a recorder that falls behind (lockstep runs faster than real time) still
# gets every sample as long as it is less than 1000 messages behind on a topic.
QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1000)
FLUSH_TIMEOUT_S = 10.0  # wall time the rig waits, when done, for readers to acknowledge everything
STATS_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
CLOCK, POTS, JOY, CLIPPED = "/clock", "/rig/joint_pots", "/rig/joystick", "/rig/joystick_clipped"
T_JOINTS, T_TIP, T_CONTACT = "/rig/truth/joints", "/rig/truth/tip", "/rig/truth/contact_force"
TORQUE, STATS = "/rig/torque_cmd", "/rig_sim/stats"


def _descriptor(name: str, value: Any, meta: dict[str, Any]) -> ParameterDescriptor:
    d = ParameterDescriptor(description=meta.get("desc", ""), read_only=False)
    lo, hi = meta.get("lo"), meta.get("hi")
    if isinstance(value, bool) or lo is None or hi is None:
        return d
    if isinstance(value, int):
        d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(min(hi, 2**62)), step=1)]
    elif isinstance(value, float) and math.isfinite(hi):
        d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
    return d


class RigNode(Node):
    """The rig node. Build, then `run(executor)` (lockstep loop) or spin (realtime)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        defaults = RigConfig.default()
        meta = RigConfig.describe()
        for name, value in defaults.to_dict().items():
            self.declare_parameter(name, value, _descriptor(name, value, meta[name]))
        # rclpy silently ignores overrides of undeclared names: a typo would run on the default.
        unknown = sorted(set(self._parameter_overrides) - set(self._parameters))
        if unknown:
            raise ValueError(f"unknown parameter(s) {unknown}; this node has {sorted(defaults.to_dict())}")
        flat = {name: self.get_parameter(name).value for name in defaults.to_dict()}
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
        self.lockstep = self.cfg.mode == "lockstep"
        if self.lockstep:
            self._pubs[CLOCK] = self.create_publisher(Clock, CLOCK, QOS, event_callbacks=NO_EVENTS)
        self._stats_pub = self.create_publisher(String, STATS, STATS_QOS)
        self.counts: dict[str, int] = {t: 0 for t in self._pubs}
        self.counters = {"commands_received": 0, "commands_refused": 0, "commands_missed": 0, "commands_late": 0,
                         "watchdog_trips": 0, "resends": 0, "cycles": 0}
        self._inbox: list[list[float]] = []
        self._sub = self.create_subscription(Float64MultiArray, TORQUE, self._on_torque, QOS)
        self.create_service(Trigger, "~/start", self._on_start)
        self.create_timer(1.0, self.publish_stats)
        self.started = self.cfg.autostart
        self.done = False
        self._duration_ns = int(round(self.cfg.duration_s * 1e9))
        if not self.lockstep:
            self._rt_first = True
            self._rt_timer = self.create_timer(self.cfg.timing.cycle_s, self._realtime_tick)
        self.get_logger().info(
            f"rig_sim ready: mode={self.cfg.mode}, T={self.cfg.timing.cycle_s * 1e3:g} ms, delay="
            f"{self.cfg.timing.delay_s * 1e3:g} ms, {self.cfg.physics.substeps} physics steps/cycle, "
            f"duration={self.cfg.duration_s:g} s, {'autostart' if self.started else 'waiting for ~/start'}")

    # ---- callbacks ---------------------------------------------------------------------
    def _refuse_changes(self, params: list) -> SetParametersResult:
        names = [p.name for p in params if p.name != "use_sim_time"]
        if names:
            return SetParametersResult(successful=False, reason=(
                f"rig_sim parameters are fixed for a run (physics, interface, timing): {names}; "
                "restart the node with new values"))
        return SetParametersResult(successful=True)

    def _on_torque(self, msg: Float64MultiArray) -> None:
        self.counters["commands_received"] += 1
        tau, stamp = conv.torque_cmd(msg)
        if self.lockstep and stamp is not None and stamp != self.rig.t_ns:
            # The answer to a sample the rig has given up on (or a resend's duplicate):
            # taking it would shift every later command by one sample.
            self.counters["commands_late"] += 1
            self.get_logger().warn(f"dropped a command for sample t={stamp * 1e-9:.3f} s while at "
                                   f"t={self.rig.t:.3f} s", throttle_duration_sec=1.0)
            return
        if self.lockstep:
            self._inbox.append(tau)
        else:
            self._inbox[:] = [tau]  # realtime: only the newest command counts (and none piles up before start)

    def _on_start(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        response.success = not self.done
        response.message = "already started" if self.started else ("done" if self.done else "started")
        self.started = True
        return response

    # ---- publishing ----------------------------------------------------------------------
    def _publish(self, topic: str, msg: Any) -> None:
        self._pubs[topic].publish(msg)
        self.counts[topic] += 1

    def _publish_sample(self, t_ns_stamp: int | None = None) -> None:
        s, tr = self.rig.sample(), self.rig.truth()
        if self.lockstep:
            st = conv.stamp(s.t_ns)
            self._publish(CLOCK, conv.clock(s.t_ns))
        else:
            st = self.get_clock().now().to_msg() if t_ns_stamp is None else conv.stamp(t_ns_stamp)
        self._publish(POTS, conv.joint_pots(s, st))
        self._publish(JOY, conv.joystick(s, st))
        self._publish(CLIPPED, conv.clipped(s))
        self._publish(T_JOINTS, conv.truth_joints(tr, st))
        self._publish(T_TIP, conv.truth_tip(tr, st))
        self._publish(T_CONTACT, conv.contact_force(tr, st))

    def stats(self) -> dict[str, Any]:
        """Messages published per topic and the command counters."""
        return {"published": dict(self.counts), **self.counters, "t_s": self.rig.t,
                "watchdog_tripped": self.rig.watchdog_tripped}

    def publish_stats(self) -> None:
        self._stats_pub.publish(conv.stats(self.stats()))

    # ---- the core ------------------------------------------------------------------------
    def _apply(self, tau: list[float] | None) -> None:
        """Hand the command for the current sample to the core (or none), then advance one cycle."""
        if tau is not None:
            try:
                self.rig.command(tau, sample_t=self.rig.t)
            except DomainError as exc:
                self.counters["commands_refused"] += 1
                self.get_logger().warn(f"refused torque command at t={self.rig.t:.3f} s: {exc} "
                                       f"({self.counters['commands_refused']} refused so far)",
                                       throttle_duration_sec=1.0)
        missed_before = self.rig.missed_total
        self.rig.advance_cycle()
        self.counters["cycles"] += 1
        if tau is None:
            self.counters["commands_missed"] += self.rig.missed_total - missed_before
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

    def flush(self, timeout_s: float = FLUSH_TIMEOUT_S) -> bool:
        """Wait (bounded) until every reliable reader has acknowledged every message."""
        deadline = time.monotonic() + timeout_s
        ok = True
        for pub in [*self._pubs.values(), self._stats_pub]:
            left = max(0.0, deadline - time.monotonic())
            ok = pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))) and ok
        if not ok:
            self.get_logger().warn(f"not every reader acknowledged every message within {timeout_s:.0f} s")
        return ok

    # ---- lockstep ------------------------------------------------------------------------
    def run(self, ex: SingleThreadedExecutor) -> None:
        """The lockstep loop (returns when done or on shutdown)."""
        ctx = self.context
        while rclpy.ok(context=ctx) and not self.started:
            ex.spin_once(timeout_sec=0.05)
        t0 = time.monotonic()
        while rclpy.ok(context=ctx) and self._sub.get_publisher_count() == 0 \
                and time.monotonic() - t0 < self.cfg.lockstep.start_wait_s:
            ex.spin_once(timeout_sec=0.02)
        self.get_logger().info(f"start: lockstep, {self._sub.get_publisher_count()} publisher(s) on {TORQUE}")
        ls = self.cfg.lockstep
        while rclpy.ok(context=ctx):
            if self._finished():
                self._finish()
                return
            self._inbox.clear()
            self._publish_sample()
            t_pub = t_last = time.monotonic()
            while rclpy.ok(context=ctx) and not self._inbox:
                now = time.monotonic()
                if now - t_pub >= ls.timeout_s:
                    self.get_logger().warn(f"no torque command for t={self.rig.t:.3f} s within "
                                           f"{ls.timeout_s:g} s: holding the D/A", throttle_duration_sec=1.0)
                    break
                if now - t_last >= ls.resend_s:
                    self._publish_sample()
                    self.counters["resends"] += 1
                    t_last = now
                ex.spin_once(timeout_sec=min(0.05, ls.resend_s))
            if not rclpy.ok(context=ctx):
                return
            self._apply(self._inbox.pop(0) if self._inbox else None)

    # ---- realtime ------------------------------------------------------------------------
    def _realtime_tick(self) -> None:
        if not self.started or self.done:
            return
        if self._rt_first:
            self._rt_first = False
            self.get_logger().info("start: realtime")
            self._publish_sample()
            return
        tau = self._inbox[-1] if self._inbox else None  # the newest command answers the last sample
        self._inbox.clear()
        self._apply(tau)
        if self._finished():
            self._finish()
            return
        self._publish_sample()


INTERRUPT_FLUSH_S = 3.0  # wall time, on SIGINT/SIGTERM, for readers to acknowledge what was sent


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def main(args: list[str] | None = None) -> int:
    """Console script `rig_sim`."""
    # Own signal handling: rclpy's would shut the context down before the last samples and the
    # final stats reach the recorder (a SIGINT-stopped run must lose nothing).
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except RuntimeError as exc:  # rcl's RCLError: e.g. a params file that is not valid YAML
        print(f"rig_sim: bad arguments: {exc}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, _raise_interrupt)
    node = None
    code = 0
    try:
        node = RigNode()
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        if node.lockstep:
            node.run(ex)
        while rclpy.ok() and not (node.done and node.cfg.exit_when_done):
            ex.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, ParameterException) as exc:  # rclpy's parameter errors are not ValueErrors
        print(f"rig_sim: bad configuration: {exc}", file=sys.stderr)
        code = 2
    finally:
        if node is not None:
            try:
                node.publish_stats()
                if not node.done and rclpy.ok():  # interrupted: a finished run has flushed already
                    node.flush(INTERRUPT_FLUSH_S)
            except (Exception, KeyboardInterrupt):  # noqa: BLE001 - a second signal: go now
                pass
            node.get_logger().info(f"shutdown: {conv.stats(node.stats()).data}")
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
