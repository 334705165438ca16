"""What produced a bag: the nodes' parameters it carries, and the target impedance over time.

A bag can say what produced it in two ways, and this module reads both:

- an orchestrated run's sections (`rig`, `trajectory`, `controller`, `scenario`, `variant`: the
  orchestrator's run configuration);
- a graph recorded by hand with ``hogan-record --all``: every node's parameters at its discovery
  (`node_parameters`, {node: {name: value}}) and every later change (`node_parameter_changes`).

A node's parameters are taken as one of the project's nodes only when it declares every parameter
of that node's spec (its own declaration says what it is, whatever its name); when several nodes
do, the one with the package's node name wins. A foreign controller's parameters (an orchestrated
run's `controller` section with `controller_node`, or any other node) are kept apart and never
parsed as impedance_controller's. Where the bag truly says nothing, the package defaults are used
and a note says so.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from trajectory_virtual.profiles import profile_from_params

from hogan_lab.analysis.ideal import Barrier
from hogan_lab.analysis.metrics import RigConstants
from hogan_lab.bags.format import NODE_PARAM_CHANGES_SECTION, NODE_PARAMS_SECTION
from hogan_lab.base.nodeparams import default_params

# config section of an orchestrated run -> the node package whose parameters it holds
SECTIONS = {"rig": "rig_sim", "trajectory": "trajectory_virtual", "controller": "impedance_controller"}
BUILTIN_LAW = "eq23"  # the law whose ideal the analysis compares with (Hogan's eq. 23)
IMPEDANCE_KEYS = ("M", "B", "K")  # the controller parameters the ideal depends on


def as_matrix(v: Any) -> np.ndarray:
    """A 2x2 matrix from a row-major list of 4 or a diagonal of 2 (the controller's parameter forms)."""
    a = np.asarray(v, dtype=float).ravel()
    return np.diag(a) if a.size == 2 else a.reshape(2, 2)


@dataclass(frozen=True)
class ImpedanceSegment:
    """The target impedance in force from t_start_s (s since the run's start t_0) on."""

    t_start_s: float
    M: np.ndarray  # (2, 2) kg
    B: np.ndarray  # (2, 2) N s/m
    K: np.ndarray  # (2, 2) N/m
    changed: dict[str, Any] = field(default_factory=dict)  # the change that opened it ({} for the first)


@dataclass
class ParamChange:
    """One recorded parameter change of a node (hogan-record --all's node_parameter_changes)."""

    node: str
    stamp_ns: int  # the change's own stamp, the node's clock (= the samples' clock: sim or wall time)
    changed: dict[str, Any]


@dataclass
class RunSetup:
    """What produced a bag, from its configuration (the packages' defaults where it is silent)."""

    config: dict[str, Any]  # the bag's configuration as recorded ({} if none)
    rig: dict[str, Any]  # rig_sim parameters (dotted names, SI)
    traj: dict[str, Any]  # trajectory_virtual parameters
    ctrl: dict[str, Any]  # impedance_controller parameters at the start (defaults where not known)
    from_bag: tuple[str, ...]  # which of "rig", "trajectory", "controller" the bag carried
    barrier: Barrier  # the rig's barrier, normal into the barrier (the ideal's convention)
    impedance: tuple[np.ndarray, np.ndarray, np.ndarray]  # M kg, B N s/m, K N/m at the start
    profile: Any  # x0(t) of the trajectory parameters
    force_feedback: bool | None  # None: the bag does not say (another controller, no config, or changed)
    impedance_from_bag: bool  # False: M, B, K are impedance_controller's defaults (assumed)
    rig_constants: RigConstants  # joystick LSB and full scale, reach, T: the bag's rig section, else defaults
    notes: list[str] = field(default_factory=list)
    sources: dict[str, str] = field(default_factory=dict)  # section -> where its parameters came from
    law: str | None = None  # the controller's law (None: unknown, e.g. a foreign controller)
    foreign_controller: dict[str, Any] | None = None  # {"node": name, "parameters": {...}}: kept apart
    controller_node: str | None = None  # the node whose changes move the ideal ("/impedance_controller")
    changes: list[ParamChange] = field(default_factory=list)  # the controller's recorded changes, in order

    @property
    def complete(self) -> bool:
        """The bag says what every node of the run was given (a foreign controller's own parameters count)."""
        return all(k in self.from_bag or (k == "controller" and self.foreign_controller is not None)
                   for k in SECTIONS)

    def impedance_schedule(self, t0_ns: int) -> list[ImpedanceSegment]:
        """The target impedance over the run: the starting M, B, K, then one segment per recorded
        change of any of them (at the change's stamp less t0_ns, ns on the samples' clock). A change
        stamped before the run's start applies from t = 0."""
        cur = {k: self.ctrl[k] for k in IMPEDANCE_KEYS}
        segs = [ImpedanceSegment(0.0, *self.impedance)]
        for ch in self.changes:
            moved = {k: v for k, v in ch.changed.items() if k in IMPEDANCE_KEYS}
            if not moved:
                continue
            cur.update(moved)
            t_s = max((ch.stamp_ns - t0_ns) * 1e-9, 0.0)
            seg = ImpedanceSegment(t_s, as_matrix(cur["M"]), as_matrix(cur["B"]), as_matrix(cur["K"]), moved)
            if t_s <= segs[-1].t_start_s:
                segs[-1] = ImpedanceSegment(segs[-1].t_start_s, seg.M, seg.B, seg.K,
                                            {**segs[-1].changed, **moved})
            else:
                segs.append(seg)
        return segs


def _short(name: str) -> str:
    return name.rstrip("/").rsplit("/", 1)[-1]


def identify_nodes(node_params: dict[str, dict[str, Any]]) -> tuple[dict[str, str], list[str]]:
    """{package: node name} for the nodes of `node_params` that are the project's nodes, by their
    declaration (every parameter of the package's spec), and the other nodes' names."""
    found: dict[str, str] = {}
    claimed: set[str] = set()
    for pkg in SECTIONS.values():
        names = set(default_params(pkg))
        cands = sorted(n for n, p in node_params.items() if isinstance(p, dict) and names <= set(p))
        if not cands:
            continue
        named = [n for n in cands if _short(n) == pkg]
        found[pkg] = named[0] if named else cands[0]
        claimed.add(found[pkg])
    others = sorted(n for n in node_params if n not in claimed)
    return found, others


def _changes_of(cfg: dict[str, Any], node: str | None) -> list[ParamChange]:
    out = []
    for ch in cfg.get(NODE_PARAM_CHANGES_SECTION) or []:
        if not isinstance(ch, dict) or ch.get("node") != node or not ch.get("changed"):
            continue
        stamp = ch.get("stamp_ns", ch.get("t_ns"))
        if stamp is None:
            continue
        out.append(ParamChange(str(node), int(stamp), dict(ch["changed"])))
    return out


def run_setup(bag: Any) -> RunSetup:
    """The configuration of an opened bag (see the module's docstring). Read by the analysis and by
    hogan-animate."""
    cfg = bag.config() or {}
    notes: list[str] = []
    variant = cfg.get("variant") or {}
    foreign_orchestrated = bool(variant.get("controller_node") or variant.get("controller_argv"))
    params: dict[str, dict[str, Any]] = {}
    sources: dict[str, str] = {}
    foreign: dict[str, Any] | None = None
    for section, pkg in SECTIONS.items():
        sec = cfg.get(section)
        if not (isinstance(sec, dict) and sec):
            continue
        if section == "controller" and foreign_orchestrated:
            foreign = {"node": variant.get("controller_node"), "parameters": sec}
            continue
        params[section] = dict(sec)
        sources[section] = f"the run configuration's {section!r} section"
    node_params = cfg.get(NODE_PARAMS_SECTION) or {}
    nodes, others = identify_nodes(node_params) if isinstance(node_params, dict) else ({}, [])
    for section, pkg in SECTIONS.items():
        if section in params or pkg not in nodes:
            continue
        if section == "controller" and foreign_orchestrated:
            continue
        spec_names = default_params(pkg)
        params[section] = {k: v for k, v in node_params[nodes[pkg]].items() if k in spec_names}
        sources[section] = f"node {nodes[pkg]}'s parameters at the start (node_parameters)"
    if others:
        kept = [n for n in others if not (foreign and _short(n) == _short(str(foreign.get("node"))))]
        if foreign is None and "controller" not in params and kept:
            foreign = {"node": kept[0], "parameters": node_params[kept[0]]}
        notes.append("parameters of other nodes in the bag, not read as the project's nodes': "
                     + ", ".join(others))
    if foreign is not None:
        notes.append(f"the controller is {foreign['node'] or 'another node'}: its own parameters are kept "
                     "apart and not read as impedance_controller's")

    found = tuple(k for k in SECTIONS if k in params)
    missing = [k for k in SECTIONS if k not in found]
    if len(missing) == len(SECTIONS):
        notes.append("the bag carries no run configuration: the nodes' default parameters were assumed")
    elif missing:
        notes.append("the bag's configuration has no " + ", ".join(missing)
                     + " parameters: those nodes' default parameters were assumed")
    for section in found:
        if sources[section].startswith("node "):  # hand-recorded: say which node was read
            notes.append(f"{SECTIONS[section]}: {sources[section]}")
    rig = params.get("rig") or default_params("rig_sim")
    traj = params.get("trajectory") or default_params("trajectory_virtual")
    ctrl = params.get("controller", {})
    law: str | None = None
    if "controller" in found:
        law = str(ctrl.get("law", default_params("impedance_controller")["law"]))
    controller_node = None
    if "controller" in found:
        controller_node = nodes.get("impedance_controller") if sources["controller"].startswith("node ") \
            else "/" + SECTIONS["controller"]
    changes = _changes_of(cfg, controller_node) if controller_node else []
    if "controller" in found and "force_feedback" in ctrl:
        ff: bool | None = bool(ctrl["force_feedback"])
        ff_changes = [c for c in changes if "force_feedback" in c.changed]
        if any(bool(c.changed["force_feedback"]) != ff for c in ff_changes):
            notes.append("force feedback was changed during the run: reported as unknown")
            ff = None
    else:
        ff = None
        notes.append("force feedback: unknown (the bag's configuration does not say what the controller did)")
    imp_from_bag = "controller" in found and all(k in ctrl for k in IMPEDANCE_KEYS)
    if not imp_from_bag:
        notes.append("the ideal uses impedance_controller's default target impedance M, B, K: "
                     "the bag does not say which impedance the controller aimed for")
    ctrl = {**default_params("impedance_controller"), **ctrl}
    for c in (cfg.get(NODE_PARAM_CHANGES_SECTION) or []):
        if isinstance(c, dict) and c.get("changed") and c.get("node") in {nodes.get("rig_sim"),
                                                                         nodes.get("trajectory_virtual")}:
            notes.append(f"{c['node']} changed {sorted(c['changed'])} during the run: the analysis uses "
                         "its parameters at the start")
    # The rig's barrier: a point of the line and its outward normal (towards the arm);
    # the ideal's normal points into the barrier.
    point = np.asarray(rig.get("barrier.point_m", [0.0, 0.40]), float)
    normal_out = np.asarray(rig.get("barrier.normal", [0.0, -1.0]), float)
    barrier = Barrier(point_m=tuple(point), normal=tuple(-normal_out))
    if "rig" in found:
        rig_k = RigConstants.from_rig_params(rig, defaults=default_params("rig_sim"), source="bag")
        if rig_k.source != "bag":
            notes.append(f"the metrics' rig numbers: {rig_k.source}")
    else:
        rig_k = RigConstants.from_rig_params(rig, source="package defaults (rig_sim): the bag has no rig section")
    impedance = (as_matrix(ctrl["M"]), as_matrix(ctrl["B"]), as_matrix(ctrl["K"]))
    return RunSetup(cfg, rig, traj, ctrl, found, barrier, impedance, profile_from_params(traj), ff, imp_from_bag,
                    rig_k, notes, sources, law, foreign, controller_node, changes)
