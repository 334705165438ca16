"""Faults: the graph fails safe, loses no recorded data and says what happened.

1. every parameter of every node set to a bad value over the parameter service: refused with a
   reason, the old value kept (in-process nodes, one service call per value);
2. a params file that is not YAML, an unknown parameter (file or -p) and a bad value at start-up:
   each node exits with code 2 and a one-line message naming the problem;
3. each process of a run SIGKILLed mid-run, in turn (hogan-run's main, in-process): the others go to
   their safe state within 3 cycles (zero torque at the D/A), the orchestrator names the dead node
   and exits 1, and the bag up to the kill opens and reads (recorder killed: after
   `hogan-record --recover`, which the error message names);
4. SIGINT to a real `hogan-run` process: every node stops cleanly, the bag is finished and holds
   every message each node says it published;
5. two `hogan-run` at once (different impedances): each bag is bit for bit the embedded path of its
   own configuration (any crosstalk would add samples or change torques);
6. the singular configuration (links parallel) reached on purpose: every published torque finite and
   within the D/A range, M_actual bounded by the damped inverse, and the controller's `singular`
   flag set exactly on the samples where sigma_min(J) < singular_sigma_m.

Timing in 3: lockstep with lockstep.timeout_s = 0.05 s, so that a missed command costs 0.05 s of
wall time; sample indices (stamps / 9 ms) are simulated time, so "within 3 cycles" is exact.
"""
from __future__ import annotations

import functools
import json
import math
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from rig_bus.stamp import parse_sample_label, to_ns

pytestmark = pytest.mark.graph

rclpy = pytest.importorskip("rclpy")
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from helpers import T_NS, VENV_BIN, json_line, spin_until  # noqa: E402
from hogan_lab.running import orchestrator as orch  # noqa: E402
from hogan_lab.running.process import NodeProcess  # noqa: E402
from hogan_lab.bags.bagio import open_bag  # noqa: E402
from hogan_lab.stability.inprocess import configs, run_embedded  # noqa: E402
from hogan_lab.bags.format import BagError  # noqa: E402
from hogan_lab.running.scenario import parse_scenario  # noqa: E402
from impedance_controller.arm_model import jacobian_sigma_min  # noqa: E402

DA_LIMIT_NM = 8.5  # the D/A range (rig_sim dac.full_scale_nm) and the controller's clip
QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1000)
FAST_MISS = {"lockstep": {"timeout_s": 0.05, "resend_s": 0.02}}  # a missed command costs 0.05 s wall


def last_stats(bag, topic: str) -> dict:
    msgs = list(bag.messages(topic))
    assert msgs, f"no {topic} in the bag"
    return json.loads(msgs[-1][1].data)


def sample_k(stamp_ns: np.ndarray) -> np.ndarray:
    assert np.all(stamp_ns % T_NS == 0), "a stamp off the 9 ms grid"
    return stamp_ns // T_NS


def short_scenario(name: str, duration_s: float, variant: dict, rig: dict | None = None) -> dict:
    return {"name": name, "mode": "lockstep", "duration_s": duration_s, "rig": rig or {}, "variants": [variant]}


# ---- 1. bad parameter values over the parameter service -----------------------------------------------
def _bad_values(name: str, value, desc) -> list:
    """Values that must be refused: the wrong type always, then out-of-range / NaN / wrong length."""
    bad: list = []
    if isinstance(value, bool):
        bad.append("yes")
    elif isinstance(value, int):
        bad.append("many")
        if desc.integer_range:
            bad.append(desc.integer_range[0].to_value + 1)
            bad.append(desc.integer_range[0].from_value - 1)
    elif isinstance(value, float):
        bad += ["fast", math.nan]
        if desc.floating_point_range:
            r = desc.floating_point_range[0]
            # beyond rclpy's relative tolerance at the edges (1e-6: the edge itself is accepted)
            bad += [r.to_value + 0.01 * abs(r.to_value) + 1.0, r.from_value - 0.01 * abs(r.from_value) - 1.0]
    elif isinstance(value, str):
        bad.append(1.5)
        if name in ("mode", "profile"):
            bad.append("no_such_" + name)
    elif isinstance(value, (list, tuple)) or hasattr(value, "tolist"):
        bad += ["a matrix", [math.nan] * len(value), [1.0] * (len(value) + 1)]
    return bad


def _set_one(client_node, ex, node_name: str, name: str, value):
    from rcl_interfaces.srv import SetParameters

    cli = client_node.create_client(SetParameters, f"/{node_name}/set_parameters")
    try:
        spin_until(ex, cli.service_is_ready, 15.0, f"/{node_name}/set_parameters")
        fut = cli.call_async(SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()]))
        spin_until(ex, fut.done, 10.0, f"the answer to {name}={value!r}")
        return fut.result().results[0]
    finally:
        client_node.destroy_client(cli)


def test_every_bad_parameter_value_refused_with_a_reason_old_value_kept(inproc_ros):
    from impedance_controller.node import ImpedanceControllerNode
    from rig_sim.node import RigNode
    from trajectory_virtual.node import TrajectoryVirtualNode

    nodes = [ImpedanceControllerNode(context=inproc_ros), TrajectoryVirtualNode(context=inproc_ros),
             RigNode(context=inproc_ros)]
    client = Node("param_vandal", context=inproc_ros)
    ex = SingleThreadedExecutor(context=inproc_ros)
    for n in (*nodes, client):
        ex.add_node(n)
    tried = {}
    try:
        for node in nodes:
            names = [n for n in node._parameters if n != "use_sim_time"]
            assert len(names) >= 14, (node.get_name(), names)
            tried[node.get_name()] = 0
            for name in names:
                old = node.get_parameter(name).value
                old = list(old) if hasattr(old, "tolist") else old
                desc = node.describe_parameter(name)
                for bad in _bad_values(name, old, desc):
                    r = _set_one(client, ex, node.get_name(), name, bad)
                    assert not r.successful, f"{node.get_name()}: {name}={bad!r} accepted"
                    assert r.reason.strip(), f"{node.get_name()}: {name}={bad!r} refused without a reason"
                    now = node.get_parameter(name).value
                    now = list(now) if hasattr(now, "tolist") else now
                    assert now == old or (isinstance(old, float) and math.isnan(old) and math.isnan(now)), \
                        f"{node.get_name()}: {name} changed from {old!r} to {now!r} by a refused set"
                    tried[node.get_name()] += 1
        # and the reasons say what is wrong, for the nodes' own checks (beyond rclpy's type/range)
        ctl = nodes[0].get_name()
        r = _set_one(client, ex, ctl, "K", [1.0, 2.0, 3.0])
        assert "K" in r.reason, r.reason
        r = _set_one(client, ex, ctl, "mode", "fast")
        assert "mode" in r.reason, r.reason
        r = _set_one(client, ex, "trajectory_virtual", "profile", "spiral")
        assert "profile" in r.reason, r.reason
        r = _set_one(client, ex, "rig_sim", "physics.substeps", 72)  # a good value, but fixed for a run
        assert not r.successful and "fixed for a run" in r.reason, r.reason
    finally:
        ex.shutdown()
        for n in (*nodes, client):
            n.destroy_node()
    # every node had every parameter tried at least once (wrong type), most several times
    assert tried["impedance_controller"] >= 3 * 16 and tried["trajectory_virtual"] >= 2 * 14, tried
    assert tried["rig_sim"] >= 2 * 50, tried


# ---- 2. bad start-up configuration ---------------------------------------------------------------------
def test_bad_startup_configuration_exits_nonzero_with_a_clear_message(tmp_path, child_env):
    not_yaml = tmp_path / "not_yaml.yaml"
    not_yaml.write_text("impedance_controller:\n  ros__parameters:\n    K: [1.0, 2.0\n")
    cases = {}
    bad_value = {"impedance_controller": ("K", [1.0, 2.0, 3.0], "K"),
                 "trajectory_virtual": ("circle.radius_m", -0.1, "circle.radius_m"),
                 "rig_sim": ("timing.cycle_s", -0.009, "timing.cycle_s")}
    for node, (pname, pval, word) in bad_value.items():
        unknown_file = tmp_path / f"{node}_unknown.yaml"
        unknown_file.write_text(yaml.safe_dump({node: {"ros__parameters": {"stifness": 65.0}}}))
        bad_file = tmp_path / f"{node}_bad.yaml"
        bad_file.write_text(yaml.safe_dump({node: {"ros__parameters": {pname: pval}}}))
        cases[(node, "not yaml")] = (["--params-file", str(not_yaml)], "params file")
        cases[(node, "unknown in file")] = (["--params-file", str(unknown_file)], "stifness")
        cases[(node, "unknown -p")] = (["-p", "duraton_s:=5.0"], "duraton_s")
        cases[(node, "bad value")] = (["--params-file", str(bad_file)], word)
    procs = {key: subprocess.Popen([str(VENV_BIN / key[0]), "--ros-args", *args], env=child_env,
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for key, (args, _) in cases.items()}
    failures = []
    try:
        for key, p in procs.items():
            try:
                out, err = p.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                p.kill()
                out, err = p.communicate()
                failures.append(f"{key}: still running after 60 s (the bad value was ignored)")
                continue
            word = cases[key][1]
            msg = [ln for ln in err.splitlines() if ln.startswith(f"{key[0]}: bad")]
            if p.returncode != 2 or not msg or word not in msg[-1] or "Traceback" in err:
                failures.append(f"{key}: exit {p.returncode}, stderr:\n{err[-800:]}")
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    assert not failures, "\n".join(failures)


# ---- 3. SIGKILL of each process mid-run ----------------------------------------------------------------
_REAL_RUN_VARIANT = orch.run_variant
KILL_AFTER_K = 40  # the kill comes once the probe has seen sample 40 (0.36 s simulated)
RUN_ON_K = 12  # samples the rig must step after the kill before the orchestrator may notice it
KILL_RUN_S = 60.0  # simulated s of the kill runs: they end at the kill, long before this
FLUSH_WAIT_S = 0.6  # recorder case: > 2 x its 0.25 s flush period, so that sample KILL_AFTER_K is on disk


class _Probe:
    """An rclpy node in the run's domain: the D/A effort and the torques, by sample."""

    def __init__(self, domain_id: int):
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = Node("fault_probe", context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.k_max = -1
        self.torque_times: list[float] = []
        self.sub = self.node.create_subscription(JointState, "/rig/truth/joints", self._on_truth, QOS)
        self.node.create_subscription(Float64MultiArray, "/rig/torque_cmd",
                                      lambda m: self.torque_times.append(time.monotonic()), QOS)

    def _on_truth(self, m: JointState) -> None:
        self.k_max = max(self.k_max, (to_ns(m.header.stamp)) // T_NS)

    def spin_for(self, s: float) -> None:
        end = time.monotonic() + s
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


@pytest.mark.parametrize("victim", ["impedance_controller", "trajectory_virtual", "rig_sim", "recorder"])
def test_sigkill_mid_run_safe_state_named_failure_and_readable_bag(victim, tmp_path, monkeypatch, capsys):
    seen: dict[str, NodeProcess] = {}
    obs: dict = {}

    def connect_probe(procs):
        # Before the rig starts: a lockstep run can be over before a late probe is discovered.
        probe = _Probe(int(procs["rig_sim"].env["ROS_DOMAIN_ID"]))
        obs["probe"] = probe
        end = time.monotonic() + 30.0
        while probe.sub.get_publisher_count() == 0 and time.monotonic() < end:
            probe.ex.spin_once(timeout_sec=0.05)

    def kill_mid_run(procs):
        seen.update(procs)
        probe = obs.pop("probe")
        try:
            spin_until(probe.ex, lambda: probe.k_max >= KILL_AFTER_K, 60.0, f"sample {KILL_AFTER_K}")
            obs["k_seen"] = probe.k_max
            if victim == "recorder":
                probe.spin_for(FLUSH_WAIT_S)
            procs[victim].proc.send_signal(signal.SIGKILL)
            procs[victim].proc.wait(10.0)
            t_kill = time.monotonic()
            probe.spin_for(0.5)  # the probe may lag the rig (loaded machine): take its backlog first
            k_kill = probe.k_max
            if victim == "rig_sim":
                probe.spin_for(0.3)  # what was on the wire at the kill arrives
                t_quiet = time.monotonic()
                probe.spin_for(1.0)  # 110 cycles of 9 ms: a command without a sample would show
                obs["torques_after_kill"] = sum(t > t_quiet for t in probe.torque_times)
                obs["torques_before_quiet"] = sum(t_kill < t <= t_quiet for t in probe.torque_times)
            else:
                spin_until(probe.ex, lambda: probe.k_max >= k_kill + RUN_ON_K, 30.0,
                           f"{RUN_ON_K} samples after the kill")
            obs["alive"] = {n: p.alive() for n, p in procs.items() if n != victim}
        finally:
            probe.close()

    monkeypatch.setattr(orch, "run_variant", functools.partial(_REAL_RUN_VARIANT, on_started=kill_mid_run,
                                                                before_start=connect_probe))
    sc_file = tmp_path / "kill.yaml"
    # FAST_MISS makes a missed command cheap for the cases that provoke misses; the recorder case asserts
    # that the control loop never misses, which holds under load only with the rig's own give-up time
    # (a dead reliable reader stretches a lockstep cycle to ~40 ms until DDS notices it, 20 s; a busy
    # machine adds to that, past FAST_MISS's 0.05 s).
    rig_cfg = {} if victim == "recorder" else FAST_MISS
    # 60 s simulated, far beyond the kill (the run ends with it): at today's 4-10x real time a 5 s run
    # was over before sample k_kill + RUN_ON_K now and then (the probe waits 1.1 s around the kill)
    sc_file.write_text(json.dumps(short_scenario("kill_test", KILL_RUN_S, {"name": "ff"}, rig_cfg)))
    out, bags = tmp_path / "out", tmp_path / "bags"
    code = orch.main([str(sc_file), "--out", str(out), "--bags", str(bags), "--quiet"])
    err = capsys.readouterr().err
    # the orchestrator: non-zero, names the dead node and how it died; nothing left running
    assert code == 1, err
    assert f"{victim} killed by signal 9" in err, err
    assert not [n for n, p in seen.items() if p.alive()], "a process outlived the failed run"
    assert all(obs["alive"].values()), f"another node died of the kill: {obs['alive']}"
    logs = out / "kill_test" / "ff" / "logs"
    (bag_dir,) = list(bags.iterdir())
    if victim == "recorder":
        assert f"hogan-record --recover {bag_dir}" in err, err  # the message says how to get the data
        with pytest.raises(BagError, match="hogan-record --recover"):
            open_bag(bag_dir)
        r = subprocess.run([str(VENV_BIN / "hogan-record"), "--recover", str(bag_dir)], capture_output=True,
                           text=True, timeout=60, env={**os.environ, "ROS_DOMAIN_ID": "0"})
        assert r.returncode == 0 and "recovered" in r.stdout, (r.returncode, r.stdout, r.stderr)
    bag = open_bag(bag_dir)
    counts = bag.counts()
    pots_k = sample_k(bag.to_arrays("/rig/joint_pots")["stamp_ns"])
    # the bag up to the kill reads, and has every sample from the start, no gap
    np.testing.assert_array_equal(np.unique(pots_k), np.arange(pots_k.max() + 1))
    assert pots_k.max() >= (obs["k_seen"] if victim == "recorder" else KILL_AFTER_K), (pots_k.max(), obs)
    rig_log = (logs / "rig_sim.log").read_text()
    truth = bag.to_arrays("/rig/truth/joints")
    effort = dict(zip(sample_k(truth["stamp_ns"]).tolist(), map(tuple, truth["effort"])))
    assert all(np.all(np.isfinite(e)) and np.all(np.abs(e) <= DA_LIMIT_NM) for e in effort.values())

    if victim == "impedance_controller":
        rig = json_line(rig_log, "rig_sim: stats")
        # the last sample the controller answered before it died (the commands name their samples; on a
        # busy machine an answer can miss the rig's short FAST_MISS give-up before the kill, so not a count)
        named = [parse_sample_label(m.layout.dim[0].label) for _t, m in bag.messages("/rig/torque_cmd")]
        n_cmd = int(sample_k(np.array(named, dtype=np.int64)).max()) + 1
        assert n_cmd >= KILL_AFTER_K and rig["watchdog_trips"] >= 1, rig
        assert "watchdog: no torque command for 3 cycles" in rig_log
        # misses of samples n_cmd, n_cmd + 1, n_cmd + 2 -> zero at the D/A from sample n_cmd + 3 on
        after = [k for k in effort if k >= n_cmd + 3]
        assert len(after) >= RUN_ON_K - 4, (len(after), n_cmd, max(effort))
        assert all(effort[k] == (0.0, 0.0) for k in after), [(k, effort[k]) for k in after if effort[k] != (0, 0)]
        assert any(v != 0.0 for v in effort[n_cmd])  # it was acting until the kill
    elif victim == "trajectory_virtual":
        st = bag.to_arrays("/impedance_controller/state")["columns"]
        k_ctl = int(round(st["stamp"][st["stale"] == 0.0].max() / (T_NS * 1e-9)))  # last controlled sample
        after = [k for k in effort if k >= k_ctl + 4]  # 3 samples without x0, then zero
        assert len(after) >= RUN_ON_K - 4, (len(after), k_ctl, max(effort))
        assert all(effort[k] == (0.0, 0.0) for k in after), [(k, effort[k]) for k in after if effort[k] != (0, 0)]
        ctl = last_stats(bag, "/impedance_controller/stats")
        assert ctl["stale"] is True and ctl["zero_torque_stale"] >= len(after) - 3, ctl  # reported
        assert "inputs stale" in (logs / "impedance_controller.log").read_text()
    elif victim == "rig_sim":
        assert obs["torques_after_kill"] == 0, obs  # the controller commands nothing without samples
        assert counts["/rig/torque_cmd"] >= KILL_AFTER_K
    else:  # recorder: the control loop never noticed (no watchdog trip, no miss)
        rig = json_line(rig_log, "rig_sim: stats")
        assert rig["watchdog_trips"] == 0 and rig["commands_missed"] == 0, rig



# ---- 4. SIGINT to the orchestrator -----------------------------------------------------------------------
def _leftovers(marker: str) -> list[str]:
    """Processes whose command line mentions `marker` (a run's private folder)."""
    found = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if marker in cmd and d.name != str(os.getpid()):
                found.append(f"{d.name}: {cmd[:200]}")
    return found


def test_sigint_to_the_orchestrator_stops_every_node_and_loses_nothing(tmp_path, child_env):
    sc_file = tmp_path / "long.yaml"
    sc_file.write_text(json.dumps(short_scenario("sigint_test", 120.0, {"name": "ff"})))
    out, bags = tmp_path / "out", tmp_path / "bags"
    p = subprocess.Popen([str(VENV_BIN / "hogan-run"), str(sc_file), "--out", str(out), "--bags", str(bags),
                          "--quiet"], env=child_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # mid-run: the recorder has put 1 MB on disk (about 2 s simulated) - not a discovery wait
        end = time.monotonic() + 90
        while not any(f.stat().st_size > 1_000_000 for f in bags.glob("*/*.mcap")):
            assert p.poll() is None, p.communicate()
            assert time.monotonic() < end, "the run never got going"
            time.sleep(0.1)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 130 and "interrupted; every node was stopped" in err, (p.returncode, err)
    assert "Traceback" not in err, err
    assert not _leftovers(str(tmp_path)), _leftovers(str(tmp_path))
    (bag_dir,) = list(bags.iterdir())
    bag = open_bag(bag_dir)  # finished: footer and metadata.yaml
    counts = bag.counts()
    logs = out / "sigint_test" / "ff" / "logs"
    rig = json_line((logs / "rig_sim.log").read_text(), "rig_sim: stats")
    ctl = json_line((logs / "impedance_controller.log").read_text(), "impedance_controller: stats")
    trj = last_stats(bag, "/trajectory_virtual/stats")
    assert "total" in (logs / "recorder.log").read_text()  # the recorder printed its summary: clean exit
    # nothing lost: every message each node says it published is in the bag
    # rig_sim counts a message after publishing it: a SIGINT between the two leaves one message in
    # the bag that its counter misses (seen once in ~10 runs). Lost would be fewer in the bag.
    extra = {t: counts.get(t, 0) - n for t, n in rig["published"].items() if counts.get(t, 0) != n}
    assert len(extra) <= 1 and all(d == 1 for d in extra.values()), extra
    lost = {}
    lost.update({t: (n, counts.get(t, 0)) for t, n in ctl["published"].items() if counts.get(t, 0) != n})
    if counts.get("/virtual_position", 0) != trj["x0_published"]:
        lost["/virtual_position"] = (trj["x0_published"], counts.get("/virtual_position", 0))
    assert not lost, f"topic: (published, in the bag): {lost}"
    assert rig["published"]["/rig/joint_pots"] > 100  # it was a run, not an empty start
    assert last_stats(bag, "/rig_sim/stats")["published"] == rig["published"]  # the final stats made it too


# ---- 5. two experiments at once ---------------------------------------------------------------------------
RUNS = {"a": {"name": "stiff", "controller": {"K": [120.0, 0.0, 0.0, 120.0], "force_feedback": True}},
        "b": {"name": "soft", "controller": {"K": [40.0, 0.0, 0.0, 40.0], "force_feedback": False}}}
TWO_S = 1.0  # simulated s each


def test_two_experiments_at_once_do_not_see_each_other(tmp_path, child_env):
    procs, scen = {}, {}
    for key, variant in RUNS.items():
        raw = short_scenario(f"two_{key}", TWO_S, variant)
        scen[key] = parse_scenario(raw)
        (tmp_path / f"{key}.yaml").write_text(json.dumps(raw))
    for key in RUNS:
        procs[key] = subprocess.Popen(
            [str(VENV_BIN / "hogan-run"), str(tmp_path / f"{key}.yaml"), "--out", str(tmp_path / key / "out"),
             "--bags", str(tmp_path / key / "bags"), "--quiet"],
            env=child_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    overlap = False
    try:
        end = time.monotonic() + 180
        while any(p.poll() is None for p in procs.values()):
            # both recording at the same moment: both bags exist while both orchestrators run
            if all(p.poll() is None for p in procs.values()) and \
                    all(list((tmp_path / k / "bags").glob("*/*.mcap")) for k in RUNS):
                overlap = True
            assert time.monotonic() < end, "the two runs did not finish"
            time.sleep(0.05)
        outs = {k: p.communicate() for k, p in procs.items()}
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.communicate()
    for k, p in procs.items():
        assert p.returncode == 0, (k, outs[k])
    assert overlap, "the runs did not overlap in time"
    from hogan_lab.analysis.analyze import load_run

    torques = {}
    for key in RUNS:
        v = scen[key].variants[0]
        (bag_dir,) = list((tmp_path / key / "bags").iterdir())
        bag = open_bag(bag_dir)
        # one publisher per topic in each bag: the other run's nodes were never matched
        for topic in ("/rig/joint_pots", "/rig/torque_cmd", "/virtual_position", "/clock"):
            offers = yaml.safe_load(bag.channel_metadata(topic)["offered_qos_profiles"])
            assert len(offers) == 1, (key, topic, offers)
        assert bag.config()["controller"]["K"] == RUNS[key]["controller"]["K"]
        ros = load_run(bag_dir).run
        rig_cfg, ctrl_cfg, profile = configs(v.rig, v.controller, v.trajectory)
        emb = run_embedded(rig_cfg, ctrl_cfg, profile, TWO_S)
        assert ros.t.size == emb.t.size == math.ceil(TWO_S * 1e9 / T_NS), (key, ros.t.size, emb.t.size)
        np.testing.assert_array_equal(ros.torque, emb.torque, err_msg=f"run {key}: torques differ from its config")
        np.testing.assert_array_equal(ros.x0, emb.x0)
        torques[key] = ros.torque
    assert np.max(np.abs(torques["a"] - torques["b"])) > 0.01  # the two configurations do differ


# ---- 6. the singular configuration --------------------------------------------------------------------------
SINGULAR = {"name": "stretched", "description": "x0 10 cm beyond reach: the arm stretches to links parallel",
            "rig": {"arm": {"elbow_min_rad": 0.005}, "barrier": {"enabled": False}, "initial": {"tip_m": [0.0, 0.55]}},
            "trajectory": {"profile": "fixed", "fixed": {"point_m": [0.0, 0.65]}}}
SINGULAR_S = 0.6  # simulated s: the arm is stretched (elbow < 0.02 rad) from about 0.2 s


def test_singular_configuration_bounded_torque_and_flagged(tmp_path):
    sc = parse_scenario(short_scenario("singular", SINGULAR_S, SINGULAR))
    v = sc.variants[0]
    rec = orch.run_variant(sc, v, tmp_path / "run", tmp_path / "bag", progress=False)
    assert all(c == 0 for c in rec.exit_codes.values()), rec.exit_codes
    bag = open_bag(rec.bag)
    pots = bag.to_arrays("/rig/joint_pots")
    q_by_k = {}
    for k, q in zip(sample_k(pots["stamp_ns"]).tolist(), pots["position"]):
        q_by_k.setdefault(k, q)
    st = bag.to_arrays("/impedance_controller/state")["columns"]
    tau = bag.to_arrays("/rig/torque_cmd")["data"]
    _, ctrl, _ = configs(v.rig, v.controller, v.trajectory)
    m, eps = ctrl.model, ctrl.model.singular_sigma_m
    ks = np.round(st["stamp"] / (T_NS * 1e-9)).astype(int)
    assert len(ks) == len(q_by_k) == len(tau) and np.all(st["stale"] == 0.0)
    smin = np.array([jacobian_sigma_min(m.l1_m, m.l2_m, math.sin(q_by_k[k][1] - q_by_k[k][0])) for k in ks])
    # reached on purpose, and held: several samples in the band, some deep in it (10x below eps)
    assert (smin < eps).sum() >= 5 and smin.min() < eps / 10, smin.min()
    # the controller flags exactly those samples
    np.testing.assert_array_equal(st["singular"] == 1.0, smin < eps)
    # torques: finite and inside the D/A range on every sample
    assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= DA_LIMIT_NM)
    # M_actual stays bounded: with the damped inverse ||J#|| <= 1 / eps, so ||Ma|| <= lambda_max(I) / eps^2
    ma = np.stack([st["ma11"], st["ma12"], st["ma21"], st["ma22"]], axis=1).reshape(-1, 2, 2)
    lam = np.array([np.linalg.eigvalsh(m.inertia(q_by_k[k])).max() for k in ks])
    assert np.all(np.isfinite(ma)) and np.all(np.linalg.norm(ma, 2, axis=(1, 2)) <= lam / eps**2 * (1 + 1e-9))
    # without the damping M_actual = (J I^-1 J^t)^-1 would exceed that bound at the deepest sample
    kd = ks[int(np.argmin(smin))]
    J = m.jacobian(q_by_k[kd])
    undamped = np.linalg.inv(J @ np.linalg.inv(m.inertia(q_by_k[kd])) @ J.T)
    assert np.linalg.norm(undamped, 2) > 10 * lam.max() / eps**2
    # the physics stayed sane: the true joint state is finite
    truth = bag.to_arrays("/rig/truth/joints")
    assert np.all(np.isfinite(truth["position"])) and np.all(np.isfinite(truth["velocity"]))
    ctl = last_stats(bag, "/impedance_controller/stats")
    assert ctl["law_errors"] == 0, ctl
