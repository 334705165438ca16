"""Figures 2, 3 and 4 in the paper's layout (matplotlib, Agg; no pyplot state).

Each figure: the plan view on top (end-point path as a heavy line, virtual path
x0 as a light line, the barrier face with hatching on the barrier side, equal
aspect, metres) and the time history of the interface force below. The force
panel draws the force magnitude |F| (what the paper plots) as the heavy line
and the normal component F . n as a thin line; for a frictionless barrier they
differ only by the tangential (inertial, sensor) part. The ideal is overlaid
in grey, and the ideal's impact impulses (deltas) are drawn as arrows with
their value in N s.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from hogan_lab.analysis.ideal import Barrier, IdealResult
from hogan_lab.analysis.metrics import RunData

__all__ = ["plot_run", "figure_for_run", "figure_ideal", "figure_side_by_side", "DPI",
           "FIGSIZE_RUN_IN", "FIGSIZE_COLUMN_IN"]

DPI = 120
FIGSIZE_RUN_IN = (5.0, 6.5)  # one run: 600 x 780 px at DPI
FIGSIZE_COLUMN_IN = (4.2, 6.5)  # width per column, height, of the side-by-side figure
PLAN_MARGIN_M = 0.02  # around the paths in the plan view
IDEAL_GREY = "0.6"


def _as_run(run: RunData | IdealResult) -> tuple[RunData, IdealResult | None]:
    if isinstance(run, IdealResult):
        return RunData.from_ideal(run), run
    if isinstance(run, RunData):
        return run, None
    raise ValueError(f"run: expected a RunData or an IdealResult, got {type(run).__name__}")


def _plan_limits(paths: list[np.ndarray], barrier: Barrier) -> tuple[tuple[float, float], tuple[float, float]]:
    pts = np.vstack(paths + [barrier.p[None, :]])
    lo = pts.min(axis=0) - PLAN_MARGIN_M
    hi = pts.max(axis=0) + PLAN_MARGIN_M
    return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))


def _draw_barrier(ax: Axes, barrier: Barrier, xlim: tuple[float, float], ylim: tuple[float, float]) -> None:
    """The face as a heavy line across the view, hatched on the barrier's side."""
    span = 2.0 * max(xlim[1] - xlim[0], ylim[1] - ylim[0])
    p, tan, n = barrier.p, barrier.tangent, barrier.n
    a, b = p - span * tan, p + span * tan
    ax.plot([a[0], b[0]], [a[1], b[1]], color="k", lw=1.2, zorder=1)
    quad = np.array([a, b, b + 0.03 * n, a + 0.03 * n])  # a 3 cm band behind the face
    ax.fill(quad[:, 0], quad[:, 1], facecolor="none", edgecolor="0.4", hatch="////", lw=0.0, zorder=0)


def plot_run(ax_plan: Axes, ax_force: Axes, run: RunData | IdealResult, ideal: IdealResult | None = None,
             title: str | None = None, barrier: Barrier | None = None) -> None:
    """Draw one run (or the ideal itself) into a plan axis and a force axis.

    run: a RunData, or an IdealResult (then drawn as fig. 2, with its impulses).
    ideal: overlaid in grey on the force plot (and as a thin grey path).
    barrier: default the ideal's (default `Barrier()` without one); units m, N, s.
    """
    data, run_ideal = _as_run(run)
    ref = ideal
    if barrier is None:
        source = run_ideal if run_ideal is not None else ideal
        barrier = source.barrier if source is not None else Barrier()
    bar = barrier
    paths = [data.x, data.x0]
    xlim, ylim = _plan_limits(paths, bar)

    # Plan view.
    ax_plan.plot(data.x0[:, 0], data.x0[:, 1], color="0.45", lw=0.8, label="virtual path $x_0$", zorder=2)
    if ref is not None:
        ax_plan.plot(ref.x[:, 0], ref.x[:, 1], color=IDEAL_GREY, lw=3.0, alpha=0.6, label="ideal", zorder=2)
    ax_plan.plot(data.x[:, 0], data.x[:, 1], color="k", lw=2.0, label="end-point path", zorder=3)
    _draw_barrier(ax_plan, bar, xlim, ylim)
    ax_plan.set_xlim(*xlim)
    ax_plan.set_ylim(*ylim)
    ax_plan.set_aspect("equal", adjustable="box")
    ax_plan.set_xlabel("x [m]")
    ax_plan.set_ylabel("y [m]")
    ax_plan.legend(loc="center", fontsize=7, frameon=False)  # the circle's empty middle
    if title is None:
        title = data.label or ("ideal" if run_ideal is not None else "")
    ax_plan.set_title(title, fontsize=10)

    # Force history.
    n = bar.n
    if ref is not None:
        ax_force.plot(ref.t, np.linalg.norm(ref.force, axis=1), color=IDEAL_GREY, lw=3.0, alpha=0.6,
                      label="ideal |F|", zorder=1)
    ax_force.plot(data.t, np.linalg.norm(data.force, axis=1), color="k", lw=1.5, label="|F|", zorder=3)
    ax_force.plot(data.t, data.force @ n, color="tab:blue", lw=0.7, label="$F \\cdot n$", zorder=2)
    ax_force.axhline(0.0, color="0.3", lw=0.5)
    if run_ideal is not None and run_ideal.impacts:
        # A delta has no height: draw it as an arrow reaching above the continuous force.
        top = max(float(np.linalg.norm(run_ideal.force, axis=1).max()), 1.0) * 1.15
        for t_i, P in run_ideal.impacts:
            ax_force.annotate("", xy=(t_i, top), xytext=(t_i, 0.0),
                              arrowprops=dict(arrowstyle="-|>", color="tab:red", lw=1.5))
            ax_force.text(t_i, top, f" impulse\n {P:.3f} N s", color="tab:red", fontsize=7, va="top", ha="left")
        ax_force.set_ylim(top=top * 1.1)
    if ref is not None and len(ref.schedule) > 1:
        # The ideal's impedance changed during the run (a parameter set live): mark each change.
        for k, (t_c, M_c, B_c, K_c) in enumerate(ref.schedule[1:], start=1):
            ax_force.axvline(t_c, color="tab:purple", lw=0.8, ls="--", zorder=1,
                             label="impedance changed" if k == 1 else None)
            ax_force.text(t_c, 0.98, f" K {K_c[0, 0]:.4g}, B {B_c[0, 0]:.4g}, M {M_c[0, 0]:.4g}",
                          transform=ax_force.get_xaxis_transform(), color="tab:purple", fontsize=6,
                          va="top", ha="left")
    ax_force.set_xlim(float(data.t[0]), float(data.t[-1]))
    ax_force.set_xlabel("time [s]")
    ax_force.set_ylabel("interface force [N]")
    ax_force.legend(loc="upper right", fontsize=7, frameon=False)


def _new_figure(size: tuple[float, float]) -> Figure:
    return Figure(figsize=size, dpi=DPI, layout="constrained")


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, format="png")
    return path


def figure_for_run(run: RunData | IdealResult, ideal: IdealResult | None, title: str | None,
                   path: str | Path) -> Path:
    """One run in the paper's layout (plan on top, force below), written as PNG; returns the path."""
    fig = _new_figure(FIGSIZE_RUN_IN)
    ax_plan, ax_force = fig.subplots(2, 1, height_ratios=[1.25, 1.0])
    plot_run(ax_plan, ax_force, run, ideal, title)
    return _save(fig, path)


def figure_ideal(ideal: IdealResult, path: str | Path, title: str = "Fig. 2: ideal") -> Path:
    """Fig. 2: the target impedance against the barrier, with the impact impulse(s) marked."""
    return figure_for_run(ideal, None, title, path)


def figure_side_by_side(ideal: IdealResult, runs: Mapping[str, RunData], path: str | Path,
                        ideal_title: str = "Fig. 2: ideal") -> Path:
    """The ideal and each run (e.g. fig. 3, fig. 4) in columns with shared axes per row."""
    if not isinstance(ideal, IdealResult):
        raise ValueError(f"ideal: expected an IdealResult, got {type(ideal).__name__}")
    cols = 1 + len(runs)
    fig = _new_figure((FIGSIZE_COLUMN_IN[0] * cols, FIGSIZE_COLUMN_IN[1]))
    axes = fig.subplots(2, cols, sharex="row", sharey="row", height_ratios=[1.25, 1.0], squeeze=False)
    plot_run(axes[0, 0], axes[1, 0], ideal, None, ideal_title)
    for c, (label, run) in enumerate(runs.items(), start=1):
        if not isinstance(run, RunData):
            raise ValueError(f"runs[{label!r}]: expected a RunData, got {type(run).__name__}")
        plot_run(axes[0, c], axes[1, c], run, ideal, label)
    # Shared axes: one common view over all columns.
    xs = [ideal.x, ideal.x0] + [r.x for r in runs.values()] + [r.x0 for r in runs.values()]
    xlim, ylim = _plan_limits(xs, ideal.barrier)
    axes[0, 0].set_xlim(*xlim)
    axes[0, 0].set_ylim(*ylim)
    fmax = max([float(np.linalg.norm(ideal.force, axis=1).max())]
               + [float(np.linalg.norm(r.force, axis=1).max()) for r in runs.values()] + [1.0])
    axes[1, 0].set_ylim(min(-0.05 * fmax, float(min([(r.force @ ideal.barrier.n).min() for r in runs.values()]
                                                     + [0.0]))) * 1.1, fmax * 1.3)
    for c in range(1, cols):
        axes[0, c].set_ylabel("")
        axes[1, c].set_ylabel("")
    return _save(fig, path)
