"""hogan-composed: the rig's node graph in ONE process, as a ROS 2 component container holds its components:
lockstep on ONE SingleThreadedExecutor, realtime on two threads (the rig's sampling loop, the others' executor).

The nodes are the nodes' own classes (rig_sim.node.RigNode, trajectory_virtual.node.TrajectoryVirtualNode,
impedance_controller.node.ImpedanceControllerNode; optionally the bag recorder,
hogan_lab.bags.recorder.Recorder), each with its own name and parameters, in one rclpy context. They
still talk over their DDS topics (every message goes through the RMW; Fast DDS delivers to the
process's own readers inside the publishing call, and rig_bus.fastpath.Spinner takes the chain of a
cycle in rounds without a wait set each), so a bag and an outside observer see the same graph, node
names, topics and messages as with one process per node. Lockstep: the rig's `run(executor)` drives
the shared executor: while it waits for an answer it spins it, so the other nodes' callbacks run in
the same loop. Realtime (the rig's mode:=realtime): the rig sleeps to each instant, so it cannot drive
the others' callbacks; its loop runs in the main thread on an executor of its own (its command reader,
services and timers: as in its own process), and trajectory_virtual, the controller and the recorder
share the other executor, spun by a thread of their own (`_ExecutorThread`). Signals are taken in the
main thread only (Python runs handlers there; rig_bus.runner), so SIGINT/SIGTERM end the rig's loop as in
its own process; the main thread then stops the executor thread and does the exit below. The process
ends when the rig is done (exit_when_done), on SIGINT or on SIGTERM.

Parameters: `--ros-args --params-file FILE ...` as for the nodes; each node takes its own section of
each file (`rig_sim:`, `trajectory_virtual:`, `impedance_controller:`, or `/**:` for all), so one file
per node, or one file with every section, works (the orchestrator writes one per node). `-p name:=value`
would go to every node (ROS has no per-node -p): the nodes that do not have the parameter refuse it.

Signals and exit codes: rig_bus.runner's policy (SIGINT and SIGTERM end the spin; SIGTERM arms the
kernel backstop and shortens the flush), bad arguments or parameters: one line
`hogan-composed: bad ...` on stderr, exit 2. At exit every node flushes (its final stats out, reliable
readers acknowledged, producers first), then prints `<node>: stats {json}` on stderr, as its own process
would; the recorder, last, drains what was delivered (realtime: on its node alone, the controller's
zero-torque watchdog would not let it go quiet), closes the bag and prints its stats line too. All of
that shares one deadline (exit_budget): inside the kernel backstop after SIGTERM, else well inside the
orchestrator's STOP_TIMEOUT_S.
With --record the rig steps only once the recorder has matched every recorded topic (RECORDER_READY_S;
else exit 1), so the bag holds every message from the first sample, with autostart too.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from hogan_lab.base.cli import OneLineParser
from hogan_lab.bags.recorder import (DISCOVERY_PERIOD_S, DRAIN_MAX_S, FLUSH_PERIOD_S, NODE_NAME as RECORDER_NODE,
                                     Recorder, RecorderRun, TopicSelection)
from hogan_lab.bags.cli import load_config_args
from hogan_lab.bags.format import RECOVER_HINT
from hogan_lab.bags.writer import BagWriter
from hogan_lab.base.rosenv import ensure_local_discovery
from hogan_lab.running.orchestrator import recorded_topics
from hogan_lab.running.process import STOP_TIMEOUT_S, console_script
from hogan_lab.viewing.bridge import DEFAULT_PORT
from rig_bus import fastpath, runner
from rig_bus.netcheck import report_dds_bindings
from rig_bus.runner import TERM_EXIT_S

PROG = "hogan-composed"
NODE_ORDER = ("rig_sim", "trajectory_virtual", "impedance_controller")  # also the flush order: producers first
RECORDER_READY_S = 30.0  # wall s the rig waits for the in-process recorder to match every recorded topic
RECORDER_STEP_S = 0.05  # wall s between the in-process recorder's schedule checks (finer than its periods)
CLOSE_RESERVE_S = 0.3  # wall s kept at the end of the exit budget for the recorder node's removal and the bag's close
TERM_DRAIN_S = 0.5  # wall s kept for the recorder's drain after SIGTERM (the nodes' flushes get the rest)
EXECUTOR_SPIN_S = 0.1  # realtime: wall s the executor thread waits at most per pass (it sees a stop within it)
EXECUTOR_JOIN_S = 1.0  # realtime: wall s the exit waits at most for the executor thread to end its pass
# realtime: the interpreter's GIL switch interval, s (Python's default 5 ms). The rig's thread runs the next cycle's
# physics right after publishing a sample, just when the controller's thread wants the GIL for that sample: with
# 5 ms it may wait up to 5 ms for it (measured, 5 s at 111 Hz, load 2.6: sample-to-torque p50 / p99 2.95 / 5.7 ms,
# with 0.5 ms 1.76 / 3.2 ms; benchmarks/realtime_causes.py on the composed run's trace).
REALTIME_SWITCH_INTERVAL_S = 0.0005


def node_factories() -> dict[str, Callable[[], Any]]:
    """The node classes by node name (imported here: --help and bad arguments need no rclpy)."""
    from impedance_controller.node import ImpedanceControllerNode  # local import: loads rclpy
    from rig_sim.node import RigNode  # local import: loads rclpy
    from trajectory_virtual.node import TrajectoryVirtualNode  # local import: loads rclpy

    return {"rig_sim": RigNode, "trajectory_virtual": TrajectoryVirtualNode,
            "impedance_controller": ImpedanceControllerNode}


def exit_budget(terminating: bool, recording: bool, now: float,
                term_left_s: float | None = None) -> tuple[float, float]:
    """(flush_end, drain_end), monotonic s: the nodes' flushes, one after the other, share the time until
    flush_end; the recorder drains until drain_end and then closes the bag within CLOSE_RESERVE_S.
    After SIGTERM all of it ends CLOSE_RESERVE_S before the kernel backstop (term_left_s: its time left,
    s; None: rig_bus.runner.TERM_EXIT_S), the drain keeping TERM_DRAIN_S; else (SIGINT, or the run done)
    within half the orchestrator's STOP_TIMEOUT_S (the other half: the DDS teardown and the interpreter's
    exit), the drain keeping the recorder's DRAIN_MAX_S."""
    if terminating:
        total, drain = (TERM_EXIT_S if term_left_s is None else term_left_s), TERM_DRAIN_S
    else:
        total, drain = 0.5 * STOP_TIMEOUT_S, DRAIN_MAX_S
    drain_end = now + max(0.0, total - CLOSE_RESERVE_S)
    return (max(now, drain_end - drain) if recording else drain_end), drain_end


def _flush_nodes(nodes: dict[str, Any], flush_end: float, ok: Callable[[], bool],
                 clock: Callable[[], float] = time.monotonic) -> None:
    """Each node's flush_at_exit in turn with the time left until flush_end (monotonic s), then its stats line."""
    for n, node in nodes.items():
        try:
            if ok():
                node.flush_at_exit(max(0.0, flush_end - clock()))
        except (Exception, KeyboardInterrupt):  # noqa: BLE001 - a second signal, or a context gone: go on
            pass
        print(f"{n}: stats " + json.dumps(node.stats(), sort_keys=True), file=sys.stderr)
        sys.stderr.flush()


class _ExecutorThread:
    """Realtime: the executor of the nodes other than the rig, spun (rig_bus.fastpath.spinner) in a thread of
    its own until `stop`. A callback's exception ends the thread: it is kept in `error`, and `on_error`
    (the rig's request_stop) ends the rig's loop, so the process exits as one whose node failed."""

    def __init__(self, executor: Any, ok: Callable[[], bool], on_error: Callable[[], None]) -> None:
        self._ex, self._ok, self._on_error = executor, ok, on_error
        self._stop = threading.Event()
        self.error: BaseException | None = None
        # daemon: a pass stuck in C must not hold the interpreter's exit (the kernel backstops see to the rest)
        self._thread = threading.Thread(target=self._main, name="hogan-composed-executor", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _main(self) -> None:
        try:
            waiter = fastpath.spinner(self._ex)
            while not self._stop.is_set() and self._ok():
                waiter.spin_once(EXECUTOR_SPIN_S)
        except BaseException as exc:  # noqa: BLE001 - reported by the main thread after the exit flush
            self.error = exc
            self._on_error()

    def stop(self, timeout_s: float) -> bool:
        """Ask the thread to end its loop and wait at most timeout_s (s); True once it has ended."""
        self._stop.set()
        try:
            self._thread.join(max(0.0, timeout_s))
        except KeyboardInterrupt:  # a second signal: the exit goes on without waiting
            pass
        return not self._thread.is_alive()


def parser() -> argparse.ArgumentParser:
    ap = OneLineParser(prog=PROG, description="rig_sim, trajectory_virtual and impedance_controller (and, with "
                 "--record, the bag recorder) as nodes of one process, talking over their DDS topics: lockstep on "
                 "one executor; realtime with the rig's sampling loop in a thread of its own.",
                 epilog="ROS arguments after --ros-args: --params-file FILE, as many as needed (each node "
                        "takes its own section of each file); each node's parameters: rig_sim --help etc.")
    ap.add_argument("--nodes", default=",".join(NODE_ORDER), metavar="N1,N2",
                    help=f"the nodes in this process, comma-separated, among {', '.join(NODE_ORDER)} "
                         "(default: all three; rig_sim must be one: its loop drives the executor)")
    ap.add_argument("--record", metavar="BAG", default=None,
                    help="also record a bag (rosbag2 folder, mcap) with the recorder node in this process")
    ap.add_argument("--record-topics", nargs="+", metavar="T", default=None,
                    help="topics to record (default: what the orchestrator records for the rig's mode)")
    ap.add_argument("--record-config-json", metavar="FILE", default=None,
                    help="the run configuration (JSON/YAML mapping of sections) stored in the bag")
    ap.add_argument("--record-ready-file", metavar="FILE", default=None,
                    help="written (JSON) once every recorded topic is subscribed and matched")

    ap.add_argument("--view", nargs="?", type=int, const=DEFAULT_PORT, default=None, metavar="PORT",
                    help=f"also run hogan-view (the live Foxglove WebSocket bridge, docs/watching.md) beside this "
                         f"process on 127.0.0.1:PORT (default {DEFAULT_PORT}); it ends with this process")
    return ap


def _split(argv: Sequence[str]) -> tuple[list[str], list[str]]:
    argv = list(argv)
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        return argv[:i], argv[i:]
    return argv, []


def main(argv: Sequence[str] | None = None) -> int:
    """The composed process; returns the exit code (0, 2 for bad arguments or parameters)."""
    own, ros = _split(sys.argv[1:] if argv is None else argv)
    args = parser().parse_args(own)
    names = [n.strip() for n in args.nodes.split(",") if n.strip()]
    bad = [n for n in names if n not in NODE_ORDER]
    if bad or len(set(names)) != len(names) or "rig_sim" not in names:
        why = f"unknown node(s) {bad}" if bad else ("a node named twice" if len(set(names)) != len(names)
                                                     else "rig_sim missing (its loop drives the executor)")
        print(f"{PROG}: bad arguments: --nodes {args.nodes!r}: {why}; known: {', '.join(NODE_ORDER)}",
              file=sys.stderr)
        return 2
    names = [n for n in NODE_ORDER if n in names]
    if args.record is None and (args.record_topics or args.record_config_json or args.record_ready_file):
        print(f"{PROG}: bad arguments: --record-* options need --record BAG", file=sys.stderr)
        return 2
    config: dict[str, Any] = {}
    if args.record is not None:
        if Path(args.record).exists():
            print(f"{PROG}: bad arguments: --record {args.record!r}: the folder exists already; nothing overwritten",
                  file=sys.stderr)
            return 2
        try:
            config = load_config_args([args.record_config_json] if args.record_config_json else [])
        except (ValueError, TypeError) as exc:
            print(f"{PROG}: bad arguments: {exc}", file=sys.stderr)
            return 2
    view = _start_view(args.view) if args.view is not None else None
    try:
        return _run(names, ros, args, config)
    finally:
        if view is not None:
            _stop_view(view)


def _start_view(port: int) -> Any:
    """hogan-view as a child process (its own executor and threads: the composed executor stays the graph's),
    in this process's environment (domain, DDS mode), output to this process's."""
    return subprocess.Popen([console_script("hogan-view"), "--port", str(port)], stdin=subprocess.DEVNULL)


def _stop_view(proc: Any) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(5.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _run(names: list[str], ros: list[str], args: argparse.Namespace, config: dict[str, Any]) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    ensure_local_discovery()  # loopback only, as every process the project starts (rig_bus.dds)
    try:
        fastpath.executor_kind()  # HOGAN_EXECUTOR: a bad value is a bad argument
        rclpy.init(args=[PROG, *ros], signal_handler_options=SignalHandlerOptions.NO)
    except (RuntimeError, ValueError) as exc:  # rcl's RCLError: e.g. a params file that is not valid YAML
        print(f"{PROG}: bad arguments: {exc}", file=sys.stderr)
        return 2
    runner.handle_signals()  # rig_bus.runner's signal policy (its docstring says why)
    nodes: dict[str, Any] = {}
    rec = rec_run = None
    executor = None
    others: _ExecutorThread | None = None  # realtime: the executor thread of the nodes other than the rig
    code = 0
    try:
        factories = node_factories()
        for n in names:
            try:
                nodes[n] = factories[n]()
            except Exception as exc:  # noqa: BLE001 - sorted below: bad parameters or a real error
                if not runner.is_bad_parameters(exc):
                    raise
                print(f"{PROG}: bad parameters: {n}: {exc}", file=sys.stderr)
                for made in nodes.values():  # nothing ran: no flush, no stats lines, only the one line above
                    made.destroy_node()
                nodes.clear()
                code = 2
                return code
        rig = nodes["rig_sim"]
        executor = SingleThreadedExecutor()
        for n, node in nodes.items():
            if rig.lockstep or n != "rig_sim":
                executor.add_node(node)
        if rig.lockstep:
            rig_ex = executor
        else:  # the rig's loop and its own callbacks in the main thread, as in its own process
            rig_ex = SingleThreadedExecutor()
            rig_ex.add_node(rig)
        report_dds_bindings(nodes["rig_sim"])  # one participant for the whole process: logged once
        if args.record is not None:
            rec, rec_run = _start_recorder(args, config, nodes["rig_sim"], executor, names)
            # the rig steps only once the recorder has every topic (autostart or not): the bag holds the
            # first sample. In one process that is at once; a node of another process takes discovery.
            end = time.monotonic() + RECORDER_READY_S
            while not rec_run.ready and rclpy.ok():
                if time.monotonic() > end:
                    missing = [t for t in rec_run.required if not rec.matched([t])]
                    print(f"{PROG}: the recorder did not see a publisher of {missing} within {RECORDER_READY_S:g} s",
                          file=sys.stderr)
                    code = 1
                    break
                executor.spin_once(timeout_sec=0.02)
            if code:
                return code
        if not rig.lockstep:
            sys.setswitchinterval(REALTIME_SWITCH_INTERVAL_S)
            # the other nodes' callbacks from now on in their thread (which inherits this thread's scheduling:
            # SCHED_FIFO when a node's realtime_priority asked for it, rig_bus.priority)
            others = _ExecutorThread(executor, rclpy.ok, rig.request_stop)
            others.start()
        rig.run(rig_ex)  # lockstep: spins the shared executor while it waits; realtime: the rig's own
        while rclpy.ok() and not rig.exit_requested and (others is None or others.error is None):
            rig_ex.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:
        if not runner.interrupt_converted(exc):
            raise
    finally:
        runner.interrupt_taken()  # ended: a swallowed signal still pending must not break the teardown
        signal.signal(signal.SIGTERM, signal.SIG_DFL)  # as runner.main: from now on SIGTERM acts in the kernel
        # one deadline for the flushes, the drain and the bag's close (serial budgets would overrun the backstops)
        flush_end, drain_end = exit_budget(runner.terminating(), rec is not None, time.monotonic(),
                                           signal.getitimer(signal.ITIMER_REAL)[0] or None)
        # realtime: the executor thread ends its pass first (one thread spins an executor at a time)
        stopped = others is None or others.stop(min(EXECUTOR_JOIN_S, flush_end - time.monotonic()))
        _flush_nodes(nodes, flush_end, rclpy.ok)
        if rec is not None:
            if others is not None and stopped:  # the drain on the recorder's node alone (the module's docstring)
                for n, node in nodes.items():
                    if n != "rig_sim":
                        executor.remove_node(node)
            _finish_recorder(rec, rec_run, executor, min(DRAIN_MAX_S, max(0.0, drain_end - time.monotonic()))
                             if stopped else 0.0)
        runner.default_signals()  # the stats are out: the DDS teardown may not block a signal
        for node in nodes.values():
            node.destroy_node()
        rclpy.try_shutdown()
    if others is not None and others.error is not None:
        raise others.error  # a node of the executor thread failed: its traceback, exit 1 (as its own process)
    return code


def _start_recorder(args: argparse.Namespace, config: dict[str, Any], rig: Any, executor: Any,
                    names: list[str]) -> tuple[Any, Any]:
    """The recorder node on the shared executor, its schedule (discovery, ready file, flushes) on a timer."""
    lockstep = bool(rig.lockstep)
    topics = args.record_topics or recorded_topics(lockstep, bool(rig.cfg.markers),
                                                   controller_topics="impedance_controller" in names,
                                                   barrier_mounted=rig.cfg.barrier.mounted)
    info = {"argv": json.dumps(sys.argv), "started": _dt.datetime.now().astimezone().isoformat(),
            "log_time_clock": "ros_sim_time" if lockstep else "system_time",
            "publish_time": "dds_source_timestamp"}
    log = lambda s: print(s, flush=True)  # noqa: E731 - the recorder's own lines, as hogan-record prints them
    writer = BagWriter(Path(args.record), config, info)
    rec = None
    try:
        rec = Recorder(writer, TopicSelection(tuple(topics)), None, lockstep, log=log, node_name=RECORDER_NODE)
        log(f"recording into {args.record} (if this process is killed: {RECOVER_HINT.format(bag=args.record)})")
        run = RecorderRun(rec, topics, args.record_ready_file, DISCOVERY_PERIOD_S, FLUSH_PERIOD_S, log)
        run.step(time.monotonic())
        # steady clock: the recorder's node runs on sim time (its log times), which stands still before the start
        from rclpy.clock import Clock, ClockType

        rec.node.create_timer(RECORDER_STEP_S, lambda: run.step(time.monotonic()),
                              clock=Clock(clock_type=ClockType.STEADY_TIME))
        executor.add_node(rec.node)
    except BaseException:  # the caller gets no recorder to finish: the bag is closed here
        try:
            if rec is not None:
                rec.close()
        finally:
            writer.close()
        raise
    return rec, run


def _finish_recorder(rec: Any, run: Any, executor: Any, max_s: float) -> None:
    """Take what was delivered (at most max_s, s), close the bag; the recorder's stats line and its table (stdout)."""
    try:
        run.drain(executor, max_s=max_s)
    except (Exception, KeyboardInterrupt):  # noqa: BLE001 - a second signal: the bag is still closed below
        pass
    try:
        executor.remove_node(rec.node)
        rec.close()
    finally:
        summary = rec.writer.close()
    print(f"{RECORDER_NODE}: stats " + json.dumps({"received": rec.received, "topics": len(summary.counts),
                                                   "bag": str(summary.path)}, sort_keys=True), file=sys.stderr)
    print(summary.table(), flush=True)


if __name__ == "__main__":
    sys.exit(main())
