"""Virtual-position profiles x0(t) of the test task, and a stream that changes them smoothly (pure).

Time t is in seconds since the profile's origin (the stream's origin for a
`ProfileStream`); positions are in metres in the base frame, velocities in m/s.
Every profile is a frozen dataclass with ``position(t)`` and ``velocity(t)``;
for t < 0 both return their value at t = 0 (the profile waits at its start).

No rclpy here: the node and the in-process experiments share this module.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any, Mapping, Union

import numpy as np
from rig_bus.config import flatten

__all__ = [
    "CircleProfile",
    "FixedPoint",
    "LineProfile",
    "Profile",
    "ProfileStream",
    "PROFILE_KINDS",
    "profile_from_params",
    "smoothstep",
    "vec2",
]


def vec2(value: Any, name: str) -> tuple[float, float]:
    """A finite 2-vector as a tuple of floats, or ValueError naming `name`."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected 2 numbers, got {value!r}") from exc
    if arr.shape != (2,):
        raise ValueError(f"{name}: expected 2 numbers, got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite, got {value!r}")
    return (float(arr[0]), float(arr[1]))


def _real(value: Any, name: str) -> float:
    """A finite float (bools refused), or ValueError naming `name`."""
    if isinstance(value, bool):
        raise ValueError(f"{name}: expected a number, got {value!r}")
    try:
        out = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected a number, got {value!r}") from exc
    if not math.isfinite(out):
        raise ValueError(f"{name}: must be finite, got {value!r}")
    return out


def smoothstep(u: float) -> float:
    """C1 blend weight 3u^2 - 2u^3 on u clipped to [0, 1] (zero slope at both ends)."""
    u = min(max(u, 0.0), 1.0)
    return u * u * (3.0 - 2.0 * u)


def _smoothstep_slope(u: float) -> float:
    """d smoothstep / du = 6u(1 - u), zero outside [0, 1]."""
    if u <= 0.0 or u >= 1.0:
        return 0.0
    return 6.0 * u * (1.0 - u)


@dataclass(frozen=True)
class CircleProfile:
    """x0 on a circle; angular speed ramps linearly from 0 to 2 pi / lap_time over ramp_s, then constant.

    phase(t) = start + dir * w_max * t^2 / (2 ramp)              for 0 <= t < ramp
             = start + dir * w_max * (t - ramp / 2)              for t >= ramp
    so phase and angular speed are continuous at the end of the ramp, and after
    it one lap takes exactly lap_time_s.
    """

    center_m: tuple[float, float]  # circle centre, base frame, m
    radius_m: float  # m, > 0
    direction: int  # +1 counter-clockwise, -1 clockwise
    lap_time_s: float  # s per lap at full speed, > 0
    start_phase_rad: float  # rad from the base x axis; -pi/2 = bottom of the circle
    ramp_s: float  # s to reach full angular speed from rest, >= 0 (0 = start at full speed)

    def __post_init__(self) -> None:
        object.__setattr__(self, "center_m", vec2(self.center_m, "circle.center_m"))
        r = _real(self.radius_m, "circle.radius_m")
        if r <= 0.0:
            raise ValueError(f"circle.radius_m: must be > 0 m, got {self.radius_m!r}")
        object.__setattr__(self, "radius_m", r)
        d = _real(self.direction, "circle.direction")
        if d not in (1.0, -1.0):
            raise ValueError(f"circle.direction: must be +1 (counter-clockwise) or -1, got {self.direction!r}")
        object.__setattr__(self, "direction", int(d))
        lap = _real(self.lap_time_s, "circle.lap_time_s")
        if lap <= 0.0:
            raise ValueError(f"circle.lap_time_s: must be > 0 s, got {self.lap_time_s!r}")
        object.__setattr__(self, "lap_time_s", lap)
        object.__setattr__(self, "start_phase_rad", _real(self.start_phase_rad, "circle.start_phase_rad"))
        ramp = _real(self.ramp_s, "circle.ramp_s")
        if ramp < 0.0:
            raise ValueError(f"circle.ramp_s: must be >= 0 s, got {self.ramp_s!r}")
        object.__setattr__(self, "ramp_s", ramp)

    @property
    def full_speed_radps(self) -> float:
        """Signed angular speed after the ramp, rad/s (dir * 2 pi / lap_time)."""
        return self.direction * 2.0 * math.pi / self.lap_time_s

    def angular_velocity(self, t: float) -> float:
        """Signed angular speed phase'(t), rad/s."""
        t = max(float(t), 0.0)
        if t < self.ramp_s:
            return self.full_speed_radps * t / self.ramp_s
        return self.full_speed_radps

    def phase(self, t: float) -> float:
        """Phase angle at t, rad (integral of the angular speed, exact)."""
        t = max(float(t), 0.0)
        w = self.full_speed_radps
        if t < self.ramp_s:
            return self.start_phase_rad + 0.5 * w * t * t / self.ramp_s
        return self.start_phase_rad + w * (t - 0.5 * self.ramp_s)

    def position(self, t: float) -> np.ndarray:
        """x0(t) = c + r (cos phase, sin phase), m."""
        p = self.phase(t)
        return np.array(self.center_m) + self.radius_m * np.array([math.cos(p), math.sin(p)])

    def velocity(self, t: float) -> np.ndarray:
        """x0'(t) = r phase' (-sin phase, cos phase), m/s."""
        p = self.phase(t)
        return self.radius_m * self.angular_velocity(t) * np.array([-math.sin(p), math.cos(p)])


@dataclass(frozen=True)
class FixedPoint:
    """x0 held at one point."""

    point_m: tuple[float, float]  # base frame, m

    def __post_init__(self) -> None:
        object.__setattr__(self, "point_m", vec2(self.point_m, "fixed.point_m"))

    def position(self, t: float) -> np.ndarray:
        """x0(t) = point, m."""
        return np.array(self.point_m)

    def velocity(self, t: float) -> np.ndarray:
        """Zero, m/s."""
        return np.zeros(2)


@dataclass(frozen=True)
class LineProfile:
    """x0 on a straight line at constant velocity: x0(t) = start + v t (t clipped at 0)."""

    start_m: tuple[float, float]  # base frame, m
    velocity_mps: tuple[float, float]  # m/s

    def __post_init__(self) -> None:
        object.__setattr__(self, "start_m", vec2(self.start_m, "line.start_m"))
        object.__setattr__(self, "velocity_mps", vec2(self.velocity_mps, "line.velocity_mps"))

    def position(self, t: float) -> np.ndarray:
        """x0(t), m."""
        return np.array(self.start_m) + np.array(self.velocity_mps) * max(float(t), 0.0)

    def velocity(self, t: float) -> np.ndarray:
        """x0'(t), m/s (the constant velocity; also for t < 0, as at t = 0)."""
        return np.array(self.velocity_mps)


Profile = Union[CircleProfile, FixedPoint, LineProfile]
PROFILE_KINDS: dict[str, type] = {"circle": CircleProfile, "fixed": FixedPoint, "line": LineProfile}


def profile_from_params(params: Mapping[str, Any], kind: str | None = None) -> Profile:
    """Build the profile named by params['profile'] (or `kind`) from its keys.

    `params` holds the keys of config/trajectory_virtual.yaml, nested or dotted
    (``circle.radius_m``); every field of the profile is needed (the defaults are in the YAML
    only). Raises ValueError naming the bad or missing field.
    """
    flat = flatten(params)
    if kind is None:
        if "profile" not in flat:
            raise ValueError("profile: missing parameter")
        kind = flat["profile"]
    if kind not in PROFILE_KINDS:
        raise ValueError(f"profile: must be one of {sorted(PROFILE_KINDS)}, got {kind!r}")
    cls = PROFILE_KINDS[kind]
    kwargs = {}
    for f in fields(cls):
        key = f"{kind}.{f.name}"
        if key not in flat:
            raise ValueError(f"{key}: missing parameter")
        kwargs[f.name] = flat[key]
    return cls(**kwargs)


# --- smooth changes -----------------------------------------------------------------------------


@dataclass(frozen=True)
class _Local:
    """A profile whose own time starts at stream time t0."""

    profile: Profile
    t0: float  # stream time of the profile's t = 0, s

    def position(self, t: float) -> np.ndarray:
        return self.profile.position(t - self.t0)

    def velocity(self, t: float) -> np.ndarray:
        return self.profile.velocity(t - self.t0)

    def end_s(self) -> float:
        return -math.inf

    def circle_state(self, t: float) -> tuple[np.ndarray, float, float, float] | None:
        """(centre m, radius m, phase rad, angular speed rad/s) if this is a circle, else None."""
        p = self.profile
        if not isinstance(p, CircleProfile):
            return None
        return np.array(p.center_m), p.radius_m, p.phase(t - self.t0), p.angular_velocity(t - self.t0)


@dataclass(frozen=True)
class _CircleChange:
    """Circle to circle without a jump: the phase continues, the rest is blended over h.

    Over u = (t - t0) / h in [0, 1], with s = smoothstep(u):
      centre c = c_a + s (c_b - c_a), radius r = r_a + s (r_b - r_a),
      angular speed w = w_a + s (w_b - w_a), and the phase is its exact integral
      phi = phi0 + h [w_a u + (w_b - w_a)(u^3 - u^4 / 2)];
    afterwards w = w_b. The a-values are those of the old x0 at t0.
    """

    t0: float
    h: float
    c_a: tuple[float, float]
    r_a: float
    phi0: float
    w_a: float
    c_b: tuple[float, float]
    r_b: float
    w_b: float

    def end_s(self) -> float:
        return self.t0 + self.h

    def _u(self, t: float) -> float:
        return 1.0 if self.h <= 0.0 else (t - self.t0) / self.h

    def _phase(self, t: float) -> float:
        if t <= self.t0:
            return self.phi0 + self.w_a * (t - self.t0)
        if t >= self.t0 + self.h:
            phi_end = self.phi0 + self.h * (self.w_a + 0.5 * (self.w_b - self.w_a))
            return phi_end + self.w_b * (t - self.t0 - self.h)
        u = self._u(t)
        return self.phi0 + self.h * (self.w_a * u + (self.w_b - self.w_a) * (u**3 - 0.5 * u**4))

    def circle_state(self, t: float) -> tuple[np.ndarray, float, float, float]:
        s = smoothstep(self._u(t)) if t > self.t0 else 0.0
        c = np.array(self.c_a) + s * (np.array(self.c_b) - np.array(self.c_a))
        r = self.r_a + s * (self.r_b - self.r_a)
        w = self.w_a + s * (self.w_b - self.w_a)
        return c, r, self._phase(t), w

    def position(self, t: float) -> np.ndarray:
        c, r, phi, _ = self.circle_state(t)
        return c + r * np.array([math.cos(phi), math.sin(phi)])

    def velocity(self, t: float) -> np.ndarray:
        c, r, phi, w = self.circle_state(t)
        ds = _smoothstep_slope(self._u(t)) / self.h if self.h > 0.0 else 0.0
        radial = np.array([math.cos(phi), math.sin(phi)])
        tangent = np.array([-math.sin(phi), math.cos(phi)])
        c_dot = ds * (np.array(self.c_b) - np.array(self.c_a))
        r_dot = ds * (self.r_b - self.r_a)
        return c_dot + r_dot * radial + r * w * tangent


@dataclass(frozen=True)
class _Blend:
    """x0 = (1 - s) old + s new with s = smoothstep((t - t0) / h): C1 if both are."""

    old: Any
    new: Any
    t0: float
    h: float

    def end_s(self) -> float:
        return self.t0 + self.h

    def _s(self, t: float) -> tuple[float, float]:
        if self.h <= 0.0:
            return (0.0 if t < self.t0 else 1.0), 0.0
        u = (t - self.t0) / self.h
        return smoothstep(u), _smoothstep_slope(u) / self.h

    def position(self, t: float) -> np.ndarray:
        s, _ = self._s(t)
        if s >= 1.0:
            return self.new.position(t)
        return (1.0 - s) * self.old.position(t) + s * self.new.position(t)

    def velocity(self, t: float) -> np.ndarray:
        s, ds = self._s(t)
        if s >= 1.0:
            return self.new.velocity(t)
        po, pn = self.old.position(t), self.new.position(t)
        return (1.0 - s) * self.old.velocity(t) + s * self.new.velocity(t) + ds * (pn - po)

    def circle_state(self, t: float) -> None:
        return None


class ProfileStream:
    """The current x0 source; `change` switches profile without a jump in x0.

    Rules of a change at stream time t_now with blend time h (the node's blend_s):
    - circle -> circle: the phase stays continuous. The new circle's
      start_phase_rad and ramp_s are not used (the circle is already running);
      centre and radius move from their values at t_now to the new ones and the
      angular speed from its value at t_now to dir * 2 pi / lap_time, each with
      a smoothstep weight over h, the phase being the exact integral of that
      speed. So a change of lap time, direction, centre or radius never jumps
      the phase, and never cuts across the circle. x0 is C1 when the change
      starts from a settled circle (otherwise C0: rates at t_now are not matched).
    - any other change: the new profile starts its own time at t_now (a line
      starts at its start_m, a circle ramps up from its start phase) and
      x0 = (1 - s) old + s new, s = smoothstep((t - t_now) / h); C1 since
      smoothstep has zero slope at both ends.
    - h = 0 switches at once (a jump, if the user asks for it).
    Time is expected to increase; a change while another is in progress blends
    from the in-progress x0.
    """

    def __init__(self, profile: Profile, t_origin: float = 0.0) -> None:
        """Start with `profile`, its t = 0 at stream time `t_origin` (s)."""
        self._check(profile)
        self.profile: Profile = profile  # the last requested profile
        self._seg: Any = _Local(profile, float(t_origin))

    @staticmethod
    def _check(profile: Any) -> None:
        if not isinstance(profile, tuple(PROFILE_KINDS.values())):
            raise ValueError(f"profile: expected one of CircleProfile, FixedPoint, LineProfile, got {profile!r}")

    def change(self, new_profile: Profile, t_now: float, blend_s: float) -> None:
        """Switch to `new_profile` from stream time t_now (s), blending over blend_s (s, >= 0)."""
        self._check(new_profile)
        t_now = _real(t_now, "t_now")
        h = _real(blend_s, "blend_s")
        if h < 0.0:
            raise ValueError(f"blend_s: must be >= 0 s, got {blend_s!r}")
        # A finished blend is its new side: collapse so chains of changes stay shallow.
        while isinstance(self._seg, _Blend) and t_now >= self._seg.end_s():
            self._seg = self._seg.new
        state = self._seg.circle_state(t_now)
        if isinstance(new_profile, CircleProfile) and state is not None:
            c, r, phi, w = state
            self._seg = _CircleChange(
                t0=t_now, h=h, c_a=(float(c[0]), float(c[1])), r_a=float(r), phi0=float(phi), w_a=float(w),
                c_b=new_profile.center_m, r_b=new_profile.radius_m, w_b=new_profile.full_speed_radps,
            )
        else:
            self._seg = _Blend(old=self._seg, new=_Local(new_profile, t_now), t0=t_now, h=h)
        self.profile = new_profile

    def position(self, t: float) -> np.ndarray:
        """x0 at stream time t, m."""
        return self._seg.position(float(t))

    def velocity(self, t: float) -> np.ndarray:
        """x0' at stream time t, m/s."""
        return self._seg.velocity(float(t))
