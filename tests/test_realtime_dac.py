"""In realtime a torque reaches the arm at its sample's D/A instant t_k + delay, not when it arrives.

The realtime rig, trajectory_virtual and the realtime controller run in this process (one executor,
the rig's converter clock driving it) for RUN_S of wall time, a probe recording /rig/truth/joints:
the true q, q' and the D/A output held from each instant on (effort). The rig core alone then
replays those D/A outputs with the configured delay: the command the truth at t_j shows on the
output was handed to the core at the sample it answers, t_j - delay, as the realtime loop hands it
(rig.command(tau, sample_t=t_k)); the physics must give the recorded q and q' at every published
instant, to 1e-9. A realtime rig whose D/A applied each command at once (at t_k, the start of the
cycle in which it arrived) shows the same effort at each instant and passes every other realtime
test; its arm moves a cycle early and the replay departs from its truth. That the replay tells the
two apart in this very run is checked too: replayed with each command on the D/A from the start of
the cycle it answers (what such a rig does), it must differ.
Missed commands, watchdog trips and overruns change nothing: the replay takes the D/A outputs the
truth shows (an instant skipped by an overrun has no truth; its output is the next instant's).
"""
from __future__ import annotations

import time

import numpy as np
import pytest

pytestmark = pytest.mark.graph

rclpy = pytest.importorskip("rclpy")
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from rig_bus.stamp import to_ns  # noqa: E402

RUN_S = 3.0  # wall (= rig) time of the run
TOL = 1e-9  # rad, rad/s: the replay is the same arithmetic


def _run(ctx) -> tuple[object, int, dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]], dict]:
    """The realtime graph in-process; (rig config, t_0, stamp -> (q, q', effort) of the truth, rig stats)."""
    from impedance_controller.node import ImpedanceControllerNode
    from rig_sim.node import QOS, RigNode
    from trajectory_virtual.node import TrajectoryVirtualNode

    rig = RigNode(context=ctx, parameter_overrides=[
        Parameter("mode", value="realtime"), Parameter("autostart", value=True),
        Parameter("duration_s", value=RUN_S), Parameter("start.wait_for_readers", value="trajectory_virtual,probe"),
        Parameter("markers", value=False)])
    trj = TrajectoryVirtualNode(context=ctx)
    ctl = ImpedanceControllerNode(context=ctx, parameter_overrides=[Parameter("mode", value="realtime")])
    probe = Node("probe", context=ctx)
    truth: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    probe.create_subscription(JointState, "/rig/truth/joints", lambda m: truth.setdefault(
        to_ns(m.header.stamp), (np.array(m.position), np.array(m.velocity), np.array(m.effort))), QOS)
    probe.create_subscription(JointState, "/rig/joint_pots", lambda m: None, QOS)  # a start reader
    from builtin_interfaces.msg import Time
    from rig_sim.node import RUN_START_QOS
    probe.create_subscription(Time, "/rig/run_start", lambda m: None, RUN_START_QOS)
    ex = SingleThreadedExecutor(context=ctx)
    for n in (rig, trj, ctl, probe):
        ex.add_node(n)
    try:
        rig.run_realtime(ex)
        n_pub = rig.counts["/rig/truth/joints"]
        end = time.monotonic() + 10.0
        while len(truth) < n_pub and time.monotonic() < end:  # the last truth messages to the probe
            ex.spin_once(timeout_sec=0.05)
        st = rig.stats()
        cfg = rig.cfg
    finally:
        ex.shutdown()
        for n in (rig, trj, ctl, probe):
            n.destroy_node()
    assert len(truth) == n_pub, (len(truth), n_pub)
    return cfg, st["t0_ns"], truth, st


def replay_error(cfg, t0_ns: int, truth: dict, shift: int = 0) -> float:
    """Largest |q - q_truth|, |q' - q'_truth| when the rig core alone (the configured delay) puts out over
    each cycle [t_j, t_j+1) the D/A output the truth shows at t_(j+shift). shift 0: the output held from
    t_j on, as the truth says; 1: the next instant's, i.e. each command on the D/A from the start of
    the cycle it answers (a D/A at once, the delay of a whole cycle lost)."""
    from rig_sim.rig import Rig

    T = cfg.cycle_ns
    m = cfg.delay_ns // T  # the command handed to the core at t_k goes out at t_(k+m)
    ks = sorted((s - t0_ns) // T for s in truth)
    assert all((s - t0_ns) % T == 0 for s in truth)
    # the D/A output held over [t_j, t_j+1): the truth's at t_j; at an instant skipped, the next instant's
    out: dict[int, np.ndarray] = {}
    nxt = None
    for j in range(ks[-1], -1, -1):
        if t0_ns + j * T in truth:
            nxt = truth[t0_ns + j * T][2]
        out[j] = nxt
    rig = Rig(cfg)
    err = 0.0
    for k in range(ks[-1] - m - shift):
        rig.command(out[k + m + shift], sample_t=rig.t)  # goes out at t_(k+m)
        rig.advance_cycle()
        s = t0_ns + (k + 1) * T
        if s in truth:
            tr = rig.truth()
            q, qd, _ = truth[s]
            err = max(err, float(np.abs(tr.q - q).max()), float(np.abs(tr.qd - qd).max()))
    return err


@pytest.mark.timeout(120)
def test_realtime_torque_reaches_the_arm_at_its_da_instant(inproc_ros):
    cfg, t0, truth, st = _run(inproc_ros)
    # a delay of whole cycles, at least one: the output over [t_j, t_j+1) is then decided by the commands
    # the rig took by t_j, all in the truth it publishes at t_j (its effort)
    assert cfg.delay_ns >= cfg.cycle_ns and cfg.delay_ns % cfg.cycle_ns == 0, "the rig reference's delay"
    assert np.array_equal(truth[t0][2], np.zeros(2)), "the D/A starts at zero"
    efforts = np.array([truth[s][2] for s in sorted(truth)])
    assert np.ptp(efforts, axis=0).max() > 0.05, ("the run moved the D/A (else no timing shows)", st)
    on_time = replay_error(cfg, t0, truth)
    at_once = replay_error(cfg, t0, truth, shift=1)
    print(f"replay: {len(truth)} instants, max error with the delay {on_time:.3g}, with the D/A at once "
          f"{at_once:.3g}; missed {st['commands_missed']}, overruns {st['overruns']}")
    assert on_time <= TOL, f"the arm did not move as a D/A switching at t_k + delay moves it: {on_time:.3g}"
    assert at_once > 1e3 * TOL, f"this run cannot tell a D/A at once from one at t_k + delay: {at_once:.3g}"
