"""The interface study (hogan_lab.stability.interface_study, docs/interface.md): the converters' knob
interface.bits, the study command on a tiny grid, and the sampled-data prediction against T on the bench."""
from __future__ import annotations

import csv
import json
import math

import pytest

from hogan_lab.stability import axes, interface_study as study, sweep
from hogan_lab.stability.cells import Cell, analysis_params, cell_key, cell_setup, grid, run_cell
from hogan_lab.stability.sampled import predicted_label

BITS = ("adc.pot_bits", "adc.joy_bits", "dac.bits")


def test_the_bits_knob_sets_the_three_converters_together():
    assert axes.expand((("interface.bits", 10),))["rig"] == {p: 10 for p in BITS}
    rig, *_ = cell_setup(Cell("circle", True, 65.67, 3.0, 2.0, 0.2, axes=(("interface.bits", 8),)))
    assert (rig.adc.pot_bits, rig.adc.joy_bits, rig.dac.bits) == (8, 8, 8)
    # coarser converters move the run's torques: the knob reaches the rig the cell runs
    coarse = run_cell(Cell("circle", True, 65.67, 3.0, 2.0, 0.3, axes=(("interface.bits", 6),)))
    fine = run_cell(Cell("circle", True, 65.67, 3.0, 2.0, 0.3, axes=(("interface.bits", 16),)))
    assert coarse["osc_free_rms_m"] != fine["osc_free_rms_m"]
    assert coarse["key"] != fine["key"]


@pytest.mark.parametrize("values, words", [
    ((12, 1), ["--axis interface.bits=1:", "adc.pot_bits: must be in [2, 24]"]),
    ((25,), ["--axis interface.bits=25:", "adc.pot_bits: must be in [2, 24]"]),
    ((12.5,), ["--axis interface.bits=12.5:", "adc.pot_bits=12.5 is not a valid int"]),
    ((True,), ["--axis interface.bits=True:", "is not a valid int"]),
])
def test_a_bad_bits_value_is_refused_in_the_specs_words(values, words):
    with pytest.raises(ValueError) as e:
        grid(("circle",), (True,), (65.67,), (3.0,), (2.0,), 0.2, axes=[("interface.bits", values)])
    for w in words:
        assert w in str(e.value), str(e.value)


def test_the_bits_knob_and_one_of_its_converters_are_not_both_axes():
    with pytest.raises(ValueError, match="interface.bits sets it already"):
        grid(("circle",), (True,), (65.67,), (3.0,), (2.0,), 0.2,
             axes=[("interface.bits", (10,)), ("rig.dac.bits", (12,))])


def test_hogan_sweep_refuses_a_bad_bits_value_before_any_cell(tmp_path, capsys):
    rc = sweep.main(["--k", "65.67", "--b", "3", "--ratio", "2", "--tasks", "circle", "--ff", "on", "--duration", "0.2",
                     "-j", "1", "--cache", str(tmp_path / "c"), "--out", str(tmp_path / "o"), "--quiet",
                     "--axis", "interface.bits=12,40"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "--axis interface.bits=40: adc.pot_bits: must be in [2, 24]" in err, err
    assert not (tmp_path / "c").exists()


def test_the_study_runs_each_map_once_and_refuses_an_unknown_one():
    maps = study.study_maps()
    assert len(maps) == len(set(maps)) == 12  # 5 periods, 3 more bits at 9 ms and at 1 ms, 1 delay
    assert study.one_cycle(0.009, 12) in maps and study.Map(0.001, 0.009, 12) in maps
    cells = study.study_cells(maps)
    assert len(cells) == 12 * 2 * len(study.K_NPM) * len(study.B_NSPM)
    assert len({cell_key(c) for c in cells}) == len(cells)
    with pytest.raises(ValueError, match="no map 'T3ms'"):
        study.study_maps(["T3ms"])


def test_the_study_command_writes_its_outputs_and_reruns_from_the_cache(tmp_path, capsys):
    argv = ["--maps", "T9ms_d9ms_12bit,T1ms_d1ms_16bit", "--k", "65.67,2000", "--b", "3", "--duration", "1.0",
            "-j", "2", "--cache", str(tmp_path / "c"), "--out", str(tmp_path / "o"), "--quiet"]
    assert study.main(argv) == 0
    out = tmp_path / "o"
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    assert len(rows) == 2 * 2 * 2  # maps x force feedback x K
    assert {(r["interface.period_s"], r["interface.delay_s"], r["interface.bits"]) for r in rows} == \
        {("0.009", "0.009", "12"), ("0.001", "0.001", "16")}
    assert sorted(p.name for p in out.glob("map_*.png")) == ["map_T1ms_d1ms_16bit.png", "map_T9ms_d9ms_12bit.png"]
    # the tables are the table's labels: the cost table's K at B = 3 is the bench's on each map
    for r in rows:
        assert r["label"] in ("stable", "chattering", "divergent")
    lsi = [r for r in rows if r["interface.period_s"] == "0.009" and r["force_feedback"] == "true"]
    k_lsi = max((float(r["k_npm"]) for r in lsi if r["label"] == "stable"
                 and all(q["label"] == "stable" for q in lsi if float(q["k_npm"]) <= float(r["k_npm"]))),
                default=None)
    cost = (out / "cost.md").read_text()
    line = next(ln for ln in cost.splitlines() if ln.startswith("| 3 | on |"))
    assert line.split(" | ")[2] == ("none" if k_lsi is None else f"{k_lsi:g}" if k_lsi < 2000 else "≥ 2000"), cost
    agreement = (out / "agreement.md").read_text()
    assert "T = 9 ms, delay 9 ms, 12 bits | 4 |" in agreement and "**all maps** | 8 |" in agreement, agreement
    for name in ("largest_k_period", "largest_k_bits", "largest_k_delay"):
        assert (out / f"{name}.md").read_text().startswith("| "), name
    first = {p.name: p.read_bytes() for p in out.glob("*.md")} | {"sweep.csv": (out / "sweep.csv").read_bytes()}
    cached = sorted(p.name for p in (tmp_path / "c").glob("*.json"))
    assert len(cached) == 8
    # the prediction is the model's of now, not the cache's: a cached one made wrong is computed again
    for name in cached:
        p = tmp_path / "c" / name
        row = json.loads(p.read_text())
        p.write_text(json.dumps({**row, "predicted": "chattering", "rho_free": 7.0}))
    assert study.main([*argv[:-3], "--out", str(tmp_path / "again"), "--no-figures", "--quiet"]) == 0
    assert sorted(p.name for p in (tmp_path / "c").glob("*.json")) == cached  # nothing ran again
    again = {p.name: p.read_bytes() for p in (tmp_path / "again").glob("*.md")}
    again["sweep.csv"] = (tmp_path / "again" / "sweep.csv").read_bytes()
    assert again == first
    capsys.readouterr()
    assert study.main(["--maps", "T3ms", "--cache", str(tmp_path / "c"), "--out", str(tmp_path / "x")]) == 2
    assert "no map 'T3ms'" in capsys.readouterr().err


@pytest.mark.parametrize("ff", [True, False])
def test_the_prediction_follows_T_and_the_bench_agrees_at_1_and_18_ms(ff):
    """K = 600 N/m, B = 10 N s/m, M = 2 m_n: the analysis' free-motion growth rate rises with T (the delay's
    negative damping, about K times 1.5 T, against B) and crosses 0 between 4.5 and 18 ms; the bench
    labels the 1 ms cell stable and the 18 ms one divergent, in 1.2 s of free motion before the contact."""
    rates = []  # the free loop's growth rate, 1/s: ln |z| per second (|z| itself is per cycle of T)
    for T in study.PERIODS_S:
        cell = Cell("circle", ff, 600.0, 10.0, 2.0, 1.2, axes=study.one_cycle(T, 12).setting)
        rig, ctrl, _p, _b, m_n, M = cell_setup(cell)
        rho_free = predicted_label(m_n, M, 600.0, 10.0, ff, **analysis_params(rig.to_dict(), ctrl))[1]
        rates.append(math.log(rho_free) / T)
    assert rates == sorted(rates) and rates[2] < 0.0 < rates[-1], rates
    fast = run_cell(Cell("circle", ff, 600.0, 10.0, 2.0, 1.2, axes=study.one_cycle(0.001, 12).setting))
    slow = run_cell(Cell("circle", ff, 600.0, 10.0, 2.0, 1.2, axes=study.one_cycle(0.018, 12).setting))
    assert (fast["predicted"], fast["label"]) == ("stable", "stable"), fast
    assert (slow["predicted"], slow["label"]) == ("divergent", "divergent"), slow


def test_a_page_quotes_the_study_s_tables_through_include(tmp_path):
    """benchmarks/figures.py's include:DIR/NAME.md is that file's text; a hand-edited copy is stale, and a path
    outside docs/figures or a missing file is an unknown figure."""
    import sys

    from helpers import REPO

    sys.path.insert(0, str(REPO / "benchmarks"))
    import figures

    (tmp_path / "docs" / "figures" / "interface").mkdir(parents=True)
    (tmp_path / "docs" / "figures" / "interface" / "cost.md").write_text("| a | b |\n|---|---|\n| 1 | 2 |\n")
    src = figures.Sources(bench={}, paper={}, pins={}, repo=tmp_path)
    page = "x <!-- fig:include:interface/cost.md --><!-- /fig -->\n"
    want = "x <!-- fig:include:interface/cost.md -->\n| a | b |\n|---|---|\n| 1 | 2 |\n<!-- /fig -->\n"
    assert figures.render(page, src) == want
    edited = figures.render(page, src).replace("| 1 |", "| 9 |")
    assert [s.key for s in figures.check_text(edited, src, tmp_path / "p.md")] == ["include:interface/cost.md"]
    for key in ("include:../../README.md", "include:interface/none.md", "include:interface/cost.csv"):
        with pytest.raises(KeyError, match="include:"):
            figures.value(key, src)
