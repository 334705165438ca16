"""The ideal model of fig. 2 (hogan_lab.analysis.ideal) against closed forms and analytic events."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from hogan_lab.analysis.ideal import DEFAULT_BARRIER, Barrier, ideal_for_task, simulate_ideal
from trajectory_virtual.profiles import CircleProfile

# The test task of docs/rig-reference.md.
M_KG, B_NSPM, K_NPM = 0.8, 3.0, 65.67
CIRCLE = CircleProfile(center_m=(0.0, 0.35), radius_m=0.1, direction=+1, lap_time_s=4.0,
                       start_phase_rad=-math.pi / 2, ramp_s=0.5)
# Path straightness asked by the issue; the chord is exact by construction, so any
# departure above round-off (1e-16 x 0.4 m) is a bug.
CHORD_TOL_M = 1e-9
# The integration runs at rtol 1e-10 on states of order 0.1 m and 0.1 m/s over
# ~1e3 steps: global errors ~1e-9 at most; 1e-8 leaves a decade of margin.
STATE_TOL = 1e-8


@pytest.fixture(scope="module")
def task():
    """The fig. 2 ideal of the default task on a 1 ms grid."""
    t = np.linspace(0.0, 5.0, 5001)
    return ideal_for_task(M_KG, B_NSPM, K_NPM, CIRCLE, DEFAULT_BARRIER, 5.0, t)


def step_response(t, e0, m, b, k):
    """Closed form of m e'' + b e' + k e = 0, e(0) = e0, e'(0) = 0 (underdamped), and e'."""
    wn = math.sqrt(k / m)
    z = b / (2.0 * math.sqrt(k * m))
    wd = wn * math.sqrt(1.0 - z * z)
    t = np.asarray(t)[:, None]
    env = np.exp(-z * wn * t)
    e = e0 * env * (np.cos(wd * t) + z * wn / wd * np.sin(wd * t))
    ed = -e0 * env * (wn * wn / wd) * np.sin(wd * t)
    return e, ed


def test_free_step_matches_closed_form():
    xa, xb = np.array([0.02, 0.25]), np.array([-0.03, 0.30])  # both far from the face y = 0.40
    t = np.linspace(0.0, 3.0, 601)
    r = simulate_ideal(M_KG, B_NSPM, K_NPM, lambda _t: xb, DEFAULT_BARRIER, 3.0, t, x_init_m=xa)
    e, ed = step_response(t, xa - xb, M_KG, B_NSPM, K_NPM)
    assert np.abs(r.x - (xb + e)).max() < STATE_TOL
    assert np.abs(r.xdot - ed).max() < STATE_TOL
    assert not r.in_contact.any() and r.impacts == [] and r.contact_intervals == []
    assert np.all(r.force == 0.0)


def test_task_contact_force_is_k_times_depth_of_x0(task):
    # Isotropic M, B, K and n.x' = 0 on the face: lambda = n.(K(x0 - x) - B x') = K depth(x0), exactly.
    on = task.in_contact
    assert on.sum() > 1000  # about 1.3 s of the 5 s run
    expected = K_NPM * DEFAULT_BARRIER.depth(task.x0[on])
    assert np.abs(task.normal_force[on] - expected).max() < 1e-9
    # The middle of the chord: x0 5 cm beyond the face, K * 0.05 m = 3.28 N (docs/rig-reference.md).
    assert task.normal_force.max() == pytest.approx(K_NPM * 0.05, rel=1e-6)
    # The force is along the normal only (frictionless barrier).
    assert np.all(task.force[:, 0] == 0.0)


def test_task_zero_force_in_free_motion_and_straight_chord(task):
    free = ~task.in_contact
    assert free.sum() > 3000
    assert np.all(task.force[free] == 0.0)
    assert np.abs(task.depth[task.in_contact]).max() < CHORD_TOL_M
    assert task.depth.max() < CHORD_TOL_M  # never beyond the face
    # Exactly one impact (inelastic: no bounce) and one contact interval.
    assert len(task.impacts) == 1 and len(task.contact_intervals) == 1
    t_imp, P = task.impacts[0]
    assert task.contact_intervals[0][0] == t_imp
    assert P > 0.0


def test_task_liftoff_where_analytic_lambda_crosses_zero(task):
    # Isotropic case: lambda = K depth(x0(t)), so lift-off is where x0 comes back out of the barrier.
    def depth_x0(t):
        return DEFAULT_BARRIER.depth(CIRCLE.position(t))

    t_exit = brentq(depth_x0, 2.5, 3.5, xtol=1e-14)
    t_on, t_off = task.contact_intervals[0]
    # Event located by root-finding on the dense output; lambda falls at K |dx0_n/dt| =
    # 65.67 N/m * 0.157 m/s ~ 10 N/s there, so 1e-7 s <-> 1e-6 N: far above the solver's error.
    assert t_off == pytest.approx(t_exit, abs=1e-7)
    # Contact begins after x0 enters the barrier (the end-point lags x0).
    t_enter = brentq(depth_x0, 1.0, 2.0, xtol=1e-14)
    assert t_on > t_enter


def test_inelastic_impact_conserves_tangential_and_kills_normal_velocity():
    # Free step towards a point beyond the face: closed form up to the impact.
    xa, xb = np.array([0.0, 0.35]), np.array([0.08, 0.45])
    t_grid = np.linspace(0.0, 1.0, 101)
    r = simulate_ideal(M_KG, B_NSPM, K_NPM, lambda _t: xb, DEFAULT_BARRIER, 1.0, t_grid, x_init_m=xa)

    def y_of(t):
        e, _ = step_response([t], xa - xb, M_KG, B_NSPM, K_NPM)
        return float((xb + e[0])[1])

    t_hit = brentq(lambda t: y_of(t) - 0.40, 1e-3, 0.3, xtol=1e-15)
    _, ed = step_response([t_hit], xa - xb, M_KG, B_NSPM, K_NPM)
    v_minus = ed[0]
    assert len(r.impacts) == 1
    t_imp, P = r.impacts[0]
    assert t_imp == pytest.approx(t_hit, abs=1e-9)
    assert P == pytest.approx(M_KG * v_minus[1], rel=1e-7)  # P = m v_n for isotropic M
    # State just after the impact, on a fine grid: normal velocity 0, tangential kept.
    eps = 1e-9
    r2 = simulate_ideal(M_KG, B_NSPM, K_NPM, lambda _t: xb, DEFAULT_BARRIER, 1.0,
                        [t_imp - eps, t_imp + eps], x_init_m=xa)
    assert r2.xdot[0] == pytest.approx(v_minus, abs=1e-7)  # accelerations ~5 m/s^2 * 1e-9 s
    assert r2.xdot[1][1] == 0.0
    assert r2.xdot[1][0] == pytest.approx(v_minus[0], abs=1e-7)
    assert r2.in_contact.tolist() == [False, True]


def test_fixed_x0_beyond_face_settles_to_static_force():
    # Non-isotropic K, B and a non-diagonal M: the static equilibrium on the face is
    # K (x0 - x*) = lambda n with x* on the face, independent of M and B.
    M = np.array([[0.9, 0.25], [0.25, 0.5]])
    K = np.array([[80.0, 15.0], [15.0, 50.0]])
    B = np.array([[18.0, 2.0], [2.0, 12.0]])  # heavily damped: settles within a few seconds
    x0 = np.array([0.03, 0.43])
    xa = np.array([0.0, 0.33])
    r = simulate_ideal(M, B, K, lambda _t: x0, DEFAULT_BARRIER, 12.0, np.linspace(0.0, 12.0, 1201), x_init_m=xa)
    # Solve K (x0 - (sx, 0.40)) = (0, lam) for sx, lam.
    A = np.array([[K[0, 0], 0.0], [K[1, 0], 1.0]])
    rhs = K @ (x0 - np.array([0.0, 0.40]))
    sx, lam = np.linalg.solve(A, rhs)
    assert r.in_contact[-1]
    assert r.x[-1] == pytest.approx([sx, 0.40], abs=1e-7)
    assert r.normal_force[-1] == pytest.approx(lam, rel=1e-6)
    assert np.abs(r.depth[r.in_contact]).max() < CHORD_TOL_M


def test_non_diagonal_m_sliding_matches_independent_reduced_equation():
    # On the face, d'Alembert along the tangent t: (t^T M t) s'' = t^T (K (x0 - x) - B x').
    M = np.array([[0.8, 0.3], [0.3, 0.6]])
    B = np.array([[3.0, 0.5], [0.5, 2.0]])
    K = np.array([[65.67, 10.0], [10.0, 40.0]])
    t = np.linspace(0.0, 5.0, 2001)
    r = ideal_for_task(M, B, K, CIRCLE, DEFAULT_BARRIER, 5.0, t)
    assert len(r.contact_intervals) >= 1
    assert np.abs(r.depth[r.in_contact]).max() < CHORD_TOL_M
    t_on, t_off = r.contact_intervals[0]
    i_on = np.searchsorted(t, t_on, side="right")
    i_end = np.searchsorted(t, t_off, side="left")
    mt = np.array([1.0, 0.0]) @ M @ np.array([1.0, 0.0])

    def rhs(tt, y):
        x = np.array([y[0], 0.40])
        xd = np.array([y[1], 0.0])
        f = K @ (CIRCLE.position(tt) - x) - B @ xd
        return [y[1], f[0] / mt]

    # Start from the ideal's own state just after the impact, then compare independently.
    y_on = [r.x[i_on, 0], r.xdot[i_on, 0]]
    ref = solve_ivp(rhs, (t[i_on], t[i_end - 1]), y_on, method="DOP853", rtol=1e-11, atol=1e-13,
                    t_eval=t[i_on:i_end])
    assert np.abs(ref.y[0] - r.x[i_on:i_end, 0]).max() < STATE_TOL
    # And lambda from the brief's formula equals n.(f - M x'') with x'' from the reduced equation.
    x = r.x[i_on:i_end]
    xd = r.xdot[i_on:i_end]
    f = (r.x0[i_on:i_end] - x) @ K.T - xd @ B.T
    sdd = f[:, 0] / mt
    lam_ref = f[:, 1] - sdd * M[1, 0]
    assert np.abs(np.maximum(lam_ref, 0.0) - r.normal_force[i_on:i_end]).max() < 1e-6


def test_liftoff_non_isotropic_at_lambda_zero():
    # With a non-diagonal M, lambda depends on the sliding state: at the reported lift-off the
    # brief's lambda (recomputed here from the state) must be zero and positive just before.
    M = np.array([[0.8, 0.3], [0.3, 0.6]])
    t_probe = np.linspace(0.0, 5.0, 5001)
    r = ideal_for_task(M, B_NSPM, K_NPM, CIRCLE, DEFAULT_BARRIER, 5.0, t_probe)
    t_on, t_off = r.contact_intervals[0]
    r2 = ideal_for_task(M, B_NSPM, K_NPM, CIRCLE, DEFAULT_BARRIER, 5.0, [t_off - 1e-4, t_off - 1e-9])
    Minv = np.linalg.inv(M)
    n = np.array([0.0, 1.0])
    lam = []
    for i in range(2):
        f = K_NPM * (r2.x0[i] - r2.x[i]) - B_NSPM * r2.xdot[i]
        lam.append(n @ Minv @ f / (n @ Minv @ n))
    assert lam[0] > 1e-4  # still pressing 0.1 ms before
    assert abs(lam[1]) < 1e-6  # ~ 10 N/s * 1e-9 s + solver error
    assert r2.in_contact.all()


def test_bad_inputs_name_the_input():
    x0 = CIRCLE.position
    with pytest.raises(ValueError, match="M: must be positive definite"):
        simulate_ideal(np.diag([1.0, -1.0]), 1.0, 1.0, x0)
    with pytest.raises(ValueError, match="M: must be symmetric"):
        simulate_ideal([[1.0, 0.2], [0.0, 1.0]], 1.0, 1.0, x0)
    with pytest.raises(ValueError, match="K: must be finite"):
        simulate_ideal(1.0, 1.0, [[np.nan, 0], [0, 1]], x0)
    with pytest.raises(ValueError, match="barrier.normal"):
        Barrier((0.0, 0.4), (0.0, 0.0))
    with pytest.raises(ValueError, match="t_eval"):
        simulate_ideal(1.0, 1.0, 1.0, x0, DEFAULT_BARRIER, 1.0, [0.0, 2.0])
    with pytest.raises(ValueError, match="x_init_m: .* beyond the barrier"):
        simulate_ideal(1.0, 1.0, 1.0, lambda _t: np.array([0.0, 0.45]))
    with pytest.raises(ValueError, match="x0_fn"):
        simulate_ideal(1.0, 1.0, 1.0, lambda _t: np.array([0.0, np.inf]))
    with pytest.raises(ValueError, match="t_end_s"):
        simulate_ideal(1.0, 1.0, 1.0, x0, DEFAULT_BARRIER, -1.0)


def test_barrier_helpers():
    b = Barrier((0.0, 0.0), (3.0, 4.0))  # normalised to (0.6, 0.8)
    assert b.normal == pytest.approx((0.6, 0.8))
    assert b.depth([0.6, 0.8]) == pytest.approx(1.0)
    assert b.depth(np.array([[0.0, 0.0], [-0.6, -0.8]])) == pytest.approx([0.0, -1.0])
    assert b.depth(b.project([0.3, 0.9])) == pytest.approx(0.0, abs=1e-15)
    assert b.tangent @ b.n == pytest.approx(0.0)
