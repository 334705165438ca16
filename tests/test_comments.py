"""Comments and docs say why, not which tracker issue asked for it: no "issue N" in the code or the docs.

The reason belongs in the text itself; an issue number sends the reader elsewhere and goes stale.
"""
from __future__ import annotations

import re
from pathlib import Path

from test_imports import ROOT

ISSUE = re.compile(r"[Ii]ssue [0-9]+")
PY_ROOTS = ("src", "lab", "tests", "benchmarks", "examples")


def checked_files(root: Path = ROOT) -> list[Path]:
    files = [p for sub in PY_ROOTS for p in sorted((root / sub).rglob("*.py"))
             if not {"build", "install", ".venv", "__pycache__"} & set(p.relative_to(root).parts)]
    return files + sorted((root / "docs").glob("*.md")) + [root / "README.md"]


def issue_numbers(root: Path = ROOT) -> list[str]:
    """'file:line: text' for each line citing an issue number."""
    out = []
    for path in checked_files(root):
        rel = path.relative_to(root).as_posix()
        for n, line in enumerate(path.read_text().splitlines(), start=1):
            if ISSUE.search(line):
                out.append(f"{rel}:{n}: {line.strip()}")
    return out


def test_no_issue_numbers_in_code_or_docs():
    bad = issue_numbers()
    assert bad == [], "say the reason instead of the issue number:\n" + "\n".join(bad)


def test_the_check_finds_one(tmp_path):
    issue = "Issue"  # split, so that this file does not cite one itself
    (tmp_path / "docs").mkdir()
    (tmp_path / "tests").mkdir()
    (tmp_path / "README.md").write_text("fine\n")
    (tmp_path / "docs" / "a.md").write_text(f"ok\nsince {issue} 7 it is\n")
    (tmp_path / "tests" / "t.py").write_text(f"x = 1  # {issue}s 3, an {issue.lower()} 12\n")
    assert issue_numbers(tmp_path) == [f"tests/t.py:1: x = 1  # {issue}s 3, an {issue.lower()} 12",
                                       f"docs/a.md:2: since {issue} 7 it is"]
