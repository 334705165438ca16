"""rclpy's internals in one module: rig_bus.fastpath. Read statically (ast) from the sources of src/
and lab/: no other module imports a private rclpy name (a module path or a name starting with `_`,
rclpy.impl's implementation singleton), reads one off an rclpy module, touches a private attribute
rclpy defines (obj._x, getattr(obj, "_x")) or, in a subclass of an rclpy class, one of that class's
private attributes (self._x). Also HOGAN_EXECUTOR's selection and the fast path's public fallbacks.
"""
from __future__ import annotations

import ast
import functools
from pathlib import Path

import pytest

from helpers import REPO

rclpy = pytest.importorskip("rclpy")

ONE_MODULE = REPO / "src" / "rig_bus" / "rig_bus" / "fastpath.py"
ROOTS = (REPO / "src", REPO / "lab")
ATTR_CALLS = {"getattr", "setattr", "hasattr", "delattr"}


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


@functools.lru_cache(maxsize=1)
def rclpy_private() -> tuple[frozenset[str], dict[str, frozenset[str]]]:
    """The private names rclpy's sources define (self._x, def _x, class _X): all of them, and per rclpy
    class (by name) its own and its rclpy bases' attributes."""
    own: dict[str, set[str]] = {}
    bases: dict[str, list[str]] = {}
    every: set[str] = set()
    for f in Path(rclpy.__file__).parent.rglob("*.py"):
        tree = ast.parse(f.read_text(encoding="utf-8"))
        for n in ast.walk(tree):
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and _private(n.name):
                every.add(n.name)
            if isinstance(n, ast.ClassDef):
                names = own.setdefault(n.name, set())
                bases.setdefault(n.name, []).extend(b.id if isinstance(b, ast.Name) else getattr(b, "attr", "")
                                                    for b in n.bases)
                for m in ast.walk(n):
                    if isinstance(m, ast.Attribute) and isinstance(m.value, ast.Name) \
                            and m.value.id in ("self", "cls") and _private(m.attr):
                        names.add(m.attr)
                    elif isinstance(m, (ast.FunctionDef, ast.AsyncFunctionDef)) and _private(m.name):
                        names.add(m.name)
                every |= names

    def closed(cls: str, seen: frozenset[str] = frozenset()) -> set[str]:
        out = set(own.get(cls, ()))
        for b in bases.get(cls, ()):
            if b in own and b not in seen:
                out |= closed(b, seen | {cls})
        return out

    return frozenset(every), {c: frozenset(closed(c)) for c in own}


def violations(source: str, where: str = "<source>") -> list[str]:
    """What in `source` reaches into rclpy's private names (empty: nothing)."""
    every, per_class = rclpy_private()
    tree = ast.parse(source)
    found: list[str] = []
    rclpy_names: set[str] = set()  # local names bound to rclpy modules or classes
    for n in ast.walk(tree):
        if isinstance(n, ast.Import):
            for a in n.names:
                if a.name.split(".")[0] == "rclpy":
                    rclpy_names.add((a.asname or a.name).split(".")[0])
                    if any(_private(p) or p == "impl" for p in a.name.split(".")):
                        found.append(f"{where}:{n.lineno}: import {a.name}")
        elif isinstance(n, ast.ImportFrom) and n.module and n.module.split(".")[0] == "rclpy":
            private_module = any(_private(p) or p == "impl" for p in n.module.split("."))
            if private_module:
                found.append(f"{where}:{n.lineno}: from {n.module} import ...")
            for a in n.names:
                rclpy_names.add(a.asname or a.name)
                if not private_module and (_private(a.name) or a.name == "impl"):
                    found.append(f"{where}:{n.lineno}: from {n.module} import {a.name}")
    rclpy_bases = {c.name: [b.id for b in c.bases if isinstance(b, ast.Name) and b.id in rclpy_names]
                   for c in ast.walk(tree) if isinstance(c, ast.ClassDef)}

    def visit(node: ast.AST, cls: str | None) -> None:
        for child in ast.iter_child_nodes(node):
            inner = child.name if isinstance(child, ast.ClassDef) else cls
            if isinstance(child, ast.Attribute) and _private(child.attr):
                recv = child.value
                root = recv
                while isinstance(root, ast.Attribute):
                    root = root.value
                if isinstance(recv, ast.Name) and recv.id in ("self", "cls"):
                    for base in rclpy_bases.get(cls or "", ()):
                        if child.attr in per_class.get(base, ()):
                            found.append(f"{where}:{child.lineno}: self.{child.attr} (rclpy's {base})")
                elif child.attr in every or (isinstance(root, ast.Name) and root.id in rclpy_names):
                    found.append(f"{where}:{child.lineno}: .{child.attr}")
            elif isinstance(child, ast.Call) and isinstance(child.func, ast.Name) and child.func.id in ATTR_CALLS \
                    and len(child.args) >= 2 and isinstance(child.args[1], ast.Constant) \
                    and isinstance(child.args[1].value, str) and child.args[1].value in every:
                found.append(f"{where}:{child.lineno}: {child.func.id}(..., {child.args[1].value!r})")
            visit(child, inner)

    visit(tree, None)
    return found


def _sources() -> list[Path]:
    return sorted(p for r in ROOTS for p in r.rglob("*.py") if ".venv" not in p.parts and "build" not in p.parts)


def test_the_checker_finds_each_kind_of_private_use():
    """The checker itself: each way the runtime once reached into rclpy is found, public use is not."""
    bad = {
        "from rclpy.impl.implementation_singleton import rclpy_implementation": 1,
        "import rclpy.impl.implementation_singleton": 1,
        "from rclpy import _rclpy_pybind11": 1,
        "import rclpy\nx = rclpy._rclpy_pybind11": 1,
        "def f(node):\n    return set(node._parameter_overrides)": 1,
        "def f(sub):\n    return sub._callback_type": 1,
        "def f(ts):\n    ts._clock_sub = None": 1,
        "def f(node):\n    return getattr(node, '_time_source', None)": 1,
        "from rclpy.node import Node\nclass N(Node):\n    def f(self):\n        return self._parameters": 1,
    }
    for src, n in bad.items():
        assert len(violations(src)) == n, (src, violations(src))
    good = [
        "import rclpy\nfrom rclpy.node import Node\nrclpy.init()",
        "from rclpy.node import Node\nclass N(Node):\n    def f(self):\n        self._my_own = 1",
        "class Plain:\n    def f(self):\n        return self._parameters",  # not an rclpy class: its own
        "def f(sub):\n    return sub.callback, sub.handle",
    ]
    for src in good:
        assert violations(src) == [], (src, violations(src))


def test_rclpy_internals_are_used_in_rig_bus_fastpath_only():
    files = _sources()
    assert ONE_MODULE in files and len(files) > 50
    found = [v for p in files if p != ONE_MODULE
             for v in violations(p.read_text(encoding="utf-8"), str(p.relative_to(REPO)))]
    assert not found, "rclpy internals outside rig_bus/fastpath.py:\n" + "\n".join(found)
    assert violations(ONE_MODULE.read_text(encoding="utf-8")), "the fast path uses none: the checker is blind"


def test_no_module_outside_fastpath_takes_messages_itself():
    """The one take loop (fastpath.take): nobody else calls the C extension's take_message."""
    found = [f"{p.relative_to(REPO)}:{n.lineno}" for p in _sources() if p != ONE_MODULE
             for n in ast.walk(ast.parse(p.read_text(encoding="utf-8")))
             if isinstance(n, ast.Attribute) and n.attr == "take_message"]
    assert not found, found


def test_no_module_reads_the_runners_private_state():
    """The runner's state (a SIGTERM came, the signal handler) through its public functions only."""
    found = []
    for p in _sources():
        if p.name == "runner.py" and p.parent.name == "rig_bus":
            continue
        tree = ast.parse(p.read_text(encoding="utf-8"))
        names = {a.asname or a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module == "rig_bus"
                 for a in n.names if a.name == "runner"}
        names |= {a.asname for n in ast.walk(tree) if isinstance(n, ast.Import)
                  for a in n.names if a.name == "rig_bus.runner" and a.asname}
        found += [f"{p.relative_to(REPO)}:{n.lineno}: {n.value.id}.{n.attr}" for n in ast.walk(tree)
                  if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id in names
                  and _private(n.attr)]
        found += [f"{p.relative_to(REPO)}:{n.lineno}: from rig_bus.runner import {a.name}"
                  for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module == "rig_bus.runner"
                  for a in n.names if _private(a.name)]
    assert not found, found


def test_rig_bus_knows_no_physics_engine():
    found = [str(p.relative_to(REPO)) for p in (REPO / "src" / "rig_bus").rglob("*.py")
             if "pymunk" in p.read_text(encoding="utf-8")]
    assert not found, found


def test_executor_selection(monkeypatch):
    from rig_bus import fastpath

    assert fastpath.executor_kind({}) == "waiter" == fastpath.executor_kind({"HOGAN_EXECUTOR": " "})
    assert fastpath.executor_kind({"HOGAN_EXECUTOR": "rclpy"}) == "rclpy"
    with pytest.raises(ValueError, match="HOGAN_EXECUTOR='threads'"):
        fastpath.executor_kind({"HOGAN_EXECUTOR": "threads"})
    monkeypatch.setenv("HOGAN_EXECUTOR", "rclpy")
    assert fastpath.stock()
    monkeypatch.delenv("HOGAN_EXECUTOR")
    assert not fastpath.stock()


@pytest.mark.parametrize("executor", ["waiter", "rclpy"])
def test_each_path_delivers_the_same_messages_in_order(executor, inproc_ros, monkeypatch):
    """In one process: the waiter of the selected path answers every message, in order, through the
    subscription's own callback; take() hands what waits to it at once (fast path) or leaves it to
    the executor (stock path); a time source's /clock reader is dropped on the fast path only."""
    import time

    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Int32

    from rig_bus import fastpath

    monkeypatch.setenv("HOGAN_EXECUTOR", executor)
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    node = Node("fastpath_probe", context=inproc_ros, parameter_overrides=[Parameter("use_sim_time", value=True)])
    ex = SingleThreadedExecutor(context=inproc_ros)
    ex.add_node(node)
    try:
        setter = fastpath.own_sim_clock(node)
        clock_readers = [s.topic_name for s in node.subscriptions].count("/clock")
        assert (setter is None, clock_readers) == ((True, 1) if executor == "rclpy" else (False, 0))
        assert fastpath.parameter_overrides(node) == (None if executor == "rclpy" else {"use_sim_time"})
        got: list[int] = []
        sub = node.create_subscription(Int32, "/fastpath_probe", lambda m: got.append(m.data), qos)
        pub = node.create_publisher(Int32, "/fastpath_probe", qos)
        end = time.monotonic() + 10.0
        while pub.get_subscription_count() == 0 and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
        for i in range(3):
            pub.publish(Int32(data=i))
        taken = fastpath.take(sub)  # within the process: delivered inside publish
        assert (taken, got) == ((0, []) if executor == "rclpy" else (3, [0, 1, 2]))
        w = fastpath.spinner(ex)
        assert type(w).__name__ == ("StockSpinner" if executor == "rclpy" else "Spinner")
        for i in range(3, 6):
            pub.publish(Int32(data=i))
        end = time.monotonic() + 10.0
        while len(got) < 6 and time.monotonic() < end:
            w.spin_once(0.05)
        assert got == list(range(6))
    finally:
        ex.shutdown()
        node.destroy_node()


def test_the_public_path_when_rclpy_internals_are_gone(monkeypatch):
    """An rclpy without the private names the fast path uses: each function takes its public path."""
    from types import SimpleNamespace

    from rig_bus import fastpath

    monkeypatch.delenv("HOGAN_EXECUTOR", raising=False)
    bare = SimpleNamespace()  # no _parameter_overrides, no _time_source
    assert fastpath.parameter_overrides(bare) is None
    assert fastpath.own_sim_clock(bare) is None
    # the callback's kind from its signature, as rclpy reads it
    assert fastpath._takes_info(SimpleNamespace(callback=lambda msg: None)) is False
    assert fastpath._takes_info(SimpleNamespace(callback=lambda msg, info: None)) is True
    # a handle without the C extension's take: nothing taken, left to the executor
    assert fastpath.take(SimpleNamespace(handle=SimpleNamespace())) == 0

    def no_wait_set(*args, **kwargs):
        raise ImportError("no WaitSet")

    monkeypatch.setattr(fastpath, "Spinner", no_wait_set)
    assert isinstance(fastpath.spinner(object()), fastpath.StockSpinner)
