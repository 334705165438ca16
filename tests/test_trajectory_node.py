"""trajectory_virtual node: lockstep answers to a fake /clock with exact stamps; realtime; parameters."""
from __future__ import annotations

import subprocess

import numpy as np
import pytest
from helpers import T_NS, VENV_BIN, spin_until
from rig_bus.stamp import from_ns, split_ns, to_ns

pytestmark = pytest.mark.graph


@pytest.fixture
def lockstep_graph(inproc_ros):
    from geometry_msgs.msg import PointStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock

    from trajectory_virtual.node import QOS, TrajectoryVirtualNode

    ctx = inproc_ros
    node = TrajectoryVirtualNode(context=ctx, parameter_overrides=[Parameter("use_sim_time", value=True)])
    probe = Node("probe", context=ctx)
    got: list[PointStamped] = []
    clock_pub = probe.create_publisher(Clock, "/clock", QOS)
    probe.create_subscription(PointStamped, "/virtual_position", got.append, QOS)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(probe)
    # Discovery both ways before the first message: the node sees our /clock, we see its x0.
    assert spin_until(ex, lambda: clock_pub.get_subscription_count() >= 1
                       and probe.count_publishers("/virtual_position") >= 1, 10.0)
    assert spin_until(ex, lambda: node._pub.get_subscription_count() >= 1, 10.0)
    yield node, clock_pub, got, ex
    ex.shutdown()
    node.destroy_node()
    probe.destroy_node()


def _clock(t_ns: int):
    from rosgraph_msgs.msg import Clock

    m = Clock()
    m.clock.sec, m.clock.nanosec = split_ns(t_ns)
    return m


def test_lockstep_answers_every_clock_with_its_stamp(lockstep_graph):
    from trajectory_virtual.params import default_profile

    node, clock_pub, got, ex = lockstep_graph
    # T steps, with one repeat (the rig resends a sample) and stamps past 1 s (sec/nanosec split).
    stamps_ns = [0, T_NS, T_NS, 2 * T_NS, 1_000_000_000 + 7, 1_000_000_007 + T_NS]
    for i, ns in enumerate(stamps_ns):
        clock_pub.publish(_clock(ns))
        assert spin_until(ex, lambda: len(got) == i + 1, 5.0), f"no x0 for clock {ns} ns"
    assert [to_ns(m.header.stamp) for m in got] == stamps_ns
    assert all(m.header.frame_id == "base" for m in got)
    c = default_profile("circle")
    for m, ns in zip(got, stamps_ns):
        t = ns // 1_000_000_000 + (ns % 1_000_000_000) * 1e-9  # as the node converts the stamp
        np.testing.assert_array_equal([m.point.x, m.point.y], c.position(t))
        assert m.point.z == 0.0
    assert node.counts["clock_received"] == len(stamps_ns) == node.counts["x0_published"]
    # its ROS time is the /clock it read, without a second /clock reader (rig_bus.fastpath.own_sim_clock)
    assert [s.topic_name for s in node.subscriptions].count("/clock") == 1
    assert node.get_clock().now().nanoseconds == stamps_ns[-1]


def test_a_clock_that_goes_back_starts_the_stream_again(lockstep_graph):
    """A rig reset for its next run (/rig_sim/reset) sends /clock = 0 again: x0 starts afresh on the current
    profile, as a node started with it would (here: after a blended change to `fixed`, the fresh fixed point,
    not the blend's value at t = 0)."""
    from rclpy.parameter import Parameter

    from trajectory_virtual.params import default_profile

    node, clock_pub, got, ex = lockstep_graph
    for i, ns in enumerate([0, T_NS, 2 * T_NS]):
        clock_pub.publish(_clock(ns))
        assert spin_until(ex, lambda: len(got) == i + 1, 5.0)
    assert node.set_parameters([Parameter("profile", value="fixed")])[0].successful
    for i, ns in enumerate([3 * T_NS, 0, T_NS]):
        clock_pub.publish(_clock(ns))
        assert spin_until(ex, lambda: len(got) == 4 + i, 5.0)
    fixed = default_profile("fixed")
    blended = not np.array_equal([got[3].point.x, got[3].point.y], fixed.position(3 * T_NS * 1e-9))
    assert blended  # the change blends in the run it was made in
    for m, t in ((got[4], 0.0), (got[5], T_NS * 1e-9)):
        assert to_ns(m.header.stamp) == round(t * 1e9)
        np.testing.assert_array_equal([m.point.x, m.point.y], fixed.position(t))


def test_waiter_takes_every_waiting_message_and_runs_timers(lockstep_graph):
    """rig_bus.fastpath.Spinner (the node processes' loop): several /clock at once are all answered in
    order after one wake-up, exactly as through the executor; a due timer still runs."""
    import time

    from rig_bus.fastpath import Spinner

    node, clock_pub, got, ex = lockstep_graph
    fired = []
    timer = node.create_timer(0.01, lambda: fired.append(1))
    waiter = Spinner(ex, pass_s=60.0)  # one executor pass (the first call), then the Spinner alone
    stamps_ns = [k * T_NS for k in range(5)]
    for ns in stamps_ns:
        clock_pub.publish(_clock(ns))
    end = time.monotonic() + 10.0
    while (len(got) < len(stamps_ns) or not fired) and time.monotonic() < end:
        waiter.spin_once(0.05)
    node.destroy_timer(timer)
    assert [to_ns(m.header.stamp) for m in got] == stamps_ns
    assert fired and node.counts["x0_published"] == len(stamps_ns)
    # the messages came through the Spinner's own takes (its first, executor pass may run one of them)
    assert waiter.counts["taken"] >= len(stamps_ns) and waiter.counts["wakeups"] <= waiter.counts["taken"]


def test_lockstep_parameter_change_is_smooth_and_bad_one_refused(lockstep_graph):
    from rclpy.parameter import Parameter

    node, clock_pub, got, ex = lockstep_graph
    k = 0

    def step(n: int) -> None:
        nonlocal k
        for _ in range(n):
            clock_pub.publish(_clock(k * T_NS))
            k += 1
            assert spin_until(ex, lambda: len(got) == k, 5.0)

    step(100)
    res = node.set_parameters([Parameter("circle.radius_m", value=-0.1)])
    assert not res[0].successful and "circle.radius_m" in res[0].reason
    res = node.set_parameters([Parameter("circle.lap_time_s", value=0.0)])
    assert not res[0].successful and "lap_time_s" in res[0].reason
    assert node.get_parameter("circle.lap_time_s").value == 4.0  # old value kept
    res = node.set_parameters([Parameter("profile", value="fixed"), Parameter("fixed.point_m", value=[0.05, 0.3])])
    assert all(r.successful for r in res)
    step(200)
    p = np.array([[m.point.x, m.point.y] for m in got])
    # No jump: per 9 ms at most (circle speed + 1.5 / blend_s * max gap of about 0.2 m) * T.
    v_max = 0.10 * 2 * np.pi / 4.0 + 1.5 / 0.5 * 0.2
    assert np.max(np.linalg.norm(np.diff(p, axis=0), axis=1)) <= v_max * T_NS * 1e-9
    np.testing.assert_allclose(p[-1], [0.05, 0.3], atol=1e-12)  # settled on the new profile


def test_realtime_answers_each_sample_with_its_stamp_from_the_rigs_start(inproc_ros):
    """realtime: one x0 per /rig/joint_pots sample, stamped t_k, x0 = profile(t_k - t_0) with t_0 from
    the latched /rig/run_start; samples that come before t_0 is known are answered once it is."""
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import PointStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from trajectory_virtual.node import QOS, RUN_START_QOS, TrajectoryVirtualNode
    from trajectory_virtual.params import build_profiles, default_params

    ctx = inproc_ros
    node = TrajectoryVirtualNode(context=ctx)
    probe = Node("probe", context=ctx)
    got: list[PointStamped] = []
    probe.create_subscription(PointStamped, "/virtual_position", got.append, QOS)
    pots = probe.create_publisher(JointState, "/rig/joint_pots", QOS)
    start = probe.create_publisher(Time, "/rig/run_start", RUN_START_QOS)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    ex.add_node(probe)
    t0 = 1_765_000_000_123_456_789  # ns, a wall time
    T = T_NS
    sent = [t0 + k * T for k in (0, 1, 2, 3, 4, 7, 8)]  # an overrun skipped 5 and 6

    def send(s_ns: int) -> None:
        m = JointState(name=["q1", "q2"], position=[0.1, 2.0])
        m.header.stamp.sec, m.header.stamp.nanosec = split_ns(s_ns)
        pots.publish(m)

    try:
        assert spin_until(ex, lambda: pots.get_subscription_count() >= 1 and start.get_subscription_count() >= 1
                           and probe.count_publishers("/virtual_position") >= 1
                           and node._pub.get_subscription_count() >= 1, 15.0)  # its x0 writer has our reader
        for s_ns in sent[:3]:  # before t_0 is known: held
            send(s_ns)
        assert not spin_until(ex, lambda: len(got) > 0, 0.3)
        start.publish(from_ns(t0))
        assert spin_until(ex, lambda: len(got) >= 3, 10.0)
        send(t0 - T)  # an older run's sample: ignored
        send(sent[2])  # a repeat: ignored
        for s_ns in sent[3:]:
            send(s_ns)
        assert spin_until(ex, lambda: len(got) >= len(sent), 10.0)
        ex.spin_once(timeout_sec=0.2)
    finally:
        ex.shutdown()
        node.destroy_node()
        probe.destroy_node()
    stamps = [to_ns(m.header.stamp) for m in got]
    assert stamps == sent, "one x0 per sample, stamped with exactly the sample's stamp"
    prof = build_profiles(default_params())["circle"]
    for m, s_ns in zip(got, sent):
        np.testing.assert_array_equal([m.point.x, m.point.y], np.asarray(prof.position((s_ns - t0) * 1e-9))[:2])


def test_bad_startup_parameter_exits_nonzero(child_env):
    exe = str(VENV_BIN / "trajectory_virtual")
    r = subprocess.run([exe, "--ros-args", "-p", "circle.lap_time_s:=-1.0"], env=child_env,
                       capture_output=True, text=True, timeout=30)
    assert r.returncode != 0
    assert "lap_time_s" in r.stderr
