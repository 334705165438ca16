"""The sweep's cells on Dask distributed: the client, the check that every worker runs this process'
environment (its fingerprint: versions and sources), and the submission of the cells.

The cells are the same function (cells.cell_row) on either backend; only where it runs changes. The
client keeps the cache: workers need no shared file system and never write a file.
"""
from __future__ import annotations

import hashlib
import importlib
import importlib.metadata as md
import logging
import math
import platform
import sys
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

from impedance_controller.laws import LAWS, law_fingerprint

from hogan_lab.stability.cells import Cell, cell_row, error_row

LOCAL_CLUSTER_PREFIX = "local:"  # scheduler spec of a LocalCluster on this machine
CONNECT_TIMEOUT_S = 10.0  # s: default bound on reaching the scheduler and on its first worker

# The packages whose code decides a cell's result, and the libraries under them; a worker whose
# versions (or, for the project's packages, whose sources) differ from the client's is refused.
ENV_PACKAGES = ("hogan_lab", "rig_sim", "impedance_controller", "trajectory_virtual")
ENV_LIBRARIES = ("pymunk", "numpy", "scipy")


class BackendError(RuntimeError):
    """The distributed backend cannot run the sweep (scheduler unreachable, no worker, a worker's
    environment differs from the client's); the message is one line for the user."""


def parse_scheduler(spec: str) -> tuple[str | None, int | None]:
    """(address, None) for a scheduler address, (None, N) for 'local:N'; ValueError if malformed."""
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"scheduler: expected 'tcp://HOST:PORT' or 'local:N', got {spec!r}")
    spec = spec.strip()
    if spec.startswith(LOCAL_CLUSTER_PREFIX):
        n = spec[len(LOCAL_CLUSTER_PREFIX):]
        if not n.isdigit() or int(n) < 1:
            raise ValueError(f"scheduler: 'local:N' needs a worker count N >= 1, got {spec!r}")
        return None, int(n)
    scheme, sep, rest = spec.partition("://")
    if not sep or not rest or scheme not in ("tcp", "tls"):
        raise ValueError(f"scheduler: expected 'tcp://HOST:PORT' (or tls://), or 'local:N', got {spec!r}")
    return spec, None


_ENV_CACHE: dict[str, str] | None = None


LAW_ENV_PREFIX = "law "  # environment() entries of the plugin laws a sweep runs


def environment(laws: Sequence[str] = ()) -> dict[str, str]:
    """Python, the libraries' versions and, per project package, its version and a SHA-256 of its
    .py/.yaml files (computed once per process); per plugin law in `laws`, its distribution's version
    and its module's SHA-256 ('missing: ...' where it does not resolve). Equal on client and workers =
    same results."""
    plugins = {}
    for name in sorted(set(laws) - set(LAWS)):
        try:
            fp = law_fingerprint(name)
            plugins[f"{LAW_ENV_PREFIX}{name}"] = f"{fp['version'] or 'no version'} (source {fp['source_sha256'][:12]})"
        except ValueError as exc:
            plugins[f"{LAW_ENV_PREFIX}{name}"] = f"missing: {exc}"
    return {**_base_environment(), **plugins}


def _base_environment() -> dict[str, str]:
    global _ENV_CACHE
    if _ENV_CACHE is None:
        env = {"python": platform.python_version()}
        for name in ENV_LIBRARIES:
            env[name] = md.version(name)
        for name in ENV_PACKAGES:
            root = Path(importlib.import_module(name).__file__).resolve().parent
            h = hashlib.sha256()
            for f in sorted(root.rglob("*")):
                if f.suffix in (".py", ".yaml") and "__pycache__" not in f.parts:
                    h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
            env[name] = f"{md.version(name)} (sources {h.hexdigest()[:12]})"
        _ENV_CACHE = env
    return dict(_ENV_CACHE)


def env_mismatch(client_env: dict[str, str], worker_env: dict[str, str]) -> str | None:
    """'name: worker X, client Y; ...' for every entry that differs, or None."""
    diffs = [f"{k}: worker {worker_env.get(k, 'missing')}, client {v}"
             for k, v in client_env.items() if worker_env.get(k) != v]
    return "; ".join(diffs) or None


def _env_laws(env: dict[str, str]) -> list[str]:
    return [k[len(LAW_ENV_PREFIX):] for k in env if k.startswith(LAW_ENV_PREFIX)]


def _dask_cell(args: tuple[Cell, dict[str, Any] | None], client_env: dict[str, str]) -> dict[str, Any]:
    """One cell on a Dask worker: refuse (a marker, not a row) if this worker's environment
    differs from the client's (a worker may join after the start-up check), else cell_row."""
    diff = env_mismatch(client_env, environment(_env_laws(client_env)))
    if diff is not None:
        return {"__env_mismatch__": diff}
    return cell_row(args)


def check_workers(client: Any, client_env: dict[str, str] | None = None) -> None:
    """BackendError naming the first worker whose environment differs from the client's."""
    client_env = environment() if client_env is None else client_env
    for addr, wenv in sorted(client.run(environment, _env_laws(client_env)).items()):
        diff = env_mismatch(client_env, wenv)
        if diff is not None:
            raise BackendError(f"worker {addr} runs another environment than this client ({diff}); "
                               "install the same venv (same commit, ./scripts/setup.sh) on every machine")


@contextmanager
def dask_client(spec: str, timeout_s: float = CONNECT_TIMEOUT_S, laws: Sequence[str] = ()) -> Iterator[Any]:
    """A connected distributed.Client for spec ('tcp://HOST:PORT' or 'local:N'), with at least one
    worker whose environment matches this process'. 'local:N' starts a LocalCluster of N
    single-threaded worker processes bound to 127.0.0.1 only, no dashboard (closed on exit).
    BackendError within about timeout_s (s) if the scheduler or a first worker cannot be had."""
    address, n_local = parse_scheduler(spec)
    if not (isinstance(timeout_s, (int, float)) and math.isfinite(timeout_s) and timeout_s > 0):
        raise ValueError(f"connect_timeout_s: must be finite and > 0 s, got {timeout_s!r}")
    try:
        import distributed  # optional (the local pool needs no Dask) and slow to import
    except ImportError as exc:
        raise BackendError(f"the Dask backend needs dask and distributed ({exc}); run ./scripts/setup.sh") from None
    with ExitStack() as stack:
        if n_local is not None:
            # threads_per_worker=1: a cell is CPU-bound Python (the GIL), one per process.
            # The scheduler's HTTP routes (health, metrics) still listen: on 127.0.0.1, any free port.
            cluster = stack.enter_context(distributed.LocalCluster(
                n_workers=n_local, threads_per_worker=1, processes=True, host="127.0.0.1",
                dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                silence_logs=logging.ERROR))  # not the workers' warnings about cells cancelled on Ctrl-C
            address = cluster.scheduler_address
        try:
            client = stack.enter_context(distributed.Client(address, timeout=timeout_s, set_as_default=False))
        except (OSError, TimeoutError) as exc:
            raise BackendError(f"cannot reach the Dask scheduler at {address} within {timeout_s:g} s "
                               f"({type(exc).__name__}: {exc})") from None
        try:
            client.wait_for_workers(1, timeout=timeout_s)
        except (OSError, TimeoutError):
            raise BackendError(f"the Dask scheduler at {address} has no worker after {timeout_s:g} s; "
                               f"start some with: dask worker {address} --nthreads 1") from None
        check_workers(client, environment(laws))
        yield client


def run_dask(client: Any, todo: Sequence[tuple[Cell, str]], rig_overrides: dict[str, Any] | None,
              take: Callable[[dict[str, Any]], None]) -> None:
    """Submit the cells to the cluster and take() each row as it comes back (any order)."""
    from distributed import as_completed  # optional, see dask_client

    env = environment([c.law for c, _k in todo if isinstance(c, Cell)])
    # pure=False: a fresh task key per submission (no reuse of a result the cluster still holds)
    futures = {client.submit(_dask_cell, (c, rig_overrides), env, pure=False): (c, k) for c, k in todo}
    try:
        for fut in as_completed(list(futures), loop=client.loop):
            c, k = futures.pop(fut)
            try:
                row = fut.result()
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: reported as the pool reports a raise
                if client.status != "running":
                    raise BackendError(f"lost the Dask scheduler at {client.scheduler.address} "
                                       f"({type(exc).__name__}: {exc}); finished cells are cached, run again to resume"
                                       ) from None
                row = error_row(c, rig_overrides, exc)
            if "__env_mismatch__" in row:
                raise BackendError(f"a worker runs another environment than this client "
                                   f"({row['__env_mismatch__']}); install the same venv on every machine")
            if row.get("key") != k:  # the environment check makes this unreachable unless it is incomplete
                raise BackendError(f"a worker computed key {row.get('key')} for the cell whose key here is {k}: "
                                   "its configuration differs from this client's")
            take(row)
    finally:
        if futures:  # interrupted or failed: drop the cells still queued on the cluster
            client.cancel(list(futures))
        if any(not isinstance(c, Cell) for c, _k in todo) and client.status == "running":
            try:  # the graphs the workers keep up between cells (stability.blackbox); their exit stops them too
                client.run(_close_graphs)
            except Exception:  # noqa: BLE001 - a worker lost meanwhile: the error that ended the sweep comes first
                pass


def _close_graphs() -> None:
    """On a worker: stop the black-box graph it keeps up between cells, if any."""
    mod = sys.modules.get("hogan_lab.stability.blackbox")
    if mod is not None:
        mod.close_graph()
