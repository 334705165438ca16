"""The benchmark suite in one command: law, rig core, lockstep graph, realtime graph at 111 Hz and
1 kHz, the main job, memory, and a profile of the lockstep loop. Prints a table, writes JSON and
Markdown (with the machine it ran on).

    .venv/bin/python benchmarks/run_all.py            # full: about 11-13 minutes
    .venv/bin/python benchmarks/run_all.py --quick    # short durations, about a minute
    .venv/bin/python benchmarks/run_all.py --out DIR  # JSON and Markdown into DIR
    .venv/bin/python benchmarks/run_all.py --only realtime [--quick]
        # realtime 111 Hz side by side (separate / composed, idle / two busy processes, with / without
        # SCHED_FIFO): about 9 minutes (--quick: 2); updates that section of docs/benchmarks.md (--quick: a
        # file of its own)
    .venv/bin/python benchmarks/run_all.py --render   # no run: docs/benchmarks.md from the JSON again

Without --out: the full run writes benchmarks/results/benchmarks.json and docs/benchmarks.md;
--quick writes benchmarks/results/benchmarks_quick.{json,md} (it never replaces the full report).
Whenever docs/benchmarks.md is written, the marked figures of README.md and docs/ follow (benchmarks/figures.py).
Every figure is measured in this run, next to its reference, because the machine may be shared.
"""
from __future__ import annotations

import argparse
import glob
import json
import math
import os
import subprocess
import sys
import tempfile
import time
import traceback
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))

import bench_blackbox  # noqa: E402
import bench_composed  # noqa: E402
import bench_graph  # noqa: E402
import bench_law  # noqa: E402
import bench_mainjob  # noqa: E402
import bench_memory  # noqa: E402
import bench_realtime  # noqa: E402
import bench_rig  # noqa: E402
import bench_sweep  # noqa: E402
from common import LSI11_CYCLE_S, check_report, machine_info, scalar  # noqa: E402

# Durations: (full, quick). Full: the 60 s realtime runs and 3-minute memory run.
PLAN = {
    "law_calls": (100_000, 3000),
    "rig_sim_s": (2.0, 0.3), "rig_repeats": (3, 2),
    "lockstep_sim_s": (5.0, 1.0),  # the paper's test task: 5 s simulated
    "realtime_s": (60.0, 3.0),
    "realtime_cases_s": (60.0, 3.0),  # each of the four side-by-side cases
    "memory_s": (180.0, 5.0),
    "main_job_duration": (None, 0.5),  # None: the scenario's own 5 s
    "profile_sim_s": (3.0, 0.5),
    "sweep_cells": (24, 2), "sweep_jobs": (2, 1), "sweep_reps": (3, 1),  # embedded sweep: default-grid cells
    "blackbox_cells": (4, 1), "blackbox_s": (5.0, 2.0),  # black-box sweep: cells, simulated s each
}
SUITE_LIMIT_S = 600.0  # the issue: the command finishes in under 10 minutes

# Targets (the issue; bench_law.py and bench_rig.py for the law and the core).
LAW_TARGET_S = 20e-6
CORE_TARGET = 20.0
LOCKSTEP_TARGET = 5.0
LATENCY_111_P99_S = 2e-3
MISSED_1K_FRACTION = 1e-3


def bench_main_job(duration: float | None, one_variant: bool = False) -> dict[str, Any]:
    """hogan-paper end to end (two lockstep runs with the recorder, analysis, figures), subprocess.

    one_variant (--quick): the paper's scenario cut to its first variant, to keep the smoke test short.
    """
    with tempfile.TemporaryDirectory(prefix="hogan-bench-paper-") as tmp:
        argv = [str(Path(sys.executable).parent / "hogan-paper"), "--quiet", "--out", f"{tmp}/out",
                "--bags", f"{tmp}/bags"]
        if one_variant:
            import yaml
            from hogan_lab.running.scenario import default_scenario_path

            sc = yaml.safe_load(default_scenario_path().read_text())
            sc["variants"] = sc["variants"][:1]
            (Path(tmp) / "one.yaml").write_text(yaml.safe_dump(sc))
            argv += ["--scenario", str(Path(tmp) / "one.yaml")]
        if duration is not None:
            argv += ["--duration", str(duration)]
        env = dict(os.environ)
        env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        env.setdefault("MPLBACKEND", "Agg")
        t0 = time.monotonic()
        proc = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=600)
        wall = time.monotonic() - t0
        if proc.returncode != 0:
            raise RuntimeError(f"hogan-paper exited {proc.returncode}: {proc.stderr[-2000:]}")
        summ = [json.loads(Path(p).read_text()) for p in glob.glob(f"{tmp}/out/*/summary.json")]
    runs = summ[0]["runs"] if summ else {}
    figs = {"wall": scalar(wall, "s", 1, label="hogan-paper, process start to exit"),
            "run_walls": {"unit": "s", "n_samples": len(runs), "values": {k: v["wall_s"] for k, v in runs.items()},
                          "label": "each variant: nodes started to stopped (orchestrator)"}}
    return {"figures": figs, "simulated_s_per_run": duration if duration is not None else 5.0}


def _timed(name: str, fn: Callable[[], dict[str, Any]], log: Callable[[str], None]) -> dict[str, Any]:
    log(f"[{name}] ...")
    t0 = time.monotonic()
    try:
        out = fn()
    except Exception as exc:  # noqa: BLE001 - one broken bench must not hide the others' numbers
        out = {"figures": {}, "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}
        log(f"[{name}] FAILED: {out['error']}")
    out["bench_wall_s"] = round(time.monotonic() - t0, 2)
    log(f"[{name}] done in {out['bench_wall_s']:.1f} s")
    return out


def run(quick: bool, log: Callable[[str], None]) -> dict[str, Any]:
    """Every section, then the targets; the report as a dict."""
    q = 1 if quick else 0
    P = {k: v[q] for k, v in PLAN.items()}
    t0 = time.monotonic()
    report: dict[str, Any] = {
        "suite": "hogan rig benchmarks", "quick": quick, "plan": P,
        "started_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "command": " ".join([Path(sys.executable).name, *sys.argv]), "machine": machine_info(), "sections": {},
    }
    S = report["sections"]
    S["law"] = _timed("law", lambda: {"figures": bench_law.measure(P["law_calls"])}, log)
    S["rig"] = _timed("rig core", lambda: {"figures": bench_rig.measure_core(P["rig_sim_s"], P["rig_repeats"])}, log)

    def lockstep() -> dict[str, Any]:
        out = bench_graph.analyse_lockstep(bench_graph.run_graph("lockstep", P["lockstep_sim_s"]))
        # the same run with one reader on /clock only (what any wall-time measurement needs): the
        # difference is the probe's cost to the graph
        bare = bench_graph.run_graph("lockstep", P["lockstep_sim_s"], probe="clock")
        clk = bench_graph._first_per_stamp(bare.arrays["clock"])
        span = (clk[-1, 1] - clk[0, 1]) * 1e-9 if len(clk) > 1 else math.nan
        out["figures"]["speedup_no_probe"] = scalar(
            (len(clk) - 1) * LSI11_CYCLE_S / span, "sim s / wall s", max(len(clk) - 1, 0),
            label="simulated / wall time, first to last /clock, /clock reader only")
        sp = out["figures"]["speedup"]["value"]
        phys = S["rig"].get("figures", {}).get("physics_per_cycle", {}).get("median", math.nan)
        law = out["figures"]["law_in_node"].get("median", math.nan)
        cyc_med = out["figures"]["cycle"].get("median", math.nan)
        out["breakdown_per_cycle_s"] = {
            "cycle (median)": cyc_med, "physics (rig core, same run)": phys, "law (in the node)": law,
            "rest: DDS hops, rclpy executors, message conversion": cyc_med - phys - law,
        }
        out["speedup_with_probe"] = sp
        return out

    S["lockstep"] = _timed("lockstep graph", lockstep, log)
    S["composed"] = _timed("composed lockstep graph", lambda: bench_composed.measure(
        P["lockstep_sim_s"], 1 if quick else 3), log)
    rt111: dict[str, Any] = {}

    def realtime_111() -> dict[str, Any]:
        r = bench_graph.run_graph("realtime", P["realtime_s"], bench_graph.RATE_111HZ, rss_period_s=1.0)
        rt111["rss"] = r.rss
        return bench_graph.analyse_realtime(r)

    S["realtime_111hz"] = _timed("realtime 111 Hz", realtime_111, log)
    S["realtime_1khz"] = _timed("realtime 1 kHz", lambda: bench_graph.analyse_realtime(
        bench_graph.run_graph("realtime", P["realtime_s"], bench_graph.RATE_1KHZ)), log)
    S["realtime_side_by_side"] = _timed("realtime side by side", lambda: realtime_cases(P, log), log)
    S["main_job"] = _timed("main job", lambda: bench_main_job(P["main_job_duration"], one_variant=quick), log)
    S["main_job_breakdown"] = _timed("main job breakdown", lambda: bench_mainjob.measure(quick=quick), log)
    if quick:  # no run of its own: the RSS of the 111 Hz run (a smoke test of the figures)
        S["memory"] = {"figures": rt111.get("rss", {}), "source": "the realtime 111 Hz run (--quick)",
                       "duration_s": P["realtime_s"]}
    else:
        S["memory"] = _timed("memory", lambda: bench_memory.measure(P["memory_s"]), log)
    S["profile"] = _timed("profile", lambda: bench_graph.profile_lockstep(P["profile_sim_s"]), log)
    S["embedded_sweep"] = _timed("embedded sweep", lambda: bench_sweep.measure_subprocess(
        P["sweep_cells"], P["sweep_jobs"], reps=P["sweep_reps"]), log)
    S["blackbox_sweep"] = _timed("black-box sweep", lambda: bench_blackbox.measure(P["blackbox_cells"],
                                                                                 P["blackbox_s"]), log)
    report["wall_s"] = round(time.monotonic() - t0, 1)
    report["targets"] = targets(report)
    report["problems"] = check_report(report)
    return report


def realtime_cases(P: dict[str, Any], log: Callable[[str], None]) -> dict[str, Any]:
    """bench_realtime's cases, four per composition (no figures of the common schema: a table of their own)."""
    return {"figures": {}, **bench_realtime.measure(P["realtime_cases_s"], log=log)}


REALTIME_BEGIN, REALTIME_END = "<!-- realtime side by side: begin -->", "<!-- realtime side by side: end -->"


def realtime_markdown(sec: dict[str, Any], started_utc: str, load: float) -> list[str]:
    """The side-by-side section (between markers, so that `--only realtime` can replace it alone)."""
    if not sec.get("cases"):
        return []
    return [REALTIME_BEGIN, "", "## Realtime 111 Hz side by side", "",
            f"{sec['duration_s']:g} s of wall time per case, in the benchmark run started {started_utc} (1-minute "
            f"load at its start {load:.2f}); `benchmarks/bench_realtime.py` says how each figure is taken. Busy = two "
            "`python -c 'while True: pass'` beside the graph on this machine's cores. Each case is a run of its own, "
            "so its counts are not those of the full run's 111 Hz target (a run before these)."
            + (" The machine was not idle (load > 1: others' work beside ours): the zero-miss figure of an idle "
               "machine needs a run on an idle one." if load > 1.0 else ""), "",
            *bench_realtime.table(sec), "", REALTIME_END]


def keep_hand_sections(new: str, old: str) -> str:
    """`new` with every marked section of `old` (`<!-- NAME: begin -->` ... `<!-- NAME: end -->`) that `new`
    lacks, after the realtime section (else at the end): measured by other scripts (e.g. bench_graph.py
    --steps), they are not lost when the full run writes the report anew."""
    import re

    at = new.index(REALTIME_END) + len(REALTIME_END) if REALTIME_END in new else None
    for m in re.finditer(r"<!-- (.+?): begin -->.*?<!-- \1: end -->", old, flags=re.S):
        if f"<!-- {m.group(1)}: begin -->" in new:
            continue
        if at is not None:  # after the realtime section and the sections kept before this one: their order stays
            new = new[:at] + "\n\n" + m.group(0) + new[at:]
            at += 2 + len(m.group(0))
        else:
            new = new.rstrip("\n") + "\n\n" + m.group(0) + "\n"
    return new


REALTIME_JSON = HERE / "results" / "realtime.json"


def render_report(report: dict[str, Any], old_md: str, realtime_json: Path | None = REALTIME_JSON) -> str:
    """docs/benchmarks.md from a full run's report alone: markdown(), the realtime section of a later
    `--only realtime` run (realtime.json, if it started after the report) in place of the report's own, and
    the hand sections of the old page."""
    new = markdown(report)
    if realtime_json is not None and realtime_json.exists():
        rt = json.loads(realtime_json.read_text(), parse_constant=float)
        if not rt.get("quick") and rt["started_utc"] > report["started_utc"] and REALTIME_BEGIN in new:
            block = "\n".join(realtime_markdown(rt["section"], rt["started_utc"],
                                                (rt["machine"].get("load_avg_1_5_15") or [0.0])[0]))
            i, j = new.index(REALTIME_BEGIN), new.index(REALTIME_END) + len(REALTIME_END)
            new = new[:i] + block + new[j:]
    return keep_hand_sections(new, old_md)


def update_doc_figures(log: Callable[[str], None]) -> None:
    """The marked figures of README.md and docs/ (benchmarks/figures.py) from the report just written."""
    import figures

    for p in figures.update():
        log(f"figures updated in {p.relative_to(REPO)}")


def run_realtime_only(quick: bool, out: str | None, log: Callable[[str], None]) -> int:
    """`--only realtime`: the side-by-side cases alone; JSON, and its section of the Markdown."""
    P = {k: v[1 if quick else 0] for k, v in PLAN.items()}
    started = datetime.now(timezone.utc).isoformat(timespec="seconds")
    m = machine_info()
    sec = _timed("realtime side by side", lambda: realtime_cases(P, log), log)
    stem = "realtime_quick" if quick else "realtime"
    base = Path(out) if out else HERE / "results"
    base.mkdir(parents=True, exist_ok=True)
    (base / f"{stem}.json").write_text(json.dumps({"started_utc": started, "machine": m, "quick": quick,
                                                    "section": sec}, indent=1, default=float))
    md_lines = realtime_markdown(sec, started, (m.get("load_avg_1_5_15") or [0.0])[0])
    if quick or out:
        md = base / f"{stem}.md"
        md.write_text("\n".join(md_lines) + "\n")
    else:
        md = REPO / "docs" / "benchmarks.md"
        text = md.read_text() if md.exists() else "# Benchmarks\n"
        block = "\n".join(md_lines)
        if REALTIME_BEGIN in text and REALTIME_END in text:
            i, j = text.index(REALTIME_BEGIN), text.index(REALTIME_END) + len(REALTIME_END)
            text = text[:i] + block + text[j:]
        else:
            text = text.rstrip("\n") + "\n\n" + block + "\n"
        md.write_text(text)
        update_doc_figures(print)
    print("\n".join(bench_realtime.table(sec)) if sec.get("cases") else sec.get("error"))
    print(f"\nwrote {base / (stem + '.json')} and {md}")
    return 0 if sec.get("cases") else 1


def _get(report: dict, path: str, stat: str) -> float:
    sec, name = path.split(".", 1)
    v = report["sections"].get(sec, {}).get("figures", {}).get(name, {}).get(stat)
    return float(v) if isinstance(v, (int, float)) else math.nan


def targets(report: dict[str, Any]) -> list[dict[str, Any]]:
    """Each target: the figure, its value, met or not, and (if missed) what limits it."""
    g = lambda p, s: _get(report, p, s)  # noqa: E731
    S = report["sections"]
    out = []

    def add(name: str, value: float, unit: str, goal: str, met: bool, limit: str = "") -> None:
        out.append({"name": name, "value": value, "unit": unit, "target": goal,
                    "met": bool(met) and math.isfinite(value), "limited_by": "" if met else limit})

    law = g("law.impedance_law", "median")
    add("law median cost vs the LSI-11/23 cycle", law, "s", "< 9 ms", law < LSI11_CYCLE_S)
    add("law median cost", law, "s", f"< {LAW_TARGET_S * 1e6:g} us", law < LAW_TARGET_S,
        "CPython: ~130 float operations and 6 libm calls interpreted one by one, plus argument checks")
    core = g("rig.core_1x", "median")
    add("rig core at the default step", core, "x real time", f">= {CORE_TARGET:g}x", core >= CORE_TARGET,
        "pymunk steps (36 per cycle) and the Python glue around each")
    # the graph's own speed: the run with one /clock reader (the probe's readers slow every hop they watch)
    ls = g("lockstep.speedup_no_probe", "value")
    ls_probe = g("lockstep.speedup", "value")
    bd = S.get("lockstep", {}).get("breakdown_per_cycle_s", {})
    parts = {k: S.get("lockstep", {}).get("figures", {}).get(k, {}).get("median", math.nan)
             for k in ("clock_to_x0", "x0_to_torque", "torque_to_clock")}
    worst = max(parts, key=lambda k: parts[k] if math.isfinite(parts[k]) else -1)
    add("lockstep graph (separate processes) faster than real time", ls, "x real time", f">= {LOCKSTEP_TARGET:g}x",
        ls >= LOCKSTEP_TARGET,
        f"{ls_probe:.2f}x with the probe attached; rig core alone {core:.1f}x; a cycle takes "
        f"{bd.get('cycle (median)', math.nan) * 1e3:.2f} ms of wall time, of which physics "
        f"{bd.get('physics (rig core, same run)', math.nan) * 1e3:.2f} ms and the law "
        f"{bd.get('law (in the node)', math.nan) * 1e6:.0f} us; the rest is three DDS hops and the rclpy executors' "
        f"wake-ups (largest leg: {worst} = {parts[worst] * 1e3:.2f} ms); see the profile")
    m111 = g("realtime_111hz.missed", "value")
    add("111 Hz: no missed cycle", m111, "cycles", "0", m111 == 0,
        "commands later than the next D/A instant: CPU contention on the shared machine (see latency max)")
    l111 = g("realtime_111hz.latency", "p99")
    add("111 Hz: p99 sample-to-torque latency", l111, "s", f"< {LATENCY_111_P99_S * 1e3:g} ms",
        l111 < LATENCY_111_P99_S,
        "two DDS hops and the controller's three input callbacks in Python (the tail grows with the machine's load)")
    f1k = g("realtime_1khz.missed", "fraction")
    rf = g("realtime_1khz.realtime_factor", "value")
    add("1 kHz: missed cycles", f1k, "fraction", f"< {MISSED_1K_FRACTION * 100:g} %", f1k < MISSED_1K_FRACTION,
        f"the rig keeps {rf:.2f}x real time at 1 kHz: its tick (4 physics steps, 6 messages) and the controller's "
        "callbacks in Python do not fit 1 ms reliably on this machine")
    for n in ("rig_sim", "trajectory_virtual", "impedance_controller"):
        sl = g(f"memory.{n}", "slope_kb_per_min")
        add(f"memory flat: {n}", sl, "kB/min", f"abs(slope) < {bench_memory.FLAT_SLOPE_KB_PER_MIN:g} kB/min",
            abs(sl) < bench_memory.FLAT_SLOPE_KB_PER_MIN,
            "growth during the run; a soak test would tell a leak from warm-up")
    cg, cc = g("composed.composed", "median"), g("composed.core", "median")
    add("composed lockstep graph faster than real time", cg, "x real time", f">= {bench_composed.TARGET:g}x "
        f"(the rig core alone, same run: {cc:.1f}x)", cg >= bench_composed.TARGET,
        "one thread runs the three nodes' callbacks and the physics; every message of the cycle goes "
        "through the RMW (conversion, serialisation, the readers' takes)")
    rs = g("main_job_breakdown.run_sh_wall", "value")
    add("./run.sh once set up", rs, "s", f"< {bench_mainjob.TARGET_S:g} s", rs < bench_mainjob.TARGET_S,
        "the two runs' stepping on the machine's cores and the processes' start-up (see the breakdown table)")
    sw = g("embedded_sweep.cells_per_s_per_core", "value")
    add("embedded sweep: cells per second per core (default grid)", sw, "cells/s",
        f">= {bench_sweep.CELLS_PER_S_TARGET:g}", sw >= bench_sweep.CELLS_PER_S_TARGET,
        "the cell's pymunk stepping and the Python around it (see the sweep's breakdown)")
    fr = g("embedded_sweep.fraction_of_physics", "value")
    bds = S.get("embedded_sweep", {}).get("breakdown_s", {})
    top = sorted(((v, k) for k, v in bds.items() if not k.startswith("physics")), reverse=True)[:3]
    add("embedded sweep: share of the physics-only rate (goal)", fr, "1",
        f">= {bench_sweep.PHYSICS_FRACTION_GOAL:g}", fr >= bench_sweep.PHYSICS_FRACTION_GOAL,
        "per sample, the Python around the physics: " + ", ".join(f"{k} {v * 1e3:.1f} ms" for v, k in top)
        + " per cell")
    wall = float(report.get("wall_s", math.nan))
    add("suite wall time", wall, "s", f"< {SUITE_LIMIT_S:g} s", wall < SUITE_LIMIT_S, "the fixed durations of the runs")
    return out


# ---- output -----------------------------------------------------------------------------------
def _fmt(v: Any, unit: str) -> str:
    if not isinstance(v, (int, float)) or isinstance(v, bool):
        return str(v)
    if not math.isfinite(v):
        return "nan"
    if unit == "s":
        return f"{v * 1e6:.1f} us" if abs(v) < 1e-3 else f"{v * 1e3:.3f} ms" if abs(v) < 1 else f"{v:.2f} s"
    return f"{v:.4g}"


STAT_ORDER = ("value", "fraction", "median", "p50", "p99", "max", "std", "p99_abs_dev", "max_abs_dev", "min",
              "start_kb", "end_kb", "max_kb", "slope_kb_per_min")


def figure_rows(report: dict[str, Any]) -> list[tuple[str, str, int, str, str]]:
    """(section, figure, n, stats text, description) for every figure."""
    rows = []
    for sec, body in report["sections"].items():
        for name, f in body.get("figures", {}).items():
            if not isinstance(f, dict):
                continue
            unit = f.get("unit", "")
            stats = [f"{k} {_fmt(f[k], 's' if unit == 's' and k != 'fraction' else '')}" for k in STAT_ORDER
                     if k in f and not (k == "p50" and "median" in f)]
            if "values" in f:
                stats.append(", ".join(f"{k} {_fmt(v, unit)}" for k, v in f["values"].items()))
            rows.append((sec, name, int(f.get("n_samples", 0)),
                         "; ".join(stats) + ("" if unit == "s" else f" [{unit}]"),
                         f.get("label", "")))
    return rows


def print_table(report: dict[str, Any]) -> None:
    print(f"\n{'figure':<40} {'n':>7}  statistics")
    print("-" * 110)
    for sec, name, n, stats, _ in figure_rows(report):
        print(f"{sec + '.' + name:<40} {n:>7}  {stats}")
    print("\ntargets:")
    for t in report["targets"]:
        print(f"  [{'met' if t['met'] else 'MISSED'}] {t['name']}: {_fmt(t['value'], t['unit'])} "
              f"{'' if t['unit'] == 's' else t['unit']} (target {t['target']})"
              + (f" -- limited by: {t['limited_by']}" if not t["met"] else ""))
    for p in report["problems"]:
        print(f"  schema problem: {p}")


def markdown(report: dict[str, Any]) -> str:
    m = report["machine"]
    L = ["# Benchmarks", "",
         f"Written by `benchmarks/run_all.py{' --quick' if report['quick'] else ''}` on {report['started_utc']} "
         f"in {report['wall_s']:.0f} s. Every figure was measured in this run, beside its reference.", "",
         "## Machine", "", "| | |", "|---|---|"]
    import figures

    pins = figures.load_pins()
    for k, v in m.items():
        if k == "rclpy" and "ros-jazzy-rclpy" in pins:  # the module's own version is not its wheel's
            v = (f"{v} (the rclpy module's own version; requirements.txt pins the wheel "
                 f"ros-jazzy-rclpy=={pins['ros-jazzy-rclpy']})")
        L.append(f"| {k} | {v} |")
    load = (m.get("load_avg_1_5_15") or [0.0])[0]
    busy = load > 1.0  # more runnable work than one of the two cores: someone else was running
    L += ["", (f"The machine was busy while this ran (1-minute load {load:.2f} on {m.get('cpus')} cores): timing "
               "figures, the realtime ones above all, are noisier than on an idle machine." if busy else
               f"The machine was otherwise idle when this started (1-minute load {load:.2f})."), "",
          "## Targets", "", "| target | value | goal | met | what limits it |", "|---|---|---|---|---|"]
    for t in report["targets"]:
        unit = "" if t["unit"] == "s" else f" {t['unit']}"
        esc = lambda x: str(x).replace("|", "\\|")  # noqa: E731 - a pipe would end the table cell
        L.append(f"| {esc(t['name'])} | {_fmt(t['value'], t['unit'])}{unit} | {esc(t['target'])} | "
                 f"{'yes' if t['met'] else '**no**'} | {esc(t['limited_by'])} |")
    S = report["sections"]
    core, cc = _get(report, "rig.core_1x", "median"), _get(report, "composed.core", "median")
    if math.isfinite(core) and math.isfinite(cc):
        P = report.get("plan", {})
        L += ["", f"Two measurements of the rig core alone: the target row's {core:.2f}x is bench_rig's "
              f"({P.get('rig_repeats')} runs of {P.get('rig_sim_s')} s simulated, mostly free motion); the composed "
              f"row's {cc:.1f}x is bench_composed's, beside its graph runs ({S['composed'].get('sim_s', '?')} s "
              "simulated each, the whole task with its contact), the reference of that row."]
    law = S.get("law", {}).get("figures", {})
    if "impedance_law" in law and "arithmetic_floor" in law:
        il, fl, base = law["impedance_law"]["median"], law["arithmetic_floor"]["value"], law["numpy_baseline"]["median"]
        L += ["", "## The law against the arithmetic", "",
              f"eq. 23 on its usual path is {bench_law.LAW_ARITH_OPS} additions, multiplications and divisions and "
              f"{bench_law.LAW_TRIG_CALLS} sin/cos calls, about {bench_law.LAW_FLOPS} flops. "
              f"The law costs {_fmt(il, 's')} per call (median), {LSI11_CYCLE_S / il:.0f}x inside the LSI-11/23's 9 ms "
              f"and {base / il:.1f}x cheaper than the plain NumPy transcription ({_fmt(base, 's')}). "
              f"The same arithmetic batched over {law['arithmetic_floor']['batch']} inputs costs {_fmt(fl, 's')} per "
              f"evaluation, so the per-call law spends about {il / fl:.0f}x what the arithmetic needs (even the "
              f"batched figure is bounded by memory traffic of NumPy temporaries; {bench_law.LAW_FLOPS} flops at "
              "1 flop/ns would be 0.3 us): the rest is CPython interpreting one float operation at a time and the "
              "argument checks."]
    rt = S.get("realtime_side_by_side", {})
    if rt.get("cases"):
        L += [""] + realtime_markdown(rt, report["started_utc"], load)
    mj = S.get("main_job_breakdown", {})
    if mj.get("table"):
        L += ["", "## Where ./run.sh's time goes", "",
              "`benchmarks/bench_mainjob.py`: each column one `./run.sh` end to end, split by hogan-paper's own "
              "phases (summary.json `timings`); side by side, the runs and analyses overlap.", "", *mj["table"]]
    bd = S.get("lockstep", {}).get("breakdown_per_cycle_s")
    if bd:
        L += ["", "## Where a lockstep cycle goes", "", "| part | wall per cycle |", "|---|---|"]
        L += [f"| {k} | {_fmt(v, 's')} |" for k, v in bd.items()]
    L += ["", "## Figures", "", "| figure | n | statistics | what |", "|---|---|---|---|"]
    for sec, name, n, stats, label in figure_rows(report):
        L.append(f"| {sec}.{name} | {n} | {stats} | {label} |")
    prof = S.get("profile", {})
    if prof.get("top_tottime"):
        L += ["", "## Profile of the lockstep loop (cProfile, three nodes in one process)", "",
              f"{prof['figures']['cycles']['value']:.0f} cycles. Cumulative time per cycle of the main parts:", "",
              "| part | per cycle |", "|---|---|"]
        L += [f"| {k} | {_fmt(v, 's')} |" for k, v in prof["per_cycle_cumtime_s"].items()]
        L += ["", "Top entries by own time:", "", "| function | calls | own per cycle | cumulative per cycle |",
              "|---|---|---|---|"]
        L += [f"| `{r['function']}` | {r['ncalls']} | {_fmt(r['tottime_per_cycle_s'], 's')} | "
              f"{_fmt(r['cumtime_per_cycle_s'], 's')} |" for r in prof["top_tottime"][:15]]
    errs = {k: v["error"] for k, v in S.items() if "error" in v}
    if errs or report["problems"]:
        L += ["", "## Problems in this run", ""] + [f"- {k}: {v}" for k, v in errs.items()] + \
             [f"- schema: {p}" for p in report["problems"]]
    L += ["", "## Method", "",
          "See the docstrings of benchmarks/bench_law.py, bench_rig.py, bench_graph.py (the probe: DDS source and "
          "receive timestamps from rclpy's MessageInfo) and bench_memory.py. Missed cycles are the rig's own "
          "`commands_missed` counter (a command not there at the D/A instant) over its `cycles`.", ""]
    return "\n".join(L)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="short durations (about a minute): a smoke test of the suite")
    ap.add_argument("--out", default=None, help="folder for the JSON and Markdown (default: see above)")
    ap.add_argument("--render", metavar="JSON", nargs="?", const=str(HERE / "results" / "benchmarks.json"),
                    default=None, help="only write the Markdown again from an existing report (default: "
                    "benchmarks/results/benchmarks.json), no benchmark run; to --out, else docs/benchmarks.md "
                    "and the marked figures of README.md and docs/")
    ap.add_argument("--only", choices=["realtime"], default=None,
                    help="run one section alone: 'realtime' = the 111 Hz side-by-side cases "
                         "(docs/benchmarks.md's section)")
    args = ap.parse_args(argv)
    if args.only == "realtime":
        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        return run_realtime_only(args.quick, args.out, lambda s: print(s, file=sys.stderr, flush=True))
    if args.render:
        rep = json.loads(Path(args.render).read_text())
        md = Path(args.out) / "benchmarks.md" if args.out else REPO / "docs" / "benchmarks.md"
        md.write_text(render_report(rep, md.read_text() if md.exists() else ""))
        print(f"wrote {md}")
        if not args.out:
            update_doc_figures(print)
        return 0
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    report = run(args.quick, log)
    stem = "benchmarks_quick" if args.quick else "benchmarks"
    if args.out:
        out = Path(args.out)
        json_path, md_path = out / f"{stem}.json", out / f"{stem}.md"
    else:
        json_path = HERE / "results" / f"{stem}.json"
        md_path = HERE / "results" / f"{stem}.md" if args.quick else REPO / "docs" / "benchmarks.md"
    json_path.parent.mkdir(parents=True, exist_ok=True)
    md_path.parent.mkdir(parents=True, exist_ok=True)
    for sec in report["sections"].values():
        sec.pop("text", None)  # the profile's raw text is in the Markdown tables already
    json_path.write_text(json.dumps(report, indent=1, default=float))
    md_path.write_text(render_report(report, md_path.read_text() if md_path.exists() else "", None))
    if not args.out and not args.quick:
        update_doc_figures(log)
    print_table(report)
    print(f"\nwrote {json_path} and {md_path} ({report['wall_s']:.0f} s)")
    return 0 if not report["problems"] else 1


if __name__ == "__main__":
    sys.exit(main())
