"""Scenario files: a bad one is refused before anything starts, with a message naming the field.

hogan_lab.running.scenario in-process, then the two CLIs (hogan-run, hogan-paper) as subprocesses: exit 2,
the field on stderr, and no run folder or bag folder created (the orchestrator creates the run's
folder, its logs and the bag only after the scenario has been accepted, so their absence shows
that no node was started).
"""
from __future__ import annotations

import copy
import json
import subprocess
from typing import Any

import pytest
import yaml

from hogan_lab.running.scenario import ScenarioError, default_scenario_path, load_scenario, parse_scenario

from helpers import VENV_BIN  # noqa: E402


def paper_data() -> dict[str, Any]:
    return yaml.safe_load(default_scenario_path().read_text())


def test_default_scenario_is_the_papers_task():
    sc = load_scenario()
    assert sc.mode == "lockstep" and sc.duration_s == 5.0
    names = [v.name for v in sc.variants]
    assert names == ["with_force_feedback", "without_force_feedback"]
    ff, noff = sc.variants
    assert ff.controller["force_feedback"] is True and noff.controller["force_feedback"] is False
    # Everything else comes from the nodes' own defaults (docs/rig-reference.md): K = 4.5 lbf/ft, the barrier.
    assert ff.controller["K"] == noff.controller["K"] == [65.67, 0.0, 0.0, 65.67]
    assert ff.rig["barrier.point_m"] == [0.0, 0.4] and ff.trajectory["circle.radius_m"] == 0.1


def _with(path: tuple, value: Any, delete: bool = False) -> dict[str, Any]:
    """The paper's scenario with one entry (a key path; ints index lists) changed or deleted."""
    d = copy.deepcopy(paper_data())
    node = d
    for k in path[:-1]:
        node = node.setdefault(k, {}) if isinstance(k, str) else node[k]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return d


BAD = [
    # (what, scenario, words the message must contain)
    ("unknown top-level key", _with(("durations",), 5.0), ["durations", "unknown field"]),
    ("duration with a unit in the value", _with(("duration_s",), "5 s"), ["duration_s", "5 s"]),
    ("duration in ms under another key", _with(("duration_ms",), 5000), ["duration_ms", "unknown field"]),
    ("missing duration", _with(("duration_s",), None, delete=True), ["duration_s", "missing"]),
    ("missing variants", _with(("variants",), None, delete=True), ["variants", "missing"]),
    ("zero duration", _with(("duration_s",), 0), ["duration_s"]),
    ("bad mode", _with(("mode",), "fast"), ["mode", "fast"]),
    ("unknown node parameter", _with(("controller",), {"stiffness": 65.67}),
     ["controller.stiffness", "unknown parameter"]),
    ("unknown nested parameter", _with(("rig",), {"joystick": {"stiffness": 1.0}}),
     ["rig.joystick.stiffness", "unknown parameter"]),
    ("unknown parameter in a variant", _with(("variants", 0, "controller", "gain"), 2.0),
     ["variants[0].controller.gain", "unknown parameter"]),
    ("unknown variant key", _with(("variants", 1, "colour"), "red"), ["variants[1].colour", "unknown field"]),
    ("variant without a name", _with(("variants", 0, "name"), None, delete=True), ["variants[0].name", "missing"]),
    ("duplicate variant name", _with(("variants", 1, "name"), "with_force_feedback"),
     ["variants[1].name", "duplicate"]),
    ("wrong type: bool as text", _with(("variants", 0, "controller", "force_feedback"), "yes"),
     ["variants[0].controller.force_feedback", "true/false"]),
    ("wrong type: text for a number", _with(("trajectory",), {"circle": {"radius_m": "10 cm"}}),
     ["trajectory.circle.radius_m", "10 cm"]),
    ("wrong type: number for a list", _with(("controller",), {"K": 65.67}), ["controller.K", "list"]),
    ("wrong type: fraction for a count", _with(("rig",), {"adc": {"pot_bits": 12.5}}),
     ["rig.adc.pot_bits", "whole number"]),
    ("list of the wrong length", _with(("controller",), {"K": [1.0, 2.0, 3.0]}), ["controller", "K"]),
    ("value a node would refuse", _with(("rig",), {"joystick": {"stiffness_npm": -1.0}}),
     ["rig", "joystick.stiffness_npm"]),
    ("negative stiffness matrix", _with(("variants", 1, "controller", "K"), [-5.0, 0.0, 0.0, -5.0]),
     ["variants[1].controller", "K"]),
    ("not a mapping", ["name", "mode"], ["mapping"]),
    ("out of a descriptor's range", _with(("controller",), {"torque_limit_nm": 5000.0}),
     ["controller", "torque_limit_nm", "5000"]),
    ("a profile not selected but invalid", _with(("trajectory",), {"profile": "line", "circle": {"radius_m": -1.0}}),
     ["trajectory", "circle.radius_m"]),
    ("zero trajectory rate", _with(("trajectory",), {"rate_hz": 0.0}), ["trajectory", "rate_hz"]),
    ("rig cycle the controller does not know", _with(("rig",), {"timing": {"cycle_s": 0.0108, "delay_s": 0.0108}}),
     ["velocity_period_s", "cycle_s"]),
]


@pytest.mark.parametrize("what,data,words", BAD, ids=[b[0] for b in BAD])
def test_bad_scenario_refused_naming_the_field(what, data, words):
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(data, "bad.yaml")
    for w in words:
        assert w in str(exc.value), f"{what}: {w!r} not in {str(exc.value)!r}"


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ScenarioError, match="no such scenario file"):
        load_scenario(tmp_path / "nope.yaml")
    p = tmp_path / "broken.yaml"
    p.write_text("name: [unclosed\n")
    with pytest.raises(ScenarioError, match="not valid YAML"):
        load_scenario(p)


def test_variant_overrides_common_section():
    d = _with(("controller",), {"B": [5.0, 0.0, 0.0, 5.0]})
    d["variants"][1]["controller"]["B"] = [1.0, 0.0, 0.0, 1.0]
    sc = parse_scenario(d)
    assert sc.variants[0].controller["B"] == [5.0, 0.0, 0.0, 5.0]
    assert sc.variants[1].controller["B"] == [1.0, 0.0, 0.0, 1.0]


# --------------------------------------------------------------------------- the CLIs

CLI_BAD = [
    ("duration with a unit", _with(("duration_s",), "5 s"), "duration_s"),
    ("unknown node parameter", _with(("variants", 0, "controller", "Kp"), 1.0), "variants[0].controller.Kp"),
]


@pytest.mark.parametrize("cli", ["hogan-run", "hogan-paper"])
@pytest.mark.parametrize("what,data,field", CLI_BAD, ids=[b[0] for b in CLI_BAD])
def test_cli_refuses_bad_scenario_before_starting_anything(tmp_path, child_env, cli, what, data, field):
    scenario = tmp_path / "bad.yaml"
    scenario.write_text(yaml.safe_dump(data))
    out, bags = tmp_path / "out", tmp_path / "bags"
    argv = [str(VENV_BIN / cli)]
    argv += [str(scenario)] if cli == "hogan-run" else ["--scenario", str(scenario)]
    argv += ["--out", str(out), "--bags", str(bags), "--quiet"]
    p = subprocess.run(argv, env=child_env, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, f"{cli}: exit {p.returncode}\n{p.stdout}\n{p.stderr}"
    assert field in p.stderr and "bad scenario" in p.stderr, p.stderr
    assert not out.exists(), f"{cli} created {out} for a refused scenario"
    assert not bags.exists(), f"{cli} created {bags} for a refused scenario"


# ---------------------------------------------------------------------------------------- another controller

EXAMPLE = "examples/jt_controller.py"


def _foreign(**top: Any) -> dict[str, Any]:
    return {"name": "foreign", "mode": "lockstep", "duration_s": 2.0, **top,
            "variants": [{"name": "jt", "controller": {"B_nspm": 10.0}}]}


def test_foreign_controller_accepted_and_its_section_passed_through(monkeypatch):
    from helpers import REPO

    monkeypatch.chdir(REPO)
    # K_npm is no parameter of impedance_controller's: refused for it, passed through for the example
    with pytest.raises(ScenarioError, match="controller.K_npm: unknown parameter"):
        parse_scenario(_foreign(controller={"K_npm": 200.0}))
    v = parse_scenario(_foreign(controller_executable=EXAMPLE, controller={"K_npm": 200.0})).variants[0]
    assert v.foreign_controller and v.controller_node == "jt_controller"  # the file's stem
    assert v.controller_argv[-1] == str(REPO / EXAMPLE) and v.controller_argv[0].endswith("python")
    assert v.controller == {"K_npm": 200.0, "B_nspm": 10.0}  # as given: no impedance_controller defaults
    # a console script by name, with the node name given; a variant's keys win over the top level's
    d = _foreign(controller_executable=EXAMPLE)
    d["variants"][0].update(controller_executable="trajectory_virtual", controller_node="other_law")
    w = parse_scenario(d).variants[0]
    assert w.controller_argv == (str(VENV_BIN / "trajectory_virtual"),) and w.controller_node == "other_law"
    # without the key: the built-in impedance_controller
    u = parse_scenario(_with(("variants", 0, "controller", "force_feedback"), True)).variants[0]
    assert not u.foreign_controller and u.controller_node == "impedance_controller" and "K" in u.controller


FOREIGN_BAD = [
    ("executable not found", _foreign(controller_executable="no_such_controller_xyz"),
     ["controller_executable", "no_such_controller_xyz", "not found"]),
    ("python file not found", _foreign(controller_executable="examples/no_such.py"),
     ["controller_executable", "no such file"]),
    ("variant's executable not found", {**_foreign(), "variants": [
        {"name": "jt", "controller_executable": "./nothing_here"}]}, ["variants[0].controller_executable"]),
    ("node name without an executable", _foreign(controller_node="jt"), ["controller_node", "only with"]),
    ("bad node name", _foreign(controller_executable=EXAMPLE, controller_node="jt/ctl"), ["controller_node"]),
    ("node name of another node", _foreign(controller_executable=EXAMPLE, controller_node="rig_sim"),
     ["controller_node", "rig_sim"]),
    ("not a parameter value", _foreign(controller_executable=EXAMPLE, controller={"K_npm": None}),
     ["controller.K_npm", "not a ROS parameter value"]),
]


@pytest.mark.parametrize("what,data,words", FOREIGN_BAD, ids=[b[0] for b in FOREIGN_BAD])
def test_foreign_controller_bad_values_refused(what, data, words, monkeypatch):
    from helpers import REPO

    monkeypatch.chdir(REPO)
    with pytest.raises(ScenarioError) as exc:
        parse_scenario(data, "bad.yaml")
    for w in words:
        assert w in str(exc.value), f"{what}: {w!r} not in {str(exc.value)!r}"


def test_hogan_run_refuses_a_missing_executable_in_one_line(tmp_path, child_env):
    scenario = tmp_path / "bad.yaml"
    scenario.write_text(yaml.safe_dump(_foreign(controller_executable="no_such_controller_xyz")))
    out, bags = tmp_path / "out", tmp_path / "bags"
    p = subprocess.run([str(VENV_BIN / "hogan-run"), str(scenario), "--out", str(out), "--bags", str(bags),
                        "--quiet"], env=child_env, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    assert p.stderr.count("\n") == 1 and "controller_executable" in p.stderr, p.stderr
    assert not out.exists() and not bags.exists()


def test_example_scenario_names_the_example_from_its_own_folder(tmp_path, monkeypatch):
    from helpers import REPO

    monkeypatch.chdir(tmp_path)  # not the repository: the path is found from the scenario file's folder
    v = load_scenario(REPO / "examples" / "jt_scenario.yaml").variants[0]
    assert v.controller_argv[-1] == str(REPO / "examples" / "jt_controller.py")
    assert v.controller_node == "jt_controller" and v.controller == {"K_npm": 200.0, "B_nspm": 10.0}


def test_a_plugins_law_params_as_a_yaml_mapping():
    """controller: {law: <plugin>, law_params: {...}}: the mapping is the node's JSON text (keys sorted), checked
    by the plugin before anything starts; a JSON string says the same; a refusal names the law's parameter."""
    def scenario(law_params) -> dict[str, Any]:
        return {"name": "p", "mode": "lockstep", "duration_s": 1.0,
                "variants": [{"name": "a", "controller": {"law": "passivity", "law_params": law_params}}]}

    text = "controller: {law: passivity, law_params: {delay_samples: 0, alpha_max_nspm: 5.0}}"
    data = {**scenario({}), "variants": [{"name": "a", **yaml.safe_load(text)}]}
    got = parse_scenario(data).variants[0].controller
    assert got["law"] == "passivity" and got["law_params"] == '{"alpha_max_nspm": 5.0, "delay_samples": 0}'
    as_text = parse_scenario(scenario('{"delay_samples": 0, "alpha_max_nspm": 5.0}')).variants[0].controller
    assert json.loads(as_text["law_params"]) == json.loads(got["law_params"])
    for params, words in [({"alpha_max_nspm": -5.0}, ["law 'passivity'", "law_params.alpha_max_nspm"]),
                          ({"nope": 1}, ["unknown ['nope']"])]:
        with pytest.raises(ScenarioError) as exc:
            parse_scenario(scenario(params))
        assert str(exc.value).startswith("variants[0].controller") and all(w in str(exc.value) for w in words)
