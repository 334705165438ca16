"""The composed graph in realtime (hogan-composed with the rig's mode realtime: the rig's sampling loop in
the main thread, the other nodes and the recorder on an executor thread of their own) against one process
per node.

1. Through the orchestrator (its realtime path: the rig started over /rig_sim/start once the graph is
   connected, t_0 on the latched /rig/run_start, start.wait_for_readers), recorded, a realtime run of
   each composition: every answered torque of the composed bag recomputes from that bag alone (the same
   rule as test_realtime's, which tells a mix of two samples apart), nothing is lost (each topic's count in
   the bag = the count its node's final stats line gives), and an outside observer sees the same graph and
   the bags hold the same topics as the separate run's. Misses and latencies are benchmark figures
   (benchmarks/bench_realtime.py), not asserted here.
2. The process: SIGINT or SIGTERM while it samples ends it with exit 0, every node's stats line and the
   bag closed with what they counted as sent.
"""
from __future__ import annotations

import math
import signal
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytestmark = pytest.mark.graph

pytest.importorskip("rclpy")
from helpers import T_NS, VENV_BIN, json_line  # noqa: E402
from hogan_lab.bags.bagio import open_bag  # noqa: E402
from hogan_lab.base.nodeparams import default_params  # noqa: E402
from hogan_lab.running.orchestrator import run_variant  # noqa: E402
from hogan_lab.running.process import NodeProcess  # noqa: E402
from hogan_lab.running.scenario import parse_scenario  # noqa: E402
from rig_bus import topics  # noqa: E402
from rig_bus.stamp import to_ns  # noqa: E402
from test_composed import NODES, _GraphProbe  # noqa: E402
from test_realtime import TOL_NM, recompute  # noqa: E402

RUN_S = 5.0  # wall (= rig) s of each realtime run
CASES = ("separate", "composed")
GRAPH_NODES = ("rig_sim", "trajectory_virtual", "impedance_controller")


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, dict[str, Any]]:
    sc = parse_scenario({"name": "rt_composed", "mode": "realtime", "duration_s": RUN_S,
                         "variants": [{"name": "v"}]}, "test_composed_realtime")
    root = tmp_path_factory.mktemp("rt_composed")
    out = {}
    for case in CASES:  # one after the other: realtime runs side by side would share the 2 cores
        seen: dict[str, Any] = {}

        def before_start(procs, seen=seen):
            probe = _GraphProbe(int(next(iter(procs.values())).env["ROS_DOMAIN_ID"]))
            try:
                seen["graph"] = probe.settled()
            finally:
                probe.close()
            seen["processes"] = sorted(procs)

        rec = run_variant(sc, sc.variants[0], root / case / "run", root / case / "bag", progress=False,
                          composition=case, before_start=before_start)
        out[case] = {"rec": rec, "bag": open_bag(rec.bag), **seen}
    return out


def _stats_lines(rec: Any) -> dict[str, dict[str, Any]]:
    """Each node's stats line, as it printed it at exit (the composed process prints all of them)."""
    return {n: json_line(rec.logs[n].read_text(errors="replace"), f"{n}: stats") for n in GRAPH_NODES}


def test_the_processes_and_the_graph_are_what_each_case_says(runs):
    assert runs["separate"]["processes"] == ["impedance_controller", "recorder", "rig_sim", "trajectory_virtual"]
    assert runs["composed"]["processes"] == ["composed"]
    for case, r in runs.items():
        assert all(c == 0 for c in r["rec"].exit_codes.values()), (case, r["rec"].exit_codes)
        assert r["rec"].composition == case == r["bag"].config()["graph"]["composition"]
        assert r["bag"].config()["rig"]["mode"] == "realtime"
    log = runs["composed"]["rec"].logs["rig_sim"].read_text(errors="replace")
    assert "start: realtime" in log and "realtime waiter: {" in log, log[-3000:]
    ref, got = runs["separate"]["graph"], runs["composed"]["graph"]
    assert NODES <= set(ref["nodes"]), ref["nodes"]
    assert got == ref, "the composed realtime graph differs from one process per node"
    assert set(runs["composed"]["bag"].topics()) == set(runs["separate"]["bag"].topics())


def test_every_torque_recomputes_from_its_bag(runs):
    bag = runs["composed"]["bag"]
    n_pots = bag.counts()[topics.JOINT_POTS]
    keys = default_params("impedance_controller")  # the orchestrator's run configuration: the controller's section
    params = {**keys, **{k: v for k, v in bag.config()["controller"].items() if k in keys}}
    got, want, changed = recompute(bag, params=params)
    assert len(got) > 0.9 * n_pots, (len(got), n_pots)
    err = np.abs(got - want).max(axis=1)
    assert err.max() <= TOL_NM, (f"{int((err > TOL_NM).sum())} of {len(err)} torques differ from the same-sample "
                                 f"recompute, max {err.max():.3g} N m")
    got2, mixed, changed2 = recompute(bag, joystick_from_previous=True, params=params)  # it tells a mix apart
    assert changed == changed2 and changed > 10, changed
    assert np.abs(got2 - mixed).max() > 1e-6


@pytest.mark.parametrize("case", CASES)
def test_nothing_lost_bag_counts_are_the_final_stats(runs, case):
    r = runs[case]
    bag, counts = r["bag"], r["bag"].counts()
    st = _stats_lines(r["rec"])
    rig, ctl, trj = st["rig_sim"], st["impedance_controller"], st["trajectory_virtual"]
    for topic, n in rig["published"].items():
        assert counts.get(topic, 0) == n, (case, topic, counts.get(topic), n)
    for topic in (topics.TORQUE_CMD, topics.CONTROLLER_STATE):
        assert counts[topic] == ctl["published"][topic], (case, topic, counts[topic], ctl["published"])
    assert counts[topics.VIRTUAL_POSITION] == trj["x0_published"] == rig["published"][topics.JOINT_POTS], (case, trj)
    (t0,) = [to_ns(m) for _, m in bag.messages(topics.RUN_START)]
    assert rig["t0_ns"] == t0
    pots = sorted(to_ns(m.header.stamp) for _, m in bag.messages(topics.JOINT_POTS))
    assert pots[0] == t0 and all((s - t0) % T_NS == 0 for s in pots), "from the first sample, on the grid"
    assert len(pots) + rig["instants_skipped"] == math.ceil(RUN_S / (T_NS * 1e-9) - 1e-9)
    assert rig["commands_received"] > 0.9 * len(pots), rig


# ---- the process --------------------------------------------------------------------------------------


def _params(tmp: Path) -> Path:
    import yaml

    p = tmp / "params.yaml"
    p.write_text(yaml.safe_dump({
        "rig_sim": {"ros__parameters": {"mode": "realtime", "autostart": True, "exit_when_done": True,
                                        "duration_s": 0.0, "start.wait_for_readers": "trajectory_virtual"}},
        "trajectory_virtual": {"ros__parameters": {"use_sim_time": False}},
        "impedance_controller": {"ros__parameters": {"mode": "realtime"}},
    }))
    return p


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_while_sampling_stops_cleanly_with_every_stats_line(sig, tmp_path, child_env):
    """duration_s 0 (run until stopped): a signal mid-run, exit 0, each node's stats line, the bag closed."""
    bag = tmp_path / "bag"
    argv = [str(VENV_BIN / "hogan-composed"), "--record", str(bag), "--ros-args", "--params-file",
            str(_params(tmp_path))]
    p = NodeProcess("composed", argv, tmp_path / "composed.log", child_env)
    p.start()
    try:
        end = time.monotonic() + 60.0
        while "start: realtime" not in p.log_path.read_text(errors="replace"):
            assert p.alive(), p.tail(30)
            assert time.monotonic() < end, "never started:\n" + p.tail(30)
            time.sleep(0.05)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0:  # some cycles (111 a second)
            time.sleep(0.05)
        p.proc.send_signal(sig)
        rc = p.proc.wait(20.0)
    finally:
        code = p.stop()
    log = p.log_path.read_text(errors="replace")
    assert rc == 0 == code, log[-3000:]
    stats = {n: json_line(log, f"{n}: stats") for n in sorted(NODES)}
    assert stats["rig_sim"]["cycles"] > 5, stats["rig_sim"]
    assert stats["trajectory_virtual"]["x0_published"] > 5, stats["trajectory_virtual"]
    assert "Traceback" not in log, log[-3000:]
    recorded = open_bag(bag).counts()
    assert stats["hogan_recorder"]["received"] == sum(recorded.values())
    # Nothing counted as sent is missing from the bag. The signal lands in the rig's thread wherever it is: one
    # sample may be out but not yet counted.
    for node, topic in (("impedance_controller", topics.TORQUE_CMD), ("rig_sim", topics.JOINT_POTS)):
        sent = stats[node]["published"][topic]
        assert 0 <= recorded[topic] - sent <= 1, (topic, recorded[topic], sent)


def test_a_failing_callback_of_the_executor_thread_stops_the_rig_and_is_kept(monkeypatch):
    """The executor thread's loop ends on a callback's exception: the error is kept for the main thread (which
    raises it after the exit), the rig is asked to stop; a stop request ends a healthy loop within its pass."""
    from hogan_lab.running import composed

    class _Waiter:
        def __init__(self, fail_after: int | None) -> None:
            self.calls, self.fail_after = 0, fail_after

        def spin_once(self, timeout_s: float) -> None:
            self.calls += 1
            if self.fail_after is not None and self.calls > self.fail_after:
                raise RuntimeError("a controller callback failed")
            time.sleep(min(timeout_s, 0.001))  # a pass that found nothing to do

    for fail_after, want_error in ((3, True), (None, False)):
        waiter = _Waiter(fail_after)
        monkeypatch.setattr(composed.fastpath, "spinner", lambda ex, w=waiter: w)
        stops: list[bool] = []
        t = composed._ExecutorThread(object(), lambda: True, lambda: stops.append(True))
        t.start()
        if want_error:
            end = time.monotonic() + 10.0
            while not stops and time.monotonic() < end:  # the thread's own end, not a fixed wait
                time.sleep(0.01)
        assert t.stop(5.0), "the executor thread did not end"
        assert (t.error is not None) == want_error and stops == ([True] if want_error else []), (t.error, stops)
        if want_error:
            assert isinstance(t.error, RuntimeError) and waiter.calls == 4
        else:
            assert waiter.calls >= 1
