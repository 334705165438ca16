"""The composed lockstep graph (hogan-composed: the three nodes in one process on one executor, over DDS) against
its limit, the rig core alone, measured side by side in one run.

    .venv/bin/python benchmarks/bench_composed.py [--sim-s 5] [--repeats 3]

Each row: hogan-composed in a leased ROS domain with autostart, the paper's test task (fig. 3's
controller), `--sim-s` of simulated time, without and with the recorder in the process; speed =
simulated time / wall time from the rig's `start: lockstep` log line to its `done at` line (the rig's
own log stamps: no probe on the graph; the span holds every cycle and the rig's final flush, not the
process start-up), and per CPU s: the simulated time over the CPU time the process used over the same
span (/proc, read as each line arrives), what the load of a shared machine disturbs least. The limit:
rig_sim.rig.Rig stepped alone (bench_rig.bench_core) in this process, per wall and per CPU s; the runs are
interleaved (core, composed, composed recording), the 1-minute load printed at the start and the end.
Target: at least 10x real time (goal: within 2x of the core alone, or at least 25x).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

TARGET = 10.0  # x real time
LOG_STAMP = re.compile(r"^\[INFO\] \[(\d+\.\d+)\] \[rig_sim\]: (start: lockstep|done at)")


def _cpu_s(pid: int) -> float:
    """CPU s (user + system, every thread) the process has used so far (/proc/<pid>/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_composed(sim_s: float, record: bool) -> dict[str, Any]:
    """One hogan-composed run; sim s per wall s between the rig's start and done lines, sim s per CPU s of the
    process over the same span (read from /proc as each line arrives: on a shared machine the wall time is
    the load's as much as the graph's), and the process wall."""
    from hogan_lab.base.rosenv import lease_domain, ros_env

    with tempfile.TemporaryDirectory(prefix="hogan-bench-composed-") as tmp, lease_domain() as lease:
        params = Path(tmp) / "params.yaml"
        params.write_text(yaml.safe_dump({
            "rig_sim": {"ros__parameters": {"autostart": True, "exit_when_done": True, "duration_s": float(sim_s)}},
            "trajectory_virtual": {"ros__parameters": {"use_sim_time": True}},
            "impedance_controller": {"ros__parameters": {"use_sim_time": True, "force_feedback": True}},
        }))
        argv = [str(Path(sys.executable).parent / "hogan-composed")]
        if record:
            argv += ["--record", f"{tmp}/bag"]
        argv += ["--ros-args", "--params-file", str(params)]
        t0 = time.monotonic()
        p = subprocess.Popen(argv, env=ros_env(lease.domain_id), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                             text=True)
        lines, cpu = [], {}
        for line in p.stdout:  # type: ignore[union-attr]
            lines.append(line)
            m = LOG_STAMP.match(line)
            if m and m.group(2) not in cpu:
                cpu[m.group(2)] = _cpu_s(p.pid)
        rc = p.wait(timeout=300)
        wall = time.monotonic() - t0
    out = "".join(lines)
    if rc != 0:
        raise RuntimeError(f"hogan-composed exited {rc}: {out[-1500:]}")
    stamps = {}
    for line in out.splitlines():
        m = LOG_STAMP.match(line)
        if m:
            stamps.setdefault(m.group(2), float(m.group(1)))
    span = stamps["done at"] - stamps["start: lockstep"]
    cycles = json.loads(next(ln for ln in out.splitlines() if ln.startswith("rig_sim: stats "))[15:])["cycles"]
    cpu_s = cpu["done at"] - cpu["start: lockstep"]
    return {"speedup": cycles * 0.009 / span, "span_s": span, "cycles": cycles, "process_wall_s": wall,
            "per_cpu_s": cycles * 0.009 / cpu_s if cpu_s > 0 else math.nan}


def core_speeds(sim_s: float) -> tuple[float, float]:
    """The rig core alone (bench_rig.bench_core) in this process: (sim s per wall s, sim s per CPU s)."""
    import bench_rig
    from rig_sim.config import RigConfig

    c0 = time.process_time()
    wall_x = bench_rig.bench_core(RigConfig.default(), sim_s)
    return wall_x, sim_s / (time.process_time() - c0)


def measure(sim_s: float = 5.0, repeats: int = 3) -> dict[str, Any]:
    """The figures (common schema): the core alone, the composed graph without and with the recorder, each
    per wall s and per CPU s, the runs interleaved (core, composed, composed recording; repeats times)."""
    load = os.getloadavg()[0]
    runs: dict[str, list[tuple[float, float, float]]] = {"core": [], "composed": [], "composed_recording": []}
    for _ in range(repeats):
        w, c = core_speeds(sim_s)
        runs["core"].append((w, c, math.nan))
        for name, record in (("composed", False), ("composed_recording", True)):
            r = run_composed(sim_s, record)
            runs[name].append((r["speedup"], r["per_cpu_s"], r["process_wall_s"]))
    labels = {"core": "the rig core alone (the limit)", "composed": "hogan-composed lockstep",
              "composed_recording": "hogan-composed lockstep, recorder in the process"}
    figs: dict[str, Any] = {}
    for name, rs in runs.items():
        sp, pc = [r[0] for r in rs], [r[1] for r in rs]
        figs[name] = {"unit": "sim s / wall s", "n_samples": repeats, "median": float(np.median(sp)),
                      "min": float(min(sp)), "per_cpu_s_median": float(np.median(pc)), "label": labels[name]}
        if name != "core":
            figs[name]["process_wall_s"] = float(np.median([r[2] for r in rs]))
    figs["composed_vs_core"] = {"unit": "fraction", "n_samples": repeats,
                                "value": figs["composed"]["median"] / figs["core"]["median"],
                                "per_cpu_s": figs["composed"]["per_cpu_s_median"] / figs["core"]["per_cpu_s_median"],
                                "label": "composed graph / core alone (goal >= 0.5)"}
    return {"figures": figs, "sim_s": sim_s, "load_1min_at_start": load, "load_1min_at_end": os.getloadavg()[0]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sim-s", type=float, default=5.0, help="simulated s per run")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    res = measure(args.sim_s, args.repeats)
    f = res["figures"]
    print(f"1-minute load at the start / end: {res['load_1min_at_start']:.2f} / {res['load_1min_at_end']:.2f}; "
          f"{args.sim_s:g} s simulated, {args.repeats} runs each, interleaved (median, min)")
    for k in ("core", "composed", "composed_recording"):
        extra = f"; process {f[k]['process_wall_s']:.2f} s wall" if "process_wall_s" in f[k] else ""
        print(f"  {f[k]['label']:<52} {f[k]['median']:6.2f}x  (min {f[k]['min']:.2f}x{extra}); "
              f"per CPU s {f[k]['per_cpu_s_median']:.2f}x")
    ok = f["composed"]["median"] >= TARGET
    r = f["composed_vs_core"]
    print(f"composed / core: {r['value']:.2f} per wall s, {r['per_cpu_s']:.2f} per CPU s (goal >= 0.5, or >= 25x); "
          f"target >= {TARGET:g}x: {'met' if ok else 'MISSED'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
