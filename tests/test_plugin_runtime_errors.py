"""A plugin law's fault at run time (docs/controller-interface.md, "Your own law (plugins)"): any exception,
a NaN or a wrong-sized torque, or no LawOutput at all, is a law error: zero torque, counted in law_errors,
and the cycle answers the next sample. Core only (ControllerCycle), plugins written to tmp_path."""
from __future__ import annotations

import textwrap

import numpy as np
import pytest

from helpers import T_NS
from impedance_controller.cycle import JOY, POTS, X0, ControllerCycle
from impedance_controller.params import ControllerConfig, default_params

PLUGINS = textwrap.dedent("""\
    import dataclasses

    import numpy as np
    from impedance_controller.laws import JtPdLaw


    class Faulty(JtPdLaw):
        # jt_pd, except at the second sample, where it fails in the way its name says
        name = "faulty"

        def step(self, q, qdot, f_joystick, x0, period_s):
            self.n = getattr(self, "n", 0) + 1
            out = super().step(q, qdot, f_joystick, x0, period_s)
            if self.n == 2:
                return self.fault(out)
            return out


    class Nan(Faulty):
        def fault(self, out):
            out.torque[0] = np.nan
            return out


    class ThreeTorques(Faulty):
        def fault(self, out):
            return dataclasses.replace(out, torque=np.zeros(3))


    class RuntimeErr(Faulty):
        def fault(self, out):
            raise RuntimeError("a bug in the plugin")


    class KeyErr(Faulty):
        def fault(self, out):
            return {}["missing"]


    class ReturnsNone(Faulty):
        def fault(self, out):
            return None
    """)

Q, F, XZ = np.array([0.7, 2.4]), np.array([0.1, -0.2]), np.array([0.02, 0.41])


@pytest.mark.parametrize("cls", [
    "Nan", "ThreeTorques", "RuntimeErr", "KeyErr", "ReturnsNone"])
def test_a_plugin_fault_is_a_counted_law_error_and_the_next_sample_is_answered(cls, tmp_path, monkeypatch):
    (tmp_path / "faulty_plugins_h7.py").write_text(PLUGINS)
    monkeypatch.syspath_prepend(str(tmp_path))
    cfg = ControllerConfig.from_params({**default_params(), "law": f"faulty_plugins_h7:{cls}"})
    cyc = ControllerCycle(cfg)
    answers = []
    for k in range(3):
        for kind, v in ((X0, XZ), (POTS, Q), (JOY, F)):
            answers += cyc.offer(kind, k * T_NS, v)
    assert len(answers) == 3
    np.testing.assert_array_equal(answers[1].torque, (0.0, 0.0))
    assert cyc.counts["law_errors"] == 1 and cyc.counts["cycles"] == 2
    assert np.all(answers[0].torque != 0.0) and np.all(answers[2].torque != 0.0)
