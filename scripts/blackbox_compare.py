#!/usr/bin/env python3
"""The black-box path against the embedded one on one cell: examples/jt_controller.py as its own process on
the lockstep graph (stability.blackbox, recorded, read from the bag) and the embedded `jt_pd` law (the same
formula inside the controller cycle, stability.inprocess), each sample's torque compared.

    .venv/bin/python scripts/blackbox_compare.py --k 200 --b 3 -o docs/figures/blackbox_jt/torques.md

Writes a markdown table (docs/laws.md quotes it through benchmarks/figures.py's `md:` key)."""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from hogan_lab.analysis.analyze import load_run
from hogan_lab.stability import blackbox
from hogan_lab.stability.cells import Cell, cell_setup
from hogan_lab.stability.inprocess import run_embedded

REPO = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--k", type=float, default=200.0, help="K, N/m")
    ap.add_argument("--b", type=float, default=3.0, help="B, N s/m")
    ap.add_argument("--duration", type=float, default=5.0, help="simulated s")
    ap.add_argument("-o", "--out", required=True, help="the markdown file to write")
    a = ap.parse_args(argv)
    exe = REPO / "examples" / "jt_controller.py"
    cell = blackbox.blackbox_grid(str(exe), "jt_controller", "K_npm", "B_nspm", (a.k,), (a.b,),
                                  duration_s=a.duration)[0]
    with tempfile.TemporaryDirectory(prefix="hogan-compare-") as tmp:
        g = blackbox.Graph(cell, None, Path(tmp) / "graph")
        bag = Path(tmp) / "bag"
        try:
            g.run(cell, bag, {"scenario": {"mode": "lockstep", "duration_s": a.duration}})
            g.rotate(None)
        finally:
            g.close()
        graph = load_run(bag).run
    rig_cfg, ctrl_cfg, profile, *_ = cell_setup(Cell("circle", False, a.k, a.b, 1.0, a.duration, law="jt_pd"))
    emb = run_embedded(rig_cfg, ctrl_cfg, profile, a.duration)
    n = min(graph.t.size, emb.t.size)
    if not np.array_equal(np.round(graph.t[:n], 9), np.round(emb.t[:n], 9)):
        raise SystemExit("the two runs' sample instants differ")
    d_tau = np.abs(graph.torque[:n] - emb.torque[:n]).max(axis=1)
    d_tip = np.linalg.norm(graph.tip_true[:n] - emb.tip_true[:n], axis=1)
    big = np.flatnonzero(d_tau > 1e-9)
    lines = [
        f"| K = {a.k:g} N/m, B = {a.b:g} N s/m, {a.duration:g} s, circle, rigid barrier | |",
        "|---|---|",
        f"| samples compared | {n} |",
        f"| largest torque difference, either motor | {d_tau.max():.3g} N m |",
        f"| RMS torque difference | {np.sqrt(np.mean(d_tau ** 2)):.3g} N m |",
        f"| largest torque (embedded) | {np.abs(emb.torque[:n]).max():.3g} N m |",
        f"| samples differing by more than 1e-9 N m | {big.size} (first at t = "
        + (f"{graph.t[big[0]]:.3f} s)" if big.size else "none)") + " |",
        f"| largest tip path difference (truth) | {d_tip.max():.3g} m |",
    ]
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
