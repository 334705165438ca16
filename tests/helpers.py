"""Helpers shared by the tests (import as `from helpers import ...`: pytest puts tests/ on sys.path)."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any, Callable

REPO = Path(__file__).resolve().parents[1]  # the repository's root
VENV_BIN = Path(sys.executable).parent  # the venv's bin/: the nodes' and tools' console scripts


def executor_env(env: dict[str, str], executor: str) -> dict[str, str]:
    """A child environment whose node processes run on the given executor path (rig_bus.fastpath:
    "waiter", the default, or "rclpy", the stock executor)."""
    from rig_bus.fastpath import EXECUTOR_ENV

    return {**env, EXECUTOR_ENV: executor}


def spin_until(ex: Any, cond: Callable[[], Any], timeout_s: float = 10.0, what: str | None = None,
               proc: Any = None) -> bool:
    """Spin the executor `ex` until cond() holds or timeout_s (wall s) pass; True if it holds.

    With `what`, a timeout raises AssertionError naming it instead of returning False. With
    `proc` (a NodeProcess), its death while waiting raises, with the tail of its log.
    """
    end = time.monotonic() + timeout_s
    while not cond():
        if proc is not None and not proc.alive():
            raise AssertionError(f"{proc.name} died (exit {proc.returncode}) waiting for {what}:\n{proc.tail(30)}")
        if time.monotonic() > end:
            if what is None:
                return bool(cond())
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        ex.spin_once(timeout_sec=0.01)
    return True


def json_line(log: str, marker: str) -> dict:
    """The JSON a node logs (at exit) on the last line holding `marker`, after the marker."""
    lines = [ln for ln in log.splitlines() if marker in ln]
    assert lines, f"no line with {marker!r} in the log:\n{log[-2000:]}"
    return json.loads(lines[-1][lines[-1].index("{", lines[-1].index(marker)):])


def interrupt_after(n: int) -> tuple[list, "object"]:
    """(seen, on_result) for run_sweep: on_result records each row's key and raises
    KeyboardInterrupt at the n-th, as a Ctrl-C mid-sweep would."""
    seen: list = []

    def on_result(row: dict) -> None:
        seen.append(row["key"])
        if len(seen) == n:
            raise KeyboardInterrupt

    return seen, on_result
