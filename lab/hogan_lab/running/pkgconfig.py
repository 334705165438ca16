"""The node packages' default parameters (their config/*.yaml), flattened to dotted names."""
from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

import yaml

NODE_PACKAGES = ("rig_sim", "trajectory_virtual", "impedance_controller")


def config_path(pkg: str) -> Path:
    """Where the package's default YAML is, found by the package itself (colcon share dir, pip
    share dir, or the source tree)."""
    if pkg == "rig_sim":
        from rig_sim.config import RigConfig

        return RigConfig.default_yaml_path()
    if pkg in ("trajectory_virtual", "impedance_controller"):
        return importlib.import_module(f"{pkg}.params").config_path()
    raise ValueError(f"unknown node package {pkg!r} (known: {', '.join(NODE_PACKAGES)})")


def flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dicts to dotted keys, as ROS does with a params file."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def read_params_file(path: Path, node_name: str | None = None) -> dict[str, Any]:
    """The ros__parameters of one node in a ROS params file, flattened."""
    data = yaml.safe_load(Path(path).read_text()) or {}
    if node_name is None:
        if len(data) != 1:
            raise ValueError(f"{path}: expected one node section, found {list(data)}")
        node_name = next(iter(data))
    section = data.get(node_name)
    if not isinstance(section, dict) or "ros__parameters" not in section:
        raise ValueError(f"{path}: no '{node_name}: ros__parameters:' section")
    return flatten(section["ros__parameters"])


def default_params(pkg: str) -> dict[str, Any]:
    """The package's defaults (node name = package name)."""
    return read_params_file(config_path(pkg), pkg)


def write_params_file(node_name: str, params: dict[str, Any], path: Path) -> Path:
    """A ROS params file with flat dotted names (rcl accepts dotted keys)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    clean = {k: (list(v) if isinstance(v, tuple) else v) for k, v in params.items()}
    path.write_text(yaml.safe_dump({node_name: {"ros__parameters": clean}}, sort_keys=True))
    return path
