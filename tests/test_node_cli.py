"""The node executables' command line: --help (usage and the spec's parameters, no ROS participant)
and SIGTERM in every state (before the first /clock or sample, mid-run, after the end)."""
from __future__ import annotations

import importlib
import json
import signal
import subprocess
import time

import pytest
from helpers import VENV_BIN, executor_env, spin_until, start_node, wait_for_log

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


# ---- the running graph: SIGTERM in every state, and hogan-rig ------------------------------------
TERM_LIMIT_S = 2.0


def _graph(env: dict, tmp_path, duration_s: float, realtime_idle: bool = False) -> dict[str, subprocess.Popen]:
    b = VENV_BIN
    argv = {
        "rig_sim": [str(b / "rig_sim"), "--ros-args", "-p", f"duration_s:={duration_s}", "-p", "exit_when_done:=false"],
        "trajectory_virtual": [str(b / "trajectory_virtual"), "--ros-args", "-p", "use_sim_time:=true"],
        "impedance_controller": [str(b / "impedance_controller")],
    }
    if realtime_idle:  # realtime nodes without a realtime rig: no sample ever; the controller's watchdog runs
        argv["trajectory_rt"] = [str(b / "trajectory_virtual"), "--ros-args", "-r", "__node:=trajectory_rt"]
        argv["controller_rt"] = [str(b / "impedance_controller"), "--ros-args", "-p", "mode:=realtime",
                                 "-r", "__node:=controller_rt"]
    procs = {}
    for name, a in argv.items():
        procs[name] = start_node(name, a, tmp_path, env).proc
    return procs


def _wait_connected(ex, probe, procs, own, timeout_s: float = 30.0) -> None:
    """The lockstep graph as the orchestrator waits for it, our readers `own` matched, and the realtime
    idle nodes (if started) reading the pots and the rig's start."""
    from hogan_lab.running.graphwait import wait_connected
    from hogan_lab.running.watch import graph_edges
    from rig_bus import topics

    edges = graph_edges(lockstep=True)
    if "controller_rt" in procs:
        pub, subs = edges[topics.JOINT_POTS]
        edges[topics.JOINT_POTS] = (pub, (*subs, "controller_rt", "trajectory_rt"))
        edges[topics.RUN_START] = (None, ("trajectory_rt",))

    def alive() -> list[str]:
        for n, p in procs.items():
            assert p.poll() is None, f"{n} exited early ({p.returncode})"
        return []
    wait_connected(probe, ex.spin_once, edges, timeout_s, own=own, check=alive)


def _term_all(procs: dict[str, subprocess.Popen], tmp_path) -> dict[str, tuple[int | None, float]]:
    """SIGTERM every process at once; each one's exit code and seconds to exit (None: still alive)."""
    t0 = time.monotonic()
    for p in procs.values():
        p.send_signal(signal.SIGTERM)
    out: dict[str, tuple[int | None, float]] = {}
    while len(out) < len(procs) and time.monotonic() - t0 < 10.0:
        for n, p in procs.items():
            if n not in out and p.poll() is not None:
                out[n] = (p.returncode, time.monotonic() - t0)
        time.sleep(0.01)
    for n, p in procs.items():
        if n not in out:
            out[n] = (None, time.monotonic() - t0)
            p.kill()
            p.wait(5)
    return out


def _rig(env: dict, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([str(VENV_BIN / "hogan-rig"), *args], env=env, capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("state,executor", [("before", "waiter"), ("mid", "waiter"), ("after", "waiter"),
                                            pytest.param("mid", "rclpy", marks=pytest.mark.stock_executor)])
def test_sigterm_ends_every_node_within_2s(state, executor, inproc_ros, child_env, tmp_path):
    """before: nothing started (the lockstep trajectory never gets a /clock; realtime nodes without a rig
    beside them); mid: the lockstep run going; after: the run done (exit_when_done false). The nodes on
    the fast path (rig_bus.fastpath's Spinner) or, mid-run, on the stock rclpy executor."""
    child_env = executor_env(child_env, executor)
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rig_bus.qos import QOS
    from rosgraph_msgs.msg import Clock

    probe = Node("term_probe", context=inproc_ros)
    clocks: list = []
    clock_sub = probe.create_subscription(Clock, "/clock", clocks.append, QOS)
    ex = SingleThreadedExecutor(context=inproc_ros)
    ex.add_node(probe)
    procs = _graph(child_env, tmp_path, duration_s=60.0 if state == "mid" else 0.3, realtime_idle=state == "before")
    try:
        _wait_connected(ex, probe, procs, [clock_sub])
        if state == "before":
            spin_until(ex, lambda: False, 2.0)  # idle a while: timers and watchdogs running
            assert not clocks
        else:
            r = _rig(child_env, "start", "--timeout", "30")
            assert r.returncode == 0, r.stderr
            if state == "mid":
                spin_until(ex, lambda: len(clocks) >= 30, 60.0, what="30 /clock messages")
            else:
                r = _rig(child_env, "wait", "--timeout", "120")
                assert r.returncode == 0, r.stdout + r.stderr
                spin_until(ex, lambda: False, 1.0)
        ended = _term_all(procs, tmp_path)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait(5)
        ex.shutdown()
        probe.destroy_node()
    logs = {n: (tmp_path / f"{n}.log").read_text() for n in procs}
    for n, (rc, dt) in ended.items():
        assert rc is not None, f"{n} ({state}) still running {dt:.1f} s after SIGTERM:\n{logs[n][-1500:]}"
        assert dt < TERM_LIMIT_S, f"{n} ({state}) took {dt:.2f} s to exit after SIGTERM"
        assert rc == 0, f"{n} ({state}) exit {rc} after SIGTERM:\n{logs[n][-1500:]}"
        assert ": stats {" in logs[n], f"{n} ({state}) printed no final stats"
    if state == "before":
        assert '"clock_received": 0' in logs["trajectory_virtual"]


def test_hogan_rig_against_a_lockstep_rig(inproc_ros, child_env, tmp_path):
    """hogan-rig start / wait / status / topics on a real graph (rig autostart false), and its errors."""
    r = _rig(child_env, "status", "--timeout", "1")
    assert r.returncode == 1 and "no /rig_sim/stats" in r.stderr, r
    r = _rig(child_env, "start", "--timeout", "1")
    assert r.returncode == 1 and "no rig found" in r.stderr, r
    assert _rig(child_env, "start", "--timeout", "0").returncode == 2  # bad argument
    procs = _graph(child_env, tmp_path, duration_s=0.5)
    try:
        r = _rig(child_env, "status", "--timeout", "30")
        assert r.returncode == 0, r.stderr
        assert "state       not started" in r.stdout and "mode        lockstep" in r.stdout, r.stdout
        r = _rig(child_env, "start", "--timeout", "30")
        assert r.returncode == 0 and "rig start: ok" in r.stdout, r
        r = _rig(child_env, "wait", "--timeout", "120")
        assert r.returncode == 0 and "run ended at t = 0.50" in r.stdout, r
        r = _rig(child_env, "status", "--json")
        assert r.returncode == 0, r.stderr
        st = json.loads(r.stdout.splitlines()[-1])
        assert st["cycles"] == 56 and st["commands_received"] == 56 and st["commands_missed"] == 0, st
        assert "state       done" in r.stdout and "cycles      56" in r.stdout, r.stdout
        assert "received 56, missed 0, late 0, refused 0" in r.stdout and "trips 0" in r.stdout, r.stdout
        r = _rig(child_env, "topics")
        assert r.returncode == 0, r.stderr
        listed = dict(ln.split(" [", 1) for ln in r.stdout.splitlines())
        for topic, typ in (("/clock", "rosgraph_msgs/msg/Clock"), ("/rig/joint_pots", "sensor_msgs/msg/JointState"),
                           ("/rig/torque_cmd", "std_msgs/msg/Float64MultiArray"),
                           ("/rig_sim/stats", "std_msgs/msg/String")):
            assert listed.get(topic) == typ + "]", (topic, r.stdout)
        # the rig's own end-of-run line agrees with what status showed
        _term_all(procs, tmp_path)
        assert '"cycles": 56' in (tmp_path / "rig_sim.log").read_text()
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait(5)


def test_sigint_works_when_inherited_ignored_and_sigterm_cuts_a_stuck_flush(child_env, tmp_path):
    """A node started with SIGINT ignored (`&` in a script, nohup) still stops on SIGINT; and a SIGTERM
    that follows while the SIGINT's flush waits in C for a reader that never acks (a frozen recorder)
    ends it at once instead of when the wait times out (5 s)."""
    def ignore_sigint() -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)

    tr_argv = [str(VENV_BIN / "trajectory_virtual"), "--ros-args", "-p", "use_sim_time:=true"]
    tr = subprocess.Popen(tr_argv, stdout=open(tmp_path / "tr.log", "w"), stderr=subprocess.STDOUT, env=child_env,
                          preexec_fn=ignore_sigint)
    rec = subprocess.Popen([str(VENV_BIN / "hogan-record"), "--all", "-o", str(tmp_path / "bag"), "--ready-file",
                            str(tmp_path / "ready"), "--wait-topics", "/trajectory_virtual/stats"],
                           stdout=open(tmp_path / "rec.log", "w"), stderr=subprocess.STDOUT, env=child_env)
    try:
        end = time.monotonic() + 60
        while not (tmp_path / "ready").is_file():
            assert time.monotonic() < end and rec.poll() is None and tr.poll() is None, \
                (tmp_path / "rec.log").read_text()
            time.sleep(0.1)
        rec.send_signal(signal.SIGSTOP)  # from now on it acknowledges nothing
        time.sleep(1.5)  # a stats message (1 s period) it will never ack
        tr.send_signal(signal.SIGINT)
        time.sleep(0.5)
        assert tr.poll() is None, "expected the SIGINT flush to wait for the frozen reader"
        t0 = time.monotonic()
        tr.send_signal(signal.SIGTERM)
        rc = tr.wait(10)
        dt = time.monotonic() - t0
    finally:
        for p in (tr, rec):
            if p.poll() is None:
                p.send_signal(signal.SIGCONT)
                p.kill()
                p.wait(10)
    assert dt < 0.5, f"SIGTERM during a stuck flush took {dt:.2f} s"
    assert rc == -signal.SIGTERM, rc  # the kernel's default action: nothing in C could hold it


def test_sigint_inherited_ignored_still_stops_the_node(child_env, tmp_path):
    def ignore_sigint() -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)

    log = tmp_path / "impedance_controller.log"
    with open(log, "wb") as fh:
        p = subprocess.Popen([str(VENV_BIN / "impedance_controller")], stdout=fh, stderr=subprocess.STDOUT,
                             env=child_env, preexec_fn=ignore_sigint)
    try:
        # the node is made (its DDS bindings are logged right after): the runner's SIGINT handler is in place
        wait_for_log(log, "DDS participant listening on", 30.0, p)
        t0 = time.monotonic()
        p.send_signal(signal.SIGINT)
        p.wait(timeout=10)
        dt = time.monotonic() - t0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(10)
    out = log.read_text(errors="replace")
    assert p.returncode == 0 and dt < TERM_LIMIT_S, (p.returncode, dt, out[-1000:])
    assert "impedance_controller: stats {" in out


def test_hogan_rig_wait_sees_a_rig_that_exits_when_done(child_env, tmp_path):
    """exit_when_done true (the default): a short run can end, and the rig exit, before `wait` has its
    duration_s (or has seen the rig at all: hence `start --wait`); the rig's going counts as the end."""
    procs = _graph(child_env, tmp_path, duration_s=0.3)
    procs["rig_sim"].kill()
    procs["rig_sim"].wait(10)
    procs["rig_sim"] = start_node("rig_sim", [str(VENV_BIN / "rig_sim"), "--ros-args", "-p", "duration_s:=0.3"],
                                  tmp_path, child_env).proc
    try:
        r = _rig(child_env, "start", "--wait", "--timeout", "60", timeout=90)
        assert r.returncode == 0 and "rig start: ok" in r.stdout and "run ended" in r.stdout, r
        assert procs["rig_sim"].wait(10) == 0
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                p.wait(10)
    r = _rig(child_env, "wait", "--timeout", "1")
    assert r.returncode == 1 and "no rig found" in r.stderr, r


SIGNAL_PROBE = r'''
import os, signal, sys, time
from rclpy.node import Node
from rig_bus import fastpath, runner

MODE, SIG = sys.argv[1], getattr(signal, sys.argv[2])


class Probe(Node):
    """A node whose run() has the signal land in code that does not pass its KeyboardInterrupt on."""

    def __init__(self):
        super().__init__("signal_probe")

    def run(self, executor):
        if MODE == "error":  # a real error, no signal: must stay an error
            raise RuntimeError("a real error")
        try:
            os.kill(os.getpid(), SIG)
            time.sleep(1.0)  # the handler runs at the next bytecode, within this sleep
        except KeyboardInterrupt:
            if MODE == "converted":  # as pybind11 does when the signal lands in take_message
                raise RuntimeError("Unable to convert call argument '0' to Python object") from None
            # "swallowed": dropped, as cffi does with an exception in pymunk's collision callback
        waiter = fastpath.spinner(executor)
        for _ in range(40):
            waiter.spin_once(0.05)
        print("signal_probe: ran on after the signal", file=sys.stderr)
        sys.exit(3)

    def stats(self):
        return {"probe": 1}

    def flush_at_exit(self, timeout_s=1.0):
        pass


sys.exit(runner.main(Probe, "signal_probe", ["signal_probe"]))
'''


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("mode", ["converted", "swallowed", "error"])
def test_a_signal_turned_into_another_exception_still_ends_the_node_cleanly(mode, sig, child_env, tmp_path):
    """A signal whose KeyboardInterrupt C code dropped (cffi) or turned into a RuntimeError (pybind11)
    ends the node as the signal itself does: exit 0 with the stats line. A RuntimeError with no signal
    behind it stays an error (exit 1, traceback)."""
    script = tmp_path / "signal_probe.py"
    script.write_text(SIGNAL_PROBE)
    r = subprocess.run([str(VENV_BIN / "python"), str(script), mode, sig], env=child_env, capture_output=True,
                       text=True, timeout=60)
    if mode == "error":
        assert r.returncode == 1, r.stderr
        assert "RuntimeError: a real error" in r.stderr
    else:
        assert r.returncode == 0, r.stderr
        assert 'signal_probe: stats {"probe": 1}' in r.stderr
        assert "Traceback" not in r.stderr, r.stderr


def test_a_signal_in_a_c_callback_is_marked_pending_not_raised():
    """In a function C calls back through cffi (pymunk's collision callbacks, registered by rig_sim) the
    handler only marks the interrupt (cffi would print a traceback and drop it); raise_pending_interrupt
    raises it after the C call. Anywhere else, in a module nobody registered too, it is raised at once."""
    import sys

    from rig_bus import runner

    import rig_sim.node  # noqa: F401 - registers pymunk's callback module, as the rig's process does
    from rig_sim.mechanism import C_CALLBACK_MODULE

    assert C_CALLBACK_MODULE in runner.c_callback_modules()
    importlib.import_module(C_CALLBACK_MODULE)  # pymunk still calls back from there

    def c_frame(module: str):
        ns: dict = {"__name__": module, "sys": sys}
        exec("def callback(f):\n    return f(sys._getframe())", ns)  # a frame of that module, as cffi runs it
        return ns["callback"]

    try:
        c_frame(C_CALLBACK_MODULE)(lambda frame: runner._raise_interrupt(signal.SIGINT, frame))  # no exception
        with pytest.raises(KeyboardInterrupt):
            runner.raise_pending_interrupt()
        runner.raise_pending_interrupt()  # taken: nothing pending any more
        with pytest.raises(KeyboardInterrupt):
            runner._raise_interrupt(signal.SIGINT, sys._getframe())
        runner.interrupt_taken()
        with pytest.raises(KeyboardInterrupt):  # not registered: raised where it lands
            c_frame("some_other._callbacks")(lambda frame: runner._raise_interrupt(signal.SIGINT, frame))
        with pytest.raises(ValueError):
            runner.register_c_callback_module("")
    finally:
        runner.interrupt_taken()
