"""Scenario files: what one experiment runs (rig, task, controller variants, mode, duration).

A scenario is checked completely before anything starts; every error names the field.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from hogan_lab.running.pkgconfig import default_params, flatten, spec

TOP_KEYS = {"name", "description", "mode", "duration_s", "rig", "trajectory", "controller", "variants"}
REQUIRED_TOP = {"name", "mode", "duration_s", "variants"}
VARIANT_KEYS = {"name", "figure", "description", "controller", "rig", "trajectory"}
MODES = ("lockstep", "realtime")
SECTION_PKG = {"rig": "rig_sim", "trajectory": "trajectory_virtual", "controller": "impedance_controller"}
MAX_DURATION_S = 3600.0


class ScenarioError(ValueError):
    """A scenario file that cannot be run; the message names the field."""


@dataclass(frozen=True)
class Variant:
    """One run of a scenario: full parameter sets for the three nodes."""

    name: str
    figure: int | None
    description: str
    rig: dict[str, Any]
    trajectory: dict[str, Any]
    controller: dict[str, Any]


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    mode: str
    duration_s: float  # simulated (lockstep) or wall (realtime) time of each run, s
    variants: tuple[Variant, ...]
    source: str = ""
    raw: dict[str, Any] = field(default_factory=dict, repr=False)


def default_scenario_path() -> Path:
    return Path(str(resources.files("hogan_lab") / "scenarios" / "paper.yaml"))


def _overrides(where: str, section: Any, defaults: dict[str, Any], pkg: str) -> dict[str, Any]:
    """The section's values, each checked by the node's parameter spec (type, unit, range, choices: what
    its descriptors and its validation refuse), normalised as the node will read them (ints as floats)."""
    if section is None:
        return {}
    if not isinstance(section, dict):
        raise ScenarioError(f"{where}: expected a mapping of parameter names to values")
    node_spec = spec(pkg)
    out = {}
    for key, value in flatten(section).items():
        if key not in defaults or key not in node_spec.names:
            near = [k for k in defaults if k.split(".")[-1] == key.split(".")[-1]]
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            raise ScenarioError(f"{where}.{key}: unknown parameter{hint}")
        try:
            out[key] = node_spec[key].check(value)
        except ValueError as e:
            raise ScenarioError(f"{where}.{e}") from None
    return out


def _check_with_cores(where: str, params: dict[str, dict[str, Any]]) -> None:
    """Each node's own validation of its merged parameters (ranges, list lengths, matrices), so that a
    value a node would refuse at start-up is refused here, before any process starts."""
    from impedance_controller.params import ControllerConfig
    from rig_sim.config import RigConfig
    from trajectory_virtual.params import build_profiles

    built = {}
    for sec, check in (("rig", RigConfig.from_dict), ("trajectory", build_profiles),
                       ("controller", ControllerConfig.from_params)):
        try:
            built[sec] = check(params[sec])
        except (ValueError, TypeError, KeyError) as e:
            raise ScenarioError(f"{where}.{sec}: {e}") from None
    # The LSI-11 divides the angle difference by its own cycle: a rig cycle the controller does
    # not know would scale every velocity (and so B) wrongly, without any error.
    cycle = built["rig"].timing.cycle_s
    period = built["controller"].velocity_period_s
    if abs(period - cycle) > 1e-12 * cycle:
        raise ScenarioError(
            f"{where}.controller.velocity_period_s: {period:g} s differs from the rig's timing.cycle_s "
            f"{cycle:g} s; set both (velocity_period_s = cycle_s)"
        )


def parse_scenario(data: Any, source: str = "<scenario>") -> Scenario:
    """Check a scenario mapping completely; ScenarioError names the first bad field."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: a scenario is a mapping (name, mode, duration_s, variants, ...)")
    unknown = sorted(set(data) - TOP_KEYS)
    if unknown:
        raise ScenarioError(f"{unknown[0]}: unknown field (allowed: {', '.join(sorted(TOP_KEYS))})")
    missing = sorted(REQUIRED_TOP - set(data))
    if missing:
        raise ScenarioError(f"{missing[0]}: missing field")
    if not isinstance(data["name"], str) or not data["name"].strip():
        raise ScenarioError("name: expected a non-empty string")
    if data["mode"] not in MODES:
        raise ScenarioError(f"mode: expected one of {MODES}, got {data['mode']!r}")
    dur = data["duration_s"]
    if isinstance(dur, bool) or not isinstance(dur, (int, float)):
        raise ScenarioError(f"duration_s: expected a number of seconds, got {dur!r}")
    if not (0.0 < float(dur) <= MAX_DURATION_S):
        raise ScenarioError(f"duration_s: must be in (0, {MAX_DURATION_S}] s, got {dur!r}")
    defaults = {sec: default_params(pkg) for sec, pkg in SECTION_PKG.items()}
    common = {sec: _overrides(sec, data.get(sec), defaults[sec], pkg) for sec, pkg in SECTION_PKG.items()}
    variants_raw = data["variants"]
    if not isinstance(variants_raw, list) or not variants_raw:
        raise ScenarioError("variants: expected a non-empty list of runs")
    variants = []
    seen = set()
    for i, v in enumerate(variants_raw):
        where = f"variants[{i}]"
        if not isinstance(v, dict):
            raise ScenarioError(f"{where}: expected a mapping")
        bad = sorted(set(v) - VARIANT_KEYS)
        if bad:
            raise ScenarioError(f"{where}.{bad[0]}: unknown field (allowed: {', '.join(sorted(VARIANT_KEYS))})")
        if "name" not in v:
            raise ScenarioError(f"{where}.name: missing field")
        name = v["name"]
        if not isinstance(name, str) or not name or not all(c.isalnum() or c in "_-" for c in name):
            raise ScenarioError(f"{where}.name: expected letters, digits, '_' or '-', got {name!r}")
        if name in seen:
            raise ScenarioError(f"{where}.name: duplicate variant name {name!r}")
        seen.add(name)
        fig = v.get("figure")
        if fig is not None and (isinstance(fig, bool) or not isinstance(fig, int)):
            raise ScenarioError(f"{where}.figure: expected a figure number, got {fig!r}")
        params = {}
        for sec in SECTION_PKG:
            merged = dict(defaults[sec])
            merged.update(common[sec])
            merged.update(_overrides(f"{where}.{sec}", v.get(sec), defaults[sec], SECTION_PKG[sec]))
            params[sec] = merged
        _check_with_cores(where, params)
        variants.append(
            Variant(name, fig, str(v.get("description", "")), params["rig"], params["trajectory"], params["controller"])
        )
    return Scenario(
        name=data["name"],
        description=str(data.get("description", "")),
        mode=data["mode"],
        duration_s=float(dur),
        variants=tuple(variants),
        source=source,
        raw=copy.deepcopy(data),
    )


def load_scenario(path: str | Path | None = None) -> Scenario:
    """Read and check a scenario file (the paper's by default)."""
    p = Path(path) if path is not None else default_scenario_path()
    try:
        data = yaml.safe_load(p.read_text())
    except FileNotFoundError:
        raise ScenarioError(f"{p}: no such scenario file") from None
    except yaml.YAMLError as e:
        raise ScenarioError(f"{p}: not valid YAML: {e}") from None
    return parse_scenario(data, str(p))
