"""A bag recorded by hand (`hogan-record --all` beside nodes started as separate processes) says what
produced it: every node's parameters at the start, one changed before the run included, and a change
made during the run with its time."""
from __future__ import annotations

import json
import signal
import subprocess
import time

import pytest
from helpers import VENV_BIN, spin_until, start_node

pytestmark = pytest.mark.graph

NODES = ("rig_sim", "trajectory_virtual", "impedance_controller")


def _call(ex, node, srv_type, service: str, req, tries: int = 3, must: bool = True):
    """The answer of a service call (None if none and not `must`), asked again (at most `tries` times, 5 s
    each) while none comes: the server's rmw drops its response to a client whose response reader it has
    not matched yet ("failed to send response (timeout)" in its log; seen on a node just started)."""
    cli = node.create_client(srv_type, service)
    try:
        spin_until(ex, cli.service_is_ready, 30.0, what=service)
        for _ in range(tries):
            fut = cli.call_async(req)
            if spin_until(ex, fut.done, 5.0):
                return fut.result()
        if must:
            raise AssertionError(f"no answer of {service} in {tries} calls")
        return None
    finally:
        node.destroy_client(cli)


def _set_param(ex, node, target: str, name: str, value: float) -> None:
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import GetParameters, SetParameters

    req = SetParameters.Request(parameters=[Parameter(name=name, value=ParameterValue(
        type=ParameterType.PARAMETER_DOUBLE, double_value=value))])
    # asked once (a second set would be a second change in the bag); its answer lost, the value tells
    res = _call(ex, node, SetParameters, f"/{target}/set_parameters", req, tries=1, must=False)
    if res is not None:
        assert res.results[0].successful, res.results[0].reason
        return
    got = _call(ex, node, GetParameters, f"/{target}/get_parameters", GetParameters.Request(names=[name]))
    assert got.values[0].double_value == value, f"/{target}: no answer to the set, and {name} is still {got.values}"


def test_hand_recorded_bag_has_every_nodes_parameters_and_the_changes(inproc_ros, child_env, tmp_path):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rig_bus.config import default_params

    from hogan_lab.bags.bagio import open_bag
    from hogan_lab.bags.format import NODE_PARAM_CHANGES_SECTION, NODE_PARAMS_SECTION, PARAMETER_EVENTS

    b = VENV_BIN
    argv = {"rig_sim": [str(b / "rig_sim"), "--ros-args", "-p", "duration_s:=2.0", "-p", "exit_when_done:=false"],
            "trajectory_virtual": [str(b / "trajectory_virtual"), "--ros-args", "-p", "use_sim_time:=true"],
            "impedance_controller": [str(b / "impedance_controller")]}
    bag, ready = tmp_path / "bag", tmp_path / "ready.json"
    procs: dict[str, subprocess.Popen] = {}
    probe = Node("param_probe", context=inproc_ros)
    ex = SingleThreadedExecutor(context=inproc_ros)
    ex.add_node(probe)

    def run(name: str, a: list[str]) -> None:
        procs[name] = start_node(name, a, tmp_path, child_env).proc
    try:
        for name, a in argv.items():
            run(name, a)
        # before the run (and before the recorder): the trajectory node's stats period
        _set_param(ex, probe, "trajectory_virtual", "stats_period_s", 0.7)
        run("recorder", [str(b / "hogan-record"), "--all", "--use-sim-time", "-o", str(bag), "--ready-file", str(ready),
                         "--wait-topics", "/rig/torque_cmd,/virtual_position,/rig_sim/stats"])
        spin_until(ex, ready.is_file, 60.0, what="the recorder's ready file", )
        # the recorder has each node's parameters once it has asked them (a log line per node)
        spin_until(ex, lambda: all(f"parameters of /{n}:" in (tmp_path / "recorder.log").read_text()
                                   for n in NODES), 30.0, what="the recorder's parameter snapshot")
        r = subprocess.run([str(b / "hogan-rig"), "start", "--timeout", "30"], env=child_env, capture_output=True,
                           text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        t_change = time.time_ns()
        _set_param(ex, probe, "impedance_controller", "stats_period_s", 0.5)  # during the run
        r = subprocess.run([str(b / "hogan-rig"), "wait", "--timeout", "120"], env=child_env, capture_output=True,
                           text=True, timeout=180)
        assert r.returncode == 0, r.stdout + r.stderr
        spin_until(ex, lambda: False, 1.0)
        procs["recorder"].send_signal(signal.SIGINT)
        assert procs["recorder"].wait(30) == 0, (tmp_path / "recorder.log").read_text()[-2000:]
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs.values():
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
        ex.shutdown()
        probe.destroy_node()

    cfg = open_bag(bag).config()
    params = cfg[NODE_PARAMS_SECTION]
    for n in NODES:
        got = params[f"/{n}"]
        missing = set(default_params(n)) - set(got)
        assert not missing, f"/{n}: parameters missing from the bag: {sorted(missing)}"
    assert params["/trajectory_virtual"]["stats_period_s"] == 0.7  # the change before the run
    assert params["/impedance_controller"]["stats_period_s"] == 1.0  # its start value (changed later)
    assert params["/rig_sim"]["duration_s"] == 2.0 and params["/trajectory_virtual"]["use_sim_time"] is True
    changes = cfg[NODE_PARAM_CHANGES_SECTION]
    if isinstance(changes, str):
        changes = json.loads(changes)
    during = [c for c in changes if c["node"] == "/impedance_controller"]
    assert [c["changed"] for c in during] == [{"stats_period_s": 0.5}], changes
    assert abs(during[0]["stamp_ns"] - t_change) < 5e9  # the node's (wall) stamp of the change
    assert all(c["node"] != "/trajectory_virtual" for c in changes), changes  # that one predates the recording
    # the topic itself is in the bag too
    events = list(open_bag(bag).messages(PARAMETER_EVENTS))
    assert any(m.node == "/impedance_controller" and [p.name for p in m.changed_parameters] == ["stats_period_s"]
               for _, m in events), [m.node for _, m in events]
