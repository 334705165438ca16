"""Stability criterion of one run: 'stable', 'chattering' or 'divergent', with the numbers behind it.

Pure (numpy/scipy). Works on anything with the fields of metrics.RunData (t, x, force, x0,
contact_force): an embedded run or a run read from a bag, so both paths are judged alike.

Definitions (n = barrier normal into the barrier, p_b a point of its face, SI units):

- The expected contact comes from the ideal along n: the target impedance
  M y'' + B y' + K (y - y0(t)) = -lambda, y <= y_b, inelastic (`normal_ideal`). With isotropic M,
  B, K and a frictionless face the normal motion of the 2-D ideal (hogan_lab.analysis.ideal) decouples,
  so this 1-D integration gives the same touch time; once on the face it stays there while x0
  is beyond it, with lambda = K (y0 - y_b).
- sustained window: samples where the ideal is in contact, at least SETTLE_S after its first
  touch, and its force K depth(x0) >= F_SUSTAINED_MIN_N.
- free window: samples where the ideal is not in contact, at least FREE_GUARD_S away from any
  ideal contact interval.
- osc_free_rms_m: RMS over the free window of the measured end-point L(q) minus its centred
  moving average over TREND_S (both axes): the oscillation, not the slow tracking.
- contact episodes of the TRUE barrier force (cycle average), hysteresis CONTACT_ON_N /
  CONTACT_OFF_N, gaps < MIN_GAP_CYCLES sample periods merged. losses_sustained = episodes that end inside the
  sustained window (the tip left the barrier while the ideal presses).
- force_osc_ratio: RMS over the sustained window of the joystick normal force minus its
  TREND_S moving average, divided by the mean ideal normal force there.
- spectrum: the frequency of the largest peak of that high-passed force (Hz), and the share of
  its power within +-1 bin of the peak.

Labels:
  divergent  - the run stopped (physics failed, torque refused), or osc_free_rms_m > OSC_FREE_MAX_M
               (free motion itself oscillates: the free-motion loop is unstable).
  chattering - not divergent, and in the sustained window losses_sustained >= MIN_LOSSES or
               force_osc_ratio > FORCE_OSC_MAX (sustained contact chatter), or no true contact
               at all while the ideal presses (the tip stays off the barrier).
  stable     - neither.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
from scipy.linalg import expm

from hogan_lab.analysis.ideal import Barrier
from hogan_lab.analysis.metrics import MIN_GAP_CYCLES, contact_episodes, moving_average, num, rms

__all__ = ["Verdict", "classify", "normal_ideal", "LABELS"]

LABELS = ("stable", "chattering", "divergent")

# --- thresholds, each with its reason ------------------------------------------------------------
# 12-bit pots over 2 pi: 1.53 mrad, i.e. 0.46 mm at the 0.3 m links; the high-passed residual of a
# smooth motion is quantisation only (~0.2 mm RMS for two joints). 2 mm RMS is ten times that, and
# far below the cm-sized oscillation a free-motion instability reaches when the torques saturate.
OSC_FREE_MAX_M = 0.002
# The trend removed: a centred 0.1 s boxcar passes the task (0.25 Hz) and the target impedance's
# own modes below ~3 Hz, and stops the sampled loop's modes (10-55 Hz; its first zero is 10 Hz).
TREND_S = 0.1
# The impact transient excluded from "sustained": the paper's fig. 4 bounces last a few tenths of
# a second (target mode 1/(zeta w_n) ~ 0.5 s at M = 0.8 kg, B = 3 N s/m, K = 65.67 N/m); 0.5 s.
SETTLE_S = 0.5
# Only where the ideal presses with at least 0.5 N (51 joystick LSB): a loss of contact there
# cannot be a graze at noise level.
F_SUSTAINED_MIN_N = 0.5
# Contact on/off on the true barrier force: 0.1 N / 0.05 N (10 / 5 joystick LSB, as metrics.py).
CONTACT_ON_N = 0.1
CONTACT_OFF_N = 0.05
# Two losses of contact while the ideal presses make a pattern (one can be a last settling bounce).
MIN_LOSSES = 2
# A quiet contact has a force ripple of a few % of its mean (quantisation, the slide); a contact
# oscillation that just reaches lift-off in each period has RMS 1/sqrt(2) ~ 0.71 of the mean.
# 0.3 sits between them: a ripple of +-40 % peak around the commanded force is chatter.
FORCE_OSC_MAX = 0.3
# Free window guard around ideal contact: the impact and lift-off transients are not free motion.
FREE_GUARD_S = 0.2
MIN_WINDOW_SAMPLES = 8  # fewer samples: the window's numbers are None (not judged)
IDEAL_SUBSTEPS = 9  # sub-steps per sample for the 1-D ideal (1 ms at T = 9 ms)


@dataclass(frozen=True)
class Verdict:
    """A cell's label and the numbers behind it (plain floats / ints / None, JSON-ready)."""

    label: str                 # 'stable' | 'chattering' | 'divergent'
    reasons: tuple[str, ...]   # the criteria that fired
    numbers: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"label": self.label, "reasons": list(self.reasons), **self.numbers}


def normal_ideal(t: np.ndarray, depth0: np.ndarray, m_kg: float, b_nspm: float, k_npm: float,
                 depth_start: float) -> tuple[np.ndarray, np.ndarray]:
    """The ideal along n on the samples t: (in_contact (N,) bool, normal force (N,) N).

    depth0: depth of x0 beyond the face at t (m, > 0 beyond); depth_start: the end-point's depth
    at t[0] (m, <= 0). Exact discretisation of M y'' + B y' + K y = K y0 over sub-steps with y0
    linearly interpolated and held per sub-step; y reaching the face is an inelastic impact.
    """
    n = t.size
    on = np.zeros(n, dtype=bool)
    lam = np.zeros(n)
    if n == 0:
        return on, lam
    dt = float(np.median(np.diff(t))) / IDEAL_SUBSTEPS if n > 1 else 1e-3
    p11, p12, p21, p22, g1, g2 = _ideal_step(float(m_kg), float(b_nspm), float(k_npm), dt)
    # Plain Python floats in the loop (numpy scalars cost several times more per operation): the same
    # IEEE operations in the same order as the array form, so the same bits.
    d0 = np.asarray(depth0, dtype=float)
    d = d0.tolist()
    on_l = [False] * n
    S = IDEAL_SUBSTEPS
    halves = [j + 0.5 for j in range(S)]
    h_first, h_last = halves[0], halves[-1]
    y, v = float(depth_start), 0.0
    contact = y >= 0.0
    for i in range(n):
        di = d[i]
        if contact and di <= 0.0:
            contact = False
        on_l[i] = contact
        if i + 1 == n:
            break
        step = d[i + 1] - di
        # u is monotonic over the sub-steps: on the face with u > 0 at both ends, it stays there
        if contact and di + step * h_first / S > 0.0 and di + step * h_last / S > 0.0:
            continue
        for h in halves:
            u = di + step * h / S
            if contact:
                if u <= 0.0:
                    contact = False
                else:
                    continue
            y, v = p11 * y + p12 * v + g1 * u, p21 * y + p22 * v + g2 * u
            if y >= 0.0:
                y, v = 0.0, 0.0
                contact = u > 0.0
    on[:] = on_l
    lam = np.where(on, k_npm * d0, 0.0)
    return on, lam


@lru_cache(maxsize=1024)
def _ideal_step(m_kg: float, b_nspm: float, k_npm: float, dt: float) -> tuple[float, ...]:
    """(p11, p12, p21, p22, g1, g2): the exact step of dt s of M y'' + B y' + K y = K u, u held (the
    matrix exponential of the augmented system); per (M, B, K, dt), as the sweep repeats them."""
    A = np.array([[0.0, 1.0], [-k_npm / m_kg, -b_nspm / m_kg]])
    aug = np.zeros((3, 3))
    aug[:2, :2] = A
    aug[1, 2] = k_npm / m_kg
    E = expm(aug * dt)
    return tuple(float(E[i, j]) for i, j in ((0, 0), (0, 1), (1, 0), (1, 1), (0, 2), (1, 2)))


def classify(run: Any, barrier: Barrier, m_kg: float, b_nspm: float, k_npm: float,
             error: str = "") -> Verdict:
    """Label one run (isotropic target M = m_kg, B, K) against the barrier (normal INTO it)."""
    if not isinstance(barrier, Barrier):
        raise ValueError(f"barrier: expected an ideal.Barrier, got {barrier!r}")
    for name, v in (("m_kg", m_kg), ("b_nspm", b_nspm), ("k_npm", k_npm)):
        if isinstance(v, bool) or not math.isfinite(float(v)) or float(v) < 0.0 or (name == "m_kg" and float(v) == 0.0):
            raise ValueError(f"{name}: must be finite and {'> 0' if name == 'm_kg' else '>= 0'}, got {v!r}")
    t = np.asarray(run.t, dtype=float)
    nums: dict[str, Any] = {"n_samples": int(t.size), "error": error or None}
    if t.size < 2 or error:
        reasons = ("run_stopped",) if error else ("too_short",)
        return Verdict("divergent", reasons, nums)
    x = np.asarray(run.x, dtype=float)
    F = np.asarray(run.force, dtype=float)
    x0 = np.asarray(run.x0, dtype=float)
    cf = np.asarray(run.contact_force, dtype=float) if run.contact_force is not None else None
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(F))):
        return Verdict("divergent", ("not_finite",), nums)
    n = barrier.n
    depth0 = np.asarray(barrier.depth(x0))
    on, lam = normal_ideal(t, depth0, m_kg, b_nspm, k_npm, min(float(barrier.depth(x[0])), 0.0))
    touch = t[on]
    t_touch = float(touch[0]) if touch.size else None
    sustained = on & (lam >= F_SUSTAINED_MIN_N)
    if t_touch is not None:
        sustained &= t >= t_touch + SETTLE_S
    # free window: at least FREE_GUARD_S from any ideal contact sample
    free = ~on
    if on.any():
        dt = float(np.median(np.diff(t)))
        g = int(math.ceil(FREE_GUARD_S / dt))
        near = np.convolve(on.astype(float), np.ones(2 * g + 1), mode="same") > 0
        free &= ~near
    hp = np.column_stack([x[:, j] - moving_average(t, x[:, j], TREND_S) for j in range(2)])
    osc_free = rms(np.linalg.norm(hp[free], axis=1)) if free.sum() >= MIN_WINDOW_SAMPLES else None
    nums.update({
        "ideal_touch_s": num(t_touch),
        "n_free_samples": int(free.sum()),
        "n_sustained_samples": int(sustained.sum()),
        "osc_free_rms_m": num(osc_free),
        "max_radius_m": num(np.linalg.norm(x, axis=1).max()),
        "max_depth_m": num(np.asarray(barrier.depth(x)).max()),
    })
    # contact episodes of the true barrier force
    losses = None
    n_episodes = None
    no_contact = False
    if cf is not None:
        fn_true = cf @ n
        eps = contact_episodes(t, fn_true, CONTACT_ON_N, CONTACT_OFF_N, MIN_GAP_CYCLES * dt_of(t))
        n_episodes = len(eps)
        if sustained.sum() >= MIN_WINDOW_SAMPLES:
            ts = t[sustained]
            t_last = float(t[-1])
            losses = sum(1 for a, b in eps if b < t_last and np.any(np.abs(ts - b) < 0.5 * dt_of(t)))
            # an episode that never started inside the window and a window with no contact at all
            no_contact = not any(a <= ts[-1] and b >= ts[0] for a, b in eps)
    nums["n_contact_episodes"] = n_episodes
    nums["losses_sustained"] = losses
    fosc = None
    f_peak = None
    peak_share = None
    fn_meas = F @ n
    if sustained.sum() >= MIN_WINDOW_SAMPLES:
        idx = np.flatnonzero(sustained)
        seg = slice(idx[0], idx[-1] + 1)  # the window's span (contiguous for both tasks)
        ts, fs = t[seg], fn_meas[seg]
        r = fs - moving_average(ts, fs, TREND_S)
        mean_ideal = float(np.mean(lam[seg]))
        fosc = (rms(r) or 0.0) / mean_ideal if mean_ideal > 0 else None
        if r.size >= 16:
            spec = np.abs(np.fft.rfft(r * np.hanning(r.size))) ** 2
            freqs = np.fft.rfftfreq(r.size, dt_of(ts))
            spec[0] = 0.0
            i = int(np.argmax(spec))
            f_peak = float(freqs[i])
            tot = float(spec.sum())
            peak_share = float(spec[max(i - 1, 0):i + 2].sum() / tot) if tot > 0 else None
        nums["sustained_mean_force_N"] = num(mean_ideal)
        nums["sustained_force_rms_N"] = num(rms(r))
    nums["force_osc_ratio"] = num(fosc)
    nums["force_peak_hz"] = num(f_peak)
    nums["force_peak_share"] = num(peak_share)
    reasons: list[str] = []
    if osc_free is not None and osc_free > OSC_FREE_MAX_M:
        reasons.append("free_oscillation")
    if reasons:
        return Verdict("divergent", tuple(reasons), nums)
    if losses is not None and losses >= MIN_LOSSES:
        reasons.append("contact_losses")
    if no_contact:
        reasons.append("no_contact_while_pressed")
    if fosc is not None and fosc > FORCE_OSC_MAX:
        reasons.append("force_oscillation")
    return Verdict("chattering" if reasons else "stable", tuple(reasons), nums)


def dt_of(t: np.ndarray) -> float:
    """The sampling period of t, s (median step)."""
    return float(np.median(np.diff(t)))
