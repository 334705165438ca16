"""Benchmark of the stability sweep: cells per second on the local pool and on Dask distributed
(a LocalCluster on this machine), side by side, the distributed path's overhead per cell, and the
wall time of the default map.

    .venv/bin/python benchmarks/bench_sweep.py [--cells 6] [--jobs 2] [--duration 5]

Rows, each from an empty cache: one cell at a time in this process (the embedded path + the
criterion + the analysis); the pool of --jobs workers (spawn start-up included); `--dask
local:N` as hogan-sweep runs it (LocalCluster start-up and shut-down included); a running
LocalCluster whose workers have already imported the project (what a cluster kept up between
sweeps gives); then a resume with every cell cached; and the round trip of a trivial task on
the running cluster (the scheduler's and the transport's share of a cell). Overhead per cell = workers x wall / cells
minus the mean time of one cell (its run_cell wall time, measured in the worker): the worker
time per cell spent on anything but the cell (start-up, transport, the cache, idle workers at
the end of the grid). The default map's wall time on --jobs cores is extrapolated from the
serial rate (target: under 10 minutes on 2 cores); `python -m hogan_lab.stability.sweep -j 2` prints the
real one at the end.
"""
from __future__ import annotations

import argparse
import logging
import tempfile
import time
from pathlib import Path

from hogan_lab.stability.sweep import DEFAULT_B, DEFAULT_K, DEFAULT_RATIO, DURATION_S, TASKS, grid, run_sweep, table_csv


def _timed(cells, cache: Path, **kw):
    t0 = time.perf_counter()
    rows = run_sweep(cells, cache, progress=False, **kw)
    return rows, time.perf_counter() - t0


def _noop_round_trip_ms(address: str, n: int) -> float:
    """Wall ms per task of n trivial tasks (abs of an int) submitted at once and gathered: the
    scheduling and transport cost of one task on this cluster, without a cell in it."""
    from distributed import Client

    with Client(address, set_as_default=False) as client:
        client.gather(client.map(abs, range(-8, 0), pure=False))  # connections up
        t0 = time.perf_counter()
        client.gather(client.map(abs, range(-n, 0), pure=False))
        return (time.perf_counter() - t0) / n * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cells", type=int, default=6, help="cells per row")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes of the pool and of the LocalCluster")
    ap.add_argument("--duration", type=float, default=DURATION_S, help="simulated run length of a cell, s")
    ap.add_argument("--noop-tasks", type=int, default=500, help="trivial tasks of the round-trip row")
    a = ap.parse_args()
    cells = grid(k=(65.67, 400.0, 2500.0), b=(3.0,), ratio=(0.5, 2.0), duration_s=a.duration)[: a.cells]
    n_default = len(grid())
    rows = []  # (name, workers, wall s, rows)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        r, dt = _timed(cells, tmp / "serial", jobs=1)
        rows.append(("serial, 1 process", 1, dt, r))
        ref = table_csv(r)
        r, dt = _timed(cells, tmp / "pool", jobs=a.jobs)
        rows.append((f"pool, {a.jobs} workers", a.jobs, dt, r))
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
    cell_s = sum(r["wall_s"] for r in rows[0][3]) / len(cells)  # one cell, measured in this process
    print(f"{len(cells)} cells of {a.duration:g} s simulated; one cell takes {cell_s * 1e3:.0f} ms (serial run)")
    print(f"{'row':<32}{'cells':>6}{'wall s':>9}{'cells/s':>9}{'cell ms':>9}{'overhead ms/cell':>18}")
    for name, workers, dt, rr in rows[:-1]:
        mean_cell = sum(r["wall_s"] for r in rr) / len(rr)  # as measured where the cell ran
        over = workers * dt / len(rr) - mean_cell
        print(f"{name:<32}{len(rr):>6d}{dt:>9.2f}{len(rr) / dt:>9.2f}{mean_cell * 1e3:>9.0f}{over * 1e3:>18.0f}")
    name, _, dt, rr = rows[-1]
    print(f"{name:<32}{len(rr):>6d}{dt:>9.2f}{len(rr) / dt:>9.2f}{'-':>9}{'-':>18}")
    print(f"dask round trip of a trivial task on the running cluster: {noop_ms:.2f} ms ({a.noop_tasks} tasks)")
    if a.duration != DURATION_S:
        return  # the default map's cells are DURATION_S long
    serial_rate = len(cells) / rows[0][2]
    est = n_default / (serial_rate * a.jobs)
    print(f"default map: {n_default} cells ({len(DEFAULT_K)} K x {len(DEFAULT_B)} B x "
          f"{len(DEFAULT_RATIO)} M/m_n x 2 ff x "
          f"{len(TASKS)} tasks); at {a.jobs} x the serial rate: {est / 60:.1f} min (target < 10 min)")


if __name__ == "__main__":
    main()
