"""hogan-analyze on bags of other controllers: from the rig's own topics, saying what it could not do.

The bags are made without DDS (tests/embedded_bag.py: the lockstep cores, written with the
recorder's BagWriter), so the same run can be written with and without the controller's state
and configuration and the two analyses compared.
"""
from __future__ import annotations

import json
import time

import numpy as np
import pytest

from embedded_bag import write_embedded_bag
from hogan_lab.analysis.analyze import load_run, main

DURATION_S = 2.5  # through the first impact (1.64 s) and into the sustained contact


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("analyze")
    return {
        "full": write_embedded_bag(root / "full", DURATION_S),
        # recorded by hand, another controller: no /impedance_controller/state, custom_data {}
        "foreign": write_embedded_bag(root / "foreign", DURATION_S, with_state=False, with_config=False),
        "foreign_cfg": write_embedded_bag(root / "foreign_cfg", DURATION_S, controller={"force_feedback": False},
                                          with_state=False),
        "no_torque": write_embedded_bag(root / "no_torque", DURATION_S, with_state=False, with_config=False,
                                        drop=("/rig/torque_cmd",)),
        "no_joystick": write_embedded_bag(root / "no_joystick", 0.1, with_state=False, drop=("/rig/joystick",)),
    }


def _parts(m):
    return {p["part"]: p for p in m["analysis_parts"]}


def test_bag_without_controller_state_is_analysed_and_says_what_it_could_not_do(bags, tmp_path, capsys):
    assert main([str(bags["full"]), str(bags["foreign"]), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "NOT done: controller's own view: no /impedance_controller/state" in out
    assert "force feedback: unknown" in out
    full = json.loads((tmp_path / "full" / "metrics.json").read_text())
    foreign = json.loads((tmp_path / "foreign" / "metrics.json").read_text())
    # The bag does not say what the controller did: no claim of force feedback.
    assert full["force_feedback"] is True and foreign["force_feedback"] is None
    assert foreign["config_from_bag"] is False
    p = _parts(foreign)
    assert not p["controller's own view"]["done"] and not p["force feedback"]["done"]
    assert p["motor torques"]["done"] and foreign["samples_answered"] == foreign["samples_total"] == full["n_samples"]
    assert "defaults (assumed)" in p["contact, force and tracking metrics against the ideal"]["how"]
    assert all(q["done"] for q in full["analysis_parts"])
    # The same run, analysed from the rig's topics alone, gives the same metrics.
    for key in ("n_samples", "n_contacts", "first_contact_s", "peak_impact_force_N", "impact_impulse_Ns",
                "force_rms_error_N", "chord_rms_m", "free_rms_error_m", "stable"):
        assert foreign[key] == full[key], key
    # (the ideal's own numbers differ only in its end: the run's duration is in the configuration)
    assert {k: v for k, v in foreign["truth"].items() if not k.startswith("ideal_")} == \
        {k: v for k, v in full["truth"].items() if not k.startswith("ideal_")}


def test_foreign_bag_with_configuration_reports_its_force_feedback(bags):
    lr = load_run(bags["foreign_cfg"])
    assert lr.force_feedback is False and lr.config_from_bag
    assert "state" not in lr.arrays
    ref = load_run(bags["full"])
    assert lr.run.t.size == ref.run.t.size
    assert (lr.run.torque != ref.run.torque).any()  # another run: the torques do differ


def test_without_torque_commands_the_torque_part_is_not_done(bags):
    lr = load_run(bags["no_torque"])
    p = {q["part"]: q for q in lr.parts}
    assert lr.run.torque is None
    assert not p["motor torques"]["done"] and "no /rig/torque_cmd" in p["motor torques"]["why_not"]


def test_missing_sensor_topic_is_a_clear_error(bags, tmp_path, capsys):
    assert main([str(bags["no_joystick"]), "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "/rig/joystick is not in the bag" in err[0]


EPOCH_NS = 1_781_234_567_123_456_789  # a wall-clock t_0 (ns, 2026), not a multiple of the period


@pytest.fixture(scope="module")
def realtime_bags(tmp_path_factory):
    """The same run as lockstep (t_0 = 0) and as a realtime rig stamps it (t_k = t_0 + k T, wall clock)."""
    root = tmp_path_factory.mktemp("analyze_rt")
    return {
        "lockstep": write_embedded_bag(root / "lockstep", DURATION_S),
        "realtime": write_embedded_bag(root / "realtime", DURATION_S, epoch_ns=EPOCH_NS),
        "realtime_foreign": write_embedded_bag(root / "realtime_foreign", DURATION_S, epoch_ns=EPOCH_NS,
                                               with_state=False, with_config=False),
        "realtime_no_start": write_embedded_bag(root / "realtime_no_start", DURATION_S, epoch_ns=EPOCH_NS,
                                                with_state=False, with_config=False, run_start=False),
    }


def _numbers(m):
    return {k: v for k, v in m.items() if isinstance(v, (int, float, bool)) or v is None}


def test_realtime_bag_is_analysed_on_the_runs_time_and_matches_lockstep(realtime_bags, tmp_path, capsys):
    """Wall-clock stamps (~1.8e9 s): analysed in bounded time, t = stamp - t_0 of /rig/run_start, and
    the metrics equal those of the same samples stamped from 0. Exactly, not to a tolerance: t_0 is
    subtracted in integer ns before the conversion to s, so t is the same float64 in both bags (the
    controller state's float stamp is snapped to the sample's integer stamp, within 1 us)."""
    names = ("lockstep", "realtime", "realtime_foreign", "realtime_no_start")
    start = time.monotonic()
    assert main([str(realtime_bags[n]) for n in names] + ["--out", str(tmp_path)]) == 0
    assert time.monotonic() - start < 120.0  # before the fix: an integration to t ~ 1.8e9 s, days
    out = capsys.readouterr().out
    m = {n: json.loads((tmp_path / n / "metrics.json").read_text()) for n in names}
    lock, rt = _numbers(m["lockstep"]), _numbers(m["realtime"])
    lock.pop("config_from_bag"), rt.pop("config_from_bag")
    assert rt == lock
    assert _numbers(m["realtime"]["truth"]) == _numbers(m["lockstep"]["truth"])
    assert 1.0 < m["realtime"]["first_contact_s"] < DURATION_S  # on the run's time, not the epoch's
    assert _parts(m["realtime"])["time base"]["how"] == f"t = 0 at the rig's /rig/run_start (t_0 = {EPOCH_NS} ns)"
    assert _parts(m["lockstep"])["time base"]["how"].startswith("t = 0 at the simulated clock's origin")
    # another controller's bag, recorded by hand: the rig's samples on the same time base
    for n in ("realtime_foreign", "realtime_no_start"):
        for key in ("n_samples", "n_contacts", "first_contact_s", "peak_impact_force_N", "impact_impulse_Ns",
                    "force_rms_error_N", "chord_rms_m", "free_rms_error_m", "stable"):
            assert m[n][key] == m["lockstep"][key], (n, key)
    # without /rig/run_start the first sample is t = 0 (here the rig's first, so the same), and it says so
    how = _parts(m["realtime_no_start"])["time base"]["how"]
    assert how.startswith("t = 0 at the first /rig/joint_pots sample") and "no /rig/run_start" in how
    assert "time base: t = 0 at the first /rig/joint_pots sample" in out
    lr = load_run(realtime_bags["realtime"])
    assert lr.t0_ns == EPOCH_NS and lr.run.t[0] == 0.0
    np.testing.assert_array_equal(lr.run.t, load_run(realtime_bags["lockstep"]).run.t)


def test_ideal_refuses_an_absurd_span_instead_of_hanging():
    """An integration span of wall-clock size (absolute stamps taken as the run's time) is a clear error."""
    from hogan_lab.analysis.ideal import DEFAULT_BARRIER, simulate_ideal

    start = time.monotonic()
    with pytest.raises(ValueError, match=r"t_end_s: 1\.8e\+09 s is more than 3600 s of run"):
        simulate_ideal(1.0, 10.0, 100.0, lambda t: (0.0, 0.3), DEFAULT_BARRIER, 1.8e9)
    assert time.monotonic() - start < 1.0
    simulate_ideal(1.0, 10.0, 100.0, lambda t: (0.0, 0.3), DEFAULT_BARRIER, 2.0)  # a run's span is fine


def test_animation_of_a_realtime_bag_is_on_the_same_time_base(realtime_bags):
    """hogan-animate takes the analysis' time base: the realtime bag's frames are the lockstep run's."""
    from hogan_lab.analysis.animate import load_animation

    rt, lock = load_animation(realtime_bags["realtime"]), load_animation(realtime_bags["lockstep"])
    assert rt.t[0] == 0.0
    np.testing.assert_array_equal(rt.t, lock.t)
    np.testing.assert_array_equal(rt.ideal.x, lock.ideal.x)


SKIP = (5, 50, 51, 52, 53, 150, 200)  # sample indices given up (one before, four in a row, two in contact)


@pytest.fixture(scope="module")
def skipped_bags(tmp_path_factory):
    """The realtime run with samples given up (no torque, state skipped = 1) and watchdog commands."""
    root = tmp_path_factory.mktemp("analyze_skip")
    return {
        "full": write_embedded_bag(root / "full", DURATION_S, epoch_ns=EPOCH_NS),
        "skipped": write_embedded_bag(root / "skipped", DURATION_S, epoch_ns=EPOCH_NS, skip=SKIP,
                                      watchdog_commands=2),
        "full_foreign": write_embedded_bag(root / "full_foreign", DURATION_S, epoch_ns=EPOCH_NS, with_state=False),
        "skipped_foreign": write_embedded_bag(root / "skipped_foreign", DURATION_S, epoch_ns=EPOCH_NS,
                                              with_state=False, skip=SKIP, watchdog_commands=2),
    }


def test_realtime_bag_with_skipped_samples_reports_them_and_its_metrics_are_on_the_answered(skipped_bags, tmp_path):
    """Before the fix: "N torque commands but M controller states". Now the commands pair with the
    samples by their label, the skips are counted, the watchdog's commands ignored, and the metrics
    are those of the run on its answered samples."""
    from dataclasses import replace

    from hogan_lab.analysis.analyze import ideal_for
    from hogan_lab.analysis.metrics import RunData, compute_metrics

    assert main([str(skipped_bags["skipped"]), "--out", str(tmp_path)]) == 0
    m = json.loads((tmp_path / "skipped" / "metrics.json").read_text())
    full = load_run(skipped_bags["full"])
    n = full.run.t.size
    assert (m["samples_total"], m["samples_answered"], m["samples_skipped"], m["samples_unanswered"]) == \
        (n, n - len(SKIP), len(SKIP), 0)
    assert m["commands_unmatched"] == 2 and m["states_unmatched"] == 2 and m["commands_repeated"] == 0
    assert m["n_samples"] == n - len(SKIP) and m["controller_stale_cycles"] == 0  # the watchdog's states ignored
    assert f"{len(SKIP)} skipped" in _parts(m)["sample instants"]["how"]
    assert "2 commands naming no sample ignored" in _parts(m)["motor torques"]["how"]
    # expected: the full run's arrays without the skipped samples, through the same ideal and metrics
    keep = np.setdiff1d(np.arange(n), SKIP)
    r = full.run
    run = RunData(t=r.t[keep], x=r.x[keep], force=r.force[keep], x0=r.x0[keep], torque=r.torque[keep],
                  contact_force=r.contact_force[keep], tip_true=r.tip_true[keep], label=r.label)
    lr = load_run(skipped_bags["skipped"])
    for name in ("t", "x", "force", "x0", "torque", "contact_force", "tip_true"):
        np.testing.assert_array_equal(getattr(lr.run, name), getattr(run, name), err_msg=name)
    ideal_s, _ = ideal_for(replace(full, run=run))
    want = json.loads(json.dumps(compute_metrics(run, ideal_s, full.barrier, full.rig_constants)))
    assert _numbers(want) and {k: m[k] for k in _numbers(want)} == _numbers(want)  # every metric as expected
    assert m["n_contacts"] >= 1 and m["first_contact_s"] is not None


def test_foreign_realtime_bag_with_unanswered_samples_holds_the_torque_as_the_rig_does(skipped_bags):
    """Without the controller's state the instants are the rig's samples; over an unanswered one the
    D/A holds the previous torque, and after watchdog_cycles (3) in a row it is zero (rig_sim.rig)."""
    full, lr = load_run(skipped_bags["full_foreign"]), load_run(skipped_bags["skipped_foreign"])
    assert lr.config["rig"]["watchdog_cycles"] == 3
    np.testing.assert_array_equal(lr.run.t, full.run.t)
    assert lr.extra["samples_unanswered"] == len(SKIP) and lr.extra["commands_unmatched"] == 2
    want = full.run.torque.copy()
    want[5] = want[4]
    want[50] = want[51] = want[49]
    want[52] = want[53] = 0.0  # the third miss in a row: the watchdog's zero
    want[150], want[200] = want[149], want[199]
    np.testing.assert_array_equal(lr.run.torque, want)
    assert (want[[50, 51]] != 0.0).any()  # the hold is not trivially zero
    p = {q["part"]: q for q in lr.parts}["motor torques"]
    assert p["done"] and f"{len(SKIP)} of {full.run.t.size} samples unanswered" in p["how"]
