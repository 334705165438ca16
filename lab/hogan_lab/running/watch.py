"""Watching a run's graph: the edges that must be connected before the rig starts, the orchestrator's
own node in the run's domain (graph checks, the rig's start call, simulated time) and the progress line.
"""
from __future__ import annotations

import sys
import threading
import time
from typing import Any, TextIO

from rig_bus import topics
from rig_bus.stamp import to_s
from hogan_lab.base.rosenv import ensure_local_discovery
from hogan_lab.running.process import OrchestratorError
from hogan_lab.running.scenario import BUILTIN_CONTROLLER

WATCHER_NODE = "hogan_orchestrator"  # the orchestrator's own node: this name and the run's domain id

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


# rclpy's process-wide set-up (logging, the rosout publishers by node name) is not documented as thread-safe:
# the watchers of runs side by side create and destroy their contexts one at a time.
RCLPY_LIFECYCLE = threading.Lock()


class GraphWatcher:
    """An rclpy node of the orchestrator's own, in the run's domain: graph checks, start, progress."""

    def __init__(self, domain_id: int):
        # rclpy and the message packages: only with a ROS environment sourced (the lab imports without one)
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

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
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.sim_t = 0.0
        self.node.create_subscription(
            Clock, topics.CLOCK, self._on_clock, QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        )

    def _on_clock(self, msg: Any) -> None:
        self.sim_t = to_s(msg.clock)

    def spin(self, timeout_s: float = 0.05) -> None:
        """One pass of the watcher's executor (graph events, /clock), waiting up to timeout_s."""
        self.executor.spin_once(timeout_sec=timeout_s)

    def call_start(self, timeout_s: float) -> str:
        """Call the rig's start service; its answer, or OrchestratorError if it is missing, silent or refuses."""
        from std_srvs.srv import Trigger  # a ROS message package: as rclpy above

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
        """Destroy the node and shut its context down."""
        with RCLPY_LIFECYCLE:
            try:
                self.executor.shutdown()
                self.node.destroy_node()
            finally:
                self._rclpy.try_shutdown(context=self.ctx)


class Progress:
    """A one-line progress display: simulated time against the total."""

    def __init__(self, label: str, total_s: float, stream: TextIO | None = None, enabled: bool = True,
                 tty: bool | None = None):
        self.label, self.total, self.stream, self.enabled = label, total_s, stream or sys.stderr, enabled
        # tty=False: a line now and then, never the one-line bar (runs side by side share the terminal)
        self.tty = (hasattr(self.stream, "isatty") and self.stream.isatty()) if tty is None else tty
        self._last = -1.0
        self._t0 = time.monotonic()

    def update(self, t: float) -> None:
        """Show simulated time t (s): the bar at most every 0.1 s, a line every 5 s without a terminal."""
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
        """The final state at t (s), then the line ended."""
        if self.enabled:
            self._last = -1.0
            self.update(t)
            if self.tty:
                self.stream.write("\n")
