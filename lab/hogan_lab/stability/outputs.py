"""The sweep's outputs: the table (sweep.csv), its summary (summary.json) and the heat maps, written from
the rows in a fixed order, so a resumed sweep writes the same files as an uninterrupted one."""
from __future__ import annotations

import csv
import dataclasses
import io
import json
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from impedance_controller.laws import DEFAULT_LAW, LAWS

from hogan_lab.base.nodeparams import default_params
from hogan_lab.stability import axes as axes_mod
from hogan_lab.stability.cells import (DURATION_S, LAW_ORDER, TABLE_COLUMNS, TASKS, Cell, cell_setup,
                                      contact_alternatives, free_alternatives)
from hogan_lab.stability.inprocess import configs
from hogan_lab.stability.sampled import MARGINAL_TOL, OneDofLoop, radius_grid, rig_loop_params


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def axis_names(rows: Iterable[dict[str, Any]]) -> list[str]:
    """The --axis names the rows carry (columns of their own), in a fixed order."""
    own = (*axes_mod.SECTIONS, "interface", "node")  # node.: a black-box controller's own (--node-axis)
    names = {k for r in rows for k in r if "." in k and k.partition(".")[0] in own}
    return sorted(names)


def columns(rows: Sequence[dict[str, Any]]) -> tuple[str, ...]:
    """TABLE_COLUMNS with a column per axis after the cell's own parameters (none without axes)."""
    i = TABLE_COLUMNS.index("label")
    return TABLE_COLUMNS[:i] + tuple(axis_names(rows)) + TABLE_COLUMNS[i:]


def _axis_key(v: Any) -> tuple[int, Any]:
    """Sort key of an axis value: numbers by value, then anything else by its text."""
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return (0, float(v))
    return (1, json.dumps(v, sort_keys=True, default=str))


def law_rank(law: str) -> tuple[int, str]:
    """Table order of a law: the built-in ones in LAW_ORDER, then plugins by name."""
    return (LAW_ORDER.index(law), "") if law in LAW_ORDER else (len(LAW_ORDER), law)


def table_csv(rows: Iterable[dict[str, Any]]) -> str:
    """The table as CSV text: columns(rows), rows sorted by (law, axes, environment, task, ff, M/m_n, B, K)
    (a row without a law is eq. 23's)."""
    rows = [{**r, "law": _law(r)} for r in rows]
    cols = columns(rows)
    names = axis_names(rows)
    order = sorted(rows, key=lambda r: (law_rank(r["law"]), [_axis_key(r.get(n)) for n in names],
                                        r.get("env_k_npm") or 0.0, TASKS.index(r["task"]),
                                        not r["force_feedback"], r["m_ratio"], r["b_nspm"], r["k_npm"]))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in order:
        w.writerow([_fmt(r.get(c)) for c in cols])
    return buf.getvalue()


def _law(row: dict[str, Any]) -> str:
    """A row's law (a row without one is eq. 23's, the default: the law column is optional in the cache)."""
    return row.get("law") or DEFAULT_LAW


def row_setting(row: dict[str, Any], names: Sequence[str]) -> tuple[tuple[str, Any], ...]:
    """A row's axis values as a Setting (lists back to tuples)."""
    return tuple((n, tuple(row[n]) if isinstance(row.get(n), list) else row.get(n)) for n in names if n in row)


def summary(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Counts of labels and the agreement with the analysis, per task and force feedback (eq. 23:
    'task/ff=on'; another law: 'law:task/ff=on' and 'law:all')."""
    out: dict[str, Any] = {"cells": len(rows)}
    groups: dict[str, list[dict[str, Any]]] = {}
    names = axis_names(rows)
    for r in rows:
        pre = "" if _law(r) == DEFAULT_LAW else f"{_law(r)}:"
        setting = row_setting(r, names)
        if setting:  # an --axis value: its own groups
            pre = f"{pre}{axes_mod.label(setting)}:"
        if r.get("env_k_npm"):  # a mounted barrier: its own groups
            pre = f"{pre}env={r['env_k_npm']:g}:"
        groups.setdefault(f"{pre}{r['task']}/ff={'on' if r['force_feedback'] else 'off'}", []).append(r)
        if pre:
            groups.setdefault(f"{pre}all", []).append(r)
    groups["all"] = list(rows)
    for g, rs in groups.items():
        lab = [r["label"] for r in rs]
        ok = [r for r in rs if r.get("predicted")]
        out[g] = {
            "cells": len(rs),
            **{f"n_{name}": lab.count(name) for name in ("stable", "chattering", "divergent", "error")},
            "agree_3way": (sum(r["predicted"] == r["label"] for r in ok) / len(ok)) if ok else None,
            "agree_stable_or_not": (sum((r["predicted"] == "stable") == (r["label"] == "stable") for r in ok) / len(ok))
            if ok else None,
        }
    return out


_COLORS = {"stable": "#4daf4a", "chattering": "#ff9f1c", "divergent": "#e41a1c", "error": "#777777"}
_LABELS = ("stable", "chattering", "divergent", "error")  # the maps' colour indices


def write_maps(rows: Sequence[dict[str, Any]], out_dir: str | Path, analysis_points: int = 60) -> list[Path]:
    """One heat map per law, environment and task (map_<task>.png for eq. 23 on the rigid barrier,
    map_<law>_<task>.png for another law, with _envk<N/m> for a mounted barrier): rows = force feedback
    on / off, columns = M / m_n; cells coloured by the measured label; lines: the law's sampled-data
    analysis' boundaries (spectral radius 1) of free motion (dashed) and of contact (solid), for that
    environment; x = cells where the analysis predicts another label."""
    import matplotlib  # heavy, and only the maps need it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # the analysis' boundaries are drawn for the packages' default rig and controller, in each environment
    rig0 = default_params("rig_sim")
    _, ctrl0, _ = configs()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    envs = sorted({r.get("env_k_npm") or 0.0 for r in rows})
    ax_names = axis_names(rows)
    settings = sorted({row_setting(r, ax_names) for r in rows}, key=lambda st: [_axis_key(v) for _n, v in st])
    laws = sorted({_law(r) for r in rows}, key=law_rank)
    for law, setting, env_k, task in [(lw, st, ek, tk) for lw in laws for st in settings for ek in envs
                                      for tk in TASKS]:
        rs = [r for r in rows if r["task"] == task and _law(r) == law and (r.get("env_k_npm") or 0.0) == env_k
              and row_setting(r, ax_names) == setting]
        if not rs:
            continue
        fig = _map_figure(rs, law, setting, env_k, task, rig0, ctrl0, analysis_points)
        p = out / _map_file(law, setting, env_k, task)
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


def _map_loop_params(env_k: float, setting: tuple[tuple[str, Any], ...]) -> dict[str, Any]:
    """sampled.rig_loop_params of the default rig and controller with a map's environment and axis values."""
    ax = axes_mod.expand(tuple((n, v) for n, v in setting if not n.startswith("node.")))  # node.: a black box's
    rig = {**default_params("rig_sim"), **ax["rig"]}
    if env_k:
        rig = {**rig, "barrier.mount_stiffness_npm": env_k}
    return rig_loop_params(rig, {**default_params("impedance_controller"), **ax["controller"]})


def _map_figure(rs: Sequence[dict[str, Any]], law: str, setting: tuple[tuple[str, Any], ...], env_k: float,
                task: str, rig0: dict[str, Any], ctrl0: Any, analysis_points: int) -> Any:
    """The figure of one map: a panel per force feedback (rows) and M / m_n (columns), legend, title."""
    import matplotlib.pyplot as plt  # heavy, see write_maps
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    loop_kw = _map_loop_params(env_k, setting)
    tip_mass_kg = loop_kw.pop("tip_mass_kg")
    analysed = law in LAWS  # the sampled-data analysis knows the built-in laws only
    cmap = ListedColormap([_COLORS[n] for n in _LABELS])
    ks = sorted({r["k_npm"] for r in rs})
    bs = sorted({r["b_nspm"] for r in rs})
    ratios = sorted({r["m_ratio"] for r in rs})
    ffs = [f for f in (True, False) if any(r["force_feedback"] == f for r in rs)]
    # at least 7.5 in wide: a one-panel map (jt_pd) keeps its title and legend
    size = (max(2.6 * len(ratios) + 1.0, 7.5), 2.6 * len(ffs) + 0.8)
    fig, axes = plt.subplots(len(ffs), len(ratios), figsize=size, squeeze=False, sharex=True, sharey=True)
    kf = np.geomspace(min(ks) * 0.8, max(ks) * 1.25, analysis_points)
    b_lo = 0.5 * min([b for b in bs if b > 0] or [0.1])
    bf = np.concatenate([[0.0], np.geomspace(b_lo, max(max(bs), b_lo) * 1.25, analysis_points)])
    # axis coordinates: cell index, interpolated in log K and in B (piecewise linear)
    kx = (np.interp(np.log(kf), np.log(ks), np.arange(len(ks)), left=-0.5, right=len(ks) - 0.5)
          if len(ks) > 1 else np.zeros_like(kf))
    by = np.interp(bf, bs, np.arange(len(bs)), left=-0.5, right=len(bs) - 0.5) if len(bs) > 1 else np.zeros_like(bf)
    for i, ff in enumerate(ffs):
        for j, ratio in enumerate(ratios):
            ax = axes[i, j]
            _draw_labels(ax, [r for r in rs if r["force_feedback"] == ff and r["m_ratio"] == ratio], ks, bs, cmap)
            r0 = next(r for r in rs if r["m_ratio"] == ratio)
            m_n, M = r0["m_n_kg"], r0["m_kg"]
            if analysed and len(ks) > 1 and len(bs) > 1:
                free_loop = OneDofLoop(m_n, M, 1.0, 1.0, ff, False, tip_mass_kg=tip_mass_kg, law=law, **loop_kw)
                contact_loop = OneDofLoop(m_n, M, 1.0, 1.0, ff, True, tip_mass_kg=tip_mass_kg, law=law, **loop_kw)
                _draw_boundaries(ax, free_loop, contact_loop, free_alternatives(law, rig0, ctrl0), kf, bf, kx, by,
                                 _map_contact_alternatives(r0, setting))
            ax.set_xlim(-0.5, len(ks) - 0.5)
            ax.set_ylim(-0.5, len(bs) - 0.5)
            gain = f" (G={m_n / M - 1:+.2f})" if law == DEFAULT_LAW else ""  # G is eq. 23's force-feedback gain
            ax.set_title(f"M/m_n={ratio:g}{gain}\nff {'on' if ff else 'off'}", fontsize=8)
            ax.set_xticks(range(len(ks)))
            ax.set_xticklabels([f"{k:g}" for k in ks], rotation=90, fontsize=7)
            ax.set_yticks(range(len(bs)))
            ax.set_yticklabels([f"{b:g}" for b in bs], fontsize=7)
            if i == len(ffs) - 1:
                ax.set_xlabel("K, N/m", fontsize=8)
            if j == 0:
                ax.set_ylabel("B, N s/m", fontsize=8)
    handles = [Patch(color=_COLORS[n], label=n) for n in _LABELS[:3]]
    handles += [plt.Line2D([], [], color="k", ls="--", label="analysis: free motion |z|=1"),
                plt.Line2D([], [], color="b", ls="-", label="analysis: contact |z|=1"),
                plt.Line2D([], [], color="k", marker="x", ls="", label="analysis disagrees")]
    fig.legend(handles=handles, loc="lower center", ncol=6, fontsize=7, frameon=False)
    env = f"barrier on {env_k:g} N/m" if env_k else "rigid barrier"
    iface = (f"{1.0 / loop_kw['period_s']:.4g} Hz, {loop_kw['delay_s'] * 1e3:g} ms delay"
             + (f")\n({axes_mod.label(setting)}" if setting else ""))
    path = "a black box on the lockstep graph" if law.startswith("node:") else "embedded path"
    fig.suptitle(f"Measured stability, law {law}, {task} task, {env} ({path}, {iface})", fontsize=10)
    fig.tight_layout(rect=(0, 0.06, 1, 0.92 if setting else 0.95))
    return fig


def _draw_labels(ax: Any, rs: Sequence[dict[str, Any]], ks: list[float], bs: list[float], cmap: Any) -> None:
    """One panel's cells coloured by their measured label, x where the analysis predicts another one."""
    img = np.full((len(bs), len(ks)), np.nan)
    for r in rs:
        yi, xi = bs.index(r["b_nspm"]), ks.index(r["k_npm"])
        img[yi, xi] = _LABELS.index(r["label"]) if r["label"] in _LABELS else 3
        if r.get("predicted") and r["predicted"] != r["label"]:
            ax.plot(xi, yi, "kx", ms=6, mew=1.2)
    ax.imshow(img, origin="lower", cmap=cmap, vmin=-0.5, vmax=3.5, aspect="auto", interpolation="nearest")


def _map_contact_alternatives(r0: dict[str, Any], setting: tuple[tuple[str, Any], ...]) -> list[dict[str, float]]:
    """The contact loops along the face that a panel's cells were predicted with (cells.contact_alternatives)."""
    cell = Cell(r0["task"], bool(r0["force_feedback"]), float(r0["k_npm"]), float(r0["b_nspm"]), float(r0["m_ratio"]),
                float(r0.get("duration_s") or DURATION_S), float(r0.get("env_k_npm") or 0.0), r0["law"], setting)
    rig_cfg, ctrl_cfg, profile, barrier, _m_n, _M = cell_setup(cell)
    return contact_alternatives(rig_cfg, ctrl_cfg, profile, barrier, cell.duration_s)


def _draw_boundaries(ax: Any, free_loop: OneDofLoop, contact_loop: OneDofLoop, alternatives: list[dict[str, float]],
                     kf: np.ndarray, bf: np.ndarray, kx: np.ndarray, by: np.ndarray,
                     contact_alternatives: Sequence[dict[str, float]] = ()) -> None:
    """The analysis' boundaries over K = kf, B = bf, drawn at the panel's coordinates kx, by: free motion
    (the largest radius over the normal loop and its alternatives, dashed) and contact (the largest over
    the reference point's loop and the loops along the pressed face, solid)."""
    free = radius_grid(free_loop, kf, bf)
    for alt in alternatives:
        free = np.maximum(free, radius_grid(dataclasses.replace(free_loop, **alt), kf, bf))
    cont = radius_grid(contact_loop, kf, bf)
    for alt in contact_alternatives:
        cont = np.maximum(cont, radius_grid(dataclasses.replace(contact_loop, **alt), kf, bf))
    X, Y = np.meshgrid(kx, by)
    # the boundary predicted_label uses (a marginal |z| = 1, e.g. an undamped reference, is not one)
    edge = [1.0 + MARGINAL_TOL]
    ax.contour(X, Y, free, levels=edge, colors="k", linestyles="--", linewidths=1.2)
    ax.contour(X, Y, cont, levels=edge, colors="b", linestyles="-", linewidths=1.2)


def _map_file(law: str, setting: tuple[tuple[str, Any], ...], env_k: float, task: str) -> str:
    """map_<task>.png (eq. 23, rigid barrier), map_<law>_<task>, then _<axis values>, _envk<N/m>."""
    law_stem = law if law in LAWS else "".join(c if c.isalnum() else "_" for c in law)
    stem = f"map_{task}" if law == DEFAULT_LAW else f"map_{law_stem}_{task}"
    if setting:
        stem += "_" + "".join(c if c.isalnum() or c in "=.-" else "_" for c in axes_mod.label(setting))
    return f"{stem}_envk{env_k:g}.png" if env_k else f"{stem}.png"


def write_outputs(rows: Sequence[dict[str, Any]], out_dir: str | Path, figures: bool = True) -> dict[str, Path]:
    """sweep.csv, summary.json and (optionally) the maps under out_dir."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"table": out / "sweep.csv", "summary": out / "summary.json"}
    paths["table"].write_text(table_csv(rows))
    paths["summary"].write_text(json.dumps(summary(rows), indent=2))
    if figures:
        for p in write_maps(rows, out):
            paths[p.stem] = p
    return paths
