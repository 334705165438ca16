"""The single-impulse study (hogan_lab.stability.impulse): its rebound counter on synthetic force traces,
its per-step contact probe (which must not change the run), and the study command on a tiny grid, whose
default cells must give the main job's counts."""
from __future__ import annotations

import csv
import json
import math
import re

import numpy as np
import pytest

from helpers import REPO
from hogan_lab.analysis.metrics import MIN_GAP_CYCLES
from hogan_lab.stability import impulse
from hogan_lab.stability.impulse import StepContact, count_rebounds
from hogan_lab.stability.inprocess import configs, run_embedded

T = 0.009  # s, the synthetic traces' sample period
ON, OFF = 0.1, 0.05  # N


def trace(*segments: tuple[float, int]) -> tuple[np.ndarray, np.ndarray]:
    """A force trace sampled at T: (level N, samples) segments one after another."""
    fn = np.concatenate([np.full(n, level) for level, n in segments])
    return np.arange(fn.size) * T, fn


def count(t, fn, window=(-math.inf, math.inf)):
    return count_rebounds(t, fn, ON, OFF, MIN_GAP_CYCLES * T, window)


# ------------------------------------------------------------------------------------------ the counter


def test_one_impulse_then_the_sustained_force_is_no_rebound():
    t, fn = trace((0.0, 20), (7.0, 2), (3.0, 100), (0.0, 20))
    r = count(t, fn)
    assert (r.count, r.flights_s) == (0, ())
    assert r.episodes == ((20 * T, 122 * T),)
    assert r.first_s == pytest.approx(102 * T)


def test_a_flight_of_two_samples_or_more_is_a_rebound_each():
    """Impulse, 3 samples off, re-impact, 2 off, sustained contact: two rebounds, the flights measured."""
    t, fn = trace((0.0, 20), (7.0, 2), (0.0, 3), (4.0, 2), (0.0, 2), (3.0, 50), (0.0, 10))
    r = count(t, fn)
    assert r.count == 2
    assert r.flights_s == pytest.approx((3 * T, 2 * T))
    assert r.first_s == pytest.approx(2 * T)


def test_one_sample_off_is_not_a_flight():
    """A gap of one sample (T < 1.5 T): the bench cannot tell it from a dip, so no rebound."""
    t, fn = trace((0.0, 20), (7.0, 2), (0.0, 1), (3.0, 50), (0.0, 10))
    assert count(t, fn).count == 0


def test_a_dip_that_stays_above_off_is_no_loss_of_contact():
    """Hysteresis: down to between off and on (0.07 N) for many samples is still contact."""
    t, fn = trace((0.0, 20), (7.0, 2), (0.07, 10), (3.0, 50), (0.0, 10))
    assert count(t, fn).count == 0
    t, fn = trace((0.0, 20), (7.0, 2), (0.04, 10), (3.0, 50), (0.0, 10))  # below off: lost
    assert count(t, fn).count == 1


def test_chatter_counts_every_loss():
    t, fn = trace((0.0, 20), *([(5.0, 2), (0.0, 3)] * 6), (3.0, 30), (0.0, 5))
    r = count(t, fn)
    assert r.count == 6 and len(r.flights_s) == 6


def test_only_episodes_rising_in_the_window_count():
    """A touch long after the contact (outside the window) is not a rebound of the impact."""
    t, fn = trace((0.0, 20), (7.0, 2), (3.0, 50), (0.0, 100), (1.0, 3), (0.0, 5))
    assert count(t, fn).count == 1
    assert count(t, fn, window=(0.0, 80 * T)).count == 0


def test_no_contact_at_all_is_minus_one():
    t, fn = trace((0.0, 50))
    r = count(t, fn)
    assert (r.count, r.episodes, r.first_s) == (-1, (), None)


def test_bad_traces_are_refused():
    t, fn = trace((0.0, 10))
    with pytest.raises(ValueError, match="one length"):
        count_rebounds(t, fn[:-1], ON, OFF, T)
    with pytest.raises(ValueError, match="min_gap_s"):
        count_rebounds(t, fn, ON, OFF, -1.0)
    with pytest.raises(ValueError, match="off_n"):
        count_rebounds(t, fn, OFF, ON, T)


# ------------------------------------------------------------------------------------------ the 1-D collision


def _restitution_by_euler(m, k, c, n=200_000):
    """The same collision by semi-implicit Euler at n steps per undamped period (an independent integration)."""
    dt = 2.0 * math.pi * math.sqrt(m / k) / n
    x, v = 0.0, 1.0
    while True:
        v += -(k * x + c * v) / m * dt
        x += v * dt
        if k * x + c * v <= 0.0:
            return -v


@pytest.mark.parametrize("m, c", [(0.43, 0.0), (0.43, 20.0), (0.8, 20.0), (0.43, 160.0)])
def test_contact_restitution_against_an_independent_integration(m, c):
    e = impulse.contact_restitution(m, 10216.0, c)
    assert e == pytest.approx(_restitution_by_euler(m, 10216.0, c), abs=2e-3)
    if c == 0.0:
        assert e == pytest.approx(1.0, abs=1e-9)  # an undamped spring returns every joule


def test_contact_restitution_falls_with_damping_and_rises_with_mass():
    es = [impulse.contact_restitution(0.43, 10216.0, c) for c in (0.0, 10.0, 20.0, 40.0, 80.0, 160.0)]
    assert all(a > b for a, b in zip(es, es[1:])) and es[-1] < 0.2
    assert impulse.contact_restitution(0.8, 10216.0, 20.0) > impulse.contact_restitution(0.43, 10216.0, 20.0)
    with pytest.raises(ValueError, match="m_kg"):
        impulse.contact_restitution(0.0, 10216.0, 20.0)
    with pytest.raises(ValueError, match="c_nspm"):
        impulse.contact_restitution(0.43, 10216.0, -1.0)


# ------------------------------------------------------------------------------------------ the probe


def test_the_step_probe_leaves_the_run_unchanged_and_sums_to_the_cycle_force():
    """With the probe the run is the same to the bit; its per-step forces average, per cycle, to the rig's
    own cycle-average contact force (so it reads the same impulses, only finer)."""
    rig_cfg, ctrl, profile = configs()
    plain = run_embedded(rig_cfg, ctrl, profile, 2.0)
    probe = StepContact()
    probed = run_embedded(rig_cfg, ctrl, profile, 2.0, on_cycle=probe)
    for name in ("torque", "q", "f_joystick", "contact_force", "tip_true"):
        assert np.array_equal(getattr(plain, name), getattr(probed, name)), name
    ts, fs = probe.arrays()
    per = int(rig_cfg.physics.substeps)
    assert ts.size == per * plain.t.size
    n_in = -np.asarray(rig_cfg.barrier_normal)
    cycle_avg = fs.reshape(-1, per).mean(axis=1)  # cycle k: from t_k to t_k + T, recorded at sample k + 1
    want = plain.contact_force[1:] @ n_in
    assert np.allclose(cycle_avg[:-1], want, rtol=0, atol=1e-9)
    assert want.max() > 1.0, "the run never pressed on the barrier: the comparison would be empty"


# ------------------------------------------------------------------------------------------ the study


def _paper_extra_impacts() -> dict[bool, int]:
    """The main job's committed 'extra impacts after first' (docs/figures/paper_metrics.md)."""
    text = (REPO / "docs" / "figures" / "paper_metrics.md").read_text()
    row = next(ln for ln in text.splitlines() if ln.startswith("extra impacts after first"))
    ideal, ff, noff = re.split(r"\s{2,}", row.strip())[1:]
    return {True: int(ff), False: int(noff)}


def test_the_bench_count_is_the_main_jobs_extra_impacts():
    """rebounds is n_extra_impacts of the main job's metrics, on a cell other than the default (a damped
    joystick without force feedback) too."""
    for setting, ff in (((), False), ((("rig.joystick.damping_nspm", 40.0),), False)):
        row = impulse.run_cell("check", setting, ff)
        assert row["rebounds"] == row["n_extra_impacts"], row
        assert row["stable"] and row["rebounds_true"] >= 0


def test_the_study_command_on_a_tiny_grid(tmp_path):
    """--small: its CSV, tables, summary and figure; the default rig's cells give the main job's counts."""
    assert impulse.main(["--small", "--out", str(tmp_path)]) == 0
    rows = list(csv.DictReader((tmp_path / "impulse.csv").open()))
    (name, axis), = impulse.SMALL["joystick"]
    assert len(rows) == 2 * len(axis)
    assert {float(r["joystick_damping_nspm"]) for r in rows} == set(axis)
    paper = _paper_extra_impacts()
    default = [r for r in rows if float(r["joystick_damping_nspm"]) == 20.0]
    assert {r["force_feedback"] == "true": int(r["rebounds"]) for r in default} == paper
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["figures"]["default_ff_rebounds"] == str(paper[True])
    assert summary["figures"]["default_noff_rebounds"] == str(paper[False])
    assert "| 20 |" in summary["tables"]["joystick"]
    assert (tmp_path / "impulse.md").read_text().count("## joystick") == 1
    for png in ("impulse.png", "impulse_traces.png"):
        assert (tmp_path / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
    # the committed study's rows of these cells are these runs' rows, to the last digit: it is reproducible
    lines = (tmp_path / "impulse.csv").read_text().splitlines()
    committed = (REPO / "docs" / "figures" / "impulse" / "impulse.csv").read_text().splitlines()
    assert lines[0] == committed[0], "the committed study's columns are not the command's"
    missing = [ln for ln in lines[1:] if ln not in committed]
    assert not missing, f"rows of the tiny grid not in docs/figures/impulse/impulse.csv: {missing}"


def test_every_study_holds_the_default_rig():
    """Each study's axes include the default rig's value (so each has the main job's cell), except the
    mount's, whose reference is the rigid barrier of the others."""
    from hogan_lab.base.nodeparams import default_params

    rig = default_params("rig_sim")
    for study, axes in impulse.studies().items():
        if study == "mount":
            continue
        for name, values in axes:
            key = {"interface.period_s": "timing.cycle_s", "interface.delay_s": "timing.delay_s"}.get(
                name, name.removeprefix("rig."))
            assert rig[key] in values, f"{study}: {name} lacks the default {rig[key]}"


def test_a_bad_study_name_is_refused(capsys):
    with pytest.raises(SystemExit):
        impulse.main(["--only", "nosuch", "--out", "/nonexistent"])
    assert "unknown study 'nosuch'" in capsys.readouterr().err


def test_the_docs_quote_the_committed_summary(tmp_path):
    """benchmarks/figures.py reads impulse: keys from the study's summary.json (a finding, a table) and names
    a key it lacks."""
    import sys

    sys.path.insert(0, str(REPO / "benchmarks"))
    import figures

    summary = {"figures": {"runs": "4"}, "tables": {"tip": "| a |\n|---|\n"}}
    (tmp_path / figures.IMPULSE_SUMMARY).parent.mkdir(parents=True)
    (tmp_path / figures.IMPULSE_SUMMARY).write_text(json.dumps(summary))
    assert figures.impulse_figure("impulse:runs", tmp_path) == "4"
    assert figures.impulse_figure("impulse:table:tip", tmp_path) == "\n| a |\n|---|\n"
    with pytest.raises(KeyError, match="no figure 'nosuch'"):
        figures.impulse_figure("impulse:nosuch", tmp_path)
    with pytest.raises(KeyError, match="no table 'mount'"):
        figures.impulse_figure("impulse:table:mount", tmp_path)
    committed = json.loads((REPO / figures.IMPULSE_SUMMARY).read_text())
    assert committed["figures"]["default_ff_rebounds"] == str(_paper_extra_impacts()[True])
