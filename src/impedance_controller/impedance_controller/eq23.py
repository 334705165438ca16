"""Hogan's impedance control law, eq. 23 with the errata of docs/paper.md fixed, and its velocity estimate.

    tau = J^t Ma M^-1 {K (x0 - L(q)) - B J q'} + C q' - J^t Ma J' q' + J^t (1 - Ma M^-1) F     (eq. 23)
    Ma  = M_actual = (J I^-1 J^t)^-1                                                           (eq. 17)
    G   = Ma M^-1 - 1, the force-feedback gain, so that M = (G + 1)^-1 Ma                    (eq. 24-25)

On the model's own plant I q'' + C q' = tau - J^t F this gives exactly the target impedance
M x'' + B x' + K (x - x0) = -F (eq. 11 fixed), F being the force the tip exerts on the environment.

Pure: no rclpy, no clock. Plain-float arithmetic, because for 2x2 it is several times cheaper
than numpy per call (benchmarks/bench_law.py); the Impedance is validated once, at construction.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from .arm_model import ArmModel, DomainError, as_vec2, endpoint_inertia_terms
from .kinematics import from_trig, to_base

__all__ = ["ArmModel", "BackwardDifference", "DomainError", "Impedance", "LawOutput", "impedance_law"]

_TWO_PI = 2.0 * math.pi


def _matrix(name: str, unit: str, value: Any) -> np.ndarray:
    """A finite 2x2 float array from array-like `value`, else DomainError naming `name`."""
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise DomainError(f"{name} ({unit}) must be a 2x2 array of numbers, got {value!r}") from None
    if a.shape != (2, 2):
        raise DomainError(f"{name} ({unit}) must have shape (2, 2), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise DomainError(f"{name} ({unit}) must be finite, got {a.tolist()}")
    return a


def _symmetric(name: str, unit: str, a: np.ndarray) -> np.ndarray:
    """`a` made exactly symmetric, after checking it is symmetric to rounding (1e-9 relative)."""
    scale = float(np.max(np.abs(a)))
    if abs(a[0, 1] - a[1, 0]) > 1e-9 * scale:
        raise DomainError(f"{name} ({unit}) must be symmetric, got {a.tolist()}")
    s = 0.5 * (a + a.T)
    s.setflags(write=False)
    return s


def _min_eig(a: np.ndarray) -> float:
    """Smallest eigenvalue of a symmetric 2x2 matrix."""
    mean = 0.5 * (a[0, 0] + a[1, 1])
    return float(mean - math.hypot(0.5 * (a[0, 0] - a[1, 1]), a[0, 1]))


def _from_list(name: str, unit: str, value: Any) -> np.ndarray:
    """2x2 from a flat row-major list of 4, a diagonal of 2, or a 2x2 nested list."""
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise DomainError(f"{name} ({unit}) must be a list of numbers, got {value!r}") from None
    if a.shape == (4,):
        return a.reshape(2, 2)
    if a.shape == (2,):
        return np.diag(a)
    if a.shape == (2, 2):
        return a
    raise DomainError(
        f"{name} ({unit}) must be a flat list of 4 (row-major) or a diagonal of 2, got shape {a.shape}"
    )


@dataclass(frozen=True, eq=False)
class Impedance:
    """Target impedance M x'' + B x' + K (x - x0) = -F (eq. 11 fixed), base frame.

    M: kg, symmetric positive definite. B: N s/m and K: N/m, symmetric positive semi-definite
    ("no negative B or K" for matrices). Symmetry is checked to 1e-9 relative and then made exact.
    The arrays are read-only; bad values raise DomainError naming M, B or K.
    """

    M: np.ndarray  # target inertia, kg, 2x2 SPD
    B: np.ndarray  # target damping, N s/m, 2x2 symmetric PSD
    K: np.ndarray  # target stiffness, N/m, 2x2 symmetric PSD
    # The laws' per-call view, derived (not compared): plain floats, cheaper to read than numpy entries,
    # (M^-1 11, 12, 22 in 1/kg; B 11, 12, 22 in N s/m; K 11, 12, 22 in N/m), the upper triangles row-major.
    coefficients: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        m = _symmetric("M", "kg", _matrix("M", "kg", self.M))
        b = _symmetric("B", "N s/m", _matrix("B", "N s/m", self.B))
        k = _symmetric("K", "N/m", _matrix("K", "N/m", self.K))
        if _min_eig(m) <= 0.0:
            raise DomainError(f"M (kg) must be positive definite, got {m.tolist()} "
                              f"(smallest eigenvalue {_min_eig(m):.6g})")
        for name, unit, a in (("B", "N s/m", b), ("K", "N/m", k)):
            lo = _min_eig(a)
            # Tolerance: rounding of the eigenvalue formula, ~1e-12 of the largest entry.
            if lo < -1e-12 * float(np.max(np.abs(a))):
                raise DomainError(
                    f"{name} ({unit}) must be positive semi-definite (no negative {name}), "
                    f"got {a.tolist()} (smallest eigenvalue {lo:.6g})"
                )
        det = m[0, 0] * m[1, 1] - m[0, 1] * m[0, 1]
        minv = (m[1, 1] / det, -m[0, 1] / det, m[0, 0] / det)
        if not all(math.isfinite(v) for v in minv):
            raise DomainError(f"M (kg) = {m.tolist()} is too ill-conditioned to invert")
        object.__setattr__(self, "M", m)
        object.__setattr__(self, "B", b)
        object.__setattr__(self, "K", k)
        object.__setattr__(self, "coefficients", (
            float(minv[0]), float(minv[1]), float(minv[2]),
            float(b[0, 0]), float(b[0, 1]), float(b[1, 1]),
            float(k[0, 0]), float(k[0, 1]), float(k[1, 1]),
        ))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Impedance):
            return NotImplemented
        return all(np.array_equal(getattr(self, n), getattr(other, n)) for n in ("M", "B", "K"))

    def __hash__(self) -> int:
        return hash(self.coefficients)

    @classmethod
    def isotropic(cls, m_kg: float, b_nspm: float, k_npm: float) -> "Impedance":
        """M = m_kg 1 (kg), B = b_nspm 1 (N s/m), K = k_npm 1 (N/m)."""
        vals = {}
        for name, v in (("m_kg", m_kg), ("b_nspm", b_nspm), ("k_npm", k_npm)):
            f = _number(name, v)
            if not math.isfinite(f):
                raise DomainError(f"{name} must be finite, got {f!r}")
            vals[name] = f
        if vals["m_kg"] <= 0.0:
            raise DomainError(f"m_kg must be > 0, got {vals['m_kg']!r}")
        for name in ("b_nspm", "k_npm"):
            if vals[name] < 0.0:
                raise DomainError(f"{name} must be >= 0, got {vals[name]!r}")
        eye = np.eye(2)
        return cls(vals["m_kg"] * eye, vals["b_nspm"] * eye, vals["k_npm"] * eye)

    @classmethod
    def from_lists(cls, M: Sequence[float], B: Sequence[float], K: Sequence[float]) -> "Impedance":
        """From the node's flat parameters: each a row-major list of 4, or a diagonal of 2 (kg, N s/m, N/m)."""
        return cls(_from_list("M", "kg", M), _from_list("B", "N s/m", B), _from_list("K", "N/m", K))

    def to_lists(self) -> dict[str, list[float]]:
        """{"M": [4 floats], "B": [...], "K": [...]}, row-major; the inverse of from_lists."""
        return {n: [float(v) for v in getattr(self, n).ravel()] for n in ("M", "B", "K")}


@dataclass(frozen=True, eq=False)
class LawOutput:
    """One cycle of the law: the torque and what the controller believed (base frame).

    Built by a law either with the fields (arrays) or from its 16 numbers (LawOutput.of), whose arrays
    are made at the first read of a field, as views of one buffer: the controller cycle reads the
    numbers themselves (`values()`), so the arrays of a cycle nobody looks at are never made.
    (A copy with a field changed: dataclasses.replace, which reads every field.)
    """

    torque: np.ndarray  # (2,) motor torques tau1 (link 1), tau2 (link 2, absolute), N m; always finite
    x: np.ndarray  # (2,) tip position L(q), m
    xdot: np.ndarray  # (2,) tip velocity J q', m/s
    force_base: np.ndarray  # (2,) F = R(q2) f_joystick as the law used it (zero without force feedback), N
    m_actual: np.ndarray  # (2, 2) end-point inertia Ma used by the law (damped near the singularity), kg
    ff_gain: np.ndarray  # (2, 2) G = Ma M^-1 - 1, dimensionless (eq. 24)
    singular: bool  # True when sigma_min(J) < model.singular_sigma_m and J^-1 was damped

    @classmethod
    def of(cls, values: Sequence[float], singular: bool) -> "LawOutput":
        """From 16 numbers in field order (torque, x, xdot, force_base: 2 each; m_actual, ff_gain: 4 each,
        row-major), kept as they are. It fills the instance's __dict__ itself: the frozen dataclass __init__
        sets each field through object.__setattr__, about 1 us of a ~9 us law call (benchmarks/bench_law.py)."""
        out = object.__new__(cls)
        out.__dict__.update(_values=tuple(values), singular=singular)
        return out

    def __getattr__(self, name: str) -> Any:
        # only for a field not in __dict__ yet: a LawOutput.of's arrays, made at the first read of one
        values = self.__dict__.get("_values")
        if values is None or name not in _ARRAY_FIELDS:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        buf = np.array(values).reshape(8, 2)
        d = self.__dict__
        # from now on the arrays are the output (a caller may change them in place): the numbers go
        del d["_values"]
        d.update(torque=buf[0], x=buf[1], xdot=buf[2], force_base=buf[3], m_actual=buf[4:6], ff_gain=buf[6:8])
        return d[name]

    def values(self) -> tuple[float, ...] | None:
        """The 16 numbers of LawOutput.of (field order, row-major), or None for a LawOutput built with its
        fields or whose arrays have been read (read the fields: they may have been changed)."""
        return self.__dict__.get("_values")


_ARRAY_FIELDS = ("torque", "x", "xdot", "force_base", "m_actual", "ff_gain")


def impedance_law(
    q: Sequence[float],
    qdot: Sequence[float],
    f_joystick: Sequence[float],
    x0: Sequence[float],
    impedance: Impedance,
    force_feedback: bool,
    model: ArmModel,
) -> LawOutput:
    """Motor torques of eq. 23 (errata fixed), N m, and what the law believed.

    q: digitised absolute angles (q1, q2), rad. qdot: estimated rates, rad/s.
    f_joystick: joystick force in its own frame (x along link 2, elbow to tip; y 90 deg CCW), the
    force the tip exerts on the environment, N; rotated into the base frame with the measured q2,
    F = R(q2) f. x0: virtual position, base frame, m. force_feedback=False runs the same algorithm
    with F replaced by zero (the sensor disconnected); ff_gain is still reported as Ma M^-1 - 1.

    Singularity (links parallel, sigma_min(J) -> 0): J^-1 is replaced by the damped least-squares
    inverse J^# = J^t (J J^t + lambda^2 1)^-1 with lambda^2 = eps^2 - sigma_min^2 for sigma_min < eps
    (eps = model.singular_sigma_m) and 0 above it, so it equals J^-1 outside the band, is continuous
    at its edge, and the damped inverse singular value sigma/(sigma^2 + lambda^2) never exceeds 1/eps.
    Ma is then J^#t I J^#, bounded, and reported; the torque stays finite and singular=True.
    Inside the band the target impedance is no longer realised exactly. The C q' term is applied as
    C q' (the identity J^t Ma J I^-1 C q' = C q' of docs/paper.md, exact for invertible J).

    Raises DomainError naming the input for NaN/inf, wrong shapes or wrong types, and (never seen with
    physical inputs) when finite but absurd inputs overflow the torque.
    """
    q1, q2 = joint_angles(q)
    w1, w2 = as_vec2("qdot", qdot)
    fj1, fj2 = as_vec2("f_joystick", f_joystick)
    x01, x02 = as_vec2("x0", x0)
    if not isinstance(impedance, Impedance):
        raise DomainError(f"impedance must be an Impedance, got {type(impedance).__name__}")
    if not isinstance(model, ArmModel):
        raise DomainError(f"model must be an ArmModel, got {type(model).__name__}")
    if not isinstance(force_feedback, (bool, np.bool_)):
        raise DomainError(f"force_feedback must be a bool, got {force_feedback!r}")

    c2 = math.cos(q2)
    s2 = math.sin(q2)
    q21 = q2 - q1
    s21 = math.sin(q21)
    x1, x2, j11, j12, j21, j22, xd1, xd2, jd1, jd2 = from_trig(model.l1_m, model.l2_m, math.cos(q1), math.sin(q1),
                                                               c2, s2, w1, w2)
    # Ma: J^-t I J^-1, or J^#t I J^# with the damped least-squares inverse inside the singular band.
    m11, m12, m22, singular = endpoint_inertia_terms(model, j11, j12, j21, j22, s21,
                                                     model.i12_kgm2 * math.cos(q21), True)
    n11, n12, n22, b11_, b12_, b22_, k11, k12, k22 = impedance.coefficients
    # P = Ma M^-1
    p11 = m11 * n11 + m12 * n12
    p12 = m11 * n12 + m12 * n22
    p21 = m12 * n11 + m22 * n12
    p22 = m12 * n12 + m22 * n22

    if force_feedback:
        f1, f2 = to_base(c2, s2, fj1, fj2)
    else:
        f1 = 0.0
        f2 = 0.0

    # Impedance force K (x0 - x) - B x', minus F (the J^t Ma M^-1 terms share the factor P).
    e1 = x01 - x1
    e2 = x02 - x2
    u1 = k11 * e1 + k12 * e2 - b11_ * xd1 - b12_ * xd2 - f1
    u2 = k12 * e1 + k22 * e2 - b12_ * xd1 - b22_ * xd2 - f2
    # v = P (u - F) - Ma J'q' + F, then tau = J^t v + C q'
    v1 = p11 * u1 + p12 * u2 - m11 * jd1 - m12 * jd2 + f1
    v2 = p21 * u1 + p22 * u2 - m12 * jd1 - m22 * jd2 + f2
    ci = model.i12_kgm2 * s21
    t1 = j11 * v1 + j21 * v2 - ci * w2 * w2
    t2 = j12 * v1 + j22 * v2 + ci * w1 * w1
    if not (math.isfinite(t1) and math.isfinite(t2)):
        # Only reachable by overflow from absurd but finite inputs; never hand out inf/NaN torque.
        raise DomainError(
            f"torque overflowed for q={q!r}, qdot={qdot!r}, f_joystick={f_joystick!r}, x0={x0!r}: inputs out of range"
        )

    # The numbers alone (LawOutput.of): the arrays only if a caller reads them.
    return LawOutput.of((t1, t2, x1, x2, xd1, xd2, f1, f2, m11, m12, m12, m22, p11 - 1.0, p12, p21, p22 - 1.0),
                        singular)


def _number(name: str, v: Any, unit: str = "") -> float:
    """v as a float (maybe not finite), else DomainError "<name> must be a number" (a bool is refused)."""
    what = f"{name} must be a number" + (f" ({unit})" if unit else "")
    if isinstance(v, bool):
        raise DomainError(f"{what}, got {v!r}")
    try:
        return float(v)
    except (TypeError, ValueError):
        raise DomainError(f"{what}, got {v!r}") from None


def joint_angles(q: Any) -> tuple[float, float]:
    """q1, q2 (rad) for a law: finite (as_vec2), and so is q2 - q1: two finite angles near +-1.8e308
    apart overflow it, and math.sin(inf) would raise ValueError in the law."""
    q1, q2 = as_vec2("q", q)
    if not math.isfinite(q2 - q1):
        raise DomainError(f"q: q2 - q1 overflows, got ({q1!r}, {q2!r})")
    return q1, q2


def check_period(period_s: Any) -> float:
    """A sampling period, s, as a float: finite and > 0, else DomainError naming period_s."""
    t = _number("period_s", period_s, "s")
    if not (math.isfinite(t) and t > 0.0):
        raise DomainError(f"period_s must be finite and > 0 (s), got {period_s!r}")
    return t


class BackwardDifference:
    """Joint-rate estimate q'_k = wrap(q_k - q_{k-1}) / T, rad/s (docs/rig-reference.md: no filter).

    The pots read over 2 pi and wrap at +-pi, so the difference is wrapped to [-pi, pi): a step
    across the seam is a small motion, not a 2 pi jump. The first call after construction or reset()
    returns zeros (no previous sample).
    """

    __slots__ = ("_period_s", "_prev")

    def __init__(self, period_s: float) -> None:
        self._period_s = check_period(period_s)
        self._prev: tuple[float, float] | None = None

    @property
    def period_s(self) -> float:
        """Sampling period T, s."""
        return self._period_s

    def update(self, q: Sequence[float]) -> np.ndarray:
        """Feed sample q_k (rad); return the rate estimate (2,), rad/s."""
        return np.array(self.update_values(q))

    def update_values(self, q: Sequence[float]) -> tuple[float, float]:
        """update(q) as two Python floats, rad/s (the controller cycle's: no array)."""
        a, b = as_vec2("q", q)
        prev = self._prev
        self._prev = (a, b)
        if prev is None:
            return (0.0, 0.0)
        d1 = (a - prev[0] + math.pi) % _TWO_PI - math.pi
        d2 = (b - prev[1] + math.pi) % _TWO_PI - math.pi
        return (d1 / self._period_s, d2 / self._period_s)

    def reset(self) -> None:
        """Forget the previous sample; the next update returns zeros."""
        self._prev = None
