"""impedance_controller node: answers fake pots/joystick/x0 with the core's torques, bit for bit.

In-process (inproc_ros) for the protocol, one subprocess test for the console script and the
final stats. Inputs are a non-singular pose of the default arm (q2 - q1 about 1.5 rad).
"""
from __future__ import annotations

import json
import math
import signal
import subprocess
import time

import numpy as np
import pytest

from impedance_controller.params import default_model
from impedance_controller.cycle import ControllerCycle
from impedance_controller.eq23 import BackwardDifference, Impedance, impedance_law
from helpers import T_NS, VENV_BIN, spin_until, wait_for_log
from rig_bus.stamp import split_ns

pytestmark = pytest.mark.graph

T_VEL = 0.009  # s, YAML velocity_period_s: T of the backward difference
DEFAULT_IMP = Impedance.from_lists([0.8, 0.0, 0.0, 0.8], [3.0, 0.0, 0.0, 3.0], [65.67, 0.0, 0.0, 65.67])
MODEL = default_model()  # the defaults of config/impedance_controller.yaml


class Rig:
    """Fake rig + trajectory around an in-process controller node."""

    def __init__(self, ctx, overrides=()):
        from geometry_msgs.msg import PointStamped, WrenchStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.parameter import Parameter
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray, String

        from impedance_controller.node import KEPT_QOS, QOS, ImpedanceControllerNode

        self.node = ImpedanceControllerNode(
            context=ctx, parameter_overrides=[Parameter(n, value=v) for n, v in overrides]
        )
        self.probe = Node("fake_rig", context=ctx)
        self.pub = {
            "pots": self.probe.create_publisher(JointState, "/rig/joint_pots", QOS),
            "joy": self.probe.create_publisher(WrenchStamped, "/rig/joystick", QOS),
            "x0": self.probe.create_publisher(PointStamped, "/virtual_position", QOS),
        }
        self.tau: list[np.ndarray] = []
        self.state: list = []
        self.stats: list[dict] = []
        self.tau_stamps: list[int] = []
        self.sent_stamps: set[int] = set()
        # transient_local as the controller's writers (KEPT_QOS): an answer sent before its writer has
        # matched these readers (discovery is not symmetric in time) still comes
        self.probe.create_subscription(Float64MultiArray, "/rig/torque_cmd", self._on_tau, KEPT_QOS)
        self.probe.create_subscription(Float64MultiArray, "/impedance_controller/state", self.state.append, KEPT_QOS)
        self.probe.create_subscription(String, "/impedance_controller/stats",
                                       lambda m: self.stats.append(json.loads(m.data)), QOS)
        self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(self.node)
        self.ex.add_node(self.probe)
        assert spin_until(self.ex, lambda: all(p.get_subscription_count() >= 1 for p in self.pub.values())
                          and self.node._pub_tau.get_subscription_count() >= 1
                          and self.node._pub_state.get_subscription_count() >= 1)
        self.JointState, self.WrenchStamped, self.PointStamped = JointState, WrenchStamped, PointStamped

    def _on_tau(self, m):
        self.tau.append(np.array(m.data))
        label = m.layout.dim[0].label if m.layout.dim else ""
        self.tau_stamps.append(int(label.split("=", 1)[1]) if label.startswith("sample_stamp_ns=") else -1)

    def close(self):
        self.ex.shutdown()
        self.node.destroy_node()
        self.probe.destroy_node()

    def send(self, s_ns, q=None, f=None, x0=None, order=("x0", "pots", "joy")):
        """Publish the given inputs stamped s_ns; values may be lists of any length (for bad input)."""
        sec, nsec = split_ns(s_ns)
        self.sent_stamps.add(s_ns)
        msgs = {}
        if q is not None:
            m = self.JointState(name=["q1", "q2"][: len(q)] if len(q) <= 2 else [], position=[float(v) for v in q])
            msgs["pots"] = m
        if f is not None:
            m = self.WrenchStamped()
            m.header.frame_id = "joystick"
            m.wrench.force.x, m.wrench.force.y = float(f[0]), float(f[1])
            msgs["joy"] = m
        if x0 is not None:
            m = self.PointStamped()
            m.header.frame_id = "base"
            m.point.x, m.point.y = float(x0[0]), float(x0[1])
            msgs["x0"] = m
        for k in order:
            if k in msgs:
                msgs[k].header.stamp.sec, msgs[k].header.stamp.nanosec = sec, nsec
                self.pub[k].publish(msgs[k])

    def wait_tau(self, n: int, timeout_s: float = 10.0) -> bool:
        """Wait for n torque commands and n state messages (separate topics: either may come first)."""
        return spin_until(self.ex, lambda: len(self.tau) >= n and len(self.state) >= n, timeout_s)

    def settle(self, s: float = 0.3) -> None:
        """Spin for s seconds (only to show that nothing MORE arrives)."""
        end = time.monotonic() + s
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.02)


@pytest.fixture
def rig(inproc_ros):
    r = Rig(inproc_ros)
    yield r
    r.close()


def inputs(k: int):
    """Sample k: a slow wiggle around q = (0.5, 2.0) rad, joystick force and x0 nearby."""
    q = np.array([0.5 + 0.01 * math.sin(0.3 * k), 2.0 + 0.02 * math.cos(0.2 * k)])
    f = np.array([0.5 * math.sin(0.1 * k), -0.3 + 0.1 * k / 50])
    x0 = MODEL.tip_position(q) + np.array([0.01, -0.005 * math.cos(0.05 * k)])
    return q, f, x0


def state_dict(msg) -> dict:
    names = msg.layout.dim[0].label.split(",")
    return dict(zip(names, msg.data))


def test_lockstep_torque_is_the_core_bit_exact(rig):
    vel = BackwardDifference(T_VEL)
    orders = [("x0", "pots", "joy"), ("pots", "joy", "x0"), ("joy", "x0", "pots")]
    n = 40
    for k in range(n):
        q, f, x0 = inputs(k)
        rig.send(k * T_NS, q, f, x0, order=orders[k % 3])
        assert rig.wait_tau(k + 1), f"no torque for sample {k}"
        if k % 7 == 3:  # the rig resends a sample: no second command (checked after the next one)
            rig.send(k * T_NS, q, f, x0)
        out = impedance_law(q, vel.update(q), f, x0, DEFAULT_IMP, True, MODEL)
        np.testing.assert_array_equal(rig.tau[k], out.torque)
    rig.settle(0.2)
    assert len(rig.tau) == n and len(rig.state) == n  # one cycle per sample
    assert rig.node.counts["repeats_ignored"] == 3 * len([k for k in range(n) if k % 7 == 3])
    st = state_dict(rig.state[-1])
    assert list(st) == ("stamp,x,y,xdot,ydot,fx,fy,ma11,ma12,ma21,ma22,g11,g12,g21,g22,"
                        "compute_time,singular,skipped,stale").split(",")
    assert st["stamp"] == (n - 1) * T_NS * 1e-9 and st["stale"] == 0.0 and st["singular"] == 0.0
    assert st["skipped"] == 0.0
    np.testing.assert_array_equal([st["x"], st["y"]], out.x)
    np.testing.assert_array_equal([st["fx"], st["fy"]], out.force_base)
    np.testing.assert_array_equal([[st["ma11"], st["ma12"]], [st["ma21"], st["ma22"]]], out.m_actual)
    assert 0.0 < st["compute_time"] < 1.0


def _set(rig, name, value):
    """Set one parameter over the node's set_parameters service; return the SetParametersResult."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    cli = rig.probe.create_client(SetParameters, "/impedance_controller/set_parameters")
    assert spin_until(rig.ex, cli.service_is_ready)
    fut = cli.call_async(SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()]))
    assert spin_until(rig.ex, fut.done)
    rig.probe.destroy_client(cli)
    return fut.result().results[0]


def test_parameter_change_next_cycle_and_refusal(rig):
    vel = BackwardDifference(T_VEL)
    imp = DEFAULT_IMP
    k = 0

    def cycle(imp_expected, ff=True):
        nonlocal k
        q, f, x0 = inputs(k)
        rig.send(k * T_NS, q, f, x0)
        assert rig.wait_tau(k + 1)
        out = impedance_law(q, vel.update(q), f, x0, imp_expected, ff, MODEL)
        np.testing.assert_array_equal(rig.tau[k], out.torque)
        k += 1

    cycle(imp)
    cycle(imp)
    r = _set(rig, "K", [120.0, 10.0, 10.0, 80.0])
    assert r.successful, r.reason
    imp = Impedance.from_lists([0.8, 0.0, 0.0, 0.8], [3.0, 0.0, 0.0, 3.0], [120.0, 10.0, 10.0, 80.0])
    cycle(imp)  # the very next cycle uses the new K
    r = _set(rig, "M", [0.5, 0.5])  # a diagonal of 2
    assert r.successful, r.reason
    imp = Impedance.from_lists([0.5, 0.5], [3.0, 0.0, 0.0, 3.0], [120.0, 10.0, 10.0, 80.0])
    cycle(imp)
    r = _set(rig, "force_feedback", False)
    assert r.successful
    cycle(imp, ff=False)
    for name, bad, word in [
        ("M", [1.0, 2.0, 2.0, 1.0], "positive definite"),  # symmetric, eigenvalue -1
        ("M", [0.8, 0.1, 0.0, 0.8], "symmetric"),
        ("K", [-1.0, 0.0, 0.0, 65.0], "K"),
        ("B", [3.0, float("nan"), float("nan"), 3.0], "B"),
        ("K", [1.0, 2.0, 3.0], "K"),  # wrong length
        ("model.i12_kgm2", 0.5, "i12_kgm2"),  # I(q) not positive definite
        ("stale_cycles", 0, "stale_cycles"),
        ("mode", "fast", "mode"),
    ]:
        r = _set(rig, name, bad)
        assert not r.successful, name
        assert word in r.reason, (name, r.reason)
    assert list(rig.node.get_parameter("M").value) == [0.5, 0.5]  # old value kept
    assert list(rig.node.get_parameter("K").value) == [120.0, 10.0, 10.0, 80.0]
    cycle(imp, ff=False)  # and still used


BAD_INPUTS = [
    ("pots", [float("nan"), 2.0]),
    ("pots", [0.5, float("inf")]),
    ("pots", [0.5, 2.0, 1.0]),  # wrong size
    ("pots", [0.5]),
    ("joy", [float("nan"), 0.0]),
    ("joy", [0.0, -float("inf")]),
    ("x0", [float("inf"), 0.3]),
    ("x0", [0.0, float("nan")]),
]


def test_bad_inputs_never_give_nan_or_out_of_range_torque(rig):
    k = 0
    limit = 8.5  # N m, the D/A range and the YAML's torque_limit_nm
    # Lockstep: a bad input is refused and treated as missing, so that sample waits; the rig
    # then moves on. Interleave bad samples with good ones and absurd-but-finite ones.
    for i, (which, bad) in enumerate(BAD_INPUTS * 2):
        q, f, x0 = inputs(k)
        vals = {"pots": list(q), "joy": list(f), "x0": list(x0)}
        vals[which] = bad
        rig.send(k * T_NS, vals["pots"], vals["joy"], vals["x0"])
        k += 1
        q, f, x0 = inputs(k)
        rig.send(k * T_NS, q, f, x0 + (1e3 if i % 2 else 0.0))  # 1 km from the tip: torque clipped
        k += 1
    assert spin_until(rig.ex, lambda: sum(c["refused"] for c in rig.node.counts["topics"].values())
                      == 2 * len(BAD_INPUTS)
                      and rig.node.counts["samples_skipped"] + len(rig.tau) >= k - 1)
    rig.settle(0.3)
    taus = np.array(rig.tau)
    assert len(taus) > 0 and np.all(np.isfinite(taus)) and np.all(np.abs(taus) <= limit)
    assert rig.node.counts["clipped"] > 0
    counts = rig.node.counts["topics"]
    assert counts["/rig/joint_pots"]["refused"] == 8 and counts["/rig/joystick"]["refused"] == 4
    assert counts["/virtual_position"]["refused"] == 4
    # Stats go out every stats_period_s (1 s) with the same counters.
    assert spin_until(rig.ex, lambda: len(rig.stats) > 0, 3.0)
    assert rig.stats[-1]["topics"]["/rig/joint_pots"]["refused"] == 8


def test_lockstep_stale_x0_zero_torque_then_recovery(rig):
    q, f, x0 = np.array([0.5, 2.0]), np.array([0.4, -0.2]), np.array([0.02, 0.3])
    k = 0
    rig.send(k * T_NS, q, f, x0)
    assert rig.wait_tau(1)
    expected = impedance_law(q, np.zeros(2), f, x0, DEFAULT_IMP, True, MODEL).torque  # constant q: q' = 0
    np.testing.assert_array_equal(rig.tau[0], expected)
    # x0 stops. The first stale_cycles (3) samples wait for it (the rig, after its timeout,
    # moves on: the next sample's arrival); from then on each sample is answered at once, zero.
    for _ in range(3):
        k += 1
        rig.send(k * T_NS, q, f)
        rig.settle(0.1)
        assert len(rig.tau) == 1, "must wait for x0 while not yet stale"
    for j in range(3):
        k += 1
        rig.send(k * T_NS, q, f)
        assert rig.wait_tau(2 + j)
        np.testing.assert_array_equal(rig.tau[-1], [0.0, 0.0])
        assert state_dict(rig.state[-1])["stale"] == 1.0
    assert rig.node.stale and rig.node.counts["samples_skipped"] == 3
    # x0 returns (late, for the sample just answered); the next sample is controlled again.
    rig.send(k * T_NS, x0=x0)
    assert spin_until(rig.ex, lambda: not rig.node.stale)
    k += 1
    rig.send(k * T_NS, q, f, x0, order=("pots", "joy", "x0"))
    assert rig.wait_tau(5)
    np.testing.assert_array_equal(rig.tau[-1], expected)
    assert state_dict(rig.state[-1])["stale"] == 0.0


def _answers(rig):
    """(stamp ns, torque or None, state dict) per state message. The state's stamp is t_k in s as a
    float64 (about 0.1 us resolution at wall-clock epochs), so it is matched to the exact stamp of
    a torque label or a sent sample within 1 us (samples are 9 ms apart)."""
    tau_by_stamp = dict(zip(rig.tau_stamps, rig.tau))
    known = sorted(set(rig.tau_stamps) | set(rig.sent_stamps))
    out = []
    for m in rig.state:
        st = state_dict(m)
        s = int(round(st["stamp"] * 1e9))
        near = [k for k in known if abs(k - s) < 1000]
        s = near[0] if near else s
        out.append((s, tau_by_stamp.get(s), st))
    return out


def _answer_of(rig, s):
    """Spin until sample s's state (and its torque, unless skipped) are in; return its answer."""
    def find():
        a = [x for x in _answers(rig) if x[0] == s]
        return a if a and (a[0][2]["skipped"] == 1.0 or s in rig.tau_stamps) else []
    assert spin_until(rig.ex, lambda: bool(find())), f"no answer for stamp {s}"
    (a,) = find()
    return a


def _offline(mode, **cfg_overrides):
    """The same inputs through a fresh core (the reference the node must equal)."""
    from impedance_controller.cycle import ControllerCycle
    from impedance_controller.params import ControllerConfig, default_params

    values = default_params()
    values.update(mode=mode, **cfg_overrides)
    return ControllerCycle(ControllerConfig.from_params(values))


def test_realtime_watchdog_then_same_sample_answers_by_stamp(inproc_ros):
    """Realtime: zero torque while no pots; then each sample answered from its own pots, joystick
    and x0 (sent with the sample's stamp, as trajectory_virtual does), in any order."""
    rig = Rig(inproc_ros, overrides=[("mode", "realtime")])
    try:
        assert isinstance(rig.node.core, ControllerCycle)
        assert rig.wait_tau(3)  # no pots at all: the watchdog commands zero torque each cycle
        assert all(np.array_equal(t, [0.0, 0.0]) for t in rig.tau)
        assert state_dict(rig.state[-1])["stale"] == 1.0
        orders = [("joy", "x0", "pots"), ("x0", "pots", "joy"), ("pots", "joy", "x0")]
        vel = BackwardDifference(T_VEL)
        base = 10**18  # wall-clock-like stamps (realtime: t_0 + k T)
        expected = {}
        for k in range(12):
            q, f, x0 = inputs(k)
            s = base + k * T_NS
            rig.send(s, q, f, x0, order=orders[k % 3])
            expected[s] = impedance_law(q, vel.update(q), f, x0, DEFAULT_IMP, True, MODEL).torque
            assert spin_until(rig.ex, lambda: s in rig.tau_stamps), f"no torque for sample {k}"
        ours = lambda: [a for a in _answers(rig) if a[0] in expected]  # noqa: E731 - not the watchdog's
        assert spin_until(rig.ex, lambda: len(ours()) >= 12)  # the states too
        got = {s: t for s, t, st in ours()}
        assert sorted(got) == sorted(expected)
        for s, tau in expected.items():
            np.testing.assert_array_equal(got[s], tau, err_msg=f"sample {(s - base) // T_NS}")
        c = rig.node.counts
        assert c["cycles"] == 12 and c["samples_skipped"] == 0 and not rig.node.stale, c
    finally:
        rig.close()


def test_realtime_deadline_superseded_stale_and_recovery(inproc_ros):
    """Realtime: a sample missing x0 at input_deadline_s gets no torque and a state with skipped = 1;
    its x0 later is ignored; after stale_cycles such samples zero torque at once; a sample whose
    joystick comes after the next sample is complete is superseded, never mixed."""
    rig = Rig(inproc_ros, overrides=[("mode", "realtime"), ("input_deadline_s", 0.05)])
    try:
        base = 10**18
        q, f, x0 = np.array([0.5, 2.0]), np.array([0.4, -0.2]), np.array([0.02, 0.3])
        s0 = base
        rig.send(s0, q, f, x0)
        assert _answer_of(rig, s0)[2]["stale"] == 0.0
        for k in (1, 2, 3):  # x0 missing: each given up at the deadline
            s = base + k * T_NS
            rig.send(s, q, f)
            a = _answer_of(rig, s)
            assert a[1] is None and a[2]["skipped"] == 1.0 and a[2]["stale"] == 0.0, a
        rig.send(base + 1 * T_NS, x0=x0)  # late x0 for a given-up sample: ignored
        assert spin_until(rig.ex, lambda: rig.node.counts["repeats_ignored"] == 1)
        assert rig.node.stale and rig.node.counts["samples_incomplete"] == 3
        s4 = base + 4 * T_NS
        rig.send(s4, q, f)  # stale: answered at once with zero torque
        a = _answer_of(rig, s4)
        np.testing.assert_array_equal(a[1], [0.0, 0.0])
        assert a[2]["stale"] == 1.0 and a[2]["skipped"] == 0.0
        rig.send(s4, x0=x0)  # its x0 after all: the data are back (sample 6 below is controlled)
        assert spin_until(rig.ex, lambda: rig.node.counts["topics"]["/virtual_position"]["received"] == 3)
        # sample 5 gets pots and x0; sample 6 is complete before sample 5's joystick comes
        s5, s6 = base + 5 * T_NS, base + 6 * T_NS
        q5, f5, x5 = inputs(5)
        q6, f6, x6 = inputs(6)
        rig.send(s5, q5, None, x5)
        assert spin_until(rig.ex, lambda: rig.node.counts["topics"]["/virtual_position"]["received"] == 4)
        rig.send(s6, q6, f6, x6)
        a6 = _answer_of(rig, s6)
        rig.send(s5, f=f5)
        assert spin_until(rig.ex, lambda: rig.node.counts["repeats_ignored"] == 2)
        a5 = _answer_of(rig, s5)
        assert a5[1] is None and a5[2]["skipped"] == 1.0 and s5 not in rig.tau_stamps
        ans = {s6: a6}
        # sample 6: q' = 0 (the previous complete sample is 0, six cycles back), its own joystick
        np.testing.assert_array_equal(ans[s6][1],
                                      impedance_law(q6, np.zeros(2), f6, x6, DEFAULT_IMP, True, MODEL).torque)
        c = rig.node.counts
        assert (c["samples_incomplete"], c["samples_superseded"], c["samples_skipped"]) == (3, 1, 4), c
        assert c["cycles"] == 2 and c["zero_torque_stale"] >= 1, c
        # the stats carry the core's counters
        rig.node.publish_stats()
        assert spin_until(rig.ex, lambda: rig.stats and rig.stats[-1]["samples_superseded"] == 1)
        assert rig.stats[-1]["realtime_priority_granted"] == 0
    finally:
        rig.close()


def test_realtime_deadline_after_a_stall_takes_what_has_arrived(inproc_ros):
    """The controller stalls past a sample's deadline while its x0 reaches the reader: at the
    deadline the node first takes that x0, so the sample is answered, not given up (the executor
    would run the overdue timer before the ready subscription)."""
    rig = Rig(inproc_ros, overrides=[("mode", "realtime")])
    try:
        base = 10**18
        q, f, x0 = inputs(0)
        rig.send(base, q, f)
        topics = rig.node.counts["topics"]
        assert spin_until(rig.ex, lambda: topics["/rig/joystick"]["received"] == 1
                          and topics["/rig/joint_pots"]["received"] == 1)
        rig.send(base, x0=x0)
        time.sleep(0.05)  # the stall: 50 ms > input_deadline_s (6 ms) without spinning
        a = _answer_of(rig, base)
        assert a[2]["skipped"] == 0.0 and a[2]["stale"] == 0.0, a
        np.testing.assert_array_equal(a[1], impedance_law(q, np.zeros(2), f, x0, DEFAULT_IMP, True, MODEL).torque)
        assert rig.node.counts["samples_incomplete"] == 0
    finally:
        rig.close()


def test_lockstep_sim_time_from_the_pots_not_a_clock_reader(inproc_ros):
    """use_sim_time in lockstep: no /clock reader (rig_bus.fastpath.own_sim_clock); the node's ROS time
    is the stamp of the latest pots, as the rig's /clock would have set it."""
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState

    from impedance_controller.node import POTS, ImpedanceControllerNode

    node = ImpedanceControllerNode(context=inproc_ros, parameter_overrides=[Parameter("use_sim_time", value=True)])
    try:
        assert "/clock" not in [s.topic_name for s in node.subscriptions]
        m = JointState(name=["q1", "q2"], position=[0.5, 2.0])
        m.header.stamp.sec, m.header.stamp.nanosec = 3, 9_000_000
        node._on_input(POTS, m)
        assert node.get_clock().now().nanoseconds == 3_009_000_000
    finally:
        node.destroy_node()


def test_lockstep_node_counters_are_the_cores(rig):
    """Lockstep: the node's answers and counters equal a fresh core fed the same inputs."""
    from impedance_controller.cycle import JOY, POTS, X0

    ref = _offline("lockstep")
    k = 0
    for k in range(6):
        q, f, x0 = inputs(k)
        if k == 2:  # sample 2 never gets x0: the rig moves on
            rig.send(k * T_NS, q, f)
            ref.offer(POTS, k * T_NS, q)
            ref.offer(JOY, k * T_NS, f)
            rig.settle(0.1)
            continue
        rig.send(k * T_NS, q, f, x0)
        want = None
        for kind, v in ((X0, x0), (POTS, q), (JOY, f)):
            got = ref.offer(kind, k * T_NS, v)
            if got:
                want = got[0]
        assert spin_until(rig.ex, lambda: k * T_NS in rig.tau_stamps)
        np.testing.assert_array_equal(rig.tau[rig.tau_stamps.index(k * T_NS)], want.torque)
    rig.settle(0.1)
    mine = {key: v for key, v in rig.node.counts.items()
            if key not in ("topics", "published", "realtime_priority_granted")}
    assert mine == ref.counts and ref.counts["samples_skipped"] == 1


def test_console_script_answers_and_publishes_final_stats(child_env, tmp_path):
    """Subprocess: bad start-up parameter exits non-zero; a good one answers and, on SIGINT, sends stats."""
    exe = str(VENV_BIN / "impedance_controller")
    r = subprocess.run([exe, "--ros-args", "-p", "K:=[1.0, 2.0, 3.0]"], env=child_env,
                       capture_output=True, text=True, timeout=30)
    assert r.returncode != 0 and "K" in r.stderr
    import os

    import rclpy

    os.environ["ROS_DOMAIN_ID"] = child_env["ROS_DOMAIN_ID"]
    proc = subprocess.Popen([exe, "--ros-args", "-p", "stats_period_s:=100.0"], env=child_env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    rig = None
    try:
        rig_probe = _ProbeOnly(ctx)
        rig = rig_probe
        q, f, x0 = inputs(0)
        rig.send(0, q, f, x0)
        assert rig.wait_tau(1, 20.0)
        np.testing.assert_array_equal(
            rig.tau[0], impedance_law(q, np.zeros(2), f, x0, DEFAULT_IMP, True, MODEL).torque)
        proc.send_signal(signal.SIGINT)
        assert spin_until(rig.ex, lambda: len(rig.stats) >= 1, 10.0), "no final stats"
        assert rig.stats[-1]["published"]["/rig/torque_cmd"] == 1
        assert rig.stats[-1]["topics"]["/rig/joint_pots"]["received"] == 1
        assert proc.wait(timeout=15) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if rig is not None:
            rig.close()
        rclpy.try_shutdown(context=ctx)


class _ProbeOnly(Rig):
    """The fake rig without an in-process controller (the controller is a subprocess)."""

    def __init__(self, ctx):
        from geometry_msgs.msg import PointStamped, WrenchStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray, String

        from impedance_controller.node import KEPT_QOS, QOS

        self.node = None
        self.probe = Node("fake_rig", context=ctx)
        self.pub = {
            "pots": self.probe.create_publisher(JointState, "/rig/joint_pots", QOS),
            "joy": self.probe.create_publisher(WrenchStamped, "/rig/joystick", QOS),
            "x0": self.probe.create_publisher(PointStamped, "/virtual_position", QOS),
        }
        self.tau, self.state, self.stats = [], [], []
        self.tau_stamps, self.sent_stamps = [], set()
        # transient_local as the controller's writers (KEPT_QOS): an answer sent before its writer has
        # matched these readers (discovery is not symmetric in time) still comes
        self.probe.create_subscription(Float64MultiArray, "/rig/torque_cmd", self._on_tau, KEPT_QOS)
        self.probe.create_subscription(Float64MultiArray, "/impedance_controller/state", self.state.append, KEPT_QOS)
        self.probe.create_subscription(String, "/impedance_controller/stats",
                                       lambda m: self.stats.append(json.loads(m.data)), QOS)
        self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(self.probe)
        assert spin_until(self.ex, lambda: all(p.get_subscription_count() >= 1 for p in self.pub.values())
                          and self.probe.count_subscribers("/rig/joint_pots") >= 1
                          and self.probe.count_publishers("/rig/torque_cmd") >= 1
                          and self.probe.count_publishers("/impedance_controller/stats") >= 1, 30.0)
        self.JointState, self.WrenchStamped, self.PointStamped = JointState, WrenchStamped, PointStamped

    def close(self):
        self.ex.shutdown()
        self.probe.destroy_node()


def test_realtime_priority_asked_for_logged_and_reported(child_env, tmp_path):
    """realtime_priority: SCHED_FIFO asked for at start; what the OS granted is logged, in effect
    on the process's threads and in the final stats; refused, the node runs on."""
    import os

    exe = str(VENV_BIN / "impedance_controller")
    log = tmp_path / "controller.log"
    with open(log, "w") as fh:
        proc = subprocess.Popen([exe, "--ros-args", "-p", "mode:=realtime", "-p", "realtime_priority:=3"],
                                env=child_env, stdout=subprocess.DEVNULL, stderr=fh, text=True)
    try:
        # Wait for the node's own word on the priority: thread counts say nothing (numpy's BLAS
        # threads come up at import, long before the node exists and handles SIGINT).
        policy = None
        wait_for_log(log, "SCHED_FIFO", 30.0, proc)
        # then for the end of its start (its DDS bindings are logged once the node is made): the threads
        # read below are the running node's, not a start-up still making some
        wait_for_log(log, "DDS participant listening on", 30.0, proc)
        policy = {os.sched_getscheduler(int(t)) for t in os.listdir(f"/proc/{proc.pid}/task")}
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=15)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = log.read_text()
    assert proc.returncode == 0, err
    stats = json.loads(err.split("impedance_controller: stats ", 1)[1].splitlines()[0])
    if "SCHED_FIFO priority 3 granted" in err:
        assert stats["realtime_priority_granted"] == 3 and policy == {os.SCHED_FIFO}, (policy, err)
    else:
        assert "SCHED_FIFO refused" in err and stats["realtime_priority_granted"] == 0, err
