"""Benchmark of the stability sweep: cells per second per core on the embedded path beside the
physics-only rate of the same cells, at the LSI-11's T = 9 ms and at T = 1 ms, the pool, Dask
distributed (a LocalCluster on this machine), a per-part breakdown of one cell, and the wall time
of the full default map.

    .venv/bin/python benchmarks/bench_sweep.py [--cells 24] [--jobs 2] [--duration 5] [--no-dask]
    .venv/bin/python benchmarks/bench_sweep.py --full-map        # also the 1080-cell default map, once
    .venv/bin/python benchmarks/bench_sweep.py --breakdown-only  # the per-part table of one cell alone
    .venv/bin/python benchmarks/bench_sweep.py --rates-only      # serial and physics-only, 9 ms and 1 ms

Cells: --cells of the default grid drawn at random (seed 0, the same every run): every K, B, M/m_n,
task and force feedback in its share, divergent cells as often as in the map itself.

Rows, each from an empty cache: one cell at a time in this process (the embedded path + the
criterion + the analysis); the physics-only rate of the same cells: 1 / (the pymunk stepping of a
cell, Mechanism.run, timed inside the same cells' runs), the limit the embedded path approaches;
the pool of --jobs workers (spawn start-up included); `--dask local:N` as hogan-sweep runs it
(LocalCluster start-up and shut-down included); a running LocalCluster whose workers have already
imported the project; a resume with every cell cached; and the round trip of a trivial task on the
running cluster. Overhead per cell = workers x wall / cells minus the mean time of one cell (its
run_cell wall time, measured in the worker): the worker time per cell spent on anything but the
cell (start-up, transport, the cache, idle workers at the end of the grid).

Per core: cells per CPU second of the serial process, and the physics-only rate per CPU second of
the stepping (the thread's CPU clock), so that other work on a shared machine does not count; the
wall-clock rates are printed beside them (equal on an idle machine).

T = 1 ms: the same cells with `interface.period_s=0.001` (stability.axes: the rig's cycle and D/A
delay, the controller's rate and velocity period; the physics step stays the default's, 4 sub-steps
a cycle instead of 36): 5000 controller cycles a cell instead of 556 for the same physics, so the
share of the physics-only rate there says what the per-cycle Python costs. Serial and physics-only
rows as at 9 ms, per CPU second, with the 1-minute load beside them.

Breakdown: one default cell (circle, ff on, K = 65.67 N/m, B = 3 N s/m, M/m_n = 2) run with a timer
around each part, exclusive CPU times (a part's own time without the parts it calls), the cell new
to its process as in a sweep (its set-up and the ideal's step not memoised yet). The timers cost
about 1 us per call (several ms per cell, in the parts' times); the untimed cell is printed beside.
Run it against another checkout (PYTHONPATH=<checkout's lab and src/* packages>) for a before/after.

Targets: >= 3 cells/s per core for the default grid (goal: 80 % of the physics-only
rate); the full default map under 3 minutes on 2 cores.
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import logging
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

# this process runs cells as a pool worker does: one BLAS thread (runner.WORKER_ENV), set before numpy loads
for _k, _v in (("OPENBLAS_NUM_THREADS", "1"), ("OMP_NUM_THREADS", "1"), ("MKL_NUM_THREADS", "1")):
    os.environ.setdefault(_k, _v)

from hogan_lab.stability import cells as sweep_cells  # noqa: E402
from hogan_lab.stability.cache import write_json  # noqa: E402
from hogan_lab.stability.cells import DURATION_S, Cell, grid  # noqa: E402
from hogan_lab.stability.outputs import table_csv  # noqa: E402
from hogan_lab.stability.runner import run_sweep  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
CELLS_PER_S_TARGET = 3.0   # per core, default grid
PHYSICS_FRACTION_GOAL = 0.8  # of the physics-only rate
FULL_MAP_TARGET_S = 180.0  # the default map on 2 cores
BREAKDOWN_CELL = Cell("circle", True, 65.67, 3.0, 2.0)
FAST_PERIOD_S = 0.001  # T of the second set of rates: a 1 kHz controller (interface.period_s)


def bench_cells(n: int, duration_s: float = DURATION_S) -> list[Cell]:
    """n cells of the default grid drawn without replacement (seed 0), in grid order: every K, B, M/m_n,
    task and force feedback has its share (a fixed stride would hit one K only: the grid's K runs fastest)."""
    import random

    cells = grid(duration_s=duration_s)
    return [cells[i] for i in sorted(random.Random(0).sample(range(len(cells)), min(n, len(cells))))]


def at_period(cells: list[Cell], period_s: float = FAST_PERIOD_S) -> list[Cell]:
    """The same cells at sampling period period_s (the axis interface.period_s, stability.axes)."""
    return [dataclasses.replace(c, axes=(("interface.period_s", period_s),)) for c in cells]


def rates(cells: list[Cell], cache: Path) -> dict[str, Any]:
    """The serial run of the cells (per CPU and per wall second) beside their physics-only rate (per CPU
    second), from an empty cache, with the 1-minute load at the start and the end: the figures' source."""
    load0 = os.getloadavg()[0]
    _forget_cells()
    rows, wall, cpu = _serial_cpu(cells, cache)
    _forget_cells()
    phys_rate, phys = physics_only(cells)
    return {"rows": rows, "wall_s": wall, "cpu_s": cpu, "cells_per_cpu_s": len(cells) / cpu,
            "cells_per_wall_s": len(cells) / wall, "physics_only_cells_per_s": phys_rate, "physics_s": phys,
            "share": len(cells) / cpu / phys_rate, "load_start": load0, "load_end": os.getloadavg()[0]}


def _forget_cells() -> None:
    """Drop this process' memo of cells' set-up and the ideal's steps (each cell new, as in a sweep);
    the packages' defaults and m_n stay (a sweep reads them once). A no-op on code without them."""
    memo = getattr(sweep_cells, "_SETUP_MEMO", None)
    if memo is not None:
        for k in [k for k in memo if isinstance(k[0], Cell)]:
            del memo[k]
    from hogan_lab.stability import criterion

    step = getattr(criterion, "_ideal_step", None)
    if step is not None and hasattr(step, "cache_clear"):
        step.cache_clear()


class Parts:
    """Exclusive time per labelled function (`clock`, s): wrappers that subtract the wrapped callees' time."""

    def __init__(self, clock: Any = time.thread_time) -> None:
        self.clock = clock
        self.excl: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)
        self._stack: list[float] = []
        self._undo: list[tuple[Any, str, Any]] = []

    def wrap(self, owner: Any, name: str, label: str) -> None:
        f = owner.__dict__[name] if isinstance(owner, type) else getattr(owner, name)
        stack, excl, calls = self._stack, self.excl, self.calls
        clock = self.clock

        @functools.wraps(f)
        def timed(*a: Any, **k: Any) -> Any:
            stack.append(0.0)
            t0 = clock()
            try:
                return f(*a, **k)
            finally:
                el = clock() - t0
                excl[label] += el - stack.pop()
                calls[label] += 1
                if stack:
                    stack[-1] += el

        self._undo.append((owner, name, f))
        setattr(owner, name, timed)

    def reset(self) -> None:
        self.excl.clear()
        self.calls.clear()

    def restore(self) -> None:
        for owner, name, f in reversed(self._undo):
            setattr(owner, name, f)
        self._undo.clear()


def _instrument(parts: Parts) -> None:
    """Timers around each part of a cell (by the functions' names in the modules)."""
    from hogan_lab.stability import criterion, inprocess
    from impedance_controller.cycle import ControllerCycle
    from rig_sim.mechanism import Mechanism
    from rig_sim.rig import Rig
    from trajectory_virtual.profiles import CircleProfile

    parts.wrap(sweep_cells, "run_cell", "run_cell rest (the row)")
    parts.wrap(sweep_cells, "cell_setup", "set-up: the cell's parameters (cell_setup)")
    parts.wrap(inprocess, "configs", "set-up: configs (YAML, validation)")
    parts.wrap(sweep_cells, "cell_key", "cell key (cell_key)")
    # run_cell calls these by the names cells.py imported: wrapped there
    parts.wrap(sweep_cells, "run_embedded", "embedded loop rest (recording, checks)")
    parts.wrap(Rig, "__init__", "set-up: pymunk space (Rig())")
    parts.wrap(Mechanism, "run", "physics: pymunk stepping (Mechanism.run)")
    if "state_values" not in Mechanism.__dict__:  # a checkout before state_values: its state() does the work
        parts.wrap(Mechanism, "state", "rig: mechanism state (Mechanism.state_values)")
    parts.wrap(Rig, "advance_cycle", "rig: D/A switching, watchdog (advance_cycle)")
    parts.wrap(Rig, "sample", "rig: A/D quantisation (Rig.sample)")
    parts.wrap(Rig, "truth", "rig: truth (Rig.truth)")
    parts.wrap(Rig, "command", "rig: D/A quantisation (Rig.command)")
    parts.wrap(ControllerCycle, "offer", "controller cycle (offer: pairing, velocity, law, clip)")
    parts.wrap(CircleProfile, "position", "x0 (profile)")
    parts.wrap(inprocess.ProbeProfile, "position", "x0 (profile)")
    parts.wrap(criterion, "normal_ideal", "the ideal (normal_ideal)")
    parts.wrap(sweep_cells, "classify", "criterion (classify, without the ideal)")
    parts.wrap(sweep_cells, "predicted_label", "sampled analysis (predicted_label)")
    if "state_values" in Mechanism.__dict__:
        parts.wrap(Mechanism, "state_values", "rig: mechanism state (Mechanism.state_values)")
    # the embedded path's one-call entries (a checkout before them has none): each in its part
    ctl = "controller cycle (offer: pairing, velocity, law, clip)"
    for owner, name, label in ((Rig, "sample_values", "rig: A/D quantisation (Rig.sample)"),
                               (Rig, "command_values", "rig: D/A quantisation (Rig.command)"),
                               (ControllerCycle, "offer_sample", ctl)):
        if name in owner.__dict__:
            parts.wrap(owner, name, label)


def _import_s() -> float:
    """Wall s to import what a worker needs for a cell (a fresh interpreter)."""
    code = ("import time; t = time.perf_counter(); import hogan_lab.stability.cells, hogan_lab.stability.inprocess, "
            "hogan_lab.stability.criterion, hogan_lab.stability.sampled; print(time.perf_counter() - t)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    return float(out.stdout.strip().splitlines()[-1])


def _import_project(_: int) -> int:
    import hogan_lab.stability.inprocess  # noqa: F401 - the imports are what is timed
    import hogan_lab.stability.sampled  # noqa: F401
    import hogan_lab.stability.criterion  # noqa: F401

    return os.getpid()


def _pool_start_s(jobs: int) -> float:
    """Wall s from creating a spawn pool of `jobs` workers to each having imported the project."""
    import multiprocessing as mp

    t0 = time.perf_counter()
    with mp.get_context("spawn").Pool(jobs) as pool:
        pool.map(_import_project, range(jobs), chunksize=1)
        dt = time.perf_counter() - t0
    return dt


def _write_s(row: dict[str, Any], n: int = 50) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        for i in range(n):
            write_json(Path(tmp) / f"{i}.json", row)
        return (time.perf_counter() - t0) / n


def breakdown(cell: Cell = BREAKDOWN_CELL, reps: int = 5) -> dict[str, Any]:
    """Per-part exclusive CPU time of one cell, s (mean of reps: the thread's CPU clock, so that others'
    work on a shared machine does not land in a part), and the untimed cell beside it (CPU and wall)."""
    sweep_cells.run_cell(cell)  # warm: imports, the packages' defaults, m_n
    untimed, untimed_wall = [], []
    for _ in range(reps):
        _forget_cells()
        t0, w0 = time.thread_time(), time.perf_counter()
        row = sweep_cells.run_cell(cell)
        untimed.append(time.thread_time() - t0)
        untimed_wall.append(time.perf_counter() - w0)
    parts = Parts(time.thread_time)
    _instrument(parts)
    try:
        t_all = 0.0
        for _ in range(reps):
            _forget_cells()
            t0 = time.thread_time()
            sweep_cells.run_cell(cell)
            t_all += time.thread_time() - t0
    finally:
        parts.restore()
    table = {k: v / reps for k, v in parts.excl.items()}
    calls = {k: v // reps for k, v in parts.calls.items()}
    return {"parts_s": table, "calls": calls, "timed_total_s": t_all / reps, "untimed_min_s": min(untimed),
            "untimed_median_s": sorted(untimed)[len(untimed) // 2], "untimed_wall_min_s": min(untimed_wall),
            "clock": "thread CPU time", "result_write_s": _write_s(row),
            "imports_s": _import_s(), "n_samples": int(row["n_samples"]), "reps": reps,
            "cell": {k: getattr(cell, k) for k in ("task", "force_feedback", "k_npm", "b_nspm", "m_ratio")}}


def physics_only(cells: list[Cell]) -> tuple[float, list[float]]:
    """(cells per CPU s of the pymunk stepping alone, each cell's stepping CPU s): Mechanism.run timed
    inside the cells' own runs (the same torques, contacts and steps as the cell), thread CPU clock."""
    from rig_sim.mechanism import Mechanism

    spent = [0.0]
    f = Mechanism.__dict__["run"]

    @functools.wraps(f)
    def timed(*a: Any, **k: Any) -> Any:
        t0 = time.thread_time()
        try:
            return f(*a, **k)
        finally:
            spent[0] += time.thread_time() - t0

    per_cell = []
    Mechanism.run = timed
    try:
        for c in cells:
            spent[0] = 0.0
            sweep_cells.run_cell(c)
            per_cell.append(spent[0])
    finally:
        Mechanism.run = f
    return len(per_cell) / sum(per_cell), per_cell


def _timed(cells: list[Cell], cache: Path, **kw: Any) -> tuple[list[dict[str, Any]], float]:
    t0 = time.perf_counter()
    rows = run_sweep(cells, cache, progress=False, **kw)
    return rows, time.perf_counter() - t0


def _serial_cpu(cells: list[Cell], cache: Path) -> tuple[list[dict[str, Any]], float, float]:
    """The serial row: (rows, wall s, this process' CPU s): per core on a shared machine is cells per CPU s."""
    c0 = time.process_time()
    rows, wall = _timed(cells, cache, jobs=1)
    return rows, wall, time.process_time() - c0


def _noop_round_trip_ms(address: str, n: int) -> float:
    """Wall ms per task of n trivial tasks (abs of an int) submitted at once and gathered: the
    scheduling and transport cost of one task on this cluster, without a cell in it."""
    from distributed import Client

    with Client(address, set_as_default=False) as client:
        client.gather(client.map(abs, range(-8, 0), pure=False))  # connections up
        t0 = time.perf_counter()
        client.gather(client.map(abs, range(-n, 0), pure=False))
        return (time.perf_counter() - t0) / n * 1e3


def full_map(jobs: int) -> dict[str, Any]:
    """hogan-sweep on the default map with `jobs` workers, fresh cache, no figures (subprocess):
    wall s, the 1-minute load before and after, and the table."""
    with tempfile.TemporaryDirectory(prefix="hogan-bench-map-") as tmp:
        argv = [str(Path(sys.executable).parent / "hogan-sweep"), "-j", str(jobs), "--no-figures", "--quiet",
                "--cache", f"{tmp}/cache", "--out", f"{tmp}/out"]
        load0 = os.getloadavg()[0]
        t0 = time.monotonic()
        subprocess.run(argv, check=True, capture_output=True, text=True, timeout=3600)
        wall = time.monotonic() - t0
        return {"wall_s": wall, "load_before": load0, "load_after": os.getloadavg()[0], "jobs": jobs,
                "table": (Path(tmp) / "out" / "sweep.csv").read_text()}


def measure(n_cells: int = 24, jobs: int = 2, duration_s: float = DURATION_S, reps: int = 3) -> dict[str, Any]:
    """run_all.py's section: serial cells/s per core, the physics-only rate of the same cells, their
    ratio, the pool's rate per core, and the breakdown of one cell (figures in run_all's schema)."""
    from common import scalar

    cells = bench_cells(n_cells, duration_s)
    bd = breakdown(reps=reps)  # also warms this process (imports, the packages' defaults), as a worker is
    _forget_cells()
    with tempfile.TemporaryDirectory() as tmp:
        serial, dt, cpu = _serial_cpu(cells, Path(tmp) / "serial")
        _forget_cells()
        phys_rate, _ = physics_only(cells)
        pool, dt_pool = _timed(cells, Path(tmp) / "pool", jobs=jobs) if jobs > 1 else (serial, dt)
    assert table_csv(pool) == table_csv(serial), "the pool's table differs from the serial run's"
    rate = len(cells) / cpu
    n = len(cells)
    figs = {
        "cells_per_s_per_core": scalar(rate, "cells/s", n, label=f"serial, {n} cells of the default grid, "
                                       f"{duration_s:g} s each, per CPU second of the process"),
        "cells_per_s_wall": scalar(len(cells) / dt, "cells/s", n, label="the same serial run, per wall second"),
        "physics_only_cells_per_s": scalar(phys_rate, "cells/s", n,
                                           label="the same cells' pymunk stepping alone, per CPU second"),
        "fraction_of_physics": scalar(rate / phys_rate, "1", n, label="serial rate / physics-only rate (CPU)"),
        "cell_untimed": scalar(bd["untimed_min_s"], "s", bd["reps"], label="one default cell (breakdown's), min CPU s"),
    }
    if jobs > 1:
        figs["pool_cells_per_s_per_core"] = scalar(len(cells) / dt_pool / jobs, "cells/s", n,
                                                   label=f"pool of {jobs} (spawn start-up in), per core")
    with tempfile.TemporaryDirectory() as tmp:
        fast = rates(at_period(cells), Path(tmp) / "fast")
    ms = f"T = {FAST_PERIOD_S * 1e3:g} ms"
    figs.update({
        "cells_per_s_per_core_1ms": scalar(fast["cells_per_cpu_s"], "cells/s", n, label=f"serial, the same cells at "
                                           f"{ms} (interface.period_s), per CPU second of the process",
                                           load_1min=fast["load_start"]),
        "physics_only_cells_per_s_1ms": scalar(fast["physics_only_cells_per_s"], "cells/s", n,
                                               label=f"the same cells' pymunk stepping alone at {ms}, per CPU second"),
        "fraction_of_physics_1ms": scalar(fast["share"], "1", n,
                                          label=f"serial rate / physics-only rate at {ms} (CPU)"),
    })
    return {"figures": figs, "breakdown_s": bd["parts_s"], "cells": n, "jobs": jobs}


def measure_subprocess(n_cells: int = 24, jobs: int = 2, duration_s: float = DURATION_S,
                       reps: int = 3) -> dict[str, Any]:
    """measure() in a fresh interpreter, as a sweep's worker runs (run_all.py's section): the figures do
    not depend on what run_all imported or left running before (in its process: 2 cells/s, 7.6 alone)."""
    argv = [sys.executable, str(Path(__file__).resolve()), "--section", str(n_cells), str(jobs), str(reps),
            "--duration", str(duration_s)]
    out = subprocess.run(argv, capture_output=True, text=True, timeout=1800)
    if out.returncode != 0:
        raise RuntimeError(f"bench_sweep --section exited {out.returncode}: {out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def print_breakdown(bd: dict[str, Any], other: dict[str, Any] | None = None) -> None:
    """The per-part table (ms), with a second column from another run (e.g. before) if given."""
    keys = sorted(set(bd["parts_s"]) | set((other or {}).get("parts_s", {})),
                  key=lambda k: -bd["parts_s"].get(k, 0.0))
    head = f"{'part of one cell':<56}{'ms':>9}{'calls':>7}"
    print(head + (f"{'other ms':>10}" if other else ""))
    for k in keys:
        line = f"{k:<56}{bd['parts_s'].get(k, 0.0) * 1e3:>9.2f}{bd['calls'].get(k, 0):>7d}"
        if other:
            line += f"{other['parts_s'].get(k, 0.0) * 1e3:>10.2f}"
        print(line)
    for name, key in (("sum (timed cell), CPU", "timed_total_s"), ("the cell untimed, min CPU", "untimed_min_s"),
                      ("the cell untimed, min wall", "untimed_wall_min_s")):
        print(f"{name:<56}{bd.get(key, float('nan')) * 1e3:>9.2f}{'':>7}"
              + (f"{other.get(key, float('nan')) * 1e3:>10.2f}" if other else ""))
    print(f"{'per cell, outside it: result writing (parent)':<56}{bd['result_write_s'] * 1e3:>9.2f}")
    print(f"{'per process: imports (fresh interpreter)':<56}{bd['imports_s'] * 1e3:>9.1f}")


def print_rates(cells: list[Cell], json_path: str | None = None) -> None:
    """`--rates-only`: rates() of the cells at T = 9 ms (their own) and at FAST_PERIOD_S, one line each."""
    sweep_cells.run_cell(cells[0])  # warm: imports, the packages' defaults, m_n (as a worker is)
    out = {}
    for name, cs in (("T = 9 ms", cells), (f"T = {FAST_PERIOD_S * 1e3:g} ms", at_period(cells))):
        with tempfile.TemporaryDirectory() as tmp:
            r = rates(cs, Path(tmp) / "cache")
        print(f"{name}: {len(cs)} cells of {r['rows'][0]['n_samples']} cycles; serial {r['cells_per_cpu_s']:.2f} "
              f"cells per CPU s ({r['cells_per_wall_s']:.2f} per wall s), physics only "
              f"{r['physics_only_cells_per_s']:.2f} per CPU s: {r['share']:.1%} of it; 1-minute load "
              f"{r['load_start']:.2f} to {r['load_end']:.2f}")
        out[name] = {k: v for k, v in r.items() if k != "rows"}
    if json_path:
        Path(json_path).write_text(json.dumps(out, indent=1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cells", type=int, default=24, help="cells per row (spread over the default grid)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes of the pool and of the LocalCluster")
    ap.add_argument("--duration", type=float, default=DURATION_S, help="simulated run length of a cell, s")
    ap.add_argument("--noop-tasks", type=int, default=500, help="trivial tasks of the round-trip row")
    ap.add_argument("--no-dask", action="store_true", help="skip the Dask rows")
    ap.add_argument("--full-map", action="store_true", help="also run the full default map on --jobs workers")
    ap.add_argument("--breakdown-only", action="store_true", help="the per-part table of one cell only")
    ap.add_argument("--rates-only", action="store_true",
                    help="the serial and physics-only rates of the cells at T = 9 ms and 1 ms alone")
    ap.add_argument("--json", help="write the breakdown (and rows) as JSON here")
    ap.add_argument("--compare", help="a --json file of another run: its breakdown beside this one's")
    ap.add_argument("--section", nargs=3, type=int, metavar=("CELLS", "JOBS", "REPS"),
                    help="run_all.py's section alone: its JSON on the last line of stdout")
    a = ap.parse_args()
    if a.section:
        print(json.dumps(measure(*a.section[:2], duration_s=a.duration, reps=a.section[2])))
        return
    print(f"load (1 min) at the start: {os.getloadavg()[0]:.2f}")
    if a.rates_only:
        print_rates(bench_cells(a.cells, a.duration), a.json)
        return
    bd = breakdown()
    other = json.loads(Path(a.compare).read_text())["breakdown"] if a.compare else None
    out: dict[str, Any] = {"breakdown": bd, "load_start": os.getloadavg()[0]}
    print(f"\nbreakdown of one cell ({bd['cell']}, {bd['n_samples']} cycles), CPU ms, mean of {bd['reps']}:")
    print_breakdown(bd, other)
    if a.breakdown_only:
        if a.json:
            Path(a.json).write_text(json.dumps(out, indent=1))
        return
    cells = bench_cells(a.cells, a.duration)
    n_default = len(grid())
    rows = []  # (name, workers, wall s, rows)
    _forget_cells()  # the breakdown warmed this process as a worker is warm; its cell is new again
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        r, dt, serial_cpu = _serial_cpu(cells, tmp / "serial")
        rows.append(("serial, 1 process", 1, dt, r))
        ref = table_csv(r)
        _forget_cells()
        phys_rate, phys = physics_only(cells)
        r, dt = _timed(cells, tmp / "pool", jobs=a.jobs)
        rows.append((f"pool, {a.jobs} workers", a.jobs, dt, r))
        noop_ms = None
        if not a.no_dask:
            r, dt = _timed(cells, tmp / "dask_local", scheduler=f"local:{a.jobs}")
            rows.append((f"dask local:{a.jobs} (start-up in)", a.jobs, dt, r))
            from distributed import LocalCluster

            with LocalCluster(n_workers=a.jobs, threads_per_worker=1, processes=True, host="127.0.0.1",
                              dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                              silence_logs=logging.ERROR) as cluster:
                # warm the workers (imports, YAML) on the first cells into another cache, then time all
                run_sweep(cells[: a.jobs], tmp / "warm", scheduler=cluster.scheduler_address, progress=False)
                r, dt = _timed(cells, tmp / "dask_running", scheduler=cluster.scheduler_address)
                rows.append((f"dask, running cluster ({a.jobs} w)", a.jobs, dt, r))
                noop_ms = _noop_round_trip_ms(cluster.scheduler_address, a.noop_tasks)
        for name, _, _, rr in rows:
            assert table_csv(rr) == ref, f"{name}: another table than the serial run"
        r, dt = _timed(cells, tmp / "pool", jobs=a.jobs)
        rows.append(("resume, all cached", a.jobs, dt, r))
    pool_start = _pool_start_s(a.jobs)
    cell_s = sum(r["wall_s"] for r in rows[0][3]) / len(cells)  # one cell, measured in this process
    serial_rate = len(cells) / serial_cpu  # per core: per CPU second of the serial process
    print(f"\n{len(cells)} cells of the default grid, {a.duration:g} s simulated each; one cell takes "
          f"{cell_s * 1e3:.0f} ms of wall time (serial run), {serial_cpu / len(cells) * 1e3:.0f} ms of CPU time, "
          f"its pymunk stepping {sum(phys) / len(phys) * 1e3:.0f} ms of CPU time")
    print(f"{'row':<34}{'cells':>6}{'wall s':>9}{'cells/s':>9}{'per core':>9}{'cell ms':>9}{'overhead ms/cell':>18}")
    for name, workers, dt, rr in rows[:-1]:
        mean_cell = sum(r["wall_s"] for r in rr) / len(rr)  # as measured where the cell ran
        over = workers * dt / len(rr) - mean_cell
        print(f"{name:<34}{len(rr):>6d}{dt:>9.2f}{len(rr) / dt:>9.2f}{len(rr) / dt / workers:>9.2f}"
              f"{mean_cell * 1e3:>9.0f}{over * 1e3:>18.0f}")
    print(f"{'serial, per CPU second':<34}{len(cells):>6d}{serial_cpu:>9.2f}{serial_rate:>9.2f}{serial_rate:>9.2f}"
          f"{serial_cpu / len(cells) * 1e3:>9.0f}{'-':>18}")
    print(f"{'physics only (pymunk stepping, CPU)':<34}{len(phys):>6d}{sum(phys):>9.2f}{phys_rate:>9.2f}"
          f"{phys_rate:>9.2f}{sum(phys) / len(phys) * 1e3:>9.0f}{'-':>18}")
    name, _, dt, rr = rows[-1]
    print(f"{name:<34}{len(rr):>6d}{dt:>9.2f}{len(rr) / dt:>9.2f}{'-':>9}{'-':>9}{'-':>18}")
    met = "met" if serial_rate >= CELLS_PER_S_TARGET else "MISSED"
    print(f"serial rate / physics-only rate: {serial_rate / phys_rate:.0%} (goal {PHYSICS_FRACTION_GOAL:.0%}); "
          f"target >= {CELLS_PER_S_TARGET:g} cells/s per core: {met}; 1-minute load now {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        fast = rates(at_period(cells), Path(tmp) / "fast")
    print(f"\nthe same cells at T = {FAST_PERIOD_S * 1e3:g} ms (interface.period_s; "
          f"{fast['rows'][0]['n_samples']} cycles a cell; 1-minute load {fast['load_start']:.2f} to "
          f"{fast['load_end']:.2f}):")
    print(f"{'row':<34}{'cells':>6}{'CPU s':>9}{'cells/s':>9}")
    print(f"{'serial, per CPU second':<34}{len(cells):>6d}{fast['cpu_s']:>9.2f}{fast['cells_per_cpu_s']:>9.2f}")
    print(f"{'serial, per wall second':<34}{len(cells):>6d}{fast['wall_s']:>9.2f}{fast['cells_per_wall_s']:>9.2f}")
    print(f"{'physics only (pymunk stepping, CPU)':<34}{len(cells):>6d}{sum(fast['physics_s']):>9.2f}"
          f"{fast['physics_only_cells_per_s']:>9.2f}")
    print(f"serial rate / physics-only rate at T = {FAST_PERIOD_S * 1e3:g} ms: {fast['share']:.0%}")
    out["fast_period"] = {k: v for k, v in fast.items() if k != "rows"}
    print(f"pool start-up ({a.jobs} spawn workers importing the project): {pool_start:.2f} s")
    if noop_ms is not None:
        print(f"dask round trip of a trivial task on the running cluster: {noop_ms:.2f} ms ({a.noop_tasks} tasks)")
    out["rows"] = [{"name": n, "workers": w, "wall_s": d, "cells": len(rr)} for n, w, d, rr in rows]
    out.update(physics_only_cells_per_s=phys_rate, serial_cells_per_cpu_s=serial_rate,
               serial_cells_per_wall_s=len(cells) / rows[0][2], pool_start_s=pool_start)
    if a.duration == DURATION_S:
        est = n_default / (serial_rate * a.jobs)
        print(f"default map: {n_default} cells; at {a.jobs} x the serial rate: {est:.0f} s "
              f"(target < {FULL_MAP_TARGET_S:g} s on 2 cores)")
    if a.full_map:
        fm = full_map(a.jobs)
        print(f"default map, hogan-sweep -j {a.jobs}, fresh cache, no figures: {fm['wall_s']:.1f} s wall "
              f"({n_default / fm['wall_s']:.2f} cells/s; load {fm['load_before']:.2f} before, "
              f"{fm['load_after']:.2f} after; target < {FULL_MAP_TARGET_S:g} s: "
              f"{'met' if fm['wall_s'] < FULL_MAP_TARGET_S else 'MISSED'})")
        out["full_map"] = {k: v for k, v in fm.items() if k != "table"}
        out["full_map_table"] = fm["table"]
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))  # common.py, for measure()
    main()
