"""A per-cycle trace of a realtime run, written by each node on request (off by default).

    HOGAN_TRACE_DIR=/tmp/trace rig_sim --ros-args -p mode:=realtime ...   (and the other nodes)

With HOGAN_TRACE_DIR set, each node process records, for every sample it handles, the instants of
its steps on the monotonic clock (one clock for every process of the machine), and at exit writes
`<dir>/<node>.trace.npz`: `rows` (int64, one event a row, the columns of COLUMNS) and `meta` (JSON:
the node, the event codes, the run's t_0 on both clocks when the rig knows it). A script joins the
nodes' files into per-sample latencies and sorts the late ones by cause
(benchmarks/realtime_causes.py). Unset (or empty), `open_trace` gives None and the nodes' cost is one
`is None` test per step.

Per event: the sample's stamp t_k (ns, wall), the monotonic instant (ns), `aux` (an instant the event
refers to, e.g. when DDS received the message, on the monotonic clock; or the D/A instant), and the
recording thread's CPU time and run-queue wait (ns, /proc/thread-self/schedstat: time spent runnable
but not running, the machine's share of a late step). Garbage collections of the process are events
too (start and stop, `aux` = the generation), through gc.callbacks.

Rows go into an array.array of int64 (no Python object per event: a trace of a 60 s run does not
lengthen the collector's scans it measures).
"""
from __future__ import annotations

import array
import atexit
import gc
import json
import os
import time
from pathlib import Path
from typing import Any

TRACE_ENV = "HOGAN_TRACE_DIR"
COLUMNS = ("event", "stamp_ns", "mono_ns", "aux_ns", "cpu_ns", "run_delay_ns")
# event codes (one table for every node; the script reads them from the file's meta)
EVENTS = {
    "gc_start": 1, "gc_stop": 2,
    # rig_sim
    "rig_wake": 10,       # the sampling loop woke for the instant `stamp` (its target is t_0 + k T)
    "rig_pub": 11,        # sample `stamp` out (pots published); aux = its target instant (mono)
    "rig_cmd_rx": 12,     # a torque command for sample `stamp` handed to the rig; aux = DDS reception (mono)
    "rig_da": 13,         # the command for sample `stamp` went to the core; aux = its D/A instant (mono)
    "rig_miss": 14,       # no command for sample `stamp` at the next instant
    "rig_skip": 15,       # the instant `stamp` passed over (overrun)
    "rig_cmd_late": 16,   # a command for sample `stamp` came after the rig had gone on; aux = DDS reception
    # impedance_controller
    "ctl_rx_pots": 20, "ctl_rx_joy": 21, "ctl_rx_x0": 22,  # an input of sample `stamp`; aux = DDS reception
    "ctl_tau": 23,        # the torque answering `stamp` published
    "ctl_skip": 24,       # sample `stamp` given up (no torque)
    # trajectory_virtual
    "trj_rx": 30,         # pots of `stamp` taken; aux = DDS reception
    "trj_pub": 31,        # x0 of `stamp` published
}
INITIAL_ROWS = 1 << 16


class _SchedStat:
    """CPU time and run-queue wait of the thread that records (/proc/thread-self/schedstat), ns.

    Opened at the first read, not when the node is built: /proc/thread-self names the opening thread, and
    a node may be built in one thread and run in another (realtime hogan-composed: the controller and
    trajectory_virtual on an executor thread of their own)."""

    def __init__(self) -> None:
        self._fd: int | None = None

    def read(self) -> tuple[int, int]:
        if self._fd is None:
            try:
                self._fd = os.open("/proc/thread-self/schedstat", os.O_RDONLY)
            except OSError:
                self._fd = -1
        if self._fd < 0:
            return time.thread_time_ns(), 0
        try:
            f = os.pread(self._fd, 128, 0).split()
            return int(f[0]), int(f[1])
        except (OSError, ValueError, IndexError):
            return time.thread_time_ns(), 0


class Trace:
    """One node's trace; `event(name, stamp_ns, aux_ns)` in the node's loop, `save()` at exit (also atexit)."""

    def __init__(self, directory: Path, node: str) -> None:
        self.path = Path(directory) / f"{node}.trace.npz"
        self.node = node
        self.meta: dict[str, Any] = {"node": node, "events": EVENTS, "columns": COLUMNS, "pid": os.getpid()}
        self._rows = array.array("q")
        self._codes = EVENTS
        self._stat = _SchedStat()  # of the thread that records (the node's loop or its executor's thread)
        self._saved = False
        self._gc_gen = 0
        gc.callbacks.append(self._on_gc)
        atexit.register(self.save)

    def event(self, name: str, stamp_ns: int, aux_ns: int = 0) -> None:
        cpu, wait = self._stat.read()
        self._rows.extend((self._codes[name], stamp_ns, time.monotonic_ns(), aux_ns, cpu, wait))

    def _on_gc(self, phase: str, info: dict[str, int]) -> None:
        # no /proc read here: a collection may run in any thread
        code = EVENTS["gc_start"] if phase == "start" else EVENTS["gc_stop"]
        self._rows.extend((code, 0, time.monotonic_ns(), info.get("generation", 0), 0, 0))

    @staticmethod
    def wall_to_mono(wall_ns: int) -> int:
        """A wall-clock (CLOCK_REALTIME) instant on the monotonic clock, ns (DDS stamps are wall time)."""
        return wall_ns - (time.time_ns() - time.monotonic_ns())

    def save(self) -> Path | None:
        """Write the file (once); None if nothing was recorded or it cannot be written."""
        if self._saved:
            return self.path
        self._saved = True
        try:
            gc.callbacks.remove(self._on_gc)
        except ValueError:
            pass
        import numpy as np  # local import: rig_bus needs numpy only to write a trace (its nodes have it)

        rows = np.frombuffer(self._rows, dtype=np.int64).reshape(-1, len(COLUMNS)) if self._rows else \
            np.zeros((0, len(COLUMNS)), np.int64)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            np.savez(self.path, rows=rows, meta=np.array(json.dumps(self.meta)))
        except OSError:
            return None
        return self.path


def open_trace(node: str, environ: dict[str, str] | None = None) -> Trace | None:
    """The node's trace if HOGAN_TRACE_DIR is set (non-empty), else None."""
    d = (os.environ if environ is None else environ).get(TRACE_ENV, "").strip()
    return Trace(Path(d), node) if d else None


def load(path: Path) -> tuple[Any, dict[str, Any]]:
    """A trace file: (rows as an int64 array (n, 6), meta)."""
    import numpy as np  # local import: as in Trace.save

    with np.load(path) as z:
        return z["rows"], json.loads(str(z["meta"]))
