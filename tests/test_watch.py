"""Watching a run: the rig's markers, x0's marker and /diagnostics, decoded from a recorded bag.

One short orchestrated lockstep run (1 s simulated). Its bag must hold /rig/markers agreeing with
/rig/truth/joints, /rig/truth/tip, /rig/joystick and the rig geometry of the bag's config to 1e-9 m;
/virtual_position/marker equal to /virtual_position; and /diagnostics whose last status of each node
carries exactly the counters of that node's last JSON stats message. Plus the pieces on their own:
the diagnostics builder's levels and the Foxglove layout file (parses, names recorded topics).
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hogan_lab.bags.bagio import open_bag
from hogan_lab.running.orchestrator import NODE_NAMES, run_variant
from hogan_lab.running.scenario import parse_scenario
from rig_bus import diagnostics, topics
from rig_sim import markers as M
from rig_sim.config import RigConfig

from helpers import REPO  # noqa: E402
from rig_bus.stamp import to_ns

TOL_M = 1e-9


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    sc = parse_scenario({
        "name": "watch_test", "mode": "lockstep", "duration_s": 1.0,
        "variants": [{"name": "ff", "controller": {"force_feedback": True}}],
    }, "test_watch")
    d = tmp_path_factory.mktemp("watch")
    rec = run_variant(sc, sc.variants[0], d / "run", d / "bag", progress=False)
    assert rec.exit_codes == {n: 0 for n in ("recorder", *NODE_NAMES)}, rec.exit_codes
    return open_bag(rec.bag)


def _by_stamp(msgs):
    out = {}
    for _t, m in msgs:
        h = m.header if hasattr(m, "header") else m.markers[0].header
        out.setdefault(to_ns(h.stamp), m)  # resends repeat a sample: the first
    return out


@pytest.mark.graph
def test_markers_in_the_bag_agree_with_the_truth_and_geometry(bag):
    types = bag.topics()
    assert types[topics.RIG_MARKERS] == "visualization_msgs/msg/MarkerArray"
    assert types[topics.VIRTUAL_POSITION_MARKER] == "visualization_msgs/msg/Marker"
    rig_over = {k: v for k, v in bag.config()["rig"].items() if k != "use_sim_time"}
    cfg = RigConfig.default().replace(rig_over)
    marks = _by_stamp(bag.messages(topics.RIG_MARKERS))
    joints = _by_stamp(bag.messages(topics.TRUTH_JOINTS))
    tips = _by_stamp(bag.messages(topics.TRUTH_TIP))
    joy = _by_stamp(bag.messages(topics.JOYSTICK))
    assert len(marks) == len(joints) == 112, (len(marks), len(joints))  # ceil(1 s / 9 ms) samples
    assert set(marks) == set(joints)
    worst, force_seen = 0.0, 0.0
    for st, ma in marks.items():
        q1, q2 = joints[st].position
        l1, l2, a = cfg.arm.l1_m, cfg.arm.l2_m, cfg.arm.crank_a_m
        # geometry written out here (docs/conventions.md), not taken from markers.py
        elbow = np.array([l1 * math.cos(q1), l1 * math.sin(q1)])
        u2 = np.array([math.cos(q2), math.sin(q2)])
        want = {"shoulder": np.zeros(2), "elbow": elbow, "link_end": elbow + l2 * u2, "crank_end": -a * u2,
                "coupler_end": elbow - a * u2}
        by_ns = {m.ns: m for m in ma.markers}
        assert all(m.header.frame_id == "base" for m in ma.markers)
        jp = [np.array([p.x, p.y]) for p in by_ns[M.JOINTS_NS].points]
        for name, p in zip(M.JOINT_ORDER, jp):
            worst = max(worst, float(np.abs(p - want[name]).max()))
        lines = [np.array([p.x, p.y]) for p in by_ns[M.MECHANISM_NS].points]
        for i, (s, e) in enumerate(M.SEGMENTS):
            worst = max(worst, float(np.abs(lines[2 * i] - want[s]).max()),
                        float(np.abs(lines[2 * i + 1] - want[e]).max()))
        tip = np.array([tips[st].point.x, tips[st].point.y])
        t = by_ns[M.TIP_NS].pose.position
        worst = max(worst, float(np.abs(np.array([t.x, t.y]) - tip).max()))
        f = joy[st].wrench.force
        fb = np.array([u2[0] * f.x - u2[1] * f.y, u2[1] * f.x + u2[0] * f.y])
        a0, a1 = (np.array([p.x, p.y]) for p in by_ns[M.FORCE_NS].points)
        worst = max(worst, float(np.abs(a0 - tip).max()),
                    float(np.abs(a1 - (tip + M.FORCE_SCALE_M_PER_N * fb)).max()))
        force_seen = max(force_seen, float(np.hypot(f.x, f.y)))
    assert worst <= TOL_M, f"markers off the truth by {worst:.3g} m"
    assert force_seen > 0.0, "no sample had a measured force: the arrow check checked nothing"
    bar = {m.ns: m for m in next(iter(marks.values())).markers}[M.BARRIER_NS]
    nx, ny = cfg.barrier_normal
    r, d = cfg.joystick.tip_radius_m, cfg.barrier.depth_m
    # the cube's face towards the arm is the physics' face: point_m - tip_radius n
    face = np.array([bar.pose.position.x, bar.pose.position.y]) + d / 2.0 * np.array([nx, ny])
    assert np.abs(face - (np.array(cfg.barrier.point_m) - r * np.array([nx, ny]))).max() <= TOL_M

    x0 = _by_stamp(bag.messages(topics.VIRTUAL_POSITION))
    x0m = _by_stamp(bag.messages(topics.VIRTUAL_POSITION_MARKER))
    assert set(x0m) == set(x0) and x0
    assert all(x0m[s].pose.position.x == x0[s].point.x and x0m[s].pose.position.y == x0[s].point.y
               and x0m[s].header.frame_id == x0[s].header.frame_id for s in x0)


def _check_diagnostics_equal_final_stats(bag) -> dict:
    assert bag.topics()[topics.DIAGNOSTICS] == "diagnostic_msgs/msg/DiagnosticArray"
    last: dict[str, object] = {}
    for _t, arr in bag.messages(topics.DIAGNOSTICS):
        for st in arr.status:
            last[st.name.split(":")[0]] = st
    assert set(last) == set(NODE_NAMES), sorted(last)
    stats_topic = {"rig_sim": topics.RIG_STATS, "impedance_controller": topics.CONTROLLER_STATS,
                   "trajectory_virtual": topics.TRAJECTORY_STATS}
    for node, topic in stats_topic.items():
        final = json.loads(list(bag.messages(topic))[-1][1].data)
        st = last[node]
        assert st.hardware_id == diagnostics.HARDWARE_ID
        assert diagnostics.values(st) == diagnostics.flatten(final), node
    return last


@pytest.mark.graph
def test_diagnostics_in_the_bag_equal_the_final_stats(bag):
    last = _check_diagnostics_equal_final_stats(bag)
    # a clean lockstep run: every command came, the controller answered every sample
    rig = diagnostics.values(last["rig_sim"])
    assert rig["commands_missed"] == 0 and rig["watchdog_trips"] == 0 and rig["cycles"] == 112
    assert last["impedance_controller"].level != diagnostics.DiagnosticStatus.ERROR


def test_diagnostic_levels_from_the_counters():
    S = diagnostics.DiagnosticStatus
    c = {"a": 0, "b": {"c": 0}, "ok": True, "name": "x"}
    st = diagnostics.status("n", "what", c, warn_keys=("a", "b.c"), error_keys=("z",))
    assert (st.level, st.name, st.message) == (S.OK, "n: what", "OK")
    assert diagnostics.status("n", "w", {**c, "b": {"c": 2}}, ("a", "b.c")).level == S.WARN
    st = diagnostics.status("n", "w", {**c, "a": 1}, ("b.c",), ("a",))
    assert st.level == S.ERROR and st.message == "a=1"
    assert diagnostics.values(st) == {"a": 1, "b.c": 0, "ok": True, "name": "x"}


def test_foxglove_layout_parses_and_names_recorded_topics():
    text = (REPO / "docs" / "foxglove-layout.json").read_text(encoding="utf-8")
    layout = json.loads(text)
    assert "configById" in layout and "layout" in layout
    for t in (topics.RIG_MARKERS, topics.VIRTUAL_POSITION_MARKER, topics.JOYSTICK, topics.TRUTH_CONTACT_FORCE,
              topics.TRUTH_TIP, topics.VIRTUAL_POSITION):
        assert t in text and t in topics.RECORDED, t

    def placed(node) -> set[str]:  # the panel ids of the layout tree
        return {node} if isinstance(node, str) else placed(node["first"]) | placed(node["second"])

    assert placed(layout["layout"]) == set(layout["configById"])  # every panel shown, none undefined
    assert {i.split("!")[0] for i in layout["configById"]} == {"3D", "Plot", "Parameters", "DiagnosticSummary"}


@pytest.mark.graph
def test_markers_off_leaves_every_sample_bit_identical(bag, tmp_path):
    """markers:=false: no /rig/markers, and the run's data are the same to the last bit (markers read
    the truth, they never touch the physics)."""
    sc = parse_scenario({
        "name": "watch_test", "mode": "lockstep", "duration_s": 1.0,
        "variants": [{"name": "ff", "controller": {"force_feedback": True}, "rig": {"markers": False}}],
    }, "test_watch")
    rec = run_variant(sc, sc.variants[0], tmp_path / "run", tmp_path / "bag", progress=False)
    assert rec.exit_codes == {n: 0 for n in ("recorder", *NODE_NAMES)}, rec.exit_codes
    off = open_bag(rec.bag)
    assert topics.RIG_MARKERS not in off.topics() and topics.RIG_MARKERS in bag.topics()
    for t, fields in ((topics.TRUTH_JOINTS, ("position", "velocity", "effort")), (topics.JOYSTICK, ("force",)),
                      (topics.TORQUE_CMD, ("data",)), (topics.TRUTH_CONTACT_FORCE, ("force",))):
        a, b = bag.to_arrays(t), off.to_arrays(t)
        if "stamp_ns" in a:  # a resend (wall-time, load-dependent) repeats a sample: keep each sample's first
            a, b = ({f: x[f][np.unique(x["stamp_ns"], return_index=True)[1]] for f in fields} for x in (a, b))
        for f in fields:
            assert a[f].shape == b[f].shape and a[f].tobytes() == b[f].tobytes(), (t, f)


@pytest.mark.graph
def test_realtime_bag_has_a_marker_per_sample_and_the_final_diagnostics(tmp_path):
    sc = parse_scenario({"name": "watch_rt", "mode": "realtime", "duration_s": 1.0,
                         "variants": [{"name": "ff", "controller": {"force_feedback": True}}]}, "test_watch")
    rec = run_variant(sc, sc.variants[0], tmp_path / "run", tmp_path / "bag", progress=False)
    assert rec.exit_codes == {n: 0 for n in ("recorder", *NODE_NAMES)}, rec.exit_codes
    b = open_bag(rec.bag)
    counts = b.counts()
    rig = json.loads(list(b.messages(topics.RIG_STATS))[-1][1].data)
    assert counts[topics.RIG_MARKERS] == counts[topics.JOINT_POTS] == rig["published"][topics.RIG_MARKERS] > 0
    marks, joints = _by_stamp(b.messages(topics.RIG_MARKERS)), _by_stamp(b.messages(topics.TRUTH_JOINTS))
    assert set(marks) == set(joints)
    _check_diagnostics_equal_final_stats(b)


@pytest.mark.graph
def test_a_barrier_on_a_spring_is_drawn_where_the_truth_has_it(bag, tmp_path):
    # lockstep, the paper's task on a soft mount (1000 N/m): the tip presses the barrier back by millimetres
    from hogan_lab.analysis.animate import load_animation

    mount = {"barrier.mount_stiffness_npm": 1000.0, "barrier.mount_damping_nspm": 2.0, "barrier.mount_mass_kg": 0.1}
    sc = parse_scenario({"name": "watch_spring", "mode": "lockstep", "duration_s": 3.0, "composition": "composed",
                         "rig": mount, "variants": [{"name": "ff"}]}, "test_watch")
    rec = run_variant(sc, sc.variants[0], tmp_path / "run", tmp_path / "bag", progress=False)
    b = open_bag(rec.bag)
    cfg = RigConfig.default().replace(mount)
    assert b.counts()[topics.TRUTH_BARRIER] == b.counts()[topics.TRUTH_TIP]  # one per sample
    truth = {s: (m.point.x, m.point.y) for s, m in _by_stamp(b.messages(topics.TRUTH_BARRIER)).items()}
    shift = {s: np.subtract(p, cfg.barrier.point_m) for s, p in truth.items()}
    assert max(float(np.hypot(*d)) for d in shift.values()) > 1e-3  # it moved (pressed back by the arm)
    rest = M.RigMarkers(cfg)._barrier_rest  # the cube's centre with the barrier at rest
    for s, m in _by_stamp(b.messages(topics.RIG_MARKERS)).items():
        (cube,) = [mk for mk in m.markers if mk.ns == M.BARRIER_NS]
        got = (cube.pose.position.x - rest[0], cube.pose.position.y - rest[1])
        np.testing.assert_allclose(got, shift[s], rtol=0, atol=1e-12)
    run = load_animation(rec.bag)
    stamps = sorted(truth)[: run.t.size]
    np.testing.assert_allclose(run.barrier_shift, [shift[s] for s in stamps], rtol=0, atol=1e-12)
    assert topics.TRUTH_BARRIER not in bag.topics()  # a rigid barrier's run: its topics as they were
