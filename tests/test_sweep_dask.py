"""hogan-sweep on Dask distributed: the same table and cache as the local pool, a sweep interrupted
on one backend resumed on the other, a cell that raises reported as the pool reports it, the
workers' environment checked, loopback only, and a fast clear error for an unreachable scheduler.

Every cluster here is a LocalCluster on 127.0.0.1 with two worker processes; cells are short
(0.5 s simulated): the tests check the backends against each other, not the labels.
"""
from __future__ import annotations

import logging
import os
import socket
import subprocess
import time
from pathlib import Path

import pytest

from hogan_lab.stability import cells as cells_mod, dask_backend, sweep
from hogan_lab.stability.cells import cell_key, grid
from hogan_lab.stability.dask_backend import BackendError
from hogan_lab.stability.outputs import table_csv, write_outputs
from hogan_lab.stability.runner import run_sweep

SHORT_S = 0.5  # s of simulated time per cell
from helpers import VENV_BIN, check_sweep_order, interrupt_after, sweep_order_cells, without_wall  # noqa: E402

pytestmark = pytest.mark.timeout(120)


def _cells():
    """4 cells: circle and probe, K = 65.67 (stable) and 1000 N/m (divergent on the circle)."""
    return grid(tasks=("circle", "probe"), ff=(True,), k=(65.67, 1000.0), b=(3.0,), ratio=(1.0,), duration_s=SHORT_S)


def _cache_without_wall(d: Path) -> dict[str, dict]:
    import json

    out = {}
    for p in sorted(d.glob("*.json")):
        row = json.loads(p.read_text())
        row.pop("wall_s")  # the only field that is not a result (the cell's wall time)
        out[p.name] = row
    return out


@pytest.fixture(scope="module")
def cluster():
    """A LocalCluster of two single-threaded worker processes, loopback only, no dashboard."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                      silence_logs=logging.ERROR) as c:
        yield c


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    """The reference: the 4 cells on the local pool (2 processes), and its cache folder."""
    d = tmp_path_factory.mktemp("local_cache")
    return run_sweep(_cells(), d, jobs=2, progress=False), d


def test_cluster_gives_the_same_table_and_cache_as_the_pool(cluster, local, tmp_path):
    local_rows, local_cache = local
    rows = run_sweep(_cells(), tmp_path / "c", scheduler=cluster.scheduler_address, progress=False)
    assert table_csv(rows) == table_csv(local_rows)
    a = write_outputs(local_rows, tmp_path / "out_local", figures=False)["table"].read_bytes()
    b = write_outputs(rows, tmp_path / "out_dask", figures=False)["table"].read_bytes()
    assert a == b and a.count(b"\n") == 5  # byte-identical CSV: header + 4 cells
    assert _cache_without_wall(tmp_path / "c") == _cache_without_wall(local_cache)


def test_cluster_rows_come_in_the_cells_order(cluster, local, tmp_path):
    """On the cluster the rows arrive in any order; run_sweep returns them in the cells' order, one per
    cell, each the pool's row of that cell (the same fields and values, wall time aside)."""
    cells = sweep_order_cells(SHORT_S)
    rows = check_sweep_order(lambda cs, d: run_sweep(cs, d, scheduler=cluster.scheduler_address, progress=False),
                             cells, tmp_path / "c")
    by_key = {r["key"]: without_wall(r) for r in local[0]}
    assert [without_wall(r) for r in rows] == [by_key[r["key"]] for r in rows]


def test_interrupted_on_the_pool_resumed_on_the_cluster(cluster, local, tmp_path):
    cells = _cells()
    seen, stop_after_two = interrupt_after(2)

    with pytest.raises(KeyboardInterrupt):
        run_sweep(cells, tmp_path / "c", jobs=1, progress=False, on_result=stop_after_two)
    assert len(list((tmp_path / "c").glob("*.json"))) == 2
    new = []
    rows = run_sweep(cells, tmp_path / "c", scheduler=cluster.scheduler_address, progress=False,
                     on_result=lambda r: new.append(r["key"]))
    assert sorted(new) == sorted(set(cell_key(c) for c in cells) - set(seen))  # only the missing cells ran
    assert table_csv(rows) == table_csv(local[0])


def test_interrupted_on_the_cluster_resumed_on_the_pool(cluster, local, tmp_path):
    cells = _cells()
    seen, stop_after_one = interrupt_after(1)

    with pytest.raises(KeyboardInterrupt):
        run_sweep(cells, tmp_path / "c", scheduler=cluster.scheduler_address, progress=False, on_result=stop_after_one)
    cached = {p.stem for p in (tmp_path / "c").glob("*.json")}
    assert cached == set(seen)  # the client caches exactly what it took; results still in flight are dropped
    new = []
    rows = run_sweep(cells, tmp_path / "c", jobs=2, progress=False, on_result=lambda r: new.append(r["key"]))
    assert len(new) == len(cells) - 1 and not set(new) & cached
    assert table_csv(rows) == table_csv(local[0])


def test_a_cell_that_raises_on_a_worker_is_reported_as_the_pool_reports_it(cluster, local, tmp_path, monkeypatch):
    """run_cell raising for K = 1000 N/m, injected in the test process (jobs=1) and in each worker
    process: the same error rows (label 'error', the exception in the error column), and a
    later run reruns exactly those cells."""
    from distributed import Client

    def inject():  # nested, so cloudpickle ships it by value to the workers
        from hogan_lab.stability import cells as sw

        if not hasattr(sw, "_test_real_run_cell"):
            sw._test_real_run_cell = sw.run_cell

        def failing(cell, ov=None):
            if cell.k_npm == 1000.0:
                raise RuntimeError(f"injected failure at K={cell.k_npm}")
            return sw._test_real_run_cell(cell, ov)

        sw.run_cell = failing
        return os.getpid()

    def restore():
        from hogan_lab.stability import cells as sw

        sw.run_cell = sw.__dict__.pop("_test_real_run_cell", sw.run_cell)

    cells = _cells()
    real = cells_mod.run_cell

    def failing_here(cell, ov=None):
        if cell.k_npm == 1000.0:
            raise RuntimeError(f"injected failure at K={cell.k_npm}")
        return real(cell, ov)

    monkeypatch.setattr(cells_mod, "run_cell", failing_here)
    ref = run_sweep(cells, tmp_path / "ref", jobs=1, progress=False)
    monkeypatch.undo()
    with Client(cluster.scheduler_address, set_as_default=False) as client:
        pids = client.run(inject)
        assert len(set(pids.values())) == 2 and os.getpid() not in pids.values()  # cells run in the workers
        try:
            rows = run_sweep(cells, tmp_path / "d", scheduler=cluster.scheduler_address, progress=False)
        finally:
            client.run(restore)
    assert table_csv(rows) == table_csv(ref)
    errs = [r for r in rows if r["label"] == "error"]
    assert len(errs) == 2 and all(r["error"] == "RuntimeError: injected failure at K=1000.0" for r in errs)
    rerun = []
    rows = run_sweep(cells, tmp_path / "d", scheduler=cluster.scheduler_address, progress=False,
                     on_result=lambda r: rerun.append(r["key"]))
    assert sorted(rerun) == sorted(r["key"] for r in errs)
    assert table_csv(rows) == table_csv(local[0])


def test_local_spec_binds_loopback_only_and_checks_the_workers(monkeypatch):
    """'local:2' (what --dask local:2 starts): every listening socket of the scheduler (this
    process) and of both workers on 127.0.0.1; a worker whose environment differs is refused,
    at start-up and per cell."""
    import psutil

    with dask_backend.dask_client("local:2", timeout_s=30) as client:
        info = client.scheduler_info()
        assert client.scheduler.address.startswith("tcp://127.0.0.1:")
        assert len(info["workers"]) == 2 and all(a.startswith("tcp://127.0.0.1:") for a in info["workers"])
        pids = [os.getpid(), *client.run(os.getpid).values()]
        listening = [c.laddr for pid in pids for c in psutil.Process(pid).net_connections(kind="inet")
                     if c.status == psutil.CONN_LISTEN]
        assert len(listening) >= 3 and {a.ip for a in listening} == {"127.0.0.1"}, listening
        tampered = {**dask_backend.environment(), "numpy": "0.0.0"}
        with pytest.raises(BackendError, match=r"numpy: worker \S+, client 0\.0\.0"):
            dask_backend.check_workers(client, tampered)
        monkeypatch.setattr(dask_backend, "_ENV_CACHE", tampered)  # this client now differs from its workers
        cell = _cells()[0]
        with pytest.raises(BackendError, match="numpy"):
            dask_backend.run_dask(client, [(cell, cell_key(cell))], None, lambda row: pytest.fail("a row was taken"))


def test_cli_dask_local_writes_the_pool_table(local, tmp_path):
    argv = ["--k", "65.67,1000", "--b", "3", "--ratio", "1", "--ff", "on", "--duration", str(SHORT_S),
            "--out", str(tmp_path / "o"), "--no-figures", "--quiet"]
    assert sweep.main([*argv, "--dask", "local:2", "--cache", str(tmp_path / "c")]) == 0
    ref = write_outputs(local[0], tmp_path / "ref", figures=False)["table"].read_bytes()
    assert (tmp_path / "o" / "sweep.csv").read_bytes() == ref


@pytest.mark.parametrize("extra, message", [
    (["--dask", "local:0"], "local:N"),
    (["--scheduler", "http://127.0.0.1:8786"], "tcp://HOST:PORT"),
    (["--scheduler", "local:2", "-j", "2"], "-j sizes the local pool"),
    (["--scheduler", "local:2", "--connect-timeout", "0"], "connect-timeout"),
])
def test_cli_bad_backend_arguments(tmp_path, capsys, extra, message):
    rc = sweep.main(["--tasks", "circle", "--cache", str(tmp_path / "c"), "--out", str(tmp_path / "o"), *extra])
    assert rc == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "c").exists()


def test_unreachable_scheduler_fails_fast_with_one_line(tmp_path):
    with socket.socket() as s:  # a loopback port that nothing listens on (bound, then released)
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    addr = f"tcp://127.0.0.1:{port}"
    t0 = time.monotonic()
    p = subprocess.run([str(VENV_BIN / "hogan-sweep"), "--scheduler", addr, "--connect-timeout", "2",
                        "--k", "65.67", "--b", "3", "--ratio", "1", "--tasks", "circle", "--ff", "on",
                        "--duration", str(SHORT_S), "--cache", str(tmp_path / "c"), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=60)
    elapsed = time.monotonic() - t0
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"hogan-sweep: cannot reach the Dask scheduler at {addr} within 2 s")
    assert elapsed < 15, elapsed  # 2 s timeout + start-up, not the default 10 s nor a hang
    assert not (tmp_path / "o").exists() and not list((tmp_path / "c").glob("*.json"))
