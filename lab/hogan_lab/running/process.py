"""A run's child processes: one node (or composed graph) per process with its log, and the checks on them.

`OrchestratorError` is the error every failed run raises: its message names the process and why,
with the tail of that process's log.
"""
from __future__ import annotations

import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Mapping

from hogan_lab.bags.format import RECOVER_HINT
from hogan_lab.running.scenario import find_console_script

STOP_TIMEOUT_S = 10.0


class OrchestratorError(RuntimeError):
    """A run that failed; the message says which node and why."""


def console_script(name: str) -> str:
    """A console script of this environment (the venv's), so nodes start with the venv's Python."""
    found = find_console_script(name)
    if not found:
        raise OrchestratorError(f"executable {name!r} not found next to {sys.executable} or on PATH")
    return found


@dataclass
class NodeProcess:
    """One node as a child process with its log file."""

    name: str
    argv: list[str]
    log_path: Path
    env: dict[str, str]
    proc: subprocess.Popen | None = None
    _log: IO[bytes] | None = field(default=None, repr=False)
    _interrupted: float | None = field(default=None, repr=False)  # monotonic s of interrupt()'s SIGINT

    def start(self) -> None:
        """Start the process, its output (stdout and stderr) to its log file."""
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(
            self.argv, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=self.env,
            start_new_session=True,  # our SIGINT, not the terminal's, decides when a node stops
        )

    @property
    def returncode(self) -> int | None:
        """The exit code, None while it runs (or before start)."""
        return None if self.proc is None else self.proc.poll()

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def interrupt(self) -> None:
        """SIGINT now, without waiting (stop() then waits for it; nodes that end together flush together)."""
        if self.proc is not None and self.proc.poll() is None and self._interrupted is None:
            try:
                self.proc.send_signal(signal.SIGINT)
            except ProcessLookupError:
                return
            self._interrupted = time.monotonic()

    def stop(self, timeout_s: float = STOP_TIMEOUT_S) -> int | None:
        """SIGINT (unless interrupt() sent it: never a second one, which would cut the node's flush), then
        SIGTERM and SIGKILL if it will not go; returns the exit code."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            for sig, wait in ((signal.SIGINT, timeout_s), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
                if sig == signal.SIGINT and self._interrupted is not None:
                    try:
                        self.proc.wait(max(0.0, self._interrupted + timeout_s - time.monotonic()))
                        break
                    except subprocess.TimeoutExpired:
                        continue
                try:
                    self.proc.send_signal(sig)
                except ProcessLookupError:
                    break
                try:
                    self.proc.wait(wait)
                    break
                except subprocess.TimeoutExpired:
                    continue
        if self._log:
            self._log.close()
            self._log = None
        return self.proc.poll()

    def tail(self, lines: int = 20) -> str:
        """The last `lines` lines of its log."""
        try:
            text = self.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return "(no log)"
        return "\n".join(text[-lines:])


def exit_description(rc: int) -> str:
    """'killed by signal N' or 'exited with code N' for a process's exit code."""
    return f"killed by signal {-rc}" if rc < 0 else f"exited with code {rc}"


def check_alive(procs: Mapping[str, NodeProcess], exclude: tuple[str, ...] = (), bag: Path | None = None) -> None:
    """OrchestratorError naming the first process (not in `exclude`) that has ended, with its log's tail;
    for the recorder of `bag`, how to recover what it recorded."""
    for n, p in procs.items():
        if n in exclude:
            continue
        rc = p.returncode
        if rc is not None:
            hint = ""
            if n == "recorder" and bag is not None:  # its bag has no footer: say how to get the data back
                hint = f"\nthe bag recorded so far is recoverable: {RECOVER_HINT.format(bag=bag)}"
            raise OrchestratorError(f"{n} {exit_description(rc)} during the run; last lines of "
                                    f"{p.log_path}:\n{p.tail()}{hint}")
