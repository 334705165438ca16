"""The hogan-* commands spell their common options alike: the output path is -o/--out, no progress is
-q/--quiet. The test reads every console script of lab/pyproject.toml's --help: an --out comes with -o
in the same entry, a --quiet with -q, and no command calls its output path --output."""
from __future__ import annotations

import os
import re
import subprocess
import tomllib

import pytest

from helpers import REPO, VENV_BIN

SCRIPTS = sorted(tomllib.loads((REPO / "lab" / "pyproject.toml").read_text())["project"]["scripts"])


def help_text(script: str) -> str:
    r = subprocess.run([str(VENV_BIN / script), "--help"], env=dict(os.environ), capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, f"{script} --help: exit {r.returncode}\n{r.stderr[-2000:]}"
    return r.stdout


def option_problems(text: str) -> list[str]:
    """What in one --help text breaks the rule (the short and long option in one entry: '-o OUT, --out OUT')."""
    problems = []
    for short, long in (("-o", "--out"), ("-q", "--quiet")):
        has_long = re.search(rf"^\s+(?:\S+, )*{long}\b(?!-)", text, re.M)
        paired = re.search(rf"^\s+{short}(?: \S+)?, {long}\b(?!-)", text, re.M)
        if has_long and not paired:
            problems.append(f"{long} without {short}")
    if re.search(r"--output\b", text):
        problems.append("--output (the output path is -o/--out)")
    return problems


@pytest.mark.parametrize("script", SCRIPTS)
def test_common_options_have_one_spelling(script):
    assert option_problems(help_text(script)) == []


def test_the_check_names_each_problem():
    good = "options:\n  -o OUT, --out OUT  folder\n  -q, --quiet        no progress\n  --out-dir D  other\n"
    assert option_problems(good) == []
    bad = "options:\n  --out OUT  folder\n  --quiet    no progress\n  -o OUTPUT, --output OUTPUT  bag\n"
    assert option_problems(bad) == ["--out without -o", "--quiet without -q", "--output (the output path is -o/--out)"]
    assert option_problems("options:\n  -q, --quiet-ish  x\n") == []


def test_every_hogan_script_is_installed():
    assert [s for s in SCRIPTS if not (VENV_BIN / s).exists()] == []
