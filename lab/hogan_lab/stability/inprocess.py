"""The embedded path: the rig core and the controller core in one process, no DDS.

Per cycle it does exactly what the nodes do in lockstep (docs/architecture.md), with the
controller's own cycle object (impedance_controller.cycle.ControllerCycle, which the node drives
too), so the cycle logic exists once:

    s = rig.sample(); rig.truth()                           rig_sim publishes sample k (and truth: here its
                                                            tip, L(q), q' and contact force, read alone)
    x0 = profile.position(sec + nanosec * 1e-9)             trajectory_virtual answers /clock = t_k
    [answer] = cycle.offer_sample(t_k, s.q, s.f, x0)        impedance_controller pairs them by stamp
                                                            (offer of pots, joystick, x0 in one call) and
                                                            runs one cycle (velocity, eq. 23, clip)
    rig.command(answer.torque, sample_t=s.t); rig.advance_cycle()   rig_sim applies it (out at t_k + delay)

for every t_k < duration_s (the rig node stops when t >= duration_s). The message conversions
on the ROS path are float64 both ways, so the two paths give the same torques bit for bit
(tests/test_sweep.py checks it against the node graph). Here the values go as Python floats
(Rig.sample_values, x0 and the torque as tuples, Rig.command_values): the same float64s, no arrays.

Also here: the press-and-slide probe task (`ProbeProfile`), which the trajectory node cannot
stream (its profiles are circle, fixed and line), and the configuration helpers.
"""
from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import pymunk

from impedance_controller.cycle import ControllerCycle
from rig_bus.stamp import seconds, split_ns
from impedance_controller.params import ControllerConfig, config_path as controller_yaml
from impedance_controller.params import default_params as controller_defaults
from rig_sim.config import RigConfig
from rig_sim.mechanism import inverse_kinematics
from rig_sim.rig import Rig
from trajectory_virtual.params import config_path as trajectory_yaml, default_params as trajectory_defaults
from trajectory_virtual.profiles import CircleProfile, FixedPoint, LineProfile, profile_from_params, smoothstep

__all__ = [
    "ProbeProfile",
    "EmbeddedRun",
    "run_embedded",
    "configs",
    "package_defaults",
    "defaults_stamp",
    "normal_inertia",
    "reference_normal_inertia",
]


def _vec2(name: str, v: Any) -> tuple[float, float]:
    a = np.asarray(v, dtype=float)
    if a.shape != (2,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected 2 finite numbers (m), got {v!r}")
    return (float(a[0]), float(a[1]))


@dataclass(frozen=True)
class ProbeProfile:
    """Press-and-slide probe: approach along the barrier normal, press to a depth, slide along it.

    0 <= t < approach_s:  x0 = start + smoothstep(t / approach_s) (press - start)   (C1, rest to rest)
    then hold_s at press_m; then a slide along slide_velocity_mps whose speed ramps linearly
    from 0 over slide_ramp_s (position = its exact integral). Base frame, m, s, m/s.
    Defaults: from the rig's start (0, 0.25) straight up to 2 cm beyond the face y = 0.40 in
    1.5 s (0.12 m/s when it crosses the face, about the circle's 0.14 m/s), hold 1 s, slide
    at 5 cm/s in +x.
    """

    start_m: tuple[float, float] = (0.0, 0.25)       # m, x0(0) (put the rig's tip here)
    press_m: tuple[float, float] = (0.0, 0.42)       # m, x0 at the end of the approach
    approach_s: float = 1.5                          # s
    hold_s: float = 1.0                              # s
    slide_velocity_mps: tuple[float, float] = (0.05, 0.0)  # m/s, after the ramp
    slide_ramp_s: float = 0.25                       # s

    def __post_init__(self) -> None:
        object.__setattr__(self, "start_m", _vec2("probe.start_m", self.start_m))
        object.__setattr__(self, "press_m", _vec2("probe.press_m", self.press_m))
        object.__setattr__(self, "slide_velocity_mps", _vec2("probe.slide_velocity_mps", self.slide_velocity_mps))
        for name in ("approach_s", "hold_s", "slide_ramp_s"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0.0 or (name == "approach_s" and v == 0.0):
                bound = "> 0" if name == "approach_s" else ">= 0"
                raise ValueError(f"probe.{name}: must be finite and {bound} s, got {v!r}")
            object.__setattr__(self, name, v)

    def _slide_distance(self, ts: float) -> float:
        """Distance factor (s of full-speed travel) after ts s of sliding (linear speed ramp)."""
        r = self.slide_ramp_s
        if ts <= 0.0:
            return 0.0
        if r > 0.0 and ts < r:
            return 0.5 * ts * ts / r
        return ts - 0.5 * r

    def position(self, t: float) -> np.ndarray:
        """x0(t), m."""
        t = max(float(t), 0.0)
        a, p = np.array(self.start_m), np.array(self.press_m)
        if t < self.approach_s:
            return a + smoothstep(t / self.approach_s) * (p - a)
        ts = t - self.approach_s - self.hold_s
        return p + np.array(self.slide_velocity_mps) * self._slide_distance(ts)

    def velocity(self, t: float) -> np.ndarray:
        """x0'(t), m/s."""
        t = max(float(t), 0.0)
        if t < self.approach_s:
            u = t / self.approach_s
            return 6.0 * u * (1.0 - u) / self.approach_s * (np.array(self.press_m) - np.array(self.start_m))
        ts = t - self.approach_s - self.hold_s
        if ts <= 0.0:
            return np.zeros(2)
        f = min(ts / self.slide_ramp_s, 1.0) if self.slide_ramp_s > 0.0 else 1.0
        return f * np.array(self.slide_velocity_mps)


@dataclass(frozen=True, eq=False)
class EmbeddedRun:
    """One run on the embedded path, one row per controller cycle (base frame, SI)."""

    t: np.ndarray              # (N,) sample instants t_k, s
    q: np.ndarray              # (N, 2) pot angles as the A/D gave them, rad
    f_joystick: np.ndarray     # (N, 2) joystick reading, link-2 frame, N
    joystick_clipped: np.ndarray  # (N,) bool, a joystick axis at full scale
    x0: np.ndarray             # (N, 2) virtual position, m
    torque: np.ndarray         # (N, 2) published torque (clipped to +-torque_limit_nm), N m
    x: np.ndarray              # (N, 2) L(q) from the controller's model (what it believed), m
    force: np.ndarray          # (N, 2) R(q2) f_joystick, the reading in the base frame, N
    contact_force: np.ndarray  # (N, 2) true barrier force on the barrier (cycle average), N
    tip_true: np.ndarray       # (N, 2) true tip position, m
    link_end_true: np.ndarray  # (N, 2) true L(q), m
    qd_true: np.ndarray        # (N, 2) true joint rates, rad/s
    torque_clipped: np.ndarray  # (N,) bool, the law's torque exceeded the limit
    error: str = ""            # non-empty if the run stopped early (e.g. the physics failed)


def _stream_time(t_ns: int) -> float:
    """The trajectory node's stream time for /clock = t_ns: sec + nanosec * 1e-9 minus the first
    clock (0), s (rig_bus.stamp.seconds, as the node's to_s): x0 must be the node's to the bit."""
    return seconds(*split_ns(t_ns))


# profile -> {t_ns: (x0 m, y0 m)}: the x0 of a pure profile (a frozen dataclass whose position(t) depends on t
# alone) is the same in every run on it, and a sweep runs hundreds of cells per task.
_X0_MEMO: dict[Any, dict[int, tuple[float, float]]] = {}
_X0_MEMO_PROFILES = 16  # profiles kept; beyond it the memo starts afresh


def _x0_memo(profile: Any) -> dict[int, tuple[float, float]] | None:
    """The x0 memo of profile, or None for a profile not known to be pure (computed every cycle)."""
    if type(profile) not in (CircleProfile, FixedPoint, LineProfile, ProbeProfile):
        return None
    memo = _X0_MEMO.get(profile)
    if memo is None:
        if len(_X0_MEMO) >= _X0_MEMO_PROFILES:
            _X0_MEMO.clear()
        memo = _X0_MEMO[profile] = {}
    return memo


def run_embedded(
    rig_cfg: RigConfig,
    ctrl: ControllerConfig,
    profile: Any,
    duration_s: float,
    on_cycle: Callable[[Rig, int], None] | None = None,
) -> EmbeddedRun:
    """Run the rig and controller cores in lockstep for every t_k < duration_s.

    profile: anything with position(t) -> (2,) m (trajectory_virtual.profiles or ProbeProfile);
    its t is the rig's simulated time (the trajectory node's stream time in lockstep).
    on_cycle(rig, k): called after the command of sample k, before the physics advance (used to
    apply test forces; None on the ROS-equivalent path).
    A failure of the physics or a refused command ends the run early with `error` set.
    """
    if not isinstance(rig_cfg, RigConfig):
        raise ValueError(f"rig_cfg: expected a RigConfig, got {type(rig_cfg).__name__}")
    if not isinstance(ctrl, ControllerConfig):
        raise ValueError(f"ctrl: expected a ControllerConfig, got {type(ctrl).__name__}")
    d = float(duration_s)
    if not (math.isfinite(d) and d > 0.0):
        raise ValueError(f"duration_s: must be finite and > 0 s, got {duration_s!r}")
    if ctrl.mode != "lockstep":
        ctrl = dataclasses.replace(ctrl, mode="lockstep")  # the embedded path is lockstep by construction
    rig = Rig(rig_cfg)
    law_errors: list[str] = []
    cycle = ControllerCycle(ctrl, log=lambda level, msg, _t: law_errors.append(msg) if level == "error" else None)
    dur_ns = int(round(d * 1e9))
    # One row per cycle, its _ROW floats appended to one flat list and turned into arrays once at the end:
    # a numpy row assignment per column per cycle costs more than the controller's law, and a list of
    # small arrays per column costs more to stack than the flat floats. The values are the same float64s
    # either way (the arrays are built from them without arithmetic).
    rec: list[float] = []
    error = ""
    x0_memo = _x0_memo(profile)
    isfinite = math.isfinite
    cos, sin = math.cos, math.sin
    state_values = rig.mech.state_values
    counts = cycle.counts
    offer_sample = cycle.offer_sample
    sample_values = rig.sample_values
    command_values = rig.command_values
    contact_force_values = rig.contact_force_values
    advance_cycle = rig.advance_cycle
    try:
        while rig.t_ns < dur_ns:
            t_ns, q1, q2, f1, f2, f_clipped = sample_values()
            # the truth at t_k that the run records (rig.truth()'s tip, L(q), q', without its torques)
            _, _, w1, w2, tip1, tip2, _, _, le1, le2, _, _ = state_values()
            x0 = x0_memo.get(t_ns) if x0_memo is not None else None
            if x0 is None:
                x01, x02 = (float(v) for v in profile.position(_stream_time(t_ns)))
                x0 = (x01, x02)
                if x0_memo is not None:
                    x0_memo[t_ns] = x0
            else:
                x01, x02 = x0
            (ans,) = offer_sample(t_ns, (q1, q2), (f1, f2), x0)
            if counts["law_errors"]:  # the law refused its inputs (DomainError): the run is lost
                fault = cycle.last_law_fault
                if fault is not None and not isinstance(fault, (ValueError, ArithmeticError)):
                    # a plugin's own bug, not a verdict on the impedance: the cell is an error, not unstable
                    raise PluginLawError(f"law {ctrl.law!r} raised at t={rig.t:.3f} s: "
                                         f"{type(fault).__name__}: {fault}") from fault
                error = f"DomainError at t={rig.t:.3f} s: {law_errors[-1] if law_errors else 'law error'}"
                break
            tau1, tau2 = tau = ans.torque_values
            c2, s2 = cos(q2), sin(q2)
            belief = ans.law_values  # the law's numbers behind the state message: x, y = L(q) at [2], [3]
            cf1, cf2 = contact_force_values()
            t = t_ns * 1e-9  # Sample.t
            rec += (t, q1, q2, f1, f2, f_clipped, x01, x02, tau1, tau2, belief[2], belief[3],
                    c2 * f1 - s2 * f2, s2 * f1 + c2 * f2, cf1, cf2, tip1, tip2, le1, le2, w1, w2, ans.clipped)
            command_values(tau)  # for the current sample (t_k): Rig.command's default
            if on_cycle is not None:
                on_cycle(rig, len(rec) // _ROW - 1)
            advance_cycle()
            v = state_values()  # cached: the next sample reads the same state
            a1, a2, w1, w2 = v[0], v[1], v[2], v[3]
            if not (isfinite(a1) and isfinite(a2) and isfinite(w1) and isfinite(w2)):
                error = f"physics state not finite after t={rig.t:.3f} s"
                break
    except (ValueError, ArithmeticError) as exc:  # DomainError is a ValueError
        error = f"{type(exc).__name__} at t={rig.t:.3f} s: {exc}"

    table = np.array(rec, dtype=float).reshape(-1, _ROW)

    def col(i: int, width: int = 2) -> np.ndarray:
        return np.ascontiguousarray(table[:, i:i + width]) if width > 1 else np.ascontiguousarray(table[:, i])

    return EmbeddedRun(
        t=col(0, 1), q=col(1), f_joystick=col(3), joystick_clipped=col(5, 1) != 0.0, x0=col(6), torque=col(8),
        x=col(10), force=col(12), contact_force=col(14), tip_true=col(16), link_end_true=col(18), qd_true=col(20),
        torque_clipped=col(22, 1) != 0.0, error=error,
    )


_ROW = 23  # floats per cycle in run_embedded's record: its columns in EmbeddedRun's field order


# (stamp of the three YAMLs) -> (rig, controller, trajectory) defaults
_DEFAULTS: dict[tuple[tuple[str, int, int], ...], tuple[dict[str, Any], ...]] = {}
_YAML_PATHS: tuple[Path, Path, Path] | None = None


def _copy_params(d: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of a flat parameter dict whose list values are copies too (callers may change them)."""
    return {k: copy.deepcopy(v) if isinstance(v, (list, dict)) else v for k, v in d.items()}


def package_defaults() -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """The rig's, the controller's and the trajectory node's default parameters (dotted names), from
    their YAMLs. Parsed once per process and again only when a file changes (its path, mtime and
    size): parsing the three YAMLs costs a sweep cell more than its controller. Copies."""
    hit = _defaults_entry()[1]
    return _copy_params(hit[0]), _copy_params(hit[1]), _copy_params(hit[2])


def defaults_stamp() -> tuple[tuple[str, int, int], ...]:
    """(path, mtime ns, size) of the three default YAMLs: what package_defaults() were read from.
    A memo of anything built from the defaults keys on it (hogan_lab.stability.cells)."""
    return _defaults_entry()[0]


def _defaults_entry() -> tuple[tuple[tuple[str, int, int], ...], tuple[dict[str, Any], ...]]:
    global _YAML_PATHS

    def stamp_of(paths: tuple[Path, ...]) -> tuple[tuple[str, int, int], ...]:
        return tuple((str(p), st.st_mtime_ns, st.st_size) for p, st in ((p, Path(p).stat()) for p in paths))

    def look() -> tuple[Path, Path, Path]:
        return (RigConfig.default_yaml_path(), controller_yaml(), trajectory_yaml())

    if _YAML_PATHS is None:  # where the packages are does not change in a process; looking costs 40 us each
        _YAML_PATHS = look()
    try:
        stamp = stamp_of(_YAML_PATHS)
    except OSError:  # a file went away: look again (the lookup raises naming every place if it is gone)
        _YAML_PATHS = look()
        stamp = stamp_of(_YAML_PATHS)
    hit = _DEFAULTS.get(stamp)
    if hit is None:  # the stamp was taken before the read: a file changed meanwhile is read again next time
        hit = (RigConfig.default().to_dict(), controller_defaults(), trajectory_defaults())
        _DEFAULTS.clear()
        _DEFAULTS[stamp] = hit
    return stamp, hit


class PluginLawError(RuntimeError):
    """A plugin law raised something other than a refusal of its inputs (its own bug)."""


def configs(rig: Mapping[str, Any] | None = None, controller: Mapping[str, Any] | None = None,
            trajectory: Mapping[str, Any] | None = None) -> tuple[RigConfig, ControllerConfig, Any]:
    """Core objects from node parameters (dotted names, as in a Scenario's Variant); missing
    keys take the packages' defaults. Unknown keys raise ValueError naming them."""
    rdef, cdef, tdef = package_defaults()
    rflat = dict(rdef)
    for k, v in (rig or {}).items():
        if k == "use_sim_time":
            continue
        if k not in rdef:
            raise ValueError(f"rig.{k}: unknown parameter")
        rflat[k] = v
    cflat = dict(cdef)
    for k, v in (controller or {}).items():
        if k == "use_sim_time":
            continue
        if k not in cdef:
            raise ValueError(f"controller.{k}: unknown parameter")
        cflat[k] = v
    tflat = dict(tdef)
    tflat.update({k: v for k, v in (trajectory or {}).items() if k != "use_sim_time"})
    return RigConfig.from_dict(rflat), ControllerConfig.from_params(cflat), profile_from_params(tflat)


def normal_inertia(ctrl: ControllerConfig, tip_m: tuple[float, float], normal: tuple[float, float]) -> float:
    """m_n = 1 / (n^T Ma^-1 n), kg: the arm's end-point inertia along n at tip position tip_m
    (elbow q2 > q1), from the controller's model. See hogan_lab.stability.sampled for why this one."""
    m = ctrl.model
    q = np.array(inverse_kinematics(m.l1_m, m.l2_m, tuple(tip_m)))
    ma = m.endpoint_inertia(q)
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    return float(1.0 / (n @ np.linalg.solve(ma, n)))


def reference_normal_inertia(rig_cfg: RigConfig, ctrl: ControllerConfig) -> float:
    """m_n at the contact configuration of both tasks, kg: the point of the barrier face nearest
    the shoulder, (p . n) n, which for the default face y = 0.40 m is (0, 0.40), the middle of
    the circle's chord and the probe's press point."""
    p = np.asarray(rig_cfg.barrier.point_m, dtype=float)
    n = np.asarray(rig_cfg.barrier_normal, dtype=float)  # outward (towards the arm), unit
    foot = float(p @ n) * n
    return normal_inertia(ctrl, (float(foot[0]), float(foot[1])), (float(-n[0]), float(-n[1])))


def apparent_inertia(m_kg: float, force_feedback: bool, pulse_n: float = 2.0, pulse_cycles: int = 5,
                     tip_m: tuple[float, float] = (0.0, 0.40), normal: tuple[float, float] = (0.0, 1.0),
                     window_s: tuple[float, float] = (0.1, 0.5), friction: bool = False) -> dict[str, float]:
    """Eq. 24-25 measured: the apparent inertia along `normal` from the response to a force pulse.

    Free space (barrier off), K = B = 0, x0 at the tip; a force pulse of pulse_n N along n for
    pulse_cycles cycles is applied to the joystick tip body at every physics step (so the sensor
    sees it through its spring, as a hand pushing the tip would). The apparent
    inertia is P / dv, P = pulse_n * pulse_cycles * T (N s), dv the end-point speed along n, the
    slope of n . L(q_true) over `window_s` after the pulse's end. Joint friction is off by default
    (it would stop the slow drift; eq. 24-25 are about inertia). Expected: M (+ the 20 g tip, which
    lies outside the sensor) with force feedback; m_n + tip mass without.
    """
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    rig = {"barrier.enabled": False, "initial.tip_m": list(tip_m)}
    if not friction:
        rig.update({"arm.friction_viscous_nms": 0.0, "arm.friction_coulomb_nm": 0.0})
    ctrl = {"M": [m_kg, 0.0, 0.0, m_kg], "B": [0.0, 0.0, 0.0, 0.0], "K": [0.0, 0.0, 0.0, 0.0],
            "force_feedback": bool(force_feedback)}
    rig_cfg, ctrl_cfg, _ = configs(rig=rig, controller=ctrl)

    T = rig_cfg.timing.cycle_s
    k0 = 10  # start after 10 quiet cycles
    active = [False]
    fvec = (float(pulse_n * n[0]), float(pulse_n * n[1]))

    def tip_velocity(body: Any, gravity: Any, damping: float, dt: float) -> None:
        # the push acts at every physics step while active (pymunk clears forces after each step)
        if active[0]:
            body.force = fvec
        pymunk.Body.update_velocity(body, gravity, damping, dt)

    def push(r: Rig, k: int) -> None:
        if k == 0:
            r.mech.tip.velocity_func = tip_velocity
        active[0] = k0 <= k < k0 + pulse_cycles

    t_end = (k0 + pulse_cycles) * T + window_s[1] + 2 * T
    run = run_embedded(rig_cfg, ctrl_cfg, FixedPoint(tuple(tip_m)), t_end, on_cycle=push)
    if run.error:
        raise RuntimeError(f"apparent_inertia: the run failed: {run.error}")
    t_pulse_end = (k0 + pulse_cycles) * T
    sel = (run.t >= t_pulse_end + window_s[0]) & (run.t <= t_pulse_end + window_s[1])
    s = run.link_end_true[sel] @ n
    slope = float(np.polyfit(run.t[sel], s, 1)[0])
    P = pulse_n * pulse_cycles * T
    m_n = normal_inertia(ctrl_cfg, tip_m, tuple(n))
    return {"m_kg": float(m_kg), "force_feedback": bool(force_feedback), "impulse_Ns": P, "dv_mps": slope,
            "apparent_kg": P / slope if slope != 0 else math.inf, "m_n_kg": m_n,
            "tip_mass_kg": rig_cfg.joystick.tip_mass_kg,
            "expected_kg": (m_kg if force_feedback else m_n) + rig_cfg.joystick.tip_mass_kg}
