"""Eq. 23 (errata fixed): the law realises the target impedance on its own model, eq. 24-25 without
force feedback, defined behaviour at the singularity, the velocity estimator, and input validation."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from impedance_controller.params import default_model
from impedance_controller.arm_model import ArmModel
from impedance_controller.eq23 import BackwardDifference, DomainError, Impedance, LawOutput, impedance_law

MODEL = default_model()  # the defaults of config/impedance_controller.yaml
ODD = ArmModel(l1_m=0.35, l2_m=0.22, i11_kgm2=0.09, i22_kgm2=0.02, i12_kgm2=-0.03, singular_sigma_m=0.02)
FIG3 = Impedance.isotropic(0.8, 3.0, 65.67)  # docs/rig-reference.md, fig. 3


def rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


def ik(x, model: ArmModel = MODEL) -> np.ndarray:
    """Joint angles of tip position x, elbow on the q2 > q1 side (the start of docs/rig-reference.md)."""
    l1, l2 = model.l1_m, model.l2_m
    c = (x[0] ** 2 + x[1] ** 2 - l1 * l1 - l2 * l2) / (2 * l1 * l2)
    d = math.acos(c)
    q1 = math.atan2(x[1], x[0]) - math.atan2(l2 * math.sin(d), l1 + l2 * math.cos(d))
    return np.array([q1, q1 + d])


def eq23_numpy(q, qd, f_joy, x0, imp: Impedance, model: ArmModel) -> np.ndarray:
    """Eq. 23 exactly as docs/paper.md writes it after the errata, transcribed with numpy."""
    J = model.jacobian(q)
    I = model.inertia(q)
    W = J @ np.linalg.inv(I) @ J.T
    Winv = np.linalg.inv(W)
    Minv = np.linalg.inv(imp.M)
    F = rot(q[1]) @ np.asarray(f_joy)
    x = model.tip_position(q)
    return (J.T @ Winv @ Minv @ (imp.K @ (np.asarray(x0) - x) - imp.B @ J @ qd)
            + J.T @ Winv @ (J @ np.linalg.solve(I, model.coriolis(q, qd)) - model.jdot_qdot(q, qd))
            + J.T @ (np.eye(2) - Winv @ Minv) @ F)


# ---- the law against the paper's formula and its own outputs ----------------------------------------

RNG = np.random.default_rng(7)
CASES = []
for _ in range(40):
    q = RNG.uniform(-math.pi, math.pi, 2)
    if abs(math.sin(q[1] - q[0])) < 0.2:
        continue
    CASES.append((q, RNG.uniform(-4, 4, 2), RNG.uniform(-5, 5, 2), RNG.uniform(-0.5, 0.5, 2)))

IMP_ND = Impedance(M=[[1.0, 0.3], [0.3, 0.4]], B=[[4.0, 1.0], [1.0, 3.0]], K=[[80.0, -20.0], [-20.0, 50.0]])


@pytest.mark.parametrize("model", [MODEL, ODD])
@pytest.mark.parametrize("imp", [FIG3, IMP_ND])
def test_torque_equals_numpy_transcription_of_eq23(model, imp):
    for q, qd, f, x0 in CASES:
        out = impedance_law(q, qd, f, x0, imp, True, model)
        ref = eq23_numpy(q, qd, f, x0, imp, model)
        # both are exact formulas; the difference is rounding in two inversions (cond(J) <= ~15 here)
        np.testing.assert_allclose(out.torque, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


def test_outputs_are_what_the_law_believed():
    for q, qd, f, x0 in CASES:
        out = impedance_law(q, qd, f, x0, IMP_ND, True, MODEL)
        assert isinstance(out, LawOutput)
        assert out.torque.shape == out.x.shape == out.xdot.shape == out.force_base.shape == (2,)
        assert out.m_actual.shape == out.ff_gain.shape == (2, 2)
        assert out.singular is False
        np.testing.assert_allclose(out.x, MODEL.tip_position(q), rtol=0, atol=1e-15)
        np.testing.assert_allclose(out.xdot, MODEL.jacobian(q) @ qd, rtol=0, atol=1e-14)
        np.testing.assert_allclose(out.force_base, rot(q[1]) @ f, rtol=0, atol=1e-14)
        ma = MODEL.endpoint_inertia(q)
        np.testing.assert_allclose(out.m_actual, ma, rtol=1e-10)
        np.testing.assert_allclose(out.ff_gain, ma @ np.linalg.inv(IMP_ND.M) - np.eye(2), rtol=1e-9, atol=1e-12)


def test_joystick_force_is_rotated_by_q2():
    # link 2 pointing along +y: the joystick's x axis (along link 2) is the base +y axis,
    # its y axis (90 deg CCW) is the base -x axis.
    out = impedance_law([0.3, math.pi / 2], [0, 0], [1.0, 0.0], [0, 0.35], FIG3, True, MODEL)
    np.testing.assert_allclose(out.force_base, [0.0, 1.0], atol=1e-15)
    out = impedance_law([0.3, math.pi / 2], [0, 0], [0.0, 2.0], [0, 0.35], FIG3, True, MODEL)
    np.testing.assert_allclose(out.force_base, [-2.0, 0.0], atol=1e-15)


def test_without_force_feedback_the_force_reading_is_ignored():
    for q, qd, f, x0 in CASES:
        off = impedance_law(q, qd, f, x0, IMP_ND, False, MODEL)
        off0 = impedance_law(q, qd, [0.0, 0.0], x0, IMP_ND, False, MODEL)
        on0 = impedance_law(q, qd, [0.0, 0.0], x0, IMP_ND, True, MODEL)
        np.testing.assert_array_equal(off.torque, off0.torque)
        np.testing.assert_array_equal(off.torque, on0.torque)  # F replaced by zero, nothing else changes
        np.testing.assert_array_equal(off.force_base, [0.0, 0.0])
        np.testing.assert_array_equal(off.ff_gain, on0.ff_gain)


def test_force_feedback_term_vanishes_when_M_equals_M_actual():
    """J^t (1 - Ma M^-1) F = 0 for M = Ma(q): the arm already has the target inertia, G = 0."""
    for q, qd, f, x0 in CASES:
        imp = Impedance(M=MODEL.endpoint_inertia(q), B=np.diag([3.0, 5.0]), K=np.diag([60.0, 30.0]))
        on = impedance_law(q, qd, f, x0, imp, True, MODEL)
        off = impedance_law(q, qd, f, x0, imp, False, MODEL)
        # Without the term, J^t F would be all that differs: compare against its size.
        jtf = np.abs(MODEL.jacobian(q).T @ (rot(q[1]) @ f)).max()
        assert np.abs(on.torque - off.torque).max() < 1e-9 * max(jtf, 1e-3)
        assert np.abs(on.ff_gain).max() < 1e-9
    # and for M != Ma the term is there (the check above can fail)
    q, qd, f, x0 = CASES[0]
    on = impedance_law(q, qd, f, x0, FIG3, True, MODEL)
    off = impedance_law(q, qd, f, x0, FIG3, False, MODEL)
    assert np.abs(on.torque - off.torque).max() > 1e-3


angles = st.floats(-math.pi, math.pi)
rates = st.floats(-10.0, 10.0)
forces = st.floats(-20.0, 20.0)
pos = st.floats(-1.0, 1.0)
pd2 = st.tuples(st.floats(0.05, 5.0), st.floats(0.05, 5.0), st.floats(-0.95, 0.95))


def spd(t, scale=1.0):
    a, b, r = t
    off = r * math.sqrt(a * b)
    return scale * np.array([[a, off], [off, b]])


@settings(max_examples=150, deadline=None)
@given(q=st.tuples(angles, angles), qd=st.tuples(rates, rates), f=st.tuples(forces, forces),
       x0=st.tuples(pos, pos), m=pd2, b=pd2, k=pd2, ff=st.booleans())
def test_closed_loop_acceleration_is_the_target_impedance(q, qd, f, x0, m, b, k, ff):
    """On its own model, I q'' + C q' = tau - J^t F gives M x'' + B x' + K (x - x0) = -F (F = 0 if off
    for the law, but the plant still feels F, so x'' = M^-1 (...) - Ma^-1 F: eq. 24-25)."""
    q = np.array(q)
    qd = np.array(qd)
    assume(MODEL.sigma_min(q) >= 2 * MODEL.singular_sigma_m)  # the damped band is tested separately
    imp = Impedance(spd(m), spd(b, 10.0), spd(k, 100.0))
    out = impedance_law(q, qd, f, x0, imp, ff, MODEL)
    J = MODEL.jacobian(q)
    F = rot(q[1]) @ np.array(f)
    qdd = np.linalg.solve(MODEL.inertia(q), out.torque - MODEL.coriolis(q, qd) - J.T @ F)
    xdd = J @ qdd + MODEL.jdot_qdot(q, qd)
    x = MODEL.tip_position(q)
    spring_damper = -imp.B @ (J @ qd) - imp.K @ (x - np.array(x0))
    if ff:
        target = np.linalg.solve(imp.M, spring_damper - F)
    else:
        target = np.linalg.solve(imp.M, spring_damper) - np.linalg.solve(MODEL.endpoint_inertia(q), F)
    # Rounding: cond(J)^2 ~ 2e3 at sigma_min = 0.04 m times eps times the largest term (~1e4 m/s^2)
    scale = max(np.abs(target).max(), np.abs(xdd).max(), np.abs(MODEL.jdot_qdot(q, qd)).max(), 1.0)
    np.testing.assert_allclose(xdd, target, rtol=0, atol=1e-8 * scale)


# ---- the law on the continuous plant ------------------------------------------------------------------

def simulate_plant(imp, ff, f_ext, x_start, v_start, x0_of_t, t_end=0.5, model=MODEL):
    """The model itself as plant, no sampling, no quantisation: I q'' + C q' = tau - J^t F_ext.

    The law gets the exact q, q' and F_ext in the joystick frame, R(q2)^t F_ext. Returns t, x(t) and
    the smallest sigma_min(J) met (to show the run stayed out of the damped band).
    """
    q0 = ik(x_start, model)
    qd0 = np.linalg.solve(model.jacobian(q0), v_start)
    f_ext = np.asarray(f_ext, dtype=float)
    smin = [math.inf]

    def rhs(t, s):
        q, qd = s[:2], s[2:]
        out = impedance_law(q, qd, rot(q[1]).T @ f_ext, x0_of_t(t), imp, ff, model)
        smin[0] = min(smin[0], model.sigma_min(q))
        qdd = np.linalg.solve(model.inertia(q), out.torque - model.coriolis(q, qd) - model.jacobian(q).T @ f_ext)
        return np.concatenate([qd, qdd])

    t_eval = np.linspace(0.0, t_end, 501)
    sol = solve_ivp(rhs, (0.0, t_end), np.concatenate([q0, qd0]), method="DOP853",
                    rtol=1e-11, atol=1e-12, t_eval=t_eval)
    assert sol.success, sol.message
    x = np.array([model.tip_position(s[:2]) for s in sol.y.T])
    return sol.t, x, smin[0]


def simulate_target(imp, f_ext, x_start, v_start, x0_of_t, t_end=0.5):
    """The target impedance alone: M x'' + B x' + K (x - x0) = -F (eq. 11 fixed)."""
    Minv = np.linalg.inv(imp.M)
    f_ext = np.asarray(f_ext, dtype=float)

    def rhs(t, s):
        x, xd = s[:2], s[2:]
        return np.concatenate([xd, Minv @ (-f_ext - imp.B @ xd - imp.K @ (x - x0_of_t(t)))])

    t_eval = np.linspace(0.0, t_end, 501)
    sol = solve_ivp(rhs, (0.0, t_end), np.concatenate([x_start, v_start]), method="DOP853",
                    rtol=1e-11, atol=1e-12, t_eval=t_eval)
    assert sol.success
    return sol.t, sol.y[:2].T


def rel_error(x, x_ref):
    """Error norm: max over t of |x - x_ref| (Euclidean, m), relative to max over t of |x_ref - x_ref(0)|."""
    return np.max(np.linalg.norm(x - x_ref, axis=1)) / np.max(np.linalg.norm(x_ref - x_ref[0], axis=1))


X0 = np.array([0.0, 0.35])  # centre of the test task's circle, m


def still(_t):
    return X0


def circling(t):
    """The test task's x0 at constant angular speed (one lap in 4 s, radius 0.10 m), from the bottom."""
    a = -math.pi / 2 + 2 * math.pi * t / 4.0
    return np.array([0.0, 0.35]) + 0.10 * np.array([math.cos(a), math.sin(a)])


MA0 = np.linalg.eigvalsh(MODEL.endpoint_inertia(ik(X0)))  # about [0.29, 0.91] kg
IMPEDANCE_CASES = {
    "fig3 isotropic": (FIG3, [1.5, -2.0], X0, [0.0, 0.0], still),
    "M well below Ma, K non-diagonal": (
        Impedance(M=0.08 * np.eye(2), B=2.0 * np.eye(2), K=[[120.0, 40.0], [40.0, 60.0]]),
        [-1.0, 1.5], X0, [0.0, 0.0], still),
    "M well above Ma, K diagonal": (
        Impedance(M=4.0 * np.eye(2), B=20.0 * np.eye(2), K=np.diag([30.0, 90.0])),
        [2.0, 1.0], X0, [0.0, 0.0], still),
    "M, B, K non-diagonal, moving x0, initial velocity": (
        IMP_ND, [0.5, -1.0], circling(0.0), [0.2, -0.1], circling),
}


def test_cases_span_M_actual():
    assert 0.08 < 0.5 * MA0[0] and 4.0 > 2.0 * MA0[1]


@pytest.mark.parametrize("name", list(IMPEDANCE_CASES))
def test_law_realises_target_impedance_on_continuous_plant(name):
    """Issue: within 1 %. With the model as plant the law is exact, so what is left is the two
    integrators' error (rtol 1e-11 over ~0.5 s): we hold it to 1e-6, which also meets 1 %."""
    imp, f_ext, x_start, v_start, x0_of_t = IMPEDANCE_CASES[name]
    t, x, smin = simulate_plant(imp, True, f_ext, x_start, v_start, x0_of_t)
    _, x_ref = simulate_target(imp, f_ext, x_start, v_start, x0_of_t)
    assert smin > MODEL.singular_sigma_m
    assert np.max(np.linalg.norm(x_ref - x_ref[0], axis=1)) > 5e-3  # a real excursion, m
    err = rel_error(x, x_ref)
    assert err < 1e-2
    assert err < 1e-6, err


def simulate_no_ff_reference(imp, f_ext, x_start, v_start, x0_of_t, t_end=0.5, model=MODEL):
    """Eq. 24-25 with G = 0: the arm's own end-point inertia meets F, the law's M^-1 shapes the rest:
    x'' = M^-1 (K (x0 - x) - B x') - Ma(q(x))^-1 F, integrated in task space (q(x) by inverse kinematics)."""
    Minv = np.linalg.inv(imp.M)
    f_ext = np.asarray(f_ext, dtype=float)

    def rhs(t, s):
        x, xd = s[:2], s[2:]
        ma = model.endpoint_inertia(ik(x, model))
        return np.concatenate([xd, Minv @ (-imp.B @ xd - imp.K @ (x - x0_of_t(t))) - np.linalg.solve(ma, f_ext)])

    t_eval = np.linspace(0.0, t_end, 501)
    sol = solve_ivp(rhs, (0.0, t_end), np.concatenate([x_start, v_start]), method="DOP853",
                    rtol=1e-11, atol=1e-12, t_eval=t_eval)
    assert sol.success
    return sol.y[:2].T


@pytest.mark.parametrize("name", ["M well below Ma, K non-diagonal", "M well above Ma, K diagonal"])
def test_without_force_feedback_the_arm_shows_its_own_inertia(name):
    """Eq. 24-25: with the sensor disconnected (G = 0) the external force meets M_actual, not M."""
    imp, f_ext, x_start, v_start, x0_of_t = IMPEDANCE_CASES[name]
    _, x, _ = simulate_plant(imp, False, f_ext, x_start, v_start, x0_of_t)
    x_ref = simulate_no_ff_reference(imp, f_ext, x_start, v_start, x0_of_t)
    assert rel_error(x, x_ref) < 1e-6  # same integrator budget as above
    # ...and so it misses the target impedance by far when M is far from Ma (this is what fig. 4 shows)
    _, x_target = simulate_target(imp, f_ext, x_start, v_start, x0_of_t)
    assert rel_error(x, x_target) > 0.1


@pytest.mark.parametrize("model", [MODEL, ODD])
@pytest.mark.parametrize("imp", [FIG3, IMP_ND, Impedance.isotropic(0.05, 1.0, 10.0)])
def test_apparent_inertia_is_M_with_and_M_actual_without_force_feedback(model, imp):
    """Eq. 24-25 as a 2x2 matrix: at rest at x = x0 a force F gives x'' = -M_app^-1 F with
    M_app = (G + 1)^-1 Ma = M with force feedback, and M_app = Ma without (G = 0)."""
    for x in ([0.0, 0.35], [0.15, 0.3], [-0.2, 0.25]):
        q = ik(x, model)
        J = model.jacobian(q)
        xdd = {}
        for ff in (True, False):
            cols = []
            for F in np.eye(2):
                out = impedance_law(q, [0.0, 0.0], rot(q[1]).T @ F, x, imp, ff, model)
                qdd = np.linalg.solve(model.inertia(q), out.torque - J.T @ F)
                cols.append(J @ qdd)
            xdd[ff] = np.column_stack(cols)
        m_app_on = -np.linalg.inv(xdd[True])
        m_app_off = -np.linalg.inv(xdd[False])
        np.testing.assert_allclose(m_app_on, imp.M, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(m_app_off, model.endpoint_inertia(q), rtol=1e-9, atol=1e-12)
        g = out.ff_gain
        np.testing.assert_allclose(np.linalg.solve(g + np.eye(2), out.m_actual), imp.M, rtol=1e-9, atol=1e-12)


# ---- the singularity ------------------------------------------------------------------------------------

def torque_bound(q, qd, f, x0, imp, model):
    """|tau| <= |I|/eps (|M^-1| |u| + |J'q'|) + |J| |F| + |C q'| (2-norms), u = K (x0 - x) - B x' - F.

    From tau = J^t Ma M^-1 u - J^t Ma J'q' + J^t F + C q' with J^t Ma = (J^# J)^t I J^#, |J^# J| <= 1 and
    |J^#| <= 1/eps for the damped inverse (the law's docstring)."""
    eps = model.singular_sigma_m
    J = model.jacobian(q)
    x = model.tip_position(q)
    F = rot(q[1]) @ f
    u = imp.K @ (x0 - x) - imp.B @ (J @ qd) - F
    n = np.linalg.norm
    return (n(model.inertia(q), 2) / eps * (n(np.linalg.inv(imp.M), 2) * n(u) + n(model.jdot_qdot(q, qd)))
            + n(J, 2) * n(F) + n(model.coriolis(q, qd)))


@pytest.mark.parametrize("model", [MODEL, ODD, dataclasses.replace(MODEL, singular_sigma_m=0.1)])
@pytest.mark.parametrize("base", [0.0, math.pi])  # straight out and folded back
def test_singularity_gives_bounded_torque_and_flag(base, model):
    qd = np.array([0.7, -1.1])
    f = np.array([2.0, -3.0])
    x0 = np.array([0.1, 0.5])
    eps = model.singular_sigma_m
    deltas = np.concatenate([np.linspace(-0.6, 0.6, 401), [0.0, 1e-12, -1e-300]])
    flags = []
    for d in deltas:
        q = np.array([0.4, 0.4 + base + d])
        for imp in (FIG3, IMP_ND):
            out = impedance_law(q, qd, f, x0, imp, True, model)
            assert np.all(np.isfinite(out.torque)) and np.all(np.isfinite(out.m_actual))
            assert out.singular == (model.sigma_min(q) < eps)
            flags.append(out.singular)
            assert np.linalg.norm(out.torque) <= torque_bound(q, qd, f, x0, imp, model) * (1 + 1e-12)
            np.testing.assert_array_equal(out.m_actual, out.m_actual.T)
            assert np.linalg.eigvalsh(out.m_actual).min() >= -1e-12
    assert any(flags) and not all(flags)  # the sweep crosses the band edge
    # at the exact singularity the damped Ma stays below |I|/eps^2 (|J^#| <= 1/eps)
    out = impedance_law([0.4, 0.4 + base], qd, f, x0, FIG3, True, model)
    assert out.singular
    assert np.linalg.norm(out.m_actual, 2) <= np.linalg.norm(model.inertia([0.4, 0.4 + base]), 2) / eps**2


def test_singular_band_is_entered_continuously():
    """Torque and Ma are continuous where the damping switches on (sigma_min = eps)."""
    eps = MODEL.singular_sigma_m
    l1, l2 = MODEL.l1_m, MODEL.l2_m
    # sigma_min = eps  <=>  (l1 l2 s)^2 = eps^2 (l1^2 + l2^2 - eps^2)
    s_edge = eps * math.sqrt(l1 * l1 + l2 * l2 - eps * eps) / (l1 * l2)
    d_edge = math.asin(s_edge)
    outs = [impedance_law([0.4, 0.4 + d_edge * (1 + k)], [0.7, -1.1], [2.0, -3.0], [0.1, 0.5], FIG3, True, MODEL)
            for k in (-1e-9, 1e-9)]
    assert outs[0].singular and not outs[1].singular
    # a step of 2e-9 in d moves a smooth torque by ~2e-9 * |dtau/dd|; a jump would be of order |tau|
    assert np.abs(outs[0].torque - outs[1].torque).max() < 1e-5 * np.abs(outs[1].torque).max()
    np.testing.assert_allclose(outs[0].m_actual, outs[1].m_actual, rtol=1e-5)


def test_closed_loop_through_the_singularity_stays_finite():
    """x0 out of reach pulls the arm straight: it whips into and through the damped band (the elbow
    flips). Defined behaviour: every torque finite and within the bound, the band flagged. No torque
    limit here (the node clips); LSODA because the band makes the dynamics stiff."""
    x0 = np.array([0.0, 0.9])  # 0.3 m beyond the 0.6 m reach
    s0 = np.concatenate([ik([0.0, 0.35]), [0.0, 0.0]])

    def rhs(_t, s):
        q, qd = s[:2], s[2:]
        out = impedance_law(q, qd, [0.0, 0.0], x0, FIG3, True, MODEL)
        return np.concatenate([qd, np.linalg.solve(MODEL.inertia(q), out.torque - MODEL.coriolis(q, qd))])

    sol = solve_ivp(rhs, (0.0, 2.5), s0, method="LSODA", rtol=1e-7, atol=1e-9, t_eval=np.linspace(0, 2.5, 1001))
    assert sol.success and np.all(np.isfinite(sol.y))
    outs = [impedance_law(s[:2], s[2:], [0.0, 0.0], x0, FIG3, True, MODEL) for s in sol.y.T]
    assert any(o.singular for o in outs)
    for s, o in zip(sol.y.T, outs):
        assert np.all(np.isfinite(o.torque))
        assert np.linalg.norm(o.torque) <= torque_bound(s[:2], s[2:], np.zeros(2), x0, FIG3, MODEL) * (1 + 1e-12)


def test_default_task_is_outside_the_singular_band():
    for a in np.linspace(0, 2 * math.pi, 73):
        x = np.array([0.0, 0.35]) + 0.10 * np.array([math.cos(a), math.sin(a)])
        assert not impedance_law(ik(x), [0, 0], [0, 0], x, FIG3, True, MODEL).singular


def test_virtual_position_out_of_reach_is_fine():
    out = impedance_law(ik([0.0, 0.35]), [0, 0], [0, 0], [5.0, 5.0], FIG3, True, MODEL)
    assert np.all(np.isfinite(out.torque)) and not out.singular


def test_overflowing_inputs_raise_instead_of_returning_inf():
    with pytest.raises(DomainError, match="torque overflowed"):
        impedance_law(ik([0.0, 0.35]), [1e200, 1e200], [0, 0], [0, 0.35], FIG3, True, MODEL)


def test_finite_angles_whose_difference_overflows_raise():
    """Found by test_fuzz: q = (-1.5e308, 1.5e308) is finite, q2 - q1 is not; math.sin(inf) raised ValueError."""
    with pytest.raises(DomainError, match="q2 - q1 overflows"):
        impedance_law([-1.5e308, 1.5e308], [0, 0], [0, 0], [0, 0.35], FIG3, True, MODEL)


# ---- input validation -----------------------------------------------------------------------------------

GOOD = dict(q=[0.6, 2.5], qdot=[0.1, -0.2], f_joystick=[1.0, 2.0], x0=[0.0, 0.35],
            impedance=FIG3, force_feedback=True, model=MODEL)
NAN = float("nan")
INF = float("inf")


@pytest.mark.parametrize("name, value, match", [
    ("q", [NAN, 0.0], "q must be finite"),
    ("q", np.array([0.0, INF]), "q must be finite"),
    ("q", [0.0], "q must have 2 elements"),
    ("q", np.zeros(3), r"q must have shape \(2,\)"),
    ("qdot", [0.0, NAN], "qdot must be finite"),
    ("qdot", np.zeros((2, 2)), r"qdot must have shape \(2,\)"),
    ("qdot", None, "qdot must be a length-2 sequence"),
    ("f_joystick", [INF, 0.0], "f_joystick must be finite"),
    ("f_joystick", [1.0, 2.0, 3.0], "f_joystick must have 2 elements"),
    ("f_joystick", ["a", "b"], "f_joystick must be a length-2 sequence of numbers"),
    ("x0", [0.0, -INF], "x0 must be finite"),
    ("x0", 0.35, "x0 must be a length-2 sequence"),
    ("impedance", {"M": 1}, "impedance must be an Impedance"),
    ("model", None, "model must be an ArmModel"),
    ("force_feedback", 1, "force_feedback must be a bool"),
    ("force_feedback", "yes", "force_feedback must be a bool"),
])
def test_bad_law_input_raises_naming_it(name, value, match):
    with pytest.raises(DomainError, match=match):
        impedance_law(**{**GOOD, name: value})


def test_good_inputs_in_every_accepted_form():
    ref = impedance_law(**GOOD).torque
    for form in (np.array, tuple, list):
        args = {k: (form(v) if k in ("q", "qdot", "f_joystick", "x0") else v) for k, v in GOOD.items()}
        np.testing.assert_array_equal(impedance_law(**args).torque, ref)
    np.testing.assert_array_equal(impedance_law(**{**GOOD, "force_feedback": np.bool_(True)}).torque, ref)


@pytest.mark.parametrize("kwargs, match", [
    (dict(M=[[1.0, 0.1], [0.2, 1.0]], B=np.eye(2), K=np.eye(2)), r"M \(kg\) must be symmetric"),
    (dict(M=[[1.0, 2.0], [2.0, 1.0]], B=np.eye(2), K=np.eye(2)), r"M \(kg\) must be positive definite"),
    (dict(M=np.zeros((2, 2)), B=np.eye(2), K=np.eye(2)), r"M \(kg\) must be positive definite"),
    (dict(M=-np.eye(2), B=np.eye(2), K=np.eye(2)), r"M \(kg\) must be positive definite"),
    (dict(M=[[1.0, NAN], [NAN, 1.0]], B=np.eye(2), K=np.eye(2)), r"M \(kg\) must be finite"),
    (dict(M=np.eye(3), B=np.eye(2), K=np.eye(2)), r"M \(kg\) must have shape \(2, 2\)"),
    (dict(M="heavy", B=np.eye(2), K=np.eye(2)), r"M \(kg\) must be a 2x2 array of numbers"),
    (dict(M=np.eye(2), B=-np.eye(2), K=np.eye(2)), r"B \(N s/m\) must be positive semi-definite"),
    (dict(M=np.eye(2), B=[[1.0, 0.0], [0.0, -0.1]], K=np.eye(2)), r"B \(N s/m\) must be positive semi-definite"),
    (dict(M=np.eye(2), B=np.eye(2), K=[[1.0, 2.0], [2.0, 1.0]]), r"K \(N/m\) must be positive semi-definite"),
    (dict(M=np.eye(2), B=np.eye(2), K=[[-65.67, 0.0], [0.0, 65.67]]), r"K \(N/m\) must be positive semi-definite"),
    (dict(M=np.eye(2), B=np.eye(2), K=[[1.0, 0.5], [-0.5, 1.0]]), r"K \(N/m\) must be symmetric"),
    (dict(M=np.eye(2), B=np.eye(2), K=[[1.0, INF], [0.0, 1.0]]), r"K \(N/m\) must be finite"),
    (dict(M=np.eye(2), B=[1.0, 2.0], K=np.eye(2)), r"B \(N s/m\) must have shape \(2, 2\)"),
])
def test_bad_impedance_raises_naming_it(kwargs, match):
    with pytest.raises(DomainError, match=match):
        Impedance(**kwargs)


def test_semi_definite_B_and_K_are_accepted():
    imp = Impedance(M=np.eye(2), B=np.zeros((2, 2)), K=[[1.0, 1.0], [1.0, 1.0]])  # singular K: a groove
    assert np.all(np.isfinite(impedance_law(**{**GOOD, "impedance": imp}).torque))


def test_impedance_is_frozen_and_validated_once():
    imp = Impedance(M=[[1.0, 0.2], [0.2, 0.5]], B=np.eye(2), K=np.eye(2))
    with pytest.raises(AttributeError):
        imp.M = np.eye(2)
    with pytest.raises(ValueError):
        imp.M[0, 0] = -1.0  # read-only arrays: the validated values cannot be changed behind its back


def test_impedance_helpers():
    iso = Impedance.isotropic(0.8, 3.0, 65.67)
    np.testing.assert_array_equal(iso.M, 0.8 * np.eye(2))
    np.testing.assert_array_equal(iso.B, 3.0 * np.eye(2))
    np.testing.assert_array_equal(iso.K, 65.67 * np.eye(2))
    assert Impedance.from_lists([0.8, 0.8], [3.0, 3.0], [65.67, 0.0, 0.0, 65.67]) == iso
    flat = Impedance.from_lists([1.0, 0.3, 0.3, 0.4], [4.0, 1.0, 1.0, 3.0], [80.0, -20.0, -20.0, 50.0])
    assert flat == IMP_ND
    assert Impedance.from_lists(**IMP_ND.to_lists()) == IMP_ND
    assert iso != IMP_ND


@pytest.mark.parametrize("args, match", [
    ((0.0, 3.0, 65.0), "m_kg must be > 0"),
    ((NAN, 3.0, 65.0), "m_kg must be finite"),
    ((0.8, -3.0, 65.0), "b_nspm must be >= 0"),
    ((0.8, 3.0, -65.0), "k_npm must be >= 0"),
    ((0.8, INF, 65.0), "b_nspm must be finite"),
    ((0.8, 3.0, "stiff"), "k_npm must be a number"),
])
def test_bad_isotropic_raises_naming_it(args, match):
    with pytest.raises(DomainError, match=match):
        Impedance.isotropic(*args)


@pytest.mark.parametrize("lists, match", [
    (([1.0, 0.0, 0.0], [1.0, 1.0], [1.0, 1.0]), r"M \(kg\) must be a flat list of 4"),
    (([1.0, 1.0], [1.0], [1.0, 1.0]), r"B \(N s/m\) must be a flat list of 4"),
    (([1.0, 1.0], [1.0, 1.0], [1.0, 1.0, 1.0, 1.0, 1.0]), r"K \(N/m\) must be a flat list of 4"),
    (([1.0, 1.0], [1.0, 1.0], ["x", 1.0]), r"K \(N/m\) must be a list of numbers"),
    (([1.0, 1.0], [-1.0, 1.0], [1.0, 1.0]), r"B \(N s/m\) must be positive semi-definite"),
])
def test_bad_lists_raise_naming_them(lists, match):
    with pytest.raises(DomainError, match=match):
        Impedance.from_lists(*lists)


# ---- the backward-difference velocity estimate -------------------------------------------------------------

def test_backward_difference_rates_first_call_and_reset():
    est = BackwardDifference(0.009)
    assert est.period_s == 0.009
    np.testing.assert_array_equal(est.update([0.1, 0.2]), [0.0, 0.0])  # no previous sample yet
    np.testing.assert_allclose(est.update([0.1 + 0.009 * 2.0, 0.2 - 0.009 * 5.0]), [2.0, -5.0], rtol=1e-12)
    est.reset()
    np.testing.assert_array_equal(est.update([1.0, 1.0]), [0.0, 0.0])
    np.testing.assert_allclose(est.update([1.0, 1.0]), [0.0, 0.0], atol=0)


def test_backward_difference_wraps_at_pi():
    est = BackwardDifference(0.01)
    lsb = 2 * math.pi / 4096  # one count of the 12-bit pots
    est.update([math.pi - lsb, -math.pi + lsb])
    # crossing the seam either way is a two-count move, not a 2 pi jump
    np.testing.assert_allclose(est.update([-math.pi + lsb, math.pi - lsb]), [2 * lsb / 0.01, -2 * lsb / 0.01],
                               rtol=1e-9)


def test_backward_difference_quantised_constant_rate():
    """Angles on the 12-bit grid: the estimate's mean over many cycles is the true rate."""
    T = 0.009
    lsb = 2 * math.pi / 4096
    est = BackwardDifference(T)
    w = np.array([3.0, -7.0])
    rates = []
    for k in range(2000):
        q_true = np.array([0.2, 1.0]) + w * k * T
        q_pot = (np.round(q_true / lsb) * lsb + math.pi) % (2 * math.pi) - math.pi  # wraps many times
        rates.append(est.update(q_pot))
    rates = np.array(rates[1:])
    # each estimate is within one LSB / T of the truth; the mean telescopes to within 2 LSB / (N T)
    assert np.abs(rates - w).max() <= lsb / T * (1 + 1e-9)
    np.testing.assert_allclose(rates.mean(axis=0), w, atol=2 * lsb / (1999 * T))


@pytest.mark.parametrize("period, match", [(0.0, "period_s"), (-0.009, "period_s"), (NAN, "period_s"),
                                           (INF, "period_s"), ("9 ms", "period_s"), (True, "period_s")])
def test_backward_difference_bad_period_raises(period, match):
    with pytest.raises(DomainError, match=match):
        BackwardDifference(period)


def test_backward_difference_bad_q_raises():
    est = BackwardDifference(0.009)
    with pytest.raises(DomainError, match="q must be finite"):
        est.update([NAN, 0.0])
    with pytest.raises(DomainError, match="q must have 2 elements"):
        est.update([0.0, 0.0, 0.0])
