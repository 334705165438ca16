"""The x0 profiles (pure core): the circle of the test task, fixed point, line, smooth changes."""
from __future__ import annotations

import math

import numpy as np
import pytest

from trajectory_virtual.params import default_params, default_profile
from trajectory_virtual.profiles import (
    CircleProfile,
    FixedPoint,
    LineProfile,
    ProfileStream,
    profile_from_params,
)

T = 0.009  # s, the controller cycle at which x0 is sampled


def sampled(src, t0: float, t1: float, dt: float = T) -> tuple[np.ndarray, np.ndarray]:
    ts = np.arange(t0, t1, dt)
    return ts, np.array([src.position(t) for t in ts])


def test_circle_defaults_are_the_test_task():
    c = default_profile("circle")
    assert c.center_m == (0.0, 0.35) and c.radius_m == 0.10 and c.direction == 1
    assert c.lap_time_s == 4.0 and c.ramp_s == 0.5
    np.testing.assert_allclose(c.position(0.0), [0.0, 0.25], atol=1e-15)  # bottom of the circle
    np.testing.assert_allclose(c.velocity(0.0), [0.0, 0.0], atol=1e-15)  # starts at rest


def test_circle_continuous_at_ramp_end():
    c = default_profile("circle")
    eps = 1e-9
    # Phase and speed continuous at t = ramp; phase there is w_max * ramp / 2 past the start.
    w = 2 * math.pi / 4.0
    assert c.phase(0.5) == pytest.approx(-math.pi / 2 + w * 0.25, abs=1e-12)
    assert c.phase(0.5 - eps) == pytest.approx(c.phase(0.5 + eps), abs=1e-8)
    assert c.angular_velocity(0.5 - eps) == pytest.approx(w, rel=1e-7)
    np.testing.assert_allclose(c.velocity(0.5 - eps), c.velocity(0.5 + eps), atol=1e-8)
    np.testing.assert_allclose(c.position(0.5 - eps), c.position(0.5 + eps), atol=1e-9)


def test_circle_velocity_is_derivative_of_position():
    c = default_profile("circle")
    h = 1e-6
    for t in (0.1, 0.3, 0.49, 0.7, 2.5):
        fd = (c.position(t + h) - c.position(t - h)) / (2 * h)
        np.testing.assert_allclose(c.velocity(t), fd, atol=1e-7)  # central difference error ~ h^2 r w^3


def test_circle_lap_time_speed_and_radius():
    c = default_profile("circle")
    # After the ramp a lap takes lap_time_s exactly: same point 4 s later.
    for t in (0.5, 1.3, 3.0):
        np.testing.assert_allclose(c.position(t + 4.0), c.position(t), atol=1e-12)
    ts, p = sampled(c, 0.0, 5.0, 0.001)
    np.testing.assert_allclose(np.linalg.norm(p - [0.0, 0.35], axis=1), 0.10, atol=1e-12)
    speed = np.array([np.linalg.norm(c.velocity(t)) for t in ts])
    v_full = 0.10 * 2 * math.pi / 4.0  # m/s
    np.testing.assert_allclose(speed[ts >= 0.5], v_full, rtol=1e-12)
    np.testing.assert_allclose(speed[ts < 0.5], v_full * ts[ts < 0.5] / 0.5, rtol=1e-9, atol=1e-15)
    # Counter-clockwise: the cross product of radius and velocity is positive.
    r = c.position(1.0) - np.array([0.0, 0.35])
    v = c.velocity(1.0)
    assert r[0] * v[1] - r[1] * v[0] > 0


def test_clockwise_and_no_ramp():
    c = default_profile("circle", direction=-1, ramp_s=0.0)
    assert c.angular_velocity(0.0) == pytest.approx(-2 * math.pi / 4.0)
    assert c.phase(1.0) == pytest.approx(-math.pi / 2 - math.pi / 2)


def test_negative_time_is_time_zero():
    for p in (default_profile("circle"), default_profile("fixed"), default_profile("line")):
        np.testing.assert_array_equal(p.position(-3.0), p.position(0.0))
        np.testing.assert_array_equal(p.velocity(-3.0), p.velocity(0.0))


def test_fixed_and_line():
    f = FixedPoint((0.1, 0.2))
    np.testing.assert_array_equal(f.position(7.0), [0.1, 0.2])
    np.testing.assert_array_equal(f.velocity(7.0), [0.0, 0.0])
    line = LineProfile(start_m=(0.0, 0.25), velocity_mps=(0.02, -0.01))
    np.testing.assert_allclose(line.position(2.0), [0.04, 0.23], atol=1e-15)
    np.testing.assert_array_equal(line.velocity(2.0), [0.02, -0.01])


def test_profile_from_params_yaml_defaults():
    d = default_params()
    assert profile_from_params(d) == default_profile("circle")
    assert profile_from_params(d, "fixed") == FixedPoint((0.0, 0.25))
    nested = {"profile": "line", "line": {"start_m": [0.1, 0.2], "velocity_mps": [0.0, 0.1]}}
    assert profile_from_params(nested) == LineProfile((0.1, 0.2), (0.0, 0.1))


@pytest.mark.parametrize(
    "params, field",
    [
        ({"profile": "square"}, "profile"),
        ({"profile": "circle", "circle.radius_m": 0.0}, "circle.radius_m"),
        ({"profile": "circle", "circle.radius_m": float("nan")}, "circle.radius_m"),
        ({"profile": "circle", "circle.direction": 0}, "circle.direction"),
        ({"profile": "circle", "circle.lap_time_s": -4.0}, "circle.lap_time_s"),
        ({"profile": "circle", "circle.ramp_s": -0.1}, "circle.ramp_s"),
        ({"profile": "circle", "circle.center_m": [0.0]}, "circle.center_m"),
        ({"profile": "circle", "circle.start_phase_rad": float("inf")}, "circle.start_phase_rad"),
        ({"profile": "fixed", "fixed.point_m": [0.0, float("nan")]}, "fixed.point_m"),
        ({"profile": "line", "line.start_m": "here"}, "line.start_m"),
        ({"profile": "line", "line.velocity_mps": [1.0, 2.0, 3.0]}, "line.velocity_mps"),
    ],
)
def test_bad_params_name_the_field(params, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        profile_from_params({**default_params(), **params})  # the rest from the YAML (no defaults in code)


def test_a_missing_field_is_named_no_code_default():
    values = default_params()
    del values["circle.ramp_s"]
    with pytest.raises(ValueError, match=r"circle\.ramp_s: missing"):
        profile_from_params(values)


def max_step(p: np.ndarray) -> float:
    return float(np.max(np.linalg.norm(np.diff(p, axis=0), axis=1)))


def test_stream_without_change_is_the_profile():
    c = default_profile("circle")
    s = ProfileStream(c)
    for t in (0.0, 0.3, 2.0):
        np.testing.assert_array_equal(s.position(t), c.position(t))


def test_circle_change_keeps_phase_and_has_no_jump():
    s = ProfileStream(default_profile("circle"))
    t_change, h = 2.0, 0.5
    s.change(default_profile("circle", lap_time_s=2.0, radius_m=0.08, center_m=(0.02, 0.34)), t_change, h)
    ts, p = sampled(s, 0.0, 6.0)
    # Bound on a 9 ms step: the fastest the point can move, |c'| + |r'| + r_max |w|_max, times T.
    # smoothstep slope <= 1.5 / h.
    dc = math.hypot(0.02, 0.01)
    v_bound = 1.5 / h * (dc + 0.02) + 0.10 * 2 * math.pi / 2.0
    assert max_step(p) <= v_bound * T
    # Continuity at the change instant (no jump, same velocity: it started from a settled circle).
    np.testing.assert_allclose(s.position(t_change), default_profile("circle").position(t_change), atol=1e-15)
    np.testing.assert_allclose(s.velocity(t_change), default_profile("circle").velocity(t_change), atol=1e-12)
    # Settled afterwards on the new circle at the new lap time.
    late = np.array([s.position(t) for t in (3.0, 4.0, 5.0)])
    np.testing.assert_allclose(np.linalg.norm(late - [0.02, 0.34], axis=1), 0.08, atol=1e-12)
    np.testing.assert_allclose(s.position(5.0), s.position(3.0), atol=1e-12)  # 2 s laps


def test_direction_reversal_is_smooth():
    s = ProfileStream(default_profile("circle"))
    s.change(default_profile("circle", direction=-1), 1.0, 0.5)
    ts, p = sampled(s, 0.0, 3.0)
    assert max_step(p) <= 0.10 * 2 * math.pi / 4.0 * T * (1 + 1e-9)  # never faster than full speed
    v = s.velocity(2.0)
    r = s.position(2.0) - np.array([0.0, 0.35])
    assert r[0] * v[1] - r[1] * v[0] < 0  # now clockwise


@pytest.mark.parametrize(
    "new",
    [FixedPoint((0.05, 0.30)), LineProfile((0.0, 0.30), (0.05, 0.0)), default_profile("circle", center_m=(0.0, 0.30))],
)
def test_any_change_has_no_jump(new):
    old = FixedPoint((0.0, 0.25)) if isinstance(new, CircleProfile) else default_profile("circle")
    s = ProfileStream(old)
    t_change, h = 1.7, 0.5
    s.change(new, t_change, h)
    ts, p = sampled(s, 0.0, 4.0)
    # Blend x = (1-s) a + s b: |x'| <= max(|a'|, |b'|) + (1.5 / h) max |b - a|.
    gap = max(np.linalg.norm(new.position(t - t_change) - old.position(t)) for t in ts)
    speed = max(np.linalg.norm(v) for v in (old.velocity(1.0), new.velocity(1.0)))
    speed = max(speed, 0.10 * 2 * math.pi / 4.0)
    assert max_step(p) <= (speed + 1.5 / h * gap) * T
    np.testing.assert_allclose(s.position(t_change), old.position(t_change), atol=1e-15)
    np.testing.assert_allclose(s.position(t_change + h + 0.3), new.position(h + 0.3), atol=1e-15)


def test_change_during_change_has_no_jump():
    s = ProfileStream(default_profile("circle"))
    s.change(FixedPoint((0.0, 0.30)), 1.0, 0.5)
    s.change(default_profile("circle", lap_time_s=3.0), 1.2, 0.5)  # from a blend: position blend of the blend
    s.change(default_profile("circle", lap_time_s=2.0), 2.5, 0.5)  # settled circle: phase-continuous
    ts, p = sampled(s, 0.0, 4.0)
    # Loose bound: the stream moves no faster than the fastest circle plus the blend sweep
    # of at most 0.2 m (the task's circle diameter) over h.
    assert max_step(p) <= (0.10 * 2 * math.pi / 2.0 + 1.5 / 0.5 * 0.2) * T


def test_stream_refuses_bad_change():
    s = ProfileStream(default_profile("circle"))
    with pytest.raises(ValueError, match="blend_s"):
        s.change(default_profile("fixed"), 1.0, -0.5)
    with pytest.raises(ValueError, match="profile"):
        s.change("circle", 1.0, 0.5)  # type: ignore[arg-type]


from hypothesis import given, settings, strategies as st  # noqa: E402

_circles = st.builds(
    CircleProfile,
    center_m=st.tuples(st.floats(-0.1, 0.1), st.floats(0.25, 0.45)),
    radius_m=st.floats(0.01, 0.15),
    direction=st.sampled_from([1, -1]),
    lap_time_s=st.floats(1.0, 10.0),
    start_phase_rad=st.floats(-math.pi, math.pi),
    ramp_s=st.floats(0.0, 1.0),
)


@settings(max_examples=40, deadline=None)
@given(a=_circles, b=_circles, t_change=st.floats(0.0, 3.0), h=st.floats(0.05, 1.0))
def test_circle_change_step_bound_property(a, b, t_change, h):
    s = ProfileStream(a)
    s.change(b, t_change, h)
    ts, p = sampled(s, max(0.0, t_change - 0.05), t_change + h + 0.1)
    # |x'| <= |c'| + |r'| + r_max max|w|, with |c'| <= 1.5 |dc| / h and |r'| <= 1.5 |dr| / h;
    # plus 1e-12 m for rounding.
    dc = math.dist(a.center_m, b.center_m)
    dr = abs(a.radius_m - b.radius_m)
    w = max(abs(a.full_speed_radps), abs(b.full_speed_radps))
    v_bound = 1.5 / h * (dc + dr) + max(a.radius_m, b.radius_m) * w
    assert max_step(p) <= v_bound * T + 1e-12
