"""The benchmark suite runs end to end (--quick) and its JSON holds every figure, each a real measurement.

No timing threshold is asserted here: speed targets live in the benchmark's own report.
"""
from __future__ import annotations

import copy
import json
import math
import subprocess
import sys

import pytest

from helpers import REPO  # noqa: E402
sys.path.insert(0, str(REPO / "benchmarks"))

from common import REQUIRED_FIGURES, check_report, figure  # noqa: E402


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    # child_env's rules by hand (module scope): loopback only; run_all leases its own domains
    env = {**__import__("os").environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, str(REPO / "benchmarks" / "run_all.py"), "--quick", "--out", str(out)],
                          env=env, capture_output=True, text=True, timeout=600)
    js = out / "benchmarks_quick.json"
    assert js.exists(), f"run_all.py wrote no JSON (exit {proc.returncode}):\n{proc.stderr[-3000:]}"
    return json.loads(js.read_text(), parse_constant=lambda c: float(c)), out, proc


@pytest.mark.graph
def test_quick_run_has_every_figure_measured(quick_report):
    report, out, proc = quick_report
    errors = {k: v.get("error") for k, v in report["sections"].items() if v.get("error")}
    assert not errors, f"benchmark sections failed: {errors}"
    assert check_report(report) == [], "\n".join(check_report(report))
    assert proc.returncode == 0, proc.stderr[-2000:]
    # the Markdown names the machine and every target
    md = (out / "benchmarks_quick.md").read_text()
    assert "## Machine" in md and report["machine"]["cpus"] is not None
    for t in report["targets"]:
        assert t["name"] in md


@pytest.mark.graph
def test_counts_behind_the_figures_are_the_runs_sizes(quick_report):
    """n_samples are counts of real measurements: they agree with the run's own sizes."""
    report, _, _ = quick_report
    S = report["sections"]
    assert S["law"]["figures"]["impedance_law"]["n_samples"] == report["plan"]["law_calls"]
    # lockstep: one /clock-to-/clock interval per cycle after the first, i.e. duration / T - 1 (+-1 for the
    # final cycle the rig publishes before it stops)
    cycles = report["plan"]["lockstep_sim_s"] / 0.009
    assert abs(S["lockstep"]["figures"]["cycle"]["n_samples"] - (cycles - 1)) <= 2
    # realtime: the rig's period samples cannot exceed what the wall time allows at its nominal rate (x1.5 slack
    # for the drain after the run) and the missed count cannot exceed the cycles counted
    for sec, T in (("realtime_111hz", 0.009), ("realtime_1khz", 0.001)):
        f = S[sec]["figures"]
        assert f["rig_period"]["n_samples"] <= 1.5 * (report["plan"]["realtime_s"] + 1.0) / T
        assert 0 <= f["missed"]["value"] <= f["missed"]["n_samples"]
        assert 0.0 <= f["missed"]["fraction"] <= 1.0


def test_schema_check_catches_bad_figures():
    """check_report is not a tautology: a missing figure, n_samples 0 and a NaN are each reported."""
    good = {"sections": {}, "targets": [{"name": "x", "met": True}]}
    for path, stats in REQUIRED_FIGURES.items():
        sec, name = path.split(".", 1)
        fig = {"unit": "s", "n_samples": 3, **{s: 1.0 for s in stats}}
        good["sections"].setdefault(sec, {"figures": {}})["figures"][name] = fig
    assert check_report(good) == []
    bad = copy.deepcopy(good)
    del bad["sections"]["law"]["figures"]["impedance_law"]
    bad["sections"]["rig"]["figures"]["core_1x"]["n_samples"] = 0
    bad["sections"]["lockstep"]["figures"]["cycle"]["p99"] = math.nan
    probs = check_report(bad)
    assert any(p.startswith("law.impedance_law: missing") for p in probs)
    assert any(p.startswith("rig.core_1x: n_samples") for p in probs)
    assert any(p.startswith("lockstep.cycle.p99") for p in probs)


def test_figure_counts_only_finite_samples():
    f = figure([1.0, 2.0, math.nan, 3.0, math.inf], "s")
    assert f["n_samples"] == 3 and f["median"] == 2.0 and f["max"] == 3.0
    assert figure([], "s")["n_samples"] == 0
