"""The embedded path (rig core + controller core in one process), the probe task, eq. 24-25
measured, and the stability criterion on synthetic and simulated runs."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from hogan_lab.stability.inprocess import (ProbeProfile, apparent_inertia, configs, reference_normal_inertia,
                                           run_embedded)
from hogan_lab.analysis.ideal import Barrier
from hogan_lab.stability.sampled import predicted_label
from hogan_lab.stability.criterion import classify

BARRIER = Barrier((0.0, 0.40), (0.0, 1.0))
T = 0.009


def test_probe_profile_path():
    p = ProbeProfile()
    assert np.allclose(p.position(0.0), p.start_m)
    assert np.allclose(p.position(p.approach_s), p.press_m)
    assert np.allclose(p.position(p.approach_s + p.hold_s), p.press_m)
    # after the ramp it slides at full speed along the face, at the press depth
    t = p.approach_s + p.hold_s + 1.0
    assert np.allclose(p.velocity(t), p.slide_velocity_mps)
    assert p.position(t)[1] == pytest.approx(p.press_m[1])
    # C1 at the joints of the pieces: velocity from finite differences matches
    for tj in (p.approach_s, p.approach_s + p.hold_s + p.slide_ramp_s, 0.7):
        fd = (p.position(tj + 1e-6) - p.position(tj - 1e-6)) / 2e-6
        assert np.allclose(fd, p.velocity(tj), atol=1e-4)
    with pytest.raises(ValueError, match="approach_s"):
        ProbeProfile(approach_s=0.0)


def test_run_embedded_cycles_and_limits():
    rc, cc, prof = configs()
    run = run_embedded(rc, cc, prof, 0.1)
    # the rig node answers every t_k < duration: 0, 9, ..., 99 ms -> 12 samples
    assert run.t.size == math.ceil(0.1 / T - 1e-9) == 12
    assert np.allclose(np.diff(run.t), T)
    assert np.all(np.abs(run.torque) <= cc.torque_limit_nm)
    assert np.allclose(run.x0, [prof.position(t) for t in run.t])
    assert run.error == ""


def test_run_embedded_refuses_bad_input():
    rc, cc, prof = configs()
    with pytest.raises(ValueError, match="duration_s"):
        run_embedded(rc, cc, prof, 0.0)
    with pytest.raises(ValueError, match="rig_cfg"):
        run_embedded({}, cc, prof, 1.0)
    with pytest.raises(ValueError, match="controller.nope"):
        configs(controller={"nope": 1})


def test_reference_normal_inertia():
    rc, cc, _ = configs()
    m_n = reference_normal_inertia(rc, cc)
    # 1 / (n^T Ma^-1 n) <= n^T Ma n (Cauchy-Schwarz), and the default arm (docs/rig-reference.md) gives ~0.41 kg
    q = np.array([0.7297276562269663, 2.4118649973628266])  # IK of (0, 0.40), elbow q2 > q1
    ma = cc.model.endpoint_inertia(q)
    assert m_n < ma[1, 1]
    assert m_n == pytest.approx(1.0 / np.linalg.inv(ma)[1, 1], rel=1e-9)


@pytest.mark.parametrize("M", [0.2, 0.8, 1.6])
def test_apparent_inertia_eq_24_25(M):
    # With force feedback the end-point answers a force pulse like the target M (plus the 20 g tip
    # outside the sensor); without it, like the arm's own m_n (+ tip). 5 %: the tip's spring mode
    # and the 12-bit force readings in the loop; the two cases differ by a factor of 2 or more.
    on = apparent_inertia(M, True)
    off = apparent_inertia(M, False)
    assert on["apparent_kg"] == pytest.approx(M + on["tip_mass_kg"], rel=0.05)
    assert off["apparent_kg"] == pytest.approx(off["m_n_kg"] + off["tip_mass_kg"], rel=0.05)


# --- the criterion on synthetic runs (known answers) ---------------------------------------------

def _synthetic(contact_fn, x_osc_m=0.0, freq_hz=20.0, duration=4.0, K=65.67, touch=True):
    """touch: x0 goes up to 5 cm into the barrier and back (depth 0.05 sin(pi t / 4)) with the tip
    on the face; else x0 stays 5 cm in front of it and the tip with it. x_osc_m adds an
    oscillation of the end-point along the normal."""
    t = np.arange(0.0, duration, T)
    depth0 = 0.05 * np.sin(np.pi * t / duration) if touch else np.full_like(t, -0.05)
    x0 = np.column_stack([np.zeros_like(t), 0.40 + depth0])
    y = 0.40 + np.minimum(depth0, 0.0) + x_osc_m * np.sin(2 * np.pi * freq_hz * t)
    x = np.column_stack([np.zeros_like(t), y])
    fn = contact_fn(t, K * np.maximum(depth0, 0.0))
    F = np.column_stack([np.zeros_like(t), fn])
    return SimpleNamespace(t=t, x=x, x0=x0, force=F, contact_force=F.copy())


def test_classify_quiet_contact_is_stable():
    v = classify(_synthetic(lambda t, f: f), BARRIER, 0.8, 30.0, 65.67)
    assert v.label == "stable", v


def test_classify_bouncing_contact_is_chattering():
    # the force drops to zero in every period of a 12 Hz oscillation while the ideal presses
    chatter = lambda t, f: f * (1.0 + np.sign(np.sin(2 * np.pi * 12.0 * t)))  # noqa: E731
    v = classify(_synthetic(chatter), BARRIER, 0.8, 30.0, 65.67)
    assert v.label == "chattering"
    assert "contact_losses" in v.reasons
    assert v.numbers["force_peak_hz"] == pytest.approx(12.0, abs=1.5)


def test_classify_free_oscillation_is_divergent():
    v = classify(_synthetic(lambda t, f: f, x_osc_m=0.01, touch=False), BARRIER, 0.8, 30.0, 65.67)
    assert v.label == "divergent"
    assert v.numbers["osc_free_rms_m"] > 0.005


def test_classify_quiet_free_motion_is_stable():
    # one pot LSB at the tip (0.46 mm) of dither is quantisation, not an oscillation
    v = classify(_synthetic(lambda t, f: f, x_osc_m=0.00046, touch=False), BARRIER, 0.8, 30.0, 65.67)
    assert v.label == "stable", v


def test_classify_error_is_divergent():
    v = classify(_synthetic(lambda t, f: f), BARRIER, 0.8, 30.0, 65.67, error="physics failed")
    assert v.label == "divergent" and v.reasons == ("run_stopped",)


# --- the criterion on the embedded path, where the analysis knows the answer ------------------------

@pytest.mark.parametrize("ff,K,B,ratio,want", [
    (True, 65.67, 3.0, 1.96, "stable"),       # fig. 3
    (False, 65.67, 3.0, 1.96, "stable"),      # fig. 4
    (True, 65.67, 3.0, 0.5, "chattering"),    # G = +1: force feedback destabilises the contact
    (False, 1000.0, 3.0, 1.0, "divergent"),   # stiff, lightly damped: free motion unstable at 111 Hz
])
def test_embedded_labels_match_analysis(ff, K, B, ratio, want):
    rc, cc, prof = configs()
    m_n = reference_normal_inertia(rc, cc)
    M = ratio * m_n
    rc, cc, prof = configs(controller={"M": [M, 0, 0, M], "B": [B, 0, 0, B], "K": [K, 0, 0, K], "force_feedback": ff})
    run = run_embedded(rc, cc, prof, 5.0)
    v = classify(run, BARRIER, M, B, K, run.error)
    assert predicted_label(m_n, M, K, B, ff)[0] == want
    assert v.label == want, v.to_dict()


def test_classify_short_sustained_window():
    # a contact whose sustained part is shorter than the 0.1 s trend window (found by the sweep:
    # an ideal that touches late); must be judged, not crash
    t = np.arange(0.0, 2.0, T)
    depth0 = np.where(t > 1.0, 0.05, -0.05)
    x0 = np.column_stack([np.zeros_like(t), 0.40 + depth0])
    x = np.column_stack([np.zeros_like(t), np.full_like(t, 0.40)])
    F = np.column_stack([np.zeros_like(t), 65.67 * np.maximum(depth0, 0.0)])
    run = SimpleNamespace(t=t[:170], x=x[:170], x0=x0[:170], force=F[:170], contact_force=F[:170])
    v = classify(run, BARRIER, 0.8, 3.0, 65.67)
    assert v.label in ("stable", "chattering", "divergent")
