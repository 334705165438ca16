"""Launch-free orchestrator: runs a scenario on the real node graph, one process per node or composed.

Each run gets a ROS_DOMAIN_ID of its own and loopback-only discovery, waits until the
graph is connected (matched endpoints, not sleeps), starts the rig, shows progress,
stops every node with SIGINT, checks exit codes and keeps each node's log. Anything
that goes wrong stops the run with the reason and the tail of the guilty node's log.
Composed (scenario key `composition`, hogan-composed): the three nodes in one process and,
by default, the recorder with them; that process then starts its rig itself once its
recorder has every topic (no watcher of ours to discover it), unless a hook
(before_start/on_started) must run in between. Variants may run side by side (run_variants).
"""
from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import threading
import time
from contextlib import nullcontext
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from rig_bus import topics
from rig_bus.stamp import to_s
from hogan_lab.bags.recorder import NODE_NAME as RECORDER_NODE
from hogan_lab.running.graphwait import NotConnected, wait_connected
from hogan_lab.base.nodeparams import barrier_mounted, write_params_file
from hogan_lab.base.rosenv import (DomainBusy, DomainLease, claim_domain, domain_id_arg, ensure_local_discovery,
                                      lease_domain, multihost_dds_env, ros_env)
from hogan_lab.viewing.bridge import DEFAULT_PORT as VIEW_DEFAULT_PORT
from hogan_lab.running.scenario import (BUILTIN_CONTROLLER, COMPOSITIONS, Scenario, ScenarioError, Variant,
                                        find_console_script, load_scenario)

REPO_ROOT = Path(__file__).resolve().parents[3]
NODE_NAMES = ("rig_sim", "trajectory_virtual", BUILTIN_CONTROLLER)
WATCHER_NODE = "hogan_orchestrator"  # the orchestrator's own node: this name and the run's domain id
COMPOSED = "composed"  # the process key (and log name) of a composed graph (hogan-composed)

# Who must see whom before the rig may start: topic -> (publisher node, subscriber nodes);
# "impedance_controller" stands for the variant's controller node (controller_node of a scenario).
GRAPH = {
    topics.CLOCK: ("rig_sim", ("trajectory_virtual",)),
    topics.JOINT_POTS: ("rig_sim", ("impedance_controller",)),
    topics.JOYSTICK: ("rig_sim", ("impedance_controller",)),
    topics.VIRTUAL_POSITION: ("trajectory_virtual", ("impedance_controller",)),
    topics.TORQUE_CMD: ("impedance_controller", ("rig_sim",)),
}
# Realtime: trajectory_virtual answers each pots sample, from the rig's latched start event.
GRAPH_REALTIME = {
    topics.JOINT_POTS: ("rig_sim", ("impedance_controller", "trajectory_virtual")),
    topics.RUN_START: ("rig_sim", ("trajectory_virtual",)),
}
# What another controller need not read (docs/controller-interface.md: a law without force feedback).
OPTIONAL_FOR_FOREIGN = (topics.JOYSTICK,)
RUN_START = topics.RUN_START  # realtime only
RECORDED_TOPICS = topics.RECORDED  # RUN_START added in realtime, CLOCK left out there
# impedance_controller's own topics: not recorded (nor waited for) with another controller.
CONTROLLER_OWN_TOPICS = (topics.CONTROLLER_STATE, topics.CONTROLLER_STATS)
CONNECT_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 10.0
DRAIN_S = 1.0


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
    _log: Any = field(default=None, repr=False)
    _interrupted: float | None = field(default=None, repr=False)  # monotonic s of interrupt()'s SIGINT

    def start(self) -> None:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(
            self.argv, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=self.env,
            start_new_session=True,  # our SIGINT, not the terminal's, decides when a node stops
        )

    @property
    def returncode(self) -> int | None:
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
        try:
            text = self.log_path.read_text(errors="replace").splitlines()
        except OSError:
            return "(no log)"
        return "\n".join(text[-lines:])


@dataclass
class RunRecord:
    """What one run produced."""

    variant: str
    bag: Path
    run_dir: Path
    logs: dict[str, Path]
    exit_codes: dict[str, int | None]
    wall_s: float
    domain_id: int
    composition: str = "separate"
    # wall s of each phase: processes started to graph connected (start-up, discovery, the recorder's
    # ready file), the rig's start call to its exit (stepping, the rig's final flush), the rest (stops)
    phases: dict[str, float] = field(default_factory=dict)


def run_config(scenario: Scenario, variant: Variant) -> dict[str, Any]:
    """Everything that produced a run, to travel inside its bag."""
    cfg: dict[str, Any] = {
        "scenario": {"name": scenario.name, "mode": scenario.mode, "duration_s": scenario.duration_s,
                     "source": scenario.source, "file": scenario.raw},
        "variant": {"name": variant.name, "figure": variant.figure, "description": variant.description},
        "rig": variant.rig,
        "trajectory": variant.trajectory,
        "controller": variant.controller,
    }
    if variant.foreign_controller:  # only then, so the impedance_controller runs' bags stay as they were
        cfg["variant"].update(controller_argv=list(variant.controller_argv), controller_node=variant.controller_node)
    try:  # the rig's absolute inertias from its parts, so a reader need not recompute them
        from rig_sim.config import RigConfig
        from rig_sim.mechanism import absolute_inertias

        known = set(RigConfig.default().to_dict())
        rc = RigConfig.from_dict({k: v for k, v in variant.rig.items() if k in known})
        names = ("i11_kgm2", "i22_kgm2", "i12_kgm2")
        cfg["rig_derived"] = {
            "absolute_inertias": dict(zip(names, map(float, absolute_inertias(rc)))),
            "absolute_inertias_with_tip": dict(zip(names, map(float, absolute_inertias(rc, include_tip=True)))),
        }
    except (ImportError, ValueError) as e:  # derived numbers are a convenience, not the record
        cfg["rig_derived_error"] = repr(e)
    return cfg


# rclpy's process-wide set-up (logging, the rosout publishers by node name) is not documented as thread-safe:
# the watchers of runs side by side create and destroy their contexts one at a time.
RCLPY_LIFECYCLE = threading.Lock()


class GraphWatcher:
    """An rclpy node of the orchestrator's own, in the run's domain: graph checks, start, progress."""

    def __init__(self, domain_id: int):
        import rclpy
        from rclpy.node import Node

        self._rclpy = rclpy
        with RCLPY_LIFECYCLE:  # runs side by side: one context's init (and shutdown) at a time
            ensure_local_discovery()
            self.ctx = rclpy.context.Context()
            rclpy.init(context=self.ctx, domain_id=domain_id)
            try:
                # one name per domain: runs side by side share this process, and rcl's rosout keeps one
                # publisher per node name in a process (a second one with the same name is warned about)
                self.node = Node(f"{WATCHER_NODE}_{domain_id}", context=self.ctx)
            except Exception:
                rclpy.try_shutdown(context=self.ctx)
                raise
        from rclpy.executors import SingleThreadedExecutor

        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.sim_t = 0.0
        from rosgraph_msgs.msg import Clock
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        self.node.create_subscription(
            Clock, topics.CLOCK, self._on_clock, QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        )

    def _on_clock(self, msg) -> None:
        self.sim_t = to_s(msg.clock)

    def spin(self, timeout_s: float = 0.05) -> None:
        self.executor.spin_once(timeout_sec=timeout_s)

    def call_start(self, timeout_s: float) -> str:
        from std_srvs.srv import Trigger

        cli = self.node.create_client(Trigger, topics.RIG_START_SERVICE)
        deadline = time.monotonic() + timeout_s
        while not cli.wait_for_service(timeout_sec=0.1):
            if time.monotonic() > deadline:
                raise OrchestratorError("rig_sim: its /rig_sim/start service never appeared")
        fut = cli.call_async(Trigger.Request())
        while not fut.done():
            self.spin(0.05)
            if time.monotonic() > deadline:
                raise OrchestratorError("rig_sim: /rig_sim/start did not answer")
        res = fut.result()
        if not res.success:
            raise OrchestratorError(f"rig_sim refused to start: {res.message}")
        return res.message

    def close(self) -> None:
        with RCLPY_LIFECYCLE:
            try:
                self.executor.shutdown()
                self.node.destroy_node()
            finally:
                self._rclpy.try_shutdown(context=self.ctx)


def graph_edges(lockstep: bool = True, controller: str = BUILTIN_CONTROLLER) -> dict[str, tuple[str, tuple[str, ...]]]:
    """The edges (graphwait.Edges) that must be in place before the rig may start; `controller`: the
    controller's node name, in place of impedance_controller."""
    graph = GRAPH if lockstep else {t: e for t, e in {**GRAPH, **GRAPH_REALTIME}.items() if t != topics.CLOCK}
    name = {BUILTIN_CONTROLLER: controller}
    edges = {}
    for topic, (pub, subs) in graph.items():
        if controller != BUILTIN_CONTROLLER and topic in OPTIONAL_FOR_FOREIGN:
            subs = tuple(x for x in subs if x != BUILTIN_CONTROLLER)
        edges[topic] = (name.get(pub, pub), tuple(name.get(x, x) for x in subs))
    return edges


class Progress:
    """A one-line progress display: simulated time against the total."""

    def __init__(self, label: str, total_s: float, stream=None, enabled: bool = True, tty: bool | None = None):
        self.label, self.total, self.stream, self.enabled = label, total_s, stream or sys.stderr, enabled
        # tty=False: a line now and then, never the one-line bar (runs side by side share the terminal)
        self.tty = (hasattr(self.stream, "isatty") and self.stream.isatty()) if tty is None else tty
        self._last = -1.0
        self._t0 = time.monotonic()

    def update(self, t: float) -> None:
        if not self.enabled:
            return
        frac = max(0.0, min(1.0, t / self.total)) if self.total > 0 else 0.0
        now = time.monotonic()
        if self.tty:
            if now - self._last < 0.1 and frac < 1.0:
                return
            bar = "#" * int(30 * frac)
            self.stream.write(f"\r  {self.label:<26} [{bar:<30}] {t:6.2f}/{self.total:.2f} s sim  "
                              f"{now - self._t0:5.1f} s wall")
            self.stream.flush()
        elif now - self._last >= 5.0 or frac >= 1.0:
            self.stream.write(f"  {self.label}: {t:.2f}/{self.total:.2f} s simulated ({now - self._t0:.1f} s wall)\n")
        self._last = now

    def done(self, t: float) -> None:
        if self.enabled:
            self._last = -1.0
            self.update(t)
            if self.tty:
                self.stream.write("\n")


def recorded_topics(use_sim_time: bool, markers: bool = True, controller_topics: bool = True,
                    barrier_mounted: bool = False) -> list[str]:
    """The topics a run records (and waits for before its start), by mode, the rig's `markers` and whether its
    barrier is on a spring (only then is there a /rig/truth/barrier)."""
    # realtime (no sim time): nobody publishes /clock, and the recorder would wait for it forever;
    # the same for /rig/markers with the rig's markers:=false. (`names`, not `topics`: that is the module.)
    names = list(RECORDED_TOPICS) if use_sim_time else [t for t in RECORDED_TOPICS if t != topics.CLOCK] + [RUN_START]
    if not markers:
        names.remove(topics.RIG_MARKERS)
    if barrier_mounted:
        names.append(topics.TRUTH_BARRIER)
    if not controller_topics:  # another controller may publish neither: the recorder would never be ready
        names = [t for t in names if t not in CONTROLLER_OWN_TOPICS]
    return names


def recorder_argv(bag: Path, ready_file: Path, config_file: Path, use_sim_time: bool,
                  markers: bool = True, controller_topics: bool = True, barrier_mounted: bool = False) -> list[str]:
    names = recorded_topics(use_sim_time, markers, controller_topics, barrier_mounted)
    argv = [console_script("hogan-record"), "-o", str(bag), "--ready-file", str(ready_file),
            "--config-json", str(config_file), "--topics", *names]
    if use_sim_time:
        argv.append("--use-sim-time")
    return argv


def view_argv(port: int, ready_file: Path) -> list[str]:
    """hogan-view beside a run (the graph's own domain and DDS mode: the run's environment)."""
    return [console_script("hogan-view"), "--port", str(port), "--ready-file", str(ready_file)]


def run_variant(
    scenario: Scenario,
    variant: Variant,
    run_dir: Path,
    bag_dir: Path,
    progress: bool = True,
    wall_timeout_s: float | None = None,
    on_started: Callable[[dict[str, NodeProcess]], None] | None = None,
    before_start: Callable[[dict[str, NodeProcess]], None] | None = None,
    dds_interfaces: Sequence[str] = (),
    composition: str | None = None,
    record_in_process: bool | None = None,
    cancel: threading.Event | None = None,
    domain: DomainLease | None = None,
    extra_env: Mapping[str, str] | None = None,
    view_port: int | None = None,
) -> RunRecord:
    """Run one variant on the node graph; returns where the bag and logs are.

    composition: "composed" (hogan-composed: the nodes in one process on one executor; a foreign
    controller stays a process of its own) or "separate" (one process per node); None: the
    scenario's, else separate. record_in_process (composed only): the recorder joins the composed
    process (None: yes, the faster, unless a foreign controller runs: the recorder must outlive it; False:
    it runs as its own process beside it). cancel: set from
    another thread, ends the run (KeyboardInterrupt here, every process stopped), for variants run
    side by side. domain: a ROS domain the caller holds (rosenv.claim_domain) to run in; None: one leased
    for this run.

    before_start(procs) runs once the graph is connected and before the rig starts (e.g. to
    connect an observer of one's own first); on_started(procs) runs just after the start.
    dds_interfaces: multi-host mode, the nodes' DDS also opened on these addresses of this
    machine (rig_bus.dds; the profile goes to run_dir); () = loopback only.
    extra_env: variables set for every process of the run on top of this one's (e.g.
    HOGAN_EXECUTOR=rclpy, rig_bus.fastpath; not the ROS or DDS ones, which the run leases).
    view_port: also run hogan-view (the Foxglove WebSocket bridge, docs/watching.md) on this port of 127.0.0.1
    (0: any free one, in its log and in run_dir/view.ready), process "view", stopped last.
    """
    leased = sorted(k for k in (extra_env or {}) if k.startswith(("ROS_", "RMW_", "FASTRTPS_", "FASTDDS_")))
    if leased:
        raise OrchestratorError(f"extra_env {leased}: the run sets the ROS and DDS variables itself (loopback, "
                                "a leased domain)")
    composition = composition or scenario.composition or "separate"
    if composition not in COMPOSITIONS:
        raise OrchestratorError(f"composition {composition!r}: expected one of {COMPOSITIONS}")
    if composition == "composed" and scenario.mode != "lockstep":
        raise OrchestratorError("composition composed: lockstep only (scenario.py)")
    composed = composition == "composed"
    # The recorder must outlive every node it records: with a foreign controller (its own process, stopped
    # after the composed one has exited) it runs as a process of its own unless asked otherwise.
    in_proc = composed and (record_in_process or (record_in_process is None and not variant.foreign_controller))
    # Composed with the recorder inside and no hook to run between "connected" and "started": the process
    # starts its rig itself once its recorder is ready (autostart; composed.py waits for the recorder).
    self_start = in_proc and before_start is None and on_started is None
    run_dir = Path(run_dir)
    bag = Path(bag_dir)
    if bag.exists():
        raise OrchestratorError(f"bag folder {bag} exists already; nothing overwritten")
    run_dir.mkdir(parents=True, exist_ok=True)
    lockstep = scenario.mode == "lockstep"
    rig = dict(variant.rig, mode=scenario.mode, duration_s=scenario.duration_s, autostart=self_start,
               exit_when_done=True)
    if not lockstep:  # the rig's own check, on top of the graph wait below: its first sample reaches them
        rig["start.wait_for_readers"] = f"trajectory_virtual,{RECORDER_NODE}"
    traj = dict(variant.trajectory)
    cname = variant.controller_node
    # a foreign controller gets its section as given (and use_sim_time); `mode` is impedance_controller's
    ctrl = dict(variant.controller) if variant.foreign_controller else dict(variant.controller, mode=scenario.mode)
    for p in (traj, ctrl):
        p["use_sim_time"] = lockstep
    rig["use_sim_time"] = False  # the rig owns /clock
    params = {
        "rig_sim": write_params_file("rig_sim", rig, run_dir / "params" / "rig_sim.yaml"),
        "trajectory_virtual": write_params_file("trajectory_virtual", traj,
                                                run_dir / "params" / "trajectory_virtual.yaml"),
        cname: write_params_file(cname, ctrl, run_dir / "params" / f"{cname}.yaml"),
    }
    cfg = run_config(scenario, variant)
    cfg["rig"], cfg["trajectory"], cfg["controller"] = rig, traj, ctrl
    cfg["graph"] = {"composition": composition,  # how the run's processes were laid out (the messages are the same)
                    "recorder": "in the composed process" if in_proc else "a process of its own"}
    cfg_file = run_dir / "run_config.json"
    cfg_file.write_text(json.dumps(cfg, indent=2, default=str))
    ready = run_dir / "recorder.ready"
    ready.unlink(missing_ok=True)

    t_start = time.monotonic()
    with (nullcontext(domain) if domain is not None else lease_domain()) as lease:
        dds_vars = multihost_dds_env(dds_interfaces, run_dir / "fastdds_multihost.xml") if dds_interfaces else None
        env = ros_env(lease.domain_id, dds_vars=dds_vars)
        env.update(extra_env or {})
        mounted = barrier_mounted(rig)
        rec_argv = recorder_argv(bag, ready, cfg_file, lockstep, bool(rig.get("markers", True)),
                                 controller_topics=not variant.foreign_controller, barrier_mounted=mounted)
        procs: dict[str, NodeProcess] = {}
        if not in_proc:
            procs["recorder"] = NodeProcess("recorder", rec_argv, run_dir / "logs" / "recorder.log", env)
        members = [n for n in ("rig_sim", "trajectory_virtual", cname)
                   if not (n == cname and variant.foreign_controller)] if composed else []
        if composed:
            argv = [console_script("hogan-composed"), "--nodes", ",".join(members)]
            if in_proc:  # hogan-record's options, as hogan-composed names them
                argv += ["--record", str(bag), "--record-ready-file", str(ready), "--record-config-json",
                         str(cfg_file), "--record-topics", *recorded_topics(
                             lockstep, bool(rig.get("markers", True)), not variant.foreign_controller, mounted)]
            argv.append("--ros-args")
            for n in members:
                argv += ["--params-file", str(params[n])]
            procs[COMPOSED] = NodeProcess(COMPOSED, argv, run_dir / "logs" / f"{COMPOSED}.log", env)
        for n in ("rig_sim", "trajectory_virtual", cname):
            if n in members:
                continue
            exe = list(variant.controller_argv) if n == cname and variant.foreign_controller else [console_script(n)]
            procs[n] = NodeProcess(n, exe + ["--ros-args", "--params-file", str(params[n])],
                                   run_dir / "logs" / f"{n}.log", env)
        if view_port is not None:
            procs["view"] = NodeProcess("view", view_argv(view_port, run_dir / "view.ready"),
                                        run_dir / "logs" / "view.log", env)
        rig_key = COMPOSED if composed else "rig_sim"  # the process whose exit ends the run
        watcher: GraphWatcher | None = None
        codes: dict[str, int | None] = {}
        phases: dict[str, float] = {}
        try:
            for p in procs.values():
                p.start()
            deadline = time.monotonic() + CONNECT_TIMEOUT_S
            if self_start:
                # The composed process checks its own graph (one participant: the recorder sees every
                # publisher at once) and starts the rig when its recorder is ready: no watcher, whose DDS
                # discovery of the process takes 0.2-0.5 s, and now and then ~3 s (a missed initial
                # announcement waits for the next periodic one).
                while not ready.exists():
                    _check_cancel(cancel)
                    _check_alive(procs, bag=bag)
                    if time.monotonic() > deadline:
                        raise OrchestratorError(f"graph not connected after {CONNECT_TIMEOUT_S:.0f} s: "
                                                "the recorder never reported ready")
                    time.sleep(0.01)
                phases["start_to_recorder_ready"] = time.monotonic() - t_start  # = connected: the process's own check
            else:
                watcher = GraphWatcher(lease.domain_id)

                def recorder_ready() -> list[str]:
                    _check_cancel(cancel)
                    _check_alive(procs, bag=bag)
                    if not ready.exists():
                        return ["the recorder never reported ready"]
                    phases.setdefault("start_to_recorder_ready", time.monotonic() - t_start)
                    return []

                try:
                    wait_connected(watcher.node, watcher.spin, graph_edges(lockstep, cname),
                                   max(0.0, deadline - time.monotonic()), check=recorder_ready)
                except NotConnected as exc:
                    raise OrchestratorError(str(exc)) from None
            phases["start_to_connected"] = time.monotonic() - t_start
            if before_start:
                before_start(procs)
            if watcher is not None:
                watcher.call_start(CONNECT_TIMEOUT_S)
            t_go = time.monotonic()
            if on_started:
                on_started(procs)
            bar = Progress(variant.name, scenario.duration_s, enabled=progress, tty=None if cancel is None else False)
            limit = wall_timeout_s if wall_timeout_s is not None else 60.0 + 20.0 * scenario.duration_s
            run_deadline = time.monotonic() + limit
            while procs[rig_key].alive():
                _check_cancel(cancel)
                if watcher is not None:
                    watcher.spin(0.05)
                    bar.update(watcher.sim_t if lockstep else time.monotonic() - t_start)
                else:
                    time.sleep(0.01)
                _check_alive(procs, exclude=(rig_key,), bag=bag)
                if time.monotonic() > run_deadline:
                    raise OrchestratorError(f"run did not finish within {limit:.0f} s of wall time")
            phases["stepping"] = time.monotonic() - t_go
            t_stop = time.monotonic()
            rc = procs[rig_key].returncode
            if rc != 0:
                how = f"killed by signal {-rc}" if rc < 0 else f"exited with code {rc}"
                raise OrchestratorError(f"{rig_key} {how} during the run; last lines of "
                                        f"{procs[rig_key].log_path}:\n{procs[rig_key].tail()}")
            bar.done(scenario.duration_s)
            if not composed:
                drain = time.monotonic() + DRAIN_S  # let the recorder take the last messages off the wire
                while time.monotonic() < drain:
                    watcher.spin(0.05)
            # composed: the process flushed every node (all readers acknowledged) before it exited, so the
            # recorder, stopped next, drains what it holds (until 0.1 s without a message)
            codes[rig_key] = rc
            producers = [n for n in (cname, "trajectory_virtual") if n in procs]
            for n in producers:  # they flush to the recorder at the same time
                procs[n].interrupt()
            for n in (*producers, "recorder", "view"):
                if n in procs:
                    codes[n] = procs[n].stop()
            phases["stop"] = time.monotonic() - t_stop
            bad = {n: c for n, c in codes.items() if c != 0}
            if bad:
                n = next(iter(bad))
                raise OrchestratorError(f"{n} exited with code {bad[n]} when stopped:\n{procs[n].tail()}")
        finally:
            # Producers first, the recorder last: it must take every message they sent (SIGINT, errors).
            for n in (COMPOSED, "rig_sim", "trajectory_virtual", cname, "recorder", "view"):
                if n not in procs:
                    continue
                if procs[n].alive():
                    codes.setdefault(n, procs[n].stop())
                else:
                    procs[n].stop()  # closes its log file
            if watcher is not None:
                watcher.close()
    logs = {n: p.log_path for n, p in procs.items()}
    for n in members:  # each node's log: the composed process's (its lines carry the node's name)
        logs[n] = procs[COMPOSED].log_path
    return RunRecord(variant.name, bag, run_dir, logs, codes, time.monotonic() - t_start, lease.domain_id,
                     composition, phases)


def _check_cancel(cancel: threading.Event | None) -> None:
    if cancel is not None and cancel.is_set():
        raise KeyboardInterrupt  # the caller's interrupt, seen in this thread: the finally stops every process


def _check_alive(procs: dict[str, NodeProcess], exclude: tuple[str, ...] = (), bag: Path | None = None) -> None:
    for n, p in procs.items():
        if n in exclude:
            continue
        rc = p.returncode
        if rc is not None:
            how = f"killed by signal {-rc}" if rc < 0 else f"exited with code {rc}"
            hint = ""
            if n == "recorder" and bag is not None:  # its bag has no footer: say how to get the data back
                from hogan_lab.bags.format import RECOVER_HINT

                hint = f"\nthe bag recorded so far is recoverable: {RECOVER_HINT.format(bag=bag)}"
            raise OrchestratorError(f"{n} {how} during the run; last lines of {p.log_path}:\n{p.tail()}{hint}")


def run_variants(scenario: Scenario, jobs: Sequence[tuple[Variant, Path, Path]], progress: bool = True,
                 parallel: bool = False, on_done: Callable[[RunRecord], None] | None = None,
                 domain_id: int | None = None, **kw: Any) -> dict[str, RunRecord]:
    """Run (variant, run_dir, bag_dir) jobs: one after another, or all at once (parallel: each in a thread of
    its own and, as every run, in a ROS domain of its own; lockstep results do not depend on it). on_done(record)
    is called in the caller's thread as each run ends. kw: run_variant's. A failure or Ctrl-C in one run
    stops the others (each stops its processes) and is raised here.
    domain_id: every run in that ROS domain, one after another, the domain held from the first to the last
    (rosenv.claim_domain: ValueError, or DomainBusy if another process holds it, before anything starts)."""
    if domain_id is not None:
        if parallel and len(jobs) > 1:
            raise ValueError(f"domain {domain_id}: runs side by side need a domain each; run them one after another")
        with claim_domain(domain_id) as lease:
            return run_variants(scenario, jobs, progress=progress, parallel=False, on_done=on_done, domain=lease,
                                **kw)
    if not parallel or len(jobs) < 2:
        out = {}
        for v, run_dir, bag in jobs:
            out[v.name] = run_variant(scenario, v, run_dir, bag, progress=progress, **kw)
            if on_done:
                on_done(out[v.name])
        return out
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    cancel = threading.Event()
    out: dict[str, RunRecord] = {}
    with ThreadPoolExecutor(max_workers=len(jobs), thread_name_prefix="hogan-run") as pool:
        futs = {pool.submit(run_variant, scenario, v, run_dir, bag, progress=progress, cancel=cancel, **kw): v.name
                for v, run_dir, bag in jobs}
        pending = set(futs)
        try:
            while pending:
                done, pending = wait(pending, timeout=0.1, return_when=FIRST_COMPLETED)
                for f in done:
                    rec = f.result()  # a failed run raises here; the finally stops the others
                    out[rec.variant] = rec
                    if on_done:
                        on_done(rec)
        finally:
            cancel.set()  # a no-op for the runs that have ended
    return {v.name: out[v.name] for v, _, _ in jobs}


def run_scenario(scenario: Scenario, out_dir: Path, bags_dir: Path, progress: bool = True,
                 dds_interfaces: Sequence[str] = (), composition: str | None = None,
                 parallel: bool = False, record_in_process: bool | None = None,
                 domain_id: int | None = None, view_port: int | None = None) -> dict[str, RunRecord]:
    """Every variant of a scenario (dds_interfaces, composition, view_port: see run_variant; parallel, domain_id:
    run_variants)."""
    stamp = datetime.now().strftime("%Y_%m_%d-%H_%M_%S")
    jobs = [(v, Path(out_dir) / v.name, Path(bags_dir) / f"{scenario.name}_{v.name}_{stamp}")
            for v in scenario.variants]
    return run_variants(scenario, jobs, progress=progress, parallel=parallel, dds_interfaces=dds_interfaces,
                        composition=composition, record_in_process=record_in_process, domain_id=domain_id,
                        view_port=view_port)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hogan-run", description="Run a scenario on the real node graph and record bags.")
    ap.add_argument("scenario", nargs="?", help="scenario YAML (default: the paper's test task)")
    ap.add_argument("--out", default=str(REPO_ROOT / "results"), help="folder for logs and run files")
    ap.add_argument("--bags", default=str(REPO_ROOT / "bags"), help="folder for the rosbag2 folders")
    ap.add_argument("--quiet", action="store_true", help="no progress display")
    ap.add_argument("--composition", choices=COMPOSITIONS, default=None,
                    help="the nodes in one process on one executor (composed, lockstep only) or one process "
                         "per node (separate); default: the scenario's key, else separate")
    ap.add_argument("--parallel", action="store_true",
                    help="run the scenario's variants at once, each in a ROS domain of its own")
    ap.add_argument("--recorder-process", action="store_true",
                    help="composed: the recorder as a process of its own (default: in the composed process)")
    ap.add_argument("--dds-interfaces", default="", metavar="ADDR[,ADDR]",
                    help="multi-host mode: also open the nodes' DDS on these addresses of this machine "
                         "(default: loopback only; docs/multihost.md)")
    ap.add_argument("--domain-id", type=domain_id_arg, default=None, metavar="N",
                    help="run in ROS domain N (0-232; the variants one after another) instead of a free one leased "
                         "per run; refused (exit 2) while another run or test holds N")
    ap.add_argument("--view", nargs="?", type=int, const=VIEW_DEFAULT_PORT, default=None, metavar="PORT",
                    help="also run hogan-view, the live Foxglove WebSocket bridge, on 127.0.0.1:PORT (default "
                         f"{VIEW_DEFAULT_PORT}; docs/watching.md); with --parallel each variant needs its own: "
                         "use 0 (any free port, printed in the run's logs/view.log)")
    args = ap.parse_args(argv)
    if args.domain_id is not None and args.parallel:
        ap.error("--domain-id with --parallel: variants side by side need a domain each")
    try:
        from rig_bus.dds import parse_interfaces

        dds_interfaces = parse_interfaces(args.dds_interfaces or None)
    except ValueError as e:
        print(f"hogan-run: --dds-interfaces: {e}", file=sys.stderr)
        return 2
    try:
        sc = load_scenario(args.scenario)
        if args.composition == "composed" and sc.mode != "lockstep":
            raise ScenarioError(f"--composition composed: lockstep only; the scenario's mode is {sc.mode}")
        recs = run_scenario(sc, Path(args.out) / sc.name, Path(args.bags), progress=not args.quiet,
                            dds_interfaces=dds_interfaces, composition=args.composition, parallel=args.parallel,
                            record_in_process=False if args.recorder_process else None, domain_id=args.domain_id,
                            view_port=args.view)
    except ScenarioError as e:
        print(f"hogan-run: bad scenario: {e}", file=sys.stderr)
        return 2
    except DomainBusy as e:
        print(f"hogan-run: --domain-id: {e}", file=sys.stderr)
        return 2
    except OrchestratorError as e:
        print(f"hogan-run: run failed: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("hogan-run: interrupted; every node was stopped", file=sys.stderr)
        return 130
    for name, r in recs.items():
        print(f"{name}: bag {r.bag}  logs {r.run_dir / 'logs'}  ({r.wall_s:.1f} s wall)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
