"""Where a node package's default YAML is, and reading ROS params files (no rclpy).

Each node package keeps its defaults in one YAML, config/<package>.yaml, in the ROS params-file
format (`<node>: ros__parameters: {...}`; nested keys give dotted parameter names). It is found
through ament_index_python (colcon install), else sys.prefix/share/<package>/config (pip install),
else the source tree (<package dir>/../config, editable install).
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from typing import Any, Mapping

import yaml
from ament_index_python.packages import get_package_share_directory


def config_path(package: str) -> Path:
    """The package's default YAML; FileNotFoundError naming every place looked in."""
    name = f"{package}.yaml"
    candidates: list[Path] = []
    try:
        candidates.append(Path(get_package_share_directory(package)) / "config" / name)
    except Exception:  # noqa: BLE001 - not in an ament index (pip or editable install): fall through
        pass
    candidates.append(Path(sys.prefix) / "share" / package / "config" / name)
    spec = importlib.util.find_spec(package)  # finds the package without importing it
    if spec is not None and spec.origin:
        candidates.append(Path(spec.origin).resolve().parent.parent / "config" / name)
    for c in candidates:
        if c.is_file():
            return c
    raise FileNotFoundError(f"{package}: no default config; looked in " + ", ".join(map(str, candidates)))


def flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested mappings -> dotted keys, as ROS does with a params file ({'a': {'b': 1}} -> {'a.b': 1})."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def read_params_file(path: str | Path, node_name: str | None = None) -> dict[str, Any]:
    """The ros__parameters of one node in a ROS params file (`<node>:`, `/<node>:` or `/**:`), flattened.
    Without node_name the file must hold one section. ValueError naming the file otherwise."""
    path = Path(path)
    data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    if not isinstance(data, Mapping):
        raise ValueError(f"{path}: not a ROS params file (a mapping of node names)")
    if node_name is None:
        if len(data) != 1:
            raise ValueError(f"{path}: expected one node section, found {list(data)}")
        keys = [next(iter(data))]
    else:
        keys = [node_name, "/" + node_name, "/**"]
    for key in keys:
        section = data.get(key)
        if isinstance(section, Mapping) and "ros__parameters" in section:
            return flatten(section["ros__parameters"] or {})
    raise ValueError(f"{path}: no '{node_name or keys[0]}: ros__parameters:' section")


def default_params(package: str) -> dict[str, Any]:
    """The package's defaults, dotted names (node name = package name)."""
    return read_params_file(config_path(package), package)
