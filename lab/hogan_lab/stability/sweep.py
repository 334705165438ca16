"""Stability sweep on the embedded path: a grid over K, B and M / m_n, force feedback on and off,
on the circle task and the press-and-slide probe; table, heat maps, and the sampled-data analysis
drawn over them.

    python -m hogan_lab.stability.sweep                        # the default map, all cores
    python -m hogan_lab.stability.sweep --grid small -j 2      # a few cells
    hogan-sweep ...                                  # the same, as a console script
    hogan-sweep --scheduler tcp://HOST:8786          # the cells on a running Dask cluster
    hogan-sweep --dask local:2                       # on a Dask LocalCluster of 2 workers here
    hogan-sweep --controller-executable examples/jt_controller.py --k-param K_npm --b-param B_nspm \
        --k 65.67,200,1000 --b 1,3,10                # anyone's controller node, a black box (stability.blackbox)

Each cell (stability.cells) runs the rig and controller cores in one process (stability.inprocess), is
labelled by stability.criterion.classify, and predicted by stability.sampled. Finished cells are cached as
one JSON per cell in the cache folder (stability.cache), named by a hash of the cell's full parameters
(rig, controller, task, duration, criterion version), so an interrupted sweep resumes where it
stopped and a changed parameter never reuses a stale result. The table is written from the
cached rows in a fixed order (stability.outputs), so a resumed sweep writes the same table as an
uninterrupted one. The cells run on a local process pool (default, stability.runner) or on Dask
distributed (--scheduler, stability.dask_backend); either way the rows come back to this process, which
alone writes the cache, so the two backends share it.

M is set as a ratio to m_n = 1 / (n^T Ma^-1 n), the arm's end-point inertia along the barrier
normal at the contact configuration (0, 0.40) m (hogan_lab.stability.inprocess.reference_normal_inertia).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from impedance_controller.laws import DEFAULT_LAW, LAWS
from impedance_controller.params import parse_law_params

from hogan_lab.stability import axes as axes_mod
from hogan_lab.stability import blackbox
from hogan_lab.stability.cells import (DEFAULT_B, DEFAULT_K, DEFAULT_RATIO, DURATION_S, LAW_ORDER, SMALL_B, SMALL_K,
                                       SMALL_RATIO, TASKS, Cell, cell_setup, grid)
from hogan_lab.stability.dask_backend import CONNECT_TIMEOUT_S, BackendError, parse_scheduler
from hogan_lab.stability.outputs import summary, write_outputs
from hogan_lab.stability.runner import run_sweep

# The sweep's public entry points; the rest lives in the modules named in the docstring.
__all__ = ["Cell", "grid", "main", "run_sweep", "write_outputs"]

REPO_ROOT = Path(__file__).resolve().parents[3]


def _floats(s: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in s.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {s!r}") from None


def _frac(v: float | None) -> str:
    return "-" if v is None else f"{v:.3f}"


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hogan-sweep", description=__doc__.split("\n\n")[0])
    ap.add_argument("--grid", choices=("default", "small"), default="default",
                    help="preset grid (overridden by --k/--b/--ratio)")
    ap.add_argument("--k", type=_floats, help="K values, N/m, comma-separated")
    ap.add_argument("--b", type=_floats, help="B values, N s/m, comma-separated")
    ap.add_argument("--ratio", type=_floats, help="M / m_n values, comma-separated")
    ap.add_argument("--tasks", default=None, help=f"{','.join(TASKS)} (default: both; a black box: circle only)")
    ap.add_argument("--ff", default="on,off", help="force feedback: on,off")
    ap.add_argument("--duration", type=float, default=DURATION_S, help="simulated run length, s")
    ap.add_argument("--env-k", type=_floats, default=(0.0,),
                    help="environment: barrier mount stiffnesses along the normal, N/m, comma-separated; 0 or inf = "
                         "rigid (default); the mount's mass and damping are rig_sim's barrier.mount_* defaults")
    ap.add_argument("--law", default=DEFAULT_LAW,
                    help=f"control laws, comma-separated: {','.join(LAW_ORDER)} (default {DEFAULT_LAW}), an entry "
                         "point of the group hogan.laws or an import path package.module:Class; jt_pd has no M and no "
                         "force feedback: its cells are M / m_n = 1, force feedback off")
    ap.add_argument("--law-params", default="", metavar="JSON",
                    help="the plugin laws' own parameters, one JSON object (their law_params)")
    ap.add_argument("--axis", action="append", default=[], metavar="SECTION.NAME=v1,v2",
                    help="another axis over any node parameter (rig., controller., trajectory.) or interface knob "
                         "(interface.period_s: cycle, one-cycle delay, controller rate; interface.delay_s); "
                         "repeatable; values are YAML, each checked by the node's spec before any cell runs")
    bb = ap.add_argument_group("a black-box controller (stability.blackbox): its own node, its own process, on "
                               "the lockstep graph; --k/--b/--grid, --axis rig./trajectory. and --duration apply")
    bb.add_argument("--controller-executable", metavar="PATH_OR_NAME", default=None,
                    help="the controller to sweep: a console script name, a Python file or an executable; "
                         "started with --ros-args --params-file (use_sim_time: true) and set over its parameter "
                         "service")
    bb.add_argument("--controller-node", metavar="NAME", default=None,
                    help="its node's name (default: the executable's file name without .py)")
    bb.add_argument("--k-param", metavar="NAME", default=None,
                    help="the controller's parameter of the target stiffness K, N/m, a float: --k's values go there")
    bb.add_argument("--b-param", metavar="NAME", default=None,
                    help="the controller's parameter of the target damping B, N s/m, a float: --b's values go there")
    bb.add_argument("--node-axis", action="append", default=[], metavar="NAME=v1,v2",
                    help="another axis over one of the controller's own parameters (values YAML); repeatable")
    ap.add_argument("-j", "--jobs", type=int, default=None,
                    help="worker processes of the local pool (default: all cores)")
    ap.add_argument("--scheduler", "--dask", dest="scheduler", metavar="tcp://HOST:PORT|local:N", default=None,
                    help="run the cells on Dask distributed: a running scheduler's address, or local:N for a "
                         "LocalCluster of N worker processes on 127.0.0.1 (default: the local pool)")
    ap.add_argument("--connect-timeout", type=float, default=CONNECT_TIMEOUT_S,
                    help="with --scheduler: longest wait for the scheduler and its first worker, s")
    ap.add_argument("--cache", default=str(REPO_ROOT / "results" / "sweep_cache"),
                    help="cache folder (one JSON per cell)")
    ap.add_argument("-o", "--out", default=str(REPO_ROOT / "results" / "sweep"), help="folder for the table and maps")
    ap.add_argument("--no-figures", action="store_true", help="table and summary only")
    ap.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    return ap


def _blackbox_cells(a: argparse.Namespace) -> list[blackbox.BlackBoxCell]:
    """The black-box grid the arguments ask for; ValueError naming a bad one."""
    embedded_only = [opt for opt, given in (("--ratio", a.ratio), ("--ff", a.ff != "on,off"),
                                            ("--law", a.law != DEFAULT_LAW), ("--law-params", a.law_params),
                                            ("--env-k", tuple(a.env_k) != (0.0,))) if given]
    if embedded_only:
        raise ValueError(f"{', '.join(embedded_only)}: embedded cells only (a black box's law is its own)")
    if a.tasks is not None and [t.strip() for t in a.tasks.split(",") if t.strip()] != [blackbox.TASK]:
        raise ValueError(f"--tasks {a.tasks}: a black box runs the {blackbox.TASK} task only (trajectory_virtual's; "
                         "the probe's x0 is the embedded path's own)")
    if not (a.k_param and a.b_param):
        raise ValueError("--controller-executable needs --k-param and --b-param: the controller's parameters "
                         "that --k and --b set and the criterion's ideal uses")
    small = a.grid == "small"
    node = a.controller_node or Path(a.controller_executable).name.removesuffix(".py")
    return blackbox.blackbox_grid(a.controller_executable, node, a.k_param, a.b_param,
                                  a.k or (SMALL_K if small else DEFAULT_K), a.b or (SMALL_B if small else DEFAULT_B),
                                  [blackbox.parse_node_axis(s) for s in a.node_axis],
                                  [axes_mod.parse_axis(spec) for spec in a.axis], a.duration)


def _cells(a: argparse.Namespace) -> list[Any]:
    """The grid the arguments ask for; KeyError or ValueError naming a bad one."""
    if a.controller_executable is not None:
        return _blackbox_cells(a)
    given = [o for o, v in (("--controller-node", a.controller_node), ("--k-param", a.k_param),
                            ("--b-param", a.b_param), ("--node-axis", a.node_axis)) if v]
    if given:
        raise ValueError(f"{', '.join(given)}: need --controller-executable")
    small = a.grid == "small"
    tasks = tuple(t.strip() for t in (a.tasks or ",".join(TASKS)).split(",") if t.strip())
    ffmap = {"on": True, "off": False}
    ffs = tuple(ffmap[f.strip()] for f in a.ff.split(",") if f.strip())
    laws = tuple(lw.strip() for lw in a.law.split(",") if lw.strip())
    law_params = ""
    if a.law_params:
        law_params = json.dumps(parse_law_params(a.law_params), sort_keys=True)
        if all(lw in LAWS for lw in laws):
            raise ValueError("--law-params: only a plugin law takes parameters of its own")
    ax = [axes_mod.parse_axis(spec) for spec in a.axis]
    cells = grid(tasks, ffs, a.k or (SMALL_K if small else DEFAULT_K), a.b or (SMALL_B if small else DEFAULT_B),
                 a.ratio or (SMALL_RATIO if small else DEFAULT_RATIO), a.duration, a.env_k, laws, ax, law_params)
    for lw in sorted(set(laws) - set(LAWS)):  # a plugin must accept its parameters before any cell runs
        cell_setup(next(c for c in cells if c.law == lw))
    return cells


def _check_backend(a: argparse.Namespace) -> None:
    """ValueError if --scheduler, -j and --connect-timeout do not go together."""
    if a.scheduler is None:
        return
    parse_scheduler(a.scheduler)
    if a.jobs is not None:
        raise ValueError("-j sizes the local pool; with --scheduler the cluster's workers run the cells")
    if not (math.isfinite(a.connect_timeout) and a.connect_timeout > 0):
        raise ValueError(f"--connect-timeout: must be finite and > 0 s, got {a.connect_timeout}")


def _print_summary(rows: list[dict[str, Any]], paths: dict[str, Path], wall_s: float) -> None:
    print(f"{len(rows)} cells in {wall_s:.1f} s wall")
    for g, v in summary(rows).items():
        if isinstance(v, dict):
            print(f"  {g:<18} stable {v['n_stable']:4d}  chattering {v['n_chattering']:4d}  "
                  f"divergent {v['n_divergent']:4d}"
                  f"  error {v['n_error']:3d}  agree {_frac(v['agree_3way'])} "
                  f"(stable/not {_frac(v['agree_stable_or_not'])})")
    for name, p in paths.items():
        print(f"{name}: {p}")


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    try:
        cells = _cells(a)
    except (KeyError, ValueError) as exc:
        print(f"hogan-sweep: bad grid: {exc}", file=sys.stderr)
        return 2
    try:
        _check_backend(a)
    except ValueError as exc:
        print(f"hogan-sweep: {exc}", file=sys.stderr)
        return 2
    t0 = time.monotonic()
    try:
        rows = run_sweep(cells, a.cache, a.jobs, progress=not a.quiet, scheduler=a.scheduler,
                         connect_timeout_s=a.connect_timeout)
    except KeyboardInterrupt:
        print("\nhogan-sweep: interrupted; finished cells are cached, run again to resume", file=sys.stderr)
        return 130
    except BackendError as exc:
        print(f"hogan-sweep: {exc}", file=sys.stderr)
        return 2
    paths = write_outputs(rows, a.out, figures=not a.no_figures)
    _print_summary(rows, paths, time.monotonic() - t0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
