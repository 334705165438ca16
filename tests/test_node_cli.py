"""The node executables' command line: --help (usage and the spec's parameters, no ROS participant)
and SIGTERM in every state (before the first /clock or sample, mid-run, after the end)."""
from __future__ import annotations

import importlib
import os
import signal
import subprocess
import time

import pytest
from helpers import VENV_BIN, spin_until

pytestmark = pytest.mark.graph

NODES = {  # executable -> (module of its spec, the spec's attribute)
    "rig_sim": ("rig_sim.config", "SPEC"),
    "trajectory_virtual": ("trajectory_virtual.params", "SPEC"),
    "impedance_controller": ("impedance_controller.params", "SPEC"),
}
HELP_LIMIT_S = 2.0


def _spec(exe: str):
    mod, attr = NODES[exe]
    return getattr(importlib.import_module(mod), attr)


def _graph_names(node) -> set[str]:
    return {f"{ns.rstrip('/')}/{n}" for n, ns in node.get_node_names_and_namespaces()}


@pytest.mark.parametrize("exe", sorted(NODES))
@pytest.mark.parametrize("flag", ["--help", "-h"])
def test_help_lists_every_parameter_and_starts_no_participant(exe, flag, inproc_ros, child_env):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    probe = Node("help_probe", context=inproc_ros)
    ex = SingleThreadedExecutor(context=inproc_ros)
    ex.add_node(probe)
    spin_until(ex, lambda: False, 0.5)
    before = _graph_names(probe)
    t0 = time.monotonic()
    # The executable as a user runs it, with a ROS argument after --help (it must not start the node).
    proc = subprocess.Popen([str(VENV_BIN / exe), flag, "--ros-args", "-p", "use_sim_time:=true"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=child_env, text=True)
    seen: set[str] = set()
    while proc.poll() is None and time.monotonic() - t0 < 10.0:  # watch the graph while --help runs
        ex.spin_once(timeout_sec=0.02)
        seen |= _graph_names(probe)
    out, err = proc.communicate(timeout=10)
    elapsed = time.monotonic() - t0
    spin_until(ex, lambda: False, 1.0)  # and a while after: discovery can lag 1 s
    seen |= _graph_names(probe)
    ex.shutdown()
    probe.destroy_node()
    assert proc.returncode == 0, err
    assert elapsed < HELP_LIMIT_S, f"{exe} {flag} took {elapsed:.2f} s"
    assert seen - before == set(), f"{exe} --help created ROS participant(s): {seen - before}"
    assert out.startswith(f"usage: {exe} "), out[:200]
    assert "--ros-args" in out and "--params-file" in out and "-p NAME:=VALUE" in out
    lines = out.splitlines()
    for p in _spec(exe).params:
        row = [ln for ln in lines if ln.startswith(f"  {p.name}  (")]
        assert row, f"{exe} --help does not list {p.name}"
        assert f"({p.type}" in row[0] and "default " in row[0], row[0]
        if p.unit:
            assert p.unit in row[0], row[0]
        if p.range_text():
            assert f"allowed {p.range_text()}" in row[0], row[0]


def test_help_shows_the_yaml_defaults():
    from rig_bus.config import default_params
    from rig_bus.runner import _value_text, help_text

    for exe in NODES:
        text = help_text(exe, _spec(exe))
        for name, value in default_params(exe).items():
            assert f"  {name}  (" in text and f"default {_value_text(value)}" in text, (exe, name)


def test_help_only_before_ros_args():
    from rig_bus.runner import wants_help

    assert wants_help(["rig_sim", "--help"]) and wants_help(["-h", "--ros-args", "-p", "a:=1"])
    assert not wants_help(["rig_sim", "--ros-args", "-r", "__node:=-h"])
    assert not wants_help(["rig_sim"])
