"""The composed lockstep graph (hogan-composed: the three nodes in one process on one executor, over DDS) against
its limit, the rig core alone, measured side by side in one run.

    .venv/bin/python benchmarks/bench_composed.py [--sim-s 5] [--repeats 3]

Each row: hogan-composed in a leased ROS domain with autostart, the paper's test task (fig. 3's
controller), `--sim-s` of simulated time, without and with the recorder in the process; speed =
simulated time / wall time from the rig's `start: lockstep` log line to its `done at` line (the rig's
own log stamps: no probe on the graph; the span holds every cycle and the rig's final flush, not the
process start-up). The limit: rig_sim.rig.Rig stepped alone (bench_rig.bench_core) in this process.
Target: at least 10x real time (goal: within 2x of the core alone).
"""
from __future__ import annotations

import argparse
import json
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


def run_composed(sim_s: float, record: bool) -> dict[str, Any]:
    """One hogan-composed run; sim s per wall s between the rig's start and done lines, and the process wall."""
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
        p = subprocess.run(argv, env=ros_env(lease.domain_id), capture_output=True, text=True, timeout=300)
        wall = time.monotonic() - t0
    if p.returncode != 0:
        raise RuntimeError(f"hogan-composed exited {p.returncode}: {p.stderr[-1500:]}")
    stamps = {}
    for line in (p.stdout + p.stderr).splitlines():
        m = LOG_STAMP.match(line)
        if m:
            stamps.setdefault(m.group(2), float(m.group(1)))
    span = stamps["done at"] - stamps["start: lockstep"]
    cycles = json.loads(next(ln for ln in p.stderr.splitlines() if ln.startswith("rig_sim: stats "))[15:])["cycles"]
    return {"speedup": cycles * 0.009 / span, "span_s": span, "cycles": cycles, "process_wall_s": wall}


def measure(sim_s: float = 5.0, repeats: int = 3) -> dict[str, Any]:
    """The figures (common schema): the core alone, the composed graph without and with the recorder."""
    import os

    import bench_rig
    from rig_sim.config import RigConfig

    load = os.getloadavg()[0]
    core = [bench_rig.bench_core(RigConfig.default(), sim_s) for _ in range(repeats)]
    figs: dict[str, Any] = {"core": {"unit": "sim s / wall s", "n_samples": repeats, "median": float(np.median(core)),
                                     "min": float(min(core)), "label": "the rig core alone (the limit)"}}
    for name, record in (("composed", False), ("composed_recording", True)):
        rs = [run_composed(sim_s, record) for _ in range(repeats)]
        sp = [r["speedup"] for r in rs]
        figs[name] = {"unit": "sim s / wall s", "n_samples": repeats, "median": float(np.median(sp)),
                      "min": float(min(sp)), "process_wall_s": float(np.median([r["process_wall_s"] for r in rs])),
                      "label": "hogan-composed lockstep" + (", recorder in the process" if record else "")}
    figs["composed_vs_core"] = {"unit": "fraction", "n_samples": repeats,
                                "value": figs["composed"]["median"] / figs["core"]["median"],
                                "label": "composed graph / core alone (goal >= 0.5)"}
    return {"figures": figs, "sim_s": sim_s, "load_1min_at_start": load}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sim-s", type=float, default=5.0, help="simulated s per run")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    res = measure(args.sim_s, args.repeats)
    f = res["figures"]
    print(f"1-minute load at the start: {res['load_1min_at_start']:.2f}; {args.sim_s:g} s simulated, "
          f"{args.repeats} runs each (median, min)")
    for k in ("core", "composed", "composed_recording"):
        extra = f"; process {f[k]['process_wall_s']:.2f} s wall" if "process_wall_s" in f[k] else ""
        print(f"  {f[k]['label']:<52} {f[k]['median']:6.2f}x  (min {f[k]['min']:.2f}x{extra})")
    ok = f["composed"]["median"] >= TARGET
    print(f"composed / core: {f['composed_vs_core']['value']:.2f}; target >= {TARGET:g}x: {'met' if ok else 'MISSED'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
