"""The full node graph (rig_sim, trajectory_virtual, impedance_controller: three processes over DDS).

    .venv/bin/python benchmarks/bench_graph.py [--lockstep-s 5] [--realtime-s 60] [--only lockstep|111hz|1khz|profile]
    .venv/bin/python benchmarks/bench_graph.py --only sidebyside [--rounds 3]
    .venv/bin/python benchmarks/bench_graph.py --steps BASE_REV +REV1 +REV2 ... [--rounds 3]

- lockstep: the paper's test task, wall time against simulated time, and where a cycle's wall
  time goes, from DDS source timestamps of /clock, /virtual_position and /rig/torque_cmd;
- realtime at 111 Hz and 1 kHz: the rig's and the controller's period jitter, sample-to-torque
  latency and missed cycles;
- profile: cProfile of the lockstep loop with the three nodes in this process (one executor);
- sidebyside: `lockstep_bench` (a run with the probe, one with the /clock reader only, the rig core
  alone right after) over interleaved rounds, the 1-minute load beside each; `lockstep_bench(launch)`
  takes any launcher (probe -> GraphRun), e.g. a composed graph's;
- --steps: the same for source trees built from a base revision plus one commit at a time (the
  node processes run each tree's packages through PYTHONPATH): the per-step table of
  docs/benchmarks.md.

Method (the probe). An rclpy node in this process (the orchestrator's graph watcher) subscribes
to the graph's topics with a two-argument callback, so rclpy hands it each sample's DDS
MessageInfo: source_timestamp (when the publisher wrote it) and received_timestamp (when it
reached the probe), both on the system clock, which all processes share. Times taken from the
middleware do not depend on when the probe's own executor gets to run; the probe costs one
more reader per topic (one more delivery per message for each publisher) and its own CPU time
(reported, and in lockstep its effect on the wall time is measured with a run without it).
Latency = torque received at the probe - the sample's stamp (the rig's wall clock when it took
the A/D sample); the probe stands in for the rig as a reader of /rig/torque_cmd.
"""
from __future__ import annotations

import argparse
import contextlib
import cProfile
import io
import json
import math
import pstats
import resource
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from common import RssSampler, count_figure, figure, period_figure, scalar
from rig_bus import topics
from hogan_lab.running.graphwait import NotConnected, wait_connected
from hogan_lab.running.orchestrator import NODE_NAMES
from hogan_lab.running.process import NodeProcess, OrchestratorError, console_script
from hogan_lab.running.watch import GraphWatcher, graph_edges
from hogan_lab.base.nodeparams import write_params_file
from hogan_lab.base.rosenv import ensure_local_discovery, lease_domain, ros_env

CONNECT_TIMEOUT_S = 40.0  # processes start in 2-10 s on a loaded 2-core machine, then discovery

# The 1 kHz rig: cycle and delay 1 ms; 4 physics steps keep the default step (0.25 ms), and
# divide 1 ms into whole ns (the rig's validation).
RATE_1KHZ = {
    "rig": {"timing.cycle_s": 0.001, "timing.delay_s": 0.001, "physics.substeps": 4},
    "controller": {"rate_hz": 1000.0, "velocity_period_s": 0.001},
    "trajectory": {"rate_hz": 1000.0},
}
RATE_111HZ: dict[str, dict[str, Any]] = {"rig": {}, "controller": {}, "trajectory": {}}


@dataclass
class Probe:
    """Receive-side records of the graph's topics: (stamp ns, source ns, received ns) per message."""

    node: Any
    lockstep: bool
    clock_only: bool = False  # one reader on /clock only: the least a wall-time measurement needs
    data: dict[str, list] = field(default_factory=lambda: {k: [] for k in ("clock", "pots", "x0", "torque", "state")})
    stats: dict[str, dict] = field(default_factory=dict)
    subs: list = field(default_factory=list)

    def __post_init__(self) -> None:
        from geometry_msgs.msg import PointStamped
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray, String

        from rig_bus.stamp import parse_sample_label, to_ns
        from rig_bus.state_layout import STATE_FIELDS

        self._ct = list(STATE_FIELDS).index("compute_time")
        qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1000)
        d = self.data

        def stamped(key: str):
            def cb(msg, info) -> None:
                d[key].append((to_ns(msg.header.stamp), info["source_timestamp"], info["received_timestamp"]))
            return cb

        def on_clock(msg, info) -> None:
            d["clock"].append((to_ns(msg.clock), info["source_timestamp"], info["received_timestamp"]))

        def on_torque(msg, info) -> None:
            # the sample it answers (layout label sample_stamp_ns=<t_k>), 0 if it names none
            lab = msg.layout.dim[0].label if msg.layout.dim else ""
            k = parse_sample_label(lab) or 0
            d["torque"].append((k, info["source_timestamp"], info["received_timestamp"]))

        def on_state(msg, info) -> None:
            d["state"].append((msg.data[0], msg.data[self._ct], info["source_timestamp"]))

        def on_stats(name: str):
            def cb(msg) -> None:
                self.stats[name] = json.loads(msg.data)
            return cb

        n = self.node
        self.subs = [] if self.clock_only else [
            n.create_subscription(JointState, topics.JOINT_POTS, stamped("pots"), qos),
            n.create_subscription(PointStamped, topics.VIRTUAL_POSITION, stamped("x0"), qos),
            n.create_subscription(Float64MultiArray, topics.TORQUE_CMD, on_torque, qos),
            n.create_subscription(Float64MultiArray, topics.CONTROLLER_STATE, on_state, qos),
        ]
        if self.lockstep:
            self.subs.append(n.create_subscription(Clock, topics.CLOCK, on_clock, qos))
        for name, topic in (("rig_sim", topics.RIG_STATS), ("impedance_controller", topics.CONTROLLER_STATS)):
            n.create_subscription(String, topic, on_stats(name),
                                  QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.array(v, dtype=float if k == "state" else np.int64).reshape(-1, 3) for k, v in self.data.items()}


@dataclass
class GraphRun:
    """What one run of the graph gave: probe records, the nodes' last stats, RSS, times."""

    mode: str
    cycle_s: float
    wall_s: float  # from the start call to the rig's exit (or the wall limit)
    arrays: dict[str, np.ndarray]
    stats: dict[str, dict]
    rss: dict[str, dict]
    probe_cpu_s: float
    finished: bool  # the rig reached duration_s (False: stopped at the wall limit)
    graph_cpu_s: float = math.nan  # CPU s of the node processes from the start call to the rig's exit (/proc)


def _params(mode: str, over: dict[str, dict[str, Any]], duration_s: float) -> dict[str, dict[str, Any]]:
    lockstep = mode == "lockstep"
    # realtime: the rig runs until stopped, and the run lasts duration_s of wall time (a rig that
    # cannot keep up must not stretch the suite)
    rig = {**over.get("rig", {}), "mode": mode, "duration_s": float(duration_s) if lockstep else 0.0,
           "autostart": False,
           "exit_when_done": True, "use_sim_time": False}
    traj = {**over.get("trajectory", {}), "use_sim_time": lockstep}
    ctrl = {**over.get("controller", {}), "mode": mode, "use_sim_time": lockstep}
    return {"rig_sim": rig, "trajectory_virtual": traj, "impedance_controller": ctrl}


def run_graph(mode: str, duration_s: float, over: dict[str, dict[str, Any]] | None = None, probe: bool | str = True,
              rss_period_s: float | None = None, wall_limit_s: float | None = None,
              workdir: Path | None = None, composition: str = "separate") -> GraphRun:
    """Start the three nodes in a leased domain, connect, start the rig, record until it exits.

    probe: True (every topic), "clock" (lockstep: /clock only) or False (no probe at all).
    composition: "separate" (a process per node) or "composed" (hogan-composed: one process, process key
    "composed"; realtime: the rig's loop in a thread of its own).
    """
    over = over or RATE_111HZ
    params = _params(mode, over, duration_s)
    cycle_s = float(params["rig_sim"].get("timing.cycle_s", 0.009))
    tmp = tempfile.TemporaryDirectory(prefix=f"hogan-bench-{mode}-") if workdir is None else None
    wd = Path(workdir or tmp.name)
    limit = wall_limit_s if wall_limit_s is not None else (
        60.0 + 20.0 * duration_s if mode == "lockstep" else 30.0 + 1.5 * duration_s)
    try:
        with lease_domain() as lease:
            env = ros_env(lease.domain_id)
            files = {n: str(write_params_file(n, params[n], wd / "params" / f"{n}.yaml")) for n in NODE_NAMES}
            if composition == "composed":
                rig_key = "composed"
                argv = [console_script("hogan-composed"), "--ros-args"]
                for n in NODE_NAMES:
                    argv += ["--params-file", files[n]]
                procs = {rig_key: NodeProcess(rig_key, argv, wd / "logs" / "composed.log", env)}
            elif composition == "separate":
                rig_key = "rig_sim"
                procs = {n: NodeProcess(n, [console_script(n), "--ros-args", "--params-file", files[n]],
                                        wd / "logs" / f"{n}.log", env) for n in NODE_NAMES}
            else:
                raise ValueError(f"composition {composition!r}: expected separate or composed")
            watcher = None
            try:
                for p in procs.values():
                    p.start()
                watcher = GraphWatcher(lease.domain_id)
                pr = Probe(watcher.node, mode == "lockstep", clock_only=probe == "clock") if probe else None
                lockstep = mode == "lockstep"

                def alive() -> list[str]:
                    _alive(procs)
                    return []

                try:
                    wait_connected(watcher.node, watcher.spin, graph_edges(lockstep), CONNECT_TIMEOUT_S,
                                   own=pr.subs if pr is not None else (), check=alive)
                except NotConnected as exc:
                    raise OrchestratorError(str(exc)) from None
                sampler = RssSampler({n: p.proc.pid for n, p in procs.items()}, rss_period_s or 1.0)
                if rss_period_s:
                    sampler.__enter__()
                cpu0 = resource.getrusage(resource.RUSAGE_SELF)
                node_cpu0 = {n: _proc_cpu_s(p.proc.pid) for n, p in procs.items()}
                node_cpu = dict(node_cpu0)
                t0 = time.monotonic()
                watcher.call_start(CONNECT_TIMEOUT_S)
                finished = True
                while procs[rig_key].alive():
                    watcher.spin(0.05)
                    for n, p in procs.items():  # the last reading before each exits (the rig: within 50 ms)
                        node_cpu[n] = _proc_cpu_s(p.proc.pid) or node_cpu[n]
                    _alive(procs, exclude=(rig_key,))
                    if not lockstep and time.monotonic() - t0 >= duration_s:
                        break
                    if time.monotonic() - t0 > limit:
                        finished = False
                        break
                wall = time.monotonic() - t0
                if rss_period_s:
                    sampler.__exit__(None, None, None)
                if lockstep and finished and procs[rig_key].returncode != 0:
                    raise OrchestratorError(f"{rig_key} exited with code {procs[rig_key].returncode}:\n"
                                            f"{procs[rig_key].tail()}")
                drain = time.monotonic() + 1.0  # the last messages and the final stats
                while time.monotonic() < drain:
                    watcher.spin(0.02)
                cpu1 = resource.getrusage(resource.RUSAGE_SELF)
                cpu = (cpu1.ru_utime + cpu1.ru_stime) - (cpu0.ru_utime + cpu0.ru_stime)
            finally:
                for p in procs.values():
                    if p.alive():
                        p.stop()
                if watcher is not None:
                    watcher.close()
        arrays = pr.arrays() if pr is not None else {}
        graph_cpu = sum(node_cpu[n] - node_cpu0[n] for n in procs) if all(node_cpu0.values()) else math.nan
        return GraphRun(mode, cycle_s, wall, arrays, dict(pr.stats) if pr else {},
                        sampler.figures() if rss_period_s else {}, cpu, finished, graph_cpu)
    finally:
        if tmp is not None:
            tmp.cleanup()


def _proc_cpu_s(pid: int) -> float | None:
    """CPU s (user + system, every thread) process pid has used so far; None once it is gone (/proc)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    import os

    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _alive(procs: dict[str, NodeProcess], exclude: tuple[str, ...] = ()) -> None:
    for n, p in procs.items():
        if n not in exclude and p.returncode is not None:
            raise OrchestratorError(f"{n} exited with code {p.returncode} during the run:\n{p.tail()}")


def _first_per_stamp(a: np.ndarray) -> np.ndarray:
    """Rows of (stamp, src, recv) keeping the first message of each stamp (resends dropped), by stamp."""
    if a.size == 0:
        return a
    a = a[np.argsort(a[:, 1], kind="stable")]
    _, idx = np.unique(a[:, 0], return_index=True)
    return a[np.sort(idx)]


def analyse_lockstep(run: GraphRun) -> dict[str, Any]:
    """Speed-up and the cycle's wall time split at the DDS source timestamps, s."""
    A = run.arrays
    clk, x0, pots = (_first_per_stamp(A[k]) for k in ("clock", "x0", "pots"))
    stamps = np.intersect1d(np.intersect1d(clk[:, 0], x0[:, 0]), pots[:, 0])
    ci = {s: i for i, s in enumerate(clk[:, 0])}
    xi = {s: i for i, s in enumerate(x0[:, 0])}
    pi = {s: i for i, s in enumerate(pots[:, 0])}
    c_src = np.array([clk[ci[s], 1] for s in stamps], dtype=np.int64)
    x_src = np.array([x0[xi[s], 1] for s in stamps], dtype=np.int64)
    p_src = np.array([pots[pi[s], 1] for s in stamps], dtype=np.int64)
    tq = np.sort(A["torque"][:, 1])
    inputs = np.maximum(x_src, p_src)
    j = np.searchsorted(tq, inputs, side="right")
    ok = j < tq.size
    t_src = np.where(ok, tq[np.minimum(j, tq.size - 1)], -1)
    k = np.arange(stamps.size - 1)
    good = ok[:-1] & (t_src[:-1] < c_src[1:])  # the answer came before the next /clock
    k = k[good]
    ns = 1e-9
    ct = A["state"][:, 1]
    n_cyc = stamps.size
    span = (c_src[-1] - c_src[0]) * ns if n_cyc > 1 else float("nan")
    figs = {
        "speedup": scalar((n_cyc - 1) * run.cycle_s / span, "sim s / wall s", n_cyc - 1,
                          label="simulated time / wall time, first to last /clock (probe attached)"),
        "cycle": figure((c_src[1:] - c_src[:-1]) * ns, "s", label="/clock to next /clock (wall)"),
        "rig_publish": figure((p_src - c_src) * ns, "s", label="/clock publish to /rig/joint_pots publish (rig)"),
        "clock_to_x0": figure((x_src - c_src) * ns, "s",
                              label="/clock to /virtual_position publish (DDS + trajectory)"),
        "x0_to_torque": figure((t_src[k] - inputs[k]) * ns, "s",
                               label="last input published to /rig/torque_cmd publish (DDS + controller)"),
        "torque_to_clock": figure((c_src[k + 1] - t_src[k]) * ns, "s",
                                  label="torque publish to next /clock (DDS + rig: command, physics, sample)"),
        "law_in_node": figure(ct, "s", label="impedance_law in the controller node (state compute_time)"),
        "resends": scalar(float(run.stats.get("rig_sim", {}).get("resends", len(A["clock"]) - clk.shape[0])),
                          "messages", max(1, n_cyc), label="/clock resent by the rig (lockstep.resend_s)"),
        "probe_cpu": scalar(run.probe_cpu_s / run.wall_s, "CPU s / wall s", 1, label="the probe's own CPU share"),
    }
    return {"figures": figs, "wall_s": run.wall_s, "cycles": int(n_cyc), "rig_stats": run.stats.get("rig_sim", {}),
            "controller_stats": run.stats.get("impedance_controller", {})}


def analyse_realtime(run: GraphRun) -> dict[str, Any]:
    """Period jitter, latency and missed cycles of a realtime run, s.

    Each torque names the sample it answers (its layout label sample_stamp_ns): that pairs it with
    its sample even when the controller answers late or gives a sample up (a state, no torque).
    """
    A = run.arrays
    T = run.cycle_s
    ns = 1e-9
    pots = A["pots"][np.argsort(A["pots"][:, 1], kind="stable")]
    p_stamp, p_src = pots[:, 0], pots[:, 1]
    st = A["state"][np.argsort(A["state"][:, 2], kind="stable")]
    # the pots sample each torque names, else -1 (e.g. the controller's watchdog zero torque)
    tq = A["torque"][np.argsort(A["torque"][:, 1], kind="stable")]
    n = len(tq)
    order = np.argsort(p_stamp)
    idx = np.searchsorted(p_stamp[order], tq[:, 0]) if p_stamp.size else np.zeros(n, np.int64)
    idx = np.clip(idx, 0, max(p_stamp.size - 1, 0))
    if p_stamp.size:
        best = np.where(p_stamp[order][idx] == tq[:, 0], order[idx], -1)
    else:
        best = np.full(n, -1)
    ans = best >= 0
    first = np.zeros(p_stamp.size, bool)
    _, uniq = np.unique(best[ans], return_index=True)
    ai = np.flatnonzero(ans)[uniq]  # the first answer to each sample
    first[best[ai]] = True
    lo, hi = (p_src[0], p_src[-1] + int(2 * T * 1e9)) if p_src.size else (0, 0)
    run_tq = tq[(tq[:, 1] > lo) & (tq[:, 1] < hi)]  # before the start the controller's watchdog sends zeros
    rig = run.stats.get("rig_sim", {})
    cycles = int(rig.get("cycles", 0))
    missed = int(rig.get("commands_missed", 0))
    figs = {
        "rig_period": period_figure(np.diff(p_src) * ns, T),
        "controller_period": period_figure(np.diff(run_tq[:, 1]) * ns, T),
        "latency": figure((tq[ai, 2] - p_stamp[best[ai]]) * ns, "s",
                          label="A/D sample stamp to its torque received (probe as the rig's stand-in)"),
        "controller_reaction": figure((tq[ai, 1] - p_src[best[ai]]) * ns, "s",
                                      label="/rig/joint_pots publish to its /rig/torque_cmd publish"),
        "law_in_node": figure(st[:, 1], "s", label="impedance_law in the controller node (compute_time)"),
        "missed": count_figure(missed, cycles),
        "unanswered_at_probe": count_figure(int((~first).sum()), int(p_stamp.size), "samples"),
        "realtime_factor": scalar((p_src.size - 1) * T / ((p_src[-1] - p_src[0]) * ns) if p_src.size > 1 else math.nan,
                                  "sim s / wall s", max(int(p_src.size) - 1, 0),
                                  label="rig cycles x T / wall time (1 = keeps real time)"),
        "probe_cpu": scalar(run.probe_cpu_s / run.wall_s, "CPU s / wall s", 1, label="the probe's own CPU share"),
    }
    figs["missed"]["label"] = "commands not there at the D/A instant (rig_sim stats commands_missed / cycles)"
    figs["unanswered_at_probe"]["label"] = "samples whose torque never reached the probe"
    return {"figures": figs, "wall_s": run.wall_s, "finished": run.finished, "rig_stats": rig,
            "controller_stats": run.stats.get("impedance_controller", {})}


@contextlib.contextmanager
def _inprocess_graph(sim_s: float):
    """The three nodes in this process on one executor, lockstep for sim_s simulated; yields (rig, executor)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from impedance_controller.node import ImpedanceControllerNode
    from rig_sim.node import RigNode
    from trajectory_virtual.node import TrajectoryVirtualNode

    with lease_domain() as lease:
        ctx = rclpy.context.Context()
        ensure_local_discovery()
        rclpy.init(context=ctx, domain_id=lease.domain_id)
        nodes = []
        try:
            sim = Parameter("use_sim_time", value=True)
            rig = RigNode(context=ctx, parameter_overrides=[Parameter("autostart", value=True),
                                                            Parameter("duration_s", value=float(sim_s))])
            nodes = [rig, TrajectoryVirtualNode(context=ctx, parameter_overrides=[sim]),
                     ImpedanceControllerNode(context=ctx, parameter_overrides=[sim])]
            ex = SingleThreadedExecutor(context=ctx)
            for n in nodes:
                ex.add_node(n)
            yield rig, ex
        finally:
            for n in nodes:
                n.destroy_node()
            rclpy.try_shutdown(context=ctx)


def profile_lockstep(sim_s: float, top: int = 25) -> dict[str, Any]:
    """cProfile of the lockstep loop: the three nodes in this process on one executor, sim_s simulated."""
    with _inprocess_graph(sim_s) as (rig, ex):
        prof = cProfile.Profile()
        t0 = time.perf_counter()
        prof.enable()
        rig.run(ex)
        prof.disable()
        wall = time.perf_counter() - t0
        cycles = rig.counters["cycles"]
    st = pstats.Stats(prof)
    rows = []
    for (fn, line, name), (cc, nc, tt, ct, _) in st.stats.items():  # type: ignore[attr-defined]
        rows.append({"function": f"{Path(fn).name}:{line}({name})", "ncalls": int(nc), "tottime_s": tt, "cumtime_s": ct,
                     "tottime_per_cycle_s": tt / max(cycles, 1), "cumtime_per_cycle_s": ct / max(cycles, 1)})
    by_tot = sorted(rows, key=lambda r: -r["tottime_s"])[:top]
    by_cum = sorted(rows, key=lambda r: -r["cumtime_s"])[:top]

    def cum(pattern: str) -> float:
        return max((r["cumtime_s"] for r in rows if pattern in r["function"]), default=0.0) / max(cycles, 1)

    parts = {k: cum(p) for k, p in (
        ("rig advance_cycle (physics)", "rig.py:173(advance_cycle)"),
        ("rig _publish_sample (7 messages)", "(_publish_sample)"),
        ("controller _on_input (read, cycle core, 2 publishes)", "(_on_input)"),
        ("impedance_law", "(impedance_law)"),
        ("trajectory _on_clock", "(_on_clock)"),
        ("executor spin_once (wait + dispatch)", "(spin_once)"),
    )}
    text = io.StringIO()
    pstats.Stats(prof, stream=text).sort_stats("tottime").print_stats(top)
    return {"figures": {"cycles": scalar(cycles, "cycles", cycles, label=f"profiled lockstep cycles ({sim_s:g} s sim)"),
                        "wall_per_cycle": scalar(wall / max(cycles, 1), "s", cycles,
                                                 label="wall per cycle under the profiler (inflated by it)")},
            "per_cycle_cumtime_s": parts, "top_tottime": by_tot, "top_cumtime": by_cum, "text": text.getvalue()}


def lockstep_inprocess(sim_s: float, default_event_handlers: bool = True) -> float:
    """Wall s per cycle of the lockstep loop, three nodes in this process, no profiler.

    default_event_handlers=False is a what-if for the fix proposed in docs/benchmarks.md: every
    publisher and subscription is created without rclpy's default QoS-event handlers, so each
    executor wait has fewer waitables to build and poll (the nodes' code is not changed: the
    defaults of Node.create_publisher / create_subscription are patched for this call only).
    """
    from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
    from rclpy.node import Node

    orig = Node.create_publisher, Node.create_subscription
    if not default_event_handlers:
        def pub(self, *a, **kw):
            kw.setdefault("event_callbacks", PublisherEventCallbacks(use_default_callbacks=False))
            return orig[0](self, *a, **kw)

        def sub(self, *a, **kw):
            kw.setdefault("event_callbacks", SubscriptionEventCallbacks(use_default_callbacks=False))
            return orig[1](self, *a, **kw)
        Node.create_publisher, Node.create_subscription = pub, sub
    try:
        with _inprocess_graph(sim_s) as (rig, ex):
            t0 = time.perf_counter()
            rig.run(ex)
            return (time.perf_counter() - t0) / max(rig.counters["cycles"], 1)
    finally:
        Node.create_publisher, Node.create_subscription = orig


# ---- the lockstep bench for any launcher, side by side with the rig core alone ---------------------------
Launch = Callable[[Any], GraphRun]  # probe (True, "clock" or False) -> one lockstep run of the graph


def separate_launcher(sim_s: float) -> Launch:
    """The graph as three processes (the console scripts), lockstep, sim_s simulated."""
    return lambda probe: run_graph("lockstep", sim_s, probe=probe)


def bare_speedup(run: GraphRun) -> dict[str, Any]:
    """Speed-up and cycle of a run with the /clock reader only (probe="clock"): the graph's own figure."""
    clk = _first_per_stamp(run.arrays["clock"])
    d = np.diff(clk[:, 1]) * 1e-9
    return {"speedup_no_probe": scalar(d.size * run.cycle_s / float(d.sum()) if d.size else math.nan,
                                       "sim s / wall s", int(d.size),
                                       label="simulated / wall time, first to last /clock, /clock reader only"),
            "cycle_no_probe": figure(d, "s", label="/clock to next /clock, /clock reader only"),
            "per_cpu_s": scalar((d.size + 1) * run.cycle_s / run.graph_cpu_s, "sim s / CPU s", int(d.size) + 1,
                                label="simulated time / CPU time of the three node processes, /clock reader only")}


def rig_core_speedup(sim_s: float = 3.0) -> float:
    """The limit beside it: the rig core alone (benchmarks/bench_rig.py), sim s per wall s."""
    import bench_rig
    from rig_sim.config import RigConfig

    return bench_rig.bench_core(RigConfig.default(), sim_s)


def lockstep_bench(launch: Launch, core_sim_s: float = 3.0) -> dict[str, Any]:
    """One lockstep measurement of a launcher: a run with the probe (the per-leg split), a run with
    the /clock reader only (the speed-up that counts), and the rig core alone right after (its limit)."""
    out = analyse_lockstep(launch(True))
    out["figures"].update(bare_speedup(launch("clock")))
    core = rig_core_speedup(core_sim_s)
    out["figures"]["rig_core"] = scalar(core, "sim s / wall s", 1, label="the rig core alone (bench_rig), same moment")
    out["figures"]["of_core"] = scalar(out["figures"]["speedup_no_probe"]["value"] / core, "1", 1,
                                       label="graph speed-up (no probe) / rig core speed-up")
    return out


STEP_KEYS = ("speedup_no_probe", "per_cpu_s", "cycle_no_probe", "speedup", "cycle", "clock_to_x0", "x0_to_torque",
             "torque_to_clock", "rig_publish", "rig_core")


def side_by_side(launchers: dict[str, Launch], rounds: int = 3, log: Callable[[str], None] = print,
                 setup: dict[str, Callable[[], Any]] | None = None) -> dict[str, Any]:
    """Every launcher measured `rounds` times, interleaved (the machine's load drifts), with the
    1-minute load beside each; per launcher the medians over the rounds of each figure's value/median/p99."""
    import os

    rows: dict[str, list[dict[str, Any]]] = {k: [] for k in launchers}
    for r in range(rounds):
        for name, launch in launchers.items():
            ctx = setup[name]() if setup and name in setup else contextlib.nullcontext()
            with ctx:
                load = os.getloadavg()[0]
                f = lockstep_bench(launch)["figures"]
            row = {"load": load}
            for k in STEP_KEYS:
                row[k] = f[k].get("value", f[k].get("median"))
                if "p99" in f[k]:
                    row[k + "_p99"] = f[k]["p99"]
            rows[name].append(row)
            log(f"round {r + 1}/{rounds} {name}: " + " ".join(f"{k}={v:.4g}" for k, v in row.items()))
    summary = {name: {k: float(np.median([x[k] for x in rs])) for k in rs[0]} for name, rs in rows.items() if rs}
    return {"rounds": rows, "median": summary}


def step_trees(spec: list[str], root: Path) -> dict[str, Path]:
    """Source trees for a per-step table: spec[0] is a git revision (the base: its src/ and lab/), each
    further `+REV` adds that commit's changes under src/ to the tree before it (so the steps are one
    change each on the same base, whatever else the repository gained meanwhile); a directory is
    measured as it is (it must hold src/ and lab/), and the next +REV builds on the last tree of revisions."""
    import shutil
    import subprocess

    repo = Path(__file__).resolve().parent.parent
    trees: dict[str, Path] = {}
    prev: Path | None = None
    for i, item in enumerate(spec):
        dest = root / f"step{i}"
        if Path(item).is_dir():  # an intermediate tree: shown, not built on
            trees[f"{i}:{Path(item).name}"] = Path(item)
            continue
        if item.startswith("+"):
            if prev is None:
                raise ValueError(f"{item}: a +REV step needs a base before it")
            shutil.copytree(prev, dest)
            patch = subprocess.run(["git", "-C", str(repo), "show", "--format=", item[1:], "--", "src"],
                                   check=True, capture_output=True).stdout
            subprocess.run(["patch", "-s", "-p1", "-d", str(dest)], input=patch, check=True)
            rev = item[1:]
        else:
            dest.mkdir(parents=True)
            arch = subprocess.run(["git", "-C", str(repo), "archive", item, "src", "lab"], check=True,
                                  capture_output=True).stdout
            subprocess.run(["tar", "-x", "-C", str(dest)], input=arch, check=True)
            rev = item
        subj = subprocess.run(["git", "-C", str(repo), "log", "-1", "--format=%h %s", rev], check=True,
                              capture_output=True, text=True).stdout.strip()
        trees[f"{i}:{subj[:60]}"] = dest
        prev = dest
    return trees


@contextlib.contextmanager
def _python_path(tree: Path):
    """The node processes started meanwhile take their packages from `tree` (this process keeps its own)."""
    import os

    old = os.environ.get("PYTHONPATH")
    pkgs = [tree / "src" / p for p in ("rig_sim", "rig_bus", "impedance_controller", "trajectory_virtual")]
    os.environ["PYTHONPATH"] = ":".join(map(str, [*pkgs, tree / "lab"])) + (f":{old}" if old else "")
    try:
        yield
    finally:
        if old is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = old


def steps_table(res: dict[str, Any]) -> list[str]:
    """Markdown rows of a per-step table (side_by_side over step_trees)."""
    med = res["median"]
    first = next(iter(med.values()))
    lines = ["| step | speed-up (no probe) | per CPU s (no probe) | cycle median / p99 (no probe) | speed-up (probe) | "
             "clock_to_x0 | x0_to_torque | torque_to_clock | rig core | load |", "|---" * 10 + "|"]
    for name, m in med.items():
        gain = m["speedup_no_probe"] / first["speedup_no_probe"]
        lines.append(f"| {name} | {m['speedup_no_probe']:.2f}x ({gain:.2f}) | {m['per_cpu_s']:.2f}x "
                     f"| {m['cycle_no_probe'] * 1e3:.2f} / {m['cycle_no_probe_p99'] * 1e3:.2f} ms "
                     f"| {m['speedup']:.2f}x | {m['clock_to_x0'] * 1e3:.2f} ms | {m['x0_to_torque'] * 1e3:.2f} ms "
                     f"| {m['torque_to_clock'] * 1e3:.2f} ms | {m['rig_core']:.1f}x | {m['load']:.2f} |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lockstep-s", type=float, default=5.0, help="simulated s of the lockstep run")
    ap.add_argument("--realtime-s", type=float, default=60.0, help="s of each realtime run")
    ap.add_argument("--only", choices=("lockstep", "111hz", "1khz", "profile", "whatif", "sidebyside"), default=None)
    ap.add_argument("--steps", nargs="+", metavar="REV", default=None,
                    help="per-step table: a base revision, then +REV for each commit added on top (step_trees)")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (--steps, --only sidebyside)")
    args = ap.parse_args()
    res = {}
    if args.steps:
        with tempfile.TemporaryDirectory(prefix="hogan-steps-") as tmp:
            trees = step_trees(args.steps, Path(tmp))
            launch = separate_launcher(args.lockstep_s)
            out = side_by_side({n: launch for n in trees}, args.rounds,
                               setup={n: (lambda t=t: _python_path(t)) for n, t in trees.items()})
        print("\n".join(steps_table(out)))
        return
    if args.only == "sidebyside":
        out = side_by_side({"separate": separate_launcher(args.lockstep_s)}, args.rounds)
        print("\n".join(steps_table(out)))
        return
    if args.only == "whatif":  # alternate, 3 pairs: the machine's load drifts
        rows = {True: [], False: []}
        for _ in range(3):
            for d in (True, False):
                rows[d].append(lockstep_inprocess(min(args.lockstep_s, 2.0), d))
        for d, xs in rows.items():
            print(f"default QoS-event handlers {'on ' if d else 'off'}: wall per cycle "
                  + " ".join(f"{x * 1e3:.3f}" for x in xs) + f" ms (median {np.median(xs) * 1e3:.3f} ms)")
        return
    if args.only in (None, "lockstep"):
        res["lockstep"] = analyse_lockstep(run_graph("lockstep", args.lockstep_s))
    if args.only in (None, "111hz"):
        res["realtime_111hz"] = analyse_realtime(run_graph("realtime", args.realtime_s, RATE_111HZ))
    if args.only in (None, "1khz"):
        res["realtime_1khz"] = analyse_realtime(run_graph("realtime", args.realtime_s, RATE_1KHZ))
    if args.only in (None, "profile"):
        res["profile"] = profile_lockstep(min(args.lockstep_s, 2.0))
    for sec, r in res.items():
        print(f"## {sec}")
        for name, f in r["figures"].items():
            vals = {k: v for k, v in f.items() if isinstance(v, float)}
            print(f"  {name:22s} n={f['n_samples']:<6d} " + " ".join(f"{k}={v:.4g}" for k, v in vals.items()))
    if "profile" in res:
        print(res["profile"]["text"])


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    main()
