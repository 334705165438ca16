"""Resident memory of each node over a realtime run at 111 Hz (VmRSS from /proc every second).

    .venv/bin/python benchmarks/bench_memory.py [--duration 180]

Reports per node: start, end and max RSS (kB) and the slope of a least-squares line through
the samples (kB/min). A flat line is the target; the longer soak belongs to the reliability
suite. The first sample is taken when the rig is started (after imports and discovery).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_graph import RATE_111HZ, run_graph  # noqa: E402

# Flat = less than 100 kB/min: 6 MB per hour on nodes of ~60-90 MB, which a 3-minute run can
# resolve (one second's samples move by a few kB); anything steeper would be a leak worth a soak.
FLAT_SLOPE_KB_PER_MIN = 100.0


def measure(duration_s: float = 180.0) -> dict[str, Any]:
    """{"figures": {node: {start_kb, end_kb, max_kb, slope_kb_per_min, n_samples}}, "wall_s": ...}."""
    run = run_graph("realtime", duration_s, RATE_111HZ, probe=False, rss_period_s=1.0)
    return {"figures": run.rss, "wall_s": run.wall_s, "finished": run.finished, "duration_s": duration_s}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=180.0, help="s of realtime run (default 180)")
    args = ap.parse_args()
    res = measure(args.duration)
    print(f"{'node':<22} {'n':>4} {'start kB':>9} {'end kB':>9} {'max kB':>9} {'slope kB/min':>13}")
    for n, f in res["figures"].items():
        if f["n_samples"]:
            print(f"{n:<22} {f['n_samples']:>4} {f['start_kb']:>9.0f} {f['end_kb']:>9.0f} {f['max_kb']:>9.0f} "
                  f"{f['slope_kb_per_min']:>13.1f}")
    print(f"target: |slope| < {FLAT_SLOPE_KB_PER_MIN:g} kB/min per node")


if __name__ == "__main__":
    main()
