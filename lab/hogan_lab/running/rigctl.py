"""`hogan-rig`: drive and watch a running rig_sim without a ROS install (the pip install alone).

    hogan-rig start   [--timeout S] [--wait]   call /rig_sim/start (std_srvs/Trigger), waiting for the
                                    service; --wait: then wait for the end of the run
    hogan-rig wait    [--timeout S]   until the rig's run ends (its stats reach duration_s, or it exits)
    hogan-rig status  [--timeout S]   the rig's latest /rig_sim/stats, human readable
    hogan-rig topics  [--wait S]      every topic on the domain with its type (like `ros2 topic list -t`)

The domain is ROS_DOMAIN_ID (default 0); discovery is the project's closed default (loopback only,
rosenv.ensure_local_discovery) unless a person opened multi-host mode (scripts/env.sh).
Exit codes: 0 done; 1 no rig found, a timeout, or the rig refused; 2 bad arguments.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any

from rig_bus import topics

from .rosenv import ensure_local_discovery

RIG_NODE = "rig_sim"
DISCOVERY_S = 2.0  # wall s `topics` listens at least before listing: DDS discovery takes 1-3 s
STABLE_S = 1.0  # ... and until the list has not changed for this long, s


class NoRig(RuntimeError):
    """No rig (or no answer) within the timeout: exit 1 with the message."""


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
        from rig_bus.qos import LATCHED_QOS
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
    from rig_bus.qos import LATCHED_QOS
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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hogan-rig", description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog="\n".join(__doc__.splitlines()[2:]))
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
    a = ap.parse_args(argv)
    for k in ("timeout", "wait"):
        if getattr(a, k, 1.0) is not None and not getattr(a, k, 1.0) > 0:
            ap.error(f"--{k} must be > 0 s")
    s = Session()
    try:
        return {"start": cmd_start, "wait": cmd_wait, "status": cmd_status, "topics": cmd_topics}[a.cmd](s, a)
    except NoRig as exc:
        print(f"hogan-rig: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 1
    finally:
        s.close()


if __name__ == "__main__":
    sys.exit(main())
