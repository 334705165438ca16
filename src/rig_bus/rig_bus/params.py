"""One declarative parameter spec per node: each entry gives a parameter's name, type, unit,
description, range or choices, and whether it may change while the node runs (no rclpy at import).

From a node's `Spec` come: its ParameterDescriptors (`descriptor`), the first stage of its
validation (`Spec.check`, called by the node's own config builder, so the parameter service, the
start-up and the lab's scenario check refuse the same values) and its table in docs/parameters.md
(`Spec.markdown`). Defaults are not here: they live in the package's YAML only; `Spec.check_names`
says when the YAML and the spec disagree.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

TYPES = ("bool", "int", "float", "str", "float[]")


@dataclass(frozen=True)
class Param:
    """One parameter. Ranges are closed ([lo, hi]; lo_open: lo itself refused), per element for float[]."""

    name: str  # dotted parameter name (model.l1_m)
    type: str  # one of TYPES
    unit: str  # SI unit ("1": unit-less number, "": not a quantity)
    description: str
    lo: float | None = None
    hi: float | None = None  # math.inf allowed: then inf is a valid value
    lo_open: bool = False
    step: int | None = None  # int: the value is lo + n step
    choices: tuple[str, ...] | None = None  # str: the allowed values
    lengths: tuple[int, ...] | None = None  # float[]: the allowed numbers of elements
    dynamic: bool = True  # may be changed while the node runs (else fixed for a run)
    any_number: bool = False  # float[]: integer elements accepted over the parameter service too

    def __post_init__(self) -> None:
        if self.type not in TYPES:
            raise ValueError(f"{self.name}: type {self.type!r} is not one of {TYPES}")

    def range_text(self) -> str:
        """The allowed values, for the docs and for error messages."""
        if self.choices:
            return " | ".join(self.choices)
        if self.lo is None and self.hi is None:
            return ""
        lo = "-inf" if self.lo is None else f"{self.lo:g}"
        hi = "inf" if self.hi is None else f"{self.hi:g}"
        text = f"{'(' if self.lo_open else '['}{lo}, {hi}]"
        if self.step:
            text += f", step {self.step}"
        return text

    def check(self, value: Any) -> Any:
        """The value if valid (ints pass as floats; a whole float as an int), else ValueError naming it."""
        n = self.name
        if self.type == "bool":
            if not isinstance(value, bool):
                raise ValueError(f"{n}: expected true/false, got {value!r}")
            return value
        if self.type == "str":
            if not isinstance(value, str):
                raise ValueError(f"{n}: expected a string, got {value!r}")
            if self.choices and value not in self.choices:
                raise ValueError(f"{n}: must be one of {list(self.choices)}, got {value!r}")
            return value
        if self.type == "float[]":
            try:
                items = list(value)
            except TypeError:
                raise ValueError(f"{n}: expected a list of numbers, got {value!r}") from None
            if isinstance(value, (str, bytes)):
                raise ValueError(f"{n}: expected a list of numbers, got {value!r}")
            if self.lengths and len(items) not in self.lengths:
                want = " or ".join(map(str, self.lengths))
                raise ValueError(f"{n}: expected {want} numbers, got {len(items)}: {value!r}")
            return [self._number(x, f"{n}[{i}]", value) for i, x in enumerate(items)]
        v = self._number(value, n, value)
        if self.type == "int":
            if not float(v).is_integer():
                raise ValueError(f"{n}: expected a whole number, got {value!r}")
            v = int(v)
            if self.step and self.lo is not None and (v - int(self.lo)) % self.step:
                raise ValueError(f"{n}: must be {self.range_text()}, got {value!r}")
        return v

    def _number(self, x: Any, where: str, whole: Any) -> float:
        if isinstance(x, bool) or not isinstance(x, (int, float)) and not hasattr(x, "__float__"):
            raise ValueError(f"{where}: expected a number ({self.unit or 'no unit'}), got {whole!r}")
        try:
            f = float(x)
        except (TypeError, ValueError):
            raise ValueError(f"{where}: expected a number ({self.unit or 'no unit'}), got {whole!r}") from None
        if math.isnan(f) or (math.isinf(f) and not (f > 0 and self.hi == math.inf)):
            raise ValueError(f"{where}: must be finite, got {whole!r}")
        lo, hi = self.lo, self.hi
        if (lo is not None and (f < lo or (self.lo_open and f == lo))) or (hi is not None and f > hi):
            raise ValueError(f"{where}: must be in {self.range_text()} {self.unit}, got {whole!r}".replace("  ", " "))
        return x if isinstance(x, int) and self.type == "int" else f


@dataclass(frozen=True)
class Spec:
    """A node's parameters, in the order of its docs table."""

    node: str  # the node's name (= its package's)
    params: tuple[Param, ...]

    def __post_init__(self) -> None:
        names = [p.name for p in self.params]
        dup = sorted({x for x in names if names.count(x) > 1})
        if dup:
            raise ValueError(f"{self.node}: parameters specified twice: {dup}")

    def __getitem__(self, name: str) -> Param:
        for p in self.params:
            if p.name == name:
                return p
        raise KeyError(name)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params)

    def with_param(self, param: Param) -> "Spec":
        """A copy with one more parameter (appended)."""
        return Spec(self.node, (*self.params, param))

    def check_names(self, names: Iterable[str], what: str = "the YAML") -> None:
        """ValueError unless `names` are exactly the spec's (a default without a spec entry or the reverse)."""
        names = set(names)
        extra, missing = sorted(names - set(self.names)), sorted(set(self.names) - names)
        if extra:
            raise ValueError(f"{self.node}: unknown parameter(s) {extra} in {what}; this node has {sorted(self.names)}")
        if missing:
            raise ValueError(f"{self.node}: missing parameter(s) {missing} in {what}")

    def check(self, values: Mapping[str, Any]) -> dict[str, Any]:
        """Every parameter present and valid, none unknown: the values, normalised.

        ValueError names the first bad one."""
        self.check_names(values, "the values")
        return {p.name: p.check(values[p.name]) for p in self.params}

    def fixed(self) -> tuple[str, ...]:
        """The names that may not change while the node runs."""
        return tuple(p.name for p in self.params if not p.dynamic)

    def markdown(self) -> str:
        """This node's table for docs/parameters.md."""
        rows = [f"## {self.node}", "",
                "| parameter | type | unit | allowed | changes | description |",
                "|---|---|---|---|---|---|"]
        for p in self.params:
            lengths = f" ({' or '.join(map(str, p.lengths))} values)" if p.lengths else ""
            allowed = p.range_text().replace("|", "\\|")  # a choice list's bars are not column breaks
            rows.append(f"| `{p.name}` | {p.type}{lengths} | {p.unit or '-'} | {allowed or '-'} | "
                        f"{'while running' if p.dynamic else 'fixed for a run'} | {p.description.replace('|', '/')} |")
        return "\n".join(rows) + "\n"


def descriptor(p: Param) -> Any:
    """The rcl_interfaces ParameterDescriptor of one parameter (description with unit, range, typing)."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    text = p.description  # it names the unit (the spec's unit field repeats it for the docs table)
    allowed = p.range_text()
    if allowed:
        text += f"; allowed {allowed}"
    d = ParameterDescriptor(description=text, read_only=False)
    if p.any_number:
        d.dynamic_typing = True  # integer lists too; the node's validation checks the values
    elif p.type == "int" and p.lo is not None and p.hi is not None:
        d.integer_range = [IntegerRange(from_value=int(p.lo), to_value=int(min(p.hi, 2**62)), step=p.step or 1)]
    elif p.type == "float" and p.lo is not None and p.hi is not None and math.isfinite(p.hi):
        d.floating_point_range = [FloatingPointRange(from_value=float(p.lo), to_value=float(p.hi), step=0.0)]
    return d


def docs_markdown(specs: Iterable[Spec]) -> str:
    """docs/parameters.md: one table per node, generated (scripts/gen_parameters.py writes it)."""
    head = ("# Parameters of the nodes\n\n"
            "Generated from the nodes' parameter specs (`rig_sim.config.SPEC`, `trajectory_virtual.params.SPEC`,\n"
            "`impedance_controller.params.SPEC`) by `scripts/gen_parameters.py`; do not edit by hand\n"
            "(`tests/test_params_spec.py` checks it is current). Defaults: each package's\n"
            "`config/<package>.yaml`, the one place they live. SI units.\n\n")
    return head + "\n".join(s.markdown() for s in specs)
