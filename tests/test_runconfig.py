"""What produced a bag (hogan_lab.analysis.runconfig) and the ideal of an impedance changed mid-run.

The bags are written without DDS (tests/embedded_bag.py) with the configuration a hand-recorded
graph leaves (hogan-record --all: node_parameters and node_parameter_changes) or an orchestrated
run of a foreign controller; the graph tests of the same (test_realtime, test_orchestrator) run the
real nodes.
"""
from __future__ import annotations

import numpy as np
import pytest

from embedded_bag import write_embedded_bag
from hogan_lab.analysis.analyze import analyze_loaded, ideal_for, load_run
from hogan_lab.analysis.ideal import Barrier, ideal_for_schedule, ideal_for_task
from hogan_lab.analysis.runconfig import identify_nodes
from hogan_lab.base.nodeparams import default_params
from trajectory_virtual.profiles import profile_from_params

DURATION_S = 2.5
K_CHANGE_S = 2.2  # s: inside the sustained contact of the test task (first contact 1.64 s)
K_NEW = 200.0  # N/m


def _hand_recorded(extra_nodes=None, changes=None) -> dict:
    """A configuration as hogan-record --all writes it: every node's parameters by node name."""
    nodes = {"/rig_sim": {**default_params("rig_sim"), "use_sim_time": False},
             "/trajectory_virtual": {**default_params("trajectory_virtual"), "use_sim_time": True},
             "/impedance_controller": {**default_params("impedance_controller"), "use_sim_time": True}}
    nodes.update(extra_nodes or {})
    cfg = {"node_parameters": nodes}
    if changes is not None:
        cfg["node_parameter_changes"] = changes
    return cfg


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("runconfig")
    change = {"t_ns": int(K_CHANGE_S * 1e9) + 5, "stamp_ns": int(K_CHANGE_S * 1e9), "node": "/impedance_controller",
              "new": {}, "changed": {"K": [K_NEW, 0.0, 0.0, K_NEW]}, "deleted": []}
    foreign = {"scenario": {"name": "s", "mode": "lockstep", "duration_s": DURATION_S},
               "variant": {"name": "mine", "controller_node": "my_controller",
                           "controller_argv": ["my_controller.py"]},
               "rig": default_params("rig_sim"), "trajectory": default_params("trajectory_virtual"),
               "controller": {"K": 200.0, "B0": 5.0}}
    return {
        "hand": write_embedded_bag(root / "hand", DURATION_S, config=_hand_recorded()),
        "hand_k": write_embedded_bag(root / "hand_k", DURATION_S, config=_hand_recorded(changes=[change])),
        "foreign_orch": write_embedded_bag(root / "foreign_orch", DURATION_S, with_state=False, config=foreign),
        "foreign_named": write_embedded_bag(
            root / "foreign_named", DURATION_S, with_state=False,
            config=_hand_recorded(extra_nodes={"/impedance_controller": {"K": 200.0, "B0": 5.0}})),
        "jt_pd": write_embedded_bag(root / "jt_pd", DURATION_S, controller={"law": "jt_pd"}),
    }


def test_hand_recorded_bag_is_analysed_from_its_node_parameters(bags):
    lr = load_run(bags["hand"])
    assert not [n for n in lr.notes if "assumed" in n], lr.notes
    assert lr.force_feedback is True and lr.config_from_bag
    assert any("node /impedance_controller's parameters" in n for n in lr.notes), lr.notes
    parts = {p["part"]: p for p in lr.parts}
    assert "assumed" not in parts["contact, force and tracking metrics against the ideal"]["how"]
    # The same run with the orchestrator's sections gives the same arrays and impedance.
    ref = load_run(write_embedded_bag(bags["hand"].parent / "orch", DURATION_S))
    np.testing.assert_array_equal(lr.run.x, ref.run.x)
    for a, b in zip(lr.impedance, ref.impedance):
        np.testing.assert_array_equal(a, b)


def test_a_recorded_change_of_K_switches_the_ideal_at_its_stamp(bags, tmp_path):
    lr = load_run(bags["hand_k"])
    assert [s.t_start_s for s in lr.schedule] == [0.0, pytest.approx(K_CHANGE_S, abs=1e-9)]
    np.testing.assert_array_equal(lr.schedule[1].K, K_NEW * np.eye(2))
    np.testing.assert_array_equal(lr.schedule[1].M, lr.schedule[0].M)
    on, _fine = ideal_for(lr)
    assert len(on.schedule) == 2
    m, _ = analyze_loaded(lr, bags["hand_k"], tmp_path)
    assert m["impedance_changes"] == [{"t_s": pytest.approx(K_CHANGE_S), "changed": {"K": [K_NEW, 0.0, 0.0, K_NEW]}}]
    ref_on, _ = ideal_for(load_run(bags["hand"]))
    before = on.t < K_CHANGE_S
    np.testing.assert_allclose(on.force[before], ref_on.force[before], atol=1e-9)
    assert on.force[~before][:, 1].mean() > 2.0 * ref_on.force[~before][:, 1].mean()  # 200 against 65.67 N/m


def _task():
    prof = profile_from_params(default_params("trajectory_virtual"))
    ctrl = default_params("impedance_controller")
    M, B, K = (np.asarray(ctrl[k], float).reshape(2, 2) for k in ("M", "B", "K"))
    return prof, M, B, K


def test_piecewise_ideal_on_the_barrier_is_the_new_stiffness_times_x0s_depth():
    """Isotropic M and K, on the barrier: lambda = n . (K (x0 - x) - B x') = K n . (x0 - p), since x'
    is along the face. So right after a change of K the ideal force is the new K times x0's depth."""
    prof, M, B, K = _task()
    bar = Barrier()
    t = np.arange(0.0, 4.0, 0.001)
    one = ideal_for_task(M, B, K, prof, bar, 4.0, t)
    t_c = 2.2
    assert any(a < t_c - 0.1 and b > t_c + 0.5 for a, b in one.contact_intervals), one.contact_intervals
    two = ideal_for_schedule([(0.0, M, B, K), (t_c, M, B, 3.0 * K)], prof, bar, 4.0, t)
    x0_depth = np.asarray(bar.depth(two.x0))
    for res, k_of in ((two, lambda ti: 3.0 * K[0, 0] if ti >= t_c else K[0, 0]), (one, lambda ti: K[0, 0])):
        sel = res.in_contact & (np.abs(res.t - t_c) > 1e-9)
        want = np.array([k_of(ti) for ti in res.t[sel]]) * x0_depth[sel]
        np.testing.assert_allclose(res.normal_force[sel], want, rtol=1e-9, atol=1e-9)
    assert len(two.contact_intervals) == len(one.contact_intervals), "one contact across the change"
    np.testing.assert_allclose(two.x[t < t_c], one.x[t < t_c], atol=1e-12)


def test_a_schedule_of_one_impedance_split_in_two_is_the_unsplit_ideal():
    prof, M, B, K = _task()
    t = np.arange(0.0, 4.0, 0.001)
    one = ideal_for_task(M, B, K, prof, Barrier(), 4.0, t)
    for t_c in (1.0, 2.2):  # in free motion, on the barrier
        two = ideal_for_schedule([(0.0, M, B, K), (t_c, M, B, K)], prof, Barrier(), 4.0, t)
        np.testing.assert_allclose(two.x, one.x, atol=1e-8)
        np.testing.assert_allclose(two.force, one.force, atol=1e-6)
        assert two.t.tolist() == one.t.tolist()
        assert [round(a, 6) for a, _ in two.contact_intervals] == [round(a, 6) for a, _ in one.contact_intervals]


@pytest.mark.parametrize("bad", [[], [(0.5, 1, 1, 1)], [(0.0, 1, 1, 1), (0.0, 1, 1, 1)]])
def test_bad_schedule_is_refused(bad):
    prof, *_ = _task()
    with pytest.raises(ValueError, match="schedule"):
        ideal_for_schedule(bad, prof)


def test_an_orchestrated_foreign_controllers_parameters_are_not_read_as_eq23s(bags, tmp_path):
    lr = load_run(bags["foreign_orch"])  # K = 200.0 (a scalar) and B0: must not be parsed as a 2x2 K
    assert lr.force_feedback is None and lr.law is None
    assert any("my_controller" in n and "kept apart" in n for n in lr.notes), lr.notes
    assert any("assumed" in n for n in lr.notes)  # the ideal's impedance is the default, and it says so
    np.testing.assert_array_equal(lr.impedance[2], np.asarray(default_params("impedance_controller")["K"],
                                                              float).reshape(2, 2))
    m, _ = analyze_loaded(lr, bags["foreign_orch"], tmp_path)
    assert m["samples_answered"] == m["samples_total"] > 0
    assert any("does not say which law" in n for n in m["notes"]), m["notes"]


def test_a_node_named_impedance_controller_that_does_not_declare_its_parameters_is_foreign(bags):
    found, others = identify_nodes(_hand_recorded(extra_nodes={"/impedance_controller": {"K": 200.0}})
                                   ["node_parameters"])
    assert "impedance_controller" not in found and others == ["/impedance_controller"]
    assert found == {"rig_sim": "/rig_sim", "trajectory_virtual": "/trajectory_virtual"}
    lr = load_run(bags["foreign_named"])
    assert lr.force_feedback is None
    assert any("/impedance_controller" in n and "not read as the project's nodes'" in n for n in lr.notes)


def test_a_renamed_controller_is_known_by_its_declaration():
    params = _hand_recorded()["node_parameters"]
    params["/lab/ctl"] = params.pop("/impedance_controller")
    found, others = identify_nodes(params)
    assert found["impedance_controller"] == "/lab/ctl" and not others


def test_another_laws_report_says_what_stable_means_for_it(bags, tmp_path):
    m, _ = analyze_loaded(load_run(bags["jt_pd"]), bags["jt_pd"], tmp_path)
    assert m["law"] == "jt_pd"
    assert any("law 'jt_pd' may not aim at eq. 23's target impedance" in n for n in m["notes"]), m.get("notes")
    m_eq, _ = analyze_loaded(load_run(bags["hand"]), bags["hand"], tmp_path / "eq23")
    assert m_eq["law"] == "eq23" and not any("may not aim" in n for n in m_eq.get("notes", []))
