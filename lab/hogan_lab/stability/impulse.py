"""Fig. 3's single impulse asked of the bench: how often the end-point rebounds after its first impact
on the paper's task, over the properties of the 1987 rig that the paper does not pin down.

The paper's fig. 3 (force feedback on) shows one brief impulse at impact; the default rig rebounds
once (docs/paper.md, "Fig. 3's single impulse"). This study runs the main job's task and gains
(the nodes' defaults: the circle and the target impedance; the scenario's duration) on the embedded path
(hogan_lab.stability.inprocess, bit for bit the node graph's lockstep run), with force feedback on
and off, over one property at a time or a pair (STUDIES): the joystick's stiffness and damping,
its tip mass, a compliant barrier mount, the period T (interface.period_s, which moves the
one-cycle delay with it) and the D/A delay alone. Everything else is the default rig.

Rebounds, defined (count_rebounds): the contact episodes of a normal-force trace after the first,
among the episodes that rise within the ideal's contact interval widened by the main job's
IMPACT_MARGIN_S on each side; an episode starts above an "on" threshold, ends below an "off" one,
and episodes apart by less than a minimum gap are one. Two traces are counted:

- rebounds (the bench's view, what fig. 3 plots): the joystick's normal force at the samples,
  with the main job's thresholds (max(10 LSB, 3 sigma of the free-motion force), off at half of it)
  and minimum gap MIN_GAP_CYCLES T. This is the main job's "extra impacts after first"
  (n_extra_impacts) to the digit, so the default cell gives the main job's numbers.
- rebounds_true (the physics): the force the barrier receives at every physics step (0.25 ms,
  the same for every T), on at the criterion's CONTACT_ON_N, off at CONTACT_OFF_N, minimum gap
  TRUE_MIN_GAP_S. The two differ where the bench cannot see a flight: one shorter than 1.5 T, or
  one through which the joystick's own damped spring keeps its reading above "off".

    python -m hogan_lab.stability.impulse                 # the committed study: docs/figures/impulse/
    python -m hogan_lab.stability.impulse --small --out /tmp/impulse   # two cells, for a quick look

It writes impulse.csv (one row per run), impulse.md (a table per study), impulse.png (the maps),
impulse_traces.png (the force at impact of two cells) and summary.json (the tables and the findings
as text, which benchmarks/figures.py quotes).
"""
from __future__ import annotations

import argparse
import csv
import io
import json
import math
import multiprocessing as mp
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
from scipy.linalg import expm

from hogan_lab.analysis.ideal import Barrier, IdealResult, ideal_for_task
from hogan_lab.analysis.metrics import (IMPACT_MARGIN_S, MIN_GAP_CYCLES, RigConstants, RunData, compute_metrics,
                                        contact_episodes)
from hogan_lab.base.nodeparams import default_params
from hogan_lab.running.scenario import load_scenario
from hogan_lab.stability import axes as axes_mod
from hogan_lab.stability.criterion import CONTACT_OFF_N, CONTACT_ON_N
from hogan_lab.stability.inprocess import configs, reference_normal_inertia, run_embedded

__all__ = ["Rebounds", "count_rebounds", "contact_restitution", "StepContact", "STUDIES", "SMALL", "run_cell",
           "run_study", "main"]

REPO = Path(__file__).resolve().parents[3]
OUT_DIR = REPO / "docs" / "figures" / "impulse"
# Losses of true contact shorter than 2 ms (8 physics steps) are not flights: with a stiffly damped joystick
# (8x the default) the tip flickers off the face for 1-5 steps while it slides, a contact at the physics'
# resolution; a stable run's flights after its impact last 4 ms and more on this study's grid (most 14-160 ms).
TRUE_MIN_GAP_S = 0.002


# ---- the counter ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Rebounds:
    """The rebounds of one normal-force trace (count_rebounds)."""

    count: int                                  # episodes after the first (0 = one impulse); -1: no contact
    episodes: tuple[tuple[float, float], ...]   # (rise, fall) of each counted episode, s
    flights_s: tuple[float, ...]                # the gaps between them (rise of k+1 - fall of k), s

    @property
    def first_s(self) -> float | None:
        """The first contact's length, s (None without contact)."""
        return self.episodes[0][1] - self.episodes[0][0] if self.episodes else None


def count_rebounds(t: np.ndarray, fn: np.ndarray, on_n: float, off_n: float, min_gap_s: float,
                   window_s: tuple[float, float] = (-math.inf, math.inf)) -> Rebounds:
    """Rebounds of the normal force fn(t) [N]: the contact episodes (metrics.contact_episodes: on above
    on_n, off below off_n, gaps < min_gap_s merged) that rise within window_s, less the first one."""
    t = np.asarray(t, dtype=float)
    fn = np.asarray(fn, dtype=float)
    if t.shape != fn.shape or t.ndim != 1:
        raise ValueError(f"t and fn: expected two 1-D arrays of one length, got {t.shape} and {fn.shape}")
    if not (math.isfinite(min_gap_s) and min_gap_s >= 0.0):
        raise ValueError(f"min_gap_s: must be finite and >= 0 s, got {min_gap_s!r}")
    w0, w1 = window_s
    eps = tuple(e for e in contact_episodes(t, fn, on_n, off_n, min_gap_s) if w0 <= e[0] <= w1)
    flights = tuple(b[0] - a[1] for a, b in zip(eps, eps[1:]))
    return Rebounds(len(eps) - 1, eps, flights)


def contact_restitution(m_kg: float, k_npm: float, c_nspm: float) -> float:
    """The coefficient of restitution of a mass m_kg striking a rigid wall through a spring k_npm and a
    damper c_nspm in parallel (the joystick of eq. 6 of the paper), the mass leaving when the spring and
    damper's force falls to zero: rebound speed / impact speed. 1 without damping; the exact linear
    step (matrix exponential) at 4000 steps per undamped period, the crossing interpolated."""
    for name, v, lo in (("m_kg", m_kg, 0.0), ("k_npm", k_npm, 0.0)):
        if not (math.isfinite(v) and v > lo):
            raise ValueError(f"{name}: must be finite and > 0, got {v!r}")
    if not (math.isfinite(c_nspm) and c_nspm >= 0.0):
        raise ValueError(f"c_nspm: must be finite and >= 0, got {c_nspm!r}")
    dt = 2.0 * math.pi * math.sqrt(m_kg / k_npm) / 4000.0
    step = expm(np.array([[0.0, 1.0], [-k_npm / m_kg, -c_nspm / m_kg]]) * dt)
    x = np.array([0.0, 1.0])  # compression (m), its rate (m/s) at the unit impact speed
    f_prev = c_nspm
    for _ in range(400_000):  # the force reaches zero within a period for any damping (checked: tests)
        nxt = step @ x
        f = k_npm * nxt[0] + c_nspm * nxt[1]
        if f <= 0.0:
            w = f_prev / (f_prev - f) if f_prev > f else 1.0
            return float(-(x[1] + w * (nxt[1] - x[1])))
        x, f_prev = nxt, f
    raise ArithmeticError(f"contact_restitution({m_kg}, {k_npm}, {c_nspm}): no separation found")


class StepContact:
    """An on_cycle hook of run_embedded that records the force on the barrier at every physics step.

    The rig runs its physics steps in batches (Mechanism.run); the hook makes each batch run one step
    at a time through the same method, reading the barrier impulse the step added. The steps, their
    torques and their order are the rig's own, so the run is the same to the bit (tests check it).
    """

    def __init__(self) -> None:
        self.t: list[float] = []   # end of each physics step, s
        self.fn: list[float] = []  # force on the barrier along its normal (into it) over that step, N
        self._steps = 0

    def __call__(self, rig: Any, k: int) -> None:
        if k != 0:
            return
        mech = rig.mech
        batch = mech.run  # the bound method: the rig's own stepping
        nx, ny = (-c for c in rig.cfg.barrier_normal)  # into the barrier
        imp = mech.impulse_on_barrier  # accumulated over a cycle, reset by the rig at each cycle's start

        def one_by_one(n: int, dt_s: float, tau_dac: tuple[float, float]) -> None:
            for _ in range(n):
                j0, j1 = float(imp[0]), float(imp[1])
                batch(1, dt_s, tau_dac)
                self._steps += 1
                self.t.append(self._steps * dt_s)
                self.fn.append(((float(imp[0]) - j0) * nx + (float(imp[1]) - j1) * ny) / dt_s)

        mech.run = one_by_one

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array(self.t), np.array(self.fn)


# ---- the grid ---------------------------------------------------------------------------------
def _rig(name: str) -> float:
    return float(default_params("rig_sim")[name])


def _scaled(name: str, factors: Sequence[float]) -> tuple[float, ...]:
    """The rig default of `name` times each factor (so the default itself is a value: factor 1)."""
    return tuple(round(_rig(name) * f, 9) for f in factors)


Axes = list[tuple[str, tuple[Any, ...]]]


def studies() -> dict[str, Axes]:
    """The study's grids: name -> axes (stability.axes names; the first axis slowest). Each holds the
    default rig's value, so every study has the main job's cell, except the mount study: its reference,
    the rigid barrier, is that cell of the others."""
    return {
        # the force sensor: 4x softer to 4x stiffer than the 700 lbf/ft measured; damping from none to 8x
        "joystick": [("rig.joystick.stiffness_npm", _scaled("joystick.stiffness_npm", (0.25, 0.5, 1.0, 2.0, 4.0))),
                     ("rig.joystick.damping_nspm",
                      _scaled("joystick.damping_nspm", (0.0, 0.25, 0.5, 1.0, 1.25, 1.5, 1.75, 2.0, 3.0, 4.0, 8.0)))],
        # finer, at the measured stiffness: from the default damping to twice it
        "damping": [("rig.joystick.damping_nspm",
                     _scaled("joystick.damping_nspm", (1.0, 1.125, 1.25, 1.375, 1.5, 1.625, 1.75, 1.875, 2.0)))],
        "tip": [("rig.joystick.tip_mass_kg", _scaled("joystick.tip_mass_kg", (0.25, 0.5, 1.0, 2.5, 5.0)))],
        # the barrier on a spring and damper: its moving mass from the rig's light default to a block's
        "mount": [("rig.barrier.mount_mass_kg", (0.1, 1.0, 5.0, 20.0)),
                  ("rig.barrier.mount_damping_nspm", (2.0, 20.0, 200.0)),
                  ("rig.barrier.mount_stiffness_npm", (1e3, 3e3, 1e4, 3e4, 1e5, 3e5))],
        # T with its one-cycle delay, at three joystick dampings
        "period": [("interface.period_s", (0.001, 0.002, 0.0045, 0.009, 0.018)),
                   ("rig.joystick.damping_nspm", _scaled("joystick.damping_nspm", (1.0, 2.0, 4.0)))],
        # the D/A delay alone at T = 9 ms: none, half a cycle, the default one cycle
        "delay": [("interface.delay_s", (0.0, 0.5 * _rig("timing.cycle_s"), _rig("timing.cycle_s")))],
    }


STUDIES = tuple(studies())
SMALL = {"joystick": [("rig.joystick.damping_nspm", _scaled("joystick.damping_nspm", (1.0, 4.0)))]}

# the properties every row reports (rig parameter -> CSV column), whatever its study varied
PROPERTIES = {
    "joystick.stiffness_npm": "joystick_stiffness_npm",
    "joystick.damping_nspm": "joystick_damping_nspm",
    "joystick.tip_mass_kg": "tip_mass_kg",
    "barrier.mount_stiffness_npm": "mount_stiffness_npm",
    "barrier.mount_damping_nspm": "mount_damping_nspm",
    "barrier.mount_mass_kg": "mount_mass_kg",
    "timing.cycle_s": "period_s",
    "timing.delay_s": "delay_s",
}
AXIS_COLUMN = {**{f"rig.{k}": v for k, v in PROPERTIES.items()}, "interface.period_s": "period_s",
               "interface.delay_s": "delay_s"}
COLUMNS = ("study", "force_feedback", *PROPERTIES.values(), "rebounds", "rebounds_true", "first_contact_s",
           "first_impact_ms", "first_flight_ms", "peak_impact_N", "contact_threshold_N", "zeta_contact",
           "restitution_1d", "stable", "unstable_reasons", "error")


# ---- one run ----------------------------------------------------------------------------------
_IDEAL: dict[Any, IdealResult] = {}


def _ideal(ctrl: Any, profile: Any, barrier: Barrier, t: np.ndarray, duration_s: float) -> IdealResult:
    """The ideal on the samples t, once per (impedance, task, barrier, sample grid): the rig's properties
    do not change it."""
    imp = ctrl.impedance
    key = (json.dumps(imp.to_lists()), profile, barrier.point_m, barrier.normal, t.size, float(t[1] - t[0]),
           duration_s)
    hit = _IDEAL.get(key)
    if hit is None:
        hit = _IDEAL[key] = ideal_for_task(imp.M, imp.B, imp.K, profile, barrier, duration_s, t)
    return hit


def main_job_duration_s() -> float:
    """The main job's run length (its scenario, lab/hogan_lab/scenarios/paper.yaml), s: the whole task, so
    that `stable` is the main job's criterion on the same run."""
    return float(load_scenario().duration_s)


def run_cell(study: str, setting: tuple[tuple[str, Any], ...], force_feedback: bool,
             duration_s: float | None = None, traces: dict[str, Any] | None = None) -> dict[str, Any]:
    """One run of the paper's task with the setting's properties (duration_s: None = the main job's); its
    row (plain JSON types). traces: a dict to fill with the two force traces counted and their thresholds."""
    duration_s = main_job_duration_s() if duration_s is None else float(duration_s)
    sections = axes_mod.expand(setting)
    rig_cfg, ctrl, profile = configs(rig=sections["rig"],
                                     controller={**sections["controller"], "force_feedback": bool(force_feedback)},
                                     trajectory=sections["trajectory"])
    rig = rig_cfg.to_dict()
    row: dict[str, Any] = {"study": study, "force_feedback": bool(force_feedback),
                           **{col: rig[name] for name, col in PROPERTIES.items()}}
    # the contact mode's damping ratio: the arm's normal inertia on the joystick spring
    m_n = reference_normal_inertia(rig_cfg, ctrl)
    k_js, c_js = rig["joystick.stiffness_npm"], rig["joystick.damping_nspm"]
    row["zeta_contact"] = c_js / (2.0 * math.sqrt(k_js * m_n))
    # the 1-D collision through the joystick: the arm's own normal inertia, or (force feedback) the target's
    n_in = -np.asarray(rig_cfg.barrier_normal, dtype=float)
    m_hit = float(n_in @ ctrl.impedance.M @ n_in) if force_feedback else m_n
    row["restitution_1d"] = contact_restitution(m_hit, k_js, c_js)
    probe = StepContact()
    run = run_embedded(rig_cfg, ctrl, profile, duration_s, on_cycle=probe)
    if run.error:
        return {**row, "error": run.error}
    nx, ny = rig_cfg.barrier_normal
    barrier = Barrier(tuple(rig_cfg.barrier.point_m), (-nx, -ny))
    data = RunData(t=run.t, x=run.x, force=run.force, x0=run.x0, torque=run.torque,
                   contact_force=run.contact_force, tip_true=run.tip_true)
    ideal = _ideal(ctrl, profile, barrier, run.t, duration_s)
    met = compute_metrics(data, ideal, barrier, RigConstants.from_rig_params(rig))
    iv = ideal.contact_intervals
    window = (iv[0][0] - IMPACT_MARGIN_S, iv[-1][1] + IMPACT_MARGIN_S) if iv else (-math.inf, math.inf)
    bench = count_rebounds(run.t, run.force @ barrier.n, met["contact_on_threshold_N"],
                           met["contact_off_threshold_N"], MIN_GAP_CYCLES * rig["timing.cycle_s"], window)
    ts, fs = probe.arrays()
    true = count_rebounds(ts, fs, CONTACT_ON_N, CONTACT_OFF_N, TRUE_MIN_GAP_S, window)
    if traces is not None:
        traces.update(t=run.t, fn=run.force @ barrier.n, on=met["contact_on_threshold_N"],
                      off=met["contact_off_threshold_N"], t_true=ts, fn_true=fs)
    row.update({
        "rebounds": bench.count, "rebounds_true": true.count,
        "first_contact_s": bench.episodes[0][0] if bench.episodes else None,
        "first_impact_ms": true.first_s * 1e3 if true.first_s is not None else None,
        "first_flight_ms": true.flights_s[0] * 1e3 if true.flights_s else None,
        "peak_impact_N": met["peak_impact_force_N"], "contact_threshold_N": met["contact_on_threshold_N"],
        "stable": met["stable"], "unstable_reasons": ";".join(met.get("unstable_reasons") or []),
        "n_extra_impacts": met["n_extra_impacts"],  # the main job's count: equal to rebounds (tests check it)
    })
    return row


def _cell(args: tuple[str, tuple[tuple[str, Any], ...], bool, float]) -> dict[str, Any]:
    return run_cell(*args)


def cells(grid: dict[str, Axes]) -> list[tuple[str, tuple[tuple[str, Any], ...], bool, float]]:
    """Every run of the grid: (study, setting, force feedback, duration), each setting checked by the nodes'
    specs first (a bad value is refused before anything runs)."""
    out = []
    duration = main_job_duration_s()
    for study, axes in grid.items():
        for setting in axes_mod.settings(axes):
            configs(**axes_mod.expand(setting))  # ValueError in the spec's words
            out += [(study, setting, ff, duration) for ff in (True, False)]
    return out


def run_study(grid: dict[str, Axes], jobs: int = 1, progress: Callable[[str], None] | None = None
              ) -> list[dict[str, Any]]:
    """Every run of the grid, in grid order (jobs > 1: that many worker processes)."""
    todo = cells(grid)
    rows: list[dict[str, Any]] = []
    t0 = time.monotonic()

    def tell(row: dict[str, Any]) -> None:
        rows.append(row)
        if progress:
            progress(f"{len(rows)}/{len(todo)} {row['study']} ff={int(row['force_feedback'])} "
                     f"rebounds {row.get('rebounds')} [{row.get('rebounds_true')}] {time.monotonic() - t0:.0f} s")

    if jobs > 1:
        with mp.get_context("fork").Pool(jobs) as pool:
            for row in pool.imap(_cell, todo):
                tell(row)
    else:
        for c in todo:
            tell(_cell(c))
    return rows


# ---- outputs ----------------------------------------------------------------------------------
def _text(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def table_csv(rows: Sequence[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for r in rows:
        w.writerow([_text(r.get(c)) for c in COLUMNS])
    return buf.getvalue()


INT_COLUMNS = ("rebounds", "rebounds_true")
TEXT_COLUMNS = ("study", "unstable_reasons", "error")


def read_csv(path: Path) -> list[dict[str, Any]]:
    """The rows of an impulse.csv, typed as run_cell made them (its texts, ints, floats, bools; '' = None)."""
    out = []
    for r in csv.DictReader(path.open()):
        row: dict[str, Any] = {}
        for c, v in r.items():
            if c in TEXT_COLUMNS:
                row[c] = v
            elif v == "":
                row[c] = None
            elif v in ("true", "false"):
                row[c] = v == "true"
            else:
                row[c] = int(v) if c in INT_COLUMNS else float(v)
        out.append(row)
    return out


def _num(v: float) -> str:
    return f"{v:g}"


def _entry(pair: dict[bool, dict[str, Any]]) -> str:
    """'ff / no-ff' rebounds, the physics' counts in brackets; bold where the pair is the paper's (one
    impulse with force feedback, bounces without); 'u' after an unstable run, '!' after a failed one."""
    def one(r: dict[str, Any] | None, col: str) -> str:
        if r is None:
            return "?"
        if r.get("error"):
            return "!"
        return f"{r[col]}{'' if r['stable'] else 'u'}"

    ff, no = pair.get(True), pair.get(False)
    text = f"{one(ff, 'rebounds')} / {one(no, 'rebounds')} [{one(ff, 'rebounds_true')} / {one(no, 'rebounds_true')}]"
    return f"**{text}**" if paper_like(ff, no) else text


def paper_like(ff: dict[str, Any] | None, no: dict[str, Any] | None) -> bool:
    """The pair shows what figs. 3 and 4 show: one impulse with force feedback, several impacts without
    (>= 2 rebounds, 'bounces several times'), both stable; on the bench's count."""
    ok = [r is not None and not r.get("error") and r["stable"] for r in (ff, no)]
    return all(ok) and ff["rebounds"] == 0 and no["rebounds"] >= 2  # type: ignore[index]


def _pairs(rows: Sequence[dict[str, Any]], study: str, names: Sequence[str]
           ) -> dict[tuple[Any, ...], dict[bool, dict[str, Any]]]:
    out: dict[tuple[Any, ...], dict[bool, dict[str, Any]]] = {}
    for r in rows:
        if r["study"] == study:
            out.setdefault(tuple(r[AXIS_COLUMN[n]] for n in names), {})[r["force_feedback"]] = r
    return out


def study_table(rows: Sequence[dict[str, Any]], study: str, axes: Axes) -> str:
    """A study's markdown table: the last axis across, the others down (one row per combination)."""
    names = [n for n, _ in axes]
    pairs = _pairs(rows, study, names)
    down, (across, across_values) = axes[:-1], axes[-1]
    head = AXIS_COLUMN[across]
    if not down:
        lines = [f"| {head} | rebounds: with / without force feedback [physics] |", "|---|---|"]
        lines += [f"| {_num(v)} | {_entry(pairs.get((v,), {}))} |" for v in across_values]
        return "\n".join(lines) + "\n"
    lines = ["| " + " | ".join(AXIS_COLUMN[n] for n, _ in down) + f" | {head} = "
             + " | ".join(_num(v) for v in across_values) + " |",
             "|" + "---|" * (len(down) + len(across_values))]
    for combo in axes_mod.settings(down):
        vals = tuple(v for _, v in combo)
        lines.append("| " + " | ".join(_num(v) for v in vals) + " | "
                     + " | ".join(_entry(pairs.get(vals + (a,), {})) for a in across_values) + " |")
    return "\n".join(lines) + "\n"


def _is_default(row: dict[str, Any]) -> bool:
    """The row's properties are the default rig's (the main job's cell)."""
    rig = default_params("rig_sim")
    return all(row[col] == rig[name] for name, col in PROPERTIES.items())


def _default_pair(rows: Sequence[dict[str, Any]]) -> dict[bool, dict[str, Any]]:
    out: dict[bool, dict[str, Any]] = {}
    for r in rows:
        if _is_default(r) and r["force_feedback"] not in out:
            out[r["force_feedback"]] = r
    return out


def findings(rows: Sequence[dict[str, Any]], grid: dict[str, Axes]) -> dict[str, str]:
    """The figures docs/paper.md quotes, as text: the default rig's counts, and per study the values
    whose pair is the paper's (paper_like) and those that give one impulse with force feedback."""
    out: dict[str, str] = {"runs": str(len(rows))}
    d = _default_pair(rows)
    for ff, tag in ((True, "ff"), (False, "noff")):
        r = d.get(ff)
        if r is not None and not r.get("error"):
            out[f"default_{tag}_rebounds"] = str(r["rebounds"])
            out[f"default_{tag}_rebounds_true"] = str(r["rebounds_true"])
            out[f"default_{tag}_first_impact_ms"] = f"{r['first_impact_ms']:.1f} ms"
            if r["first_flight_ms"] is not None:
                out[f"default_{tag}_first_flight_ms"] = f"{r['first_flight_ms']:.1f} ms"
            out[f"default_{tag}_zeta"] = f"{r['zeta_contact']:.2f}"
            out[f"default_{tag}_restitution"] = f"{r['restitution_1d']:.2f}"
    out.update(_at_measured_stiffness(rows))
    for study, axes in grid.items():
        names = [n for n, _ in axes]
        pairs = _pairs(rows, study, names)
        like = [k for k, p in pairs.items() if paper_like(p.get(True), p.get(False))]
        single = [k for k, p in pairs.items() if p.get(True) and not p[True].get("error")
                  and p[True]["stable"] and p[True]["rebounds"] == 0]
        out[f"{study}_cells"] = str(len(pairs))
        out[f"{study}_paper_like"] = str(len(like))
        out[f"{study}_single_ff"] = str(len(single))
        out[f"{study}_paper_like_list"] = _settings_text(names, like)
        out[f"{study}_single_ff_list"] = _settings_text(names, single)
        if like:
            z = [pairs[k][True]["zeta_contact"] for k in like]
            out[f"{study}_paper_like_zeta"] = f"{min(z):.2f}" if len(like) == 1 else f"{min(z):.2f}-{max(z):.2f}"
        if len(axes) >= 2:  # per value of the first axis: how many of its cells show the paper's pair
            first, values = axes[0]
            out[f"{study}_paper_like_by_{AXIS_COLUMN[first]}"] = ", ".join(
                f"{_num(v)}: {sum(1 for k in like if k[0] == v)} of {sum(1 for k in pairs if k[0] == v)}"
                for v in values)
    like_true = [p[True]["rebounds_true"] for study, axes in grid.items()
                 for p in _pairs(rows, study, [n for n, _ in axes]).values() if paper_like(p.get(True), p.get(False))]
    if like_true:
        lo, hi = min(like_true), max(like_true)
        out["paper_like_ff_rebounds_true"] = str(lo) if lo == hi else f"{lo}-{hi}"
        out["paper_like_pairs"] = str(len(like_true))
    period = _pairs(rows, "period", ["interface.period_s", "rig.joystick.damping_nspm"])
    c0 = _rig("joystick.damping_nspm")
    at_c0 = {t: p[True] for (t, c), p in period.items() if c == c0 and p.get(True) and not p[True].get("error")}
    if at_c0:
        out["period_default_damping_ff_rebounds"] = ", ".join(f"{_num(t * 1e3)} ms: {r['rebounds']}"
                                                              for t, r in sorted(at_c0.items()))
    return out


def _at_measured_stiffness(rows: Sequence[dict[str, Any]]) -> dict[str, str]:
    """The joystick and damping studies at the default (measured) stiffness: the dampings whose pair is the
    paper's, their damping ratios with the arm, and the least damping that gives one impulse with force
    feedback."""
    k = _rig("joystick.stiffness_npm")
    pairs = {d: p for (kk, d), p in _pairs(rows, "joystick", ["rig.joystick.stiffness_npm",
                                                              "rig.joystick.damping_nspm"]).items() if kk == k}
    pairs.update({d: p for (d,), p in _pairs(rows, "damping", ["rig.joystick.damping_nspm"]).items()})
    if not pairs:
        return {}
    like = sorted(d for d, p in pairs.items() if paper_like(p.get(True), p.get(False)))
    single = sorted(d for d, p in pairs.items() if p.get(True) and not p[True].get("error") and p[True]["stable"]
                    and p[True]["rebounds"] == 0)
    out = {"measured_k_paper_like_damping": ", ".join(f"{d:g}" for d in like) + " N s/m" if like else "none",
           "measured_k_single_ff_min_damping": f"{single[0]:g} N s/m" if single else "none"}
    if like:
        z = [pairs[d][True]["zeta_contact"] for d in like]
        out["measured_k_paper_like_zeta"] = f"{min(z):.2f}" if len(z) == 1 else f"{min(z):.2f}-{max(z):.2f}"
        out["measured_k_paper_like_true"] = ", ".join(str(pairs[d][True]["rebounds_true"]) for d in like)
        fl = [pairs[d][True]["first_flight_ms"] for d in like if pairs[d][True]["first_flight_ms"] is not None]
        if fl:
            out["measured_k_paper_like_flight_ms"] = ", ".join(f"{f:.1f}" for f in fl) + " ms"
    if single:
        out["measured_k_single_ff_min_zeta"] = f"{pairs[single[0]][True]['zeta_contact']:.2f}"
    return out


def _settings_text(names: Sequence[str], keys: Sequence[tuple[Any, ...]]) -> str:
    """'NAME = v1, v2' for one axis, '(NAME_A, NAME_B) = (a, b), (a, b)' for more; 'none' for no key."""
    if not keys:
        return "none"
    if len(names) == 1:
        return f"{AXIS_COLUMN[names[0]]} = " + ", ".join(_num(k[0]) for k in keys)
    return ("(" + ", ".join(AXIS_COLUMN[n] for n in names) + ") = "
            + ", ".join("(" + ", ".join(_num(v) for v in k) + ")" for k in keys))


def write_outputs(rows: Sequence[dict[str, Any]], grid: dict[str, Axes], out_dir: Path,
                  figure: bool = True) -> dict[str, Path]:
    """impulse.csv, impulse.md, summary.json and (figure) impulse.png in out_dir."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = {"csv": out_dir / "impulse.csv", "md": out_dir / "impulse.md", "summary": out_dir / "summary.json"}
    paths["csv"].write_text(table_csv(rows))
    tables = {s: study_table(rows, s, axes) for s, axes in grid.items()}
    md = ["# Rebounds after the first impact, per cell (hogan_lab.stability.impulse)", "",
          "Each entry: the bench's count with / without force feedback, the physics' count in brackets; bold: "
          "the pair figs. 3 and 4 show (none with force feedback, two or more without); u: unstable run.", ""]
    for s, tab in tables.items():
        md += [f"## {s}", "", tab]
    paths["md"].write_text("\n".join(md))
    summary = {"command": "python -m hogan_lab.stability.impulse", "duration_s": main_job_duration_s(),
               "true_min_gap_s": TRUE_MIN_GAP_S, "runs": len(rows), "tables": tables, "figures": findings(rows, grid)}
    paths["summary"].write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    if figure:
        paths["figure"] = write_figure(rows, grid, out_dir / "impulse.png")
        paths["traces"] = write_traces(rows, out_dir / "impulse_traces.png")
    return paths


def write_traces(rows: Sequence[dict[str, Any]], path: Path) -> Path:
    """The force traces at impact of the default rig and of the least-damped joystick at the measured
    stiffness whose pair is the paper's (run again: the runs are deterministic), with and without force
    feedback: the joystick's reading at the samples (what the bench counts) and the barrier's force at
    every physics step (what the physics' count counts)."""
    import matplotlib  # heavy, and only the figure needs it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases: list[tuple[str, tuple[tuple[str, Any], ...]]] = [("the default rig", ())]
    k = _rig("joystick.stiffness_npm")
    like = sorted(d for (kk, d), p in _pairs(rows, "joystick", ["rig.joystick.stiffness_npm",
                                                                "rig.joystick.damping_nspm"]).items()
                  if kk == k and paper_like(p.get(True), p.get(False)))
    if like:
        cases.append((f"joystick damping {_num(like[0])} N s/m", (("rig.joystick.damping_nspm", like[0]),)))
    fig, axs = plt.subplots(len(cases), 2, figsize=(12.0, 3.2 * len(cases)), squeeze=False)
    for i, (title, setting) in enumerate(cases):
        for j, ff in enumerate((True, False)):
            tr: dict[str, Any] = {}
            row = run_cell("traces", setting, ff, traces=tr)
            ax = axs[i, j]
            if row.get("error"):
                ax.set_title(f"{title}: {row['error']}")
                continue
            t0 = row["first_contact_s"]
            win = (tr["t"] >= t0 - 0.05) & (tr["t"] <= t0 + 0.45)
            wt = (tr["t_true"] >= t0 - 0.05) & (tr["t_true"] <= t0 + 0.45)
            ax.plot(tr["t_true"][wt], tr["fn_true"][wt], color="0.6", lw=0.7, label="barrier force, each physics step")
            ax.step(tr["t"][win], tr["fn"][win], where="post", color="C0", lw=1.2, label="joystick reading (bench)")
            for level, style in ((tr["on"], "--"), (tr["off"], ":")):
                ax.axhline(level, color="C3", ls=style, lw=0.8)
            ax.set_ylim(-0.5, max(9.0, float(tr["fn"][win].max()) + 0.5))
            ax.set_title(f"{title}, force feedback {'on' if ff else 'off'}: rebounds {row['rebounds']} "
                         f"[physics {row['rebounds_true']}]", fontsize=9)
            ax.set_xlabel("t (s)")
            ax.set_ylabel("normal force (N)")
            ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def write_figure(rows: Sequence[dict[str, Any]], grid: dict[str, Axes], path: Path) -> Path:
    """A study of two or more axes as two maps of the bench's count (with / without force feedback; the
    last axis across, the others' combinations down), a study of one axis as the count against it; the
    pairs figs. 3 and 4 show (paper_like) framed in red."""
    import matplotlib  # heavy, and only the figure needs it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    maps = [(s, axes) for s, axes in grid.items() if len(axes) >= 2]
    lines = [(s, axes) for s, axes in grid.items() if len(axes) == 1]
    heights = [max(1.0, 0.15 * math.prod(len(v) for _, v in axes[:-1])) for _, axes in maps]
    heights += [1.0] * (-(-len(lines) // 2))
    fig = plt.figure(figsize=(13.0, 3.6 * sum(heights) + 0.6))
    gs = fig.add_gridspec(len(heights), 2, height_ratios=heights)
    for i, (s, axes) in enumerate(maps):
        for j, ff in enumerate((True, False)):
            _map_panel(fig.add_subplot(gs[i, j]), rows, s, axes, ff)
    for k, (s, axes) in enumerate(lines):
        _line_panel(fig.add_subplot(gs[len(maps) + k // 2, k % 2]), rows, s, axes)
    fig.suptitle("Rebounds after the first impact on the paper's task (the bench's count; 0 = one impulse, as fig. 3)"
                 "\nred frame: none with force feedback and two or more without, as figs. 3 and 4; "
                 "dotted: the default rig")
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - 0.5 / fig.get_figheight()))
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def _map_panel(ax: Any, rows: Sequence[dict[str, Any]], study: str, axes: Axes, ff: bool) -> None:
    from matplotlib.patches import Rectangle  # heavy, see write_figure

    down, (nx, xs) = axes[:-1], axes[-1]
    pairs = _pairs(rows, study, [n for n, _ in axes])
    combos = [tuple(v for _, v in c) for c in axes_mod.settings(down)]
    grid = np.full((len(combos), len(xs)), np.nan)
    for i, combo in enumerate(combos):
        for j, x in enumerate(xs):
            p = pairs.get(combo + (x,), {})
            r = p.get(ff)
            if r is None or r.get("error"):
                continue
            grid[i, j] = r["rebounds"]
            ax.text(j, i, f"{r['rebounds']}{'' if r['stable'] else 'u'}", ha="center", va="center", fontsize=8,
                    color="white" if r["rebounds"] >= 3 else "black")
            if paper_like(p.get(True), p.get(False)):
                ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, edgecolor="red", linewidth=2))
            if _is_default(r):
                ax.add_patch(Rectangle((j - 0.42, i - 0.42), 0.84, 0.84, fill=False, edgecolor="white",
                                       linestyle=":", linewidth=1.5))
    ax.imshow(np.minimum(grid, 5), origin="lower", cmap="viridis", vmin=0, vmax=5, aspect="auto")
    ax.set_xticks(range(len(xs)), [_num(v) for v in xs], fontsize=8)
    ax.set_yticks(range(len(combos)), [", ".join(_num(v) for v in c) for c in combos], fontsize=7)
    ax.set_xlabel(AXIS_COLUMN[nx])
    ax.set_ylabel(", ".join(AXIS_COLUMN[n] for n, _ in down))
    ax.set_title(f"{study}: force feedback {'on (fig. 3)' if ff else 'off (fig. 4)'}")


def _line_panel(ax: Any, rows: Sequence[dict[str, Any]], study: str, axes: Axes) -> None:
    (nx, xs), = axes
    pairs = _pairs(rows, study, [nx])
    for ff, style in ((True, "-o"), (False, "--s")):
        ys = [pairs.get((x,), {}).get(ff, {}).get("rebounds") for x in xs]
        ax.plot(range(len(xs)), [np.nan if y is None else y for y in ys], style, ms=5,
                label="force feedback on (fig. 3)" if ff else "off (fig. 4)")
    for i, x in enumerate(xs):
        p = pairs.get((x,), {})
        if paper_like(p.get(True), p.get(False)):
            ax.axvspan(i - 0.3, i + 0.3, color="red", alpha=0.15)
    ax.set_xticks(range(len(xs)), [_num(v) for v in xs], fontsize=8)
    ax.yaxis.get_major_locator().set_params(integer=True)
    ax.set_xlabel(AXIS_COLUMN[nx])
    ax.set_ylabel("rebounds (bench)")
    ax.set_title(study)
    ax.legend(fontsize=7)


# ---- command ----------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hogan_lab.stability.impulse", description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=OUT_DIR, help=f"output folder (default {OUT_DIR.relative_to(REPO)})")
    ap.add_argument("--small", action="store_true", help="two cells of the joystick study only (a quick look)")
    ap.add_argument("--only", default="", help=f"comma-separated studies of {','.join(STUDIES)} (default all)")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (default 1)")
    ap.add_argument("--no-figure", action="store_true", help="tables only")
    ap.add_argument("--render", action="store_true",
                    help="no runs: the tables, summary and figure again from OUT/impulse.csv")
    a = ap.parse_args(argv)
    if a.jobs < 1:
        ap.error(f"--jobs: must be >= 1, got {a.jobs}")
    grid = SMALL if a.small else studies()
    if a.only:
        names = [s.strip() for s in a.only.split(",") if s.strip()]
        unknown = [s for s in names if s not in grid]
        if unknown:
            ap.error(f"--only: unknown study {unknown[0]!r}; the studies: {', '.join(grid)}")
        grid = {s: grid[s] for s in names}
    if a.render:
        if not (a.out / "impulse.csv").is_file():
            ap.error(f"--render: no {a.out / 'impulse.csv'}")
        rows = read_csv(a.out / "impulse.csv")
    else:
        try:
            rows = run_study(grid, a.jobs, progress=lambda s: print(s, file=sys.stderr, flush=True))
        except ValueError as exc:
            ap.error(str(exc))
    paths = write_outputs(rows, grid, a.out, figure=not a.no_figure)
    for p in paths.values():
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
