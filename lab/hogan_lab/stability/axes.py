"""Sweep axes over any node parameter: `SECTION.NAME=v1,v2,...` (hogan-sweep --axis).

SECTION is a node's parameters (`rig.`, `controller.`, `trajectory.`: the names of docs/parameters.md)
or `interface.`, the knobs of the LSI-11's interface that move several parameters together:

- `interface.period_s` = T: the rig's cycle and its one-cycle D/A delay (timing.cycle_s,
  timing.delay_s), the controller's rate and velocity period (rate_hz = 1/T, velocity_period_s = T),
  and the physics substeps, so that the physics step stays the default rig's (cycle_s / substeps);
- `interface.delay_s`: the D/A delay alone (timing.delay_s), applied after interface.period_s;
- `interface.bits`: the converters' resolution, all three together (adc.pot_bits, adc.joy_bits, dac.bits),
  each value checked by rig_sim's spec of each of them.

Values are YAML scalars (10, 0.001, true, a string) or flow lists ([1.0, 2.0]); commas inside
brackets do not split values. Every value is checked by the nodes' own specs before any cell runs
(`check_axes`), so a bad one is refused in the spec's words. The grid's own axes (K, B, M, force
feedback, the law, the barrier mount) have options of their own and are refused here.
"""
from __future__ import annotations

import math
from typing import Any, Sequence

import yaml

from hogan_lab.base.nodeparams import default_params
from hogan_lab.stability.inprocess import configs

SECTIONS = {"rig": "rig_sim", "controller": "impedance_controller", "trajectory": "trajectory_virtual"}
INTERFACE = ("interface.period_s", "interface.delay_s", "interface.bits")
# the converters interface.bits sets together: the potentiometers' and the joystick's A/D, the D/A
CONVERTER_BITS = ("adc.pot_bits", "adc.joy_bits", "dac.bits")
# parameters the grid sets itself (their own hogan-sweep options), never an --axis
GRID_OWNED = {"controller.M": "--ratio", "controller.B": "--b", "controller.K": "--k",
              "controller.force_feedback": "--ff", "controller.law": "--law",
              "rig.barrier.mount_stiffness_npm": "--env-k"}

Axis = tuple[str, tuple[Any, ...]]  # (name, values)
Setting = tuple[tuple[str, Any], ...]  # one cell's value of each axis, (name, value), in axis order


def _split(text: str) -> list[str]:
    """text split at the commas outside brackets and braces."""
    out, depth, cur = [], 0, ""
    for ch in text:
        if ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    return [v.strip() for v in out if v.strip()]


def _hashable(v: Any) -> Any:
    if isinstance(v, list):
        return tuple(_hashable(x) for x in v)
    if isinstance(v, dict):
        raise ValueError(f"a mapping is not an axis value: {v!r}")
    return v


def parse_axis(spec: str) -> Axis:
    """'SECTION.NAME=v1,v2' -> (name, values); ValueError naming what is wrong."""
    name, sep, values = spec.partition("=")
    name = name.strip()
    if not sep or not name or not values.strip():
        raise ValueError(f"--axis {spec!r}: expected SECTION.NAME=v1,v2,... (e.g. rig.adc.pot_bits=10,12)")
    try:
        vals = tuple(_hashable(yaml.safe_load(v)) for v in _split(values))
    except yaml.YAMLError as exc:
        raise ValueError(f"--axis {name}: a value is not YAML: {exc}") from None
    if len(set(map(repr, vals))) != len(vals):
        raise ValueError(f"--axis {name}: a value is given twice: {values.strip()}")
    check_name(name)
    return name, vals


def check_name(name: str) -> None:
    """ValueError unless `name` is an interface knob or a parameter of a node's spec (not the grid's own)."""
    if name in INTERFACE:
        return
    section, _, param = name.partition(".")
    if section == "interface":
        raise ValueError(f"--axis {name}: the interface knobs are {', '.join(INTERFACE)}")
    if section not in SECTIONS or not param:
        raise ValueError(f"--axis {name}: SECTION must be one of {', '.join([*SECTIONS, 'interface'])}")
    if name in GRID_OWNED:
        raise ValueError(f"--axis {name}: set by the grid itself; use {GRID_OWNED[name]}")
    if param not in default_params(SECTIONS[section]):
        raise ValueError(f"--axis {name}: {SECTIONS[section]} has no parameter {param!r} (docs/parameters.md)")


def physics_step_s() -> float:
    """The default rig's physics step, s (timing.cycle_s / physics.substeps): interface.period_s keeps it."""
    rig = default_params("rig_sim")
    return float(rig["timing.cycle_s"]) / int(rig["physics.substeps"])


def expand(setting: Setting) -> dict[str, dict[str, Any]]:
    """One cell's axis values as node parameters: {"rig": {...}, "controller": {...}, "trajectory": {...}}."""
    out: dict[str, dict[str, Any]] = {s: {} for s in SECTIONS}
    delay = None
    for name, value in setting:
        if name == "interface.period_s":
            T = _positive(name, value)
            step = physics_step_s()
            n = round(T / step)
            if n < 1 or not math.isclose(n * step, T, rel_tol=0.0, abs_tol=1e-12):
                raise ValueError(f"--axis {name}={value!r}: must be a whole number of physics steps "
                                 f"({step * 1e3:g} ms each)")
            out["rig"].update({"timing.cycle_s": T, "timing.delay_s": T, "physics.substeps": n})
            out["controller"].update({"rate_hz": 1.0 / T, "velocity_period_s": T})
        elif name == "interface.delay_s":
            delay = value
        elif name == "interface.bits":
            out["rig"].update({p: value for p in CONVERTER_BITS})
        else:
            section, _, param = name.partition(".")
            out[section][param] = list(value) if isinstance(value, tuple) else value
    if delay is not None:
        out["rig"]["timing.delay_s"] = delay
    return out


def _positive(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"--axis {name}={value!r}: must be a finite number > 0 (s)")
    return float(value)


def settings(axes: Sequence[Axis]) -> list[Setting]:
    """Every combination of the axes' values, the first axis slowest; [()] without axes."""
    combos: list[Setting] = [()]
    for name, values in axes:
        combos = [c + ((name, v),) for c in combos for v in values]
    return combos


def check_axes(axes: Sequence[Axis]) -> None:
    """Every value of every axis through the nodes' specs (with the others at their defaults), and every
    combination through the rig's consistency checks; ValueError '--axis NAME=VALUE: <the spec's words>'."""
    names = [n for n, _ in axes]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"--axis {dup[0]}: given twice")
    both = [n for n in names if "interface.bits" in names and n.partition(".")[2] in CONVERTER_BITS
            and n.startswith("rig.")]
    if both:
        raise ValueError(f"--axis {both[0]}: interface.bits sets it already (with {', '.join(CONVERTER_BITS)})")
    for name, values in axes:
        check_name(name)
        for v in values:
            try:
                configs(**_as_kwargs(expand(((name, v),))))
            except ValueError as exc:
                raise ValueError(f"--axis {name}={v!r}: {exc}") from None
    for s in settings(axes):
        try:
            configs(**_as_kwargs(expand(s)))
        except ValueError as exc:
            raise ValueError(f"--axis {', '.join(f'{n}={v!r}' for n, v in s)}: {exc}") from None


def _as_kwargs(sections: dict[str, dict[str, Any]]) -> dict[str, Any]:
    return {"rig": sections["rig"], "controller": sections["controller"], "trajectory": sections["trajectory"]}


def label(setting: Setting) -> str:
    """A setting as text for titles and file names: 'interface.period_s=0.001 rig.adc.pot_bits=10'."""
    return " ".join(f"{n}={v:g}" if isinstance(v, float) else f"{n}={v}" for n, v in setting)
