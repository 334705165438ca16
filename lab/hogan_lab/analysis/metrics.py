"""Metrics of one run of the test task against the ideal of fig. 2 (pure: arrays in, plain numbers out).

No ROS and no bag code: a caller (analyze, paper) reads a bag into a `RunData`
and calls `compute_metrics(run, ideal)`. Every number in the returned dict is a
plain float / int / bool / None (None = not defined for this run), so that
``json.dumps(metrics, allow_nan=False)`` works.

Conventions: forces are the force the end-point exerts ON the environment
(what the joystick reports), in the base frame, N; the normal force is
f_n = F . n with n the barrier normal into the barrier (`hogan_lab.analysis.ideal.Barrier`).
Every threshold below is a named constant with the reason for its value.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

import numpy as np

from hogan_lab.analysis.ideal import Barrier, IdealResult, ideal_for_task, simulate_ideal  # noqa: F401 (re-export)
from hogan_lab.base.nodeparams import default_params

__all__ = [
    "RunData",
    "RigConstants",
    "compute_metrics",
    "ideal_metrics",
    "contact_episodes",
    "format_table",
    "ideal_for_task",
]

# --- thresholds (each with its reason) ---------------------------------------------------------

# The rig's own numbers (joystick A/D resolution and full scale, reach, sample period) are
# not constants here: `RigConstants` takes them from the run's rig_sim configuration.
# Contact is "on" above max(CONTACT_ON_LSB LSB, NOISE_SIGMAS sigma of the free-motion
# normal force): 10 LSB (0.1 N) is well above quantisation (+-0.5 LSB) and far below the
# 3.3 N of sustained contact; 3 sigma keeps noise alone from crossing it (p ~ 1e-3 a sample).
CONTACT_ON_LSB = 10.0
NOISE_SIGMAS = 3.0
# "Off" below half of "on": hysteresis, so that noise on a force near the threshold
# does not chop one contact into several.
CONTACT_OFF_FRACTION = 0.5
# Two episodes closer than MIN_GAP_CYCLES sample periods T are one: a single sample under
# "off" (a gap of T) is not a bounce; two or more (a gap >= 2 T) are. 1.5 T lies midway, so
# that stamp jitter of up to T/2 does not change the count.
MIN_GAP_CYCLES = 1.5
# Settling after the ideal's first contact of an interval, excluded from "sustained
# contact": the impact transient of a real run lasts a few joystick periods
# (2 pi sqrt(0.5 kg / 10216 N/m) ~ 45 ms) plus the ~0.1 s of the target impedance's
# own transient (1 / (zeta wn) with zeta = 0.21, wn = 9.1 rad/s gives 0.53 s for full
# decay; 0.2 s is where the peak error has fallen to ~1/3). A stated choice: 0.2 s.
SETTLE_S = 0.2
# Contacts of the run are counted from IMPACT_MARGIN_S before the ideal's first contact
# to IMPACT_MARGIN_S after its last lift-off: a run lagging or leading the ideal by up
# to 0.3 s (33 cycles; the 9 ms delay is one) is still counted.
IMPACT_MARGIN_S = 0.3
# The free-motion noise is estimated before the ideal's first contact less this guard,
# so that the approach of a lagging/leading run does not count as noise.
NOISE_GUARD_S = 0.2
MIN_NOISE_SAMPLES = 10  # below this, no noise estimate (sigma = 0): the LSB floor applies
# Stability criteria:
# - the measured end-point L(q) can lie beyond the face only by the joystick deflection
#   (20 N full scale / 10216 N/m = 2 mm) plus pot quantisation (0.3 m * 1.5 mrad = 0.5 mm);
#   5 mm beyond the face means the tip went through the barrier model.
PENETRATION_MAX_M = 0.005
# - the arm cannot reach farther than l1 + l2 from the shoulder (RigConstants.workspace_radius_m).
# - "force below full scale most of the time": at most 5 % of samples at >= 99 % of full scale.
SATURATION_LEVEL = 0.99
SATURATION_FRACTION_MAX = 0.05
# - no growing oscillation: the RMS of (f_n - ideal f_n) in the second half of the sustained
#   contact may exceed that of the first half by at most 25 % (a steady oscillation sampled at
#   9 ms gives ratios ~1 +- 0.1); below the contact-on threshold it counts as noise, not growth.
GROWTH_RATIO_MAX = 1.25
# - final free-motion tracking error (RMS over the last FINAL_WINDOW_S of ideal free motion)
#   at most 2 cm: 20 % of the circle's radius; a stable run tracks to mm, a diverging one to dm.
FINAL_WINDOW_S = 0.5
FINAL_TRACKING_MAX_M = 0.02
# The oscillation is the residual (f_n - ideal f_n) minus its centred moving average over
# OSC_TREND_S: that removes the slow, systematic part (lag behind the ideal near lift-off,
# at the task's 0.25 Hz and the target impedance's 1.4 Hz: a 0.1 s boxcar passes 97 % of
# 1.4 Hz) and keeps contact oscillations (joystick-arm mode and the sampled loop, 10-55 Hz;
# the boxcar's first zero is at 10 Hz). Slower growing modes show in the tracking criteria.
OSC_TREND_S = 0.1
MIN_HALF_SAMPLES = 3  # fewer samples in a half of the sustained window: no growth test


def _arr(value: Any, name: str, cols: int | None) -> np.ndarray:
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"RunData.{name}: expected numbers, got {type(value).__name__}") from exc
    if cols is None and a.ndim != 1:
        raise ValueError(f"RunData.{name}: expected shape (N,), got {a.shape}")
    if cols is not None and (a.ndim != 2 or a.shape[1] != cols):
        raise ValueError(f"RunData.{name}: expected shape (N, {cols}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"RunData.{name}: must be finite (found NaN or inf)")
    return a


# The rig_sim parameters (flat dotted names) RigConstants is made of.
RIG_KEYS = ("adc.joy_full_scale_n", "adc.joy_bits", "arm.l1_m", "arm.l2_m", "timing.cycle_s")


@dataclass(frozen=True)
class RigConstants:
    """The rig's numbers the metrics depend on, from a rig_sim configuration (SI)."""

    joystick_lsb_n: float  # one count of the joystick force A/D, N (2 full scale / 2^bits)
    joystick_full_scale_n: float  # +- full scale of the joystick force A/D, N
    workspace_radius_m: float  # reach of the arm, l1 + l2, m
    cycle_s: float  # sample period T, s
    source: str = "bag"  # where the numbers came from (reported with the metrics)

    def __post_init__(self) -> None:
        for name in ("joystick_lsb_n", "joystick_full_scale_n", "workspace_radius_m", "cycle_s"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"RigConstants.{name}: must be a finite number > 0, got {v!r}")

    @classmethod
    def from_rig_params(cls, rig: Mapping[str, Any], defaults: Mapping[str, Any] | None = None,
                        source: str = "bag") -> "RigConstants":
        """From rig_sim parameters (dotted names). A key `rig` lacks is taken from `defaults` (the
        package's defaults), and `source` then names it; ValueError if neither has it."""
        missing = [k for k in RIG_KEYS if k not in rig]
        absent = [k for k in missing if defaults is None or k not in defaults]
        if absent:
            raise ValueError(f"rig parameters: {', '.join(absent)} missing (needed for the metrics)")
        p = {k: (rig[k] if k in rig else defaults[k]) for k in RIG_KEYS}  # type: ignore[index]
        full_scale = float(p["adc.joy_full_scale_n"])
        bits = p["adc.joy_bits"]
        if isinstance(bits, bool) or not isinstance(bits, int) or bits < 1:
            raise ValueError(f"rig parameter adc.joy_bits: must be an integer >= 1, got {bits!r}")
        if missing:
            source = f"{source}; package defaults for {', '.join(missing)}"
        return cls(2.0 * full_scale / 2.0**bits, full_scale, float(p["arm.l1_m"]) + float(p["arm.l2_m"]),
                   float(p["timing.cycle_s"]), source)

    @classmethod
    def package_defaults(cls) -> "RigConstants":
        """From rig_sim's default parameters (its config YAML): for a run whose configuration is unknown."""
        return cls.from_rig_params(default_params("rig_sim"), source="package defaults (rig_sim)")

    def as_dict(self) -> dict[str, Any]:
        return {"joystick_lsb_N": self.joystick_lsb_n, "joystick_full_scale_N": self.joystick_full_scale_n,
                "workspace_radius_m": self.workspace_radius_m, "cycle_s": self.cycle_s, "source": self.source}


@dataclass(frozen=True, eq=False)
class RunData:
    """One run of the test task as arrays on its sample instants (base frame, SI).

    `x` is the end-point path used for the geometric metrics: the measured L(q)
    from the pots, or the true tip (then say so in `label`); `tip_true` may hold
    the other. `force` is the interface force as the joystick reports it, rotated
    into the base frame with the measured link-2 angle.
    """

    t: np.ndarray  # (N,) sample instants, strictly increasing, s
    x: np.ndarray  # (N, 2) end-point path, base frame, m
    force: np.ndarray  # (N, 2) interface force on the environment, base frame, N
    x0: np.ndarray  # (N, 2) virtual position, base frame, m
    torque: np.ndarray | None = None  # (N, 2) motor torques (tau1, tau2), N m
    contact_force: np.ndarray | None = None  # (N, 2) true barrier contact force on the barrier, base frame, N
    tip_true: np.ndarray | None = None  # (N, 2) true tip position, base frame, m
    label: str = ""  # free text, e.g. "fig. 3: force feedback on"

    def __post_init__(self) -> None:
        t = _arr(self.t, "t", None)
        if t.size < 2:
            raise ValueError(f"RunData.t: need at least 2 samples, got {t.size}")
        if np.any(np.diff(t) <= 0.0):
            raise ValueError("RunData.t: must be strictly increasing")
        object.__setattr__(self, "t", t)
        for name in ("x", "force", "x0", "torque", "contact_force", "tip_true"):
            v = getattr(self, name)
            if v is None and name in ("torque", "contact_force", "tip_true"):
                continue
            a = _arr(v, name, 2)
            if a.shape[0] != t.size:
                raise ValueError(f"RunData.{name}: expected {t.size} rows (one per t), got {a.shape[0]}")
            object.__setattr__(self, name, a)

    @classmethod
    def from_ideal(cls, ideal: IdealResult, label: str = "ideal") -> "RunData":
        """The ideal as a run (its continuous force as the interface and contact force)."""
        return cls(t=ideal.t, x=ideal.x, force=ideal.force, x0=ideal.x0, contact_force=ideal.force,
                   tip_true=ideal.x, label=label)


# --- helpers ------------------------------------------------------------------------------------


def num(v: Any) -> float | None:
    """A plain float, or None if not finite / missing."""
    if v is None:
        return None
    f = float(v)
    return f if math.isfinite(f) else None


def rms(a: np.ndarray) -> float | None:
    """Root mean square of a, None if a is empty."""
    return float(np.sqrt(np.mean(np.square(a)))) if a.size else None


def _in_intervals(t: np.ndarray, intervals: Iterable[tuple[float, float]], t_end: float) -> np.ndarray:
    """Mask of t inside any [on, off) (the last one closed at the run's end)."""
    m = np.zeros(t.shape, dtype=bool)
    for on, off in intervals:
        m |= (t >= on) & ((t < off) | ((off >= t_end) & (t <= off)))
    return m


def moving_average(t: np.ndarray, r: np.ndarray, window_s: float) -> np.ndarray:
    """Centred moving average of r over window_s (the window shrinks at the ends, and to the
    series' length when the series is shorter than the window)."""
    dt = float(np.median(np.diff(t))) if t.size > 1 else window_s
    # np.convolve 'same' returns the kernel's length for a series shorter than the kernel
    half = min(max(int(round(0.5 * window_s / dt)), 1), (r.size - 1) // 2)
    if half < 1:
        return np.full_like(r, float(np.mean(r)) if r.size else 0.0)
    kernel = np.ones(2 * half + 1)
    return np.convolve(r, kernel, mode="same") / np.convolve(np.ones_like(r), kernel, mode="same")


def contact_episodes(t: np.ndarray, fn: np.ndarray, on_n: float, off_n: float,
                     min_gap_s: float) -> list[tuple[float, float]]:
    """Contact episodes (t_rise, t_fall) of a normal-force history fn(t) [N] with hysteresis.

    An episode starts at the first sample with fn > on_n and ends at the first
    later sample with fn < off_n (t_fall = that sample's time; t[-1] if it never
    ends). Episodes whose gap t_rise(k+1) - t_fall(k) < min_gap_s are merged.
    """
    if not (off_n <= on_n):
        raise ValueError(f"off_n: must be <= on_n ({on_n} N), got {off_n} N")
    eps: list[list[float]] = []
    on = False
    # Python floats (the same values), not numpy scalars: several times cheaper per sample
    for ti, fi in zip(np.asarray(t, dtype=float).tolist(), np.asarray(fn, dtype=float).tolist()):
        if not on and fi > on_n:
            on = True
            if eps and ti - eps[-1][1] < min_gap_s:
                eps[-1][1] = math.inf  # merged: continues
            else:
                eps.append([float(ti), math.inf])
        elif on and fi < off_n:
            on = False
            eps[-1][1] = float(ti)
    return [(a, float(t[-1]) if b == math.inf else b) for a, b in eps]


def _ideal_window_impulse(ideal: IdealResult) -> float | None:
    """The ideal's impulse on the barrier over its first SETTLE_S of contact, N s: the first
    impact's delta plus the integral of its continuous normal force over that window."""
    iv = ideal.contact_intervals
    if not iv or not ideal.impacts:
        return None
    w = (ideal.t >= iv[0][0]) & (ideal.t <= iv[0][0] + SETTLE_S)
    cont = float(np.trapezoid(ideal.normal_force[w], ideal.t[w])) if w.sum() >= 2 else 0.0
    return num(ideal.impacts[0][1] + cont)


def ideal_metrics(ideal: IdealResult) -> dict[str, Any]:
    """The ideal's own numbers (keys prefixed "ideal_"), on its own grid."""
    iv = ideal.contact_intervals
    fn = ideal.normal_force
    sus = _in_intervals(ideal.t, [(a + SETTLE_S, b) for a, b in iv if b > a + SETTLE_S], ideal.t_end_s)
    depth = ideal.depth
    return {
        "ideal_n_impacts": len(ideal.impacts),
        "ideal_n_extra_impacts": max(len(ideal.impacts) - 1, 0),
        "ideal_impact_impulse_Ns": num(ideal.impacts[0][1]) if ideal.impacts else None,
        "ideal_impact_window_impulse_Ns": _ideal_window_impulse(ideal),
        "ideal_first_contact_s": num(iv[0][0]) if iv else None,
        "ideal_last_liftoff_s": num(iv[-1][1]) if iv else None,
        "ideal_peak_normal_force_sustained_N": num(fn[sus].max()) if sus.any() else None,
        "ideal_mean_normal_force_sustained_N": num(fn[sus].mean()) if sus.any() else None,
        "ideal_chord_rms_m": rms(depth[sus]) if sus.any() else None,
    }


# --- the metrics --------------------------------------------------------------------------------


def compute_metrics(
    run: RunData,
    ideal: IdealResult,
    barrier: Barrier | None = None,
    rig: RigConstants | None = None,
    *,
    force_source: str = "interface",
) -> dict[str, Any]:
    """Metrics of `run` against `ideal` (the ideal is linearly interpolated onto run.t).

    barrier: default ideal.barrier. rig: the rig's joystick LSB and full scale, reach and
    sample period T from the run's configuration (None: rig_sim's package defaults, and the
    output's "rig_constants" says so). force_source: "interface" (run.force,
    what the paper plots) or "contact" (run.contact_force, the truth).

    Definitions (f_n = F . n, N; the ideal's contact intervals [on, off)):
    - contact_on_threshold_N = max(CONTACT_ON_LSB * lsb, NOISE_SIGMAS * sigma), sigma the
      std of f_n over run samples before (ideal first contact - NOISE_GUARD_S);
      off threshold = CONTACT_OFF_FRACTION of it. Episodes: `contact_episodes`, gaps < MIN_GAP_CYCLES T merged.
    - n_contacts: episodes rising within [ideal first on - IMPACT_MARGIN_S, ideal last off +
      IMPACT_MARGIN_S] (the whole run if the ideal never touches); n_extra_impacts =
      n_contacts - 1 (>= 0): the separate impacts after the first contact.
    - peak_impact_force_N: max f_n over [first counted rise, + SETTLE_S].
    - impact_excess_impulse_Ns: integral of (f_n - ideal f_n) over one sample before that
      rise to SETTLE_S after it: the run's counterpart of the ideal's delta impulse (the
      impulse above the ideal's continuous force; not the impact's impulse, and negative
      when the run pushes less than the ideal over the window, as without force feedback).
    - impact_impulse_Ns: integral of f_n over the same window: the impulse the barrier
      received in the first SETTLE_S of contact; the ideal's counterpart
      (ideal_impact_window_impulse_Ns) is its delta plus its continuous force over its
      first SETTLE_S of contact.
    - sustained contact: every ideal interval minus its first SETTLE_S.
      force_rms_error_N = RMS |F - F_ideal| there; normal_force_rms_error_N = RMS (f_n - ideal f_n);
      peak_normal_force_sustained_N = max f_n there.
    - chord_rms_m / chord_max_abs_m: RMS / max |n . (x - p_b)| over the sustained contact
      (the path's deviation from the chord while the ideal is on the barrier).
    - free_rms_error_m: RMS |x - x_ideal| over samples where the ideal is free;
      approach_rms_error_m: the same before the ideal's first contact;
      final_free_rms_error_m: over the last FINAL_WINDOW_S of the run where the ideal is free.
    - stable = all of: |x| <= workspace radius (else "beyond_reach"), depth <= PENETRATION_MAX_M
      (else "through_barrier"),
      not saturated (fraction of samples with |F| >= SATURATION_LEVEL * full scale <=
      SATURATION_FRACTION_MAX), not growing (growth_ratio = RMS of the oscillation, (f_n - ideal f_n) less its
      OSC_TREND_S moving average, over the second half of the first sustained interval /
      that over the first half <= GROWTH_RATIO_MAX, or the
      second half's RMS below the on threshold; growth_ratio None when both halves are below it),
      final_free_rms_error_m <= FINAL_TRACKING_MAX_M
      (if defined). unstable_reasons lists the failed criteria.
    The ideal's own numbers are included (keys "ideal_...").
    """
    barrier, rig = _check_inputs(run, ideal, barrier, rig)
    F = _force(run, force_source)
    n = barrier.n
    t = run.t
    t_end = float(t[-1])
    # The ideal on the run's instants.
    xi = np.column_stack([np.interp(t, ideal.t, ideal.x[:, k]) for k in range(2)])
    Fi = np.column_stack([np.interp(t, ideal.t, ideal.force[:, k]) for k in range(2)])
    iv = [(a, b) for a, b in ideal.contact_intervals]
    horizon = max(t_end, ideal.t_end_s)
    ideal_on = _in_intervals(t, iv, horizon)
    fn = F @ n
    fni = Fi @ n
    t_first_ideal = iv[0][0] if iv else t_end
    path_depth = np.asarray(barrier.depth(run.x))

    out: dict[str, Any] = {"label": run.label, "force_source": force_source, "n_samples": int(t.size)}
    contact = _contact_detection(t, fn, iv, t_first_ideal, rig)
    out.update(contact.as_dict())
    out.update(_impact(t, fn, fni, contact.counted))
    sus_iv = [(a + SETTLE_S, b) for a, b in iv if b > a + SETTLE_S]
    out.update(_sustained_contact(_in_intervals(t, sus_iv, horizon), F, Fi, fn, fni, path_depth))
    out.update(_free_motion(t, run.x, xi, ideal_on, t_first_ideal, t_end))
    out.update(_stability(t, run.x, F, fn, fni, path_depth, sus_iv, contact.on_thr, rig,
                          out["final_free_rms_error_m"]))
    out["rig_constants"] = rig.as_dict()

    out.update(ideal_metrics(ideal))
    return out


def _check_inputs(run: RunData, ideal: IdealResult, barrier: Barrier | None,
                  rig: RigConstants | None) -> tuple[Barrier, RigConstants]:
    """compute_metrics' arguments checked (ValueError), the barrier and rig defaults filled in."""
    if not isinstance(run, RunData):
        raise ValueError(f"run: expected a RunData, got {type(run).__name__}")
    if not isinstance(ideal, IdealResult):
        raise ValueError(f"ideal: expected an IdealResult, got {type(ideal).__name__}")
    barrier = ideal.barrier if barrier is None else barrier
    if not isinstance(barrier, Barrier):
        raise ValueError(f"barrier: expected a Barrier, got {barrier!r}")
    rig = RigConstants.package_defaults() if rig is None else rig
    if not isinstance(rig, RigConstants):
        raise ValueError(f"rig: expected a RigConstants, got {rig!r}")
    return barrier, rig


def _force(run: RunData, force_source: str) -> np.ndarray:
    """The (N, 2) force the metrics use: the interface's (run.force) or the true contact force."""
    if force_source == "interface":
        return run.force
    if force_source == "contact":
        if run.contact_force is None:
            raise ValueError("force_source: 'contact' needs run.contact_force, which is None")
        return run.contact_force
    raise ValueError(f"force_source: must be 'interface' or 'contact', got {force_source!r}")


@dataclass
class _Contacts:
    """The contact detection of a run: its thresholds, every episode and those counted as contacts."""

    sigma: float  # N, the noise of f_n before the ideal's first contact
    on_thr: float  # N
    off_thr: float  # N
    episodes: list[tuple[float, float]]
    counted: list[tuple[float, float]]

    def as_dict(self) -> dict[str, Any]:
        counted = self.counted
        return {
            "noise_sigma_N": num(self.sigma),
            "contact_on_threshold_N": num(self.on_thr),
            "contact_off_threshold_N": num(self.off_thr),
            "n_episodes_total": len(self.episodes),
            "n_contacts": len(counted),
            "n_extra_impacts": max(len(counted) - 1, 0),
            "first_contact_s": num(counted[0][0]) if counted else None,
            "last_liftoff_s": num(counted[-1][1]) if counted else None,
        }


def _contact_detection(t: np.ndarray, fn: np.ndarray, iv: list[tuple[float, float]], t_first_ideal: float,
                       rig: RigConstants) -> _Contacts:
    """Thresholds from the noise before the ideal's first contact, the episodes, and those rising within
    IMPACT_MARGIN_S of the ideal's contact (every one if the ideal never touches)."""
    quiet = t < t_first_ideal - NOISE_GUARD_S
    sigma = float(np.std(fn[quiet])) if quiet.sum() >= MIN_NOISE_SAMPLES else 0.0
    on_thr = max(CONTACT_ON_LSB * rig.joystick_lsb_n, NOISE_SIGMAS * sigma)
    off_thr = CONTACT_OFF_FRACTION * on_thr
    episodes = contact_episodes(t, fn, on_thr, off_thr, MIN_GAP_CYCLES * rig.cycle_s)
    if iv:
        w0, w1 = iv[0][0] - IMPACT_MARGIN_S, iv[-1][1] + IMPACT_MARGIN_S
    else:
        w0, w1 = -math.inf, math.inf
    counted = [e for e in episodes if w0 <= e[0] <= w1]
    return _Contacts(sigma, on_thr, off_thr, episodes, counted)


def _impact(t: np.ndarray, fn: np.ndarray, fni: np.ndarray, counted: list[tuple[float, float]]) -> dict[str, Any]:
    """Peak force and impulses over the first SETTLE_S of the first counted contact (None without one)."""
    if not counted:
        return {"peak_impact_force_N": None, "impact_excess_impulse_Ns": None, "impact_impulse_Ns": None}
    r0 = counted[0][0]
    win = (t >= r0) & (t <= r0 + SETTLE_S)
    out = {"peak_impact_force_N": num(fn[win].max())}
    i0 = max(int(np.searchsorted(t, r0)) - 1, 0)
    i1 = int(np.searchsorted(t, r0 + SETTLE_S, side="right"))
    ex = fn[i0:i1] - fni[i0:i1]
    out["impact_excess_impulse_Ns"] = num(np.trapezoid(ex, t[i0:i1])) if i1 - i0 >= 2 else None
    out["impact_impulse_Ns"] = num(np.trapezoid(fn[i0:i1], t[i0:i1])) if i1 - i0 >= 2 else None
    return out


def _sustained_contact(sus: np.ndarray, F: np.ndarray, Fi: np.ndarray, fn: np.ndarray, fni: np.ndarray,
                       path_depth: np.ndarray) -> dict[str, Any]:
    """Force errors, peak normal force and chord deviation over the sustained contact (mask `sus`)."""
    return {
        "n_sustained_samples": int(sus.sum()),
        "force_rms_error_N": rms(np.linalg.norm(F[sus] - Fi[sus], axis=1)),
        "normal_force_rms_error_N": rms(fn[sus] - fni[sus]),
        "peak_normal_force_sustained_N": num(fn[sus].max()) if sus.any() else None,
        "chord_rms_m": rms(path_depth[sus]),
        "chord_max_abs_m": num(np.abs(path_depth[sus]).max()) if sus.any() else None,
    }


def _free_motion(t: np.ndarray, x: np.ndarray, xi: np.ndarray, ideal_on: np.ndarray, t_first_ideal: float,
                 t_end: float) -> dict[str, Any]:
    """Tracking errors |x - x_ideal| where the ideal is free: all of it, the approach, the final window."""
    free = ~ideal_on
    err = np.linalg.norm(x - xi, axis=1)
    final = free & (t >= t_end - FINAL_WINDOW_S)
    return {
        "free_rms_error_m": rms(err[free]),
        "approach_rms_error_m": rms(err[free & (t < t_first_ideal)]),
        "final_free_rms_error_m": rms(err[final]),
    }


def _growth_ratio(t: np.ndarray, fn: np.ndarray, fni: np.ndarray, sus_iv: list[tuple[float, float]],
                  on_thr: float) -> tuple[float | None, bool]:
    """(growth ratio of the oscillation over the first sustained interval, None when not defined; whether
    it grows beyond GROWTH_RATIO_MAX above the on threshold)."""
    if not sus_iv:
        return None, False
    a, b = sus_iv[0]
    m1 = (t >= a) & (t < 0.5 * (a + b))
    m2 = (t >= 0.5 * (a + b)) & (t < b)
    if m1.sum() < MIN_HALF_SAMPLES or m2.sum() < MIN_HALF_SAMPLES:
        return None, False
    msus = (t >= a) & (t < b)
    osc = np.zeros_like(fn)
    r = fn[msus] - fni[msus]
    osc[msus] = r - moving_average(t[msus], r, OSC_TREND_S)
    rms1 = rms(osc[m1]) or 0.0
    rms2 = rms(osc[m2]) or 0.0
    if not (rms2 > on_thr or rms1 > on_thr):  # both halves are at noise level: no ratio
        return None, False
    growth = rms2 / rms1 if rms1 > 0.0 else math.inf
    return growth, growth > GROWTH_RATIO_MAX and rms2 > on_thr


def _stability(t: np.ndarray, x: np.ndarray, F: np.ndarray, fn: np.ndarray, fni: np.ndarray,
               path_depth: np.ndarray, sus_iv: list[tuple[float, float]], on_thr: float, rig: RigConstants,
               final_err: float | None) -> dict[str, Any]:
    """The stability criteria (compute_metrics' docstring): the numbers, `stable` and the failed ones."""
    reasons: list[str] = []
    r_max = float(np.linalg.norm(x, axis=1).max())
    if r_max > rig.workspace_radius_m:
        reasons.append("beyond_reach")
    if float(path_depth.max()) > PENETRATION_MAX_M:
        reasons.append("through_barrier")
    sat_frac = float(np.mean(np.linalg.norm(F, axis=1) >= SATURATION_LEVEL * rig.joystick_full_scale_n))
    if sat_frac > SATURATION_FRACTION_MAX:
        reasons.append("force_saturated")
    growth, growing = _growth_ratio(t, fn, fni, sus_iv, on_thr)
    if growing:
        reasons.append("growing_oscillation")
    if final_err is not None and final_err > FINAL_TRACKING_MAX_M:
        reasons.append("final_tracking_error")
    return {
        "max_radius_m": num(r_max),
        "max_penetration_m": num(path_depth.max()),
        "saturated_fraction": num(sat_frac),
        "growth_ratio": None if growth is None or not math.isfinite(growth) else float(growth),
        "stable": not reasons,
        "unstable_reasons": reasons,
    }


# --- terminal table -----------------------------------------------------------------------------

# (row label, run key, ideal key or a fixed ideal value, scale, format)
_ROWS: list[tuple[str, str, Any, float, str]] = [
    ("stable", "stable", True, 1.0, "b"),
    ("contacts (episodes)", "n_contacts", "ideal_n_impacts", 1.0, "d"),
    ("extra impacts after first", "n_extra_impacts", "ideal_n_extra_impacts", 1.0, "d"),
    ("first contact [s]", "first_contact_s", "ideal_first_contact_s", 1.0, ".3f"),
    ("last lift-off [s]", "last_liftoff_s", "ideal_last_liftoff_s", 1.0, ".3f"),
    ("peak impact force [N]", "peak_impact_force_N", None, 1.0, ".3f"),
    (f"impulse, first {SETTLE_S:g} s of contact [N s]", "impact_impulse_Ns", "ideal_impact_window_impulse_Ns",
     1.0, ".4f"),
    # Not the impact's impulse: what the run pushed above the ideal's continuous force over that
    # window; its ideal counterpart is the ideal's delta impulse.
    ("excess impulse over ideal f_n [N s]", "impact_excess_impulse_Ns", "ideal_impact_impulse_Ns", 1.0, ".4f"),
    ("peak sustained f_n [N]", "peak_normal_force_sustained_N", "ideal_peak_normal_force_sustained_N", 1.0, ".3f"),
    ("RMS force error [N]", "force_rms_error_N", 0.0, 1.0, ".3f"),
    ("RMS normal force error [N]", "normal_force_rms_error_N", 0.0, 1.0, ".3f"),
    ("chord RMS deviation [mm]", "chord_rms_m", "ideal_chord_rms_m", 1e3, ".3f"),
    ("chord max deviation [mm]", "chord_max_abs_m", 0.0, 1e3, ".3f"),
    ("free-motion RMS error [mm]", "free_rms_error_m", 0.0, 1e3, ".3f"),
    ("final free RMS error [mm]", "final_free_rms_error_m", 0.0, 1e3, ".3f"),
    ("growth ratio (2nd/1st half)", "growth_ratio", None, 1.0, ".2f"),
    ("contact threshold [N]", "contact_on_threshold_N", None, 1.0, ".3f"),
]


def _fmt(v: Any, scale: float, fmt: str) -> str:
    if v is None:
        return "-"
    if fmt == "b":
        return "yes" if v else "NO"
    if fmt == "d":
        return str(int(v))
    return format(float(v) * scale, fmt)


def format_table(metrics_by_run: Mapping[str, Mapping[str, Any]]) -> str:
    """A fixed-width table: one row per metric, a column for the ideal and one per run.

    All runs are taken to share one ideal (that of the first run, or of an entry
    made by `ideal_metrics`).
    """
    if not metrics_by_run:
        raise ValueError("metrics_by_run: empty")
    # An entry holding only the ideal's numbers (`ideal_metrics`) fills the ideal column
    # and gets no column of its own; otherwise the first run's "ideal_" keys do.
    only_ideal = [k for k, m in metrics_by_run.items() if m and all(str(q).startswith("ideal_") for q in m)]
    names = [k for k in metrics_by_run if k not in only_ideal]
    first = metrics_by_run[only_ideal[0]] if only_ideal else metrics_by_run[names[0]] if names else {}
    header = ["metric", "ideal"] + names
    rows = []
    for label, key, ideal_ref, scale, fmt in _ROWS:
        iv = first.get(ideal_ref) if isinstance(ideal_ref, str) else ideal_ref
        cells = [label, _fmt(iv, scale, fmt)]
        cells += [_fmt(metrics_by_run[r].get(key), scale, fmt) for r in names]
        rows.append(cells)
    reasons = [", ".join(metrics_by_run[r].get("unstable_reasons") or []) or "-" for r in names]
    rows.append(["unstable because", "-"] + reasons)
    widths = [max(len(str(row[c])) for row in [header] + rows) for c in range(len(header))]
    lines = ["  ".join(str(h).ljust(widths[c]) if c == 0 else str(h).rjust(widths[c])
                       for c, h in enumerate(row)) for row in [header] + rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
