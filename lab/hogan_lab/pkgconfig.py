"""The node packages' default parameters (their config/*.yaml), flattened to dotted names."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from typing import Any

import yaml

NODE_PACKAGES = ("rig_sim", "trajectory_virtual", "impedance_controller")


def config_path(pkg: str) -> Path:
    """Where the package's default YAML is: colcon share dir, pip share dir, or the source tree."""
    candidates = []
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory(pkg)) / "config" / f"{pkg}.yaml")
    except Exception:  # not in an ament index: a pip or editable install
        pass
    candidates.append(Path(sys.prefix) / "share" / pkg / "config" / f"{pkg}.yaml")
    spec = importlib.util.find_spec(pkg)
    if spec is not None and spec.origin:
        candidates.append(Path(spec.origin).resolve().parent.parent / "config" / f"{pkg}.yaml")
    for c in candidates:
        if c.is_file():
            return c
    raise FileNotFoundError(f"no default config for {pkg}; looked in: " + ", ".join(map(str, candidates)))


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
