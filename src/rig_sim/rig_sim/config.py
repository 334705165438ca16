"""Configuration of the simulated rig: frozen dataclasses loaded from config/rig_sim.yaml.

The YAML (ROS params-file format, node name ``rig_sim``) is the one source of
defaults: the dataclasses have no defaults of their own, ``RigConfig.default()``
reads the file. ``to_dict()`` gives flat dotted keys (the node's parameter
names) and holds every value, so a bag can carry the whole configuration.
SI units; each field's unit is in its name and in its description.
"""
from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any, Mapping

import yaml

NODE_NAME = "rig_sim"
PACKAGE = "rig_sim"


def _f(desc: str, lo: float | None = None, hi: float | None = None, lo_open: bool = False) -> Any:
    """A dataclass field with a description (with unit) and an optional range [lo, hi]."""
    return field(metadata={"desc": desc, "lo": lo, "hi": hi, "lo_open": lo_open})


def _check_ranges(obj: Any, prefix: str) -> None:
    """Raise ValueError naming the dotted field when a value is outside its declared range."""
    for f in fields(obj):
        v = getattr(obj, f.name)
        name = f"{prefix}{f.name}"
        md = f.metadata
        vals = v if isinstance(v, tuple) else (v,)
        for x in vals:
            if isinstance(x, bool) or not isinstance(x, (int, float)):
                continue
            if math.isnan(x):
                raise ValueError(f"{name} is NaN")
            lo, hi = md.get("lo"), md.get("hi")
            if lo is not None and (x < lo or (md.get("lo_open") and x == lo)):
                raise ValueError(f"{name}={v!r} is below its range ({'>' if md.get('lo_open') else '>='} {lo})")
            if hi is not None and x > hi:
                raise ValueError(f"{name}={v!r} is above its range (<= {hi})")


@dataclass(frozen=True)
class ArmConfig:
    """The parallelogram arm (rig-reference.md). Coupler length = l1_m (parallelogram)."""

    l1_m: float = _f("link 1 length, shoulder to elbow, m", 0.01, 5.0)
    l2_m: float = _f("link 2 length, elbow to tip, m", 0.01, 5.0)
    m1_kg: float = _f("link 1 mass, kg", 0.0, 100.0, lo_open=True)
    lc1_m: float = _f("link 1 centre of mass from the shoulder, m", -5.0, 5.0)
    ic1_kgm2: float = _f("link 1 inertia about its centre, kg m^2", 0.0, 100.0, lo_open=True)
    m2_kg: float = _f("link 2 mass incl. joystick housing, kg", 0.0, 100.0, lo_open=True)
    lc2_m: float = _f("link 2 centre of mass from the elbow, m", -5.0, 5.0)
    ic2_kgm2: float = _f("link 2 inertia about its centre, kg m^2", 0.0, 100.0, lo_open=True)
    crank_a_m: float = _f("crank length a (points away from link 2), m", 0.0, 5.0, lo_open=True)
    crank_m_kg: float = _f("crank mass, kg", 0.0, 100.0, lo_open=True)
    crank_lc_m: float = _f("crank centre of mass from the base axis, m", -5.0, 5.0)
    crank_ic_kgm2: float = _f("crank inertia about its centre, kg m^2", 0.0, 100.0, lo_open=True)
    coupler_m_kg: float = _f("coupler bar mass (length l1, centre at its middle), kg", 0.0, 100.0, lo_open=True)
    coupler_ic_kgm2: float = _f("coupler bar inertia about its centre, kg m^2", 0.0, 100.0, lo_open=True)
    armature1_kgm2: float = _f("motor 1 armature inertia (added to link 1), kg m^2", 0.0, 100.0)
    armature2_kgm2: float = _f("motor 2 armature inertia (added to the crank), kg m^2", 0.0, 100.0)
    friction_viscous_nms: float = _f("viscous friction at each joint (motor 1, motor 2, elbow), N m s/rad", 0.0, 100.0)
    friction_coulomb_nm: float = _f("Coulomb friction at each joint (motor 1, motor 2, elbow), N m", 0.0, 100.0)
    speed_limit_rads: float = _f("motor speed limit (back-EMF), rad/s; inf = none", 0.0, math.inf, lo_open=True)
    elbow_min_rad: float = _f("mechanical stop: least q2 - q1 (the links would collide), rad", 0.0, math.pi)
    elbow_max_rad: float = _f("mechanical stop: largest q2 - q1, rad", 0.0, math.pi)


@dataclass(frozen=True)
class JoystickConfig:
    """The two-axis force joystick on link 2's tip (700 lbf/ft per axis)."""

    stiffness_npm: float = _f("spring stiffness per axis, N/m", 0.0, 1e7, lo_open=True)
    damping_nspm: float = _f("damping per axis, N s/m", 0.0, 1e5)
    tip_mass_kg: float = _f("mass of the moving tip, kg", 0.0, 10.0, lo_open=True)
    tip_radius_m: float = _f("radius of the tip's contact circle, m", 0.0, 0.1, lo_open=True)
    spring_length_m: float = _f("rest length of each axis spring (long so it acts along its axis), m", 0.1, 1000.0)


@dataclass(frozen=True)
class BarrierConfig:
    """A rigid static barrier. `point_m` + `normal` give the line where the tip centre stops;
    the solid's face is tip_radius_m in front of it (so L(q) meets the line itself)."""

    enabled: bool = _f("barrier present, bool")
    point_m: tuple[float, float] = _f("a point of the contact line (tip centre), base frame, m", -10.0, 10.0)
    normal: tuple[float, float] = _f("outward normal of the face, towards the arm, unit-less (normalised)", -1.0, 1.0)
    friction: float = _f("Coulomb friction coefficient tip/barrier, 1", 0.0, 10.0)
    half_length_m: float = _f("half length of the face, m", 0.0, 100.0, lo_open=True)
    depth_m: float = _f("depth of the solid behind the face, m", 0.0, 100.0, lo_open=True)


@dataclass(frozen=True)
class AdcConfig:
    """The A/D: potentiometers over 2 pi, joystick over +- full scale."""

    pot_bits: int = _f("potentiometer A/D bits", 2, 24)
    pot_range_rad: float = _f("potentiometer A/D range, rad", 0.0, 100.0, lo_open=True)
    joy_bits: int = _f("joystick A/D bits", 2, 24)
    joy_full_scale_n: float = _f("joystick A/D full scale (+-), N", 0.0, 1e4, lo_open=True)
    pot_noise_lsb: float = _f("potentiometer noise std before quantisation, LSB (0 = off)", 0.0, 1e3)
    joy_noise_lsb: float = _f("joystick noise std before quantisation, LSB (0 = off)", 0.0, 1e3)
    seed: int = _f("seed of the noise generator", 0, 2**63 - 1)


@dataclass(frozen=True)
class DacConfig:
    """The torque D/A, one channel per motor, zero-order hold."""

    bits: int = _f("D/A bits", 2, 24)
    full_scale_nm: float = _f("D/A full scale (+-) = motor peak torque, N m", 0.0, 1e4, lo_open=True)


@dataclass(frozen=True)
class TimingConfig:
    """The LSI-11/23 timing: sample at t_k, torque out at t_k + delay_s, held."""

    cycle_s: float = _f("controller cycle T, s", 1e-5, 10.0)
    delay_s: float = _f("delay from sample to D/A output, s", 0.0, 100.0)


@dataclass(frozen=True)
class PhysicsConfig:
    """pymunk stepping."""

    substeps: int = _f("physics steps per cycle (cycle_s must be a whole number of ns per step)", 1, 100000)
    iterations: int = _f("pymunk solver iterations", 1, 10000)
    collision_slop_m: float = _f("pymunk collision slop (allowed overlap), m", 0.0, 0.01)
    joint_error_bias: float = _f("fraction of a pivot's position error left after 1 s (pymunk error_bias), 1",
                                 0.0, 1.0, lo_open=True)


@dataclass(frozen=True)
class InitialConfig:
    """Initial state: at rest."""

    tip_m: tuple[float, float] = _f("initial tip position (elbow on the side q2 > q1), base frame, m", -10.0, 10.0)


@dataclass(frozen=True)
class LockstepConfig:
    """Lockstep handshake (wall-clock waits; they never change the data)."""

    resend_s: float = _f("wall time before /clock and the samples are published again, s", 0.0, 3600.0, lo_open=True)
    timeout_s: float = _f("wall time before the command of a sample is given up, s", 0.0, 3600.0, lo_open=True)
    start_wait_s: float = _f("wall time to wait for a /rig/torque_cmd publisher before stepping; also the longest "
                             "warm-up, during which (until one answer came within timeout_s) no sample is given up, s",
                             0.0, 3600.0)


@dataclass(frozen=True)
class StartConfig:
    """Realtime start: what the rig waits for before its first sample (a clean start by hand)."""

    timeout_s: float = _f("realtime: wall time to wait for the /rig/torque_cmd publisher (matched, and its node "
                          "reading /rig/joint_pots) and the named readers before the first sample; then it starts "
                          "anyway, with a warning naming what is missing, s", 0.0, 3600.0)
    wait_for_readers: str = _f("realtime: comma-separated node names that must subscribe to /rig/joint_pots and "
                               "/rig/run_start before the first sample (e.g. 'trajectory_virtual'); '' = none")
    wait_for_recorders: str = _f("realtime: comma-separated node names that must subscribe to every topic that has "
                                 "a publisher before the first sample (e.g. 'hogan_recorder'); '' = none")

    @property
    def readers(self) -> tuple[str, ...]:
        """The node names of wait_for_readers."""
        return _names(self.wait_for_readers)

    @property
    def recorders(self) -> tuple[str, ...]:
        """The node names of wait_for_recorders."""
        return _names(self.wait_for_recorders)


def _names(text: str) -> tuple[str, ...]:
    return tuple(n.strip().lstrip("/") for n in text.split(",") if n.strip())


_SECTIONS = {
    "arm": ArmConfig,
    "joystick": JoystickConfig,
    "barrier": BarrierConfig,
    "adc": AdcConfig,
    "dac": DacConfig,
    "timing": TimingConfig,
    "physics": PhysicsConfig,
    "initial": InitialConfig,
    "lockstep": LockstepConfig,
    "start": StartConfig,
}


@dataclass(frozen=True)
class RigConfig:
    """Everything that defines a rig run. Build with `default()`, `from_yaml()`, `replace()`."""

    arm: ArmConfig
    joystick: JoystickConfig
    barrier: BarrierConfig
    adc: AdcConfig
    dac: DacConfig
    timing: TimingConfig
    physics: PhysicsConfig
    initial: InitialConfig
    lockstep: LockstepConfig
    start: StartConfig
    mode: str = _f("'lockstep' (owns /clock, waits for each command) or 'realtime' (wall clock)")
    watchdog_cycles: int = _f("missed commands in a row before the D/A goes to zero (0 = off)", 0, 10**9)
    duration_s: float = _f("simulated run length, s (0 = forever)", 0.0, 1e9)
    autostart: bool = _f("start stepping at once (else on the ~/start service), bool")
    exit_when_done: bool = _f("exit 0 after duration_s, bool")
    realtime_priority: int = _f("SCHED_FIFO priority asked for the sampling thread (1-99; 0 = off, the normal "
                                "scheduler); what the OS grants is logged and in the stats, the rig runs on "
                                "without it, 1", 0, 99)

    def __post_init__(self) -> None:
        for name, cls in _SECTIONS.items():
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"{name} must be a {cls.__name__}")
            _check_ranges(getattr(self, name), name + ".")
        _check_ranges(self, "")
        if self.mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode={self.mode!r} must be 'lockstep' or 'realtime'")
        cyc = self.cycle_ns
        if cyc % self.physics.substeps:
            raise ValueError(
                f"physics.substeps={self.physics.substeps} does not divide timing.cycle_s={self.timing.cycle_s} "
                f"({cyc} ns) into whole nanoseconds"
            )
        if self.delay_ns % self.step_ns:
            raise ValueError(
                f"timing.delay_s={self.timing.delay_s} is not a whole number of physics steps "
                f"({self.step_ns} ns each)"
            )
        for key, names in (("start.wait_for_readers", self.start.readers),
                           ("start.wait_for_recorders", self.start.recorders)):
            bad = [x for x in names if not all(c.isalnum() or c == "_" for c in x) or x[0].isdigit()]
            if bad:
                raise ValueError(f"{key}: {bad} are not ROS node names (letters, digits, '_', "
                                 "not starting with a digit)")
        n = self.barrier.normal
        if math.hypot(*n) < 1e-9:
            raise ValueError("barrier.normal must not be zero")
        for name, vec in (("barrier.point_m", self.barrier.point_m), ("barrier.normal", n),
                          ("initial.tip_m", self.initial.tip_m)):
            if len(vec) != 2:
                raise ValueError(f"{name} must have 2 elements, got {len(vec)}")
        a = self.arm
        if not a.elbow_min_rad < a.elbow_max_rad:
            raise ValueError(f"arm.elbow_min_rad={a.elbow_min_rad} must be below arm.elbow_max_rad={a.elbow_max_rad}")
        r = math.hypot(*self.initial.tip_m)
        if not abs(a.l1_m - a.l2_m) < r < a.l1_m + a.l2_m:
            raise ValueError(
                f"initial.tip_m={self.initial.tip_m} is out of the arm's reach "
                f"(|x| in ({abs(a.l1_m - a.l2_m)}, {a.l1_m + a.l2_m}) m, strictly: the singular poses excluded)"
            )
        if self.barrier.enabled:
            nx, ny = self.barrier_normal
            px, py = self.barrier.point_m
            depth = (self.initial.tip_m[0] - px) * nx + (self.initial.tip_m[1] - py) * ny
            if depth < 0.0:
                raise ValueError(f"initial.tip_m={self.initial.tip_m} is inside the barrier (barrier.point_m, barrier.normal)")

    # ---- derived, exact integer timing -------------------------------------------------
    @property
    def cycle_ns(self) -> int:
        """Cycle T in integer nanoseconds."""
        return int(round(self.timing.cycle_s * 1e9))

    @property
    def step_ns(self) -> int:
        """Physics step in integer nanoseconds."""
        return self.cycle_ns // self.physics.substeps

    @property
    def delay_ns(self) -> int:
        """Sample-to-D/A delay in integer nanoseconds."""
        return int(round(self.timing.delay_s * 1e9))

    @property
    def barrier_normal(self) -> tuple[float, float]:
        """The barrier's outward unit normal."""
        nx, ny = self.barrier.normal
        h = math.hypot(nx, ny)
        return (nx / h, ny / h)

    # ---- construction -----------------------------------------------------------------
    @staticmethod
    def default_yaml_path() -> Path:
        """config/rig_sim.yaml: ament index (colcon), else sys.prefix/share (pip), else the source tree."""
        try:
            from ament_index_python.packages import get_package_share_directory

            p = Path(get_package_share_directory(PACKAGE)) / "config" / "rig_sim.yaml"
            if p.is_file():
                return p
        except Exception:  # noqa: BLE001 - not installed through colcon: fall through
            pass
        p = Path(sys.prefix) / "share" / PACKAGE / "config" / "rig_sim.yaml"
        if p.is_file():
            return p
        return Path(__file__).resolve().parent.parent / "config" / "rig_sim.yaml"

    @classmethod
    def default(cls) -> "RigConfig":
        """The defaults of config/rig_sim.yaml."""
        return cls.from_yaml(cls.default_yaml_path())

    @classmethod
    def from_yaml(cls, path: str | Path, base: "RigConfig | None" = None) -> "RigConfig":
        """Read a params file (`rig_sim: ros__parameters: {...}`, or `/**:`); missing keys from `base`
        (or from the default YAML when `path` is not itself the default)."""
        with open(path, encoding="utf-8") as fh:
            doc = yaml.safe_load(fh) or {}
        params = None
        for key in (NODE_NAME, "/" + NODE_NAME, "/**"):
            if isinstance(doc.get(key), Mapping) and "ros__parameters" in doc[key]:
                params = doc[key]["ros__parameters"]
                break
        if params is None:
            raise ValueError(f"{path}: no '{NODE_NAME}: ros__parameters:' section")
        flat = _flatten(params)
        if base is None and Path(path).resolve() != cls.default_yaml_path().resolve():
            base = cls.default()
        if base is not None:
            merged = base.to_dict()
            for k in flat:
                if k not in merged:
                    raise ValueError(f"{path}: unknown parameter {k!r}")
            merged.update(flat)
            flat = merged
        return cls.from_dict(flat)

    @classmethod
    def from_dict(cls, flat: Mapping[str, Any]) -> "RigConfig":
        """Build from flat dotted keys (all of them)."""
        flat = dict(flat)
        kw: dict[str, Any] = {}
        for name, sub in _SECTIONS.items():
            skw = {}
            for f in fields(sub):
                key = f"{name}.{f.name}"
                if key not in flat:
                    raise ValueError(f"missing parameter {key!r}")
                skw[f.name] = _coerce(key, flat.pop(key), f.type)
            kw[name] = sub(**skw)
        for f in fields(cls):
            if f.name in _SECTIONS:
                continue
            if f.name not in flat:
                raise ValueError(f"missing parameter {f.name!r}")
            kw[f.name] = _coerce(f.name, flat.pop(f.name), f.type)
        if flat:
            raise ValueError(f"unknown parameter(s): {sorted(flat)}")
        return cls(**kw)

    def to_dict(self) -> dict[str, Any]:
        """Flat dotted keys -> values (lists for pairs); the node's parameter names."""
        out: dict[str, Any] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if is_dataclass(v):
                for g in fields(v):
                    x = getattr(v, g.name)
                    out[f"{f.name}.{g.name}"] = list(x) if isinstance(x, tuple) else x
            else:
                out[f.name] = v
        return out

    def replace(self, overrides: Mapping[str, Any] | None = None, **kw: Any) -> "RigConfig":
        """A copy with overrides: dotted keys (``{"timing.cycle_s": 0.01}``), or a section name
        with a mapping (``arm={"m1_kg": 1.0}``), or a top-level key (``mode="realtime"``)."""
        flat = self.to_dict()
        for k, v in {**(overrides or {}), **kw}.items():
            if k in flat:
                flat[k] = v
            elif k in _SECTIONS and isinstance(v, Mapping):
                for sk, sv in v.items():
                    key = f"{k}.{sk}"
                    if key not in flat:
                        raise ValueError(f"unknown parameter {key!r}")
                    flat[key] = sv
            else:
                raise ValueError(f"unknown parameter {k!r}")
        return RigConfig.from_dict(flat)

    @staticmethod
    def describe() -> dict[str, dict[str, Any]]:
        """Dotted name -> {'desc', 'lo', 'hi'} for every parameter (for the node's descriptors)."""
        out: dict[str, dict[str, Any]] = {}
        for f in fields(RigConfig):
            if f.name in _SECTIONS:
                for g in fields(_SECTIONS[f.name]):
                    out[f"{f.name}.{g.name}"] = dict(g.metadata)
            else:
                out[f.name] = dict(f.metadata)
        return out


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _coerce(key: str, v: Any, typ: Any) -> Any:
    """Convert a YAML/parameter value to the field's type; ValueError naming the key."""
    t = typ if isinstance(typ, str) else getattr(typ, "__name__", str(typ))
    try:
        if t == "bool":
            if not isinstance(v, bool):
                raise TypeError
            return v
        if t == "int":
            if isinstance(v, bool) or (isinstance(v, float) and not v.is_integer()):
                raise TypeError
            return int(v)
        if t == "float":
            if isinstance(v, bool):
                raise TypeError
            return float(v)
        if t == "str":
            if not isinstance(v, str):
                raise TypeError
            return v
        if t.startswith("tuple"):
            vals = tuple(float(x) for x in v)
            if len(vals) != 2:
                raise ValueError(f"{key} must have 2 elements, got {len(vals)}")
            return vals
    except (TypeError, ValueError) as exc:
        if isinstance(exc, ValueError) and key in str(exc):
            raise
        raise ValueError(f"{key}={v!r} is not a valid {t}") from None
    raise ValueError(f"{key}: unsupported type {t}")

