"""The controller node's parameters: the default YAML, their descriptions, and their validation (no rclpy).

`ControllerConfig.from_params(values)` builds the core objects (Impedance, ArmModel) from a
flat dict of parameter values, so a value the core refuses is refused as a parameter.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import yaml

from .arm_model import ArmModel
from .law import Impedance

PACKAGE = "impedance_controller"
NODE_NAME = "impedance_controller"
MODES = ("lockstep", "realtime")
MODEL_KEYS = ("l1_m", "l2_m", "i11_kgm2", "i22_kgm2", "i12_kgm2", "singular_sigma_m")

# name -> (description with unit, (lo, hi) range for scalars or None)
DESCRIPTIONS: dict[str, tuple[str, tuple[float, float] | None]] = {
    "mode": ("lockstep: the rig waits for each answer; realtime: wall clock, each sample waited for at most "
             "input_deadline_s (both: inputs paired by sample stamp, one answer per sample)", None),
    "rate_hz": ("A/D sampling rate, Hz (staleness in realtime; T of the velocity when velocity_period_s = 0)", (0.1, 100000.0)),
    "velocity_period_s": ("period T dividing the backward difference of the angles, s; 0 = 1 / rate_hz", (0.0, 10.0)),
    "stale_cycles": ("samples given up in a row (or cycles without a valid A/D sample, realtime) before "
                     "commanding zero torque", (1, 100000)),
    "input_deadline_s": ("realtime: longest wait, s of steady time from the arrival of a sample's first input, "
                         "for the rest of its pots, joystick and x0; then the sample gets no torque (the rig's "
                         "D/A holds) and a state message with skipped = 1", (1e-4, 10.0)),
    "realtime_priority": ("SCHED_FIFO priority asked for at start for the node's threads (1-99); 0 = normal "
                          "scheduling; refused by the OS: logged, and the node runs on without it", (0, 99)),
    "torque_limit_nm": ("clip of each published motor torque, N m (the D/A range)", (0.0, 1000.0)),
    "force_feedback": ("use the joystick force in eq. 23 (false: the reading is replaced by zero)", None),
    "stats_period_s": ("period of the JSON counters on /impedance_controller/stats, s (wall time)", (0.01, 3600.0)),
    "M": ("target inertia, kg: 2x2 row-major list of 4, or a diagonal of 2; symmetric positive definite", None),
    "B": ("target damping, N s/m: list of 4 (row-major) or diagonal of 2; symmetric, no negative", None),
    "K": ("target stiffness, N/m: list of 4 (row-major) or diagonal of 2; symmetric, no negative", None),
    "model.l1_m": ("controller's model: link 1 length, m", (1e-6, 100.0)),
    "model.l2_m": ("controller's model: link 2 length (elbow to tip), m", (1e-6, 100.0)),
    "model.i11_kgm2": ("controller's model: I11, kg m^2", (1e-12, 1e6)),
    "model.i22_kgm2": ("controller's model: I22, kg m^2", (1e-12, 1e6)),
    "model.i12_kgm2": ("controller's model: I12 (I11 I22 > I12^2), kg m^2", (-1e6, 1e6)),
    "model.singular_sigma_m": ("sigma_min(J) below which the law damps J^-1, m", (1e-12, 100.0)),
}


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


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def default_params(path: Path | None = None) -> dict[str, Any]:
    """The node's ros__parameters from the YAML, as dotted names (model.l1_m)."""
    path = config_path() if path is None else Path(path)
    data = yaml.safe_load(path.read_text()) or {}
    try:
        section = data[NODE_NAME]["ros__parameters"]
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{path}: no '{NODE_NAME}: ros__parameters:' section") from exc
    return _flatten(section)


def _number(values: Mapping[str, Any], name: str) -> float:
    v = values[name]
    if isinstance(v, bool):
        raise ValueError(f"{name}: expected a number, got {v!r}")
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a number, got {v!r}") from None
    if not math.isfinite(f):
        raise ValueError(f"{name}: must be finite, got {v!r}")
    return f


@dataclass(frozen=True)
class ControllerConfig:
    """Everything one cycle needs, validated; rebuilt on every accepted parameter change."""

    impedance: Impedance  # target M (kg), B (N s/m), K (N/m)
    model: ArmModel  # the controller's arm model
    force_feedback: bool  # use the joystick in eq. 23
    mode: str  # "lockstep" | "realtime"
    rate_hz: float  # A/D rate, Hz
    velocity_period_s: float  # T of the backward difference, s (resolved: never 0)
    stale_cycles: int  # samples given up in a row before zero torque
    input_deadline_s: float  # realtime: longest wait for a sample's inputs, s (steady time)
    realtime_priority: int  # SCHED_FIFO priority asked for, 0 = none
    torque_limit_nm: float  # published |tau| clip, N m
    stats_period_s: float  # stats period, s

    @classmethod
    def from_params(cls, values: Mapping[str, Any]) -> "ControllerConfig":
        """Validate and build; ValueError (or the core's DomainError, a ValueError) naming the parameter."""
        for name, (_, rng) in DESCRIPTIONS.items():  # the descriptors' ranges, so the node's parameter
            if rng is None or name not in values:    # service and a scenario check refuse the same values
                continue
            v = values[name]
            if isinstance(v, (int, float)) and not isinstance(v, bool) and not (rng[0] <= v <= rng[1]):
                raise ValueError(f"{name}: must be in [{rng[0]:g}, {rng[1]:g}], got {v!r}")
        mode = values["mode"]
        if mode not in MODES:
            raise ValueError(f"mode: must be one of {list(MODES)}, got {mode!r}")
        rate = _number(values, "rate_hz")
        if rate <= 0.0:
            raise ValueError(f"rate_hz: must be > 0 Hz, got {rate!r}")
        period = _number(values, "velocity_period_s")
        if period < 0.0:
            raise ValueError(f"velocity_period_s: must be >= 0 s (0 = 1 / rate_hz), got {period!r}")
        stale = values["stale_cycles"]
        if isinstance(stale, bool) or not isinstance(stale, int) or stale < 1:
            raise ValueError(f"stale_cycles: must be an integer >= 1, got {stale!r}")
        deadline = _number(values, "input_deadline_s")
        if deadline <= 0.0:
            raise ValueError(f"input_deadline_s: must be > 0 s, got {deadline!r}")
        prio = values["realtime_priority"]
        if isinstance(prio, bool) or not isinstance(prio, int) or not 0 <= prio <= 99:
            raise ValueError(f"realtime_priority: must be an integer in [0, 99] (0 = off), got {prio!r}")
        limit = _number(values, "torque_limit_nm")
        if limit < 0.0:
            raise ValueError(f"torque_limit_nm: must be >= 0 N m, got {limit!r}")
        stats = _number(values, "stats_period_s")
        if stats <= 0.0:
            raise ValueError(f"stats_period_s: must be > 0 s, got {stats!r}")
        ff = values["force_feedback"]
        if not isinstance(ff, bool):
            raise ValueError(f"force_feedback: must be a bool, got {ff!r}")
        try:
            impedance = Impedance.from_lists(values["M"], values["B"], values["K"])
        except ValueError as exc:  # DomainError names M, B or K
            raise ValueError(f"impedance: {exc}") from None
        try:
            model = ArmModel.from_dict({k: values[f"model.{k}"] for k in MODEL_KEYS if f"model.{k}" in values})
        except ValueError as exc:
            raise ValueError(f"model.{exc}") from None
        return cls(
            impedance=impedance, model=model, force_feedback=ff, mode=mode, rate_hz=rate,
            velocity_period_s=period if period > 0.0 else 1.0 / rate, stale_cycles=int(stale),
            input_deadline_s=deadline, realtime_priority=int(prio), torque_limit_nm=limit, stats_period_s=stats,
        )
