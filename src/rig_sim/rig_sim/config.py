"""Configuration of the simulated rig: frozen dataclasses loaded from config/rig_sim.yaml.

The YAML (ROS params-file format, node name ``rig_sim``) is the one source of
defaults: the dataclasses have no defaults of their own, ``RigConfig.default()``
reads the file. ``to_dict()`` gives flat dotted keys (the node's parameter
names) and holds every value, so a bag can carry the whole configuration.
SI units; each field's unit is in its name; its description, unit and range are in `SPEC`,
the one declarative spec from which the node's descriptors, the validation (every RigConfig is
checked against it) and the table in docs/parameters.md come.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path
from typing import Any, Mapping

from rig_bus import config as rig_config
from rig_bus.params import Param, Spec

NODE_NAME = "rig_sim"
PACKAGE = "rig_sim"


@dataclass(frozen=True)
class ArmConfig:
    """The parallelogram arm (docs/rig-reference.md). Coupler length = l1_m (parallelogram)."""

    l1_m: float  # m
    l2_m: float  # m
    m1_kg: float  # kg
    lc1_m: float  # m
    ic1_kgm2: float  # kg m^2
    m2_kg: float  # kg
    lc2_m: float  # m
    ic2_kgm2: float  # kg m^2
    crank_a_m: float  # m
    crank_m_kg: float  # kg
    crank_lc_m: float  # m
    crank_ic_kgm2: float  # kg m^2
    coupler_m_kg: float  # kg
    coupler_ic_kgm2: float  # kg m^2
    armature1_kgm2: float  # kg m^2
    armature2_kgm2: float  # kg m^2
    friction_viscous_nms: float  # N m s/rad
    friction_coulomb_nm: float  # N m
    speed_limit_rads: float  # rad/s
    elbow_min_rad: float  # rad
    elbow_max_rad: float  # rad


@dataclass(frozen=True)
class JoystickConfig:
    """The two-axis force joystick on link 2's tip (700 lbf/ft per axis)."""

    stiffness_npm: float  # N/m
    damping_nspm: float  # N s/m
    tip_mass_kg: float  # kg
    tip_radius_m: float  # m
    spring_length_m: float  # m


@dataclass(frozen=True)
class BarrierConfig:
    """The barrier. `point_m` + `normal` give the line where the tip centre stops (at rest);
    the solid's face is tip_radius_m in front of it (so L(q) meets the line itself). Rigid and
    static by default; with mount_stiffness_npm > 0 it is a body of mount_mass_kg sliding along
    its normal on a spring and damper (the environment stiffness axis)."""

    enabled: bool  # true/false
    point_m: tuple[float, float]  # m
    normal: tuple[float, float]  # 1
    friction: float  # 1
    half_length_m: float  # m
    depth_m: float  # m
    mount_stiffness_npm: float  # N/m; 0 = rigid (static barrier)
    mount_damping_nspm: float  # N s/m; used only when mounted
    mount_mass_kg: float  # kg; moving mass of the mounted barrier, used only when mounted

    @property
    def mounted(self) -> bool:
        """True if the barrier rides on a spring and damper along its normal (mount_stiffness_npm > 0)."""
        return self.mount_stiffness_npm > 0.0


@dataclass(frozen=True)
class AdcConfig:
    """The A/D: potentiometers over 2 pi, joystick over +- full scale."""

    pot_bits: int  # 1
    pot_range_rad: float  # rad
    joy_bits: int  # 1
    joy_full_scale_n: float  # N
    pot_noise_lsb: float  # LSB
    joy_noise_lsb: float  # LSB
    seed: int  # 1


@dataclass(frozen=True)
class DacConfig:
    """The torque D/A, one channel per motor, zero-order hold."""

    bits: int  # 1
    full_scale_nm: float  # N m


@dataclass(frozen=True)
class TimingConfig:
    """The LSI-11/23 timing: sample at t_k, torque out at t_k + delay_s, held."""

    cycle_s: float  # s
    delay_s: float  # s


@dataclass(frozen=True)
class PhysicsConfig:
    """pymunk stepping."""

    substeps: int  # 1
    iterations: int  # 1
    collision_slop_m: float  # m
    joint_error_bias: float  # 1


@dataclass(frozen=True)
class InitialConfig:
    """Initial state: at rest."""

    tip_m: tuple[float, float]  # m


@dataclass(frozen=True)
class LockstepConfig:
    """Lockstep handshake (wall-clock waits; they never change the data)."""

    resend_s: float  # s
    timeout_s: float  # s
    start_wait_s: float  # s


@dataclass(frozen=True)
class StartConfig:
    """The start: what the rig waits for before its first sample, in both modes (a clean start by hand)."""

    timeout_s: float  # s
    wait_for_readers: str  # text
    wait_for_recorders: str  # text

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


MODES = ("lockstep", "realtime")
# Largest omega * dt of the barrier mount (omega = sqrt(k/m), dt the physics step), rad. Chipmunk applies
# a spring's force from the length at the start of the step (symplectic Euler): stable below 2, accurate
# to about (omega dt)^2 / 24 in frequency. 0.5 keeps the frequency error under 1 %; the joystick's 20 g tip
# on 10 216 N/m runs at 0.18.
MAX_MOUNT_OMEGA_DT = 0.5

# The rig's parameters: name, type, unit, description, range (defaults: config/rig_sim.yaml only). All
# are fixed for a run (the node refuses changes: physics, interface and timing define the run).
SPEC = Spec(NODE_NAME, (
    Param('arm.l1_m', 'float', 'm', 'link 1 length, shoulder to elbow, m', 0.01, 5.0, dynamic=False),
    Param('arm.l2_m', 'float', 'm', 'link 2 length, elbow to tip, m', 0.01, 5.0, dynamic=False),
    Param('arm.m1_kg', 'float', 'kg', 'link 1 mass, kg', 0.0, 100.0, lo_open=True, dynamic=False),
    Param('arm.lc1_m', 'float', 'm', 'link 1 centre of mass from the shoulder, m', -5.0, 5.0, dynamic=False),
    Param('arm.ic1_kgm2', 'float', 'kg m^2', 'link 1 inertia about its centre, kg m^2', 0.0, 100.0, lo_open=True, dynamic=False),
    Param('arm.m2_kg', 'float', 'kg', 'link 2 mass incl. joystick housing, kg', 0.0, 100.0, lo_open=True, dynamic=False),
    Param('arm.lc2_m', 'float', 'm', 'link 2 centre of mass from the elbow, m', -5.0, 5.0, dynamic=False),
    Param('arm.ic2_kgm2', 'float', 'kg m^2', 'link 2 inertia about its centre, kg m^2', 0.0, 100.0, lo_open=True, dynamic=False),
    Param('arm.crank_a_m', 'float', 'm', 'crank length a (points away from link 2), m', 0.0, 5.0, lo_open=True, dynamic=False),
    Param('arm.crank_m_kg', 'float', 'kg', 'crank mass, kg', 0.0, 100.0, lo_open=True, dynamic=False),
    Param('arm.crank_lc_m', 'float', 'm', 'crank centre of mass from the base axis, m', -5.0, 5.0, dynamic=False),
    Param('arm.crank_ic_kgm2', 'float', 'kg m^2', 'crank inertia about its centre, kg m^2', 0.0, 100.0, lo_open=True, dynamic=False),
    Param('arm.coupler_m_kg', 'float', 'kg', 'coupler bar mass (length l1, centre at its middle), kg', 0.0, 100.0, lo_open=True, dynamic=False),
    Param('arm.coupler_ic_kgm2', 'float', 'kg m^2', 'coupler bar inertia about its centre, kg m^2', 0.0, 100.0, lo_open=True, dynamic=False),
    Param('arm.armature1_kgm2', 'float', 'kg m^2', 'motor 1 armature inertia (added to link 1), kg m^2', 0.0, 100.0, dynamic=False),
    Param('arm.armature2_kgm2', 'float', 'kg m^2', 'motor 2 armature inertia (added to the crank), kg m^2', 0.0, 100.0, dynamic=False),
    Param('arm.friction_viscous_nms', 'float', 'N m s/rad', 'viscous friction at each joint (motor 1, motor 2, elbow), N m s/rad', 0.0, 100.0, dynamic=False),
    Param('arm.friction_coulomb_nm', 'float', 'N m', 'Coulomb friction at each joint (motor 1, motor 2, elbow), N m', 0.0, 100.0, dynamic=False),
    Param('arm.speed_limit_rads', 'float', 'rad/s', 'motor speed limit (back-EMF), rad/s; inf = none', 0.0, math.inf, lo_open=True, dynamic=False),
    Param('arm.elbow_min_rad', 'float', 'rad', 'mechanical stop: least q2 - q1 (the links would collide), rad', 0.0, 3.141592653589793, dynamic=False),
    Param('arm.elbow_max_rad', 'float', 'rad', 'mechanical stop: largest q2 - q1, rad', 0.0, 3.141592653589793, dynamic=False),
    Param('joystick.stiffness_npm', 'float', 'N/m', 'spring stiffness per axis, N/m', 0.0, 10000000.0, lo_open=True, dynamic=False),
    Param('joystick.damping_nspm', 'float', 'N s/m', 'damping per axis, N s/m', 0.0, 100000.0, dynamic=False),
    Param('joystick.tip_mass_kg', 'float', 'kg', 'mass of the moving tip, kg', 0.0, 10.0, lo_open=True, dynamic=False),
    Param('joystick.tip_radius_m', 'float', 'm', "radius of the tip's contact circle, m", 0.0, 0.1, lo_open=True, dynamic=False),
    Param('joystick.spring_length_m', 'float', 'm', 'rest length of each axis spring (long so it acts along its axis), m', 0.1, 1000.0, dynamic=False),
    Param('barrier.enabled', 'bool', '', 'barrier present, bool', dynamic=False),
    Param('barrier.point_m', 'float[]', 'm', 'a point of the contact line (tip centre), base frame, m', -10.0, 10.0, lengths=(2,), dynamic=False),
    Param('barrier.normal', 'float[]', '1', 'outward normal of the face, towards the arm, unit-less (normalised)', -1.0, 1.0, lengths=(2,), dynamic=False),
    Param('barrier.friction', 'float', '1', 'Coulomb friction coefficient tip/barrier, 1', 0.0, 10.0, dynamic=False),
    Param('barrier.half_length_m', 'float', 'm', 'half length of the face, m', 0.0, 100.0, lo_open=True, dynamic=False),
    Param('barrier.depth_m', 'float', 'm', 'depth of the solid behind the face, m', 0.0, 100.0, lo_open=True, dynamic=False),
    Param('barrier.mount_stiffness_npm', 'float', 'N/m', 'stiffness of the spring the barrier is mounted on, along its normal, N/m; 0 = rigid (static barrier, the default)', 0.0, 1000000.0, dynamic=False),
    Param('barrier.mount_damping_nspm', 'float', 'N s/m', 'damping of the barrier mount along its normal, N s/m (only with mount_stiffness_npm > 0)', 0.0, 100000.0, dynamic=False),
    Param('barrier.mount_mass_kg', 'float', 'kg', 'moving mass of the mounted barrier, kg (only with mount_stiffness_npm > 0, then > 0)', 0.0, 1000.0, dynamic=False),
    Param('adc.pot_bits', 'int', '1', 'potentiometer A/D bits', 2, 24, dynamic=False),
    Param('adc.pot_range_rad', 'float', 'rad', 'potentiometer A/D range, rad', 0.0, 100.0, lo_open=True, dynamic=False),
    Param('adc.joy_bits', 'int', '1', 'joystick A/D bits', 2, 24, dynamic=False),
    Param('adc.joy_full_scale_n', 'float', 'N', 'joystick A/D full scale (+-), N', 0.0, 10000.0, lo_open=True, dynamic=False),
    Param('adc.pot_noise_lsb', 'float', 'LSB', 'potentiometer noise std before quantisation, LSB (0 = off)', 0.0, 1000.0, dynamic=False),
    Param('adc.joy_noise_lsb', 'float', 'LSB', 'joystick noise std before quantisation, LSB (0 = off)', 0.0, 1000.0, dynamic=False),
    Param('adc.seed', 'int', '1', 'seed of the noise generator', 0, 9223372036854775807, dynamic=False),
    Param('dac.bits', 'int', '1', 'D/A bits', 2, 24, dynamic=False),
    Param('dac.full_scale_nm', 'float', 'N m', 'D/A full scale (+-) = motor peak torque, N m', 0.0, 10000.0, lo_open=True, dynamic=False),
    Param('timing.cycle_s', 'float', 's', 'controller cycle T, s', 1e-05, 10.0, dynamic=False),
    Param('timing.delay_s', 'float', 's', 'delay from sample to D/A output, s', 0.0, 100.0, dynamic=False),
    Param('physics.substeps', 'int', '1', 'physics steps per cycle (cycle_s must be a whole number of ns per step)', 1, 100000, dynamic=False),
    Param('physics.iterations', 'int', '1', 'pymunk solver iterations', 1, 10000, dynamic=False),
    Param('physics.collision_slop_m', 'float', 'm', 'pymunk collision slop (allowed overlap), m', 0.0, 0.01, dynamic=False),
    Param('physics.joint_error_bias', 'float', '1', "fraction of a pivot's position error left after 1 s (pymunk error_bias), 1", 0.0, 1.0, lo_open=True, dynamic=False),
    Param('initial.tip_m', 'float[]', 'm', 'initial tip position (elbow on the side q2 > q1), base frame, m', -10.0, 10.0, lengths=(2,), dynamic=False),
    Param('lockstep.resend_s', 'float', 's', 'wall time before /clock and the samples are published again, s', 0.0, 3600.0, lo_open=True, dynamic=False),
    Param('lockstep.timeout_s', 'float', 's', 'wall time before the command of a sample is given up, s', 0.0, 3600.0, lo_open=True, dynamic=False),
    Param('lockstep.start_wait_s', 'float', 's', 'wall time to wait for a /rig/torque_cmd publisher before stepping; also the longest warm-up, during which (until one answer came within timeout_s) no sample is given up, s', 0.0, 3600.0, dynamic=False),
    Param('start.timeout_s', 'float', 's', 'wall time to wait before the first sample for the named readers and recorders and, realtime, the /rig/torque_cmd publisher (matched, and its node reading /rig/joint_pots); then it starts anyway, with a warning naming what is missing, s', 0.0, 3600.0, dynamic=False),
    Param('start.wait_for_readers', 'str', '', "comma-separated node names that must subscribe before the first sample to /rig/joint_pots and /rig/run_start (realtime) or to /clock or /rig/joint_pots (lockstep), e.g. 'trajectory_virtual'; '' = none", dynamic=False),
    Param('start.wait_for_recorders', 'str', '', "comma-separated node names that must subscribe to every topic that has a publisher before the first sample, in both modes (e.g. 'hogan_recorder'); '' = none", dynamic=False),
    Param('mode', 'str', '', "'lockstep' (owns /clock, waits for each command) or 'realtime' (wall clock)", choices=MODES, dynamic=False),
    Param('watchdog_cycles', 'int', '1', 'missed commands in a row before the D/A goes to zero (0 = off)', 0, 1000000000, dynamic=False),
    Param('duration_s', 'float', 's', 'simulated run length, s (0 = forever)', 0.0, 1000000000.0, dynamic=False),
    Param('autostart', 'bool', '', 'start stepping at once (else on the ~/start service), bool', dynamic=False),
    Param('exit_when_done', 'bool', '', 'exit 0 after duration_s, bool', dynamic=False),
    Param('realtime_priority', 'int', '1', 'SCHED_FIFO priority asked for every thread of the process, the sampling loop and DDS (1-99; 0 = off, the normal scheduler); what the OS grants is logged and in the stats, the rig runs on without it, 1', 0, 99, dynamic=False),
    Param('markers', 'bool', '', 'publish /rig/markers (visualization_msgs/MarkerArray of the true mechanism, tip, barrier and measured force, frame base) with every sample, bool; no effect on the physics', dynamic=False),
))

# `rig_sim --help`'s examples (the arguments after the node's name; tests/test_help_examples.py starts the
# node with each)
HELP_EXAMPLES = (
    "--ros-args -p duration_s:=4.0 -p barrier.point_m:=[0.0,0.45]",
    "--ros-args -p mode:=realtime -p barrier.enabled:=false",
)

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
    mode: str  # text
    watchdog_cycles: int  # 1
    duration_s: float  # s
    autostart: bool  # true/false
    exit_when_done: bool  # true/false
    realtime_priority: int  # 1
    markers: bool  # true/false: /rig/markers with every sample

    def __post_init__(self) -> None:
        for name, cls in _SECTIONS.items():
            if not isinstance(getattr(self, name), cls):
                raise ValueError(f"{name} must be a {cls.__name__}")
        SPEC.check(self.to_dict())  # types, ranges, choices (the descriptors' own), however it was built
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
        b = self.barrier
        if b.mounted:
            if not b.mount_mass_kg > 0.0:
                raise ValueError(f"barrier.mount_mass_kg={b.mount_mass_kg} must be > 0 kg when the barrier is mounted "
                                 f"(barrier.mount_stiffness_npm={b.mount_stiffness_npm} N/m > 0)")
            # the mount's spring is integrated by pymunk (explicit in its length, once per physics step):
            # its natural frequency must stay well resolved by the step, as the joystick's is
            w_dt = math.sqrt(b.mount_stiffness_npm / b.mount_mass_kg) * self.step_ns * 1e-9
            if w_dt > MAX_MOUNT_OMEGA_DT:
                raise ValueError(
                    f"barrier mount: sqrt(mount_stiffness_npm / mount_mass_kg) x physics step = {w_dt:.3f} rad "
                    f"exceeds {MAX_MOUNT_OMEGA_DT} (k={b.mount_stiffness_npm} N/m, m={b.mount_mass_kg} kg, "
                    f"step {self.step_ns * 1e-9:g} s): raise the mass, lower the stiffness or add physics.substeps")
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
        """config/rig_sim.yaml (rig_bus.config: ament index, else sys.prefix/share, else the source tree)."""
        return rig_config.config_path(PACKAGE)

    @classmethod
    def default(cls) -> "RigConfig":
        """The defaults of config/rig_sim.yaml."""
        return cls.from_yaml(cls.default_yaml_path())

    @classmethod
    def from_yaml(cls, path: str | Path, base: "RigConfig | None" = None) -> "RigConfig":
        """Read a params file (`rig_sim: ros__parameters: {...}`, or `/**:`); missing keys from `base`
        (or from the default YAML when `path` is not itself the default)."""
        flat = rig_config.read_params_file(path, NODE_NAME)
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

