"""`Rig`: the simulated bench rig without ROS (used by the node and in-process).

    rig = Rig(cfg)                    # at rest, tip at cfg.initial.tip_m (elbow q2 > q1)
    s = rig.sample()                  # A/D of instant t_k (pots, joystick), cached per instant
    tr = rig.truth()                  # ground truth at t_k
    rig.command(tau, sample_t=s.t)    # D/A: validated, quantised, out at t_k + delay, held
    rig.advance_cycle()               # physics t_k -> t_k + T in `substeps` steps
    rig.run_ahead(); rig.settle(tau)  # realtime, delay >= T: the physics first, sample k's command after

LSI-11/23 timing: the A/D samples at t_k = k T; the torque computed from sample k goes out at
t_k + delay_s (default one cycle, 9 ms) and is held (zero-order hold) until the next output.
Time is kept as an integer count of physics steps, so every switching instant is exact.

Watchdog: a cycle that ends with no command for its sample is a missed command; after
`watchdog_cycles` misses in a row the D/A goes to zero at the instant the missing command
would have gone out, and the next command resumes normal output. It arms at the first command (refused
ones included): before any, the D/A is at its initial zero anyway, and misses of a graph still warming up
(counted) are no trip. Events (trips, recoveries,
D/A saturation) are queued for the caller (`pop_events()`).

Running ahead (realtime): with a delay of at least one cycle, the command answering sample k cannot
reach the arm before t_k + T, so the physics of the cycle t_k -> t_k + T does not depend on it.
`run_ahead()` runs that physics at once (right after sample k is out); `settle(tau)` then hands over
sample k's command (or none: a miss) and settles its watchdog, scheduling exactly as `command` +
`advance_cycle` would: the same D/A instants, the same physics, so the rig can take sample k+1 at its
instant instead of after a cycle's physics.

Physics step: `physics.substeps` per cycle (default 36, 0.25 ms); chosen by the convergence
study in tests/test_rig_core.py (contact transient and free motion at N vs 2N sub-steps).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .config import RigConfig
from .converters import (
    DacSchedule,
    DomainError,
    dac_counts2,
    dac_lsb,
    joy_counts,
    joy_lsb,
    pot_counts,
    pot_lsb,
    validate_torque,
)
from .mechanism import Mechanism

__all__ = ["Rig", "Sample", "Truth", "CycleLog", "RigEvent", "DomainError"]


@dataclass(frozen=True)
class Sample:
    """What the A/D gives the controller at t_k."""

    t: float                # t_k, s
    t_ns: int               # t_k, ns (exact)
    q_counts: np.ndarray    # pot counts (int), in [-2^(b-1), 2^(b-1))
    q: np.ndarray           # (q1, q2) on the 12-bit grid, rad, wrapped to [-pi, pi)
    f_counts: np.ndarray    # joystick counts (int)
    f: np.ndarray           # joystick (along link 2, 90 deg ccw), N, force on the environment
    clipped: bool           # a joystick axis at full scale


@dataclass(frozen=True)
class Truth:
    """Ground truth at t_k (for analysis; the controller never sees it)."""

    t: float                    # s
    t_ns: int                   # ns
    q: np.ndarray               # true (q1, q2), rad, continuous (not wrapped)
    qd: np.ndarray              # true rates, rad/s
    tip: np.ndarray             # tip body centre, base frame, m
    link_end: np.ndarray        # L(q) = l1 u1 + l2 u2, m
    contact_force: np.ndarray   # force on the barrier, base frame, average over the last cycle, N
    applied_torque: np.ndarray  # D/A output held from t_k on (on the D/A grid), N m
    motor_torque: np.ndarray    # what the motors deliver at t_k (after the speed limit), N m
    joystick_true: np.ndarray   # unquantised spring force, link-2 frame, N
    barrier_point: tuple[float, float] | None = None  # mounted barrier: where barrier.point_m is now, m; rigid: None


@dataclass(frozen=True)
class CycleLog:
    """Per physics step of one cycle: start time and torques (for timing tests and plots)."""

    t_ns: np.ndarray           # (N,) ns
    dac_torque: np.ndarray     # (N, 2) N m, D/A output during the step
    motor_torque: np.ndarray   # (N, 2) N m, after the speed limit


@dataclass(frozen=True)
class RigEvent:
    """Something the node should log."""

    t: float      # s
    kind: str     # 'watchdog_trip' | 'watchdog_recover' | 'dac_saturated'
    text: str


class Rig:
    """The rig core: pymunk mechanism + A/D + D/A + LSI-11 timing + watchdog. Deterministic."""

    def __init__(self, cfg: RigConfig) -> None:
        self.cfg = cfg
        self.mech = Mechanism(cfg)
        self._n = cfg.physics.substeps
        self._step_ns = cfg.step_ns
        self._dt = self._step_ns * 1e-9
        self._delay_ns = cfg.delay_ns
        self._dac_lsb = dac_lsb(cfg.dac)
        self._pot_lsb = pot_lsb(cfg.adc)
        self._joy_lsb = joy_lsb(cfg.adc)
        self._dac = DacSchedule(np.zeros(2, dtype=np.int64))
        self._step = 0                 # physics steps done since t = 0
        self._rng = np.random.default_rng(cfg.adc.seed)
        self._sample: Sample | None = None
        self._conversion: tuple[int, int, int, int, int, bool] | None = None  # t_ns and its A/D counts
        self._adc_noise = cfg.adc.pot_noise_lsb > 0 or cfg.adc.joy_noise_lsb > 0  # any noise drawn per sample
        self._contact_avg = (0.0, 0.0)  # N, Python floats (contact_force makes the array)
        self._answered = False         # a command arrived for the current sample
        self._armed = False            # the watchdog arms at the first command
        self.missed_in_row = 0
        self.missed_total = 0
        self.saturated_total = 0
        self.watchdog_tripped = False
        self._events: list[RigEvent] = []
        self._ahead_ns: int | None = None  # t_k of the sample whose cycle ran ahead (run_ahead), to settle

    # ---- time --------------------------------------------------------------------------------
    @property
    def t_ns(self) -> int:
        """Simulated time t_k, ns."""
        return self._step * self._step_ns

    @property
    def t(self) -> float:
        """Simulated time t_k, s."""
        return self.t_ns * 1e-9

    @property
    def k(self) -> int:
        """Index of the current sample."""
        return self._step // self._n

    # ---- A/D and truth -----------------------------------------------------------------------
    def sample(self) -> Sample:
        """The A/D conversion at t_k (the same object if asked again at the same instant)."""
        t_ns = self._step * self._step_ns
        smp = self._sample
        if smp is not None and smp.t_ns == t_ns:
            return smp
        _, p1, p2, j1, j2, clipped = self._convert(t_ns)
        pl, jl = self._pot_lsb, self._joy_lsb
        # one array of counts and one of values, each sliced in two: fewer allocations per sample
        counts = np.array((p1, p2, j1, j2), dtype=np.int64)
        vals = np.array((p1 * pl, p2 * pl, j1 * jl, j2 * jl))
        # the frozen dataclass filled directly: its __init__ sets each field through object.__setattr__,
        # which costs more than the A/D itself (the same fields, the same object)
        smp = object.__new__(Sample)
        smp.__dict__.update(t=t_ns * 1e-9, t_ns=t_ns, q_counts=counts[0:2], q=vals[0:2], f_counts=counts[2:4],
                            f=vals[2:4], clipped=clipped)
        self._sample = smp
        return smp

    def sample_values(self) -> tuple[int, float, float, float, float, bool]:
        """sample() as plain numbers: t_k (ns), q1, q2 (rad), the joystick's two axes (N) and its clipped
        flag, the same conversion (its noise drawn once per instant, whichever is asked), no arrays."""
        t_ns, p1, p2, j1, j2, clipped = self._convert(self._step * self._step_ns)
        pl, jl = self._pot_lsb, self._joy_lsb
        return t_ns, p1 * pl, p2 * pl, j1 * jl, j2 * jl, clipped

    def _convert(self, t_ns: int) -> tuple[int, int, int, int, int, bool]:
        """The A/D counts of instant t_ns (the current one): pots, joystick, clipped; converted once."""
        conv = self._conversion
        if conv is not None and conv[0] == t_ns:
            return conv
        v = self.mech.state_values()
        a = self.cfg.adc
        pn = jn = None
        if self._adc_noise:
            pn = self._rng.normal(0.0, a.pot_noise_lsb, 2) if a.pot_noise_lsb > 0 else None
            jn = self._rng.normal(0.0, a.joy_noise_lsb, 2) if a.joy_noise_lsb > 0 else None
        p1, p2 = pot_counts((v[0], v[1]), a, pn)
        (j1, j2), clipped = joy_counts((v[10], v[11]), a, jn)
        conv = self._conversion = (t_ns, p1, p2, j1, j2, clipped)
        return conv

    def truth(self) -> Truth:
        """Ground truth at t_k."""
        st = self.mech.state()
        dac, lsb = self._dac, self._dac_lsb
        dac.apply_due(self.t_ns)
        h1, h2 = dac.held_values()
        held = (h1 * lsb, h2 * lsb)  # Python floats: the same products as counts * lsb in numpy
        motor = np.array(self.mech.motor_torque(held))
        return Truth(self.t, self.t_ns, st.q, st.qd, st.tip, st.link_end, self.contact_force, np.array(held),
                     motor, st.joystick_link2, self.mech.barrier_point_m())

    @property
    def contact_force(self) -> np.ndarray:
        """Force on the barrier, base frame, averaged over the last cycle, N (Truth.contact_force)."""
        return np.array(self._contact_avg)

    def contact_force_values(self) -> tuple[float, float]:
        """contact_force as two Python floats, N (no array)."""
        return self._contact_avg

    # ---- D/A -----------------------------------------------------------------------------------
    def command(self, tau: object, sample_t: float | None = None) -> np.ndarray:
        """The controller's torque answering the sample at sample_t (default: the current t_k), N m.

        Validated (DomainError on NaN, inf or a length other than 2: nothing reaches the D/A),
        saturated at +- full scale, quantised to the D/A grid, put out at t_k + delay and held.
        Returns the quantised torque that will go out. A second command for the same sample
        replaces the first while it is still pending.
        """
        counts = self.command_values(tau, sample_t)
        lsb = self._dac_lsb
        return np.array((counts[0] * lsb, counts[1] * lsb))

    def command_values(self, tau: object, sample_t: float | None = None) -> tuple[int, int]:
        """command(tau, sample_t), returning the D/A counts that will go out (Python ints) instead of
        the torque array: the embedded path's (tau may be a tuple of two floats there)."""
        if self._ahead_ns is not None:
            raise RuntimeError("the cycle ran ahead: its sample's command goes through settle()")
        self._armed = True  # a controller is there (a refused command arms the watchdog too)
        if type(tau) is tuple and len(tau) == 2 and type(tau[0]) is float and type(tau[1]) is float \
                and math.isfinite(tau[0]) and math.isfinite(tau[1]):
            a, b = tau  # validate_torque's check, without its array
        else:
            a, b = validate_torque(tau, "torque command").tolist()
        t_ns = self._step * self._step_ns
        if sample_t is not None:
            if not math.isfinite(sample_t) or abs(sample_t * 1e9 - t_ns) > 0.5 * self._step_ns:
                raise ValueError(f"sample_t={sample_t} s is not the current sample instant t_k={self.t} s")
        return self._put(a, b, t_ns)

    def _put(self, a: float, b: float, sample_ns: int) -> tuple[int, int]:
        """A validated command (a, b finite, N m) for the sample at sample_ns: saturated, quantised, out at
        sample_ns + delay. Returns its D/A counts."""
        counts, sat = dac_counts2(a, b, self.cfg.dac)
        if sat:
            self.saturated_total += 1
            self._events.append(RigEvent(sample_ns * 1e-9, "dac_saturated", f"D/A saturated: {[a, b]} N m"))
        self._dac.schedule(sample_ns + self._delay_ns, counts)
        self._answered = True
        return counts

    # ---- running ahead (realtime) --------------------------------------------------------------
    @property
    def can_run_ahead(self) -> bool:
        """The delay is at least one cycle: no command reaches the arm inside the cycle of its sample."""
        return self._delay_ns >= self._n * self._step_ns

    @property
    def sample_ns(self) -> int:
        """t_k of the sample whose command is due: t_ns, or the sample whose cycle ran ahead, ns."""
        return self.t_ns if self._ahead_ns is None else self._ahead_ns

    def run_ahead(self) -> None:
        """The physics of the cycle t_k -> t_k + T now, before sample k's command is in (see the module
        docstring); `settle` takes that command afterwards. ValueError if the delay is under one cycle."""
        if not self.can_run_ahead:
            raise ValueError(f"delay {self._delay_ns} ns is under one cycle: sample k's command acts inside its cycle")
        if self._ahead_ns is not None:
            raise RuntimeError("the cycle ran ahead already; settle() its sample first")
        t_k = self.t_ns
        self._physics(False)
        self._ahead_ns = t_k

    def settle(self, tau: object | None) -> np.ndarray | None:
        """The command answering the sample whose cycle ran ahead (None: none came, a miss), then that
        sample's watchdog, as `command` and `advance_cycle` settle them. DomainError on a bad command
        (nothing reaches the D/A; it counts as no answer, the watchdog is settled all the same)."""
        t_k = self._ahead_ns
        if t_k is None:
            raise RuntimeError("no cycle ran ahead")
        self._ahead_ns = None
        out = None
        try:
            if tau is not None:
                self._armed = True
                counts = self._put(*validate_torque(tau, "torque command").tolist(), t_k)
                lsb = self._dac_lsb
                out = np.array((counts[0] * lsb, counts[1] * lsb))
        finally:
            self._watchdog(t_k)
            self._answered = False
        return out

    # ---- physics -------------------------------------------------------------------------------
    def advance_cycle(self, log: bool = False, sampled: bool = True) -> CycleLog | None:
        """Physics from t_k to t_k + T in `substeps` steps, switching the D/A at its instants.

        First settles the watchdog for sample k (was it answered?), unless `sampled` is False:
        an instant the realtime rig passed over without publishing a sample (an overrun) has
        no command to wait for, so it is neither a miss nor an answer; the D/A holds.
        """
        if self._ahead_ns is not None:
            raise RuntimeError("the cycle ran ahead already; settle() its sample first")
        if sampled:
            self._watchdog(self._step * self._step_ns)
        self._answered = False
        return self._physics(log)

    def _physics(self, log: bool) -> CycleLog | None:
        """Physics from t_k to t_k + T, switching the D/A at its instants."""
        mech = self.mech
        mech.impulse_on_barrier.fill(0.0)
        dac = self._dac
        lsb = self._dac_lsb
        next_ns = dac.next_ns()
        h1, h2 = dac.held_values()
        tau = (h1 * lsb, h2 * lsb)
        ts, taus, mots = ([], [], []) if log else (None, None, None)
        step0 = self._step
        i = 0
        while i < self._n:
            now = (step0 + i) * self._step_ns
            if next_ns is not None and now >= next_ns:
                dac.apply_due(now)
                h1, h2 = dac.held_values()
                tau = (h1 * lsb, h2 * lsb)
                next_ns = dac.next_ns()
            if log:
                ts.append(now)
                taus.append(tau)
                mots.append(mech.motor_torque(tau))
                run = 1
            else:
                # constant D/A output up to the next switching instant (or the cycle's end)
                run = self._n - i
                if next_ns is not None:
                    run = min(run, max(1, -(-(next_ns - now) // self._step_ns)))
            mech.run(run, self._dt, tau)
            i += run
        self._step = step0 + self._n
        dac.apply_due(self._step * self._step_ns)
        ix, iy = mech.impulse_on_barrier.tolist()
        span = self._n * self._dt
        self._contact_avg = (ix / span, iy / span)  # the IEEE divisions of the array expression
        if log:
            return CycleLog(np.array(ts, dtype=np.int64), np.array(taus), np.array(mots))
        return None

    def _watchdog(self, sample_ns: int) -> None:
        """Settle the watchdog for the sample at sample_ns (answered or not)."""
        wd = self.cfg.watchdog_cycles
        t = sample_ns * 1e-9
        if self._answered:
            if self.watchdog_tripped:
                self.watchdog_tripped = False
                self._events.append(RigEvent(t, "watchdog_recover",
                                             f"torque commands resumed at t={t:.3f} s: D/A output restored"))
            self.missed_in_row = 0
            return
        self.missed_in_row += 1
        self.missed_total += 1
        if wd > 0 and self.missed_in_row >= wd and not self.watchdog_tripped and self._armed:
            self.watchdog_tripped = True
            self._dac.schedule(sample_ns + self._delay_ns, np.zeros(2, dtype=np.int64))
            self._events.append(RigEvent(
                t, "watchdog_trip",
                f"no torque command for {self.missed_in_row} cycles: D/A to zero at "
                f"t={(sample_ns + self._delay_ns) * 1e-9:.3f} s"))

    def pop_events(self) -> list[RigEvent]:
        """Events since the last call, oldest first."""
        ev, self._events = self._events, []
        return ev

    def joint_separation_m(self) -> float:
        """Largest pivot separation of the linkage now, m (constraint error)."""
        return float(self.mech.joint_separations().max())
