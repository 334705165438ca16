"""The main job: the paper's test task with and without force feedback, figs. 2-4, the metrics.

Runs the scenario (default: the paper's, in lockstep) on the real node graph, records a
bag per variant, analyses each bag alone, and writes under results/<scenario name>_<stamp>/:
fig2_ideal.png, one folder per variant (figure.png, metrics.json), side_by_side.png,
metrics.json (all runs and the ideal) and metrics.md (the terminal table).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Any

from hogan_lab.analysis.analyze import analyze_bag, ideal_for, load_run
from hogan_lab.analysis.metrics import RunData, format_table, ideal_metrics
from hogan_lab.running.orchestrator import REPO_ROOT, OrchestratorError, run_variant
from hogan_lab.bags.format import BagError
from hogan_lab.running.scenario import ScenarioError, load_scenario


def run_paper(scenario_path: str | None, out_root: Path, bags_root: Path, progress: bool = True,
              duration_s: float | None = None) -> dict[str, Any]:
    """Run every variant, analyse, draw; returns a summary with every path written."""
    from hogan_lab.analysis.figures import figure_ideal, figure_side_by_side

    sc = load_scenario(scenario_path)
    if duration_s is not None:
        from dataclasses import replace

        sc = replace(sc, duration_s=float(duration_s))
    stamp = datetime.now().strftime("%Y_%m_%d-%H_%M_%S")
    out = Path(out_root) / f"{sc.name}_{stamp}"
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    summary: dict[str, Any] = {"scenario": sc.source, "out": str(out), "runs": {}}
    runs: dict[str, RunData] = {}
    metrics: dict[str, Any] = {}
    ideal_fine = None
    print(f"{sc.name}: {len(sc.variants)} runs of {sc.duration_s:.1f} s simulated, mode {sc.mode}", file=sys.stderr)
    for v in sc.variants:
        bag = Path(bags_root) / f"{sc.name}_{v.name}_{stamp}"
        rec = run_variant(sc, v, out / v.name, bag, progress=progress)
        title = f"fig. {v.figure}: {v.name.replace('_', ' ')}" if v.figure else v.name.replace('_', ' ')
        m = analyze_bag(rec.bag, out / v.name, title=title)
        loaded = load_run(rec.bag)
        runs[title] = loaded.run
        metrics[v.name] = m
        if ideal_fine is None:
            _, ideal_fine = ideal_for(loaded)
        summary["runs"][v.name] = {"bag": str(rec.bag), "figure": m["figure"],
                                   "metrics": str(out / v.name / "metrics.json"),
                                   "logs": str(rec.run_dir / "logs"), "wall_s": round(rec.wall_s, 2)}
    ideal_m = ideal_metrics(ideal_fine)
    metrics_all = {"ideal": ideal_m, **metrics}
    fig2 = figure_ideal(ideal_fine, out / "fig2_ideal.png")
    side = figure_side_by_side(ideal_fine, runs, out / "side_by_side.png")
    table = format_table(metrics_all)
    (out / "metrics.json").write_text(json.dumps(metrics_all, indent=2, allow_nan=False))
    (out / "metrics.md").write_text("```\n" + table + "\n```\n")
    summary.update({"fig2": str(fig2), "side_by_side": str(side), "metrics": str(out / "metrics.json"),
                    "table": table, "wall_s": round(time.monotonic() - t0, 1)})
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hogan-paper", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=None, help="scenario YAML (default: the paper's test task)")
    ap.add_argument("--out", default=str(REPO_ROOT / "results"), help="folder for figures and metrics")
    ap.add_argument("--bags", default=str(REPO_ROOT / "bags"), help="folder for the bags")
    ap.add_argument("--duration", type=float, default=None, help="override the scenario's duration, s")
    ap.add_argument("--quiet", action="store_true", help="no progress display")
    args = ap.parse_args(argv)
    try:
        s = run_paper(args.scenario, Path(args.out), Path(args.bags), progress=not args.quiet, duration_s=args.duration)
    except ScenarioError as e:
        print(f"hogan-paper: bad scenario: {e}", file=sys.stderr)
        return 2
    except OrchestratorError as e:
        print(f"hogan-paper: run failed: {e}", file=sys.stderr)
        return 1
    except (BagError, ValueError, KeyError) as e:
        print(f"hogan-paper: the runs finished but their analysis failed: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("hogan-paper: interrupted; every node was stopped, the bags written so far are kept", file=sys.stderr)
        return 130
    print()
    print(s["table"])
    print()
    print(f"done in {s['wall_s']:.1f} s. Wrote:")
    print(f"  fig. 2 (ideal)       {s['fig2']}")
    for name, r in s["runs"].items():
        print(f"  {name:<20} figure {r['figure']}")
        print(f"  {'':<20} metrics {r['metrics']}")
        print(f"  {'':<20} bag {r['bag']}")
    print(f"  side by side         {s['side_by_side']}")
    print(f"  all metrics          {s['metrics']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
