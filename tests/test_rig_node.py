"""The rig_sim node as a real subprocess, in lockstep with a tiny in-test responder node."""
from __future__ import annotations

import json
import math
import subprocess
import time
from dataclasses import dataclass, field

import numpy as np
import pytest

pytestmark = pytest.mark.graph

rclpy = pytest.importorskip("rclpy")
from geometry_msgs.msg import PointStamped, WrenchStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, String  # noqa: E402

from helpers import T_NS, VENV_BIN  # noqa: E402
from rig_bus.stamp import to_ns  # noqa: E402

POT_LSB = 2 * math.pi / 4096
JOY_LSB = 40.0 / 4096
DAC_LSB = 17.0 / 4096
QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=100)
STATS_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)
DURATION_S = 0.4          # 45 samples
BAD = {10: [float("nan"), 0.0], 11: [0.1, 0.2, 0.3]}   # refused commands
SILENT = range(20, 24)    # samples left unanswered: watchdog (3) trips at 22, zero from t_23
RIG_ARGS = ["-p", "autostart:=true", "-p", f"duration_s:={DURATION_S}", "-p", "lockstep.timeout_s:=0.5",
            "-p", "lockstep.resend_s:=0.1", "-p", "initial.tip_m:=[0.0, 0.37]"]


@dataclass
class Run:
    pots: dict = field(default_factory=dict)
    joy: dict = field(default_factory=dict)
    truth: dict = field(default_factory=dict)
    tip: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)
    answered: set = field(default_factory=set)
    log: str = ""
    rc: int | None = None


def _k(stamp) -> int:
    ns = to_ns(stamp)
    assert ns % T_NS == 0, f"stamp {ns} ns is not on the 9 ms grid"
    return ns // T_NS


def run_rig(ctx, env, extra: list[str] | None = None, timeout_s: float = 40.0) -> Run:
    """Start the rig_sim console script; answer each new sample with a PD torque on the pots."""
    run = Run()
    node = Node("rig_responder", context=ctx)
    pub = node.create_publisher(Float64MultiArray, "/rig/torque_cmd", QOS)
    q_goal = np.array([0.5, 2.4])

    def on_pots(m: JointState) -> None:
        k = _k(m.header.stamp)
        run.pots[k] = tuple(m.position)
        if k in run.answered or k in SILENT:
            return  # a resend of an answered sample, or silence on purpose
        if k == 0 and not (0 in run.joy and 0 in run.truth and 0 in run.tip):
            # sample 0 held until every channel of it came: a reader of ours matched after the rig's first
            # publish (discovery is not symmetric in time) gets it from the rig's resend (under load tip 0
            # can be missing from a run otherwise); the rig gives up no sample before its first answer (warm-up)
            return
        run.answered.add(k)
        tau = BAD.get(k, list(1.5 * (q_goal - np.array(m.position))))
        pub.publish(Float64MultiArray(data=[float(x) for x in tau]))

    node.create_subscription(JointState, "/rig/joint_pots", on_pots, QOS)
    node.create_subscription(WrenchStamped, "/rig/joystick",
                             lambda m: run.joy.__setitem__(_k(m.header.stamp),
                                                           (m.wrench.force.x, m.wrench.force.y)), QOS)
    node.create_subscription(JointState, "/rig/truth/joints",
                             lambda m: run.truth.__setitem__(_k(m.header.stamp), (tuple(m.position), tuple(m.velocity),
                                                                                   tuple(m.effort))), QOS)
    node.create_subscription(PointStamped, "/rig/truth/tip",
                             lambda m: run.tip.__setitem__(_k(m.header.stamp), (m.point.x, m.point.y)), QOS)
    node.create_subscription(String, "/rig_sim/stats", lambda m: run.stats.update(json.loads(m.data)), STATS_QOS)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    proc = subprocess.Popen([str(VENV_BIN / "rig_sim"), "--ros-args", *RIG_ARGS, *(extra or [])], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        t0 = time.monotonic()
        while proc.poll() is None and time.monotonic() - t0 < timeout_s:
            ex.spin_once(timeout_sec=0.01)
        # the final stats message is latched (transient local); drain what is still in flight
        t1 = time.monotonic()
        while time.monotonic() - t1 < 0.3:
            ex.spin_once(timeout_sec=0.02)
    finally:
        if proc.poll() is None:
            proc.kill()
        run.log = proc.communicate(timeout=10)[0]
        run.rc = proc.returncode
        ex.shutdown()
        node.destroy_node()
    return run


@pytest.fixture(scope="module")
def runs(request):
    """Two lockstep runs of the same configuration (one domain, one after the other)."""
    import rclpy as _rclpy

    from hogan_lab.base.rosenv import lease_domain, ros_env

    with lease_domain() as lease:
        mp = pytest.MonkeyPatch()
        mp.setenv("ROS_DOMAIN_ID", str(lease.domain_id))
        mp.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        ctx = _rclpy.context.Context()
        _rclpy.init(context=ctx)
        try:
            env = ros_env(lease.domain_id)
            yield run_rig(ctx, env), run_rig(ctx, env)
        finally:
            _rclpy.try_shutdown(context=ctx)
            mp.undo()


def test_lockstep_run_completes(runs):
    a, _ = runs
    assert a.rc == 0, a.log
    n = math.ceil(DURATION_S * 1e9 / T_NS)
    assert sorted(a.pots) == list(range(n)), "a sample is missing or extra"
    assert "start: lockstep" in a.log and "done at" in a.log
    assert a.stats["cycles"] == n
    # every sample of every topic published at least once (resends only add), but /rig/markers: it
    # goes out only while read, and nothing reads it here (test_watch records it: one per sample)
    published = dict(a.stats["published"])
    assert published.pop("/rig/markers", 0) == 0, a.stats
    assert all(v >= n for v in published.values()), a.stats


def test_published_values_on_the_12_bit_grids(runs):
    a, _ = runs
    for q in a.pots.values():
        c = np.array(q) / POT_LSB
        np.testing.assert_allclose(c, np.rint(c), atol=1e-9)
        assert all(-math.pi <= x < math.pi for x in q)
    for f in a.joy.values():
        c = np.array(f) / JOY_LSB
        np.testing.assert_allclose(c, np.rint(c), atol=1e-9)
    for _, _, eff in a.truth.values():
        c = np.array(eff) / DAC_LSB
        np.testing.assert_allclose(c, np.rint(c), atol=1e-9)


def test_bad_commands_refused_and_the_motors_keep_a_safe_value(runs):
    a, _ = runs
    assert a.stats["commands_refused"] == len(BAD), a.stats
    assert "refused torque command" in a.log
    eff = {k: np.array(v[2]) for k, v in a.truth.items()}
    assert all(np.all(np.isfinite(e)) for e in eff.values())
    # command 9 goes out at t_10; the refused ones (10, 11) never do: the D/A holds it over t_11, t_12
    np.testing.assert_array_equal(eff[11], eff[10])
    np.testing.assert_array_equal(eff[12], eff[10])
    assert np.any(eff[10] != 0) and np.any(eff[13] != eff[10])


def test_watchdog_trips_and_recovers(runs):
    a, _ = runs
    assert a.stats["watchdog_trips"] == 1, a.stats
    assert "watchdog: no torque command for 3 cycles" in a.log and "commands resumed" in a.log
    eff = {k: np.array(v[2]) for k, v in a.truth.items()}
    # misses at 20, 21, 22 -> zero from t_22 + 9 ms = t_23 until the answer to sample 24 goes out at t_25
    assert np.any(eff[22] != 0)
    np.testing.assert_array_equal(eff[23], [0.0, 0.0])
    np.testing.assert_array_equal(eff[24], [0.0, 0.0])
    assert np.any(eff[25] != 0)


def test_two_lockstep_runs_are_bit_identical(runs):
    a, b = runs
    assert b.rc == 0, b.log
    assert a.pots == b.pots
    assert a.joy == b.joy
    assert a.truth == b.truth
    assert a.tip == b.tip
    # and the run did something: the arm moved
    assert abs(a.truth[max(a.truth)][0][0] - a.truth[0][0][0]) > 1e-3


def test_start_service_and_parameters_fixed(inproc_ros, child_env):
    """Without autostart the node waits for ~/start; run-time parameter changes are refused with a reason."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from std_srvs.srv import Trigger

    ctx = inproc_ros
    node = Node("rig_prober", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    pots: list[int] = []
    node.create_subscription(JointState, "/rig/joint_pots", lambda m: pots.append(_k(m.header.stamp)), QOS)
    proc = subprocess.Popen([str(VENV_BIN / "rig_sim"), "--ros-args", "-p", "duration_s:=0.05",
                             "-p", "lockstep.start_wait_s:=0.0", "-p", "lockstep.timeout_s:=0.05",
                             "-p", "lockstep.resend_s:=0.02"],
                            env=child_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        def call(cli, req):
            assert cli.wait_for_service(timeout_sec=15.0), f"{cli.srv_name} not available"
            fut = cli.call_async(req)
            t0 = time.monotonic()
            while not fut.done() and time.monotonic() - t0 < 10.0:
                ex.spin_once(timeout_sec=0.02)
            return fut.result()

        setp = node.create_client(SetParameters, "/rig_sim/set_parameters")
        p = Parameter(name="physics.substeps",
                      value=ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=72))
        res = call(setp, SetParameters.Request(parameters=[p])).results[0]
        assert not res.successful and "fixed for a run" in res.reason
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.5:
            ex.spin_once(timeout_sec=0.02)
        assert pots == [], "stepped before ~/start"
        start = node.create_client(Trigger, "/rig_sim/start")
        assert call(start, Trigger.Request()).success
        proc.wait(timeout=20)
        assert proc.returncode == 0
    finally:
        if proc.poll() is None:
            proc.kill()
        log = proc.communicate(timeout=10)[0]
        ex.shutdown()
        node.destroy_node()
    assert "start: lockstep" in log and "done at" in log, log


def test_realtime_mode_runs_on_the_wall_clock(inproc_ros, child_env):
    """realtime: no /clock, wall-clock stamps, the newest command applied; duration_s of simulated time."""
    from rosgraph_msgs.msg import Clock

    ctx = inproc_ros
    node = Node("rig_rt_responder", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    pub = node.create_publisher(Float64MultiArray, "/rig/torque_cmd", QOS)
    stamps: list[float] = []
    efforts: list[tuple] = []
    clocks: list[int] = []

    def on_pots(m: JointState) -> None:
        stamps.append(m.header.stamp.sec + m.header.stamp.nanosec * 1e-9)
        pub.publish(Float64MultiArray(data=[0.3, -0.2]))

    subs = [node.create_subscription(JointState, "/rig/joint_pots", on_pots, QOS),
            node.create_subscription(JointState, "/rig/truth/joints", lambda m: efforts.append(tuple(m.effort)), QOS)]
    node.create_subscription(Clock, "/clock", lambda m: clocks.append(1), QOS)
    t_wall = time.time()
    proc = subprocess.Popen([str(VENV_BIN / "rig_sim"), "--ros-args", "-p", "mode:=realtime", "-p", "autostart:=false",
                             "-p", "duration_s:=1.0"],
                            env=child_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        # A 1 s realtime run is over before a slow discovery (1-3 s under load) completes:
        # start the rig only once both ways are matched.
        from std_srvs.srv import Trigger

        t0 = time.monotonic()
        while (any(s.get_publisher_count() == 0 for s in subs) or pub.get_subscription_count() == 0) \
                and time.monotonic() - t0 < 30:
            ex.spin_once(timeout_sec=0.05)
        cli = node.create_client(Trigger, "/rig_sim/start")
        assert cli.wait_for_service(timeout_sec=30), "no /rig_sim/start service"
        fut = cli.call_async(Trigger.Request())
        while not fut.done() and time.monotonic() - t0 < 30:
            ex.spin_once(timeout_sec=0.05)
        assert fut.done() and fut.result().success
        t0 = time.monotonic()
        while proc.poll() is None and time.monotonic() - t0 < 30:
            ex.spin_once(timeout_sec=0.005)
        for _ in range(20):
            ex.spin_once(timeout_sec=0.01)
    finally:
        if proc.poll() is None:
            proc.kill()
        log = proc.communicate(timeout=10)[0]
        ex.shutdown()
        node.destroy_node()
    assert proc.returncode == 0, log
    assert clocks == [], "realtime must not publish /clock"
    assert stamps and abs(stamps[0] - t_wall) < 30.0, "stamps are not wall-clock time"
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    # the newest command reaches the D/A once discovery has settled
    q = np.round(np.array([0.3, -0.2]) / DAC_LSB) * DAC_LSB
    assert any(np.allclose(e, q, atol=1e-12) for e in efforts), efforts[-5:]


def test_lockstep_cold_start_is_not_a_miss(inproc_ros, child_env):
    """Under load the first round trips of a fresh graph can take 64 and 140 ms, which a lockstep rig
    with lockstep.timeout_s = 0.05 s must not count as missed commands. Until one answer has come within
    timeout_s, the rig waits for a sample without a timeout; afterwards a silent sample is a miss again."""
    ctx = inproc_ros
    node = Node("rig_slow_starter", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    pub = node.create_publisher(Float64MultiArray, "/rig/torque_cmd", QOS)
    due: list[tuple[float, int]] = []  # (monotonic time to answer, sample)
    answered: set[int] = set()
    SLOW, SILENT_K = (0, 1), 10  # samples 0 and 1 answered 0.2 s late (a cold start); 10 never

    def on_pots(m: JointState) -> None:
        k = _k(m.header.stamp)
        if k in answered or k == SILENT_K or any(d[1] == k for d in due):
            return
        due.append((time.monotonic() + (0.2 if k in SLOW else 0.0), k))

    node.create_subscription(JointState, "/rig/joint_pots", on_pots, QOS)
    stats: dict = {}
    node.create_subscription(String, "/rig_sim/stats", lambda m: stats.update(json.loads(m.data)), STATS_QOS)
    proc = subprocess.Popen([str(VENV_BIN / "rig_sim"), "--ros-args", "-p", "autostart:=true", "-p", "duration_s:=0.2",
                             "-p", "lockstep.timeout_s:=0.05", "-p", "lockstep.resend_s:=0.02"],
                            env=child_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        t0 = time.monotonic()
        while proc.poll() is None and time.monotonic() - t0 < 60:
            ex.spin_once(timeout_sec=0.002)
            now = time.monotonic()
            for d in [d for d in due if d[0] <= now]:
                due.remove(d)
                answered.add(d[1])
                msg = Float64MultiArray(data=[0.1, -0.1])
                msg.layout.dim.append(MultiArrayDimension(label=f"sample_stamp_ns={d[1] * T_NS}", size=2, stride=2))
                pub.publish(msg)
        t1 = time.monotonic()
        while time.monotonic() - t1 < 0.3:
            ex.spin_once(timeout_sec=0.02)
    finally:
        if proc.poll() is None:
            proc.kill()
        log = proc.communicate(timeout=10)[0]
        ex.shutdown()
        node.destroy_node()
    assert proc.returncode == 0, log
    # the slow first answers were waited for; the silent sample 10 (after warm-up) is the one miss
    assert stats["commands_missed"] == 1 and stats["commands_late"] == 0, (stats, log)
    assert stats["commands_received"] == stats["cycles"] - 1, stats


def test_reset_refused_in_realtime_and_starts_a_lockstep_rig_over(inproc_ros):
    """~/reset: refused in realtime (with the reason); in lockstep, after a run, the rig is at t = 0 with its
    counters at zero, not started, in its next run (the bag-level check: tests/test_blackbox_sweep.py)."""
    from rclpy.parameter import Parameter
    from std_srvs.srv import Trigger

    from rig_sim.node import RigNode

    rt = RigNode(context=inproc_ros, parameter_overrides=[Parameter("mode", value="realtime")])
    res = rt._on_reset(Trigger.Request(), Trigger.Response())
    rt.destroy_node()
    assert not res.success and "lockstep only" in res.message, res.message
    rig = RigNode(context=inproc_ros, parameter_overrides=[
        Parameter("duration_s", value=0.045), Parameter("autostart", value=True),
        Parameter("exit_when_done", value=False),
        Parameter("lockstep.start_wait_s", value=0.0), Parameter("lockstep.timeout_s", value=0.01),
        Parameter("lockstep.resend_s", value=0.005)])
    ex = SingleThreadedExecutor(context=inproc_ros)
    ex.add_node(rig)
    try:
        rig.run_lockstep(ex)  # no controller: every command missed, the run ends all the same
        st = rig.stats()
        assert rig.done and st["cycles"] == 5 and st["commands_missed"] == 5 and st["run"] == 1, st
        res = rig._on_reset(Trigger.Request(), Trigger.Response())
        assert res.success, res.message
        st = rig.stats()
        assert st["t_s"] == 0.0 and st["cycles"] == 0 and st["commands_missed"] == 0 and st["run"] == 2, st
        assert set(st["published"].values()) == {0} and not rig.done and rig.started  # autostart
    finally:
        ex.shutdown()
        rig.destroy_node()
