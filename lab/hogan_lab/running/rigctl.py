"""`hogan-rig`: drive and watch a running rig_sim without a ROS install (the pip install alone).

    hogan-rig start   [--timeout S] [--wait]   call /rig_sim/start (std_srvs/Trigger), waiting for the
                                    service; --wait: then wait for the end of the run
    hogan-rig wait    [--timeout S]   until the rig's run ends (its stats reach duration_s, or it exits)
    hogan-rig status  [--timeout S]   the rig's latest /rig_sim/stats, human readable
    hogan-rig topics  [--wait S]      every topic on the domain with its type (like `ros2 topic list -t`)
    hogan-rig param list NODE             a node's parameter names (like `ros2 param`, over the node's
    hogan-rig param get  NODE NAME        parameter services); get prints the value as YAML, set takes
    hogan-rig param set  NODE NAME VALUE  one (a list of numbers: [5.0,0.0,0.0,5.0], quoted if spaced)

The domain is ROS_DOMAIN_ID (default 0); discovery is the project's closed default (loopback only,
rosenv.ensure_local_discovery) unless a person opened multi-host mode (scripts/env.sh).
Exit codes: 0 done; 1 no rig or node found, a timeout, or the rig or node refused (its reason on stderr);
2 bad arguments.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any

import yaml

from rig_bus import topics
from rig_bus.runner import examples_text

from hogan_lab.base.rosenv import ensure_local_discovery

RIG_NODE = "rig_sim"
# `hogan-rig --help`'s examples (the arguments after `hogan-rig`; tests/test_help_examples.py runs each, in
# this order, against a running graph)
HELP_EXAMPLES = (
    "status",
    "param list /impedance_controller",
    "param get /impedance_controller K",
    "param set /impedance_controller B [5.0,0.0,0.0,5.0]",
    "param set /trajectory_virtual profile fixed",
    "start --wait --timeout 60",
)
ANSWER_S = 2.0  # wall s a parameter service's answer is waited for before asking again (a response to a
# client the server has not matched yet is dropped by its rmw: 'failed to send response')
DISCOVERY_S = 2.0  # wall s `topics` listens at least before listing: DDS discovery takes 1-3 s
STABLE_S = 1.0  # ... and until the list has not changed for this long, s


class NoRig(RuntimeError):
    """No rig or node (or no answer) within the timeout: exit 1 with the message."""


class BadValue(ValueError):
    """A VALUE that is no ROS parameter value: exit 2 with the message."""


class Session:
    """One rclpy context and node for a command; closed on exit."""

    def __init__(self) -> None:
        ensure_local_discovery()  # before rclpy.init: the project's loopback-only DDS profile
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.rclpy = rclpy
        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = rclpy.create_node("hogan_rig_cli", context=self.ctx, start_parameter_services=False)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)

    def spin_until(self, cond: Any, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() >= end:
                return bool(cond())
            self.ex.spin_once(timeout_sec=0.02)
        return True

    def rig_present(self) -> bool:
        return any(n == RIG_NODE for n, _ in self.node.get_node_names_and_namespaces())

    def latest_stats(self, timeout_s: float) -> dict[str, Any]:
        """The rig's last /rig_sim/stats (latched: a late reader gets it); NoRig if none comes."""
        from rig_bus.qos import LATCHED_QOS  # local import: loads rclpy
        from std_msgs.msg import String

        got: list[dict[str, Any]] = []
        sub = self.node.create_subscription(String, topics.RIG_STATS, lambda m: got.append(json.loads(m.data)),
                                            LATCHED_QOS)
        try:
            if not self.spin_until(lambda: bool(got), timeout_s):
                raise NoRig(f"no {topics.RIG_STATS} within {timeout_s:g} s on domain {_domain()}: is rig_sim running "
                            "there (same ROS_DOMAIN_ID, loopback discovery)?")
            return got[-1]
        finally:
            self.node.destroy_subscription(sub)

    def rig_parameters(self, names: list[str], timeout_s: float) -> dict[str, Any]:
        """The rig's current values of `names` over its parameter service; NoRig if it does not answer."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        cli = self.node.create_client(GetParameters, f"/{RIG_NODE}/get_parameters")
        try:
            if not cli.wait_for_service(timeout_sec=timeout_s):
                raise NoRig(f"no rig found: /{RIG_NODE}/get_parameters did not appear within {timeout_s:g} s "
                            f"on domain {_domain()}")
            fut = cli.call_async(GetParameters.Request(names=names))
            if not self.spin_until(fut.done, timeout_s):
                raise NoRig(f"/{RIG_NODE}/get_parameters did not answer within {timeout_s:g} s")
            return {n: parameter_value_to_python(v) for n, v in zip(names, fut.result().values)}
        finally:
            self.node.destroy_client(cli)

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.ctx)


def _domain() -> str:
    return os.environ.get("ROS_DOMAIN_ID", "0")


def cmd_start(s: Session, a: argparse.Namespace) -> int:
    from std_srvs.srv import Trigger

    cli = s.node.create_client(Trigger, topics.RIG_START_SERVICE)
    if not cli.wait_for_service(timeout_sec=a.timeout):
        raise NoRig(f"no rig found: {topics.RIG_START_SERVICE} did not appear within {a.timeout:g} s on domain "
                    f"{_domain()}")
    fut = cli.call_async(Trigger.Request())
    if not s.spin_until(fut.done, a.timeout):
        raise NoRig(f"{topics.RIG_START_SERVICE} did not answer within {a.timeout:g} s")
    r = fut.result()
    print(f"rig start: {'ok' if r.success else 'refused'}{': ' + r.message if r.message else ''}")
    if not r.success:
        return 1
    return cmd_wait(s, a, seen=True) if a.wait_end else 0


def run_done(stats: dict[str, Any], duration_s: float) -> bool:
    """The run has reached its simulated length (duration_s 0: it never ends by itself)."""
    return duration_s > 0 and float(stats.get("t_s", 0.0)) >= duration_s - 1e-12


def cmd_wait(s: Session, a: argparse.Namespace, seen: bool = False) -> int:
    """One loop, nothing blocking: the rig's duration_s (asked once its parameter service is up), its
    stats (latched) and its presence in the graph. A short run can end, and the rig exit, before any
    answer comes: gone after having been seen counts as ended."""
    from rcl_interfaces.srv import GetParameters
    from rig_bus.qos import LATCHED_QOS  # local import: loads rclpy
    from std_msgs.msg import String

    last: list[dict[str, Any]] = []
    s.node.create_subscription(String, topics.RIG_STATS, lambda m: last.append(json.loads(m.data)), LATCHED_QOS)
    cli = s.node.create_client(GetParameters, f"/{RIG_NODE}/get_parameters")
    fut: list[Any] = []
    seen = [seen]  # start --wait: the rig was there (a short run may end before it is discovered again)

    def duration() -> float | None:
        if not fut and cli.service_is_ready():
            fut.append(cli.call_async(GetParameters.Request(names=["duration_s"])))
        if fut and fut[0].done():
            from rclpy.parameter import parameter_value_to_python

            return float(parameter_value_to_python(fut[0].result().values[0]))
        return None

    def ended() -> bool:
        d = duration()
        if last and d is not None and run_done(last[-1], d):
            return True
        present = s.rig_present()
        seen[0] = seen[0] or present
        return seen[0] and not present  # the rig's process has gone (exit_when_done)

    if not s.spin_until(ended, a.timeout):
        if not seen[0]:
            raise NoRig(f"no rig found on domain {_domain()} within {a.timeout:g} s")
        where = f"t = {last[-1].get('t_s', 0.0):.3f} s" if last else "no stats yet"
        d = duration()
        print(f"hogan-rig: the run did not end within {a.timeout:g} s ({where}"
              + (f", duration_s {d:g})" if d is not None else ")"), file=sys.stderr)
        return 1
    print("run ended" + (f" at t = {last[-1]['t_s']:.3f} s" if last else " (the rig has exited)"))
    return 0


def format_status(st: dict[str, Any], mode: str | None, duration_s: float | None) -> str:
    """The rig's stats as lines a person reads."""
    def g(k: str, default: Any = 0) -> Any:
        return st.get(k, default)

    t = float(g("t_s", 0.0))
    state = "done" if duration_s is not None and run_done(st, duration_s) else ("running or waiting"
                                                                             if t > 0 else "not started")
    lines = [f"mode        {mode or ('realtime' if 'overruns' in st else 'lockstep')}",
             f"state       {state}",
             f"t           {t:.3f} s" + (f" of {duration_s:g} s" if duration_s else " (duration_s 0: no end)"),
             f"cycles      {g('cycles')}",
             f"commands    received {g('commands_received')}, missed {g('commands_missed')}, "
             f"late {g('commands_late')}, refused {g('commands_refused')}, resends {g('resends')}",
             f"watchdog    trips {g('watchdog_trips')}, tripped now: {'yes' if g('watchdog_tripped', False) else 'no'}"]
    if "overruns" in st:
        lines.append(f"overruns    {g('overruns')} (instants skipped {g('instants_skipped')}, "
                     f"max lateness {float(g('overrun_lateness_max_s', 0.0)) * 1e3:.3f} ms)")
    else:
        lines.append("overruns    - (lockstep: none by construction)")
    return "\n".join(lines)


def cmd_status(s: Session, a: argparse.Namespace) -> int:
    st = s.latest_stats(a.timeout)
    try:
        p = s.rig_parameters(["mode", "duration_s"], min(a.timeout, 3.0))
        mode, duration = str(p["mode"]), float(p["duration_s"])
    except NoRig:  # stats latched from a rig that has exited: say what they say
        mode, duration = None, None
    print(format_status(st, mode, duration))
    if a.json:
        print(json.dumps(st, sort_keys=True))
    return 0


def cmd_topics(s: Session, a: argparse.Namespace) -> int:
    # Discovery trickles in (other participants first, then their endpoints, for seconds on a busy
    # machine): listen `wait` s, then until other nodes' topics are there and have not changed for
    # STABLE_S (at most 3 wait in all).
    own = {"/rosout", "/parameter_events"}
    me = s.node.get_fully_qualified_name()

    def others() -> list[tuple[str, tuple[str, ...]]]:
        if not any(ns.rstrip("/") + "/" + n != me for n, ns in s.node.get_node_names_and_namespaces()):
            return []  # nobody else yet: even /rosout is only ours
        return sorted((n, tuple(t)) for n, t in s.node.get_topic_names_and_types()
                      if n not in own or s.node.count_publishers(n) + s.node.count_subscribers(n) > 1)

    t0 = time.monotonic()
    rows: list[tuple[str, tuple[str, ...]]] = []
    changed = t0
    while True:
        s.ex.spin_once(timeout_sec=0.05)
        now_rows, now = others(), time.monotonic()
        if now_rows != rows:
            rows, changed = now_rows, now
        if now - t0 >= 3 * a.wait or (now - t0 >= a.wait and rows and now - changed >= STABLE_S):
            break
    if not rows:
        print(f"hogan-rig: no topics of other nodes on domain {_domain()} within {3 * a.wait:g} s", file=sys.stderr)
        return 1
    for name, types in rows:
        print(f"{name} [{', '.join(types)}]")
    return 0


def node_path(name: str) -> str:
    """A node's fully qualified name: `impedance_controller` and `/impedance_controller` alike."""
    n = name.strip()
    if not n or n.strip("/") == "" or " " in n:
        raise BadValue(f"NODE: expected a node name such as /impedance_controller, got {name!r}")
    return "/" + n.lstrip("/")


def parameter_from_text(name: str, text: str, current: Any = None) -> Any:
    """An rclpy Parameter from VALUE in YAML syntax, as `ros2 param set` reads it; a whole number for a
    parameter whose current value is a float (or a list of floats) is sent as a float, and a list mixing
    whole and decimal numbers as floats (ROS has no mixed lists). BadValue if it is no parameter value."""
    from rclpy.parameter import Parameter

    try:
        v = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise BadValue(f"{name}: {text!r} is not YAML: {exc}".replace("\n", " ")) from None

    def number(x: Any) -> bool:
        return isinstance(x, (int, float)) and not isinstance(x, bool)

    if isinstance(v, int) and not isinstance(v, bool) and isinstance(current, float):
        v = float(v)
    elif isinstance(v, list) and v and all(number(x) for x in v) and (
            any(isinstance(x, float) for x in v) or (isinstance(current, list) and current
                                                      and isinstance(current[0], float))):
        v = [float(x) for x in v]
    try:
        if v is None:
            raise TypeError
        return Parameter(name, value=v)
    except (TypeError, ValueError):
        raise BadValue(f"{name}: {text!r} is not a ROS parameter value (a number, true/false, a string, or a "
                       "flat list of numbers, of booleans or of strings)") from None


def value_text(v: Any) -> str:
    """A parameter value as YAML (JSON's flow syntax, a subset: it reads back as the same value)."""
    return json.dumps(v)


class ParamClient:
    """One node's parameter services (rcl_interfaces), each call waited for and asked again while no
    answer comes (idempotent calls only; a set is checked by reading the value back first)."""

    def __init__(self, s: Session, node: str, timeout_s: float) -> None:
        from rcl_interfaces.srv import GetParameters, ListParameters, SetParameters

        self.s, self.node, self.end = s, node, time.monotonic() + timeout_s
        self.timeout_s = timeout_s
        self.types = {"get": GetParameters, "set": SetParameters, "list": ListParameters}
        # every client at once: the server discovers their response readers together
        self.cli = {k: s.node.create_client(t, f"{node}/{k}_parameters") for k, t in self.types.items()}

    def _left(self) -> float:
        return max(0.0, self.end - time.monotonic())

    def _ready(self, kind: str) -> Any:
        cli = self.cli[kind]
        if not cli.wait_for_service(timeout_sec=self._left()):
            raise NoRig(f"no node {self.node}: its {self.node}/{kind}_parameters service did not appear within "
                        f"{self.timeout_s:g} s on domain {_domain()} (same ROS_DOMAIN_ID, loopback discovery?)")
        return cli

    def call(self, kind: str, req: Any, once: bool = False) -> Any:
        """The answer, asked again every ANSWER_S while none comes (once: None after one ANSWER_S)."""
        cli = self._ready(kind)
        while True:
            fut = cli.call_async(req)
            if self.s.spin_until(fut.done, min(ANSWER_S, self._left())):
                return fut.result()
            cli.remove_pending_request(fut)
            if once:
                return None
            if self._left() <= 0:
                raise NoRig(f"{self.node}/{kind}_parameters did not answer within {self.timeout_s:g} s")

    def get(self, name: str) -> tuple[bool, Any]:
        """(declared, value) of one parameter."""
        from rclpy.parameter import parameter_value_to_python

        res = self.call("get", self.types["get"].Request(names=[name]))
        if not res.values:  # rclpy answers an undeclared name with no values
            return False, None
        v = parameter_value_to_python(res.values[0])
        return True, list(v) if hasattr(v, "tolist") and not isinstance(v, (str, bytes)) else v

    def names(self) -> list[str]:
        res = self.call("list", self.types["list"].Request(prefixes=[], depth=0))
        return sorted(res.result.names)

    def set(self, param: Any) -> tuple[bool, str]:
        """(accepted, the node's reason). An answer lost (see ANSWER_S): the value read back says whether
        the change was made; if not, it is asked again."""
        req = self.types["set"].Request(parameters=[param.to_parameter_msg()])
        want = param.value
        want = list(want) if isinstance(want, (list, tuple)) else want
        while True:
            res = self.call("set", req, once=True)
            if res is not None:
                r = res.results[0]
                return bool(r.successful), r.reason
            declared, now = self.get(param.name)
            if declared and now == want:
                return True, ""
            if self._left() <= 0:
                raise NoRig(f"{self.node}/set_parameters did not answer within {self.timeout_s:g} s")

    def close(self) -> None:
        for c in self.cli.values():
            self.s.node.destroy_client(c)


def cmd_param(s: Session, a: argparse.Namespace) -> int:
    node = node_path(a.node)
    pc = ParamClient(s, node, a.timeout)
    try:
        if a.action == "list":
            for n in pc.names():
                print(n)
            return 0
        if a.action == "get":
            declared, v = pc.get(a.name)
            if not declared:
                print(f"hogan-rig: {node} has no parameter {a.name!r} (hogan-rig param list {node})", file=sys.stderr)
                return 1
            print(value_text(v))
            return 0
        declared, current = pc.get(a.name)
        param = parameter_from_text(a.name, a.value, current if declared else None)
        ok, reason = pc.set(param)
        if not ok:
            hint = "" if declared else f" ({node} has no parameter {a.name!r}: hogan-rig param list {node})"
            print(f"hogan-rig: {node} refused {a.name} = {a.value}: {reason or '(no reason given)'}{hint}",
                  file=sys.stderr)
            return 1
        print(f"{node}: {a.name} = {value_text(pc.get(a.name)[1])}")
        return 0
    finally:
        pc.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hogan-rig", description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="\n".join(__doc__.splitlines()[2:]) + "\n\n"
                                 + examples_text("hogan-rig", HELP_EXAMPLES))
    sub = ap.add_subparsers(dest="cmd", required=True)
    for name, helptext, t in (("start", "start a rig that waits (autostart false)", 10.0),
                              ("wait", "wait for the end of the rig's run", 600.0),
                              ("status", "the rig's latest statistics", 5.0)):
        p = sub.add_parser(name, help=helptext)
        p.add_argument("--timeout", type=float, default=t, help=f"wall seconds (default {t:g})")
        if name == "status":
            p.add_argument("--json", action="store_true", help="also print the raw stats JSON")
        if name == "start":
            p.add_argument("--wait", dest="wait_end", action="store_true",
                           help="then wait for the end of the run (as `wait`, same --timeout); a run short enough "
                                "to end before a separate `hogan-rig wait` sees the rig needs this")
    p = sub.add_parser("topics", help="list the topics on the domain with their types")
    p.add_argument("--wait", type=float, default=DISCOVERY_S, help=f"discovery time, s (default {DISCOVERY_S:g})")
    p = sub.add_parser("param", help="list, get or set a node's parameters (YAML values, like `ros2 param`)")
    psub = p.add_subparsers(dest="action", required=True)
    for action, helptext in (("list", "the node's parameter names"), ("get", "one parameter's value, as YAML"),
                             ("set", "set one parameter; the node's refusal and its reason: exit 1")):
        q = psub.add_parser(action, help=helptext)
        q.add_argument("node", metavar="NODE", help="the node, e.g. /impedance_controller")
        if action != "list":
            q.add_argument("name", metavar="NAME", help="the parameter (dotted: model.l1_m)")
        if action == "set":
            q.add_argument("value", metavar="VALUE", help="YAML: 3.0, true, circle, [5.0,0.0,0.0,5.0]")
        q.add_argument("--timeout", type=float, default=10.0,
                       help="wall seconds for the node's parameter services to appear and answer (default 10)")
    a = ap.parse_args(argv)
    if a.cmd == "param":
        try:
            node_path(a.node)
            if a.action == "set":
                parameter_from_text(a.name, a.value)
        except BadValue as exc:
            ap.error(str(exc))
    for k in ("timeout", "wait"):
        if getattr(a, k, 1.0) is not None and not getattr(a, k, 1.0) > 0:
            ap.error(f"--{k} must be > 0 s")
    s = Session()
    try:
        return {"start": cmd_start, "wait": cmd_wait, "status": cmd_status, "topics": cmd_topics,
                "param": cmd_param}[a.cmd](s, a)
    except NoRig as exc:
        print(f"hogan-rig: {exc}", file=sys.stderr)
        return 1
    except BadValue as exc:
        print(f"hogan-rig: bad arguments: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 1
    finally:
        s.close()


if __name__ == "__main__":
    sys.exit(main())
