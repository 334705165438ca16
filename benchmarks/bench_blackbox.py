"""Benchmark of the black-box sweep: cells per minute per core for 5 s cells of examples/jt_controller.py on
the lockstep graph (stability.blackbox: the rig and trajectory composed, the controller its own process, each
cell recorded and labelled from its bag), beside the embedded path's rate for the same cells with the same
law (`jt_pd`).

    .venv/bin/python benchmarks/bench_blackbox.py [--cells 4] [--duration 5] [--out FILE.json]

Both serial, in this process (one graph, kept up between cells: its start-up is timed apart). Per core:
cells per CPU minute of every process that works for them (this one, and for the graph its two children,
their CPU time read from /proc before they stop), so that the other work on a shared machine does not count;
the wall-clock rates beside them. Cells: K in 65.67, 200 N/m x B in 3, 10 N s/m (stable ones: a divergent
cell costs the same on both paths), circle, rigid barrier.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from hogan_lab.stability import blackbox
from hogan_lab.stability.cells import Cell, cell_row

REPO = Path(__file__).resolve().parents[1]
KS, BS = (65.67, 200.0), (3.0, 10.0)


def _cpu_s(pid: int) -> float:
    """utime + stime of a process, s (/proc/<pid>/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _scalar(value: float, unit: str, n: int, label: str) -> dict[str, Any]:
    return {"unit": unit, "n_samples": int(n), "value": float(value), "label": label}


def measure(n_cells: int = 4, duration_s: float = 5.0) -> dict[str, Any]:
    """The section's figures (see the module's docstring)."""
    ks = [k for b in BS for k in KS][:n_cells]
    pairs = [(k, BS[i // len(KS)]) for i, k in enumerate(ks)]
    exe = REPO / "examples" / "jt_controller.py"
    bb = [blackbox.blackbox_grid(str(exe), "jt_controller", "K_npm", "B_nspm", (k,), (b,), duration_s=duration_s)[0]
          for k, b in pairs]
    with tempfile.TemporaryDirectory(prefix="hogan-bench-bb-") as tmp:
        t0 = time.perf_counter()
        g = blackbox.Graph(bb[0], None, Path(tmp) / "graph")
        up_wall = time.perf_counter() - t0
        try:
            pids = [p.proc.pid for p in g.procs.values()]
            kids0 = sum(_cpu_s(p) for p in pids)
            w0, c1 = time.perf_counter(), time.process_time()
            labels = []
            for i, cell in enumerate(bb):
                bag = Path(tmp) / f"cell{i}"
                g.run(cell, bag, {"scenario": {"mode": "lockstep", "duration_s": duration_s}})
                g.rotate(None)
                labels.append(blackbox.label_bag(cell, bag)["label"])
            graph_wall = time.perf_counter() - w0
            graph_cpu = time.process_time() - c1 + sum(_cpu_s(p) for p in pids) - kids0
        finally:
            g.close()
    emb = [Cell("circle", False, k, b, 1.0, duration_s, law="jt_pd") for k, b in pairs]
    w0, c1 = time.perf_counter(), time.process_time()
    emb_labels = [cell_row((c, None))["label"] for c in emb]
    emb_wall, emb_cpu = time.perf_counter() - w0, time.process_time() - c1
    n = len(bb)
    return {"figures": {
        "graph_cells_per_min_per_core": _scalar(60.0 * n / graph_cpu, "cells/min", n,
                                                f"black box on the lockstep graph, {duration_s:g} s cells, per CPU "
                                                "minute of the three processes (graph kept up)"),
        "graph_cells_per_min_wall": _scalar(60.0 * n / graph_wall, "cells/min", n, "the same, per wall minute"),
        "graph_start_s": _scalar(up_wall, "s", 1, "a new graph up (both processes, the recorder matched), wall"),
        "embedded_cells_per_min_per_core": _scalar(60.0 * n / emb_cpu, "cells/min", n,
                                                   "embedded jt_pd, the same cells, per CPU minute"),
        "embedded_cells_per_min_wall": _scalar(60.0 * n / emb_wall, "cells/min", n, "the same, per wall minute"),
        "graph_share_of_embedded": _scalar(emb_cpu / graph_cpu, "1", n, "graph rate / embedded rate, per core"),
    }, "labels": {"graph": labels, "embedded": emb_labels}, "cells": pairs, "duration_s": duration_s,
        "load_1min": os.getloadavg()[0]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cells", type=int, default=4, help=f"cells, at most {len(KS) * len(BS)}")
    ap.add_argument("--duration", type=float, default=5.0, help="simulated s per cell")
    ap.add_argument("--out", default=None, help="also write the figures as JSON here")
    a = ap.parse_args(argv)
    load = os.getloadavg()[0]
    out = measure(a.cells, a.duration)
    for name, f in out["figures"].items():
        print(f"{name:34s} {f['value']:9.3f} {f['unit']:10s} {f['label']}")
    print(f"labels: graph {out['labels']['graph']}, embedded {out['labels']['embedded']}; "
          f"1-minute load {load:.2f} at the start, {out['load_1min']:.2f} at the end")
    if a.out:
        Path(a.out).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
