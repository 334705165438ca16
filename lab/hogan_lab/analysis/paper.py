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
import json
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Any

from hogan_lab.bags.format import BagError
from hogan_lab.running.orchestrator import REPO_ROOT, OrchestratorError, RunRecord, run_variants
from hogan_lab.running.scenario import COMPOSITIONS, ScenarioError, load_scenario

COMPOSITION = "composed"  # the main job's default: the fastest, and the same messages as one process per node
# The analysis and the figures run in worker processes that import them (scipy, matplotlib: about 1 s)
# while the runs start, so this process never imports them and the two runs' analyses, fig. 2 and the
# side-by-side figure go on the machine's cores at once.
ANALYSIS_MODULES = ["hogan_lab.analysis.analyze", "hogan_lab.analysis.figures"]
WORKERS = 2  # analysis processes (0: everything in this process)


def analyse_run(bag: str, out_dir: str, title: str) -> tuple[dict[str, Any], Any, Any]:
    """One bag: metrics.json and figure.png into out_dir; (metrics, the run's RunData, the ideal on the fine
    grid) back to the main job (pickled: a few hundred kB)."""
    from hogan_lab.analysis.analyze import analyze_loaded, load_run

    loaded = load_run(bag)
    m, fine = analyze_loaded(loaded, bag, out_dir, title=title)
    return m, loaded.run, fine


def draw_fig2_and_table(ideal: Any, out: str, metrics: dict[str, Any]) -> tuple[str, dict[str, Any], str]:
    """Fig. 2 from the ideal, the ideal's metrics and the table of all runs: (fig. 2's path, ideal metrics, table)."""
    from hogan_lab.analysis.figures import figure_ideal
    from hogan_lab.analysis.metrics import format_table, ideal_metrics

    ideal_m = ideal_metrics(ideal)
    return str(figure_ideal(ideal, Path(out) / "fig2_ideal.png")), ideal_m, format_table({"ideal": ideal_m, **metrics})


def draw_side_by_side(ideal: Any, runs: dict[str, Any], out: str) -> str:
    """Figs. 2-4 side by side (runs: figure title -> RunData)."""
    from hogan_lab.analysis.figures import figure_side_by_side

    return str(figure_side_by_side(ideal, runs, Path(out) / "side_by_side.png"))


class _InProcess:
    """The pool's interface, run at once in this process (workers=0)."""

    def submit(self, fn: Any, *args: Any) -> Any:
        from concurrent.futures import Future

        f: Future = Future()
        t0 = time.monotonic()
        try:
            res = fn(*args)
            f.ran_s = time.monotonic() - t0
            f.set_result(res)
        except Exception as exc:  # noqa: BLE001 - raised by result(), as a pool's future would
            f.set_exception(exc)
        return f

    def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
        pass


class _Workers:
    """Analysis worker processes: each starts now (`python -c ...worker_main()`) and imports the analysis
    while the runs start; submit(fn, *args) -> Future, one task at a time per worker (pickles over its
    pipes; fn a module-level function of this module). Plain processes, not multiprocessing: nothing of
    the caller's __main__ is re-imported, and nothing is forked from a process with DDS threads."""

    def __init__(self, n: int) -> None:
        import queue
        import subprocess
        import threading

        self._tasks: "queue.Queue[Any]" = queue.Queue()
        self._procs = [subprocess.Popen([sys.executable, "-c", "from hogan_lab.analysis.paper import worker_main; "
                                         "worker_main()"], stdin=subprocess.PIPE, stdout=subprocess.PIPE)
                       for _ in range(n)]
        self._threads = [threading.Thread(target=self._serve, args=(p,), daemon=True) for p in self._procs]
        for t in self._threads:
            t.start()

    def _serve(self, proc: Any) -> None:
        import pickle

        while True:
            item = self._tasks.get()
            if item is None:
                return
            fut, fn, args = item
            if not fut.set_running_or_notify_cancel():
                continue
            t0 = time.monotonic()
            try:
                data = pickle.dumps((fn.__name__, args))
                proc.stdin.write(len(data).to_bytes(8, "little") + data)
                proc.stdin.flush()
                head = proc.stdout.read(8)
                if len(head) < 8:
                    raise RuntimeError(f"analysis worker {proc.pid} ended (exit {proc.poll()})")
                ok, value = pickle.loads(proc.stdout.read(int.from_bytes(head, "little")))
            except Exception as exc:  # noqa: BLE001 - handed to the caller through the future
                fut.set_exception(exc)
                continue
            fut.ran_s = time.monotonic() - t0  # the task's own wall time (the timings)
            fut.set_result(value) if ok else fut.set_exception(value)

    def submit(self, fn: Any, *args: Any) -> Any:
        from concurrent.futures import Future

        fut: Future = Future()
        self._tasks.put((fut, fn, args))
        return fut

    def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
        for _ in self._threads:
            self._tasks.put(None)
        for p in self._procs:
            try:
                p.stdin.close()  # the worker ends at EOF
            except OSError:
                pass
        for p in self._procs:
            try:
                p.wait(10.0 if wait else 0.1)
            except Exception:  # noqa: BLE001 - a worker that will not go is killed
                p.kill()
                p.wait()


def worker_main() -> None:
    """An analysis worker: import the analysis, then (function name, args) in, (ok, result) out, until EOF.
    stdout carries the results: anything the analysis prints goes to stderr."""
    import importlib
    import os
    import pickle
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the process group: the main job ends us
    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    for m in ANALYSIS_MODULES:
        importlib.import_module(m)
    inp = sys.stdin.buffer
    me = sys.modules[__name__]
    while True:
        head = inp.read(8)
        if len(head) < 8:
            return
        name, args = pickle.loads(inp.read(int.from_bytes(head, "little")))
        try:
            res = (True, getattr(me, name)(*args))
        except Exception as exc:  # noqa: BLE001 - raised again in the main job
            res = (False, exc)
        try:
            data = pickle.dumps(res)
        except Exception as exc:  # noqa: BLE001 - an exception that does not pickle: its text
            data = pickle.dumps((False, RuntimeError(f"{type(res[1]).__name__}: {res[1]} ({exc})")))
        out.write(len(data).to_bytes(8, "little") + data)
        out.flush()


def _pool(workers: int) -> Any:
    """The analysis workers (started now, importing while the runs start); workers=0: in this process."""
    return _Workers(workers) if workers > 0 else _InProcess()


def run_paper(scenario_path: str | None, out_root: Path, bags_root: Path, progress: bool = True,
              duration_s: float | None = None, composition: str | None = None,
              parallel: bool = True, record_in_process: bool | None = None, workers: int = WORKERS) -> dict[str, Any]:
    """Run every variant, analyse, draw; returns a summary with every path written.

    composition: None = the scenario's key, else COMPOSITION; record_in_process: run_variant's (None:
    composed with the recorder in the same process, the fastest); parallel: the variants run at once, each
    in a ROS domain of its own (lockstep: the same messages either way); workers: analysis processes
    (WORKERS; 0 = in this process). Each run is analysed as soon as it ends (while the others may still
    step); fig. 2 and the side-by-side figure use the first variant's ideal, computed once by its
    analysis. The summary's `timings` say where the wall time went."""
    t0 = time.monotonic()
    sc = load_scenario(scenario_path)
    if duration_s is not None:
        from dataclasses import replace

        sc = replace(sc, duration_s=float(duration_s))
    composition = composition or sc.composition or (COMPOSITION if sc.mode == "lockstep" else "separate")
    if composition == "composed" and sc.mode != "lockstep":
        raise ScenarioError(f"composition composed: lockstep only; the scenario's mode is {sc.mode}")
    stamp = datetime.now().strftime("%Y_%m_%d-%H_%M_%S")
    out = Path(out_root) / f"{sc.name}_{stamp}"
    out.mkdir(parents=True, exist_ok=True)
    timings: dict[str, Any] = {"runs": {}, "analysis": {}}
    summary: dict[str, Any] = {"scenario": sc.source, "out": str(out), "runs": {}, "composition": composition}
    print(f"{sc.name}: {len(sc.variants)} runs of {sc.duration_s:.1f} s simulated, mode {sc.mode}, {composition}"
          f"{', side by side' if parallel and len(sc.variants) > 1 else ''}", file=sys.stderr)
    titles = {v.name: (f"fig. {v.figure}: {v.name.replace('_', ' ')}" if v.figure else v.name.replace('_', ' '))
              for v in sc.variants}
    pool = _pool(workers)
    timings["scenario_and_workers"] = time.monotonic() - t0
    futures: dict[str, Any] = {}

    def analyse(rec: RunRecord) -> None:  # as each run ends; the work goes to the pool
        futures[rec.variant] = pool.submit(analyse_run, str(rec.bag), str(out / rec.variant), titles[rec.variant])
        summary["runs"][rec.variant] = {"bag": str(rec.bag), "metrics": str(out / rec.variant / "metrics.json"),
                                        "logs": str(rec.run_dir / "logs"), "wall_s": round(rec.wall_s, 2)}
        timings["runs"][rec.variant] = {**{k: round(x, 3) for k, x in rec.phases.items()},
                                        "total": round(rec.wall_s, 3)}

    try:
        t_runs = time.monotonic()
        jobs = [(v, out / v.name, Path(bags_root) / f"{sc.name}_{v.name}_{stamp}") for v in sc.variants]
        run_variants(sc, jobs, progress=progress, parallel=parallel, on_done=analyse, composition=composition,
                     record_in_process=record_in_process)
        timings["runs"]["wall"] = round(time.monotonic() - t_runs, 3)
        metrics: dict[str, Any] = {}
        runs: dict[str, Any] = {}  # figure title -> RunData
        ideal_fine = None
        for v in sc.variants:
            m, run, fine = futures[v.name].result()
            timings["analysis"][v.name] = round(futures[v.name].ran_s, 3)  # the task's own wall time
            metrics[v.name] = m
            runs[titles[v.name]] = run
            summary["runs"][v.name]["figure"] = m["figure"]
            if ideal_fine is None:
                ideal_fine = fine  # the ideal of the first variant's task: fig. 2
        timings["analysis"]["wall_after_runs"] = round(time.monotonic() - t_runs - timings["runs"]["wall"], 3)
        t_fig = time.monotonic()
        f2 = pool.submit(draw_fig2_and_table, ideal_fine, str(out), metrics)
        fs = pool.submit(draw_side_by_side, ideal_fine, runs, str(out))
        fig2, ideal_m, table = f2.result()
        side = fs.result()
    except BaseException:  # a failed run, Ctrl-C: the workers' results are not wanted any more
        pool.shutdown(wait=False)
        raise
    pool.shutdown(wait=True)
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
    ap.add_argument("--out", default=str(REPO_ROOT / "results"), help="folder for figures and metrics")
    ap.add_argument("--bags", default=str(REPO_ROOT / "bags"), help="folder for the bags")
    ap.add_argument("--duration", type=float, default=None, help="override the scenario's duration, s")
    ap.add_argument("--quiet", action="store_true", help="no progress display")
    ap.add_argument("--composition", choices=COMPOSITIONS, default=None,
                    help=f"the nodes in one process (composed) or one process per node (separate); default: the "
                         f"scenario's key, else {COMPOSITION}")
    ap.add_argument("--recorder-process", action="store_true",
                    help="composed: the recorder as a process of its own (default: in the composed process)")
    ap.add_argument("--sequential", action="store_true",
                    help="run the variants one after another (default: at once, each in a ROS domain of its own)")
    args = ap.parse_args(argv)
    try:
        s = run_paper(args.scenario, Path(args.out), Path(args.bags), progress=not args.quiet, duration_s=args.duration,
                      composition=args.composition, parallel=not args.sequential,
                      record_in_process=False if args.recorder_process else None)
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
