"""The launch-free orchestrator's failure paths, and re-analysis from a bag alone.

Short runs (1 s simulated) of a one-variant scenario on the real node graph: a node killed mid-run
is reported by name with a non-zero exit and every other process is stopped, each node's log is
kept, an existing bag folder is refused before anything starts, and `hogan-analyze` works on a
finished bag with nothing but the bag.
"""
from __future__ import annotations

import functools
import json
import signal
import subprocess
from pathlib import Path

import pytest

from hogan_lab.running import orchestrator as orch
from hogan_lab.running.orchestrator import NODE_NAMES, run_variant
from hogan_lab.running.process import NodeProcess, OrchestratorError
from hogan_lab.running.scenario import parse_scenario

from helpers import VENV_BIN  # noqa: E402
SHORT_S = 1.0  # simulated s: enough for every node to start, publish and be recorded


def short_scenario(duration_s: float = SHORT_S):
    return parse_scenario({
        "name": "orchestrator_test", "mode": "lockstep", "duration_s": duration_s,
        "variants": [{"name": "ff", "controller": {"force_feedback": True}}],
    }, "test_orchestrator")


def test_existing_bag_folder_refused_before_anything_starts(tmp_path):
    sc = short_scenario()
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "keep.txt").write_text("old run")
    with pytest.raises(OrchestratorError, match="exists already"):
        run_variant(sc, sc.variants[0], tmp_path / "run", bag, progress=False)
    assert not (tmp_path / "run").exists(), "a run folder (and so logs and processes) for a refused run"
    assert [p.name for p in bag.iterdir()] == ["keep.txt"]


@pytest.mark.graph
def test_node_killed_mid_run_is_named_and_everything_stops(tmp_path, monkeypatch, capsys):
    """hogan-run's main with the controller SIGKILLed right after the rig started: exit 1, the message
    names impedance_controller; the rig (whose watchdog would keep it running) and the rest are stopped."""
    seen: dict[str, NodeProcess] = {}

    def kill_controller(procs):
        seen.update(procs)
        procs["impedance_controller"].proc.send_signal(signal.SIGKILL)

    monkeypatch.setattr(orch, "run_variant", functools.partial(orch.run_variant, on_started=kill_controller))
    scenario = tmp_path / "short.yaml"
    scenario.write_text(json.dumps(short_scenario(3.0).raw))  # JSON is YAML
    out, bags = tmp_path / "out", tmp_path / "bags"
    code = orch.main([str(scenario), "--out", str(out), "--bags", str(bags), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1, err
    assert "impedance_controller" in err and "killed by signal 9" in err, err
    assert set(seen) == {"recorder", *NODE_NAMES}
    alive = [n for n, p in seen.items() if p.alive()]
    assert not alive, f"still running after the failure: {alive}"
    logs = out / "orchestrator_test" / "ff" / "logs"
    for n in seen:
        assert (logs / f"{n}.log").is_file(), f"no log kept for {n}"
    assert "rig_sim ready" in (logs / "rig_sim.log").read_text()


@pytest.mark.graph
def test_clean_run_then_reanalysis_from_the_bag_alone(tmp_path, child_env):
    sc = short_scenario()
    rec = run_variant(sc, sc.variants[0], tmp_path / "run", tmp_path / "bag", progress=False)
    assert rec.exit_codes == {n: 0 for n in ("recorder", *NODE_NAMES)}, rec.exit_codes
    for n, log in rec.logs.items():
        assert log.is_file() and log.stat().st_size > 0, f"empty or missing log of {n}"
    assert (rec.bag / "metadata.yaml").is_file()

    out = tmp_path / "analysis"
    p = subprocess.run([str(VENV_BIN / "hogan-analyze"), str(rec.bag), "--out", str(out)],
                       env=child_env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, f"exit {p.returncode}\n{p.stdout}\n{p.stderr}"
    where = out / rec.bag.name
    m = json.loads((where / "metrics.json").read_text())
    assert m["config_from_bag"] is True and m["force_feedback"] is True
    assert m["n_samples"] == 112  # ceil(1.0 s / 9 ms) samples
    assert m["stable"] is True, m["unstable_reasons"]
    assert (where / "figure.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert str(where / "metrics.json") in p.stdout


def test_analyze_refuses_what_is_not_a_bag(tmp_path, child_env):
    p = subprocess.run([str(VENV_BIN / "hogan-analyze"), str(tmp_path / "nothing"), "--out", str(tmp_path / "a")],
                       env=child_env, capture_output=True, text=True, timeout=60)
    assert p.returncode == 1, p.stderr
    assert "nothing" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr, p.stderr  # a clear message, not a crash
    assert not (tmp_path / "a").exists(), "nothing may be written for a bag that is not there"


@pytest.mark.graph
def test_a_foreign_controller_with_parameters_named_K_and_B0_is_analysed_from_its_bag(tmp_path, child_env,
                                                                                     monkeypatch):
    """A controller of one's own whose parameters are named K (a scalar) and B0: it runs through a scenario
    and hogan-analyze analyses its bag, never reading its K as impedance_controller's 2x2 K."""
    from helpers import REPO

    monkeypatch.chdir(REPO)
    sc = parse_scenario({
        "name": "kb0", "mode": "lockstep", "duration_s": 2.0,
        "controller_executable": "tests/controllers/kb0_controller.py", "controller_node": "jt_controller",
        "variants": [{"name": "kb0", "controller": {"K": 200.0, "B0": 5.0}}],
    }, "test_orchestrator")
    rec = run_variant(sc, sc.variants[0], tmp_path / "run", tmp_path / "bag", progress=False)
    assert set(rec.exit_codes.values()) == {0}, rec.exit_codes
    assert "ready: K=200.0 N/m, B=5.0 N s/m" in rec.logs["jt_controller"].read_text()
    out = tmp_path / "analysis"
    p = subprocess.run([str(VENV_BIN / "hogan-analyze"), str(rec.bag), "--out", str(out)],
                       env=child_env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, f"exit {p.returncode}\n{p.stdout}\n{p.stderr}"
    assert "kept apart and not read as impedance_controller's" in p.stdout, p.stdout
    m = json.loads((out / rec.bag.name / "metrics.json").read_text())
    assert m["samples_total"] == m["samples_answered"] == 223 and m["force_feedback"] is None and m["law"] is None
    assert m["config_from_bag"] is True


@pytest.mark.graph
def test_foreign_controller_run_by_the_orchestrator(tmp_path, child_env, monkeypatch):
    """controller_executable: examples/jt_controller.py: the orchestrator starts it instead of
    impedance_controller, waits for it by its node name (it publishes no controller state or stats), the
    lockstep rig has every sample answered, and hogan-analyze works on the bag."""
    from helpers import REPO, json_line

    monkeypatch.chdir(REPO)
    sc = parse_scenario({
        "name": "foreign_controller", "mode": "lockstep", "duration_s": 2.0,
        "controller_executable": "examples/jt_controller.py",
        "variants": [{"name": "jt", "controller": {"K_npm": 200.0, "B_nspm": 10.0}}],
    }, "test_orchestrator")
    rec = run_variant(sc, sc.variants[0], tmp_path / "run", tmp_path / "bag", progress=False)
    assert rec.exit_codes == {n: 0 for n in ("recorder", "rig_sim", "trajectory_virtual", "jt_controller")}
    assert "impedance_controller" not in rec.logs
    rig = json_line(rec.logs["rig_sim"].read_text(), "rig_sim: stats")
    ctrl = json_line(rec.logs["jt_controller"].read_text(), "jt_controller: stats")
    assert rig["commands_missed"] == rig["commands_late"] == rig["commands_refused"] == 0, rig
    assert rig["commands_received"] == rig["cycles"] == ctrl["answered"] == 223, (rig, ctrl)  # ceil(2 s / 9 ms)
    params = (tmp_path / "run" / "params" / "jt_controller.yaml").read_text()
    assert "K_npm: 200.0" in params and "mode" not in params

    out = tmp_path / "analysis"
    p = subprocess.run([str(VENV_BIN / "hogan-analyze"), str(rec.bag), "--out", str(out)],
                       env=child_env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, f"exit {p.returncode}\n{p.stdout}\n{p.stderr}"
    m = json.loads((out / rec.bag.name / "metrics.json").read_text())
    assert m["config_from_bag"] is True and m["force_feedback"] is None  # the bag's controller section says not
    assert m["samples_total"] == m["samples_answered"] == 223 and m["commands_unmatched"] == 0, m


def test_domain_id_busy_is_refused_before_anything_starts(tmp_path, child_env):
    """hogan-run and hogan-paper --domain-id N while another process (this test) holds N: exit 2 with the
    reason, nothing written; a domain outside 0-232: exit 2 too."""
    import os

    from hogan_lab.base.rosenv import lease_domain

    scenario = tmp_path / "short.yaml"
    scenario.write_text(json.dumps(short_scenario().raw))
    out, bags = tmp_path / "out", tmp_path / "bags"
    with lease_domain() as held:
        for argv in (["hogan-run", str(scenario)], ["hogan-paper", "--scenario", str(scenario)]):
            r = subprocess.run([str(VENV_BIN / argv[0]), *argv[1:], "--out", str(out), "--bags", str(bags), "--quiet",
                                "--domain-id", str(held.domain_id)], env=child_env, capture_output=True, text=True,
                               timeout=120)
            assert r.returncode == 2, (argv[0], r.returncode, r.stderr[-2000:])
            assert f"ROS domain {held.domain_id} is busy: process {os.getpid()} holds" in r.stderr, r.stderr
            assert not out.exists() and not bags.exists(), f"{argv[0]} wrote something for a refused run"
    for bad in ("233", "-1", "x"):
        r = subprocess.run([str(VENV_BIN / "hogan-run"), str(scenario), "--domain-id", bad], env=child_env,
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and "--domain-id" in r.stderr, r.stderr


@pytest.mark.graph
def test_domain_id_runs_there_and_holds_it(tmp_path):
    """--domain-id N (run_variants domain_id): every variant in domain N, one after another (the nodes'
    environment says N), N held while they run (a second claim is refused), free again afterwards."""
    import os

    from hogan_lab.base.rosenv import DomainBusy, claim_domain, lease_domain

    sc = parse_scenario({
        "name": "domain_test", "mode": "lockstep", "duration_s": 0.3,
        "variants": [{"name": "a", "controller": {"force_feedback": True}},
                     {"name": "b", "controller": {"force_feedback": False}}],
    }, "test_orchestrator")
    with lease_domain() as free:
        did = free.domain_id  # a domain nobody holds, released for the run to claim
    seen: list[tuple[str, str]] = []

    def check(procs):
        env = (Path(f"/proc/{procs['rig_sim'].proc.pid}/environ").read_bytes().split(b"\0"))
        seen.append(next(e.decode() for e in env if e.startswith(b"ROS_DOMAIN_ID=")))
        with pytest.raises(DomainBusy, match=f"process {os.getpid()}"):
            claim_domain(did)

    jobs = [(v, tmp_path / v.name, tmp_path / f"bag_{v.name}") for v in sc.variants]
    with pytest.raises(ValueError, match="side by side"):
        orch.run_variants(sc, jobs, progress=False, parallel=True, domain_id=did)
    recs = orch.run_variants(sc, jobs, progress=False, domain_id=did, on_started=check)
    assert {n: r.domain_id for n, r in recs.items()} == {"a": did, "b": did}
    assert seen == [f"ROS_DOMAIN_ID={did}"] * 2
    assert all(r.exit_codes and set(r.exit_codes.values()) == {0} for r in recs.values())
    claim_domain(did).release()  # free again


def test_hogan_paper_domain_id_runs_its_variants_one_after_another_there(tmp_path, monkeypatch):
    """run_paper hands --domain-id to run_variants (the run itself: the test above) and runs sequentially."""
    from hogan_lab import mainjob as paper

    got = {}

    def fake_run_variants(sc, jobs, **kw):
        got.update(kw)
        raise KeyboardInterrupt  # stop there: what run_paper asked for is what this test checks

    monkeypatch.setattr(paper, "run_variants", fake_run_variants)
    with pytest.raises(KeyboardInterrupt):
        paper.run_paper(None, tmp_path / "out", tmp_path / "bags", progress=False, domain_id=7)
    assert got["domain_id"] == 7 and got["parallel"] is False
