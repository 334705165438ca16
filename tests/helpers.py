"""Helpers shared by the tests (import as `from helpers import ...`: pytest puts tests/ on sys.path)."""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterable

REPO = Path(__file__).resolve().parents[1]  # the repository's root
VENV_BIN = Path(sys.executable).parent  # the venv's bin/: the nodes' and tools' console scripts


def executor_env(env: dict[str, str], executor: str) -> dict[str, str]:
    """A child environment whose node processes run on the given executor path (rig_bus.fastpath:
    "waiter", the default, or "rclpy", the stock executor)."""
    from rig_bus.fastpath import EXECUTOR_ENV

    return {**env, EXECUTOR_ENV: executor}


def _rig_period() -> tuple[int, float]:
    from rig_sim.config import RigConfig

    cfg = RigConfig.default()
    return cfg.cycle_ns, cfg.timing.cycle_s


# The sample period T of the rig's default configuration (rig_sim.yaml timing.cycle_s), ns and s:
# the spacing of the stamps the tests send and expect.
T_NS, T_S = _rig_period()


def start_node(name: str, argv: list[str], log_dir: Path, env: dict[str, str]) -> Any:
    """A started NodeProcess (the orchestrator's): `argv` in a session of its own, stdin closed, its
    output in log_dir/<name>.log."""
    from hogan_lab.running.process import NodeProcess

    p = NodeProcess(name, list(argv), Path(log_dir) / f"{name}.log", env)
    p.start()
    return p


def wait_for_log(log: Path, text: str, timeout_s: float = 30.0, proc: Any = None) -> str:
    """Wait until the log file `log` holds `text`; its content then. AssertionError with the log's tail
    on timeout, or at once if `proc` (a Popen or a NodeProcess) exits first."""
    end = time.monotonic() + timeout_s
    while True:
        content = Path(log).read_text(errors="replace") if Path(log).exists() else ""
        if text in content:
            return content
        popen = getattr(proc, "proc", proc)
        if popen is not None and popen.poll() is not None:
            raise AssertionError(f"exited ({popen.returncode}) before logging {text!r}:\n{content[-3000:]}")
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {text!r} in {log}:\n{content[-3000:]}")
        time.sleep(0.05)  # polling a file that a child writes: nothing here waits on the ROS graph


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


def final_stats(msgs: Iterable[tuple[int, Any]]) -> dict:
    """A node's final counters: the last of its stats messages (log_time, std_msgs/String with JSON) in the
    order the recorder received them (a bag's order; one writer, reliable: the order published).

    Not the one with the latest log_time: in lockstep log_time is the recorder's simulated time, which stops
    at the last /clock, so a periodic stats message sent during the last cycle shares it with the final
    ones, and max() returns the first of those (a count one short under load)."""
    last = None
    for last in msgs:
        pass
    assert last is not None, "no stats message"
    return json.loads(last[1].data)


def interrupt_after(n: int) -> tuple[list, "object"]:
    """(seen, on_result) for run_sweep: on_result records each row's key and raises
    KeyboardInterrupt at the n-th, as a Ctrl-C mid-sweep would."""
    seen: list = []

    def on_result(row: dict) -> None:
        seen.append(row["key"])
        if len(seen) == n:
            raise KeyboardInterrupt

    return seen, on_result


def sweep_order_cells(duration_s: float) -> list:
    """Four sweep cells in an order no runner makes by itself (neither the grid's nor the table's), the
    second twice: for check_sweep_order."""
    from hogan_lab.stability.cells import grid

    g = grid(tasks=("circle", "probe"), ff=(True,), k=(65.67, 1000.0), b=(3.0,), ratio=(1.0,), duration_s=duration_s)
    return [g[3], g[1], g[0], g[2], g[1]]


SWEEP_ROW_CELL_FIELDS = ("law", "task", "force_feedback", "env_k_npm", "k_npm", "b_nspm", "m_ratio")


def check_sweep_order(run: Callable[[list, Path], list], cells: list, cache: Path) -> list[dict]:
    """run(cells, cache) -> rows, checked to come back in the order of `cells`, one row per cell.

    The last cell is cached first (run alone): a runner that returned its rows as they came (the
    cached one first, then in arrival order) is caught whatever the timing, and one that returned a
    row per distinct cell by the duplicate `cells` must hold. Returns the rows.
    """
    from hogan_lab.stability.cells import cell_key

    keys = [cell_key(c) for c in cells]
    assert len(set(keys)) < len(keys), "cells: hold no duplicate"
    assert keys.index(keys[-1]) > 0, "cells: the last one (cached first) must not also be the first"
    run([cells[-1]], cache)
    rows = run(cells, cache)
    assert [r["key"] for r in rows] == keys, "rows not in the cells' order"
    for c, r in zip(cells, rows):
        assert tuple(r[f] for f in SWEEP_ROW_CELL_FIELDS) == tuple(getattr(c, f) for f in SWEEP_ROW_CELL_FIELDS), \
            (c, {f: r[f] for f in SWEEP_ROW_CELL_FIELDS})
    return rows


def without_wall(row: dict) -> dict:
    """A sweep row less wall_s, its only field that is not a result."""
    return {k: v for k, v in row.items() if k != "wall_s"}


def by_hand_args(mode: str, bag_dir: Path, duration_s: float) -> dict[str, list[str]]:
    """The README's by-hand recipe (recorded, any start order) for `mode` ('lockstep' | 'realtime'): each
    process's arguments after its console script (a node's after --ros-args; the recorder's as given)."""
    lockstep = mode == "lockstep"
    sim = ["-p", "use_sim_time:=true"] if lockstep else []
    return {
        "recorder": ["--all", *(["--use-sim-time"] if lockstep else []), "-o", str(bag_dir)],
        "trajectory_virtual": list(sim),
        "impedance_controller": sim if lockstep else ["-p", "mode:=realtime"],
        "rig_sim": [*([] if lockstep else ["-p", "mode:=realtime"]), "-p", "autostart:=true",
                    "-p", f"duration_s:={duration_s}", "-p", "start.wait_for_readers:=trajectory_virtual",
                    "-p", "start.wait_for_recorders:=hogan_recorder"],
    }


def start_by_hand(name: str, args: list[str], log_dir: Path, env: dict[str, str]) -> Any:
    """One process of the by-hand recipe started as a person would: the console script and its arguments."""
    argv = [str(VENV_BIN / "hogan-record"), *args] if name == "recorder" else \
        [str(VENV_BIN / name), "--ros-args", *args]
    return start_node(name, argv, log_dir, env)
