"""Long runs of a sweep's cells: which of the two, the 5 s label or the sampled-data prediction, a cell's
own longer run bears out (docs/laws.md, "The disagreements that remain").

Each cell of a committed sweep table (a row of docs/figures/<dir>/sweep.csv) is run twice on the embedded
path with its own law, K, B, M, force feedback and barrier:

- **circle**: its own task for 40 s (10 laps instead of 1.25). Free motion: the criterion's
  high-passed free oscillation (`osc_free_rms_m`) over the free windows of the last 10 s, and the
  largest distance |L(q) - x0| there against the same in the first lap: an unstable free loop, however slow,
  has grown by then (|z| = 1.0007 a cycle is x2 in 10 s, x22 in 40 s), a stable one has not.
- **press**: x0 pressed along the normal and held for 20 s, to the depth of the circle's mean
  ideal force (at most 5 cm, the chord's), from the probe's start. The contact loop alone, with no slide and no
  new impact: the force ripple (RMS of the normal joystick force minus its 0.1 s mean, over the mean force) and
  the losses of contact in the last 10 s, against the same in the 2 s after the settling time;
  the frequency of the ripple's spectral peak. A stable contact loop rings down to the converters' noise; an
  unstable one keeps oscillating (at the analysis' frequency) or loses contact.

    python -m hogan_lab.stability.longruns docs/figures/laws/sweep.csv --out docs/figures/laws_longruns \\
        --which disagree -j 2

writes longruns.csv (one row per cell: the cell, its 5 s label and prediction, the long runs' numbers).
"""
from __future__ import annotations

import argparse
import csv
import math
import multiprocessing as mp
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from hogan_lab.analysis.metrics import contact_episodes, moving_average, rms
from hogan_lab.stability.cells import Cell, cell_setup
from hogan_lab.stability.criterion import (CONTACT_OFF_N, CONTACT_ON_N, F_SUSTAINED_MIN_N, FORCE_OSC_MAX,
                                           FREE_GUARD_S, MIN_LOSSES, OSC_FREE_MAX_M, SETTLE_S, TREND_S,
                                           normal_ideal)
from hogan_lab.stability.inprocess import ProbeProfile, run_embedded

CIRCLE_S = 40.0   # s, 10 laps of the 4 s circle
PRESS_S = 20.0    # s of hold after the approach
LATE_S = 10.0     # s, the long runs' last part, judged
APPROACH_S = 1.5  # s, the probe's approach to the press depth
MAX_PRESS_M = 0.05  # m, the circle's chord depth

LONG_COLUMNS = (
    "law", "task", "force_feedback", "env_k_npm", "k_npm", "b_nspm", "m_ratio", "label", "predicted",
    "rho_free", "rho_contact",
    "circle_error", "free_osc_late_m", "free_err_first_m", "free_err_late_m",
    "laps_judged", "laps_chattering", "laps_chattering_late", "ripple_lap1", "ripple_late_max",
    "press_along_m", "press_depth_m", "press_error", "ripple_early", "ripple_late", "losses_late", "press_peak_hz",
    "press_peak_share", "press_mean_force_n",
)


def long_label(row: dict[str, Any]) -> str:
    """What a cell's long runs say, in the criterion's labels and with its thresholds: 'divergent' if the long
    circle stopped or its free oscillation over the last 10 s exceeds OSC_FREE_MAX_M; else 'chattering' if the
    press stopped, lost contact MIN_LOSSES times or more in its last 10 s, or rippled above FORCE_OSC_MAX there;
    else 'stable'. A part not run (empty) counts as quiet."""
    def f(k: str) -> float:
        v = row.get(k)
        return float(v) if v not in (None, "") else 0.0

    if row.get("circle_error") or f("free_osc_late_m") > OSC_FREE_MAX_M:
        return "divergent"
    if row.get("press_error") or f("losses_late") >= MIN_LOSSES or f("ripple_late") > FORCE_OSC_MAX:
        return "chattering"
    return "stable"


def _cell_of(row: dict[str, str], duration_s: float, task: str = "circle") -> Cell:
    return Cell(task, row["force_feedback"] == "true", float(row["k_npm"]), float(row["b_nspm"]),
                float(row["m_ratio"]), duration_s, float(row["env_k_npm"] or 0.0), row["law"])


def circle_numbers(row: dict[str, str], duration_s: float = CIRCLE_S, late_s: float = LATE_S) -> dict[str, Any]:
    """The cell's own task over duration_s: its free motion early and late."""
    cell = _cell_of(row, duration_s)
    rig, ctrl, prof, bar, _m_n, M = cell_setup(cell)
    run = run_embedded(rig, ctrl, prof, duration_s)
    out: dict[str, Any] = {"circle_error": run.error or None}
    t = run.t
    if t.size < 2:
        return out
    on, _lam = normal_ideal(t, np.asarray(bar.depth(run.x0)), M, cell.b_nspm, cell.k_npm,
                            min(float(bar.depth(run.x[0])), 0.0))
    dt = float(np.median(np.diff(t)))
    g = int(math.ceil(FREE_GUARD_S / dt))
    free = ~(np.convolve(on.astype(float), np.ones(2 * g + 1), mode="same") > 0)
    hp = np.column_stack([run.x[:, j] - moving_average(t, run.x[:, j], TREND_S) for j in range(2)])
    err = np.linalg.norm(run.x - run.x0, axis=1)
    late = free & (t >= t[-1] - late_s)
    first = free & (t < 4.0)
    out["free_osc_late_m"] = rms(np.linalg.norm(hp[late], axis=1)) if late.any() else None
    out["free_err_first_m"] = float(err[first].max()) if first.any() else None
    out["free_err_late_m"] = float(err[late].max()) if late.any() else None
    # contact, lap by lap: each of the ideal's contact intervals judged as the criterion judges the first
    fn = run.force @ bar.n
    eps = contact_episodes(t, run.contact_force @ bar.n, CONTACT_ON_N, CONTACT_OFF_N, 2 * dt)
    starts = np.flatnonzero(on & ~np.concatenate(([False], on[:-1])))
    judged, chat, chat_late, ripples = 0, 0, 0, []
    for i0 in starts:
        i1 = i0
        while i1 + 1 < t.size and on[i1 + 1]:
            i1 += 1
        w = np.zeros(t.size, dtype=bool)
        w[i0:i1 + 1] = True
        w &= (t >= t[i0] + SETTLE_S) & (_lam >= F_SUSTAINED_MIN_N)
        if w.sum() < 16:
            continue
        idx = np.flatnonzero(w)
        ts, fs = t[idx[0]:idx[-1] + 1], fn[idx[0]:idx[-1] + 1]
        rip = (rms(fs - moving_average(ts, fs, TREND_S)) or 0.0) / float(np.mean(_lam[idx[0]:idx[-1] + 1]))
        losses = sum(1 for _a, b in eps if ts[0] <= b <= ts[-1] and b < t[-1])
        bad = rip > FORCE_OSC_MAX or losses >= MIN_LOSSES
        judged += 1
        chat += bad
        ripples.append(rip)
        if t[i0] >= t[-1] - late_s:
            chat_late += bad
    out.update(laps_judged=judged, laps_chattering=chat, laps_chattering_late=chat_late,
               ripple_lap1=ripples[0] if ripples else None,
               ripple_late_max=max(ripples[-2:]) if ripples else None)
    return out


def press_numbers(row: dict[str, str], press_s: float = PRESS_S, late_s: float = LATE_S,
                  along_m: float = 0.0) -> dict[str, Any]:
    """x0 pressed to the circle's mean ideal force and held, along_m (m) along the face from the reference
    point (+x for the default face): the contact loop's ripple early and late."""
    k = float(row["k_npm"])
    f_mean = float(row["sustained_mean_force_N"]) if row.get("sustained_mean_force_N") else 0.0
    depth = min(f_mean / k, MAX_PRESS_M) if k > 0 and f_mean > 0 else MAX_PRESS_M
    depth = max(depth, F_SUSTAINED_MIN_N / k) if k > 0 else depth
    duration = APPROACH_S + press_s
    cell = _cell_of(row, duration, task="probe")
    rig, ctrl, _prof, bar, _m_n, M = cell_setup(cell)
    start = ProbeProfile().start_m
    face_y = float(rig.barrier.point_m[1])
    prof = ProbeProfile(start_m=start, press_m=(start[0] + along_m, face_y + depth), approach_s=APPROACH_S,
                        hold_s=press_s + 1.0, slide_velocity_mps=(0.0, 0.0))
    run = run_embedded(rig, ctrl, prof, duration)
    out: dict[str, Any] = {"press_along_m": along_m, "press_depth_m": depth, "press_error": run.error or None}
    t = run.t
    if t.size < 2 or run.error:
        return out
    n = bar.n
    fn = run.force @ n
    dt = float(np.median(np.diff(t)))
    lam = k * depth
    t_settle = APPROACH_S + SETTLE_S

    def ripple(mask: np.ndarray) -> float | None:
        if mask.sum() < 16:
            return None
        idx = np.flatnonzero(mask)
        ts, fs = t[idx[0]:idx[-1] + 1], fn[idx[0]:idx[-1] + 1]
        return (rms(fs - moving_average(ts, fs, TREND_S)) or 0.0) / lam

    early = (t >= t_settle) & (t < t_settle + 2.0)
    late = t >= t[-1] - late_s
    out["ripple_early"] = ripple(early)
    out["ripple_late"] = ripple(late)
    out["press_mean_force_n"] = float(np.mean(fn[late]))
    eps = contact_episodes(t, run.contact_force @ n, CONTACT_ON_N, CONTACT_OFF_N, 2 * dt)
    out["losses_late"] = sum(1 for _a, b in eps if t[-1] - late_s <= b < t[-1])
    idx = np.flatnonzero(late)
    r = fn[idx] - moving_average(t[idx], fn[idx], TREND_S)
    spec = np.abs(np.fft.rfft(r * np.hanning(r.size))) ** 2
    spec[0] = 0.0
    i = int(np.argmax(spec))
    out["press_peak_hz"] = float(np.fft.rfftfreq(r.size, dt)[i])
    tot = float(spec.sum())
    out["press_peak_share"] = float(spec[max(i - 1, 0):i + 2].sum() / tot) if tot > 0 else None
    return out


def long_row(row: dict[str, str], along_m: float = 0.0, circle: bool = True) -> dict[str, Any]:
    """A table row's long runs (circle, unless circle is False, and press), with the row's cell, label and
    prediction."""
    out: dict[str, Any] = {c: row.get(c) for c in LONG_COLUMNS if c in row}
    if circle:
        out.update(circle_numbers(row))
    out.update(press_numbers(row, along_m=along_m))
    return out


def _long_row_args(args: tuple[dict[str, str], float, bool]) -> dict[str, Any]:
    return long_row(*args)


def select(rows: Sequence[dict[str, str]], which: str) -> list[dict[str, str]]:
    """The rows to run: 'disagree' (stable or not), 'all', or 'agree'; circle cells of built-in laws only."""
    if which not in ("disagree", "agree", "all"):
        raise ValueError(f"which: must be disagree, agree or all, got {which!r}")
    keep = []
    for r in rows:
        if r.get("task") != "circle" or not r.get("predicted") or r.get("label") in ("", "error"):
            continue
        dis = (r["label"] == "stable") != (r["predicted"] == "stable")
        if which == "all" or (which == "disagree") == dis:
            keep.append(r)
    return keep


def _g(v: str) -> str:
    """A number as --cells writes it: 65.67, 0, 1000 (no trailing .0)."""
    return f"{float(v or 0.0):g}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("table", help="a sweep.csv")
    ap.add_argument("--out", required=True, help="directory for longruns.csv")
    ap.add_argument("--which", default="disagree", choices=("disagree", "agree", "all"))
    ap.add_argument("--every", type=int, default=1, help="every n-th selected row (a sample), default 1")
    ap.add_argument("--cells", default="", help="only these cells: law:ff:env_k:K:B:ratio[,...] (ff on/off)")
    ap.add_argument("--press-along", type=float, default=0.0, help="the press point along the face from the "
                    "reference point, m (default 0)")
    ap.add_argument("--press-only", action="store_true", help="the press alone, not the long circle")
    ap.add_argument("--name", default="", help="the output file's name (default longruns[_WHICH].csv)")
    ap.add_argument("-j", type=int, default=1, help="worker processes")
    a = ap.parse_args(argv)
    if a.every < 1 or a.j < 1:
        print("longruns: --every and -j must be >= 1", file=sys.stderr)
        return 2
    with open(a.table, newline="") as fh:
        rows = select(list(csv.DictReader(fh)), a.which)
    if a.cells:
        want = {tuple(c.split(":")) for c in a.cells.split(",")}
        rows = [r for r in rows if (r["law"], "on" if r["force_feedback"] == "true" else "off",
                                    _g(r["env_k_npm"]), _g(r["k_npm"]), _g(r["b_nspm"]), _g(r["m_ratio"])) in want]
    rows = rows[::a.every]
    d = Path(a.out)
    d.mkdir(parents=True, exist_ok=True)
    name = a.name or ("longruns.csv" if a.which == "disagree" else f"longruns_{a.which}.csv")
    n = 0
    with open(d / name, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=LONG_COLUMNS, extrasaction="ignore")
        w.writeheader()
        # rows written as they finish, in the table's order: an interrupted study keeps what it ran
        if a.j > 1:
            with mp.get_context("spawn").Pool(a.j) as pool:
                for r in pool.imap(_long_row_args, [(r, a.press_along, not a.press_only) for r in rows], chunksize=1):
                    w.writerow({k: ("" if v is None else v) for k, v in r.items()})
                    fh.flush()
                    n += 1
        else:
            for row in rows:
                r = long_row(row, a.press_along, not a.press_only)
                w.writerow({k: ("" if v is None else v) for k, v in r.items()})
                fh.flush()
                n += 1
    print(f"longruns: {n} cells -> {d / name}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
