"""The node graph across hosts: network namespaces on this machine joined by veth pairs.

Layout (hogan_lab.running.netns, three namespaces and a bridge in a fourth, 192.0.2.0/24 = TEST-NET-1):

    rig (192.0.2.1): rig_sim, the recorder, the start/graph coordinator
    ctl (192.0.2.2): impedance_controller
    trj (192.0.2.3): trajectory_virtual

so every topic the controller reads or writes crosses a veth. Processes in the namespaces run
in the project's multi-host mode (rig_bus.dds: UDPv4 on 127.0.0.1 and the host's own address
only) without shared memory: Fast DDS would otherwise be free to use its shared-memory
transport between processes of one machine (/dev/shm is common to all namespaces) and the
"network" would carry discovery only. The interface counters prove that the data went over
the veths.

Every process runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (the project's rule 1); across
the namespaces discovery is unicast to the other hosts' addresses (ROS_STATIC_PEERS, which rmw
adds as initial peers under LOCALHOST), never multicast.

1. lockstep, 1.5 s simulated, once on one host (root namespace, loopback, shared memory: the
   project's normal run) and once across the namespaces: the sampled data are equal bit for bit.
2. realtime, 10 s at 111 Hz, both ways: the sample-to-torque latency seen on the rig's host,
   p50/p99, is printed (no timing threshold: the machine is shared).
3. tc netem (delay and loss) where the kernel has it; skipped with the reason where not.
4. exposure: an intruder in another namespace, on the same domain with static peers
   at the bench's address and rmw's default transports, neither discovers the graph nor gets a
   torque command in under the defaults, and datagrams it sends to the graph's send sockets
   (0.0.0.0 / the bench's address, opened by rmw's transport) are never read; with the
   orchestrator's multi-host mode it discovers the graph and its torques get in.

Needs root and `ip netns`; skipped with the reason otherwise. Run by hand:

    sudo .venv/bin/python -m pytest tests/test_multihost.py -s

The module is also the coordinator run inside the rig's namespace (`python test_multihost.py
coordinate ...`): it waits for the graph, then calls /rig_sim/start when told to.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import select
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hogan_lab.running import netns
from hogan_lab.running.watch import GRAPH
from hogan_lab.base.rosenv import lease_domain, multihost_dds_env, ros_env
from rig_bus.stamp import to_ns

VENV_PY = Path(sys.executable)
CYCLE_S = 0.009  # the rig's default cycle T (rig_sim.yaml timing.cycle_s)
LOCKSTEP_S = 1.5  # simulated s: 167 samples, free motion; enough to compare, short enough to run twice
REALTIME_S = 10.0  # wall s at 111 Hz: ~1100 samples, enough for a p99 of ~11 samples above it
NETEM_S = 5.0
NETEM_DELAY_MS = 20.0  # one way, controller -> rig: a lower bound of the sample-to-torque latency
NETEM_LOSS_PCT = 2.0
CONNECT_TIMEOUT_S = 60.0  # 5 processes start on 2 shared cores, then discovery
DRAIN_S = 1.0
STOP_TIMEOUT_S = 10.0
PLACEMENT = {"rig_sim": "rig", "recorder": "rig", "coordinator": "rig",
             "impedance_controller": "ctl", "trajectory_virtual": "trj"}
# Who must see whom before the rig may start: topic -> (publisher, subscribers).
# The orchestrator's graph (one place) plus the recorder on every sampled topic and the controller's state.
EDGES = {t: (pub, subs + (("hogan_recorder",) if t != "/clock" else ())) for t, (pub, subs) in GRAPH.items()}
EDGES["/impedance_controller/state"] = ("impedance_controller", ("hogan_recorder",))
SAMPLED = ("/rig/joint_pots", "/rig/joystick", "/rig/torque_cmd", "/virtual_position")


# ============================================================================== pure parts (no root)

def test_plan_gives_each_host_an_address_of_the_test_range_and_a_bridge_for_three():
    t = netns.plan(("rig", "ctl", "trj"), prefix="hgmh42")
    assert [h.netns for h in t.hosts] == ["hgmh42-rig", "hgmh42-ctl", "hgmh42-trj"]
    assert [h.address for h in t.hosts] == ["192.0.2.1", "192.0.2.2", "192.0.2.3"]
    assert t.switch == "hgmh42-sw"
    assert t.static_peers("ctl") == "192.0.2.1;192.0.2.3"
    assert t.host("rig").exec_argv(["x", "-y"]) == ["ip", "netns", "exec", "hgmh42-rig", "x", "-y"]
    assert netns.plan(("a", "b"), prefix="hgmh1").switch is None  # two hosts: one veth pair


@pytest.mark.parametrize("kw, match", [
    ({"subnet": "10.200.1.0/24"}, "subnet"),  # private: could collide with a real network
    ({"subnet": "192.168.7.0/24"}, "subnet"),
    ({"subnet": "192.0.2.1/24"}, "subnet"),  # host bits set
    ({"subnet": "192.0.2.0/31"}, "subnet"),  # too few addresses for 3 hosts
    ({"hosts": ("rig",)}, "hosts"),
    ({"hosts": ("rig", "rig")}, "hosts"),
    ({"hosts": ("rig", "Ctl")}, "hosts"),
    ({"hosts": ("rig", "controller1")}, "hosts"),  # 'v-controller1' > 15 chars
    ({"prefix": "hogan-1"}, "prefix"),
])
def test_plan_refuses_bad_input_naming_it(kw, match):
    with pytest.raises(ValueError, match=match):
        netns.plan(**{"hosts": ("rig", "ctl", "trj"), "prefix": "hgmh1", **kw})


def test_link_local_subnet_is_accepted():
    t = netns.plan(("a", "b"), prefix="hgmh1", subnet="169.254.77.0/24")
    assert [h.address for h in t.hosts] == ["169.254.77.1", "169.254.77.2"]


def _synthetic_probe(named: bool) -> dict[str, list]:
    """10 samples 9 ms apart; each answered 1.0 ms after it was written, received 0.5 ms later;
    one watchdog answer in between (stamped with a time that is no sample's)."""
    t0, ms = 1_700_000_000_000_000_000, 1_000_000
    pots, tau, state = [], [], []
    for k in range(10):
        st = t0 + 9 * k * ms
        pots.append((st, st + 20_000, st + 300_000))  # written 20 us after the stamp
        w = st + 20_000 + ms
        tau.append((w, w + ms // 2, st if named else -1))
        state.append((st * 1e-9, w + 5_000))
        if k == 4:  # a watchdog answer
            tau.append((w + 3 * ms, w + 4 * ms, w + 3 * ms if named else -1))
            state.append(((w + 3 * ms) * 1e-9, w + 3 * ms + 5_000))
    return {"pots": pots, "torque": tau[::-1], "state": state}  # order of arrival must not matter


@pytest.mark.parametrize("named", [True, False])
def test_realtime_latency_pairs_each_torque_with_its_sample(named):
    lat = realtime_latency(_synthetic_probe(named))
    assert lat["n"] == 10 and lat["samples"] == 10  # the watchdog answer names no sample: dropped
    for part, want in (("out", 1.0), ("back", 0.5), ("total", 1.5)):
        assert lat[f"{part}_min_ms"] == pytest.approx(want) and lat[f"{part}_max_ms"] == pytest.approx(want)


# ============================================================================== the launcher

@dataclass
class Run:
    """One run of the graph: its bag, per-host interface counter deltas, logs."""

    bag: Path
    logs: dict[str, Path]
    traffic: dict[str, dict[str, int]] = field(default_factory=dict)  # host -> counter deltas during the run
    wall_s: float = 0.0
    probe: dict[str, list] = field(default_factory=dict)  # the coordinator's probe records (see coordinate)
    idle: dict[str, dict[str, int]] = field(default_factory=dict)  # host -> counter deltas, graph connected, rig idle


def _tail(path: Path, n: int = 25) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return "(no log)"


def _node_params(mode: str, duration_s: float) -> dict[str, dict[str, Any]]:
    lockstep = mode == "lockstep"
    return {
        "rig_sim": {"mode": mode, "duration_s": duration_s, "autostart": False, "exit_when_done": True,
                    "use_sim_time": False},  # the rig owns /clock
        "trajectory_virtual": {"use_sim_time": lockstep},
        "impedance_controller": {"mode": mode, "use_sim_time": lockstep},
    }


def host_env(domain: int, topo: netns.Topology | None, host: str | None, discovery: str,
             work: Path) -> dict[str, str]:
    """Environment of a process on `host`.

    One host (topo None): the project's default, loopback only with shared memory. Across the
    namespaces: the multi-host mode of rig_bus.dds for the host's own address, UDP only (the
    namespaces share /dev/shm; the data must cross the veths); discovery 'static' = unicast to
    the other hosts' addresses (LOCALHOST + ROS_STATIC_PEERS; the only one rule 1 leaves: no
    multicast). The profile goes to work/dds/.
    """
    if topo is None:
        return ros_env(domain)
    if discovery != "static":
        raise ValueError(f"discovery: {discovery!r} is not 'static' (LOCALHOST has no multicast discovery)")
    h = topo.host(host)
    peers = topo.static_peers(host).split(";")
    dds_vars = multihost_dds_env([h.address], work / "dds" / f"{host}_{discovery}.xml", peers, shm=False)
    return ros_env(domain, dds_vars=dds_vars)


def run_graph(work: Path, mode: str, duration_s: float, topo: netns.Topology | None,
              discovery: str = "static", idle_s: float = 0.0) -> Run:
    """Start the graph (placed on `topo`'s hosts, or all in this namespace), run it, return the bag.

    The rig starts only when every edge of EDGES is matched (seen from the rig's host) and the
    recorder is ready, so that no sample is lost to discovery (lockstep must be reproducible).
    Across the namespaces every process runs in multi-host mode, UDP only (host_env). idle_s > 0:
    the connected graph is left idle that long first, and the veth traffic of that wait (discovery
    and heartbeats only) goes into run.idle: the background the data must stand out from.
    """
    from hogan_lab.running.orchestrator import RECORDED_TOPICS
    from hogan_lab.running.process import NodeProcess, console_script
    from hogan_lab.base.nodeparams import write_params_file

    work.mkdir(parents=True, exist_ok=True)
    lockstep = mode == "lockstep"
    params = _node_params(mode, duration_s)
    pfiles = {n: write_params_file(n, p, work / "params" / f"{n}.yaml") for n, p in params.items()}
    cfg = work / "run_config.json"
    cfg.write_text(json.dumps({"rig": params["rig_sim"], "trajectory": params["trajectory_virtual"],
                               "controller": params["impedance_controller"],
                               "multihost": {"placement": PLACEMENT if topo else "one host",
                                             "discovery": discovery if topo else "localhost",
                                             "subnet": topo.subnet if topo else None}}))
    ready = work / "recorder.ready"
    bag = work / "bag"
    argv = {n: [console_script(n), "--ros-args", "--params-file", str(pfiles[n])] for n in pfiles}
    # The recorder is ready once every topic it records is matched: no /clock in realtime.
    topics = [t for t in RECORDED_TOPICS if lockstep or t != "/clock"]
    argv["recorder"] = [console_script("hogan-record"), "-o", str(bag), "--ready-file", str(ready),
                        "--config-json", str(cfg), "--topics", *topics, *(["--use-sim-time"] if lockstep else [])]
    argv["coordinator"] = [str(VENV_PY), str(Path(__file__).resolve()), "coordinate", "--ready", str(ready),
                           "--mode", mode, "--timeout", str(CONNECT_TIMEOUT_S),
                           "--probe-out", str(work / "probe.json")]
    run = Run(bag, {n: work / "logs" / f"{n}.log" for n in argv})
    with lease_domain() as lease:
        procs: dict[str, NodeProcess] = {}
        coord: subprocess.Popen | None = None
        try:
            for n in ("recorder", "rig_sim", "impedance_controller", "trajectory_virtual"):
                h = PLACEMENT[n]
                env = host_env(lease.domain_id, topo, h, discovery, work)
                cmd = topo.host(h).exec_argv(argv[n]) if topo else argv[n]
                procs[n] = NodeProcess(n, cmd, run.logs[n], env)
                procs[n].start()
            h = PLACEMENT["coordinator"]
            cmd = topo.host(h).exec_argv(argv["coordinator"]) if topo else argv["coordinator"]
            run.logs["coordinator"].parent.mkdir(parents=True, exist_ok=True)
            with open(run.logs["coordinator"], "wb") as clog:
                coord = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=clog,
                                         env=host_env(lease.domain_id, topo, h, discovery, work),
                                         start_new_session=True)
            _expect(coord, "connected", CONNECT_TIMEOUT_S + 10.0, procs, run.logs["coordinator"])
            before = {h.name: netns.counters_all(h) for h in topo.hosts} if topo else {}
            if idle_s > 0 and topo:
                time.sleep(idle_s)  # a measurement window, not a wait for discovery
                after = {h.name: netns.counters_all(h) for h in topo.hosts}
                run.idle = {h: {k: after[h][k] - before[h][k] for k in after[h]} for h in after}
                before = after
            t0 = time.monotonic()
            coord.stdin.write(b"go\n")
            coord.stdin.flush()
            _expect(coord, "started", CONNECT_TIMEOUT_S, procs, run.logs["coordinator"])
            limit = 60.0 + 20.0 * duration_s if lockstep else 30.0 + 2.0 * duration_s
            while procs["rig_sim"].alive():
                _check_alive(procs, exclude=("rig_sim",))
                if time.monotonic() - t0 > limit:
                    raise AssertionError(f"rig_sim did not finish in {limit:.0f} s of wall time:\n"
                                         f"{procs['rig_sim'].tail()}")
                time.sleep(0.1)  # polling a child's exit, not waiting for discovery
            run.wall_s = time.monotonic() - t0
            assert procs["rig_sim"].returncode == 0, f"rig_sim exited {procs['rig_sim'].returncode}:\n" \
                                                     f"{procs['rig_sim'].tail()}"
            time.sleep(DRAIN_S)  # as the orchestrator does: the recorder takes the last messages off the wire
            coord.stdin.write(b"stop\n")
            coord.stdin.flush()
            _expect(coord, "done", 30.0, procs, run.logs["coordinator"])
            run.probe = json.loads((work / "probe.json").read_text())
            if topo:
                after = {h.name: netns.counters_all(h) for h in topo.hosts}
                run.traffic = {h: {k: after[h][k] - before[h][k] for k in after[h]} for h in after}
            for n in ("impedance_controller", "trajectory_virtual", "recorder"):
                rc = procs[n].stop(STOP_TIMEOUT_S)
                assert rc == 0, f"{n} exited {rc} when stopped:\n{procs[n].tail()}"
        finally:
            if coord is not None and coord.poll() is None:
                coord.kill()
                coord.wait(5)
            for p in procs.values():
                if p.alive():
                    p.stop(3.0)
    return run


def _check_alive(procs: dict, exclude: tuple[str, ...] = ()) -> None:
    for n, p in procs.items():
        if n not in exclude and p.returncode is not None:
            raise AssertionError(f"{n} exited {p.returncode} during the run:\n{p.tail()}")


def _expect(coord: subprocess.Popen, word: str, timeout_s: float, procs: dict, log: Path) -> str:
    """The coordinator's next stdout line, which must start with `word`."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        _check_alive(procs, exclude=() if word == "connected" else ("rig_sim",))
        r, _, _ = select.select([coord.stdout], [], [], 0.2)
        if r:
            line = coord.stdout.readline().decode(errors="replace").strip()
            if line.startswith(word):
                return line
            raise AssertionError(f"coordinator said {line!r}, expected {word!r}:\n{_tail(log)}")
        if coord.poll() is not None:
            raise AssertionError(f"coordinator exited {coord.returncode} before {word!r}:\n{_tail(log)}")
    raise AssertionError(f"coordinator: no {word!r} within {timeout_s:.0f} s:\n{_tail(log)}")


def coordinate(argv: list[str]) -> int:
    """Inside the rig's namespace: the graph check, the start call, and the latency probe.

    Waits for every edge, the recorder and its own probe readers; says 'connected'; on 'go'
    starts the rig and says 'started'; records what the probe sees until 'stop', then writes
    --probe-out (JSON) and says 'done'.

    The probe (as in benchmarks/bench_graph.py) takes the middleware's MessageInfo:
    received_timestamp (when DDS handed the sample to this process, on the system clock that
    every namespace shares) and source_timestamp (when the publisher wrote it), so the
    executor's own delays do not enter the numbers.
    """
    ap = argparse.ArgumentParser()
    ap.add_argument("--ready", required=True)
    ap.add_argument("--mode", required=True)
    ap.add_argument("--timeout", type=float, required=True)
    ap.add_argument("--probe-out", required=True)
    a = ap.parse_args(argv)
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from hogan_lab.running.graphwait import NotConnected, wait_connected
    from hogan_lab.running.watch import GraphWatcher

    w = GraphWatcher(int(os.environ["ROS_DOMAIN_ID"]))
    rec: dict[str, list] = {"pots": [], "torque": [], "state": []}
    qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1000)

    def on_pots(m, info) -> None:
        st = m.header.stamp
        rec["pots"].append((to_ns(st), info["source_timestamp"], info["received_timestamp"]))

    def on_torque(m, info) -> None:  # the sample it answers, if the controller names it (-1: not named)
        label = m.layout.dim[0].label if m.layout.dim else ""
        named = label.startswith("sample_stamp_ns=") and label[len("sample_stamp_ns="):].isdigit()
        rec["torque"].append((info["source_timestamp"], info["received_timestamp"],
                              int(label[len("sample_stamp_ns="):]) if named else -1))

    def on_state(m, info) -> None:  # data[0] is the stamp of the sample answered, s
        rec["state"].append((float(m.data[0]) if len(m.data) else float("nan"), info["source_timestamp"]))

    subs = [w.node.create_subscription(JointState, "/rig/joint_pots", on_pots, qos),
            w.node.create_subscription(Float64MultiArray, "/rig/torque_cmd", on_torque, qos),
            w.node.create_subscription(Float64MultiArray, "/impedance_controller/state", on_state, qos)]
    try:
        edges = {t: e for t, e in EDGES.items() if a.mode == "lockstep" or t != "/clock"}
        try:
            wait_connected(w.node, w.spin, edges, a.timeout, own=subs,
                           check=lambda: [] if Path(a.ready).exists() else ["recorder not ready"])
        except NotConnected as exc:
            print(f"failed: {exc}", flush=True)
            return 1
        print("connected", flush=True)
        sys.stdin.readline()
        print(f"started {w.call_start(a.timeout)}", flush=True)
        while True:
            w.spin(0.02)
            if select.select([sys.stdin], [], [], 0.0)[0] and sys.stdin.readline().startswith("stop"):
                break
        end = time.monotonic() + 0.5  # what DDS already delivered
        while time.monotonic() < end:
            w.spin(0.02)
        Path(a.probe_out).write_text(json.dumps(rec))
        print("done", flush=True)
        return 0
    finally:
        w.close()


# ============================================================================== bag analysis

def sampled_data(bag_path: Path) -> dict[str, dict[str, np.ndarray]]:
    """The sampled data of a lockstep bag: one entry per stamp (the rig's resends carry the same data).

    A resent sample whose data differ from the first is an error: it would make "the first" arbitrary.
    """
    from hogan_lab.bags.bagio import open_bag

    bag = open_bag(bag_path)
    out: dict[str, dict[str, np.ndarray]] = {}
    for topic in SAMPLED:
        a = bag.to_arrays(topic)
        fields = {"/rig/joint_pots": ("position",), "/rig/joystick": ("force", "torque_z"),
                  "/virtual_position": ("xy",), "/rig/torque_cmd": ("data",)}[topic]
        if "stamp_ns" not in a:  # the torque has no stamp: the controller answers each sample once
            out[topic] = {f: a[f] for f in fields}
            continue
        _, first = np.unique(a["stamp_ns"], return_index=True)
        first.sort()
        for f in fields:
            by_stamp = dict(zip(a["stamp_ns"][first].tolist(), a[f][first]))
            for s, v in zip(a["stamp_ns"].tolist(), a[f]):
                assert np.array_equal(v, by_stamp[s]), f"{bag_path}: {topic} resent stamp {s} ns with other {f}"
        out[topic] = {"stamp_ns": a["stamp_ns"][first], **{f: a[f][first] for f in fields}}
    return out


def _first_difference(a: np.ndarray, b: np.ndarray) -> str:
    if a.shape != b.shape:
        return f"shapes {a.shape} vs {b.shape}"
    i = int(np.argwhere(a != b)[0][0])
    return f"first at row {i}: {a[i]!r} vs {b[i]!r}"


def realtime_latency(probe: dict[str, list]) -> dict[str, float]:
    """Sample-to-torque latency at the rig's host, ms, from the probe's DDS time stamps (see coordinate).

    A torque whose layout label names its sample (``sample_stamp_ns=``, docs/architecture.md)
    is paired by that stamp. Otherwise it is paired with the state message the controller published right after it (one
    thread, torque then state per answer): in the merged order of source time stamps, a state
    pairs with the message just before it when that is a torque (a reader matched later than
    the other misses some first messages, so counting would shift the pairs). The state's stamp
    is the stamp of the A/D sample answered, which names the pots message. total = torque
    received by the probe on the rig's host - pots written by the rig; out = torque written by
    the controller - pots written (the way out and the controller's cycle); back = torque
    received - torque written (the way back). All on the one system clock. The pots' own
    receive time at the probe is not the reference: on a loaded machine the probe's DDS thread
    takes a sample up to several ms after the controller has answered it (measured: -7 ms).
    Watchdog answers (stamped with the controller's clock, no such sample) drop out.
    """
    pots = np.array(probe["pots"], dtype=np.int64).reshape(-1, 3)
    tau = np.array(probe["torque"], dtype=np.int64).reshape(-1, 3)
    st_stamp = np.array([r[0] for r in probe["state"]], dtype=np.float64)  # s (as the controller sends it)
    st_src = np.array([r[1] for r in probe["state"]], dtype=np.int64)  # ns: int, float64 would round to 256 ns
    assert len(pots) > 1 and len(tau) > 0 and len(st_src) > 0, f"probe saw {len(pots)} samples, {len(tau)} torques"
    tau = tau[np.argsort(tau[:, 0], kind="stable")]
    if np.any(tau[:, 2] >= 0):
        tau = tau[tau[:, 2] >= 0]
        st_ns = tau[:, 2]
    else:  # an older controller: pair each state with the torque written just before it
        o = np.argsort(st_src, kind="stable")
        st_stamp, st_src = st_stamp[o], st_src[o]
        prev = np.concatenate(([np.iinfo(np.int64).min], st_src[:-1]))
        j = np.searchsorted(tau[:, 0], st_src, side="right") - 1  # the last torque written before each state
        paired = (j >= 0) & (tau[np.maximum(j, 0), 0] > prev)  # and no other state in between
        tau, st_stamp = tau[j[paired]], st_stamp[paired]
        st_ns = np.round(st_stamp * 1e9).astype(np.int64)  # float s: ~0.25 us resolution at today's epoch
    n = len(st_ns)
    order = np.argsort(pots[:, 0])
    ps, written = pots[order, 0], pots[order, 1]
    i = np.clip(np.searchsorted(ps, st_ns), 1, len(ps) - 1)
    i = np.where(np.abs(ps[i - 1] - st_ns) < np.abs(ps[i] - st_ns), i - 1, i)
    ok = np.abs(ps[i] - st_ns) < 1000  # 1 us: far below the 9 ms between samples, above the float rounding
    total = (tau[:n, 1][ok] - written[i[ok]]) * 1e-6
    out = (tau[:n, 0][ok] - written[i[ok]]) * 1e-6
    back = (tau[:n, 1][ok] - tau[:n, 0][ok]) * 1e-6
    res: dict[str, float] = {"n": int(ok.sum()), "answers": int(n), "samples": int(len(ps))}
    for k, v in (("total", total), ("out", out), ("back", back)):
        res.update({f"{k}_p50_ms": float(np.percentile(v, 50)), f"{k}_p99_ms": float(np.percentile(v, 99)),
                    f"{k}_min_ms": float(v.min()), f"{k}_max_ms": float(v.max())})
    return res


def last_stats(bag_path: Path, topic: str) -> dict[str, Any]:
    from hogan_lab.bags.bagio import open_bag

    msgs = list(open_bag(bag_path).messages(topic))
    return json.loads(msgs[-1][1].data) if msgs else {}


# ============================================================================== fixtures

def _skip_reason() -> str | None:
    if sys.platform != "linux":
        return "network namespaces are Linux only"
    return netns.unavailable_reason()


@pytest.fixture(scope="module")
def hosts():
    """Three host namespaces and a bridge (made for this module, removed after it, even on failure)."""
    why = _skip_reason()
    if why:
        pytest.skip(f"multi-host test needs network namespaces: {why}")
    with netns.namespaces(("rig", "ctl", "trj")) as topo:
        for h in topo.hosts:
            # Nothing may leave: only lo and eth0, no default route, only the test subnet and multicast.
            assert netns.interfaces(h.netns) == ["lo", h.ifname], f"{h.netns}: unexpected interfaces"
            dsts = {r["dst"] for r in netns.routes(h.netns)}
            assert dsts == {topo.subnet, "224.0.0.0/4"}, f"{h.netns}: routes {dsts}"
        yield topo


def test_stale_namespaces_of_a_dead_run_are_removed_and_live_ones_kept():
    """A killed run leaves '<prefix>-*' behind: the next run removes them, never a live run's."""
    why = _skip_reason()
    if why:
        pytest.skip(f"needs network namespaces: {why}")
    dead = subprocess.Popen(["true"])
    dead.wait()  # its pid is free now (reuse within this test is as unlikely as it is harmless)
    stale, live = f"{netns.NAME_ROOT}{dead.pid}-rig", f"{netns.NAME_ROOT}{os.getppid()}-rig"
    for ns in (stale, live):
        subprocess.run(["ip", "netns", "add", ns], check=True)
    try:
        removed = netns.cleanup_stale()
        left = netns.list_namespaces()
        assert stale in removed and stale not in left
        assert live in left, "the namespace of a live process was removed"
    finally:
        for ns in (stale, live):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def _report(capsys, text: str) -> None:
    with capsys.disabled():
        print("\n" + text)


# ============================================================================== the graph across hosts

@pytest.mark.graph
@pytest.mark.timeout(300)
def test_lockstep_across_namespaces_equals_one_host_bit_for_bit(hosts, tmp_path, capsys):
    discovery = "static"  # LOCALHOST + ROS_STATIC_PEERS: unicast to the other hosts (rule 1: no multicast)
    one = run_graph(tmp_path / "one_host", "lockstep", LOCKSTEP_S, None)
    multi = run_graph(tmp_path / "multi_host", "lockstep", LOCKSTEP_S, hosts, discovery)
    a, b = sampled_data(one.bag), sampled_data(multi.bag)
    n = len(a["/rig/joint_pots"]["stamp_ns"])
    # a run that reached its duration holds every sample t_k = k T <= duration_s
    assert n >= int(LOCKSTEP_S / CYCLE_S), f"one-host run has {n} samples"
    assert len(a["/rig/torque_cmd"]["data"]) >= n - 1, "the controller answered too few samples"
    for topic in SAMPLED:
        for f in a[topic]:
            assert np.array_equal(a[topic][f], b[topic][f]), \
                f"{topic} {f}: one host vs across namespaces differ, {_first_difference(a[topic][f], b[topic][f])}"
    # The data crossed the veths: the rig's host received every torque and every controller
    # state (one datagram each at least: separate writers, synchronous publication), the
    # controller's host every pots, joystick and x0 sample. Discovery and heartbeats alone
    # send a few packets per second, far below 2-3 per 9 ms cycle.
    tr = multi.traffic
    n_tau = len(b["/rig/torque_cmd"]["data"])
    assert tr["rig"]["rx_packets"] >= 2 * n_tau, \
        f"rig host received {tr['rig']['rx_packets']} packets for {n_tau} torques"
    assert tr["ctl"]["rx_packets"] >= 3 * n, \
        f"controller host received {tr['ctl']['rx_packets']} packets for {n} samples"
    assert tr["ctl"]["tx_packets"] >= 2 * n_tau, f"controller host sent {tr['ctl']['tx_packets']} packets"
    rows = [f"lockstep {LOCKSTEP_S:g} s simulated, {n} samples, {n_tau} torques: equal bit for bit "
            f"({', '.join(SAMPLED)})",
            f"  one host: {one.wall_s:.1f} s wall; across namespaces ({discovery} discovery, UDPv4 only): "
            f"{multi.wall_s:.1f} s wall",
            "  veth traffic during the run (host: rx packets/bytes, tx packets/bytes):"]
    rows += [f"    {h}: {t['rx_packets']}/{t['rx_bytes']}  {t['tx_packets']}/{t['tx_bytes']}" for h, t in tr.items()]
    _report(capsys, "\n".join(rows))


def _stale_answers(bag_path: Path) -> int:
    """Zero-torque answers for stale inputs while the rig ran (the controller's watchdog also
    answers at 111 Hz before the rig starts; those are not counted)."""
    from hogan_lab.bags.bagio import open_bag

    bag = open_bag(bag_path)
    ps = bag.to_arrays("/rig/joint_pots")["stamp"]
    col = bag.to_arrays("/impedance_controller/state")["columns"]
    during = (col["stamp"] >= ps.min()) & (col["stamp"] <= ps.max())
    return int(np.nansum(col["stale"][during]))


def _latency_row(label: str, lat: dict[str, float]) -> str:
    return (f"  {label:<34} {lat['total_p50_ms']:6.2f} {lat['total_p99_ms']:6.2f} {lat['total_max_ms']:7.2f}"
            f"   {lat['out_p50_ms']:6.2f} {lat['out_p99_ms']:6.2f} {lat['back_p50_ms']:6.2f} {lat['back_p99_ms']:6.2f}"
            f"   {lat['n']:5d}/{lat['samples']}")


@pytest.mark.graph
@pytest.mark.timeout(300)
def test_realtime_latency_added_by_the_link_is_reported(hosts, tmp_path, capsys):
    one = run_graph(tmp_path / "one_host", "realtime", REALTIME_S, None)
    multi = run_graph(tmp_path / "multi_host", "realtime", REALTIME_S, hosts, "static")
    res = {}
    for label, run in (("one host (loopback, SHM)", one), ("across namespaces (static peers)", multi)):
        lat = realtime_latency(run.probe)
        # The controller answers each sample it receives; at 111 Hz on a loaded machine a few
        # may be overtaken by the next (the rig holds the newest command): 90 % is the floor.
        assert lat["n"] >= 0.9 * lat["samples"], f"{label}: only {lat['n']} of {lat['samples']} samples answered"
        # Causality on one clock: a torque cannot be written before its sample, nor received before written.
        assert lat["out_min_ms"] > 0.0 and lat["back_min_ms"] > 0.0, f"{label}: acausal time stamps {lat}"
        res[label] = lat
    n = res["across namespaces (static peers)"]["n"]
    assert multi.traffic["rig"]["rx_packets"] >= n, f"rig host received {multi.traffic['rig']['rx_packets']} packets"
    a, b = res["one host (loopback, SHM)"], res["across namespaces (static peers)"]
    rows = [f"realtime {REALTIME_S:g} s at 111 Hz: sample-to-torque latency at the rig's host, ms "
            "(probe: DDS receive/source time stamps)",
            f"  {'':<34} {'p50':>6} {'p99':>6} {'max':>7}   {'out50':>6} {'out99':>6} {'back50':>6} {'back99':>6}"
            "   answered/samples"]
    rows += [_latency_row(k, v) for k, v in res.items()]
    rows.append(f"  added by the link: p50 {b['total_p50_ms'] - a['total_p50_ms']:+.2f} ms, "
                f"p99 {b['total_p99_ms'] - a['total_p99_ms']:+.2f} ms")
    rows.append("  UDP datagrams dropped on receipt during the run (host: in_errors/rcvbuf_errors, veth rx_dropped): "
                + ", ".join(f"{h} {t['udp_in_errors']}/{t['udp_rcvbuf_errors']}, {t['rx_dropped']}"
                            for h, t in multi.traffic.items()))
    for label, run in (("one host", one), ("across", multi)):
        st = last_stats(run.bag, "/rig_sim/stats")
        rows.append(f"  {label}: rig cycles {st.get('cycles')}, D/A instants without a new command "
                    f"{st.get('commands_missed')}, late {st.get('commands_late')}, watchdog trips "
                    f"{st.get('watchdog_trips')}; controller stale answers while running {_stale_answers(run.bag)}")
    _report(capsys, "\n".join(rows))


@pytest.mark.graph
@pytest.mark.timeout(300)
def test_netem_delay_and_loss_on_the_controller_link(hosts, tmp_path, capsys):
    ctl = hosts.host("ctl")
    why = netns.netem_unavailable_reason(ctl)
    if why:
        pytest.skip(f"tc netem part skipped: {why} (this kernel has no sch_netem)")
    netns.netem(ctl, ["delay", f"{NETEM_DELAY_MS:g}ms", "loss", f"{NETEM_LOSS_PCT:g}%"])
    try:
        run = run_graph(tmp_path / "netem", "realtime", NETEM_S, hosts, "static")
    finally:
        subprocess.run(ctl.exec_argv(["tc", "qdisc", "del", "dev", ctl.ifname, "root"]), capture_output=True)
    lat = realtime_latency(run.probe)
    rig, ctl_stats = last_stats(run.bag, "/rig_sim/stats"), last_stats(run.bag, "/impedance_controller/stats")
    # netem holds every packet the controller sends for the delay: no torque can arrive sooner.
    assert lat["back_min_ms"] >= NETEM_DELAY_MS, \
        f"torque received {lat['back_min_ms']:.2f} ms after it was written, netem delay {NETEM_DELAY_MS} ms"
    from hogan_lab.bags.bagio import open_bag

    tau = open_bag(run.bag).to_arrays("/rig/torque_cmd")["data"]
    assert np.all(np.isfinite(tau)) and np.all(np.abs(tau) <= 8.5), "torque not finite or outside the D/A range"
    _report(capsys, "\n".join([
        f"netem on the controller's link: delay {NETEM_DELAY_MS:g} ms, loss {NETEM_LOSS_PCT:g} %, "
        f"realtime {NETEM_S:g} s",
        f"  latency p50 {lat['total_p50_ms']:.2f} ms, p99 {lat['total_p99_ms']:.2f} ms, "
        f"max {lat['total_max_ms']:.2f} ms; "
        f"{lat['n']}/{lat['samples']} samples answered, {_stale_answers(run.bag)} stale answers",
        f"  rig stats: {json.dumps(rig)}",
        f"  controller stats: {json.dumps(ctl_stats)}"]))


# =================================================================================================== exposure
# The graph runs in the rig's namespace (192.0.2.1) under the orchestrator; an intruder in the
# controller's namespace (192.0.2.2, across the bridge) joins the same domain the way anyone on a
# LAN could within rule 1: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST with ROS_STATIC_PEERS=192.0.2.1
# (unicast discovery to the bench's address), rmw's default transports, no profile. (Subnet
# multicast would add nothing: the graph binds no multicast port, test_network_exposure.) It
# tries to discover the graph and publishes torque commands on /rig/torque_cmd; then it sends
# raw datagrams to the graph's send sockets beyond loopback, which must stay unread.
INTRUDER_TRY_S = 8.0  # default mode: the intruder's window to find the graph (it announces every few s)
INTRUDER_LABEL = "intruder"  # the layout label of its torque commands, to find them in the bag
EXPOSURE_RUN_S = 0.5  # simulated s of the lockstep run while the intruder publishes


def exposure_graph(argv: list[str]) -> int:
    """Inside the bench's namespace: one orchestrator run; says 'domain N' when the graph is up,
    waits for 'go' on stdin, then runs the rig and says 'done {json}'."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", required=True)
    ap.add_argument("--dds-interfaces", default="")
    a = ap.parse_args(argv)
    from dataclasses import replace

    from hogan_lab.running.orchestrator import run_variant
    from hogan_lab.running.scenario import load_scenario

    sc = replace(load_scenario(None), duration_s=EXPOSURE_RUN_S)
    work = Path(a.work)

    def before_start(procs) -> None:
        pids = {n: p.proc.pid for n, p in procs.items()}
        print(f"domain {procs['rig_sim'].env['ROS_DOMAIN_ID']} {json.dumps(pids)}", flush=True)
        sys.stdin.readline()  # the test lets the intruder try first

    rec = run_variant(sc, sc.variants[0], work / "run", work / "bag", progress=False, before_start=before_start,
                      dds_interfaces=[i for i in a.dds_interfaces.split(",") if i])
    print("done " + json.dumps({"bag": str(rec.bag), "logs": {k: str(v) for k, v in rec.logs.items()}}), flush=True)
    return 0


def intruder(argv: list[str]) -> int:
    """Outside: find the graph (until --try-s, or until the rig's reader matched), say 'ready {json}',
    publish labelled torque commands at 50 Hz until 'stop' on stdin, then say 'final {json}'."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--try-s", type=float, required=True)
    a = ap.parse_args(argv)
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension

    rclpy.init()
    node = Node("intruder")
    pub = node.create_publisher(Float64MultiArray, "/rig/torque_cmd",
                                # reliable + transient local: compatible with every reader QoS (the
                                # recorder asks for transient local when every publisher it saw first
                                # offers it, rosbag2's rule: a volatile intruder would miss the bag)
                                QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                           durability=DurabilityPolicy.TRANSIENT_LOCAL))
    msg = Float64MultiArray(data=[0.0, 0.0])
    msg.layout.dim = [MultiArrayDimension(label=INTRUDER_LABEL, size=2, stride=2)]
    sent = 0

    def seen() -> dict:
        return {"nodes": sorted(node.get_node_names()),
                "rig_pubs": len(node.get_publishers_info_by_topic("/rig/joint_pots")),
                "torque_readers": pub.get_subscription_count()}

    t0 = time.monotonic()
    while time.monotonic() - t0 < a.try_s:
        rclpy.spin_once(node, timeout_sec=0.05)
        if pub.get_subscription_count() > 0 and "rig_sim" in node.get_node_names():
            break
    print("ready " + json.dumps({**seen(), "tried_s": round(time.monotonic() - t0, 2)}), flush=True)
    while not select.select([sys.stdin], [], [], 0.0)[0]:
        pub.publish(msg)
        sent += 1
        rclpy.spin_once(node, timeout_sec=0.02)
    print("final " + json.dumps({**seen(), "sent": sent}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def _readline(proc: subprocess.Popen, word: str, timeout_s: float, log: Path) -> str:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if select.select([proc.stdout], [], [], 0.2)[0]:
            line = proc.stdout.readline().decode(errors="replace").strip()
            if line.startswith(word):
                return line[len(word):].strip()
            if line:
                continue  # other output (e.g. a progress line)
        if proc.poll() is not None:
            raise AssertionError(f"{proc.args[-1]} exited {proc.returncode} before {word!r}:\n{_tail(log)}")
    raise AssertionError(f"no {word!r} within {timeout_s:.0f} s:\n{_tail(log)}")


def _udp_noports(host: netns.Host) -> int:
    """The namespace's UDP datagrams that found no socket (answered port unreachable)."""
    lines = [l.split() for l in subprocess.run(host.exec_argv(["cat", "/proc/net/snmp"]), capture_output=True,
                                                 text=True, check=True).stdout.splitlines() if l.startswith("Udp:")]
    return int(dict(zip(lines[0][1:], lines[1][1:]))["NoPorts"])


_SEND_PROBE = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
for port in map(int, sys.argv[2:]):
    for _ in range(5):
        s.sendto(b"RTPS\\x02\\x03\\x01\\x0f" + bytes(92), (sys.argv[1], port))
"""
PROBE_WAIT_S = 2.0  # time for a reader to drain a socket's queue, were there one


def probe_send_sockets(bench: netns.Host, out: netns.Host, pids: dict[str, int], domain: int) -> dict[str, Any]:
    """From `out`: 5 datagrams to each send socket of the graph that `out` can address (0.0.0.0 or
    the bench's address); their kernel queues before and PROBE_WAIT_S after. Also the graph's
    listening sockets beyond loopback (multi-host mode has some)."""
    from rig_bus import netcheck

    targets, listening_out = {}, {}
    for n, pid in pids.items():
        listening, other = netcheck.split_rtps(netcheck.bound_sockets(pid), domain)
        listening_out[n] = [str(b) for b in netcheck.exposed(listening)]
        targets[n] = [b for b in other if b.proto == "udp" and b.address in ("0.0.0.0", bench.address)]
    ports = [b.port for bs in targets.values() for b in bs]
    if ports:
        subprocess.run(out.exec_argv([str(VENV_PY), "-c", _SEND_PROBE, bench.address, *map(str, ports)]),
                       check=True, capture_output=True, timeout=30)
    time.sleep(PROBE_WAIT_S)
    queued = {}
    for n, pid in pids.items():
        now = {b.inode: b.rx_queue for b in netcheck.bound_sockets(pid)}
        queued[n] = {str(b): now.get(b.inode) for b in targets[n]}
    return {"send_sockets": sum(len(v) for v in targets.values()), "queued_bytes": queued,
            "listening_beyond_loopback": listening_out}


def exposure_run(topo: netns.Topology, work: Path, dds_interfaces: str) -> dict[str, Any]:
    """The graph on the rig host, the intruder on the controller host; what each side saw."""
    bench, out = topo.host("rig"), topo.host("ctl")
    work.mkdir(parents=True, exist_ok=True)
    glog, ilog = work / "graph.log", work / "intruder.log"
    script = str(Path(__file__).resolve())
    res: dict[str, Any] = {}
    with open(glog, "wb") as gl, open(ilog, "wb") as il:
        graph = subprocess.Popen(bench.exec_argv([str(VENV_PY), script, "exposure-graph", "--work", str(work),
                                                  "--dds-interfaces", dds_interfaces]),
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=gl, env=ros_env(0),
                                 start_new_session=True)
        intr = None
        try:
            dom, _, pids = _readline(graph, "domain", CONNECT_TIMEOUT_S + 30, glog).partition(" ")
            domain, pids = int(dom), json.loads(pids)
            ienv = {k: v for k, v in os.environ.items()
                    if not k.startswith(("FASTRTPS_", "FASTDDS_", "HOGAN_DDS", "ROS_"))}
            ienv.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                        ROS_STATIC_PEERS=bench.address, PYTHONUNBUFFERED="1")
            noports0 = _udp_noports(bench)
            intr = subprocess.Popen(out.exec_argv([str(VENV_PY), script, "intruder", "--try-s", str(INTRUDER_TRY_S)]),
                                    stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=il, env=ienv,
                                    start_new_session=True)
            res["ready"] = json.loads(_readline(intr, "ready", INTRUDER_TRY_S + 30, ilog))
            res["noports"] = _udp_noports(bench) - noports0
            res["probe"] = probe_send_sockets(bench, out, pids, domain)
            graph.stdin.write(b"go\n")
            graph.stdin.flush()
            res["done"] = json.loads(_readline(graph, "done", 120, glog))
            intr.stdin.write(b"stop\n")
            intr.stdin.flush()
            res["final"] = json.loads(_readline(intr, "final", 30, ilog))
        finally:
            for p in (intr, graph):
                if p is not None and p.poll() is None:
                    try:
                        p.stdin.close()
                    except OSError:
                        pass
                    try:
                        p.wait(20)
                    except subprocess.TimeoutExpired:
                        p.kill()
                        p.wait(5)
    from hogan_lab.bags.bagio import open_bag

    labels = [m.layout.dim[0].label if m.layout.dim else "" for _, m, *_ in
              open_bag(Path(res["done"]["bag"])).messages("/rig/torque_cmd")]
    res["intruder_torques_in_bag"] = labels.count(INTRUDER_LABEL)
    res["torques_in_bag"] = len(labels)
    logs = {n: Path(p).read_text(errors="replace") for n, p in res["done"]["logs"].items()}
    m = re.search(r"start: lockstep, (\d+) publisher\(s\) on /rig/torque_cmd", logs["rig_sim"])
    res["rig_torque_publishers"] = int(m.group(1)) if m else None
    res["node_warnings"] = {n: ("listening beyond" in t or "rule 1" in t) for n, t in logs.items() if n != "recorder"}
    res["bindings"] = {n: re.findall(r"DDS participant listening on: (.*)", t)[:1] for n, t in logs.items()
                       if n != "recorder"}
    return res


@pytest.mark.graph
@pytest.mark.timeout(240)
def test_outside_participant_reaches_the_graph_only_in_multihost_mode(hosts, tmp_path, capsys):
    """Default: the intruder's packets reach the bench's host (the kernel answers 'port
    unreachable') but it discovers nothing and no torque of its own gets in; its datagrams to the
    graph's send sockets (rmw's transport, 0.0.0.0 and 192.0.2.1) are queued and never read.
    Multi-host mode on the bench's address: it discovers the graph and its torques reach the rig."""
    closed = exposure_run(hosts, tmp_path / "default", "")
    assert closed["noports"] > 0, f"the intruder's datagrams never reached the bench: the test proves nothing {closed}"
    assert "rig_sim" not in closed["ready"]["nodes"] and closed["ready"]["rig_pubs"] == 0, closed["ready"]
    assert closed["final"]["torque_readers"] == 0 and closed["final"]["sent"] > 0, closed["final"]
    assert closed["intruder_torques_in_bag"] == 0 and closed["torques_in_bag"] > 0, closed
    assert closed["rig_torque_publishers"] == 1, closed  # the controller only
    assert not any(closed["node_warnings"].values()), closed["node_warnings"]
    pr = closed["probe"]
    assert not any(pr["listening_beyond_loopback"].values()), pr
    assert pr["send_sockets"] > 0, f"no send socket beyond loopback: rmw's transport changed? {pr}"
    assert all(q and q > 0 for qs in pr["queued_bytes"].values() for q in qs.values()), \
        f"a datagram to a send socket was read (or never arrived): {pr}"

    opened = exposure_run(hosts, tmp_path / "multihost", hosts.host("rig").address)
    assert "rig_sim" in opened["ready"]["nodes"] and opened["ready"]["torque_readers"] >= 1, opened["ready"]
    assert opened["rig_torque_publishers"] == 2, opened  # the controller and the intruder
    assert opened["intruder_torques_in_bag"] > 0, opened
    assert not any(opened["node_warnings"].values()), opened["node_warnings"]
    rows = ["exposure: an intruder on 192.0.2.2 (LOCALHOST, ROS_STATIC_PEERS=192.0.2.1, rmw's default transports)"]
    for label, r in (("default (loopback profile)", closed), ("multi-host mode --dds-interfaces 192.0.2.1", opened)):
        rows.append(f"  {label}: intruder saw nodes {r['ready']['nodes']} after {r['ready']['tried_s']} s; "
                    f"rig saw {r['rig_torque_publishers']} torque publisher(s); intruder torques in the bag "
                    f"{r['intruder_torques_in_bag']} of {r['final']['sent']} sent; bench UDP no-port datagrams "
                    f"{r['noports']}")
        rows.append(f"    rig_sim listening on: {r['bindings'].get('rig_sim')}; graph listening beyond loopback: "
                    f"{r['probe']['listening_beyond_loopback']}")
        rows.append(f"    {r['probe']['send_sockets']} send sockets probed (5 datagrams each), kernel queue after "
                    f"{PROBE_WAIT_S:g} s: {r['probe']['queued_bytes']}")
    _report(capsys, "\n".join(rows))


_BIND_PROBE = """
import json, rclpy
from rclpy.node import Node
from rig_bus.netcheck import bound_sockets
rclpy.init()
n = Node("bind_probe")
groups, dev = {}, None
for line in open("/proc/net/igmp").read().splitlines()[1:]:
    if line[:1].isdigit():
        dev = line.split()[1]
        groups[dev] = []
    elif line.strip():
        groups[dev].append(line.split()[0])
print(json.dumps({"bound": [[b.proto, b.address, b.port] for b in bound_sockets()], "igmp": groups}))
"""


@pytest.mark.graph
@pytest.mark.timeout(60)
def test_multihost_mode_opens_the_named_interface_only(hosts, tmp_path, capsys):
    """A host with a second interface (198.51.100.1): multi-host mode for eth0's address listens
    on 127.0.0.1 and eth0's address only and joins no multicast group (LOCALHOST); the send
    sockets that rmw's appended transport opens (on every interface) are printed."""
    h, other = hosts.host("trj"), "198.51.100.1"
    ip = ["ip", "-n", h.netns]
    subprocess.run([*ip, "link", "add", "x1", "type", "veth", "peer", "name", "x2"], check=True, capture_output=True)
    try:
        for cmd in (["addr", "add", f"{other}/24", "dev", "x1"], ["link", "set", "x2", "up"],
                    ["link", "set", "x1", "multicast", "on", "up"]):
            subprocess.run([*ip, *cmd], check=True, capture_output=True)
        with lease_domain() as lease:
            domain = lease.domain_id
            env = ros_env(domain, dds_vars=multihost_dds_env([h.address], tmp_path / "p.xml", shm=False))
            r = subprocess.run(h.exec_argv([str(VENV_PY), "-c", _BIND_PROBE]), env=env, capture_output=True,
                               text=True, timeout=40)
    finally:
        subprocess.run([*ip, "link", "del", "x1"], capture_output=True)
    assert r.returncode == 0, r.stderr[-2000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    from rig_bus import netcheck

    bound = [netcheck.Binding(p, a, port, i) for i, (p, a, port) in enumerate(got["bound"])]
    listening, rest = netcheck.split_rtps(bound, domain)
    addrs = {b.address for b in listening}
    assert addrs == {"127.0.0.1", h.address}, netcheck.describe(listening)
    group = "0100FFEF"  # 239.255.0.1 as /proc/net/igmp prints it
    assert all(group not in g for g in got["igmp"].values()), got["igmp"]
    _report(capsys, f"multi-host mode on {h.address} (second interface {other}): listening "
                    f"{netcheck.describe(listening)}; other sockets {netcheck.describe(rest)}")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "coordinate":
        sys.exit(coordinate(sys.argv[2:]))
    if len(sys.argv) > 1 and sys.argv[1] == "exposure-graph":
        sys.exit(exposure_graph(sys.argv[2:]))
    if len(sys.argv) > 1 and sys.argv[1] == "intruder":
        sys.exit(intruder(sys.argv[2:]))
    sys.exit(f"usage: {sys.argv[0]} coordinate --ready FILE --mode lockstep|realtime --timeout S")
