"""The recording node: discovers topics, subscribes raw with QoS matching the publishers, feeds a BagWriter.

rclpy is imported inside the functions, so that importing this module needs no ROS.
"""
from __future__ import annotations

import datetime as _dt
import json
import os
import re
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

from rig_bus.fastpath import spinner
from rig_bus.stamp import to_ns
from hogan_lab.bags.format import (DEFAULT_CHUNK_BYTES, NODE_PARAM_CHANGES_SECTION, NODE_PARAMS_SECTION,
                                   PARAMETER_EVENTS, RECOVER_HINT)
from hogan_lab.bags.metadata import write_atomic
from hogan_lab.bags.qos import DEFAULT_QOS_DEPTH, offered_from_rclpy, request_for_offers
from hogan_lab.bags.schemas import lookup_type_hash, message_class, message_definition
from hogan_lab.bags.writer import BagSummary, BagWriter

NODE_NAME = "hogan_recorder"  # the recorder node's default name
DISCOVERY_PERIOD_S = 0.2  # wall s between discovery passes (new topics, their publishers' QoS)
FLUSH_PERIOD_S = 0.25  # wall s between flushes of the writer's chunk to disk (what a crash may lose)
DRAIN_QUIET_S = 0.1  # wall s without a message after which the drain at the end is done
DRAIN_MAX_S = 2.0  # wall s the drain at the end takes at most


@dataclass(frozen=True)
class TopicSelection:
    """Which topics to record: an explicit list, a regex (re.search, like ros2 bag -e), or all."""

    topics: tuple[str, ...] = ()
    regex: str | None = None
    all_topics: bool = False

    def __post_init__(self) -> None:
        if not (self.topics or self.regex or self.all_topics):
            raise ValueError("topic selection is empty: give topics, a regex or all_topics=True")
        for t in self.topics:
            if not t.startswith("/"):
                raise ValueError(f"topic {t!r} must be absolute (start with '/')")
        if self.regex is not None:
            try:
                re.compile(self.regex)
            except re.error as exc:
                raise ValueError(f"regex {self.regex!r} is invalid: {exc}") from None

    def selects(self, topic: str) -> bool:
        """True if `topic` is to be recorded (regex: re.search, like ros2 bag record -e)."""
        return (
            self.all_topics
            or topic in self.topics
            or (self.regex is not None and re.search(self.regex, topic) is not None)
        )


class Recorder:
    """Thin ROS layer: discovers topics, subscribes raw with matching QoS, feeds a BagWriter."""

    def __init__(
        self,
        writer: BagWriter,
        selection: TopicSelection,
        context: Any = None,
        use_sim_time: bool = False,
        qos_depth: int = DEFAULT_QOS_DEPTH,
        node_name: str = NODE_NAME,
        log: Callable[[str], None] | None = None,
        node_params: bool = False,
    ) -> None:
        import rclpy
        from rclpy.node import Node
        from rclpy.parameter import Parameter

        if qos_depth < 1:
            raise ValueError(f"qos_depth must be >= 1 message (got {qos_depth})")
        self._rclpy = rclpy
        self.writer = writer
        self.selection = selection
        self.qos_depth = qos_depth
        self.node = Node(
            node_name,
            context=context,
            parameter_overrides=[Parameter("use_sim_time", value=bool(use_sim_time))],
        )
        self._subs: dict[str, Any] = {}
        self._topic_meta: dict[str, tuple[str, list[Any], str, str]] = {}  # for switch_writer
        self.counts: dict[str, int] = {}  # messages taken per topic, into whichever writer was current
        self._warned: set[str] = set()
        self.node_params = node_params
        self._param_clients: dict[str, tuple[Any, Any]] = {}  # node -> (list, get) clients, until answered
        self._param_busy: set[str] = set()
        self.parameters: dict[str, dict[str, Any]] = {}  # node -> {parameter: value} at its discovery
        self.parameter_changes: list[dict[str, Any]] = []  # NODE_PARAM_CHANGES_SECTION, in arrival order
        if node_params:
            # Every change after the snapshot (or racing it) is noted with its time; the topic itself is
            # recorded too (discover: PARAMETER_EVENTS is always selected with node_params).
            from rcl_interfaces.msg import ParameterEvent
            from rclpy.qos import qos_profile_parameter_events

            self.node.create_subscription(ParameterEvent, PARAMETER_EVENTS, self._on_parameter_event,
                                          qos_profile_parameter_events)
        self._log = log or (lambda s: self.node.get_logger().info(s))
        self.received = 0  # all messages taken so far (drain detection)

    def discover(self) -> None:
        """Subscribe to every selected topic that has publishers and is not subscribed yet."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        for topic, types in self.node.get_topic_names_and_types():
            if not (self.selection.selects(topic) or (self.node_params and topic == PARAMETER_EVENTS)):
                continue
            if topic in self._subs:
                continue
            infos = self.node.get_publishers_info_by_topic(topic)
            if not infos:
                continue  # QoS comes from the publishers; wait for one
            if len(types) != 1:
                self._warn_once(topic, f"not recording {topic}: more than one type {types}")
                continue
            type_name = types[0]
            try:
                cls = message_class(type_name)
                definition = message_definition(type_name)
            except LookupError as exc:
                self._warn_once(topic, f"not recording {topic}: {exc}")
                continue
            offers = [offered_from_rclpy(i.qos_profile) for i in infos]
            announced = next((str(i.topic_type_hash) for i in infos if str(i.topic_type_hash)), "")
            hash_str = announced or lookup_type_hash(type_name)
            reliable, latched = request_for_offers(offers)
            # Reliable: KEEP_ALL, so a full reader queue back-pressures the writer instead of
            # dropping its oldest samples (KEEP_LAST would, silently, when Python falls behind).
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_ALL if reliable else HistoryPolicy.KEEP_LAST,
                depth=self.qos_depth,
                reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
            )
            self.writer.add_topic(topic, type_name, offers, hash_str, definition)
            self._topic_meta[topic] = (type_name, offers, hash_str, definition)
            self.counts[topic] = 0
            self._subs[topic] = self.node.create_subscription(
                cls, topic, self._callback_for(topic), qos, raw=True
            )
            self._log(f"subscribed {topic} [{type_name}] {'reliable' if reliable else 'best_effort'}"
                      f"{' transient_local' if latched else ''}")

    def snapshot_parameters(self) -> None:
        """Ask every node of the graph once for all its parameters (list_parameters, get_parameters);
        the answers go into the bag's configuration, section NODE_PARAMS_SECTION {node: {name: value}},
        so that a bag of a graph started by hand says what produced it. Later changes: /parameter_events,
        recorded as a topic and noted in NODE_PARAM_CHANGES_SECTION (_on_parameter_event)."""
        from rcl_interfaces.srv import GetParameters, ListParameters

        me = self.node.get_fully_qualified_name()
        for name, ns in self.node.get_node_names_and_namespaces():
            full = ns.rstrip("/") + "/" + name
            if full == me or full in self.parameters or full in self._param_busy:
                continue
            if full not in self._param_clients:
                self._param_clients[full] = (self.node.create_client(ListParameters, f"{full}/list_parameters"),
                                             self.node.create_client(GetParameters, f"{full}/get_parameters"))
            cli_l, cli_g = self._param_clients[full]
            if not (cli_l.service_is_ready() and cli_g.service_is_ready()):
                continue  # a request before the service is matched would be lost: next pass
            self._param_busy.add(full)
            fut = cli_l.call_async(ListParameters.Request())
            fut.add_done_callback(lambda f, full=full: self._on_param_list(full, f))

    def _on_param_list(self, full: str, fut: Any) -> None:
        from rcl_interfaces.srv import GetParameters

        names = sorted(fut.result().result.names)
        g = self._param_clients[full][1].call_async(GetParameters.Request(names=names))
        g.add_done_callback(lambda f: self._on_param_values(full, names, f))

    def _on_param_values(self, full: str, names: list[str], fut: Any) -> None:
        from rclpy.parameter import parameter_value_to_python

        values = {}
        for n, v in zip(names, fut.result().values):
            x = parameter_value_to_python(v)
            values[n] = list(x) if hasattr(x, "tolist") or isinstance(x, tuple) else x
        self.parameters[full] = values
        self._param_busy.discard(full)
        for cli in self._param_clients.pop(full):
            self.node.destroy_client(cli)
        self.writer.add_config(NODE_PARAMS_SECTION, self.parameters)
        self._log(f"parameters of {full}: {len(values)} in the bag's configuration")

    def _on_parameter_event(self, ev: Any) -> None:
        """One node's parameter change: appended to NODE_PARAM_CHANGES_SECTION with its times."""
        from rclpy.parameter import parameter_value_to_python

        if ev.node == self.node.get_fully_qualified_name():
            return

        def plain(v: Any) -> Any:
            x = parameter_value_to_python(v)
            return list(x) if hasattr(x, "tolist") or isinstance(x, tuple) else x

        change = {"t_ns": self.node.get_clock().now().nanoseconds,
                  "stamp_ns": to_ns(ev.stamp), "node": ev.node,
                  "new": {p.name: plain(p.value) for p in ev.new_parameters},
                  "changed": {p.name: plain(p.value) for p in ev.changed_parameters},
                  "deleted": [p.name for p in ev.deleted_parameters]}
        if not change["changed"] and not change["deleted"]:
            return  # declarations only (a node starting): its start-up values are the snapshot's
        self._log(f"parameters of {ev.node} changed: {change['changed']}"
                  + (f", deleted {change['deleted']}" if change["deleted"] else ""))
        self.parameter_changes.append(change)
        self.writer.add_config(NODE_PARAM_CHANGES_SECTION, self.parameter_changes)

    def _warn_once(self, topic: str, text: str) -> None:
        if topic not in self._warned:
            self._warned.add(topic)
            self.node.get_logger().warning(text)

    def _callback_for(self, topic: str) -> Callable[[bytes, Any], None]:
        clock = self.node.get_clock()
        counts = self.counts

        def on_message(data: bytes, info: Any) -> None:
            now = clock.now().nanoseconds
            src = info.get("source_timestamp") if isinstance(info, dict) else None
            seq = info.get("publication_sequence_number") if isinstance(info, dict) else None
            self.writer.write(topic, data, now, src or now, seq or 0)
            self.received += 1
            counts[topic] += 1

        return on_message

    def switch_writer(self, writer: BagWriter) -> BagWriter:
        """Record into `writer` from now on, with the topics subscribed so far (their readers stay
        matched: one bag per run of a graph that stays up); returns the previous writer, still open."""
        for topic, meta in self._topic_meta.items():
            writer.add_topic(topic, *meta)
        old, self.writer = self.writer, writer
        return old

    def matched(self, topics: Iterable[str]) -> bool:
        """True if every topic in `topics` is subscribed and sees at least one publisher."""
        return all(t in self._subs and self._subs[t].get_publisher_count() > 0 for t in topics)

    @property
    def topics(self) -> list[str]:
        return sorted(self._subs)

    def close(self) -> None:
        """Stop the subscriptions and destroy the node (the writer stays open)."""
        for sub in self._subs.values():
            self.node.destroy_subscription(sub)
        self._subs.clear()
        self.node.destroy_node()


class RecorderRun:
    """The recorder's schedule, driven by whoever spins its node (record()'s own loop, or a timer on a
    shared executor: hogan-composed): discovery passes, the ready file once every required topic is
    matched, periodic flushes of the writer, and the drain at the end."""

    def __init__(self, rec: Recorder, required: Sequence[str], ready_file: str | os.PathLike[str] | None,
                 discovery_period_s: float, flush_period_s: float, log: Callable[[str], None]) -> None:
        self.rec, self.required, self.log = rec, list(required), log
        self.ready_file = Path(ready_file) if ready_file is not None else None
        self.discovery_period_s, self.flush_period_s = discovery_period_s, flush_period_s  # s
        self.ready = False
        self._next_discovery = self._next_flush = 0.0  # monotonic s

    def step(self, now: float) -> None:
        """Whatever is due at monotonic time `now` (s): a discovery pass (and the ready file), a flush."""
        rec = self.rec
        if now >= self._next_discovery:
            rec.discover()
            if rec.node_params:
                rec.snapshot_parameters()
            self._next_discovery = now + self.discovery_period_s
            if not self.ready and rec.matched(self.required):
                self.ready = True
                self.log(f"recording: {len(rec.topics)} topics")
                if self.ready_file is not None:
                    write_atomic(self.ready_file, json.dumps(
                        {"pid": os.getpid(), "bag": str(rec.writer.path), "topics": rec.topics}) + "\n")
        if now >= self._next_flush:
            rec.writer.flush()
            self._next_flush = now + self.flush_period_s

    def drain(self, executor: Any, quiet_s: float = DRAIN_QUIET_S, max_s: float = DRAIN_MAX_S) -> None:
        """Take what DDS already delivered: spin until quiet_s pass without a message (at most max_s).
        `executor`: an rclpy executor or a rig_bus.fastpath spinner (its spin_once takes seconds)."""
        rec = self.rec
        t_end = time.monotonic() + max_s
        quiet_since, last = time.monotonic(), rec.received
        spin = executor.spin_once
        while time.monotonic() < t_end and time.monotonic() - quiet_since < quiet_s:
            spin(0.02)
            if rec.received != last:
                last, quiet_since = rec.received, time.monotonic()


def record(
    output: str | os.PathLike[str],
    selection: TopicSelection,
    config: Mapping[str, Any] | None = None,
    duration_s: float | None = None,
    use_sim_time: bool = False,
    ready_file: str | os.PathLike[str] | None = None,
    wait_topics: Sequence[str] = (),
    stop: threading.Event | None = None,
    context: Any = None,
    qos_depth: int = DEFAULT_QOS_DEPTH,
    discovery_period_s: float = DISCOVERY_PERIOD_S,
    flush_period_s: float = FLUSH_PERIOD_S,
    chunk_bytes: int = DEFAULT_CHUNK_BYTES,
    log: Callable[[str], None] = lambda s: print(s, flush=True),
    node_params: bool = False,
) -> BagSummary:
    """Record until `stop` is set or `duration_s` (wall s) passed; then finish the bag.

    `context` is an initialised rclpy Context (None: the default one, already init'ed).
    The ready file (JSON: pid, bag, topics) appears once every topic of selection.topics and
    `wait_topics` is subscribed and matched to a publisher (or after the first discovery
    pass when none is listed).
    """
    if duration_s is not None and duration_s <= 0:
        raise ValueError(f"duration_s must be > 0 s (got {duration_s})")
    for name, v in (("discovery_period_s", discovery_period_s), ("flush_period_s", flush_period_s)):
        if v <= 0:
            raise ValueError(f"{name} must be > 0 s (got {v})")
    from rclpy.executors import SingleThreadedExecutor

    stop = stop or threading.Event()
    bag = Path(output)
    info = {
        "argv": json.dumps(sys.argv),
        "started": _dt.datetime.now().astimezone().isoformat(),
        "log_time_clock": "ros_sim_time" if use_sim_time else "system_time",
        "publish_time": "dds_source_timestamp",
    }
    writer = BagWriter(bag, config, info, chunk_bytes)
    required = list(dict.fromkeys(list(selection.topics) + list(wait_topics)))
    rec = None
    executor = None
    try:
        rec = Recorder(writer, selection, context, use_sim_time, qos_depth, log=log, node_params=node_params)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(rec.node)
        log(f"recording into {bag} (if this process is killed: {RECOVER_HINT.format(bag=bag)})")
        run = RecorderRun(rec, required, ready_file, discovery_period_s, flush_period_s, log)
        # The messages through rig_bus.fastpath's spinner: one wait takes a message of every ready reader,
        # where the executor's spin_once rebuilds its wait set in Python for each message (about 0.2 ms, at
        # 11 topics of 111 Hz most of a realtime recorder's CPU). Its service clients (the parameter
        # snapshots) and the rest go through the executor at every pass (0.1 s).
        waiter = spinner(executor)
        t0 = time.monotonic()
        while not stop.is_set():
            now = time.monotonic()
            if duration_s is not None and now - t0 >= duration_s:
                break
            run.step(now)
            waiter.spin_once(min(0.05, discovery_period_s))
        run.drain(waiter)
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if rec is not None:
            rec.close()
        summary = writer.close()
    return summary
