"""The pluggable law (impedance_controller.laws): the registry, eq. 23 through it bit for bit, and each
law against its own analytic closed loop on the model plant; IK; bad parameters; bad inputs. Core only."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from impedance_controller.cycle import JOY, POTS, X0, ControllerCycle
from impedance_controller.eq23 import BackwardDifference, DomainError, Impedance, impedance_law
from impedance_controller.laws import (LAWS, AdmittanceLaw, Eq23Law, JointPd, JtPdLaw, inverse_kinematics, make_law,
                                       wrap_angle)
from impedance_controller.params import SPEC, ControllerConfig, default_model, default_params

MODEL = default_model()
FIG3 = Impedance.isotropic(0.8, 3.0, 65.67)
IMP_ND = Impedance(M=[[1.0, 0.3], [0.3, 0.4]], B=[[4.0, 1.0], [1.0, 3.0]], K=[[80.0, -20.0], [-20.0, 50.0]])
DEFAULTS = default_params()
CFG = ControllerConfig.from_params(DEFAULTS)
PD = CFG.admittance
T = CFG.velocity_period_s  # 9 ms


def cfg_with(**params) -> ControllerConfig:
    return ControllerConfig.from_params({**DEFAULTS, **params})


def rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def ik(x, elbow: float = 1.0) -> np.ndarray:
    q, ok = inverse_kinematics(MODEL, x, elbow)
    assert ok
    return np.array(q)


RNG = np.random.default_rng(15)
CASES = []
while len(CASES) < 30:
    q = RNG.uniform(-math.pi, math.pi, 2)
    if MODEL.sigma_min(q) < 2 * MODEL.singular_sigma_m:
        continue
    CASES.append((q, RNG.uniform(-4, 4, 2), RNG.uniform(-5, 5, 2), RNG.uniform(-0.5, 0.5, 2)))


# ---- the registry and the paper's law through it ---------------------------------------------------

def test_registry_names_and_the_parameter_choices():
    assert list(LAWS) == ["eq23", "jt_pd", "admittance"]
    assert SPEC["law"].choices is None  # a plugin may be named too; every built-in is listed in its text
    assert all(name in SPEC["law"].description for name in LAWS)
    assert DEFAULTS["law"] == "eq23" and CFG.law == "eq23"  # the YAML's default: the paper's law
    for name, cls in LAWS.items():
        law = make_law(cfg_with(law=name))
        assert type(law) is cls and law.name == name


@pytest.mark.parametrize("ff", [True, False])
def test_eq23_through_the_registry_is_bit_identical(ff):
    cfg = cfg_with(force_feedback=ff)
    law = cfg.make_law()
    for imp in (FIG3, IMP_ND):
        law = Eq23Law(imp, ff, MODEL)
        for q, qd, f, x0 in CASES:
            a = law.step(q, qd, f, x0, T)
            b = impedance_law(q, qd, f, x0, imp, ff, MODEL)
            for name in ("torque", "x", "xdot", "force_base", "m_actual", "ff_gain"):
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
            assert a.singular == b.singular


def test_the_cycle_with_eq23_gives_todays_torques_bit_for_bit():
    """The cycle (default config: eq23, force feedback, fig. 3) against impedance_law + BackwardDifference +
    the clip, i.e. the cycle as it was before the pluggable law, over a moving, wrapping, pressing stream."""
    cy = ControllerCycle(CFG)
    vel = BackwardDifference(T)
    t_ns = int(round(T * 1e9))
    for k in range(200):
        q = np.array([0.9 + 0.4 * math.sin(0.05 * k), 2.2 + 1.2 * k * 0.01])  # q2 crosses pi: the wrap
        q = (q + math.pi) % (2 * math.pi) - math.pi
        f = np.array([3.0 * math.sin(0.1 * k), -2.0 + 0.01 * k])
        x0 = np.array([0.1 * math.cos(0.03 * k), 0.35 + 0.1 * math.sin(0.03 * k)])
        cy.offer(POTS, k * t_ns, q)
        cy.offer(JOY, k * t_ns, f)
        (ans,) = cy.offer(X0, k * t_ns, x0)
        ref = impedance_law(q, vel.update(q), f, x0, CFG.impedance, True, CFG.model).torque
        np.testing.assert_array_equal(ans.torque, np.clip(ref, -CFG.torque_limit_nm, CFG.torque_limit_nm))


def test_bad_law_name_is_refused_naming_it():
    # the built-ins first, then the installed entry points of hogan.laws (the example plugin's passivity)
    with pytest.raises(ValueError, match=r"law: must be one of \['eq23', 'jt_pd', 'admittance'(, '[a-z_]+')*\]"):
        cfg_with(law="pid")
    with pytest.raises(DomainError, match="law: must be one of"):
        make_law(dataclasses.replace(CFG, law="pid"))


# ---- jt_pd ---------------------------------------------------------------------------------------

def test_jt_pd_torque_is_the_transpose_formula():
    for imp in (FIG3, IMP_ND):
        law = JtPdLaw(imp, MODEL)
        for q, qd, f, x0 in CASES:
            J = MODEL.jacobian(q)
            ref = J.T @ (imp.K @ (x0 - MODEL.tip_position(q)) - imp.B @ (J @ qd))
            out = law.step(q, qd, f, x0, T)
            np.testing.assert_allclose(out.torque, ref, rtol=1e-12, atol=1e-12)
            np.testing.assert_array_equal(out.force_base, [0.0, 0.0])  # the force never enters
            np.testing.assert_array_equal(out.ff_gain, np.zeros((2, 2)))  # G = 0: no force feedback
            np.testing.assert_allclose(out.m_actual, MODEL.endpoint_inertia(q), rtol=1e-12)


def test_jt_pd_closed_loop_is_the_arms_own_inertia_with_K_and_B():
    """On the model plant I q'' + C q' = tau - J^t F: Lambda x'' + B x' + K (x - x0) = -F + Lambda J' q' - J^-t C q',
    Lambda = J^-t I J^-1 (the velocity products vanish for small motion): exact at every state."""
    for imp in (FIG3, IMP_ND):
        law = JtPdLaw(imp, MODEL)
        for q, qd, f, x0 in CASES:
            F = rot(q[1]) @ f
            J = MODEL.jacobian(q)
            tau = law.step(q, qd, f, x0, T).torque
            qdd = np.linalg.solve(MODEL.inertia(q), tau - MODEL.coriolis(q, qd) - J.T @ F)
            xdd = J @ qdd + MODEL.jdot_qdot(q, qd)
            lam = MODEL.endpoint_inertia(q)
            lhs = lam @ xdd + imp.B @ (J @ qd) + imp.K @ (MODEL.tip_position(q) - x0)
            rhs = -F + lam @ MODEL.jdot_qdot(q, qd) - np.linalg.solve(J.T, MODEL.coriolis(q, qd))
            scale = max(np.abs(lhs).max(), np.abs(lam @ xdd).max(), 1.0)
            np.testing.assert_allclose(lhs, rhs, rtol=0, atol=1e-9 * scale)


def _plant_rhs(law, x0, f_ext):
    """The model as plant, the law evaluated continuously (exact q, q'; F_ext read by the joystick)."""
    def rhs(_t, s):
        q, qd = s[:2], s[2:]
        tau = law.step(q, qd, rot(q[1]).T @ f_ext, x0, T).torque
        qdd = np.linalg.solve(MODEL.inertia(q), tau - MODEL.coriolis(q, qd) - MODEL.jacobian(q).T @ f_ext)
        return np.concatenate([qd, qdd])
    return rhs


XP = np.array([0.05, 0.38])  # a point near the contact configuration, m


@pytest.mark.parametrize("imp", [FIG3, IMP_ND], ids=["fig3", "non-diagonal"])
def test_jt_pd_static_stiffness_is_K(imp):
    """At rest under a constant F the equilibrium is x = x0 - K^-1 F exactly (q'' = 0 there)."""
    law = JtPdLaw(imp, MODEL)
    F = np.array([1.5, -2.0])
    x_eq = XP - np.linalg.solve(imp.K, F)
    s = np.concatenate([ik(x_eq), [0.0, 0.0]])
    qdd = _plant_rhs(law, XP, F)(0.0, s)[2:]
    np.testing.assert_allclose(qdd, 0.0, atol=1e-11)
    # and nowhere else along the line: 1 mm off, the arm is pushed back towards x_eq
    s_off = np.concatenate([ik(x_eq + [0.0, 1e-3]), [0.0, 0.0]])
    assert np.abs(_plant_rhs(law, XP, F)(0.0, s_off)[2:]).max() > 1e-3


@pytest.mark.parametrize("imp", [FIG3, IMP_ND], ids=["fig3", "non-diagonal"])
def test_jt_pd_free_response_is_the_linearised_lambda_K_B_system(imp):
    """Small motion about x0: the eigenvalues of the linearised plant + law equal those of
    Lambda x'' + B x' + K x = 0 (Lambda at x0), and a 1 mm release follows that linear response."""
    law = JtPdLaw(imp, MODEL)
    rhs = _plant_rhs(law, XP, np.zeros(2))
    q0 = ik(XP)
    lam = MODEL.endpoint_inertia(q0)
    A_ref = np.block([[np.zeros((2, 2)), np.eye(2)], [-np.linalg.solve(lam, imp.K), -np.linalg.solve(lam, imp.B)]])
    # the linearised plant in joint coordinates, by central differences (exact up to O(h^2))
    s0 = np.concatenate([q0, [0.0, 0.0]])
    h = 1e-6
    A_q = np.column_stack([(rhs(0, s0 + h * e) - rhs(0, s0 - h * e)) / (2 * h) for e in np.eye(4)])
    ev, ev_ref = np.sort_complex(np.linalg.eigvals(A_q)), np.sort_complex(np.linalg.eigvals(A_ref))
    np.testing.assert_allclose(ev, ev_ref, rtol=1e-6)
    # the release: x(t) - x0 = first block of expm(A_ref t) z0
    dx = np.array([1e-3, -0.5e-3])
    t_eval = np.linspace(0.0, 0.6, 61)
    sol = solve_ivp(rhs, (0.0, 0.6), np.concatenate([ik(XP + dx), [0.0, 0.0]]), method="DOP853", rtol=1e-10,
                    atol=1e-12, t_eval=t_eval)
    assert sol.success
    x = np.array([MODEL.tip_position(s[:2]) for s in sol.y.T]) - XP
    x_ref = np.array([(expm(A_ref * t) @ np.concatenate([dx, [0.0, 0.0]]))[:2] for t in t_eval])
    # what is left is the nonlinearity, O(|dx|) relative: 1 mm on 0.3 m links
    assert np.max(np.linalg.norm(x - x_ref, axis=1)) < 5e-3 * np.linalg.norm(dx)  # measured 7e-4; B off 10 %: 3e-2


# ---- admittance ----------------------------------------------------------------------------------

def _discrete_reference(imp: Impedance, x_start, x0, F, T_s: float, n: int) -> np.ndarray:
    """x_c of the semi-implicit Euler recursion as one linear map z_{k+1} = A z_k + c, z = (x_c, v_c)."""
    Mi = np.linalg.inv(imp.M)
    I2 = np.eye(2)
    A = np.block([[I2 - T_s**2 * Mi @ imp.K, T_s * (I2 - T_s * Mi @ imp.B)],
                  [-T_s * Mi @ imp.K, I2 - T_s * Mi @ imp.B]])
    c = np.concatenate([T_s**2 * Mi @ (imp.K @ x0 - F), T_s * Mi @ (imp.K @ x0 - F)])
    z = np.concatenate([x_start, [0.0, 0.0]])
    out = []
    for _ in range(n):
        z = A @ z + c
        out.append(z[:2])
    return np.array(out)


@pytest.mark.parametrize("ff", [True, False])
def test_admittance_reference_is_the_discrete_target(ff):
    """The arm held still at q: x_c starts at L(q) and follows the recursion exactly (F = 0 without ff)."""
    q = ik([0.1, 0.33])
    f_joy = np.array([1.0, -2.5])
    F = rot(q[1]) @ f_joy if ff else np.zeros(2)
    law = AdmittanceLaw(IMP_ND, MODEL, PD, ff)
    assert law.reference is None
    xs = []
    for _ in range(150):
        out = law.step(q, [0.0, 0.0], f_joy, XP, T)
        xs.append(law.reference[0])
        np.testing.assert_array_equal(out.force_base, F)
    ref = _discrete_reference(IMP_ND, MODEL.tip_position(q), XP, F, T, 150)
    np.testing.assert_allclose(np.array(xs), ref, rtol=0, atol=1e-13)
    assert np.linalg.norm(ref[-1] - ref[0]) > 0.01  # a real excursion, m


def test_admittance_reference_tends_to_the_continuous_target_as_T_goes_to_0():
    """M v' + B v + K (x_c - x0) = -F from rest at x_start: the Euler reference's error is O(T)."""
    imp, F = IMP_ND, np.array([0.5, -1.0])
    q = ik([0.1, 0.33])
    x_start = MODEL.tip_position(q)
    Mi = np.linalg.inv(imp.M)
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-Mi @ imp.K, -Mi @ imp.B]])
    x_eq = XP - np.linalg.solve(imp.K, F)  # the continuous system's rest point
    t_end = 0.45
    errs = []
    for T_s in (9e-3, 9e-4, 9e-5):
        n = int(round(t_end / T_s))
        law = AdmittanceLaw(imp, MODEL, PD, True)
        for _ in range(n):
            law.step(q, [0.0, 0.0], rot(q[1]).T @ F, XP, T_s)
        exact = x_eq + (expm(A * n * T_s) @ np.concatenate([x_start - x_eq, [0.0, 0.0]]))[:2]
        errs.append(np.linalg.norm(law.reference[0] - exact))
    assert errs[0] > errs[1] > errs[2]
    assert 5 < errs[0] / errs[1] < 20 and 5 < errs[1] / errs[2] < 20  # first order: x10 per decade of T
    assert errs[2] < 1e-4  # m


def _sampled_run(law, x_start, x0, f_ext, n, substeps=12):
    """The model plant under the law at T with the cycle's backward-difference rates, torque held
    (zero-order hold) between samples, no delay; F_ext (the force the tip exerts) read by the joystick."""
    q = ik(x_start)
    qd = np.zeros(2)
    vel = BackwardDifference(T)
    h = T / substeps

    def f(s, tau):
        qq, ww = s[:2], s[2:]
        qdd = np.linalg.solve(MODEL.inertia(qq), tau - MODEL.coriolis(qq, ww) - MODEL.jacobian(qq).T @ f_ext)
        return np.concatenate([ww, qdd])

    s = np.concatenate([q, qd])
    qs, qcs = [], []
    for _ in range(n):
        tau = law.step(s[:2], vel.update(s[:2]), rot(s[1]).T @ f_ext, x0, T).torque
        qcs.append(inverse_kinematics(MODEL, law.reference[0], math.sin(s[1] - s[0]))[0])
        qs.append(s[:2].copy())
        for _ in range(substeps):  # RK4
            k1 = f(s, tau)
            k2 = f(s + 0.5 * h * k1, tau)
            k3 = f(s + 0.5 * h * k2, tau)
            k4 = f(s + h * k3, tau)
            s = s + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.array(qs), np.array(qcs), s


def test_admittance_pd_tracks_with_the_static_error_Kp_inverse_Jt_F():
    """Under a constant force the reference settles at x0 - K^-1 F, and the joint PD holds the arm at
    q = q_c - Kp^-1 J^t F (the analytic static error); on the way the error stays within a few times it."""
    imp = FIG3
    F = np.array([0.8, 1.2])
    law = AdmittanceLaw(imp, MODEL, PD, True)
    qs, qcs, s = _sampled_run(law, XP, XP, F, 600)  # 5.4 s: the target (zeta = 0.19) has settled
    xc_eq = XP - np.linalg.solve(imp.K, F)
    np.testing.assert_allclose(law.reference[0], xc_eq, atol=2e-6)
    q_c = ik(xc_eq)
    err_static = np.linalg.solve(np.diag(PD.kp_nm_per_rad), MODEL.jacobian(s[:2]).T @ F)
    np.testing.assert_allclose(q_c - s[:2], err_static, rtol=1e-3, atol=1e-7)
    assert np.abs(s[2:]).max() < 1e-4  # at rest, rad/s
    err = np.abs(np.vectorize(wrap_angle)(qcs - qs))
    assert err.max() < 4 * np.abs(err_static).max()


def test_admittance_default_pd_is_stable_at_T_with_one_cycle_delay_for_every_coupling():
    """The YAML's gains (kp = 0.03 I_ii / T^2, kd = 0.22 I_ii / T): the linearised sampled loop, the
    torque of sample k on the D/A from t_k + T to t_k + 2T (rig_sim's default delay = one cycle), rates
    by backward difference, has spectral radius < 0.95 for every cos(q2 - q1); twice the kp is unstable."""
    def radius(kp, kd, cs):
        Ii = np.linalg.inv(np.array([[MODEL.i11_kgm2, MODEL.i12_kgm2 * cs], [MODEL.i12_kgm2 * cs, MODEL.i22_kgm2]]))
        Z, E = np.zeros((2, 2)), np.eye(2)
        Kp, Kd = np.diag(kp), np.diag(kd)
        # state (q_k, q'_k, q_{k-1}, u_{k-1}): u_{k-1} acts over [t_k, t_k+1]
        A = np.block([[E, T * E, Z, 0.5 * T * T * Ii], [Z, E, Z, T * Ii], [E, Z, Z, Z], [-Kp - Kd / T, Z, Kd / T, Z]])
        return np.abs(np.linalg.eigvals(A)).max()

    cs = np.linspace(-1.0, 1.0, 41)
    kp, kd = PD.kp_nm_per_rad, PD.kd_nms_per_rad
    np.testing.assert_allclose(kp, 0.03 * np.array([MODEL.i11_kgm2, MODEL.i22_kgm2]) / T**2, rtol=0.02)
    np.testing.assert_allclose(kd, 0.22 * np.array([MODEL.i11_kgm2, MODEL.i22_kgm2]) / T, rtol=0.02)
    assert max(radius(kp, kd, c) for c in cs) < 0.95
    assert max(radius(2 * np.array(kp), kd, c) for c in cs) > 1.0


def test_admittance_follows_the_measured_elbow_branch():
    x = np.array([0.1, 0.33])
    for elbow in (1.0, -1.0):
        q = np.array(inverse_kinematics(MODEL, x, elbow)[0])
        law = AdmittanceLaw(FIG3, MODEL, PD, False)
        out = law.step(q, [0.0, 0.0], [0.0, 0.0], x, T)
        # x_c = x0 = L(q) at rest: q_c = q on the same branch, so no torque at all
        np.testing.assert_allclose(out.torque, 0.0, atol=1e-9)


def test_admittance_out_of_reach_reference_is_held_at_the_nearest_reachable_point():
    q = ik([0.0, 0.5])
    law = AdmittanceLaw(Impedance.isotropic(0.1, 2.0, 400.0), MODEL, PD, False)
    for _ in range(60):
        out = law.step(q, [0.0, 0.0], [0.0, 0.0], [0.0, 0.9], T)  # x0 beyond l1 + l2 = 0.6 m
    assert np.linalg.norm(law.reference[0]) > 0.6
    assert out.singular and np.all(np.isfinite(out.torque))
    qc, ok = inverse_kinematics(MODEL, law.reference[0], 1.0)
    assert not ok and MODEL.sigma_min(qc) == pytest.approx(MODEL.singular_sigma_m, rel=1e-9)


# ---- inverse kinematics ---------------------------------------------------------------------------

def test_ik_round_trip_both_branches():
    for q, *_ in CASES:
        x = MODEL.tip_position(q)
        q_back, ok = inverse_kinematics(MODEL, x, math.sin(q[1] - q[0]))
        assert ok
        np.testing.assert_allclose([wrap_angle(a - b) for a, b in zip(q_back, q)], 0.0, atol=1e-9)
        for elbow in (1.0, -1.0):
            qb, _ = inverse_kinematics(MODEL, x, elbow)
            np.testing.assert_allclose(MODEL.tip_position(qb), x, atol=1e-12)
            assert math.copysign(1.0, math.sin(qb[1] - qb[0])) == elbow


# ---- the cycle runs the law the configuration names ----------------------------------------------

def _offer(cy, k, q, f=(0.0, 0.0), x0=XP, t_ns=int(round(T * 1e9))):
    cy.offer(POTS, k * t_ns, np.array(q, dtype=float))
    cy.offer(JOY, k * t_ns, np.array(f, dtype=float))
    return cy.offer(X0, k * t_ns, np.array(x0, dtype=float))


def test_cycle_law_change_starts_afresh_a_retune_keeps_the_state_a_gap_restarts_it():
    q = ik([0.05, 0.36])
    cy = ControllerCycle(cfg_with(law="admittance"))
    for k in range(20):
        _offer(cy, k, q)
    ref = cy.law.reference[0]
    assert np.linalg.norm(ref - MODEL.tip_position(q)) > 1e-3  # moving towards x0
    cy.set_config(cfg_with(law="admittance", K=[70.0, 70.0]))  # same law, new K: the reference continues
    assert type(cy.law) is AdmittanceLaw and cy.law.pd == PD
    np.testing.assert_array_equal(cy.law.reference[0], ref)
    _offer(cy, 20, q)
    _offer(cy, 25, q)  # a gap of 4 samples: the velocity estimate and the law start afresh
    x_after = _discrete_reference(cy.law.impedance, MODEL.tip_position(q), XP, np.zeros(2), T, 1)[0]
    np.testing.assert_allclose(cy.law.reference[0], x_after, atol=1e-15)
    cy.set_config(cfg_with(law="jt_pd"))
    assert type(cy.law) is JtPdLaw
    (a,) = _offer(cy, 26, q)
    np.testing.assert_allclose(a.torque, JtPdLaw(CFG.impedance, MODEL).step(q, [0, 0], [0, 0], XP, T).torque)


@pytest.mark.parametrize("name", list(LAWS))
def test_a_nan_input_never_gives_a_torque(name):
    """Each law refuses NaN/inf in each input (DomainError, state unchanged); the cycle answers zero."""
    law = make_law(cfg_with(law=name))
    q = ik(XP)
    good = dict(q=q, qdot=[0.1, -0.2], f_joystick=[0.5, 0.5], x0=XP)
    law.step(*good.values(), T)
    before = getattr(law, "reference", None)
    for arg in good:
        for bad in (math.nan, math.inf):
            args = {**good, arg: [bad, 0.0]}
            with pytest.raises(DomainError, match=arg):
                law.step(*args.values(), T)
    if name != "eq23":  # eq. 23 is memoryless and never reads period_s (its path is today's, untouched)
        with pytest.raises(DomainError, match="period_s"):
            law.step(*good.values(), math.nan)
    if before is not None:
        np.testing.assert_array_equal(law.reference[0], before[0])
    cy = ControllerCycle(cfg_with(law=name))
    (a,) = _offer(cy, 0, q, x0=[math.nan, 0.3])
    np.testing.assert_array_equal(a.torque, [0.0, 0.0])
    assert cy.counts["law_errors"] == 1 and math.isnan(a.state.get("x", math.nan))
    (a,) = _offer(cy, 5, [-1.5e308, 1.5e308])  # finite angles, q2 - q1 = inf (the fuzz's find): refused too
    np.testing.assert_array_equal(a.torque, [0.0, 0.0])
    assert cy.counts["law_errors"] == 2


@pytest.mark.parametrize("bad", [[math.nan, 0.0], [0.0, math.inf], [1.0, 2.0, 3.0], [1.0], [[1.0, 2.0], [3.0, 4.0]]])
def test_a_plugged_law_returning_a_bad_torque_never_reaches_the_da(bad):
    """A law of someone else's with a NaN, an inf or the wrong size in its torque: the cycle sends zero
    torque and counts a law error (np.clip would have passed the NaN on to the rig)."""
    cy = ControllerCycle(cfg_with(law="eq23"))
    good = cy.law.step
    cy.law.step = lambda *a: dataclasses.replace(good(*a), torque=np.array(bad))
    (a,) = _offer(cy, 0, ik(XP))
    np.testing.assert_array_equal(a.torque, [0.0, 0.0])
    assert cy.counts["law_errors"] == 1 and cy.counts["cycles"] == 0


# ---- parameters ------------------------------------------------------------------------------------

@pytest.mark.parametrize("name, value, match", [
    ("admittance.kp_nm_per_rad", [0.0, 9.5], r"admittance.kp_nm_per_rad\[0\]: must be in \(0, 1e\+06\]"),
    ("admittance.kp_nm_per_rad", [28.0, -1.0], r"admittance.kp_nm_per_rad\[1\]"),
    ("admittance.kp_nm_per_rad", [28.0], r"admittance.kp_nm_per_rad: expected 2 numbers"),
    ("admittance.kd_nms_per_rad", [-0.1, 0.6], r"admittance.kd_nms_per_rad\[0\]: must be in \[0, 1e\+06\]"),
    ("admittance.kd_nms_per_rad", [math.nan, 0.6], r"admittance.kd_nms_per_rad\[0\]: must be finite"),
    ("law", "admitance", "law: must be one of"),
])
def test_bad_parameters_are_refused_naming_them(name, value, match):
    with pytest.raises(ValueError, match=match):
        cfg_with(**{name: value})


@pytest.mark.parametrize("kwargs, match", [
    (dict(kp_nm_per_rad=(0.0, 1.0), kd_nms_per_rad=(1.0, 1.0)), r"kp_nm_per_rad\[0\] \(N m/rad\) must be > 0"),
    (dict(kp_nm_per_rad=(1.0, 1.0), kd_nms_per_rad=(1.0, -2.0)), r"kd_nms_per_rad\[1\] \(N m s/rad\) must be >= 0"),
    (dict(kp_nm_per_rad=(1.0, math.inf), kd_nms_per_rad=(1.0, 1.0)), r"kp_nm_per_rad \(N m/rad\) must be finite"),
    (dict(kp_nm_per_rad=(1.0, 2.0, 3.0), kd_nms_per_rad=(1.0, 1.0)), "must have 2 elements"),
])
def test_joint_pd_refuses_bad_gains_with_a_reason(kwargs, match):
    with pytest.raises(DomainError, match=match):
        JointPd(**kwargs)


def test_laws_refuse_bad_construction_naming_it():
    with pytest.raises(DomainError, match="impedance must be a Impedance"):
        JtPdLaw("K", MODEL)
    with pytest.raises(DomainError, match="model must be a ArmModel"):
        Eq23Law(FIG3, True, None)
    with pytest.raises(DomainError, match="force_feedback must be a bool"):
        Eq23Law(FIG3, 1, MODEL)
    with pytest.raises(DomainError, match="pd must be a JointPd"):
        AdmittanceLaw(FIG3, MODEL, (28.0, 9.5))
    with pytest.raises(DomainError, match="needs the joint PD gains"):
        make_law(dataclasses.replace(CFG, law="admittance", admittance=None))


def test_a_scenario_chooses_the_law_in_its_controller_section():
    from hogan_lab.running.scenario import ScenarioError, parse_scenario

    sc = parse_scenario({"name": "laws", "mode": "lockstep", "duration_s": 1.0, "variants": [
        {"name": lw, "controller": {"law": lw}} for lw in LAWS]}, "test_laws")
    assert [v.controller["law"] for v in sc.variants] == list(LAWS)
    sc = parse_scenario({"name": "laws", "mode": "lockstep", "duration_s": 1.0, "controller": {"law": "admittance"},
                         "variants": [{"name": "a", "controller": {"admittance.kp_nm_per_rad": [20.0, 8.0]}}]}, "t")
    assert sc.variants[0].controller["law"] == "admittance"
    with pytest.raises(ScenarioError, match="law: must be one of"):
        parse_scenario({"name": "x", "mode": "lockstep", "duration_s": 1.0,
                        "variants": [{"name": "a", "controller": {"law": "pid"}}]}, "t")
    with pytest.raises(ScenarioError, match=r"kd_nms_per_rad\[1\]"):
        parse_scenario({"name": "x", "mode": "lockstep", "duration_s": 1.0,
                        "variants": [{"name": "a", "controller": {"admittance.kd_nms_per_rad": [1.0, -1.0]}}]}, "t")


@pytest.mark.parametrize("name", list(LAWS))
def test_absurd_finite_inputs_raise_instead_of_an_infinite_torque(name):
    law = make_law(cfg_with(law=name))
    q = ik(XP)
    for args in ((q, [1e300, 1e300], [0.0, 0.0], XP), (q, [0.0, 0.0], [1e308, 1e308], [1e308, -1e308])):
        try:
            out = law.step(*args, T)
        except DomainError as exc:
            assert "overflowed" in str(exc) or "out of range" in str(exc)
        else:
            assert np.all(np.isfinite(out.torque))
