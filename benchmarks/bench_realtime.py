"""Realtime at 111 Hz, side by side: an idle machine and two busy processes, with and without a
real-time priority, the graph as a process per node and composed.

    .venv/bin/python benchmarks/bench_realtime.py [--duration 60] [--priority 50] [--composition composed]
    .venv/bin/python benchmarks/run_all.py --only realtime [--quick]

Each case is the three nodes (bench_graph.run_graph, the probe on every topic, in a process of its own)
for `duration` s of wall time: "separate", a process per node; "composed", hogan-composed (one process,
the rig's sampling loop in its main thread, the controller and trajectory_virtual on an executor thread;
docs/architecture.md). "busy 2" runs two `python -c 'while True: pass'` beside the graph for the
whole case. "SCHED_FIFO p" sets realtime_priority = p on the rig, the controller and trajectory_virtual
(what the OS granted is read back from the rig's stats; 0 = refused). Figures per case:

- missed commands: the rig's commands_missed / its cycles (a command not there at the D/A instant);
- overruns and instants skipped: the rig's converter clock (an instant served after the next one);
- sample-instant error: DDS source timestamp of each /rig/joint_pots - its stamp t_k, i.e. how late
  after its instant the sample went out (p50 / p99 / max), measured at the probe;
- sample-to-torque latency: the torque answering sample k received at the probe - t_k (p50 / p99);
- watchdog trips (the rig's count).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any, Callable

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import bench_graph  # noqa: E402
from common import python_loop_s  # noqa: E402

BUSY_CODE = "while True: pass"
DEFAULT_PRIORITY = 50  # SCHED_FIFO priority asked for in the "with priority" cases (1-99)
COMPOSITIONS = ("separate", "composed")  # bench_graph.run_graph's


def cases(priority: int) -> list[tuple[int, int]]:
    """(busy processes, realtime_priority) for each case of a composition, in the order they run."""
    return [(0, 0), (2, 0), (0, priority), (2, priority)]


def _pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if x.size else float("nan")


def one_case(duration_s: float, busy: int, priority: int, composition: str = "separate") -> dict[str, Any]:
    """One realtime run with `busy` CPU-bound processes beside it; its figures (SI units)."""
    # every node on the sample's path to its torque: the rig, x0's trajectory_virtual, the controller
    over = {n: {"realtime_priority": priority} for n in ("rig", "controller", "trajectory")}
    loop_s = python_loop_s()  # before the busy processes: the machine as the case finds it
    load = os.getloadavg()[0]
    hogs = [subprocess.Popen([sys.executable, "-c", BUSY_CODE], stdin=subprocess.DEVNULL) for _ in range(busy)]
    try:
        run = bench_graph.run_graph("realtime", duration_s, over, composition=composition)
    finally:
        for h in hogs:
            h.kill()
        for h in hogs:
            h.wait(10)
    a = bench_graph.analyse_realtime(run)
    f = a["figures"]
    rig = run.stats.get("rig_sim", {})
    pots = run.arrays["pots"]
    inst = (pots[:, 1] - pots[:, 0]) * 1e-9 if pots.size else np.zeros(0)
    cycles = int(rig.get("cycles", 0))
    return {
        "composition": composition, "busy": busy, "priority_asked": priority, "load_1min": load,
        "python_loop_s": loop_s,
        "priority_granted": rig.get("realtime_priority_granted"),
        "wall_s": run.wall_s, "samples": int(pots.shape[0]), "cycles": cycles,
        "missed": int(rig.get("commands_missed", 0)),
        "missed_fraction": int(rig.get("commands_missed", 0)) / cycles if cycles else float("nan"),
        "overruns": int(rig.get("overruns", 0)), "instants_skipped": int(rig.get("instants_skipped", 0)),
        "overrun_lateness_max_s": float(rig.get("overrun_lateness_max_s", 0.0)),
        "watchdog_trips": int(rig.get("watchdog_trips", 0)),
        "instant_error_s": {"p50": _pct(inst, 50), "p99": _pct(inst, 99),
                            "max": float(inst.max()) if inst.size else float("nan")},
        "latency_s": {"p50": f["latency"].get("median", float("nan")), "p99": f["latency"].get("p99", float("nan"))},
        "rig_stats_instant_error_s": rig.get("instant_error_s", {}),
    }


def measure(duration_s: float, priority: int = DEFAULT_PRIORITY,
            log: Callable[[str], None] = lambda s: print(s, file=sys.stderr, flush=True),
            compositions: tuple[str, ...] = COMPOSITIONS) -> dict[str, Any]:
    """Every case of each composition, the compositions' cases interleaved (the machine's load drifts over a
    run); {'cases': [...], 'duration_s', 'priority'}."""
    out = []
    for busy, prio in cases(priority):
        for comp in compositions:
            log(f"  realtime 111 Hz, {comp}, busy {busy}, SCHED_FIFO {prio or 'off'}: {duration_s:g} s "
                f"(1-minute load {os.getloadavg()[0]:.2f})")
            out.append(one_case(duration_s, busy, prio, comp))
    return {"cases": out, "duration_s": duration_s, "priority": priority}


def _ms(x: float) -> str:
    return "-" if x != x else f"{x * 1e3:.2f}"


def table(res: dict[str, Any]) -> list[str]:
    """The side-by-side Markdown table."""
    L = ["| machine | priority (asked / granted) | missed commands | overruns (instants skipped) | watchdog trips | "
         "sample-instant error p50 / p99 / max, ms | sample-to-torque p50 / p99, ms |",
         "|---|---|---|---|---|---|---|"]
    for c in res["cases"]:
        ie, lat = c["instant_error_s"], c["latency_s"]
        prio = "off" if not c["priority_asked"] else f"SCHED_FIFO {c['priority_asked']} / {c['priority_granted']}"
        machine = "no busy processes" if not c["busy"] else f"{c['busy']} busy processes"
        if "composition" in c:  # a case without it: a process per node (run_graph's default), the cell as such
            machine = f"{c['composition']}: {machine} (load {c['load_1min']:.2f})"
        L.append(f"| {machine} | {prio} | "
                 f"{c['missed']} of {c['cycles']} | {c['overruns']} ({c['instants_skipped']}) | "
                 f"{c['watchdog_trips']} | "
                 f"{_ms(ie['p50'])} / {_ms(ie['p99'])} / {_ms(ie['max'])} | {_ms(lat['p50'])} / {_ms(lat['p99'])} |")
    return L


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=60.0, help="s of wall time per case")
    ap.add_argument("--priority", type=int, default=DEFAULT_PRIORITY, help="SCHED_FIFO priority of the priority cases")
    ap.add_argument("--composition", choices=COMPOSITIONS, default=None,
                    help="only this composition's cases (default: both, interleaved)")
    args = ap.parse_args()
    res = measure(args.duration, args.priority, compositions=(args.composition,) if args.composition else COMPOSITIONS)
    print("\n".join(table(res)))
    for c in res["cases"]:  # the machine as each case found it (a slow machine told from a slow graph)
        print(f"{c['composition']}, busy {c['busy']}, SCHED_FIFO {c['priority_asked'] or 'off'}: 1-minute load "
              f"{c['load_1min']:.2f}, pure-Python loop {c['python_loop_s']:.2f} s")
    print(json.dumps(res, indent=1, default=float))


if __name__ == "__main__":
    main()
