"""The reference third-party controller (examples/jt_controller.py) against the real rig.

rig_sim, trajectory_virtual, the example and `hogan-record --all` as separate processes, in
lockstep (3 s simulated) and in realtime (5 s), each bag analysed with `hogan-analyze` (which works
from the rig's own topics: there is no /impedance_controller/state). Checked:

- lockstep: every sample answered exactly once, no missed, late or refused command;
- realtime (what holds on a loaded machine): every command names a sample the rig took, none twice,
  more than 90 % of the samples answered, the rig's start waits meant no watchdog trip;
- both: every torque in the bag recomputed from that sample's pots and x0 alone (the law of
  docs/controller-interface.md, written again here) to 1e-9 N m, and the free-motion tracking error
  |x_tip_true - x0| within the bound `tracking_bound` derives for the example's K and B.

The bound (docs/controller-interface.md, "What the example should track to"): before the first
contact, with e = x0 - x and the arm's end-point inertia Lambda(q) (eigenvalues m in [0.31, 1.28] kg
along the free part of the circle, joystick tip included), the closed loop of the Jacobian-transpose
law is, to first order,

    m e'' + B e' + K e = m x0'' + B x0' + d,      e(0) = 0, e'(0) = 0 (the arm starts at rest at x0(0))

1. e_lin: the response to m x0'' + B x0' (the lag of a mass-spring-damper following the circle:
   about B |x0'| / K = 10 x 0.157 / 200 = 7.9 mm at full speed), computed from the trajectory's
   profile for m over Lambda's range, the largest at each instant;
2. d, each bounded along the path, through ||h||_1 of h = 1/(m s^2 + B s + K) (the L1 norm, so
   |e_d| <= ||h||_1 sup |d|): the velocity-product terms Lambda (J' q' - J I^-1 C q'); joint friction
   (viscous + Coulomb on three joints, the elbow's on q2 - q1) and the D/A's rounding, through J^-T;
   the delay (the torque out at t comes from sample t_k with t - t_k in [delay, delay + T], and the
   backward difference is the mean velocity over [t_k - T, t_k]): K sup|e'| (delay + T) + B sup|x''|
   (delay + 2 T);
3. pot quantisation, eps = (l1 + l2) LSB / 2 at the tip: the law sees x + eps and its difference,
   |e| <= ||(B s + K) h||_1 eps.
SAFETY = 1.25 (fixed before any run) covers the second-order terms: Lambda's anisotropy and its
change along the path, d evaluated on x0's path rather than the arm's. Neglected: the joystick's
deflection in free motion (m_tip |x''| / k < 1 um) and the speed limit (|q'| < 1 rad/s << 10 rad/s).
"""
from __future__ import annotations

import json
import math
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from rig_bus.stamp import to_ns

pytestmark = pytest.mark.graph

rclpy = pytest.importorskip("rclpy")
from helpers import REPO, T_NS, VENV_BIN, json_line, spin_until, start_node, wait_for_log  # noqa: E402
from hogan_lab.bags.bagio import open_bag  # noqa: E402
from hogan_lab.running.graphwait import wait_connected  # noqa: E402
from hogan_lab.running.process import NodeProcess  # noqa: E402
from hogan_lab.base.nodeparams import default_params  # noqa: E402
from impedance_controller.arm_model import ArmModel  # noqa: E402
from rig_sim.config import RigConfig  # noqa: E402
from rig_sim.mechanism import absolute_inertias, inverse_kinematics  # noqa: E402
from trajectory_virtual.profiles import profile_from_params  # noqa: E402

EXAMPLE = REPO / "examples" / "jt_controller.py"
K_NPM, B_NSPM = 200.0, 10.0  # the example's gains in this test (examples/jt_controller.py's parameters)
RIG = RigConfig.default()
PROFILE = profile_from_params(default_params("trajectory_virtual"))
SAFETY = 1.25
TOL_NM = 1e-9


# ---- the derived bound --------------------------------------------------------------------------------
def _l1(num: list[float], den: list[float], dt: float, t_end: float = 10.0) -> float:
    from scipy import signal as sps

    t = np.arange(0.0, t_end, dt)
    return float(np.abs(sps.impulse(sps.lti(num, den), T=t)[1]).sum() * dt)


def tracking_bound(K: float, B: float, t: np.ndarray, rig: RigConfig = RIG) -> tuple[np.ndarray, dict[str, float]]:
    """A bound on |x_tip_true - x0| (m) at the instants t (s) of free motion, and each term's maximum (m).

    Derived in the module's docstring from the rig's configuration, the profile and K, B only.
    """
    from scipy import signal as sps

    arm = rig.arm
    dt = 0.0005
    tg = np.arange(0.0, float(t.max()) + 0.1, dt)
    x0 = np.array([PROFILE.position(s) for s in tg])
    v0 = np.gradient(x0, dt, axis=0)
    a0 = np.gradient(v0, dt, axis=0)
    inert = absolute_inertias(rig, include_tip=True)
    true = ArmModel.from_dict(dict(l1_m=arm.l1_m, l2_m=arm.l2_m, singular_sigma_m=0.02,
                                   **dict(zip(("i11_kgm2", "i22_kgm2", "i12_kgm2"), inert))))
    lsb = rig.adc.pot_range_rad / 2 ** rig.adc.pot_bits
    dac_lsb = 2 * rig.dac.full_scale_nm / 2 ** rig.dac.bits
    cc, cv = arm.friction_coulomb_nm, arm.friction_viscous_nms
    m_lo, m_hi, d_cor, d_fric = np.inf, 0.0, 0.0, 0.0
    for i in range(0, len(tg), 10):
        q = np.array(inverse_kinematics(arm.l1_m, arm.l2_m, tuple(x0[i])))
        J = true.jacobian(q)
        qd = np.linalg.solve(J, v0[i])
        lam = true.endpoint_inertia(q)
        ev = np.linalg.eigvalsh(lam)
        m_lo, m_hi = min(m_lo, ev[0]), max(m_hi, ev[1])
        vp = true.jdot_qdot(q, qd) - J @ np.linalg.solve(true.inertia(q), true.coriolis(q, qd))
        d_cor = max(d_cor, float(np.linalg.norm(lam @ vp)))
        elbow = cc + cv * abs(qd[1] - qd[0])
        tau_f = np.array([cc + cv * abs(qd[0]) + elbow, cc + cv * abs(qd[1]) + elbow]) + dac_lsb / 2
        d_fric = max(d_fric, float(np.linalg.norm(np.linalg.inv(J).T, 2) * np.linalg.norm(tau_f)))
    masses = np.linspace(m_lo, m_hi, 9)
    e_lin = np.zeros(len(tg))
    sup_ed, sup_xdd = 0.0, 0.0
    for m in masses:  # 1. the lag of the mass-spring-damper following x0
        sys_e = sps.lti([m, B, 0.0], [m, B, K])  # e = x0 - x from x0
        e = np.column_stack([sps.lsim(sys_e, x0[:, j] - x0[0, j], tg)[1] for j in range(2)])
        e_lin = np.maximum(e_lin, np.linalg.norm(e, axis=1))
        ed = np.gradient(e, dt, axis=0)
        sup_ed = max(sup_ed, float(np.linalg.norm(ed, axis=1).max()))
        sup_xdd = max(sup_xdd, float(np.linalg.norm(a0 - np.gradient(ed, dt, axis=0), axis=1).max()))
    T, delay = rig.timing.cycle_s, rig.timing.delay_s
    d_delay = K * sup_ed * (delay + T) + B * sup_xdd * (delay + 2 * T)
    h1 = max(_l1([1.0], [m, B, K], dt) for m in masses)
    g1 = max(_l1([B, K], [m, B, K], dt) for m in masses)
    eps = (arm.l1_m + arm.l2_m) * lsb / 2
    terms = {"lag": float(e_lin.max()), "velocity_products": h1 * d_cor, "friction_dac": h1 * d_fric,
             "delay": h1 * d_delay, "pot_adc": g1 * eps}
    const = sum(v for k, v in terms.items() if k != "lag")
    bound = SAFETY * (np.interp(t, tg, e_lin) + const)
    terms.update(m_min_kg=float(m_lo), m_max_kg=float(m_hi))
    return bound, terms


# ---- running it --------------------------------------------------------------------------------------
def _wait_for_graph(env: dict, procs: dict[str, NodeProcess], links: dict[str, tuple[str, ...]]) -> None:
    """Wait (an in-test node in the run's domain) until each topic has the named subscriber nodes, then
    start the lockstep rig (its ~/start service)."""
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=int(env["ROS_DOMAIN_ID"]))
    try:
        node = rclpy.create_node("example_probe", context=ctx)
        ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
        ex.add_node(node)

        def alive() -> list[str]:
            for p in procs.values():
                assert p.alive(), f"{p.name} died:\n{p.tail(30)}"
            return []
        wait_connected(node, ex.spin_once, {t: (None, subs) for t, subs in links.items()}, 30.0, check=alive)
        from std_srvs.srv import Trigger

        cli = node.create_client(Trigger, "/rig_sim/start")
        assert cli.wait_for_service(timeout_sec=10.0), "no /rig_sim/start"
        fut = cli.call_async(Trigger.Request())
        spin_until(ex, fut.done, 10.0, what="/rig_sim/start")
        assert fut.result().success, fut.result().message
        ex.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def run_example(mode: str, duration_s: float, tmp: Path, env: dict) -> dict:
    """The four processes; returns the bag path and every node's final stats."""
    bag = tmp / "bag"
    lock = mode == "lockstep"
    rec = [str(VENV_BIN / "hogan-record"), "--all", "-o", str(bag)] + (["--use-sim-time"] if lock else [])
    argv = {
        "recorder": rec,
        "trajectory_virtual": [str(VENV_BIN / "trajectory_virtual"), "--ros-args", "-p", f"use_sim_time:={lock}"],
        "jt_controller": [sys.executable, str(EXAMPLE), "--ros-args", "-p", f"K_npm:={K_NPM}",
                          "-p", f"B_nspm:={B_NSPM}"],
        "rig_sim": [str(VENV_BIN / "rig_sim"), "--ros-args", "-p", f"mode:={mode}", "-p", f"duration_s:={duration_s}"]
        + ([] if lock else ["-p", "start.wait_for_readers:=trajectory_virtual",
                            "-p", "start.wait_for_recorders:=hogan_recorder", "-p", "autostart:=true"]),
    }
    procs: dict[str, NodeProcess] = {}
    try:
        for name in ("recorder", "trajectory_virtual", "jt_controller", "rig_sim"):
            procs[name] = start_node(name, argv[name], tmp / "logs", env)
        if lock:  # the rig starts (its ~/start service) once everyone reads what they need
            _wait_for_graph(env, procs, {
                "/clock": ("trajectory_virtual", "hogan_recorder"),
                "/rig/joint_pots": ("jt_controller", "hogan_recorder"),
                "/virtual_position": ("jt_controller", "hogan_recorder"),
                "/rig/torque_cmd": ("rig_sim", "hogan_recorder"),
                "/rig/truth/tip": ("hogan_recorder",), "/rig/truth/contact_force": ("hogan_recorder",)})
        procs["rig_sim"].proc.wait(duration_s * (3 if lock else 1) + 60.0)
        assert procs["rig_sim"].returncode == 0, procs["rig_sim"].tail(30)
        for name in ("jt_controller", "trajectory_virtual", "recorder"):
            assert procs[name].stop() == 0, procs[name].tail(30)
    finally:
        for p in procs.values():
            p.stop()
    logs = {n: p.log_path.read_text() for n, p in procs.items()}
    return {"bag": bag, "rig": json_line(logs["rig_sim"], "rig_sim: stats"),
            "ctrl": json_line(logs["jt_controller"], "jt_controller: stats"), "rig_log": logs["rig_sim"]}


def _stamp(m) -> int:
    return to_ns(m.header.stamp)


def recompute(bag) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray]]:
    """{sample stamp: torque in the bag} and {sample stamp: the law from that sample's pots and x0}."""
    l1, l2, T = RIG.arm.l1_m, RIG.arm.l2_m, RIG.timing.cycle_s
    pots = {_stamp(m): np.array(m.position[:2]) for _, m in bag.messages("/rig/joint_pots")}
    x0 = {_stamp(m): np.array([m.point.x, m.point.y]) for _, m in bag.messages("/virtual_position")}
    got: dict[int, np.ndarray] = {}
    for _, m in bag.messages("/rig/torque_cmd"):
        mt = re.fullmatch(r"sample_stamp_ns=(\d+)", m.layout.dim[0].label if m.layout.dim else "")
        assert mt, f"a command without the sample-stamp label: {m.layout}"
        s = int(mt.group(1))
        assert s in pots, f"a command names {s} ns, which is no sample of the rig's"
        assert s not in got, f"sample {s} ns answered twice"
        got[s] = np.array(m.data)
    want, prev = {}, None
    for s in sorted(got):
        q = pots[s]
        qd = np.zeros(2)
        if prev is not None and abs(s - prev - T_NS) <= T_NS // 2:
            qd = ((q - pots[prev] + math.pi) % (2 * math.pi) - math.pi) / T
        J = np.array([[-l1 * math.sin(q[0]), -l2 * math.sin(q[1])], [l1 * math.cos(q[0]), l2 * math.cos(q[1])]])
        x = np.array([l1 * math.cos(q[0]) + l2 * math.cos(q[1]), l1 * math.sin(q[0]) + l2 * math.sin(q[1])])
        want[s] = np.clip(J.T @ (K_NPM * (x0[s] - x) - B_NSPM * (J @ qd)), -8.5, 8.5)
        prev = s
    return got, want


def hogan_analyze(bag: Path, tmp: Path, timeout_s: float, mode: str) -> dict:
    """hogan-analyze on the bag: it must succeed from the rig's own topics (no controller state).

    Lockstep: every sample answered, no command naming no sample. Realtime: not every sample is
    answered by design (a sample whose inputs come late is given up and the rig's D/A holds the
    previous torque; the watchdog's zero commands carry the node clock, no sample's), so only what
    the rig check above asserts: more than 90 % answered, each sample counted once."""
    r = subprocess.run([str(VENV_BIN / "hogan-analyze"), str(bag), "--out", str(tmp / "analysis")],
                       capture_output=True, text=True, timeout=timeout_s)
    assert r.returncode == 0, r.stdout + r.stderr
    metrics = json.loads((tmp / "analysis" / bag.name / "metrics.json").read_text())
    parts = {p["part"]: p for p in metrics["analysis_parts"]}
    assert not parts["controller's own view"]["done"] and parts["motor torques"]["done"], parts
    n, answered, unanswered = metrics["samples_total"], metrics["samples_answered"], metrics["samples_unanswered"]
    assert answered + unanswered == n, metrics
    if mode == "lockstep":
        assert unanswered == 0 and metrics["commands_unmatched"] == 0, metrics
    else:
        assert answered > 0.9 * n, metrics
    return metrics


def free_motion(bag) -> tuple[np.ndarray, np.ndarray, dict]:
    """|x_tip_true - x0| at the samples before the first contact (from the bag: stamps relative to the
    first sample, t_0), its bound, and the bound's terms."""
    tip = {_stamp(m): np.array([m.point.x, m.point.y]) for _, m in bag.messages("/rig/truth/tip")}
    x0 = {_stamp(m): np.array([m.point.x, m.point.y]) for _, m in bag.messages("/virtual_position")}
    fc = {_stamp(m): math.hypot(m.wrench.force.x, m.wrench.force.y)
          for _, m in bag.messages("/rig/truth/contact_force")}
    s = np.array(sorted(tip))
    touching = [k for k in s if fc[k] > 0.0]
    assert touching, "the circle crosses the barrier: the arm must touch it"
    free = s[s < touching[0]]
    err = np.array([np.linalg.norm(tip[k] - x0[k]) for k in free])
    bound, terms = tracking_bound(K_NPM, B_NSPM, (free - s[0]) * 1e-9)
    return err, bound, terms


def _check_tracking(err: np.ndarray, bound: np.ndarray, terms: dict, label: str) -> None:
    over = np.flatnonzero(err > bound)
    print(f"{label}: free-motion samples {err.size}, max |x - x0| {err.max() * 1e3:.2f} mm, bound there "
          f"{bound[np.argmax(err)] * 1e3:.2f} mm, max bound {bound.max() * 1e3:.2f} mm; terms (mm) "
          + ", ".join(f"{k} {v * 1e3:.3f}" if not k.startswith("m_") else f"{k} {v:.3f}" for k, v in terms.items()))
    assert err.size > 100, "too little free motion to judge"
    assert over.size == 0, f"{over.size} samples over the bound, first at {over[0]}: {err[over[0]]:.4g} m"


@pytest.mark.timeout(120)
def test_example_controller_lockstep(tmp_path, child_env):
    out = run_example("lockstep", 3.0, tmp_path, child_env)
    rig, ctrl = out["rig"], out["ctrl"]
    assert rig["commands_missed"] == rig["commands_late"] == rig["commands_refused"] == 0, rig
    assert rig["commands_received"] == rig["cycles"] == ctrl["answered"], (rig, ctrl)
    bag = open_bag(out["bag"])
    got, want = recompute(bag)
    samples = {_stamp(m) for _, m in bag.messages("/rig/joint_pots")}
    assert set(got) == samples, f"{len(samples - set(got))} samples unanswered"
    err_nm = max(float(np.abs(got[s] - want[s]).max()) for s in got)
    assert err_nm <= TOL_NM, err_nm
    _check_tracking(*free_motion(bag), "lockstep")
    metrics = hogan_analyze(out["bag"], tmp_path, 60.0, "lockstep")
    assert metrics["samples_answered"] == metrics["samples_total"] == len(samples), metrics


@pytest.mark.timeout(120)
def test_example_controller_realtime(tmp_path, child_env):
    out = run_example("realtime", 5.0, tmp_path, child_env)
    rig = out["rig"]
    bag = open_bag(out["bag"])
    got, want = recompute(bag)  # every command names a sample the rig took, none twice
    n = rig["published"]["/rig/joint_pots"]
    assert len(got) > 0.9 * n and rig["commands_received"] > 0.9 * n, (len(got), rig)
    err_nm = max(float(np.abs(got[s] - want[s]).max()) for s in got)
    assert err_nm <= TOL_NM, err_nm
    trips = re.findall(r"watchdog: no torque command for \d+ cycles: D/A to zero at t=([0-9.]+)", out["rig_log"])
    assert not [t for t in trips if float(t) < 0.1], trips
    print(f"realtime: {n} samples, {len(got)} answered, missed {rig['commands_missed']}, late "
          f"{rig['commands_late']}, overruns {rig.get('overruns')}")
    _check_tracking(*free_motion(bag), "realtime")
    # wall-clock stamps (~1.8e9 s): analysed on the run's time, t = stamp - t_0 of the latched /rig/run_start
    metrics = hogan_analyze(out["bag"], tmp_path, 60.0, "realtime")
    how = {p["part"]: p for p in metrics["analysis_parts"]}["time base"]["how"]
    assert how.startswith("t = 0 at the rig's /rig/run_start"), how
    assert metrics["first_contact_s"] is not None and 0.0 < metrics["first_contact_s"] < 5.0, metrics


def test_example_refuses_bad_parameters(child_env):
    """A bad parameter: exit 2 within seconds, one line naming it and its unit (no ROS traffic needed)."""
    for arg, want in (("K_npm:=-1.0", "K_npm"), ("period_s:=0.0", "period_s"), ("l1_m:=1", "l1_m")):
        t = time.monotonic()
        r = subprocess.run([sys.executable, str(EXAMPLE), "--ros-args", "-p", arg], capture_output=True,
                           text=True, timeout=30, env=child_env)
        assert r.returncode == 2, (arg, r.returncode, r.stderr[-500:])
        assert f"bad parameter: parameter {want}" in r.stderr, r.stderr[-500:]
        assert time.monotonic() - t < 30


def _spinning(ctx, node_name: str, proc: NodeProcess, timeout_s: float = 30.0) -> None:
    """Wait until `node_name` answers a parameter service request: its executor is spinning. Asked again
    each second: an answer sent before the server's reply writer has matched this client is lost."""
    from rcl_interfaces.srv import ListParameters

    probe = rclpy.create_node("spin_probe", context=ctx)
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(probe)
    try:
        cli = probe.create_client(ListParameters, f"/{node_name}/list_parameters")
        spin_until(ex, cli.service_is_ready, timeout_s, f"{node_name}'s parameter services", proc)
        asked: list = []

        def answered() -> bool:
            if asked and asked[-1][1].done():
                return True
            if not asked or time.monotonic() - asked[-1][0] > 1.0:
                asked.append((time.monotonic(), cli.call_async(ListParameters.Request())))
            return False
        spin_until(ex, answered, timeout_s, f"an answer from {node_name}'s executor", proc)
    finally:
        ex.shutdown()
        probe.destroy_node()


def test_example_ends_on_sigterm_with_its_stats(tmp_path, child_env, inproc_ros):
    """SIGTERM ends the example (idle, no rig, inside its executor's spin) within 2 s, exit 0, its stats
    line on stderr."""
    p = start_node("jt_controller", [sys.executable, str(EXAMPLE)], tmp_path / "logs", child_env)
    try:
        wait_for_log(p.log_path, "ready:", 20.0, p)
        _spinning(inproc_ros, "jt_controller", p)
        t = time.monotonic()
        p.proc.send_signal(signal.SIGTERM)
        assert p.proc.wait(5.0) == 0, p.tail()
        assert time.monotonic() - t < 2.0
    finally:
        p.stop()
    assert json_line(p.log_path.read_text(), "jt_controller: stats")["answered"] == 0
