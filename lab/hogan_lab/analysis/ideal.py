"""The ideal of fig. 2: the target impedance against a rigid, frictionless barrier (pure).

The end-point obeys the target impedance (eq. 11 with the sign fixed, see
docs/paper.md)

    M x'' + B x' + K (x - x0(t)) = -F_ext,          F_ext = lambda n,  lambda >= 0,

where F_ext is the force the end-point exerts ON the barrier and n is the
barrier's unit normal pointing from the workspace INTO the barrier. The barrier
is a unilateral constraint n . x <= n . p_b:

- free phase (lambda = 0):  x'' = M^-1 (K (x0 - x) - B x')
- contact phase (n . x = n . p_b, n . x' = 0): with f = K (x0 - x) - B x',
      lambda = n^T M^-1 f / (n^T M^-1 n),      x'' = M^-1 (f - lambda n)
  (x'' then lies along the barrier); lift-off when lambda would turn negative.
- impact (n . x reaches the barrier with n . x' > 0): inelastic,
      P = n . x'^- / (n^T M^-1 n)  [N s, on the barrier along n],
      x'^+ = x'^- - M^-1 n P,
  so the normal velocity is killed; then contact if lambda >= 0, else free.
  Because the impact is perfectly inelastic there is no bouncing, hence no
  Zeno sequence: each approach gives at most one impulse.

Each phase is integrated with scipy's DOP853 (rtol 1e-10, atol 1e-12) with a
terminal event at the switch; the contact phase is integrated in the barrier's
tangential coordinate, so the path on the chord is exactly straight. The
impulses are reported apart from the continuous force history (the "brief
impulsive force" of fig. 2 is a delta).

SI units: m, s, kg, N, N s. No rclpy here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from scipy.integrate import solve_ivp
from trajectory_virtual.profiles import vec2

MAX_SPAN_S = 3600.0  # s: the longest ideal integrated; beyond is a time-base error (runs last seconds)

__all__ = [
    "Barrier",
    "IdealResult",
    "simulate_ideal",
    "ideal_for_task",
    "ideal_for_schedule",
    "DEFAULT_BARRIER",
]

ArrayLike = Any

# Integration tolerances of the brief (DOP853); the path on the chord does not
# depend on them (it is exact by construction), the timing and forces do.
RTOL = 1e-10
ATOL = 1e-12
# No step longer than this, so that a crossing of the barrier and back cannot
# hide inside one step (the test task's shortest feature is the 0.5 s ramp).
MAX_STEP_S = 0.01
# The touch event fires this far in front of the surface and the state is then
# put on it. It keeps a free phase that starts on the surface (after lift-off
# or a grazing touch) from re-triggering on round-off; 1e-13 m is 10^4 below
# the 1e-9 m straightness asked of the path and far above double round-off at 0.4 m.
TOUCH_OFFSET_M = 1e-13
# A free phase that gets this far beyond the face has missed its touch event; it
# is treated as a touch there (10x below the path tolerance the tests ask).
DEEP_M = 1e-10
# An approach slower than this is a graze, not an impact: no impulse is reported.
# It is the velocity error level of the integration (atol 1e-12 over ~ms steps).
GRAZE_SPEED_MPS = 1e-9
# x(0) may lie this far beyond the barrier (round-off) and counts as on it.
START_TOL_M = 1e-12
# Guard against an endless free/contact alternation (a bug, not physics).
MAX_PHASES = 10_000


def _matrix(value: ArrayLike, name: str) -> np.ndarray:
    """A finite 2x2 float matrix; a scalar s means s * identity. ValueError names `name`."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected a number or a 2x2 matrix, got {value!r}") from exc
    if arr.ndim == 0:
        arr = float(arr) * np.eye(2)
    if arr.shape != (2, 2):
        raise ValueError(f"{name}: expected a 2x2 matrix, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite, got {arr.tolist()}")
    return arr.copy()


def _vec2(value: ArrayLike, name: str) -> np.ndarray:
    """A finite 2-vector of floats (a new array), or ValueError naming `name` (the profiles' check)."""
    return np.array(vec2(value, name))


@dataclass(frozen=True)
class Barrier:
    """A flat rigid barrier: the line through `point_m` with unit normal `normal`.

    `normal` points from the workspace INTO the barrier (default (0, 1): the arm
    works on the y < 0.40 m side). It is normalised on construction.
    """

    point_m: tuple[float, float] = (0.0, 0.40)  # a point of the barrier's front face, base frame, m
    normal: tuple[float, float] = (0.0, 1.0)  # unit normal into the barrier, dimensionless

    def __post_init__(self) -> None:
        p = _vec2(self.point_m, "barrier.point_m")
        n = _vec2(self.normal, "barrier.normal")
        norm = float(np.hypot(n[0], n[1]))
        if norm < 1e-12:
            raise ValueError(f"barrier.normal: must be a non-zero vector, got {list(self.normal)}")
        n = n / norm
        object.__setattr__(self, "point_m", (float(p[0]), float(p[1])))
        object.__setattr__(self, "normal", (float(n[0]), float(n[1])))

    @property
    def n(self) -> np.ndarray:
        """Unit normal into the barrier, as an array."""
        return np.array(self.normal)

    @property
    def tangent(self) -> np.ndarray:
        """Unit tangent of the face, n turned 90 deg clockwise ((1, 0) for n = (0, 1))."""
        return np.array([self.normal[1], -self.normal[0]])

    @property
    def p(self) -> np.ndarray:
        """The point of the face, as an array, m."""
        return np.array(self.point_m)

    @property
    def offset_m(self) -> float:
        """n . p_b, m: the face is {x : n . x = offset_m}."""
        return float(self.n @ self.p)

    def depth(self, x: ArrayLike) -> np.ndarray | float:
        """Signed distance beyond the face, m: n . (x - p_b); > 0 inside the barrier, < 0 in the workspace.

        `x` is one point (2,) (returns a float) or points (N, 2) (returns (N,)).
        """
        arr = np.asarray(x, dtype=float)
        if arr.shape[-1:] != (2,):
            raise ValueError(f"x: expected points of shape (2,) or (N, 2), got shape {arr.shape}")
        d = (arr - self.p) @ self.n
        return float(d) if d.ndim == 0 else d

    def project(self, x: ArrayLike) -> np.ndarray:
        """The foot of the perpendicular from x (2,) or (N, 2) on the face, m."""
        arr = np.asarray(x, dtype=float)
        return arr - np.multiply.outer(np.asarray(self.depth(arr)), self.n)

    def to_dict(self) -> dict[str, list[float]]:
        """JSON-ready form."""
        return {"point_m": list(self.point_m), "normal": list(self.normal)}


DEFAULT_BARRIER = Barrier()  # docs/rig-reference.md: the face y = 0.40 m, the arm on y < 0.40 m


@dataclass(frozen=True, eq=False)
class IdealResult:
    """The ideal path and force history on a time grid (fig. 2).

    `force` is the continuous part of F_ext (on the barrier, lambda n); the impact
    impulses are in `impacts` only. At an impact instant the grid sample takes
    the post-impact state.
    """

    t: np.ndarray  # (N,) sample instants, s
    x: np.ndarray  # (N, 2) end-point position, base frame, m
    xdot: np.ndarray  # (N, 2) end-point velocity, m/s
    x0: np.ndarray  # (N, 2) virtual position x0(t), m
    force: np.ndarray  # (N, 2) force of the end-point on the barrier (continuous part), N
    in_contact: np.ndarray  # (N,) bool, end-point held on the barrier (constraint active)
    impacts: list[tuple[float, float]]  # (t_s, impulse_Ns) of each impact; impulse along n, >= 0
    contact_intervals: list[tuple[float, float]]  # (t_on_s, t_off_s); t_off_s = t_end_s if still on at the end
    barrier: Barrier  # the barrier used
    M: np.ndarray  # (2, 2) target inertia, kg
    B: np.ndarray  # (2, 2) target damping, N s/m
    K: np.ndarray  # (2, 2) target stiffness, N/m
    t_end_s: float = 0.0  # end of the simulated interval, s
    phases: int = field(default=0)  # number of integrated free/contact phases (diagnostic)
    # (t_start_s, M, B, K) of each impedance in force, when it changed during the run (M, B, K above:
    # the first); empty for one impedance throughout
    schedule: tuple[tuple[float, np.ndarray, np.ndarray, np.ndarray], ...] = ()

    @property
    def normal_force(self) -> np.ndarray:
        """(N,) the normal component lambda = F_ext . n, N (>= 0)."""
        return self.force @ self.barrier.n

    @property
    def depth(self) -> np.ndarray:
        """(N,) signed distance of x beyond the face, m (0 on the chord, < 0 in free motion)."""
        return np.asarray(self.barrier.depth(self.x))


@dataclass(frozen=True)
class _Segment:
    """One integrated phase: [t0, t1], its dense solution, and how to read it."""

    t0: float
    t1: float
    contact: bool
    sol: Callable[[np.ndarray], np.ndarray] | None  # dense output; None for a zero-length phase
    y0: np.ndarray  # state at t0 (used when sol is None)


class _Model:
    """The target impedance against the barrier: right-hand sides, lambda, events."""

    def __init__(self, M: np.ndarray, B: np.ndarray, K: np.ndarray, x0_fn: Callable[[float], Any],
                 barrier: Barrier) -> None:
        self.M, self.B, self.K = M, B, K
        self.Minv = np.linalg.inv(M)
        self.x0_fn = x0_fn
        self.n = barrier.n
        self.tan = barrier.tangent
        self.p = barrier.p
        self.c = barrier.offset_m
        self.Minv_n = self.Minv @ self.n
        self.w = float(self.n @ self.Minv_n)  # n^T M^-1 n, 1/kg (> 0 since M is SPD)

    def x0(self, t: float) -> np.ndarray:
        return np.asarray(self.x0_fn(t), dtype=float)

    def f(self, t: float, x: np.ndarray, xd: np.ndarray) -> np.ndarray:
        """Impedance force on the end-point from the spring and damper, K (x0 - x) - B x', N."""
        return self.K @ (self.x0(t) - x) - self.B @ xd

    def lam(self, t: float, x: np.ndarray, xd: np.ndarray) -> float:
        """Constraint force lambda = n^T M^-1 f / (n^T M^-1 n), N (the brief's general-M formula)."""
        return float(self.Minv_n @ self.f(t, x, xd)) / self.w

    # free phase: y = (x, y, xdot, ydot)
    def rhs_free(self, t: float, y: np.ndarray) -> np.ndarray:
        x, xd = y[:2], y[2:]
        return np.concatenate((xd, self.Minv @ self.f(t, x, xd)))

    def ev_touch(self, t: float, y: np.ndarray) -> float:
        return float(self.n @ y[:2]) - self.c + TOUCH_OFFSET_M

    def ev_deep(self, t: float, y: np.ndarray) -> float:
        return float(self.n @ y[:2]) - self.c - DEEP_M

    # contact phase: y = (s, s') with x = p_b + s * tangent
    def contact_state(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.p + y[0] * self.tan, y[1] * self.tan

    def rhs_contact(self, t: float, y: np.ndarray) -> np.ndarray:
        x, xd = self.contact_state(y)
        f = self.f(t, x, xd)
        lam = float(self.Minv_n @ f) / self.w
        xdd = self.Minv @ (f - lam * self.n)  # lies along the face by the choice of lambda
        return np.array([y[1], float(self.tan @ xdd)])

    def ev_lift(self, t: float, y: np.ndarray) -> float:
        x, xd = self.contact_state(y)
        return self.lam(t, x, xd)


def _event(fn: Callable[[float, np.ndarray], float], direction: float) -> Callable[[float, np.ndarray], float]:
    """A terminal solve_ivp event calling `fn`, firing on crossings in `direction` only."""
    def ev(t: float, y: np.ndarray) -> float:
        return fn(t, y)

    ev.terminal = True  # type: ignore[attr-defined]
    ev.direction = direction  # type: ignore[attr-defined]
    return ev


def _check_spd(M: np.ndarray, name: str) -> None:
    if not np.allclose(M, M.T, rtol=1e-12, atol=1e-12 * max(1.0, float(np.abs(M).max()))):
        raise ValueError(f"{name}: must be symmetric, got {M.tolist()}")
    if np.linalg.eigvalsh(M).min() <= 0.0:
        raise ValueError(f"{name}: must be positive definite, got eigenvalues {np.linalg.eigvalsh(M).tolist()}")


def _grid(t_eval: ArrayLike | None, t_end_s: float) -> np.ndarray:
    if t_eval is None:
        # 1 ms: fine enough to draw fig. 2 and to resample at the 9 ms instants.
        return np.linspace(0.0, t_end_s, int(round(t_end_s / 1e-3)) + 1)
    t = np.asarray(t_eval, dtype=float)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"t_eval: expected a non-empty 1-D array of times in s, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("t_eval: must be finite")
    if np.any(np.diff(t) < 0.0):
        raise ValueError("t_eval: must be non-decreasing")
    if t[0] < 0.0 or t[-1] > t_end_s * (1.0 + 1e-12) + 1e-12:
        raise ValueError(f"t_eval: must lie in [0, t_end_s = {t_end_s}] s, got [{t[0]}, {t[-1]}]")
    return t


def simulate_ideal(
    M: ArrayLike,
    B: ArrayLike,
    K: ArrayLike,
    x0_fn: Callable[[float], ArrayLike],
    barrier: Barrier = DEFAULT_BARRIER,
    t_end_s: float = 5.0,
    t_eval: ArrayLike | None = None,
    *,
    x_init_m: ArrayLike | None = None,
    xdot_init_mps: ArrayLike | None = None,
    rtol: float = RTOL,
    atol: float = ATOL,
) -> IdealResult:
    """Integrate the target impedance against the barrier from 0 to t_end_s (fig. 2).

    M (kg, SPD), B (N s/m), K (N/m): 2x2 matrices or scalars (isotropic).
    x0_fn(t) -> (2,) virtual position, m. barrier: `Barrier`. t_eval: output
    instants in s within [0, t_end_s] (default: a 1 ms grid). Initial state:
    x(0) = x_init_m (default x0(0)), x'(0) = xdot_init_mps (default at rest).
    Raises ValueError naming a bad input (also if x(0) lies beyond the barrier).
    """
    M = _matrix(M, "M")
    B = _matrix(B, "B")
    K = _matrix(K, "K")
    _check_spd(M, "M")
    if not isinstance(barrier, Barrier):
        raise ValueError(f"barrier: expected a Barrier, got {barrier!r}")
    if not callable(x0_fn):
        raise ValueError(f"x0_fn: expected a callable t -> (2,) position, got {x0_fn!r}")
    try:
        t_end_s = float(t_end_s)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"t_end_s: expected a number of seconds, got {t_end_s!r}") from exc
    if not (math.isfinite(t_end_s) and t_end_s > 0.0):
        raise ValueError(f"t_end_s: must be finite and > 0 s, got {t_end_s!r}")
    if t_end_s > MAX_SPAN_S:
        # An absurd span is a time base error (e.g. absolute wall-clock stamps, ~1.8e9 s), not a run:
        # integrating it would take days, so say so instead of hanging.
        raise ValueError(f"t_end_s: {t_end_s:.6g} s is more than {MAX_SPAN_S:.0f} s of run; the ideal is "
                         "integrated from the run's start (t = 0): are the times absolute rather than since t_0?")
    grid = _grid(t_eval, t_end_s)
    x_start = _vec2(x0_fn(0.0), "x0_fn(0)")
    if x_init_m is not None:
        x_start = _vec2(x_init_m, "x_init_m")
    xd_start = np.zeros(2) if xdot_init_mps is None else _vec2(xdot_init_mps, "xdot_init_mps")

    model = _Model(M, B, K, x0_fn, barrier)
    d0 = float(barrier.depth(x_start))
    if d0 > START_TOL_M:
        raise ValueError(f"x_init_m: the start x(0) = {x_start.tolist()} lies {d0:.3g} m beyond the barrier")

    segments: list[_Segment] = []
    impacts: list[tuple[float, float]] = []
    intervals: list[tuple[float, float]] = []
    t = 0.0
    x, xd = x_start, xd_start
    contact = False
    t_on = 0.0

    def touch(t_now: float, x_now: np.ndarray, xd_now: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """Arrival on the face: inelastic impulse if approaching, then contact iff lambda >= 0."""
        x_on = barrier.project(x_now)
        vn = float(model.n @ xd_now)
        if vn > 0.0:
            P = vn / model.w
            xd_now = xd_now - model.Minv_n * P
            if vn > GRAZE_SPEED_MPS:
                impacts.append((float(t_now), float(P)))
        xd_now = xd_now - float(model.n @ xd_now) * model.n  # exactly tangential (removes round-off)
        return x_on, xd_now, model.lam(t_now, x_on, xd_now) >= 0.0

    if d0 >= -TOUCH_OFFSET_M:
        x, xd, contact = touch(0.0, x, xd)
        if contact:
            t_on = 0.0

    ev_touch = _event(model.ev_touch, +1.0)
    ev_deep = _event(model.ev_deep, +1.0)
    ev_lift = _event(model.ev_lift, -1.0)
    common = dict(method="DOP853", rtol=rtol, atol=atol, dense_output=True, max_step=MAX_STEP_S)
    while t < t_end_s:
        if len(segments) >= MAX_PHASES:
            raise RuntimeError(f"simulate_ideal: more than {MAX_PHASES} free/contact phases by t = {t} s")
        if not contact:
            y0 = np.concatenate((x, xd))
            # A phase that starts on the face (lift-off, graze) starts with ev_touch at
            # +TOUCH_OFFSET_M, so it cannot re-trigger on round-off; ev_deep catches
            # the (pathological) return to the face without first leaving it by that much.
            sol = solve_ivp(model.rhs_free, (t, t_end_s), y0, events=[ev_touch, ev_deep], **common)
            if sol.status < 0:
                raise RuntimeError(f"simulate_ideal: free phase from t = {t} s failed: {sol.message}")
            t1 = float(sol.t[-1])
            segments.append(_Segment(t, t1, False, sol.sol, y0))
            if sol.status == 1:
                ye = sol.y_events[0][0] if sol.t_events[0].size else sol.y_events[1][0]
                x, xd, contact = touch(t1, ye[:2], ye[2:])
                if contact:
                    t_on = t1
            t = t1
        else:
            s0 = float(model.tan @ (x - model.p))
            y0 = np.array([s0, float(model.tan @ xd)])
            sol = solve_ivp(model.rhs_contact, (t, t_end_s), y0, events=[ev_lift], **common)
            if sol.status < 0:
                raise RuntimeError(f"simulate_ideal: contact phase from t = {t} s failed: {sol.message}")
            t1 = float(sol.t[-1])
            segments.append(_Segment(t, t1, True, sol.sol, y0))
            if sol.status == 1:
                x, xd = model.contact_state(sol.y_events[0][0])
                intervals.append((t_on, t1))
                contact = False
            t = t1
    if contact:
        intervals.append((t_on, t_end_s))

    return _sample(model, barrier, segments, grid, impacts, intervals, t_end_s)


def _sample(model: _Model, barrier: Barrier, segments: list[_Segment], grid: np.ndarray,
            impacts: list[tuple[float, float]], intervals: list[tuple[float, float]],
            t_end_s: float) -> IdealResult:
    """Evaluate the phases' dense outputs on the grid (a sample at a switch takes the later phase)."""
    n = grid.size
    x = np.empty((n, 2))
    xd = np.empty((n, 2))
    force = np.zeros((n, 2))
    in_contact = np.zeros(n, dtype=bool)
    starts = np.array([s.t0 for s in segments])
    idx = np.clip(np.searchsorted(starts, grid, side="right") - 1, 0, len(segments) - 1)
    x0 = np.array([model.x0(float(ti)) for ti in grid]).reshape(n, 2)
    for k in np.unique(idx):
        seg = segments[k]
        sel = np.nonzero(idx == k)[0]
        ts = grid[sel]
        y = seg.sol(ts) if seg.sol is not None else np.repeat(seg.y0[:, None], ts.size, axis=1)
        if seg.contact:
            s, sd = y[0], y[1]
            x[sel] = model.p + np.outer(s, model.tan)
            xd[sel] = np.outer(sd, model.tan)
            f = (x0[sel] - x[sel]) @ model.K.T - xd[sel] @ model.B.T
            lam = np.maximum((f @ model.Minv_n) / model.w, 0.0)  # lift-off is at lambda = 0; clip round-off
            force[sel] = np.outer(lam, model.n)
            in_contact[sel] = True
        else:
            x[sel] = y[:2].T
            xd[sel] = y[2:].T
    return IdealResult(t=grid.copy(), x=x, xdot=xd, x0=x0, force=force, in_contact=in_contact,
                       impacts=list(impacts), contact_intervals=list(intervals), barrier=barrier,
                       M=model.M, B=model.B, K=model.K, t_end_s=t_end_s, phases=len(segments))


def ideal_for_task(
    M: ArrayLike,
    B: ArrayLike,
    K: ArrayLike,
    profile: Any,
    barrier: Barrier = DEFAULT_BARRIER,
    t_end_s: float = 5.0,
    t_eval: ArrayLike | None = None,
) -> IdealResult:
    """The ideal for a trajectory_virtual profile (anything with ``position(t) -> (2,)`` in m).

    Starts at rest at profile.position(0), as the test task does.
    """
    if not callable(getattr(profile, "position", None)):
        raise ValueError(f"profile: expected an object with position(t), got {profile!r}")
    return simulate_ideal(M, B, K, profile.position, barrier, t_end_s, t_eval)


def ideal_for_schedule(
    schedule: list[tuple[float, ArrayLike, ArrayLike, ArrayLike]],
    profile: Any,
    barrier: Barrier = DEFAULT_BARRIER,
    t_end_s: float = 5.0,
    t_eval: ArrayLike | None = None,
) -> IdealResult:
    """The ideal when the target impedance changes during the run: schedule = [(t_start_s, M, B, K)],
    the first at t = 0, the starts increasing (s). Each interval is integrated with its own M, B, K
    from the state the previous one ended in (position and velocity are continuous at a change; on
    the barrier the ideal stays on it while lambda >= 0). One entry is `ideal_for_task` itself."""
    if not schedule:
        raise ValueError("schedule: expected at least one (t_start_s, M, B, K)")
    starts = [float(e[0]) for e in schedule]
    if starts[0] != 0.0 or any(b <= a for a, b in zip(starts, starts[1:])):
        raise ValueError(f"schedule: the starts must be 0 and then increasing, got {starts}")
    if len(schedule) == 1:
        return ideal_for_task(*schedule[0][1:], profile, barrier, t_end_s, t_eval)
    if not callable(getattr(profile, "position", None)):
        raise ValueError(f"profile: expected an object with position(t), got {profile!r}")
    t_end_s = float(t_end_s)
    grid = _grid(t_eval, t_end_s)
    pieces: list[tuple[float, IdealResult, np.ndarray]] = []
    x_init = xd_init = None
    for i, (ts, M, B, K) in enumerate(schedule):
        if ts >= t_end_s:
            break
        te = min(starts[i + 1], t_end_s) if i + 1 < len(schedule) else t_end_s
        last = te >= t_end_s
        mine = grid[(grid >= ts) & ((grid <= te) if last else (grid < te))]
        local = np.append(mine - ts, te - ts)  # the end state starts the next interval

        def x0_fn(t: float, ts: float = ts) -> Any:
            return profile.position(t + ts)

        r = simulate_ideal(M, B, K, x0_fn, barrier, te - ts, np.clip(local, 0.0, te - ts),
                           x_init_m=x_init, xdot_init_mps=xd_init)
        pieces.append((ts, r, mine))
        x_init, xd_init = r.x[-1], r.xdot[-1]
    first = pieces[0][1]
    cat = [slice(0, -1)] * len(pieces)
    t = np.concatenate([m for _ts, _r, m in pieces])
    x, xd, x0, force, on = (np.concatenate([getattr(r, a)[c] for (_ts, r, _m), c in zip(pieces, cat)])
                            for a in ("x", "xdot", "x0", "force", "in_contact"))
    impacts = [(ts + ti, P) for ts, r, _m in pieces for ti, P in r.impacts]
    intervals: list[tuple[float, float]] = []
    for ts, r, _m in pieces:
        for a, b in r.contact_intervals:
            a, b = ts + a, ts + b
            if intervals and abs(intervals[-1][1] - a) <= 1e-12 * max(1.0, a):
                intervals[-1] = (intervals[-1][0], b)  # on the barrier across a change: one contact
            else:
                intervals.append((a, b))
    return IdealResult(t=t, x=x, xdot=xd, x0=x0, force=force, in_contact=on, impacts=impacts,
                       contact_intervals=intervals, barrier=barrier, M=first.M, B=first.B, K=first.K,
                       t_end_s=t_end_s, phases=sum(r.phases for _ts, r, _m in pieces),
                       schedule=tuple((ts, r.M, r.B, r.K) for ts, r, _m in pieces))
