#!/usr/bin/env python3
"""A foreign controller that dies in the middle of a run: the example Jacobian-transpose controller
(examples/jt_controller.py) that kills itself (SIGKILL: no goodbye) after DIE_AFTER answers of a run
whose K_npm is DIE_AT_K_NPM, as a controller with a bug at one setting would."""
from __future__ import annotations

import importlib.util
import os
import signal
import sys
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "jt_controller.py"
_spec = importlib.util.spec_from_file_location("jt_controller", EXAMPLE)
jt = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(jt)

DIE_AT_K_NPM = 200.0
DIE_AFTER = 50  # answers into the run


class DyingController(jt.JTController):
    def answer(self, t, q, x0):  # noqa: ANN001 - the example's signature
        super().answer(t, q, x0)
        if self.K == DIE_AT_K_NPM and t >= DIE_AFTER * self.T_ns:
            os.kill(os.getpid(), signal.SIGKILL)


if __name__ == "__main__":
    jt.JTController = DyingController  # the example's main() makes the node by this name
    sys.exit(jt.main(sys.argv))
