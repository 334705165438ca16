"""The sweep's runner: the cells not yet cached run on a local process pool (or, with a scheduler, on
Dask distributed: dask_backend), their rows come back to this process, which caches each one, and a
progress line counts them."""
from __future__ import annotations

import multiprocessing as mp
import os
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

from hogan_lab.stability.cache import load_cached, write_json
from hogan_lab.stability.cells import Cell, cell_key, cell_row
from hogan_lab.stability.dask_backend import CONNECT_TIMEOUT_S, dask_client, run_dask

POOL_CHUNK_MAX = 4  # cells per message to a pool worker, at most (a cell is ~0.1 s)
# One BLAS/OpenMP thread per pool worker, as Dask's nanny gives its workers: a cell's linear algebra is
# 2x2 to 9x9, and OpenBLAS's idle threads spin, taking CPU from the other workers (measured: about 15 %
# of a cell's CPU time, on 2 cores). Set only where the user has not set them.
WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


class _Progress:
    """One line: cells done / total, rate, ETA (rewritten in place on a terminal)."""

    def __init__(self, total: int, cached: int, stream=None, enabled: bool = True):
        self.total, self.done, self.new = total, cached, 0
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0 = time.monotonic()
        self._last = 0.0

    def step(self, row: dict[str, Any]) -> None:
        self.done += 1
        self.new += 1
        if not self.enabled:
            return
        now = time.monotonic()
        if not self.tty and now - self._last < 5.0 and self.done < self.total:
            return
        self._last = now
        el = now - self.t0
        rate = self.new / el if el > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else float("nan")
        msg = (f"sweep: {self.done}/{self.total} cells ({rate:.2f} cells/s, ETA {eta:5.0f} s) "
               f"last: {row.get('task')} ff={row.get('force_feedback')} K={row.get('k_npm')} "
               f"B={row.get('b_nspm')} M/m_n={row.get('m_ratio')} -> {row.get('label')}")
        self.stream.write(("\r" + msg.ljust(120)) if self.tty else msg + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")


def run_sweep(cells: Sequence[Cell], cache_dir: str | Path, jobs: int | None = None, progress: bool = True,
              rig_overrides: dict[str, Any] | None = None, start_method: str = "spawn",
              on_result: Callable[[dict[str, Any]], None] | None = None, scheduler: str | None = None,
              connect_timeout_s: float = CONNECT_TIMEOUT_S) -> list[dict[str, Any]]:
    """Run every cell not yet in the cache; return all rows in the order of `cells`.

    jobs: worker processes of the local pool (default: all cores; 1 = in this process).
    scheduler: run the cells on Dask distributed instead: a scheduler address ('tcp://HOST:PORT')
    or 'local:N' (a LocalCluster of N worker processes on 127.0.0.1); connect_timeout_s bounds
    the wait for the scheduler and its first worker, s (see dask_client). Either way the rows
    come back to this process, which writes the cache, so a sweep started on one backend
    resumes on the other. on_result(row) is called in this process after each new row is
    cached (a KeyboardInterrupt from it stops the sweep like Ctrl-C: finished cells stay cached).
    """
    cache = Path(cache_dir)
    cache.mkdir(parents=True, exist_ok=True)
    if scheduler is not None:
        if jobs is not None:
            raise ValueError("jobs: sizes the local pool; with a scheduler the cluster's workers run the cells")
        # connect first: a wrong address fails within the timeout, not after the keys of a large grid
        with dask_client(scheduler, connect_timeout_s, laws=[c.law for c in cells if isinstance(c, Cell)]) as client:
            return _sweep(cells, cache, 1, progress, rig_overrides, start_method, on_result, client)
    jobs = (os.cpu_count() or 1) if jobs is None else int(jobs)
    if jobs < 1:
        raise ValueError(f"jobs: must be >= 1, got {jobs}")
    return _sweep(cells, cache, jobs, progress, rig_overrides, start_method, on_result, None)


def _sweep(cells: Sequence[Cell], cache: Path, jobs: int, progress: bool, rig_overrides: dict[str, Any] | None,
           start_method: str, on_result: Callable[[dict[str, Any]], None] | None, client: Any) -> list[dict[str, Any]]:
    """run_sweep on the local pool (client None) or on a connected distributed.Client."""
    keys = [cell_key(c, rig_overrides) for c in cells]
    rows: dict[str, dict[str, Any]] = {}
    todo: list[tuple[Cell, str]] = []
    queued: set[str] = set()  # a set: a list would make this loop quadratic in the cells (1080 by default)
    for c, k in zip(cells, keys):
        r = load_cached(cache, k)
        if r is not None and r.get("label") != "error":
            rows[k] = r
        elif k not in queued:
            queued.add(k)
            todo.append((c, k))
    bar = _Progress(len(set(keys)), len(rows), enabled=progress)

    def take(row: dict[str, Any]) -> None:
        write_json(cache / f"{row['key']}.json", row)
        rows[row["key"]] = row
        bar.step(row)
        if on_result is not None:
            on_result(row)

    try:
        if client is not None:
            if todo:
                run_dask(client, todo, rig_overrides, take)
        elif jobs == 1 or len(todo) <= 1:
            for c, _ in todo:
                take(cell_row((c, rig_overrides)))
        elif todo:
            ctx = mp.get_context(start_method)
            n_workers = min(jobs, len(todo))
            with _worker_environ():  # the spawned workers take the environment of this moment
                pool = ctx.Pool(n_workers)
            # a few cells per message on a large sweep (fewer round trips), few enough that the last
            # chunks still spread over the workers and that Ctrl-C loses little finished work
            chunk = max(1, min(POOL_CHUNK_MAX, len(todo) // (8 * n_workers)))
            try:
                for row in pool.imap_unordered(cell_row, [(c, rig_overrides) for c, _ in todo], chunksize=chunk):
                    take(row)
                pool.close()
            except BaseException:
                pool.terminate()
                raise
            finally:
                pool.join()
    finally:
        bar.close()
    return [rows[k] for k in keys]


@contextmanager
def _worker_environ() -> Iterator[None]:
    """WORKER_ENV in os.environ (where unset) while the pool's workers are spawned; restored after."""
    saved = {k: os.environ.get(k) for k in WORKER_ENV}
    for k, v in WORKER_ENV.items():
        os.environ.setdefault(k, v)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
