"""The controller's model of the parallelogram arm, in absolute angles (docs/paper.md, "The arm in absolute angles").

q = (q1, q2): absolute angles of link 1 and link 2 from the base x axis, rad.
Both motors sit on the base and motor 2 sets the absolute angle of link 2, so

    L(q)        = (l1 cos q1 + l2 cos q2,  l1 sin q1 + l2 sin q2)              m
    J(q)        = dL/dq = [[-l1 sin q1, -l2 sin q2], [l1 cos q1, l2 cos q2]]   m/rad
    J'(q,q') q' = (-l1 cos q1 q1'^2 - l2 cos q2 q2'^2,
                   -l1 sin q1 q1'^2 - l2 sin q2 q2'^2)                          m/s^2
    I(q)        = [[I11, I12 cos(q2-q1)], [I12 cos(q2-q1), I22]]               kg m^2
    C(q,q') q'  = (-I12 sin(q2-q1) q2'^2,  +I12 sin(q2-q1) q1'^2)              N m
    M_actual    = (J I^-1 J^t)^-1 = J^-t I J^-1                                kg  (eq. 17 fixed)

det J = l1 l2 sin(q2 - q1): the arm is singular where the links are parallel.
L, J and J'q' are computed in kinematics.py (also for the laws and the lab's analysis); Ma, for the laws,
in endpoint_inertia_terms.

These are the controller's own parameters: they may differ from the simulated rig's,
as a real controller's model differs from its hardware. No rclpy here.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping, Sequence

import numpy as np

from . import kinematics

__all__ = ["ArmModel", "DomainError", "KEYS", "as_vec2", "endpoint_inertia_terms", "jacobian_sigma_min"]


class DomainError(ValueError):
    """Bad input to a core function; the message names the input."""


_F64 = np.dtype(np.float64)


def as_vec2(name: str, v: Any) -> tuple[float, float]:
    """Two finite floats from a length-2 sequence or shape-(2,) array, else DomainError naming `name`.

    Kept cheap (no array allocation) because the law calls it four times per cycle.
    """
    if type(v) is tuple and len(v) == 2 and type(v[0]) is float and type(v[1]) is float:
        a, b = v  # the embedded path's and the cycle's own (floats, no array)
        if math.isfinite(a) and math.isfinite(b):
            return a, b
        raise DomainError(f"{name} must be finite, got ({a!r}, {b!r})")
    if type(v) is np.ndarray and v.dtype is _F64 and v.shape == (2,):
        a, b = v.tolist()  # the node's: Python floats already
        if math.isfinite(a) and math.isfinite(b):
            return a, b
        raise DomainError(f"{name} must be finite, got ({a!r}, {b!r})")
    if isinstance(v, np.ndarray):
        if v.shape != (2,):
            raise DomainError(f"{name} must have shape (2,), got shape {v.shape}")
        v = v.tolist()  # python scalars: cheaper to read than numpy scalars
    try:
        if len(v) != 2:
            raise DomainError(f"{name} must have 2 elements, got {len(v)}")
        a = float(v[0])
        b = float(v[1])
    except (TypeError, ValueError) as exc:
        if isinstance(exc, DomainError):
            raise
        raise DomainError(f"{name} must be a length-2 sequence of numbers, got {v!r}") from None
    if not (math.isfinite(a) and math.isfinite(b)):
        raise DomainError(f"{name} must be finite, got ({a!r}, {b!r})")
    return a, b


# The dictionary keys of ArmModel.to_dict()/from_dict(), in the node's parameter naming (model.<key>).
KEYS = ("l1_m", "l2_m", "i11_kgm2", "i22_kgm2", "i12_kgm2", "singular_sigma_m")


@dataclass(frozen=True)
class ArmModel:
    """Kinematics and rigid-body dynamics of the parallelogram arm in absolute angles.

    No defaults here: those of the rig of docs/rig-reference.md are in config/impedance_controller.yaml
    (`impedance_controller.params.default_model()`). Validated at construction (DomainError naming the field).
    """

    l1_m: float  # link 1 length, shoulder to elbow, m (> 0)
    l2_m: float  # link 2 length, elbow to tip, m (> 0)
    i11_kgm2: float  # I11, inertia seen by q1, kg m^2 (> 0)
    i22_kgm2: float  # I22, inertia seen by q2, kg m^2 (> 0)
    i12_kgm2: float  # I12, coupling, kg m^2 (I11 I22 > I12^2; sign free)
    # Smallest singular value of J, m, below which the law damps its inverse of J (see law.py).
    singular_sigma_m: float

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            # bool is an int subclass; True as a length is surely a mistake.
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
                raise DomainError(f"{f.name} must be a number, got {v!r}")
            v = float(v)
            if not math.isfinite(v):
                raise DomainError(f"{f.name} must be finite, got {v!r}")
            object.__setattr__(self, f.name, v)
        for name in ("l1_m", "l2_m", "i11_kgm2", "i22_kgm2", "singular_sigma_m"):
            if getattr(self, name) <= 0.0:
                raise DomainError(f"{name} must be > 0, got {getattr(self, name)!r}")
        # sigma_min(J) <= min(l1, l2) everywhere, so a larger threshold would damp every configuration
        # (and the law's square-root-free band test assumes eps^2 < (l1^2 + l2^2) / 2).
        if self.singular_sigma_m >= min(self.l1_m, self.l2_m):
            raise DomainError(
                f"singular_sigma_m = {self.singular_sigma_m!r} m must be < min(l1_m, l2_m) = "
                f"{min(self.l1_m, self.l2_m)!r} m, the largest sigma_min(J) of the arm"
            )
        # I(q) is positive definite for every q iff I11 I22 > I12^2 cos^2 for all q, i.e. > I12^2.
        if self.i11_kgm2 * self.i22_kgm2 <= self.i12_kgm2**2:
            raise DomainError(
                f"i12_kgm2 = {self.i12_kgm2!r} makes I(q) not positive definite for all q: "
                f"need i11_kgm2 * i22_kgm2 ({self.i11_kgm2 * self.i22_kgm2!r}) > i12_kgm2^2"
            )
        # endpoint_inertia_terms' per-call constants (not a field: to_dict and equality see the parameters only):
        # l1 l2, and the singular band sigma_min(J) < eps  <=>  det(J J^t) < eps^2 (trace(J J^t) - eps^2), with
        # det(J J^t) = (l1 l2 sin(q2 - q1))^2 and trace = l1^2 + l2^2: no square roots on the usual path.
        l1, l2, eps = self.l1_m, self.l2_m, self.singular_sigma_m
        object.__setattr__(self, "_band", (l1 * l2, eps * eps * (l1 * l1 + l2 * l2 - eps * eps)))

    # ---- (de)serialisation: the node's flat parameters --------------------------------------------
    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ArmModel":
        """Build from a dict with the keys l1_m, l2_m, i11_kgm2, i22_kgm2, i12_kgm2 and singular_sigma_m;
        a missing or unknown key raises DomainError."""
        if not isinstance(d, Mapping):
            raise DomainError(f"ArmModel.from_dict needs a mapping, got {type(d).__name__}")
        unknown, missing = sorted(set(d) - set(KEYS)), sorted(set(KEYS) - set(d))
        if unknown or missing:
            raise DomainError(f"ArmModel keys: unknown {unknown}, missing {missing}; expected {sorted(KEYS)}")
        return cls(**dict(d))

    def to_dict(self) -> dict[str, float]:
        """Plain-float dict, the inverse of from_dict."""
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}

    # ---- kinematics (kinematics.py: the formulas, once) ---------------------------------------------
    def tip_position(self, q: Sequence[float]) -> np.ndarray:
        """L(q): tip position in the base frame, m."""
        q1, q2 = as_vec2("q", q)
        return np.array(kinematics.at(self.l1_m, self.l2_m, q1, q2)[0:2])

    def jacobian(self, q: Sequence[float]) -> np.ndarray:
        """J(q) = dL/dq, m/rad, shape (2, 2)."""
        q1, q2 = as_vec2("q", q)
        return np.array(kinematics.at(self.l1_m, self.l2_m, q1, q2)[2:6]).reshape(2, 2)

    def jdot_qdot(self, q: Sequence[float], qd: Sequence[float]) -> np.ndarray:
        """J'(q, q') q' (the velocity-product term of eq. 15, fixed), m/s^2."""
        q1, q2 = as_vec2("q", q)
        w1, w2 = as_vec2("qd", qd)
        return np.array(kinematics.at(self.l1_m, self.l2_m, q1, q2, w1, w2)[8:10])

    def sigma_min(self, q: Sequence[float]) -> float:
        """Smallest singular value of J(q), m (0 where the links are parallel)."""
        q1, q2 = as_vec2("q", q)
        return jacobian_sigma_min(self.l1_m, self.l2_m, math.sin(q2 - q1))

    # ---- dynamics --------------------------------------------------------------------------------
    def inertia(self, q: Sequence[float]) -> np.ndarray:
        """I(q), joint-space inertia in absolute angles, kg m^2, shape (2, 2)."""
        q1, q2 = as_vec2("q", q)
        c = self.i12_kgm2 * math.cos(q2 - q1)
        return np.array([[self.i11_kgm2, c], [c, self.i22_kgm2]])

    def coriolis(self, q: Sequence[float], qd: Sequence[float]) -> np.ndarray:
        """C(q, q') q', the centrifugal torques, N m (I q'' + C q' = tau)."""
        q1, q2 = as_vec2("q", q)
        w1, w2 = as_vec2("qd", qd)
        s = self.i12_kgm2 * math.sin(q2 - q1)
        return np.array([-s * w2 * w2, s * w1 * w1])

    def endpoint_inertia(self, q: Sequence[float]) -> np.ndarray:
        """M_actual(q) = (J I^-1 J^t)^-1 = J^-t I J^-1, kg (eq. 17 fixed), exact.

        Grows without bound near the singularity; raises DomainError where J is exactly singular.
        The laws use endpoint_inertia_terms instead (plain floats; damped in the band for eq. 23).
        """
        q1, q2 = as_vec2("q", q)
        det = self.l1_m * self.l2_m * math.sin(q2 - q1)
        if det == 0.0:
            raise DomainError(f"q = ({q1!r}, {q2!r}) is singular (links parallel): M_actual is unbounded")
        _, _, j11, j12, j21, j22, *_ = kinematics.at(self.l1_m, self.l2_m, q1, q2)
        jinv = np.array([[j22, -j12], [-j21, j11]]) / det  # the adjugate of J over det J
        ma = jinv.T @ self.inertia((q1, q2)) @ jinv
        return 0.5 * (ma + ma.T)  # symmetric by construction; remove rounding asymmetry


def jacobian_sigma_min(l1: float, l2: float, s21: float) -> float:
    """Smallest singular value of J, m: trace(J J^t) = l1^2 + l2^2 and det(J J^t) = (l1 l2 s21)^2."""
    half_tr = 0.5 * (l1 * l1 + l2 * l2)
    det = (l1 * l2 * s21) ** 2
    disc = math.sqrt(max(half_tr * half_tr - det, 0.0))
    # sigma_min^2 = det / sigma_max^2 avoids the cancellation of half_tr - disc near the singularity.
    return math.sqrt(det / (half_tr + disc))


def endpoint_inertia_terms(model: ArmModel, j11: float, j12: float, j21: float, j22: float, s21: float, ic: float,
                           damped: bool) -> tuple[float, float, float, bool]:
    """(m11, m12, m22, singular): the end-point inertia Ma = J^-t I J^-1, kg, of the laws, in plain floats
    (several times cheaper per call than numpy 2x2 products), from J row-major (m/rad), s21 = sin(q2 - q1)
    and ic = I12 cos(q2 - q1) (kg m^2). singular: sigma_min(J) < model.singular_sigma_m. Inside that band
    Ma is unbounded: damped=True uses the damped least-squares inverse J^# = J^t (J J^t + lambda^2 1)^-1,
    lambda^2 = eps^2 - sigma_min^2 (law.impedance_law, which documents it), else the entries are NaN."""
    l1l2, band = model._band
    det = l1l2 * s21
    singular = det * det < band
    if not singular:
        g11 = j22 / det
        g12 = -j12 / det
        g21 = -j21 / det
        g22 = j11 / det
    elif damped:
        l1 = model.l1_m
        l2 = model.l2_m
        eps = model.singular_sigma_m
        smin = jacobian_sigma_min(l1, l2, s21)
        lam2 = eps * eps - smin * smin
        a11 = j11 * j11 + j12 * j12 + lam2
        a12 = j11 * j21 + j12 * j22
        a22 = j21 * j21 + j22 * j22 + lam2
        da = a11 * a22 - a12 * a12  # >= lam2 * (lam2 + l1^2 + l2^2) > 0
        b11 = a22 / da
        b12 = -a12 / da
        b22 = a11 / da
        g11 = j11 * b11 + j21 * b12
        g12 = j11 * b12 + j21 * b22
        g21 = j12 * b11 + j22 * b12
        g22 = j12 * b12 + j22 * b22
    else:
        return math.nan, math.nan, math.nan, True
    # Ma = Jinv^t I Jinv (symmetric).
    i11 = model.i11_kgm2
    i22 = model.i22_kgm2
    h11 = i11 * g11 + ic * g21
    h12 = i11 * g12 + ic * g22
    h21 = ic * g11 + i22 * g21
    h22 = ic * g12 + i22 * g22
    return g11 * h11 + g21 * h21, g11 * h12 + g21 * h22, g12 * h12 + g22 * h22, singular
