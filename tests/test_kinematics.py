"""impedance_controller.kinematics (L, J, J q', J'q', R(q2), IK: the one home) and the laws' shared terms
(arm_model.endpoint_inertia_terms, Impedance.coefficients)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from impedance_controller import kinematics
from impedance_controller.arm_model import endpoint_inertia_terms
from impedance_controller.eq23 import Impedance
from impedance_controller.params import default_model

MODEL = default_model()
L1, L2 = MODEL.l1_m, MODEL.l2_m
RNG = np.random.default_rng(7)
Q = RNG.uniform(-math.pi, math.pi, (500, 2))
QD = RNG.normal(0.0, 3.0, (500, 2))


def test_rows_agree_with_the_scalar_form():
    """The vectorised form runs the same arithmetic on numpy's cos and sin: equal to rounding, row by row."""
    r = kinematics.rows(L1, L2, Q, QD)
    for k in range(Q.shape[0]):
        x1, x2, j11, j12, j21, j22, xd1, xd2, jd1, jd2 = kinematics.at(L1, L2, *Q[k], *QD[k])
        np.testing.assert_allclose(r["x"][k], (x1, x2), rtol=0, atol=1e-15)
        np.testing.assert_allclose(r["J"][k], [[j11, j12], [j21, j22]], rtol=0, atol=1e-15)
        np.testing.assert_allclose(r["xdot"][k], (xd1, xd2), rtol=0, atol=1e-14)
        np.testing.assert_allclose(r["jdot_qdot"][k], (jd1, jd2), rtol=0, atol=1e-14)
    assert set(kinematics.rows(L1, L2, Q)) == {"x", "J"}


def test_closed_forms():
    x1, x2, j11, j12, j21, j22, *_ = kinematics.at(L1, L2, 0.0, math.pi / 2)
    assert (x1, x2) == pytest.approx((L1, L2), abs=1e-16)
    assert (j11, j12, j21, j22) == pytest.approx((0.0, -L2, L1, 0.0), abs=1e-16)


@pytest.mark.parametrize("k", range(0, 500, 50))
def test_jacobian_and_velocity_product_are_derivatives(k):
    """J = dL/dq, and J' q' = d/dt (J q') along q(t) = q + t q' (central differences)."""
    q, qd, h = Q[k], QD[k], 1e-6
    _, _, j11, j12, j21, j22, xd1, xd2, jd1, jd2 = kinematics.at(L1, L2, *q, *qd)
    for i in range(2):
        dq = np.zeros(2)
        dq[i] = h
        xp = np.array(kinematics.at(L1, L2, *(q + dq))[0:2])
        xm = np.array(kinematics.at(L1, L2, *(q - dq))[0:2])
        np.testing.assert_allclose((xp - xm) / (2 * h), np.array([[j11, j12], [j21, j22]])[:, i], atol=1e-8)
    vp = np.array(kinematics.at(L1, L2, *(q + h * qd), *qd)[6:8])
    vm = np.array(kinematics.at(L1, L2, *(q - h * qd), *qd)[6:8])
    np.testing.assert_allclose((vp - vm) / (2 * h), (jd1, jd2), atol=1e-7)
    np.testing.assert_allclose((xd1, xd2), np.array([[j11, j12], [j21, j22]]) @ qd, atol=1e-15)


def test_to_base_rotates_by_q2():
    q2, f = Q[:, 1], RNG.normal(0.0, 5.0, (500, 2))
    got = kinematics.to_base_rows(q2, f)
    for k in range(0, 500, 37):
        c, s = math.cos(q2[k]), math.sin(q2[k])
        np.testing.assert_allclose(got[k], np.array([[c, -s], [s, c]]) @ f[k], atol=1e-14)
        assert kinematics.to_base(c, s, *f[k]) == pytest.approx(tuple(got[k]), abs=1e-14)
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), np.linalg.norm(f, axis=1), rtol=1e-14)


@pytest.mark.parametrize("elbow", [1.0, -1.0])
def test_inverse_kinematics_inverts_the_tip_position(elbow):
    eps = MODEL.singular_sigma_m
    for k in range(0, 500, 10):
        q = Q[k]
        if MODEL.sigma_min(q) <= 1.01 * eps or math.copysign(1.0, math.sin(q[1] - q[0])) != elbow:
            continue
        x = kinematics.at(L1, L2, *q)[0:2]
        (q1, q2), ok = kinematics.inverse_kinematics(L1, L2, eps, x, elbow)
        assert ok
        np.testing.assert_allclose(kinematics.at(L1, L2, q1, q2)[0:2], x, atol=1e-12)
        assert math.sin(q2 - q1) * elbow > 0.0
    (q1, q2), ok = kinematics.inverse_kinematics(L1, L2, eps, (L1 + L2 + 0.1, 0.0), elbow)
    assert not ok
    assert MODEL.sigma_min((q1, q2)) == pytest.approx(eps, rel=1e-6)  # the edge of the band, not beyond


def test_endpoint_inertia_terms_match_the_model():
    """Outside the singular band: the model's exact Ma; inside it: NaN (undamped) or bounded (damped)."""
    n_in = 0
    for q in list(Q[:200]) + [np.array([0.3, 0.3 + 1e-4]), np.array([0.3, 0.3 + math.pi])]:
        _, _, j11, j12, j21, j22, *_ = kinematics.at(L1, L2, *q)
        d = q[1] - q[0]
        args = (MODEL, j11, j12, j21, j22, math.sin(d), MODEL.i12_kgm2 * math.cos(d))
        m11, m12, m22, singular = endpoint_inertia_terms(*args, False)
        assert singular == (MODEL.sigma_min(q) < MODEL.singular_sigma_m)
        if singular:
            n_in += 1
            assert math.isnan(m11) and math.isnan(m12) and math.isnan(m22)
            d11, d12, d22, s = endpoint_inertia_terms(*args, True)
            assert s and np.all(np.isfinite([d11, d12, d22])) and d11 > 0 and d11 * d22 > d12 * d12
        else:
            np.testing.assert_allclose([[m11, m12], [m12, m22]], MODEL.endpoint_inertia(q), rtol=1e-10)
            assert endpoint_inertia_terms(*args, True) == (m11, m12, m22, False)
    assert n_in >= 2


def test_impedance_coefficients_are_the_inverse_mass_damping_and_stiffness():
    imp = Impedance(np.array([[0.8, 0.1], [0.1, 1.2]]), np.array([[3.0, 0.5], [0.5, 2.0]]),
                    np.array([[65.0, 5.0], [5.0, 40.0]]))
    n11, n12, n22, b11, b12, b22, k11, k12, k22 = imp.coefficients
    np.testing.assert_allclose([[n11, n12], [n12, n22]], np.linalg.inv(imp.M), rtol=1e-14)
    assert (b11, b12, b22, k11, k12, k22) == (3.0, 0.5, 2.0, 65.0, 5.0, 40.0)
    assert all(type(v) is float for v in imp.coefficients)
    with pytest.raises(AttributeError):
        imp.coefficients = ()


def test_law_output_of_is_a_frozen_law_output_of_views():
    from dataclasses import FrozenInstanceError, fields

    from impedance_controller.eq23 import LawOutput

    out = LawOutput.of(tuple(float(v) for v in range(16)), True)
    assert isinstance(out, LawOutput) and out.singular is True
    assert [f.name for f in fields(out)] == ["torque", "x", "xdot", "force_base", "m_actual", "ff_gain", "singular"]
    np.testing.assert_array_equal(out.torque, [0.0, 1.0])
    np.testing.assert_array_equal(out.force_base, [6.0, 7.0])
    np.testing.assert_array_equal(out.ff_gain, [[12.0, 13.0], [14.0, 15.0]])
    assert out.m_actual.shape == (2, 2) and out.torque.base is not None and out.torque.base is out.ff_gain.base
    with pytest.raises(FrozenInstanceError):
        out.torque = np.zeros(2)
