"""hogan-view, the live Foxglove WebSocket bridge (docs/watching.md), against a client nobody here wrote.

- the options: loopback by default, another address only in multi-host mode, bad ones refused;
- the service and parameter translations (the recorder's ros2msg definitions, a client's value of the wrong
  type refused);
- a realtime run of the orchestrator with --view and a Node client made of Foxglove's own npm packages
  (@foxglove/ws-protocol, @foxglove/rosmsg, @foxglove/rosmsg2-serialization; tests/js/, installed here from
  the pinned lock file): it starts the rig over /rig_sim/start, decodes every message it gets (the joint
  angles, markers and the tip equal the bag's for the same stamps), sets B (read back through the
  parameter subscription; every torque from the change on is eq. 23's with the new B, none before), sets a
  negative K and gets the node's refusal as an error status and the old K back; meanwhile the bridge's
  listening socket, read from the kernel's table, is on 127.0.0.1 only.
"""
from __future__ import annotations

import hashlib
import json
import re
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("foxglove")

from helpers import REPO, VENV_BIN  # noqa: E402
from hogan_lab.bags.bagio import open_bag  # noqa: E402
from hogan_lab.running.orchestrator import run_variant  # noqa: E402
from hogan_lab.base.nodeparams import default_params  # noqa: E402
from hogan_lab.running.scenario import parse_scenario  # noqa: E402
from hogan_lab.viewing import bridge  # noqa: E402
from rig_bus import netcheck, topics  # noqa: E402

JS_DIR = REPO / "tests" / "js"
JS_CACHE = REPO / ".venv" / "hogan-view-js"  # npm ci's node_modules, keyed by the lock file
RUN_S = 4.0  # realtime s
B_NEW = [6.0, 0.0, 0.0, 6.0]  # N s/m
K_BAD = [-10.0, 0.0, 0.0, 65.67]  # N/m: refused (negative)


# ============================================================================== options and translations

def test_bind_address_is_loopback_unless_multihost():
    assert bridge.bind_address(None) == "127.0.0.1"
    assert bridge.bind_address("192.168.50.10") == "192.168.50.10"
    for bad in ("0.0.0.0", "127.0.0.1", "224.0.0.1", "192.168.50.10,192.168.50.11", "host"):
        with pytest.raises(bridge.BadArguments, match="--multihost-address"):
            bridge.bind_address(bad)


@pytest.mark.parametrize("argv, match", [
    (["--port", "70000"], "--port 70000"),
    (["--multihost-address", "0.0.0.0"], "unspecified"),
    (["--no-such-option"], "unrecognized"),
])
def test_bad_arguments_exit_2_with_one_line(argv, match):
    r = subprocess.run([str(VENV_BIN / "hogan-view"), *argv], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r
    assert r.stderr.startswith("hogan-view: bad arguments:") and match in r.stderr, r.stderr


def test_service_definitions_are_the_srv_halves_with_the_recorders_dependencies():
    req, res = bridge.service_definitions("std_srvs/srv/Trigger")
    assert req == "uint8 structure_needs_at_least_one_member\n"  # the empty request's one CDR member
    assert "bool success" in res and "string message" in res and "---" not in res
    req, res = bridge.service_definitions("rcl_interfaces/srv/SetParameters")
    assert req.startswith("# A list of parameters to set.") and "MSG: rcl_interfaces/ParameterValue" in req
    assert "MSG: rcl_interfaces/SetParametersResult" in res
    with pytest.raises(LookupError):
        bridge.service_definitions("std_srvs/srv/NoSuchService")


def test_parameter_values_round_trip_and_a_wrong_type_is_refused():
    from rcl_interfaces.msg import ParameterType as T

    pv = bridge.to_ros_value([1, 2.5, 0, 3], T.PARAMETER_DOUBLE_ARRAY)
    assert list(pv.double_array_value) == [1.0, 2.5, 0.0, 3.0]
    p = bridge.to_foxglove_parameter("/impedance_controller.B", pv)
    assert p.name == "/impedance_controller.B" and p.get_value() == [1.0, 2.5, 0.0, 3.0]
    assert bridge.to_ros_value(3.0, T.PARAMETER_INTEGER).integer_value == 3
    for value, typ in (("x", T.PARAMETER_DOUBLE), (True, T.PARAMETER_DOUBLE), (1.5, T.PARAMETER_INTEGER),
                       (1, T.PARAMETER_BOOL), ([1, "a"], T.PARAMETER_DOUBLE_ARRAY), (2.0, T.PARAMETER_DOUBLE_ARRAY)):
        with pytest.raises(ValueError):
            bridge.to_ros_value(value, typ)
    assert bridge.split_parameter_name("/rig_sim.barrier.point_m") == ("/rig_sim", "barrier.point_m")
    with pytest.raises(ValueError):
        bridge.split_parameter_name("rig_sim.x")


# ============================================================================== the Node client

@pytest.fixture(scope="module")
def view_client() -> list[str]:
    """argv prefix that runs tests/js/view_client.mjs with Foxglove's packages (npm ci from the lock file)."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if not node or not npm:
        pytest.skip("node and npm are not installed: the client under test is Foxglove's npm packages")
    key = hashlib.sha256((JS_DIR / "package.json").read_bytes() + (JS_DIR / "package-lock.json").read_bytes())
    stamp = JS_CACHE / ".stamp"
    if not stamp.exists() or stamp.read_text() != key.hexdigest():
        JS_CACHE.mkdir(parents=True, exist_ok=True)
        for f in ("package.json", "package-lock.json"):
            shutil.copy(JS_DIR / f, JS_CACHE / f)
        r = subprocess.run([npm, "ci", "--no-audit", "--no-fund", "--prefer-offline"], cwd=JS_CACHE,
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, f"npm ci in {JS_CACHE} failed:\n{r.stdout}\n{r.stderr}"
        stamp.write_text(key.hexdigest())
    shutil.copy(JS_DIR / "view_client.mjs", JS_CACHE / "view_client.mjs")  # ESM resolves packages from its folder
    # Node 20 has WebSocket behind a flag; later versions by default
    has_ws = subprocess.run([node, "-e", "process.exit(typeof WebSocket === 'undefined' ? 1 : 0)"]).returncode == 0
    return [node, *([] if has_ws else ["--experimental-websocket"]), str(JS_CACHE / "view_client.mjs")]


def _view_port(view, ready: Path, timeout_s: float = 30.0) -> int:
    """The port hogan-view announces in its ready file, once it is there (AssertionError if the bridge
    dies or stays silent for timeout_s)."""
    end = time.monotonic() + timeout_s
    while not ready.exists():  # a file another process writes: nothing to wait on but polling
        assert view.alive(), view.tail()
        assert time.monotonic() < end, "hogan-view never reported ready"
        time.sleep(0.05)
    return json.loads(ready.read_text())["port"]


def _events(lines: list[str]) -> list[dict]:
    return [json.loads(ln) for ln in lines if ln.startswith("{")]


def _stamp(m) -> int:
    return m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec


def _torques(bag, params: dict, b_new: list[float]) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """(stamp, bag torque, eq. 23 with the run's B, with b_new) for each sample the law answered, from the bag
    alone (docs/architecture.md, "Recomputing a run from its bag")."""
    from impedance_controller.eq23 import BackwardDifference, impedance_law
    from impedance_controller.params import ControllerConfig

    cfgs = [ControllerConfig.from_params(params), ControllerConfig.from_params({**params, "B": b_new})]
    pots = {_stamp(m): np.array(m.position) for _, m in bag.messages(topics.JOINT_POTS)}
    joy = {_stamp(m): np.array([m.wrench.force.x, m.wrench.force.y]) for _, m in bag.messages(topics.JOYSTICK)}
    x0 = {_stamp(m): np.array([m.point.x, m.point.y]) for _, m in bag.messages(topics.VIRTUAL_POSITION)}
    st = bag.to_arrays(topics.CONTROLLER_STATE)["columns"]
    grid = np.array(sorted(pots))
    law_at = set()
    for s, stale, sk in zip(st["stamp"], st["stale"], st["skipped"]):
        i = int(np.argmin(np.abs(grid - s * 1e9)))
        if stale == 0.0 and sk == 0.0 and abs(grid[i] - s * 1e9) < 1e3:
            law_at.add(int(grid[i]))
    cmds = []
    for _, m in bag.messages(topics.TORQUE_CMD):
        mt = re.fullmatch(r"sample_stamp_ns=(\d+)", m.layout.dim[0].label if m.layout.dim else "")
        if mt and int(mt.group(1)) in law_at:
            cmds.append((int(mt.group(1)), np.array(m.data)))
    out, prev = [], None
    T = cfgs[0].velocity_period_s
    t_ns = int(round(T * 1e9))
    for s, tau in sorted(cmds, key=lambda c: c[0]):
        bd = BackwardDifference(T)
        if prev is not None and abs(s - prev - t_ns) <= t_ns // 2:
            bd.update(pots[prev])
        qd = bd.update(pots[s])
        prev = s
        want = [np.clip(impedance_law(pots[s], qd, joy[s], x0[s], c.impedance, c.force_feedback, c.model).torque,
                        -c.torque_limit_nm, c.torque_limit_nm) for c in cfgs]
        out.append((s, tau, want[0], want[1]))
    return out


@pytest.mark.graph
@pytest.mark.timeout(300)
def test_foxglove_client_watches_tunes_and_starts_a_realtime_run(view_client, tmp_path):
    sc = parse_scenario({"name": "view_rt", "mode": "realtime", "duration_s": RUN_S, "variants": [{"name": "v"}]})
    plan = {"subscribe": "all", "call_start": True, "set_b": B_NEW, "set_b_after": 120, "set_k": K_BAD,
            "idle_end_s": 2.0, "max_s": 120, "keep": [topics.RIG_MARKERS, topics.DIAGNOSTICS]}
    got: dict = {}

    def before_start(procs) -> None:
        # the orchestrator calls the start itself after this hook: the client's call must be the one that
        # started the rig ("started", not "already started")
        port = _view_port(procs["view"], tmp_path / "run" / "view.ready")
        got["sockets"] = netcheck.bound_sockets(procs["view"].proc.pid)
        got["port"] = port
        p = subprocess.Popen([*view_client, f"ws://127.0.0.1:{port}", json.dumps(plan)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
        got["proc"], got["lines"] = p, []
        for line in p.stdout:
            got["lines"].append(line)
            if line.startswith('{"event":"serviceCallResponse"'):
                return
        raise AssertionError(f"the client ended before its start call was answered: {p.stderr.read()}")

    rec = run_variant(sc, sc.variants[0], tmp_path / "run", tmp_path / "bag", progress=False,
                      before_start=before_start, view_port=0)
    p = got["proc"]
    # read on through the same text stream: the loop above may hold lines read ahead in its buffer, which
    # communicate() (reading the pipe's descriptor) would never see
    out = p.stdout.read()
    err = p.stderr.read()
    assert p.wait(timeout=60) == 0, err
    ev = _events(got["lines"] + out.splitlines())
    assert rec.exit_codes.get("view") == 0, rec.exit_codes

    # the bridge listened on loopback only, on the port it announced
    listening = [b for b in got["sockets"] if b.proto.startswith("tcp") and b.listening]
    assert ("127.0.0.1", got["port"]) in {(b.address, b.port) for b in listening}, listening
    assert not netcheck.exposed(listening), listening

    (opened,) = [e for e in ev if e["event"] == "open"]
    assert opened["protocol"] == "foxglove.sdk.v1"
    (info,) = [e for e in ev if e["event"] == "serverInfo"]
    assert "clientPublish" not in info["capabilities"]  # publishing from a client is off by default
    assert {"parameters", "parametersSubscribe", "services", "connectionGraph", "time"} <= set(info["capabilities"])
    starts = [e for e in ev if e["event"] == "serviceCallResponse" and e["service"] == topics.RIG_START_SERVICE]
    assert [s["response"] for s in starts] == [{"success": True, "message": "started"}]
    summary = [e for e in ev if e["event"] == "summary"][-1]
    assert summary["n_decode_errors"] == 0, summary["decode_errors"]

    bag = open_bag(tmp_path / "bag")
    counts = summary["counts"]
    for t in (topics.JOINT_POTS, topics.RIG_MARKERS, topics.DIAGNOSTICS, topics.CONTROLLER_STATE, topics.TRUTH_TIP):
        assert counts.get(t, 0) > 0, (t, counts)
    # the joint angles: the bag's, message for message, for the same stamps
    bag_pots = {_stamp(m): list(m.position) for _, m in bag.messages(topics.JOINT_POTS)}
    js_pots = {int(s): [q1, q2] for s, q1, q2, _recv in summary["pots"]}
    assert set(js_pots) <= set(bag_pots) and len(js_pots) >= 0.5 * len(bag_pots), (len(js_pots), len(bag_pots))
    assert all(js_pots[s] == bag_pots[s] for s in js_pots)
    # the markers: the rig's, the tip where the bag's truth has it at the same stamp
    tips = {_stamp(m): (m.point.x, m.point.y) for _, m in bag.messages(topics.TRUTH_TIP)}
    markers = [e["msg"] for e in ev if e["event"] == "msg" and e["topic"] == topics.RIG_MARKERS]
    assert len(markers) == counts[topics.RIG_MARKERS]
    for m in markers:
        by_ns = {mk["ns"]: mk for mk in m["markers"]}
        assert {"mechanism", "joints", "tip", "barrier"} <= set(by_ns), sorted(by_ns)
        tip = by_ns["tip"]
        s = int(tip["header"]["stamp"]["sec"]) * 1_000_000_000 + int(tip["header"]["stamp"]["nanosec"])
        assert (tip["pose"]["position"]["x"], tip["pose"]["position"]["y"]) == tips[s]
    diags = [e["msg"] for e in ev if e["event"] == "msg" and e["topic"] == topics.DIAGNOSTICS]
    names = {st["name"].split(":")[0] for d in diags for st in d["status"] if st["hardware_id"] == "hogan_rig"}
    assert {"rig_sim", "impedance_controller", "trajectory_virtual"} <= names, names

    # B: the set's answer and the parameter subscription carry the new value ...
    pvals = [e for e in ev if e["event"] == "parameterValues"]
    b_of = lambda e: next((p["value"] for p in e["parameters"] if p["name"] == "/impedance_controller.B"), None)  # noqa: E731
    (b_answer,) = [e for e in pvals if e["id"] == "setB"]
    assert b_of(b_answer) == B_NEW
    assert any(e["id"] is None and b_of(e) == B_NEW for e in pvals), pvals
    # ... and every torque the law answered from the change on is eq. 23's with it, every one before with the
    # run's B: the first new-B sample comes after the client's last sample before the set and no later than
    # the samples it had seen when the answer came (plus the state in flight)
    (set_b,) = [e for e in ev if e["event"] == "setB"]
    keys = default_params("impedance_controller")
    params = {**keys, **{k: v for k, v in bag.config()["controller"].items() if k in keys}}
    rows = _torques(bag, params, B_NEW)
    old_ok = [np.allclose(tau, a, rtol=0, atol=1e-9) for _s, tau, a, _b in rows]
    new_ok = [np.allclose(tau, b, rtol=0, atol=1e-9) for _s, tau, _a, b in rows]
    differ = [not np.allclose(a, b, rtol=0, atol=1e-9) for _s, _tau, a, b in rows]
    # where the two B give the same torque (a still arm: q' = 0 at the pots' resolution) the sample does not
    # say which B it had: the change lies after the last sample that was surely the old B's and at or before
    # the first that was surely the new one's
    first_new = next(i for i, (o, n, d) in enumerate(zip(old_ok, new_ok, differ)) if n and d)
    last_old = max(i for i, (o, n, d) in enumerate(zip(old_ok, new_ok, differ)) if o and d)
    assert last_old < first_new, (rows[last_old][0], rows[first_new][0])
    assert all(old_ok[:last_old + 1]), [rows[i][0] for i in range(last_old + 1) if not old_ok[i]]
    assert all(new_ok[first_new:]), [rows[i][0] for i in range(first_new, len(rows)) if not new_ok[i]]
    assert all(old_ok[i] and new_ok[i] for i in range(last_old + 1, first_new))  # the undecided ones
    assert sum(differ[first_new:]) > 50  # the new B acted (the arm moved)
    stamps = sorted(js_pots)
    seen_at_answer = stamps[min(len(stamps) - 1, b_answer["pots_seen"] + 2)]
    assert int(set_b["after_stamp_ns"]) < rows[first_new][0], (set_b, rows[first_new][0])
    assert rows[last_old][0] < seen_at_answer, (set_b, b_answer["pots_seen"], rows[last_old][0])

    # K < 0: the node's refusal, as an error status with its reason, and the old K back
    from impedance_controller.eq23 import Impedance

    with pytest.raises(ValueError) as why:
        Impedance(np.diag([0.8, 0.8]), np.reshape(B_NEW, (2, 2)), np.reshape(K_BAD, (2, 2)))
    errors = [e for e in ev if e["event"] == "status" and e["level"] == 2]
    assert len(errors) == 1 and "/impedance_controller.K" in errors[0]["message"], errors
    assert str(why.value) in errors[0]["message"], (str(why.value), errors[0]["message"])
    (k_answer,) = [e for e in pvals if e["id"] == "setK"]
    k_back = next(p["value"] for p in k_answer["parameters"] if p["name"] == "/impedance_controller.K")
    assert k_back == list(default_params("impedance_controller")["K"])


# ============================================================================== watching changes nothing

LOCKSTEP_S = 2.0  # simulated s of the paper's task (fig. 3's variant): the first contact is at 1.64 s
# wall-timed: published every second and at exit, their number and content depend on wall time
WALL_TIMED = {topics.RIG_STATS, topics.CONTROLLER_STATS, topics.TRAJECTORY_STATS, topics.DIAGNOSTICS}
WATCHED = (topics.JOINT_POTS, topics.RIG_MARKERS, topics.CONTROLLER_STATE, topics.TORQUE_CMD)


def _first_per_sample(bag, topic: str) -> list:
    """The topic's messages in order, a lockstep resend (the same sample again, wall-time dependent) dropped;
    the controller state's compute_time (wall clock) zeroed."""
    from rig_bus.state_layout import STATE_FIELDS

    out, seen = [], set()
    for _t, m in bag.messages(topic):
        h = getattr(m, "header", None)
        key = (h.stamp.sec, h.stamp.nanosec) if h is not None else None
        if topic == topics.CONTROLLER_STATE:
            data = list(m.data)
            data[STATE_FIELDS.index("compute_time")] = 0.0
            key, m = m.layout.dim[0].label, (m.layout.dim[0].label, tuple(data))
        elif topic == topics.TORQUE_CMD:
            key = m.layout.dim[0].label if m.layout.dim else None
        if key is not None and key in seen:
            continue
        seen.add(key)
        out.append(m)
    return out


@pytest.mark.graph
@pytest.mark.timeout(300)
def test_a_client_watching_a_lockstep_run_changes_nothing(view_client, tmp_path):
    """The paper's task in lockstep, once alone and once with hogan-view and a Foxglove client subscribed to
    every topic from before the start: the same messages, sample by sample, and the same metrics."""
    from hogan_lab.analysis.analyze import analyze_bag
    from hogan_lab.running.scenario import load_scenario
    from dataclasses import replace

    sc = replace(load_scenario(None), duration_s=LOCKSTEP_S)
    v = next(x for x in sc.variants if x.controller["force_feedback"])
    got: dict = {}

    def before_start(procs) -> None:
        port = _view_port(procs["view"], tmp_path / "watched" / "view.ready")
        plan = {"subscribe": "all", "call_start": False, "idle_end_s": 3.0, "max_s": 120}
        p = subprocess.Popen([*view_client, f"ws://127.0.0.1:{port}", json.dumps(plan)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
        got["proc"], got["lines"] = p, []
        advertised: set[str] = set()
        for line in p.stdout:  # the client subscribes to each channel as it is advertised
            got["lines"].append(line)
            if line.startswith('{"event":"advertise"'):
                advertised |= set(json.loads(line)["topics"])
                if set(WATCHED) <= advertised:
                    break
        else:
            raise AssertionError(f"the client ended before the watched topics were advertised: {p.stderr.read()}")
        # the bridge's readers exist once an outside observer sees them (the rig's writers match them then)
        probe = _Probe(int(procs["view"].env["ROS_DOMAIN_ID"]))
        try:
            probe.wait_subscribed(bridge.NODE_NAME, WATCHED)
        finally:
            probe.close()

    alone = run_variant(sc, v, tmp_path / "alone", tmp_path / "alone_bag", progress=False)
    watched = run_variant(sc, v, tmp_path / "watched", tmp_path / "watched_bag", progress=False,
                          before_start=before_start, view_port=0)
    p = got["proc"]
    out, err = p.stdout.read(), p.stderr.read()
    assert p.wait(timeout=60) == 0, err
    summary = [e for e in _events(got["lines"] + out.splitlines()) if e["event"] == "summary"][-1]
    assert summary["n_decode_errors"] == 0, summary["decode_errors"]
    assert all(c == 0 for c in watched.exit_codes.values()), watched.exit_codes
    a, b = open_bag(alone.bag), open_bag(watched.bag)
    for t in WATCHED:  # it watched the run, not an empty graph (here: every message, on an idle machine)
        n = sum(1 for _ in b.raw_messages(t))
        assert summary["counts"].get(t, 0) >= 0.5 * n, (t, n, summary["counts"])

    assert set(a.topics()) <= set(b.topics()), (sorted(a.topics()), sorted(b.topics()))
    for topic in sorted(set(a.topics()) - WALL_TIMED):
        ma, mb = _first_per_sample(a, topic), _first_per_sample(b, topic)
        assert ma, f"{topic}: no messages"
        assert len(ma) == len(mb), f"{topic}: {len(mb)} samples watched, {len(ma)} alone"
        bad = [i for i, (x, y) in enumerate(zip(ma, mb)) if x != y]
        assert not bad, f"{topic}: {len(bad)} messages differ, first at #{bad[0]}"
    drop = {"bag", "figure"}
    ra, rb = analyze_bag(alone.bag, tmp_path / "ana_alone"), analyze_bag(watched.bag, tmp_path / "ana_watched")
    assert {k: v for k, v in ra.items() if k not in drop} == {k: v for k, v in rb.items() if k not in drop}


class _Probe:
    """An outside observer of the graph: waits until a node's subscriptions on some topics are seen."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from rclpy.node import Node

        self._rclpy = rclpy
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = Node("view_probe", context=self.ctx)

    def wait_subscribed(self, node_name: str, names: tuple[str, ...], timeout_s: float = 30.0) -> None:
        end = time.monotonic() + timeout_s
        missing = list(names)
        while time.monotonic() < end:
            missing = [t for t in names
                       if node_name not in {i.node_name for i in self.node.get_subscriptions_info_by_topic(t)}]
            if not missing:
                return
            time.sleep(0.05)  # graph queries poll the rmw's cache: nothing to wait on
        raise AssertionError(f"{node_name} never subscribed to {missing} in {timeout_s:.0f} s")

    def close(self) -> None:
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.ctx)
