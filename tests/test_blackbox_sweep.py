"""The black-box sweep (hogan_lab.stability.blackbox): anyone's controller node as a process of its own on a
lockstep graph that stays up between cells.

- /rig_sim/reset gives the next run the bag a fresh rig gives (every message and stamp of the run);
  it is refused, with the reason, while a run is on;
- a controller killed in the middle of cell 2 of 4 gives one error row naming it and three good rows;
- a controller that never answers gives an error row once the rig's warm-up is over, not a hang;
- a refused parameter gives an error row with the controller's reason, and the graph goes on;
- the same sweep on the local pool and on a 2-worker Dask LocalCluster gives the same table.

Cells are short (2 s simulated, the circle's approach: free motion only) and few: the tests check the
machinery, not the labels (docs/laws.md compares the labels with the embedded law's).
"""
from __future__ import annotations

import math

import pytest

from helpers import REPO, without_wall
from hogan_lab.bags.bagio import open_bag
from hogan_lab.stability import blackbox
from hogan_lab.stability.outputs import table_csv
from hogan_lab.stability.runner import run_sweep
from rig_bus import topics

pytestmark = [pytest.mark.graph, pytest.mark.timeout(300)]
rclpy = pytest.importorskip("rclpy")

EXAMPLE = REPO / "examples" / "jt_controller.py"
CONTROLLERS = REPO / "tests" / "controllers"
SHORT_S = 2.0  # s simulated per cell
# every topic of a run's data (not the stats, whose counters and timing are the graph's)
DATA = (topics.CLOCK, topics.JOINT_POTS, topics.JOYSTICK, topics.JOYSTICK_CLIPPED, topics.TORQUE_CMD,
        topics.VIRTUAL_POSITION, topics.TRUTH_JOINTS, topics.TRUTH_TIP, topics.TRUTH_CONTACT_FORCE)


def _grid(exe, k, node=None, axes=(), duration_s=SHORT_S):
    return blackbox.blackbox_grid(str(exe), node or exe.stem, "K_npm", "B_nspm", k, (3.0,), axes=axes,
                                  duration_s=duration_s)


def _messages(bag, topic):
    """(stamp or label, values) of each message, the first per stamp (a resent sample repeats its stamp)."""
    out, seen = [], set()
    for _t, m in open_bag(bag).messages(topic):
        if topic == topics.CLOCK:
            key, val = (m.clock.sec, m.clock.nanosec), ()
        elif topic == topics.TORQUE_CMD:
            key, val = m.layout.dim[0].label, tuple(m.data)
        elif topic == topics.JOYSTICK_CLIPPED:
            key, val = len(out), (m.data,)  # no stamp: one per sample, in order
        else:
            key = (m.header.stamp.sec, m.header.stamp.nanosec)
            val = tuple(float(v) for v in (
                [*m.position, *m.velocity, *m.effort] if hasattr(m, "position") else
                [m.point.x, m.point.y, m.point.z] if hasattr(m, "point") else
                [m.wrench.force.x, m.wrench.force.y, m.wrench.force.z]))
        if key in seen:
            continue
        seen.add(key)
        out.append((key, val))
    return out


def test_reset_gives_the_same_bag_as_a_fresh_rig(tmp_path):
    """Two runs of one graph: the first on a fresh rig, the second after /rig_sim/reset, the same cell.
    Every message of the run (stamps and values, each topic) is the same; the clip flags have no stamp and
    are compared in order. The clock restarted at 0 (the second bag's first /clock is 0)."""
    cell = _grid(EXAMPLE, (200.0,))[0]
    g = blackbox.Graph(cell, None, tmp_path / "graph")
    try:
        bags = []
        for i in range(2):
            bag = tmp_path / f"run{i}"
            g.run(cell, bag, {"scenario": {"mode": "lockstep", "duration_s": SHORT_S}})
            g.rotate(None)
            bags.append(bag)
    finally:
        g.close()
    n = round(SHORT_S / 0.009)
    for topic in DATA:
        first, second = _messages(bags[0], topic), _messages(bags[1], topic)
        assert len(first) >= n - 1, (topic, len(first))
        assert first == second, topic
    assert _messages(bags[1], topics.CLOCK)[0][0] == (0, 0)


def test_a_killed_controller_gives_one_error_row(tmp_path):
    """Cell 2 of 4 (K = 200 N/m) kills its controller halfway: that row is an error naming the controller's
    death; the controller (and the graph) is restarted and cells 3 and 4 are labelled."""
    exe = CONTROLLERS / "dying_jt.py"
    cells = _grid(exe, (65.67, 200.0, 400.0, 1000.0), node="jt_controller")
    rows = run_sweep(cells, tmp_path / "cache", jobs=1, progress=False)
    labels = [r["label"] for r in rows]
    assert labels[1] == "error" and "controller died" in rows[1]["error"], rows[1]
    assert "killed by signal 9" in rows[1]["error"], rows[1]["error"]
    assert all(lab in ("stable", "chattering", "divergent") for i, lab in enumerate(labels) if i != 1), rows
    blackbox.close_graph()


def test_a_controller_that_never_answers_gives_an_error_row(tmp_path):
    """The mute controller: the rig refuses /rig_sim/reset while its run waits (a run is on, with the reason),
    and a sweep cell ends with an error row once the warm-up (rig lockstep.start_wait_s = 2 s) is over."""
    exe = CONTROLLERS / "mute_controller.py"
    axes = [("rig.lockstep.start_wait_s", (2.0,))]
    cell = _grid(exe, (200.0,), axes=axes)[0]
    g = blackbox.Graph(cell, None, tmp_path / "graph")
    try:
        g._set_parameters(cell)
        assert g._trigger(g._start_cli, "start") == (True, "started")
        ok, why = g._trigger(g._reset_cli, "reset")
        assert not ok and "a run is on" in why, why
    finally:
        g.close()
    row = run_sweep([cell], tmp_path / "cache", jobs=1, progress=False)[0]
    blackbox.close_graph()
    assert row["label"] == "error", row
    assert row["error"].startswith("controller hung: no answer within the lockstep warm-up"), row["error"]
    assert math.isfinite(row["wall_s"])


def test_a_refused_parameter_gives_an_error_row_and_the_graph_goes_on(tmp_path):
    """The example refuses torque_limit_nm = -1 (its own check, its own words): that cell is an error row with
    the reason, and the next cell, on the same graph and controller, is labelled."""
    cells = blackbox.blackbox_grid(str(EXAMPLE), "jt_controller", "K_npm", "B_nspm", (200.0,), (3.0,),
                                   node_axes=[("torque_limit_nm", (-1.0, 8.5))], duration_s=SHORT_S)
    rows = run_sweep(cells, tmp_path / "cache", jobs=1, progress=False)
    starts = blackbox._GRAPH.controller_starts
    blackbox.close_graph()
    assert rows[0]["label"] == "error", rows[0]
    assert rows[0]["error"].startswith("controller refused a parameter: /jt_controller refused torque_limit_nm = "
                                       "-1.0"), rows[0]["error"]
    assert "must be a finite float > 0" in rows[0]["error"]
    assert rows[1]["label"] in ("stable", "chattering", "divergent") and rows[1]["node.torque_limit_nm"] == 8.5
    assert starts == 1  # no restart: a refusal leaves the controller as it was


def test_pool_and_dask_give_the_same_table(tmp_path):
    """Two cells on a 2-worker pool and on a 2-worker LocalCluster: each worker its own graph and domain;
    the tables are the same."""
    pytest.importorskip("distributed")
    cells = _grid(EXAMPLE, (200.0, 1000.0))
    pool = run_sweep(cells, tmp_path / "pool", jobs=2, progress=False)
    dask = run_sweep(cells, tmp_path / "dask", progress=False, scheduler="local:2")
    assert all(r["label"] != "error" for r in pool + dask), pool + dask
    assert table_csv([without_wall(r) for r in pool]) == table_csv([without_wall(r) for r in dask])


def test_bad_arguments_are_refused():
    """A black box's grid refuses what it cannot run, in words naming it."""
    with pytest.raises(ValueError, match="at least"):
        _grid(EXAMPLE, (200.0,), duration_s=1.0)
    with pytest.raises(ValueError, match="controller's own parameters"):
        _grid(EXAMPLE, (200.0,), axes=[("controller.K", ([1.0, 0.0, 0.0, 1.0],))])
    with pytest.raises(ValueError, match="no such file"):
        _grid(REPO / "no_such_controller.py", (200.0,))
    with pytest.raises(ValueError, match="set by --k"):
        blackbox.blackbox_grid(str(EXAMPLE), "jt_controller", "K_npm", "B_nspm", (1.0,), (1.0,),
                               node_axes=[("K_npm", (2.0,))])


def test_the_key_follows_the_executables_content(tmp_path):
    """A cell's cache key changes with the controller's file (one byte) and with its parameters, not with the
    path it is given by."""
    exe = tmp_path / "ctl.py"
    exe.write_bytes(EXAMPLE.read_bytes())
    key = _grid(exe, (200.0,), node="jt_controller")[0].key()
    copy = tmp_path / "same" / "ctl.py"
    copy.parent.mkdir()
    copy.write_bytes(EXAMPLE.read_bytes())
    assert _grid(copy, (200.0,), node="jt_controller")[0].key() == key
    assert _grid(exe, (201.0,), node="jt_controller")[0].key() != key
    exe.write_bytes(EXAMPLE.read_bytes() + b"\n")
    assert _grid(exe, (200.0,), node="jt_controller")[0].key() != key
