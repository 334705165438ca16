"""Analysis from a bag alone: the run's arrays, the ideal it is compared with, metrics, figures.

Everything needed comes out of the bag: the samples, and the configuration that produced
them (rig, trajectory and controller parameters), which the orchestrator's recorder stores
in it. A bag recorded by hand without that configuration is analysed with the nodes'
default parameters, and the report says so (force feedback is then reported as unknown,
null in metrics.json). A bag without /impedance_controller/state (another controller) is
analysed from the rig's own topics; metrics.json's "analysis_parts" lists what could be
done, how, and what not and why.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from impedance_controller import kinematics
from impedance_controller.arm_model import ArmModel
from rig_bus import topics
from rig_bus.stamp import parse_sample_label
from hogan_lab.bags.bagio import open_bag
from hogan_lab.bags.format import BagError
from hogan_lab.analysis.ideal import Barrier, IdealResult, ideal_for_schedule
from hogan_lab.analysis.metrics import RigConstants, RunData, compute_metrics, format_table
from hogan_lab.analysis.runconfig import BUILTIN_LAW, ImpedanceSegment, RunSetup, run_setup
from hogan_lab.base.nodeparams import default_params


@dataclass
class LoadedRun:
    """A bag turned into arrays on the controller's sample instants, plus what produced it."""

    run: RunData
    config: dict[str, Any]
    barrier: Barrier
    impedance: tuple[np.ndarray, np.ndarray, np.ndarray]  # M kg, B N s/m, K N/m
    profile: Any
    force_feedback: bool | None  # None: unknown (the bag does not say)
    duration_s: float
    config_from_bag: bool
    arrays: dict[str, dict[str, Any]] = field(default_factory=dict, repr=False)
    notes: list[str] = field(default_factory=list)
    parts: list[dict[str, Any]] = field(default_factory=list)  # what the analysis could do, how, or why not
    extra: dict[str, Any] = field(default_factory=dict)  # numbers beyond the metrics (answered samples, ...)
    rig_constants: RigConstants | None = None  # the rig numbers the metrics use (None: package defaults)
    t0_ns: int = 0  # the run's start, ns on the bag's stamp clock: run.t = (stamp - t0_ns) * 1e-9 s
    # the target impedance over the run (one segment unless the bag recorded a change of M, B or K)
    schedule: list[ImpedanceSegment] = field(default_factory=list)
    law: str | None = BUILTIN_LAW  # the controller's law; None: unknown (another controller)


def _unique_by_stamp(stamp_ns: np.ndarray) -> np.ndarray:
    """Indices of the first message of each stamp (lockstep resends repeat a stamp)."""
    _, idx = np.unique(stamp_ns, return_index=True)
    return np.sort(idx)


def _align(ref_ns: np.ndarray, stamp_ns: np.ndarray, values: np.ndarray, what: str) -> np.ndarray:
    """values at the reference stamps (exact match; lockstep stamps are the sample instants)."""
    idx = _unique_by_stamp(stamp_ns)
    lookup = {int(s): i for s, i in zip(stamp_ns[idx], idx)}
    missing = [int(s) for s in ref_ns if int(s) not in lookup]
    if missing:
        raise ValueError(f"{what}: no message for {len(missing)} of {len(ref_ns)} sample stamps "
                         f"(first at {missing[0] * 1e-9:.3f} s)")
    return values[[lookup[int(s)] for s in ref_ns]]


REQUIRED_TOPICS = (topics.JOINT_POTS, topics.JOYSTICK, topics.VIRTUAL_POSITION)
CONTROLLER_STATE = topics.CONTROLLER_STATE
TORQUE_TOPIC = topics.TORQUE_CMD


def _hold(ref_ns: np.ndarray, stamp_ns: np.ndarray, values: np.ndarray, what: str) -> np.ndarray:
    """values at the reference stamps: the newest message stamped at or before each (realtime
    stamps are wall times of their own). ValueError if a reference precedes every message."""
    order = np.argsort(stamp_ns, kind="stable")
    s, v = stamp_ns[order], values[order]
    i = np.searchsorted(s, ref_ns, side="right") - 1
    if np.any(i < 0):
        raise ValueError(f"{what}: no message at or before {int(ref_ns[i < 0][0]) * 1e-9:.3f} s")
    return v[i]


def _torque_commands(bag: Any) -> tuple[np.ndarray, np.ndarray | None]:
    """(N, 2) torques of /rig/torque_cmd and the sample stamp (ns) each names, None if any is unlabelled."""
    taus, stamps = [], []
    for _t, m in bag.messages(TORQUE_TOPIC):
        taus.append(list(m.data)[:2])
        label = m.layout.dim[0].label if m.layout.dim else ""
        stamps.append(parse_sample_label(label))  # the sample it answers (rig_bus.stamp), None if unlabelled
    tau = np.asarray(taus, dtype=float).reshape(-1, 2)
    if not stamps or any(s is None for s in stamps):
        return tau, None
    return tau, np.asarray(stamps, dtype=np.int64)


@dataclass
class Answers:
    """The torque commands of a bag paired with the rig's samples by the stamp each names."""

    lookup: dict[int, int]  # sample stamp (ns) -> index of the command that answers it (the last one naming it)
    unmatched: int  # commands naming no sample of the bag (the realtime watchdog's zero torque, node clock)
    repeated: int  # further commands naming a sample already answered (the last one is the rig's)


def pair_commands(named: np.ndarray, sample_ns: np.ndarray) -> Answers:
    """Commands (their named sample stamps, ns) on the samples (ns) by exact stamp.

    The realtime rig puts out the last command naming the sample it serves (its inbox keeps the
    newest) and drops one naming another stamp; a command naming no sample (the controller's
    watchdog zero torque, stamped with the node's clock) reaches no sample's D/A output: counted, ignored.
    """
    samples = {int(v) for v in sample_ns}
    lookup: dict[int, int] = {}
    unmatched = repeated = 0
    for i, s in enumerate(int(v) for v in named):
        if s not in samples:
            unmatched += 1
            continue
        repeated += s in lookup
        lookup[s] = i
    return Answers(lookup, unmatched, repeated)


def held_torque(ref_ns: np.ndarray, answers: Answers, tau_all: np.ndarray,
                watchdog_cycles: int) -> np.ndarray:
    """(N, 2) D/A torque (N m) at each sample ref_ns (ns, increasing), as the rig treats the commands.

    An answered sample puts its command out; an unanswered one (skipped, superseded, missed) holds
    the previous output, and after `watchdog_cycles` (0 = off) unanswered in a row the rig's watchdog
    puts out zero until the next command (rig_sim.rig, `_watchdog`). Zero before the first command
    (the D/A's initial output). The D/A's quantisation is not modelled: the commands are kept as sent.
    """
    out = np.zeros((ref_ns.size, 2))
    held = np.zeros(2)
    missed = 0
    for n, s in enumerate(int(v) for v in ref_ns):
        i = answers.lookup.get(s)
        if i is not None:
            held, missed = tau_all[i, :2], 0
        else:
            missed += 1
            if watchdog_cycles > 0 and missed >= watchdog_cycles:
                held = np.zeros(2)
        out[n] = held
    return out


SNAP_TOL_NS = 1000  # ns: a float64 stamp in s near 1.8e9 s resolves 2**-22 s ~ 0.24 us; samples are ms apart


def _snap_to_samples(stamp_s: np.ndarray, sample_ns: np.ndarray) -> np.ndarray:
    """Stamps given in float seconds (the controller state's column) -> the sample stamps (ns) they name.

    A realtime stamp (wall clock, ~1.8e9 s) does not survive float seconds to the ns, so each is
    taken as the sample stamp within SNAP_TOL_NS of it; one with none keeps its rounded value (and
    then fails the exact alignment with a clear error). Lockstep stamps round exactly and are kept.
    """
    approx = np.round(np.asarray(stamp_s, dtype=float) * 1e9).astype(np.int64)
    s = np.unique(sample_ns)
    if s.size == 0:
        return approx
    i = np.searchsorted(s, approx)
    lo, hi = s[np.clip(i - 1, 0, s.size - 1)], s[np.clip(i, 0, s.size - 1)]
    near = np.where(np.abs(approx - lo) <= np.abs(hi - approx), lo, hi)
    return np.where(np.abs(near - approx) <= SNAP_TOL_NS, near, approx)


def run_start(bag: Any, in_bag: Any, config: dict[str, Any], pots_ns: np.ndarray) -> tuple[int, str]:
    """The run's start t_0 (ns on the bag's stamp clock) and how it was found.

    Realtime stamps are wall-clock ns (t_k = t_0 + k T) and the rig publishes t_0 on the latched
    /rig/run_start; lockstep stamps are the simulated clock's, t_k = k T from 0; a bag with neither
    falls back to its first sample (pots_ns: the bag's sample stamps, ns). Also hogan-animate's.
    """
    if topics.RUN_START in in_bag:
        starts = sorted({int(m.sec) * 10**9 + int(m.nanosec) for _t, m in bag.messages(topics.RUN_START)})
        if len(starts) > 1:
            raise ValueError(f"{topics.RUN_START}: {len(starts)} different run starts in the bag "
                             f"({starts[0]} .. {starts[-1]} ns): more than one run?")
        if starts:
            return starts[0], f"t = 0 at the rig's {topics.RUN_START} (t_0 = {starts[0]} ns)"
    mode = (config.get("scenario") or {}).get("mode")
    if topics.CLOCK in in_bag or mode == "lockstep":
        return 0, f"t = 0 at the simulated clock's origin (lockstep: {topics.CLOCK} or the configuration's mode)"
    if pots_ns.size == 0:
        raise ValueError("no samples in the bag to start the run's time at")
    t0 = int(pots_ns.min())
    return t0, (f"t = 0 at the first {topics.JOINT_POTS} sample (t_0 = {t0} ns): "
                f"no {topics.RUN_START} in the bag")


def _part(parts: list[dict[str, Any]], name: str, done: bool, how: str) -> None:
    parts.append({"part": name, "done": bool(done), ("how" if done else "why_not"): how})


@dataclass
class _Instants:
    """The run's sample instants (ns on the bag's stamp clock) and the series on them, from one of the two
    paths (`_on_controller_states`, `_on_rig_samples`)."""

    ref_ns: np.ndarray
    q: np.ndarray  # (N, 2) joint angles, rad
    f_js: np.ndarray  # (N, 2) joystick force, N, in the joystick's frame
    x0: np.ndarray  # (N, 2) virtual position, m
    x_meas: np.ndarray  # (N, 2) end-point from the pots, m
    torque: np.ndarray | None  # (N, 2) motor torques, N m; None: unknown
    extra: dict[str, Any]


def _read_inputs(bag: Any, bag_path: str | Path, in_bag: Any) -> dict[str, dict[str, Any]]:
    """The arrays of the pots, the joystick and x0 (ValueError if the bag lacks one); every topic read later
    is loaded in the same pass over the file."""
    for t in REQUIRED_TOPICS:
        if t not in in_bag:
            raise ValueError(f"{bag_path}: topic {t} is not in the bag; cannot analyse the run")
    # every topic read below, in one pass over the file (bagio.Bag.preload)
    bag.preload([topics.JOINT_POTS, topics.JOYSTICK, topics.VIRTUAL_POSITION, TORQUE_TOPIC, CONTROLLER_STATE,
                 topics.TRUTH_TIP, topics.TRUTH_CONTACT_FORCE])
    return {"pots": bag.to_arrays(topics.JOINT_POTS), "joystick": bag.to_arrays(topics.JOYSTICK),
            "x0": bag.to_arrays(topics.VIRTUAL_POSITION)}


def _on_controller_states(bag: Any, bag_path: str | Path, in_bag: Any, arrays: dict[str, dict[str, Any]],
                          ctrl: dict[str, Any], notes: list[str], parts: list[dict[str, Any]]) -> _Instants:
    """With /impedance_controller/state: the instants are the samples the controller answered (adds the
    torque and state arrays to `arrays`)."""
    pots, joy, x0m = arrays["pots"], arrays["joystick"], arrays["x0"]
    if TORQUE_TOPIC not in in_bag:
        raise ValueError(f"{bag_path}: topic {TORQUE_TOPIC} is not in the bag; cannot analyse the run")
    tau = bag.to_arrays(TORQUE_TOPIC)
    state = bag.to_arrays(CONTROLLER_STATE)
    arrays.update(torque=tau, state=state)
    cols = state["columns"]
    if "stamp" not in cols:
        raise ValueError(f"{bag_path}: {CONTROLLER_STATE} has no 'stamp' column (labels {state['labels']})")
    # Pair by stamp, not by count: in realtime a given-up sample has a state (skipped = 1) and no
    # torque, and the controller's watchdog sends zero torque and a state (stale = 1) stamped with
    # its node clock, no sample's. The run's samples are the rig's (the pots' stamps).
    sample_ns = np.unique(pots["stamp_ns"])
    st_ns = _snap_to_samples(cols["stamp"], sample_ns)
    on_sample = np.isin(st_ns, sample_ns)
    last_state = {int(s_): i for i, s_ in enumerate(st_ns) if on_sample[i]}  # a stale answer refilled: the last
    _tau_named, named = _torque_commands(bag)
    if named is None:
        # Unlabelled commands (a controller without sample labels): the k-th answers the k-th state's sample.
        if tau["data"].shape[0] != state["data"].shape[0]:
            raise ValueError(
                f"{bag_path}: {tau['data'].shape[0]} torque commands but {state['data'].shape[0]} controller "
                "states, and the commands name no sample (no 'sample_stamp_ns=' label): they cannot be paired")
        keep = [i for i in _unique_by_stamp(st_ns) if on_sample[i]]
        answers = Answers({int(st_ns[i]): int(i) for i in keep}, 0, 0)
        how_tau = f"{TORQUE_TOPIC} without sample labels: the k-th command with the k-th controller state"
    else:
        answers = pair_commands(named, sample_ns)
        how_tau = f"{TORQUE_TOPIC}, each command on the sample its label names"
    skipped_col = cols.get("skipped")
    every = sample_ns
    answered_ns = np.array([s_ for s_ in every if int(s_) in answers.lookup], dtype=np.int64)
    skipped_ns = [int(s_) for s_ in every if int(s_) not in answers.lookup and int(s_) in last_state
                  and skipped_col is not None and skipped_col[last_state[int(s_)]] > 0.5]
    # The metrics run on the answered samples: a skipped sample's inputs were incomplete (the law did
    # not run) and over it the rig's D/A held the previous torque, so the answered torques are the output.
    inputs = [pots, joy, x0m] + [bag.to_arrays(t) for t in (topics.TRUTH_TIP, topics.TRUTH_CONTACT_FORCE)
                                 if t in in_bag]
    have = np.ones(answered_ns.size, dtype=bool)
    for arr in inputs:
        have &= np.isin(answered_ns, arr["stamp_ns"])
    no_state = ~np.isin(answered_ns, st_ns)
    ref_ns = answered_ns[have & ~no_state]
    keep = np.array([last_state[int(s_)] for s_ in ref_ns], dtype=np.int64)
    torque = tau["data"][[answers.lookup[int(s_)] for s_ in ref_ns], :2]
    extra = {"samples_total": int(every.size), "samples_answered": int(answered_ns.size),
             "samples_skipped": len(skipped_ns),
             "samples_unanswered": int(every.size - answered_ns.size - len(skipped_ns)),
             "commands_unmatched": answers.unmatched, "commands_repeated": answers.repeated,
             "states_unmatched": int((~on_sample).sum())}
    if (~have).any() or no_state.any():
        extra["samples_answered_incomplete_in_bag"] = int((~have | no_state).sum())
        notes.append(f"{int((~have | no_state).sum())} answered samples lack an input or state message in the "
                     "bag (the recorder lost it?): left out of the sample instants")
    if answers.unmatched:
        notes.append(f"{answers.unmatched} torque commands name no sample of the bag (the controller's "
                     "realtime watchdog zero torque, node clock): ignored, as the rig drops them")
    if (~on_sample).any():
        notes.append(f"{int((~on_sample).sum())} controller states name no sample of the bag (the realtime "
                     "watchdog's, node clock; or a sample whose pots the recorder lost): ignored")
    q = _align(ref_ns, pots["stamp_ns"], pots["position"][:, :2], topics.JOINT_POTS)
    f_js = _align(ref_ns, joy["stamp_ns"], joy["force"], topics.JOYSTICK)
    x0 = _align(ref_ns, x0m["stamp_ns"], x0m["xy"], topics.VIRTUAL_POSITION)
    model = ArmModel.from_dict({k.split(".", 1)[1]: v for k, v in ctrl.items() if k.startswith("model.")})
    x_meas = np.array([model.tip_position(qi) for qi in q])
    _part(parts, "sample instants", True,
          f"the answered samples: {extra['samples_answered']} of {extra['samples_total']} answered, "
          f"{extra['samples_skipped']} skipped ({CONTROLLER_STATE} skipped = 1), "
          f"{extra['samples_unanswered']} unanswered; over the others the rig's D/A held the previous torque")
    _part(parts, "motor torques", True, how_tau + (f"; {answers.unmatched} commands naming no sample ignored"
                                                   if answers.unmatched else ""))
    _part(parts, "end-point path x", True, "L(q) of the pots with the controller's arm model")
    for col, key in (("singular", "controller_singular_cycles"), ("stale", "controller_stale_cycles")):
        if col in cols:
            extra[key] = int(np.count_nonzero(cols[col][keep] > 0.5))
    _part(parts, "controller's own view", True,
          f"{CONTROLLER_STATE}: singular and stale cycles")
    return _Instants(ref_ns, q, f_js, x0, x_meas, torque, extra)


def _on_rig_samples(bag: Any, in_bag: Any, arrays: dict[str, dict[str, Any]], rig: dict[str, Any],
                    notes: list[str], parts: list[dict[str, Any]]) -> _Instants:
    """Without /impedance_controller/state (another controller): the instants are the rig's samples, an
    unanswered one with the torque the rig's D/A held (adds the torque array to `arrays` if recorded)."""
    pots, joy, x0m = arrays["pots"], arrays["joystick"], arrays["x0"]
    extra: dict[str, Any] = {}
    _part(parts, "controller's own view", False,
          f"no {CONTROLLER_STATE} in the bag (a controller other than impedance_controller?): its end-point, "
          "force, M_actual, gain G, compute time and singular/stale flags are unknown")
    notes.append(f"no {CONTROLLER_STATE}: analysed from the rig's own topics")
    # Every sample the rig took is an instant of the run (resends repeat a stamp).
    ref_ns = pots["stamp_ns"][_unique_by_stamp(pots["stamp_ns"])]
    _part(parts, "sample instants", True, "the rig's samples (/rig/joint_pots stamps)")
    q = pots["position"][_unique_by_stamp(pots["stamp_ns"]), :2]
    f_js = _align(ref_ns, joy["stamp_ns"], joy["force"], topics.JOYSTICK)
    try:
        x0 = _align(ref_ns, x0m["stamp_ns"], x0m["xy"], topics.VIRTUAL_POSITION)
    except ValueError:  # realtime: x0 has stamps of its own; take the newest at each sample
        x0 = _hold(ref_ns, x0m["stamp_ns"], x0m["xy"], topics.VIRTUAL_POSITION)
        notes.append("x0 stamps differ from the samples' (realtime?): x0 is the newest at or before each sample")
    torque = _held_torques(bag, in_bag, ref_ns, arrays, rig, extra, parts)
    # The rig's geometry is the truth; a foreign controller's model is unknown.
    l1, l2 = float(rig["arm.l1_m"]), float(rig["arm.l2_m"])
    x_meas = kinematics.rows(l1, l2, q)["x"]
    _part(parts, "end-point path x", True, "L(q) of the pots with the rig's link lengths")
    return _Instants(ref_ns, q, f_js, x0, x_meas, torque, extra)


def _held_torques(bag: Any, in_bag: Any, ref_ns: np.ndarray, arrays: dict[str, dict[str, Any]],
                  rig: dict[str, Any], extra: dict[str, Any], parts: list[dict[str, Any]]) -> np.ndarray | None:
    """The D/A torque at each of the rig's samples from the commands' labels (None: not in the bag, or the
    commands cannot be paired with the samples); the answered counts go to `extra`."""
    if TORQUE_TOPIC not in in_bag:
        _part(parts, "motor torques", False, f"no {TORQUE_TOPIC} in the bag")
        return None
    tau_all, named = _torque_commands(bag)
    arrays["torque"] = {"data": tau_all, "sample_stamp_ns": named}
    if named is not None:
        answers = pair_commands(named, ref_ns)
        answered = np.array([int(s) in answers.lookup for s in ref_ns])
        extra["samples_answered"] = int(answered.sum())
        extra["samples_total"] = int(ref_ns.size)
        extra["samples_unanswered"] = int((~answered).sum())
        extra["commands_unmatched"] = answers.unmatched
        extra["commands_repeated"] = answers.repeated
        wd = int(rig.get("watchdog_cycles", default_params("rig_sim")["watchdog_cycles"]))
        torque = held_torque(ref_ns, answers, tau_all, wd)
        how = f"{TORQUE_TOPIC}, each command on the sample it names"
        if not answered.all():
            how += (f"; {int((~answered).sum())} of {ref_ns.size} samples unanswered: the D/A's "
                    f"previous torque held (zero after {wd} in a row, the rig's watchdog)")
        if answers.unmatched:
            how += f"; {answers.unmatched} commands naming no sample ignored"
        _part(parts, "motor torques", True, how)
        return torque
    if tau_all.shape[0] == ref_ns.size:
        _part(parts, "motor torques", True,
              f"{TORQUE_TOPIC} without sample stamps: the k-th command taken as the answer to sample k")
        return tau_all
    _part(parts, "motor torques", False,
          f"{tau_all.shape[0]} commands name no sample and do not pair with the {ref_ns.size} samples")
    return None


def _truth(bag: Any, in_bag: Any, ref_ns: np.ndarray, arrays: dict[str, dict[str, Any]],
           parts: list[dict[str, Any]]) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The simulator's true tip path and contact force on the instants (None where not recorded)."""
    tip_true = contact = None
    if topics.TRUTH_TIP in in_bag:
        tr = bag.to_arrays(topics.TRUTH_TIP)
        tip_true = _align(ref_ns, tr["stamp_ns"], tr["xy"], topics.TRUTH_TIP)
        arrays["truth_tip"] = tr
    if topics.TRUTH_CONTACT_FORCE in in_bag:
        cf = bag.to_arrays(topics.TRUTH_CONTACT_FORCE)
        contact = _align(ref_ns, cf["stamp_ns"], cf["force"], topics.TRUTH_CONTACT_FORCE)
        arrays["truth_contact"] = cf
    _part(parts, "true tip path", tip_true is not None, topics.TRUTH_TIP if tip_true is not None
          else "no /rig/truth/tip in the bag")
    _part(parts, "metrics on the true contact force", contact is not None, topics.TRUTH_CONTACT_FORCE
          if contact is not None else "no /rig/truth/contact_force in the bag")
    return tip_true, contact


def _setup_parts(setup: RunSetup, schedule: list[ImpedanceSegment], notes: list[str],
                 parts: list[dict[str, Any]]) -> None:
    """Where the ideal's impedance, the law and force feedback come from, into `parts` and `notes`."""
    imp_src = ("the bag's controller configuration" if setup.impedance_from_bag
               else "impedance_controller's defaults (assumed)")
    if len(schedule) > 1:
        imp_src += "; it switches at the recorded changes, t = " + ", ".join(
            f"{s_.t_start_s:.3f} s ({_describe(s_.changed)})" for s_ in schedule[1:])
    _part(parts, "contact, force and tracking metrics against the ideal", True,
          f"pots, joystick and x0; the ideal's M, B, K from {imp_src}")
    if setup.law != BUILTIN_LAW:
        notes.append(STABLE_FOR_OTHER_LAWS.format(
            law=f"law {setup.law!r}" if setup.law else "the controller (the bag does not say which law ran)"))
    _part(parts, "force feedback", setup.force_feedback is not None,
          "from the bag's controller configuration" if setup.force_feedback is not None
          else "the bag's configuration does not say: reported as unknown")


def _time_base(bag_path: str | Path, ref_ns: np.ndarray, t0_ns: int, t0_how: str,
               parts: list[dict[str, Any]]) -> np.ndarray:
    """The run's time t = stamp - t_0 (s) of the instants, the difference taken in integer ns so that a
    wall-clock epoch costs no precision; ValueError without instants or with one before t_0."""
    if ref_ns.size == 0:
        raise ValueError(f"{bag_path}: no sample instants in the bag")
    if int(ref_ns.min()) < t0_ns:
        raise ValueError(f"{bag_path}: a sample stamped {int(ref_ns.min())} ns precedes the run's start "
                         f"t_0 = {t0_ns} ns ({t0_how})")
    _part(parts, "time base", True, t0_how)
    return (ref_ns - np.int64(t0_ns)) * 1e-9


def load_run(bag_path: str | Path) -> LoadedRun:
    """Read a bag of the test task into a RunData on the run's sample instants.

    With /impedance_controller/state the instants are the samples the controller answered: each
    command on the sample its label names, each state on the sample of its stamp; samples given up
    (state skipped = 1) or not answered at all are counted (`extra`: samples_answered, _skipped,
    _unanswered) and left out, and commands naming no sample (the realtime watchdog's) are counted
    and ignored. Without it (another controller) the instants are the rig's samples (/rig/joint_pots),
    an unanswered one with the torque the rig's D/A held (`held_torque`); what could not be done is
    listed in `notes` and in the `parts` of the analysis.
    """
    bag = open_bag(bag_path)
    setup = run_setup(bag)
    notes = list(setup.notes)
    parts: list[dict[str, Any]] = []
    in_bag = bag.topics()  # not `topics`: that is rig_bus.topics
    arrays = _read_inputs(bag, bag_path, in_bag)
    if CONTROLLER_STATE in in_bag:
        on = _on_controller_states(bag, bag_path, in_bag, arrays, setup.ctrl, notes, parts)
    else:
        on = _on_rig_samples(bag, in_bag, arrays, setup.rig, notes, parts)
    force = kinematics.to_base_rows(on.q[:, 1], on.f_js)  # F = R(q2) f, as the controller does
    tip_true, contact = _truth(bag, in_bag, on.ref_ns, arrays, parts)
    t0_ns, t0_how = run_start(bag, in_bag, setup.config, arrays["pots"]["stamp_ns"])
    schedule = setup.impedance_schedule(t0_ns)
    _setup_parts(setup, schedule, notes, parts)
    # every series is aligned to the instants on.ref_ns: one time base for all
    t = _time_base(bag_path, on.ref_ns, t0_ns, t0_how, parts)
    label = (setup.config.get("variant") or {}).get("name") or Path(bag_path).name
    run = RunData(t=t, x=on.x_meas, force=force, x0=on.x0, torque=on.torque, contact_force=contact,
                  tip_true=tip_true, label=label)
    duration = float((setup.config.get("scenario") or {}).get("duration_s", t[-1]))
    return LoadedRun(run, setup.config, setup.barrier, setup.impedance, setup.profile, setup.force_feedback,
                     duration, setup.complete, arrays, notes, parts, on.extra,
                     rig_constants=setup.rig_constants, t0_ns=t0_ns, schedule=schedule, law=setup.law)


# What `stable` says about a bag whose controller does not aim at eq. 23's target impedance.
STABLE_FOR_OTHER_LAWS = (
    "{law} may not aim at eq. 23's target impedance: the ideal, the force and tracking errors and the "
    "criterion final_free_rms_error_m of `stable` compare it with eq. 23's ideal at the bag's M, B, K; the "
    "other criteria of `stable` (within reach, not through the barrier, not saturated, no growing contact "
    "oscillation) hold for any law")


def _describe(changed: dict[str, Any]) -> str:
    return ", ".join(f"{k} = {np.asarray(v, float).ravel().tolist()}" for k, v in sorted(changed.items()))


def ideal_for(loaded: LoadedRun, fine_dt_s: float = 0.001) -> tuple[IdealResult, IdealResult]:
    """The ideal of this run's task: on the run's sample instants, and on a fine grid for plots."""
    sched = [(s.t_start_s, s.M, s.B, s.K) for s in loaded.schedule] or [(0.0, *loaded.impedance)]
    t_end = max(loaded.duration_s, float(loaded.run.t[-1]))
    sched = [e for e in sched if e[0] < t_end] or sched[:1]
    on_samples = ideal_for_schedule(sched, loaded.profile, loaded.barrier, t_end, loaded.run.t)
    fine = ideal_for_schedule(sched, loaded.profile, loaded.barrier, t_end,
                              np.arange(0.0, t_end + 1e-12, fine_dt_s))
    return on_samples, fine


def analyze_bag(bag_path: str | Path, out_dir: str | Path, title: str | None = None) -> dict[str, Any]:
    """Metrics (JSON) and the figure of one bag, written into out_dir; returns the metrics."""
    return analyze_loaded(load_run(bag_path), bag_path, out_dir, title)[0]


def analyze_loaded(loaded: LoadedRun, bag_path: str | Path, out_dir: str | Path, title: str | None = None,
                   ) -> tuple[dict[str, Any], IdealResult]:
    """analyze_bag on a run already loaded; also returns the ideal on the fine grid (the main job
    draws fig. 2 and the side-by-side figure from it: computed once)."""
    from hogan_lab.analysis.figures import figure_for_run  # local import: figures loads matplotlib, to draw only

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ideal_s, ideal_f = ideal_for(loaded)
    m = compute_metrics(loaded.run, ideal_s, loaded.barrier, loaded.rig_constants)
    m["force_feedback"] = loaded.force_feedback
    m["law"] = loaded.law
    if len(loaded.schedule) > 1:
        m["impedance_changes"] = [{"t_s": seg.t_start_s, "changed": seg.changed} for seg in loaded.schedule[1:]]
    m["bag"] = str(bag_path)
    m["config_from_bag"] = loaded.config_from_bag
    m.update(loaded.extra)
    m["analysis_parts"] = loaded.parts
    if loaded.notes:
        m["notes"] = loaded.notes
    if loaded.run.contact_force is not None:
        mt = compute_metrics(loaded.run, ideal_s, loaded.barrier, loaded.rig_constants, force_source="contact")
        m["truth"] = {k: v for k, v in mt.items() if isinstance(v, (int, float, bool)) or v is None}
    (out / "metrics.json").write_text(json.dumps(m, indent=2, allow_nan=False))
    fig = figure_for_run(loaded.run, ideal_f, title or loaded.run.label, out / "figure.png")
    m["figure"] = str(fig)
    return m, ideal_f


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="hogan-analyze",
        description="Re-analyse recorded bags of the test task (metrics and figures from the bag alone).")
    ap.add_argument("bags", nargs="+", help="rosbag2 folders (or .mcap files)")
    ap.add_argument("-o", "--out", default=None, help="output folder (default: <bag>/analysis)")
    args = ap.parse_args(argv)
    results = {}
    for b in args.bags:
        out = Path(args.out) / Path(b).name if args.out else Path(b) / "analysis"
        try:
            open_bag(b)  # refuse what is not a finished bag before writing anything
            results[Path(b).name] = analyze_bag(b, out)
        except (BagError, ValueError, KeyError, FileNotFoundError) as e:
            print(f"hogan-analyze: {b}: {e}", file=sys.stderr)
            return 1
        m = results[Path(b).name]
        print(f"{b}: metrics {out / 'metrics.json'}, figure {m['figure']}")
        if not all(p["done"] for p in m["analysis_parts"]) or m.get("notes"):
            for p in m["analysis_parts"]:
                print(f"  {'done' if p['done'] else 'NOT done'}: {p['part']}: {p.get('how') or p.get('why_not')}")
            for n in m.get("notes", []):
                print(f"  note: {n}")
    print(format_table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
