"""Black-box cells: anyone's controller node, a process of its own, swept on the lockstep graph.

A cell runs the paper's circle task on a lockstep graph: rig_sim and trajectory_virtual composed in one
process (hogan-composed), the controller as its own process (any language, any executor), and, in the
process that runs the cell, a recorder node and the clients of the rig's services and of the controller's
parameter services. The cell's controller parameters are set over its parameter service and read back,
the run is recorded into a bag of its own, and the bag alone is labelled by the criterion the embedded
cells use (stability.criterion.classify, on hogan-analyze's path for a bag without a controller state:
analysis.analyze.load_run), with the cell's K and B and M = m_n (a black box's target inertia is unknown;
m_n is what a controller without inertia shaping realises, as the embedded jt_pd cells assume).

The graph stays up between cells: /rig_sim/reset puts the rig back to its initial state and
trajectory_virtual restarts with the rig's clock, so the next cell costs its run only. A graph is one per
process that runs cells (a pool worker, a Dask worker), in a ROS domain it leases
(base.rosenv.lease_domain); it is rebuilt when a cell needs another rig or trajectory (--axis rig.*,
trajectory.*), duration or controller. A controller that dies, hangs (no answer within the rig's
lockstep.start_wait_s, its warm-up) or refuses a parameter gives the cell an `error` row naming which;
it is restarted (with the rig, if a run was on) for the next cell.

A controller sees the next run as one when the stamps go back (rig_sim restarts t from 0): the project's
controllers and examples/jt_controller.py take a stamp more than 1 s before the newest as a new stream,
so a cell lasts at least MIN_DURATION_S.
"""
from __future__ import annotations

import atexit
import hashlib
import json
import math
import shutil
import signal
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import yaml

from rig_bus import topics

from hogan_lab.analysis.analyze import load_run
from hogan_lab.bags.bagio import open_bag
from hogan_lab.bags.recorder import DISCOVERY_PERIOD_S, FLUSH_PERIOD_S, NODE_NAME as RECORDER_NODE, Recorder, \
    RecorderRun, TopicSelection
from hogan_lab.bags.writer import BagWriter
from hogan_lab.base.nodeparams import barrier_mounted, default_params, write_params_file
from hogan_lab.base.rosenv import ensure_local_discovery, lease_domain, ros_env
from hogan_lab.running.process import NodeProcess, console_script, exit_description
from hogan_lab.running.rigctl import NoRig, ParamClient, parameter_from_text, value_text
from hogan_lab.running.scenario import controller_argv
from hogan_lab.stability import axes as axes_mod
from hogan_lab.stability.cells import CRITERION_VERSION, DURATION_S
from hogan_lab.stability.criterion import classify
from hogan_lab.stability.inprocess import configs, reference_normal_inertia

BLACKBOX_VERSION = "blackbox-1"  # bump when the graph, the recording or the labelling of a cell change
LAW_PREFIX = "node:"  # a black-box row's law column: node:<controller node>
TASK = "circle"  # trajectory_virtual's task (the probe is the embedded path's own x0 profile)
MIN_DURATION_S = 1.5  # s: a run's stamps must go back more than 1 s for a controller to see a new run
READY_S = 60.0  # wall s for a new graph (both processes, the recorder's match) to come up
PARAM_S = 10.0  # wall s the controller's parameter service gets to answer (a set, a read back)
FLUSH_S = 10.0  # wall s, after the rig's end, for the recorder to hold every message the rig counted
STEP_S = 0.02  # wall s between the checks of a waiting loop (each spins the executor)
# What a cell records: the rig's samples and truth, x0, the commands and the rig's stats (the counts the
# recorder waits for). Markers off: no reader, nothing drawn.
RECORDED = (topics.CLOCK, topics.JOINT_POTS, topics.JOYSTICK, topics.JOYSTICK_CLIPPED, topics.TORQUE_CMD,
            topics.VIRTUAL_POSITION, topics.TRUTH_JOINTS, topics.TRUTH_TIP, topics.TRUTH_CONTACT_FORCE,
            topics.RIG_STATS)
# rig_sim parameters the graph sets itself: one run after another on ~/start and ~/reset
GRAPH_RIG = {"mode": "lockstep", "autostart": False, "exit_when_done": False, "markers": False,
             "use_sim_time": False, "start.wait_for_readers": RECORDER_NODE}


class CellError(RuntimeError):
    """A cell that could not be run: `kind` names who failed (controller died / hung / refused, graph)."""

    def __init__(self, kind: str, text: str) -> None:
        super().__init__(f"{kind}: {text}")
        self.kind = kind


@dataclass(frozen=True)
class BlackBoxCell:
    """One black-box cell (SI units). axes: rig./trajectory. values ((name, value), ...); node_axes: the
    controller's own parameters ((name, value), ...), set over its parameter service with k_param = K and
    b_param = B."""

    executable: str          # as given: a console script name, a Python file or an executable
    argv: tuple[str, ...]    # what starts it (scenario.controller_argv)
    exe_sha256: str          # the content hash of the file argv runs
    node: str                # its node's fully qualified name, '/jt_controller'
    k_param: str             # the controller's parameter of the target stiffness K, N/m (a float)
    b_param: str             # ... of the target damping B, N s/m
    k_npm: float
    b_nspm: float
    node_axes: tuple[tuple[str, Any], ...] = ()
    axes: tuple[tuple[str, Any], ...] = ()
    duration_s: float = DURATION_S
    task: str = TASK

    # the columns an embedded cell has, at a black box's values (outputs, the progress line)
    force_feedback = False   # not the sweep's to set: the controller's own
    m_ratio = 1.0
    env_k_npm = 0.0

    @property
    def law(self) -> str:
        return LAW_PREFIX + self.node.lstrip("/")

    def key(self, rig_overrides: dict[str, Any] | None = None) -> str:
        """SHA-256 (20 hex digits) of what defines the row: the executable's content, the parameters,
        the rig and trajectory the graph gets, the task, the criterion."""
        rig, traj = graph_params(self, rig_overrides)
        rig_cfg, _ctrl, profile = configs(rig=rig, trajectory=traj)
        doc = {"criterion": CRITERION_VERSION, "blackbox": BLACKBOX_VERSION, "exe_sha256": self.exe_sha256,
               "node": self.node, "k_param": self.k_param, "b_param": self.b_param, "k": self.k_npm,
               "b": self.b_nspm, "node_axes": [list(a) for a in self.node_axes], "duration_s": self.duration_s,
               "rig": rig_cfg.to_dict(), "profile": {"type": type(profile).__name__, **asdict(profile)}}
        return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:20]

    def parameters(self) -> list[tuple[str, Any]]:
        """The controller's parameters of this cell, in the order they are set."""
        return [(self.k_param, self.k_npm), (self.b_param, self.b_nspm), *self.node_axes]

    def row(self, rig_overrides: dict[str, Any] | None = None) -> dict[str, Any]:
        """Run the cell on this process' graph; its table row (an `error` row if it failed)."""
        try:
            return run_blackbox_cell(self, rig_overrides)
        except Exception as exc:  # noqa: BLE001 - one bad cell must not kill the sweep; it is reported
            return self.error_row(rig_overrides, exc)

    def base_row(self) -> dict[str, Any]:
        return {"law": self.law, "task": self.task, "force_feedback": self.force_feedback,
                "env_k_npm": self.env_k_npm, "k_npm": self.k_npm, "b_nspm": self.b_nspm, "m_ratio": self.m_ratio,
                "controller_executable": self.executable, **{f"node.{n}": v for n, v in self.node_axes},
                **dict(self.axes)}

    def error_row(self, rig_overrides: dict[str, Any] | None, exc: BaseException) -> dict[str, Any]:
        text = str(exc) if isinstance(exc, CellError) else f"{type(exc).__name__}: {exc}"
        rig, _traj = graph_params(self, rig_overrides)
        m_n = reference_normal_inertia(*configs(rig=rig)[:2])  # the maps place every row by it
        return {**self.base_row(), "m_kg": m_n, "m_n_kg": m_n, "label": "error", "error": text,
                "key": self.key(rig_overrides)}


def resolve_controller(executable: str) -> tuple[tuple[str, ...], str]:
    """(argv, SHA-256 of the file it runs) of a controller named as --controller-executable names it;
    ValueError naming what is wrong."""
    argv = controller_argv("--controller-executable", executable, None)
    path = Path(argv[-1])
    return argv, hashlib.sha256(path.read_bytes()).hexdigest()


def node_name(name: str) -> str:
    """'/jt_controller' of 'jt_controller' or '/jt_controller'; ValueError if it is no node name."""
    n = (name or "").strip().strip("/")
    if not n or any(not (c.isalnum() or c in "_/") for c in n) or n[0].isdigit():
        raise ValueError(f"--controller-node: expected a node name such as jt_controller, got {name!r}")
    return "/" + n


def parse_node_axis(spec: str) -> tuple[str, tuple[Any, ...]]:
    """'NAME=v1,v2' -> (name, values) (YAML values, as --axis reads them); ValueError naming what is wrong."""
    name, sep, values = spec.partition("=")
    name = name.strip()
    if not sep or not name or not values.strip() or any(c.isspace() for c in name):
        raise ValueError(f"--node-axis {spec!r}: expected NAME=v1,v2,... (the controller's own parameter name)")
    return name, _values(name, values)


def _values(name: str, text: str) -> tuple[Any, ...]:
    try:
        vals = tuple(axes_mod._hashable(yaml.safe_load(v)) for v in axes_mod._split(text))
    except (yaml.YAMLError, ValueError) as exc:
        raise ValueError(f"--node-axis {name}: a value is not a parameter value: {exc}") from None
    if len(set(map(repr, vals))) != len(vals):
        raise ValueError(f"--node-axis {name}: a value is given twice: {text.strip()}")
    return vals


def blackbox_grid(executable: str, node: str, k_param: str, b_param: str, k: Sequence[float],
                  b: Sequence[float], node_axes: Sequence[tuple[str, Sequence[Any]]] = (),
                  axes: Sequence[axes_mod.Axis] = (), duration_s: float = DURATION_S) -> list[BlackBoxCell]:
    """The cells of the product (rig and trajectory axes slowest, so that a worker's graph is rebuilt
    seldom; then the node axes, B, K); ValueError naming a bad argument."""
    argv, sha = resolve_controller(executable)
    node = node_name(node)
    if not (math.isfinite(float(duration_s)) and float(duration_s) >= MIN_DURATION_S):
        raise ValueError(f"--duration: a black-box cell lasts at least {MIN_DURATION_S:g} s (the controller "
                         f"sees a new run when the stamps go back more than 1 s), got {duration_s!r}")
    for name in (k_param, b_param):
        if not name or any(c.isspace() for c in name):
            raise ValueError(f"--k-param/--b-param: expected the controller's parameter names, got {name!r}")
    if k_param == b_param:
        raise ValueError(f"--k-param and --b-param name the same parameter {k_param!r}")
    names = [n for n, _ in node_axes]
    for n in names:
        if n in (k_param, b_param):
            raise ValueError(f"--node-axis {n}: set by --k/--b through --k-param/--b-param")
        if names.count(n) > 1:
            raise ValueError(f"--node-axis {n}: given twice")
    for name, _ in axes:
        if name.partition(".")[0] not in ("rig", "trajectory"):
            raise ValueError(f"--axis {name}: a black-box sweep takes rig. and trajectory. axes (the controller's "
                             "own parameters: --node-axis)")
        if name in GRAPH_RIG or name.partition(".")[2] in GRAPH_RIG or name == "rig.duration_s":
            raise ValueError(f"--axis {name}: set by the black-box graph itself")
    axes_mod.check_axes(axes)
    for v in (*k, *b):
        if isinstance(v, bool) or not math.isfinite(float(v)) or float(v) < 0:
            raise ValueError(f"--k/--b: must be finite and >= 0, got {v!r}")
    cells = []
    for setting in axes_mod.settings(axes):
        for nset in axes_mod.settings(list(node_axes)):
            cells += [BlackBoxCell(executable, argv, sha, node, k_param, b_param, float(kv), float(bv), nset, setting,
                                   float(duration_s)) for bv in b for kv in k]
    return cells


def graph_params(cell: BlackBoxCell, rig_overrides: dict[str, Any] | None = None
                 ) -> tuple[dict[str, Any], dict[str, Any]]:
    """The rig's and trajectory_virtual's parameters of a cell's graph (dotted names)."""
    ax = axes_mod.expand(cell.axes)
    rig = {**(rig_overrides or {}), **ax["rig"], **GRAPH_RIG, "duration_s": cell.duration_s}
    traj = {**ax["trajectory"], "use_sim_time": True}
    return rig, traj


# ---- the graph -----------------------------------------------------------------------------------------
class Graph:
    """One lockstep graph that runs cells one after another (see the module's docstring)."""

    def __init__(self, cell: BlackBoxCell, rig_overrides: dict[str, Any] | None, workdir: Path) -> None:
        self.ident = graph_identity(cell, rig_overrides)
        self.rig, self.traj = graph_params(cell, rig_overrides)
        self.argv, self.node_path = cell.argv, cell.node
        self.duration_s = cell.duration_s
        self.workdir = Path(workdir)
        self.warm_s = float(configs(rig={k: v for k, v in self.rig.items()})[0].lockstep.start_wait_s)
        self.lease = lease_domain()
        self.env = ros_env(self.lease.domain_id)
        self.procs: dict[str, NodeProcess] = {}
        self.runs = 0  # runs of this rig so far (its stats' `run` counts them too)
        self.controller_starts = 0
        self._ctx = self.node = self.ex = self.rec = self.rec_run = None
        self._stats: list[dict[str, Any]] = []
        try:
            self._start()
        except BaseException:
            self.close()
            raise

    # -- set-up
    def _start(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from std_msgs.msg import String
        from std_srvs.srv import Trigger

        from rig_bus.qos import LATCHED_QOS  # local import: loads rclpy (a graph's, not the sweep's, need)

        ensure_local_discovery()
        self._ctx = rclpy.context.Context()
        rclpy.init(context=self._ctx, domain_id=self.lease.domain_id,
                   signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node("hogan_blackbox", context=self._ctx, start_parameter_services=False)
        self.ex = SingleThreadedExecutor(context=self._ctx)
        self.ex.add_node(self.node)
        self._start_cli = self.node.create_client(Trigger, topics.RIG_START_SERVICE)
        self._reset_cli = self.node.create_client(Trigger, topics.RIG_RESET_SERVICE)
        self.node.create_subscription(String, topics.RIG_STATS, self._on_stats, LATCHED_QOS)
        recorded = list(RECORDED) + ([topics.TRUTH_BARRIER] if barrier_mounted(self.rig) else [])
        self.recorded = recorded
        idle = BagWriter(self.workdir / f"idle{time.monotonic_ns()}", {}, {})
        self.rec = Recorder(idle, TopicSelection(tuple(recorded)), self._ctx, use_sim_time=True,
                            log=lambda s: None, node_name=RECORDER_NODE)
        self.ex.add_node(self.rec.node)
        # ready on the rig's and trajectory's topics; the controller's commands are waited for per run (_run)
        self.rec_run = RecorderRun(self.rec, [t for t in recorded if t != topics.TORQUE_CMD], None, DISCOVERY_PERIOD_S,
                                   FLUSH_PERIOD_S, lambda s: None)
        params = self.workdir / "params"
        files = [write_params_file("rig_sim", self.rig, params / "rig_sim.yaml"),
                 write_params_file("trajectory_virtual", self.traj, params / "trajectory_virtual.yaml")]
        argv = [console_script("hogan-composed"), "--nodes", "rig_sim,trajectory_virtual", "--ros-args"]
        for f in files:
            argv += ["--params-file", str(f)]
        self.procs["graph"] = NodeProcess("graph", argv, self.workdir / "logs" / "graph.log", self.env)
        self.procs["graph"].start()
        self._start_controller()
        end = time.monotonic() + READY_S
        self._wait(lambda: self.rec_run.ready and self._start_cli.service_is_ready()
                   and self._reset_cli.service_is_ready(), end, lambda: "the graph to come up (the recorder matched, "
                   f"the rig's services): {self._missing()}", controller=False)

    def _start_controller(self) -> None:
        """The controller's process (again, after a failure), lockstep: use_sim_time."""
        old = self.procs.pop("controller", None)
        if old is not None:
            old.stop(3.0)
        self.controller_starts += 1
        name = self.node_path.lstrip("/")
        pfile = write_params_file(name, {"use_sim_time": True}, self.workdir / "params" / "controller.yaml")
        p = NodeProcess("controller", [*self.argv, "--ros-args", "--params-file", str(pfile)],
                        self.workdir / "logs" / f"controller_{self.controller_starts}.log", self.env)
        p.start()
        self.procs["controller"] = p

    def _on_stats(self, msg: Any) -> None:
        self._stats = [*self._stats[-20:], json.loads(msg.data)]

    def _missing(self) -> str:
        out = [t for t in self.rec_run.required if not self.rec.matched([t])]
        return "unmatched " + ", ".join(out) if out else "the rig's services"

    # -- what rigctl.ParamClient needs of a session
    def spin_until(self, cond: Any, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while not cond():
            self._check_processes()
            if time.monotonic() >= end:
                return bool(cond())
            self._spin()
        return True

    def _spin(self) -> None:
        self.rec_run.step(time.monotonic())
        self.ex.spin_once(timeout_sec=STEP_S)

    def _check_processes(self, controller: bool = True) -> None:
        g = self.procs["graph"]
        if g.returncode is not None:
            raise CellError("graph", f"the composed rig and trajectory {exit_description(g.returncode)}; last lines "
                                     f"of {g.log_path}:\n{g.tail(8)}")
        c = self.procs["controller"]
        if controller and c.returncode is not None:
            raise CellError("controller died", f"{' '.join(self.argv)} {exit_description(c.returncode)}; last lines "
                                               f"of {c.log_path}:\n{c.tail(8)}")

    def _wait(self, cond: Any, end: float, what: str, controller: bool = True) -> None:
        while not cond():
            self._check_processes(controller)
            if time.monotonic() >= end:
                raise CellError("graph", f"timed out waiting for {what() if callable(what) else what}")
            self._spin()

    def _trigger(self, cli: Any, what: str) -> tuple[bool, str]:
        from std_srvs.srv import Trigger

        fut = cli.call_async(Trigger.Request())
        self._wait(fut.done, time.monotonic() + PARAM_S, f"the rig's {what} service to answer")
        res = fut.result()
        return bool(res.success), res.message

    # -- one cell
    def run(self, cell: BlackBoxCell, bag: Path, config: dict[str, Any]) -> dict[str, Any]:
        """Reset (after the first run), the controller's parameters set and read back, the run recorded into
        `bag`; the rig's final stats. CellError naming who failed."""
        self._check_processes()
        if self.runs:
            ok, why = self._trigger(self._reset_cli, "reset")
            if not ok:
                raise CellError("graph", f"the rig refused its reset: {why}")
        read_back = self._set_parameters(cell)
        config = {**config, "controller": read_back}
        self.rotate(bag, config)
        self._await_controller_publisher()
        start_counts = dict(self.rec.counts)
        run_no = self.runs + 1
        ok, why = self._trigger(self._start_cli, "start")
        self.runs = run_no
        if not ok:
            raise CellError("graph", f"the rig refused to start: {why}")
        final = self._await_end(run_no, start_counts)
        self._await_recorded(final, start_counts)
        return final

    def rotate(self, bag: Path | None, config: dict[str, Any] | None = None) -> None:
        """Record into a new bag (None: an idle one, between runs, thrown away); the previous one closed."""
        path = Path(bag) if bag is not None else self.workdir / f"idle{time.monotonic_ns()}"
        old = self.rec.switch_writer(BagWriter(path, config or {}, {"log_time_clock": "ros_sim_time",
                                                                     "publish_time": "dds_source_timestamp"}))
        old.close()
        if old.path.name.startswith("idle"):
            shutil.rmtree(old.path, ignore_errors=True)

    def _set_parameters(self, cell: BlackBoxCell) -> dict[str, Any]:
        """Each of the cell's controller parameters set, then all read back; CellError (refused, hung)."""
        out = {}
        self.params = ParamClient(self, self.node_path, PARAM_S)  # its deadline runs from here
        try:
            for name, value in cell.parameters():
                declared, now = self.params.get(name)
                if not declared:
                    raise CellError("controller refused a parameter", f"{self.node_path} has no parameter {name!r}")
                param = parameter_from_text(name, value_text(value) if not isinstance(value, str) else value, now)
                ok, why = self.params.set(param)
                if not ok:
                    why = why or "no reason given"
                    raise CellError("controller refused a parameter",
                                    f"{self.node_path} refused {name} = {value_text(value)}: {why}")
            for name, value in cell.parameters():
                _declared, now = self.params.get(name)
                if not _same(now, value):
                    raise CellError("controller refused a parameter", f"{self.node_path} reads back {name} = "
                                                                       f"{value_text(now)}, set {value_text(value)}")
                out[name] = now
        except NoRig as exc:
            raise CellError("controller hung", f"its parameter service gave no answer within {PARAM_S:g} s ({exc})"
                            ) from None
        finally:
            self.params.close()
        return out

    def _await_controller_publisher(self) -> None:
        """Until the recorder has matched a /rig/torque_cmd writer (the rig's warm-up at most: CellError)."""
        end = time.monotonic() + self.warm_s
        while not self.rec.matched([topics.TORQUE_CMD]):
            self._check_processes()
            if time.monotonic() >= end:
                raise CellError("controller hung", f"no answer within the lockstep warm-up: no {topics.TORQUE_CMD} "
                                                   f"publisher (rig lockstep.start_wait_s = {self.warm_s:g} s)")
            self._spin()

    def _final_stats(self, run_no: int) -> dict[str, Any] | None:
        for st in reversed(self._stats):
            if st.get("run") == run_no and st.get("t_s", 0.0) >= self.duration_s - 1e-9:
                return st
        return None

    def _await_end(self, run_no: int, start_counts: dict[str, int]) -> dict[str, Any]:
        """Until the rig's stats say run `run_no` has ended; CellError if the controller dies, or does not answer
        within the warm-up (the first command), or falls silent for as long in the run."""
        t_last, n_last = time.monotonic(), 0
        torque = topics.TORQUE_CMD
        while True:
            final = self._final_stats(run_no)
            if final is not None:
                return final
            self._check_processes()
            n = self.rec.counts.get(torque, 0) - start_counts.get(torque, 0)
            now = time.monotonic()
            if n != n_last:
                t_last, n_last = now, n
            elif now - t_last > self.warm_s:
                what = ("no answer within the lockstep warm-up" if n == 0
                        else f"no command for {self.warm_s:g} s after {n} answers")
                raise CellError("controller hung", f"{what} (rig lockstep.start_wait_s = {self.warm_s:g} s)")
            self._spin()

    def _await_recorded(self, final: dict[str, Any], start_counts: dict[str, int]) -> None:
        """Until the recorder holds every message of the run the rig counted: its samples, one x0 per /clock,
        each command the rig received."""
        want = {t: n for t, n in final["published"].items() if t in self.recorded}
        want[topics.VIRTUAL_POSITION] = final["published"].get(topics.CLOCK, 0)
        want[topics.TORQUE_CMD] = final["commands_received"]

        def short() -> dict[str, tuple[int, int]]:
            got = {t: self.rec.counts.get(t, 0) - start_counts.get(t, 0) for t in want}
            return {t: (got[t], n) for t, n in want.items() if got[t] < n}

        end = time.monotonic() + FLUSH_S
        while short():
            self._check_processes(controller=False)
            if time.monotonic() >= end:
                raise CellError("graph", f"the recorder lacks messages of the run (got, sent): {short()}")
            self._spin()

    def recover(self, exc: CellError) -> None:
        """After a failed cell: the controller restarted; the rig too if its run may still be on."""
        if exc.kind == "controller refused a parameter":
            return
        raise _Rebuild()

    def close(self) -> None:
        """Every process stopped, the session closed, the domain released."""
        for p in self.procs.values():
            p.interrupt()
        for p in self.procs.values():
            p.stop(5.0)
        self.procs.clear()
        try:
            if self.rec is not None:
                self.rec.writer.close()
                self.rec.close()
            if self.node is not None:
                self.ex.shutdown(timeout_sec=1.0)
                self.node.destroy_node()
            if self._ctx is not None:
                import rclpy

                rclpy.try_shutdown(context=self._ctx)
        finally:
            self.lease.release()


class _Rebuild(Exception):
    """The graph is to be built again (a controller that died or hung, or the graph itself failed)."""


def _same(now: Any, want: Any) -> bool:
    if isinstance(want, (int, float)) and not isinstance(want, bool) and isinstance(now, (int, float)):
        return float(now) == float(want)
    if isinstance(want, (list, tuple)) and isinstance(now, (list, tuple)):
        return len(now) == len(want) and all(_same(a, b) for a, b in zip(now, want))
    return now == want


def graph_identity(cell: BlackBoxCell, rig_overrides: dict[str, Any] | None) -> str:
    """What a graph is built for: the controller, the rig's and trajectory's parameters, the duration."""
    rig, traj = graph_params(cell, rig_overrides)
    return json.dumps([list(cell.argv), cell.exe_sha256, cell.node, rig, traj], sort_keys=True, default=str)


# ---- this process' graph ---------------------------------------------------------------------------------
_GRAPH: Graph | None = None
_WORKDIR: Path | None = None
_LOCK = threading.Lock()


def close_graph() -> None:
    """Stop this process' graph (at exit, on SIGTERM, after a sweep's Dask cells)."""
    global _GRAPH
    g, _GRAPH = _GRAPH, None
    if g is not None:
        g.close()


def _on_term(signum: int, frame: Any) -> None:
    close_graph()
    raise SystemExit(128 + signum)


def _graph_for(cell: BlackBoxCell, rig_overrides: dict[str, Any] | None) -> Graph:
    global _GRAPH, _WORKDIR
    if _GRAPH is not None and _GRAPH.ident != graph_identity(cell, rig_overrides):
        close_graph()
    if _GRAPH is None:
        if _WORKDIR is None:
            _WORKDIR = Path(tempfile.mkdtemp(prefix="hogan-blackbox-"))
            atexit.register(shutil.rmtree, _WORKDIR, True)
            atexit.register(close_graph)  # first: atexit runs the last registered first
            if threading.current_thread() is threading.main_thread():
                signal.signal(signal.SIGTERM, _on_term)  # a pool's terminate: the children go too
        _GRAPH = Graph(cell, rig_overrides, _WORKDIR / f"graph{time.monotonic_ns()}")
    return _GRAPH


def run_blackbox_cell(cell: BlackBoxCell, rig_overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """One cell on this process' graph (built or rebuilt as needed): its row. A failed cell gives an error row
    naming who failed, and the graph is rebuilt for the next cell where it must be."""
    t0 = time.perf_counter()
    with _LOCK:
        g = _graph_for(cell, rig_overrides)
        bag = g.workdir / f"cell{g.runs + 1}"
        config = {"scenario": {"name": "hogan-sweep black box", "mode": "lockstep", "duration_s": cell.duration_s},
                  "variant": {"name": f"K={cell.k_npm:g} B={cell.b_nspm:g}", "controller_argv": list(cell.argv),
                              "controller_node": cell.node},
                  "rig": {**default_params("rig_sim"), **g.rig},
                  "trajectory": {**default_params("trajectory_virtual"), **g.traj}}
        try:
            final = g.run(cell, bag, config)
        except CellError as exc:
            try:
                g.recover(exc)
            except _Rebuild:
                close_graph()
            return {**cell.error_row(rig_overrides, exc), "wall_s": time.perf_counter() - t0}
        g.rotate(None)
    try:
        row = label_bag(cell, bag, rig_overrides)
    finally:
        shutil.rmtree(bag, ignore_errors=True)
    row.update(commands_missed=final.get("commands_missed"), wall_s=time.perf_counter() - t0)
    return row


def label_bag(cell: BlackBoxCell, bag: Path, rig_overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """A black-box cell's row from its bag alone: hogan-analyze's reading (no controller state), the criterion
    with the cell's K, B and M = m_n of the bag's rig."""
    loaded = load_run(bag)
    known = set(configs()[0].to_dict())
    rig_cfg, ctrl_cfg, _ = configs(rig={k: v for k, v in (loaded.config.get("rig") or {}).items() if k in known})
    m_n = reference_normal_inertia(rig_cfg, ctrl_cfg)
    v = classify(loaded.run, loaded.barrier, m_n, cell.b_nspm, cell.k_npm)
    d = v.to_dict()
    row = {**cell.base_row(), "m_kg": m_n, "m_n_kg": m_n, "ff_gain": None, "label": v.label,
           "reasons": ";".join(v.reasons), "predicted": None, "agree": None, "rho_free": None, "rho_contact": None,
           "joystick_clipped_fraction": _clipped_fraction(bag),
           "torque_clipped_fraction": None, "duration_s": cell.duration_s,
           "samples_unanswered": loaded.extra.get("samples_unanswered")}
    for k, val in d.items():
        if k not in row and k not in ("reasons",):
            row[k] = val
    row["key"] = cell.key(rig_overrides)
    return row


def _clipped_fraction(bag: Path) -> float | None:
    b = open_bag(bag)
    if topics.JOYSTICK_CLIPPED not in b.topics():
        return None
    flags = [bool(m.data) for _t, m in b.messages(topics.JOYSTICK_CLIPPED)]
    return float(np.mean(flags)) if flags else None
