"""The composed graph (hogan-composed: the nodes in one process on one executor) against one process per node.

One module-scoped set of lockstep runs of the paper's test task (fig. 3's variant, 2 s simulated: the
first contact is at 1.64 s) through the orchestrator: separate processes, composed with the recorder in
the same process (the main job's choice), and composed beside a recorder process. Their bags must hold
the same messages, message by message (every header stamp and every field; the controller state's
compute_time, a wall-clock measurement, aside), the same final counters and the same metrics, and an
outside observer must see the same graph (node names, each topic's publishers and subscribers). The
same holds for separate and composed on the stock rclpy executor (HOGAN_EXECUTOR=rclpy,
rig_bus.fastpath), but for the time sources' own /clock readers, which only the fast path drops.
Then the process itself: SIGINT while it steps, and bad arguments.
"""
from __future__ import annotations

import json
import math
import signal
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from hogan_lab.analysis.analyze import analyze_bag
from hogan_lab.bags.bagio import open_bag
from hogan_lab.running.orchestrator import run_variant
from hogan_lab.running.process import NodeProcess
from hogan_lab.running.watch import RCLPY_LIFECYCLE
from hogan_lab.running.scenario import load_scenario
from rig_bus import topics
from rig_bus.state_layout import STATE_FIELDS

from helpers import VENV_BIN, final_stats, json_line
from rig_bus.stamp import to_ns

pytestmark = pytest.mark.graph

DURATION_S = 2.0
STOCK = {"HOGAN_EXECUTOR": "rclpy"}  # rig_bus.fastpath: the nodes on the stock rclpy executor
# case -> (composition, record_in_process, extra environment)
CASES = {"separate": ("separate", None, {}), "composed": ("composed", True, {}),
         "composed_recorder_process": ("composed", False, {}),
         "separate_rclpy_executor": ("separate", None, STOCK), "composed_rclpy_executor": ("composed", True, STOCK)}
OTHERS = tuple(c for c in CASES if c != "separate")  # each compared with "separate"
# Published on wall-time timers (every second) and at exit: their number and content depend on wall time.
PERIODIC = {topics.RIG_STATS, topics.CONTROLLER_STATS, topics.TRAJECTORY_STATS, topics.DIAGNOSTICS}
NODES = {"rig_sim", "trajectory_virtual", "impedance_controller", "hogan_recorder"}
CLOCK_READERS = frozenset({"trajectory_virtual", "hogan_recorder"})  # /clock's readers in every lockstep case
COMPUTE_TIME = STATE_FIELDS.index("compute_time")


class _GraphProbe:
    """What an outside observer sees of a run's graph: node names and each topic's endpoints' nodes."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        self._rclpy = rclpy
        with RCLPY_LIFECYCLE:  # the runs go side by side (threads): one context's init at a time
            self.ctx = rclpy.context.Context()
            rclpy.init(context=self.ctx, domain_id=domain_id)
            self.node = Node("graph_probe", context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)

    def snapshot(self) -> dict[str, Any]:
        n = self.node
        def others(names):  # not the observers (this probe, the orchestrator's watcher)
            return sorted(x for x in names if x != "graph_probe" and not x.startswith("hogan_orchestrator"))

        graph = {}
        for topic, types in n.get_topic_names_and_types():
            pubs = others(i.node_name for i in n.get_publishers_info_by_topic(topic))
            subs = others(i.node_name for i in n.get_subscriptions_info_by_topic(topic))
            if pubs or subs:
                graph[topic] = (tuple(types), tuple(pubs), tuple(subs))
        return {"nodes": others(n.get_node_names()), "topics": graph}

    def settled(self, timeout_s: float = 20.0, clock_readers: frozenset[str] = frozenset()) -> dict[str, Any]:
        """The graph once every node is seen and two snapshots 0.3 s apart agree (endpoints come after nodes)."""
        end = time.monotonic() + timeout_s
        last = None
        while time.monotonic() < end:
            t = time.monotonic() + 0.3
            while time.monotonic() < t:
                self.ex.spin_once(timeout_sec=0.05)
            snap = self.snapshot()
            # endpoints are discovered after their nodes, and not all at once: the /clock readers the
            # caller knows of (lockstep: the recorder's and trajectory_virtual's) must be seen as well
            seen = set(snap["topics"].get(topics.CLOCK, ((), (), ()))[2])
            if NODES <= set(snap["nodes"]) and clock_readers <= seen and snap == last:
                return snap
            last = snap
        raise AssertionError(f"the graph did not settle in {timeout_s:.0f} s: {last}")

    def close(self) -> None:
        with RCLPY_LIFECYCLE:
            self.ex.shutdown()
            self.node.destroy_node()
            self._rclpy.try_shutdown(context=self.ctx)


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, dict[str, Any]]:
    sc = load_scenario(None)
    sc = replace(sc, duration_s=DURATION_S)
    v = next(x for x in sc.variants if x.controller["force_feedback"])
    root = tmp_path_factory.mktemp("composed")

    def one(case: str) -> dict[str, Any]:
        composition, in_proc, extra_env = CASES[case]
        seen: dict[str, Any] = {}

        def before_start(procs):
            probe = _GraphProbe(int(next(iter(procs.values())).env["ROS_DOMAIN_ID"]))
            try:
                seen["graph"] = probe.settled(clock_readers=CLOCK_READERS)
            finally:
                probe.close()
            seen["processes"] = sorted(procs)

        rec = run_variant(sc, v, root / case / "run", root / case / "bag", progress=False, composition=composition,
                          record_in_process=in_proc, before_start=before_start, extra_env=extra_env)
        return {"rec": rec, **seen}

    # side by side, each in a domain of its own (lockstep: the messages do not depend on it); cheaper
    with ThreadPoolExecutor(max_workers=len(CASES)) as pool:
        done = dict(zip(CASES, pool.map(one, CASES)))
    for case, r in done.items():
        r["bag"] = open_bag(r["rec"].bag)
        r["metrics"] = analyze_bag(r["rec"].bag, root / case / "analysis")
    return done


def _stamp(msg: Any) -> int | None:
    h = getattr(msg, "header", None)
    return None if h is None else to_ns(h.stamp)


def _comparable(topic: str, msg: Any) -> Any:
    """The message as compared: itself, but the controller state's compute_time (wall clock) set to 0."""
    if topic == topics.CONTROLLER_STATE:
        data = list(msg.data)
        data[COMPUTE_TIME] = 0.0
        return (msg.layout.dim[0].label, tuple(data))
    return msg


def _final_stats(bag: Any, topic: str) -> dict[str, Any]:
    return final_stats(bag.messages(topic))


def test_the_processes_are_what_each_case_says(runs):
    assert runs["separate"]["processes"] == ["impedance_controller", "recorder", "rig_sim", "trajectory_virtual"]
    assert runs["composed"]["processes"] == ["composed"]
    assert runs["composed_recorder_process"]["processes"] == ["composed", "recorder"]
    assert runs["separate_rclpy_executor"]["processes"] == runs["separate"]["processes"]
    assert runs["composed_rclpy_executor"]["processes"] == ["composed"]
    for case, r in runs.items():  # the rig's loop ran on the path the case asks for
        logs = r["rec"].logs
        rig_log = logs["composed" if "composed" in logs else "rig_sim"].read_text()
        stock = "lockstep waiter: {'executor': 'rclpy'" in rig_log
        assert stock == (CASES[case][2] == STOCK) and "lockstep waiter: {" in rig_log, case
        if CASES[case][0] == "separate":  # the controller a process of its own: runner.main's loop, the same path
            ctl_log = logs["impedance_controller"].read_text()
            assert ('impedance_controller: waiter {"executor": "rclpy"' in ctl_log) == stock, case
            assert "impedance_controller: waiter {" in ctl_log, case
    for case, r in runs.items():
        assert all(c == 0 for c in r["rec"].exit_codes.values()), (case, r["rec"].exit_codes)
        assert r["rec"].composition == CASES[case][0] == r["bag"].config()["graph"]["composition"]


def test_an_outside_observer_sees_the_same_graph(runs):
    ref = runs["separate"]["graph"]
    assert NODES <= set(ref["nodes"]), ref["nodes"]
    for case in OTHERS:
        got = runs[case]["graph"]
        if CASES[case][2] == STOCK:  # the time sources keep their /clock readers: the one difference
            clock_readers = set(got["topics"][topics.CLOCK][2])
            assert clock_readers == set(ref["topics"][topics.CLOCK][2]) | {"impedance_controller"}, clock_readers
            got, ref_ = _without_clock_readers(got), _without_clock_readers(ref)
        else:
            ref_ = ref
        assert got == ref_, f"{case}: the graph differs from one process per node"


def _without_clock_readers(graph: dict[str, Any]) -> dict[str, Any]:
    types, pubs, _ = graph["topics"][topics.CLOCK]
    return {**graph, "topics": {**graph["topics"], topics.CLOCK: (types, pubs, ())}}


def test_same_messages_message_by_message(runs):
    """Every recorded topic but the wall-timed stats: the same messages in the same order."""
    ref_bag = runs["separate"]["bag"]
    ref_rig = _final_stats(ref_bag, topics.RIG_STATS)
    for case in OTHERS:
        bag = runs[case]["bag"]
        rig = _final_stats(bag, topics.RIG_STATS)
        assert set(bag.topics()) == set(ref_bag.topics()), case
        exact = ref_rig["resends"] == 0 and rig["resends"] == 0  # a resend repeats a sample (wall-time dependent)
        for topic in sorted(set(ref_bag.topics()) - PERIODIC):
            a = [_comparable(topic, m) for _, m in ref_bag.messages(topic)]
            b = [_comparable(topic, m) for _, m in bag.messages(topic)]
            assert a, f"{topic}: no messages"
            if exact:
                assert len(a) == len(b), f"{case} {topic}: {len(b)} messages, separate {len(a)}"
                bad = [i for i, (x, y) in enumerate(zip(a, b)) if x != y]
                assert not bad, f"{case} {topic}: {len(bad)} messages differ, first at #{bad[0]}"
            elif _stamp(next(ref_bag.messages(topic))[1]) is not None:
                # resends (a slow wall-clock moment) repeat a sample: per sample, the first message of each
                # stamp, and every repeat equal to it (unstamped /rig/joystick_clipped: exact case only)
                for msgs in (a, b):
                    firsts: dict[int, Any] = {}
                    for m in msgs:
                        assert firsts.setdefault(_stamp(m), m) == m, f"{case} {topic}: a repeat differs"
                fa = {_stamp(m): m for m in reversed(a)}
                fb = {_stamp(m): m for m in reversed(b)}
                assert fa == fb, f"{case} {topic}: the samples' messages differ"
        n = len(list(bag.messages(topics.TORQUE_CMD)))
        assert n == math.ceil(DURATION_S / 0.009 - 1e-9) == rig["cycles"], (case, n, rig)


def test_same_final_counters(runs):
    """The nodes' final stats: the same counts (the wall-time fields aside)."""
    # "published" counts a resend's messages too: compared below, where a resend explains a difference
    wall = {"resends", "commands_late", "compute_time_s", "compute_time", "published"}
    for topic in (topics.RIG_STATS, topics.CONTROLLER_STATS, topics.TRAJECTORY_STATS):
        ref = _final_stats(runs["separate"]["bag"], topic)
        for case in OTHERS:
            got = _final_stats(runs[case]["bag"], topic)
            strip = lambda d: {k: v for k, v in d.items() if k not in wall and not k.startswith("compute")}  # noqa: E731
            assert strip(got) == strip(ref), f"{case} {topic}"
            if "published" in ref:
                assert got["published"] == ref["published"] or ref.get("resends") or got.get("resends")


def test_same_metrics(runs):
    drop = {"bag", "figure"}
    ref = {k: v for k, v in runs["separate"]["metrics"].items() if k not in drop}
    assert ref["n_contacts"] >= 1, "2 s of the test task include the first contact"
    for case in OTHERS:
        got = {k: v for k, v in runs[case]["metrics"].items() if k not in drop}
        assert json.dumps(got, sort_keys=True) == json.dumps(ref, sort_keys=True), case


# ---- the process ------------------------------------------------------------------------------------


def _params(tmp: Path, **rig: Any) -> Path:
    import yaml

    p = tmp / "params.yaml"
    p.write_text(yaml.safe_dump({
        "rig_sim": {"ros__parameters": {"autostart": True, "exit_when_done": True, "use_sim_time": False, **rig}},
        "trajectory_virtual": {"ros__parameters": {"use_sim_time": True}},
        "impedance_controller": {"ros__parameters": {"use_sim_time": True}},
    }))
    return p


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_while_stepping_stops_cleanly_with_every_stats_line(sig, tmp_path, child_env):
    """duration_s 0 (run forever): SIGINT or SIGTERM mid-run, exit 0, each node's stats line, the bag finished."""
    bag = tmp_path / "bag"
    argv = [str(VENV_BIN / "hogan-composed"), "--record", str(bag), "--ros-args", "--params-file",
            str(_params(tmp_path, duration_s=0.0))]
    p = NodeProcess("composed", argv, tmp_path / "composed.log", child_env)
    p.start()
    try:
        end = time.monotonic() + 60.0
        while "start: lockstep" not in p.log_path.read_text(errors="replace"):
            assert p.alive(), p.tail(30)
            assert time.monotonic() < end, "never started:\n" + p.tail(30)
            time.sleep(0.05)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.5:  # some cycles
            time.sleep(0.05)
        p.proc.send_signal(sig)
        rc = p.proc.wait(20.0)
    finally:
        code = p.stop()
    log = p.log_path.read_text(errors="replace")
    assert rc == 0 == code, log[-3000:]
    stats = {n: json_line(log, f"{n}: stats") for n in sorted(NODES)}
    assert stats["rig_sim"]["cycles"] > 5, stats["rig_sim"]
    assert stats["impedance_controller"]["cycles"] >= stats["rig_sim"]["cycles"] - 1
    assert "Traceback" not in log, log[-3000:]
    recorded = open_bag(bag).counts()
    # Nothing counted as sent is missing from the bag. The SIGINT lands in whichever callback runs (one
    # thread runs them all, all the time): one message may be out but not yet counted (runner's policy:
    # KeyboardInterrupt where the signal finds the thread).
    for node, topic in (("impedance_controller", topics.TORQUE_CMD), ("rig_sim", topics.JOINT_POTS)):
        sent = stats[node]["published"][topic]
        assert 0 <= recorded[topic] - sent <= 1, (topic, recorded[topic], sent)


@pytest.mark.parametrize("args, says", [
    (["--nodes", "rig_sim,nope"], "bad arguments: --nodes"),
    (["--nodes", "trajectory_virtual"], "rig_sim missing"),
    (["--bogus"], "bad arguments: unrecognized arguments: --bogus"),
    (["--record-topics", "/clock"], "need --record BAG"),
    (["--ros-args", "-p", "duration_s:=-1.0"], "bad parameters: rig_sim:"),
    (["--ros-args", "--params-file", "{nofile}"], "bad arguments"),
])
def test_bad_arguments_one_line_exit_2(args, says, tmp_path, child_env):
    subst = {"{nofile}": str(tmp_path / "missing.yaml")}
    args = [subst.get(a, a) for a in args]
    p = subprocess.run([str(VENV_BIN / "hogan-composed"), *args], env=child_env, capture_output=True, text=True,
                       timeout=60)
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("hogan-composed:")]
    assert p.returncode == 2, (p.returncode, p.stderr[-2000:])
    assert len(lines) == 1 and says in lines[0], p.stderr[-2000:]
    assert "Traceback" not in p.stderr and ": stats {" not in p.stderr, p.stderr[-2000:]


def test_help_lists_the_options_without_ros(child_env):
    p = subprocess.run([str(VENV_BIN / "hogan-composed"), "--help"], env=child_env, capture_output=True, text=True,
                       timeout=30)
    assert p.returncode == 0, p.stderr
    for opt in ("--nodes", "--record", "--record-topics", "--record-ready-file", "--ros-args"):
        assert opt in p.stdout, p.stdout


def test_foreign_controller_beside_the_composed_graph(tmp_path, monkeypatch):
    """controller_executable (another controller) with composition composed: the rig and trajectory_virtual
    in one process, the foreign controller and the recorder (which must outlive it) processes of their own; every sample
    answered and recorded."""
    from helpers import REPO

    from hogan_lab.running.scenario import parse_scenario

    monkeypatch.chdir(REPO)
    sc = parse_scenario({
        "name": "foreign_composed", "mode": "lockstep", "duration_s": 1.0, "composition": "composed",
        "controller_executable": "examples/jt_controller.py",
        "variants": [{"name": "jt", "controller": {"K_npm": 200.0, "B_nspm": 10.0}}],
    }, "test_composed")
    rec = run_variant(sc, sc.variants[0], tmp_path / "run", tmp_path / "bag", progress=False)
    assert rec.exit_codes == {"composed": 0, "jt_controller": 0, "recorder": 0}, rec.exit_codes
    rig = json_line(rec.logs["rig_sim"].read_text(), "rig_sim: stats")
    ctrl = json_line(rec.logs["jt_controller"].read_text(), "jt_controller: stats")
    assert rig["commands_received"] == rig["cycles"] == ctrl["answered"] == 112, (rig, ctrl)  # ceil(1 s / 9 ms)
    counts = open_bag(rec.bag).counts()
    assert counts[topics.TORQUE_CMD] == 112 and counts[topics.JOINT_POTS] == 112 + rig["resends"], counts
    assert topics.CONTROLLER_STATE not in counts, counts


def test_scenario_key_composition_checked():
    from hogan_lab.running.scenario import ScenarioError, parse_scenario

    base = {"name": "c", "mode": "lockstep", "duration_s": 1.0, "variants": [{"name": "v"}]}
    assert parse_scenario(base).composition is None  # the tool's default
    assert parse_scenario({**base, "composition": "composed"}).composition == "composed"
    assert parse_scenario({**base, "composition": "separate"}).composition == "separate"
    with pytest.raises(ScenarioError, match="composition: expected one of"):
        parse_scenario({**base, "composition": "together"})
    assert parse_scenario({**base, "mode": "realtime", "composition": "composed"}).composition == "composed"


class _StuckNode:
    """A node whose readers never acknowledge: its flush waits its whole timeout (on the fake clock)."""

    def __init__(self, clock: list[float]) -> None:
        self.clock, self.given = clock, []

    def flush_at_exit(self, timeout_s: float) -> None:
        self.given.append(timeout_s)
        self.clock[0] += timeout_s

    def stats(self) -> dict[str, Any]:
        return {}


@pytest.mark.parametrize("terminating", [True, False], ids=["SIGTERM", "SIGINT"])
def test_exit_flushes_drain_and_close_share_one_deadline(terminating, capsys):
    """Three nodes whose flushes each wait their whole timeout, then the drain and the bag's close: all
    inside the kernel backstop after SIGTERM, inside half the orchestrator's stop timeout after SIGINT."""
    from rig_bus.runner import TERM_EXIT_S

    from hogan_lab.bags.recorder import DRAIN_MAX_S
    from hogan_lab.running.composed import CLOSE_RESERVE_S, TERM_DRAIN_S, _flush_nodes, exit_budget
    from hogan_lab.running.process import STOP_TIMEOUT_S

    t0 = 1000.0
    clock = [t0]
    flush_end, drain_end = exit_budget(terminating, True, t0, TERM_EXIT_S - 0.05 if terminating else None)
    nodes = {n: _StuckNode(clock) for n in ("rig_sim", "trajectory_virtual", "impedance_controller")}
    _flush_nodes(nodes, flush_end, lambda: True, clock=lambda: clock[0])
    assert [len(nd.given) for nd in nodes.values()] == [1, 1, 1]
    assert nodes["rig_sim"].given[0] == flush_end - t0 > 0.5  # the first flush may take all of the flushes' time
    assert clock[0] == flush_end  # the others got what was left (nothing): stats out, no wait
    assert drain_end - flush_end == (TERM_DRAIN_S if terminating else DRAIN_MAX_S)
    total = drain_end + CLOSE_RESERVE_S - t0
    if terminating:
        assert total == pytest.approx(TERM_EXIT_S - 0.05)
    else:
        assert total <= 0.5 * STOP_TIMEOUT_S + 1e-9
    assert capsys.readouterr().err.count(": stats {}") == 3
    # no recorder: the flushes get the drain's share too; a backstop already past: nothing, but no negative time
    assert exit_budget(terminating, False, t0)[0] == exit_budget(terminating, False, t0)[1]
    assert exit_budget(True, True, t0, 0.1) == (t0, t0)


def test_recorder_that_fails_to_start_leaves_its_bag_closed(monkeypatch, tmp_path):
    import argparse
    from types import SimpleNamespace

    from hogan_lab.running import composed

    made = []

    class _Writer:
        def __init__(self, *a: Any, **k: Any) -> None:
            self.closed = False
            made.append(self)

        def close(self) -> None:
            self.closed = True

    def _refuse(*a: Any, **k: Any) -> None:
        raise RuntimeError("no node today")

    monkeypatch.setattr(composed, "BagWriter", _Writer)  # the names composed imported at module level
    monkeypatch.setattr(composed, "Recorder", _refuse)
    args = argparse.Namespace(record=str(tmp_path / "bag"), record_topics=["/clock"], record_ready_file=None)
    rig = SimpleNamespace(lockstep=True, cfg=SimpleNamespace(markers=False))
    with pytest.raises(RuntimeError, match="no node today"):
        composed._start_recorder(args, {}, rig, None, list(composed.NODE_ORDER))
    assert len(made) == 1 and made[0].closed
