"""The trajectory node's parameters: their spec, the default YAML, and their validation (no rclpy).

`build_profiles(values)` is what the node (start-up and every change) and the lab's scenario check
call: the spec's types, ranges and choices first, then every profile built from its fields.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

from rig_bus import config as rig_config
from rig_bus.params import Param, Spec

from .profiles import PROFILE_KINDS, profile_from_params

PACKAGE = "trajectory_virtual"
NODE_NAME = "trajectory_virtual"
_BIG = 1e6

# The node's parameters (defaults: config/trajectory_virtual.yaml). Every one may change while the node runs.
SPEC = Spec(NODE_NAME, (
    Param("profile", "str", "", "x0 profile: circle | fixed | line", choices=tuple(PROFILE_KINDS)),
    Param("rate_hz", "float", "Hz", "deprecated and ignored, Hz: x0 answers each /clock (lockstep) or "
          "/rig/joint_pots sample (realtime), so the rig's clock sets the rate", 0.1, 10000.0),
    Param("blend_s", "float", "s", "time over which a parameter change moves x0 to the new profile, s", 0.0, 60.0),
    Param("frame_id", "str", "", "frame_id of /virtual_position"),
    Param("stats_period_s", "float", "s", "period of the JSON counters on /trajectory_virtual/stats, s (wall time)",
          0.01, 3600.0),
    Param("realtime_priority", "int", "1", "SCHED_FIFO priority for every thread of the process (1-99; 0 = leave "
          "the scheduling as started): realtime x0 is on the path of every sample to its torque; what the OS "
          "grants is logged, the node runs on without it", 0, 99),
    Param("circle.center_m", "float[]", "m", "circle centre [x, y], m, base frame", lengths=(2,)),
    Param("circle.radius_m", "float", "m", "circle radius, m", 1e-6, 10.0),
    Param("circle.direction", "int", "1", "circle direction: +1 counter-clockwise, -1 clockwise", -1, 1, step=2),
    Param("circle.lap_time_s", "float", "s", "time of one lap at full speed, s", 1e-3, 1e6),
    Param("circle.start_phase_rad", "float", "rad", "phase at t = 0, rad from the base x axis (-pi/2 = bottom)",
          -_BIG, _BIG),
    Param("circle.ramp_s", "float", "s", "angular speed ramps linearly from 0 to full over this time, s", 0.0, 1e6),
    Param("fixed.point_m", "float[]", "m", "fixed x0 [x, y], m, base frame", lengths=(2,)),
    Param("line.start_m", "float[]", "m", "line start [x, y] (x0 when the line starts), m, base frame", lengths=(2,)),
    Param("line.velocity_mps", "float[]", "m/s", "line velocity [vx, vy], m/s", lengths=(2,)),
))

# `trajectory_virtual --help`'s examples (the arguments after the node's name; tests/test_help_examples.py
# starts the node with each)
HELP_EXAMPLES = (
    "--ros-args -p profile:=fixed -p fixed.point_m:=[0.05,0.3]",
    "--ros-args -p circle.radius_m:=0.12 -p circle.lap_time_s:=3.0",
)


def config_path() -> Path:
    """The default YAML (rig_bus.config: colcon share dir, else sys.prefix/share, else the source tree)."""
    return rig_config.config_path(PACKAGE)


def default_params(path: Path | None = None) -> dict[str, Any]:
    """The node's ros__parameters from the YAML, as dotted names (circle.radius_m)."""
    return rig_config.read_params_file(config_path() if path is None else Path(path), NODE_NAME)


def build_profiles(values: Mapping[str, Any]) -> dict[str, Any]:
    """Validate every parameter (the spec, then each profile's own rules; ValueError naming the field);
    return every profile by kind."""
    v = SPEC.check(values)
    return {kind: profile_from_params(v, kind) for kind in PROFILE_KINDS}


def default_profile(kind: str = "circle", **fields: Any) -> Any:
    """The `kind` profile of the default YAML, with some fields replaced (for in-process use and tests)."""
    values = default_params()
    values.update({f"{kind}.{k}": (list(v) if isinstance(v, tuple) else v) for k, v in fields.items()})
    return profile_from_params(values, kind)
