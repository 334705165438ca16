"""Sampled-data analysis of the 1-DOF contact problem along the barrier normal, per control law (pure: numpy/scipy).

The plant, along the barrier normal n (x into the barrier, m), with every linear element of the rig:

    arm:   m_a x_a'' = f_act(t) - b_f x_a' - F(t)                   m_a = 1 / (n^T Ma^-1 n), kg
           b_f = n^T J^-T D J^-1 n: the joints' viscous friction seen at the end point, N s/m
           (D = c [[2, -1], [-1, 2]] in absolute angles: motor 1 turns with q1, motor 2 with q2, the
           elbow with q2 - q1, each with c = arm.friction_viscous_nms)
    joystick: F = k_s (x_a - x_t) + b_s (x_a' - x_t')  (its spring and damper; F is what the sensor reads,
           the force the tip exerts on the environment)
    contact, rigid barrier (tip pinned, x_t = 0):   F = k_s x_a + b_s x_a'
    contact, barrier on a mount (k_e, b_e, moving mass m_e; the tip, m_t, moves with it, x_t = x_e):
           (m_e + m_t) x_e'' = F - k_e x_e - b_e x_e'
    free, massless tip:                           F = 0
    free, tip of mass m_t on the joystick spring: m_t x_t'' = F

The laws (impedance_controller.laws, names as its `law` parameter), along n, x0 = 0 in deviation
coordinates, J' q' and C q' dropped (quadratic in the rates, they vanish in the linearisation about rest),
v_k = (x_k - x_{k-1}) / T_v the backward difference (T_v = 9 ms):

    eq23:        u_k = (G + 1) (-K x_k - B v_k) - G F_k      (G = m_a / M - 1, eq. 24-25; no G F_k without
                                                              force feedback)
    jt_pd:       u_k = -K x_k - B v_k                        (J^T [K e - B J q'] along n; M unused)
    admittance:  v_c <- v_c + T_v (-F_k - B v_c - K x_c) / M,  x_c <- x_c + T_v v_c   (F_k = 0 without force
                 feedback; semi-implicit Euler once per sample, started at x_c = x_0, v_c = 0), then the joint
                 PD  tau = Kp (q_c - q) - Kd q'  with q_c = IK(x_c), which along n about the contact
                 configuration is  u_k = k_p (x_c - x_k) - k_d v_k,
                 k_p = n^T J^-T Kp J^-1 n (N/m), k_d = n^T J^-T Kd J^-1 n (N s/m)

sampled at t_k = k T (T = 9 ms); u_k goes out at t_k + d (d = 9 ms: one cycle) and is held
(zero-order hold). Quantisation, saturation and Coulomb friction are left out (the linear part).

Why m_a = 1/(n^T Ma^-1 n), not n^T Ma n: with an isotropic target M and a frictionless barrier,
the contact force is along n and eq. 23 gives  x'' = M^-1 (K e - B x' - F_{k-1}) + Ma^-1 (F_{k-1} - F);
its n-component involves only n^T Ma^-1 n (the mobility along n), so the normal motion decouples
exactly from the tangential one with m_a = 1 / (n^T Ma^-1 n). n^T Ma n would be the mass seen
along n if the tangential motion were locked, which the frictionless barrier does not do. For jt_pd
and admittance (no inertia shaping) the decoupling is not exact: the arm's mobility couples n and the
tangent through n^T Ma^-1 t; the 1-DOF model keeps the mobility along n and the projections above.

The sampled loop is exact: the plant is discretised over [t_k, t_k+1) with the D/A switching
instant inside it (Van Loan's matrix exponential), the state augmented with x_{k-1}, the law's own
state and the delayed commands; stability is the spectral radius of the closed-loop matrix (< 1 stable).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from impedance_controller import kinematics, laws as _laws
from scipy.linalg import expm
from rig_sim.mechanism import inverse_kinematics

from hogan_lab.base.nodeparams import default_params

__all__ = [
    "LAWS",
    "OneDofLoop",
    "plant",
    "closed_loop",
    "eigenvalues",
    "spectral_radius",
    "simulate_direct",
    "iterate",
    "initial_state",
    "continuous_roots",
    "radius_grid",
    "predicted_label",
    "rig_loop_params",
    "joint_friction_matrix",
    "normal_projection",
    "contact_configuration",
    "principal_free_loops",
    "contact_point_loops",
]

# the controller's law names (its registry); each has its case in _controller, _DirectLaw and continuous_matrix,
# where the admittance is the last (a law added to the registry needs its own case there)
LAWS = tuple(_laws.LAWS)
# A spectral radius within this of 1 is marginal, not unstable: e.g. the admittance law's reference with B = 0
# and no force feedback, an undamped oscillator integrated by semi-implicit Euler (area-preserving), has
# |z| = 1 exactly; computed, 1 +- 1e-16. It neither grows nor decays, so predicted_label does not call it
# unstable.
MARGINAL_TOL = 1e-9


def joint_friction_matrix(c_nms: float) -> np.ndarray:
    """The rig's viscous joint friction in absolute angles, N m s/rad: c at motor 1 (q1'), motor 2 (q2')
    and the elbow (q2' - q1'), so the dissipation c (q1'^2 + q2'^2 + (q2' - q1')^2) = q'^T D q'."""
    return float(c_nms) * np.array([[2.0, -1.0], [-1.0, 2.0]])


def normal_projection(l1_m: float, l2_m: float, q: Sequence[float], joint_matrix: np.ndarray,
                      normal: Sequence[float]) -> float:
    """n^T J^-T X J^-1 n: a joint-space stiffness or damping X (N m/rad, N m s/rad) seen at the end
    point along the unit normal n (N/m, N s/m), at the absolute angles q."""
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    J = np.array(kinematics.at(l1_m, l2_m, float(q[0]), float(q[1]))[2:6]).reshape(2, 2)
    w = np.linalg.solve(J, n)  # J^-1 n
    return float(w @ np.asarray(joint_matrix, dtype=float) @ w)


def contact_configuration(rig: Mapping[str, Any]) -> tuple[tuple[float, float], tuple[float, float]]:
    """(q, rad; n, unit, into the barrier) at the reference contact point of the rig parameters `rig`
    (dotted names): the point of the barrier line nearest the shoulder, (p . n_out) n_out, as
    hogan_lab.stability.inprocess.reference_normal_inertia, on the elbow branch q2 > q1."""
    p = np.asarray(rig["barrier.point_m"], dtype=float)
    n_out = np.asarray(rig["barrier.normal"], dtype=float)
    n_out = n_out / np.linalg.norm(n_out)
    foot = float(p @ n_out) * n_out
    q = inverse_kinematics(float(rig["arm.l1_m"]), float(rig["arm.l2_m"]), (float(foot[0]), float(foot[1])))
    return (float(q[0]), float(q[1])), (float(-n_out[0]), float(-n_out[1]))


def rig_loop_params(rig: Mapping[str, Any], ctrl: Mapping[str, Any]) -> dict[str, float]:
    """The rig's side of the loop from rig_sim and impedance_controller parameters (dotted
    names, SI): joystick stiffness k_s_npm and damping b_s_nspm, tip_mass_kg, sample period
    period_s, D/A delay delay_s, the controller's velocity_period_s; at the reference contact
    configuration (contact_configuration): the joints' viscous friction along n, friction_nspm, and the
    admittance law's joint PD along n, kp_n_npm and kd_n_nspm (0 if ctrl has no admittance gains);
    the barrier mount env_k_npm, env_b_nspm, env_mass_kg (all 0 when the barrier is rigid)."""
    l1, l2 = float(rig["arm.l1_m"]), float(rig["arm.l2_m"])
    q, n = contact_configuration(rig)
    out = {"k_s_npm": float(rig["joystick.stiffness_npm"]), "b_s_nspm": float(rig["joystick.damping_nspm"]),
           "tip_mass_kg": float(rig["joystick.tip_mass_kg"]), "period_s": float(rig["timing.cycle_s"]),
           "delay_s": float(rig["timing.delay_s"]), "velocity_period_s": float(ctrl["velocity_period_s"]),
           "friction_nspm": normal_projection(l1, l2, q, joint_friction_matrix(rig["arm.friction_viscous_nms"]), n),
           "kp_n_npm": 0.0, "kd_n_nspm": 0.0, "env_k_npm": 0.0, "env_b_nspm": 0.0, "env_mass_kg": 0.0}
    if "admittance.kp_nm_per_rad" in ctrl:
        out["kp_n_npm"] = normal_projection(l1, l2, q, np.diag(np.asarray(ctrl["admittance.kp_nm_per_rad"], float)), n)
        out["kd_n_nspm"] = normal_projection(l1, l2, q, np.diag(np.asarray(ctrl["admittance.kd_nms_per_rad"], float)),
                                             n)
    if float(rig.get("barrier.mount_stiffness_npm", 0.0)) > 0.0:
        out.update(env_k_npm=float(rig["barrier.mount_stiffness_npm"]),
                   env_b_nspm=float(rig["barrier.mount_damping_nspm"]), env_mass_kg=float(rig["barrier.mount_mass_kg"]))
    return out


def principal_free_loops(rig: Mapping[str, Any], endpoint_inertia: np.ndarray) -> list[dict[str, float]]:
    """Free-motion loops along the two eigenvectors of the arm's end-point inertia Ma (kg, 2x2, at the
    reference contact configuration): OneDofLoop overrides {m_actual_kg, friction_nspm} for each.

    For jt_pd (isotropic K and B, no inertia shaping) free motion Ma x'' + B x' + K x = 0 decouples exactly
    along these directions, so its free-motion limit is set by the lighter one (0.29 kg here, against
    m_n = 0.41 kg along the normal); eq. 23 shapes the inertia to M in every direction, so its normal
    loop is the whole story."""
    l1, l2 = float(rig["arm.l1_m"]), float(rig["arm.l2_m"])
    q, _ = contact_configuration(rig)
    ma = np.asarray(endpoint_inertia, dtype=float)
    w, V = np.linalg.eigh(0.5 * (ma + ma.T))
    D = joint_friction_matrix(rig["arm.friction_viscous_nms"])
    return [{"m_actual_kg": float(w[i]), "friction_nspm": normal_projection(l1, l2, q, D, V[:, i])} for i in range(2)]


def contact_point_loops(rig: Mapping[str, Any], ctrl: Mapping[str, Any], points_m: Sequence[Sequence[float]],
                        endpoint_inertia: Callable[[np.ndarray], np.ndarray]) -> list[dict[str, float]]:
    """Contact loops at other points of the barrier face (tip centre positions on it, base frame, m):
    OneDofLoop overrides {m_actual_kg, friction_nspm, kp_n_npm, kd_n_nspm} at the arm's configuration there
    (elbow q2 > q1); endpoint_inertia(q) is the arm's end-point inertia Ma (kg, 2x2) at absolute angles q.

    The inertia along n changes along the face (0.35-0.52 kg over the circle's chord against 0.41 kg at the
    reference point), and with it eq. 23's G = m_a / M - 1 (the controller's model follows the arm) and the
    projections of the joints' friction and of the admittance law's PD: a contact loop unstable at any point
    the task presses on can start an oscillation there, which is what the contact radius must see."""
    l1, l2 = float(rig["arm.l1_m"]), float(rig["arm.l2_m"])
    _, n = contact_configuration(rig)
    nv = np.asarray(n, dtype=float)
    D = joint_friction_matrix(rig["arm.friction_viscous_nms"])
    pd = None
    if "admittance.kp_nm_per_rad" in ctrl:
        pd = (np.diag(np.asarray(ctrl["admittance.kp_nm_per_rad"], float)),
              np.diag(np.asarray(ctrl["admittance.kd_nms_per_rad"], float)))
    out = []
    for p in points_m:
        q = inverse_kinematics(l1, l2, (float(p[0]), float(p[1])))
        ma = np.asarray(endpoint_inertia(np.asarray(q, dtype=float)), dtype=float)
        d = {"m_actual_kg": float(1.0 / (nv @ np.linalg.solve(ma, nv))),
             "friction_nspm": normal_projection(l1, l2, q, D, n)}
        if pd is not None:
            d["kp_n_npm"] = normal_projection(l1, l2, q, pd[0], n)
            d["kd_n_nspm"] = normal_projection(l1, l2, q, pd[1], n)
        out.append(d)
    return out


@lru_cache(maxsize=1)
def _package_defaults() -> dict[str, float]:
    """rig_loop_params of the packages' default parameters (their config YAML: one source)."""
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
    """The sampled 1-DOF loop along the barrier normal, for one law. SI units."""

    m_actual_kg: float            # arm end-point inertia along n, 1/(n^T Ma^-1 n), kg
    m_target_kg: float            # target inertia M, kg (eq23: shapes the inertia; admittance: the reference's;
                                  # jt_pd: unused)
    k_npm: float                  # target stiffness K, N/m
    b_nspm: float                 # target damping B, N s/m
    force_feedback: bool          # use the joystick force (eq23: the G F term; admittance: F drives the reference;
                                  # jt_pd: never)
    contact: bool                 # True: tip on the barrier (pinned, or riding the mounted barrier); False: free
    # The rig's numbers default to the packages' defaults (rig_sim, impedance_controller YAML);
    # a run of another configuration passes rig_loop_params(its rig, its controller).
    k_s_npm: float = field(default_factory=_default("k_s_npm"))    # joystick stiffness, N/m
    b_s_nspm: float = field(default_factory=_default("b_s_nspm"))  # joystick damping, N s/m
    tip_mass_kg: float = 0.0      # joystick tip mass, kg: free motion (0 = massless: F = 0) and, in contact with
                                  # a mounted barrier, added to its mass; no effect on the pinned rigid contact
    period_s: float = field(default_factory=_default("period_s"))  # sampling period T, s
    delay_s: float = field(default_factory=_default("delay_s"))    # sample-to-D/A delay d, s
    velocity_period_s: float = field(default_factory=_default("velocity_period_s"))  # T_v of the backward
                                  # difference (and the admittance's integration step), s
    law: str = "eq23"             # one of LAWS
    friction_nspm: float = field(default_factory=_default("friction_nspm"))  # joint viscous friction along n, N s/m
    kp_n_npm: float = field(default_factory=_default("kp_n_npm"))    # admittance: joint PD stiffness along n, N/m
    kd_n_nspm: float = field(default_factory=_default("kd_n_nspm"))  # admittance: joint PD damping along n, N s/m
    env_k_npm: float = 0.0        # barrier mount stiffness, N/m (0 = rigid)
    env_b_nspm: float = 0.0       # barrier mount damping, N s/m (mounted only)
    env_mass_kg: float = 0.0      # barrier's moving mass, kg (mounted only; the tip's is added)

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
        for name in ("friction_nspm", "kp_n_npm", "kd_n_nspm", "env_k_npm", "env_b_nspm", "env_mass_kg"):
            _pos(name, getattr(self, name), True)
        if not isinstance(self.force_feedback, (bool, np.bool_)):
            raise ValueError(f"force_feedback: expected a bool, got {self.force_feedback!r}")
        if not isinstance(self.contact, (bool, np.bool_)):
            raise ValueError(f"contact: expected a bool, got {self.contact!r}")
        if self.law not in LAWS:
            raise ValueError(f"law: must be one of {LAWS}, got {self.law!r}")
        if self.law == "admittance" and self.kp_n_npm <= 0.0:
            raise ValueError(f"kp_n_npm: the admittance law's joint PD stiffness along n must be > 0 N/m, "
                             f"got {self.kp_n_npm!r}")
        if self.env_k_npm > 0.0 and self.env_mass_kg + self.tip_mass_kg <= 0.0:
            raise ValueError("env_mass_kg: a mounted barrier (env_k_npm > 0) needs a moving mass > 0 kg "
                             "(env_mass_kg + tip_mass_kg)")

    @property
    def ff_gain(self) -> float:
        """G = m_a / M - 1, dimensionless (eq. 24-25; the eq23 law's)."""
        return self.m_actual_kg / self.m_target_kg - 1.0

    @property
    def mounted(self) -> bool:
        """The barrier rides on a spring (env_k_npm > 0)."""
        return self.env_k_npm > 0.0


def plant(loop: OneDofLoop) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Continuous plant z' = A z + b u; x = cx z (arm position, m), F = cf z (joystick force, N).

    States: rigid contact or massless free tip: (x_a, v_a); free with tip mass: (x_a, v_a, x_t, v_t);
    contact with a mounted barrier: (x_a, v_a, x_e, v_e) (the tip rides the barrier).
    """
    ma, ks, bs, bf = loop.m_actual_kg, loop.k_s_npm, loop.b_s_nspm, loop.friction_nspm
    if loop.contact and not loop.mounted:
        A = np.array([[0.0, 1.0], [-ks / ma, -(bs + bf) / ma]])
        b = np.array([0.0, 1.0 / ma])
        cf = np.array([ks, bs])
    elif not loop.contact and loop.tip_mass_kg == 0.0:
        A = np.array([[0.0, 1.0], [0.0, -bf / ma]])
        b = np.array([0.0, 1.0 / ma])
        cf = np.zeros(2)
    else:
        # two masses on the joystick spring: the tip alone (free), or the tip on the mounted barrier
        m2 = loop.tip_mass_kg + (loop.env_mass_kg if loop.contact else 0.0)
        k2, b2 = (loop.env_k_npm, loop.env_b_nspm) if loop.contact else (0.0, 0.0)
        cf = np.array([ks, bs, -ks, -bs])
        A = np.zeros((4, 4))
        A[0, 1] = 1.0
        A[1] = -cf / ma
        A[1, 1] -= bf / ma
        A[2, 3] = 1.0
        A[3] = cf / m2
        A[3, 2] -= k2 / m2
        A[3, 3] -= b2 / m2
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


def _controller(loop: OneDofLoop) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The law's linear part on y_k = (x_k, x_{k-1}, F_k): its state updates first, then the command:

        c_k = Ac c_{k-1} + Bc y_k,   u_k = Cu c_k + Du y_k

    (eq23, jt_pd: no state; admittance: c = (x_c, v_c) after the sample's integration step).
    """
    tv, K, B, M = loop.velocity_period_s, loop.k_npm, loop.b_nspm, loop.m_target_kg
    if loop.law == "eq23":
        g1 = loop.ff_gain + 1.0
        g_f = -loop.ff_gain if loop.force_feedback else 0.0
        Du = np.array([g1 * (-K - B / tv), g1 * B / tv, g_f])
        return np.zeros((0, 0)), np.zeros((0, 3)), np.zeros(0), Du
    if loop.law == "jt_pd":
        return np.zeros((0, 0)), np.zeros((0, 3)), np.zeros(0), np.array([-K - B / tv, B / tv, 0.0])
    # admittance: v' = v + tv (-F - B v - K x_c)/M; x_c' = x_c + tv v'
    f = 1.0 if loop.force_feedback else 0.0
    av = np.array([-tv * K / M, 1.0 - tv * B / M])           # v' on (x_c, v)
    bv = np.array([0.0, 0.0, -f * tv / M])                     # v' on y
    Ac = np.array([np.array([1.0, 0.0]) + tv * av, av])
    Bc = np.array([tv * bv, bv])
    kp, kd = loop.kp_n_npm, loop.kd_n_nspm
    Cu = np.array([kp, 0.0])
    Du = np.array([-kp - kd / tv, kd / tv, 0.0])
    return Ac, Bc, Cu, Du


def _controller_names(loop: OneDofLoop) -> list[str]:
    return ["x_c", "v_c"] if loop.law == "admittance" else []


_PLANT_FIELDS = ("m_actual_kg", "contact", "k_s_npm", "b_s_nspm", "tip_mass_kg", "period_s", "delay_s",
                 "friction_nspm", "env_k_npm", "env_b_nspm", "env_mass_kg")


def _plant_key(loop: OneDofLoop) -> tuple:
    return tuple(getattr(loop, f) for f in _PLANT_FIELDS)


@lru_cache(maxsize=256)
def _discrete_plant(key: tuple) -> tuple[np.ndarray, dict[int, np.ndarray], np.ndarray, np.ndarray]:
    """(Phi = e^{A T}, {command lag: its input column over one period}, cx, cf) of the plant fields `key`:
    the law's gains do not enter, so a K x B grid discretises the plant once."""
    # any law will do: plant() reads only the plant's fields (the admittance's kp is set to pass its check)
    loop = OneDofLoop(**dict(zip(_PLANT_FIELDS, key)), m_target_kg=1.0, k_npm=0.0, b_nspm=0.0, force_feedback=False)
    A, b, cx, cf = plant(loop)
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
    for a in (Phi, cx, cf, *lags.values()):
        a.setflags(write=False)  # cached: shared by every loop of the same plant
    return Phi, lags, cx, cf


def closed_loop(loop: OneDofLoop) -> tuple[np.ndarray, list[str]]:
    """The closed-loop matrix Acl of w_{k+1} = Acl w_k and the names of w's entries.

    w_k = (plant state at t_k, x_{k-1}, the law's state before sample k, u_{k-1}, ..., u_{k-L}) with L the
    largest command lag needed: d = m T + d' (0 <= d' < T); over [t_k, t_k+1) the D/A holds u_{k-m-1}
    until t_k + d' and u_{k-m} after it.
    """
    Phi, lags, cx, cf = _discrete_plant(_plant_key(loop))
    n = Phi.shape[0]
    L = max(lags)
    Ac, Bc, Cu, Du = _controller(loop)
    nc = Ac.shape[0]
    size = n + 1 + nc + L
    c0, u0 = n + 1, n + 1 + nc              # first index of the law's state, of the stored commands
    Y = np.zeros((3, size))                 # y_k = Y w_k
    Y[0, :n] = cx
    Y[1, n] = 1.0
    Y[2, :n] = cf
    C = np.zeros((nc, size))                # c_k (after the update) as rows on w_k
    if nc:
        C[:, c0:u0] = Ac
        C += Bc @ Y
    u_row = Du @ Y + (Cu @ C if nc else 0.0)  # u_k as a row on w_k
    Acl = np.zeros((size, size))
    Acl[:n, :n] = Phi
    for lag, gam in lags.items():
        if lag == 0:
            Acl[:n] += np.outer(gam, u_row)
        else:
            Acl[:n, u0 + lag - 1] += gam
    Acl[n, :n] = cx                         # x_{k-1} of the next step is x_k
    if nc:
        Acl[c0:u0] = C
    if L >= 1:
        Acl[u0] = u_row                     # u_{k} becomes the newest stored command
        for j in range(1, L):
            Acl[u0 + j, u0 + j - 1] = 1.0
    names = (["x_a", "v_a"] + ([] if n == 2 else (["x_e", "v_e"] if loop.contact else ["x_t", "v_t"]))
             + ["x_prev"] + _controller_names(loop) + [f"u_k-{j}" for j in range(1, L + 1)])
    return Acl, names


def initial_state(loop: OneDofLoop, z0: Sequence[float]) -> np.ndarray:
    """w_0 for a start at rest-history z0: x_{-1} = x_0 (v_0 = 0), the law's state as at its first sample
    (admittance: x_c = x_0, v_c = 0), no command before t = 0 (what simulate_direct does)."""
    Acl, names = closed_loop(loop)
    w = np.zeros(Acl.shape[0])
    z = np.asarray(z0, dtype=float)
    w[:z.size] = z
    w[names.index("x_prev")] = z[0]
    if "x_c" in names:
        w[names.index("x_c")] = z[0]
    return w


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


class _DirectLaw:
    """The law as the controller runs it, in plain scalars (independent of _controller's matrices)."""

    def __init__(self, loop: OneDofLoop) -> None:
        self.loop = loop
        self.xc: float | None = None
        self.vc = 0.0

    def __call__(self, x: float, v: float, f: float) -> float:
        lp = self.loop
        K, B = lp.k_npm, lp.b_nspm
        if lp.law == "eq23":
            g = lp.ff_gain
            return (g + 1.0) * (-K * x - B * v) - (g * f if lp.force_feedback else 0.0)
        if lp.law == "jt_pd":
            return -K * x - B * v
        if self.xc is None:
            self.xc, self.vc = x, 0.0
        fu = f if lp.force_feedback else 0.0
        T = lp.velocity_period_s
        self.vc += T * (-fu - B * self.vc - K * self.xc) / lp.m_target_kg
        self.xc += T * self.vc
        return lp.kp_n_npm * (self.xc - x) - lp.kd_n_nspm * v


def simulate_direct(loop: OneDofLoop, z0: np.ndarray, n_cycles: int, substeps: int = 360) -> np.ndarray:
    """Direct time simulation (RK4 on the ODE, the D/A switching on the sub-step grid), sampled z.

    Independent of `closed_loop`: the law runs at each t_k on the sampled x and F with the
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
    law = _DirectLaw(loop)
    z = np.array(z0, dtype=float)
    x_prev = float(cx @ z)
    cmds: dict[int, float] = {}   # sub-step index -> command that starts there
    u_now = 0.0
    out = [z.copy()]

    # One classical RK4 step of z' = A z + b u with u held is, for this linear system, exactly the map
    # z <- P z + q u with P, q the degree-4 Taylor polynomials below (RK4's own truncation, not e^{A h}):
    # the same integrator as writing out k1..k4, one matrix product per step instead of four.
    n = A.shape[0]
    hA = h * A
    hA2 = hA @ hA
    hA3 = hA2 @ hA
    P = np.eye(n) + hA + hA2 / 2.0 + hA3 / 6.0 + hA3 @ hA / 24.0
    q = h * (np.eye(n) + hA / 2.0 + hA2 / 6.0 + hA3 / 24.0) @ b

    for k in range(n_cycles):
        x = float(cx @ z)
        v = (x - x_prev) / loop.velocity_period_s
        x_prev = x
        cmds[k * substeps + ds] = law(x, v, float(cf @ z))
        for i in range(substeps):
            idx = k * substeps + i
            if idx in cmds:
                u_now = cmds.pop(idx)
            z = P @ z + q * u_now
        out.append(z.copy())
    return np.array(out)


def continuous_matrix(loop: OneDofLoop) -> np.ndarray:
    """The continuous, undelayed loop (true velocity, the admittance's reference integrated exactly)
    as one matrix on (plant state, law state): the T -> 0, d = 0 limit of the sampled loop."""
    A, b, cx, cf = plant(loop)
    n = A.shape[0]
    cv = np.zeros(n)
    cv[1] = 1.0                                 # v_a
    K, B, M = loop.k_npm, loop.b_nspm, loop.m_target_kg
    if loop.law == "eq23":
        g = loop.ff_gain
        u = (g + 1.0) * (-K * cx - B * cv) - (g * cf if loop.force_feedback else 0.0)
        return A + np.outer(b, u)
    if loop.law == "jt_pd":
        return A + np.outer(b, -K * cx - B * cv)
    f = 1.0 if loop.force_feedback else 0.0     # admittance: states (z, x_c, v_c)
    Af = np.zeros((n + 2, n + 2))
    Af[:n, :n] = A + np.outer(b, -loop.kp_n_npm * cx - loop.kd_n_nspm * cv)
    Af[:n, n] = b * loop.kp_n_npm
    Af[n, n + 1] = 1.0
    Af[n + 1, :n] = -f * cf / M
    Af[n + 1, n] = -K / M
    Af[n + 1, n + 1] = -B / M
    return Af


def continuous_roots(loop: OneDofLoop) -> np.ndarray:
    """Roots s (1/s) of the continuous, undelayed loop (true velocity): the T -> 0, d = 0 limit.

    Rigid barrier (b_f the friction along n; tests/test_sampled.py checks these against the matrix):
      eq23, contact, force feedback:  M s^2 + (B + b_s + M b_f / m_a) s + (K + k_s) = 0
      eq23, contact, none:            m_a s^2 + (m_a/M B + b_f + b_s) s + (m_a/M K + k_s) = 0
      eq23, free (massless tip):      M s^2 + (B + M b_f / m_a) s + K = 0
      jt_pd, contact:                 m_a s^2 + (B + b_f + b_s) s + (K + k_s) = 0
      admittance, contact, ff:        [m_a s^2 + (k_d + b_f + b_s) s + k_p + k_s] (M s^2 + B s + K) + k_p (b_s s + k_s)
    Free motion with a tip mass has no closed form here: ValueError.
    """
    if not loop.contact and loop.tip_mass_kg != 0.0:
        raise ValueError("continuous_roots: free motion only with a massless tip (tip_mass_kg = 0)")
    return np.linalg.eigvals(continuous_matrix(loop))


def radius_grid(base: OneDofLoop, k_values: np.ndarray, b_values: np.ndarray) -> np.ndarray:
    """Spectral radius over a K x B grid (shape (len(b_values), len(k_values)))."""
    out = np.empty((len(b_values), len(k_values)))
    for i, bv in enumerate(b_values):
        for j, kv in enumerate(k_values):
            out[i, j] = spectral_radius(replace(base, k_npm=float(kv), b_nspm=float(bv)))
    return out


def predicted_label(m_actual_kg: float, m_target_kg: float, k_npm: float, b_nspm: float,
                    force_feedback: bool, tip_mass_kg: float | None = None,
                    free_alternatives: Sequence[Mapping[str, float]] = (),
                    contact_alternatives: Sequence[Mapping[str, float]] = (), **kw: Any) -> tuple[str, float, float]:
    """(label, free-motion radius, contact radius): 'divergent' if free motion is unstable (radius above
    1 + MARGINAL_TOL), else 'chattering' if the contact is unstable, else 'stable'. tip_mass_kg None: the
    joystick tip of rig_sim's defaults; free_alternatives: more free-motion loops (OneDofLoop overrides,
    e.g. principal_free_loops), the free radius is the largest; contact_alternatives: more contact loops
    (e.g. contact_point_loops), the contact radius is the largest; **kw: OneDofLoop's other fields (law,
    rig_loop_params)."""
    if tip_mass_kg is None:
        tip_mass_kg = _package_defaults()["tip_mass_kg"]
    free = OneDofLoop(m_actual_kg, m_target_kg, k_npm, b_nspm, force_feedback, False, tip_mass_kg=tip_mass_kg, **kw)
    cont = OneDofLoop(m_actual_kg, m_target_kg, k_npm, b_nspm, force_feedback, True, tip_mass_kg=tip_mass_kg, **kw)
    rf, rc = spectral_radius(free), spectral_radius(cont)
    for alt in free_alternatives:
        rf = max(rf, spectral_radius(replace(free, **alt)))
    for alt in contact_alternatives:
        rc = max(rc, spectral_radius(replace(cont, **alt)))
    unstable = 1.0 + MARGINAL_TOL
    label = "divergent" if rf > unstable else ("chattering" if rc > unstable else "stable")
    return label, rf, rc
