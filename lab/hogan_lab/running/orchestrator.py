"""Launch-free orchestrator: runs a scenario on the real node graph, one process per node or composed.

Each run gets a ROS_DOMAIN_ID of its own and loopback-only discovery, waits until the
graph is connected (matched endpoints, not sleeps), starts the rig, shows progress,
stops every node with SIGINT, checks exit codes and keeps each node's log. Anything
that goes wrong stops the run with the reason and the tail of the guilty node's log.
Composed (scenario key `composition`, hogan-composed): the three nodes in one process and,
by default, the recorder with them; that process then starts its rig itself once its
recorder has every topic (no watcher of ours to discover it), unless a hook
(before_start/on_started) must run in between. Variants may run side by side (run_variants).
The child processes are running.process's, the graph watcher and the progress line running.watch's.
"""
from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from contextlib import nullcontext
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from rig_bus import topics
from rig_bus.dds import parse_interfaces
from rig_sim.config import RigConfig
from rig_sim.mechanism import absolute_inertias
from hogan_lab.bags.recorder import NODE_NAME as RECORDER_NODE
from hogan_lab.base.nodeparams import barrier_mounted, write_params_file
from hogan_lab.base.rosenv import (DomainBusy, DomainLease, claim_domain, domain_id_arg, lease_domain,
                                  multihost_dds_env, ros_env)
from hogan_lab.running.graphwait import NotConnected, wait_connected
from hogan_lab.running.process import NodeProcess, OrchestratorError, check_alive, console_script, exit_description
from hogan_lab.running.scenario import (BUILTIN_CONTROLLER, COMPOSITIONS, Scenario, ScenarioError, Variant,
                                        load_scenario)
from hogan_lab.running.watch import GraphWatcher, Progress, graph_edges
from hogan_lab.viewing.bridge import DEFAULT_PORT as VIEW_DEFAULT_PORT

REPO_ROOT = Path(__file__).resolve().parents[3]
NODE_NAMES = ("rig_sim", "trajectory_virtual", BUILTIN_CONTROLLER)
COMPOSED = "composed"  # the process key (and log name) of a composed graph (hogan-composed)
RUN_START = topics.RUN_START  # realtime only
RECORDED_TOPICS = topics.RECORDED  # RUN_START added in realtime, CLOCK left out there
# impedance_controller's own topics: not recorded (nor waited for) with another controller.
CONTROLLER_OWN_TOPICS = (topics.CONTROLLER_STATE, topics.CONTROLLER_STATS)
CONNECT_TIMEOUT_S = 30.0
DRAIN_S = 1.0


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
    if variant.foreign_controller:  # only then: an impedance_controller run's record names no command line
        cfg["variant"].update(controller_argv=list(variant.controller_argv), controller_node=variant.controller_node)
    try:  # the rig's absolute inertias from its parts, so a reader need not recompute them
        known = set(RigConfig.default().to_dict())
        rc = RigConfig.from_dict({k: v for k, v in variant.rig.items() if k in known})
        names = ("i11_kgm2", "i22_kgm2", "i12_kgm2")
        cfg["rig_derived"] = {
            "absolute_inertias": dict(zip(names, map(float, absolute_inertias(rc)))),
            "absolute_inertias_with_tip": dict(zip(names, map(float, absolute_inertias(rc, include_tip=True)))),
        }
    except ValueError as e:  # derived numbers are a convenience, not the record
        cfg["rig_derived_error"] = repr(e)
    return cfg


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


@dataclass
class _Plan:
    """One variant's run laid out before any process starts: how the processes are composed, the nodes'
    parameters (written to run_dir/params) and where the bag, the run's configuration and the ready file go."""

    composition: str
    composed: bool
    in_proc: bool  # the recorder inside the composed process
    self_start: bool  # the composed process starts its rig itself (no watcher of ours)
    lockstep: bool
    run_dir: Path
    bag: Path
    rig: dict[str, Any]
    cname: str  # the controller's node name
    params: dict[str, Path]
    cfg_file: Path
    ready: Path

    @property
    def rig_key(self) -> str:
        """The process whose exit ends the run."""
        return COMPOSED if self.composed else "rig_sim"


def _plan(scenario: Scenario, variant: Variant, run_dir: Path, bag_dir: Path, composition: str | None,
          record_in_process: bool | None, hooks: bool, extra_env: Mapping[str, str] | None) -> _Plan:
    """Check the run's options, write the nodes' parameter files and run_config.json (hooks: a before_start
    or on_started hook must run between "connected" and "started")."""
    leased = sorted(k for k in (extra_env or {}) if k.startswith(("ROS_", "RMW_", "FASTRTPS_", "FASTDDS_")))
    if leased:
        raise OrchestratorError(f"extra_env {leased}: the run sets the ROS and DDS variables itself (loopback, "
                                "a leased domain)")
    composition = composition or scenario.composition or "separate"
    if composition not in COMPOSITIONS:
        raise OrchestratorError(f"composition {composition!r}: expected one of {COMPOSITIONS}")
    composed = composition == "composed"
    # The recorder must outlive every node it records: with a foreign controller (its own process, stopped
    # after the composed one has exited) it runs as a process of its own unless asked otherwise.
    in_proc = composed and (record_in_process or (record_in_process is None and not variant.foreign_controller))
    # Composed with the recorder inside and no hook to run between "connected" and "started": the process
    # starts its rig itself once its recorder is ready (autostart; composed.py waits for the recorder).
    self_start = in_proc and not hooks
    run_dir = Path(run_dir)
    bag = Path(bag_dir)
    if bag.exists():
        raise OrchestratorError(f"bag folder {bag} exists already; nothing overwritten")
    run_dir.mkdir(parents=True, exist_ok=True)
    lockstep = scenario.mode == "lockstep"
    rig = dict(variant.rig, mode=scenario.mode, duration_s=scenario.duration_s, autostart=self_start,
               exit_when_done=True)
    # The rig's own check, on top of the graph wait: the recorder's readiness is what its readers see, and
    # discovery is not symmetric, so the rig waits until it sees them too; then sample 0 reaches them.
    rig["start.wait_for_readers"] = f"trajectory_virtual,{RECORDER_NODE}" if not lockstep else RECORDER_NODE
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
    return _Plan(composition, composed, in_proc, self_start, lockstep, run_dir, bag, rig, cname, params,
                 cfg_file, ready)


def _processes(plan: _Plan, variant: Variant, env: dict[str, str],
               view_port: int | None) -> tuple[dict[str, NodeProcess], list[str]]:
    """The run's processes, not started (recorder, composed graph or one per node, view), and the nodes
    inside the composed process ([] when separate)."""
    run_dir, bag, ready, cname = plan.run_dir, plan.bag, plan.ready, plan.cname
    markers = bool(plan.rig.get("markers", True))
    mounted = barrier_mounted(plan.rig)
    rec_argv = recorder_argv(bag, ready, plan.cfg_file, plan.lockstep, markers,
                             controller_topics=not variant.foreign_controller, barrier_mounted=mounted)
    procs: dict[str, NodeProcess] = {}
    if not plan.in_proc:
        procs["recorder"] = NodeProcess("recorder", rec_argv, run_dir / "logs" / "recorder.log", env)
    members = [n for n in ("rig_sim", "trajectory_virtual", cname)
               if not (n == cname and variant.foreign_controller)] if plan.composed else []
    if plan.composed:
        argv = [console_script("hogan-composed"), "--nodes", ",".join(members)]
        if plan.in_proc:  # hogan-record's options, as hogan-composed names them
            argv += ["--record", str(bag), "--record-ready-file", str(ready), "--record-config-json",
                     str(plan.cfg_file), "--record-topics", *recorded_topics(
                         plan.lockstep, markers, not variant.foreign_controller, mounted)]
        argv.append("--ros-args")
        for n in members:
            argv += ["--params-file", str(plan.params[n])]
        procs[COMPOSED] = NodeProcess(COMPOSED, argv, run_dir / "logs" / f"{COMPOSED}.log", env)
    for n in ("rig_sim", "trajectory_virtual", cname):
        if n in members:
            continue
        exe = list(variant.controller_argv) if n == cname and variant.foreign_controller else [console_script(n)]
        procs[n] = NodeProcess(n, exe + ["--ros-args", "--params-file", str(plan.params[n])],
                               run_dir / "logs" / f"{n}.log", env)
    if view_port is not None:
        procs["view"] = NodeProcess("view", view_argv(view_port, run_dir / "view.ready"),
                                    run_dir / "logs" / "view.log", env)
    return procs, members


def _check_cancel(cancel: threading.Event | None) -> None:
    if cancel is not None and cancel.is_set():
        raise KeyboardInterrupt  # the caller's interrupt, seen in this thread: the finally stops every process


@dataclass
class _Run:
    """A run under way: its processes, the watcher (None while none is needed), exit codes and phases."""

    plan: _Plan
    procs: dict[str, NodeProcess]
    cancel: threading.Event | None
    t_start: float  # monotonic s, before the processes start
    watcher: GraphWatcher | None = None
    codes: dict[str, int | None] = field(default_factory=dict)
    phases: dict[str, float] = field(default_factory=dict)

    def _check(self, exclude: tuple[str, ...] = ()) -> None:
        _check_cancel(self.cancel)
        check_alive(self.procs, exclude=exclude, bag=self.plan.bag)

    def start_processes(self) -> None:
        for p in self.procs.values():
            p.start()

    def wait_for_graph(self, domain_id: int) -> None:
        """Until the graph is connected and the recorder ready (CONNECT_TIMEOUT_S); OrchestratorError else."""
        deadline = time.monotonic() + CONNECT_TIMEOUT_S
        if self.plan.self_start:
            self._wait_for_recorder(deadline)
        else:
            self.watcher = GraphWatcher(domain_id)
            self._wait_connected(deadline)
        self.phases["start_to_connected"] = time.monotonic() - self.t_start

    def _wait_for_recorder(self, deadline: float) -> None:
        # The composed process checks its own graph (one participant: the recorder sees every
        # publisher at once) and starts the rig when its recorder is ready: no watcher, whose DDS
        # discovery of the process takes 0.2-0.5 s, and now and then ~3 s (a missed initial
        # announcement waits for the next periodic one).
        while not self.plan.ready.exists():
            self._check()
            if time.monotonic() > deadline:
                raise OrchestratorError(f"graph not connected after {CONNECT_TIMEOUT_S:.0f} s: "
                                        "the recorder never reported ready")
            time.sleep(0.01)
        self.phases["start_to_recorder_ready"] = time.monotonic() - self.t_start  # = connected: the process's own check

    def _wait_connected(self, deadline: float) -> None:
        def recorder_ready() -> list[str]:
            self._check()
            if not self.plan.ready.exists():
                return ["the recorder never reported ready"]
            self.phases.setdefault("start_to_recorder_ready", time.monotonic() - self.t_start)
            return []

        try:
            wait_connected(self.watcher.node, self.watcher.spin, graph_edges(self.plan.lockstep, self.plan.cname),
                           max(0.0, deadline - time.monotonic()), check=recorder_ready)
        except NotConnected as exc:
            raise OrchestratorError(str(exc)) from None

    def start_rig(self, before_start: Callable[[dict[str, NodeProcess]], None] | None,
                  on_started: Callable[[dict[str, NodeProcess]], None] | None) -> float:
        """The hooks around the rig's start call (none when it starts itself); the monotonic s of the start."""
        if before_start:
            before_start(self.procs)
        if self.watcher is not None:
            self.watcher.call_start(CONNECT_TIMEOUT_S)
        t_go = time.monotonic()
        if on_started:
            on_started(self.procs)
        return t_go

    def wait_for_end(self, t_go: float, bar: Progress, duration_s: float, limit_s: float) -> None:
        """Until the rig's process exits (the run's duration done), every other process alive meanwhile, within
        limit_s of wall time; OrchestratorError if one dies or the rig's process fails."""
        rig_key = self.plan.rig_key
        run_deadline = time.monotonic() + limit_s
        while self.procs[rig_key].alive():
            _check_cancel(self.cancel)
            if self.watcher is not None:
                self.watcher.spin(0.05)
                bar.update(self.watcher.sim_t if self.plan.lockstep else time.monotonic() - self.t_start)
            else:
                time.sleep(0.01)
            check_alive(self.procs, exclude=(rig_key,), bag=self.plan.bag)
            if time.monotonic() > run_deadline:
                raise OrchestratorError(f"run did not finish within {limit_s:.0f} s of wall time")
        self.phases["stepping"] = time.monotonic() - t_go
        rc = self.procs[rig_key].returncode
        if rc != 0:
            raise OrchestratorError(f"{rig_key} {exit_description(rc)} during the run; last lines of "
                                    f"{self.procs[rig_key].log_path}:\n{self.procs[rig_key].tail()}")
        bar.done(duration_s)

    def stop_in_order(self) -> None:
        """After the rig's exit: the producers flush to the recorder together, then the recorder and the view
        stop; OrchestratorError if any of them exits non-zero."""
        t_stop = time.monotonic()
        if not self.plan.composed:
            drain = time.monotonic() + DRAIN_S  # let the recorder take the last messages off the wire
            while time.monotonic() < drain:
                self.watcher.spin(0.05)
        # composed: the process flushed every node (all readers acknowledged) before it exited, so the
        # recorder, stopped next, drains what it holds (until 0.1 s without a message)
        procs = self.procs
        self.codes[self.plan.rig_key] = procs[self.plan.rig_key].returncode
        producers = [n for n in (self.plan.cname, "trajectory_virtual") if n in procs]
        for n in producers:  # they flush to the recorder at the same time
            procs[n].interrupt()
        for n in (*producers, "recorder", "view"):
            if n in procs:
                self.codes[n] = procs[n].stop()
        self.phases["stop"] = time.monotonic() - t_stop
        bad = {n: c for n, c in self.codes.items() if c != 0}
        if bad:
            n = next(iter(bad))
            raise OrchestratorError(f"{n} exited with code {bad[n]} when stopped:\n{procs[n].tail()}")

    def stop_all(self) -> None:
        """Every process still running stopped (the run failed or was interrupted), every log closed, the
        watcher closed. Producers first, the recorder last: it must take every message they sent."""
        for n in (COMPOSED, "rig_sim", "trajectory_virtual", self.plan.cname, "recorder", "view"):
            if n not in self.procs:
                continue
            if self.procs[n].alive():
                self.codes.setdefault(n, self.procs[n].stop())
            else:
                self.procs[n].stop()  # closes its log file
        if self.watcher is not None:
            self.watcher.close()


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
    plan = _plan(scenario, variant, run_dir, bag_dir, composition, record_in_process,
                 hooks=before_start is not None or on_started is not None, extra_env=extra_env)
    t_start = time.monotonic()
    with (nullcontext(domain) if domain is not None else lease_domain()) as lease:
        dds_vars = multihost_dds_env(dds_interfaces, plan.run_dir / "fastdds_multihost.xml") if dds_interfaces else None
        env = ros_env(lease.domain_id, dds_vars=dds_vars)
        env.update(extra_env or {})
        procs, members = _processes(plan, variant, env, view_port)
        run = _Run(plan, procs, cancel, t_start)
        try:
            run.start_processes()
            run.wait_for_graph(lease.domain_id)
            t_go = run.start_rig(before_start, on_started)
            bar = Progress(variant.name, scenario.duration_s, enabled=progress, tty=None if cancel is None else False)
            limit = wall_timeout_s if wall_timeout_s is not None else 60.0 + 20.0 * scenario.duration_s
            run.wait_for_end(t_go, bar, scenario.duration_s, limit)
            run.stop_in_order()
        finally:
            run.stop_all()
    logs = {n: p.log_path for n, p in procs.items()}
    for n in members:  # each node's log: the composed process's (its lines carry the node's name)
        logs[n] = procs[COMPOSED].log_path
    return RunRecord(variant.name, plan.bag, plan.run_dir, logs, run.codes, time.monotonic() - t_start,
                     lease.domain_id, plan.composition, run.phases)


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
    ap.add_argument("-o", "--out", default=str(REPO_ROOT / "results"), help="folder for logs and run files")
    ap.add_argument("--bags", default=str(REPO_ROOT / "bags"), help="folder for the rosbag2 folders")
    ap.add_argument("-q", "--quiet", action="store_true", help="no progress display")
    ap.add_argument("--composition", choices=COMPOSITIONS, default=None,
                    help="the nodes in one process (composed; realtime: the rig's loop in a thread of its own) "
                         "or one process per node (separate); default: the scenario's key, else separate")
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
        dds_interfaces = parse_interfaces(args.dds_interfaces or None)
    except ValueError as e:
        print(f"hogan-run: --dds-interfaces: {e}", file=sys.stderr)
        return 2
    try:
        sc = load_scenario(args.scenario)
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
