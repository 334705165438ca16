"""hogan-analyze on bags of other controllers: from the rig's own topics, saying what it could not do.

The bags are made without DDS (tests/embedded_bag.py: the lockstep cores, written with the
recorder's BagWriter), so the same run can be written with and without the controller's state
and configuration and the two analyses compared.
"""
from __future__ import annotations

import json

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
