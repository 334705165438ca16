"""The measured figures the README and docs/ quote, filled in from their one source.

A figure in a document sits between markers, its text generated, never typed:

    the rig core runs <!-- fig:rig_core_x -->63.1×<!-- /fig --> faster than real time

KEY names an entry of FIGURES below: which source it reads and how it is written. The sources:
  bench  benchmarks/results/benchmarks.json (benchmarks/run_all.py writes it: the last full run)
  paper  docs/figures/paper_metrics.md, the main job's metrics.md (tests/test_paper.py checks they are equal)
  pin    requirements.txt: `pin:NAME` is the version NAME is pinned to there (no entry needed)
  labels docs/figures/<DIR>/sweep.csv (a committed sweep): `labels:DIR_A/LAW_A~DIR_B/LAW_B` is the table of
         how the labels of LAW_A's cells became LAW_B's on the same cells (no entry needed);
         `cells:DIR_A/LAW_A~DIR_B/LAW_B` is the two labels cell by cell (K, B), on the cells both ran
  include docs/figures/<DIR>/<NAME>.md, a table a committed command writes (e.g. hogan-interface-study):
         `include:DIR/NAME.md` is that file's text, as it stands (no entry needed)
  impulse docs/figures/impulse/summary.json (hogan_lab.stability.impulse writes it): `impulse:NAME` is its
         finding NAME, `impulse:table:STUDY` the rebounds table of STUDY (no entry needed)
         `agree:DIR` the table of the measured labels and their agreement with the analysis per law,
         environment and force feedback, with each law's total;
         `longruns:DIR/NAME` the table of docs/figures/DIR/NAME.csv (hogan_lab.stability.longruns): per class
         of disagreement, how many of its cells' long runs bear out the 5 s label and how many the prediction
A key may span lines (a table). To quote a new figure, add a key here, then put the markers in the text
with anything between them and run this script.

    .venv/bin/python benchmarks/figures.py          # rewrite every marked figure of README.md and docs/*.md
    .venv/bin/python benchmarks/figures.py --check  # list the figures that differ from their source, exit 1

run_all.py calls update() after it writes docs/benchmarks.md; tests/test_doc_figures.py runs check().
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

REPO = Path(__file__).resolve().parent.parent
BENCH_JSON = REPO / "benchmarks" / "results" / "benchmarks.json"
PAPER_METRICS = REPO / "docs" / "figures" / "paper_metrics.md"
REQUIREMENTS = REPO / "requirements.txt"

# the content is the shortest run to the next `<!-- /fig -->`, so markers do not nest
MARKER = re.compile(r"<!-- fig:(?P<key>[^\s>]+) -->(?P<text>.*?)<!-- /fig -->", re.S)


def documents(repo: Path = REPO) -> list[Path]:
    """The documents whose markers are kept: the README and every docs/ page."""
    return [repo / "README.md", *sorted((repo / "docs").glob("*.md"))]


# ---- sources -----------------------------------------------------------------------------------
def load_bench(path: Path = BENCH_JSON) -> dict[str, Any]:
    return json.loads(path.read_text(), parse_constant=float)


def load_paper(path: Path = PAPER_METRICS) -> dict[str, dict[str, str]]:
    """metrics.md's fixed-width table as {metric: {column: text}} (columns: ideal, with_force_feedback, ...)."""
    lines = [ln for ln in path.read_text().splitlines() if ln.strip() and not ln.startswith("```")]
    header, rule, *rows = lines
    if not set(rule.replace(" ", "")) <= {"-"}:
        raise ValueError(f"{path}: second line is not the table's rule: {rule!r}")
    # cells are apart by two spaces or more (a metric's name has single spaces); every row has every column
    cols = re.split(r"\s{2,}", header.strip())
    if len(rule.split()) != len(cols):
        raise ValueError(f"{path}: {len(cols)} column names for {len(rule.split())} columns")
    out: dict[str, dict[str, str]] = {}
    for row in rows:
        cells = re.split(r"\s{2,}", row.strip())
        if len(cells) != len(cols):
            raise ValueError(f"{path}: {len(cells)} cells, not {len(cols)}, in {row!r}")
        out[cells[0]] = dict(zip(cols[1:], cells[1:]))
    return out


def load_pins(path: Path = REQUIREMENTS) -> dict[str, str]:
    """{distribution name: pinned version} of requirements.txt (`name[extra]==version` lines)."""
    pins = {}
    for line in path.read_text().splitlines():
        m = re.match(r"\s*([A-Za-z0-9_.-]+)(\[[^\]]*\])?==([^\s#;]+)", line)
        if m:
            pins[m.group(1).lower()] = m.group(3)
    return pins


@dataclass
class Sources:
    bench: dict[str, Any]
    paper: dict[str, dict[str, str]]
    pins: dict[str, str]
    repo: Path = REPO

    @classmethod
    def load(cls, repo: Path = REPO) -> "Sources":
        return cls(load_bench(repo / BENCH_JSON.relative_to(REPO)), load_paper(repo / PAPER_METRICS.relative_to(REPO)),
                   load_pins(repo / REQUIREMENTS.relative_to(REPO)), repo)


# ---- the figures -------------------------------------------------------------------------------
def fig(bench: dict[str, Any], path: str) -> Any:
    """A value of benchmarks.json by dotted path under sections: 'rig.core_1x.median' (figures implied)."""
    sec, name, *stat = path.split(".")
    node = bench["sections"][sec]["figures"][name]
    return node[stat[0]] if stat else node


def sec(bench: dict[str, Any], path: str) -> Any:
    node: Any = bench["sections"]
    for part in path.split("."):
        node = node[part]
    return node


NOT_YET = "(not in the last full run)"


def newer(bench: dict[str, Any], path: str, fmt: Callable[[Any], str]) -> str:
    """fig(bench, path) written with fmt, or NOT_YET if the report predates that figure (a benchmark that gained
    it since): the text says so instead of a number, until run_all.py runs again."""
    try:
        return fmt(fig(bench, path))
    except KeyError:
        return NOT_YET


def us(v: float) -> str:
    return f"{v * 1e6:.1f} µs"


def times(v: float, digits: int = 3) -> str:
    return f"{v:.{digits}g}×"


def pct(v: float) -> str:
    return f"{v * 100:.0f} %"


WF, WO = "with_force_feedback", "without_force_feedback"
P = Callable[[dict[str, dict[str, str]]], str]


def paper_table(p: dict[str, dict[str, str]]) -> str:
    """The README's table of the main job's metrics: the ideal (fig. 2) beside the two runs (figs. 3, 4).

    Each number is metrics.md's text as it stands (already rounded there: rounding it again could differ)."""
    def n(row: str, col: str, unit: str) -> str:  # the source's own digits: no second rounding
        return f"{p[row][col]} {unit}"

    def zero(row: str) -> str:  # the ideal against itself: an exact 0, written as one
        v = float(p[row]["ideal"])
        return "0" if v == 0 else p[row]["ideal"]

    rows = [
        ("stable", *(p["stable"][c] for c in ("ideal", WF, WO))),
        ("separate impacts after the first contact", *(p["extra impacts after first"][c] for c in ("ideal", WF, WO))),
        ("peak impact force", f"(an impulse of {n('excess impulse over ideal f_n [N s]', 'ideal', 'N s')})",
         n("peak impact force [N]", WF, "N"), n("peak impact force [N]", WO, "N")),
        (f"peak force in sustained contact (ideal K × 5 cm = {n('peak sustained f_n [N]', 'ideal', 'N')})",
         n("peak sustained f_n [N]", "ideal", "N"), n("peak sustained f_n [N]", WF, "N"),
         n("peak sustained f_n [N]", WO, "N") + " (the bounces)"),
        ("RMS force error in sustained contact, against the ideal", zero("RMS force error [N]"),
         n("RMS force error [N]", WF, "N"), n("RMS force error [N]", WO, "N")),
        ("RMS deviation of the path from the chord while on the barrier", zero("chord RMS deviation [mm]"),
         n("chord RMS deviation [mm]", WF, "mm"), n("chord RMS deviation [mm]", WO, "mm")),
        ("RMS free-motion tracking error, against the ideal", zero("free-motion RMS error [mm]"),
         n("free-motion RMS error [mm]", WF, "mm"), n("free-motion RMS error [mm]", WO, "mm")),
    ]
    lines = ["| metric | ideal (fig. 2) | with force feedback (fig. 3) | without (fig. 4) |", "|---|---|---|---|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n" + "\n".join(lines) + "\n"


def paper(row: str, col: str, fmt: Callable[[float], str]) -> P:
    return lambda p: fmt(float(p[row][col]))


B = Callable[[dict[str, Any]], str]
BENCH: dict[str, B] = {
    "bench_started": lambda b: b["started_utc"].replace("T", " ")[:16],
    "bench_load": lambda b: f"{b['machine']['load_avg_1_5_15'][0]:.1f}",
    "bench_minutes": lambda b: f"{b['wall_s'] / 60:.0f} minutes",
    "law_us": lambda b: us(fig(b, "law.impedance_law.median")),
    "law_numpy_us": lambda b: us(fig(b, "law.numpy_baseline.median")),
    "rig_core_x": lambda b: times(fig(b, "rig.core_1x.median")),
    "lockstep_x": lambda b: times(fig(b, "lockstep.speedup_no_probe.value"), 2),
    "composed_x": lambda b: times(fig(b, "composed.composed.median")),
    "composed_min_x": lambda b: times(fig(b, "composed.composed.min")),
    "composed_rec_x": lambda b: times(fig(b, "composed.composed_recording.median")),
    "composed_rec_min_x": lambda b: times(fig(b, "composed.composed_recording.min")),
    "composed_core_x": lambda b: times(fig(b, "composed.core.median")),
    "composed_vs_core": lambda b: f"{fig(b, 'composed.composed_vs_core.value'):.2f}",
    "composed_load": lambda b: f"{sec(b, 'composed.load_1min_at_start'):.2f}",
    "run_sh_s": lambda b: f"{fig(b, 'main_job_breakdown.run_sh_wall.value'):.1f} s",
    "run_sh_separate_sequential_s":
        lambda b: f"{fig(b, 'main_job_breakdown.run_sh_wall_separate_sequential.value'):.1f} s",
    "run_sh_load": lambda b: f"{fig(b, 'main_job_breakdown.run_sh_wall.load_1min'):.1f}",
    "sweep_cells_per_s": lambda b: f"{fig(b, 'embedded_sweep.cells_per_s_per_core.value'):.1f} cells/s",
    "sweep_share_of_physics": lambda b: pct(fig(b, "embedded_sweep.fraction_of_physics.value")),
    "sweep_physics_cells_per_s": lambda b: f"{fig(b, 'embedded_sweep.physics_only_cells_per_s.value'):.1f} cells/s",
    "sweep_cells_per_s_1ms": lambda b: newer(b, "embedded_sweep.cells_per_s_per_core_1ms.value",
                                             lambda v: f"{v:.2f} cells/s"),
    "sweep_physics_cells_per_s_1ms": lambda b: newer(b, "embedded_sweep.physics_only_cells_per_s_1ms.value",
                                                     lambda v: f"{v:.2f} cells/s"),
    "sweep_share_of_physics_1ms": lambda b: newer(b, "embedded_sweep.fraction_of_physics_1ms.value", pct),
    "rt111_missed":
        lambda b: f"{fig(b, 'realtime_111hz.missed.value'):.0f} of {fig(b, 'realtime_111hz.missed.n_samples')}",
    "rt111_latency_p99_ms": lambda b: f"{fig(b, 'realtime_111hz.latency.p99') * 1e3:.1f} ms",
    "rt1k_missed_share": lambda b: pct(fig(b, "realtime_1khz.missed.fraction")),
}
PAPER: dict[str, P] = {
    "paper_table": paper_table,
    "ff_rms_force_N": paper("RMS force error [N]", WF, lambda v: f"{v:.2f} N"),
    "noff_extra_impacts": paper("extra impacts after first", WO, lambda v: f"{v:.0f}"),
    "ideal_first_contact_s": paper("first contact [s]", "ideal", lambda v: f"{v:.3f} s"),
    "ideal_impact_impulse_Ns": paper("excess impulse over ideal f_n [N s]", "ideal", lambda v: f"{v:.3f} N s"),
    "ideal_peak_sustained_N": paper("peak sustained f_n [N]", "ideal", lambda v: f"{v:.3f} N"),
    "ideal_last_liftoff_s": paper("last lift-off [s]", "ideal", lambda v: f"{v:.3f} s"),
}
assert not set(BENCH) & set(PAPER)


def value(key: str, src: Sources) -> str:
    """The text of figure `key` from its source; KeyError (naming the key) for an unknown one."""
    if key.startswith("pin:"):
        name = key[4:].lower()
        if name not in src.pins:
            raise KeyError(f"{key}: {name} is not pinned in requirements.txt")
        return src.pins[name]
    if key.startswith("labels:"):
        return label_table(key, src.repo)
    if key.startswith("cells:"):
        return cell_table(key, src.repo)
    if key.startswith("include:"):
        return included(key, src.repo)
    if key.startswith("impulse:"):
        return impulse_figure(key, src.repo)
    if key.startswith("agree:"):
        return agreement_table(key, src.repo)
    if key.startswith("longruns:"):
        return longruns_table(key, src.repo)
    if key in BENCH:
        return BENCH[key](src.bench)
    if key in PAPER:
        return PAPER[key](src.paper)
    raise KeyError(f"{key}: no such figure (benchmarks/figures.py: BENCH, PAPER, pin:NAME, labels:, include:)")


def included(key: str, repo: Path) -> str:
    """`include:DIR/NAME.md`: the text of docs/figures/DIR/NAME.md, on lines of its own; KeyError naming a
    path outside docs/figures, not markdown, or missing."""
    rel = key[len("include:"):]
    root = (repo / "docs" / "figures").resolve()
    path = (root / rel).resolve()
    if not rel.endswith(".md") or root not in path.parents:
        raise KeyError(f"{key}: expected include:DIR/NAME.md, a markdown file under docs/figures/")
    if not path.is_file():
        raise KeyError(f"{key}: no {path.relative_to(root.parent.parent)}")
    return "\n" + path.read_text().rstrip("\n") + "\n"


LABELS = ("stable", "chattering", "divergent", "error")
CELL_COLUMNS = ("task", "force_feedback", "env_k_npm", "k_npm", "b_nspm")  # what makes two laws' cells the same


def _law_labels(key: str, repo: Path, prefix: str) -> tuple[str, str, dict, dict]:
    """(LAW_A, LAW_B, rows of A, rows of B) of `PREFIX:DIR_A/LAW_A~DIR_B/LAW_B`, each {cell: its CSV row}."""
    import csv

    try:
        (dir_a, law_a), (dir_b, law_b) = (part.rsplit("/", 1) for part in key[len(prefix):].split("~"))
    except ValueError:
        raise KeyError(f"{key}: expected {prefix}DIR_A/LAW_A~DIR_B/LAW_B") from None

    def labels(d: str, law: str) -> dict[tuple[str, ...], dict[str, str]]:
        path = repo / "docs" / "figures" / d / "sweep.csv"
        if not path.is_file():
            raise KeyError(f"{key}: no {path.relative_to(repo)}")
        rows = {tuple(r[c] for c in CELL_COLUMNS): r for r in csv.DictReader(path.open()) if r["law"] == law}
        if not rows:
            raise KeyError(f"{key}: {path.relative_to(repo)} has no cell of law {law}")
        return rows

    return law_a, law_b, labels(dir_a, law_a), labels(dir_b, law_b)


# the criterion's numbers behind a label (stability.criterion), compared by cell_table
MEASURED_COLUMNS = ("label", "reasons", "osc_free_rms_m", "losses_sustained", "n_contact_episodes", "force_osc_ratio",
                    "force_peak_hz", "force_peak_share", "sustained_mean_force_N", "max_depth_m", "ideal_touch_s",
                    "n_samples")


def cell_table(key: str, repo: Path) -> str:
    """`cells:DIR_A/LAW_A~DIR_B/LAW_B`: a markdown table, one row per cell both sweeps ran (K, B), the two labels
    side by side; KeyError naming what is missing."""
    law_a, law_b, a, b = _law_labels(key, repo, "cells:")
    both = sorted(set(a) & set(b), key=lambda c: (c[:3], float(c[4]), float(c[3])))
    i_k, i_b = CELL_COLUMNS.index("k_npm"), CELL_COLUMNS.index("b_nspm")
    lines = [f"| K, N/m | B, N s/m | {law_a} | {law_b} |", "|---|---|---|---|"]
    lines += [f"| {float(c[i_k]):g} | {float(c[i_b]):g} | {a[c]['label']} | {b[c]['label']} |" for c in both]
    same = sum(a[c]["label"] == b[c]["label"] for c in both)
    equal = sum(all(a[c].get(m) == b[c].get(m) for m in MEASURED_COLUMNS) for c in both)
    lines.append(f"| (cells) | {len(both)} | | the same label: {same}; every number behind it the same: {equal} |")
    return "\n" + "\n".join(lines) + "\n"


def label_table(key: str, repo: Path) -> str:
    """`labels:DIR_A/LAW_A~DIR_B/LAW_B`: a markdown table, rows LAW_A's label, columns LAW_B's, counting
    the cells (same task, force feedback, barrier, K, B) both sweeps ran; KeyError naming what is missing."""
    law_a, law_b, rows_a, rows_b = _law_labels(key, repo, "labels:")
    a, b = {c: r["label"] for c, r in rows_a.items()}, {c: r["label"] for c, r in rows_b.items()}
    both = sorted(set(a) & set(b))
    lines = [f"| {law_a} \\ {law_b} | " + " | ".join(LABELS) + " |", "|---|" + "---|" * len(LABELS)]
    for la in LABELS:
        counts = [sum(1 for c in both if a[c] == la and b[c] == lb) for lb in LABELS]
        if any(counts):
            lines.append(f"| {la} | " + " | ".join(str(n) for n in counts) + " |")
    lines.append(f"| (cells) | {len(both)} of {law_a}'s {len(a)} |" + " |" * (len(LABELS) - 1))
    return "\n" + "\n".join(lines) + "\n"


IMPULSE_SUMMARY = Path("docs") / "figures" / "impulse" / "summary.json"


def impulse_figure(key: str, repo: Path) -> str:
    """`impulse:NAME` (a finding's text) or `impulse:table:STUDY` (a markdown table) of the single-impulse
    study's summary.json; KeyError naming what is missing."""
    path = repo / IMPULSE_SUMMARY
    if not path.is_file():
        raise KeyError(f"{key}: no {IMPULSE_SUMMARY} (python -m hogan_lab.stability.impulse writes it)")
    doc = json.loads(path.read_text())
    name = key[len("impulse:"):]
    kind, part = ("tables", name[len("table:"):]) if name.startswith("table:") else ("figures", name)
    if part not in doc.get(kind, {}):
        raise KeyError(f"{key}: {IMPULSE_SUMMARY} has no {kind[:-1]} {part!r}")
    return "\n" + doc[kind][part] if kind == "tables" else doc[kind][part]
def agreement_table(key: str, repo: Path) -> str:
    """`agree:DIR`: per law, environment and force feedback (table order) the cells, their measured labels
    and the share of them whose predicted label is the measured one (3 labels) and whose prediction says
    stable exactly where the label does (stable or not); then each law's total. KeyError naming what is missing."""
    import csv

    d = key[len("agree:"):]
    path = repo / "docs" / "figures" / d / "sweep.csv"
    if not path.is_file():
        raise KeyError(f"{key}: no {path.relative_to(repo)}")
    rows = [r for r in csv.DictReader(path.open()) if r.get("predicted")]
    if not rows:
        raise KeyError(f"{key}: {path.relative_to(repo)} has no predicted cell")

    def env(r: dict[str, str]) -> str:
        k = float(r.get("env_k_npm") or 0.0)
        return "rigid" if k == 0.0 else f"{k:,.0f} N/m".replace(",", " ")

    def pct(rs: list[dict[str, str]], stable_or_not: bool) -> str:
        ok = sum(((r["predicted"] == "stable") == (r["label"] == "stable")) if stable_or_not
                 else r["predicted"] == r["label"] for r in rs)
        return f"{100.0 * ok / len(rs):.1f} %"

    for r in rows:
        r.setdefault("law", "eq23")  # a table of eq. 23 alone has no law column
    tasks = len({r["task"] for r in rows}) > 1  # a column of its own only when the table has several
    groups: dict[tuple[str, ...], list[dict[str, str]]] = {}
    for r in rows:
        ff = "on" if r["force_feedback"] == "true" else "off"
        groups.setdefault((r["law"],) + ((r["task"],) if tasks else ()) + (env(r), ff), []).append(r)
    head = "| law | " + ("task | " if tasks else "") + "environment | ff | cells | stable | chattering | divergent |"
    lines = [head + " 3 labels | stable / not |", "|---|" + "---|" * (8 + tasks)]
    for g, rs in groups.items():
        n = [sum(r["label"] == lb for r in rs) for lb in LABELS[:3]]
        lines.append("| " + " | ".join(g) + f" | {len(rs)} | " + " | ".join(map(str, n))
                     + f" | {pct(rs, False)} | {pct(rs, True)} |")
    laws = list(dict.fromkeys(r["law"] for r in rows))
    for law in laws + (["all"] if len(laws) > 1 else []):
        rs = [r for r in rows if law in ("all", r["law"])]
        lines.append(f"| **{law}** | " + ("| " if tasks else "") + f"all | | {len(rs)} | | | | **{pct(rs, False)}** | "
                     f"**{pct(rs, True)}** |")
    return "\n" + "\n".join(lines) + "\n"


def longruns_table(key: str, repo: Path) -> str:
    """`longruns:DIR/NAME`: per law and class (5 s label, prediction), the cells run long, what their long runs
    say (hogan_lab.stability.longruns.long_label) and how many bear out the label and the prediction (stable or
    not). KeyError naming what is missing."""
    import csv
    sys.path.insert(0, str(repo / "lab"))
    from hogan_lab.stability.longruns import long_label

    path = repo / "docs" / "figures" / (key[len("longruns:"):] + ".csv")
    if not path.is_file():
        raise KeyError(f"{key}: no {path.relative_to(repo)}")
    rows = list(csv.DictReader(path.open()))
    groups: dict[tuple[str, str, str], list[dict[str, str]]] = {}
    for r in rows:
        groups.setdefault((r["law"], r["label"], r["predicted"]), []).append(r)
    circle = any(r.get("laps_judged") for r in rows)  # the long circle was run (not a press-only study)
    lines = ["| law | 5 s label | predicted | cells run long | long: stable / chattering / divergent "
             "| bear out the label | bear out the prediction |" + (" circle: a late lap chatters |" if circle else ""),
             "|---|---|---|---|---|---|---|" + ("---|" if circle else "")]
    for (law, lab, pred), rs in sorted(groups.items()):
        longs = [long_label(r) for r in rs]
        n = [longs.count(x) for x in LABELS[:3]]
        lab_ok = sum((x == "stable") == (lab == "stable") for x in longs)
        pred_ok = sum((x == "stable") == (pred == "stable") for x in longs)
        late = sum(1 for r in rs if int(r.get("laps_chattering_late") or 0) > 0)
        lines.append(f"| {law} | {lab} | {pred} | {len(longs)} | {n[0]} / {n[1]} / {n[2]} | {lab_ok} | {pred_ok} |"
                     + (f" {late} |" if circle else ""))
    return "\n" + "\n".join(lines) + "\n"


# ---- render and check --------------------------------------------------------------------------
@dataclass
class Stale:
    path: Path
    line: int
    key: str
    stated: str
    source: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: figure {self.key!r} states {self.stated!r}, its source gives {self.source!r}"


def render(text: str, src: Sources) -> str:
    """`text` with every marked figure rewritten from its source."""
    return MARKER.sub(lambda m: f"<!-- fig:{m['key']} -->{value(m['key'], src)}<!-- /fig -->", text)


def check_text(text: str, src: Sources, path: Path) -> list[Stale]:
    """Every marked figure of `text` whose stated text is not its source's (an unknown key is one too)."""
    out = []
    for m in MARKER.finditer(text):
        try:
            want = value(m["key"], src)
        except KeyError as exc:
            want = f"<unknown: {exc.args[0]}>"
        if m["text"] != want:
            out.append(Stale(path, text.count("\n", 0, m.start()) + 1, m["key"], m["text"], want))
    return out


def unclosed(text: str) -> list[int]:
    """Lines of opening markers that no `<!-- /fig -->` closes (they would be silently skipped)."""
    opened = [m.start() for m in re.finditer(r"<!-- fig:", text)]
    matched = {m.start() for m in MARKER.finditer(text)}
    return [text.count("\n", 0, i) + 1 for i in opened if i not in matched]


def check(paths: list[Path] | None = None, src: Sources | None = None) -> list[str]:
    """Problems of the documents' figures, one line each (empty: all of them are their sources')."""
    src = src or Sources.load()
    out: list[str] = []
    for p in paths or documents():
        text = p.read_text()
        out += [str(s) for s in check_text(text, src, p)]
        out += [f"{p}:{n}: a fig marker without its closing <!-- /fig -->" for n in unclosed(text)]
    return out


def update(paths: list[Path] | None = None, src: Sources | None = None) -> list[Path]:
    """Rewrite the marked figures of the documents from their sources; the files that changed."""
    src = src or Sources.load()
    changed = []
    for p in paths or documents():
        text = p.read_text()
        try:
            new = render(text, src)
        except KeyError as exc:
            raise SystemExit(f"{p}: {exc.args[0]}") from None
        if new != text:
            p.write_text(new)
            changed.append(p)
    return changed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="only list the figures that differ from their source")
    args = ap.parse_args(argv)
    if args.check:
        problems = check()
        print("\n".join(problems) if problems else "every marked figure is its source's")
        return 1 if problems else 0
    for p in update():
        print(f"updated {p.relative_to(REPO)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
