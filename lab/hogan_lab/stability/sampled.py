"""Sampled-data analysis of the 1-DOF contact problem along the barrier normal (pure: numpy/scipy).

The plant, along the barrier normal n (x into the barrier, m):

    arm:   m_a x_a'' = f_act(t) - F(t)                               m_a = 1 / (n^T Ma^-1 n), kg
    contact (tip pinned on the rigid barrier):  F = k_s x_a + b_s x_a'
    free, massless tip:                          F = 0
    free, tip of mass m_t on the joystick spring: m_t x_t'' = F,  F = k_s (x_a - x_t) + b_s (x_a' - x_t')

F is the joystick force (what the tip exerts on the environment, what the sensor reads).

The controller (eq. 23 along n, x0 = 0 in deviation coordinates, J' q' and C q' dropped: they are
quadratic in the rates and vanish in the linearisation about rest), with G = m_a / M - 1 (eq. 24-25):

    with force feedback:     u_k = (G + 1) (-K x_k - B v_k) - G F_k
    without force feedback:  u_k = (G + 1) (-K x_k - B v_k)
    v_k = (x_k - x_{k-1}) / T_v                                   (backward difference, T_v = 9 ms)

sampled at t_k = k T (T = 9 ms); u_k goes out at t_k + d (d = 9 ms: one cycle) and is held
(zero-order hold). Quantisation and saturation are left out (the linear part).

Why m_a = 1/(n^T Ma^-1 n), not n^T Ma n: with an isotropic target M and a frictionless barrier,
the contact force is along n and eq. 23 gives  x'' = M^-1 (K e - B x' - F_{k-1}) + Ma^-1 (F_{k-1} - F);
its n-component involves only n^T Ma^-1 n (the mobility along n), so the normal motion decouples
exactly from the tangential one with m_a = 1 / (n^T Ma^-1 n). n^T Ma n would be the mass seen
along n if the tangential motion were locked, which the frictionless barrier does not do.

The sampled loop is exact: the plant is discretised over [t_k, t_k+1) with the D/A switching
instant inside it (Van Loan's matrix exponential), the state augmented with x_{k-1} and the
delayed commands; stability is the spectral radius of the closed-loop matrix (< 1 stable).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Any, Callable, Mapping

import numpy as np
from scipy.linalg import expm

__all__ = [
    "OneDofLoop",
    "plant",
    "closed_loop",
    "eigenvalues",
    "spectral_radius",
    "simulate_direct",
    "iterate",
    "continuous_roots",
    "radius_grid",
    "predicted_label",
    "rig_loop_params",
]


def rig_loop_params(rig: Mapping[str, Any], ctrl: Mapping[str, Any]) -> dict[str, float]:
    """The rig's side of the loop from rig_sim and impedance_controller parameters (dotted
    names, SI): joystick stiffness k_s_npm and damping b_s_nspm, tip_mass_kg, sample period
    period_s, D/A delay delay_s, and the controller's velocity_period_s."""
    return {"k_s_npm": float(rig["joystick.stiffness_npm"]), "b_s_nspm": float(rig["joystick.damping_nspm"]),
            "tip_mass_kg": float(rig["joystick.tip_mass_kg"]), "period_s": float(rig["timing.cycle_s"]),
            "delay_s": float(rig["timing.delay_s"]), "velocity_period_s": float(ctrl["velocity_period_s"])}


@lru_cache(maxsize=1)
def _package_defaults() -> dict[str, float]:
    """rig_loop_params of the packages' default parameters (their config YAML: one source)."""
    from hogan_lab.running.pkgconfig import default_params

    return rig_loop_params(default_params("rig_sim"), default_params("impedance_controller"))


def _default(key: str) -> Callable[[], float]:
    return lambda: _package_defaults()[key]


def _pos(name: str, v: float, allow_zero: bool = False) -> float:
    if isinstance(v, bool):
        raise ValueError(f"{name}: expected a number, got {v!r}")
    f = float(v)
    if not math.isfinite(f) or f < 0.0 or (f == 0.0 and not allow_zero):
        raise ValueError(f"{name}: must be finite and {'>= 0' if allow_zero else '> 0'}, got {v!r}")
    return f


@dataclass(frozen=True)
class OneDofLoop:
    """The sampled 1-DOF loop along the barrier normal. SI units."""

    m_actual_kg: float            # arm end-point inertia along n, 1/(n^T Ma^-1 n), kg
    m_target_kg: float            # target inertia M, kg
    k_npm: float                  # target stiffness K, N/m
    b_nspm: float                 # target damping B, N s/m
    force_feedback: bool          # use the joystick force (G F term)
    contact: bool                 # True: tip pinned on the barrier; False: free motion
    # The rig's numbers default to the packages' defaults (rig_sim, impedance_controller YAML);
    # a run of another configuration passes rig_loop_params(its rig, its controller).
    k_s_npm: float = field(default_factory=_default("k_s_npm"))    # joystick stiffness, N/m
    b_s_nspm: float = field(default_factory=_default("b_s_nspm"))  # joystick damping, N s/m
    tip_mass_kg: float = 0.0      # free motion only: joystick tip mass, kg (0 = massless: F = 0)
    period_s: float = field(default_factory=_default("period_s"))  # sampling period T, s
    delay_s: float = field(default_factory=_default("delay_s"))    # sample-to-D/A delay d, s
    velocity_period_s: float = field(default_factory=_default("velocity_period_s"))  # T_v of the backward difference, s

    def __post_init__(self) -> None:
        _pos("m_actual_kg", self.m_actual_kg)
        _pos("m_target_kg", self.m_target_kg)
        _pos("k_npm", self.k_npm, True)
        _pos("b_nspm", self.b_nspm, True)
        _pos("k_s_npm", self.k_s_npm)
        _pos("b_s_nspm", self.b_s_nspm, True)
        _pos("tip_mass_kg", self.tip_mass_kg, True)
        _pos("period_s", self.period_s)
        _pos("delay_s", self.delay_s, True)
        _pos("velocity_period_s", self.velocity_period_s)
        if not isinstance(self.force_feedback, (bool, np.bool_)):
            raise ValueError(f"force_feedback: expected a bool, got {self.force_feedback!r}")
        if not isinstance(self.contact, (bool, np.bool_)):
            raise ValueError(f"contact: expected a bool, got {self.contact!r}")

    @property
    def ff_gain(self) -> float:
        """G = m_a / M - 1, dimensionless (eq. 24-25)."""
        return self.m_actual_kg / self.m_target_kg - 1.0


def plant(loop: OneDofLoop) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Continuous plant z' = A z + b u; x = cx z (arm position, m), F = cf z (joystick force, N).

    States: contact or massless free tip: (x_a, v_a); free with tip mass: (x_a, v_a, x_t, v_t).
    """
    ma, ks, bs = loop.m_actual_kg, loop.k_s_npm, loop.b_s_nspm
    if loop.contact:
        A = np.array([[0.0, 1.0], [-ks / ma, -bs / ma]])
        b = np.array([0.0, 1.0 / ma])
        cf = np.array([ks, bs])
    elif loop.tip_mass_kg == 0.0:
        A = np.array([[0.0, 1.0], [0.0, 0.0]])
        b = np.array([0.0, 1.0 / ma])
        cf = np.zeros(2)
    else:
        mt = loop.tip_mass_kg
        cf = np.array([ks, bs, -ks, -bs])
        A = np.zeros((4, 4))
        A[0, 1] = 1.0
        A[1] = -cf / ma
        A[2, 3] = 1.0
        A[3] = cf / mt
        b = np.array([0.0, 1.0 / ma, 0.0, 0.0])
    cx = np.zeros(A.shape[0])
    cx[0] = 1.0
    return A, b, cx, cf


def _zoh(A: np.ndarray, b: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """(e^{A h}, int_0^h e^{A s} ds b) by Van Loan's augmented exponential."""
    n = A.shape[0]
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n] = A
    aug[:n, n] = b
    E = expm(aug * h)
    return E[:n, :n], E[:n, n]


def _gains(loop: OneDofLoop, cx: np.ndarray, cf: np.ndarray) -> tuple[np.ndarray, float]:
    """u_k = g_z . z_k + g_prev x_{k-1} (the law's linear part)."""
    g1 = loop.ff_gain + 1.0
    tv = loop.velocity_period_s
    g_z = g1 * (-loop.k_npm * cx - loop.b_nspm / tv * cx)
    if loop.force_feedback:
        g_z = g_z - loop.ff_gain * cf
    g_prev = g1 * loop.b_nspm / tv
    return g_z, g_prev


def closed_loop(loop: OneDofLoop) -> tuple[np.ndarray, list[str]]:
    """The closed-loop matrix Acl of w_{k+1} = Acl w_k and the names of w's entries.

    w_k = (plant state at t_k, x_{k-1}, u_{k-1}, ..., u_{k-L}) with L the largest command lag
    needed: d = m T + d' (0 <= d' < T); over [t_k, t_k+1) the D/A holds u_{k-m-1} until t_k + d'
    and u_{k-m} after it.
    """
    A, b, cx, cf = plant(loop)
    n = A.shape[0]
    T, d = loop.period_s, loop.delay_s
    m = int(math.floor(d / T + 1e-12))
    dp = d - m * T
    if dp < 1e-12 * T:
        dp = 0.0
    Phi, _ = _zoh(A, b, T)
    # lag -> input matrix (column) over one period
    lags: dict[int, np.ndarray] = {}
    e_late, g_late = _zoh(A, b, T - dp)     # input from t_k + d' to t_k+1
    lags[m] = g_late
    if dp > 0.0:
        _, g_early = _zoh(A, b, dp)         # input from t_k to t_k + d', then free for T - d'
        lags[m + 1] = e_late @ g_early
    L = max(lags)
    size = n + 1 + L
    g_z, g_prev = _gains(loop, cx, cf)
    u_row = np.zeros(size)                  # u_k as a row on w_k
    u_row[:n] = g_z
    u_row[n] = g_prev
    Acl = np.zeros((size, size))
    Acl[:n, :n] = Phi
    for lag, gam in lags.items():
        if lag == 0:
            Acl[:n] += np.outer(gam, u_row)
        else:
            Acl[:n, n + lag] += gam
    Acl[n, :n] = cx                         # x_{k-1} of the next step is x_k
    if L >= 1:
        Acl[n + 1] = u_row                  # u_{k} becomes the newest stored command
        for j in range(2, L + 1):
            Acl[n + j, n + j - 1] = 1.0
    names = ((["x_a", "v_a"] if n == 2 else ["x_a", "v_a", "x_t", "v_t"]) + ["x_prev"]
             + [f"u_k-{j}" for j in range(1, L + 1)])
    return Acl, names


def eigenvalues(loop: OneDofLoop) -> np.ndarray:
    """Eigenvalues of the closed-loop matrix, sorted by decreasing modulus."""
    lam = np.linalg.eigvals(closed_loop(loop)[0])
    return lam[np.argsort(-np.abs(lam), kind="stable")]


def spectral_radius(loop: OneDofLoop) -> float:
    """max |eigenvalue| of the sampled loop (< 1: asymptotically stable)."""
    return float(np.max(np.abs(np.linalg.eigvals(closed_loop(loop)[0]))))


def iterate(loop: OneDofLoop, w0: np.ndarray, n_cycles: int) -> np.ndarray:
    """w_k for k = 0..n_cycles by the closed-loop matrix, (n_cycles + 1, size)."""
    Acl, _ = closed_loop(loop)
    out = np.empty((n_cycles + 1, Acl.shape[0]))
    out[0] = w0
    for k in range(n_cycles):
        out[k + 1] = Acl @ out[k]
    return out


def simulate_direct(loop: OneDofLoop, z0: np.ndarray, n_cycles: int, substeps: int = 360) -> np.ndarray:
    """Direct time simulation (RK4 on the ODE, the D/A switching on the sub-step grid), sampled x_k.

    Independent of `closed_loop`: the controller runs at each t_k on the sampled x and F with the
    backward difference (x_{-1} = x_0, so v_0 = 0) and its command is applied from t_k + d on.
    Commands before t = 0 are zero. Returns the sampled states z(t_k), (n_cycles + 1, n).
    """
    A, b, cx, cf = plant(loop)
    T = loop.period_s
    h = T / substeps
    delay_steps = loop.delay_s / h
    if abs(delay_steps - round(delay_steps)) > 1e-6:
        raise ValueError(f"substeps: delay_s={loop.delay_s} s is not on the sub-step grid of {h} s")
    ds = int(round(delay_steps))
    g1 = loop.ff_gain + 1.0
    z = np.array(z0, dtype=float)
    x_prev = float(cx @ z)
    cmds: dict[int, float] = {}   # sub-step index -> command that starts there
    u_now = 0.0
    out = [z.copy()]

    def f(zz: np.ndarray, u: float) -> np.ndarray:
        return A @ zz + b * u

    for k in range(n_cycles):
        x = float(cx @ z)
        v = (x - x_prev) / loop.velocity_period_s
        x_prev = x
        u = g1 * (-loop.k_npm * x - loop.b_nspm * v)
        if loop.force_feedback:
            u -= loop.ff_gain * float(cf @ z)
        cmds[k * substeps + ds] = u
        for i in range(substeps):
            idx = k * substeps + i
            if idx in cmds:
                u_now = cmds.pop(idx)
            k1 = f(z, u_now)
            k2 = f(z + 0.5 * h * k1, u_now)
            k3 = f(z + 0.5 * h * k2, u_now)
            k4 = f(z + h * k3, u_now)
            z = z + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(z.copy())
    return np.array(out)


def continuous_roots(loop: OneDofLoop) -> np.ndarray:
    """Roots s (1/s) of the continuous, undelayed loop (true velocity): the T -> 0, d = 0 limit.

    contact, force feedback:  M s^2 + (B + b_s) s + (K + k_s) = 0
    contact, none:            m_a s^2 + (m_a/M B + b_s) s + (m_a/M K + k_s) = 0
    free (massless tip):      M s^2 + B s + K = 0
    """
    ma, M = loop.m_actual_kg, loop.m_target_kg
    K, B, ks, bs = loop.k_npm, loop.b_nspm, loop.k_s_npm, loop.b_s_nspm
    if not loop.contact:
        if loop.tip_mass_kg != 0.0:
            raise ValueError("continuous_roots: free motion only with a massless tip (tip_mass_kg = 0)")
        return np.roots([M, B, K])
    if loop.force_feedback:
        return np.roots([M, B + bs, K + ks])
    return np.roots([ma, ma / M * B + bs, ma / M * K + ks])


def radius_grid(base: OneDofLoop, k_values: np.ndarray, b_values: np.ndarray) -> np.ndarray:
    """Spectral radius over a K x B grid (shape (len(b_values), len(k_values)))."""
    out = np.empty((len(b_values), len(k_values)))
    for i, bv in enumerate(b_values):
        for j, kv in enumerate(k_values):
            out[i, j] = spectral_radius(replace(base, k_npm=float(kv), b_nspm=float(bv)))
    return out


def predicted_label(m_actual_kg: float, m_target_kg: float, k_npm: float, b_nspm: float,
                    force_feedback: bool, tip_mass_kg: float | None = None, **kw: float) -> tuple[str, float, float]:
    """(label, free-motion radius, contact radius): 'divergent' if free motion is unstable,
    else 'chattering' if the pinned contact is unstable, else 'stable'. tip_mass_kg None: the
    joystick tip of rig_sim's defaults; **kw: OneDofLoop's rig fields (rig_loop_params)."""
    if tip_mass_kg is None:
        tip_mass_kg = _package_defaults()["tip_mass_kg"]
    free = OneDofLoop(m_actual_kg, m_target_kg, k_npm, b_nspm, force_feedback, False, tip_mass_kg=tip_mass_kg, **kw)
    cont = OneDofLoop(m_actual_kg, m_target_kg, k_npm, b_nspm, force_feedback, True, **kw)
    rf, rc = spectral_radius(free), spectral_radius(cont)
    label = "divergent" if rf >= 1.0 else ("chattering" if rc >= 1.0 else "stable")
    return label, rf, rc
