"""impedance_controller node: eq. 23 (law.impedance_law) once per A/D sample.

Inputs: /rig/joint_pots (JointState), /rig/joystick (WrenchStamped), /virtual_position
(PointStamped). Outputs: /rig/torque_cmd (Float64MultiArray [tau1, tau2], N m, clipped to
+-torque_limit_nm), /impedance_controller/state (one per answer, layout of
docs/architecture.md; fields the law did not compute are NaN), /impedance_controller/stats
(JSON counters, every stats_period_s and at shutdown).

lockstep: inputs are keyed by stamp. A sample is answered once, when pots, joystick and x0
with its stamp are all held; repeats of an answered stamp are ignored. A newer stamp means
the rig gave up on the older pending ones (counted as skipped). After stale_cycles skipped
samples in a row the controller is stale: it answers each new A/D sample at once with zero
torque (stale = 1), and leaves that state when all three inputs are again present for one
stamp.

realtime: a cycle on each new pots sample with the newest joystick and x0; an input older
than stale_cycles / rate_hz of wall time is stale, and a wall timer at rate_hz commands zero
torque while pots are stale.

Velocity: BackwardDifference with T = velocity_period_s (0 = 1 / rate_hz), never the stamps'
difference: the LSI-11 divided by its nominal T. It restarts (q' = 0 once) after a gap.
"""
from __future__ import annotations

import signal
import sys
import time
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import PointStamped, WrenchStamped
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock as RosClock, ClockType
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from . import conversions as conv
from .law import BackwardDifference, DomainError, impedance_law
from .params import DESCRIPTIONS, NODE_NAME, ControllerConfig, default_params

# No default QoS-event handlers on the data publishers: each adds to every executor wait
# (about a third of a lockstep cycle, benchmarks/bench_graph.py); subscriptions keep
# theirs, so an incompatible QoS is still reported.
NO_EVENTS = PublisherEventCallbacks(use_default_callbacks=False)
# Realtime inputs: a short queue. A controller that falls behind must act on the newest
# sample, not work through a backlog of stale ones. Lockstep keeps every input (QOS).
# Chosen by the mode at start-up; a later mode change keeps the queues it started with.
REALTIME_SUB_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10)
# Deep history: a recorder that falls behind (lockstep runs faster than real time) still
# gets every sample as long as it is less than 1000 messages behind on a topic.
QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1000)
POTS, JOY, X0 = "/rig/joint_pots", "/rig/joystick", "/virtual_position"
TORQUE, STATE, STATS = "/rig/torque_cmd", "/impedance_controller/state", "/impedance_controller/stats"
_READERS = {POTS: conv.joint_pots, JOY: conv.joystick, X0: conv.virtual_position}


def _descriptor(name: str, value: Any) -> ParameterDescriptor:
    desc, rng = DESCRIPTIONS.get(name, ("", None))
    d = ParameterDescriptor(description=desc)
    if name in ("M", "B", "K"):
        d.dynamic_typing = True  # accept integer lists too; validation builds the Impedance
    elif rng is not None and isinstance(value, bool) is False and isinstance(value, int):
        d.integer_range = [IntegerRange(from_value=int(rng[0]), to_value=int(rng[1]), step=1)]
    elif rng is not None and isinstance(value, float):
        d.floating_point_range = [FloatingPointRange(from_value=float(rng[0]), to_value=float(rng[1]), step=0.0)]
    return d


class ImpedanceControllerNode(Node):
    """Thin node around law.impedance_law: read, call the core, write."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        defaults = default_params()
        for name, value in defaults.items():
            self.declare_parameter(name, value, _descriptor(name, value))
        # rclpy silently ignores overrides of undeclared names: a typo would run on the default.
        unknown = sorted(set(self._parameter_overrides) - set(self._parameters))
        if unknown:
            raise ValueError(f"unknown parameter(s) {unknown}; this node has {sorted(defaults)}")
        self._values = {n: self._plain(self.get_parameter(n).value) for n in defaults}
        self.cfg = ControllerConfig.from_params(self._values)  # ValueError on bad start-up values
        self._vel = BackwardDifference(self.cfg.velocity_period_s)
        self._last_q: np.ndarray | None = None  # q fed to the velocity estimate last
        self.counts: dict[str, Any] = {
            "topics": {t: {"received": 0, "refused": 0} for t in _READERS},
            "published": {TORQUE: 0, STATE: 0},
            "cycles": 0,  # law evaluations
            "zero_torque_stale": 0,  # answers with zero torque because an input was stale
            "clipped": 0,  # cycles with a torque clipped to the limit
            "law_errors": 0,  # the core refused the inputs (answered with zero torque)
            "repeats_ignored": 0,  # lockstep: messages for an already answered stamp
            "samples_skipped": 0,  # lockstep: samples passed over unanswered
        }
        self._reset_inputs()
        self._pub_tau = self.create_publisher(Float64MultiArray, TORQUE, QOS, event_callbacks=NO_EVENTS)
        self._pub_state = self.create_publisher(Float64MultiArray, STATE, QOS, event_callbacks=NO_EVENTS)
        self._pub_stats = self.create_publisher(String, STATS, QOS, event_callbacks=NO_EVENTS)
        sub_qos = REALTIME_SUB_QOS if self.cfg.mode == "realtime" else QOS
        self.create_subscription(JointState, POTS, lambda m: self._on_input(POTS, m), sub_qos)
        self.create_subscription(WrenchStamped, JOY, lambda m: self._on_input(JOY, m), sub_qos)
        self.create_subscription(PointStamped, X0, lambda m: self._on_input(X0, m), sub_qos)
        self._steady = RosClock(clock_type=ClockType.STEADY_TIME)
        self._watchdog = None
        self._stats_timer = None
        self._make_timers()
        self.add_on_set_parameters_callback(self._on_set_parameters)
        c = self.cfg
        self.get_logger().info(
            f"{c.mode}: M={c.impedance.M.ravel().tolist()} kg, B={c.impedance.B.ravel().tolist()} N s/m, "
            f"K={c.impedance.K.ravel().tolist()} N/m, force_feedback={c.force_feedback}, T={c.velocity_period_s:.6g} s"
        )

    @staticmethod
    def _plain(v: Any) -> Any:
        """rclpy array values (array.array) as lists."""
        return list(v) if hasattr(v, "tolist") and not isinstance(v, (str, bytes)) else v

    # ---- state -----------------------------------------------------------------------------------
    def _reset_inputs(self) -> None:
        self._slots: dict[int, dict[str, np.ndarray]] = {}  # lockstep: stamp ns -> valid inputs
        self._answered: tuple[int, dict[str, np.ndarray]] | None = None  # last answered stamp and its inputs
        self._skipped_in_row = 0
        self.stale = False
        self._latest: dict[str, tuple[np.ndarray, float]] = {}  # realtime: topic -> (value, monotonic s)
        self._rt_last_pots_ns: int | None = None
        self._vel.reset()
        self._last_q = None

    def _make_timers(self) -> None:
        if self._watchdog is not None:
            self.destroy_timer(self._watchdog)
            self._watchdog = None
        if self.cfg.mode == "realtime":
            self._watchdog = self.create_timer(1.0 / self.cfg.rate_hz, self._on_watchdog, clock=self._steady)
        if self._stats_timer is not None:
            self.destroy_timer(self._stats_timer)
        self._stats_timer = self.create_timer(self.cfg.stats_period_s, self.publish_stats, clock=self._steady)

    def _set_stale(self, stale: bool, why: str) -> None:
        if stale != self.stale:
            self.stale = stale
            if stale:
                self.get_logger().warning(f"inputs stale ({why}): commanding zero torque")
            else:
                self.get_logger().info(f"inputs back ({why}): control resumed")

    # ---- inputs ----------------------------------------------------------------------------------
    def _on_input(self, topic: str, msg: Any) -> None:
        counts = self.counts["topics"][topic]
        counts["received"] += 1
        s = conv.stamp_ns(msg.header.stamp)
        try:
            value: np.ndarray | None = _READERS[topic](msg)
        except (ValueError, TypeError) as exc:
            counts["refused"] += 1
            self.get_logger().warning(f"refused {topic} (treated as missing): {exc}", throttle_duration_sec=1.0)
            value = None
        if self.cfg.mode == "lockstep":
            self._lockstep_input(topic, s, value)
        else:
            self._realtime_input(topic, s, value)

    def _lockstep_input(self, topic: str, s: int, value: np.ndarray | None) -> None:
        if self._answered is not None and s <= self._answered[0]:
            s_ans, held = self._answered
            if s == s_ans and value is not None and topic not in held:
                held[topic] = value  # a late input for a sample answered stale: is the data back?
                if self.stale and len(held) == 3:
                    self._skipped_in_row = 0
                    self._set_stale(False, f"all inputs present for stamp {s} ns")
            else:
                self.counts["repeats_ignored"] += 1
            return
        older = [k for k in self._slots if k < s]
        for k in older:  # the rig has moved on: those samples go unanswered
            del self._slots[k]
            self.counts["samples_skipped"] += 1
            self._skipped_in_row += 1
            self._vel.reset()
            self._last_q = None
        if older and self._skipped_in_row >= self.cfg.stale_cycles:
            self._set_stale(True, f"{self._skipped_in_row} samples in a row without all of pots, joystick, x0")
        slot = self._slots.setdefault(s, {})
        if value is not None:
            slot.setdefault(topic, value)  # a resent sample carries the same data: keep the first
        if len(slot) == 3:
            del self._slots[s]
            self._skipped_in_row = 0
            if self.stale:
                self._set_stale(False, f"all inputs present for stamp {s} ns")
            self._answer(s, slot)
        elif self.stale and topic in (POTS, JOY):
            del self._slots[s]
            self._answer(s, slot)  # at once, with zero torque, so that the rig is not blocked

    def _realtime_input(self, topic: str, s: int, value: np.ndarray | None) -> None:
        if value is None:
            return
        now = time.monotonic()
        if topic != POTS:
            self._latest[topic] = (value, now)
            return
        if s == self._rt_last_pots_ns:
            self.counts["repeats_ignored"] += 1
            return
        prev = self._latest.get(POTS)
        window = self.cfg.stale_cycles / self.cfg.rate_hz
        if prev is not None and now - prev[1] > window:
            self._vel.reset()  # a gap: do not difference across it
            self._last_q = None
        self._latest[POTS] = (value, now)
        self._rt_last_pots_ns = s
        held = {POTS: value}
        for t in (JOY, X0):
            v = self._latest.get(t)
            if v is not None and now - v[1] <= window:
                held[t] = v[0]
        missing = [t for t in (JOY, X0) if t not in held]
        if bool(missing) != self.stale:
            self._set_stale(bool(missing), f"no fresh {', '.join(missing)}" if missing else "fresh joystick and x0")
        self._answer(s, held)

    def _on_watchdog(self) -> None:
        """Realtime: zero torque each cycle while no valid A/D sample arrives."""
        pots = self._latest.get(POTS)
        if pots is None or time.monotonic() - pots[1] > self.cfg.stale_cycles / self.cfg.rate_hz:
            self._set_stale(True, f"no valid {POTS} for {self.cfg.stale_cycles} cycles")
            self._answer(self.get_clock().now().nanoseconds, {})

    # ---- one cycle -------------------------------------------------------------------------------
    def _answer(self, s: int, held: dict[str, np.ndarray]) -> None:
        """Publish the torque and state answering sample stamp s (ns) from the inputs held."""
        cfg = self.cfg
        state: dict[str, float] = {"stamp": s * 1e-9, "stale": 0.0}
        tau = np.zeros(2)
        q = held.get(POTS)
        qd = None
        if q is not None:
            qd = self._vel.update(q)
            self._last_q = q
        else:
            self._vel.reset()
            self._last_q = None
        if len(held) == 3:
            t0 = time.perf_counter()
            try:
                out = impedance_law(q, qd, held[JOY], held[X0], cfg.impedance, cfg.force_feedback, cfg.model)
            except DomainError as exc:
                self.counts["law_errors"] += 1
                self.get_logger().error(f"law refused inputs, zero torque: {exc}", throttle_duration_sec=1.0)
                out = None
            dt = time.perf_counter() - t0
            if out is not None:
                self.counts["cycles"] += 1
                tau = np.clip(out.torque, -cfg.torque_limit_nm, cfg.torque_limit_nm)
                if np.any(tau != out.torque):
                    self.counts["clipped"] += 1
                ma, g = out.m_actual, out.ff_gain
                state.update(
                    x=out.x[0], y=out.x[1], xdot=out.xdot[0], ydot=out.xdot[1],
                    fx=out.force_base[0], fy=out.force_base[1],
                    ma11=ma[0, 0], ma12=ma[0, 1], ma21=ma[1, 0], ma22=ma[1, 1],
                    g11=g[0, 0], g12=g[0, 1], g21=g[1, 0], g22=g[1, 1],
                    compute_time=dt, singular=float(out.singular),
                )
        else:
            state["stale"] = 1.0
            self.counts["zero_torque_stale"] += 1
            self.get_logger().warning(
                f"stale inputs for stamp {s} ns (have {sorted(held)}): zero torque", throttle_duration_sec=1.0
            )
        if cfg.mode == "lockstep":
            self._answered = (s, held)
        self._pub_tau.publish(conv.torque_cmd(tau, s))
        self.counts["published"][TORQUE] += 1
        self._pub_state.publish(conv.state_msg(state))
        self.counts["published"][STATE] += 1

    # ---- parameters and stats --------------------------------------------------------------------
    def _on_set_parameters(self, params: list) -> SetParametersResult:
        new = dict(self._values)
        for p in params:
            if p.name in new:
                new[p.name] = self._plain(p.value)
        try:
            cfg = ControllerConfig.from_params(new)
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        old = self.cfg
        self._values, self.cfg = new, cfg
        if cfg.velocity_period_s != old.velocity_period_s:
            self._vel = BackwardDifference(cfg.velocity_period_s)
            if self._last_q is not None:
                self._vel.update(self._last_q)  # keep the previous sample: no q' = 0 glitch
        if cfg.mode != old.mode:
            self._reset_inputs()
        if (cfg.mode, cfg.rate_hz, cfg.stats_period_s) != (old.mode, old.rate_hz, old.stats_period_s):
            self._make_timers()
        self.get_logger().info("parameters changed: " + ", ".join(f"{p.name}={p.value!r}" for p in params))
        return SetParametersResult(successful=True)

    def publish_stats(self) -> None:
        """The counters as JSON on /impedance_controller/stats."""
        self._pub_stats.publish(conv.stats_msg({"mode": self.cfg.mode, "stale": self.stale, **self.counts}))

    def flush_stats(self, timeout_s: float = 5.0) -> None:
        """Publish the final counters and wait (bounded) until reliable readers have them."""
        self.publish_stats()
        # Every reliable reader (the recorder) must have every message before the node goes.
        deadline = time.monotonic() + timeout_s
        for pub in (self._pub_tau, self._pub_state, self._pub_stats):
            left = max(0.0, deadline - time.monotonic())
            pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def main(args: list[str] | None = None) -> int:
    """Entry point: ros2 run impedance_controller impedance_controller [--ros-args ...]."""
    # Own signal handling: rclpy's would shut the context down before the final stats go out.
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except RuntimeError as exc:  # rcl's RCLError: e.g. a params file that is not valid YAML
        print(f"impedance_controller: bad arguments: {exc}", file=sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, _raise_interrupt)
    node = None
    try:
        try:
            node = ImpedanceControllerNode()
        except (ValueError, TypeError, FileNotFoundError) as exc:
            print(f"impedance_controller: bad parameters: {exc}", file=sys.stderr)
            return 2
        except Exception as exc:  # rclpy's parameter errors are not ValueError subclasses
            if type(exc).__name__.startswith(("InvalidParameter", "ParameterUninitialized")):
                print(f"impedance_controller: bad parameters: {exc}", file=sys.stderr)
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
                print("impedance_controller: stats " + conv.stats_msg(node.counts).data, file=sys.stderr)
            finally:
                node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
