"""One controller cycle, the pure core of impedance_controller: no rclpy, no clock of its own.

`ControllerCycle` takes the inputs of the A/D samples as they arrive (pots, joystick, x0, each
with its sample stamp) and returns the answers: the torque and the state of each sample. The node
(lockstep and realtime) and the embedded path (hogan_lab.stability.inprocess) all drive this one object.

Pairing. Inputs are keyed by the sample stamp t_k (integer ns). A sample is answered once, when
the first valid pots, joystick and x0 carrying its stamp are all held; it never uses another
sample's readings. An input for a stamp already answered or given up is ignored (counted in
`repeats_ignored`), except that it may complete a sample answered stale (see Stale).

Giving up (a sample gets no torque: the rig's D/A holds its last value):
  lockstep: an input with a newer stamp means the rig gave up on the older pending samples
    (counted in `samples_skipped`); no state message (the rig timed out on them).
  realtime: a pending sample is given up by expire(now_s) once `input_deadline_s` of steady time
    has passed since the arrival of its first input (`samples_incomplete`; the node calls expire
    from a timer at that deadline, after taking every input that has reached it by then), or
    when a newer sample is answered first (`samples_superseded`). Both count in `samples_skipped` too, and each gives a
    state message for its stamp with skipped = 1 (and no torque message).

Stale. After `stale_cycles` samples in a row given up, the controller is stale: each new sample
is answered at once with zero torque (stale = 1) when its pots or joystick arrive, so that the
rig is not left waiting; it leaves that state when one sample holds all three inputs again (also
an already answered one, filled by late inputs). Realtime also has a watchdog
(`watchdog(now_s, stamp_ns)`, called once per cycle by the node): no valid pots for stale_cycles /
rate_hz of steady time -> zero torque stamped with the caller's clock.
Logged once per stale episode (either cause): a warning when the zero torques begin, an info line
when control resumes; the zero-torque answers between are counted (`zero_torque_stale`), not logged
(after a realtime rig has ended the watchdog answers every cycle, indefinitely).

Velocity (one rule, both modes; recomputable from a bag): the law is evaluated at the complete
samples only (state stale = 0, skipped = 0), and only those feed the estimate.
q'_k = wrap(q_k - q_p) / T, T = velocity_period_s, where p is the previous complete sample, if
|t_k - t_p - T| <= T / 2 (integer ns); else q'_k = 0 (start, or a restart after a gap).

New stream: an input stamped more than 1 s (STREAM_RESTART_BACK_NS) before the newest input of
its own kind restarts the pairing and the velocity estimate (`stream_restarts`), so a rig restarted
from t = 0 is answered without restarting the controller. Each kind's own newest stamp, not the
newest sample answered, because each topic arrives in order but the topics need not keep pace with
one another: a reader more than 1 s behind the others (a loaded process, a deep queue) is late, not
a new stream, and its old inputs are ignored (seen in test_fuzz: taken for a restart, an old
stamp was answered a second time).

Law (impedance_controller.laws): the one cfg.law names (eq23 by default), with its own state. The law
state restarts with the velocity estimate (the first sample, after a gap, a new stream): after a gap the
arm has moved unobserved, so a stateful law (admittance) starts again from the measured position. A
parameter change keeps the state; a change of `law` starts the new law afresh (one law's state means
nothing to another; admittance restarts bumpless at x_c = L(q)).

Clip: each torque to +-torque_limit_nm after the law (`clipped` counts the cycles clipped).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from time import perf_counter
from typing import Callable

import numpy as np

from .eq23 import BackwardDifference, LawOutput
from .laws import LAWS, Law
from .params import ControllerConfig

POTS, JOY, X0 = "pots", "joystick", "x0"
KINDS = (POTS, JOY, X0)
# A stamp this far before the newest one of its own kind starts a new stream of samples (the
# rig restarted from t = 0 in lockstep, or a stray stamp far ahead had been taken): the pairing
# starts afresh instead of ignoring every later sample. Far beyond any late input (a lockstep
# resend is the same stamp; a realtime input 1 s late is useless anyway).
STREAM_RESTART_BACK_NS = 1_000_000_000

# level ("info" | "warning" | "error"), message, throttle (a message that may repeat every cycle)
LogFn = Callable[[str, str, bool], None]


def _two_finite(torque: object) -> list[float] | None:
    """A law's torque as 2 finite floats (N m), or None (a pluggable law's NaN, inf or wrong size)."""
    try:
        raw = torque.tolist() if isinstance(torque, np.ndarray) else list(torque)  # type: ignore[call-overload]
        if len(raw) == 2 and math.isfinite(raw[0]) and math.isfinite(raw[1]):
            return raw
    except (TypeError, ValueError):
        pass
    return None


def _faults_of(law: str) -> tuple[type[BaseException], ...]:
    """What a law's step may raise and still be a law error (zero torque, counted): a built-in law's
    DomainError or math on absurd input; anything a plugin raises (its bugs never reach the motors,
    and never end the node)."""
    return (ValueError, ArithmeticError) if law in LAWS else (Exception,)


def _no_log(level: str, message: str, throttle: bool) -> None:
    pass


@dataclass(frozen=True, eq=False)
class Answer:
    """What the controller publishes for one sample."""

    stamp_ns: int  # the sample's t_k, ns (the watchdog's: the caller's clock)
    torque: np.ndarray | None  # (2,) N m, clipped; None: the sample was given up (no command)
    # (also `torque_values`: the torque as a tuple of two Python floats, or None, without the array;
    # `law_values`: the law's 16 numbers behind the state (LawOutput.values), None if the law did not answer)
    state: dict[str, float] = field(default_factory=dict)  # rig_bus.state_layout.STATE_FIELDS (absent = NaN)
    clipped: bool = False  # the law's torque exceeded torque_limit_nm

    @classmethod
    def of(cls, stamp_ns: int, torque: tuple[float, float], state: dict[str, float], clipped: bool) -> "Answer":
        """Answer(stamp_ns, np.array(torque), state, clipped) for a torque of two floats (N m), its __dict__
        filled directly: the frozen dataclass __init__ sets each field through object.__setattr__, a part
        of every cycle (as LawOutput.of). The torque's array is made at its first read."""
        out = object.__new__(cls)
        out.__dict__.update(stamp_ns=stamp_ns, torque_values=torque, state=state, clipped=clipped)
        return out

    @classmethod
    def of_law(cls, stamp_ns: int, torque: tuple[float, float], clipped: bool, law_values: tuple[float, ...],
               compute_time_s: float, singular: bool) -> "Answer":
        """Answer.of for a sample the law answered, its state message made from the law's 16 numbers
        (LawOutput.values order), its compute time (s) and singular flag at the first read of `state`."""
        out = object.__new__(cls)
        out.__dict__.update(stamp_ns=stamp_ns, torque_values=torque, clipped=clipped, law_values=law_values,
                            _law_state=(compute_time_s, singular))
        return out

    def __getattr__(self, name: str) -> object:
        # only for what is not in __dict__ yet: one of the torque's two forms, made from the other; the
        # state of Answer.of_law; law_values of any other answer
        d = self.__dict__
        if name == "state" and "_law_state" in d:
            dt, singular = d.pop("_law_state")
            v = d["law_values"]
            # one dict literal (rig_bus.state_layout's order)
            d["state"] = {"stamp": d["stamp_ns"] * 1e-9, "skipped": 0.0, "stale": 0.0,
                          "x": v[2], "y": v[3], "xdot": v[4], "ydot": v[5], "fx": v[6], "fy": v[7],
                          "ma11": v[8], "ma12": v[9], "ma21": v[10], "ma22": v[11],
                          "g11": v[12], "g12": v[13], "g21": v[14], "g22": v[15],
                          "compute_time": dt, "singular": float(singular)}
            return d["state"]
        if name == "law_values" and "state" in d:
            return None
        if name == "torque" and "torque_values" in d:
            v = d["torque_values"]
            d["torque"] = None if v is None else np.array(v)
            return d["torque"]
        if name == "torque_values" and "torque" in d:
            t = d["torque"]
            d["torque_values"] = None if t is None else tuple(np.asarray(t, dtype=float).tolist())
            return d["torque_values"]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")


class _Pending:
    __slots__ = ("first_s", "inputs")

    def __init__(self, first_s: float) -> None:
        self.first_s = first_s  # steady time of the first input's arrival, s
        self.inputs: dict[str, np.ndarray] = {}  # kind -> the first valid value


def new_counts() -> dict[str, int]:
    """The core's counters (the node adds per-topic and publish counts)."""
    return {
        "cycles": 0,  # law evaluations
        "zero_torque_stale": 0,  # answers with zero torque because an input was stale
        "clipped": 0,  # cycles with a torque clipped to the limit
        "law_errors": 0,  # the core refused the inputs (answered with zero torque)
        "repeats_ignored": 0,  # inputs for a sample already answered or given up
        "samples_skipped": 0,  # samples given up unanswered (both modes)
        "samples_incomplete": 0,  # realtime: given up at input_deadline_s without all three inputs
        "samples_superseded": 0,  # realtime: given up because a newer sample was answered first
        "stream_restarts": 0,  # a stamp far before the newest of its topic: pairing started afresh
    }


class ControllerCycle:
    """The controller cycle for one stream of samples; see the module docstring for the rules."""

    def __init__(self, cfg: ControllerConfig, log: LogFn | None = None) -> None:
        if not isinstance(cfg, ControllerConfig):
            raise ValueError(f"cfg: expected a ControllerConfig, got {type(cfg).__name__}")
        self._cfg = cfg
        self._log = log or _no_log
        self.counts = new_counts()
        self._stale = False  # stale_cycles samples given up in a row (both modes)
        self._no_pots = False  # realtime watchdog: no valid pots for stale_cycles / rate_hz
        self._episode = False  # a stale episode (either cause) has been logged and not yet ended
        self._law = cfg.make_law()  # the control law and its state
        self._law_faults = _faults_of(cfg.law)
        self.last_law_fault: BaseException | None = None  # what the law raised at its last law error
        self.reset()

    # ---- configuration ---------------------------------------------------------------------------
    @property
    def cfg(self) -> ControllerConfig:
        return self._cfg

    @property
    def law(self) -> Law:
        """The control law running (its state included)."""
        return self._law

    @property
    def stale(self) -> bool:
        """True while the controller answers with zero torque (stale inputs)."""
        return self._stale or self._no_pots

    def set_config(self, cfg: ControllerConfig) -> None:
        """Take new parameters at the next cycle. A mode change starts the pairing afresh; a new
        velocity_period_s keeps the previous sample (no q' = 0 glitch)."""
        if not isinstance(cfg, ControllerConfig):
            raise ValueError(f"cfg: expected a ControllerConfig, got {type(cfg).__name__}")
        old, self._cfg = self._cfg, cfg
        # a new law starts afresh; the same law with new parameters keeps its state
        self._law = cfg.make_law() if cfg.law != old.law else self._law.retuned(cfg)
        self._law_faults = _faults_of(cfg.law)
        if cfg.mode != old.mode:
            self.reset()
        elif cfg.velocity_period_s != old.velocity_period_s:
            self._vel = BackwardDifference(cfg.velocity_period_s)
            if self._vel_q is not None:
                self._vel.update(self._vel_q)
        self._vel_period_ns = int(round(cfg.velocity_period_s * 1e9))

    def reset(self) -> None:
        """Forget every pending sample, the answered ones and the velocity estimate."""
        self._restart_pairing()
        self._last_pots_s: float | None = None  # steady time of the last valid pots (watchdog)
        self._set_no_pots(False)

    def _restart_pairing(self) -> None:
        self._pending: dict[int, _Pending] = {}  # stamp ns -> inputs so far
        self._answered: tuple[int, dict[str, np.ndarray]] | None = None  # last answered stamp, its inputs
        self._closed: int | None = None  # newest stamp answered or given up
        self._newest: dict[str, int] = {}  # kind -> newest stamp offered of that kind, ns
        self._skipped_in_row = 0
        self._set_stale(False, "a new stream of samples")
        self._vel = BackwardDifference(self._cfg.velocity_period_s)
        self._vel_period_ns = int(round(self._cfg.velocity_period_s * 1e9))
        self._vel_stamp: int | None = None  # stamp of the previous complete sample
        self._vel_q: np.ndarray | None = None  # and its q
        self._law.reset()

    # ---- inputs ----------------------------------------------------------------------------------
    def offer(self, kind: str, stamp_ns: int, value: np.ndarray | None, now_s: float = 0.0) -> list[Answer]:
        """One input of sample stamp_ns (ns): kind POTS/JOY/X0, value (2,) or None for a refused
        message (it counts as the sample's arrival but not as the reading). now_s: steady time of
        arrival, s (realtime deadlines; unused in lockstep). Returns the answers it settles, in
        stamp order."""
        if kind not in KINDS:
            raise ValueError(f"kind: expected one of {list(KINDS)}, got {kind!r}")
        s = stamp_ns if type(stamp_ns) is int else int(stamp_ns)
        # (deadlines are only applied by expire(): an input that completes a sample before the
        # driver's expire() call is taken, however late)
        if kind == POTS and value is not None:
            self._last_pots_s = now_s
            if self._no_pots:
                self._set_no_pots(False)
        newest_of = self._newest
        newest = newest_of.get(kind)
        if newest is None or s > newest:
            newest_of[kind] = s
        elif s < newest - STREAM_RESTART_BACK_NS:
            self._log("info", f"{kind} stamp {s} ns is {(newest - s) * 1e-9:.3f} s before the newest {kind}: "
                              "a new stream of samples, pairing restarted", False)
            self.counts["stream_restarts"] += 1
            self._restart_pairing()
            self._newest = dict.fromkeys(KINDS, s)  # the other kinds' next inputs belong to the new stream
        closed = self._closed
        if closed is not None and s <= closed:
            ans = self._answered
            if ans is not None and s == ans[0] and value is not None and kind not in ans[1]:
                ans[1][kind] = value  # a late input for a sample answered stale: is the data back?
                if self._stale and len(ans[1]) == 3:
                    self._skipped_in_row = 0
                    self._set_stale(False, f"all inputs present for stamp {s} ns")
            else:
                self.counts["repeats_ignored"] += 1
            return []
        pending = self._pending
        realtime = self._cfg.mode == "realtime"
        # the rig has moved on: the older pending samples go unanswered (none when s alone is pending)
        if pending and not realtime and (len(pending) > 1 or s not in pending):
            older = [k for k in pending if k < s]
            for k in older:
                self._give_up(k, None)
            if older and self._skipped_in_row >= self._cfg.stale_cycles:
                self._set_stale(True, f"{self._skipped_in_row} samples in a row without all of pots, joystick, x0")
        slot = pending.get(s)
        if slot is None:
            slot = pending[s] = _Pending(now_s)
        inputs = slot.inputs
        if value is not None and kind not in inputs:
            inputs[kind] = value  # a resent sample carries the same data: keep the first
        if len(inputs) == 3:
            out = self._supersede(s) if realtime else []
            del pending[s]
            self._skipped_in_row = 0
            if self._stale:
                self._set_stale(False, f"all inputs present for stamp {s} ns")
            out.append(self._cycle(s, inputs))
            return out
        if self._stale and kind in (POTS, JOY):
            out = self._supersede(s) if realtime else []
            del pending[s]
            out.append(self._cycle(s, inputs))  # at once, with zero torque, so that the rig is not blocked
            return out
        return []

    def offer_sample(self, stamp_ns: int, q: np.ndarray | None, f: np.ndarray | None, x0: np.ndarray | None,
                     now_s: float = 0.0) -> list[Answer]:
        """The three inputs of sample stamp_ns at once (pots q, joystick f, x0; each (2,) or a tuple of two
        floats, or None for a refused message): what offer(POTS), offer(JOY), offer(X0) in that order
        return, with the same counts and state (the embedded path's entry: one call a sample).

        The usual case takes a shortcut through the same rules: nothing pending, not stale, the stamp
        newer than every input yet and all three valid, the three offers only note the stamps and the
        pots' arrival and answer the sample (offer's path for its third input). Anything else is offer's."""
        s = stamp_ns if type(stamp_ns) is int else int(stamp_ns)
        closed = self._closed
        if (q is not None and f is not None and x0 is not None and not self._pending and not self._stale
                and (closed is None or s > closed)):
            newest = self._newest
            a, b, c = newest.get(POTS), newest.get(JOY), newest.get(X0)
            if (a is None or s > a) and (b is None or s > b) and (c is None or s > c):
                self._last_pots_s = now_s
                if self._no_pots:
                    self._set_no_pots(False)
                newest[POTS] = newest[JOY] = newest[X0] = s
                self._skipped_in_row = 0
                return [self._cycle(s, {POTS: q, JOY: f, X0: x0})]
        out = self.offer(POTS, s, q, now_s)
        out += self.offer(JOY, s, f, now_s)
        out += self.offer(X0, s, x0, now_s)
        return out

    def expire(self, now_s: float) -> list[Answer]:
        """Realtime: give up the samples pending for input_deadline_s or more at steady time now_s
        (and any older one still pending). Returns their state-only answers; [] in lockstep."""
        if self._cfg.mode != "realtime" or not self._pending:
            return []
        dl = self._cfg.input_deadline_s
        late = [k for k, p in self._pending.items() if now_s >= p.first_s + dl]  # as next_deadline()
        if not late:
            return []
        newest = max(late)
        out = [self._give_up(k, "samples_incomplete") for k in sorted(self._pending) if k <= newest]
        if self._skipped_in_row >= self._cfg.stale_cycles:
            self._set_stale(True, f"{self._skipped_in_row} samples in a row incomplete within "
                                  f"{dl * 1e3:g} ms (pots, joystick, x0)")
        return out

    def next_deadline(self) -> float | None:
        """Steady time (s) at which the oldest pending sample expires; None if none (or lockstep)."""
        if self._cfg.mode != "realtime" or not self._pending:
            return None
        return min(p.first_s for p in self._pending.values()) + self._cfg.input_deadline_s

    def watchdog(self, now_s: float, stamp_ns: int) -> list[Answer]:
        """Realtime, once per cycle: zero torque stamped stamp_ns while no valid pots came for
        stale_cycles / rate_hz of steady time (now_s, s). [] otherwise and in lockstep."""
        cfg = self._cfg
        if cfg.mode != "realtime":
            return []
        if self._last_pots_s is None or now_s > self._last_pots_s + cfg.stale_cycles / cfg.rate_hz:
            self._set_no_pots(True)
            return [self._cycle(int(stamp_ns), {}, track=False)]
        return []

    # ---- internals -------------------------------------------------------------------------------
    def _supersede(self, s: int) -> list[Answer]:
        """Realtime: sample s is answered first, so the older pending samples are given up."""
        if self._cfg.mode != "realtime":
            return []
        return [self._give_up(k, "samples_superseded") for k in sorted(self._pending) if k < s]

    def _give_up(self, k: int, reason: str | None) -> Answer:
        del self._pending[k]
        self.counts["samples_skipped"] += 1
        if reason is not None:
            self.counts[reason] += 1
        self._skipped_in_row += 1
        self._closed = k if self._closed is None else max(self._closed, k)
        return Answer(k, None, {"stamp": k * 1e-9, "skipped": 1.0, "stale": 0.0})

    def _velocity(self, s: int, q: np.ndarray) -> tuple[float, float]:
        """q' at complete sample s (the rule of the module docstring), rad/s."""
        p = self._vel_stamp
        if p is None or 2 * abs(s - p - self._vel_period_ns) > self._vel_period_ns:
            self._vel.reset()
            self._law.reset()  # the law's state restarts with the velocity estimate
        self._vel_stamp, self._vel_q = s, q
        return self._vel.update_values(q)

    def _cycle(self, s: int, held: dict[str, np.ndarray], track: bool = True) -> Answer:
        """Answer sample s from the inputs held: the law if all three, else zero torque (stale)."""
        cfg = self._cfg
        ans: Answer | None = None
        if len(held) == 3:
            q = held[POTS]
            qd = self._velocity(s, q)
            t0 = perf_counter()
            faulted = False
            try:
                out = self._law.step(q, qd, held[JOY], held[X0], cfg.velocity_period_s)
            except self._law_faults as exc:  # DomainError, a law's math on absurd input, a plugin's own fault
                self.last_law_fault = exc
                self.counts["law_errors"] += 1
                self._log("error", f"law refused inputs, zero torque: {type(exc).__name__}: {exc}", True)
                out, faulted = None, True
            dt = perf_counter() - t0
            vals = out.values() if not faulted and isinstance(out, LawOutput) else None
            if vals is not None:  # the law's numbers themselves (LawOutput.of): no arrays
                r1, r2 = vals[0], vals[1]
                raw = (r1, r2) if math.isfinite(r1) and math.isfinite(r2) else None
            else:
                raw = None if faulted else _two_finite(getattr(out, "torque", None))
            if not faulted and raw is None:
                # a pluggable law's own fault: never to the D/A (np.clip would pass a NaN on)
                self.counts["law_errors"] += 1
                self._log("error", f"law returned torque {getattr(out, 'torque', out)!r}, not 2 finite values: "
                          "zero torque", True)
                out = None
            if out is not None:
                self.counts["cycles"] += 1
                lim = cfg.torque_limit_nm
                r1, r2 = raw
                # np.clip's min(max()) as comparisons (the same values: the bound where it is passed)
                c1 = r1 if -lim <= r1 <= lim else (lim if r1 > lim else -lim)
                c2 = r2 if -lim <= r2 <= lim else (lim if r2 > lim else -lim)
                clipped = c1 != r1 or c2 != r2
                if clipped:
                    self.counts["clipped"] += 1
                if vals is None:  # a law's output built with its fields (arrays)
                    x, xd, fb, ma, g = out.x, out.xdot, out.force_base, out.m_actual, out.ff_gain
                    vals = (r1, r2, x[0], x[1], xd[0], xd[1], fb[0], fb[1], ma[0, 0], ma[0, 1], ma[1, 0], ma[1, 1],
                            g[0, 0], g[0, 1], g[1, 0], g[1, 1])
                # the state message is made when read (the node publishes it; the embedded path reads x, y)
                ans = Answer.of_law(s, (c1, c2), clipped, vals, dt, out.singular)
        else:
            self.counts["zero_torque_stale"] += 1
        if ans is None:
            ans = Answer.of(s, (0.0, 0.0), {"stamp": s * 1e-9, "skipped": 0.0, "stale": 0.0 if len(held) == 3 else 1.0},
                            False)
        if track:
            self._answered = (s, held)
            self._closed = s if self._closed is None or s > self._closed else self._closed
        return ans

    def _set_stale(self, stale: bool, why: str) -> None:
        if stale != self._stale:
            self._stale = stale
            self._log_episode(why)

    def _set_no_pots(self, no_pots: bool) -> None:
        if no_pots != self._no_pots:
            self._no_pots = no_pots
            self._log_episode(f"no valid A/D sample for {self._cfg.stale_cycles} cycles" if no_pots
                              else "A/D samples back")

    def _log_episode(self, why: str) -> None:
        """One warning as a stale episode begins, one info line as it ends (the cause that flipped it)."""
        if self.stale != self._episode:
            self._episode = self.stale
            if self._episode:
                self._log("warning", f"inputs stale ({why}): commanding zero torque", False)
            else:
                self._log("info", f"inputs back ({why}): control resumed", False)


__all__ = ["Answer", "ControllerCycle", "JOY", "KINDS", "POTS", "X0", "new_counts"]
