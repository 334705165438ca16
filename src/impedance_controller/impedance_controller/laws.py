"""The pluggable control law: one interface, a registry by name, and three laws (eq. 23, JT-PD, admittance).

Every law sees, per complete sample k (docs/controller-interface.md, "The control law"):

    q          (2,) digitised absolute angles (q1, q2), rad
    qdot       (2,) the cycle's backward-difference rates, rad/s
    f_joystick (2,) joystick reading in its own frame, N (F = R(q2) f in the base frame is the force
               the tip exerts on the environment)
    x0         (2,) virtual position, base frame, m
    period_s   the nominal sampling period T, s (the cycle's velocity_period_s)

and returns a `LawOutput` (law.py): the two motor torques, N m, before the cycle's clip, and what it
believed (x = L(q), x' = J q', F as used, M_actual, G; a field a law does not define is NaN).
A law holds its own parameters (validated at construction: DomainError, a ValueError, naming the
parameter and the reason) and its own state; `reset()` forgets the state (the cycle calls it
whenever its velocity estimate starts afresh: the first sample, a gap, a new stream).
A refused input (NaN, inf, wrong shape) raises DomainError before any state changes, so it never
produces a torque and never corrupts the state.

The laws (names are the `law` parameter's choices):
  eq23        Hogan's eq. 23 (law.impedance_law, force feedback on/off): bit-identical to calling it.
  jt_pd       Jacobian-transpose stiffness and damping, no inertia shaping, no force feedback:
                  tau = J(q)^t [K (x0 - L(q)) - B J(q) q']
              closed loop on the model plant: Lambda(q) x'' + B x' + K (x - x0) = -F_env + (velocity
              products), Lambda = J^-t I J^-1 the arm's own end-point inertia (M unused).
  admittance  position-based impedance: a reference x_c, v_c (state, base frame) obeys the target
                  M v_c' + B v_c + K (x_c - x0) = -F,    F = R(q2) f (zero without force feedback)
              by semi-implicit Euler once per sample (v_c += T M^-1 (...); x_c += T v_c), started at
              x_c = L(q), v_c = 0; q_c = IK(x_c) on the measured elbow branch; then a stiff joint PD
                  tau = Kp wrap(q_c - q) - Kd q'.

To add a law: subclass `Law`, give it a `name`, a `from_config(cfg)` that reads its parameters from a
ControllerConfig, `step` and (if it has state) `reset`; add it to `LAWS`; its parameters (if new) go
in params.py's SPEC and config/impedance_controller.yaml. Pure: no rclpy, no clock.
"""
from __future__ import annotations

import hashlib
import importlib
import inspect

import math
import sys
from abc import ABC, abstractmethod
from dataclasses import dataclass
from importlib import metadata
from importlib.metadata import entry_points
from typing import Any, Callable, ClassVar, Sequence

import numpy as np

from .kinematics import from_trig, inverse_kinematics as _inverse_kinematics, to_base, wrap_angle
from .arm_model import ArmModel, DomainError, as_vec2, endpoint_inertia_terms
from .eq23 import Impedance, LawOutput, check_period, impedance_law, joint_angles

__all__ = ["LAWS", "DEFAULT_LAW", "ENTRY_POINT_GROUP", "AdmittanceLaw", "DomainError", "Eq23Law", "JointPd",
           "JtPdLaw", "Law", "LawOutput", "inverse_kinematics", "law_fingerprint", "make_law", "resolve_law",
           "wrap_angle"]

_NAN4 = (math.nan, math.nan, math.nan, math.nan)


def _check_type(name: str, value: Any, cls: type) -> None:
    if not isinstance(value, cls):
        raise DomainError(f"{name} must be a {cls.__name__}, got {type(value).__name__}")


def _check_bool(name: str, value: Any) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise DomainError(f"{name} must be a bool, got {value!r}")
    return bool(value)


class Law(ABC):
    """A control law: its parameters (fixed at construction), its state, one step per complete sample."""

    name: ClassVar[str]  # the registry name, the `law` parameter's value

    @classmethod
    @abstractmethod
    def from_config(cls, cfg: Any) -> "Law":
        """The law with the parameters of `cfg` (a ControllerConfig: impedance, force_feedback, model,
        admittance ...), fresh state."""

    @abstractmethod
    def step(self, q: Sequence[float], qdot: Sequence[float], f_joystick: Sequence[float], x0: Sequence[float],
             period_s: float) -> LawOutput:
        """Torques (N m, before the clip) for one complete sample; DomainError on a bad input (state unchanged)."""

    def reset(self) -> None:
        """Forget the state (the next step starts afresh). No state: nothing to do."""

    def retuned(self, cfg: Any) -> "Law":
        """A law of the same kind with `cfg`'s parameters and this one's state (a parameter change at run
        time keeps the state). Stateless laws: just from_config(cfg)."""
        return type(self).from_config(cfg)


class Eq23Law(Law):
    """Hogan's eq. 23 (errata fixed), law.impedance_law: stateless; bit-identical to calling it directly."""

    name = "eq23"
    __slots__ = ("impedance", "force_feedback", "model")

    def __init__(self, impedance: Impedance, force_feedback: bool, model: ArmModel) -> None:
        _check_type("impedance", impedance, Impedance)
        _check_type("model", model, ArmModel)
        self.impedance = impedance  # target M (kg), B (N s/m), K (N/m)
        self.force_feedback = _check_bool("force_feedback", force_feedback)  # the joystick enters eq. 23
        self.model = model  # the controller's arm model

    @classmethod
    def from_config(cls, cfg: Any) -> "Eq23Law":
        return cls(cfg.impedance, cfg.force_feedback, cfg.model)

    def step(self, q, qdot, f_joystick, x0, period_s) -> LawOutput:  # noqa: ANN001 - see Law.step
        # period_s is not used by eq. 23 (memoryless); not even validated, so the path is today's exactly
        return impedance_law(q, qdot, f_joystick, x0, self.impedance, self.force_feedback, self.model)


def _kinematics(model: ArmModel, q1: float, q2: float, w1: float, w2: float):
    """(c2, s2, J entries j11 j12 j21 j22, x1, x2, xd1, xd2) at q, q'."""
    c2, s2 = math.cos(q2), math.sin(q2)
    x1, x2, j11, j12, j21, j22, xd1, xd2, _, _ = from_trig(
        model.l1_m, model.l2_m, math.cos(q1), math.sin(q1), c2, s2, w1, w2)
    return c2, s2, j11, j12, j21, j22, x1, x2, xd1, xd2


def _endpoint_inertia(model: ArmModel, q1: float, q2: float, j11: float, j12: float, j21: float,
                      j22: float) -> tuple[tuple[float, float, float, float], bool]:
    """(Ma row-major, kg; singular): the arm's exact end-point inertia J^-t I J^-1 at q with J(q) = [[j11, j12],
    [j21, j22]], outside the band sigma_min(J) < singular_sigma_m (where it is unbounded: NaN, singular True)."""
    d = q2 - q1
    m11, m12, m22, singular = endpoint_inertia_terms(model, j11, j12, j21, j22, math.sin(d),
                                                     model.i12_kgm2 * math.cos(d), False)
    return (m11, m12, m12, m22), singular


def _output(t1: float, t2: float, x: tuple, xd: tuple, f: tuple, ma: tuple, g: tuple, singular: bool,
            what: Callable[[], str]) -> LawOutput:
    if not (math.isfinite(t1) and math.isfinite(t2)):
        # what() only here: the repr of numpy inputs costs tens of us, more than the law
        raise DomainError(f"torque overflowed ({what()}): inputs out of range")
    return LawOutput.of((t1, t2, *x, *xd, *f, *ma, *g), singular)


class JtPdLaw(Law):
    """Jacobian-transpose stiffness and damping: tau = J^t [K (x0 - L(q)) - B J q'] (no M, no force feedback).

    Reported: force_base zero (F does not enter), M_actual the arm's own (NaN in the singular band),
    G = 0 (no force feedback: the environment meets the arm's own inertia, eq. 24 with G = 0).
    """

    name = "jt_pd"
    __slots__ = ("impedance", "model")

    def __init__(self, impedance: Impedance, model: ArmModel) -> None:
        _check_type("impedance", impedance, Impedance)
        _check_type("model", model, ArmModel)
        self.impedance = impedance  # only B (N s/m) and K (N/m) are used; M is not (no inertia shaping)
        self.model = model

    @classmethod
    def from_config(cls, cfg: Any) -> "JtPdLaw":
        return cls(cfg.impedance, cfg.model)

    def step(self, q, qdot, f_joystick, x0, period_s) -> LawOutput:  # noqa: ANN001 - see Law.step
        q1, q2 = joint_angles(q)
        w1, w2 = as_vec2("qdot", qdot)
        as_vec2("f_joystick", f_joystick)  # not used, but a bad reading is a bad sample all the same
        x01, x02 = as_vec2("x0", x0)
        check_period(period_s)
        _, _, j11, j12, j21, j22, x1, x2, xd1, xd2 = _kinematics(self.model, q1, q2, w1, w2)
        _, _, _, b11, b12, b22, k11, k12, k22 = self.impedance.coefficients
        e1, e2 = x01 - x1, x02 - x2
        u1 = k11 * e1 + k12 * e2 - b11 * xd1 - b12 * xd2
        u2 = k12 * e1 + k22 * e2 - b12 * xd1 - b22 * xd2
        ma, singular = _endpoint_inertia(self.model, q1, q2, j11, j12, j21, j22)
        return _output(j11 * u1 + j21 * u2, j12 * u1 + j22 * u2, (x1, x2), (xd1, xd2), (0.0, 0.0), ma,
                       (0.0, 0.0, 0.0, 0.0), singular, lambda: f"jt_pd at q={q!r}, qdot={qdot!r}, x0={x0!r}")


@dataclass(frozen=True)
class JointPd:
    """The admittance law's joint-space PD: tau_i = kp_i wrap(q_c,i - q_i) - kd_i q'_i."""

    kp_nm_per_rad: tuple[float, float]  # joint stiffness, N m/rad, each finite and > 0
    kd_nms_per_rad: tuple[float, float]  # joint damping, N m s/rad, each finite and >= 0

    def __post_init__(self) -> None:
        for name, lo_open in (("kp_nm_per_rad", True), ("kd_nms_per_rad", False)):
            unit = "N m/rad" if lo_open else "N m s/rad"
            v = getattr(self, name)
            a, b = as_vec2(f"admittance.{name} ({unit})", v)
            for i, x in enumerate((a, b)):
                if x < 0.0 or (lo_open and x == 0.0):
                    raise DomainError(f"admittance.{name}[{i}] ({unit}) must be {'> 0' if lo_open else '>= 0'} "
                                      f"(a {'zero or ' if lo_open else ''}negative gain cannot track the reference), "
                                      f"got {x!r}")
            object.__setattr__(self, name, (a, b))


def inverse_kinematics(model: ArmModel, x: Sequence[float], elbow: float) -> tuple[tuple[float, float], bool]:
    """kinematics.inverse_kinematics with the model's lengths and singular band: (q1, q2), rad, with
    L(q) = x (m) on the elbow branch sign(sin(q2 - q1)) = sign(elbow), and whether x was reachable."""
    return _inverse_kinematics(model.l1_m, model.l2_m, model.singular_sigma_m, as_vec2("x_c", x), elbow)


class AdmittanceLaw(Law):
    """Position-based impedance (the structure of ros2_controllers' admittance controller).

    State: the reference x_c (m) and v_c (m/s), base frame. Per sample, with F = R(q2) f (zero
    without force feedback) and T = period_s:
        v_c += T M^-1 (-F - B v_c - K (x_c - x0));  x_c += T v_c        (semi-implicit Euler)
    (x_c = L(q), v_c = 0 at the first sample after construction or reset), q_c = IK(x_c) on the
    measured elbow branch, tau = Kp wrap(q_c - q) - Kd q'. Reported: F as used, M_actual the arm's
    own (NaN in the singular band), G NaN (the force acts through the reference, not as a gain);
    singular True when x_c is out of reach (q_c is then the nearest reachable point's).
    """

    name = "admittance"
    __slots__ = ("impedance", "force_feedback", "model", "pd", "_xc", "_vc")

    def __init__(self, impedance: Impedance, model: ArmModel, pd: JointPd, force_feedback: bool = True) -> None:
        _check_type("impedance", impedance, Impedance)
        _check_type("model", model, ArmModel)
        _check_type("pd", pd, JointPd)
        self.impedance = impedance  # the target M (kg), B (N s/m), K (N/m) of the reference
        self.model = model
        self.pd = pd  # the joint PD tracking q_c
        self.force_feedback = _check_bool("force_feedback", force_feedback)  # the joystick drives the reference
        self._xc: tuple[float, float] | None = None  # reference position, m (None: not started)
        self._vc: tuple[float, float] = (0.0, 0.0)  # reference velocity, m/s

    @classmethod
    def from_config(cls, cfg: Any) -> "AdmittanceLaw":
        if getattr(cfg, "admittance", None) is None:
            raise DomainError("law admittance needs the joint PD gains (admittance.kp_nm_per_rad, "
                              "admittance.kd_nms_per_rad); this configuration has none")
        return cls(cfg.impedance, cfg.model, cfg.admittance, cfg.force_feedback)

    def retuned(self, cfg: Any) -> "AdmittanceLaw":
        new = type(self).from_config(cfg)
        new._xc, new._vc = self._xc, self._vc
        return new

    @property
    def reference(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(x_c, m; v_c, m/s) after the last step, or None before the first."""
        if self._xc is None:
            return None
        return np.array(self._xc), np.array(self._vc)

    def reset(self) -> None:
        self._xc, self._vc = None, (0.0, 0.0)

    def step(self, q, qdot, f_joystick, x0, period_s) -> LawOutput:  # noqa: ANN001 - see Law.step
        q1, q2 = joint_angles(q)
        w1, w2 = as_vec2("qdot", qdot)
        fj1, fj2 = as_vec2("f_joystick", f_joystick)
        x01, x02 = as_vec2("x0", x0)
        T = check_period(period_s)
        c2, s2, j11, j12, j21, j22, x1, x2, xd1, xd2 = _kinematics(self.model, q1, q2, w1, w2)
        if self.force_feedback:
            f1, f2 = to_base(c2, s2, fj1, fj2)
        else:
            f1, f2 = 0.0, 0.0
        xc1, xc2 = (x1, x2) if self._xc is None else self._xc
        vc1, vc2 = self._vc if self._xc is not None else (0.0, 0.0)
        n11, n12, n22, b11, b12, b22, k11, k12, k22 = self.impedance.coefficients
        e1, e2 = xc1 - x01, xc2 - x02
        r1 = -f1 - b11 * vc1 - b12 * vc2 - k11 * e1 - k12 * e2
        r2 = -f2 - b12 * vc1 - b22 * vc2 - k12 * e1 - k22 * e2
        vc1 += T * (n11 * r1 + n12 * r2)
        vc2 += T * (n12 * r1 + n22 * r2)
        xc1 += T * vc1
        xc2 += T * vc2
        if not all(math.isfinite(v) for v in (xc1, xc2, vc1, vc2)):
            raise DomainError(f"admittance reference overflowed for f_joystick={f_joystick!r}, x0={x0!r}: "
                              "inputs out of range (state kept)")
        (qc1, qc2), reachable = inverse_kinematics(self.model, (xc1, xc2), math.sin(q2 - q1))
        (kp1, kp2), (kd1, kd2) = self.pd.kp_nm_per_rad, self.pd.kd_nms_per_rad
        t1 = kp1 * wrap_angle(qc1 - q1) - kd1 * w1
        t2 = kp2 * wrap_angle(qc2 - q2) - kd2 * w2
        ma, singular = _endpoint_inertia(self.model, q1, q2, j11, j12, j21, j22)
        out = _output(t1, t2, (x1, x2), (xd1, xd2), (f1, f2), ma, _NAN4, singular or not reachable,
                      lambda: f"admittance at q={q!r}, qdot={qdot!r}")
        self._xc, self._vc = (xc1, xc2), (vc1, vc2)  # committed only once the whole step succeeded
        return out


LAWS: dict[str, type[Law]] = {cls.name: cls for cls in (Eq23Law, JtPdLaw, AdmittanceLaw)}
DEFAULT_LAW = "eq23"
ENTRY_POINT_GROUP = "hogan.laws"  # an installed package's laws: [project.entry-points."hogan.laws"] name = "mod:Cls"


def _entry_points() -> dict[str, Any]:
    return {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}


def resolve_law(name: Any) -> type[Law]:
    """The Law class a `law` value names: a built-in registry name (LAWS), an entry point of the group
    `hogan.laws`, or an import path `package.module:Class`. DomainError (one line) if it names none."""
    if not isinstance(name, str) or not name.strip():
        raise DomainError(f"law: must be a name ({', '.join(LAWS)}, an entry point of {ENTRY_POINT_GROUP}) or "
                          f"an import path package.module:Class, got {name!r}")
    if name in LAWS:
        return LAWS[name]
    if ":" in name:
        mod_name, _, attr = name.partition(":")
        where = f"law {name!r}"
        if not mod_name or not attr:
            raise DomainError(f"{where}: an import path is package.module:Class")

        try:
            mod = importlib.import_module(mod_name)
        except Exception as exc:  # noqa: BLE001 - a plugin's import can fail in any way; say how, in one line
            raise DomainError(f"{where}: module {mod_name!r} does not import: {type(exc).__name__}: {exc}") from None
        obj = mod
        for part in attr.split("."):
            if not hasattr(obj, part):
                raise DomainError(f"{where}: module {mod_name!r} has no {attr!r}")
            obj = getattr(obj, part)
    else:
        eps = _entry_points()
        if name not in eps:
            known = list(LAWS) + sorted(eps)
            raise DomainError(f"law: must be one of {known} or an import path package.module:Class, got {name!r}")
        where = f"law {name!r} (entry point {eps[name].value} of {ENTRY_POINT_GROUP})"
        try:
            obj = eps[name].load()
        except Exception as exc:  # noqa: BLE001 - as above
            raise DomainError(f"{where}: does not load: {type(exc).__name__}: {exc}") from None
    if not (isinstance(obj, type) and issubclass(obj, Law)):
        raise DomainError(f"{where}: {obj!r} is not a subclass of impedance_controller.laws.Law")
    if getattr(obj, "__abstractmethods__", None):
        raise DomainError(f"{where}: {obj.__name__} does not implement {sorted(obj.__abstractmethods__)}")
    return obj


def law_fingerprint(name: str) -> dict[str, str]:
    """What identifies the code of the law `name` names: its module, the installed distribution's
    version (if any) and the SHA-256 of the module's source (a sweep's cache key and the Dask workers'
    check); {} for a built-in law (the packages' own versions cover it)."""
    if name in LAWS:
        return {}

    cls = resolve_law(name)
    mod = sys.modules[cls.__module__]
    try:
        src = inspect.getsource(mod).encode()
    except (OSError, TypeError):
        src = b""
    top = cls.__module__.split(".", 1)[0]
    dists = metadata.packages_distributions().get(top, [])
    version = ""
    for d in dists:
        try:
            version = metadata.version(d)
            break
        except metadata.PackageNotFoundError:
            continue
    return {"law": name, "class": f"{cls.__module__}:{cls.__qualname__}", "version": version,
            "source_sha256": hashlib.sha256(src).hexdigest()}


def make_law(cfg: Any) -> Law:
    """The law `cfg.law` names (resolve_law), with cfg's parameters (a plugin's own in cfg.law_params)
    and fresh state. DomainError naming the law if it cannot be made (a plugin refusing its parameters)."""
    name = getattr(cfg, "law", DEFAULT_LAW)
    cls = resolve_law(name)
    if name in LAWS:
        return cls.from_config(cfg)
    try:
        law = cls.from_config(cfg)
    except Exception as exc:  # noqa: BLE001 - a plugin's refusal, whatever its type, is a refused law
        raise DomainError(f"law {name!r}: {exc}") from None
    if not isinstance(law, Law):
        raise DomainError(f"law {name!r}: from_config returned {type(law).__name__}, not a Law")
    return law
