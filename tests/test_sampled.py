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
    # the arm's inertia must drop out (in the continuous, undelayed limit).
    T = 1e-5
    a = OneDofLoop(0.3, 0.8, 65.67, 3.0, True, True, period_s=T, delay_s=0.0, velocity_period_s=T)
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
