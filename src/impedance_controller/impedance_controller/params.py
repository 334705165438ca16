"""The controller node's parameters: their spec, the default YAML, and their validation (no rclpy).

`ControllerConfig.from_params(values)` builds the core objects (Impedance, ArmModel) from a
flat dict of parameter values, so a value the core refuses is refused as a parameter.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from rig_bus import config as rig_config
from rig_bus.params import Param, Spec

from .arm_model import KEYS, ArmModel
from .eq23 import Impedance
from .laws import DEFAULT_LAW, ENTRY_POINT_GROUP, LAWS, JointPd, Law, make_law

PACKAGE = "impedance_controller"
NODE_NAME = "impedance_controller"
MODES = ("lockstep", "realtime")
MODEL_KEYS = KEYS  # model.<key>

# The node's parameters (defaults: config/impedance_controller.yaml). Every one may change while the node runs.
SPEC = Spec(NODE_NAME, (
    Param("mode", "str", "", "lockstep: the rig waits for each answer; realtime: wall clock, each sample waited "
          "for at most input_deadline_s (both: inputs paired by sample stamp, one answer per sample)", choices=MODES),
    Param("rate_hz", "float", "Hz", "A/D sampling rate, Hz (staleness in realtime; T of the velocity when "
          "velocity_period_s = 0)", 0.1, 100000.0),
    Param("velocity_period_s", "float", "s", "period T dividing the backward difference of the angles, s; "
          "0 = 1 / rate_hz", 0.0, 10.0),
    Param("stale_cycles", "int", "1", "samples given up in a row (or cycles without a valid A/D sample, realtime) "
          "before commanding zero torque", 1, 100000),
    Param("input_deadline_s", "float", "s", "realtime: longest wait, s of steady time from the arrival of a "
          "sample's first input, for the rest of its pots, joystick and x0; then the sample gets no torque (the "
          "rig's D/A holds) and a state message with skipped = 1", 1e-4, 10.0),
    Param("realtime_priority", "int", "1", "SCHED_FIFO priority asked for at start for the node's threads (1-99); "
          "0 = normal scheduling; refused by the OS: logged, and the node runs on without it", 0, 99),
    Param("torque_limit_nm", "float", "N m", "clip of each published motor torque, N m (the D/A range)", 0.0, 1000.0),
    Param("law", "str", "", "the control law (impedance_controller.laws): eq23 = Hogan's eq. 23; jt_pd = "
          "Jacobian-transpose K and B, no inertia shaping, no force feedback (M unused); admittance = the target "
          "M, B, K drive a reference x_c tracked by a joint PD (admittance.*); or your own: an entry point of the "
          f"group {ENTRY_POINT_GROUP} or an import path package.module:Class (docs/controller-interface.md, "
          "plugins). A change at run time starts the new law afresh (its state reset: admittance from the "
          f"measured position). Built in: {', '.join(LAWS)}"),
    Param("law_params", "str", "", "a plugin law's own parameters: one JSON object (e.g. '{\"gain\": 2.0}'), "
          "validated by the law when it is made; '{}' for none (the built-in laws take none)"),
    Param("force_feedback", "bool", "", "use the joystick force in eq. 23 and in the admittance reference "
          "(false: the reading is replaced by zero); jt_pd never uses it"),
    Param("stats_period_s", "float", "s", "period of the JSON counters on /impedance_controller/stats, s "
          "(wall time)", 0.01, 3600.0),
    Param("M", "float[]", "kg", "target inertia, kg: 2x2 row-major list of 4, or a diagonal of 2; symmetric "
          "positive definite", lengths=(2, 4), any_number=True),
    Param("B", "float[]", "N s/m", "target damping, N s/m: list of 4 (row-major) or diagonal of 2; symmetric, "
          "no negative", lengths=(2, 4), any_number=True),
    Param("K", "float[]", "N/m", "target stiffness, N/m: list of 4 (row-major) or diagonal of 2; symmetric, "
          "no negative", lengths=(2, 4), any_number=True),
    Param("admittance.kp_nm_per_rad", "float[]", "N m/rad", "law admittance: joint PD stiffness (joint 1, "
          "joint 2), N m/rad, each > 0", 0.0, 1e6, lo_open=True, lengths=(2,), any_number=True),
    Param("admittance.kd_nms_per_rad", "float[]", "N m s/rad", "law admittance: joint PD damping on the "
          "backward-difference rates (joint 1, joint 2), N m s/rad, each >= 0", 0.0, 1e6, lengths=(2,),
          any_number=True),
    Param("model.l1_m", "float", "m", "controller's model: link 1 length, m", 1e-6, 100.0),
    Param("model.l2_m", "float", "m", "controller's model: link 2 length (elbow to tip), m", 1e-6, 100.0),
    Param("model.i11_kgm2", "float", "kg m^2", "controller's model: I11, kg m^2", 1e-12, 1e6),
    Param("model.i22_kgm2", "float", "kg m^2", "controller's model: I22, kg m^2", 1e-12, 1e6),
    Param("model.i12_kgm2", "float", "kg m^2", "controller's model: I12 (I11 I22 > I12^2), kg m^2", -1e6, 1e6),
    Param("model.singular_sigma_m", "float", "m", "sigma_min(J) below which the law damps J^-1, m", 1e-12, 100.0),
))

# `impedance_controller --help`'s examples (the arguments after the node's name; tests/test_help_examples.py
# starts the node with each): the stiffness and damping lists of 4 (row-major 2x2) or a diagonal of 2.
HELP_EXAMPLES = (
    "--ros-args -p K:=[100.0,0.0,0.0,100.0] -p B:=[5.0,5.0]",
    "--ros-args -p force_feedback:=false",
    "--ros-args -p law:=jt_pd -p mode:=realtime",
)


def config_path() -> Path:
    """The default YAML (rig_bus.config: colcon share dir, else sys.prefix/share, else the source tree)."""
    return rig_config.config_path(PACKAGE)


def default_params(path: Path | None = None) -> dict[str, Any]:
    """The node's ros__parameters from the YAML, as dotted names (model.l1_m)."""
    return rig_config.read_params_file(config_path() if path is None else Path(path), NODE_NAME)


def default_model() -> ArmModel:
    """The controller's arm model of the default YAML."""
    values = default_params()
    return ArmModel.from_dict({k: values[f"model.{k}"] for k in MODEL_KEYS})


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
    law: str = DEFAULT_LAW  # the control law: a registry name (laws.LAWS), entry point or package.module:Class
    admittance: JointPd | None = None  # law admittance: the joint PD gains (N m/rad, N m s/rad)
    law_params: Mapping[str, Any] = field(default_factory=dict)  # a plugin law's own parameters (law_params)

    def make_law(self) -> Law:
        """The law this configuration names, with its parameters and fresh state."""
        return make_law(self)

    @classmethod
    def from_params(cls, values: Mapping[str, Any]) -> "ControllerConfig":
        """Validate and build; ValueError (or the core's DomainError, a ValueError) naming the parameter."""
        v = SPEC.check(values)  # types, ranges, choices, none missing or unknown (the descriptors' own)
        mode, rate, period, stale = v["mode"], v["rate_hz"], v["velocity_period_s"], v["stale_cycles"]
        deadline, prio = v["input_deadline_s"], v["realtime_priority"]
        limit, stats = v["torque_limit_nm"], v["stats_period_s"]
        ff = v["force_feedback"]
        try:
            impedance = Impedance.from_lists(v["M"], v["B"], v["K"])
        except ValueError as exc:  # DomainError names M, B or K
            raise ValueError(f"impedance: {exc}") from None
        try:
            model = ArmModel.from_dict({k: v[f"model.{k}"] for k in MODEL_KEYS})
        except ValueError as exc:
            raise ValueError(f"model.{exc}") from None
        try:
            pd = JointPd(tuple(v["admittance.kp_nm_per_rad"]), tuple(v["admittance.kd_nms_per_rad"]))
        except ValueError as exc:  # DomainError names admittance.kp_nm_per_rad / kd_nms_per_rad
            raise ValueError(str(exc)) from None
        law_params = parse_law_params(v["law_params"])
        if v["law"] in LAWS and law_params:
            raise ValueError(f"law_params: the built-in law {v['law']!r} takes none, got {sorted(law_params)}")
        cfg = cls(
            impedance=impedance, model=model, force_feedback=ff, mode=mode, rate_hz=rate,
            velocity_period_s=period if period > 0.0 else 1.0 / rate, stale_cycles=int(stale),
            input_deadline_s=deadline, realtime_priority=int(prio), torque_limit_nm=limit, stats_period_s=stats,
            law=v["law"], admittance=pd, law_params=law_params,
        )
        if v["law"] not in LAWS:
            cfg.make_law()  # a plugin: it must import and accept its parameters now, not at the first sample
        return cfg


def parse_law_params(text: Any) -> dict[str, Any]:
    """law_params: a JSON object (a str), or a mapping as a scenario's YAML gives it; ValueError naming it."""
    if isinstance(text, Mapping):
        return dict(text)
    if not isinstance(text, str):
        raise ValueError(f"law_params: expected a JSON object as a string, got {text!r}")
    try:
        value = json.loads(text) if text.strip() else {}
    except json.JSONDecodeError as exc:
        raise ValueError(f"law_params: not JSON ({exc.msg} at character {exc.pos}): {text!r}") from None
    if not isinstance(value, dict):
        raise ValueError(f"law_params: expected a JSON object {{name: value}}, got {text!r}")
    return value
