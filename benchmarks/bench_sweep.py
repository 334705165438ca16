"""Benchmark of the stability sweep: cells per second, and the wall time of the default map.

    .venv/bin/python benchmarks/bench_sweep.py [--cells 6] [--jobs 2]

Rows: one cell at a time in this process (the embedded path + the criterion + the analysis),
then the same cells on a pool of --jobs workers (spawn start-up included), from an empty cache.
The default map's wall time on --jobs cores is extrapolated from the pool's rate (target: under
10 minutes on 2 cores); `python -m hogan_lab.sweep -j 2` prints the real one at the end.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from hogan_lab.sweep import DEFAULT_B, DEFAULT_K, DEFAULT_RATIO, TASKS, grid, run_sweep


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cells", type=int, default=6, help="cells per row")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes of the pool row")
    a = ap.parse_args()
    cells = grid(k=(65.67, 400.0, 2500.0), b=(3.0,), ratio=(0.5, 2.0))[: a.cells]
    n_default = len(grid())
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run_sweep(cells, Path(tmp) / "serial", jobs=1, progress=False)
        dt = time.perf_counter() - t0
        rows.append(("serial, 1 process", len(cells), dt, len(cells) / dt))
        t0 = time.perf_counter()
        run_sweep(cells, Path(tmp) / "pool", jobs=a.jobs, progress=False)
        dt = time.perf_counter() - t0
        rows.append((f"pool, {a.jobs} workers", len(cells), dt, len(cells) / dt))
        t0 = time.perf_counter()
        run_sweep(cells, Path(tmp) / "pool", jobs=a.jobs, progress=False)
        dt = time.perf_counter() - t0
        rows.append(("resume, all cached", len(cells), dt, len(cells) / dt))
    print(f"{'row':<24}{'cells':>7}{'wall s':>10}{'cells/s':>10}")
    for name, n, dt, rate in rows:
        print(f"{name:<24}{n:>7d}{dt:>10.2f}{rate:>10.2f}")
    serial_rate = rows[0][3]
    est = n_default / (serial_rate * a.jobs)
    print(f"default map: {n_default} cells ({len(DEFAULT_K)} K x {len(DEFAULT_B)} B x {len(DEFAULT_RATIO)} M/m_n x 2 ff x "
          f"{len(TASKS)} tasks); at {a.jobs} x the serial rate: {est / 60:.1f} min (target < 10 min)")


if __name__ == "__main__":
    main()
