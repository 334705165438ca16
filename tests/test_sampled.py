"""The sampled-data 1-DOF analysis: known answers and a direct simulation."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from hogan_lab.stability.sampled import (
    OneDofLoop,
    closed_loop,
    continuous_roots,
    eigenvalues,
    iterate,
    predicted_label,
    simulate_direct,
    spectral_radius,
)

M_N = 0.4075  # kg, the arm's end-point inertia along the normal at (0, 0.40) m


def _dominant(loop: OneDofLoop, n: int) -> np.ndarray:
    """The n eigenvalues nearest z = 1 (the slow, physical modes), as continuous rates log(z)/T."""
    lam = eigenvalues(loop)
    lam = lam[np.argsort(np.abs(lam - 1.0))][:n]
    s = np.log(lam.astype(complex)) / loop.period_s
    return s[np.argsort(s.imag)]


@pytest.mark.parametrize("ff,contact", [(True, True), (False, True), (True, False)])
def test_continuous_limit_matches_analytic_roots(ff, contact):
    # No delay, T -> 0: z = exp(s T) with s the roots of the continuous impedance (docstring of
    # continuous_roots). The backward difference lags by T/2, so the error is O(T): at T = 1e-5 s
    # and |s| ~ 160 rad/s the relative error is ~1e-3; we ask 1e-2, and first-order convergence
    # (error at T/10 at most 0.2 of the error at T; exactly first order gives 0.1).
    base = OneDofLoop(M_N, 0.8, 65.67, 3.0, ff, contact, tip_mass_kg=0.0)
    errs = []
    for T in (1e-4, 1e-5):
        loop = replace(base, period_s=T, delay_s=0.0, velocity_period_s=T)
        want = continuous_roots(loop)
        want = want[np.argsort(want.imag)]
        got = _dominant(loop, 2)
        errs.append(np.max(np.abs(got - want) / np.abs(want)))
    assert errs[1] < 1e-2
    assert errs[1] < 0.2 * errs[0]


def test_contact_roots_with_force_feedback_depend_on_M_only():
    # eq. 24-25: with force feedback the contact dynamics are M s^2 + (B + b_s) s + (K + k_s):
    # the arm's inertia must drop out (in the continuous, undelayed limit) on the model plant, which has
    # no joint friction (the rig's adds M b_f / m_a to the damping: continuous_roots)
    T = 1e-5
    a = OneDofLoop(0.3, 0.8, 65.67, 3.0, True, True, period_s=T, delay_s=0.0, velocity_period_s=T,
                   friction_nspm=0.0)
    b = replace(a, m_actual_kg=1.2)
    assert np.allclose(_dominant(a, 2), _dominant(b, 2), rtol=2e-3)


@pytest.mark.parametrize("ff,contact,K,B,M", [
    (True, True, 65.67, 3.0, 0.8),      # the paper's setting: stable
    (True, True, 65.67, 3.0, 0.2),      # G > 1 with force feedback: contact unstable
    (False, True, 1000.0, 3.0, 0.4),
    (False, False, 300.0, 3.0, 0.8),    # free motion, lightly damped, stiff: unstable
])
def test_eigenvalues_match_direct_simulation(ff, contact, K, B, M):
    # simulate_direct integrates the ODE (RK4, 360 sub-steps per cycle) with the controller run at
    # the sample instants and its command switched in after the delay: nothing of closed_loop.
    loop = OneDofLoop(M_N, M, K, B, ff, contact)
    z0 = np.array([1e-3, 0.0])
    n = 120
    direct = simulate_direct(loop, z0, n)
    w0 = np.concatenate([z0, [z0[0]], np.zeros(closed_loop(loop)[0].shape[0] - 3)])
    pred = iterate(loop, w0, n)
    scale = np.max(np.abs(direct[:, 0]))
    # RK4 at h = 25 us on modes up to ~1000 rad/s: local error ~ (h w)^5 ~ 1e-8 per step
    assert np.max(np.abs(direct[:, 0] - pred[:, 0])) < 1e-6 * scale
    # and the growth rate of the direct simulation is the spectral radius
    rho = spectral_radius(loop)
    k1, k2 = 60, 120
    amp = lambda k: np.max(np.abs(direct[k - 10:k + 1, :2] / np.array([1.0, 0.01])))  # noqa: E731
    measured = (amp(k2) / amp(k1)) ** (1.0 / (k2 - k1))
    assert measured == pytest.approx(rho, abs=0.02)


def test_fractional_delay_between_zero_and_one_cycle():
    # the delay 0 < d < T (D/A switch inside the cycle) is on the grid of the direct simulation
    loop = OneDofLoop(M_N, 0.8, 200.0, 2.0, True, True, delay_s=0.0045)
    z0 = np.array([1e-3, 0.0])
    direct = simulate_direct(loop, z0, 50)
    w0 = np.concatenate([z0, [z0[0]], np.zeros(closed_loop(loop)[0].shape[0] - 3)])
    pred = iterate(loop, w0, 50)
    assert np.max(np.abs(direct[:, 0] - pred[:, 0])) < 1e-6 * np.max(np.abs(direct[:, 0]))


def test_more_delay_is_less_stable():
    # a physical sanity check: at fixed gains a longer delay never lowers the spectral radius here
    rs = [spectral_radius(OneDofLoop(M_N, 0.8, 300.0, 3.0, False, False, delay_s=d))
          for d in (0.0, 0.0045, 0.009, 0.018)]
    assert all(b > a for a, b in zip(rs, rs[1:]))


def test_predicted_label_paper_setting():
    assert predicted_label(M_N, 0.8, 65.67, 3.0, True)[0] == "stable"
    assert predicted_label(M_N, 0.8, 65.67, 3.0, False)[0] == "stable"


def test_bad_input_names_the_field():
    with pytest.raises(ValueError, match="m_target_kg"):
        OneDofLoop(M_N, 0.0, 65.67, 3.0, True, True)
    with pytest.raises(ValueError, match="k_npm"):
        OneDofLoop(M_N, 0.8, -1.0, 3.0, True, True)
    with pytest.raises(ValueError, match="force_feedback"):
        OneDofLoop(M_N, 0.8, 1.0, 3.0, "yes", True)


# --- the three laws, with every linear element of the rig --------------------------------------------

from hogan_lab.stability.sampled import (  # noqa: E402
    LAWS,
    initial_state,
    joint_friction_matrix,
    normal_projection,
    plant,
    rig_loop_params,
)

ENV = {"env_k_npm": 1000.0, "env_b_nspm": 2.0, "env_mass_kg": 0.1}  # a mounted barrier (rig_sim.yaml's mass, damping)


def _matched_error(loop: OneDofLoop) -> float:
    """Largest relative distance between each continuous root and the nearest sampled rate log(z)/T."""
    want = continuous_roots(loop)
    lam = eigenvalues(loop)
    lam = lam[np.argsort(np.abs(lam - 1.0))][:want.size]  # the slow, physical modes
    got = list(np.log(lam.astype(complex)) / loop.period_s)
    err = 0.0
    for w in sorted(want, key=lambda r: -abs(r)):
        j = int(np.argmin([abs(g - w) for g in got]))
        err = max(err, abs(got.pop(j) - w) / abs(w))
    return err


@pytest.mark.parametrize("law", LAWS)
@pytest.mark.parametrize("ff,contact,env", [(True, True, False), (False, True, False), (True, False, False),
                                            (True, True, True), (False, True, True)])
def test_each_law_tends_to_its_continuous_roots(law, ff, contact, env):
    # no delay, T -> 0: every law's sampled loop (friction, joystick damper, mounted barrier included)
    # tends to its continuous loop, at first order (the backward difference and the admittance's
    # Euler step lag by O(T))
    base = OneDofLoop(M_N, 0.8, 65.67, 3.0, ff, contact, tip_mass_kg=0.0, law=law, **(ENV if env else {}))
    errs = [_matched_error(replace(base, period_s=T, delay_s=0.0, velocity_period_s=T)) for T in (1e-4, 1e-5)]
    assert errs[1] < 1e-2
    assert errs[1] < 0.2 * errs[0]


def test_continuous_roots_are_the_hand_polynomials():
    # the closed forms of continuous_roots' docstring (rigid barrier), against the loop's own matrix
    ma, M, K, B, bf = M_N, 0.8, 65.67, 3.0, 0.15
    kw = {"friction_nspm": bf, "tip_mass_kg": 0.0}
    lp = OneDofLoop(ma, M, K, B, True, True, **kw)
    ks, bs = lp.k_s_npm, lp.b_s_nspm
    kp, kd = 187.5, 12.7
    cases = [
        (OneDofLoop(ma, M, K, B, True, True, **kw), [M, B + bs + M * bf / ma, K + ks]),
        (OneDofLoop(ma, M, K, B, False, True, **kw), [ma, ma / M * B + bf + bs, ma / M * K + ks]),
        (OneDofLoop(ma, M, K, B, True, False, **kw), [M, B + M * bf / ma, K]),
        (OneDofLoop(ma, M, K, B, True, True, law="jt_pd", **kw), [ma, B + bf + bs, K + ks]),
        (OneDofLoop(ma, M, K, B, True, True, law="admittance", kp_n_npm=kp, kd_n_nspm=kd, **kw),
         np.polyadd(np.polymul([ma, kd + bf + bs, kp + ks], [M, B, K]), [kp * bs, kp * ks])),
        (OneDofLoop(ma, M, K, B, False, True, law="admittance", kp_n_npm=kp, kd_n_nspm=kd, **kw),
         np.polymul([ma, kd + bf + bs, kp + ks], [M, B, K])),
    ]
    for loop, poly in cases:
        got = np.sort_complex(continuous_roots(loop))
        want = np.sort_complex(np.roots(poly))
        assert np.allclose(got, want, rtol=1e-8), (loop.law, loop.force_feedback, loop.contact)


@pytest.mark.parametrize("law,ff,contact,env,K,B,M", [
    ("jt_pd", False, True, False, 65.67, 3.0, 0.8),
    ("jt_pd", False, False, False, 2500.0, 3.0, 0.8),     # stiff, lightly damped, free: unstable
    ("admittance", True, True, False, 65.67, 3.0, 0.8),
    ("admittance", False, False, False, 400.0, 10.0, 0.2),
    ("admittance", True, True, True, 65.67, 3.0, 0.8),
    ("eq23", True, True, True, 65.67, 3.0, 0.8),
    ("eq23", True, True, True, 65.67, 3.0, 0.2),          # G = +1 against the mounted barrier
    ("eq23", False, True, True, 1000.0, 3.0, 0.4),
])
def test_each_law_matches_the_direct_simulation(law, ff, contact, env, K, B, M):
    # simulate_direct: RK4 on the ODE with each law run in plain scalars at the samples (its own
    # state, the admittance's Euler step), nothing of closed_loop; the tip has its 20 g in free motion
    loop = OneDofLoop(M_N, M, K, B, ff, contact, tip_mass_kg=0.0 if contact and not env else 0.02, law=law,
                      **(ENV if env else {}))
    n_z = plant(loop)[0].shape[0]
    z0 = np.zeros(n_z)
    z0[0] = 1e-3
    n = 120
    direct = simulate_direct(loop, z0, n)
    pred = iterate(loop, initial_state(loop, z0), n)
    scale = np.max(np.abs(direct[:, 0]))
    # RK4 at h = 25 us: the positions of both masses agree to 1e-6 of full scale
    assert np.max(np.abs(direct[:, 0] - pred[:, 0])) < 1e-6 * scale
    if n_z == 4:
        assert np.max(np.abs(direct[:, 2] - pred[:, 2])) < 1e-6 * scale
    # and the growth rate of the direct simulation is the spectral radius
    rho = spectral_radius(loop)
    k1, k2 = 60, 120
    amp = lambda k: np.max(np.abs(direct[k - 10:k + 1, 0]))  # noqa: E731
    assert (amp(k2) / amp(k1)) ** (1.0 / (k2 - k1)) == pytest.approx(rho, abs=0.02)


def test_friction_along_n_is_the_joints_dissipation():
    # moving at 1 m/s along n, the joints dissipate c (q1'^2 + q2'^2 + (q2' - q1')^2) W: that is b_f x 1^2
    from rig_sim.mechanism import inverse_kinematics

    l1 = l2 = 0.3
    c = 0.005
    for tip, n in (((0.0, 0.40), (0.0, 1.0)), ((0.1, 0.35), (0.6, 0.8))):
        q = inverse_kinematics(l1, l2, tip)
        J = np.array([[-l1 * np.sin(q[0]), -l2 * np.sin(q[1])], [l1 * np.cos(q[0]), l2 * np.cos(q[1])]])
        w = np.linalg.solve(J, n)
        power = c * (w[0] ** 2 + w[1] ** 2 + (w[1] - w[0]) ** 2)
        assert normal_projection(l1, l2, q, joint_friction_matrix(c), n) == pytest.approx(power, rel=1e-12)


def test_rig_loop_params_of_the_defaults():
    from hogan_lab.base.nodeparams import default_params

    rig, ctrl = default_params("rig_sim"), default_params("impedance_controller")
    p = rig_loop_params(rig, ctrl)
    assert p["env_k_npm"] == 0.0 and p["env_mass_kg"] == 0.0  # rigid by default
    assert 0.1 < p["friction_nspm"] < 0.2  # 0.005 N m s/rad at 0.3 m links: ~0.15 N s/m
    mounted = rig_loop_params({**rig, "barrier.mount_stiffness_npm": 1000.0}, ctrl)
    assert (mounted["env_k_npm"], mounted["env_b_nspm"], mounted["env_mass_kg"]) == (
        1000.0, rig["barrier.mount_damping_nspm"], rig["barrier.mount_mass_kg"])


def test_admittance_pd_along_n_is_the_laws_end_point_stiffness():
    # the reduction: the admittance law's joint PD, with its reference displaced by a small dx along n
    # (qdot = 0), pushes the end point with J^-T tau . n = kp_n dx
    from hogan_lab.base.nodeparams import default_params
    from hogan_lab.stability.inprocess import configs
    from hogan_lab.stability.sampled import contact_configuration
    from impedance_controller.laws import AdmittanceLaw

    rig, ctrl = default_params("rig_sim"), default_params("impedance_controller")
    p = rig_loop_params(rig, ctrl)
    q, n = contact_configuration(rig)
    n = np.array(n)
    _, cfg, _ = configs(controller={"law": "admittance", "force_feedback": False})
    law = AdmittanceLaw.from_config(cfg)
    m, T = cfg.model, cfg.velocity_period_s
    M, K = cfg.impedance.M[0, 0], cfg.impedance.K[0, 0]
    x = np.array(m.tip_position(q))
    # the first step starts x_c = L(q), v_c = 0 and integrates once: x_c = x + T^2 K (x0 - x) / M,
    # so this x0 puts the reference dx beyond x along n; q' = 0, so the PD's Kd term is zero
    dx = 1e-6
    out = law.step(np.array(q), np.zeros(2), np.zeros(2), x + n * dx * M / (K * T * T), T)
    assert np.allclose(law.reference[0], x + dx * n, rtol=0, atol=1e-15)
    f = np.linalg.solve(np.array(m.jacobian(q)).T, np.asarray(out.torque))
    assert float(f @ n) / dx == pytest.approx(p["kp_n_npm"], rel=1e-4)
    with pytest.raises(ValueError, match="kp_n_npm"):
        OneDofLoop(M_N, 0.8, 65.67, 3.0, True, True, law="admittance", kp_n_npm=0.0)
    with pytest.raises(ValueError, match="law"):
        OneDofLoop(M_N, 0.8, 65.67, 3.0, True, True, law="pid")
    with pytest.raises(ValueError, match="env_mass_kg"):
        OneDofLoop(M_N, 0.8, 65.67, 3.0, True, True, env_k_npm=1000.0, env_mass_kg=0.0)


def test_jt_pd_free_motion_limit_is_the_lightest_direction():
    # jt_pd does not shape the inertia: free motion Ma x'' + B x' + K x = 0 decouples along Ma's
    # eigenvectors, and the lighter one (0.29 kg, against m_n = 0.41 kg along n) sets the limit; the rig
    # agrees: K = 65.67 N/m, B = 30 N s/m is divergent (measured on the embedded path, 2 s)
    from hogan_lab.stability.sampled import contact_configuration, principal_free_loops
    from hogan_lab.stability.cells import Cell, run_cell
    from hogan_lab.base.nodeparams import default_params
    from hogan_lab.stability.inprocess import configs

    rig = default_params("rig_sim")
    _, cfg, _ = configs()
    q, _ = contact_configuration(rig)
    ma = cfg.model.endpoint_inertia(q)
    alts = principal_free_loops(rig, ma)
    assert sorted(a["m_actual_kg"] for a in alts) == pytest.approx(sorted(np.linalg.eigvalsh(ma)), rel=1e-12)
    assert min(a["m_actual_kg"] for a in alts) < M_N
    normal_only = predicted_label(M_N, 1.0, 65.67, 30.0, False, law="jt_pd")
    both = predicted_label(M_N, 1.0, 65.67, 30.0, False, law="jt_pd", free_alternatives=alts)
    assert normal_only[1] < 1.0 < both[1]
    row = run_cell(Cell("circle", False, 65.67, 30.0, 1.0, duration_s=2.0, law="jt_pd"))
    assert row["label"] == "divergent" and row["predicted"] == "divergent"


def test_undamped_admittance_reference_is_marginal_not_unstable():
    # B = 0 without force feedback: the reference is an undamped oscillator under semi-implicit Euler,
    # area-preserving, so two eigenvalues lie on the unit circle (to rounding); marginal is not divergent
    from hogan_lab.stability.sampled import MARGINAL_TOL

    loop = OneDofLoop(M_N, 0.8, 65.67, 0.0, False, False, tip_mass_kg=0.02, law="admittance")
    lam = eigenvalues(loop)
    assert abs(abs(lam[0]) - 1.0) < 1e-12 and abs(abs(lam[1]) - 1.0) < 1e-12 and abs(lam[2]) < 0.99
    assert predicted_label(M_N, 0.8, 65.67, 0.0, False, law="admittance")[0] == "stable"
    # a growth just above the tolerance is unstable: eq. 23 with B = 0 at K = 65.67 N/m (|z| = 1.003)
    label, rf, _ = predicted_label(M_N, 0.8, 65.67, 0.0, False)
    assert label == "divergent" and rf > 1.0 + 1e3 * MARGINAL_TOL


def test_contact_loop_checked_over_the_pressed_chord():
    # The circle presses on the face from x = +sqrt(r^2 - (y_face - y_c)^2) to its mirror (0.0866 m for
    # r = 0.10 m, centre 0.35 m, face 0.40 m); m_n runs from 0.35 to 0.52 kg along it, and at M = m_n of the
    # reference point the touch end has G = m_n / M - 1 > 0: eq. 23 with force feedback chatters there
    # (K = 65.67 N/m, B = 10 N s/m: the rig chatters on every lap), where the reference point alone says stable.
    from hogan_lab.stability.cells import Cell, cell_setup, contact_alternatives, pressed_points
    from hogan_lab.stability.inprocess import normal_inertia

    cell = Cell("circle", True, 65.67, 10.0, 1.0)
    rig_cfg, ctrl_cfg, profile, barrier, m_n, M = cell_setup(cell)
    pts = pressed_points(rig_cfg, profile, barrier, cell.duration_s)
    half = float(np.sqrt(0.10 ** 2 - 0.05 ** 2))
    assert min(p[0] for p in pts) == pytest.approx(-half, abs=2e-3)
    assert max(p[0] for p in pts) == pytest.approx(half, abs=2e-3)
    assert all(p[1] == pytest.approx(0.40, abs=1e-12) for p in pts)
    alts = contact_alternatives(rig_cfg, ctrl_cfg, profile, barrier, cell.duration_s)
    masses = [a["m_actual_kg"] for a in alts]
    for p, m in zip(pts, masses):
        assert m == pytest.approx(normal_inertia(ctrl_cfg, p, (0.0, 1.0)), rel=1e-12)
    assert min(masses) < 0.36 and max(masses) > 0.51
    ref = predicted_label(m_n, M, 65.67, 10.0, True)
    chord = predicted_label(m_n, M, 65.67, 10.0, True, contact_alternatives=alts)
    assert ref[0] == "stable" and chord[0] == "chattering"
    assert ref[2] < 1.0 < chord[2]
