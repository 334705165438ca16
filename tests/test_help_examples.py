"""Every example that the --help of every console script of the project shows runs.

The console scripts come from the packages' own metadata (src/*/setup.cfg, lab/pyproject.toml), the
examples from each script's --help output itself (its `examples:` section, rig_bus.runner.examples_text),
so what a person reads is what runs here. A node's example: the node started with the example's
arguments comes up (its parameters declared and validated, its DDS participant up) and ends cleanly on
SIGINT. hogan-rig's: each in turn, against a running lockstep graph, exits 0.
"""
from __future__ import annotations

import configparser
import re
import shlex
import signal
import subprocess
import time
import tomllib
from pathlib import Path

import pytest
from helpers import REPO, VENV_BIN

pytestmark = pytest.mark.graph

HEADING = "examples:"
UP_MARKER = "DDS participant listening on"  # rig_bus.netcheck's line, logged once the node is built
INLINE_EXAMPLE = re.compile(r"-p\s+[a-z][\w.]*:=")  # `-p name:=value` (the usage line's NAME:=VALUE is no example)


def console_scripts() -> dict[str, str]:
    """Every console script of the project: name -> 'module:function'."""
    out: dict[str, str] = {}
    for cfg in sorted(REPO.glob("src/*/setup.cfg")):
        cp = configparser.ConfigParser()
        cp.read(cfg)
        if cp.has_option("options.entry_points", "console_scripts"):
            for line in cp.get("options.entry_points", "console_scripts").strip().splitlines():
                name, target = (x.strip() for x in line.split("=", 1))
                out[name] = target
    out.update(tomllib.loads((REPO / "lab" / "pyproject.toml").read_text())["project"]["scripts"])
    return out


NODE_SCRIPTS = {n for n, t in console_scripts().items() if t.endswith(".node:main")}


def help_output(script: str, env: dict) -> str:
    r = subprocess.run([str(VENV_BIN / script), "--help"], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, f"{script} --help: exit {r.returncode}\n{r.stderr[-2000:]}"
    return r.stdout


def split_examples(script: str, text: str) -> tuple[list[list[str]], str]:
    """(the examples' argument lists after the script's name, the help text outside the section)."""
    lines = text.splitlines()
    if HEADING not in lines:
        return [], text
    i = lines.index(HEADING)
    j = i + 1
    examples = []
    while j < len(lines) and lines[j].startswith("  ") and lines[j].strip():
        argv = shlex.split(lines[j])
        assert argv[0] == script, f"{script} --help: example {lines[j]!r} runs another program"
        examples.append(argv[1:])
        j += 1
    assert examples, f"{script} --help: an empty {HEADING!r} section"
    return examples, "\n".join(lines[:i] + lines[j:])


def test_the_console_scripts_are_found():
    scripts = console_scripts()
    assert {"rig_sim", "trajectory_virtual", "impedance_controller", "hogan-rig", "hogan-run"} <= set(scripts)
    assert NODE_SCRIPTS == {"rig_sim", "trajectory_virtual", "impedance_controller"}
    for name in scripts:
        assert (VENV_BIN / name).is_file(), f"{name} is not installed in the venv: ./scripts/setup.sh"


def run_node_example(script: str, args: list[str], env: dict, log: Path, timeout_s: float = 30.0) -> None:
    """The node comes up with `args` and ends cleanly on SIGINT; AssertionError (with its log) if not."""
    with open(log, "w") as fh:
        p = subprocess.Popen([str(VENV_BIN / script), *args], stdout=fh, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, env=env, start_new_session=True)
    try:
        end = time.monotonic() + timeout_s
        while UP_MARKER not in log.read_text() and p.poll() is None:
            assert time.monotonic() < end, f"{script} {shlex.join(args)}: not up within {timeout_s:g} s"
            time.sleep(0.05)  # polling the node's own log for its line
        text = log.read_text()
        assert p.poll() is None and UP_MARKER in text, \
            f"{script} {shlex.join(args)}: exited {p.returncode} before coming up:\n{text[-2000:]}"
        p.send_signal(signal.SIGINT)
        rc = p.wait(20)
        text = log.read_text()
        assert rc == 0, f"{script} {shlex.join(args)}: exit {rc} on SIGINT:\n{text[-2000:]}"
        assert "bad parameters" not in text and "Traceback" not in text, text[-2000:]
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(5)


def run_rig_examples(examples: list[list[str]], env: dict, tmp_path: Path) -> None:
    """hogan-rig's examples in order, against a lockstep graph whose rig waits for its start."""
    b = VENV_BIN
    argv = {"rig_sim": [str(b / "rig_sim"), "--ros-args", "-p", "duration_s:=0.5"],
            "trajectory_virtual": [str(b / "trajectory_virtual"), "--ros-args", "-p", "use_sim_time:=true"],
            "impedance_controller": [str(b / "impedance_controller")]}
    procs = {}
    try:
        for n, a in argv.items():
            with open(tmp_path / f"{n}.log", "w") as fh:
                procs[n] = subprocess.Popen(a, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                            env=env, start_new_session=True)
        for args in examples:  # each waits for what it needs itself (services, stats)
            r = subprocess.run([str(b / "hogan-rig"), *args], env=env, capture_output=True, text=True, timeout=120)
            assert r.returncode == 0, f"hogan-rig {shlex.join(args)}: exit {r.returncode}\n{r.stdout}{r.stderr}"
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs.values():
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)


@pytest.mark.parametrize("script", sorted(console_scripts()))
def test_every_help_example_runs(script, child_env, tmp_path):
    examples, rest = split_examples(script, help_output(script, child_env))
    inline = INLINE_EXAMPLE.findall(rest)
    assert not inline, f"{script} --help shows examples outside its {HEADING!r} section (untested): {inline}"
    if not examples:
        return
    if script in NODE_SCRIPTS:
        for i, args in enumerate(examples):
            run_node_example(script, args, child_env, tmp_path / f"example_{i}.log")
    elif script == "hogan-rig":
        run_rig_examples(examples, child_env, tmp_path)
    else:
        pytest.fail(f"{script} --help shows examples and this test has no way to run them yet: add one")


def test_a_wrong_node_example_fails(child_env, tmp_path):
    """The check above catches an example naming a parameter the node does not have, and a refused value."""
    with pytest.raises(AssertionError, match="unknown parameter"):
        run_node_example("impedance_controller", ["--ros-args", "-p", "k_diag:=[100.0,100.0]"], child_env,
                         tmp_path / "bad.log")
    with pytest.raises(AssertionError, match="bad parameters"):
        run_node_example("impedance_controller", ["--ros-args", "-p", "K:=[-1.0,0.0,0.0,1.0]"], child_env,
                         tmp_path / "bad2.log")
