"""Laws from outside the package (impedance_controller.laws.resolve_law): named by import path, refused
in one line before anything runs when they cannot be made, faults at run time counted as law errors,
the same torques on the embedded path and the node graph, and sweepable (a plugin failing one cell
leaves the others' rows and the cache intact). The plugins are tests/plugins/lab_laws.py."""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from helpers import T_NS
from hogan_lab.base.nodeparams import default_params
from hogan_lab.stability import sweep
from hogan_lab.stability.cells import Cell, cell_key, cell_setup, grid, run_cell
from hogan_lab.stability.runner import run_sweep
from impedance_controller.arm_model import DomainError
from impedance_controller.cycle import JOY, POTS, X0, ControllerCycle
from impedance_controller.laws import law_fingerprint, resolve_law
from impedance_controller.params import ControllerConfig

PLUGINS = Path(__file__).resolve().parent / "plugins"
if str(PLUGINS) not in sys.path:  # the pool's spawned workers take this process' sys.path
    sys.path.insert(0, str(PLUGINS))

SCALED = "lab_laws:ScaledJt"


def cfg_with(**over) -> ControllerConfig:
    return ControllerConfig.from_params({**default_params("impedance_controller"), **over})


@pytest.mark.parametrize("law, params, words", [
    ("broken_law_module:Law", "{}", ["law 'broken_law_module:Law'", "does not import", "ModuleNotFoundError",
                                     "a_module_that_is_not_installed"]),
    ("no_such_module_here:Law", "{}", ["does not import", "no_such_module_here"]),
    ("lab_laws:Nope", "{}", ["module 'lab_laws' has no 'Nope'"]),
    ("lab_laws:NotALaw", "{}", ["is not a subclass of impedance_controller.laws.Law"]),
    ("lab_laws:Incomplete", "{}", ["does not implement ['step']"]),
    ("lab_laws", "{}", ["law: must be one of ['eq23', 'jt_pd', 'admittance'", "import path"]),
    (SCALED, '{"gain": -1}', ["law 'lab_laws:ScaledJt'", "law_params.gain: must be a number > 0, got -1"]),
    (SCALED, '{"gian": 1}', ["unknown parameter(s) ['gian']"]),
    (SCALED, '{"gain": 1', ["law_params: not JSON"]),
    (SCALED, "[1, 2]", ["law_params: expected a JSON object"]),
    ("eq23", '{"gain": 1}', ["law_params: the built-in law 'eq23' takes none"]),
])
def test_a_plugin_that_cannot_be_made_is_refused_in_one_line_naming_it(law, params, words):
    with pytest.raises(ValueError) as e:
        cfg_with(law=law, law_params=params)
    msg = str(e.value)
    assert "\n" not in msg, msg
    for w in words:
        assert w in msg, msg


def test_a_plugin_by_import_path_with_its_own_parameters():
    cfg = cfg_with(law=SCALED, law_params='{"gain": 2.5}')
    law = cfg.make_law()
    assert type(law) is resolve_law(SCALED) and law.gain == 2.5 and cfg.law_params == {"gain": 2.5}
    fp = law_fingerprint(SCALED)
    assert fp["class"] == "lab_laws:ScaledJt" and len(fp["source_sha256"]) == 64
    assert law_fingerprint("eq23") == {}


def _cycle_answers(law: str, law_params: str, n: int = 5):
    cy = ControllerCycle(cfg_with(law=law, law_params=law_params))
    q, f, x0 = np.array([0.9, 2.2]), np.array([0.5, -0.2]), np.array([0.05, 0.35])
    out = []
    for k in range(n):
        cy.offer(POTS, k * T_NS, q + 0.001 * k)
        cy.offer(JOY, k * T_NS, f)
        out += cy.offer(X0, k * T_NS, x0)
    return cy, out


def test_a_plugins_exception_or_nan_is_a_law_error_with_zero_torque():
    for law, params in (("lab_laws:FailsAtStiffness", '{"k_fail": 65.67}'), ("lab_laws:ReturnsNaN", "{}")):
        cy, answers = _cycle_answers(law, params)
        assert len(answers) == 5 and all(np.array_equal(a.torque, [0.0, 0.0]) for a in answers), law
        assert cy.counts["law_errors"] == 5 and cy.counts["cycles"] == 0, (law, cy.counts)
    cy, answers = _cycle_answers("lab_laws:FailsAtStiffness", '{"k_fail": 1.0}')  # K = 65.67: no fault
    assert cy.counts["law_errors"] == 0 and cy.counts["cycles"] == 5
    assert all(np.all(np.isfinite(a.torque)) and np.any(a.torque != 0.0) for a in answers)


def test_a_builtin_laws_unexpected_exception_is_not_hidden():
    """Only a plugin's faults of any type are law errors; a built-in law's TypeError is a bug to see."""
    cy = ControllerCycle(cfg_with())

    def broken(*a):
        raise TypeError("bug")

    cy.law.step = broken
    cy.offer(POTS, 0, np.array([0.9, 2.2]))
    cy.offer(JOY, 0, np.zeros(2))
    with pytest.raises(TypeError):
        cy.offer(X0, 0, np.array([0.0, 0.35]))


# ---- sweeps ---------------------------------------------------------------------------------------

def test_a_plugin_failing_at_cell_3_of_10_leaves_the_other_rows_and_the_cache(tmp_path):
    ks = (10.0, 20.0, 40.0, 65.67, 100.0)
    cells = grid(("circle",), (True, False), ks, (3.0,), (2.0,), 0.3, laws=("lab_laws:FailsAtStiffness",),
                       law_params='{"k_fail": 40.0}')
    assert len(cells) == 10 and cells[2].k_npm == 40.0
    rows = run_sweep(cells, tmp_path / "cache", jobs=2, progress=False)
    assert [r["key"] for r in rows] == [cell_key(c) for c in cells]
    bad = [i for i, r in enumerate(rows) if r["label"] == "error"]
    assert bad == [2, 7], [(r["k_npm"], r["label"], r.get("error")) for r in rows]
    assert "plugin bug at K = 40.0" in rows[2]["error"]
    assert all(r["label"] in ("stable", "chattering", "divergent") for i, r in enumerate(rows) if i not in bad)
    cached = sorted(p.stem for p in (tmp_path / "cache").glob("*.json"))
    assert cached == sorted(r["key"] for r in rows)
    # the cache holds the good rows: a second run recomputes the two errors only
    again = run_sweep(cells, tmp_path / "cache", jobs=1, progress=False)
    assert [r["label"] for r in again] == [r["label"] for r in rows]


def test_a_plugins_code_and_parameters_are_in_the_cell_key():
    a = Cell("circle", True, 200.0, 3.0, 2.0, 1.0, law=SCALED, law_params='{"gain": 1.0}')
    b = Cell("circle", True, 200.0, 3.0, 2.0, 1.0, law=SCALED, law_params='{"gain": 2.0}')
    c = Cell("circle", True, 200.0, 3.0, 2.0, 1.0, law="lab_laws:ReturnsNaN", law_params='{"gain": 1.0}')
    assert len({cell_key(x) for x in (a, b, c)}) == 3
    with pytest.raises(ValueError, match="law_params: the built-in law 'eq23' takes none"):
        Cell("circle", True, 200.0, 3.0, 2.0, law_params='{"gain": 1.0}')


@pytest.mark.parametrize("argv, words", [
    (["--law", "lab_laws:Nope"], ["hogan-sweep: bad grid:", "has no 'Nope'"]),
    (["--law", "broken_law_module:Law"], ["does not import", "ModuleNotFoundError"]),
    (["--law", SCALED, "--law-params", '{"gain": 0}'], ["law_params.gain: must be a number > 0"]),
    (["--law", "eq23", "--law-params", '{"gain": 1}'], ["--law-params: only a plugin law"]),
])
def test_hogan_sweep_refuses_a_bad_plugin_before_any_cell(argv, words, tmp_path, capsys):
    rc = sweep.main(["--k", "65.67", "--b", "3", "--ratio", "2", "--tasks", "circle", "--duration", "0.2",
                     "-j", "1", "--cache", str(tmp_path / "c"), "--out", str(tmp_path / "o"), "--quiet", *argv])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1, err
    for w in words:
        assert w in err, err
    assert not (tmp_path / "c").exists() or not list((tmp_path / "c").glob("*.json"))


# ---- the node graph in lockstep ------------------------------------------------------------------

@pytest.mark.graph
@pytest.mark.timeout(240)
@pytest.mark.parametrize("law, law_params", [
    ("passivity", {}),  # the example package's entry point (examples/passivity_law)
    ("passivity_law.law:PassivityLaw", {"alpha_max_nspm": 8.0}),  # the same by import path
    (SCALED, {"gain": 1.5}),  # a module on the path, not installed
])
def test_a_plugin_gives_the_same_torques_on_the_node_graph_as_on_the_embedded_path(law, law_params, tmp_path,
                                                                                   monkeypatch):
    """One sweep cell with the plugin, run as a scenario through the real nodes (the law's parameters a
    mapping in the scenario) and on the embedded path: bit for bit."""
    from hogan_lab.analysis.analyze import load_run
    from hogan_lab.running.orchestrator import run_variant
    from hogan_lab.running.scenario import parse_scenario
    from hogan_lab.stability.inprocess import run_embedded

    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(PLUGINS), os.environ.get("PYTHONPATH", "")]))
    cell = Cell("circle", True, 200.0, 3.0, 2.0, 2.0, law=law, law_params=json.dumps(law_params) if law_params else "")
    rig_cfg, ctrl_cfg, profile, _barrier, _m_n, M = cell_setup(cell)
    sc = parse_scenario({"name": "plugin_cell", "mode": "lockstep", "duration_s": cell.duration_s, "variants": [
        {"name": "plugin", "controller": {"M": [M, 0.0, 0.0, M], "B": [3.0, 0.0, 0.0, 3.0],
                                          "K": [200.0, 0.0, 0.0, 200.0], "law": law,
                                          "law_params": law_params}}]})
    assert json.loads(sc.variants[0].controller["law_params"]) == law_params
    rec = run_variant(sc, sc.variants[0], tmp_path / "run", tmp_path / "bag", progress=False)
    assert set(rec.exit_codes.values()) == {0}, rec.exit_codes
    emb = run_embedded(rig_cfg, ctrl_cfg, profile, cell.duration_s)
    ros = load_run(rec.bag)
    assert ros.law == law
    assert ros.run.t.size == emb.t.size == 223
    assert np.array_equal(ros.run.torque, emb.torque), np.max(np.abs(ros.run.torque - emb.torque))
    assert np.any(emb.torque != 0.0)
    assert run_cell(cell)["label"] in ("stable", "chattering", "divergent")


def test_domain_error_is_a_value_error():
    assert issubclass(DomainError, ValueError)  # the node and the scenario check catch ValueError alone
