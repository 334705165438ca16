"""Realtime as faithful as lockstep: the converter clock, a clean start by hand in any
start order, same-sample torques recomputed from the bag alone.

1. The converter clock, in-process: a 30 ms stall injected into the rig's cycle (RigNode.cycle_hook)
   is counted as an overrun with its lateness, the instants it passed are skipped and counted, and
   every published stamp stays on the grid t_0 + k T (no drift, no catch-up burst).
2. The README's way, separate processes (hogan-record --all, trajectory_virtual, impedance_controller
   -p mode:=realtime, rig_sim realtime autostart with its start waits), in two start orders (the
   README's, and the rig first). Checked, all of which hold on a loaded machine (HOGAN_BUSY=2):
   every sample recorded from the first (pots in the bag = the rig's published count, the first pots
   stamp = t_0 of /rig/run_start), no watchdog trip at start, every answered torque recomputed from
   the bag alone (that sample's pots, joystick and x0, the controller's parameters stored in the bag)
   to 1e-9 N m, and the recompute tells a mix of two samples apart (the previous sample's joystick
   fails it). Zero missed commands over 60 s on an idle machine is a benchmark figure
   (benchmarks/run_all.py --only realtime), not asserted here.
"""
from __future__ import annotations

import json
import math
import re
import time

import numpy as np
import pytest

pytestmark = pytest.mark.graph

rclpy = pytest.importorskip("rclpy")
from builtin_interfaces.msg import Time  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from helpers import T_NS, by_hand_args, start_by_hand  # noqa: E402
from hogan_lab.bags.bagio import open_bag  # noqa: E402
from hogan_lab.running.process import NodeProcess  # noqa: E402
from hogan_lab.base.nodeparams import default_params  # noqa: E402
from impedance_controller.eq23 import BackwardDifference, impedance_law  # noqa: E402
from impedance_controller.params import ControllerConfig  # noqa: E402
from rig_bus.stamp import to_ns  # noqa: E402

RUN_S = 10.0  # wall (= rig) time of each realtime run
TOL_NM = 1e-9


# ---- 1. the converter clock --------------------------------------------------------------------------
STALL_K, STALL_S = 40, 0.030


def test_stall_is_an_overrun_with_its_lateness_and_the_grid_holds(inproc_ros):
    from rig_sim.node import QOS, RUN_START_QOS, RigNode

    rig = RigNode(context=inproc_ros, parameter_overrides=[
        Parameter("mode", value="realtime"), Parameter("autostart", value=True),
        Parameter("duration_s", value=1.0), Parameter("start.timeout_s", value=0.0),
        Parameter("watchdog_cycles", value=0)])
    probe = Node("clock_probe", context=inproc_ros)
    stamps: list[int] = []
    t0: list[int] = []
    probe.create_subscription(JointState, "/rig/joint_pots",
                              lambda m: stamps.append(to_ns(m.header.stamp)), QOS)
    probe.create_subscription(Time, "/rig/run_start", lambda m: t0.append(to_ns(m)), RUN_START_QOS)
    ex = SingleThreadedExecutor(context=inproc_ros)
    ex.add_node(rig)
    ex.add_node(probe)
    rig.cycle_hook = lambda k: time.sleep(STALL_S) if k == STALL_K else None
    try:
        end = time.monotonic() + 15.0
        while rig._pubs["/rig/joint_pots"].get_subscription_count() == 0 and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        rig.run_realtime(ex)
        for _ in range(30):
            ex.spin_once(timeout_sec=0.01)
        st = rig.stats()
    finally:
        ex.shutdown()
        rig.destroy_node()
        probe.destroy_node()
    assert t0 == [st["t0_ns"]]
    rel = np.array(stamps) - t0[0]
    assert np.all(rel % T_NS == 0), "a stamp off the grid t_0 + k T"
    k = rel // T_NS
    assert k[0] == 0 and np.all(np.diff(k) >= 1), "the first sample is t_0; no instant served twice"
    # The stall after sample STALL_K: the instant STALL_K + 1 is served >= 21 ms late (30 ms - 9 ms),
    # the instants passed meanwhile are skipped, the next sample is the latest passed instant.
    log = [e for e in st["overrun_log"] if e["instant_k"] == STALL_K + 1]
    assert len(log) == 1, st["overrun_log"]
    late = log[0]["lateness_s"]
    assert STALL_S - T_NS * 1e-9 <= late < STALL_S - T_NS * 1e-9 + 0.05, log
    assert log[0]["skipped"] == int(late * 1e9) // T_NS >= 2, log
    gap = int(np.flatnonzero(k == STALL_K)[0])
    assert k[gap + 1] == STALL_K + 1 + log[0]["skipped"], k[gap - 1: gap + 3]
    assert st["overruns"] == len(st["overrun_log"]) and st["overrun_lateness_max_s"] >= late
    # no drift, no burst: every instant is either published or skipped, up to the end (t >= 1 s)
    n_instants = math.ceil(1.0 / (T_NS * 1e-9) - 1e-9)
    assert len(stamps) + st["instants_skipped"] == n_instants, (len(stamps), st["instants_skipped"])
    assert k[-1] == n_instants - 1


# ---- 2. the README's way, separate processes -----------------------------------------------------------
ORDERS = {
    "readme_order": ("recorder", "trajectory_virtual", "impedance_controller", "rig_sim"),
    "rig_first": ("rig_sim", "impedance_controller", "recorder", "trajectory_virtual"),
}


def _stamp(m) -> int:
    return to_ns(m.header.stamp)


def recompute(bag, joystick_from_previous: bool = False,
              params: dict | None = None) -> tuple[np.ndarray, np.ndarray, int]:
    """Each answered torque from the bag alone: (bag torques, recomputed, samples whose joystick
    changed from the previous sample). joystick_from_previous: the wrong, mixed rule. params: the
    controller's parameters from the bag (None: its node_parameters, as hogan-record --all stores them)."""
    params = bag.config()["node_parameters"]["/impedance_controller"] if params is None else params
    keys = default_params("impedance_controller")
    cfg = ControllerConfig.from_params({k: params[k] for k in keys})
    pots = {_stamp(m): np.array(m.position) for _, m in bag.messages("/rig/joint_pots")}
    joy = {_stamp(m): np.array([m.wrench.force.x, m.wrench.force.y]) for _, m in bag.messages("/rig/joystick")}
    x0 = {_stamp(m): np.array([m.point.x, m.point.y]) for _, m in bag.messages("/virtual_position")}
    st = bag.to_arrays("/impedance_controller/state")
    cols = st["columns"]
    ordered = sorted(pots)
    grid = np.array(ordered)
    law_at = set()  # samples the law was evaluated at (state stamp in float s: nearest sample, < 1 us)
    for s, stale, sk in zip(cols["stamp"], cols["stale"], cols["skipped"]):
        if stale == 0.0 and sk == 0.0:
            i = int(np.argmin(np.abs(grid - int(round(s * 1e9)))))
            if abs(grid[i] - s * 1e9) < 1e3:
                law_at.add(int(grid[i]))
    prev_of = dict(zip(ordered[1:], ordered[:-1]))
    got, want, changed = [], [], 0
    p_complete = None
    T = cfg.velocity_period_s
    cmds = []
    for _, m in bag.messages("/rig/torque_cmd"):
        label = m.layout.dim[0].label if m.layout.dim else ""
        mt = re.fullmatch(r"sample_stamp_ns=(\d+)", label)
        if mt and int(mt.group(1)) in pots:
            cmds.append((int(mt.group(1)), np.array(m.data)))
    for s, tau in sorted(cmds, key=lambda c: c[0]):
        if s not in law_at:
            continue  # a stale answer (zero torque) or the controller's watchdog: no law to recompute
        bd = BackwardDifference(T)
        if p_complete is not None and abs(s - p_complete - int(round(T * 1e9))) <= int(round(T * 1e9)) // 2:
            bd.update(pots[p_complete])
        qd = bd.update(pots[s])
        p_complete = s
        f = joy[s]
        if s in prev_of and prev_of[s] in joy and not np.array_equal(joy[prev_of[s]], joy[s]):
            changed += 1
            if joystick_from_previous:
                f = joy[prev_of[s]]
        out = impedance_law(pots[s], qd, f, x0[s], cfg.impedance, cfg.force_feedback, cfg.model)
        got.append(tau)
        want.append(np.clip(out.torque, -cfg.torque_limit_nm, cfg.torque_limit_nm))
    return np.array(got), np.array(want), changed


@pytest.mark.timeout(240)
@pytest.mark.parametrize("order", sorted(ORDERS))
def test_readme_realtime_run_any_start_order_recorded_from_the_first_sample(order, tmp_path, child_env):
    bag_dir = tmp_path / "bag"
    args = by_hand_args("realtime", bag_dir, RUN_S)
    procs: dict[str, NodeProcess] = {}
    try:
        for name in ORDERS[order]:
            procs[name] = start_by_hand(name, args[name], tmp_path / "logs", child_env)
            time.sleep(0.5)  # a person at four terminals, not a race
        rig = procs["rig_sim"]
        rig.proc.wait(RUN_S + 90.0)
        assert rig.returncode == 0, rig.tail()
        for name in ("impedance_controller", "trajectory_virtual", "recorder"):
            assert procs[name].stop() == 0, procs[name].tail()
    finally:
        for p in procs.values():
            p.stop()
    rig_log = procs["rig_sim"].log_path.read_text()
    bag = open_bag(bag_dir)
    counts = bag.counts()
    stats = json.loads(list(bag.messages("/rig_sim/stats"))[-1][1].data)
    (t0,) = [to_ns(m) for _, m in bag.messages("/rig/run_start")]
    assert stats["t0_ns"] == t0
    # every sample recorded from the first, nothing lost on any of the rig's topics
    for topic in ("/rig/joint_pots", "/rig/joystick", "/rig/joystick_clipped", "/rig/truth/joints"):
        assert counts[topic] == stats["published"][topic], (topic, counts[topic], stats["published"])
    pots_stamps = sorted(_stamp(m) for _, m in bag.messages("/rig/joint_pots"))
    assert pots_stamps[0] == t0, "the first sample in the bag is the rig's first, at t_0"
    assert all((s - t0) % T_NS == 0 for s in pots_stamps), "a stamp off the converter clock's grid"
    assert len(pots_stamps) + stats["instants_skipped"] == math.ceil(RUN_S / (T_NS * 1e-9) - 1e-9)
    trj = json.loads(list(bag.messages("/trajectory_virtual/stats"))[-1][1].data)
    assert counts["/virtual_position"] == trj["x0_published"] == len(pots_stamps), (counts, trj)
    x0_stamps = sorted(_stamp(m) for _, m in bag.messages("/virtual_position"))
    assert x0_stamps == pots_stamps, "x0 answers each sample, stamped with it"
    # a clean start: the controller answers from the first samples on, no watchdog trip at start
    # (on a loaded machine a later one is possible: reported, and the torques are checked anyway)
    answered = sorted(int(m.layout.dim[0].label.split("=")[1]) for _, m in bag.messages("/rig/torque_cmd")
                      if m.layout.dim and m.layout.dim[0].label.startswith("sample_stamp_ns="))
    first = next(s for s in answered if s >= t0)
    assert first - t0 <= 5 * T_NS, f"the first answer is to sample {(first - t0) // T_NS}"
    trips = [float(t) for t in
             re.findall(r"watchdog: no torque command for \d+ cycles: D/A to zero at t=([0-9.]+)", rig_log)]
    assert not [t for t in trips if t < 0.1], (trips, rig_log[-3000:])
    assert stats["commands_received"] > 0.9 * len(pots_stamps), stats
    # every answered torque from the bag alone, that sample's readings: to 1e-9 N m
    got, want, changed = recompute(bag)
    assert len(got) > 0.9 * len(pots_stamps), (len(got), len(pots_stamps))
    err = np.abs(got - want).max(axis=1)
    assert err.max() <= TOL_NM, (f"{int((err > TOL_NM).sum())} of {len(err)} torques differ from the same-sample "
                                 f"recompute, max {err.max():.3g} N m")
    # ... and the check tells a mix of two samples apart: the previous sample's joystick fails it
    got2, mixed, changed2 = recompute(bag, joystick_from_previous=True)
    assert changed == changed2 and changed > 10, changed
    assert np.abs(got2 - mixed).max() > 1e-6
    print(f"{order}: {len(pots_stamps)} samples, {len(got)} torques recomputed (max err {err.max():.2g} N m), "
          f"{changed} with a changed joystick, watchdog trips {trips}, overruns {stats['overruns']}, "
          f"instant error {stats['instant_error_s']}, missed {stats['commands_missed']}")
