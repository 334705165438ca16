"""hogan-sweep --axis over any node parameter and the interface knobs (hogan_lab.stability.axes): parsed
and checked by the nodes' specs before any cell, applied to the cell's rig, controller and trajectory,
one column, key, summary group and map per axis, and the same table on the pool and on Dask."""
from __future__ import annotations

import json
import logging
import sys

import pytest

from helpers import T_S
from hogan_lab.base.nodeparams import default_params
from hogan_lab.stability import axes, sweep
from hogan_lab.stability.cells import Cell, cell_key, cell_setup, grid, run_cell
from hogan_lab.stability.dask_backend import BackendError
from hogan_lab.stability.outputs import write_outputs
from hogan_lab.stability.runner import run_sweep

STEP_S = default_params("rig_sim")["timing.cycle_s"] / default_params("rig_sim")["physics.substeps"]


def test_an_axis_is_parsed_with_yaml_values_and_bracketed_lists():
    assert axes.parse_axis("rig.adc.pot_bits=10,12") == ("rig.adc.pot_bits", (10, 12))
    assert axes.parse_axis("interface.period_s=0.001, 0.009") == ("interface.period_s", (0.001, 0.009))
    assert axes.parse_axis("rig.initial.tip_m=[0.0, 0.25],[0.05, 0.25]") == \
        ("rig.initial.tip_m", ((0.0, 0.25), (0.05, 0.25)))
    assert axes.parse_axis("rig.barrier.enabled=true,false") == ("rig.barrier.enabled", (True, False))


@pytest.mark.parametrize("spec, words", [
    ("rig.adc.pot_bitz=10", ["rig_sim has no parameter 'adc.pot_bitz'"]),
    ("plant.x=1", ["SECTION must be one of rig, controller, trajectory, interface"]),
    ("interface.gain=12", ["the interface knobs are interface.period_s, interface.delay_s, interface.bits"]),
    ("controller.K=[100, 100]", ["set by the grid itself; use --k"]),
    ("rig.barrier.mount_stiffness_npm=100", ["use --env-k"]),
    ("rig.adc.pot_bits", ["expected SECTION.NAME=v1,v2"]),
    ("rig.adc.pot_bits=10,10", ["a value is given twice"]),
])
def test_a_bad_axis_is_refused_naming_it(spec, words):
    with pytest.raises(ValueError) as e:
        axes.parse_axis(spec)
    for w in words:
        assert w in str(e.value), str(e.value)


@pytest.mark.parametrize("axis, words", [
    (("rig.adc.pot_bits", (12, 40)), ["--axis rig.adc.pot_bits=40:", "adc.pot_bits"]),
    (("controller.stale_cycles", (0,)), ["--axis controller.stale_cycles=0:", "stale_cycles: must be in"]),
    (("interface.period_s", (0.0011,)), ["whole number of physics steps"]),
    (("interface.period_s", (-0.001,)), ["must be a finite number > 0"]),
    (("rig.joystick.stiffness_npm", (-5.0,)), ["--axis rig.joystick.stiffness_npm=-5.0:", "joystick.stiffness_npm"]),
])
def test_a_value_the_spec_refuses_is_refused_before_any_cell_in_its_words(axis, words):
    with pytest.raises(ValueError) as e:
        grid(("circle",), (True,), (65.67,), (3.0,), (2.0,), 0.5, axes=[axis])
    for w in words:
        assert w in str(e.value), str(e.value)


def test_the_period_knob_keeps_the_interface_consistent_and_the_step():
    ex = axes.expand((("interface.period_s", 0.001),))
    assert ex["rig"] == {"timing.cycle_s": 0.001, "timing.delay_s": 0.001, "physics.substeps": round(0.001 / STEP_S)}
    assert ex["controller"] == {"rate_hz": 1000.0, "velocity_period_s": 0.001}
    both = axes.expand((("interface.delay_s", 0.0005), ("interface.period_s", 0.001)))
    assert both["rig"]["timing.delay_s"] == 0.0005 and both["rig"]["timing.cycle_s"] == 0.001  # delay after period
    rig_cfg, ctrl_cfg, _p, _b, _m, _M = cell_setup(Cell("circle", True, 65.67, 3.0, 2.0, 0.1,
                                                           axes=(("interface.period_s", 0.0045),)))
    assert rig_cfg.timing.cycle_s == 0.0045 and rig_cfg.timing.delay_s == 0.0045
    assert rig_cfg.timing.cycle_s / rig_cfg.physics.substeps == pytest.approx(STEP_S, rel=1e-12)
    assert ctrl_cfg.velocity_period_s == 0.0045 and ctrl_cfg.rate_hz == pytest.approx(1 / 0.0045)


def test_a_cell_runs_at_its_axis_period_and_its_analysis_takes_it():
    base = Cell("circle", True, 200.0, 3.0, 2.0, 0.45)
    fast = Cell("circle", True, 200.0, 3.0, 2.0, 0.45, axes=(("interface.period_s", 0.001),))
    r9, r1 = run_cell(base), run_cell(fast)
    assert r9["n_samples"] == round(0.45 / T_S) and r1["n_samples"] == round(0.45 / 0.001)
    assert r1["interface.period_s"] == 0.001 and "interface.period_s" not in r9
    assert r1["key"] != r9["key"] and r1["rho_contact"] != r9["rho_contact"]  # the sampled-data model took T
    assert cell_key(base) == cell_key(Cell("circle", True, 200.0, 3.0, 2.0, 0.45, axes=()))


def test_every_axis_is_a_column_a_summary_group_and_a_map(tmp_path):
    cells = grid(("circle",), (True,), (65.67, 1000.0), (3.0,), (2.0,), 0.3,
                       axes=[("rig.adc.pot_bits", (10, 12)), ("interface.period_s", (0.0045, 0.009))])
    assert len(cells) == 8
    rows = run_sweep(cells, tmp_path / "c", jobs=2, progress=False)
    paths = write_outputs(rows, tmp_path / "o")
    header = paths["table"].read_text().splitlines()[0].split(",")
    i = header.index("label")
    assert header[i - 2:i] == ["interface.period_s", "rig.adc.pot_bits"]
    s = json.loads(paths["summary"].read_text())
    assert s["interface.period_s=0.0045 rig.adc.pot_bits=10:all"]["cells"] == 2
    maps = sorted(p.name for p in (tmp_path / "o").glob("map_*.png"))
    assert len(maps) == 4 and "map_circle_interface.period_s=0.0045_rig.adc.pot_bits=10.png" in maps, maps


def test_hogan_sweep_refuses_an_unknown_axis_before_the_first_cell(tmp_path, capsys):
    for extra, word in ((["--axis", "rig.adc.pot_bitz=10"], "no parameter 'adc.pot_bitz'"),
                        (["--axis", "rig.adc.pot_bits=10,99"], "--axis rig.adc.pot_bits=99")):
        rc = sweep.main(["--k", "65.67", "--b", "3", "--ratio", "2", "--tasks", "circle", "--ff", "on",
                         "--duration", "0.2", "-j", "1", "--cache", str(tmp_path / "c"), "--out", str(tmp_path / "o"),
                         "--quiet", *extra])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and len(err.splitlines()) == 1 and word in err, err
        assert not (tmp_path / "c").exists()


AXES_ARGV = ["--k", "200", "--b", "3", "--ratio", "2", "--tasks", "circle", "--ff", "on", "--duration", "0.5",
             "--axis", "interface.period_s=0.001,0.009", "--axis", "rig.adc.pot_bits=10,12", "--no-figures", "--quiet"]


@pytest.mark.timeout(180)
def test_the_interface_axes_give_the_same_table_on_dask_and_on_the_pool(tmp_path):
    assert sweep.main([*AXES_ARGV, "-j", "2", "--cache", str(tmp_path / "pc"), "--out", str(tmp_path / "pool")]) == 0
    assert sweep.main([*AXES_ARGV, "--dask", "local:2", "--cache", str(tmp_path / "dc"),
                       "--out", str(tmp_path / "dask")]) == 0
    pool = (tmp_path / "pool" / "sweep.csv").read_bytes()
    assert pool == (tmp_path / "dask" / "sweep.csv").read_bytes()
    lines = pool.decode().splitlines()
    assert len(lines) == 5 and "interface.period_s,rig.adc.pot_bits" in lines[0]


@pytest.mark.timeout(180)
def test_a_dask_worker_without_the_plugin_is_refused_by_name(tmp_path, monkeypatch):
    """The plugin's module is put on this client's path after the cluster's workers started: they cannot
    import it, and the sweep says which law they lack before any cell runs."""
    from distributed import LocalCluster

    (tmp_path / "only_here_law.py").write_text(
        "from lab_laws import ScaledJt\n\n\nclass HereLaw(ScaledJt):\n    name = 'here'\n")
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None,
                      scheduler_kwargs={"dashboard_address": "127.0.0.1:0"}, silence_logs=logging.ERROR) as c:
        monkeypatch.syspath_prepend(str(tmp_path))
        monkeypatch.syspath_prepend(str(sweep.REPO_ROOT / "tests" / "plugins"))
        cells = [Cell("circle", True, 200.0, 3.0, 2.0, 0.2, law="only_here_law:HereLaw")]
        with pytest.raises(BackendError) as e:
            run_sweep(cells, tmp_path / "c", progress=False, scheduler=c.scheduler_address)
    msg = str(e.value)
    assert "law only_here_law:HereLaw: worker missing" in msg and "does not import" in msg, msg
    assert not list((tmp_path / "c").glob("*.json"))
    assert "only_here_law" in sys.modules  # the client itself has it
