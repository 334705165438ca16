"""Shared pieces of the benchmark suite: statistics as JSON figures, the machine, RSS sampling, the schema.

A *figure* in the report is a dict ``{"unit": str, "n_samples": int, <stat>: float, ...}``: every
number carries the count of measurements behind it, so a reader (and tests/test_benchmarks.py)
can tell a measurement from a placeholder.
"""
from __future__ import annotations

import math
import os
import platform
import socket
import threading
import time
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

LSI11_CYCLE_S = 9e-3  # the paper's computational cycle (LSI-11/23), s

# Every figure the full report must hold (section.figure), and the statistics each must carry.
# run_all.py writes them all in --quick mode too, only from fewer samples.
DIST = ("median", "p99", "max")  # a distribution summary
REQUIRED_FIGURES: dict[str, tuple[str, ...]] = {
    # law (bench_law.py): cost per call, s
    "law.impedance_law": DIST,
    "law.impedance_law_tuple": DIST,
    "law.impedance_law_no_ff": DIST,
    "law.numpy_baseline": DIST,
    "law.backward_difference": DIST,
    "law.timer_overhead": DIST,
    "law.arithmetic_floor": ("value",),  # batched eq. 23, s per evaluation
    "law.baseline_agreement": ("value",),  # max |tau_law - tau_numpy|, N m
    # rig core (bench_rig.py): simulated s per wall s
    "rig.core_1x": ("median", "min"),
    "rig.core_2x": ("median", "min"),
    "rig.core_4x": ("median", "min"),
    "rig.physics_per_cycle": ("median",),  # s of wall per 9 ms cycle at the default step
    # lockstep graph (bench_graph.py)
    "lockstep.speedup": ("value",),  # simulated s per wall s, probe attached
    "lockstep.speedup_no_probe": ("value",),
    "lockstep.cycle": DIST,  # wall s per cycle, /clock to /clock
    "lockstep.rig_publish": DIST,  # /clock -> /rig/joint_pots publish, s
    "lockstep.clock_to_x0": DIST,  # /clock publish -> /virtual_position publish (DDS hop + trajectory)
    "lockstep.x0_to_torque": DIST,  # /virtual_position -> /rig/torque_cmd publish (DDS hop + controller)
    "lockstep.torque_to_clock": DIST,  # torque publish -> next /clock (DDS hop + rig: command, physics, sample)
    "lockstep.law_in_node": DIST,  # compute_time column, s
    "lockstep.resends": ("value",),
    # realtime graph at 111 Hz and 1 kHz (bench_graph.py)
    **{f"realtime_{r}.{f}": s for r in ("111hz", "1khz") for f, s in (
        ("rig_period", ("std", "p99_abs_dev", "max_abs_dev", "median")),
        ("controller_period", ("std", "p99_abs_dev", "max_abs_dev", "median")),
        ("latency", ("p50", "p99", "max")),
        ("controller_reaction", ("p50", "p99", "max")),
        ("law_in_node", DIST),
        ("missed", ("value", "fraction")),
        ("unanswered_at_probe", ("value", "fraction")),
        ("realtime_factor", ("value",)),
    )},
    # main job (hogan-paper, subprocess)
    "main_job.wall": ("value",),
    # memory over a realtime run (bench_memory.py), kB and kB/min
    **{f"memory.{n}": ("start_kb", "end_kb", "max_kb", "slope_kb_per_min")
       for n in ("rig_sim", "trajectory_virtual", "impedance_controller")},
    # the profile of the lockstep loop in-process
    "profile.cycles": ("value",),
}


def figure(samples: Iterable[float] | np.ndarray, unit: str, **extra: Any) -> dict[str, Any]:
    """A distribution figure: n_samples, median/p50, p99, max, min, mean, std of finite samples."""
    a = np.asarray(list(samples) if not isinstance(samples, np.ndarray) else samples, dtype=float)
    a = a[np.isfinite(a)]
    out: dict[str, Any] = {"unit": unit, "n_samples": int(a.size)}
    if a.size:
        med = float(np.median(a))
        out.update(median=med, p50=med, p99=float(np.percentile(a, 99)), max=float(a.max()),
                   min=float(a.min()), mean=float(a.mean()), std=float(a.std()))
    out.update(extra)
    return out


def period_figure(periods_s: np.ndarray, nominal_s: float) -> dict[str, Any]:
    """Period jitter: std of the periods and |period - nominal| p99 and max, s."""
    dev = np.abs(np.asarray(periods_s, dtype=float) - nominal_s)
    f = figure(periods_s, "s", nominal=nominal_s)
    if dev.size:
        f.update(p99_abs_dev=float(np.percentile(dev, 99)), max_abs_dev=float(dev.max()))
    return f


def scalar(value: float, unit: str, n_samples: int, **extra: Any) -> dict[str, Any]:
    """A single-number figure and how many measurements it comes from."""
    return {"unit": unit, "n_samples": int(n_samples), "value": float(value), **extra}


def count_figure(count: int, total: int, unit: str = "cycles") -> dict[str, Any]:
    """A count out of total (n_samples = total), with its fraction."""
    frac = count / total if total > 0 else float("nan")
    return {"unit": unit, "n_samples": int(total), "value": float(count), "fraction": float(frac)}


def linear_slope(t_s: Sequence[float], y: Sequence[float]) -> float:
    """Least-squares slope dy/dt (per s); nan with fewer than 2 points."""
    t, v = np.asarray(t_s, float), np.asarray(y, float)
    if t.size < 2 or np.ptp(t) == 0:
        return float("nan")
    return float(np.polyfit(t - t[0], v, 1)[0])


def check_report(report: dict[str, Any]) -> list[str]:
    """Problems with a report: a missing figure or statistic, n_samples < 1, a non-finite value."""
    problems = []
    for path, stats in REQUIRED_FIGURES.items():
        sec, name = path.split(".", 1)
        fig = report.get("sections", {}).get(sec, {}).get("figures", {}).get(name)
        if not isinstance(fig, dict):
            problems.append(f"{path}: missing")
            continue
        n = fig.get("n_samples")
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            problems.append(f"{path}: n_samples must be an integer >= 1, got {n!r}")
        for s in stats:
            v = fig.get(s)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                problems.append(f"{path}.{s}: must be a finite number, got {v!r}")
    for t in report.get("targets", []):
        if not isinstance(t.get("met"), bool):
            problems.append(f"target {t.get('name')!r}: 'met' must be true/false")
    if not report.get("targets"):
        problems.append("targets: none")
    return problems


def machine_info() -> dict[str, Any]:
    """What the run ran on: CPU, cores, memory, load, OS, Python and library versions."""
    info: dict[str, Any] = {
        "host": socket.gethostname(), "os": platform.platform(), "machine": platform.machine(),
        "python": f"{platform.python_implementation()} {platform.python_version()}",
        "numpy": np.__version__, "cpus": os.cpu_count(),
    }
    try:
        info["cpus_usable"] = len(os.sched_getaffinity(0))
    except AttributeError:
        pass
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu"] = line.split(":", 1)[1].strip()
                break
        mem = Path("/proc/meminfo").read_text().splitlines()[0].split()
        info["mem_total_mb"] = round(int(mem[1]) / 1024)
    except (OSError, IndexError, ValueError):
        pass
    try:
        info["load_avg_1_5_15"] = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        pass
    for mod in ("pymunk", "rclpy"):
        try:
            from importlib.metadata import version

            info[mod] = version(mod)
        except Exception:  # noqa: BLE001 - version info is a courtesy
            pass
    info["rmw"] = os.environ.get("RMW_IMPLEMENTATION", "default (rmw_fastrtps_cpp)")
    return info


def rss_kb(pid: int) -> int | None:
    """Resident set size of a process, kB (VmRSS of /proc/<pid>/status); None once it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        return None
    return None


class RssSampler:
    """Samples VmRSS of named pids every period_s in a thread: {name: [(t_s, kB), ...]}."""

    def __init__(self, pids: dict[str, int], period_s: float = 1.0) -> None:
        self.pids, self.period_s = dict(pids), period_s
        self.samples: dict[str, list[tuple[float, int]]] = {n: [] for n in pids}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._t0 = time.monotonic()

    def _loop(self) -> None:
        nxt = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            for n, pid in self.pids.items():
                kb = rss_kb(pid)
                if kb is not None:
                    self.samples[n].append((now - self._t0, kb))
            nxt += self.period_s
            self._stop.wait(max(0.0, nxt - time.monotonic()))

    def __enter__(self) -> "RssSampler":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def figures(self) -> dict[str, dict[str, Any]]:
        """Per process: start, end, max RSS (kB) and the slope of a linear fit (kB/min)."""
        out = {}
        for n, s in self.samples.items():
            if not s:
                out[n] = {"unit": "kB", "n_samples": 0}
                continue
            t = [x[0] for x in s]
            kb = [x[1] for x in s]
            out[n] = {"unit": "kB", "n_samples": len(s), "start_kb": float(kb[0]), "end_kb": float(kb[-1]),
                      "max_kb": float(max(kb)), "slope_kb_per_min": linear_slope(t, kb) * 60.0,
                      "span_s": float(t[-1] - t[0])}
        return out


PYTHON_LOOP_N = 10_000_000  # the fixed pure-Python loop of python_loop_s


def python_loop_s(n: int = PYTHON_LOOP_N) -> float:
    """Wall time of a fixed pure-Python loop (n additions), s: the machine's Python speed right now, printed
    beside realtime figures so that a slow machine is told from a slow graph."""
    t = time.perf_counter()
    x = 0
    for i in range(n):
        x += i
    return time.perf_counter() - t
