"""The interface study: eq. 23's stable region over K x B at M / m_n = 2, with and without force feedback,
on the paper's circle task, asked of the interface itself (docs/interface.md).

    hogan-interface-study -j 2                      # every map, into docs/figures/interface/
    python -m hogan_lab.stability.interface_study   # the same

The maps: the period T in PERIODS_S at 12 bits (the D/A delay one cycle, as on the LSI-11); the converters'
bits (interface.bits: pots, joystick A/D and D/A together) in BITS at 9 ms and at 1 ms; and the delay
alone, 9 ms of it at 1 ms sampling. Each cell is a sweep cell (stability.cells) with the three interface
knobs as its axes, so it is cached like any other (its key: the rig, the controller, the task, the
criterion's version): a second run reads every cell from the cache, and after a change of the criterion
(its version) or of a node's defaults only what changed runs again. The sampled-data prediction at each
cell's T and delay (stability.sampled; it leaves out quantisation, Coulomb friction and saturation) is
computed afresh on every run, so a change of the model alone runs no cell.

Outputs under --out: sweep.csv and summary.json (every cell, the sweep's own table), map_<name>.png, and
the markdown tables docs/interface.md quotes (benchmarks/figures.py, `include:interface/<file>`):
largest_k_period.md, largest_k_bits.md, largest_k_delay.md, cost.md, agreement.md and disagreements.md.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from impedance_controller.laws import DEFAULT_LAW

from hogan_lab.base.nodeparams import default_params
from hogan_lab.stability import axes as axes_mod
from hogan_lab.stability.cells import DURATION_S, Cell, cell_prediction
from hogan_lab.stability.inprocess import configs
from hogan_lab.stability.outputs import _map_figure, row_setting, summary, table_csv
from hogan_lab.stability.runner import run_sweep

REPO_ROOT = Path(__file__).resolve().parents[3]
DEFAULT_OUT = REPO_ROOT / "docs" / "figures" / "interface"

TASK = "circle"          # the paper's task
M_RATIO = 2.0            # M / m_n: the paper's M = 0.8 kg is 1.96 m_n
# K: from a soft target to one of 0.6 times the joystick spring, about x3 apart, the paper's 65.67 among
# them; the free-motion boundary (B >= about c K T) runs from K = 20-65 at B = 0, T = 9 ms to beyond
# 6000 at B >= 10, T = 1 ms, so each map's boundary falls between two of these values.
K_NPM = (20.0, 65.67, 200.0, 600.0, 2000.0, 6000.0)
B_NSPM = (0.0, 1.0, 3.0, 10.0, 30.0, 100.0)  # the default stability grid's B
PERIODS_S = (0.001, 0.002, 0.0045, 0.009, 0.018)
BITS = (8, 10, 12, 16)
LSI11_PERIOD_S, LSI11_BITS = 0.009, 12
FAST_PERIOD_S, FAST_BITS = 0.001, 16
DELAYS_AT_FAST_S = (0.009,)  # the LSI-11's delay at 1 ms sampling: delay without the coarse sampling


@dataclass(frozen=True)
class Map:
    """One map of the study: the interface it runs at."""

    period_s: float
    delay_s: float
    bits: int

    @property
    def name(self) -> str:
        return f"T{self.period_s * 1e3:g}ms_d{self.delay_s * 1e3:g}ms_{self.bits}bit"

    @property
    def setting(self) -> axes_mod.Setting:
        return (("interface.period_s", self.period_s), ("interface.delay_s", self.delay_s),
                ("interface.bits", self.bits))

    @property
    def title(self) -> str:
        return f"T = {self.period_s * 1e3:g} ms, delay {self.delay_s * 1e3:g} ms, {self.bits} bits"


def one_cycle(period_s: float, bits: int) -> Map:
    """A map at period T with the LSI-11's one-cycle delay."""
    return Map(period_s, period_s, bits)


# The study's groups of maps (a map in several groups is run once): name -> maps, in table order.
GROUPS: dict[str, tuple[Map, ...]] = {
    "period": tuple(one_cycle(T, LSI11_BITS) for T in PERIODS_S),
    "bits_9ms": tuple(one_cycle(LSI11_PERIOD_S, b) for b in BITS),
    "bits_1ms": tuple(one_cycle(FAST_PERIOD_S, b) for b in BITS),
    "delay": (one_cycle(FAST_PERIOD_S, LSI11_BITS), *(Map(FAST_PERIOD_S, d, LSI11_BITS) for d in DELAYS_AT_FAST_S),
              one_cycle(LSI11_PERIOD_S, LSI11_BITS)),
}


def study_maps(names: Sequence[str] | None = None) -> list[Map]:
    """Every map of GROUPS once, in their order; `names`: only those (ValueError naming an unknown one)."""
    maps: list[Map] = []
    for group in GROUPS.values():
        maps += [m for m in group if m not in maps]
    if names is None:
        return maps
    known = {m.name: m for m in maps}
    bad = [n for n in names if n not in known]
    if bad:
        raise ValueError(f"--maps: no map {bad[0]!r}; the study's maps are {', '.join(known)}")
    return [known[n] for n in dict.fromkeys(names)]


def study_cells(maps: Sequence[Map], k: Sequence[float] = K_NPM, b: Sequence[float] = B_NSPM,
                duration_s: float = DURATION_S) -> list[Cell]:
    """The cells of the maps: force feedback on and off, every B and K, at M / m_n = 2 on the circle; each
    map's interface checked by the nodes' specs first (ValueError in their words)."""
    cells = []
    for m in maps:
        axes_mod.check_axes([(n, (v,)) for n, v in m.setting])
        cells += [Cell(TASK, ff, kv, bv, M_RATIO, duration_s, axes=m.setting)
                  for ff in (True, False) for bv in b for kv in k]
    return cells


def with_prediction(cell: Cell, row: dict[str, Any]) -> dict[str, Any]:
    """A cached row with the sampled-data prediction of the model as it is now (milliseconds a cell): a
    change of the model alone then needs no cell run again; the bench's label is the cache's."""
    if row.get("label") == "error":
        return row
    pred, rf, rc = cell_prediction(cell)
    return {**row, "predicted": pred, "agree": None if pred is None else pred == row["label"],
            "rho_free": rf, "rho_contact": rc}


def map_rows(rows: Sequence[dict[str, Any]], m: Map) -> list[dict[str, Any]]:
    names = [n for n, _ in m.setting]
    return [r for r in rows if row_setting(r, names) == m.setting]


# ---- the tables --------------------------------------------------------------------------------
def largest_stable_k(rows: Sequence[dict[str, Any]], ff: bool, b: float, column: str) -> float | None:
    """The largest K of the grid below which every K (itself included) is labelled stable in `column`
    ('label': the bench; 'predicted': the analysis), at force feedback ff and damping b; None if the
    smallest K is not stable."""
    best = None
    for r in sorted((r for r in rows if r["force_feedback"] == ff and r["b_nspm"] == b), key=lambda r: r["k_npm"]):
        if r.get(column) != "stable":
            break
        best = r["k_npm"]
    return best


def _k_text(k: float | None, k_max: float) -> str:
    if k is None:
        return "none"
    return f"≥ {k:g}" if k == k_max else f"{k:g}"


def largest_k_table(rows: Sequence[dict[str, Any]], maps: Sequence[Map], vary: str) -> str:
    """Markdown: a row per map and force feedback, a column per B; each entry 'bench (analysis)', the largest
    stable K of largest_stable_k, N/m. vary: the map's field the rows are named by ('period', 'bits',
    'delay')."""
    bs = sorted({r["b_nspm"] for r in rows})
    k_max = max(r["k_npm"] for r in rows)
    head = {"period": "T", "bits": "bits", "delay": "interface"}[vary]
    lines = [f"| {head} | force feedback | " + " | ".join(f"B = {b:g}" for b in bs) + " |",
             "|---|---|" + "---|" * len(bs)]
    for ff in (True, False):
        for m in maps:
            rs = map_rows(rows, m)
            if not rs:
                continue
            name = {"period": f"{m.period_s * 1e3:g} ms", "bits": f"{m.bits} ({m.period_s * 1e3:g} ms)",
                    "delay": m.title}[vary]
            cells = [f"{_k_text(largest_stable_k(rs, ff, b, 'label'), k_max)} "
                     f"({_k_text(largest_stable_k(rs, ff, b, 'predicted'), k_max)})" for b in bs]
            lines.append(f"| {name} | {'on' if ff else 'off'} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def cost_table(rows: Sequence[dict[str, Any]]) -> str:
    """Markdown: at each B, the largest stable K on the bench at the LSI-11's interface (9 ms, 12 bits) and at
    1 kHz with 16 bits, with force feedback on and off, and their ratio."""
    slow = map_rows(rows, one_cycle(LSI11_PERIOD_S, LSI11_BITS))
    fast = map_rows(rows, one_cycle(FAST_PERIOD_S, FAST_BITS))
    if not slow or not fast:
        return "(the study has not run both the 9 ms, 12-bit and the 1 ms, 16-bit maps)\n"
    bs = sorted({r["b_nspm"] for r in slow})
    k_max = max(r["k_npm"] for r in rows)
    lines = ["| B, N s/m | force feedback | 9 ms, 12 bits (the LSI-11) | 1 ms, 16 bits | ratio |",
             "|---|---|---|---|---|"]
    for ff in (True, False):
        for b in bs:
            ks, kf = largest_stable_k(slow, ff, b, "label"), largest_stable_k(fast, ff, b, "label")
            if ks is None or kf is None:
                ratio = "-"
            else:
                ratio = ("≥ " if kf == k_max else "") + f"{kf / ks:.3g}×"
            lines.append(f"| {b:g} | {'on' if ff else 'off'} | {_k_text(ks, k_max)} | {_k_text(kf, k_max)} | {ratio} |")
    n_slow = sum(r["label"] == "stable" for r in slow)
    n_fast = sum(r["label"] == "stable" for r in fast)
    lines += ["", f"Stable cells: {n_slow} of {len(slow)} at 9 ms, 12 bits; {n_fast} of {len(fast)} at 1 ms, 16 bits."]
    return "\n".join(lines) + "\n"


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{v * 100:.1f} %"


def agreement_table(rows: Sequence[dict[str, Any]], maps: Sequence[Map]) -> str:
    """Markdown: per map, the bench's labels, the analysis' labels and their agreement (stable or not, and
    the three labels)."""
    lines = ["| map | cells | bench: stable / chattering / divergent | analysis: stable / chattering / divergent "
             "| agree, stable or not | agree, 3 labels |", "|---|---|---|---|---|---|"]
    everything: list[dict[str, Any]] = []
    for m in maps:
        rs = map_rows(rows, m)
        if not rs:
            continue
        everything += rs
        lines.append(_agreement_line(m.title, rs))
    lines.append(_agreement_line("**all maps**", everything))
    return "\n".join(lines) + "\n"


def _agreement_line(name: str, rs: Sequence[dict[str, Any]]) -> str:
    s = summary(rs)["all"]
    counts = " / ".join(str(sum(r["label"] == lb for r in rs)) for lb in ("stable", "chattering", "divergent"))
    pred = " / ".join(str(sum(r.get("predicted") == lb for r in rs)) for lb in ("stable", "chattering", "divergent"))
    err = sum(r["label"] == "error" for r in rs)
    return (f"| {name} | {len(rs)}{f' ({err} error)' if err else ''} | {counts} | {pred} "
            f"| {_pct(s['agree_stable_or_not'])} | {_pct(s['agree_3way'])} |")


_SHORT = {"stable": "s", "chattering": "c", "divergent": "d"}


def disagreement_table(rows: Sequence[dict[str, Any]], maps: Sequence[Map]) -> str:
    """Markdown: per map, the cells where the analysis and the bench disagree, by kind ('analysis d, bench s':
    predicted divergent, labelled stable) and by B (the boundary they sit on)."""
    kinds = sorted({(r["predicted"], r["label"]) for r in rows if r.get("predicted") and r["predicted"] != r["label"]},
                   key=lambda pl: (list(_SHORT).index(pl[0]), list(_SHORT).index(pl[1]) if pl[1] in _SHORT else 3))
    lines = ["| map | " + " | ".join(f"analysis {_SHORT[p]}, bench {_SHORT.get(lb, lb)}" for p, lb in kinds)
             + " | at B (N s/m) |", "|---|" + "---|" * len(kinds) + "---|"]
    for m in maps:
        rs = map_rows(rows, m)
        if not rs:
            continue
        off = [r for r in rs if r.get("predicted") and r["predicted"] != r["label"]]
        by_b = {b: sum(r["b_nspm"] == b for r in off) for b in sorted({r["b_nspm"] for r in off})}
        counts = [str(sum((r["predicted"], r["label"]) == pl for r in off)) for pl in kinds]
        lines.append(f"| {m.title} | " + " | ".join(counts) + " | "
                     + (", ".join(f"{b:g}: {n}" for b, n in by_b.items()) or "-") + " |")
    lines += ["", "s stable, c chattering, d divergent."]
    return "\n".join(lines) + "\n"


def write_study(rows: Sequence[dict[str, Any]], maps: Sequence[Map], out_dir: str | Path,
                figures: bool = True) -> dict[str, Path]:
    """The study's outputs under out_dir (see the module's docstring); {name: path}."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"table": out / "sweep.csv", "summary": out / "summary.json"}
    paths["table"].write_text(table_csv(rows))
    paths["summary"].write_text(json.dumps(summary(rows), indent=2))
    texts = {"largest_k_period": largest_k_table(rows, [m for m in GROUPS["period"] if m in maps], "period"),
             "largest_k_bits": largest_k_table(rows, [m for m in (*GROUPS["bits_9ms"], *GROUPS["bits_1ms"])
                                                      if m in maps], "bits"),
             "largest_k_delay": largest_k_table(rows, [m for m in GROUPS["delay"] if m in maps], "delay"),
             "cost": cost_table(rows),
             "agreement": agreement_table(rows, maps),
             "disagreements": disagreement_table(rows, maps)}
    for name, text in texts.items():
        paths[name] = out / f"{name}.md"
        paths[name].write_text(text)
    if figures:
        paths.update(_write_maps(rows, maps, out))
    return paths


def _write_maps(rows: Sequence[dict[str, Any]], maps: Sequence[Map], out: Path) -> dict[str, Path]:
    import matplotlib  # heavy, and only the maps need it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt


    rig0 = default_params("rig_sim")
    _, ctrl0, _ = configs()
    paths = {}
    for m in maps:
        rs = map_rows(rows, m)
        if not rs:
            continue
        fig = _map_figure(rs, DEFAULT_LAW, m.setting, 0.0, TASK, rig0, ctrl0, 60)
        p = out / f"map_{m.name}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths[p.stem] = p
    return paths


# ---- the command -------------------------------------------------------------------------------
def _floats(s: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in s.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {s!r}") from None
    if not vals or not all(math.isfinite(v) and v >= 0 for v in vals):
        raise argparse.ArgumentTypeError(f"expected finite numbers >= 0, got {s!r}")
    return vals


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hogan-interface-study", description=__doc__.split("\n\n")[0])
    ap.add_argument("-j", "--jobs", type=int, default=2, help="worker processes of the local pool (default 2)")
    ap.add_argument("--cache", default=str(REPO_ROOT / "results" / "sweep_cache"),
                    help="the sweep's per-cell cache folder (shared with hogan-sweep)")
    ap.add_argument("-o", "--out", default=str(DEFAULT_OUT), help="folder for the table, the maps and the md tables")
    ap.add_argument("--maps", default=None, metavar="NAME,...",
                    help="only these maps (names as map_<NAME>.png, e.g. T9ms_d9ms_12bit); default: all")
    ap.add_argument("--k", type=_floats, default=K_NPM, help="K values, N/m (default: the study's)")
    ap.add_argument("--b", type=_floats, default=B_NSPM, help="B values, N s/m (default: the study's)")
    ap.add_argument("--duration", type=float, default=DURATION_S, help="simulated run length per cell, s")
    ap.add_argument("--no-figures", action="store_true", help="tables only")
    ap.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    return ap


def main(argv: list[str] | None = None) -> int:
    a = _parser().parse_args(argv)
    try:
        maps = study_maps([n.strip() for n in a.maps.split(",") if n.strip()] if a.maps is not None else None)
        cells = study_cells(maps, a.k, a.b, a.duration)
    except ValueError as exc:
        print(f"hogan-interface-study: {exc}", file=sys.stderr)
        return 2
    t0 = time.monotonic()
    try:
        rows = [with_prediction(c, r) for c, r in zip(cells, run_sweep(cells, a.cache, a.jobs, progress=not a.quiet))]
    except KeyboardInterrupt:
        print("\nhogan-interface-study: interrupted; finished cells are cached, run again to resume", file=sys.stderr)
        return 130
    except ValueError as exc:
        print(f"hogan-interface-study: {exc}", file=sys.stderr)
        return 2
    paths = write_study(rows, maps, a.out, figures=not a.no_figures)
    print(f"{len(rows)} cells, {len(maps)} maps in {time.monotonic() - t0:.1f} s wall")
    print(paths["agreement"].read_text(), end="")
    for name, p in paths.items():
        print(f"{name}: {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
