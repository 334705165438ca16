"""The controller's arm model: kinematics against finite differences, dynamics against a Lagrangian."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from impedance_controller.params import default_model
from impedance_controller.arm_model import ArmModel, DomainError

MODEL = default_model()  # the defaults of config/impedance_controller.yaml
# A non-default model too, so that l1 = l2 or a particular I12 cannot hide a swapped term.
ODD = ArmModel(l1_m=0.35, l2_m=0.22, i11_kgm2=0.09, i22_kgm2=0.02, i12_kgm2=-0.03, singular_sigma_m=0.02)

RNG = np.random.default_rng(20240611)
# Configurations away from the singularity (|sin(q2 - q1)| > 0.2) and random rates.
QS = [q for q in RNG.uniform(-math.pi, math.pi, size=(60, 2)) if abs(math.sin(q[1] - q[0])) > 0.2][:20]
QDS = RNG.uniform(-5.0, 5.0, size=(len(QS), 2))


def test_defaults_are_rig_reference():
    assert MODEL.to_dict() == {
        "l1_m": 0.30, "l2_m": 0.30, "i11_kgm2": 0.0765, "i22_kgm2": 0.0258, "i12_kgm2": 0.0263,
        "singular_sigma_m": 0.02,
    }


@pytest.mark.parametrize("model", [MODEL, ODD])
def test_tip_position_closed_forms(model):
    l1, l2 = model.l1_m, model.l2_m
    # Straight along x, straight along y, and elbow at 90 deg: positions known by hand.
    np.testing.assert_allclose(model.tip_position([0.0, 0.0]), [l1 + l2, 0.0], atol=1e-15)
    np.testing.assert_allclose(model.tip_position([math.pi / 2, math.pi / 2]), [0.0, l1 + l2], atol=1e-15)
    np.testing.assert_allclose(model.tip_position([0.0, math.pi / 2]), [l1, l2], atol=1e-15)


@pytest.mark.parametrize("model", [MODEL, ODD])
def test_jacobian_matches_finite_differences_of_L(model):
    # Central differences: truncation h^2/6 |L'''| <= h^2 (l1 + l2) / 6 ~ 1e-11 at h = 1e-5, rounding
    # eps |L| / h ~ 1e-11; 1e-9 m/rad is far below any real error (entries are ~0.3 m/rad).
    h = 1e-5
    for q in QS:
        fd = np.column_stack([
            (model.tip_position(q + h * e) - model.tip_position(q - h * e)) / (2 * h) for e in np.eye(2)
        ])
        np.testing.assert_allclose(model.jacobian(q), fd, rtol=0, atol=1e-9)


@pytest.mark.parametrize("model", [MODEL, ODD])
def test_jdot_qdot_matches_finite_differences(model):
    # J'q' = (d/dt J(q + q' t))|_0 q'; central difference in t, same error budget as above times |q'|^2 <= 50.
    h = 1e-6
    for q, qd in zip(QS, QDS):
        djdt = (model.jacobian(q + h * qd) - model.jacobian(q - h * qd)) / (2 * h)
        np.testing.assert_allclose(model.jdot_qdot(q, qd), djdt @ qd, rtol=0, atol=1e-7)
        # and x'' = J q'' + J' q' (eq. 15 fixed) along q(t) = q + q' t + q'' t^2 / 2
        qdd = np.array([1.3, -0.7])
        hh = 1e-4
        xs = [model.tip_position(q + qd * t + 0.5 * qdd * t * t) for t in (-hh, 0.0, hh)]
        xdd_fd = (xs[0] - 2 * xs[1] + xs[2]) / hh**2  # rounding eps |L| / hh^2 ~ 1e-8, truncation ~hh^2 * 1e3
        np.testing.assert_allclose(model.jacobian(q) @ qdd + model.jdot_qdot(q, qd), xdd_fd, rtol=0, atol=1e-4)


def test_det_and_sigma_min_against_numpy():
    for model in (MODEL, ODD):
        for q in list(QS) + [np.array([0.4, 0.4]), np.array([0.4, 0.4 + math.pi]), np.array([0.1, 0.1 + 1e-9])]:
            J = model.jacobian(q)
            assert np.linalg.det(J) == pytest.approx(model.l1_m * model.l2_m * math.sin(q[1] - q[0]), abs=1e-15)
            assert model.sigma_min(q) == pytest.approx(np.linalg.svd(J, compute_uv=False)[-1], rel=1e-9, abs=1e-15)


@pytest.mark.parametrize("model", [MODEL, ODD])
def test_inertia_symmetric_positive_definite_everywhere(model):
    for d in np.linspace(-math.pi, math.pi, 73):
        eig = np.linalg.eigvalsh(model.inertia([0.2, 0.2 + d]))
        assert eig.min() > 0.0


@pytest.mark.parametrize("model", [MODEL, ODD])
def test_coriolis_is_the_lagrangian_velocity_product(model):
    """Euler-Lagrange for T = q'^t I(q) q' / 2: tau = I q'' + (dI/dt) q' - dT/dq, so C q' = (dI/dt) q' - dT/dq.

    Both derivatives taken by central differences of model.inertia (independent of model.coriolis);
    error budget ~h^2 |I'''| |q'|^2 ~ 1e-12, threshold 1e-8 N m (terms are ~0.03 * 25 N m).
    """
    h = 1e-6
    for q, qd in zip(QS, QDS):
        idot = (model.inertia(q + h * qd) - model.inertia(q - h * qd)) / (2 * h)

        def ke(qq):
            return 0.5 * qd @ model.inertia(qq) @ qd

        dT = np.array([(ke(q + h * e) - ke(q - h * e)) / (2 * h) for e in np.eye(2)])
        np.testing.assert_allclose(model.coriolis(q, qd), idot @ qd - dT, rtol=0, atol=1e-8)


@pytest.mark.parametrize("model", [MODEL, ODD])
def test_free_motion_conserves_energy(model):
    """Torque-free motion I q'' = -C q' conserves T = q'^t I q' / 2: relative drift < 1e-8 over 2 s.

    DOP853 at rtol = atol = 1e-13 keeps the integrator's own drift near 1e-11; a wrong sign or a
    missing term in C gives a drift of order 1 (checked below with a broken C).
    """
    def rhs(_t, s, cor):
        q, qd = s[:2], s[2:]
        return np.concatenate([qd, np.linalg.solve(model.inertia(q), -cor(q, qd))])

    def energy(s):
        return 0.5 * s[2:] @ model.inertia(s[:2]) @ s[2:]

    s0 = np.array([0.3, 1.8, 4.0, -6.0])  # rad, rad/s: the links swing through each other repeatedly
    sol = solve_ivp(rhs, (0.0, 2.0), s0, args=(model.coriolis,), method="DOP853", rtol=1e-13, atol=1e-13,
                    dense_output=False, t_eval=np.linspace(0.0, 2.0, 201))
    assert sol.success
    e = np.array([energy(s) for s in sol.y.T])
    assert np.max(np.abs(e - e[0])) / e[0] < 1e-8
    # the relative angle really sweeps (so the coupling terms matter)
    assert np.ptp(np.sin(sol.y[1] - sol.y[0])) > 1.0

    # A C with the wrong sign must fail this criterion by far (the test can fail).
    bad = solve_ivp(rhs, (0.0, 2.0), s0, args=(lambda q, qd: -model.coriolis(q, qd),), method="DOP853",
                    rtol=1e-10, atol=1e-10, t_eval=np.linspace(0.0, 2.0, 201))
    eb = np.array([energy(s) for s in bad.y.T])
    assert np.max(np.abs(eb - eb[0])) / eb[0] > 1e-3


@pytest.mark.parametrize("model", [MODEL, ODD])
def test_endpoint_inertia_is_kinetic_energy_in_task_space(model):
    """x'^t Ma x' / 2 = q'^t I q' / 2 for x' = J q' (definition of the end-point inertia, eq. 17 fixed)."""
    for q, qd in zip(QS, QDS):
        ma = model.endpoint_inertia(q)
        xd = model.jacobian(q) @ qd
        assert 0.5 * xd @ ma @ xd == pytest.approx(0.5 * qd @ model.inertia(q) @ qd, rel=1e-10)
        np.testing.assert_array_equal(ma, ma.T)
        assert np.linalg.eigvalsh(ma).min() > 0
        # and the formula of the contract, (J I^-1 J^t)^-1
        J = model.jacobian(q)
        np.testing.assert_allclose(ma, np.linalg.inv(J @ np.linalg.inv(model.inertia(q)) @ J.T), rtol=1e-10)


def test_endpoint_inertia_exactly_singular_raises():
    with pytest.raises(DomainError, match="singular"):
        MODEL.endpoint_inertia([0.5, 0.5])


# ---- (de)serialisation and validation ---------------------------------------------------------------

def test_dict_round_trip():
    assert ArmModel.from_dict(ODD.to_dict()) == ODD
    assert ArmModel.from_dict({**MODEL.to_dict(), "l1_m": 0.4}) == dataclasses.replace(MODEL, l1_m=0.4)
    d = ODD.to_dict()
    assert all(type(v) is float for v in d.values())


@pytest.mark.parametrize("field, value, match", [
    ("l1_m", -0.3, "l1_m must be > 0"),
    ("l2_m", 0.0, "l2_m must be > 0"),
    ("l1_m", float("nan"), "l1_m must be finite"),
    ("l2_m", float("inf"), "l2_m must be finite"),
    ("i11_kgm2", 0.0, "i11_kgm2 must be > 0"),
    ("i22_kgm2", -1.0, "i22_kgm2 must be > 0"),
    ("i12_kgm2", float("nan"), "i12_kgm2 must be finite"),
    ("i12_kgm2", 0.05, "i12_kgm2 .*positive definite"),  # 0.0765 * 0.0258 = 0.00197 < 0.0025
    ("i12_kgm2", -0.05, "i12_kgm2 .*positive definite"),
    ("singular_sigma_m", 0.0, "singular_sigma_m must be > 0"),
    ("singular_sigma_m", 0.3, r"singular_sigma_m = 0.3 m must be < min\(l1_m, l2_m\)"),
    ("l1_m", "0.3", "l1_m must be a number"),
    ("l1_m", True, "l1_m must be a number"),
    ("i11_kgm2", None, "i11_kgm2 must be a number"),
])
def test_bad_model_field_raises_naming_it(field, value, match):
    with pytest.raises(DomainError, match=match):
        dataclasses.replace(MODEL, **{field: value})
    with pytest.raises(DomainError, match=match):
        ArmModel.from_dict({**MODEL.to_dict(), field: value})


def test_from_dict_rejects_unknown_keys_and_non_mappings():
    with pytest.raises(DomainError, match="l3_m"):
        ArmModel.from_dict({**MODEL.to_dict(), "l3_m": 0.3})
    with pytest.raises(DomainError, match="missing.*l2_m"):  # no defaults in code: the YAML has them
        ArmModel.from_dict({k: v for k, v in MODEL.to_dict().items() if k != "l2_m"})
    with pytest.raises(DomainError, match="mapping"):
        ArmModel.from_dict([("l1_m", 0.3)])


def test_domain_error_is_a_value_error():
    assert issubclass(DomainError, ValueError)


@pytest.mark.parametrize("bad, match", [
    ([float("nan"), 0.0], "q must be finite"),
    ([0.0, float("inf")], "q must be finite"),
    ([0.0, 1.0, 2.0], "q must have 2 elements"),
    (np.zeros((2, 1)), r"q must have shape \(2,\)"),
    ("ab", "q must be a length-2 sequence of numbers"),
    (3.0, "q must be a length-2 sequence of numbers"),
])
def test_bad_q_raises_naming_it(bad, match):
    for method in (MODEL.tip_position, MODEL.jacobian, MODEL.inertia, MODEL.endpoint_inertia, MODEL.sigma_min):
        with pytest.raises(DomainError, match=match):
            method(bad)


def test_bad_qd_raises_naming_it():
    with pytest.raises(DomainError, match="qd must be finite"):
        MODEL.coriolis([0.1, 1.0], [0.0, float("nan")])
    with pytest.raises(DomainError, match="qd must have 2 elements"):
        MODEL.jdot_qdot([0.1, 1.0], [0.0])
