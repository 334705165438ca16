"""The real node graph: rig_sim, trajectory_virtual and impedance_controller as
separate processes (the venv's console scripts, one log each) talking over DDS.

1. lockstep, the test task, 5 s simulated: one controller cycle per sample, no NaN, torques in
   the D/A range, free-motion tracking against the ideal (hogan_lab.analysis.ideal) within a DERIVED
   bound (see `tracking_bound`), for the default rig and for the rig without joint friction;
2. the same run in realtime at 111 Hz: the controller's cycles match the rig's samples;
3. a parameter set over /impedance_controller/set_parameters mid-run is used from the very
   next cycle (bit for bit against the core); bad values are refused with a reason, old kept;
4. SIGKILL of the controller: the rig's watchdog zeroes the D/A within 3 cycles and the rig
   runs on (times out each cycle) to the end;
5. NaN / inf / wrong-size messages on every subscribed topic never give a torque outside the
   D/A range or a NaN.

In 3 and 4 an in-test node plays trajectory_virtual (x0 of the same circle on every /clock),
so that it can hold one sample back while it changes a parameter or kills the controller:
the instant of the change is then a known sample stamp. Runs 1, 2 and 5 use the real
trajectory_virtual. No fixed sleeps for discovery: matched endpoints or the graph are waited on.
"""
from __future__ import annotations

import math
import os
import signal
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.graph

rclpy = pytest.importorskip("rclpy")
from geometry_msgs.msg import PointStamped, WrenchStamped  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from helpers import T_NS, T_S, VENV_BIN, executor_env, json_line, spin_until, start_node  # noqa: E402
from hogan_lab.analysis.analyze import ideal_for, load_run  # noqa: E402
from hogan_lab.analysis.ideal import ideal_for_task  # noqa: E402
from hogan_lab.running.orchestrator import run_variant  # noqa: E402
from hogan_lab.running.process import NodeProcess  # noqa: E402
from hogan_lab.base.nodeparams import default_params  # noqa: E402
from hogan_lab.running.scenario import load_scenario, parse_scenario  # noqa: E402
from impedance_controller.arm_model import ArmModel  # noqa: E402
from impedance_controller.eq23 import BackwardDifference, Impedance, impedance_law  # noqa: E402
from impedance_controller.params import ControllerConfig  # noqa: E402
from rig_sim.config import RigConfig  # noqa: E402
from rig_sim.mechanism import absolute_inertias, inverse_kinematics  # noqa: E402
from trajectory_virtual.profiles import profile_from_params  # noqa: E402
from rig_bus.stamp import split_ns, to_ns  # noqa: E402
from hogan_lab.running.graphwait import wait_connected  # noqa: E402

RIG = RigConfig.default()
DA_LIMIT_NM = RIG.dac.full_scale_nm  # 8.5 N m, the D/A range (and the controller's clip)
QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1000)
PROFILE = profile_from_params(default_params("trajectory_virtual"))
CTRL = ControllerConfig.from_params(default_params("impedance_controller"))
NO_FRICTION = {"arm": {"friction_coulomb_nm": 0.0, "friction_viscous_nms": 0.0}}


# ---- the derived bound of free-motion tracking ------------------------------------------------
def _kernels(M: float, B: float, K: float, dt: float, t_end: float) -> dict[str, float | np.ndarray]:
    """Impulse responses of the target impedance (scalar, isotropic M, B, K), on a grid of dt.

    h: 1 / (M s^2 + B s + K), force -> position error, m/(N s);
    g: (B s + K) h, a position-measurement error eps -> position error (the law feeds back
       K eps + B eps'), dimensionless;
    hd: s h = h', for a disturbance that is the derivative of a bounded signal p (h(0) = 0).
    """
    from scipy import signal as sps

    t = np.arange(0.0, t_end, dt)
    out: dict[str, float | np.ndarray] = {"h": sps.impulse(sps.lti([1.0], [M, B, K]), T=t)[1]}
    out["L1_g"] = float(np.abs(sps.impulse(sps.lti([B, K], [M, B, K]), T=t)[1]).sum() * dt)
    out["L1_hd"] = float(np.abs(sps.impulse(sps.lti([1.0, 0.0], [M, B, K]), T=t)[1]).sum() * dt)
    return out


def _back_sup(y: np.ndarray, dt: float, lo_s: float, hi_s: float) -> np.ndarray:
    """sup over s in [t - hi_s, t - lo_s] of |y(s) - y(t)| on the grid (y before 0 = y(0): at rest)."""
    n, i_lo, i_hi = len(y), int(round(lo_s / dt)), int(round(hi_s / dt))
    pad = np.concatenate([np.repeat(y[:1], i_hi, 0), y])
    out = np.zeros(n)
    for j in range(i_lo, i_hi + 1):
        out = np.maximum(out, np.linalg.norm(pad[i_hi - j: i_hi - j + n] - y, axis=1))
    return out


def tracking_bound(rig: RigConfig, t_end_s: float,
                   dt: float = 0.0005) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """A bound on |x_tip_true(t) - x_ideal(t)| in free motion, m, derived from the configs only.

    The real loop is the target impedance with a disturbance force d(t) (N, in the units of
    M x''): M e'' + B e' + K e = d, e = x - x_ideal, e(0) = 0 (the rig starts at rest at x0(0),
    as the ideal). Per axis (M, B, K isotropic) |e(t)| <= (|h| * |d|)(t) (convolution with the
    impulse response's magnitude), and for d = (Bs + K) eps or d = p' the L1 norms of g and hd.
    The sources, each evaluated along the ideal path (first order in e):

    1. sampling and the 9 ms delay: the torque out at t was computed from sample t_k with
       t - t_k in [delay, delay + T]; the backward difference (q_k - q_{k-1}) / T is the mean
       velocity over [t_k - T, t_k]. So d1 <= sup |K (x0 - x)(s) - K (x0 - x)(t)| over s in
       [t - delay - T, t - delay] + B sup |x'(s) - x'(t)| over s in [t - delay - 2T, t - delay].
    2. the controller's model against the rig's true inertias (rig_sim.mechanism.absolute_inertias):
       x'' = Ma_true^-1 Ma_model M^-1 F, so d2 = |M (Ma_true^-1 Ma_model - 1) x''|; with force
       feedback the 20 g joystick tip is outside the sensor: + m_tip |x''| (it adds to M).
    3. joint friction (three joints, viscous + Coulomb, the elbow acting on q2 - q1 with
       opposite signs on q1 and q2) and the D/A's rounding (LSB / 2 per motor): a joint
       torque error tau_f gives d3 = |M J I^-1 tau_f| <= ||M J I^-1|| |tau_f|.
    4. joystick quantisation (LSB / 2 per axis) through the force-feedback term:
       d4 = ||M Ma^-1 - 1|| |dF|.
    5. pot quantisation, eps <= (l1 + l2) LSB / 2 at the tip: the law sees x + eps and
       x' + eps' -> |e| <= ||g||_1 eps. The same velocity noise delta_k = (eps_k - eps_{k-1}) / T
       (<= LSB / T) enters the terms quadratic in q' (J' q' and C q'): the part linear in
       delta is the derivative of p = M (2 l_i |q_i'| + ||J I^-1|| 2 I12 |q_j'|) LSB / 2,
       bounded by ||hd||_1 sup p; the delta^2 part is a force, through |h|.
    Neglected (each < 0.1 mm here): changes of J, Ma and the Coriolis feed-forward over the
    18 ms of delay, the speed limit (|tau| << peak), the joystick's deflection (m_tip a / k).
    SAFETY = 1.5 covers the second-order terms (the disturbances evaluated on the ideal
    rather than on the real path, e = a few mm against a 0.1 m circle).
    Returns the grid (s), the bound (m) and each term's maximum (m).
    """
    M, B, K = 0.8, 3.0, 65.67  # the YAML's isotropic target (checked by the caller)
    T, delay = rig.timing.cycle_s, rig.timing.delay_s
    tg = np.arange(0.0, t_end_s, dt)
    ideal = ideal_for_task(M, B, K, PROFILE, t_end_s=t_end_s, t_eval=tg)
    x, v, x0 = ideal.x, ideal.xdot, ideal.x0
    acc = (K * (x0 - x) - B * v) / M  # free motion: the target impedance's own x''
    d1 = _back_sup(K * (x0 - x), dt, delay, delay + T) + B * _back_sup(v, dt, delay, delay + 2 * T)

    arm = rig.arm
    i11, i22, i12 = absolute_inertias(rig)
    true = ArmModel.from_dict(dict(l1_m=arm.l1_m, l2_m=arm.l2_m, i11_kgm2=i11, i22_kgm2=i22, i12_kgm2=i12,
                                   singular_sigma_m=CTRL.model.singular_sigma_m))
    model = CTRL.model
    m_tip = rig.joystick.tip_mass_kg if CTRL.force_feedback else 0.0
    pot_lsb = rig.adc.pot_range_rad / 2 ** rig.adc.pot_bits
    dac_lsb = 2 * rig.dac.full_scale_nm / 2 ** rig.dac.bits
    joy_lsb = 2 * rig.adc.joy_full_scale_n / 2 ** rig.adc.joy_bits
    cv, cc = arm.friction_viscous_nms, arm.friction_coulomb_nm
    delta = pot_lsb / T  # rad/s, the largest velocity-estimate error from the pots' grid
    n = len(tg)
    d2, d3, d4, d5q, p5 = (np.zeros(n) for _ in range(5))
    for i in range(n):
        q = np.array(inverse_kinematics(arm.l1_m, arm.l2_m, tuple(x[i])))
        J = true.jacobian(q)
        qd = np.linalg.solve(J, v[i])
        ma_t, ma_m = true.endpoint_inertia(q), model.endpoint_inertia(q)
        if not CTRL.force_feedback:  # the tip is then an unmodelled part of the arm
            ma_t = ArmModel.from_dict(dict(l1_m=arm.l1_m, l2_m=arm.l2_m, **dict(zip(
                ("i11_kgm2", "i22_kgm2", "i12_kgm2"), absolute_inertias(rig, include_tip=True))),
                singular_sigma_m=CTRL.model.singular_sigma_m)).endpoint_inertia(q)
        d2[i] = np.linalg.norm(M * (np.linalg.solve(ma_t, ma_m) - np.eye(2)) @ acc[i]) + m_tip * np.linalg.norm(acc[i])
        ce = cc + cv * abs(qd[1] - qd[0])
        tau_f = np.array([cc + cv * abs(qd[0]) + ce + dac_lsb / 2, cc + cv * abs(qd[1]) + ce + dac_lsb / 2])
        G = np.linalg.norm(M * J @ np.linalg.inv(true.inertia(q)), 2)
        d3[i] = G * np.linalg.norm(tau_f)
        if CTRL.force_feedback:
            d4[i] = np.linalg.norm(M * np.linalg.inv(ma_m) - np.eye(2), 2) * math.hypot(joy_lsb / 2, joy_lsb / 2)
        p5[i] = (M * 2 * (arm.l1_m * abs(qd[0]) + arm.l2_m * abs(qd[1]))
                 + G * 2 * abs(i12) * math.hypot(qd[0], qd[1])) * pot_lsb / 2
        d5q[i] = M * (arm.l1_m + arm.l2_m) * delta ** 2 + G * abs(i12) * math.sqrt(2) * delta ** 2
    ker = _kernels(M, B, K, dt, 10.0)
    absh = np.abs(ker["h"])
    terms = {name: np.convolve(d, absh)[:n] * dt for name, d in
             (("delay_sampling", d1), ("model_inertia", d2), ("friction_dac", d3), ("joystick_adc", d4),
              ("velocity_noise_sq", d5q))}
    eps_tip = (arm.l1_m + arm.l2_m) * pot_lsb / 2
    const = ker["L1_g"] * eps_tip + ker["L1_hd"] * float(p5.max())
    safety = 1.5
    bound = safety * (sum(terms.values()) + const)
    summary = {k: float(v.max()) for k, v in terms.items()}
    summary["pot_adc"] = const
    return tg, bound, summary


# ---- helpers -----------------------------------------------------------------------------------
def k_of(stamp, grid: bool = True) -> int:
    """The sample index of a lockstep stamp (or, grid=False, the stamp in ns: realtime)."""
    ns = to_ns(stamp)
    if not grid:
        return ns
    assert ns % T_NS == 0, f"stamp {ns} ns is not on the {T_NS} ns grid"
    return ns // T_NS


def start_ros_node(name: str, args: list[str], tmp_path: Path, env: dict[str, str]) -> NodeProcess:
    """The node executable `name` with ROS arguments `args`, its log tmp_path/<name>.log."""
    return start_node(name, [str(VENV_BIN / name), "--ros-args", *args], tmp_path, env)


class Probe:
    """In-test node: records the graph's traffic by sample index; optionally plays trajectory_virtual."""

    def __init__(self, ctx, play_x0: bool, grid: bool = True):
        self.node = Node("graph_probe", context=ctx)
        self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(self.node)
        self.pots: dict[int, np.ndarray] = {}
        self.joy: dict[int, np.ndarray] = {}
        self.effort: dict[int, np.ndarray] = {}
        self.states: list[np.ndarray] = []
        self.torques: list[list[float]] = []
        self.clock_k: list[int] = []
        self.x0: dict[int, np.ndarray] = {}
        self.hold: set[int] = set()  # samples whose x0 is held back until released
        self.play_x0 = play_x0
        n = self.node
        n.create_subscription(Clock, "/clock", self._on_clock, QOS)
        n.create_subscription(JointState, "/rig/joint_pots",
                              lambda m: self.pots.setdefault(k_of(m.header.stamp, grid), np.array(m.position)), QOS)
        n.create_subscription(WrenchStamped, "/rig/joystick", lambda m: self.joy.setdefault(
            k_of(m.header.stamp, grid), np.array([m.wrench.force.x, m.wrench.force.y])), QOS)
        n.create_subscription(JointState, "/rig/truth/joints",
                              lambda m: self.effort.setdefault(k_of(m.header.stamp, grid), np.array(m.effort)), QOS)
        n.create_subscription(Float64MultiArray, "/impedance_controller/state",
                              lambda m: self.states.append(np.array(m.data)), QOS)
        n.create_subscription(Float64MultiArray, "/rig/torque_cmd", lambda m: self.torques.append(list(m.data)), QOS)
        self.x0_pub = n.create_publisher(PointStamped, "/virtual_position", QOS) if play_x0 else None

    def _on_clock(self, m: Clock) -> None:
        k = k_of(m.clock)
        self.clock_k.append(k)
        if self.play_x0 and k not in self.hold:
            self.publish_x0(k)

    def publish_x0(self, k: int) -> None:
        x0 = self.x0.setdefault(k, np.asarray(PROFILE.position(k * T_S), float))
        msg = PointStamped()
        msg.header.stamp.sec, msg.header.stamp.nanosec = split_ns(k * T_NS)
        msg.header.frame_id = "base"
        msg.point.x, msg.point.y = float(x0[0]), float(x0[1])
        self.x0_pub.publish(msg)

    def wait_graph(self, edges: dict[str, tuple[str, str]], timeout_s: float = 30.0) -> None:
        """Wait until each topic has its publisher node and subscriber node, and the x0 we play has a reader."""
        wait_connected(self.node, self.ex.spin_once, {t: (p, (s,)) for t, (p, s) in edges.items()}, timeout_s,
                       own=[self.x0_pub] if self.x0_pub is not None else [])

    def set_params(self, params: list[tuple[str, object]], timeout_s: float = 10.0):
        from rcl_interfaces.srv import SetParameters

        cli = self.node.create_client(SetParameters, "/impedance_controller/set_parameters")
        spin_until(self.ex, cli.service_is_ready, timeout_s, "/impedance_controller/set_parameters")
        fut = cli.call_async(SetParameters.Request(parameters=[Parameter(n, value=v).to_parameter_msg()
                                                               for n, v in params]))
        spin_until(self.ex, fut.done, timeout_s, "the set_parameters answer")
        self.node.destroy_client(cli)
        return fut.result().results

    def get_param(self, name: str, timeout_s: float = 10.0):
        from rcl_interfaces.srv import GetParameters

        cli = self.node.create_client(GetParameters, "/impedance_controller/get_parameters")
        spin_until(self.ex, cli.service_is_ready, timeout_s, "/impedance_controller/get_parameters")
        fut = cli.call_async(GetParameters.Request(names=[name]))
        spin_until(self.ex, fut.done, timeout_s, "the get_parameters answer")
        self.node.destroy_client(cli)
        from rcl_interfaces.msg import Parameter as ParameterMsg

        return Parameter.from_parameter_msg(ParameterMsg(name=name, value=fut.result().values[0])).value

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()


def start_rig(probe: Probe, tmp_path: Path, env: dict, rig_args: list[str], with_trajectory: bool,
              realtime: bool = False) -> dict[str, NodeProcess]:
    """rig_sim + impedance_controller (+ trajectory_virtual) as processes; start the rig once connected."""
    sim = "false" if realtime else "true"
    mode = ["-p", "mode:=realtime"] if realtime else []
    if realtime and with_trajectory:
        # the clean start by hand: the realtime rig's first sample waits until trajectory_virtual reads
        # its pots and /rig/run_start (else, discovery being slow now and then, the first samples
        # reached no trajectory: CI saw 8 of 556 without x0, and the controller stale for 150 ms)
        rig_args = [*rig_args, "-p", "start.wait_for_readers:=trajectory_virtual"]
    procs = {"rig_sim": start_ros_node("rig_sim", ["-p", "autostart:=false", *mode, *rig_args], tmp_path, env),
             "impedance_controller": start_ros_node("impedance_controller", ["-p", f"use_sim_time:={sim}", *mode],
                                                    tmp_path, env)}
    x0_from = "graph_probe"
    if with_trajectory:
        procs["trajectory_virtual"] = start_ros_node("trajectory_virtual", ["-p", f"use_sim_time:={sim}"],
                                                     tmp_path, env)
        x0_from = "trajectory_virtual"
    edges = {"/rig/joint_pots": ("rig_sim", "impedance_controller"),
             "/rig/joystick": ("rig_sim", "impedance_controller"),
             "/rig/torque_cmd": ("impedance_controller", "rig_sim"),
             "/virtual_position": (x0_from, "impedance_controller")}
    if not realtime:  # no /clock in realtime
        edges["/clock"] = ("rig_sim", "trajectory_virtual" if with_trajectory else "graph_probe")
    try:
        probe.wait_graph(edges)
        from std_srvs.srv import Trigger

        cli = probe.node.create_client(Trigger, "/rig_sim/start")
        spin_until(probe.ex, cli.service_is_ready, 30.0, "/rig_sim/start")
        fut = cli.call_async(Trigger.Request())
        spin_until(probe.ex, fut.done, 10.0, "the /rig_sim/start answer")
        assert fut.result().success, fut.result().message
    except BaseException:
        for p in procs.values():
            p.stop()
        raise
    return procs


def wait_exit(probe: Probe, proc: NodeProcess, timeout_s: float) -> int:
    spin_until(probe.ex, lambda: not proc.alive(), timeout_s, f"{proc.name} to exit")
    for _ in range(20):  # take the last messages off the wire (bounded, not a discovery wait)
        probe.ex.spin_once(timeout_sec=0.01)
    return proc.returncode


# ---- 1. lockstep, the test task -----------------------------------------------------------------
@pytest.fixture(scope="module", params=["default_rig", "no_friction"])
def lockstep_run(request, tmp_path_factory):
    sc = load_scenario()
    variant = sc.variants[0]
    assert variant.controller["force_feedback"] is True  # fig. 3, which tracking_bound assumes
    rig_cfg = RIG
    if request.param == "no_friction":
        sc = parse_scenario({**sc.raw, "rig": NO_FRICTION, "variants": [sc.raw["variants"][0]]}, "no_friction")
        variant = sc.variants[0]
        rig_cfg = RigConfig.from_dict({**RIG.to_dict(), "arm.friction_coulomb_nm": 0.0,
                                       "arm.friction_viscous_nms": 0.0})
    d = tmp_path_factory.mktemp(request.param)
    rec = run_variant(sc, variant, d / "run", d / "bag", progress=False)
    return request.param, rig_cfg, sc, rec, load_run(rec.bag)


def test_lockstep_one_cycle_per_sample_no_nan_torque_in_range(lockstep_run):
    name, _, sc, rec, loaded = lockstep_run
    assert rec.exit_codes == {"rig_sim": 0, "impedance_controller": 0, "trajectory_virtual": 0, "recorder": 0}
    n_samples = int(round(sc.duration_s / T_S))  # 5 s / 9 ms = 555.6 -> samples t_0 .. t_555
    a = loaded.arrays
    pots_k = a["pots"]["stamp_ns"] // T_NS
    st_k = np.round(a["state"]["columns"]["stamp"] * 1e9).astype(np.int64) // T_NS
    # exactly one cycle per sample: every sample answered once, in order, no resends needed
    np.testing.assert_array_equal(np.unique(pots_k), np.arange(len(np.unique(pots_k))))
    assert abs(len(np.unique(pots_k)) - n_samples) <= 1
    np.testing.assert_array_equal(st_k, np.unique(pots_k))
    assert a["torque"]["data"].shape == (len(st_k), 2)
    rig_stats = json_line(rec.logs["rig_sim"].read_text(), "done at t=")
    ctl_stats = json_line(rec.logs["impedance_controller"].read_text(), "impedance_controller: stats")
    assert rig_stats["commands_received"] == rig_stats["cycles"] == len(st_k), rig_stats
    assert rig_stats["commands_missed"] == rig_stats["commands_refused"] == rig_stats["watchdog_trips"] == 0
    assert ctl_stats["cycles"] == len(st_k) and ctl_stats["samples_skipped"] == 0, ctl_stats
    assert ctl_stats["zero_torque_stale"] == ctl_stats["law_errors"] == 0, ctl_stats
    # no NaN anywhere: every recorded number is finite, and the state never says stale/singular
    for topic, arr in a.items():
        for key, val in arr.items():
            if isinstance(val, np.ndarray) and val.dtype.kind == "f":
                assert np.all(np.isfinite(val)), f"{name}: non-finite values in {topic}.{key}"
    cols = a["state"]["columns"]
    assert not np.any(cols["stale"]) and not np.any(cols["singular"])
    # torques within the D/A range (commanded and applied)
    assert np.all(np.abs(a["torque"]["data"]) <= DA_LIMIT_NM)
    assert np.all(np.abs(loaded.run.torque) > 0.0)  # the law did act (not a run of zeros)


def test_lockstep_free_motion_tracks_the_ideal_within_the_derived_bound(lockstep_run):
    name, rig_cfg, sc, rec, loaded = lockstep_run
    M, B, K = loaded.impedance
    np.testing.assert_array_equal(M, 0.8 * np.eye(2))  # the target tracking_bound is derived for
    np.testing.assert_array_equal(B, 3.0 * np.eye(2))
    np.testing.assert_array_equal(K, 65.67 * np.eye(2))
    ideal, _ = ideal_for(loaded)
    t_on = ideal.contact_intervals[0][0]  # free motion: before the ideal first touches the barrier
    run = loaded.run
    free = run.t < t_on
    assert free.sum() > 150, "the free-motion window should hold > 1.35 s of samples"
    err = np.linalg.norm(run.tip_true[free] - ideal.x[free], axis=1)
    tg, bound, terms = tracking_bound(rig_cfg, t_on + 0.01)
    b = np.interp(run.t[free], tg, bound)
    worst = int(np.argmax(err / b))
    msg = (f"{name}: tip error {err[worst] * 1e3:.2f} mm at t={run.t[free][worst]:.3f} s exceeds the derived bound "
           f"{b[worst] * 1e3:.2f} mm (terms, mm: { {k: round(v * 1e3, 2) for k, v in terms.items()} })")
    assert np.all(err <= b), msg
    # the bound must constrain: < 40 mm against the 0.1 m circle (measured: 35 mm with friction, 13 mm without)
    assert bound[tg < t_on].max() < 0.040


# ---- 2. realtime at 111 Hz ---------------------------------------------------------------------
# Started by hand: hogan_lab.running.orchestrator.run_variant waits for a /clock edge even in realtime
# mode (its GRAPH), where no node has one, and so times out (reported; lab/ is not ours to edit).
@pytest.mark.parametrize("executor", ["waiter", pytest.param("rclpy", marks=pytest.mark.stock_executor)])
def test_realtime_run_completes_and_cycles_match_samples(executor, inproc_ros, child_env, tmp_path):
    """The nodes on the fast path (rig_bus.fastpath) or on the stock rclpy executor."""
    child_env = executor_env(child_env, executor)
    probe = Probe(inproc_ros, play_x0=False, grid=False)
    procs = start_rig(probe, tmp_path, child_env, ["-p", "duration_s:=5.0"], with_trajectory=True, realtime=True)
    try:
        assert wait_exit(probe, procs["rig_sim"], 60.0) == 0, procs["rig_sim"].tail()
        codes = {n: procs[n].stop() for n in ("impedance_controller", "trajectory_virtual")}
        assert codes == {"impedance_controller": 0, "trajectory_virtual": 0}, codes
    finally:
        for p in procs.values():
            p.stop()
        probe.close()
    rig_stats = json_line(procs["rig_sim"].log_path.read_text(), "done at t=")
    ctl_stats = json_line(procs["impedance_controller"].log_path.read_text(), "impedance_controller: stats")
    samples = rig_stats["published"]["/rig/joint_pots"]
    # the converter clock serves every instant t_0 .. t_555 of its 5 s, or skips it after an
    # overrun (counted; a loaded machine): never more, never a burst
    assert samples + rig_stats["instants_skipped"] == int(math.ceil(5.0 / T_S - 1e-9)), rig_stats
    # What holds under any load: the controller never takes more samples than were sent, and never
    # runs more than one cycle a sample taken. Its realtime input queue is short on purpose (it must
    # act on the newest sample), so a controller starved of CPU drops the oldest unread samples.
    received = ctl_stats["topics"]["/rig/joint_pots"]["received"]
    assert ctl_stats["cycles"] <= received <= samples, (ctl_stats, samples)
    if not os.environ.get("HOGAN_BUSY"):
        # Without the suite's own busy processes: every sample reaches the controller (loopback,
        # reliable) and a few at most (<= 3 %) go unanswered, when a scheduling hiccup of a node on
        # this shared 2-core machine delays an input past the deadline (measured: 0-9 of 556).
        # Beside HOGAN_BUSY processes, 507 of 529 taken and 483 cycles were seen: reported, not asserted.
        assert received == samples, ctl_stats
        assert samples - int(0.03 * samples) <= ctl_stats["cycles"], (ctl_stats, samples)
    print(f"realtime 5 s: {samples} samples, controller took {received}, {ctl_stats['cycles']} cycles")
    assert ctl_stats["law_errors"] == 0 and rig_stats["commands_refused"] == 0, (ctl_stats, rig_stats)
    assert all(np.all(np.isfinite(e)) and np.all(np.abs(e) <= DA_LIMIT_NM) for e in probe.effort.values())
    assert len(probe.effort) >= samples - 3


# ---- 3. a parameter change mid-run, at the next cycle ---------------------------------------------
K_CHANGE, K_BAD, K_FF = 30, 45, 55
K_NEW = [200.0, 0.0, 0.0, 120.0]
BAD_PARAMS = [
    ("M", [1.0, 2.0, 2.0, 1.0], "positive definite"),  # symmetric, eigenvalues 3 and -1
    ("K", [-10.0, 0.0, 0.0, 65.0], "K"),
    ("K", [float("nan"), 0.0, 0.0, 65.0], "K"),
    ("B", [1.0, 2.0, 3.0], "B"),  # wrong length
]


def test_parameter_change_takes_effect_at_the_next_cycle(inproc_ros, child_env, tmp_path):
    probe = Probe(inproc_ros, play_x0=True)
    probe.hold = {K_CHANGE, K_BAD, K_FF}
    procs = start_rig(probe, tmp_path, child_env, ["-p", "duration_s:=0.6", "-p", "lockstep.timeout_s:=10.0"],
                      with_trajectory=False)
    try:
        results = {}
        for k in sorted(probe.hold):
            spin_until(probe.ex, lambda: k in probe.clock_k, 30.0, f"/clock of sample {k}")
            # the rig is now waiting for sample k's command, which needs our x0: the controller
            # has answered k - 1 and not k, whatever the wall-clock timing
            spin_until(probe.ex, lambda: len(probe.states) >= k, 10.0, f"the state of sample {k - 1}")
            assert len(probe.states) == k
            if k == K_CHANGE:
                results[k] = probe.set_params([("K", K_NEW)])
            elif k == K_BAD:
                results[k] = [probe.set_params([(n, v)])[0] for n, v, _ in BAD_PARAMS]
                assert list(probe.get_param("K")) == K_NEW  # the old (accepted) value stays
                assert list(probe.get_param("M")) == [0.8, 0.0, 0.0, 0.8]
            else:
                results[k] = probe.set_params([("force_feedback", False)])
            probe.hold.discard(k)
            probe.publish_x0(k)
        assert wait_exit(probe, procs["rig_sim"], 60.0) == 0, procs["rig_sim"].tail()
    finally:
        for p in procs.values():
            p.stop()
        probe.close()
    assert results[K_CHANGE][0].successful and results[K_FF][0].successful
    for r, (n, v, word) in zip(results[K_BAD], BAD_PARAMS):
        assert not r.successful and word in r.reason, (n, v, r.reason)
    # replay every cycle through the core: the torque published for sample k is bit for bit
    # eq. 23 with the parameters in force when k was answered
    n = len(probe.torques)
    assert n == len(probe.states) == 67, (n, len(probe.states))  # 0.6 s / 9 ms: samples 0..66
    vel = BackwardDifference(CTRL.velocity_period_s)
    old = CTRL.impedance
    new = Impedance.from_lists([0.8, 0.0, 0.0, 0.8], [3.0, 0.0, 0.0, 3.0], K_NEW)
    for k in range(n):
        assert probe.states[k][0] == pytest.approx(k * T_S, abs=1e-12)
        q = probe.pots[k]
        qd = vel.update(q)
        imp, ff = (old, True) if k < K_CHANGE else ((new, True) if k < K_FF else (new, False))
        out = impedance_law(q, qd, probe.joy[k], probe.x0[k], imp, ff, CTRL.model)
        tau = np.clip(out.torque, -DA_LIMIT_NM, DA_LIMIT_NM)
        np.testing.assert_array_equal(probe.torques[k], tau, err_msg=f"sample {k}")
        if k in (K_CHANGE, K_FF):  # and the old parameters would have given another torque
            prev = (old, True) if k == K_CHANGE else (new, True)
            other = impedance_law(q, qd, probe.joy[k], probe.x0[k], *prev, CTRL.model).torque
            assert np.max(np.abs(other - tau)) > 1e-4, f"sample {k}: the change is not visible in the torque"


# ---- 4. SIGKILL of the controller ------------------------------------------------------------------
K_KILL = 20


def test_controller_killed_watchdog_zeroes_torque_and_rig_runs_on(inproc_ros, child_env, tmp_path):
    probe = Probe(inproc_ros, play_x0=True)
    probe.hold = {K_KILL}
    duration_s, n_samples = 0.3, 34  # samples t_0 .. t_33 (the rig stops at t >= duration)
    # timeout 0.2 s: after the kill each of the 14 samples left costs it (2.8 s); before it, a
    # controller answer later than that on a loaded machine would make the rig time out early
    # and take that late answer for the next sample (commands carry no stamp): caught below
    procs = start_rig(probe, tmp_path, child_env, ["-p", f"duration_s:={duration_s}", "-p", "lockstep.timeout_s:=0.2",
                                                   "-p", "lockstep.resend_s:=0.1"], with_trajectory=False)
    try:
        spin_until(probe.ex, lambda: K_KILL in probe.clock_k, 30.0, f"/clock of sample {K_KILL}")
        spin_until(probe.ex, lambda: len(probe.states) >= K_KILL, 10.0, f"the state of sample {K_KILL - 1}")
        assert len(probe.states) == K_KILL  # answered 0 .. K_KILL - 1; K_KILL waits for our x0
        ctl = procs["impedance_controller"]
        ctl.proc.send_signal(signal.SIGKILL)
        ctl.proc.wait(10.0)
        assert ctl.returncode == -signal.SIGKILL
        probe.hold.clear()
        probe.publish_x0(K_KILL)
        assert wait_exit(probe, procs["rig_sim"], 60.0) == 0, procs["rig_sim"].tail()
    finally:
        for p in procs.values():
            p.stop()
        probe.close()
    log = procs["rig_sim"].log_path.read_text()
    stats = json_line(log, "done at t=")
    # the rig went on to the end, one sample per cycle, timing out on each command after the kill
    assert sorted(probe.effort) == list(range(n_samples))
    assert stats["commands_received"] == K_KILL and stats["commands_missed"] == n_samples - K_KILL, stats
    assert stats["watchdog_trips"] == 1 and "watchdog: no torque command for 3 cycles" in log
    eff = probe.effort
    # the command of sample K_KILL - 1 goes out at t_KILL and is held over the misses of samples
    # K_KILL, K_KILL + 1; the third miss (K_KILL + 2) zeroes the D/A at t_{K_KILL+2} + 9 ms
    assert np.any(eff[K_KILL] != 0)
    np.testing.assert_array_equal(eff[K_KILL + 1], eff[K_KILL])
    np.testing.assert_array_equal(eff[K_KILL + 2], eff[K_KILL])
    for k in range(K_KILL + 3, n_samples):
        np.testing.assert_array_equal(eff[k], [0.0, 0.0], err_msg=f"sample {k}")


# ---- 5. bad inputs on every subscribed topic ---------------------------------------------------------
NAN, INF = float("nan"), float("inf")
BAD_POTS = [[NAN, 2.0], [0.5, INF], [0.5], [0.5, 2.0, 1.0]]
BAD_JOY = [[NAN, 0.0], [0.0, -INF], [INF, NAN]]
BAD_X0 = [[INF, 0.3], [0.0, NAN], [-INF, -INF]]
BAD_TAU = [[NAN, 0.0], [0.0, INF], [1.0], [1.0, 2.0, 3.0], [1e9, -1e9], []]
BAD_FROM, BAD_EVERY = 10, 5  # vandalise samples 10, 15, 20, ...


def _is_bad_torque(t: list[float]) -> bool:
    return len(t) != 2 or not all(math.isfinite(v) and abs(v) <= DA_LIMIT_NM for v in t)


def test_bad_inputs_never_give_nan_or_torque_outside_the_da_range(inproc_ros, child_env, tmp_path):
    probe = Probe(inproc_ros, play_x0=False)
    n = probe.node
    pubs = {"pots": n.create_publisher(JointState, "/rig/joint_pots", QOS),
            "joy": n.create_publisher(WrenchStamped, "/rig/joystick", QOS),
            "x0": n.create_publisher(PointStamped, "/virtual_position", QOS),
            "tau": n.create_publisher(Float64MultiArray, "/rig/torque_cmd", QOS)}
    sent_bad_tau = 0
    done: set[int] = set()

    def vandalise(k: int) -> None:
        nonlocal sent_bad_tau
        j = (k - BAD_FROM) // BAD_EVERY
        stamp = split_ns(k * T_NS)
        m = JointState(name=["q1", "q2"][: len(BAD_POTS[j % 4])] if j % 8 < 4 else [],
                       position=BAD_POTS[j % len(BAD_POTS)])
        m.header.stamp.sec, m.header.stamp.nanosec = stamp
        pubs["pots"].publish(m)
        w = WrenchStamped()
        w.header.stamp.sec, w.header.stamp.nanosec = stamp
        w.header.frame_id = "joystick"
        w.wrench.force.x, w.wrench.force.y = BAD_JOY[j % len(BAD_JOY)]
        pubs["joy"].publish(w)
        p = PointStamped()
        p.header.stamp.sec, p.header.stamp.nanosec = stamp
        p.header.frame_id = "base"
        p.point.x, p.point.y = BAD_X0[j % len(BAD_X0)]
        pubs["x0"].publish(p)
        pubs["tau"].publish(Float64MultiArray(data=BAD_TAU[j % len(BAD_TAU)]))
        sent_bad_tau += 1

    def on_clock(m: Clock) -> None:
        k = k_of(m.clock)
        if k >= BAD_FROM and (k - BAD_FROM) % BAD_EVERY == 0 and k not in done:
            done.add(k)
            vandalise(k)

    n.create_subscription(Clock, "/clock", on_clock, QOS)
    procs = start_rig(probe, tmp_path, child_env, ["-p", "duration_s:=1.0", "-p", "lockstep.timeout_s:=0.5"],
                      with_trajectory=True)
    # our publishers must reach the nodes before the first vandalised sample matters
    for key, sub in (("pots", 1), ("joy", 1), ("x0", 1), ("tau", 1)):
        spin_until(probe.ex, lambda: pubs[key].get_subscription_count() >= sub, 30.0, f"a reader of our {key}")
    try:
        assert wait_exit(probe, procs["rig_sim"], 90.0) == 0, procs["rig_sim"].tail()
        for p in ("impedance_controller", "trajectory_virtual"):
            assert procs[p].stop() == 0, procs[p].tail()
    finally:
        for p in procs.values():
            p.stop()
        probe.close()
    n_samples = 112  # 1.0 s / 9 ms: t_0 .. t_111
    assert sorted(probe.effort) == list(range(n_samples))
    for k, e in probe.effort.items():  # the torque actually applied at each sample
        assert e.shape == (2,) and np.all(np.isfinite(e)) and np.all(np.abs(e) <= DA_LIMIT_NM), (k, e)
    # every torque on the wire that is not one of ours is a good one, and the controller answered
    # each sample once (its own torques pair with its states)
    bad_seen = sum(_is_bad_torque(t) for t in probe.torques)
    ours_bad = sum(_is_bad_torque(BAD_TAU[j % len(BAD_TAU)]) for j in range(sent_bad_tau))
    assert bad_seen == ours_bad, (bad_seen, ours_bad)
    assert len(probe.torques) == len(probe.states) + sent_bad_tau
    for s in probe.states:  # stale answers (zero torque) leave the law's fields NaN by design
        assert np.isfinite(s[0]) and (s[-1] == 1.0 or np.all(np.isfinite(s))), s
    ctl = json_line(procs["impedance_controller"].log_path.read_text(), "impedance_controller: stats")
    rig = json_line(procs["rig_sim"].log_path.read_text(), "done at t=")
    for topic in ("/rig/joint_pots", "/rig/joystick", "/virtual_position"):
        assert ctl["topics"][topic]["refused"] == len(done), (topic, ctl)  # each bad one seen and refused
    # Each sample is answered once, or passed over: a command of ours that reached the rig first
    # made it move on before the controller held x0 for that stamp (commands carry no stamp).
    # (after stale_cycles such samples in a row it answers at once with zero torque: stale).
    assert ctl["cycles"] + ctl["zero_torque_stale"] == len(probe.states) and ctl["law_errors"] == 0, ctl
    stamps = [st[0] for st in probe.states]
    assert len(set(stamps)) == len(stamps) and stamps == sorted(stamps)  # no sample answered twice
    assert len(probe.states) + ctl["samples_skipped"] >= n_samples, ctl
    # refused commands count as misses, and with the shift above the rig may also time out on a
    # sample: its watchdog may trip (zero torque, a safe answer); the D/A check above is what matters
    assert rig["commands_refused"] >= 1, rig
