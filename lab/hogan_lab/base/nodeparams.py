"""The node packages' default parameters and parameter specs, for the lab (one lookup: rig_bus.config).

`config_path`, `flatten`, `read_params_file` and `default_params` are rig_bus.config's (the nodes
use the same); `spec(pkg)` is a node's declarative parameter spec; `write_params_file` writes the
params file a run's node is started with.
"""
from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

import yaml
from rig_bus.config import config_path, default_params, flatten, read_params_file
from rig_bus.params import Spec
from rig_sim.config import RigConfig

__all__ = ["NODE_PACKAGES", "barrier_mounted", "config_path", "default_params", "flatten", "read_params_file", "spec",
           "write_params_file"]

NODE_PACKAGES = ("rig_sim", "trajectory_virtual", "impedance_controller")
_SPEC_MODULE = {"rig_sim": "rig_sim.config", "trajectory_virtual": "trajectory_virtual.params",
                "impedance_controller": "impedance_controller.params"}


def spec(pkg: str) -> Spec:
    """The node's parameter spec (read at call time, so a patched spec is the one used)."""
    if pkg not in _SPEC_MODULE:
        raise ValueError(f"unknown node package {pkg!r} (known: {', '.join(NODE_PACKAGES)})")
    return importlib.import_module(_SPEC_MODULE[pkg]).SPEC


def write_params_file(node_name: str, params: dict[str, Any], path: Path) -> Path:
    """A ROS params file with flat dotted names (rcl accepts dotted keys)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean = {k: (list(v) if isinstance(v, tuple) else v) for k, v in params.items()}
    path.write_text(yaml.safe_dump({node_name: {"ros__parameters": clean}}, sort_keys=True))
    return path


def barrier_mounted(rig: dict[str, Any]) -> bool:
    """Whether the rig these parameters make (rig_sim's defaults for the rest) has its barrier on a spring."""
    full = RigConfig.default().to_dict()
    full.update({k: v for k, v in rig.items() if k in full})
    return RigConfig.from_dict(full).barrier.mounted
