"""Where the package's default parameters live (config/trajectory_virtual.yaml), and reading them (no rclpy)."""
from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any

import yaml

from .profiles import PROFILE_KINDS, _flatten, profile_from_params

PACKAGE = "trajectory_virtual"
NODE_NAME = "trajectory_virtual"


def config_path() -> Path:
    """The default YAML: colcon share dir, else sys.prefix/share (pip), else the source tree."""
    candidates: list[Path] = []
    try:
        from ament_index_python.packages import get_package_share_directory

        candidates.append(Path(get_package_share_directory(PACKAGE)) / "config" / f"{PACKAGE}.yaml")
    except Exception:  # not in an ament index (pip or editable install): fall through
        pass
    candidates.append(Path(sys.prefix) / "share" / PACKAGE / "config" / f"{PACKAGE}.yaml")
    candidates.append(Path(__file__).resolve().parent.parent / "config" / f"{PACKAGE}.yaml")
    for c in candidates:
        if c.is_file():
            return c
    raise FileNotFoundError(f"{PACKAGE}: no default config; looked in " + ", ".join(map(str, candidates)))


def default_params(path: Path | None = None) -> dict[str, Any]:
    """The node's ros__parameters from the YAML, as dotted names (circle.radius_m)."""
    path = config_path() if path is None else Path(path)
    data = yaml.safe_load(path.read_text()) or {}
    try:
        section = data[NODE_NAME]["ros__parameters"]
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{path}: no '{NODE_NAME}: ros__parameters:' section") from exc
    return _flatten(section)


def build_profiles(values: dict[str, Any]) -> dict[str, Any]:
    """Validate every profile's fields and the node's own numbers (ValueError naming the field); return the selected profile and all."""
    built = {kind: profile_from_params(values, kind) for kind in PROFILE_KINDS}
    kind = values["profile"]
    if kind not in PROFILE_KINDS:
        raise ValueError(f"profile: must be one of {sorted(PROFILE_KINDS)}, got {kind!r}")
    r = float(values["rate_hz"])
    if not (math.isfinite(r) and r > 0.0):
        raise ValueError(f"rate_hz: must be > 0 Hz, got {values['rate_hz']!r}")
    sp = float(values["stats_period_s"])
    if not (math.isfinite(sp) and sp > 0.0):
        raise ValueError(f"stats_period_s: must be > 0 s, got {values['stats_period_s']!r}")
    b = float(values["blend_s"])
    if not (math.isfinite(b) and b >= 0.0):
        raise ValueError(f"blend_s: must be >= 0 s, got {values['blend_s']!r}")
    return built
