"""The declarative parameter specs (rig_bus.params): one source for the descriptors, the validation,
the lab's scenario check and docs/parameters.md.

- every node's spec and its YAML name the same parameters, and the defaults pass the spec;
- docs/parameters.md is what scripts/gen_parameters.py makes from the specs now;
- for EVERY parameter of every node, bad values generated from its spec entry (wrong type, beyond
  the range, the open end, off the step, a bad choice, a wrong length, NaN) are refused by the
  node at start-up (the real constructor, in-process, with the value as an override), by its
  validation, and by the scenario check, each naming the parameter;
- adding a parameter is one spec entry plus its YAML default: a temporary copy of the controller's
  spec with one more entry is seen by the descriptor, the validation, the scenario check and the table.
"""
from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import pytest
import yaml

import impedance_controller.params as ctl_params
import rig_bus.config
import rig_sim.config as rig_config
import trajectory_virtual.params as trj_params
from hogan_lab.running.scenario import ScenarioError, parse_scenario
from rig_bus.params import Param, Spec

ROOT = Path(__file__).resolve().parents[1]
# section of a scenario -> (package, its spec module, the node's own validation of a full value set)
NODES = {
    "rig": ("rig_sim", rig_config, lambda v: rig_config.RigConfig.from_dict(v)),
    "trajectory": ("trajectory_virtual", trj_params, lambda v: trj_params.build_profiles(v)),
    "controller": ("impedance_controller", ctl_params, lambda v: ctl_params.ControllerConfig.from_params(v)),
}


def _gen_module():
    spec = importlib.util.spec_from_file_location("gen_parameters", ROOT / "scripts" / "gen_parameters.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def bad_values(p: Param) -> list:
    """Values the spec entry refuses, derived from it alone (not listed by hand)."""
    out: list = []
    if p.type == "bool":
        out += ["yes", 1]
    elif p.type == "str":
        out += [1.5]
        if p.choices:
            out.append("no_such_" + p.name.replace(".", "_"))
    elif p.type in ("int", "float"):
        out += ["fast", math.nan] if p.type == "float" else ["many", 2.5]
        if p.lo is not None:
            out.append(p.lo if p.lo_open else p.lo - (0.01 * abs(p.lo) + 1.0))
        if p.hi is not None and math.isfinite(p.hi) and p.hi < 2**62:
            out.append(p.hi + 0.01 * abs(p.hi) + 1.0)
        if p.type == "int":
            out = [int(v) if isinstance(v, float) and v.is_integer() else v for v in out]
            if p.step and p.step > 1:
                out.append(int(p.lo) + 1)
    elif p.type == "float[]":
        n = max(p.lengths) if p.lengths else 2
        out += ["a matrix", [math.nan] * n]
        if p.lengths:
            out.append([1.0] * (n + 1))
        if p.hi is not None and math.isfinite(p.hi):
            out.append([p.hi + 1.0] * n)
    assert out, p
    return out


CASES = [(sec, p.name, bad) for sec, (_, mod, _) in NODES.items() for p in mod.SPEC.params for bad in bad_values(p)]


def _scenario(section: str, values: dict) -> dict:
    return {"name": "spec_check", "mode": "lockstep", "duration_s": 1.0, section: values, "variants": [{"name": "a"}]}


@pytest.mark.parametrize("section", sorted(NODES))
def test_spec_and_yaml_name_the_same_parameters_and_the_defaults_pass(section):
    pkg, mod, validate = NODES[section]
    defaults = rig_bus.config.default_params(pkg)
    mod.SPEC.check_names(defaults)
    assert mod.SPEC.check(defaults).keys() == defaults.keys()
    validate(defaults)
    assert all(p.unit or p.type in ("bool", "str") for p in mod.SPEC.params), "a quantity without a unit"
    assert all(p.description.strip() for p in mod.SPEC.params)


def test_docs_parameters_md_is_current():
    assert _gen_module().main(["--check"]) == 0, "docs/parameters.md is stale: run scripts/gen_parameters.py"


def test_every_parameter_of_every_node_has_generated_bad_values():
    per_node = {sec: {name for s, name, _ in CASES if s == sec} for sec in NODES}
    for sec, (_, mod, _) in NODES.items():
        assert per_node[sec] == set(mod.SPEC.names), sec
    assert len(CASES) >= 3 * sum(len(m.SPEC.params) for _, m, _ in NODES.values()) // 2


@pytest.mark.parametrize("section, name, bad", CASES, ids=[f"{s}.{n}={b!r}" for s, n, b in CASES])
def test_a_value_the_node_refuses_is_refused_by_the_scenario_check(section, name, bad):
    pkg, _, validate = NODES[section]
    values = {**rig_bus.config.default_params(pkg), name: bad}
    with pytest.raises(ValueError, match=name.replace(".", r"\.")):
        validate(values)  # what the node runs at start-up and on every change
    with pytest.raises(ScenarioError, match=rf"{section}\.{name.replace('.', chr(92) + '.')}"):
        parse_scenario(_scenario(section, {name: bad}))


def test_the_nodes_refuse_every_generated_value_at_start_up(inproc_ros):
    """The real start-up path: the node's constructor with the value as a parameter override."""
    from rclpy.parameter import Parameter

    from impedance_controller.node import ImpedanceControllerNode
    from rig_sim.node import RigNode
    from trajectory_virtual.node import TrajectoryVirtualNode

    cls = {"rig": RigNode, "trajectory": TrajectoryVirtualNode, "controller": ImpedanceControllerNode}
    accepted = []
    for section, name, bad in CASES:
        if isinstance(bad, list) and any(isinstance(x, float) and math.isnan(x) for x in bad):
            over = Parameter(name, Parameter.Type.DOUBLE_ARRAY, bad)
        else:
            over = Parameter(name, value=bad)
        try:
            node = cls[section](context=inproc_ros, parameter_overrides=[over])
        except Exception:  # noqa: BLE001 - refused: rclpy's type/range errors or the node's ValueError
            continue
        node.destroy_node()
        accepted.append(f"{section}.{name}={bad!r}")
    assert not accepted, f"started with: {accepted}"


def test_adding_one_parameter_is_one_spec_entry_plus_its_yaml_default(tmp_path, monkeypatch, inproc_ros):
    from impedance_controller.node import ImpedanceControllerNode

    new = Param("extra_gain", "float", "1", "a parameter added by the test: a gain, 1", 0.0, 2.0)
    # the two edits: the spec entry and the YAML default (a copy of the package's YAML)
    monkeypatch.setattr(ctl_params, "SPEC", ctl_params.SPEC.with_param(new))
    doc = yaml.safe_load(ctl_params.config_path().read_text())
    doc["impedance_controller"]["ros__parameters"]["extra_gain"] = 1.0
    yaml_copy = tmp_path / "impedance_controller.yaml"
    yaml_copy.write_text(yaml.safe_dump(doc))
    real = rig_bus.config.config_path
    monkeypatch.setattr(rig_bus.config, "config_path",
                        lambda pkg: yaml_copy if pkg == "impedance_controller" else real(pkg))

    # descriptor: the node declares it, with the spec's description and range
    node = ImpedanceControllerNode(context=inproc_ros)
    try:
        d = node.describe_parameter("extra_gain")
        assert "added by the test" in d.description
        assert (d.floating_point_range[0].from_value, d.floating_point_range[0].to_value) == (0.0, 2.0)
        assert node.get_parameter("extra_gain").value == 1.0
    finally:
        node.destroy_node()
    # validation
    defaults = ctl_params.default_params()
    ctl_params.ControllerConfig.from_params({**defaults, "extra_gain": 1.5})
    with pytest.raises(ValueError, match="extra_gain"):
        ctl_params.ControllerConfig.from_params({**defaults, "extra_gain": 2.5})
    # scenario check
    sc = parse_scenario(_scenario("controller", {"extra_gain": 1.5}))
    assert sc.variants[0].controller["extra_gain"] == 1.5
    with pytest.raises(ScenarioError, match=r"controller\.extra_gain"):
        parse_scenario(_scenario("controller", {"extra_gain": 2.5}))
    # docs table
    assert "| `extra_gain` | float | 1 | [0, 2] | while running |" in _gen_module().render()


def test_a_yaml_default_without_a_spec_entry_stops_the_node(tmp_path, monkeypatch, inproc_ros):
    from impedance_controller.node import ImpedanceControllerNode

    doc = yaml.safe_load(ctl_params.config_path().read_text())
    doc["impedance_controller"]["ros__parameters"]["extra_gain"] = 1.0
    yaml_copy = tmp_path / "impedance_controller.yaml"
    yaml_copy.write_text(yaml.safe_dump(doc))
    monkeypatch.setattr(rig_bus.config, "config_path", lambda pkg: yaml_copy)
    with pytest.raises(ValueError, match=r"unknown parameter\(s\) \['extra_gain'\]"):
        ImpedanceControllerNode(context=inproc_ros)


def test_spec_rules():
    p = Param("x", "float", "m", "a length, m", 0.0, 1.0, lo_open=True)
    assert p.check(1) == 1.0 and isinstance(p.check(1), float)
    for bad in (0.0, 1.5, math.inf, True, "1"):
        with pytest.raises(ValueError, match="x"):
            p.check(bad)
    assert Param("v", "float", "rad/s", "a speed", 0.0, math.inf).check(math.inf) == math.inf
    d = Param("d", "int", "1", "a direction", -1, 1, step=2)
    assert d.check(-1) == -1 and d.check(1.0) == 1
    with pytest.raises(ValueError):
        d.check(0)
    with pytest.raises(ValueError, match="twice"):
        Spec("n", (p, p))
    with pytest.raises(ValueError, match="missing"):
        Spec("n", (p,)).check({})
    with pytest.raises(ValueError, match="unknown"):
        Spec("n", (p,)).check({"x": 0.5, "y": 1})
