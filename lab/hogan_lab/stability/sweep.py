"""Stability sweep on the embedded path: a grid over K, B and M / m_n, force feedback on and off,
on the circle task and the press-and-slide probe; table, heat maps, and the sampled-data analysis
drawn over them.

    python -m hogan_lab.stability.sweep                        # the default map, all cores
    python -m hogan_lab.stability.sweep --grid small -j 2      # a few cells
    hogan-sweep ...                                  # the same, as a console script
    hogan-sweep --scheduler tcp://HOST:8786          # the cells on a running Dask cluster
    hogan-sweep --dask local:2                       # on a Dask LocalCluster of 2 workers here

Each cell runs the rig and controller cores in one process (hogan_lab.stability.inprocess), is labelled by
hogan_lab.stability.criterion.classify, and predicted by hogan_lab.stability.sampled. Finished cells are cached as
one JSON per cell in the cache folder, named by a hash of the cell's full parameters (rig,
controller, task, duration, criterion version), so an interrupted sweep resumes where it
stopped and a changed parameter never reuses a stale result. The table is written from the
cached rows in a fixed order, so a resumed sweep writes the same table as an uninterrupted one.
The cells run on a local process pool (default) or on Dask distributed (--scheduler); either way
the rows come back to this process, which alone writes the cache, so the two backends share it.

M is set as a ratio to m_n = 1 / (n^T Ma^-1 n), the arm's end-point inertia along the barrier
normal at the contact configuration (0, 0.40) m (hogan_lab.stability.inprocess.reference_normal_inertia).
"""
from __future__ import annotations

import argparse
import csv
import hashlib
import io
import json
import logging
import math
import multiprocessing as mp
import os
import sys
import time
from contextlib import ExitStack, contextmanager
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from impedance_controller.laws import DEFAULT_LAW, LAWS, law_fingerprint, resolve_law

from hogan_lab.stability import axes as axes_mod

REPO_ROOT = Path(__file__).resolve().parents[3]
# Bump when the criterion, the tasks or the runner change what a cell's result means.
CRITERION_VERSION = "stability-1"
TASKS = ("circle", "probe")
DEFAULT_K = (10.0, 20.0, 40.0, 65.67, 100.0, 200.0, 400.0, 1000.0, 2500.0)   # N/m
DEFAULT_B = (0.0, 1.0, 3.0, 10.0, 30.0, 100.0)                               # N s/m
DEFAULT_RATIO = (0.25, 0.5, 1.0, 2.0, 4.0)                                   # M / m_n
SMALL_K = (65.67, 1000.0)
SMALL_B = (3.0,)
SMALL_RATIO = (0.5, 2.0)
DURATION_S = 5.0
LOCAL_CLUSTER_PREFIX = "local:"  # scheduler spec of a LocalCluster on this machine
POOL_CHUNK_MAX = 4  # cells per message to a pool worker, at most (a cell is ~0.1 s)
# One BLAS/OpenMP thread per pool worker, as Dask's nanny gives its workers: a cell's linear algebra is
# 2x2 to 9x9, and OpenBLAS's idle threads spin, taking CPU from the other workers (measured: about 15 %
# of a cell's CPU time, on 2 cores). Set only where the user has not set them.
WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
CONNECT_TIMEOUT_S = 10.0  # s: default bound on reaching the scheduler and on its first worker

# The control laws (impedance_controller.laws), in table order; eq23 is the paper's and the default.
# jt_pd has neither a target inertia nor force feedback: grid() gives it M = m_n (ratio 1, the arm's own
# inertia, which is what it realises) and force feedback off only, not copies of one run.
LAW_ORDER = tuple(LAWS)
NO_INERTIA_SHAPING = ("jt_pd",)

TABLE_COLUMNS = (
    "law", "task", "force_feedback", "env_k_npm", "k_npm", "b_nspm", "m_ratio", "m_kg", "m_n_kg", "ff_gain",
    "label", "reasons", "predicted", "agree", "rho_free", "rho_contact",
    "osc_free_rms_m", "losses_sustained", "n_contact_episodes", "force_osc_ratio",
    "force_peak_hz", "force_peak_share", "sustained_mean_force_N", "joystick_clipped_fraction",
    "torque_clipped_fraction", "max_depth_m", "ideal_touch_s", "n_samples", "error", "key",
)


@dataclass(frozen=True)
class Cell:
    """One sweep cell (SI units)."""

    task: str               # 'circle' | 'probe'
    force_feedback: bool    # joystick force fed back in eq. 23
    k_npm: float            # target stiffness K (isotropic), N/m
    b_nspm: float           # target damping B (isotropic), N s/m
    m_ratio: float          # M / m_n, dimensionless
    duration_s: float = DURATION_S  # simulated run length, s
    env_k_npm: float = 0.0  # environment: the barrier's mount stiffness along n, N/m; 0 (or inf) = rigid
    law: str = DEFAULT_LAW  # the controller's law: a built-in name, an entry point or package.module:Class
    # the cell's value of each --axis (stability.axes): ((name, value), ...), in the axes' order
    axes: tuple[tuple[str, Any], ...] = ()
    law_params: str = ""  # a plugin law's own parameters, JSON text ("" = none; the built-in laws take none)

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ValueError(f"task: must be one of {TASKS}, got {self.task!r}")
        if self.law not in LAWS:
            resolve_law(self.law)  # DomainError (a ValueError) naming what is wrong with the plugin
        elif self.law_params:
            raise ValueError(f"law_params: the built-in law {self.law!r} takes none")
        if not isinstance(self.axes, tuple) or not all(isinstance(a, tuple) and len(a) == 2 for a in self.axes):
            raise ValueError(f"axes: expected ((name, value), ...), got {self.axes!r}")
        if not isinstance(self.force_feedback, bool):
            raise ValueError(f"force_feedback: expected a bool, got {self.force_feedback!r}")
        for name, lo_open in (("k_npm", False), ("b_nspm", False), ("m_ratio", True), ("duration_s", True)):
            v = getattr(self, name)
            if isinstance(v, bool) or not math.isfinite(float(v)) or float(v) < 0 or (lo_open and float(v) == 0):
                raise ValueError(f"{name}: must be finite and {'> 0' if lo_open else '>= 0'}, got {v!r}")
            object.__setattr__(self, name, float(v))
        e = self.env_k_npm
        if isinstance(e, bool) or math.isnan(float(e)) or float(e) < 0:
            raise ValueError(f"env_k_npm: must be >= 0 N/m (0 or inf = rigid), got {e!r}")
        object.__setattr__(self, "env_k_npm", 0.0 if math.isinf(float(e)) else float(e))

    @property
    def rigid(self) -> bool:
        """The barrier is rigid (static), as in the paper."""
        return self.env_k_npm == 0.0


def grid(tasks: Sequence[str] = TASKS, ff: Sequence[bool] = (True, False), k: Sequence[float] = DEFAULT_K,
         b: Sequence[float] = DEFAULT_B, ratio: Sequence[float] = DEFAULT_RATIO,
         duration_s: float = DURATION_S, env_k: Sequence[float] = (0.0,),
         laws: Sequence[str] = (DEFAULT_LAW,), axes: Sequence[axes_mod.Axis] = (),
         law_params: str = "") -> list[Cell]:
    """All cells of the product, in table order (env_k: barrier mount stiffnesses, N/m, 0 = rigid; laws:
    built-in names, entry points or import paths; axes: (name, values) of stability.axes, each value
    checked by the nodes' specs first; law_params: the plugin laws' own parameters, JSON text). A law without
    inertia shaping (jt_pd) gets M / m_n = 1 and force feedback off only."""
    axes_mod.check_axes(axes)
    cells = []
    for setting in axes_mod.settings(axes):
        for lw in laws:
            lff, lratio = ((False,), (1.0,)) if lw in NO_INERTIA_SHAPING else (ff, ratio)
            lp = "" if lw in LAWS else law_params
            cells += [Cell(tk, f, kv, bv, r, duration_s, ek, lw, setting, lp) for ek in env_k for tk in tasks
                      for f in lff for r in lratio for bv in b for kv in k]
    return cells


# --- one cell -------------------------------------------------------------------------------------

# (cell, rig overrides as JSON, the default YAMLs' stamp) -> _setup's tuple, per process: run_cell and
# cell_key both need it and building the validated configs was a cell's largest fixed cost (issue 14).
# Everything in it is frozen (configs, profile, barrier) or a float, so sharing it is safe.
_SETUP_MEMO: dict[tuple[Any, ...], tuple[Any, ...]] = {}
_SETUP_MEMO_MAX = 4096  # entries (a few kB each); beyond it the memo starts afresh


def _setup(cell: Cell, rig_overrides: dict[str, Any] | None = None):
    """(rig cfg, controller cfg, profile, barrier, m_n, M) of a cell (memoised, see _SETUP_MEMO)."""
    from hogan_lab.stability.inprocess import defaults_stamp

    try:
        memo_key = (cell, json.dumps(rig_overrides or {}, sort_keys=True), defaults_stamp())
    except TypeError:  # an override that is not JSON: not memoised
        return _build_setup(cell, rig_overrides)
    hit = _SETUP_MEMO.get(memo_key)
    if hit is None:
        m_key = ("m_n", cell.axes) + memo_key[1:]  # m_n depends on the rig overrides and axes alone
        m_n = _SETUP_MEMO.get(m_key)
        hit = _build_setup(cell, rig_overrides, m_n)
        if len(_SETUP_MEMO) >= _SETUP_MEMO_MAX:
            _SETUP_MEMO.clear()
        _SETUP_MEMO[memo_key] = hit
        _SETUP_MEMO[m_key] = hit[4]
    return hit


def _build_setup(cell: Cell, rig_overrides: dict[str, Any] | None = None, m_n: float | None = None):
    from hogan_lab.stability.inprocess import ProbeProfile, configs, reference_normal_inertia
    from hogan_lab.analysis.ideal import Barrier

    ax = axes_mod.expand(cell.axes)
    if m_n is None:
        rig0, ctrl0, _ = configs(rig={**(rig_overrides or {}), **ax["rig"]}, controller=ax["controller"])
        m_n = reference_normal_inertia(rig0, ctrl0)
    M = cell.m_ratio * m_n
    ctrl = {**ax["controller"], "M": [M, 0.0, 0.0, M], "B": [cell.b_nspm, 0.0, 0.0, cell.b_nspm],
            "K": [cell.k_npm, 0.0, 0.0, cell.k_npm], "force_feedback": cell.force_feedback, "law": cell.law}
    if cell.law_params:
        ctrl["law_params"] = cell.law_params
    rig = {**(rig_overrides or {}), **ax["rig"]}
    if not cell.rigid:  # the mount's mass and damping: the rig's (overrides, else its YAML defaults)
        rig["barrier.mount_stiffness_npm"] = cell.env_k_npm
    if cell.task == "probe":
        prof = ProbeProfile()
        rig["initial.tip_m"] = list(prof.start_m)
    rig_cfg, ctrl_cfg, circle = configs(rig=rig, controller=ctrl, trajectory=ax["trajectory"])
    profile = circle if cell.task == "circle" else prof
    nx, ny = rig_cfg.barrier_normal
    barrier = Barrier(tuple(rig_cfg.barrier.point_m), (-nx, -ny))
    return rig_cfg, ctrl_cfg, profile, barrier, m_n, M


def cell_key(cell: Cell, rig_overrides: dict[str, Any] | None = None) -> str:
    """SHA-256 (first 20 hex digits) of everything that defines the cell's result."""
    rig_cfg, ctrl_cfg, profile, barrier, m_n, M = _setup(cell, rig_overrides)
    c = ctrl_cfg
    cell_doc, rig_doc = asdict(cell), rig_cfg.to_dict()
    if not rig_cfg.barrier.mounted:  # rigid: the keys of the cells from before the environment axis
        cell_doc.pop("env_k_npm")
        for k in [k for k in rig_doc if k.startswith("barrier.mount_")]:
            rig_doc.pop(k)
    ctrl_doc = {"M": c.impedance.to_lists(), "ff": c.force_feedback, "model": asdict(c.model),
                "velocity_period_s": c.velocity_period_s, "torque_limit_nm": c.torque_limit_nm}
    if cell.law == DEFAULT_LAW:  # eq. 23: the keys of the cells from before the law axis
        cell_doc.pop("law")
    else:
        ctrl_doc["law"] = c.law
        if c.law == "admittance":
            ctrl_doc["admittance"] = asdict(c.admittance)
        if c.law not in LAWS:  # a plugin: its code and its own parameters decide the result too
            ctrl_doc["law_code"] = law_fingerprint(c.law)
            ctrl_doc["law_params"] = dict(c.law_params)
    if cell.axes:
        ctrl_doc.update(rate_hz=c.rate_hz, input_deadline_s=c.input_deadline_s, stale_cycles=c.stale_cycles)
    else:  # the keys of the cells from before the axes
        cell_doc.pop("axes")
    if not cell.law_params:
        cell_doc.pop("law_params")
    doc = {
        "criterion": CRITERION_VERSION,
        "cell": cell_doc,
        "rig": rig_doc,
        "controller": ctrl_doc,
        "profile": {"type": type(profile).__name__, **{k: v for k, v in asdict(profile).items()}},
    }
    blob = json.dumps(doc, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:20]


def run_cell(cell: Cell, rig_overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run one cell on the embedded path; its table row (plain JSON types)."""
    from hogan_lab.stability.inprocess import run_embedded
    from hogan_lab.stability.sampled import predicted_label
    from hogan_lab.stability.criterion import classify

    t0 = time.perf_counter()
    rig_cfg, ctrl_cfg, profile, barrier, m_n, M = _setup(cell, rig_overrides)
    run = run_embedded(rig_cfg, ctrl_cfg, profile, cell.duration_s)
    v = classify(run, barrier, M, cell.b_nspm, cell.k_npm, run.error)
    # the cell's own law and rig in the sampled-data analysis (friction, joystick, mounted barrier included)
    loop_kw = analysis_params(rig_cfg.to_dict(), ctrl_cfg)
    if cell.law in LAWS:
        alts = free_alternatives(cell.law, rig_cfg.to_dict(), ctrl_cfg)
        pred, rf, rc = predicted_label(m_n, M, cell.k_npm, cell.b_nspm, cell.force_feedback, law=cell.law,
                                       free_alternatives=alts, **loop_kw)
    else:  # a plugin law: the sampled-data analysis knows the built-in laws only
        pred, rf, rc = None, None, None
    d = v.to_dict()
    row = {
        "law": cell.law, "task": cell.task, "force_feedback": cell.force_feedback, "env_k_npm": cell.env_k_npm,
        "k_npm": cell.k_npm, "b_nspm": cell.b_nspm, "m_ratio": cell.m_ratio, "m_kg": M, "m_n_kg": m_n,
        # G of eq. 24 (jt_pd: 0, no force feedback; admittance: none, the force acts through the reference)
        "ff_gain": None if cell.law == "admittance" else m_n / M - 1.0,
        "label": v.label, "reasons": ";".join(v.reasons), "predicted": pred,
        "agree": None if pred is None else pred == v.label,
        "rho_free": rf, "rho_contact": rc,
        "joystick_clipped_fraction": float(np.mean(run.joystick_clipped)) if run.t.size else None,
        "torque_clipped_fraction": float(np.mean(run.torque_clipped)) if run.t.size else None,
        "duration_s": cell.duration_s,
        **dict(cell.axes),
    }
    for k in TABLE_COLUMNS:
        if k not in row and k in d:
            row[k] = d[k]
    row["key"] = cell_key(cell, rig_overrides)
    row["wall_s"] = time.perf_counter() - t0  # in the cache only, never in the table
    return row


def analysis_params(rig: dict[str, Any], ctrl_cfg: Any) -> dict[str, Any]:
    """sampled.rig_loop_params of a rig (dotted parameters) and a ControllerConfig (its cycle and, if it has
    them, the admittance law's joint PD gains)."""
    from hogan_lab.stability.sampled import rig_loop_params

    ctrl = {"velocity_period_s": ctrl_cfg.velocity_period_s}
    pd = getattr(ctrl_cfg, "admittance", None)
    if pd is not None:
        ctrl.update({"admittance.kp_nm_per_rad": list(pd.kp_nm_per_rad),
                     "admittance.kd_nms_per_rad": list(pd.kd_nms_per_rad)})
    return rig_loop_params(rig, ctrl)


def free_alternatives(law: str, rig: dict[str, Any], ctrl_cfg: Any) -> list[dict[str, float]]:
    """The free-motion loops the analysis checks besides the normal one: for a law without inertia shaping
    (jt_pd) the arm's own principal directions (sampled.principal_free_loops); none for the others."""
    if law not in NO_INERTIA_SHAPING:
        return []
    from hogan_lab.stability.sampled import contact_configuration, principal_free_loops

    q, _ = contact_configuration(rig)
    return principal_free_loops(rig, ctrl_cfg.model.endpoint_inertia(q))


def _error_row(cell: Cell, ov: dict[str, Any] | None, exc: BaseException) -> dict[str, Any]:
    """The row of a cell that raised: label 'error', the exception in the error column (either backend)."""
    return {"law": cell.law, "task": cell.task, "force_feedback": cell.force_feedback, "env_k_npm": cell.env_k_npm,
            "k_npm": cell.k_npm, "b_nspm": cell.b_nspm, "m_ratio": cell.m_ratio, **dict(cell.axes), "label": "error",
            "error": f"{type(exc).__name__}: {exc}", "key": cell_key(cell, ov)}


def _worker(args: tuple[Cell, dict[str, Any] | None]) -> dict[str, Any]:
    cell, ov = args
    try:
        return run_cell(cell, ov)
    except Exception as exc:  # noqa: BLE001 - one bad cell must not kill the sweep; it is reported
        return _error_row(cell, ov, exc)


# --- the runner -----------------------------------------------------------------------------------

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


def _write_json(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(data, sort_keys=True, allow_nan=False, default=_nan_none))
    os.replace(tmp, path)  # atomic: an interrupted write leaves no half file


def _nan_none(o: Any) -> Any:
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(f"not JSON: {o!r}")


def load_cached(cache_dir: Path, key: str) -> dict[str, Any] | None:
    """The cached row of a key, or None (a damaged file counts as missing)."""
    p = Path(cache_dir) / f"{key}.json"
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError):
        return None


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
        with dask_client(scheduler, connect_timeout_s, laws=[c.law for c in cells]) as client:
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
    queued: set[str] = set()  # (a set: the default map's 1080 keys made this loop quadratic)
    for c, k in zip(cells, keys):
        r = load_cached(cache, k)
        if r is not None and r.get("label") != "error":
            rows[k] = r
        elif k not in queued:
            queued.add(k)
            todo.append((c, k))
    bar = _Progress(len(set(keys)), len(rows), enabled=progress)

    def take(row: dict[str, Any]) -> None:
        _write_json(cache / f"{row['key']}.json", row)
        rows[row["key"]] = row
        bar.step(row)
        if on_result is not None:
            on_result(row)

    try:
        if client is not None:
            if todo:
                _run_dask(client, todo, rig_overrides, take)
        elif jobs == 1 or len(todo) <= 1:
            for c, _ in todo:
                take(_worker((c, rig_overrides)))
        elif todo:
            ctx = mp.get_context(start_method)
            n_workers = min(jobs, len(todo))
            with _worker_environ():  # the spawned workers take the environment of this moment
                pool = ctx.Pool(n_workers)
            # a few cells per message on a large sweep (fewer round trips), few enough that the last
            # chunks still spread over the workers and that Ctrl-C loses little finished work
            chunk = max(1, min(POOL_CHUNK_MAX, len(todo) // (8 * n_workers)))
            try:
                for row in pool.imap_unordered(_worker, [(c, rig_overrides) for c, _ in todo], chunksize=chunk):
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


# --- the Dask distributed backend -----------------------------------------------------------------
# The cells are the same function (_worker) on either backend; only where it runs changes. The
# client keeps the cache: workers need no shared file system and never write a file.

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
        import importlib
        import importlib.metadata as md
        import platform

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
    differs from the client's (a worker may join after the start-up check), else _worker."""
    diff = env_mismatch(client_env, environment(_env_laws(client_env)))
    if diff is not None:
        return {"__env_mismatch__": diff}
    return _worker(args)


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
        import distributed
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


def _run_dask(client: Any, todo: Sequence[tuple[Cell, str]], rig_overrides: dict[str, Any] | None,
              take: Callable[[dict[str, Any]], None]) -> None:
    """Submit the cells to the cluster and take() each row as it comes back (any order)."""
    from distributed import as_completed

    env = environment([c.law for c, _k in todo])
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
                row = _error_row(c, rig_overrides, exc)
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


# --- outputs --------------------------------------------------------------------------------------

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
    names = {k for r in rows for k in r if k.partition(".")[0] in (*axes_mod.SECTIONS, "interface")}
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
    (rows cached before the law axis are eq. 23's)."""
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
    """A row's law (rows cached before the law axis have none: eq. 23)."""
    return row.get("law") or DEFAULT_LAW


def row_setting(row: dict[str, Any], names: Sequence[str]) -> tuple[tuple[str, Any], ...]:
    """A row's axis values as a Setting (lists back to tuples)."""
    return tuple((n, tuple(row[n]) if isinstance(row.get(n), list) else row.get(n)) for n in names if n in row)


def summary(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Counts of labels and the agreement with the analysis, per task and force feedback (eq. 23:
    'task/ff=on' as before the law axis; another law: 'law:task/ff=on' and 'law:all')."""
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


def write_maps(rows: Sequence[dict[str, Any]], out_dir: str | Path, analysis_points: int = 60) -> list[Path]:
    """One heat map per law, environment and task (map_<task>.png for eq. 23 on the rigid barrier,
    map_<law>_<task>.png for another law, with _envk<N/m> for a mounted barrier): rows = force feedback
    on / off, columns = M / m_n; cells coloured by the measured label; lines: the law's sampled-data
    analysis' boundaries (spectral radius 1) of free motion (dashed) and of contact (solid), for that
    environment; x = cells where the analysis predicts another label."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    from hogan_lab.base.nodeparams import default_params
    from hogan_lab.stability.sampled import MARGINAL_TOL, OneDofLoop, radius_grid, rig_loop_params

    # the analysis' boundaries are drawn for the packages' default rig and controller, in each environment
    import dataclasses

    from hogan_lab.stability.inprocess import configs

    rig0 = default_params("rig_sim")
    _, ctrl0, _ = configs()

    def env_loop_kw(env_k: float, setting: tuple[tuple[str, Any], ...]) -> dict[str, Any]:
        ax = axes_mod.expand(setting)
        rig = {**default_params("rig_sim"), **ax["rig"]}
        if env_k:
            rig = {**rig, "barrier.mount_stiffness_npm": env_k}
        return rig_loop_params(rig, {**default_params("impedance_controller"), **ax["controller"]})

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    names = ("stable", "chattering", "divergent", "error")
    cmap = ListedColormap([_COLORS[n] for n in names])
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
        loop_kw = env_loop_kw(env_k, setting)
        tip_mass_kg = loop_kw.pop("tip_mass_kg")
        analysed = law in LAWS  # the sampled-data analysis knows the built-in laws only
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
                img = np.full((len(bs), len(ks)), np.nan)
                for r in rs:
                    if r["force_feedback"] == ff and r["m_ratio"] == ratio:
                        yi, xi = bs.index(r["b_nspm"]), ks.index(r["k_npm"])
                        img[yi, xi] = names.index(r["label"]) if r["label"] in names else 3
                        if r.get("predicted") and r["predicted"] != r["label"]:
                            ax.plot(xi, yi, "kx", ms=6, mew=1.2)
                ax.imshow(img, origin="lower", cmap=cmap, vmin=-0.5, vmax=3.5, aspect="auto", interpolation="nearest")
                r0 = next(r for r in rs if r["m_ratio"] == ratio)
                m_n, M = r0["m_n_kg"], r0["m_kg"]
                if analysed and len(ks) > 1 and len(bs) > 1:
                    free_loop = OneDofLoop(m_n, M, 1.0, 1.0, ff, False, tip_mass_kg=tip_mass_kg, law=law, **loop_kw)
                    free = radius_grid(free_loop, kf, bf)
                    for alt in free_alternatives(law, rig0, ctrl0):
                        free = np.maximum(free, radius_grid(dataclasses.replace(free_loop, **alt), kf, bf))
                    cont = radius_grid(OneDofLoop(m_n, M, 1.0, 1.0, ff, True, tip_mass_kg=tip_mass_kg, law=law,
                                                  **loop_kw), kf, bf)
                    X, Y = np.meshgrid(kx, by)
                    # the boundary predicted_label uses (a marginal |z| = 1, e.g. an undamped reference, is not one)
                    edge = [1.0 + MARGINAL_TOL]
                    ax.contour(X, Y, free, levels=edge, colors="k", linestyles="--", linewidths=1.2)
                    ax.contour(X, Y, cont, levels=edge, colors="b", linestyles="-", linewidths=1.2)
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
        handles = [Patch(color=_COLORS[n], label=n) for n in names[:3]]
        handles += [plt.Line2D([], [], color="k", ls="--", label="analysis: free motion |z|=1"),
                    plt.Line2D([], [], color="b", ls="-", label="analysis: contact |z|=1"),
                    plt.Line2D([], [], color="k", marker="x", ls="", label="analysis disagrees")]
        fig.legend(handles=handles, loc="lower center", ncol=6, fontsize=7, frameon=False)
        env = f"barrier on {env_k:g} N/m" if env_k else "rigid barrier"
        iface = (f"{1.0 / loop_kw['period_s']:.4g} Hz, {loop_kw['delay_s'] * 1e3:g} ms delay"
                 + (f")\n({axes_mod.label(setting)}" if setting else ""))
        fig.suptitle(f"Measured stability, law {law}, {task} task, {env} (embedded path, {iface})", fontsize=10)
        fig.tight_layout(rect=(0, 0.06, 1, 0.92 if setting else 0.95))
        law_stem = law if law in LAWS else "".join(c if c.isalnum() else "_" for c in law)
        stem = f"map_{task}" if law == DEFAULT_LAW else f"map_{law_stem}_{task}"
        if setting:
            stem += "_" + "".join(c if c.isalnum() or c in "=.-" else "_" for c in axes_mod.label(setting))
        p = out / (f"{stem}_envk{env_k:g}.png" if env_k else f"{stem}.png")
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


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


def _floats(s: str) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in s.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {s!r}") from None


def _frac(v: float | None) -> str:
    return "-" if v is None else f"{v:.3f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hogan-sweep", description=__doc__.split("\n\n")[0])
    ap.add_argument("--grid", choices=("default", "small"), default="default",
                    help="preset grid (overridden by --k/--b/--ratio)")
    ap.add_argument("--k", type=_floats, help="K values, N/m, comma-separated")
    ap.add_argument("--b", type=_floats, help="B values, N s/m, comma-separated")
    ap.add_argument("--ratio", type=_floats, help="M / m_n values, comma-separated")
    ap.add_argument("--tasks", default=",".join(TASKS), help="circle,probe")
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
    ap.add_argument("-j", "--jobs", type=int, default=None,
                    help="worker processes of the local pool (default: all cores)")
    ap.add_argument("--scheduler", "--dask", dest="scheduler", metavar="tcp://HOST:PORT|local:N", default=None,
                    help="run the cells on Dask distributed: a running scheduler's address, or local:N for a "
                         "LocalCluster of N worker processes on 127.0.0.1 (default: the local pool)")
    ap.add_argument("--connect-timeout", type=float, default=CONNECT_TIMEOUT_S,
                    help="with --scheduler: longest wait for the scheduler and its first worker, s")
    ap.add_argument("--cache", default=str(REPO_ROOT / "results" / "sweep_cache"),
                    help="cache folder (one JSON per cell)")
    ap.add_argument("--out", default=str(REPO_ROOT / "results" / "sweep"), help="folder for the table and maps")
    ap.add_argument("--no-figures", action="store_true", help="table and summary only")
    ap.add_argument("--quiet", action="store_true", help="no progress line")
    a = ap.parse_args(argv)
    small = a.grid == "small"
    try:
        tasks = tuple(t.strip() for t in a.tasks.split(",") if t.strip())
        ffmap = {"on": True, "off": False}
        ffs = tuple(ffmap[f.strip()] for f in a.ff.split(",") if f.strip())
        laws = tuple(lw.strip() for lw in a.law.split(",") if lw.strip())
        law_params = ""
        if a.law_params:
            from impedance_controller.params import parse_law_params

            law_params = json.dumps(parse_law_params(a.law_params), sort_keys=True)
            if all(lw in LAWS for lw in laws):
                raise ValueError("--law-params: only a plugin law takes parameters of its own")
        ax = [axes_mod.parse_axis(spec) for spec in a.axis]
        cells = grid(tasks, ffs, a.k or (SMALL_K if small else DEFAULT_K), a.b or (SMALL_B if small else DEFAULT_B),
                     a.ratio or (SMALL_RATIO if small else DEFAULT_RATIO), a.duration, a.env_k, laws, ax, law_params)
        for lw in sorted(set(laws) - set(LAWS)):  # a plugin must accept its parameters before any cell runs
            _setup(next(c for c in cells if c.law == lw))
    except (KeyError, ValueError) as exc:
        print(f"hogan-sweep: bad grid: {exc}", file=sys.stderr)
        return 2
    if a.scheduler is not None:
        try:
            parse_scheduler(a.scheduler)
            if a.jobs is not None:
                raise ValueError("-j sizes the local pool; with --scheduler the cluster's workers run the cells")
            if not (math.isfinite(a.connect_timeout) and a.connect_timeout > 0):
                raise ValueError(f"--connect-timeout: must be finite and > 0 s, got {a.connect_timeout}")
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
    s = summary(rows)
    print(f"{len(rows)} cells in {time.monotonic() - t0:.1f} s wall")
    for g, v in s.items():
        if isinstance(v, dict):
            print(f"  {g:<18} stable {v['n_stable']:4d}  chattering {v['n_chattering']:4d}  "
                  f"divergent {v['n_divergent']:4d}"
                  f"  error {v['n_error']:3d}  agree {_frac(v['agree_3way'])} "
                  f"(stable/not {_frac(v['agree_stable_or_not'])})")
    for name, p in paths.items():
        print(f"{name}: {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
