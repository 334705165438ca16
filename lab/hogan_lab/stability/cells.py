"""The sweep's cells: the grid over K, B, M / m_n, force feedback, task, environment, law and --axis
values, each cell's validated set-up, its cache key, and its run on the embedded path into a table row.

M is set as a ratio to m_n = 1 / (n^T Ma^-1 n), the arm's end-point inertia along the barrier
normal at the contact configuration (0, 0.40) m (hogan_lab.stability.inprocess.reference_normal_inertia).
"""
from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass
from functools import lru_cache
from typing import Any, Sequence

import numpy as np

from impedance_controller.laws import DEFAULT_LAW, LAWS, law_fingerprint, resolve_law

from hogan_lab.analysis.ideal import Barrier
from hogan_lab.stability import axes as axes_mod
from hogan_lab.stability.criterion import classify
from hogan_lab.stability.inprocess import (ProbeProfile, configs, defaults_stamp, reference_normal_inertia,
                                           run_embedded)
from hogan_lab.stability.sampled import (contact_configuration, contact_point_loops, predicted_label,
                                         principal_free_loops, rig_loop_params)

# Bump when the criterion, the tasks, the runner or the analysis change what a cell's result means (a cached
# row carries its prediction: a cache from before an analysis change would keep the old one).
CRITERION_VERSION = "stability-2"
TASKS = ("circle", "probe")
DEFAULT_K = (10.0, 20.0, 40.0, 65.67, 100.0, 200.0, 400.0, 1000.0, 2500.0)   # N/m
DEFAULT_B = (0.0, 1.0, 3.0, 10.0, 30.0, 100.0)                               # N s/m
DEFAULT_RATIO = (0.25, 0.5, 1.0, 2.0, 4.0)                                   # M / m_n
SMALL_K = (65.67, 1000.0)
SMALL_B = (3.0,)
SMALL_RATIO = (0.5, 2.0)
DURATION_S = 5.0
# Points of the face, besides the reference one, where the analysis checks the contact loop: spread evenly
# over the stretch the task presses on (the circle's chord, the probe's slide); the extremes are where m_n
# is smallest and largest.
CONTACT_POINTS = 5

# The control laws (impedance_controller.laws), in table order; eq23 is the paper's and the default.
# jt_pd has neither a target inertia nor force feedback: grid() gives it M = m_n (ratio 1, the arm's own
# inertia, which is what it realises) and force feedback off only, not copies of one run.
LAW_ORDER = tuple(LAWS)
NO_INERTIA_SHAPING = ("jt_pd",)

TABLE_COLUMNS = (
    "law", "task", "force_feedback", "env_k_npm", "k_npm", "b_nspm", "m_ratio", "m_kg", "m_n_kg", "ff_gain",
    "label", "reasons", "predicted", "agree", "rho_free", "rho_contact",
    "osc_free_rms_m", "losses_sustained", "n_contact_episodes", "force_osc_ratio",
    "force_peak_hz", "force_peak_share", "sustained_mean_force_N", "joystick_clipped_fraction",
    "torque_clipped_fraction", "max_depth_m", "ideal_touch_s", "n_samples", "error", "key",
)



@dataclass(frozen=True)
class Cell:
    """One sweep cell (SI units)."""

    task: str               # 'circle' | 'probe'
    force_feedback: bool    # joystick force fed back in eq. 23
    k_npm: float            # target stiffness K (isotropic), N/m
    b_nspm: float           # target damping B (isotropic), N s/m
    m_ratio: float          # M / m_n, dimensionless
    duration_s: float = DURATION_S  # simulated run length, s
    env_k_npm: float = 0.0  # environment: the barrier's mount stiffness along n, N/m; 0 (or inf) = rigid
    law: str = DEFAULT_LAW  # the controller's law: a built-in name, an entry point or package.module:Class
    # the cell's value of each --axis (stability.axes): ((name, value), ...), in the axes' order
    axes: tuple[tuple[str, Any], ...] = ()
    law_params: str = ""  # a plugin law's own parameters, JSON text ("" = none; the built-in laws take none)

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ValueError(f"task: must be one of {TASKS}, got {self.task!r}")
        if self.law not in LAWS:
            resolve_law(self.law)  # DomainError (a ValueError) naming what is wrong with the plugin
        elif self.law_params:
            raise ValueError(f"law_params: the built-in law {self.law!r} takes none")
        if not isinstance(self.axes, tuple) or not all(isinstance(a, tuple) and len(a) == 2 for a in self.axes):
            raise ValueError(f"axes: expected ((name, value), ...), got {self.axes!r}")
        if not isinstance(self.force_feedback, bool):
            raise ValueError(f"force_feedback: expected a bool, got {self.force_feedback!r}")
        for name, lo_open in (("k_npm", False), ("b_nspm", False), ("m_ratio", True), ("duration_s", True)):
            v = getattr(self, name)
            if isinstance(v, bool) or not math.isfinite(float(v)) or float(v) < 0 or (lo_open and float(v) == 0):
                raise ValueError(f"{name}: must be finite and {'> 0' if lo_open else '>= 0'}, got {v!r}")
            object.__setattr__(self, name, float(v))
        e = self.env_k_npm
        if isinstance(e, bool) or math.isnan(float(e)) or float(e) < 0:
            raise ValueError(f"env_k_npm: must be >= 0 N/m (0 or inf = rigid), got {e!r}")
        object.__setattr__(self, "env_k_npm", 0.0 if math.isinf(float(e)) else float(e))

    @property
    def rigid(self) -> bool:
        """The barrier is rigid (static), as in the paper."""
        return self.env_k_npm == 0.0


def grid(tasks: Sequence[str] = TASKS, ff: Sequence[bool] = (True, False), k: Sequence[float] = DEFAULT_K,
         b: Sequence[float] = DEFAULT_B, ratio: Sequence[float] = DEFAULT_RATIO,
         duration_s: float = DURATION_S, env_k: Sequence[float] = (0.0,),
         laws: Sequence[str] = (DEFAULT_LAW,), axes: Sequence[axes_mod.Axis] = (),
         law_params: str = "") -> list[Cell]:
    """All cells of the product, in table order (env_k: barrier mount stiffnesses, N/m, 0 = rigid; laws:
    built-in names, entry points or import paths; axes: (name, values) of stability.axes, each value
    checked by the nodes' specs first; law_params: the plugin laws' own parameters, JSON text). A law without
    inertia shaping (jt_pd) gets M / m_n = 1 and force feedback off only."""
    axes_mod.check_axes(axes)
    cells = []
    for setting in axes_mod.settings(axes):
        for lw in laws:
            lff, lratio = ((False,), (1.0,)) if lw in NO_INERTIA_SHAPING else (ff, ratio)
            lp = "" if lw in LAWS else law_params
            cells += [Cell(tk, f, kv, bv, r, duration_s, ek, lw, setting, lp) for ek in env_k for tk in tasks
                      for f in lff for r in lratio for bv in b for kv in k]
    return cells


# (cell, rig overrides as JSON, the default YAMLs' stamp) -> cell_setup's tuple, per process: run_cell and
# cell_key both need it, and building the validated configs is a cell's largest fixed cost.
# Everything in it is frozen (configs, profile, barrier) or a float, so sharing it is safe.
_SETUP_MEMO: dict[tuple[Any, ...], tuple[Any, ...]] = {}
_SETUP_MEMO_MAX = 4096  # entries (a few kB each); beyond it the memo starts afresh


def cell_setup(cell: Cell, rig_overrides: dict[str, Any] | None = None):
    """(rig cfg, controller cfg, profile, barrier, m_n, M) of a cell (memoised, see _SETUP_MEMO)."""
    try:
        memo_key = (cell, json.dumps(rig_overrides or {}, sort_keys=True), defaults_stamp())
    except TypeError:  # an override that is not JSON: not memoised
        return _build_setup(cell, rig_overrides)
    hit = _SETUP_MEMO.get(memo_key)
    if hit is None:
        m_key = ("m_n", cell.axes) + memo_key[1:]  # m_n depends on the rig overrides and axes alone
        m_n = _SETUP_MEMO.get(m_key)
        hit = _build_setup(cell, rig_overrides, m_n)
        if len(_SETUP_MEMO) >= _SETUP_MEMO_MAX:
            _SETUP_MEMO.clear()
        _SETUP_MEMO[memo_key] = hit
        _SETUP_MEMO[m_key] = hit[4]
    return hit


def _build_setup(cell: Cell, rig_overrides: dict[str, Any] | None = None, m_n: float | None = None):
    ax = axes_mod.expand(cell.axes)
    if m_n is None:
        rig0, ctrl0, _ = configs(rig={**(rig_overrides or {}), **ax["rig"]}, controller=ax["controller"])
        m_n = reference_normal_inertia(rig0, ctrl0)
    M = cell.m_ratio * m_n
    ctrl = {**ax["controller"], "M": [M, 0.0, 0.0, M], "B": [cell.b_nspm, 0.0, 0.0, cell.b_nspm],
            "K": [cell.k_npm, 0.0, 0.0, cell.k_npm], "force_feedback": cell.force_feedback, "law": cell.law}
    if cell.law_params:
        ctrl["law_params"] = cell.law_params
    rig = {**(rig_overrides or {}), **ax["rig"]}
    if not cell.rigid:  # the mount's mass and damping: the rig's (overrides, else its YAML defaults)
        rig["barrier.mount_stiffness_npm"] = cell.env_k_npm
    if cell.task == "probe":
        prof = ProbeProfile()
        rig["initial.tip_m"] = list(prof.start_m)
    rig_cfg, ctrl_cfg, circle = configs(rig=rig, controller=ctrl, trajectory=ax["trajectory"])
    profile = circle if cell.task == "circle" else prof
    nx, ny = rig_cfg.barrier_normal
    barrier = Barrier(tuple(rig_cfg.barrier.point_m), (-nx, -ny))
    return rig_cfg, ctrl_cfg, profile, barrier, m_n, M


def cell_key(cell: Cell, rig_overrides: dict[str, Any] | None = None) -> str:
    """SHA-256 (first 20 hex digits) of everything that defines the cell's result (a cell of another kind,
    stability.blackbox's, keys itself)."""
    if not isinstance(cell, Cell):
        return cell.key(rig_overrides)
    rig_cfg, ctrl_cfg, profile, barrier, m_n, M = cell_setup(cell, rig_overrides)
    c = ctrl_cfg
    cell_doc, rig_doc = asdict(cell), rig_cfg.to_dict()
    # A cell that does not use an axis (a mounted barrier, another law, --axis, law parameters) is keyed
    # without that axis' fields: its key, and so its cached row, are those of a grid without the axis.
    if not rig_cfg.barrier.mounted:
        cell_doc.pop("env_k_npm")
        for k in [k for k in rig_doc if k.startswith("barrier.mount_")]:
            rig_doc.pop(k)
    ctrl_doc = {"M": c.impedance.to_lists(), "ff": c.force_feedback, "model": asdict(c.model),
                "velocity_period_s": c.velocity_period_s, "torque_limit_nm": c.torque_limit_nm}
    if cell.law == DEFAULT_LAW:
        cell_doc.pop("law")
    else:
        ctrl_doc["law"] = c.law
        if c.law == "admittance":
            ctrl_doc["admittance"] = asdict(c.admittance)
        if c.law not in LAWS:  # a plugin: its code and its own parameters decide the result too
            ctrl_doc["law_code"] = law_fingerprint(c.law)
            ctrl_doc["law_params"] = dict(c.law_params)
    if cell.axes:
        ctrl_doc.update(rate_hz=c.rate_hz, input_deadline_s=c.input_deadline_s, stale_cycles=c.stale_cycles)
    else:
        cell_doc.pop("axes")
    if not cell.law_params:
        cell_doc.pop("law_params")
    doc = {
        "criterion": CRITERION_VERSION,
        "cell": cell_doc,
        "rig": rig_doc,
        "controller": ctrl_doc,
        "profile": {"type": type(profile).__name__, **{k: v for k, v in asdict(profile).items()}},
    }
    blob = json.dumps(doc, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:20]


def run_cell(cell: Cell, rig_overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run one cell on the embedded path; its table row (plain JSON types)."""
    t0 = time.perf_counter()
    rig_cfg, ctrl_cfg, profile, barrier, m_n, M = cell_setup(cell, rig_overrides)
    run = run_embedded(rig_cfg, ctrl_cfg, profile, cell.duration_s)
    v = classify(run, barrier, M, cell.b_nspm, cell.k_npm, run.error)
    pred, rf, rc = cell_prediction(cell, rig_overrides)
    d = v.to_dict()
    row = {
        "law": cell.law, "task": cell.task, "force_feedback": cell.force_feedback, "env_k_npm": cell.env_k_npm,
        "k_npm": cell.k_npm, "b_nspm": cell.b_nspm, "m_ratio": cell.m_ratio, "m_kg": M, "m_n_kg": m_n,
        # G of eq. 24 (jt_pd: 0, no force feedback; admittance: none, the force acts through the reference)
        "ff_gain": None if cell.law == "admittance" else m_n / M - 1.0,
        "label": v.label, "reasons": ";".join(v.reasons), "predicted": pred,
        "agree": None if pred is None else pred == v.label,
        "rho_free": rf, "rho_contact": rc,
        "joystick_clipped_fraction": float(np.mean(run.joystick_clipped)) if run.t.size else None,
        "torque_clipped_fraction": float(np.mean(run.torque_clipped)) if run.t.size else None,
        "duration_s": cell.duration_s,
        **dict(cell.axes),
    }
    for k in TABLE_COLUMNS:
        if k not in row and k in d:
            row[k] = d[k]
    row["key"] = cell_key(cell, rig_overrides)
    row["wall_s"] = time.perf_counter() - t0  # in the cache only, never in the table
    return row


def cell_prediction(cell: Cell, rig_overrides: dict[str, Any] | None = None
                    ) -> tuple[str | None, float | None, float | None]:
    """The sampled-data analysis of a cell: (predicted label, free-motion radius, contact radius), with the
    cell's own law and rig (friction, joystick, mounted barrier, its T and delay); all None for a plugin law
    (the analysis knows the built-in laws only)."""
    if cell.law not in LAWS:
        return None, None, None
    rig_cfg, ctrl_cfg, profile, barrier, m_n, M = cell_setup(cell, rig_overrides)
    alts = free_alternatives(cell.law, rig_cfg.to_dict(), ctrl_cfg)
    c_alts = contact_alternatives(rig_cfg, ctrl_cfg, profile, barrier, cell.duration_s)
    return predicted_label(m_n, M, cell.k_npm, cell.b_nspm, cell.force_feedback, law=cell.law,
                           free_alternatives=alts, contact_alternatives=c_alts,
                           **analysis_params(rig_cfg.to_dict(), ctrl_cfg))


def analysis_params(rig: dict[str, Any], ctrl_cfg: Any) -> dict[str, Any]:
    """sampled.rig_loop_params of a rig (dotted parameters) and a ControllerConfig (its cycle and, if it has
    them, the admittance law's joint PD gains)."""
    ctrl = {"velocity_period_s": ctrl_cfg.velocity_period_s}
    pd = getattr(ctrl_cfg, "admittance", None)
    if pd is not None:
        ctrl.update({"admittance.kp_nm_per_rad": list(pd.kp_nm_per_rad),
                     "admittance.kd_nms_per_rad": list(pd.kd_nms_per_rad)})
    return rig_loop_params(rig, ctrl)


def free_alternatives(law: str, rig: dict[str, Any], ctrl_cfg: Any) -> list[dict[str, float]]:
    """The free-motion loops the analysis checks besides the normal one: for a law without inertia shaping
    (jt_pd) the arm's own principal directions (sampled.principal_free_loops); none for the others."""
    if law not in NO_INERTIA_SHAPING:
        return []
    q, _ = contact_configuration(rig)
    return principal_free_loops(rig, ctrl_cfg.model.endpoint_inertia(q))


def pressed_points(rig_cfg: Any, profile: Any, barrier: Barrier, duration_s: float,
                   n_points: int = CONTACT_POINTS) -> list[tuple[float, float]]:
    """n_points points of the face (m, base frame), evenly spread from one end to the other of the stretch
    where x0 is beyond it at the run's sample instants (x0 projected on the face); [] if x0 never is.
    Memoised for a frozen-dataclass profile (x0 a function of t alone): a sweep asks it once per task."""
    args = (profile, barrier, float(duration_s), float(rig_cfg.timing.cycle_s), int(n_points))
    p = getattr(type(profile), "__dataclass_params__", None)
    if p is not None and p.frozen:
        return list(_pressed_points(*args))
    return list(_pressed_points.__wrapped__(*args))


@lru_cache(maxsize=64)
def _pressed_points(profile: Any, barrier: Barrier, duration_s: float, cycle_s: float,
                    n_points: int) -> tuple[tuple[float, float], ...]:
    t = np.arange(0.0, duration_s, cycle_s)
    x0 = np.array([profile.position(float(tk)) for tk in t], dtype=float).reshape(-1, 2)
    d = np.asarray(barrier.depth(x0), dtype=float)
    beyond = d > 0.0
    if not beyond.any():
        return ()
    n = np.asarray(barrier.n, dtype=float)
    face = x0[beyond] - np.outer(d[beyond], n)
    tangent = np.array([-n[1], n[0]])
    s = face @ tangent
    a, b = face[int(np.argmin(s))], face[int(np.argmax(s))]
    return tuple((float(c[0]), float(c[1])) for c in (a + (b - a) * f for f in np.linspace(0.0, 1.0, n_points)))


def contact_alternatives(rig_cfg: Any, ctrl_cfg: Any, profile: Any, barrier: Barrier,
                         duration_s: float) -> list[dict[str, float]]:
    """The contact loops the analysis checks besides the reference point's: at the points of the face the task
    presses on (pressed_points; sampled.contact_point_loops)."""
    pts = pressed_points(rig_cfg, profile, barrier, duration_s)
    if not pts:
        return []
    ctrl = {}
    pd = getattr(ctrl_cfg, "admittance", None)
    if pd is not None and ctrl_cfg.law == "admittance":
        ctrl = {"admittance.kp_nm_per_rad": list(pd.kp_nm_per_rad),
                "admittance.kd_nms_per_rad": list(pd.kd_nms_per_rad)}
    return contact_point_loops(rig_cfg.to_dict(), ctrl, pts, ctrl_cfg.model.endpoint_inertia)


def error_row(cell: Cell, ov: dict[str, Any] | None, exc: BaseException) -> dict[str, Any]:
    """The row of a cell that raised: label 'error', the exception in the error column (either backend)."""
    if not isinstance(cell, Cell):
        return cell.error_row(ov, exc)
    return {"law": cell.law, "task": cell.task, "force_feedback": cell.force_feedback, "env_k_npm": cell.env_k_npm,
            "k_npm": cell.k_npm, "b_nspm": cell.b_nspm, "m_ratio": cell.m_ratio, **dict(cell.axes), "label": "error",
            "error": f"{type(exc).__name__}: {exc}", "key": cell_key(cell, ov)}


def cell_row(args: tuple[Cell, dict[str, Any] | None]) -> dict[str, Any]:
    """What either backend runs per cell: run_cell's row, or error_row's if it raises (a cell of another
    kind, stability.blackbox's, runs itself)."""
    cell, ov = args
    if not isinstance(cell, Cell):
        return cell.row(ov)
    try:
        return run_cell(cell, ov)
    except Exception as exc:  # noqa: BLE001 - one bad cell must not kill the sweep; it is reported
        return error_row(cell, ov, exc)
