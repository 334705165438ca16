"""The sweep runner: cache and resume, the table, and the embedded path against the node graph."""
from __future__ import annotations

import numpy as np
import pytest

from hogan_lab.stability import sweep
from hogan_lab.stability.cells import Cell, cell_key, cell_setup, grid, run_cell
from hogan_lab.stability.outputs import table_csv, write_outputs
from hogan_lab.stability.runner import run_sweep
from helpers import check_sweep_order, interrupt_after, sweep_order_cells, without_wall

SHORT_S = 1.0  # s: enough for the table/cache tests (labels are not what they check)


def _cells():
    return grid(tasks=("circle", "probe"), ff=(True,), k=(65.67, 1000.0), b=(3.0,), ratio=(1.0,), duration_s=SHORT_S)


def test_resume_gives_the_same_table(tmp_path):
    cells = _cells()
    full = run_sweep(cells, tmp_path / "a", jobs=1, progress=False)
    seen, stop_after_two = interrupt_after(2)

    with pytest.raises(KeyboardInterrupt):
        run_sweep(cells, tmp_path / "b", jobs=1, progress=False, on_result=stop_after_two)
    assert len(list((tmp_path / "b").glob("*.json"))) == 2  # the finished cells are cached
    resumed_new = []
    rows = run_sweep(cells, tmp_path / "b", jobs=1, progress=False, on_result=lambda r: resumed_new.append(r["key"]))
    assert len(resumed_new) == len(cells) - 2  # only the missing cells ran
    assert table_csv(rows) == table_csv(full)


def test_parallel_sweep_matches_serial(tmp_path):
    cells = _cells()[:2]
    serial = run_sweep(cells, tmp_path / "s", jobs=1, progress=False)
    par = run_sweep(cells, tmp_path / "p", jobs=2, progress=False)
    assert table_csv(par) == table_csv(serial)
    paths = write_outputs(par, tmp_path / "out", figures=True)
    assert paths["table"].read_text().startswith("law,task,force_feedback,env_k_npm,k_npm")
    assert (tmp_path / "out" / "map_circle.png").stat().st_size > 10_000


ORDER_S = 0.3  # s per cell: the order and the keys are checked, not the labels


def test_rows_come_in_the_cells_order_on_the_serial_runner_and_the_pool(tmp_path):
    """jobs=1 (in this process) and jobs=2 (the process pool): one row per cell, in the cells' order, the
    same fields and values (wall time aside) on both."""
    cells = sweep_order_cells(ORDER_S)
    serial = check_sweep_order(lambda cs, d: run_sweep(cs, d, jobs=1, progress=False), cells, tmp_path / "s")
    pool = check_sweep_order(lambda cs, d: run_sweep(cs, d, jobs=2, progress=False), cells, tmp_path / "p")
    assert [without_wall(r) for r in pool] == [without_wall(r) for r in serial]
    assert len({frozenset(r) for r in serial}) == 1  # every row has the same fields


def test_cell_key_covers_parameters():
    a = Cell("circle", True, 65.67, 3.0, 1.0)
    assert cell_key(a) == cell_key(Cell("circle", True, 65.67, 3.0, 1.0))
    others = [Cell("circle", False, 65.67, 3.0, 1.0), Cell("probe", True, 65.67, 3.0, 1.0),
              Cell("circle", True, 65.68, 3.0, 1.0), Cell("circle", True, 65.67, 3.0, 1.0, 4.0)]
    keys = {cell_key(c) for c in others} | {cell_key(a, {"joystick.damping_nspm": 10.0})}
    assert cell_key(a) not in keys and len(keys) == 5


def test_law_axis_keys_and_grid():
    """eq. 23 cells keep the keys they had before the law axis (the caches stay valid); other laws get
    their own; jt_pd (no M, no force feedback) is one cell per K, B (M / m_n = 1, ff off)."""
    a = Cell("circle", True, 65.67, 3.0, 1.0)
    assert a.law == "eq23" and cell_key(a) == cell_key(Cell("circle", True, 65.67, 3.0, 1.0, law="eq23"))
    keys = {cell_key(Cell("circle", True, 65.67, 3.0, 1.0, law=lw)) for lw in ("eq23", "jt_pd", "admittance")}
    assert len(keys) == 3
    adm = Cell("circle", True, 65.67, 3.0, 1.0, law="admittance")
    assert cell_key(adm) != cell_key(adm, {"joystick.damping_nspm": 10.0})
    cells = grid(tasks=("circle",), k=(65.67, 100.0), b=(3.0,), ratio=(0.5, 2.0), laws=("eq23", "jt_pd", "admittance"))
    by = {lw: [c for c in cells if c.law == lw] for lw in ("eq23", "jt_pd", "admittance")}
    assert len(by["eq23"]) == len(by["admittance"]) == 8
    assert [(c.force_feedback, c.m_ratio) for c in by["jt_pd"]] == [(False, 1.0)] * 2
    with pytest.raises(ValueError, match="law"):
        Cell("circle", True, 1.0, 1.0, 1.0, law="pid")


def test_cli_law_column(tmp_path):
    rc = sweep.main(["--k", "65.67", "--b", "3", "--ratio", "2", "--tasks", "circle", "--ff", "on",
                     "--law", "eq23,jt_pd,admittance", "--duration", "0.3", "-j", "1", "--cache", str(tmp_path / "c"),
                     "--out", str(tmp_path / "o"), "--no-figures", "--quiet"])
    assert rc == 0
    lines = (tmp_path / "o" / "sweep.csv").read_text().splitlines()
    assert [ln.split(",")[0] for ln in lines] == ["law", "eq23", "jt_pd", "admittance"]
    assert sweep.main(["--law", "pid", "--cache", str(tmp_path / "c"), "--out", str(tmp_path / "o")]) == 2


def test_bad_cell_names_the_field():
    with pytest.raises(ValueError, match="task"):
        Cell("square", True, 1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="m_ratio"):
        Cell("circle", True, 1.0, 1.0, 0.0)


def test_cli_small_grid(tmp_path, capsys):
    rc = sweep.main(["--k", "65.67", "--b", "3", "--ratio", "2", "--tasks", "circle", "--ff", "on",
                     "--duration", "0.5", "-j", "1", "--cache", str(tmp_path / "c"), "--out", str(tmp_path / "o"),
                     "--no-figures", "--quiet"])
    assert rc == 0
    assert (tmp_path / "o" / "sweep.csv").is_file()
    assert sweep.main(["--tasks", "square", "--cache", str(tmp_path / "c"), "--out", str(tmp_path / "o")]) == 2


# --- the embedded path and the ROS path agree ---------------------------------------------------------

ROS_CELLS = [
    Cell("circle", True, 65.67, 3.0, 0.5),    # chattering: force feedback with G = +1
    Cell("circle", False, 1000.0, 3.0, 1.0),  # divergent: free motion unstable
]


@pytest.mark.timeout(240)
def test_embedded_path_reproduces_node_graph(tmp_path):
    """The same cells through the real nodes in lockstep (run_variant) and on the embedded path:
    the same torques bit for bit, hence the same labels. The probe cannot be streamed by the
    trajectory node (profiles circle, fixed, line), so the cells use the circle task."""
    from hogan_lab.analysis.analyze import load_run
    from hogan_lab.stability.inprocess import run_embedded
    from hogan_lab.running.orchestrator import run_variant
    from hogan_lab.running.scenario import parse_scenario
    from hogan_lab.stability.criterion import classify

    variants = []
    for i, c in enumerate(ROS_CELLS):
        _, ctrl, _, _, _, M = cell_setup(c)
        variants.append({"name": f"cell{i}", "controller": {
            "M": [M, 0.0, 0.0, M], "B": [c.b_nspm, 0.0, 0.0, c.b_nspm], "K": [c.k_npm, 0.0, 0.0, c.k_npm],
            "force_feedback": c.force_feedback, "law": c.law}})
    sc = parse_scenario({"name": "stability_cells", "mode": "lockstep", "duration_s": ROS_CELLS[0].duration_s,
                         "variants": variants})
    for c, v in zip(ROS_CELLS, sc.variants):
        rig_cfg, ctrl_cfg, profile, barrier, m_n, M = cell_setup(c)
        emb = run_embedded(rig_cfg, ctrl_cfg, profile, c.duration_s)
        rec = run_variant(sc, v, tmp_path / v.name, tmp_path / f"bag_{v.name}", progress=False)
        ros = load_run(rec.bag).run
        assert ros.t.size == emb.t.size
        assert np.array_equal(ros.t, emb.t) or np.allclose(ros.t, emb.t, rtol=0, atol=1e-12)
        assert np.array_equal(ros.torque, emb.torque), np.max(np.abs(ros.torque - emb.torque))
        assert np.array_equal(ros.x0, emb.x0)
        assert np.array_equal(ros.force, emb.force)
        lab_ros = classify(ros, barrier, M, c.b_nspm, c.k_npm).label
        lab_emb = classify(emb, barrier, M, c.b_nspm, c.k_npm, emb.error).label
        assert lab_ros == lab_emb == run_cell(c)["label"]
