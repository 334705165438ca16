"""Wait until a ROS graph is connected: one waiter for the orchestrator, the benchmarks and the tests.

An edge {topic: (publisher node, subscriber nodes)} is in place when this participant's discovery shows
the publisher node's writer and every subscriber node's reader on the topic (publisher None: any or
none). The waiter's own endpoints (a probe's readers and writers, `own`) must moreover be matched: a
reader to a writer, a writer to a reader, since a probe's message before its match is lost. A third
participant sees the endpoints, not whether two other nodes have matched each other; that last step is
the rig's own start protocol (it waits until the controller's /rig/torque_cmd writer has matched, and in
lockstep resends a sample until it is answered: docs/architecture.md).

Waiting is spinning the caller's executor (discovery and messages arrive there), never sleeping; a
timeout raises NotConnected naming every edge and endpoint still missing. rclpy is not imported here:
the caller's node and executor bring it.
"""
from __future__ import annotations

import time
from typing import Any, Callable, Iterable, Mapping

__all__ = ["Edges", "NotConnected", "missing_edges", "unmatched", "wait_connected"]

# topic -> (publisher node name or None, subscriber node names)
Edges = Mapping[str, tuple[str | None, Iterable[str]]]
STEP_S = 0.05  # the longest one spin waits for an event, s: how soon a check or the deadline is seen


class NotConnected(TimeoutError):
    """The graph was not connected in time; the message names what was missing."""


def missing_edges(node: Any, edges: Edges) -> list[str]:
    """The edges not in place, seen from `node`: "<topic>: no publisher <name>", "<topic>: no subscriber <name>"."""
    missing = []
    for topic, (pub, subs) in edges.items():
        if pub is not None and pub not in {i.node_name for i in node.get_publishers_info_by_topic(topic)}:
            missing.append(f"{topic}: no publisher {pub}")
        subs = tuple(subs)
        if subs:
            got = {i.node_name for i in node.get_subscriptions_info_by_topic(topic)}
            missing.extend(f"{topic}: no subscriber {s}" for s in subs if s not in got)
    return missing


def unmatched(own: Iterable[Any]) -> list[str]:
    """This process's readers (rclpy Subscription) without a matched writer and writers (Publisher) without a
    matched reader: "<topic>: our reader has no writer", "<topic>: our writer has no reader"."""
    missing = []
    for e in own:
        if hasattr(e, "get_publisher_count"):
            if e.get_publisher_count() == 0:
                missing.append(f"{e.topic_name}: our reader has no writer")
        elif e.get_subscription_count() == 0:
            missing.append(f"{e.topic_name}: our writer has no reader")
    return missing


def wait_connected(node: Any, spin: Callable[[float], Any], edges: Edges, timeout_s: float, *,
                   own: Iterable[Any] = (), check: Callable[[], list[str]] | None = None,
                   what: str = "graph") -> float:
    """Spin (spin(timeout_s): an executor's spin_once, or GraphWatcher.spin) until every edge is in place,
    every endpoint of `own` is matched and check() (called once a round: it may raise to give up, e.g. a
    process died) returns nothing more to wait for; the wall seconds it took. NotConnected after timeout_s
    (wall s), naming what was still missing."""
    own = tuple(own)
    t0 = time.monotonic()
    deadline = t0 + timeout_s
    while True:
        missing = missing_edges(node, edges) + unmatched(own) + (check() if check is not None else [])
        if not missing:
            return time.monotonic() - t0
        if time.monotonic() > deadline:
            raise NotConnected(f"{what} not connected after {timeout_s:.0f} s: " + "; ".join(missing))
        spin(STEP_S)
