"""The by-hand recipes of docs/controller-interface.md ("Running and recording by hand"), run as a
person would: one process per node from the venv's console scripts, the recorder with --all, then
hogan-analyze on the bag from its own configuration.

- lockstep recorded by hand: the recorder started first and the rig with autostart; the rig's start
  waits for the recorder (start.wait_for_recorders), so no sample is lost;
- realtime recorded by hand with the controller's K set over its parameter service mid-run: the
  analysis takes every parameter from the bag (no "assumed" note) and its ideal switches at the
  recorded change.
"""
from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from rcl_interfaces.msg import Parameter as ParameterMsg  # noqa: E402
from rcl_interfaces.msg import ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from helpers import T_NS, VENV_BIN, by_hand_args, spin_until, start_by_hand  # noqa: E402
from hogan_lab.analysis.analyze import load_run  # noqa: E402
from hogan_lab.bags.bagio import open_bag  # noqa: E402
from rig_bus import topics  # noqa: E402
from rig_bus.stamp import to_ns  # noqa: E402

pytestmark = pytest.mark.graph

LOCKSTEP_S = 2.0  # simulated s
LOCKSTEP_SAMPLES = 223  # ceil(2 s / 9 ms)
REALTIME_S = 6.0  # wall s
K_NEW = [200.0, 0.0, 0.0, 200.0]  # N/m
K_AT_SAMPLES = 260  # the change goes out after this many samples (2.34 s: on the barrier)


def _run_by_hand(order: list[str], args: dict[str, list[str]], tmp: Path, env: dict, run_s: float,
                 during=None) -> dict:
    procs: dict = {}
    try:
        for name in order:
            procs[name] = start_by_hand(name, args[name], tmp / "logs", env)
        if during is not None:
            during()
        rig = procs["rig_sim"]
        rig.proc.wait(run_s + 90.0)
        assert rig.returncode == 0, rig.tail()
        for name in order:  # the recorder first in the list: stopped last
            if name not in ("rig_sim", "recorder"):
                assert procs[name].stop() == 0, procs[name].tail()
        assert procs["recorder"].stop() == 0, procs["recorder"].tail()
    finally:
        for p in procs.values():
            p.stop()
    return procs


def _analyze(bag: Path, out: Path, env: dict) -> dict:
    p = subprocess.run([str(VENV_BIN / "hogan-analyze"), str(bag), "--out", str(out)], env=env,
                       capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, f"exit {p.returncode}\n{p.stdout}\n{p.stderr}"
    assert "assumed" not in p.stdout, p.stdout
    return json.loads((out / bag.name / "metrics.json").read_text())


ORDERS = {  # the order a person starts the processes in
    "recorder_first": ["recorder", "trajectory_virtual", "impedance_controller", "rig_sim"],
    "recorder_last": ["rig_sim", "trajectory_virtual", "impedance_controller", "recorder"],
}


@pytest.mark.timeout(240)
@pytest.mark.parametrize("order", sorted(ORDERS))
def test_lockstep_recorded_by_hand_with_autostart_loses_no_sample(order, tmp_path, child_env):
    bag_dir = tmp_path / "bag"
    args = by_hand_args("lockstep", bag_dir, LOCKSTEP_S)
    _run_by_hand(ORDERS[order], args, tmp_path, child_env, LOCKSTEP_S)
    bag = open_bag(bag_dir)
    for topic in (topics.JOINT_POTS, topics.JOYSTICK, topics.TRUTH_TIP, topics.TRUTH_CONTACT_FORCE,
                  topics.VIRTUAL_POSITION, topics.TORQUE_CMD):
        stamps = {to_ns(m.header.stamp) if hasattr(m, "header") else None for _t, m in bag.messages(topic)}
        if topic == topics.TORQUE_CMD:
            stamps = {int(m.layout.dim[0].label.split("=")[1]) for _t, m in bag.messages(topic)}
        want = {k * T_NS for k in range(LOCKSTEP_SAMPLES)}
        assert want <= stamps, f"{topic}: samples missing: {sorted(want - stamps)[:5]}"
    m = _analyze(bag_dir, tmp_path / "analysis", child_env)
    assert m["samples_total"] == m["samples_answered"] == LOCKSTEP_SAMPLES, m
    assert m["config_from_bag"] is True and m["force_feedback"] is True and m["law"] == "eq23"


def _set_k_after(ctx, n_samples: int, out: dict):
    """A person at a fifth terminal: once the run is n_samples in, set the controller's K."""
    def go() -> None:
        node = Node("by_hand_person", context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        seen: list[int] = []
        node.create_subscription(JointState, topics.JOINT_POTS, lambda m: seen.append(to_ns(m.header.stamp)), 50)
        cli = node.create_client(SetParameters, "/impedance_controller/set_parameters")
        try:
            spin_until(ex, lambda: len(seen) >= n_samples, 60.0, f"{n_samples} samples of the run")
            spin_until(ex, cli.service_is_ready, 10.0, "the controller's set_parameters service")
            val = ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=K_NEW)
            # the change's stamp is the controller's clock, the system clock in realtime: bound it by this
            # process's system clock (a pots reader can lag the run by samples on a loaded machine)
            out["sent_wall_ns"] = time.time_ns()
            fut = cli.call_async(SetParameters.Request(parameters=[ParameterMsg(name="K", value=val)]))
            spin_until(ex, fut.done, 10.0, "the answer to set K")
            out["answered_wall_ns"] = time.time_ns()
            out["results"] = [(r.successful, r.reason) for r in fut.result().results]
        finally:
            ex.shutdown()
            node.destroy_node()
    return go


@pytest.mark.timeout(240)
def test_realtime_recorded_by_hand_with_K_set_mid_run_is_analysed_from_its_own_parameters(
        tmp_path, child_env, inproc_ros):
    bag_dir = tmp_path / "bag"
    args = by_hand_args("realtime", bag_dir, REALTIME_S)
    got: dict = {}
    _run_by_hand(["recorder", "trajectory_virtual", "impedance_controller", "rig_sim"], args, tmp_path, child_env,
                 REALTIME_S, during=_set_k_after(inproc_ros, K_AT_SAMPLES, got))
    assert got["results"] == [(True, "")], got
    bag = open_bag(bag_dir)
    (t0,) = [to_ns(m) for _t, m in bag.messages(topics.RUN_START)]
    lr = load_run(bag_dir)
    assert not [n for n in lr.notes if "assumed" in n], lr.notes
    assert len(lr.schedule) == 2, lr.schedule
    np.testing.assert_array_equal(lr.schedule[1].K, np.reshape(K_NEW, (2, 2)))
    # the ideal switches at the change's recorded stamp: after the person sent it, before the answer came
    t_change = lr.schedule[1].t_start_s
    assert (got["sent_wall_ns"] - t0) * 1e-9 <= t_change <= (got["answered_wall_ns"] - t0) * 1e-9, (got, t_change)
    m = _analyze(bag_dir, tmp_path / "analysis", child_env)
    assert m["impedance_changes"][0]["changed"] == {"K": K_NEW}
    assert m["force_feedback"] is True and m["config_from_bag"] is True
    assert (tmp_path / "analysis" / bag_dir.name / "figure.png").stat().st_size > 0
