"""The main job: the paper's test task with and without force feedback, figs. 2-4, the metrics.

Runs the scenario (default: the paper's, in lockstep) on the real node graph (by default composed:
the three nodes and the recorder in one process per variant, hogan-composed; the variants at once,
each in a ROS domain of its own), records a bag per variant, analyses each bag alone (as soon as
its run ends), and writes under results/<scenario name>_<stamp>/: fig2_ideal.png, one folder per
variant (figure.png, metrics.json), side_by_side.png, metrics.json (all runs and the ideal),
metrics.md (the terminal table) and summary.json (the paths and the timings of each phase).
"""
from __future__ import annotations

import argparse
import importlib
import json
import sys
import threading
import time
from dataclasses import replace
from datetime import datetime
from pathlib import Path
from typing import Any

from hogan_lab.bags.format import BagError
from hogan_lab.analysis.analyze import analyze_loaded, load_run
from hogan_lab.analysis.metrics import format_table, ideal_metrics
from hogan_lab.running.orchestrator import REPO_ROOT, RunRecord, run_variants
from hogan_lab.running.process import OrchestratorError
from hogan_lab.base.rosenv import DomainBusy, domain_id_arg
from hogan_lab.running.scenario import COMPOSITIONS, ScenarioError, load_scenario

COMPOSITION = "composed"  # the main job's default: the fastest, and the same messages as one process per node
# The analysis (scipy, matplotlib: about 1 s to import) is imported in a thread while the runs' processes
# start, and each run is analysed as soon as it ends. Tried, and measured slower on this 2-core machine
# under load (6.7-7.8 s against 5.5-6.3 s at load 5): the analyses and figures in two worker processes.
ANALYSIS_MODULES = ["hogan_lab.analysis.analyze", "hogan_lab.analysis.figures"]


def _import_analysis() -> None:
    for m in ANALYSIS_MODULES:
        importlib.import_module(m)


def run_paper(scenario_path: str | None, out_root: Path, bags_root: Path, progress: bool = True,
              duration_s: float | None = None, composition: str | None = None,
              parallel: bool = True, record_in_process: bool | None = None,
              domain_id: int | None = None) -> dict[str, Any]:
    """Run every variant, analyse, draw; returns a summary with every path written.

    composition: None = the scenario's key, else COMPOSITION; record_in_process: run_variant's (None:
    composed with the recorder in the same process, the fastest); parallel: the variants run at once, each
    in a ROS domain of its own (lockstep: the same messages either way); domain_id: every run in that
    domain instead, one after another (run_variants: DomainBusy if held). Each run is analysed as soon as
    it ends (while the others may still step); fig. 2 and the side-by-side figure use the first variant's
    ideal, computed once by its analysis. The summary's `timings` say where the wall time went (s)."""
    t0 = time.monotonic()
    sc = load_scenario(scenario_path)
    if duration_s is not None:
        sc = replace(sc, duration_s=float(duration_s))
    parallel = parallel and domain_id is None  # one domain: the runs one after another
    composition = composition or sc.composition or (COMPOSITION if sc.mode == "lockstep" else "separate")
    stamp = datetime.now().strftime("%Y_%m_%d-%H_%M_%S")
    out = Path(out_root) / f"{sc.name}_{stamp}"  # made by the first run (nothing written for a refused one)
    timings: dict[str, Any] = {"runs": {}, "analysis": {}}
    summary: dict[str, Any] = {"scenario": sc.source, "out": str(out), "runs": {}, "composition": composition}
    print(f"{sc.name}: {len(sc.variants)} runs of {sc.duration_s:.1f} s simulated, mode {sc.mode}, {composition}"
          f"{', side by side' if parallel and len(sc.variants) > 1 else ''}", file=sys.stderr)
    titles = {v.name: (f"fig. {v.figure}: {v.name.replace('_', ' ')}" if v.figure else v.name.replace('_', ' '))
              for v in sc.variants}
    threading.Thread(target=_import_analysis, name="import-analysis", daemon=True).start()
    timings["scenario"] = time.monotonic() - t0
    metrics: dict[str, Any] = {}
    runs: dict[str, Any] = {}  # variant -> (RunData, the ideal on the fine grid)

    def analyse(rec: RunRecord) -> None:  # as each run ends (run_variants calls it in this thread)

        ta = time.monotonic()
        loaded = load_run(rec.bag)
        m, fine = analyze_loaded(loaded, rec.bag, out / rec.variant, title=titles[rec.variant])
        metrics[rec.variant], runs[rec.variant] = m, (loaded.run, fine)
        summary["runs"][rec.variant] = {"bag": str(rec.bag), "figure": m["figure"], "domain_id": rec.domain_id,
                                        "metrics": str(out / rec.variant / "metrics.json"),
                                        "logs": str(rec.run_dir / "logs"), "wall_s": round(rec.wall_s, 2)}
        timings["runs"][rec.variant] = {**{k: round(x, 3) for k, x in rec.phases.items()},
                                        "total": round(rec.wall_s, 3)}
        timings["analysis"][rec.variant] = round(time.monotonic() - ta, 3)

    t_runs = time.monotonic()
    jobs = [(v, out / v.name, Path(bags_root) / f"{sc.name}_{v.name}_{stamp}") for v in sc.variants]
    run_variants(sc, jobs, progress=progress, parallel=parallel, on_done=analyse, composition=composition,
                 record_in_process=record_in_process, domain_id=domain_id)
    timings["runs_and_analyses"] = time.monotonic() - t_runs
    out.mkdir(parents=True, exist_ok=True)
    summary["runs"] = {v.name: summary["runs"][v.name] for v in sc.variants}  # the scenario's order
    t_fig = time.monotonic()
    from hogan_lab.analysis.figures import figure_ideal, figure_side_by_side  # local import: loads matplotlib

    ideal = runs[sc.variants[0].name][1]  # fig. 2: the ideal of the first variant's task
    ideal_m = ideal_metrics(ideal)
    metrics = {v.name: metrics[v.name] for v in sc.variants}
    fig2 = str(figure_ideal(ideal, out / "fig2_ideal.png"))
    side = str(figure_side_by_side(ideal, {titles[v.name]: runs[v.name][0] for v in sc.variants},
                                   out / "side_by_side.png"))
    table = format_table({"ideal": ideal_m, **metrics})
    metrics_all = {"ideal": ideal_m, **metrics}
    (out / "metrics.json").write_text(json.dumps(metrics_all, indent=2, allow_nan=False))
    (out / "metrics.md").write_text("```\n" + table + "\n```\n")
    timings["ideal_figures_and_table"] = time.monotonic() - t_fig
    timings["total"] = time.monotonic() - t0
    summary.update({"fig2": fig2, "side_by_side": side, "metrics": str(out / "metrics.json"),
                    "table": table, "wall_s": round(time.monotonic() - t0, 1),
                    "timings": {k: (round(x, 3) if isinstance(x, float) else x) for k, x in timings.items()}})
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hogan-paper", description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=None, help="scenario YAML (default: the paper's test task)")
    ap.add_argument("-o", "--out", default=str(REPO_ROOT / "results"), help="folder for figures and metrics")
    ap.add_argument("--bags", default=str(REPO_ROOT / "bags"), help="folder for the bags")
    ap.add_argument("--duration", type=float, default=None, help="override the scenario's duration, s")
    ap.add_argument("-q", "--quiet", action="store_true", help="no progress display")
    ap.add_argument("--composition", choices=COMPOSITIONS, default=None,
                    help=f"the nodes in one process (composed) or one process per node (separate); default: the "
                         f"scenario's key, else {COMPOSITION}")
    ap.add_argument("--recorder-process", action="store_true",
                    help="composed: the recorder as a process of its own (default: in the composed process)")
    ap.add_argument("--sequential", action="store_true",
                    help="run the variants one after another (default: at once, each in a ROS domain of its own)")
    ap.add_argument("--domain-id", type=domain_id_arg, default=None, metavar="N",
                    help="run in ROS domain N (0-232; the variants one after another) instead of free ones leased "
                         "per run; refused (exit 2) while another run or test holds N")
    args = ap.parse_args(argv)
    try:
        s = run_paper(args.scenario, Path(args.out), Path(args.bags), progress=not args.quiet, duration_s=args.duration,
                      composition=args.composition, parallel=not args.sequential,
                      record_in_process=False if args.recorder_process else None, domain_id=args.domain_id)
    except ScenarioError as e:
        print(f"hogan-paper: bad scenario: {e}", file=sys.stderr)
        return 2
    except DomainBusy as e:
        print(f"hogan-paper: --domain-id: {e}", file=sys.stderr)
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
