"""Plugin laws for the tests, written as a researcher outside the package would: only the documented
interface (impedance_controller.laws.Law, law.LawOutput, the configuration's model, impedance and
law_params) and numpy. Named by import path (lab_laws:ScaledJt) with tests/plugins on the path.
"""
from __future__ import annotations

import math

import numpy as np

from impedance_controller.laws import Law, LawOutput

NAN4 = np.full((2, 2), math.nan)


class ScaledJt(Law):
    """tau = J^t gain [K (x0 - L(q)) - B J q'] (a Jacobian-transpose law; law_params {"gain": > 0})."""

    name = "scaled_jt"

    def __init__(self, cfg, gain: float) -> None:
        self.K, self.B, self.model, self.gain = cfg.impedance.K, cfg.impedance.B, cfg.model, gain

    @classmethod
    def from_config(cls, cfg):
        params = dict(cfg.law_params)
        gain = params.pop("gain", 1.0)
        if params:
            raise ValueError(f"law_params: unknown parameter(s) {sorted(params)} (known: gain)")
        if isinstance(gain, bool) or not isinstance(gain, (int, float)) or not gain > 0:
            raise ValueError(f"law_params.gain: must be a number > 0, got {gain!r}")
        return cls(cfg, float(gain))

    def step(self, q, qdot, f_joystick, x0, period_s):
        x = self.model.tip_position(q)
        J = self.model.jacobian(q)
        xd = J @ np.asarray(qdot, float)
        u = self.gain * (self.K @ (np.asarray(x0, float) - x) - self.B @ xd)
        return LawOutput(torque=J.T @ u, x=x, xdot=xd, force_base=np.zeros(2), m_actual=NAN4, ff_gain=NAN4,
                         singular=False)


class FailsAtStiffness(ScaledJt):
    """ScaledJt that raises a RuntimeError (a plugin's bug) in every step when K11 equals law_params' k_fail."""

    name = "fails_at_stiffness"

    @classmethod
    def from_config(cls, cfg):
        params = dict(cfg.law_params)
        k_fail = params.pop("k_fail", -1.0)
        law = super().from_config(type("C", (), {"impedance": cfg.impedance, "model": cfg.model,
                                                 "law_params": params})())
        law.k_fail = float(k_fail)
        return law

    def step(self, q, qdot, f_joystick, x0, period_s):
        if self.K[0, 0] == self.k_fail:
            raise RuntimeError(f"plugin bug at K = {self.k_fail}")
        return super().step(q, qdot, f_joystick, x0, period_s)


class ReturnsNaN(ScaledJt):
    """A plugin whose torque is NaN: never reaches the motors."""

    name = "returns_nan"

    def step(self, q, qdot, f_joystick, x0, period_s):
        out = super().step(q, qdot, f_joystick, x0, period_s)
        return LawOutput(torque=np.array([math.nan, 0.0]), x=out.x, xdot=out.xdot, force_base=out.force_base,
                         m_actual=out.m_actual, ff_gain=out.ff_gain, singular=False)


class NotALaw:
    """Has a step but is not a Law."""

    def step(self, *args):
        return None


class Incomplete(Law):
    """A Law without step."""

    name = "incomplete"

    @classmethod
    def from_config(cls, cfg):
        return cls()
