"""The main job end to end: the paper's test task with and without force feedback, on the real graph.

One full 5 s run of the default scenario (both variants) is shared by every test of this module
(module-scoped fixture, ~35 s); the CLI is checked once with a shorter task. The paper's claims are
measured against bounds DERIVED here from the ideal model, the rig's configuration as the bag
records it (A/D resolutions, joystick stiffness and damping, timing) and the target impedance;
none is fitted to a run. A claim the simulation does not show is reported with pytest.xfail and
the measured numbers, not tuned away.
"""
from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hogan_lab.analysis import metrics as mt
from hogan_lab.analysis.analyze import LoadedRun, ideal_for, load_run
from hogan_lab.bags.bagio import open_bag
from hogan_lab.running.orchestrator import RECORDED_TOPICS

from helpers import VENV_BIN, final_stats  # noqa: E402
from rig_bus.stamp import to_ns

STATS_TOPICS = ("/rig_sim/stats", "/impedance_controller/stats", "/trajectory_virtual/stats")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
FF, NOFF = "with_force_feedback", "without_force_feedback"


# ------------------------------------------------------------------------------------------ fixtures


@pytest.fixture(scope="module")
def paper(tmp_path_factory) -> dict[str, Any]:
    """The main job, full length (5 s simulated per variant), run once for the whole module."""
    from hogan_lab.mainjob import run_paper

    root = tmp_path_factory.mktemp("paper")
    summary = run_paper(None, root / "results", root / "bags", progress=False)
    summary["loaded"] = {name: load_run(r["bag"]) for name, r in summary["runs"].items()}
    summary["metrics_all"] = json.loads(Path(summary["metrics"]).read_text())
    return summary


def _read_with_rosbags(bag: str | Path) -> dict[str, list[tuple[int, Any]]]:
    """Every message of a bag as a third party reads it: rosbags' AnyReader, (log time ns, message)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out: dict[str, list[tuple[int, Any]]] = {}
    with AnyReader([Path(bag)], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        meta_counts = {c.topic: c.msgcount for c in reader.connections}
        for conn, t_ns, raw in reader.messages():
            out.setdefault(conn.topic, []).append((t_ns, reader.deserialize(raw, conn.msgtype)))
    for topic, n in meta_counts.items():  # metadata.yaml's counts agree with the messages themselves
        assert len(out.get(topic, [])) == n, \
            f"{bag}: metadata.yaml says {n} messages on {topic}, read {len(out.get(topic, []))}"
    return out


# ------------------------------------------------------------------------------------------ bounds


def _rig_numbers(loaded: LoadedRun) -> dict[str, float]:
    """The rig and controller numbers every bound below is built from, from the bag's configuration."""
    rig, ctrl = loaded.config["rig"], loaded.config["controller"]
    M, B, K = loaded.impedance
    n = loaded.barrier.n
    return {
        "q_lsb": float(rig["adc.pot_range_rad"]) / 2 ** int(rig["adc.pot_bits"]),  # rad
        "f_lsb": 2.0 * float(rig["adc.joy_full_scale_n"]) / 2 ** int(rig["adc.joy_bits"]),  # N
        "k_js": float(rig["joystick.stiffness_npm"]),  # N/m
        "c_js": float(rig["joystick.damping_nspm"]),  # N s/m
        "T": float(rig["timing.cycle_s"]),  # s
        "delay": float(rig["timing.delay_s"]),  # s
        "l1": float(ctrl["model.l1_m"]),
        "l2": float(ctrl["model.l2_m"]),  # m
        "M_n": float(n @ M @ n),  # kg, target inertia along the barrier normal
        "B_n": float(n @ B @ n),  # N s/m
        "K_n": float(n @ K @ n),  # N/m
    }


def force_error_bound(loaded: LoadedRun) -> dict[str, float]:
    """Derived bound on the RMS normal-force error in sustained contact with force feedback, N.

    In sustained contact the ideal force is lambda = n . (K (x0 - x) - B x') with x on the face, and
    eq. 23 with force feedback makes the rig realise exactly that target, except for (each an RMS
    bound; the total is their sum, by the triangle inequality for RMS):
    - quant_f: the force A/D's rounding, LSB_F / sqrt(12);
    - delay: the torque from sample k acts from t_k + delay and is held for one cycle T, so the
      force lags the ideal by at most delay + T: (delay + T) max |d lambda/dt| of the ideal (K x0'_n);
    - compliance: the joystick in series: L(q) sits F / k_js beyond the face, which takes
      K_n F / k_js off the spring force; F at most the ideal's sustained peak;
    - quant_x: the pots' rounding (LSB_q / sqrt(12) per joint, independent) through J in K (x0 - x):
      K_n |J|_F LSB_q sqrt(2/12), |J|_F = sqrt(l1^2 + l2^2) >= sigma_max(J);
    - quant_v: the backward difference of rounded angles (no filter): per joint the difference of
      two roundings over T, RMS LSB_q sqrt(2/12) / T, through J in B x': B_n |J|_F LSB_q sqrt(4/12) / T;
    - impact: the impact transient, which is still ringing when sustained contact begins: the target
      mass M_n arriving at v_n (the ideal's impulse / M_n) on the joystick spring rings with
      amplitude A0 = v_n sqrt(k_js M_n), decaying at sigma = (B_n + c_js) / (2 M_n); its RMS over the
      sustained window [S, S + L] is at most A0 e^(-sigma S) sqrt((1 - e^(-2 sigma L)) / (2 sigma L)).
    """
    r = _rig_numbers(loaded)
    _, fine = ideal_for(loaded)
    sus = _sustained_mask(fine.t, fine)
    lam = fine.normal_force
    rate = np.abs(np.gradient(lam, fine.t))[sus].max()  # N/s
    f_peak = float(lam[sus].max())
    jf = math.hypot(r["l1"], r["l2"])
    a, b = fine.contact_intervals[0][0] + mt.SETTLE_S, fine.contact_intervals[0][1]
    v_n = fine.impacts[0][1] / r["M_n"]
    a0 = v_n * math.sqrt(r["k_js"] * r["M_n"])
    sigma = (r["B_n"] + r["c_js"]) / (2.0 * r["M_n"])
    span = b - a
    terms = {
        "quant_f": r["f_lsb"] / math.sqrt(12.0),
        "delay": (r["delay"] + r["T"]) * rate,
        "compliance": r["K_n"] * f_peak / r["k_js"],
        "quant_x": r["K_n"] * jf * r["q_lsb"] * math.sqrt(2.0 / 12.0),
        "quant_v": r["B_n"] * jf * r["q_lsb"] * math.sqrt(4.0 / 12.0) / r["T"],
        "impact": a0 * math.exp(-sigma * mt.SETTLE_S)
        * math.sqrt((1.0 - math.exp(-2.0 * sigma * span)) / (2.0 * sigma * span)),
    }
    terms["total"] = sum(terms.values())
    terms["ideal_peak"] = f_peak
    return terms


def _sustained_mask(t: np.ndarray, ideal) -> np.ndarray:
    """Sustained contact as metrics.compute_metrics defines it: the ideal's intervals less SETTLE_S."""
    m = np.zeros(t.shape, dtype=bool)
    for on, off in ideal.contact_intervals:
        m |= (t >= on + mt.SETTLE_S) & (t < off)
    return m


def _normal_force(loaded: LoadedRun) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(f_n measured, f_n ideal, sustained mask) on the run's samples."""
    on_samples, _ = ideal_for(loaded)
    n = loaded.barrier.n
    return loaded.run.force @ n, on_samples.force @ n, _sustained_mask(loaded.run.t, on_samples)


# ------------------------------------------------------------------------------------------ 1. the job


@pytest.mark.graph
@pytest.mark.slow
def test_bags_open_in_rosbags_with_every_topic_and_every_message_sent(paper):
    """Each bag: every recorded topic present, and per topic as many messages as its publisher sent."""
    for name, run in paper["runs"].items():
        msgs = _read_with_rosbags(run["bag"])
        missing = [t for t in RECORDED_TOPICS if not msgs.get(t)]
        assert not missing, f"{name}: topics missing from the bag: {missing}"
        rig, ctrl, traj = (final_stats(msgs[t]) for t in STATS_TOPICS)
        sent = dict(rig["published"])
        sent.update(ctrl["published"])
        sent["/virtual_position"] = traj["x0_published"]
        sent["/virtual_position/marker"] = traj["x0_published"]  # one x0 marker per x0
        # /diagnostics counts no messages of its own; its content is checked against the stats below
        assert set(sent) == set(RECORDED_TOPICS) - {*STATS_TOPICS, "/diagnostics"}, \
            f"{name}: stats cover {sorted(sent)}"
        recorded = {t: len(msgs[t]) for t in sent}
        assert recorded == sent, f"{name}: recorded {recorded} but the publishers sent {sent}"
        # And the run is complete: the rig took one sample per cycle up to the duration, every one answered.
        duration = paper["loaded"][name].duration_s
        expected = math.ceil(duration / float(paper["loaded"][name].config["rig"]["timing.cycle_s"]) - 1e-9)
        # (A lockstep resend, when a command is slow in wall time, publishes a sample again: count stamps.)
        stamps = {(m.header.stamp.sec, m.header.stamp.nanosec) for _, m in msgs["/rig/joint_pots"]}
        assert len(stamps) == rig["cycles"] == expected, \
            f"{name}: {len(stamps)} samples, {rig['cycles']} cycles in {duration} s"
        assert sent["/rig/joint_pots"] == expected + rig["resends"], f"{name}: rig stats {rig}"
        assert rig["commands_missed"] == 0 and rig["watchdog_trips"] == 0, f"{name}: rig stats {rig}"
        assert ctrl["zero_torque_stale"] == 0 and ctrl["law_errors"] == 0, f"{name}: controller stats {ctrl}"
        # /diagnostics (rig_bus.diagnostics): each node's last status carries its final stats' counters
        from rig_bus.diagnostics import flatten

        last = {}
        for _t, arr in sorted(msgs["/diagnostics"], key=lambda m: m[0]):
            for st in arr.status:
                last[st.name.split(":")[0]] = {kv.key: json.loads(kv.value) for kv in st.values}
        for node, final in (("rig_sim", rig), ("impedance_controller", ctrl), ("trajectory_virtual", traj)):
            assert last.get(node) == flatten(final), f"{name}: /diagnostics of {node} is not its final stats"


@pytest.mark.graph
@pytest.mark.slow
def test_figures_and_metrics_written_and_valid(paper):
    paths = [Path(paper["fig2"]), Path(paper["side_by_side"])] + [Path(r["figure"]) for r in paper["runs"].values()]
    for p in paths:
        assert p.is_file() and p.stat().st_size > 10_000, f"{p}: missing or too small for a figure"
        assert p.read_bytes()[:8] == PNG_MAGIC, f"{p}: not a PNG"
    out = Path(paper["out"])
    assert {p.name for p in paths} >= {"fig2_ideal.png", "side_by_side.png", "figure.png"}
    m = paper["metrics_all"]
    assert set(m) == {"ideal", FF, NOFF}
    for name in (FF, NOFF):
        per_run = json.loads(Path(paper["runs"][name]["metrics"]).read_text())
        assert per_run["stable"] == m[name]["stable"] and per_run["config_from_bag"] is True
        assert per_run["n_samples"] == paper["loaded"][name].run.t.size
        assert per_run["force_feedback"] is (name == FF)
    assert m["ideal"]["ideal_n_impacts"] == 1
    assert "stable" in (out / "metrics.md").read_text()


@pytest.mark.graph
@pytest.mark.slow
def test_metrics_unchanged_to_the_last_digit(paper):
    """The main job's table (composed graph, the variants side by side) is the committed one, byte for byte."""
    from helpers import REPO

    assert paper["composition"] == "composed"
    got = (Path(paper["out"]) / "metrics.md").read_text()
    assert got == (REPO / "docs" / "figures" / "paper_metrics.md").read_text(), got


# ------------------------------------------------------------------------------------------ 2. torques


def _torque_inputs_from_bag(bag: str) -> dict[str, np.ndarray]:
    """The controller's inputs and its commands, per sample stamp, read with rosbags."""
    msgs = _read_with_rosbags(bag)

    def stamp(m):
        return to_ns(m.header.stamp)

    def first_per_stamp(topic, value):  # lockstep resends repeat a stamp with the same data
        d: dict[int, np.ndarray] = {}
        for _, m in msgs[topic]:
            d.setdefault(stamp(m), value(m))
        return d

    pots = first_per_stamp("/rig/joint_pots", lambda m: np.array(m.position[:2]))
    joy = first_per_stamp("/rig/joystick", lambda m: np.array([m.wrench.force.x, m.wrench.force.y]))
    x0 = first_per_stamp("/virtual_position", lambda m: np.array([m.point.x, m.point.y]))
    labels = msgs["/impedance_controller/state"][0][1].layout.dim[0].label.split(",")
    states = np.array([m.data for _, m in msgs["/impedance_controller/state"]])
    tau = np.array([m.data[:2] for _, m in msgs["/rig/torque_cmd"]])
    st = np.round(states[:, labels.index("stamp")] * 1e9).astype(np.int64)
    stale = states[:, labels.index("stale")]
    return {"stamps": st, "tau": tau, "stale": stale, "pots": pots, "joy": joy, "x0": x0}


@pytest.mark.graph
@pytest.mark.slow
@pytest.mark.parametrize("variant", [FF, NOFF])
def test_every_torque_recomputed_from_the_bag_alone(paper, variant):
    """eq. 23 + the backward difference, with the bag's controller parameters, gives every command.

    Tolerance: one D/A step, 2 x 8.5 N m / 4096 = 17/4096 N m: the command is computed in floating
    point; anything larger means the bag's inputs or configuration do not describe what ran.
    """
    from impedance_controller.arm_model import ArmModel
    from impedance_controller.eq23 import BackwardDifference, Impedance, impedance_law

    bag = paper["runs"][variant]["bag"]
    ctrl = open_bag(bag).config()["controller"]
    imp = Impedance.from_lists(ctrl["M"], ctrl["B"], ctrl["K"])
    model = ArmModel.from_dict({k.split(".", 1)[1]: v for k, v in ctrl.items() if k.startswith("model.")})
    period = float(ctrl["velocity_period_s"]) or 1.0 / float(ctrl["rate_hz"])
    limit = float(ctrl["torque_limit_nm"])
    ff = ctrl["force_feedback"]
    assert ff is (variant == FF)
    d = _torque_inputs_from_bag(bag)
    assert len(d["stamps"]) == len(d["tau"]) and np.all(np.diff(d["stamps"]) > 0), "one command per sample, in order"
    assert not d["stale"].any(), "a complete lockstep run has no stale cycle"
    vel = BackwardDifference(period)
    mine = np.array([
        np.clip(impedance_law(d["pots"][s], vel.update(d["pots"][s]), d["joy"][s], d["x0"][s], imp, ff, model).torque,
                -limit, limit)
        for s in d["stamps"]
    ])
    err = np.abs(mine - d["tau"])
    assert err.max() <= 17.0 / 4096.0, \
        f"worst torque mismatch {err.max():.3g} N m at sample {int(err.max(axis=1).argmax())}"
    assert np.abs(d["tau"]).max() > 0.1, "the commands are not trivially zero"


# ------------------------------------------------------------------------------------------ 3. claims


@pytest.mark.graph
@pytest.mark.slow
def test_with_force_feedback_stable(paper):
    m = paper["metrics_all"][FF]
    assert m["stable"], f"unstable with force feedback: {m['unstable_reasons']}"
    assert m["n_contacts"] >= 1, "the arm never touched the barrier"


@pytest.mark.graph
@pytest.mark.slow
def test_with_force_feedback_force_follows_the_ideal(paper):
    """Sustained contact: RMS(f_n - ideal f_n) within the derived bound (force_error_bound)."""
    loaded = paper["loaded"][FF]
    bound = force_error_bound(loaded)
    fn, fi, sus = _normal_force(loaded)
    assert sus.sum() >= 50, "too little sustained contact to judge"
    rms = float(np.sqrt(np.mean((fn[sus] - fi[sus]) ** 2)))
    terms = ", ".join(f"{k} {v:.4f}" for k, v in bound.items())
    assert rms <= bound["total"], f"RMS force error {rms:.3f} N > derived bound {bound['total']:.3f} N ({terms})"
    # The bound is a small part of the force it bounds, else this test could not fail.
    assert bound["total"] < 0.25 * bound["ideal_peak"], terms


@pytest.mark.graph
@pytest.mark.slow
def test_with_force_feedback_brief_impulse_at_contact(paper):
    """An impulse at contact: a force peak standing out of the continuous ideal force, carrying at most
    the momentum an elastic bounce of the target mass could (2 M_n v_n) plus the continuous force
    error over the impact window (bound x window); it is over before sustained contact begins
    (that part is test_with_force_feedback_force_follows_the_ideal)."""
    loaded = paper["loaded"][FF]
    m = paper["metrics_all"][FF]
    bound = force_error_bound(loaded)
    r = _rig_numbers(loaded)
    fn, fi, _ = _normal_force(loaded)
    t = loaded.run.t
    r0 = m["first_contact_s"]
    win = (t >= r0) & (t <= r0 + mt.SETTLE_S)
    standout = float((fn[win] - fi[win]).max())
    assert standout > 3.0 * bound["total"], f"no impulse: the force peak stands {standout:.3f} N above the ideal"
    p_ideal = m["ideal_impact_impulse_Ns"]
    upper = 2.0 * p_ideal + bound["total"] * (mt.SETTLE_S + r["T"])
    j = m["impact_excess_impulse_Ns"]
    assert 0.0 < j <= upper, f"impact impulse {j:.4f} N s outside (0, {upper:.4f}] (ideal M v_n = {p_ideal:.4f} N s)"


@pytest.mark.graph
@pytest.mark.slow
def test_with_force_feedback_single_impact_as_in_fig3(paper):
    """The paper (fig. 3): one brief impulse, no bounce. Reported honestly if the simulation bounces."""
    m = paper["metrics_all"][FF]
    if m["n_extra_impacts"] > 0:
        loaded = paper["loaded"][FF]
        r = _rig_numbers(loaded)
        fn, _, _ = _normal_force(loaded)
        t = loaded.run.t
        r0 = m["first_contact_s"]
        near = (t > r0) & (t < r0 + mt.SETTLE_S)
        n_off = int((fn[near] < m["contact_off_threshold_N"]).sum())
        st = loaded.arrays["state"]["columns"]
        k0 = int(np.searchsorted(t, r0))
        ma = np.array([[st["ma11"][k0], st["ma12"][k0]], [st["ma21"][k0], st["ma22"][k0]]])
        n = loaded.barrier.n
        m_n = 1.0 / float(n @ np.linalg.inv(ma) @ n)
        half = math.pi * math.sqrt(m_n / r["k_js"])
        pytest.xfail(
            f"with force feedback the simulated arm bounces {m['n_extra_impacts']} time(s) after the first impact "
            f"(first contact {r0:.3f} s, peak {m['peak_impact_force_N']:.2f} N, {n_off} samples = "
            f"{n_off * r['T'] * 1e3:.0f} ms "
            f"below {m['contact_off_threshold_N']:.3f} N within {mt.SETTLE_S} s); "
            "the paper's fig. 3 shows a single impulse. "
            f"Likely cause: the arm's own end-point inertia along the normal ({m_n:.2f} kg) "
            "on the joystick spring rebounds "
            f"within half a period, pi sqrt(m_n / k) = {half * 1e3:.0f} ms, about {half / r['T']:.1f} cycles, "
            "while the torque "
            f"answering a sample acts {r['delay'] * 1e3:.0f} ms later: "
            "the force feedback cannot shape the impact itself. "
            "Nothing was tuned to hide it; docs/paper.md, \"Fig. 3's single impulse\", maps which joystick, "
            "barrier and interface properties would give one impulse."
        )
    assert m["n_extra_impacts"] == 0


@pytest.mark.graph
@pytest.mark.slow
def test_with_force_feedback_path_on_the_chord(paper):
    """In sustained contact L(q) stays on the face y = 0.40 m within the derived bound:
    joystick deflection (peak force / k_js; peak force <= the ideal's sustained peak + the force bound)
    plus the pots' rounding through J, |dx_n| <= (l1 + l2) LSB_q / 2."""
    loaded = paper["loaded"][FF]
    bound = force_error_bound(loaded)
    r = _rig_numbers(loaded)
    _, _, sus = _normal_force(loaded)
    depth = np.asarray(loaded.barrier.depth(loaded.run.x))[sus]
    limit = (bound["ideal_peak"] + bound["total"]) / r["k_js"] + (r["l1"] + r["l2"]) * r["q_lsb"] / 2.0
    worst = float(np.abs(depth).max())
    assert worst <= limit, f"the path leaves the chord by {worst * 1e3:.3f} mm > {limit * 1e3:.3f} mm"
    m = paper["metrics_all"][FF]
    assert m["chord_max_abs_m"] == pytest.approx(worst, abs=1e-12)


@pytest.mark.graph
@pytest.mark.slow
def test_without_force_feedback_stable_but_more_impacts_and_force_departs(paper):
    """Fig. 4: still stable, several bounces (>= 2 extra impacts, more than with force feedback), and a
    force history departing from the ideal by more than everything the bound of the force-feedback
    case accounts for (the departure is the controller's, not the sensor's or the delay's)."""
    m_ff, m_no = paper["metrics_all"][FF], paper["metrics_all"][NOFF]
    assert m_no["stable"], f"unstable without force feedback: {m_no['unstable_reasons']}"
    assert m_no["n_extra_impacts"] >= 2, f"only {m_no['n_extra_impacts']} extra impacts without force feedback"
    assert m_no["n_extra_impacts"] > m_ff["n_extra_impacts"]
    bound = force_error_bound(paper["loaded"][NOFF])
    assert m_no["normal_force_rms_error_N"] > bound["total"], (
        f"without force feedback the force error {m_no['normal_force_rms_error_N']:.3f} N is within the bound "
        f"{bound['total']:.3f} N: the force did not depart from the ideal")
    assert m_no["normal_force_rms_error_N"] > m_ff["normal_force_rms_error_N"]


@pytest.mark.graph
@pytest.mark.slow
def test_without_force_feedback_the_arm_shows_its_own_inertia_eq24(paper):
    """eq. 24-25: without force feedback the rig behaves with its own end-point inertia Ma, not M.

    On the face, frictionless: Ma x'' = Ma M^-1 u - lambda n with u = K (x0 - x) - B x' and n . x'' = 0,
    so lambda = (n^T M^-1 u) / (n^T Ma^-1 n), whereas the target (force feedback) gives
    lambda = (n^T M^-1 u) / (n^T M^-1 n). Predicted from the controller's recorded x, x', Ma and x0, and
    compared after the bounces have settled (from the run's last impact + SETTLE_S); tolerance: the
    force bound, whose terms only shrink for an apparent mass below M (checked: max m_n / M_n <= 1,
    else the bound is scaled by it).
    """
    loaded = paper["loaded"][NOFF]
    m = paper["metrics_all"][NOFF]
    st = loaded.arrays["state"]["columns"]
    M, B, K = loaded.impedance
    n = loaded.barrier.n
    run = loaded.run
    x = np.column_stack([st["x"], st["y"]])
    xd = np.column_stack([st["xdot"], st["ydot"]])
    u = (run.x0 - x) @ K.T - xd @ B.T
    ma = np.stack([np.stack([st["ma11"], st["ma12"]], -1), np.stack([st["ma21"], st["ma22"]], -1)], -2)
    m_n = 1.0 / np.einsum("i,nij,j->n", n, np.linalg.inv(ma), n)
    minv = np.linalg.inv(M)
    lam_pred = (u @ minv @ n) * m_n
    fn, fi, sus = _normal_force(loaded)
    settled = sus & (run.t >= _last_rise(loaded, m) + mt.SETTLE_S)
    assert settled.sum() >= 20, "too little settled contact without force feedback to judge"
    ratio = float(np.max(m_n[settled]) / (n @ M @ n))
    tol = force_error_bound(loaded)["total"] * max(1.0, ratio)
    rms_pred = float(np.sqrt(np.mean((fn[settled] - lam_pred[settled]) ** 2)))
    rms_ideal = float(np.sqrt(np.mean((fn[settled] - fi[settled]) ** 2)))
    assert rms_pred <= tol, f"eq. 24-25 prediction off by {rms_pred:.3f} N RMS > {tol:.3f} N"
    # And it is the inertia that matters: the target's own prediction is worse than the bound.
    assert rms_ideal > tol, f"the ideal already explains the force ({rms_ideal:.3f} N <= {tol:.3f} N)"


def _last_rise(loaded: LoadedRun, m: dict[str, Any]) -> float:
    """Start of the run's last counted contact episode (the last impact), s."""
    fn, _, _ = _normal_force(loaded)
    eps = mt.contact_episodes(loaded.run.t, fn, m["contact_on_threshold_N"], m["contact_off_threshold_N"],
                              mt.MIN_GAP_CYCLES * loaded.rig_constants.cycle_s)
    rises = [a for a, _ in eps if a <= m["last_liftoff_s"]]
    return rises[-1]


# ------------------------------------------------------------------------------------------ the CLI


@pytest.mark.graph
def test_cli_prints_the_table_and_every_path(tmp_path, child_env):
    """`hogan-paper --duration 2.0`: exit 0, the table and the paths on stdout, every path real."""
    out, bags = tmp_path / "results", tmp_path / "bags"
    p = subprocess.run([str(VENV_BIN / "hogan-paper"), "--duration", "2.0", "--quiet", "--out", str(out),
                        "--bags", str(bags)],
                       env=child_env, capture_output=True, text=True, timeout=240)
    assert p.returncode == 0, f"exit {p.returncode}\n{p.stdout}\n{p.stderr[-3000:]}"
    for row in ("metric", "stable", "extra impacts after first", "RMS force error [N]", FF, NOFF):
        assert row in p.stdout, f"{row!r} not in the table:\n{p.stdout}"
    printed = [Path(w) for line in p.stdout.splitlines() for w in line.split() if w.startswith(str(tmp_path))]
    names = {q.name for q in printed}
    assert {"fig2_ideal.png", "side_by_side.png", "figure.png", "metrics.json"} <= names, p.stdout
    assert sum(1 for q in printed if q.parent == bags) == 2, p.stdout
    for q in printed:
        assert q.exists(), f"printed path {q} does not exist"
    loaded = load_run(next(q for q in printed if q.parent == bags))
    assert loaded.duration_s == 2.0 and loaded.run.t[-1] < 2.0
