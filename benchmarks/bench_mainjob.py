"""The main job's fixed costs: where the wall time of `./run.sh` goes, once set up.

    .venv/bin/python benchmarks/bench_mainjob.py            # ./run.sh as shipped, and the old way beside it
    .venv/bin/python benchmarks/bench_mainjob.py --quick    # 0.5 s runs, the shipped way only
    .venv/bin/python benchmarks/bench_mainjob.py --json FILE

Each case runs `./run.sh` end to end in a subprocess (setup check, env.sh, hogan-paper) into a temporary
folder, times it from outside, and splits it with the phases hogan-paper writes into its summary.json
(`timings`: per run, processes started to graph connected, the rig's start to its exit, the stops; per
run its analysis; fig. 2, the side-by-side figure and the table). What is outside hogan-paper's own
clock (the setup check, env.sh, the interpreter's start with the ros_wheels re-exec and the imports)
is measured on its own. Cases:
- "shipped": the default, composed graph with the recorder in the same process, the variants at once;
- "separate, sequential" (full run only): one process per node, the variants one after another (the
  slowest graph the scenario can ask for, with the same analysis).
Each case's metrics.md is compared with docs/figures/paper_metrics.md (the main job must not change).
`measure()` returns a dict for benchmarks/run_all.py (figures in the common schema, and the table).
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))

from common import scalar  # noqa: E402

TARGET_S = 12.0  # s: ./run.sh once set up, the paper's two runs
CASES = {"shipped": [], "separate, sequential": ["--composition", "separate", "--sequential"]}


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    return env


def _timed(argv: list[str], env: dict[str, str] | None = None, shell: bool = False) -> float:
    t0 = time.monotonic()
    p = subprocess.run(argv, env=env or _env(), capture_output=True, text=True, timeout=600, shell=shell,
                       cwd=REPO)
    if p.returncode != 0:
        raise RuntimeError(f"{argv if not shell else argv!s} exited {p.returncode}: {p.stderr[-1500:]}")
    return time.monotonic() - t0


def fixed_costs(repeats: int = 3) -> dict[str, float]:
    """Median wall s of what precedes hogan-paper's own clock."""
    py = str(REPO / ".venv" / "bin" / "python")
    fresh = {k: v for k, v in _env().items() if k != "_ROS_WHEELS_BOOTSTRAP_COMPLETE"}
    done = dict(fresh, _ROS_WHEELS_BOOTSTRAP_COMPLETE="1", LD_LIBRARY_PATH=_ros_ld_path(py, fresh))
    cases = {
        "setup check (scripts/setup.sh, set up)": ([str(REPO / "scripts" / "setup.sh")], fresh, False),
        "source scripts/env.sh": (f"bash -c 'source {REPO}/scripts/env.sh'", fresh, True),
        "python start, with the ros_wheels re-exec": ([py, "-c", "pass"], fresh, False),
        "python start, re-exec already done": ([py, "-c", "pass"], done, False),
        "import rclpy (re-exec included)": ([py, "-c", "import rclpy"], fresh, False),
        "import hogan_lab.mainjob (re-exec included)": ([py, "-c", "import hogan_lab.mainjob"], fresh,
                                                              False),
    }
    out = {}
    for name, (argv, env, shell) in cases.items():
        walls = sorted(_timed(argv, env, shell) for _ in range(repeats))
        out[name] = walls[len(walls) // 2]
    return out


def _ros_ld_path(py: str, env: dict[str, str]) -> str:
    p = subprocess.run([py, "-c", "import os; print(os.environ.get('LD_LIBRARY_PATH', ''))"], env=env,
                       capture_output=True, text=True, timeout=60)
    return p.stdout.strip()


def run_case(extra: list[str], duration: float | None) -> dict[str, Any]:
    """./run.sh once, into a temporary folder: the outside wall time, the summary's timings, the metrics check."""
    with tempfile.TemporaryDirectory(prefix="hogan-bench-mainjob-") as tmp:
        argv = [str(REPO / "run.sh"), "--quiet", "--out", f"{tmp}/out", "--bags", f"{tmp}/bags", *extra]
        if duration is not None:
            argv += ["--duration", str(duration)]
        load = os.getloadavg()[0]
        wall = _timed(argv)
        (summ_path,) = glob.glob(f"{tmp}/out/*/summary.json")
        summ = json.loads(Path(summ_path).read_text())
        md = (Path(summ_path).parent / "metrics.md").read_text()
    same = md == (REPO / "docs" / "figures" / "paper_metrics.md").read_text() if duration is None else None
    return {"wall_s": wall, "load_1min": load, "timings": summ["timings"], "composition": summ.get("composition"),
            "metrics_unchanged": same}


def measure(quick: bool = False, duration: float | None = None) -> dict[str, Any]:
    """Every case (quick: the shipped one, 0.5 s runs) and the fixed costs; the report as a dict."""
    if quick and duration is None:
        duration = 0.5
    cases = {k: v for k, v in CASES.items() if not quick or k == "shipped"}
    fixed = fixed_costs(1 if quick else 3)
    results = {name: run_case(extra, duration) for name, extra in cases.items()}
    shipped = results["shipped"]
    figs = {
        "run_sh_wall": scalar(shipped["wall_s"], "s", 1, label="./run.sh once set up, end to end (shipped)",
                              load_1min=shipped["load_1min"]),
    }
    for name, r in results.items():
        if name != "shipped":
            figs["run_sh_wall_" + name.replace(", ", "_").replace(" ", "_")] = scalar(
                r["wall_s"], "s", 1, label=f"./run.sh, {name}", load_1min=r["load_1min"])
    return {"figures": figs, "fixed_costs_s": fixed, "cases": results, "duration_s": duration,
            "table": table(results, fixed)}


def _rows(r: dict[str, Any]) -> list[tuple[str, float]]:
    t = r["timings"]
    nan = float("nan")
    rows = [("outside hogan-paper's clock: setup check, env.sh, python start + re-exec, imports",
             r["wall_s"] - t["total"]),
            ("hogan-paper: scenario checked", t["scenario"])]
    for v, ph in t["runs"].items():
        rows += [(f"  {v}: processes started -> graph connected (start-up, discovery, recorder ready)",
                  ph.get("start_to_connected", nan)),
                 (f"  {v}: rig started -> its process exited (stepping, final flush; in-process recorder: bag closed)",
                  ph.get("stepping", nan)),
                 (f"  {v}: stopping the other processes (drain, flush, recorder closes the bag)", ph.get("stop", 0.0)),
                 (f"  {v}: its analysis as it ended (bag read, ideal, metrics, its figure; 1st: imports left)",
                  t["analysis"].get(v, nan))]
    rows += [("the runs and their analyses, wall (side by side: they overlap)", t["runs_and_analyses"]),
             ("fig. 2, side-by-side figure, table, JSON", t["ideal_figures_and_table"]),
             ("total, ./run.sh from outside", r["wall_s"])]
    return rows


def table(results: dict[str, dict[str, Any]], fixed: dict[str, float]) -> list[str]:
    """The breakdown as Markdown: one column per case (s), the load beside each; then the fixed costs."""
    names = list(results)
    head = "| phase | " + " | ".join(f"{n} ({results[n]['composition']}), s" for n in names) + " |"
    lines = [head, "|---|" + "---|" * len(names)]
    by_case = {n: _rows(results[n]) for n in names}
    labels = []
    for n in names:
        for lab, _ in by_case[n]:
            if lab not in labels:
                labels.append(lab)
    for lab in labels:
        cells = []
        for n in names:
            d = dict(by_case[n])
            cells.append(f"{d[lab]:.2f}" if lab in d else "")
        lines.append(f"| {lab} | " + " | ".join(cells) + " |")
    lines.append("| 1-minute load at the start | " + " | ".join(f"{results[n]['load_1min']:.2f}" for n in names) + " |")
    lines.append("| metrics.md = docs/figures/paper_metrics.md | " + " | ".join(
        {True: "yes", False: "**no**", None: "(short run)"}[results[n]["metrics_unchanged"]] for n in names) + " |")
    lines += ["", "| fixed cost, measured alone (median) | s |", "|---|---|"]
    lines += [f"| {k} | {v:.3f} |" for k, v in fixed.items()]
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="0.5 s runs, the shipped case only")
    ap.add_argument("--json", default=None, help="also write the result here")
    args = ap.parse_args(argv)
    res = measure(quick=args.quick)
    print("\n".join(res["table"]))
    w = res["figures"]["run_sh_wall"]["value"]
    print(f"\n./run.sh once set up: {w:.1f} s (target < {TARGET_S:g} s: {'met' if w < TARGET_S else 'MISSED'})")
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
