"""Analysis from a bag alone: the run's arrays, the ideal it is compared with, metrics, figures.

Everything needed comes out of the bag: the samples, and the configuration that produced
them (rig, trajectory and controller parameters), which the orchestrator's recorder stores
in it. A bag recorded by hand without that configuration is analysed with the nodes'
default parameters, and the report says so.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .bagio import open_bag
from .recorder import BagError
from .ideal import Barrier, IdealResult, ideal_for_task
from .metrics import RunData, compute_metrics, format_table
from .pkgconfig import default_params

CYCLE_TOL_S = 1e-6  # stamps of one sample instant agree to the nanosecond; 1 us is generous


@dataclass
class LoadedRun:
    """A bag turned into arrays on the controller's sample instants, plus what produced it."""

    run: RunData
    config: dict[str, Any]
    barrier: Barrier
    impedance: tuple[np.ndarray, np.ndarray, np.ndarray]  # M kg, B N s/m, K N/m
    profile: Any
    force_feedback: bool
    duration_s: float
    config_from_bag: bool
    arrays: dict[str, dict[str, Any]] = field(default_factory=dict, repr=False)
    notes: list[str] = field(default_factory=list)


def _mat(v: Any) -> np.ndarray:
    a = np.asarray(v, dtype=float).ravel()
    return np.diag(a) if a.size == 2 else a.reshape(2, 2)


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
        raise ValueError(f"{what}: no message for {len(missing)} of {len(ref_ns)} sample stamps (first at {missing[0] * 1e-9:.3f} s)")
    return values[[lookup[int(s)] for s in ref_ns]]


def rot(theta: np.ndarray) -> np.ndarray:
    """(N, 2, 2) rotations by theta: link 2's frame to the base frame."""
    c, s = np.cos(theta), np.sin(theta)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def load_run(bag_path: str | Path) -> LoadedRun:
    """Read a bag of the test task into a RunData on the controller's cycles."""
    from impedance_controller.arm_model import ArmModel
    from trajectory_virtual.profiles import profile_from_params

    bag = open_bag(bag_path)
    notes: list[str] = []
    cfg = bag.config() or {}
    from_bag = all(k in cfg for k in ("rig", "trajectory", "controller"))
    if not from_bag:
        notes.append("the bag carries no run configuration: the nodes' default parameters were assumed")
    rig = cfg.get("rig") or default_params("rig_sim")
    traj = cfg.get("trajectory") or default_params("trajectory_virtual")
    ctrl = cfg.get("controller") or default_params("impedance_controller")

    topics = bag.topics()
    for t in ("/rig/joint_pots", "/rig/joystick", "/virtual_position", "/rig/torque_cmd", "/impedance_controller/state"):
        if t not in topics:
            raise ValueError(f"{bag_path}: topic {t} is not in the bag; cannot analyse the run")
    pots = bag.to_arrays("/rig/joint_pots")
    joy = bag.to_arrays("/rig/joystick")
    x0m = bag.to_arrays("/virtual_position")
    tau = bag.to_arrays("/rig/torque_cmd")
    state = bag.to_arrays("/impedance_controller/state")
    cols = state["columns"]
    if "stamp" not in cols:
        raise ValueError(f"{bag_path}: /impedance_controller/state has no 'stamp' column (labels {state['labels']})")
    if tau["data"].shape[0] != state["data"].shape[0]:
        raise ValueError(
            f"{bag_path}: {tau['data'].shape[0]} torque commands but {state['data'].shape[0]} controller states; "
            "the k-th command answers the k-th state's sample, so they must pair up"
        )
    # The controller's cycles define the run's instants; its k-th command answers sample stamp[k].
    ref_ns = np.round(cols["stamp"] * 1e9).astype(np.int64)
    keep = _unique_by_stamp(ref_ns)
    ref_ns = ref_ns[keep]
    torque = tau["data"][keep, :2]
    q = _align(ref_ns, pots["stamp_ns"], pots["position"][:, :2], "/rig/joint_pots")
    f_js = _align(ref_ns, joy["stamp_ns"], joy["force"], "/rig/joystick")
    x0 = _align(ref_ns, x0m["stamp_ns"], x0m["xy"], "/virtual_position")
    force = np.einsum("nij,nj->ni", rot(q[:, 1]), f_js)  # F = R(q2) f, as the controller does

    model = ArmModel.from_dict({k.split(".", 1)[1]: v for k, v in ctrl.items() if k.startswith("model.")})
    x_meas = np.array([model.tip_position(qi) for qi in q])
    arrays = {"pots": pots, "joystick": joy, "x0": x0m, "torque": tau, "state": state}
    tip_true = contact = None
    if "/rig/truth/tip" in topics:
        tr = bag.to_arrays("/rig/truth/tip")
        tip_true = _align(ref_ns, tr["stamp_ns"], tr["xy"], "/rig/truth/tip")
        arrays["truth_tip"] = tr
    if "/rig/truth/contact_force" in topics:
        cf = bag.to_arrays("/rig/truth/contact_force")
        contact = _align(ref_ns, cf["stamp_ns"], cf["force"], "/rig/truth/contact_force")
        arrays["truth_contact"] = cf
    ff = bool(ctrl.get("force_feedback", True))
    t = (ref_ns - ref_ns[0]) * 1e-9 + ref_ns[0] * 1e-9
    label = (cfg.get("variant") or {}).get("name") or Path(bag_path).name
    run = RunData(t=t, x=x_meas, force=force, x0=x0, torque=torque, contact_force=contact, tip_true=tip_true, label=label)
    # The rig's barrier: a point of the line and its outward normal (towards the arm);
    # the ideal's normal points into the barrier.
    point = np.asarray(rig.get("barrier.point_m", [0.0, 0.40]), float)
    normal_out = np.asarray(rig.get("barrier.normal", [0.0, -1.0]), float)
    barrier = Barrier(point_m=tuple(point), normal=tuple(-normal_out))
    duration = float((cfg.get("scenario") or {}).get("duration_s", t[-1]))
    return LoadedRun(run, cfg, barrier, (_mat(ctrl["M"]), _mat(ctrl["B"]), _mat(ctrl["K"])),
                     profile_from_params(traj), ff, duration, from_bag, arrays, notes)


def ideal_for(loaded: LoadedRun, fine_dt_s: float = 0.001) -> tuple[IdealResult, IdealResult]:
    """The ideal of this run's task: on the run's sample instants, and on a fine grid for plots."""
    M, B, K = loaded.impedance
    t_end = max(loaded.duration_s, float(loaded.run.t[-1]))
    on_samples = ideal_for_task(M, B, K, loaded.profile, loaded.barrier, t_end, loaded.run.t)
    fine = ideal_for_task(M, B, K, loaded.profile, loaded.barrier, t_end, np.arange(0.0, t_end + 1e-12, fine_dt_s))
    return on_samples, fine


def analyze_bag(bag_path: str | Path, out_dir: str | Path, title: str | None = None) -> dict[str, Any]:
    """Metrics (JSON) and the figure of one bag, written into out_dir; returns the metrics."""
    from .figures import figure_for_run

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    loaded = load_run(bag_path)
    ideal_s, ideal_f = ideal_for(loaded)
    m = compute_metrics(loaded.run, ideal_s, loaded.barrier)
    m["force_feedback"] = loaded.force_feedback
    m["bag"] = str(bag_path)
    m["config_from_bag"] = loaded.config_from_bag
    if loaded.notes:
        m["notes"] = loaded.notes
    if loaded.run.contact_force is not None:
        mt = compute_metrics(loaded.run, ideal_s, loaded.barrier, force_source="contact")
        m["truth"] = {k: v for k, v in mt.items() if isinstance(v, (int, float, bool)) or v is None}
    (out / "metrics.json").write_text(json.dumps(m, indent=2, allow_nan=False))
    fig = figure_for_run(loaded.run, ideal_f, title or loaded.run.label, out / "figure.png")
    m["figure"] = str(fig)
    return m


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hogan-analyze", description="Re-analyse recorded bags of the test task (metrics and figures from the bag alone).")
    ap.add_argument("bags", nargs="+", help="rosbag2 folders (or .mcap files)")
    ap.add_argument("--out", default=None, help="output folder (default: <bag>/analysis)")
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
        print(f"{b}: metrics {out / 'metrics.json'}, figure {results[Path(b).name]['figure']}")
    print(format_table(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
