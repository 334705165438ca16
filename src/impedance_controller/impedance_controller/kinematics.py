"""The parallelogram arm's kinematics in absolute angles, once: L(q), J(q), J(q) q', J'(q, q') q', the
joystick frame's rotation and the inverse kinematics (docs/paper.md, "The arm in absolute angles").

With c_i = cos q_i, s_i = sin q_i and link lengths l1, l2 (m):

    L(q)        = (l1 c1 + l2 c2,  l1 s1 + l2 s2)                         m
    J(q)        = [[-l1 s1, -l2 s2], [l1 c1, l2 c2]]                      m/rad
    J'(q,q') q' = (-l1 c1 q1'^2 - l2 c2 q2'^2,  -l1 s1 q1'^2 - l2 s2 q2'^2)  m/s^2
    R(q2)       = [[c2, -s2], [s2, c2]]  (link 2's frame, the joystick's, to the base frame)

The formulas are written once, in `from_trig` and `to_base`, on the cosines and sines: plain arithmetic,
so the same code serves one configuration in floats (`at`, and the laws call them directly: at 111 Hz a
numpy array per call costs more than the arithmetic) and rows of configurations in numpy arrays (`rows`,
`to_base_rows`: the analysis). The
two differ only in the libm behind cos and sin (math or numpy); tests/test_kinematics.py checks they
agree to rounding. The lengths are parameters, not an ArmModel: the analysis also applies them with the
rig's own lengths. No rclpy, no numpy needed for the scalar path.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

__all__ = ["at", "from_trig", "inverse_kinematics", "rows", "to_base", "to_base_rows", "wrap_angle"]

_TWO_PI = 2.0 * math.pi


def from_trig(l1: float, l2: float, c1: Any, s1: Any, c2: Any, s2: Any, w1: Any = 0.0, w2: Any = 0.0) -> tuple:
    """(x1, x2, j11, j12, j21, j22, xd1, xd2, jd1, jd2): L(q), J(q) row-major, J(q) q' and J'(q, q') q'
    from the cosines c_i and sines s_i of q and the rates w_i (rad/s); floats or numpy arrays alike."""
    j11 = -l1 * s1
    j12 = -l2 * s2
    j21 = l1 * c1
    j22 = l2 * c2
    a1 = l1 * w1 * w1
    a2 = l2 * w2 * w2
    return (l1 * c1 + l2 * c2, l1 * s1 + l2 * s2, j11, j12, j21, j22,
            j11 * w1 + j12 * w2, j21 * w1 + j22 * w2, -a1 * c1 - a2 * c2, -a1 * s1 - a2 * s2)


def to_base(c2: Any, s2: Any, f1: Any, f2: Any) -> tuple:
    """R(q2) f: a vector f in link 2's (the joystick's) frame in the base frame, from c2, s2; floats or arrays."""
    return c2 * f1 - s2 * f2, s2 * f1 + c2 * f2


def at(l1: float, l2: float, q1: float, q2: float, w1: float = 0.0, w2: float = 0.0) -> tuple:
    """from_trig at one configuration q (rad, floats) with rates w (rad/s): math's cos and sin."""
    return from_trig(l1, l2, math.cos(q1), math.sin(q1), math.cos(q2), math.sin(q2), w1, w2)


def rows(l1: float, l2: float, q: np.ndarray, qd: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """from_trig over rows of absolute angles q (N, 2), rad (and rates qd (N, 2), rad/s): numpy's cos and
    sin. Keys: "x" L(q) (N, 2), m; "J" (N, 2, 2), m/rad; with qd also "xdot" J q' and "jdot_qdot" (N, 2)."""
    q = np.asarray(q, dtype=float)
    w1, w2 = (0.0, 0.0) if qd is None else (np.asarray(qd, dtype=float)[..., 0], np.asarray(qd, dtype=float)[..., 1])
    x1, x2, j11, j12, j21, j22, xd1, xd2, jd1, jd2 = from_trig(
        l1, l2, np.cos(q[..., 0]), np.sin(q[..., 0]), np.cos(q[..., 1]), np.sin(q[..., 1]), w1, w2)
    out = {"x": np.column_stack([x1, x2]),
           "J": np.stack([np.stack([j11, j12], -1), np.stack([j21, j22], -1)], -2)}
    if qd is not None:
        out["xdot"] = np.column_stack([xd1, xd2])
        out["jdot_qdot"] = np.column_stack([jd1, jd2])
    return out


def to_base_rows(q2: np.ndarray, f: np.ndarray) -> np.ndarray:
    """to_base over rows: R(q2) f for q2 (N,), rad, and f (N, 2) in link 2's frame; (N, 2) in the base frame."""
    f = np.asarray(f, dtype=float)
    q2 = np.asarray(q2, dtype=float)
    return np.column_stack(to_base(np.cos(q2), np.sin(q2), f[..., 0], f[..., 1]))


def wrap_angle(d: float) -> float:
    """d wrapped to [-pi, pi), rad (the cycle's velocity rule uses the same wrap)."""
    return (d + math.pi) % _TWO_PI - math.pi


def inverse_kinematics(l1: float, l2: float, singular_sigma_m: float, x: Sequence[float],
                       elbow: float) -> tuple[tuple[float, float], bool]:
    """Joint angles (q1, q2), rad, with L(q) = x (m, floats) on the elbow branch sign(sin(q2 - q1)) =
    sign(elbow) (elbow >= 0: q2 > q1 side), and whether x was reachable.

    x out of reach, or so near the boundary that sigma_min(J) < singular_sigma_m (the band where the arm is
    singular): the nearest point of the same direction at sigma_min = singular_sigma_m is used instead and
    False is returned (the reference is then not reached exactly)."""
    x1, x2 = x
    eps = singular_sigma_m
    # sigma_min(J) = eps  <=>  (l1 l2 sin d)^2 = eps^2 (l1^2 + l2^2 - eps^2), d = q2 - q1 (as law.py's band)
    s_min = eps * math.sqrt(l1 * l1 + l2 * l2 - eps * eps) / (l1 * l2)
    c = (x1 * x1 + x2 * x2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)  # cos d
    c_max = math.sqrt(max(1.0 - s_min * s_min, 0.0))
    ok = -c_max <= c <= c_max
    if not ok:
        c = math.copysign(c_max, c)
    s = math.sqrt(max(1.0 - c * c, 0.0))
    if elbow < 0.0:
        s = -s
    d = math.atan2(s, c)
    q1 = math.atan2(x2, x1) - math.atan2(l2 * s, l1 + l2 * c)
    return (wrap_angle(q1), wrap_angle(q1 + d)), ok
