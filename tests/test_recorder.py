"""hogan-record as a subprocess on a live graph: every message published is in the bag.

An in-process publisher node sends a known number of messages per topic (different counts,
so a swapped or dropped topic shows); the recorder runs as the orchestrator runs it.
"""
from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from hogan_lab.bags import bagio
from helpers import T_NS, VENV_BIN, wait_for_log
from rig_bus.stamp import from_ns

pytestmark = pytest.mark.graph

RECORD = str(VENV_BIN / "hogan-record")
COUNTS = {"/rig/joint_pots": 60, "/rig/joystick": 50, "/rig/torque_cmd": 40, "/virtual_position": 30,
          "/impedance_controller/state": 20, "/clock": 10}
LABELS = "stamp,x,y,fx,fy"
CLOCK0_NS = 100 * 10**9  # sim time starts at 100 s, far from any wall-clock epoch value


def _wait(cond, timeout_s: float, what: str, proc: subprocess.Popen | None = None, spin=None) -> None:
    end = time.monotonic() + timeout_s
    while not cond():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"recorder exited ({proc.returncode}) while waiting for {what}:\n"
                                 + proc.stdout.read())
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        if spin is not None:
            spin()
        else:
            time.sleep(0.02)


def _msg(topic: str, k: int):
    from geometry_msgs.msg import PointStamped, WrenchStamped
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    ns = CLOCK0_NS + k * T_NS
    stamp = from_ns(ns)
    if topic == "/clock":
        return Clock(clock=stamp)
    if topic == "/rig/joint_pots":
        m = JointState(name=["q1", "q2"], position=[0.01 * k, -0.02 * k])
    elif topic == "/rig/joystick":
        m = WrenchStamped()
        m.wrench.force.x, m.wrench.force.y = 0.1 * k, -0.1 * k
    elif topic == "/virtual_position":
        m = PointStamped()
        m.point.x, m.point.y = 0.001 * k, 0.35
    elif topic == "/rig/torque_cmd":
        return Float64MultiArray(data=[0.5 * k, -0.5 * k])
    else:
        m = Float64MultiArray(data=[float(k), 1.0, 2.0, 3.0, 4.0])
        m.layout.dim.append(MultiArrayDimension(label=LABELS, size=5, stride=5))
        return m
    m.header.stamp = stamp
    return m


@pytest.fixture
def publishers(inproc_ros):
    from geometry_msgs.msg import PointStamped, WrenchStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    types = {"/rig/joint_pots": JointState, "/rig/joystick": WrenchStamped, "/rig/torque_cmd": Float64MultiArray,
             "/virtual_position": PointStamped, "/impedance_controller/state": Float64MultiArray, "/clock": Clock}
    node = Node("fake_graph", context=inproc_ros)
    # depth >= count: the publisher never overwrites a sample the recorder has not acknowledged
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {t: node.create_publisher(c, t, qos) for t, c in types.items()}
    ex = SingleThreadedExecutor(context=inproc_ros)
    ex.add_node(node)
    yield node, pubs, ex
    ex.shutdown()
    node.destroy_node()


def _start_recorder(tmp_path: Path, env: dict, topics, extra=()) -> tuple[subprocess.Popen, Path, Path]:
    bag, ready = tmp_path / "bags" / "run", tmp_path / "ready.json"
    cfg = tmp_path / "run_config.json"
    cfg.write_text(json.dumps({"rig": {"l1_m": 0.3, "i11_kgm2": 0.0765}, "scenario": {"name": "test"}}))
    argv = [RECORD, "-o", str(bag), "--ready-file", str(ready), "--config-json", str(cfg),
            "--config", "controller.K=65.67", "--topics", *topics, *extra]
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return proc, bag, ready


def _publish_all(pubs, ex) -> None:
    from rclpy.duration import Duration

    for k in range(max(COUNTS.values())):
        for topic, n in COUNTS.items():
            if k < n:
                pubs[topic].publish(_msg(topic, k))
        ex.spin_once(timeout_sec=0)
    for topic, p in pubs.items():
        # reliable: acknowledged = in the recorder's reader, it will take it before it exits
        assert p.wait_for_all_acked(Duration(seconds=10)), f"{topic}: not acknowledged"


def test_record_sigint_every_message(tmp_path, child_env, publishers):
    from rosbags.highlevel import AnyReader

    node, pubs, ex = publishers
    proc, bag, ready = _start_recorder(tmp_path, child_env, list(COUNTS), ["--use-sim-time"])
    try:
        _wait(ready.exists, 30, "the ready file", proc, spin=lambda: ex.spin_once(timeout_sec=0.02))
        assert json.loads(ready.read_text())["topics"] == sorted(COUNTS)
        _wait(lambda: all(p.get_subscription_count() >= 1 for p in pubs.values()), 10,
              "publishers to match the recorder", spin=lambda: ex.spin_once(timeout_sec=0.02))
        _publish_all(pubs, ex)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, out
    assert "recording: 6 topics" in out and f"{sum(COUNTS.values())}" in out  # the summary table

    # independent reader: every topic, every message, the same values
    with AnyReader([bag]) as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == COUNTS
        got = {t: [] for t in COUNTS}
        log_times = []
        for conn, t, raw in reader.messages():
            got[conn.topic].append(reader.deserialize(raw, conn.msgtype))
            log_times.append(t)
    assert {t: len(v) for t, v in got.items()} == COUNTS
    assert [m.position[1] for m in got["/rig/joint_pots"]] == [-0.02 * k for k in range(60)]
    assert [m.wrench.force.x for m in got["/rig/joystick"]] == [0.1 * k for k in range(50)]
    assert [m.clock.nanosec for m in got["/clock"]] == [(k * T_NS) % 10**9 for k in range(10)]
    # --use-sim-time: log_time is the recorder's /clock time, 0 before its first /clock, never
    # beyond the last clock published (wall time would be ~1.7e18 ns)
    last_clock = CLOCK0_NS + 9 * T_NS
    assert max(log_times) >= CLOCK0_NS and all(t == 0 or CLOCK0_NS <= t <= last_clock for t in log_times)

    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap" and meta["message_count"] == sum(COUNTS.values())

    b = bagio.open_bag(bag)
    assert b.config() == {"rig": {"l1_m": 0.3, "i11_kgm2": 0.0765}, "scenario": {"name": "test"},
                          "controller": {"K": 65.67}}
    assert b.recorder_info()["log_time_clock"] == "ros_sim_time"
    announced = {t: str(node.get_publishers_info_by_topic(t)[0].topic_type_hash) for t in COUNTS}
    for t in COUNTS:
        md = b.channel_metadata(t)
        assert md["topic_type_hash"] == announced[t]
        (offer,) = yaml.safe_load(md["offered_qos_profiles"])
        assert offer["reliability"] == "reliable" and offer["durability"] == "volatile"
    s = b.to_arrays("/impedance_controller/state")
    np.testing.assert_array_equal(s["columns"]["stamp"], np.arange(20.0))
    v = b.to_arrays("/virtual_position")
    np.testing.assert_array_equal(v["stamp_ns"], CLOCK0_NS + np.arange(30) * T_NS)

    from mcap.reader import make_reader

    with open(b.mcap_path, "rb") as fh:
        r = make_reader(fh)
        assert r.get_header().profile == "ros2"
        assert {s.encoding for s in r.get_summary().schemas.values()} == {"ros2msg"}


def test_sigkill_then_recover(tmp_path, child_env, publishers):
    """Killed without warning: everything flushed (every 0.1 s here) comes back with --recover."""
    from hogan_lab.bags.recovery import recover_bag

    node, pubs, ex = publishers
    topics = ["/rig/joint_pots", "/rig/torque_cmd"]
    proc, bag, ready = _start_recorder(tmp_path, child_env, topics, ["--flush-period", "0.1"])
    probe = tmp_path / "probe"
    try:
        _wait(ready.exists, 30, "the ready file", proc, spin=lambda: ex.spin_once(timeout_sec=0.02))
        _wait(lambda: all(pubs[t].get_subscription_count() >= 1 for t in topics), 10,
              "publishers to match the recorder", spin=lambda: ex.spin_once(timeout_sec=0.02))
        for k in range(60):
            pubs["/rig/joint_pots"].publish(_msg("/rig/joint_pots", k))
            if k < 40:
                pubs["/rig/torque_cmd"].publish(_msg("/rig/torque_cmd", k))

        def flushed() -> bool:  # what a SIGKILL would leave now, read like --recover reads it
            import shutil

            shutil.rmtree(probe, ignore_errors=True)
            shutil.copytree(bag, probe)
            return sum(recover_bag(probe).counts.values()) == 100

        _wait(flushed, 15, "the recorder to flush all 100 messages", proc)
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not (bag / "metadata.yaml").exists()
    with pytest.raises(bagio.BagError, match="--recover"):
        bagio.open_bag(bag)
    out = subprocess.run([RECORD, "--recover", str(bag)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    b = bagio.open_bag(bag)
    assert b.counts() == {"/rig/joint_pots": 60, "/rig/torque_cmd": 40}
    assert b.config()["controller"] == {"K": 65.67}
    np.testing.assert_array_equal(b.to_arrays("/rig/joint_pots")["position"][:, 0], 0.01 * np.arange(60))


def test_cli_refuses_existing_folder_and_bad_input(tmp_path, child_env):
    existing = tmp_path / "bag"
    existing.mkdir()
    (existing / "keep.txt").write_text("x")
    r = subprocess.run([RECORD, "-o", str(existing), "--all"], env=child_env, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "already exists" in r.stderr
    assert [p.name for p in existing.iterdir()] == ["keep.txt"]
    r = subprocess.run([RECORD, "-o", str(tmp_path / "b2"), "--topics", "no_slash"], env=child_env,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "absolute" in r.stderr and not (tmp_path / "b2").exists()
    r = subprocess.run([RECORD, "-o", str(tmp_path / "b3"), "--all", "--config-json", str(tmp_path / "x.json")],
                       env=child_env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "x.json" in r.stderr


def test_duration_stops_by_itself(tmp_path, child_env):
    """--duration with nothing to record still yields a valid, empty bag and exit 0."""
    from rosbags.highlevel import AnyReader

    bag = tmp_path / "empty"
    r = subprocess.run([RECORD, "-o", str(bag), "--topics", "/nobody_publishes", "--duration", "0.5"],
                       env=child_env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    with AnyReader([bag]) as reader:
        assert reader.connections == [] and reader.message_count == 0


def test_all_stores_every_nodes_parameters_and_the_latched_run_start(tmp_path, child_env):
    """--all (a graph started by hand): each node's parameters, asked over its parameter services, land in
    the bag's configuration (section node_parameters), and the rig's latched /rig/run_start is recorded
    even though it was published before the recorder subscribed."""
    from hogan_lab.bags.bagio import open_bag
    from hogan_lab.bags.format import NODE_PARAMS_SECTION

    rig_log = tmp_path / "rig_sim.log"
    with open(rig_log, "wb") as fh:
        rig = subprocess.Popen([str(VENV_BIN / "rig_sim"), "--ros-args", "-p", "mode:=realtime",
                                "-p", "autostart:=true", "-p", "duration_s:=0.5", "-p", "start.timeout_s:=0.0",
                                "-p", "exit_when_done:=false", "-p", "arm.m1_kg:=0.61"],
                               env=child_env, stdout=fh, stderr=subprocess.STDOUT)
    bag = tmp_path / "byhand"
    try:
        # the rig logs its start right after publishing /rig/run_start: published before the recorder exists
        wait_for_log(rig_log, "start: realtime, t_0 = ", 30.0, rig)
        r = subprocess.run([RECORD, "--all", "-o", str(bag), "--duration", "6"], env=child_env,
                           capture_output=True, text=True, timeout=90)
        assert r.returncode == 0, r.stderr + r.stdout
    finally:
        rig.send_signal(signal.SIGINT)
        try:
            rig.wait(timeout=30)
        finally:
            if rig.poll() is None:
                rig.kill()
                rig.wait(10)
        log = rig_log.read_text(errors="replace")
    b = open_bag(bag)
    params = b.config()[NODE_PARAMS_SECTION]
    assert params["/rig_sim"]["arm.m1_kg"] == 0.61 and params["/rig_sim"]["mode"] == "realtime", params.keys()
    starts = [m for _, m in b.messages("/rig/run_start")]
    assert len(starts) == 1, log
    assert starts[0].sec > 0  # a wall time
