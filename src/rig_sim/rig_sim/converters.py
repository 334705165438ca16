"""The LSI-11/23 interface, pure: 12-bit A/D of the pots and the joystick, 12-bit D/A,
the motors' speed limit, and the D/A output schedule (sample at t_k, out at t_k + delay, held).

Times are integer nanoseconds so that switching instants are exact and runs bit-identical.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .config import AdcConfig, DacConfig

TWO_PI = 2.0 * math.pi


class DomainError(ValueError):
    """A value outside the domain of a function; the message names the input."""


@dataclass(frozen=True)
class AdcReading:
    """One A/D conversion: integer counts, values on the grid, clipped flag."""

    counts: np.ndarray   # int64 counts
    value: np.ndarray    # counts * LSB (rad or N)
    clipped: bool        # some channel sat at a rail (only the joystick can clip)


def pot_lsb(cfg: AdcConfig) -> float:
    """Potentiometer LSB, rad: range / 2^bits (2 pi / 4096 = 1.534 mrad)."""
    return cfg.pot_range_rad / (1 << cfg.pot_bits)


def joy_lsb(cfg: AdcConfig) -> float:
    """Joystick LSB, N: 2 full scale / 2^bits (40 N / 4096 = 9.77 mN)."""
    return 2.0 * cfg.joy_full_scale_n / (1 << cfg.joy_bits)


def dac_lsb(cfg: DacConfig) -> float:
    """D/A LSB, N m: 2 full scale / 2^bits (17 N m / 4096 = 4.15 mN m)."""
    return 2.0 * cfg.full_scale_nm / (1 << cfg.bits)


def adc_pots(q_rad: np.ndarray, cfg: AdcConfig, noise: np.ndarray | None = None) -> AdcReading:
    """Pots: counts = round(q / LSB) wrapped to [-2^(b-1), 2^(b-1)); value = counts LSB in [-pi, pi).

    `noise` (in LSB) is added before quantisation (analogue noise).
    A full-turn pot never clips: the counts wrap as the angle does.
    """
    cl = pot_counts(q_rad, cfg, noise)
    lsb = pot_lsb(cfg)
    return AdcReading(np.array(cl, dtype=np.int64), np.array([c * lsb for c in cl], dtype=float), False)


def pot_counts(q_rad: Sequence[float], cfg: AdcConfig, noise: np.ndarray | None = None) -> list[int]:
    """adc_pots' counts as Python ints; q_rad a tuple of floats (the rig's per-sample path: no arrays) or
    array-like."""
    lsb = pot_lsb(cfg)
    half = 1 << (cfg.pot_bits - 1)
    # plain Python per channel: a handful of channels, and numpy's per-call overhead dominates (the
    # same IEEE divisions and products as the array expressions, so the same bits)
    if noise is None:
        vals = q_rad if type(q_rad) is tuple else np.asarray(q_rad, dtype=float).tolist()
        if len(vals) == 2:
            a, b = float(vals[0]) / lsb, float(vals[1]) / lsb
            return [(round(a) + half) % (2 * half) - half, (round(b) + half) % (2 * half) - half]
        vals = [float(x) / lsb for x in vals]
    else:
        vals = (np.asarray(q_rad, dtype=float) / lsb + noise).tolist()
    return [(round(x) + half) % (2 * half) - half for x in vals]


def adc_joystick(f_n: np.ndarray, cfg: AdcConfig, noise: np.ndarray | None = None) -> AdcReading:
    """Joystick: counts = clip(round(f / LSB), -2^(b-1), 2^(b-1) - 1); clipped when at a rail."""
    cl, clipped = joy_counts(f_n, cfg, noise)
    lsb = joy_lsb(cfg)
    return AdcReading(np.array(cl, dtype=np.int64), np.array([c * lsb for c in cl], dtype=float), clipped)


def joy_counts(f_n: Sequence[float], cfg: AdcConfig, noise: np.ndarray | None = None) -> tuple[list[int], bool]:
    """adc_joystick's counts as Python ints, and whether an axis is at a rail; f_n as pot_counts' q_rad."""
    lsb = joy_lsb(cfg)
    half = 1 << (cfg.joy_bits - 1)
    if noise is None:  # plain Python per channel, as pot_counts
        vals = f_n if type(f_n) is tuple else np.asarray(f_n, dtype=float).tolist()
        if len(vals) == 2:
            ra, rb = round(float(vals[0]) / lsb), round(float(vals[1]) / lsb)
            top = half - 1
            # min(max(r, -half), top) as comparisons (the same ints)
            ca = ra if -half <= ra <= top else (top if ra > top else -half)
            cb = rb if -half <= rb <= top else (top if rb > top else -half)
            return [ca, cb], ca == -half or ca == top or cb == -half or cb == top
        vals = [float(x) / lsb for x in vals]
    else:
        vals = (np.asarray(f_n, dtype=float) / lsb + noise).tolist()
    cl = [min(max(round(x), -half), half - 1) for x in vals]
    return cl, any(c == -half or c == half - 1 for c in cl)


def validate_torque(tau: object, name: str = "torque") -> np.ndarray:
    """A finite 2-vector of torques, N m, or DomainError naming `name`."""
    if type(tau) is np.ndarray and tau.shape == (2,) and tau.dtype == np.float64:
        # the usual case (every cycle): np.asarray would return this same array; two floats to check
        a, b = tau.tolist()
        if math.isfinite(a) and math.isfinite(b):
            return tau
    try:
        arr = np.asarray(tau, dtype=float)
    except (TypeError, ValueError):
        raise DomainError(f"{name} must be 2 numbers, got {tau!r}") from None
    if arr.shape != (2,):
        raise DomainError(f"{name} must have 2 elements, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise DomainError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def dac_counts(tau_nm: np.ndarray, cfg: DacConfig) -> tuple[np.ndarray, bool]:
    """D/A: counts = clip(round(tau / LSB), -2^(b-1), 2^(b-1) - 1); also whether it saturated."""
    arr = np.asarray(tau_nm, dtype=float)
    if arr.shape == (2,):
        a, b = arr.tolist()
        if math.isfinite(a) and math.isfinite(b):
            cl, sat = dac_counts2(a, b, cfg)
            return np.array(cl, dtype=np.int64), sat
    lsb = dac_lsb(cfg)
    half = 1 << (cfg.bits - 1)
    raw = np.rint(arr / lsb)
    counts = np.clip(raw, -half, half - 1).astype(np.int64)
    return counts, bool(np.any(raw != counts))


def dac_counts2(a: float, b: float, cfg: DacConfig) -> tuple[tuple[int, int], bool]:
    """dac_counts of two finite torques (N m) as Python ints (the rig's per-command path: no arrays).
    round() is np.rint's round-half-to-even, as an exact int; a quotient beyond the float range stays
    infinite and is clipped to the rail, as np.rint and np.clip do."""
    lsb = dac_lsb(cfg)
    half = 1 << (cfg.bits - 1)
    ra, rb = a / lsb, b / lsb
    ra = round(ra) if math.isfinite(ra) else ra
    rb = round(rb) if math.isfinite(rb) else rb
    top = half - 1
    # min(max(r, -half), top) as comparisons (the same values, the rail where it is passed)
    ca = ra if -half <= ra <= top else (top if ra > top else -half)
    cb = rb if -half <= rb <= top else (top if rb > top else -half)
    return (ca, cb), ca != ra or cb != rb


def speed_limited(tau_nm: np.ndarray, omega_rads: np.ndarray, peak_nm: float, limit_rads: float) -> np.ndarray:
    """Torque a current-driven motor can deliver at speed omega (back-EMF runs out of voltage).

    Driving (tau omega > 0): |tau| <= peak (1 - |omega| / limit), clipped at 0.
    Braking (tau omega <= 0): not limited.
    """
    tau = np.asarray(tau_nm, dtype=float)
    w = np.asarray(omega_rads, dtype=float)
    if math.isinf(limit_rads):
        return tau.copy()
    avail = peak_nm * np.clip(1.0 - np.abs(w) / limit_rads, 0.0, None)
    driving = tau * w > 0.0
    return np.where(driving, np.sign(tau) * np.minimum(np.abs(tau), avail), tau)


class DacSchedule:
    """Zero-order hold with pending outputs: value v goes out at integer time t_ns and is held.

    Entries are kept sorted; a second entry for the same instant replaces the first
    (the newest command for a sample wins).
    """

    def __init__(self, initial_counts: np.ndarray) -> None:
        # counts kept as tuples of Python ints: the rig schedules and applies one entry every cycle
        self._held = _int_tuple(initial_counts)
        self._pending: list[tuple[int, tuple[int, ...]]] = []

    @property
    def held(self) -> np.ndarray:
        """Counts on the output now."""
        return np.array(self._held, dtype=np.int64)

    def schedule(self, t_ns: int, counts: np.ndarray | tuple[int, ...]) -> None:
        """Put `counts` on the output at integer time t_ns."""
        c = _int_tuple(counts)
        t = int(t_ns)
        pending = self._pending
        if not pending or pending[-1][0] < t:  # the usual case: later than everything pending
            pending.append((t, c))
            return
        self._pending = [(tp, v) for (tp, v) in pending if tp != t]
        self._pending.append((t, c))
        self._pending.sort(key=lambda e: e[0])

    def advance_to(self, now_ns: int) -> np.ndarray:
        """Apply every entry due at or before now_ns; return the held counts."""
        self.apply_due(now_ns)
        return self.held

    def apply_due(self, now_ns: int) -> None:
        """Apply every entry due at or before now_ns (advance_to without the copy it returns)."""
        while self._pending and self._pending[0][0] <= now_ns:
            self._held = self._pending.pop(0)[1]

    def pending(self) -> list[tuple[int, np.ndarray]]:
        """Pending (t_ns, counts), in order."""
        return [(t, np.array(v, dtype=np.int64)) for t, v in self._pending]

    def next_ns(self) -> int | None:
        """The instant of the next pending output, ns, or None (no copies: the rig asks every cycle)."""
        return self._pending[0][0] if self._pending else None

    def held_values(self) -> tuple[int, ...]:
        """The held counts as Python ints (no array copy)."""
        return self._held


def _int_tuple(counts: object) -> tuple[int, ...]:
    """Counts as a tuple of Python ints (int64 values, as np.asarray(counts, dtype=np.int64) gives them)."""
    if type(counts) is tuple and len(counts) == 2 and type(counts[0]) is int and type(counts[1]) is int:
        return counts  # the rig's own (dac_counts2's)
    return tuple(np.asarray(counts, dtype=np.int64).tolist())
