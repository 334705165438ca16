"""Scenario files: what one experiment runs (rig, task, controller variants, mode, duration).

A scenario is checked completely before anything starts; every error names the field.
"""
from __future__ import annotations

import copy
import json
import os
import re
import shutil
import sys
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import yaml
from impedance_controller.params import ControllerConfig
from rig_sim.config import RigConfig
from trajectory_virtual.params import build_profiles

from hogan_lab.base.nodeparams import default_params, flatten, spec

# controller_executable / controller_node: another controller instead of impedance_controller.
CONTROLLER_KEYS = {"controller_executable", "controller_node"}
TOP_KEYS = {"name", "description", "mode", "duration_s", "rig", "trajectory", "controller", "variants",
            "composition", *CONTROLLER_KEYS}
REQUIRED_TOP = {"name", "mode", "duration_s", "variants"}
VARIANT_KEYS = {"name", "figure", "description", "controller", "rig", "trajectory", *CONTROLLER_KEYS}
BUILTIN_CONTROLLER = "impedance_controller"
OTHER_NODES = ("rig_sim", "trajectory_virtual", "recorder", "hogan_recorder", "hogan_orchestrator")
NODE_NAME_RE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")  # a ROS node name without namespace
MODES = ("lockstep", "realtime")
# composition: the nodes of a run in one process (hogan-composed; both modes) or one process per node.
# Absent: the tool's default (hogan-run: separate; hogan-paper, the main job: composed; orchestrator.py).
COMPOSITIONS = ("composed", "separate")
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
    controller: dict[str, Any]  # impedance_controller's full set, or a foreign controller's section as given
    # A foreign controller: the argv that starts it (before --ros-args); () = impedance_controller.
    controller_argv: tuple[str, ...] = ()
    controller_node: str = BUILTIN_CONTROLLER  # the node name the graph checks wait for

    @property
    def foreign_controller(self) -> bool:
        return bool(self.controller_argv)


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    mode: str
    duration_s: float  # simulated (lockstep) or wall (realtime) time of each run, s
    variants: tuple[Variant, ...]
    composition: str | None = None  # "composed" | "separate" | None: the tool's default (COMPOSITIONS)
    source: str = ""
    raw: dict[str, Any] = field(default_factory=dict, repr=False)


def find_console_script(name: str) -> str | None:
    """A console script of this environment (next to the venv's python), else one on PATH; None if neither."""
    cand = Path(sys.executable).parent / name
    if cand.exists():
        return str(cand)
    return shutil.which(name)


def controller_argv(where: str, value: Any, base: Path | None) -> tuple[str, ...]:
    """The argv that starts the controller named by `controller_executable`: a console script name
    (found as find_console_script does), a Python file (run with this environment's python) or an
    executable file; a relative path is taken from the current folder, else the scenario file's."""
    if not isinstance(value, str) or not value.strip():
        raise ScenarioError(f"{where}: expected a console script name or a path, got {value!r}")
    if "/" not in value and not value.endswith(".py"):
        found = find_console_script(value)
        if found is None:
            raise ScenarioError(f"{where}: executable {value!r} not found next to {sys.executable} or on PATH")
        return (found,)
    p = Path(value).expanduser()
    cands = [p] if p.is_absolute() else [Path.cwd() / p] + ([base / p] if base is not None else [])
    f = next((c for c in cands if c.is_file()), None)
    if f is None:
        raise ScenarioError(f"{where}: no such file {value!r} (looked at {', '.join(map(str, cands))})")
    f = f.resolve()
    if f.suffix == ".py":
        return (sys.executable, str(f))
    if not os.access(f, os.X_OK):
        raise ScenarioError(f"{where}: {str(f)!r} is neither a Python file (.py) nor executable")
    return (str(f),)


def _foreign_section(where: str, section: Any) -> dict[str, Any]:
    """A foreign controller's parameters, passed through: only their shape is checked here (ROS parameter
    values); the node validates their names, types and ranges itself."""
    if section is None:
        return {}
    if not isinstance(section, dict):
        raise ScenarioError(f"{where}: expected a mapping of parameter names to values")
    out = {}
    for key, value in flatten(section).items():
        items = value if isinstance(value, (list, tuple)) else [value]
        if not all(isinstance(x, (bool, int, float, str)) for x in items):
            raise ScenarioError(f"{where}.{key}: not a ROS parameter value (bool, int, float, string or a list "
                                f"of them): {value!r}")
        out[key] = list(value) if isinstance(value, tuple) else value
    return out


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
    # a str parameter holding one JSON object (law_params) may be written as a YAML mapping: the node's
    # value is its JSON text, keys sorted so that one mapping is one value
    section = {k: json.dumps(v, sort_keys=True) if isinstance(v, dict) and k in node_spec.names
               and node_spec[k].type == "str" else v for k, v in section.items()}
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


def _check_with_cores(where: str, params: dict[str, dict[str, Any]], foreign: bool = False) -> None:
    """Each node's own validation of its merged parameters (ranges, list lengths, matrices), so that a
    value a node would refuse at start-up is refused here, before any process starts (a foreign
    controller's: by that node, not here)."""
    built = {}
    for sec, check in (("rig", RigConfig.from_dict), ("trajectory", build_profiles),
                       ("controller", ControllerConfig.from_params)):
        if foreign and sec == "controller":
            continue
        try:
            built[sec] = check(params[sec])
        except (ValueError, TypeError, KeyError) as e:
            raise ScenarioError(f"{where}.{sec}: {e}") from None
    # The LSI-11 divides the angle difference by its own cycle: a rig cycle the controller does
    # not know would scale every velocity (and so B) wrongly, without any error.
    if foreign:
        return
    cycle = built["rig"].timing.cycle_s
    period = built["controller"].velocity_period_s
    if abs(period - cycle) > 1e-12 * cycle:
        raise ScenarioError(
            f"{where}.controller.velocity_period_s: {period:g} s differs from the rig's timing.cycle_s "
            f"{cycle:g} s; set both (velocity_period_s = cycle_s)"
        )


def _controller_choice(where: str, v: dict[str, Any], top: tuple[Any, Any], base: Path | None
                       ) -> tuple[tuple[str, ...], str]:
    """(argv, node name) of a variant's controller: each key the variant's, else the top level's."""
    exe = v.get("controller_executable", top[0])
    node = v.get("controller_node", top[1])
    key = "controller_executable"
    exe_where = f"{where}.{key}" if key in v else key
    node_where = f"{where}.controller_node" if "controller_node" in v else "controller_node"
    if exe is None or exe == BUILTIN_CONTROLLER:
        if node is not None and node != BUILTIN_CONTROLLER:
            raise ScenarioError(f"{node_where}: only with controller_executable (another controller)")
        return (), BUILTIN_CONTROLLER
    argv = controller_argv(exe_where, exe, base)
    if node is None:
        node = Path(exe).stem
    if not isinstance(node, str) or not NODE_NAME_RE.fullmatch(node):
        raise ScenarioError(f"{node_where}: expected a ROS node name (letters, digits, '_'), got {node!r}")
    if node in OTHER_NODES:
        raise ScenarioError(f"{node_where}: {node!r} is the name of another node of the run")
    return argv, node


def parse_scenario(data: Any, source: str = "<scenario>") -> Scenario:
    """Check a scenario mapping completely; ScenarioError names the first bad field.

    With controller_executable, the controller section goes to that node as it is (its shape checked,
    not its names or values: the node validates them) and impedance_controller is not run."""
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
    comp = data.get("composition")
    if comp is not None and comp not in COMPOSITIONS:
        raise ScenarioError(f"composition: expected one of {COMPOSITIONS}, got {comp!r}")
    defaults = {sec: default_params(pkg) for sec, pkg in SECTION_PKG.items()}
    base = Path(source).parent if source and not source.startswith("<") else None
    top_ctrl = (data.get("controller_executable"), data.get("controller_node"))
    top_foreign = top_ctrl[0] is not None and top_ctrl[0] != BUILTIN_CONTROLLER
    # The top-level controller section is checked against the controller the variants run.
    common = {sec: (_foreign_section(sec, data.get(sec)) if sec == "controller" and top_foreign
                    else _overrides(sec, data.get(sec), defaults[sec], pkg))
              for sec, pkg in SECTION_PKG.items()}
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
        argv, node = _controller_choice(where, v, top_ctrl, base)
        params = {}
        if argv:  # a foreign controller: its section as given (top level, then the variant's)
            top_sec = common["controller"] if top_foreign else _foreign_section("controller", data.get("controller"))
            params["controller"] = {**top_sec, **_foreign_section(f"{where}.controller", v.get("controller"))}
        elif top_foreign:  # this variant runs impedance_controller: the top section is checked for it
            common_ctrl = _overrides("controller", data.get("controller"), defaults["controller"], BUILTIN_CONTROLLER)
            params["controller"] = {**defaults["controller"], **common_ctrl, **_overrides(
                f"{where}.controller", v.get("controller"), defaults["controller"], BUILTIN_CONTROLLER)}
        for sec in SECTION_PKG:
            if sec in params:
                continue
            merged = dict(defaults[sec])
            merged.update(common[sec])
            merged.update(_overrides(f"{where}.{sec}", v.get(sec), defaults[sec], SECTION_PKG[sec]))
            params[sec] = merged
        _check_with_cores(where, params, foreign=bool(argv))
        variants.append(
            Variant(name, fig, str(v.get("description", "")), params["rig"], params["trajectory"], params["controller"],
                    argv, node)
        )
    return Scenario(
        name=data["name"],
        description=str(data.get("description", "")),
        mode=data["mode"],
        duration_s=float(dur),
        variants=tuple(variants),
        composition=comp,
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
