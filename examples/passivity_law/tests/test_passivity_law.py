"""The example plugin against its closed form (passivity_law/law.py's docstring): the observer's energy on
hand-computed samples, the damper dissipating exactly the deficit, jt_pd to the last bit while the energy
stays >= 0, reset, refused parameters and inputs, and both ways of naming it."""
from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from impedance_controller.laws import DomainError
from impedance_controller.laws import JtPdLaw, make_law, resolve_law
from impedance_controller.params import ControllerConfig, default_params

from passivity_law import PassivityLaw

T = 0.01  # s: round numbers for the hand computations
ZERO = (0.0, 0.0)
Q_A = (0.0, math.pi / 2)  # link 1 along x, link 2 along y: L = (l1, l2), J = [[0, -l2], [l1, 0]] (to rounding)


def cfg(K=(100.0, 100.0), B=(0.0, 0.0), **law_params) -> ControllerConfig:
    return ControllerConfig.from_params({**default_params(), "law": "passivity", "K": list(K), "B": list(B),
                                         "law_params": json.dumps(law_params)})


def law(**kw) -> PassivityLaw:
    out = make_law(cfg(**kw))
    assert type(out) is PassivityLaw
    return out


def test_named_by_entry_point_and_by_import_path():
    assert resolve_law("passivity") is PassivityLaw
    assert resolve_law("passivity_law.law:PassivityLaw") is PassivityLaw
    c = cfg()
    assert c.law == "passivity" and c.law_params == {}
    law = c.make_law()
    assert (law.alpha_max_nspm, law.delay_samples, law.observe_x0) == (15.0, 1, True)  # the documented defaults


def test_observer_energy_on_a_hand_computed_sequence():
    """K = 100 N/m, B = 0, x0 1 cm beyond the tip along x, d = 0. Sample 0 at rest: E0 = 1/2 100 0.01^2 = 5 mJ,
    u0 = (1, 0) N, tau0 = J^t u0 = (0, -0.3) N m. Sample 1, q2' = -1 rad/s (the tip moves +x at 0.3 m/s):
    the held tau0 did tau0 . (T q') = (-0.3)(-0.01) = 3 mJ on the arm, so E1 = 2 mJ: 0.45 mJ less than the
    continuous spring's storage then, 1/2 100 (0.007)^2 = 2.45 mJ (the hold's generated energy)."""
    p = law(delay_samples=0)
    x0 = (0.3 + 0.01, 0.3)
    out0 = p.step(Q_A, ZERO, ZERO, x0, T)
    assert p.energy_j == pytest.approx(0.005, rel=1e-12)
    np.testing.assert_allclose(out0.torque, (0.0, -0.3), atol=1e-12)
    w = (0.0, -1.0)
    q1 = (0.0, math.pi / 2 - 0.01)
    p.step(q1, w, ZERO, x0, T)
    assert p.energy_j == pytest.approx(0.002, rel=1e-9)
    assert p.alpha_nspm == 0.0  # E >= 0: no damper


def test_observer_waits_for_the_held_command_with_a_delay():
    """d = 1: over (t0, t1] the motors held a command from before this run (not counted); over (t1, t2], tau0."""
    p = law(delay_samples=1)
    x0 = (0.3 + 0.01, 0.3)
    p.step(Q_A, ZERO, ZERO, x0, T)
    w = (0.0, -1.0)
    p.step((0.0, math.pi / 2 - 0.01), w, ZERO, x0, T)
    assert p.energy_j == pytest.approx(0.005, rel=1e-12)
    p.step((0.0, math.pi / 2 - 0.02), w, ZERO, x0, T)
    assert p.energy_j == pytest.approx(0.005 - 0.003, rel=1e-9)


def test_a_moving_x0_with_the_arm_still_is_the_springs_storage_exactly():
    """Arm still (q' = 0): the trapezoidal credit of the x0 port is exact, E_k = 1/2 e_k^t K e_k for any path of
    x0 (K not diagonal); with observe_x0 false the trajectory's work is not counted, E stays E0."""
    K = (80.0, -20.0, -20.0, 50.0)
    Km = np.array(K).reshape(2, 2)
    rng = np.random.default_rng(7)
    q = (0.4, 2.0)
    x = PassivityLaw.from_config(cfg(K=K)).model.tip_position(q)
    credited, bare = law(K=K), law(K=K, observe_x0=False)
    e0 = None
    for _ in range(40):
        x0 = x + rng.uniform(-0.05, 0.05, 2)
        for p in (credited, bare):
            out = p.step(q, ZERO, ZERO, x0, T)
            assert p.alpha_nspm == 0.0
        e = x0 - x
        e0 = e if e0 is None else e0
        assert credited.energy_j == pytest.approx(0.5 * e @ Km @ e, rel=1e-9, abs=1e-15)
        assert bare.energy_j == pytest.approx(0.5 * e0 @ Km @ e0, rel=1e-12)
        np.testing.assert_array_equal(out.force_base, ZERO)


def _deficit_run(**kw):
    """d = 0, K = 100: E0 = 5 mJ, then q2' = -3 rad/s makes the held tau0 do 9 mJ: E1 = -4 mJ."""
    p = law(delay_samples=0, **kw)
    x0 = (0.3 + 0.01, 0.3)
    p.step(Q_A, ZERO, ZERO, x0, T)
    w = (0.0, -3.0)
    q1 = (0.0, math.pi / 2 - 0.03)
    out1 = p.step(q1, w, ZERO, x0, T)
    assert p.energy_j == pytest.approx(0.005 - 0.009, rel=1e-9)
    return p, x0, w, q1, out1


def test_the_damper_dissipates_exactly_the_deficit():
    p, x0, w, q1, out1 = _deficit_run()
    v1 = out1.xdot
    np.testing.assert_allclose(v1, p.model.jacobian(q1) @ w, rtol=1e-15)
    alpha = p.alpha_nspm
    assert 0.0 < alpha < p.alpha_max_nspm
    assert alpha * T * (v1 @ v1) == pytest.approx(0.004, rel=1e-12)  # alpha T |v|^2 = -E1
    jt = JtPdLaw.from_config(cfg())
    tau_jt = jt.step(q1, w, ZERO, x0, T).torque
    np.testing.assert_allclose(out1.torque, tau_jt - alpha * p.model.jacobian(q1).T @ v1, rtol=1e-12)
    # the same q' over (t1, t2]: the damper's work on the arm cancels E1, what is left is jt_pd's force's
    q2 = (0.0, math.pi / 2 - 0.06)
    p.step(q2, w, ZERO, x0, T)
    assert p.energy_j == pytest.approx(-(tau_jt @ (T * np.array(w))), rel=1e-9)


def test_the_damper_is_capped_at_alpha_max():
    p, *_ = _deficit_run(alpha_max_nspm=0.1)
    assert p.alpha_nspm == 0.1  # uncapped: 4 mJ / (T 0.81 m^2/s^2) = 0.49 N s/m
    p, *_ = _deficit_run(alpha_max_nspm=0.0)
    assert p.alpha_nspm == 0.0


def test_dissipation_in_flight_is_counted_before_more_is_added():
    """d = 1: the damper commanded at k is not observed before k + 2; at k + 1 the deficit it was sized for is
    already covered, so no second damper for the same joules."""
    p = law(delay_samples=1)
    x0 = (0.3 + 0.01, 0.3)
    w = (0.0, -3.0)
    p.step(Q_A, ZERO, ZERO, x0, T)
    p.step((0.0, math.pi / 2 - 0.03), w, ZERO, x0, T)  # nothing held from this run yet: E = E0
    out = p.step((0.0, math.pi / 2 - 0.06), w, ZERO, x0, T)  # tau0 observed: E = 5 - 9 mJ
    assert p.energy_j == pytest.approx(-0.004, rel=1e-9)
    assert p.alpha_nspm * T * (out.xdot @ out.xdot) == pytest.approx(0.004, rel=1e-9)
    energy_before, d_before = p.energy_j, p.alpha_nspm * T * (out.xdot @ out.xdot)
    out = p.step((0.0, math.pi / 2 - 0.09), w, ZERO, x0, T)  # tau1 observed (no damper in it)
    pending = p.energy_j + d_before
    assert p.energy_j < energy_before
    assert p.alpha_nspm * T * (out.xdot @ out.xdot) == pytest.approx(max(-pending, 0.0), rel=1e-9, abs=1e-18)


def _walk(n=200, seed=3):
    rng = np.random.default_rng(seed)
    q = np.array((0.7, 2.4))
    x0 = np.array((0.0, 0.42))
    for _ in range(n):
        w = rng.uniform(-2.0, 2.0, 2)
        q = q + T * w
        x0 = x0 + rng.uniform(-0.002, 0.002, 2)
        yield q.copy(), w, rng.uniform(-3, 3, 2), x0.copy()


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_jt_pd_to_the_last_bit_whenever_there_is_no_damper(delay):
    """Every sample: alpha = 0 <=> the torque, x and x' are jt_pd's bit for bit; and a run whose energy stays
    >= 0 (a large initial storage, slow motion) is jt_pd's throughout."""
    K, B = (80.0, -20.0, -20.0, 50.0), (4.0, 1.0, 1.0, 3.0)
    p, jt = law(K=K, B=B, delay_samples=delay), JtPdLaw.from_config(cfg(K=K, B=B))
    damped = 0
    for q, w, f, x0 in _walk():
        a, b = p.step(q, w, f, x0, T), jt.step(q, w, f, x0, T)
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.xdot, b.xdot)
        if p.alpha_nspm == 0.0:
            np.testing.assert_array_equal(a.torque, b.torque)
        else:
            damped += 1
            assert not np.array_equal(a.torque, b.torque)
    assert damped > 0  # the walk does drive the energy below zero (else the test shows nothing)
    p, jt = law(K=K, B=B, delay_samples=delay), JtPdLaw.from_config(cfg(K=K, B=B))
    for i, (q, w, f, _) in enumerate(_walk(n=100)):
        x0 = (0.3, 0.3)  # 10 cm or so from the tip: about 0.3 J stored to start with
        a, b = p.step(q, 0.05 * w, f, x0, T), jt.step(q, 0.05 * w, f, x0, T)
        assert p.energy_j > 0.0 and p.alpha_nspm == 0.0, i
        np.testing.assert_array_equal(a.torque, b.torque)


def test_reset_forgets_the_energy_and_retune_keeps_it():
    p, x0, w, q1, _ = _deficit_run()
    assert p.energy_j < 0.0
    kept = p.retuned(cfg(alpha_max_nspm=1.0, delay_samples=0))
    assert kept.energy_j == p.energy_j and kept.alpha_max_nspm == 1.0
    p.reset()
    assert p.energy_j is None and p.alpha_nspm == 0.0
    fresh = law(delay_samples=0)
    a, b = p.step(q1, w, ZERO, x0, T), fresh.step(q1, w, ZERO, x0, T)
    np.testing.assert_array_equal(a.torque, b.torque)
    assert p.energy_j == fresh.energy_j == pytest.approx(0.5 * 100.0 * float(np.sum((np.array(x0) - a.x) ** 2)))


@pytest.mark.parametrize("params, word", [
    ({"alpha_max": 1.0}, "unknown ['alpha_max']"),
    ({"alpha_max_nspm": -1.0}, "law_params.alpha_max_nspm"),
    ({"alpha_max_nspm": "big"}, "law_params.alpha_max_nspm"),
    ({"alpha_max_nspm": True}, "law_params.alpha_max_nspm"),
    ({"delay_samples": -1}, "law_params.delay_samples"),
    ({"delay_samples": 1.5}, "law_params.delay_samples"),
    ({"delay_samples": 100000}, "law_params.delay_samples"),
    ({"observe_x0": "yes"}, "law_params.observe_x0"),
])
def test_refused_parameters_name_the_parameter(params, word):
    with pytest.raises(ValueError, match=re.escape(word)):
        PassivityLaw.from_config(_Cfg(params))
    with pytest.raises(ValueError) as exc:  # through the controller's configuration: the law's name in front
        cfg(**params)
    assert str(exc.value).startswith("law 'passivity': ") and word in str(exc.value), str(exc.value)


def test_alpha_max_must_be_finite():
    with pytest.raises(ValueError, match="alpha_max_nspm"):
        PassivityLaw.from_config(_Cfg({"alpha_max_nspm": float("nan")}))
    with pytest.raises(ValueError, match="alpha_max_nspm"):
        PassivityLaw.from_config(_Cfg({"alpha_max_nspm": float("inf")}))


class _Cfg:
    """The fields from_config reads, for values the controller's JSON parsing cannot carry (NaN, inf)."""

    def __init__(self, law_params):
        base = cfg()
        self.impedance, self.model, self.law_params = base.impedance, base.model, law_params


@pytest.mark.parametrize("which, bad", [("q", (0.1, math.nan)), ("qdot", (1.0,)), ("f_joystick", "ab"),
                                        ("x0", (math.inf, 0.0)), ("period_s", 0.0)])
def test_a_refused_input_changes_no_state(which, bad):
    p, x0, w, q1, _ = _deficit_run()
    before = (p.energy_j, p.alpha_nspm, p._inflight, p._ke, p._x0)
    args = {"q": q1, "qdot": w, "f_joystick": ZERO, "x0": x0, "period_s": T, which: bad}
    with pytest.raises(DomainError, match=which):
        p.step(**args)
    assert (p.energy_j, p.alpha_nspm, p._inflight, p._ke, p._x0) == before
