"""A time-domain passivity observer and passivity controller (Hannaford and Ryu, IEEE T-RO 18(1), 2002)
on Jacobian-transpose impedance: an example law from outside impedance_controller.

The impedance (the controller's K and B, cfg.impedance; M is not used; no force feedback):

    x_k = L(q_k),  v_k = J(q_k) q'_k,  e_k = x0_k - x_k                       (cfg.model: ArmModel)
    u_k = K e_k - B v_k                      end-point force, N (what jt_pd commands)
    tau_k = J(q_k)^t (u_k - alpha_k v_k)     motor torques, N m

The port observed is the motors' (joint torque tau, N m; joint rate q', rad/s); its power tau . q' is the
end-point force's u . v at the same q, so it is equally the port (controller's end-point force, arm's
end-point velocity). A torque held constant over a sampling interval does the work tau . dq on the arm
exactly, with dq_k = T q'_k the measured displacement over (t_{k-1}, t_k] (the cycle's backward
difference times its period T = period_s). The torque held over that interval is the law's command of
sample k-1-d, d = delay_samples (the rig's D/A sends sample k's torque one period later, so d = 1).
The observer, E in J, the energy the controller has taken in (E >= 0: it has generated nothing):

    E_r = 1/2 e_r^t K e_r                      first sample after construction or reset(): the spring's storage
    E_k = E_{k-1} - tau_{k-1-d} . (T q'_k)     the work the held torque did on the arm (0 until a command of
          + 1/2 (K e_{k-1} + K e_k) . (x0_k - x0_{k-1})     this run is held); the trajectory's work

The last term (observe_x0 true, the default) is the second port, the virtual position: a moving x0 is an
energy source at the arm's port (the spring drags the arm along and does work on it), and counting the work
it does on the spring (exact for a still arm, trapezoidal) keeps that from reading as generated energy.
Then in continuous time E = 1/2 e^t K e + integral v^t B v dt >= 0 for any x0(t), and what drives E below
zero is what the sampled loop adds: the hold, the delay and the discrete velocity. With observe_x0 false
the observer is Hannaford and Ryu's one-port at the arm: every joule the trajectory pulls the arm with counts
as generated, so while x0 moves the controller damps the arm's motion and the arm lags the task's track.

The passivity controller: with the dissipation already commanded but not yet observed (the d commands in
flight, D_j = alpha_j T |v_j|^2 each), W_k = E_k + sum D_j; if W_k < 0 and v_k != 0,

    alpha_k = min(-W_k / (T |v_k|^2), alpha_max)       N s/m, else alpha_k = 0

a damper that dissipates exactly the deficit over the interval its command is held, if v stays v_k there
(the force alpha_k v_k against v_k for T: alpha_k T |v_k|^2 = -W_k). Its real effect reaches E when the
command's interval is observed. With alpha_k = 0 the torque is jt_pd's to the last bit.

Not seen by the law: the cycle's clip (a clipped torque does less work than counted) and any difference
between its model and the arm. Parameters (law_params, all optional):
    alpha_max_nspm  largest damper, N s/m, >= 0 (default 15: with the rig's one-period delay and a backward-
                    difference velocity, a damper on the lightest end-point inertia near the contact point,
                    0.29 kg, is stable to about 26 N s/m in all, and B adds 3)
    delay_samples   periods between a sample and its torque reaching the motors, int >= 0 (default 1)
    observe_x0      count the virtual position's work (default true)
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from impedance_controller.laws import DomainError, Law, LawOutput

__all__ = ["DEFAULTS", "PassivityLaw"]

DEFAULTS: Mapping[str, Any] = {"alpha_max_nspm": 15.0, "delay_samples": 1, "observe_x0": True}
_DELAY_MAX = 1000  # periods: a longer history is surely a mistake in the parameter


def _vec2(name: str, v: Any) -> tuple[float, float]:
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise DomainError(f"{name} must be 2 numbers, got {v!r}") from None
    if a.shape != (2,):
        raise DomainError(f"{name} must have shape (2,), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise DomainError(f"{name} must be finite, got {a.tolist()}")
    return float(a[0]), float(a[1])


def _params(law_params: Mapping[str, Any]) -> tuple[float, int, bool]:
    """(alpha_max_nspm, delay_samples, observe_x0) from law_params, else ValueError naming the parameter."""
    if not isinstance(law_params, Mapping):
        raise DomainError(f"law_params must be a mapping, got {type(law_params).__name__}")
    unknown = sorted(set(law_params) - set(DEFAULTS))
    if unknown:
        raise DomainError(f"law_params: unknown {unknown}; this law takes {sorted(DEFAULTS)}")
    p = {**DEFAULTS, **law_params}
    a = p["alpha_max_nspm"]
    if isinstance(a, bool) or not isinstance(a, (int, float)) or not math.isfinite(a) or a < 0.0:
        raise DomainError(f"law_params.alpha_max_nspm (N s/m) must be a finite number >= 0, got {a!r}")
    d = p["delay_samples"]
    if isinstance(d, bool) or not isinstance(d, int) or not 0 <= d <= _DELAY_MAX:
        raise DomainError(f"law_params.delay_samples must be an integer 0 to {_DELAY_MAX} (sampling periods), "
                          f"got {d!r}")
    o = p["observe_x0"]
    if not isinstance(o, bool):
        raise DomainError(f"law_params.observe_x0 must be true or false, got {o!r}")
    return float(a), d, o


class PassivityLaw(Law):
    """Jacobian-transpose K, B with a time-domain passivity observer and a variable damper (module docstring)."""

    name = "passivity"

    def __init__(self, impedance: Any, model: Any, law_params: Mapping[str, Any] | None = None) -> None:
        self.alpha_max_nspm, self.delay_samples, self.observe_x0 = _params({} if law_params is None else law_params)
        K, B = np.asarray(impedance.K, dtype=float), np.asarray(impedance.B, dtype=float)
        if K.shape != (2, 2) or B.shape != (2, 2):
            raise DomainError(f"impedance K and B must be 2x2, got {K.shape} and {B.shape}")
        # symmetric (the controller's Impedance makes them so): the upper triangle is the matrix
        self._k = (float(K[0, 0]), float(K[0, 1]), float(K[1, 1]))
        self._b = (float(B[0, 0]), float(B[0, 1]), float(B[1, 1]))
        self.model = model  # impedance_controller.arm_model.ArmModel: L(q), J(q), the end-point inertia
        self.reset()

    @classmethod
    def from_config(cls, cfg: Any) -> "PassivityLaw":
        return cls(cfg.impedance, cfg.model, getattr(cfg, "law_params", None))

    def reset(self) -> None:
        self._energy: float | None = None  # E, J (None: the next sample starts the observer)
        self._inflight: tuple[tuple[float, float, float], ...] = ()  # last d+1 (tau1, tau2 N m, D J), newest last
        self._ke: tuple[float, float] = (0.0, 0.0)  # K e of the last sample, N
        self._x0: tuple[float, float] = (0.0, 0.0)  # x0 of the last sample, m
        self._alpha = 0.0

    def retuned(self, cfg: Any) -> "PassivityLaw":
        new = type(self).from_config(cfg)
        new._energy, new._ke, new._x0, new._alpha = self._energy, self._ke, self._x0, self._alpha
        new._inflight = self._inflight[-(new.delay_samples + 1):]
        return new

    @property
    def energy_j(self) -> float | None:
        """The observer's E after the last step, J (None before the first step after a reset)."""
        return self._energy

    @property
    def alpha_nspm(self) -> float:
        """The damper of the last step, N s/m."""
        return self._alpha

    def step(self, q, qdot, f_joystick, x0, period_s) -> LawOutput:  # noqa: ANN001 - see Law.step
        q1, q2 = _vec2("q", q)
        w1, w2 = _vec2("qdot", qdot)
        _vec2("f_joystick", f_joystick)  # not used, but a bad reading is a bad sample all the same
        x01, x02 = _vec2("x0", x0)
        if isinstance(period_s, bool) or not isinstance(period_s, (int, float)) or \
                not (math.isfinite(period_s) and period_s > 0.0):
            raise DomainError(f"period_s must be finite and > 0 (s), got {period_s!r}")
        T = float(period_s)
        x1, x2 = self.model.tip_position((q1, q2)).tolist()
        (j11, j12), (j21, j22) = self.model.jacobian((q1, q2)).tolist()
        xd1, xd2 = j11 * w1 + j12 * w2, j21 * w1 + j22 * w2
        k11, k12, k22 = self._k
        b11, b12, b22 = self._b
        e1, e2 = x01 - x1, x02 - x2
        # jt_pd's arithmetic, term by term: with no damper the torque is its to the last bit
        u1 = k11 * e1 + k12 * e2 - b11 * xd1 - b12 * xd2
        u2 = k12 * e1 + k22 * e2 - b12 * xd1 - b22 * xd2
        ke1, ke2 = k11 * e1 + k12 * e2, k12 * e1 + k22 * e2

        d = self.delay_samples
        if self._energy is None:
            energy = 0.5 * (e1 * ke1 + e2 * ke2)
            inflight: tuple[tuple[float, float, float], ...] = ()
        else:
            energy, inflight = self._energy, self._inflight
            if len(inflight) == d + 1:  # the command held over (t_{k-1}, t_k] is this run's: its work
                h1, h2, _ = inflight[0]
                energy -= h1 * (T * w1) + h2 * (T * w2)
                inflight = inflight[1:]
            if self.observe_x0:
                energy += 0.5 * ((self._ke[0] + ke1) * (x01 - self._x0[0]) + (self._ke[1] + ke2) * (x02 - self._x0[1]))
        pending = energy + sum(dj for _, _, dj in inflight)
        vv = xd1 * xd1 + xd2 * xd2
        alpha = 0.0
        if pending < 0.0 and vv > 0.0:
            alpha = min(-pending / (T * vv), self.alpha_max_nspm)
        if alpha > 0.0:
            u1, u2 = u1 - alpha * xd1, u2 - alpha * xd2
        t1, t2 = j11 * u1 + j21 * u2, j12 * u1 + j22 * u2
        if not all(math.isfinite(v) for v in (t1, t2, energy)):
            raise DomainError(f"passivity: torque or energy overflowed at q={q!r}, qdot={qdot!r}, x0={x0!r} "
                              "(inputs out of range; state kept)")
        singular = self.model.sigma_min((q1, q2)) < self.model.singular_sigma_m
        ma = np.full((2, 2), math.nan) if singular else self.model.endpoint_inertia((q1, q2))
        out = LawOutput(torque=np.array((t1, t2)), x=np.array((x1, x2)), xdot=np.array((xd1, xd2)),
                        force_base=np.zeros(2), m_actual=ma, ff_gain=np.zeros((2, 2)), singular=bool(singular))
        # committed only once the whole step succeeded
        self._energy, self._alpha = energy, alpha
        self._inflight = (*inflight, (t1, t2, alpha * T * vv))[-(d + 1):]
        self._ke, self._x0 = (ke1, ke2), (x01, x02)
        return out
