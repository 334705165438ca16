"""The rig core without ROS: config, A/D and D/A, LSI-11 timing, watchdog, pymunk vs the analytic model."""
from __future__ import annotations

import math

import numpy as np
import pymunk
import pytest

from rig_sim.config import RigConfig
from rig_sim.converters import (
    DacSchedule,
    DomainError,
    adc_joystick,
    adc_pots,
    dac_counts,
    dac_lsb,
    joy_lsb,
    pot_lsb,
    speed_limited,
)
from rig_sim.mechanism import Mechanism, absolute_inertias, inverse_kinematics
from rig_sim.rig import Rig

T = 0.009
JOY_LSB = 40.0 / 4096
POT_LSB = 2 * math.pi / 4096
DAC_LSB = 17.0 / 4096


@pytest.fixture(scope="module")
def cfg() -> RigConfig:
    return RigConfig.default()


def jac(q: np.ndarray, l1: float = 0.3, l2: float = 0.3) -> np.ndarray:
    """J = dL/dq in absolute angles, m/rad."""
    return np.array([[-l1 * math.sin(q[0]), -l2 * math.sin(q[1])], [l1 * math.cos(q[0]), l2 * math.cos(q[1])]])


def rot(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


# ---------------------------------------------------------------- configuration


def test_default_yaml_loads_and_round_trips(cfg):
    assert cfg.timing.cycle_s == 0.009 and cfg.timing.delay_s == 0.009
    assert cfg.cycle_ns == 9_000_000 and cfg.cycle_ns % cfg.physics.substeps == 0
    flat = cfg.to_dict()
    assert "arm.l1_m" in flat and "physics.substeps" in flat and "watchdog_cycles" in flat
    assert RigConfig.from_dict(flat) == cfg
    assert cfg.replace({"timing.cycle_s": 0.01}, physics={"substeps": 40}).timing.cycle_s == 0.01


@pytest.mark.parametrize(
    "override, field",
    [
        ({"arm.m1_kg": -1.0}, "arm.m1_kg"),
        ({"joystick.stiffness_npm": 0.0}, "joystick.stiffness_npm"),
        ({"physics.substeps": 7}, "physics.substeps"),  # 9 ms / 7 is not a whole number of ns
        ({"timing.delay_s": 0.0001}, "timing.delay_s"),  # not on the physics step grid
        ({"mode": "fast"}, "mode"),
        ({"initial.tip_m": [0.0, 0.7]}, "initial.tip_m"),  # out of reach
        ({"initial.tip_m": [0.0, 0.45]}, "initial.tip_m"),  # inside the barrier
        ({"arm.nope": 1.0}, "arm.nope"),
    ],
)
def test_bad_config_names_the_field(cfg, override, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        cfg.replace(override)


def test_absolute_inertias_match_rig_reference(cfg):
    i11, i22, i12 = absolute_inertias(cfg)
    # docs/rig-reference.md: 0.0765, 0.025795, 0.02625; 0.0765, 0.0258, 0.0263 rounded to 0.1 g m^2
    assert i11 == pytest.approx(0.0765, abs=5e-5)
    assert i22 == pytest.approx(0.0258, abs=5e-5)
    assert i12 == pytest.approx(0.0263, abs=5e-5)
    t11, t22, t12 = absolute_inertias(cfg, include_tip=True)
    m = cfg.joystick.tip_mass_kg
    assert (t11 - i11, t22 - i22, t12 - i12) == pytest.approx((m * 0.09, m * 0.09, m * 0.09))


# ---------------------------------------------------------------- A/D, D/A (pure)


def test_pots_on_grid_and_wrapped(cfg):
    q = np.array([math.pi - 1e-9, -math.pi, 7.0, -0.3])
    r = adc_pots(q, cfg.adc)
    assert pot_lsb(cfg.adc) == pytest.approx(1.534e-3, abs=1e-6)
    assert np.all(r.counts >= -2048) and np.all(r.counts < 2048)
    assert np.all(r.value >= -math.pi) and np.all(r.value < math.pi)
    np.testing.assert_array_equal(r.value, r.counts * POT_LSB)
    # a quantised angle is within half an LSB of the true one (mod 2 pi)
    err = (q - r.value + math.pi) % (2 * math.pi) - math.pi
    assert np.all(np.abs(err) <= POT_LSB / 2 + 1e-12)
    assert not r.clipped


def test_joystick_clips_and_flags(cfg):
    assert joy_lsb(cfg.adc) == pytest.approx(9.77e-3, abs=1e-5)
    ok = adc_joystick(np.array([3.0, -19.9]), cfg.adc)
    assert not ok.clipped
    np.testing.assert_array_equal(ok.value, ok.counts * JOY_LSB)
    hi = adc_joystick(np.array([25.0, 0.0]), cfg.adc)
    lo = adc_joystick(np.array([0.0, -20.0]), cfg.adc)
    assert hi.clipped and hi.counts[0] == 2047 and lo.clipped and lo.counts[1] == -2048


def test_dac_saturates_and_quantises(cfg):
    assert dac_lsb(cfg.dac) == pytest.approx(DAC_LSB)
    c, sat = dac_counts(np.array([1.0, -2.0]), cfg.dac)
    assert not sat and np.all(np.abs(c * DAC_LSB - [1.0, -2.0]) <= DAC_LSB / 2)
    c, sat = dac_counts(np.array([9.0, -100.0]), cfg.dac)
    assert sat and c.tolist() == [2047, -2048]


def test_speed_limit_only_when_driving():
    peak, wmax = 8.5, 10.0
    # driving at half speed: half the peak available
    assert speed_limited(np.array([8.5, -8.5]), np.array([5.0, -5.0]), peak, wmax).tolist() == [4.25, -4.25]
    # braking: unlimited; beyond the limit: no driving torque
    assert speed_limited(np.array([-8.5, 2.0]), np.array([5.0, 12.0]), peak, wmax).tolist() == [-8.5, 0.0]
    # small torques below the available torque pass unchanged
    assert speed_limited(np.array([1.0]), np.array([2.0]), peak, wmax).tolist() == [1.0]


def test_dac_schedule_holds_and_replaces():
    s = DacSchedule(np.zeros(2, dtype=np.int64))
    s.schedule(100, np.array([1, 1]))
    s.schedule(100, np.array([2, 2]))  # newest for the same instant wins
    s.schedule(50, np.array([3, 3]))
    assert s.advance_to(49).tolist() == [0, 0]
    assert s.advance_to(50).tolist() == [3, 3]
    assert s.advance_to(10**9).tolist() == [2, 2]


# ---------------------------------------------------------------- the rig


def test_initial_state_at_rest_with_tip_placed(cfg):
    rig = Rig(cfg)
    tr = rig.truth()
    np.testing.assert_allclose(tr.tip, cfg.initial.tip_m, atol=1e-12)
    np.testing.assert_allclose(tr.link_end, cfg.initial.tip_m, atol=1e-12)
    assert tr.q[1] > tr.q[0]
    assert np.all(tr.qd == 0.0) and rig.t == 0.0
    s = rig.sample()
    assert np.all(s.f == 0.0) and not s.clipped
    q1, q2 = inverse_kinematics(0.3, 0.3, (0.1, 0.3))
    assert q2 > q1
    assert (0.3 * math.cos(q1) + 0.3 * math.cos(q2),
            0.3 * math.sin(q1) + 0.3 * math.sin(q2)) == pytest.approx((0.1, 0.3))


def test_samples_and_applied_torque_on_grids(cfg):
    rig = Rig(cfg.replace({"adc.pot_noise_lsb": 0.7, "adc.joy_noise_lsb": 0.7}))
    for k in range(40):
        s = rig.sample()
        tr = rig.truth()
        np.testing.assert_array_equal(s.q, s.q_counts * POT_LSB)
        np.testing.assert_array_equal(s.f, s.f_counts * JOY_LSB)
        applied_counts = tr.applied_torque / DAC_LSB
        np.testing.assert_array_equal(applied_counts, np.rint(applied_counts))
        rig.command([0.4 * math.sin(0.3 * k) + 1e-4, -0.2], sample_t=s.t)
        rig.advance_cycle()
    assert rig.t == pytest.approx(40 * T)


def test_free_motion_matches_analytic_model(cfg):
    """pymunk vs I(q) q'' + C(q, q') q' = tau (the controller core's ArmModel), 2 s, no friction.

    The joystick tip rides on its springs; it is taken as a point mass at link 2's end
    (its spring deflection is m_tip a / k ~ 20 g x 10 m/s^2 / 10 kN/m = 20 um).
    """
    from scipy.integrate import solve_ivp

    from impedance_controller.arm_model import ArmModel

    c = cfg.replace({"barrier.enabled": False, "arm.friction_viscous_nms": 0.0, "arm.friction_coulomb_nm": 0.0,
                     "arm.speed_limit_rads": math.inf})
    i11, i22, i12 = absolute_inertias(c, include_tip=True)
    model = ArmModel(l1_m=0.3, l2_m=0.3, i11_kgm2=i11, i22_kgm2=i22, i12_kgm2=i12, singular_sigma_m=0.02)
    rig = Rig(c)
    q0 = rig.truth().q
    n_cyc = int(round(2.0 / T))
    logs, truth = [], []
    for k in range(n_cyc):
        t = k * T
        tau = [0.25 * math.sin(2 * math.pi * 1.1 * t) + 0.1 * math.sin(2 * math.pi * 2.3 * t),
               0.12 * math.sin(2 * math.pi * 1.7 * t + 1.0)]
        rig.command(tau)
        logs.append(rig.advance_cycle(log=True))
        truth.append(rig.truth())
    # the applied torque is piecewise constant: integrate the model over each hold interval
    t_sw = np.concatenate([lg.t_ns for lg in logs]) * 1e-9
    tau_sw = np.concatenate([lg.dac_torque for lg in logs])
    change = np.r_[0, np.nonzero(np.any(np.diff(tau_sw, axis=0) != 0, axis=1))[0] + 1]
    t_end = n_cyc * T

    def f(_t, x, tau):
        q, qd = x[:2], x[2:]
        qdd = np.linalg.solve(model.inertia(q), tau - model.coriolis(q, qd))
        return np.r_[qd, qdd]

    x = np.r_[q0, 0.0, 0.0]
    t_eval = (np.arange(n_cyc) + 1) * T
    q_ref = np.empty((n_cyc, 2))
    bounds = list(t_sw[change]) + [t_end]
    for i, idx in enumerate(change):
        ta, tb = bounds[i], bounds[i + 1]
        sel = (t_eval > ta + 1e-12) & (t_eval <= tb + 1e-12)
        sol = solve_ivp(f, (ta, tb), x, args=(tau_sw[idx],), method="DOP853", rtol=1e-10, atol=1e-12,
                        t_eval=t_eval[sel] if sel.any() else None)
        if sel.any():
            q_ref[sel] = sol.y[:2].T
        x = sol.y[:, -1]
    q_sim = np.array([tr.q for tr in truth])
    tip_sim = np.array([tr.tip for tr in truth])
    tip_ref = np.array([model.tip_position(q) for q in q_ref])
    travel = np.ptp(q_sim, axis=0)
    assert np.all(travel > 0.3), f"motion too small to test anything: {travel}"
    err_q = np.abs(q_sim - q_ref).max()
    err_tip = np.linalg.norm(tip_sim - tip_ref, axis=1).max()
    assert err_q < 5e-3, f"joint angles differ by {err_q * 1e3:.3f} mrad"
    assert err_tip < 1e-3, f"tip differs by {err_tip * 1e3:.3f} mm"


def test_linkage_holds_together_in_vigorous_motion(cfg):
    """10 s of PD-driven motion at up to ~2.7 m/s at the tip: pivots separate < 0.1 mm, parallelogram intact.

    The motion stays inside the elbow stops (a stop is a rigid impact, tested elsewhere).
    """
    rig = Rig(cfg.replace({"barrier.enabled": False}))
    q0 = rig.truth().q
    worst, worst_par, top_speed = 0.0, 0.0, 0.0
    d_lo, d_hi = math.inf, -math.inf
    for k in range(int(round(10.0 / T))):
        t = k * T
        tr = rig.truth()
        common = 0.9 * math.sin(2 * math.pi * 0.8 * t)
        target = q0 + np.array([common, common + 0.25 * math.sin(2 * math.pi * 1.9 * t + 0.5)])
        rig.command(8.0 * (target - tr.q) - 0.4 * tr.qd)
        rig.advance_cycle()
        worst = max(worst, rig.joint_separation_m())
        worst_par = max(worst_par, abs(rig.mech.parallelogram_error_rad()))
        top_speed = max(top_speed, float(np.abs(tr.qd).max()))
        d_lo, d_hi = min(d_lo, tr.q[1] - tr.q[0]), max(d_hi, tr.q[1] - tr.q[0])
    assert top_speed > 5.0, f"not vigorous: top joint speed {top_speed:.2f} rad/s"
    assert cfg.arm.elbow_min_rad < d_lo and d_hi < cfg.arm.elbow_max_rad, "motion reached an elbow stop"
    assert worst < 1e-4, f"pivots separated by {worst * 1e3:.4f} mm"
    assert worst_par < 1e-3, f"crank off the parallelogram by {worst_par:.2e} rad"


def test_elbow_stop_keeps_the_parallelogram(cfg):
    """Drive the elbow hard into its stop: the linkage does not flip and q2 - q1 stays inside the stops."""
    rig = Rig(cfg.replace({"barrier.enabled": False}))
    d_hi = -math.inf
    for _ in range(int(round(1.0 / T))):
        rig.command([-1.0, 1.0])
        rig.advance_cycle()
        tr = rig.truth()
        d_hi = max(d_hi, tr.q[1] - tr.q[0])
    assert d_hi < cfg.arm.elbow_max_rad + 0.01
    assert abs(rig.mech.parallelogram_error_rad()) < 1e-3
    assert rig.joint_separation_m() < 1e-4


@pytest.mark.parametrize("tip_x", [-0.12, 0.15])
def test_static_press_reads_the_force_in_link2_frame(cfg, tip_x):
    """Press the tip into the barrier with tau = J^t F; in statics the joystick reads F within 1 LSB.

    The expected force is the one the quantised D/A torque makes, J^-t tau_applied. Barrier
    friction on (mu = 1) so that the press is static: on a frictionless face constant torques
    slide the tip away. Coulomb joint friction off (it would hold up to 10 mN m per joint,
    ~0.03 N at the tip). Two link-2 angles (q2 = 2.66 and 1.99 rad) check the frame.
    """
    c = cfg.replace({"initial.tip_m": [tip_x, 0.3995], "arm.friction_coulomb_nm": 0.0, "barrier.friction": 1.0})
    rig = Rig(c)
    tau = jac(rig.truth().q).T @ np.array([0.5, 6.0])
    for _ in range(int(round(1.2 / T))):
        rig.command(tau)
        rig.advance_cycle()
    s, tr = rig.sample(), rig.truth()
    assert abs(tr.tip[1] - 0.40) < 2e-5, "tip is not on the barrier line"
    assert np.abs(tr.qd).max() < 1e-4, "not static"
    f_base = np.linalg.solve(jac(tr.q).T, tr.applied_torque)
    expect_link2 = rot(-tr.q[1]) @ f_base
    np.testing.assert_allclose(f_base, [0.5, 6.0], atol=0.03)
    np.testing.assert_allclose(s.f, expect_link2, atol=JOY_LSB, rtol=0, err_msg="joystick reading")
    assert not s.clipped
    np.testing.assert_allclose(tr.contact_force, f_base, atol=JOY_LSB, rtol=0, err_msg="contact force on the barrier")
    # the reading is in link 2's frame: turned to the base frame its y component is the press (sign check)
    assert (rot(tr.q[1]) @ s.f)[1] == pytest.approx(f_base[1], abs=JOY_LSB)


@pytest.mark.parametrize("stiffness_npm", [None, 4000.0], ids=["yaml_k", "k4000"])  # the test follows the config
@pytest.mark.parametrize("f_link2", [(3.0, 0.0), (0.0, -5.0), (-4.0, 6.0)], ids=["along", "across", "both"])
def test_known_tip_force_deflects_the_joystick_by_f_over_k(cfg, f_link2, stiffness_npm):
    """A constant force F on the tip, link 2 clamped at its pose: at rest the tip sits F / k off link 2's
    end (k = joystick.stiffness_npm, each axis of link 2's frame) and the joystick reads -F (the force
    the tip exerts on what pushes it) within half an A/D count.

    The reading alone cannot tell a wrong spring: the same k enters the spring and the reading, so
    k x (F / k) is F whatever k is; the deflection is what the spring itself sets.
    """
    over = {"barrier.enabled": False}
    if stiffness_npm is not None:
        over["joystick.stiffness_npm"] = stiffness_npm
    c = cfg.replace(over)
    k, m = c.joystick.stiffness_npm, c.joystick.tip_mass_kg
    rig = Rig(c)
    mech = rig.mech
    mech.link2.body_type = pymunk.Body.KINEMATIC  # at rest with infinite mass: the linkage is held still
    q2 = mech.link2.angle
    f_base = rot(q2) @ np.array(f_link2)

    def push(body, gravity, damping, dt):  # F on the tip alone, every physics step (a gravity of F / m)
        pymunk.Body.update_velocity(body, (gravity[0] + f_base[0] / m, gravity[1] + f_base[1] / m), damping, dt)

    mech.tip.velocity_func = push
    # the tip on its springs: omega = sqrt(k / m) >= 447 rad/s, zeta >= 0.7; 0.3 s is hundreds of time constants
    for _ in range(int(round(0.3 / c.timing.cycle_s))):
        rig.advance_cycle()
    tr, s = rig.truth(), rig.sample()
    assert np.abs(tr.qd).max() == 0.0 and np.linalg.norm(mech.tip.velocity) < 1e-9, "not at rest"
    deflection_link2 = rot(-q2) @ (tr.tip - tr.link_end)
    expect = np.array(f_link2) / k
    # the axis springs are spring_length_m (10 m) long: a deflection d turns the other axis' spring by
    # d / 10 m, a cross term below 1e-4 of the deflection
    np.testing.assert_allclose(deflection_link2, expect, rtol=0, atol=1e-3 * np.abs(expect).max(),
                               err_msg=f"deflection under F = {f_link2} N (link 2 frame) is not F / k, k = {k} N/m")
    np.testing.assert_allclose(tr.joystick_true, -np.array(f_link2), rtol=0, atol=1e-6, err_msg="spring force")
    lsb = joy_lsb(c.adc)
    np.testing.assert_allclose(s.f, -np.array(f_link2), rtol=0, atol=0.5 * lsb + 1e-9, err_msg="joystick reading")
    assert not s.clipped


def test_hard_press_clips_the_joystick(cfg):
    c = cfg.replace({"initial.tip_m": [0.0, 0.3995], "arm.friction_coulomb_nm": 0.0, "barrier.friction": 1.0})
    rig = Rig(c)
    tau = jac(rig.truth().q).T @ np.array([0.0, 30.0])
    for _ in range(60):
        rig.command(tau)
        rig.advance_cycle()
    s = rig.sample()
    assert s.clipped and (np.any(s.f_counts == 2047) or np.any(s.f_counts == -2048))


def test_contact_transient_converges_with_the_physics_step(cfg):
    """Impact into the barrier at ~0.4 m/s, then pressing (4 N) while sliding: default step vs half of it.

    pymunk's contact is first order in dt, so |x_N - x_2N| ~ the error of x_2N; bounds:
    tip within 1 mm (the accuracy asked of the free-motion model); the first-impact impulse
    within 2 % and the total over 0.54 s within 0.5 %; the 25 Hz joystick transient (spring
    force, first 10 samples, peak ~26 N) within 0.6 N (~2 % of the peak); after the bounces,
    while sliding, the 12-bit readings within 4 LSB (the pose differs by < 1 mm: ~1 LSB of
    rotation of a 4 N press, plus the sliding dynamics).
    """
    n = cfg.physics.substeps

    def run(substeps: int) -> np.ndarray:
        rig = Rig(cfg.replace({"initial.tip_m": [0.0, 0.38], "physics.substeps": substeps}))
        out = []
        for _ in range(60):
            s, tr = rig.sample(), rig.truth()
            out.append(np.r_[tr.tip, s.f, tr.contact_force, tr.joystick_true])
            rig.command(jac(tr.q).T @ np.array([0.5, 4.0]))
            rig.advance_cycle()
        return np.array(out)

    a, b = run(n), run(2 * n)
    first_a, first_b = int(np.argmax(a[:, 5] > 0)), int(np.argmax(b[:, 5] > 0))
    assert first_a == first_b > 0, "first contact in a different cycle"
    imp1_a, imp1_b = a[first_a:first_a + 2, 5].sum() * T, b[first_b:first_b + 2, 5].sum() * T
    assert imp1_a == pytest.approx(imp1_b, rel=0.02)
    assert a[:, 5].sum() == pytest.approx(b[:, 5].sum(), rel=0.005)
    assert np.abs(a[:, :2] - b[:, :2]).max() < 1e-3
    # the spring force itself (the 12-bit reading clips at 20 N during the impact)
    assert np.abs(a[:10, 6:8]).max() > 20.0, "no impact transient in the window"
    assert np.abs(a[:10, 6:8] - b[:10, 6:8]).max() < 0.6
    assert np.abs(a[-10:, 2:4] - b[-10:, 2:4]).max() <= 4 * JOY_LSB + 1e-12


# ---------------------------------------------------------------- LSI-11 timing, D/A, watchdog


@pytest.mark.parametrize("delay_s", [0.009, 0.0045, 0.0135])
def test_torque_step_goes_out_delay_after_its_sample_and_is_held(cfg, delay_s):
    c = cfg.replace({"timing.delay_s": delay_s, "barrier.enabled": False})
    rig = Rig(c)
    k_step = 5
    logs = []
    for k in range(12):
        rig.command([1.0, -0.5] if k == k_step else [0.0, 0.0], sample_t=rig.t)
        logs.append(rig.advance_cycle(log=True))
    t_ns = np.concatenate([lg.t_ns for lg in logs])
    dac = np.concatenate([lg.dac_torque for lg in logs])
    on = k_step * c.cycle_ns + c.delay_ns
    off = (k_step + 1) * c.cycle_ns + c.delay_ns  # the next sample's command replaces it
    expected = np.where(((t_ns >= on) & (t_ns < off))[:, None],
                        np.round(np.array([1.0, -0.5]) / DAC_LSB) * DAC_LSB, 0.0)
    np.testing.assert_array_equal(dac, expected)


def test_bad_commands_are_refused_and_never_reach_the_motors(cfg):
    rig = Rig(cfg)
    rig.command([0.5, 0.5])
    rig.advance_cycle()
    rig.advance_cycle()
    held = rig.truth().applied_torque.copy()
    for bad, what in (([float("nan"), 0.0], "finite"), ([0.0, float("inf")], "finite"), ([1.0, 2.0, 3.0], "2 elements"),
                      ("x", "2 numbers|2 elements")):
        with pytest.raises(DomainError, match=what):
            rig.command(bad)
    with pytest.raises(ValueError, match="sample_t"):
        rig.command([0.0, 0.0], sample_t=rig.t - T)
    lg = rig.advance_cycle(log=True)
    assert np.all(lg.dac_torque == held) and np.all(np.isfinite(lg.motor_torque))


def test_watchdog_trips_to_zero_and_recovers(cfg):
    c = cfg.replace({"barrier.enabled": False})
    assert c.watchdog_cycles == 3
    rig = Rig(c)
    tau = np.array([0.3, -0.2])
    for _ in range(3):
        rig.command(tau)
        rig.advance_cycle()
    assert rig.pop_events() == []
    held = rig.truth().applied_torque
    assert np.any(held != 0)
    logs = [rig.advance_cycle(log=True) for _ in range(4)]   # samples 3..6 unanswered
    ev = rig.pop_events()
    assert [e.kind for e in ev] == ["watchdog_trip"]
    t_ns = np.concatenate([lg.t_ns for lg in logs])
    dac = np.concatenate([lg.dac_torque for lg in logs])
    # misses at samples 3, 4, 5: trip at sample 5, zero at t_5 + delay; held until then
    zero_at = 5 * c.cycle_ns + c.delay_ns
    assert np.all(dac[t_ns < zero_at] == held) and np.all(dac[t_ns >= zero_at] == 0.0)
    assert rig.watchdog_tripped and rig.missed_total == 4
    rig.command(tau)
    rig.advance_cycle()
    rig.advance_cycle()
    assert [e.kind for e in rig.pop_events()] == ["watchdog_recover"]
    assert not rig.watchdog_tripped
    assert np.all(rig.truth().applied_torque != 0)


# ---------------------------------------------------------------- determinism


def _stream(c: RigConfig, n: int = 60) -> list[tuple]:
    rig = Rig(c)
    out = []
    for _ in range(n):
        s = rig.sample()
        out.append((s.t_ns, s.q_counts.tobytes(), s.f_counts.tobytes(), s.clipped, rig.truth().tip.tobytes()))
        rig.command(jac(s.q).T @ np.array([0.3, 3.0]) - 0.02 * s.q)
        rig.advance_cycle()
    return out


def test_runs_are_bit_identical_and_seeded(cfg):
    c = cfg.replace({"adc.pot_noise_lsb": 1.0, "adc.joy_noise_lsb": 2.0, "adc.seed": 7, "initial.tip_m": [0.0, 0.37]})
    assert _stream(c) == _stream(c)
    assert _stream(c) != _stream(c.replace({"adc.seed": 8}))


def test_fast_stepping_equals_the_public_api(cfg):
    c = cfg.replace({"initial.tip_m": [0.0, 0.39]})
    fast, slow = Mechanism(c, fast=True), Mechanism(c, fast=False)
    assert fast._lib is not None
    for i in range(400):
        tau = (0.3 * math.sin(i * 0.01), 0.5)
        fast.step(2.5e-4, tau)
        slow.step(2.5e-4, tau)
    a, b = fast.state(), slow.state()
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.tip, b.tip)
    np.testing.assert_array_equal(fast.impulse_on_barrier, slow.impulse_on_barrier)


def test_mechanism_speed_limit_matches_the_pure_function(cfg):
    mech = Mechanism(cfg.replace({"barrier.enabled": False}))
    for w1, w2 in ((3.0, -6.0), (-12.0, 0.5), (0.0, 9.99)):
        mech.link1.angular_velocity = w1
        mech.crank.angular_velocity = w2
        for tau in ((5.0, 5.0), (-5.0, -5.0), (8.5, -0.1)):
            expect = speed_limited(np.array(tau), np.array([w1, w2]), 8.5, 10.0)
            np.testing.assert_allclose(mech.motor_torque(tau), expect, rtol=0, atol=1e-15)


@pytest.mark.parametrize("delay_cycles", [1, 2])
def test_running_ahead_equals_command_then_advance(cfg, delay_cycles):
    """Realtime's order (the cycle's physics first, its sample's command after: run_ahead, settle) gives
    what lockstep's order (command, advance_cycle) gives: every sample, truth and watchdog event, with
    misses, a watchdog trip and its recovery, a refused command and D/A saturation in the sequence."""
    c = cfg.replace({"timing.delay_s": delay_cycles * cfg.timing.cycle_s, "watchdog_cycles": 3})
    rng = np.random.default_rng(7)
    plan = [None if 20 <= k < 26 or k % 17 == 0 else ([float("nan"), 0.0] if k == 40 else
            ([40.0, -40.0] if k == 50 else rng.normal(0.0, 0.6, 2).tolist())) for k in range(120)]
    a, b = Rig(c), Rig(c)
    kinds = set()
    assert b.can_run_ahead
    for k, tau in enumerate(plan):
        sa, sb = a.sample(), b.sample()
        assert np.array_equal(sa.q_counts, sb.q_counts) and np.array_equal(sa.f_counts, sb.f_counts), k
        ta, tb = a.truth(), b.truth()
        assert np.array_equal(ta.q, tb.q) and np.array_equal(ta.qd, tb.qd), k
        assert np.array_equal(ta.applied_torque, tb.applied_torque), k
        b.run_ahead()
        assert b.sample_ns == sa.t_ns and b.t_ns == sa.t_ns + c.cycle_ns
        for rig, ahead in ((a, False), (b, True)):
            try:
                if ahead:
                    rig.settle(tau)
                elif tau is not None:
                    rig.command(tau, sample_t=rig.t)
            except DomainError:
                assert k == 40
            if not ahead:
                rig.advance_cycle()
        ev = [(e.t, e.kind, e.text) for e in a.pop_events()]
        assert ev == [(e.t, e.kind, e.text) for e in b.pop_events()], k
        kinds |= {e[1] for e in ev}
        assert (a.missed_total, a.watchdog_tripped) == (b.missed_total, b.watchdog_tripped), k
    assert a.missed_total > 6 and a.saturated_total == b.saturated_total > 0
    assert kinds == {"watchdog_trip", "watchdog_recover", "dac_saturated"}, kinds


def test_running_ahead_needs_a_delay_of_a_cycle_and_one_settle(cfg):
    short = Rig(cfg.replace({"timing.delay_s": cfg.timing.cycle_s / 2}))
    assert not short.can_run_ahead
    with pytest.raises(ValueError, match="under one cycle"):
        short.run_ahead()
    rig = Rig(cfg)
    with pytest.raises(RuntimeError, match="no cycle ran ahead"):
        rig.settle(None)
    rig.run_ahead()
    for call in (rig.run_ahead, rig.advance_cycle, lambda: rig.command([0.0, 0.0])):
        with pytest.raises(RuntimeError, match="ran ahead"):
            call()
    rig.settle([0.1, 0.0])
    rig.advance_cycle()
