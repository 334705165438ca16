"""hogan-view: the live graph on the Foxglove WebSocket protocol (the `foxglove-sdk` server), no ROS install needed
by the viewer (docs/watching.md).

- Topics: every topic of the graph is advertised as a channel, schema encoding `ros2msg` (the definition the
  recorder writes into bags, hogan_lab.bags.schemas), message encoding `cdr`. A topic is subscribed in ROS
  only while a client subscribes to its channel (raw subscription: the serialised bytes go to the socket as
  they came, no Python message on the way), with the QoS that matches every publisher (the recorder's rule).
- Parameters: `<node>.<parameter>` (e.g. `/impedance_controller.K`), get, set and subscribe, over each node's
  rcl_interfaces services and /parameter_events. A refused set keeps the node's value (sent back) and comes
  as a status message, level error, with the node's reason.
- Services: every service of the graph but the nodes' parameter and type-description services (offered as
  parameters, or of no use here), CDR in and out.
- The connection graph, and the ROS time: /clock in lockstep, the system clock otherwise.
- Publishing from a client is off (a browser could command the motors; docs/security.md);
  --allow-client-publish turns it on.
- Bound to 127.0.0.1 (port: --port); another address only with --multihost-address, as for DDS
  (docs/multihost.md). Nothing of the SDK's remote access (its cloud gateway) is used.

Threads: the rclpy executor runs in the main thread; the SDK calls its listener and the service handlers from
threads of its own, which hand their ROS work to the executor (`_in_node`) and wait for the answer.
"""
from __future__ import annotations

import argparse
import json
import os
import queue
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence
from pathlib import Path

from rig_bus import topics
from rig_bus.dds import parse_interfaces
from hogan_lab.base.cli import OneLineParser
from hogan_lab.bags.qos import offered_from_rclpy, request_for_offers
from hogan_lab.bags.schemas import _read_interface, message_class, message_definition, split_type_name
from hogan_lab.base.rosenv import ensure_local_discovery

PROG = "hogan-view"
NODE_NAME = "hogan_view"
LOOPBACK = "127.0.0.1"
DEFAULT_PORT = 8765  # Foxglove's default for a WebSocket connection
DISCOVERY_PERIOD_S = 0.5  # wall s between looks at the graph (new topics, services, nodes)
REALTIME_TIME_PERIOD_S = 0.1  # wall s between time broadcasts while no /clock comes
SERVICE_TIMEOUT_S = 5.0  # wall s a client's service call or parameter request may take
VIEW_NICE = 10  # the bridge's CPU niceness: on a shared core the rig's and the controller's cycles come first
SUBSCRIPTION_DEPTH = 10  # messages kept per forwarded topic (a late joiner of a latched topic gets these)
# rcl_interfaces' parameter services (the parameters capability speaks for them) and the type-description service
_HIDDEN_SERVICE_TYPES = ("rcl_interfaces/srv/", "type_description_interfaces/srv/")
_PARAM_SEP = "."  # '<node>.<parameter>'; node names have no dots, parameter names may (barrier.point_m)


class BadArguments(ValueError):
    """A command-line option refused; the message says which and why."""


def bind_address(multihost_address: str | None) -> str:
    """The address to listen on: loopback, or the one interface address named for multi-host mode."""
    if multihost_address is None:
        return LOOPBACK

    try:
        addrs = parse_interfaces(multihost_address)
    except ValueError as exc:
        raise BadArguments(f"--multihost-address: {exc}") from None
    if len(addrs) != 1:
        raise BadArguments("--multihost-address: name exactly one address of this machine")
    return addrs[0]


def service_definitions(srv_type: str) -> tuple[str, str]:
    """(request, response) ros2msg definitions of `srv_type` ('pkg/srv/Name'), each with its dependencies as the
    recorder writes a message's (hogan_lab.bags.schemas.message_definition). An empty half is written as the one
    member ROS 2 gives an empty structure on the wire, so a CDR reader of the schema reads the bytes as sent."""
    pkg, ns, name = split_type_name(srv_type)
    text = _read_interface(srv_type, ".srv")
    if text is None:
        raise LookupError(f"no .srv definition found for {srv_type!r}")
    lines = text.splitlines(keepends=True)
    cut = next((i for i, ln in enumerate(lines) if ln.strip() == "---"), None)
    if cut is None:
        raise LookupError(f"{srv_type}: no '---' between request and response")
    req_text, res_text = "".join(lines[:cut]), "".join(lines[cut + 1:])
    own = {f"{pkg}/{ns}/{name}_Request": req_text, f"{pkg}/{ns}/{name}_Response": res_text}

    def read(type_name: str, ext: str) -> str | None:
        if type_name in own:
            body = own[type_name]
            if not any(ln.split("#", 1)[0].strip() for ln in body.splitlines()):
                return "uint8 structure_needs_at_least_one_member\n"
            return body if ext == ".msg" else None
        return _read_interface(type_name, ext)

    out = []
    for half in own:
        enc, definition = message_definition(half, read)
        if enc != "ros2msg":
            raise LookupError(f"{half}: no ros2msg definition")
        out.append(definition)
    return out[0], out[1]


# ------------------------------------------------------------------------------------------ parameters
def to_foxglove_parameter(full_name: str, value_msg: Any) -> Any:
    """rcl_interfaces/ParameterValue -> foxglove.Parameter (doubles typed as such: 1.0 stays a float)."""
    import foxglove
    from rcl_interfaces.msg import ParameterType as T
    from rclpy.parameter import parameter_value_to_python

    value = parameter_value_to_python(value_msg)
    hint = {T.PARAMETER_DOUBLE: foxglove.ParameterType.Float64,
            T.PARAMETER_DOUBLE_ARRAY: foxglove.ParameterType.Float64Array,
            T.PARAMETER_BYTE_ARRAY: foxglove.ParameterType.ByteArray}.get(value_msg.type)
    if value is None:
        return foxglove.Parameter(full_name)
    if value_msg.type == T.PARAMETER_BYTE_ARRAY:
        value = bytes(value)
    elif not isinstance(value, (bool, int, float, str)):
        value = [float(v) if value_msg.type == T.PARAMETER_DOUBLE_ARRAY else v for v in value]
    return foxglove.Parameter(full_name, value=value, type=hint)


def to_ros_value(value: Any, ros_type: int) -> Any:
    """A client's value (a Python native) as a ParameterValue of the node's type `ros_type`; ValueError if it
    is not one (a client cannot change a parameter's type: the node's descriptor would refuse it anyway)."""
    from rcl_interfaces.msg import ParameterType as T
    from rcl_interfaces.msg import ParameterValue

    pv = ParameterValue(type=ros_type)

    def num(v: Any) -> float:
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"{v!r} is not a number")
        return float(v)

    def integer(v: Any) -> int:
        if isinstance(v, bool) or not (isinstance(v, int) or (isinstance(v, float) and v.is_integer())):
            raise ValueError(f"{v!r} is not an integer")
        return int(v)

    def seq(v: Any) -> list:
        if not isinstance(v, list):
            raise ValueError(f"{v!r} is not an array")
        return v

    if ros_type == T.PARAMETER_BOOL and isinstance(value, bool):
        pv.bool_value = value
    elif ros_type == T.PARAMETER_INTEGER:
        pv.integer_value = integer(value)
    elif ros_type == T.PARAMETER_DOUBLE:
        pv.double_value = num(value)
    elif ros_type == T.PARAMETER_STRING and isinstance(value, str):
        pv.string_value = value
    elif ros_type == T.PARAMETER_BYTE_ARRAY and isinstance(value, (bytes, bytearray)):
        pv.byte_array_value = [bytes([b]) for b in value]
    elif ros_type == T.PARAMETER_BOOL_ARRAY and all(isinstance(v, bool) for v in seq(value)):
        pv.bool_array_value = list(value)
    elif ros_type == T.PARAMETER_INTEGER_ARRAY:
        pv.integer_array_value = [integer(v) for v in seq(value)]
    elif ros_type == T.PARAMETER_DOUBLE_ARRAY:
        pv.double_array_value = [num(v) for v in seq(value)]
    elif ros_type == T.PARAMETER_STRING_ARRAY and all(isinstance(v, str) for v in seq(value)):
        pv.string_array_value = list(value)
    else:
        raise ValueError(f"{value!r} does not fit the parameter's type ({ros_type})")
    return pv


def split_parameter_name(full_name: str) -> tuple[str, str]:
    """'/impedance_controller.K' -> ('/impedance_controller', 'K'); ValueError naming a bad one."""
    node, sep, name = full_name.partition(_PARAM_SEP)
    if not sep or not node.startswith("/") or not name:
        raise ValueError(f"parameter {full_name!r}: expected '/<node>{_PARAM_SEP}<parameter>'")
    return node, name


# ------------------------------------------------------------------------------------------ the node
@dataclass
class _Topic:
    name: str
    type_name: str
    channel: Any
    subscription: Any = None
    clients: int = 0


@dataclass
class _Stats:
    forwarded: dict[str, int] = field(default_factory=dict)  # topic -> messages sent on to the clients
    refused_sets: int = 0
    service_calls: int = 0
    client_published: int = 0


class ViewBridge:
    """The bridge's ROS node and its WebSocket server (start with `start()`, spin `node`, end with `close()`)."""

    def __init__(self, host: str = LOOPBACK, port: int = DEFAULT_PORT, allow_client_publish: bool = False,
                 context: Any = None) -> None:
        import foxglove
        from rclpy.node import Node

        self.node = Node(NODE_NAME, context=context)
        self.host, self.requested_port = host, port
        self.allow_client_publish = allow_client_publish
        self._fg_ctx = foxglove.Context()
        self._topics: dict[str, _Topic] = {}
        self._services: dict[str, str] = {}  # name -> type, as offered
        self._clients: dict[tuple[str, str], Any] = {}  # (service, type) -> rclpy client
        self._param_types: dict[str, int] = {}  # full name -> rcl type, as last read
        self._param_subs: set[str] = set()
        self._publishers: dict[tuple[int, int], Any] = {}  # (client id, client channel id) -> rclpy publisher
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._graph_wanted = False
        self._clock_seen = False
        self._time_ns = time.time_ns()
        self.stats = _Stats()
        self._guard = self.node.create_guard_condition(self._run_jobs)
        self.server: Any = None

    # ---- start and stop ------------------------------------------------------------------------
    def start(self) -> int:
        """Start the server and the node's timers; returns the port it listens on."""
        import foxglove
        from foxglove.websocket import Capability
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rcl_interfaces.msg import ParameterEvent
        from rclpy.qos import qos_profile_parameter_events
        from rosgraph_msgs.msg import Clock

        caps = [Capability.Parameters, Capability.Services, Capability.ConnectionGraph, Capability.Time]
        if self.allow_client_publish:
            caps.append(Capability.ClientPublish)
        self.server = foxglove.start_server(
            name=PROG, host=self.host, port=self.requested_port, capabilities=caps, server_listener=_Listener(self),
            supported_encodings=["cdr"], context=self._fg_ctx)
        self.node.create_subscription(Clock, topics.CLOCK, self._on_clock,
                                      QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.node.create_subscription(ParameterEvent, "/parameter_events", self._on_parameter_event,
                                      qos_profile_parameter_events)
        self.node.create_timer(DISCOVERY_PERIOD_S, self.discover)
        self.node.create_timer(REALTIME_TIME_PERIOD_S, self._tick_time)
        self.discover()
        return int(self.server.port)

    def close(self) -> None:
        if self.server is not None:
            self.server.stop()
            self.server = None
        for t in self._topics.values():
            t.channel.close()
        self.node.destroy_node()

    # ---- work handed to the executor's thread --------------------------------------------------
    def _in_node(self, fn: Callable[[Callable[[Any], None]], None], timeout_s: float = SERVICE_TIMEOUT_S) -> Any:
        """Run fn(done) in the executor's thread; fn calls done(result) now or later (an exception as the
        result is raised here). TimeoutError after timeout_s."""
        ev, box = threading.Event(), {}

        def done(result: Any) -> None:
            box["r"] = result
            ev.set()

        self._jobs.put((fn, done))
        self._guard.trigger()
        if not ev.wait(timeout_s):
            raise TimeoutError(f"no answer within {timeout_s:g} s")
        if isinstance(box["r"], BaseException):
            raise box["r"]
        return box["r"]

    def _run_jobs(self) -> None:
        while True:
            try:
                fn, done = self._jobs.get_nowait()
            except queue.Empty:
                return
            try:
                fn(done)
            except Exception as exc:  # noqa: BLE001 - goes back to the waiting thread
                done(exc)

    def _call(self, srv_type: Any, name: str, request: Any, timeout_s: float = SERVICE_TIMEOUT_S) -> Any:
        """Call service `name` with `request` from a non-executor thread; its response (TimeoutError, LookupError)."""
        def go(done: Callable[[Any], None]) -> None:
            key = (name, f"{srv_type.__module__}.{srv_type.__name__}")
            cli = self._clients.get(key)
            if cli is None:
                cli = self._clients[key] = self.node.create_client(srv_type, name)
            if not cli.service_is_ready():
                done(LookupError(f"service {name} is not available"))
                return
            fut = cli.call_async(request)
            fut.add_done_callback(lambda f: done(f.exception() or f.result()))

        return self._in_node(go, timeout_s)

    # ---- the graph -------------------------------------------------------------------------------
    def discover(self) -> None:
        """Advertise new topics and services, withdraw vanished ones, refresh the connection graph."""
        import foxglove

        present = {}
        for topic, types in self.node.get_topic_names_and_types():
            if len(types) == 1 and self.node.count_publishers(topic) > 0:
                present[topic] = types[0]
        with self._lock:
            for topic, type_name in present.items():
                known = self._topics.get(topic)
                if known is not None and known.type_name == type_name:
                    continue
                try:
                    enc, definition = message_definition(type_name)
                except (LookupError, ValueError) as exc:
                    self.node.get_logger().warn(f"not offering {topic}: {exc}", once=True)
                    continue
                schema = foxglove.Schema(name=type_name, encoding=enc, data=definition.encode())
                ch = foxglove.Channel(topic, schema=schema, message_encoding="cdr", context=self._fg_ctx)
                self._topics[topic] = _Topic(topic, type_name, ch)
            for topic in [t for t in self._topics if t not in present]:
                gone = self._topics.pop(topic)
                if gone.subscription is not None:
                    self.node.destroy_subscription(gone.subscription)
                gone.channel.close()
        self._discover_services()
        if self._graph_wanted:
            self.server.publish_connection_graph(self._connection_graph())

    def _discover_services(self) -> None:
        import foxglove

        present = {n: t[0] for n, t in self.node.get_service_names_and_types()
                   if len(t) == 1 and not t[0].startswith(_HIDDEN_SERVICE_TYPES) and not n.startswith(f"/{NODE_NAME}/")}
        new = []
        for name, srv_type in present.items():
            if self._services.get(name) == srv_type:
                continue
            try:
                req_def, res_def = service_definitions(srv_type)
            except (LookupError, ValueError) as exc:
                self.node.get_logger().warn(f"not offering service {name}: {exc}", once=True)
                continue
            schema = foxglove.ServiceSchema(
                srv_type,
                request=foxglove.MessageSchema(encoding="cdr", schema=foxglove.Schema(
                    name=f"{srv_type}_Request", encoding="ros2msg", data=req_def.encode())),
                response=foxglove.MessageSchema(encoding="cdr", schema=foxglove.Schema(
                    name=f"{srv_type}_Response", encoding="ros2msg", data=res_def.encode())))
            if name in self._services:
                self.server.remove_services([name])
            new.append(foxglove.Service(name, schema=schema, handler=self._service_handler(name, srv_type)))
            self._services[name] = srv_type
        if new:
            self.server.add_services(new)
        gone = [n for n in self._services if n not in present]
        if gone:
            self.server.remove_services(gone)
            for n in gone:
                del self._services[n]

    def _connection_graph(self) -> Any:
        import foxglove

        g = foxglove.ConnectionGraph()
        me = f"/{NODE_NAME}"
        for topic, _types in self.node.get_topic_names_and_types():
            pubs = sorted({_fqn(i) for i in self.node.get_publishers_info_by_topic(topic)} - {me})
            subs = sorted({_fqn(i) for i in self.node.get_subscriptions_info_by_topic(topic)} - {me})
            if pubs:
                g.set_published_topic(topic, pubs)
            if subs:
                g.set_subscribed_topic(topic, subs)
        for name, ns in self.node.get_node_names_and_namespaces():
            fqn = (ns.rstrip("/") + "/" + name)
            if fqn == me:
                continue
            for srv, _t in self.node.get_service_names_and_types_by_node(name, ns):
                g.set_advertised_service(srv, [fqn])
        return g

    # ---- topics ----------------------------------------------------------------------------------
    def client_subscribed(self, topic: str, delta: int) -> None:
        """A client subscribed (+1) to or left (-1) a channel: the ROS subscription follows (executor thread)."""
        def go(done: Callable[[Any], None]) -> None:
            with self._lock:
                t = self._topics.get(topic)
                if t is None:
                    done(None)
                    return
                t.clients = max(0, t.clients + delta)
                if t.clients and t.subscription is None:
                    t.subscription = self._subscribe(t)
                elif not t.clients and t.subscription is not None:
                    self.node.destroy_subscription(t.subscription)
                    t.subscription = None
            done(None)

        self._jobs.put((go, lambda _r: None))
        self._guard.trigger()

    def _subscribe(self, t: _Topic) -> Any:
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        offers = [offered_from_rclpy(i.qos_profile) for i in self.node.get_publishers_info_by_topic(t.name)]
        reliable, latched = request_for_offers(offers)
        qos = QoSProfile(depth=SUBSCRIPTION_DEPTH,
                         reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
        log = t.channel.log
        now = self._now_ns
        counts, name = self.stats.forwarded, t.name
        counts.setdefault(name, 0)

        def forward(data: bytes) -> None:
            log(data, log_time=now())
            counts[name] += 1

        return self.node.create_subscription(message_class(t.type_name), t.name, forward, qos, raw=True)

    # ---- time ------------------------------------------------------------------------------------
    def _now_ns(self) -> int:
        return self._time_ns if self._clock_seen else time.time_ns()

    def _on_clock(self, msg: Any) -> None:
        self._clock_seen = True
        self._time_ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec
        if self.server is not None:
            self.server.broadcast_time(self._time_ns)

    def _tick_time(self) -> None:
        if not self._clock_seen and self.server is not None:
            self.server.broadcast_time(time.time_ns())

    # ---- parameters ------------------------------------------------------------------------------
    def _nodes(self) -> list[str]:
        me = f"/{NODE_NAME}"
        out = []
        for name, ns in self._in_node(lambda done: done(self.node.get_node_names_and_namespaces())):
            fqn = ns.rstrip("/") + "/" + name
            if fqn != me and not name.startswith("_"):
                out.append(fqn)
        return sorted(set(out))

    def get_parameters(self, full_names: Sequence[str]) -> list[Any]:
        """The named parameters (all of every node for none), as foxglove.Parameters; a node that does not
        answer is left out (a status says so)."""
        from rcl_interfaces.srv import GetParameters, ListParameters

        wanted: dict[str, list[str]] = {}
        if full_names:
            for full in full_names:
                try:
                    node, name = split_parameter_name(full)
                except ValueError:
                    continue
                wanted.setdefault(node, []).append(name)
        else:
            for node in self._nodes():
                try:
                    res = self._call(ListParameters, f"{node}/list_parameters", ListParameters.Request())
                except (LookupError, TimeoutError):
                    continue
                wanted[node] = sorted(res.result.names)
        out = []
        for node, names in wanted.items():
            try:
                res = self._call(GetParameters, f"{node}/get_parameters", GetParameters.Request(names=names))
            except (LookupError, TimeoutError) as exc:
                self.status_error(f"{node}: parameters not read: {exc}")
                continue
            for name, value in zip(names, res.values):
                full = f"{node}{_PARAM_SEP}{name}"
                if value.type != 0:
                    self._param_types[full] = value.type
                    out.append(to_foxglove_parameter(full, value))
        return out

    def set_parameters(self, params: Sequence[Any]) -> list[Any]:
        """Set each on its node; a refusal (the node's or a type that does not fit) becomes an error status with
        the reason; returns every named parameter's value on the node afterwards (the old one if refused)."""
        from rcl_interfaces.msg import Parameter as ParameterMsg
        from rcl_interfaces.srv import SetParameters

        names = []
        for p in params:
            full = p.name
            names.append(full)
            try:
                node, name = split_parameter_name(full)
                if full not in self._param_types:
                    self.get_parameters([full])
                if full not in self._param_types:
                    raise ValueError("no such parameter")
                value = to_ros_value(p.get_value(), self._param_types[full])
                res = self._call(SetParameters, f"{node}/set_parameters",
                                 SetParameters.Request(parameters=[ParameterMsg(name=name, value=value)]))
                (r,) = res.results
                if not r.successful:
                    raise ValueError(r.reason or "refused by the node, no reason given")
            except (ValueError, LookupError, TimeoutError) as exc:
                self.stats.refused_sets += 1
                self.status_error(f"set {full} refused: {exc}")
        return self.get_parameters(names)

    def subscribe_parameters(self, names: Sequence[str], on: bool) -> None:
        with self._lock:
            (self._param_subs.update if on else self._param_subs.difference_update)(names)

    def _on_parameter_event(self, ev: Any) -> None:
        node = ev.node if ev.node.startswith("/") else "/" + ev.node
        with self._lock:
            subs = set(self._param_subs)
        out = []
        for p in (*ev.new_parameters, *ev.changed_parameters):
            full = f"{node}{_PARAM_SEP}{p.name}"
            if p.value.type != 0:
                self._param_types[full] = p.value.type
            if full in subs and self.server is not None:
                out.append(to_foxglove_parameter(full, p.value))
        if out:
            self.server.publish_parameter_values(out)

    def status_error(self, text: str) -> None:
        import foxglove

        self.node.get_logger().warn(text)
        if self.server is not None:
            self.server.publish_status(text, foxglove.StatusLevel.Error)

    # ---- services --------------------------------------------------------------------------------
    def _service_handler(self, name: str, srv_type_name: str) -> Callable[[Any], bytes]:
        from rclpy.serialization import deserialize_message, serialize_message

        srv = message_class(srv_type_name)

        def handle(req: Any) -> bytes:
            if req.encoding != "cdr":
                raise ValueError(f"{name}: request encoding {req.encoding!r}; this bridge speaks cdr")
            request = srv.Request() if not srv.Request.get_fields_and_field_types() else \
                deserialize_message(bytes(req.payload), srv.Request)
            self.stats.service_calls += 1
            return serialize_message(self._call(srv, name, request))

        return handle

    # ---- publishing from a client (off by default) -----------------------------------------------
    def client_advertised(self, client_id: int, channel: Any) -> None:
        if not self.allow_client_publish:  # the SDK refuses it without the capability; this does not rely on that
            self.status_error(f"client channel {channel.topic} refused: publishing from clients is off")
            return
        if channel.encoding != "cdr":
            self.status_error(f"client channel {channel.topic}: encoding {channel.encoding!r}; this bridge takes cdr")
            return
        cls = message_class(channel.schema_name)

        def go(done: Callable[[Any], None]) -> None:
            self._publishers[(client_id, channel.id)] = self.node.create_publisher(cls, channel.topic, 10)
            done(None)

        self._in_node(go)

    def client_unadvertised(self, client_id: int, channel_id: int) -> None:
        def go(done: Callable[[Any], None]) -> None:
            pub = self._publishers.pop((client_id, channel_id), None)
            if pub is not None:
                self.node.destroy_publisher(pub)
            done(None)

        self._in_node(go)

    def client_message(self, client_id: int, channel_id: int, data: bytes) -> None:
        pub = self._publishers.get((client_id, channel_id))
        if pub is not None:
            pub.publish(bytes(data))
            self.stats.client_published += 1

    def stats_dict(self) -> dict[str, Any]:
        fwd = {k: v for k, v in dict(self.stats.forwarded).items() if v}
        return {"forwarded": fwd, "forwarded_total": sum(fwd.values()), "refused_sets": self.stats.refused_sets,
                "service_calls": self.stats.service_calls, "client_published": self.stats.client_published}


def _fqn(info: Any) -> str:
    return info.node_namespace.rstrip("/") + "/" + info.node_name


class _Listener:
    """The SDK's ServerListener: each callback hands its work to the bridge."""

    def __init__(self, bridge: ViewBridge) -> None:
        self.b = bridge

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.b.client_subscribed(channel.topic, +1)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        self.b.client_subscribed(channel.topic, -1)

    def on_client_advertise(self, client: Any, channel: Any) -> None:
        self.b.client_advertised(client.id, channel)

    def on_client_unadvertise(self, client: Any, client_channel_id: int) -> None:
        self.b.client_unadvertised(client.id, client_channel_id)

    def on_message_data(self, client: Any, client_channel_id: int, data: bytes) -> None:
        self.b.client_message(client.id, client_channel_id, data)

    def on_get_parameters(self, client: Any, param_names: list[str], request_id: str | None = None) -> list[Any]:
        return self.b.get_parameters(param_names)

    def on_set_parameters(self, client: Any, parameters: list[Any], request_id: str | None = None) -> list[Any]:
        return self.b.set_parameters(parameters)

    def on_parameters_subscribe(self, param_names: list[str]) -> None:
        self.b.subscribe_parameters(param_names, True)

    def on_parameters_unsubscribe(self, param_names: list[str]) -> None:
        self.b.subscribe_parameters(param_names, False)

    def on_connection_graph_subscribe(self) -> None:
        self.b._graph_wanted = True  # published by the next discovery pass (not from here: the SDK would deadlock)

    def on_connection_graph_unsubscribe(self) -> None:
        self.b._graph_wanted = False


# ------------------------------------------------------------------------------------------ main
def parser() -> argparse.ArgumentParser:
    ap = OneLineParser(prog=PROG, description="The running graph on the Foxglove WebSocket protocol: open "
                 "ws://127.0.0.1:PORT in Foxglove (docs/watching.md). Topics, parameters, services, time.",
                 epilog="ROS arguments after --ros-args. The graph is the one of this shell's ROS_DOMAIN_ID "
                        "(source scripts/env.sh first).")
    ap.add_argument("--port", type=int, default=DEFAULT_PORT,
                    help=f"TCP port to listen on (default {DEFAULT_PORT}; 0: any free one, printed)")
    ap.add_argument("--multihost-address", metavar="ADDR", default=None,
                    help="multi-host mode: listen on this interface address of this machine instead of 127.0.0.1 "
                         "(docs/multihost.md, docs/security.md)")
    ap.add_argument("--allow-client-publish", action="store_true",
                    help="let clients publish on the graph's topics (off: a client could command the motors; "
                         "docs/security.md)")
    ap.add_argument("--nice", type=int, default=VIEW_NICE, metavar="N",
                    help=f"raise this process's niceness by N (default {VIEW_NICE}: the realtime nodes get the CPU "
                         "first; 0: as they)")
    ap.add_argument("--ready-file", metavar="FILE", default=None,
                    help="written (JSON: host, port) once the server listens")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    """The bridge's process; the exit code (0, 2 for bad arguments)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ros: list[str] = []
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        argv, ros = argv[:i], argv[i:]
    args = parser().parse_args(argv)
    if not 0 <= args.port <= 65535:
        print(f"{PROG}: bad arguments: --port {args.port}: expected 0 to 65535", file=sys.stderr)
        return 2
    try:
        host = bind_address(args.multihost_address)
    except BadArguments as exc:
        print(f"{PROG}: bad arguments: {exc}", file=sys.stderr)
        return 2

    if args.nice:
        os.nice(max(0, args.nice))
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    ensure_local_discovery()
    rclpy.init(args=[PROG, *ros], signal_handler_options=SignalHandlerOptions.NO)

    def interrupt(_sig: int, _frame: Any) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, interrupt)
    signal.signal(signal.SIGTERM, interrupt)
    bridge = ViewBridge(host, args.port, args.allow_client_publish)
    ex = SingleThreadedExecutor()
    try:
        try:
            port = bridge.start()
        except RuntimeError as exc:  # the SDK's bind error, e.g. the port in use
            print(f"{PROG}: cannot listen on {host}:{args.port}: {exc}", file=sys.stderr)
            return 1
        print(f"{PROG}: listening on ws://{host}:{port} (client publishing "
              f"{'ON' if args.allow_client_publish else 'off'})", flush=True)
        if args.ready_file:
            Path(args.ready_file).write_text(json.dumps({"host": host, "port": port}))
        ex.add_node(bridge.node)
        ex.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        print(f"{PROG}: stats " + json.dumps(bridge.stats_dict(), sort_keys=True), file=sys.stderr, flush=True)
        ex.shutdown()
        bridge.close()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
