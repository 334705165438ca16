"""The measured figures the README and docs/ quote are their sources' (benchmarks/figures.py), and the
checker that says so catches a figure edited by hand."""
from __future__ import annotations

import copy
import json
import re
import sys

import pytest

from helpers import REPO

sys.path.insert(0, str(REPO / "benchmarks"))

import figures  # noqa: E402

README_MAX_LINES = 160  # a front page; the manual lives in docs/


@pytest.fixture(scope="module")
def src() -> figures.Sources:
    return figures.Sources.load()


def test_every_marked_figure_is_its_sources(src):
    problems = figures.check(src=src)
    assert problems == [], "stale figures (run .venv/bin/python benchmarks/figures.py):\n" + "\n".join(problems)


def test_the_docs_quote_figures_at_all():
    """The check above is empty-handed if no page has markers: the README's table and speeds are marked."""
    text = (REPO / "README.md").read_text()
    keys = {m["key"] for m in figures.MARKER.finditer(text)}
    assert {"paper_table", "rig_core_x", "composed_x", "run_sh_s", "rt111_missed", "law_us"} <= keys, keys


def test_a_figure_edited_by_hand_is_caught(tmp_path, src):
    doc = tmp_path / "page.md"
    doc.write_text("core <!-- fig:rig_core_x --><!-- /fig -->, run <!-- fig:run_sh_s --><!-- /fig -->\n\n"
                   "<!-- fig:paper_table --><!-- /fig -->\n")
    assert figures.update([doc], src) == [doc]
    assert figures.check([doc], src) == [], "a freshly rendered page must pass"
    rendered = doc.read_text()
    core = figures.value("rig_core_x", src)
    assert f"<!-- fig:rig_core_x -->{core}<!-- /fig -->" in rendered
    doc.write_text(rendered.replace(core, "99.9×"))
    (problem,) = figures.check([doc], src)
    assert str(doc) in problem and "'rig_core_x'" in problem and "'99.9×'" in problem and repr(core) in problem
    # one digit of the multi-line metrics table, edited by hand
    rms = src.paper["RMS force error [N]"]["with_force_feedback"]
    doc.write_text(rendered.replace(f"| {rms} N |", "| 0.100 N |"))
    (problem,) = figures.check([doc], src)
    assert "'paper_table'" in problem and ":3:" in problem, problem


def test_an_unknown_key_and_an_unclosed_marker_are_caught(tmp_path, src):
    doc = tmp_path / "page.md"
    doc.write_text("a <!-- fig:no_such_figure -->1.0<!-- /fig -->\n\nb <!-- fig:law_us -->6.2 µs\n")
    problems = figures.check([doc], src)
    assert any("'no_such_figure'" in p and "unknown" in p for p in problems), problems
    assert any(":3:" in p and "without its closing" in p for p in problems), problems


def test_figures_follow_their_source_not_the_text(src):
    """A changed source makes the committed pages stale: the values come from the JSON and metrics.md."""
    bench = copy.deepcopy(src.bench)
    bench["sections"]["rig"]["figures"]["core_1x"]["median"] = 70.04
    paper = copy.deepcopy(src.paper)
    paper["extra impacts after first"]["without_force_feedback"] = "5"
    changed = figures.Sources(bench, paper, src.pins)
    problems = figures.check([REPO / "README.md"], changed)
    assert any("'rig_core_x'" in p and "'70×'" in p for p in problems), problems
    assert any("'noff_extra_impacts'" in p and "'5'" in p for p in problems), problems
    assert any("'paper_table'" in p for p in problems), problems


def test_paper_metrics_parsed_by_column(tmp_path):
    md = tmp_path / "metrics.md"
    md.write_text("```\nmetric      ideal  with_ff\n----------  -----  -------\nstable        yes      yes\n"
                  "peak [N]    3.283    3.462\n```\n")
    assert figures.load_paper(md) == {"stable": {"ideal": "yes", "with_ff": "yes"},
                                      "peak [N]": {"ideal": "3.283", "with_ff": "3.462"}}
    (tmp_path / "bad.md").write_text("metric  ideal\nno rule here\n")
    with pytest.raises(ValueError, match="rule"):
        figures.load_paper(tmp_path / "bad.md")
    (tmp_path / "short.md").write_text("metric  ideal  with_ff\n------  -----  -------\nstable  yes\n")
    with pytest.raises(ValueError, match="2 cells, not 3"):
        figures.load_paper(tmp_path / "short.md")


def test_pins_are_requirements_txt(tmp_path, src):
    req = tmp_path / "requirements.txt"
    req.write_text("# c\nros-jazzy-rclpy[fastrtps]==7.1.6\nnumpy==2.4.6  # x\nloose>=1\n")
    assert figures.load_pins(req) == {"ros-jazzy-rclpy": "7.1.6", "numpy": "2.4.6"}
    assert figures.value("pin:numpy", src) == src.pins["numpy"]
    with pytest.raises(KeyError, match="not pinned"):
        figures.value("pin:no-such-package", src)


def test_benchmarks_md_is_the_json_rendered():
    """docs/benchmarks.md is run_all.py's rendering of benchmarks.json (hand sections kept): never hand-edited."""
    import run_all

    md = REPO / "docs" / "benchmarks.md"
    report = json.loads((REPO / "benchmarks" / "results" / "benchmarks.json").read_text(), parse_constant=float)
    want = figures.render(run_all.render_report(report, md.read_text()), figures.Sources.load())
    assert md.read_text() == want, "run .venv/bin/python benchmarks/run_all.py --render"


# figure-looking text a page must not state outside markers: speed factors, costs, rates, counts, shares
UNMARKED = re.compile(r"\d+(?:\.\d+)?\s?(?:×|x real time|µs|us\b|cells/s|%)|\b\d+ of \d+\b|\b\d+ tests\b")


def unmarked_figures(text: str) -> list[str]:
    """What UNMARKED finds in `text` outside figure markers and code blocks."""
    text = figures.MARKER.sub("", text)
    text = re.sub(r"```.*?```", "", text, flags=re.S)
    return [m.group(0) for m in UNMARKED.finditer(text)]


def test_the_unmarked_figure_lint_finds_typed_figures():
    assert unmarked_figures("runs 63.1× faster, 6.2 µs a call, 9 of 6724 missed, about 850 tests, 61 %") == \
        ["63.1×", "6.2 µs", "9 of 6724", "850 tests", "61 %"]
    assert unmarked_figures("runs <!-- fig:rig_core_x -->63.1×<!-- /fig --> faster\n```\n5.2× here\n```\n") == []


@pytest.mark.parametrize("page", ["README.md", "docs/README.md"])
def test_front_pages_type_no_measured_figure(page):
    found = unmarked_figures((REPO / page).read_text())
    assert found == [], f"{page}: figures outside markers (benchmarks/figures.py): {found}"


def test_readme_is_a_front_page():
    n = len((REPO / "README.md").read_text().splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines (at most {README_MAX_LINES}): move detail to docs/"


def test_docs_index_lists_every_page():
    index = (REPO / "docs" / "README.md").read_text()
    linked = set(re.findall(r"\]\(([^)#]+\.md)", index))
    pages = {p.name for p in (REPO / "docs").glob("*.md")} - {"README.md"}
    assert pages - linked == set(), f"docs/README.md does not list {sorted(pages - linked)}"
    assert {p for p in linked if not p.startswith("../")} - pages - {"figures/paper_metrics.md"} == set()
