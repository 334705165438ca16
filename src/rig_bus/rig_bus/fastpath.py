"""The process runtime's fast path: the one module of the project that uses rclpy's internals.

Each use sits behind one function here, with a docstring saying why the private path is taken and
what the public one does instead. The public path is taken when the private one is gone (an rclpy
whose internals changed: the AttributeError or ImportError selects it) and whenever the stock
executor is asked for:

    HOGAN_EXECUTOR=rclpy   every node process (rig_sim, trajectory_virtual, impedance_controller,
                           hogan-composed) runs on a stock rclpy SingleThreadedExecutor with its
                           callbacks, public API only: slower (a wake-up per message, the
                           executor's wait-set rebuild each time), the same messages in lockstep.
    HOGAN_EXECUTOR=waiter  (or unset, or empty) the fast path below.

The interface: `executor_kind`/`stock` (the selection), `spinner(executor)` (the loop's
`spin_once`: `Spinner` or `StockSpinner`), `take(sub)` (the messages waiting in one reader, now),
`own_sim_clock(node)` (a lockstep node's ROS time from its own inputs) and
`parameter_overrides(node)` (the overrides the node was started with, for refusing unknown names).
A test (tests/test_fastpath.py) fails if any other module of src/ or lab/ reaches into rclpy's
private names.
"""
from __future__ import annotations

import inspect
import os
import time
from typing import Any, Callable, Mapping

from .runner import raise_pending_interrupt

EXECUTOR_ENV = "HOGAN_EXECUTOR"
EXECUTORS = ("waiter", "rclpy")  # the first is the default
CHAIN_ROUNDS = 4  # Spinner, composed: rounds of takes per wake-up (a lockstep cycle needs 3; timers wait meanwhile)


def executor_kind(environ: Mapping[str, str] | None = None) -> str:
    """The executor path HOGAN_EXECUTOR selects: "waiter" (unset or empty too) or "rclpy";
    ValueError for any other value (the processes then exit 2 with the message)."""
    raw = (os.environ if environ is None else environ).get(EXECUTOR_ENV, "").strip()
    if not raw:
        return EXECUTORS[0]
    if raw not in EXECUTORS:
        raise ValueError(f"{EXECUTOR_ENV}={raw!r}: expected one of {', '.join(EXECUTORS)} (or unset: waiter)")
    return raw


def stock() -> bool:
    """True when the stock rclpy executor path is asked for (HOGAN_EXECUTOR=rclpy)."""
    return executor_kind() == "rclpy"


# ---- parameters ------------------------------------------------------------------------------------
def parameter_overrides(node: Any) -> set[str] | None:
    """The names of the parameter overrides the node was started with (-p, --params-file), None if
    they cannot be known.

    Private: `Node._parameter_overrides`. Why: rclpy silently ignores an override of a name the node
    never declares, so a typo would run on the default; rclpy has no public way to list them.
    Public path: None, and the caller cannot refuse unknown names (rclpy's own behaviour)."""
    if stock():
        return None
    overrides = getattr(node, "_parameter_overrides", None)
    return None if overrides is None else set(overrides)


# ---- time ------------------------------------------------------------------------------------------
def own_sim_clock(node: Any) -> Callable[[Any], None] | None:
    """For a use_sim_time node that reads the rig's time in its own inputs (lockstep): drops the
    time source's /clock subscription and returns the time source's setter (rosgraph_msgs/Clock ->
    the node's ROS time), for the node to call with each new time; None without sim time, or on the
    public path.

    Private: `Node._time_source` and its `_clock_sub`. Why: every reader of /clock is one more
    delivery for the rig in each cycle, before its physics (rig_sim publishes /clock first) and one
    more wake-up of the reading process. The node's ROS time is then the time of its latest input,
    as the subscription would have set it. A later change of use_sim_time is the time source's
    business again (it subscribes anew).
    Public path: None; the time source keeps its /clock reader and sets the node's ROS time itself."""
    if stock():
        return None
    ts = getattr(node, "_time_source", None)
    sub = getattr(ts, "_clock_sub", None)
    if sub is None:
        return None
    node.destroy_subscription(sub)
    ts._clock_sub = None
    return ts.clock_callback


# ---- taking messages -------------------------------------------------------------------------------
def _takes_info(sub: Any) -> bool:
    """The subscription's callback takes (message, message info), not the message alone.

    Private: `Subscription._callback_type`, rclpy's own record of it. Public path: the callback's
    signature, read the way rclpy reads it (one argument: the message only)."""
    kind = getattr(sub, "_callback_type", None)
    if kind is not None:
        return kind is not type(sub).CallbackType.MessageOnly
    try:
        inspect.signature(sub.callback).bind(object())
        return False
    except TypeError:
        return True


def _take_one(sub: Any, invalid: type[BaseException]) -> bool:
    """One message of sub's reader (if one waits) to its callback; False if none waited or the
    subscription is destroyed. Private: the C extension's `take_message` on `sub.handle`, as the
    executor takes it (the executor's own `_take_subscription` wraps it in a task)."""
    try:
        with sub.handle:
            got = sub.handle.take_message(sub.msg_type, sub.raw)
    except invalid:  # destroyed, e.g. by an earlier callback or at shutdown
        return False
    if got is None:
        return False
    if _takes_info(sub):
        sub.callback(*got)
    else:
        sub.callback(got[0])
    return True


def take(sub: Any, limit: int | None = None) -> int:
    """Hand the messages waiting in sub's reader now (at most `limit`; None: all of them) to its
    callback, in this thread; returns how many.

    Why: a loop that must act on every input already delivered before a deadline (the realtime rig
    at each instant, the realtime controller at a sample's deadline) cannot wait for the executor,
    which runs due timers before ready subscriptions. Private: `_take_one`.
    Public path: nothing taken (0): the messages stay in the reader for the executor's next pass,
    which hands them to the same callback (later: after a stall an input can miss its deadline). The
    same without the C extension's take."""
    if stock() or not hasattr(sub.handle, "take_message"):
        return 0
    from rclpy.exceptions import InvalidHandle

    n = 0
    while (limit is None or n < limit) and _take_one(sub, InvalidHandle):
        n += 1
    return n


# ---- the loop --------------------------------------------------------------------------------------
def spinner(executor: Any, pass_s: float = 0.1) -> Spinner | StockSpinner:
    """The loop's `spin_once` for the nodes of one single-threaded executor: the Spinner, or on the
    public path (HOGAN_EXECUTOR=rclpy, or an rclpy without the C extension's wait set) the executor's own."""
    if not stock():
        try:
            return Spinner(executor, pass_s)
        except ImportError:
            pass
    return StockSpinner(executor)


class StockSpinner:
    """The executor's own `spin_once`, with the Spinner's interface (counts, signals pending)."""

    def __init__(self, executor: Any) -> None:
        self._ex = executor
        self.counts = {"executor": "rclpy", "spins": 0}  # instrumentation, as the Spinner's

    def spin_once(self, timeout_s: float, done: Callable[[], bool] | None = None) -> None:
        """Wait at most timeout_s (s) for one callback of the executor's nodes and run it (done: the
        Spinner's; one callback is all a call does here)."""
        raise_pending_interrupt()
        self.counts["spins"] += 1
        self._ex.spin_once(timeout_sec=timeout_s)


class Spinner:
    """A cheaper `executor.spin_once` for the nodes of one single-threaded executor (why: the
    executor rebuilds its whole wait set in Python on every call, about 0.2-0.3 ms for one of the
    rig's nodes, docs/benchmarks.md; a lockstep cycle has three hops, each a wake-up).

    `spin_once(timeout_s)` waits on one wait set of the nodes' subscriptions, timers and services
    only; one message of each ready subscription is taken and handed to its callback in this
    thread (as the executor would per wait; callback groups play no part in a single thread); a
    ready timer or service is left to `executor.spin_once(0)`, as are the rest (QoS-event
    handlers, guard conditions) at least every `pass_s` of wall time. With several nodes on the
    executor (hogan-composed) the takes go on in rounds after the first, without a wait set, while
    a round takes something (at most CHAIN_ROUNDS): a message one node publishes in its callback
    is already in the reader of another in the same process, so a lockstep cycle's three hops
    cost one wake-up, not three (measured: 9.2x to 13.1x real time, docs/benchmarks.md). There a
    call first takes a round from every reader, without a wait set: the rig calls it right after
    publishing its sample, whose chain is in the readers already, so a cycle builds no wait set at all
    (the list of readers is the one of the last pass, at most pass_s old; timers and services wait for
    the next pass or wait, at most pass_s). The nodes may change their timers (parameter changes): the
    wait set is rebuilt from the nodes on each call that waits.

    The time source's /clock subscription of a use_sim_time node (rclpy's, depth 1, best effort)
    is not waited on: it would wake the node once more per lockstep cycle for a clock that the
    nodes' sample data do not depend on (the stamps come from the messages). Its latest message
    is taken at every wake-up and every pass_s, so the node's ROS time (stats' and /diagnostics'
    stamps, a composed recorder's log_time) lags by at most one wake-up.

    A node may name subscriptions not worth a wake-up of their own right now (`waiter_quiet()`,
    e.g. the lockstep controller's x0 between an answer and the next sample's pots): they are
    left out of the wait and taken at every wake-up, in turn with the ready readers.

    Private: the C extension's WaitSet (`rclpy.impl.implementation_singleton`), the entities'
    handles and their `pointer`s, and `_take_one`. ImportError without them (`waiter` then gives
    the StockSpinner).
    """

    def __init__(self, executor: Any, pass_s: float = 0.1) -> None:
        from rclpy.exceptions import InvalidHandle
        from rclpy.impl.implementation_singleton import rclpy_implementation
        from rclpy.time_source import TimeSource

        try:
            self._wait_set = rclpy_implementation.WaitSet
        except AttributeError as exc:
            raise ImportError(f"rclpy's C extension has no WaitSet: {exc}") from exc
        self._invalid, self._time_source = InvalidHandle, TimeSource
        self._ex = executor
        self._pass_ns = int(pass_s * 1e9)
        self._next_pass = 0
        self._composed = False  # more than one node on the executor (see spin_once)
        self._readers: list[tuple] | None = None  # composed: every reader, as of the last pass (_prepare)
        self.counts = {"waits": 0, "wakeups": 0, "taken": 0, "executor_passes": 0,
                       "rounds_without_wait": 0}  # instrumentation

    def _is_time_source(self, sub: Any) -> bool:
        return isinstance(getattr(sub.callback, "__self__", None), self._time_source)

    def _dispatch(self, subs: list[Any]) -> int:
        """One message of each of subs' readers (if any) to its callback, as the executor takes them
        per wait. Why not more: the readers' queues are then read at the pace they fill, and the
        topics stay interleaved about as they came. Taking each reader's whole queue (or all of them
        and sorting by the DDS reception or source stamp, both measured worse under load), one topic
        ran ahead of the others: with a node fed faster than it reads (test_fuzz's flood) sample
        k+1's input came before sample k's. Lockstep has one message per reader a cycle. Returns
        how many messages were taken."""
        taken = 0
        for sub in subs:
            taken += _take_one(sub, self._invalid)
        self.counts["taken"] += taken
        return taken

    @staticmethod
    def _prepare(subs: list[Any]) -> list[tuple]:
        """What _take_one reads off each subscription, read once: (handle, type, raw, callback, with info)."""
        return [(sub.handle, sub.msg_type, sub.raw, sub.callback, _takes_info(sub)) for sub in subs]

    def _take_round(self, readers: list[tuple], done: Callable[[], bool] | None = None) -> int:
        """_dispatch over prepared readers: one message of each (if one waits) to its callback; it stops
        after a message once done() is true."""
        invalid, taken = self._invalid, 0
        for handle, msg_type, raw, callback, info in readers:
            try:
                with handle:
                    got = handle.take_message(msg_type, raw)
            except invalid:  # destroyed since the last pass
                continue
            if got is None:
                continue
            taken += 1
            if info:
                callback(*got)
            else:
                callback(got[0])
            if done is not None and done():
                break
        self.counts["taken"] += taken
        return taken

    def _due(self, timers: list[Any], services: list[Any]) -> int:
        """How many of these timers and services are ready now (a wait set of them, no waiting)."""
        ws = self._wait_set(0, 0, len(timers), 0, len(services), 0, self._ex.context.handle)
        ws.clear_entities()
        try:
            for t in timers:
                ws.add_timer(t.handle)
            for v in services:
                ws.add_service(v.handle)
        except self._invalid:
            return 1
        ws.wait(0)
        ready = ws.get_ready_entities("timer")
        return len(ws.get_ready_entities("service")) + sum(
            1 for t in timers if t.handle.pointer in ready and t.handle.is_timer_ready())

    def _entities(self) -> tuple[list, list, list, list, list]:
        """The executor's nodes' subscriptions to wait on, timers, services, the time sources'
        /clock readers and the subscriptions the nodes call quiet right now."""
        subs, timers, services, cold, quiet = [], [], [], [], []
        nodes = self._ex.get_nodes()
        self._composed = len(nodes) > 1
        for node in nodes:
            q = getattr(node, "waiter_quiet", None)
            q = q() if q is not None else ()
            quiet.extend(q)
            for sub in node.subscriptions:
                if self._is_time_source(sub):
                    cold.append(sub)
                elif not any(sub is x for x in q):
                    subs.append(sub)
            timers.extend(node.timers)
            services.extend(node.services)
        return subs, timers, services, cold, quiet

    def spin_once(self, timeout_s: float, done: Callable[[], bool] | None = None) -> None:
        """Wait at most timeout_s (s) for work on the executor's nodes, then do all of it that is ready.
        done (composed): the caller's condition (e.g. the rig's command has come), checked after each
        message the rounds before a wait set take: they stop there."""
        raise_pending_interrupt()
        ex = self._ex
        now = time.monotonic_ns()
        if now >= self._next_pass:
            self._next_pass = now + self._pass_ns
            self.counts["executor_passes"] += 1
            subs, timers, services, cold, quiet = self._entities()
            self._readers = self._prepare([*cold, *quiet, *subs]) if self._composed else None
            self._dispatch([*cold, *quiet, *subs])  # one of each, the quiet ones too, in turn
            # the executor runs one callback a call: as many calls as timers and services are due (composed:
            # the rounds below wait on none of them, this pass is their turn)
            for _ in range(max(1, self._due(timers, services) if self._composed else 1)):
                ex.spin_once(timeout_sec=0.0)
        if self._readers is not None:
            # composed: a round before any wait set; rounds while a round takes something
            took, rounds = self._take_round(self._readers, done), 1
            if took:
                while took and rounds < CHAIN_ROUNDS and not (done is not None and done()):
                    took = self._take_round(self._readers, done)
                    rounds += 1
                self.counts["rounds_without_wait"] += 1
                return
        # after the pass: its callbacks may have changed what is quiet, or the timers
        subs, timers, services, cold, quiet = self._entities()
        # a node's service clients too (e.g. the recorder asking every node for its parameters): their
        # answers would otherwise wait for the next pass, one callback a pass
        clients = [c for node in ex.get_nodes() for c in node.clients]
        ws = self._wait_set(len(subs), 0, len(timers), len(clients), len(services), 0, ex.context.handle)
        ws.clear_entities()
        try:
            for s in subs:
                ws.add_subscription(s.handle)
            for t in timers:
                ws.add_timer(t.handle)
            for c in clients:
                ws.add_client(c.handle)
            for v in services:
                ws.add_service(v.handle)
        except self._invalid:  # an entity destroyed meanwhile (shutdown): let the executor sort it out
            ex.spin_once(timeout_sec=min(timeout_s, 0.01))
            return
        self.counts["waits"] += 1
        ws.wait(int(timeout_s * 1e9))
        ready_subs = ws.get_ready_entities("subscription")
        ready_timers = ws.get_ready_entities("timer")
        ready_services = ws.get_ready_entities("service")
        ready_clients = ws.get_ready_entities("client")
        if not (ready_subs or ready_timers or ready_services or ready_clients):
            return
        self.counts["wakeups"] += 1
        # the time sources' latest /clock too (depth 1, not waited on): a node's ROS time, e.g. a
        # composed recorder's log_time, then lags by one wake-up, not by up to pass_s
        took = self._dispatch([*cold, *quiet, *(s for s in subs if s.handle.pointer in ready_subs)])
        # Composed (several nodes in this process): a callback's publish has put its message in the
        # other nodes' readers already (Fast DDS delivers within a process in the publishing call), so
        # the chain of a lockstep cycle (pots -> torque -> the rig) goes on in rounds of one message per
        # reader, without a wait set each, until a round takes nothing (at most CHAIN_ROUNDS).
        rounds = 1
        while self._composed and took and rounds < CHAIN_ROUNDS:
            took = self._dispatch([*quiet, *subs])
            rounds += 1
        # a cancelled timer may still show as ready (the executor checks it the same way)
        timer_due = any(t.handle.pointer in ready_timers and t.handle.is_timer_ready() for t in timers)
        if ready_services or ready_clients or timer_due:
            self.counts["executor_passes"] += 1
            # the executor runs one callback a call: each ready service, each answer and then its future's
            # done callbacks (an executor task), and the timers' turn
            for _ in range(len(ready_services) + 2 * len(ready_clients) + int(timer_due)):
                ex.spin_once(timeout_sec=0.0)
