#!/usr/bin/env python3
"""A foreign controller whose parameters are named K and B0 (as anyone's might be): the example
Jacobian-transpose controller (examples/jt_controller.py) with its K_npm and B_nspm declared under those
names. Its K is a scalar: a bag of it must never be read as impedance_controller's 2x2 K."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "jt_controller.py"
_spec = importlib.util.spec_from_file_location("jt_controller", EXAMPLE)
jt = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(jt)

RENAME = {"K_npm": "K", "B_nspm": "B0"}  # the example's name -> this controller's


class KB0Controller(jt.JTController):
    def declare_parameter(self, name, value=None, *args, **kwargs):  # noqa: ANN001 - rclpy's signature
        return super().declare_parameter(RENAME.get(name, name), value, *args, **kwargs)


if __name__ == "__main__":
    jt.JTController = KB0Controller  # the example's main() makes the node by this name
    sys.exit(jt.main(sys.argv))
