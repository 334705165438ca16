"""One `main()` for a node process, with one error policy (the three nodes' console scripts).

- rclpy.init with the node's own signal handling: rclpy's would shut the context down before the
  final stats (and, for the rig, the last samples) reach the recorder; SIGTERM is turned into
  KeyboardInterrupt like SIGINT.
- SIGTERM means "end now": it also arms a kernel backstop (SIGALRM at its default action,
  TERM_EXIT_S later), and the teardown runs with SIGTERM and SIGINT back at their default actions.
  Why: a Python signal handler runs only when the main thread is back in the interpreter; a
  process stuck in C (a DDS call that never returns, or spins, during the flush, the node's
  destruction or the interpreter's exit) would otherwise take SIGTERM and never act on it (seen
  once: trajectory_virtual at 100 % CPU after SIGINT, deaf to SIGTERM, only SIGKILL ended it).
- bad arguments (a params file that is not valid YAML) or bad parameters (an unknown override, a
  wrong type, a value the node's validation refuses): one line `<node>: bad parameters: ...` on
  stderr, exit 2, no traceback.
- then: the node's bound addresses are logged, the objects made so far are frozen out of the
  garbage collector's scans (gc.freeze), `node.run(executor)` (the rig's loops; other nodes
  have none) and a loop of `rig_bus.fastpath.spinner(executor).spin_once` (bounded waits: a signal is
  seen within 0.1 s; HOGAN_EXECUTOR=rclpy: the stock executor's) until shutdown or
  `node.exit_requested`.
- at shutdown: `node.flush_at_exit()` (final stats, wait for the reliable readers) unless the node
  says it has flushed already, then `<node>: stats {json}` on stderr, then the node is destroyed.

The node class gives NODE_NAME, `stats() -> dict` and `flush_at_exit(timeout_s=...)`; optionally `run(executor)`
and `exit_requested` (True: exit 0 now).

`-h`/`--help` (before any `--ros-args`): the usage and every parameter of the node's spec (type,
unit, default from the package YAML, allowed values), printed before rclpy.init, so no ROS
participant is created; exit 0.
"""
from __future__ import annotations

import gc
import json
import signal
import sys
import textwrap
import threading
import time
from typing import Any, Callable, Sequence

from .config import config_path, default_params
from .netcheck import report_dds_bindings
from .params import descriptor

BAD_PARAMETER_ERRORS = ("InvalidParameter", "ParameterUninitialized", "ParameterNotDeclared",
                        "ParameterAlreadyDeclared", "ParameterImmutable")


def declare_parameters(node: Any, spec: Any, defaults: dict[str, Any], source: str) -> dict[str, Any]:
    """Declare every parameter of `spec` with its YAML default and its descriptor; refuse a default
    without a spec entry (or the reverse) and an override of an undeclared name (rclpy silently
    ignores those: a typo would run on the default). Returns the values, arrays as lists."""
    from .fastpath import parameter_overrides  # local import: fastpath imports this module

    spec.check_names(defaults, source)
    for name, value in defaults.items():
        node.declare_parameter(name, value, descriptor(spec[name]))
    overrides = parameter_overrides(node)
    if overrides is None:  # rclpy's public API has no list of them
        node.get_logger().warning("parameter overrides not checked (rig_bus.fastpath's public path): "
                                  "one of a name this node does not have is ignored")
    unknown = sorted(n for n in (overrides or ()) if not node.has_parameter(n))
    if unknown:
        raise ValueError(f"unknown parameter(s) {unknown}; this node has {sorted(defaults)}")
    return {name: plain(node.get_parameter(name).value) for name in defaults}


class LogsRefusals:
    """Mixin for a node class, before rclpy's Node in its bases: every refused parameter change (the
    node's validation, and rclpy's own: a wrong type, a name not declared) is logged at warn level with
    the reason, so the node's log says why a change did not happen, not only the caller's answer.
    The parameter services (set_parameters, set_parameters_atomically) and in-process callers come here."""

    def set_parameters(self, parameter_list: list) -> list:
        return [self.set_parameters_atomically([p]) for p in parameter_list]

    def set_parameters_atomically(self, parameter_list: list) -> Any:
        try:
            result = super().set_parameters_atomically(parameter_list)
        except Exception as exc:  # ParameterNotDeclaredException: the service answers with its text
            self._log_refusal(parameter_list, str(exc))
            raise
        if not result.successful:
            self._log_refusal(parameter_list, result.reason)
        return result

    def _log_refusal(self, parameter_list: list, reason: str) -> None:
        change = ", ".join(f"{p.name}={_value_text(plain(p.value))}" for p in parameter_list)
        self.get_logger().warning(f"parameter change refused ({change}): {reason}")


def plain(v: Any) -> Any:
    """rclpy array values (array.array) as lists."""
    return list(v) if hasattr(v, "tolist") and not isinstance(v, (str, bytes)) else v


TERM_FLUSH_S = 0.5  # wall s the node's flush_at_exit may wait for readers' acks after SIGTERM (the loopback profile
# heartbeats every 0.1 s, so a live reader acks well within it; a dead one costs all of it, and the DDS teardown
# after it must still fit TERM_EXIT_S: with 0.8 s a node once met the backstop, test_node_cli "after")
TERM_EXIT_S = 1.8  # wall s from SIGTERM to the kernel ending the process if the teardown has not
_terminating = False  # a SIGTERM came: flush briefly (terminating())


def terminating() -> bool:
    """True once a SIGTERM has come: the teardown is to be short (TERM_FLUSH_S, inside TERM_EXIT_S)."""
    return _terminating


def wait_all_acked(publishers: Any, timeout_s: float) -> bool:
    """Wait until every reliable reader of every publisher has acknowledged every message, at most
    timeout_s (s) in all; True if they all did (the recorder loses nothing when a node goes)."""
    from rclpy.duration import Duration

    deadline = time.monotonic() + timeout_s
    ok = True
    for pub in publishers:
        left = max(0.0, deadline - time.monotonic())
        ok = pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))) and ok
    return ok


_interrupt_pending = False  # a signal's KeyboardInterrupt not yet taken (see raise_pending_interrupt)


# Modules whose Python functions C calls back through cffi, which prints and drops their exceptions:
# a signal there is only marked pending. The modules that run such callbacks register them.
_c_callback_modules: set[str] = set()


def register_c_callback_module(module: str) -> None:
    """Name a module (its `__name__`) that calls Python back from C through cffi (e.g. a physics
    engine's collision callbacks, run inside its step): a SIGINT/SIGTERM landing in a frame below
    one of its functions is marked pending, not raised, and `raise_pending_interrupt` raises it
    once the C call has returned. The caller must then call raise_pending_interrupt after each
    such C call."""
    if not module or not isinstance(module, str):
        raise ValueError(f"register_c_callback_module: a module name, got {module!r}")
    _c_callback_modules.add(module)


def c_callback_modules() -> frozenset[str]:
    """The modules registered with register_c_callback_module."""
    return frozenset(_c_callback_modules)


def _in_c_callback(frame: Any) -> bool:
    while frame is not None:
        if frame.f_globals.get("__name__") in _c_callback_modules:
            return True
        frame = frame.f_back
    return False


def _raise_interrupt(signum: int, frame: Any) -> None:
    global _terminating, _interrupt_pending
    if signum == signal.SIGTERM:
        _terminating = True
        _arm_term_backstop()
    _interrupt_pending = True
    if not _in_c_callback(frame):  # else raised by raise_pending_interrupt once the C call has returned
        raise KeyboardInterrupt


def raise_pending_interrupt() -> None:
    """Raise the KeyboardInterrupt of a SIGINT/SIGTERM that could not be raised where it landed: in a
    Python callback called from C (register_c_callback_module: cffi would print "Exception ignored from cffi
    callback" with a traceback and drop it, and the node would run on until the kernel backstop; seen:
    hogan-composed SIGTERM mid-run, exit -14), the handler only marks it. Called by the waiters' spin_once
    and by the rig after each physics cycle, so the loops notice within a cycle. Only the main thread takes
    it: Python runs signal handlers there, so the frame the signal landed in is the main thread's (in
    realtime hogan-composed another thread spins the other nodes' executor: taking the interrupt there
    would leave the rig's loop running)."""
    global _interrupt_pending
    if _interrupt_pending and threading.current_thread() is threading.main_thread():
        _interrupt_pending = False
        raise KeyboardInterrupt


def interrupt_converted(exc: BaseException) -> bool:
    """True if exc stands for a signal's KeyboardInterrupt that C++ code turned into another
    exception: a signal landing while pybind11 builds a Python object (rclpy's take_message
    converting a message) makes it raise RuntimeError "Unable to convert call argument '0' to
    Python object" (seen: rig_sim SIGTERM mid-run, exit 1 with a traceback). The loops then end
    as on the interrupt itself."""
    return _interrupt_pending and not isinstance(exc, KeyboardInterrupt)


def interrupt_taken() -> None:
    """The signal's KeyboardInterrupt has reached the main loop: nothing pending for the teardown."""
    global _interrupt_pending
    _interrupt_pending = False


def _arm_term_backstop() -> None:
    """The process ends TERM_EXIT_S from now whatever it is doing (SIGALRM's default action is
    to terminate; the kernel acts, no Python code needs to run). Armed once."""
    if signal.getitimer(signal.ITIMER_REAL)[0] == 0.0:
        signal.signal(signal.SIGALRM, signal.SIG_DFL)
        signal.setitimer(signal.ITIMER_REAL, TERM_EXIT_S)


def handle_signals() -> None:
    """The node processes' signal policy from here on (after rclpy.init without rclpy's handlers):
    SIGTERM -> KeyboardInterrupt plus the kernel backstop (TERM_EXIT_S) and a short flush
    (terminating()); SIGINT -> KeyboardInterrupt, even if this process inherited SIGINT ignored
    (Python then keeps SIG_IGN: a node started with `&` from a non-interactive shell or script, or
    under nohup, would otherwise sit through every SIGINT, the orchestrator's and Ctrl-C's stop signal)."""
    signal.signal(signal.SIGTERM, _raise_interrupt)
    signal.signal(signal.SIGINT, _raise_interrupt)


def default_signals() -> None:
    """From here on a SIGTERM or SIGINT ends the process at once, even from inside C code."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def is_bad_parameters(exc: BaseException) -> bool:
    """exc says the node's arguments or parameters are bad (exit 2, one line), not that it failed."""
    # rclpy's parameter errors are not ValueError subclasses
    return isinstance(exc, (ValueError, TypeError, FileNotFoundError)) or \
        type(exc).__name__.startswith(BAD_PARAMETER_ERRORS)


def wants_help(argv: list[str]) -> bool:
    """-h or --help among the process's own arguments (those before --ros-args; ROS's come after)."""
    own = argv[:argv.index("--ros-args")] if "--ros-args" in argv else argv
    return any(a in ("-h", "--help") for a in own)


def _value_text(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value_text(x) for x in v) + "]"
    return f"{v!r}"


EXAMPLES_HEADING = "examples:"  # the --help section of every console script's examples, one command a line


def examples_text(prog: str, examples: Sequence[str]) -> str:
    """The `examples:` section of a --help: each example (the arguments after the program's name, shell
    quoting) as `  prog ARGS` (tests/test_help_examples.py runs every line of it)."""
    if not examples:
        return ""
    return "\n".join([EXAMPLES_HEADING, *(f"  {prog} {ex}" for ex in examples)]) + "\n"


def help_text(name: str, spec: Any, summary: str = "", examples: Sequence[str] = ()) -> str:
    """The usage, the examples and the parameter table of one node (from its spec, its examples and its
    package's default YAML)."""
    try:
        where, defaults = str(config_path(name)), default_params(name)
    except (FileNotFoundError, ValueError) as exc:  # the table still helps without the defaults
        where, defaults = f"not found ({exc})", {}
    lines = [f"usage: {name} [-h] [--ros-args [-p NAME:=VALUE ...] [--params-file FILE] [-r FROM:=TO ...]]", ""]
    if summary:
        lines += [summary, ""]
    lines += [
        "Parameters are ROS parameters: set one with `--ros-args -p NAME:=VALUE` (YAML syntax for",
        "VALUE; lists without spaces, or quoted), or many with `--ros-args --params-file FILE` (the ROS",
        f"params-file format, section `{name}: ros__parameters:`).",
        "An unknown name or a refused value: one line on stderr, exit 2. ROS's own parameters",
        "(use_sim_time, default false) are accepted too; a node whose spec has no `mode` takes",
        "lockstep or realtime from use_sim_time (true: lockstep).",
        f"Defaults: {where}.",
        "",
    ]
    if examples:
        lines += [*examples_text(name, examples).splitlines(), ""]
    lines += [
        f"Parameters of {name} (SI units; 'fixed': not changeable while running):",
    ]
    for p in spec.params:
        head = f"  {p.name}  ({p.type}"
        if p.lengths:
            head += f", {' or '.join(map(str, p.lengths))} values"
        head += f", {p.unit})" if p.unit else ")"
        extra = [f"default {_value_text(defaults[p.name])}" if p.name in defaults else "no default"]
        if p.range_text():
            extra.append(f"allowed {p.range_text()}")
        if not p.dynamic:
            extra.append("fixed")
        lines.append(head + "  " + "; ".join(extra))
        lines += textwrap.wrap(p.description, width=96, initial_indent="      ", subsequent_indent="      ")
    return "\n".join(lines) + "\n"


def main(make_node: Callable[[], Any], name: str, args: list[str] | None = None, spec: Any = None,
         summary: str = "", examples: Sequence[str] = ()) -> int:
    """Run one node process; returns the exit code (0, or 2 for bad arguments or parameters).

    With `spec`, -h/--help prints `help_text` (with `examples`, each the arguments after the node's
    name) and returns 0 without initialising ROS."""
    if spec is not None and wants_help(list(sys.argv if args is None else args)):
        sys.stdout.write(help_text(name, spec, summary, examples))
        return 0
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from .fastpath import executor_kind, spinner as make_spinner  # local import: fastpath imports this module

    try:
        executor_kind()
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except (RuntimeError, ValueError) as exc:  # rcl's RCLError: e.g. a params file that is not valid YAML
        print(f"{name}: bad arguments: {exc}", file=sys.stderr)
        return 2
    handle_signals()
    node = None
    waiter = None
    code = 0
    try:
        try:
            node = make_node()
        except Exception as exc:  # noqa: BLE001 - sorted below: bad parameters or a real error
            if not is_bad_parameters(exc):
                raise
            print(f"{name}: bad parameters: {exc}", file=sys.stderr)
            return 2
        report_dds_bindings(node)  # log the addresses DDS is bound to; warn if beyond loopback
        # What exists now (modules, the node) lives as long as the process: out of the collector's
        # scans, so that a full collection during the run costs microseconds, not ~10 ms of a cycle.
        gc.collect()
        gc.freeze()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        run = getattr(node, "run", None)
        if run is not None:
            run(executor)
        waiter = make_spinner(executor)
        while rclpy.ok() and not getattr(node, "exit_requested", False):
            waiter.spin_once(0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as exc:
        if not interrupt_converted(exc):
            raise
    finally:
        interrupt_taken()  # ended: a swallowed signal still pending must not break the teardown
        # From the first signal on, SIGTERM acts at kernel level: a flush stuck in one C call (a reliable
        # reader that never acks: wait_for_all_acked runs to its timeout without returning to Python)
        # would otherwise hold a SIGTERM that follows a SIGINT until the call returns.
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        if node is not None:
            try:
                if rclpy.ok():
                    # SIGTERM: a short flush (readers that end at the same moment never ack; the
                    # budget stays inside TERM_EXIT_S); SIGINT: the node's own, longer one
                    node.flush_at_exit(TERM_FLUSH_S) if terminating() else node.flush_at_exit()
            except (Exception, KeyboardInterrupt):  # noqa: BLE001 - a second signal, or a context gone: go now
                pass
            print(f"{name}: stats " + json.dumps(node.stats(), sort_keys=True), file=sys.stderr)
            if waiter is not None:
                print(f"{name}: waiter " + json.dumps(waiter.counts, sort_keys=True), file=sys.stderr)
            sys.stderr.flush()
            default_signals()  # the stats are out: the DDS teardown may not block a signal
            node.destroy_node()
        default_signals()
        rclpy.try_shutdown()
    return code
