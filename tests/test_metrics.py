"""Metrics (hogan_lab.analysis.metrics) on synthetic runs with known answers."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from trajectory_virtual.params import default_profile
from hogan_lab.analysis.ideal import DEFAULT_BARRIER, ideal_for_task
from hogan_lab.analysis.metrics import (
    MIN_GAP_CYCLES,
    SETTLE_S,
    RigConstants,
    RunData,
    compute_metrics,
    contact_episodes,
    format_table,
    ideal_metrics,
)

T_CYCLE_S = 0.009  # the controller's sample period (docs/rig-reference.md)
MIN_GAP_S = MIN_GAP_CYCLES * T_CYCLE_S
N = DEFAULT_BARRIER.n


@pytest.fixture(scope="module")
def ideal():
    """Fig. 2 ideal of the default task on a 1 ms grid."""
    return ideal_for_task(0.8, 3.0, 65.67, default_profile("circle"), DEFAULT_BARRIER, 5.0, np.linspace(0.0, 5.0, 5001))


@pytest.fixture(scope="module")
def ideal9():
    """The same ideal sampled at the 9 ms instants, not on the 1 ms grid (offset 0.4 ms)."""
    t = 0.0004 + np.arange(0, 555) * T_CYCLE_S
    return ideal_for_task(0.8, 3.0, 65.67, default_profile("circle"), DEFAULT_BARRIER, 5.0, t)


def with_normal_force(run: RunData, fn: np.ndarray) -> RunData:
    return RunData(t=run.t, x=run.x, force=np.outer(fn, N), x0=run.x0, label="synthetic")


def test_ideal_resampled_gives_zero_errors(ideal, ideal9):
    m = compute_metrics(RunData.from_ideal(ideal9), ideal)
    json.dumps(m, allow_nan=False)  # plain numbers only
    assert m["stable"] and m["unstable_reasons"] == []
    assert m["n_contacts"] == 1 and m["n_extra_impacts"] == 0
    # Linear interpolation of the 1 ms ideal (h = 1e-3 s): error <= h^2/8 |f''| ~ 1e-6/8 * 20 N/s^2
    # = 3e-6 N on smooth parts, but one sample next to the lift-off kink (lambda falls at
    # ~10 N/s, then stays 0) errs by up to h/4 * 10 N/s = 2.5e-3 N: RMS over ~120 sustained
    # samples <= 2.5e-3 / sqrt(120) = 2.3e-4 N. Positions: <= h^2/8 * 5 m/s^2 smooth, one sample
    # at the impact kink (velocity jump 0.15 m/s) <= h/4 * 0.15 = 4e-5 m -> RMS < 1e-5 m.
    assert m["normal_force_rms_error_N"] < 5e-4
    assert m["force_rms_error_N"] < 5e-4
    assert m["chord_rms_m"] < 1e-12  # both on the exact chord
    assert m["free_rms_error_m"] < 1e-5
    assert m["final_free_rms_error_m"] < 1e-6
    assert m["peak_normal_force_sustained_N"] == pytest.approx(65.67 * 0.05, rel=1e-3)
    assert m["ideal_peak_normal_force_sustained_N"] == pytest.approx(65.67 * 0.05, rel=1e-6)
    assert m["ideal_n_extra_impacts"] == 0 and m["ideal_impact_impulse_Ns"] > 0.0
    # The detected contact starts at the first 9 ms sample after the ideal's contact.
    assert m["first_contact_s"] - m["ideal_first_contact_s"] == pytest.approx(0.0, abs=T_CYCLE_S + 1e-12)


def _sustained(ideal, t: np.ndarray) -> np.ndarray:
    """Indices of t in the sustained contact: each ideal contact interval less its first SETTLE_S."""
    m = np.zeros(t.size, dtype=bool)
    for a, b in ideal.contact_intervals:
        m |= (t >= a + SETTLE_S) & (t < b)
    return np.flatnonzero(m)


def test_force_errors_are_root_mean_square_not_mean_absolute(ideal):
    """Force errors of known shape over the sustained contact, where RMS and mean |e| differ.

    The run is the ideal on its own instants (no interpolation: its error is exactly the added one).
    Tangential pulses of A on every 4th sample, 0 between: |e| is A on a fraction p of the samples,
    RMS = A sqrt(p), mean |e| = A p (p = 1/4: A / 2 against A / 4); the normal force is untouched.
    Normal errors +B, -B, 0, 0 repeating: both errors are RMS = B sqrt(p2) (p2 = 1/2: 0.71 B), mean
    |e| = B p2 (B / 2).
    """
    run = RunData.from_ideal(ideal)
    idx = _sustained(ideal, run.t)
    n = idx.size
    assert n > 100
    tangent = np.array([-N[1], N[0]])
    A, B = 0.4, 0.5  # N: far above the interpolation noise (0 here), far below the 3.3 N contact force

    f = run.force.copy()
    pulses = idx[::4]
    f[pulses] += A * tangent
    m = compute_metrics(RunData(t=run.t, x=run.x, force=f, x0=run.x0), ideal)
    assert m["n_sustained_samples"] == n
    p = pulses.size / n
    assert m["force_rms_error_N"] == pytest.approx(A * math.sqrt(p), rel=1e-9)
    assert abs(m["force_rms_error_N"] - A * p) > 0.2 * A  # what a mean absolute error would give
    assert m["normal_force_rms_error_N"] == pytest.approx(0.0, abs=1e-12)

    f = run.force.copy()
    f[idx[0::4]] += B * N
    f[idx[1::4]] -= B * N
    m = compute_metrics(RunData(t=run.t, x=run.x, force=f, x0=run.x0), ideal)
    p2 = (idx[0::4].size + idx[1::4].size) / n
    assert m["normal_force_rms_error_N"] == pytest.approx(B * math.sqrt(p2), rel=1e-9)
    assert m["force_rms_error_N"] == pytest.approx(B * math.sqrt(p2), rel=1e-9)
    assert m["n_contacts"] == 1  # the errors stay in the contact: still one episode


def test_three_extra_bounces_counted(ideal, ideal9):
    run = RunData.from_ideal(ideal9)
    fn = run.force @ N
    t = run.t
    t_on = ideal.contact_intervals[0][0]
    # The first contact and 3 bounces: 4 pulses of 3 cycles separated by 4 cycles of flight,
    # the last one staying on (the ideal force from then on).
    fs = fn.copy()
    i0 = int(np.searchsorted(t, t_on))
    pulse, flight = 3, 4
    for k in range(3):
        a = i0 + k * (pulse + flight)
        fs[a:a + pulse] = 2.0
        fs[a + pulse:a + pulse + flight] = 0.0
    m = compute_metrics(with_normal_force(run, fs), ideal)
    assert m["n_contacts"] == 4
    assert m["n_extra_impacts"] == 3
    assert m["peak_impact_force_N"] == pytest.approx(max(2.0, fs[(t >= t[i0]) & (t <= t[i0] + SETTLE_S)].max()))
    # A one-sample dip (9 ms < MIN_GAP_S) is not a bounce.
    fd = fn.copy()
    fd[i0 + 30] = 0.0
    assert compute_metrics(with_normal_force(run, fd), ideal)["n_extra_impacts"] == 0


def test_growing_oscillation_is_unstable_and_decaying_one_is_not(ideal, ideal9):
    run = RunData.from_ideal(ideal9)
    fn = run.force @ N
    t = run.t
    a, b = ideal.contact_intervals[0]
    a += SETTLE_S
    on = (t >= a) & (t < b)
    rate = math.log(4.0) / (b - a)  # amplitude x4 over the sustained window: RMS ratio ~2 >> 1.25
    osc = 0.5 * np.sin(2 * np.pi * 7.0 * (t - a))
    grow = fn + np.where(on, osc * np.exp(rate * (t - a)), 0.0)
    decay = fn + np.where(on, 2.0 * osc * np.exp(-rate * (t - a)), 0.0)
    mg = compute_metrics(with_normal_force(run, grow), ideal)
    md = compute_metrics(with_normal_force(run, decay), ideal)
    assert not mg["stable"] and "growing_oscillation" in mg["unstable_reasons"]
    assert mg["growth_ratio"] > 1.5
    assert md["stable"] and md["growth_ratio"] < 0.8


def test_chord_deviation_of_offset_path_is_the_offset(ideal, ideal9):
    run = RunData.from_ideal(ideal9)
    for d in (-1e-3, 1e-3):  # 1 mm off the face into the workspace, and 1 mm into the barrier
        shifted = RunData(t=run.t, x=run.x + d * N, force=run.force, x0=run.x0)
        m = compute_metrics(shifted, ideal)
        assert m["chord_rms_m"] == pytest.approx(1e-3, abs=1e-12)
        assert m["chord_max_abs_m"] == pytest.approx(1e-3, abs=1e-12)
        assert m["free_rms_error_m"] == pytest.approx(1e-3, abs=1e-5)


def test_threshold_follows_free_motion_noise(ideal, ideal9):
    run = RunData.from_ideal(ideal9)
    rng = np.random.default_rng(1)
    sigma = 0.1  # N: 3 sigma = 0.3 N > 10 LSB = 0.098 N, so the noise sets the threshold
    noisy = RunData(t=run.t, x=run.x, force=run.force + rng.normal(0.0, sigma, run.force.shape), x0=run.x0)
    m = compute_metrics(noisy, ideal)
    assert m["noise_sigma_N"] == pytest.approx(sigma, rel=0.15)  # ~150 samples: std error ~6 %
    assert m["contact_on_threshold_N"] == pytest.approx(3 * m["noise_sigma_N"])
    quiet = compute_metrics(run, ideal)
    assert quiet["contact_on_threshold_N"] == pytest.approx(10 * 40.0 / 4096)  # 10 LSB of 12 bits over +-20 N


def test_saturation_and_divergence_flagged(ideal, ideal9):
    run = RunData.from_ideal(ideal9)
    f = run.force.copy()
    f[run.t > 2.0] = [0.0, 20.0]  # full scale for 3 of the 5 s
    m = compute_metrics(RunData(t=run.t, x=run.x, force=f, x0=run.x0), ideal)
    assert "force_saturated" in m["unstable_reasons"] and not m["stable"]
    x = run.x.copy()
    x[run.t > 4.5] += [0.05, -0.05]  # 7 cm off the ideal at the end
    m2 = compute_metrics(RunData(t=run.t, x=x, force=run.force, x0=run.x0), ideal)
    assert m2["unstable_reasons"] == ["final_tracking_error"]
    x3 = run.x.copy()
    x3[run.t > 2.0] += [0.0, 0.006]  # 6 mm beyond the face: more than the joystick's 2 mm + pot LSB
    assert compute_metrics(RunData(t=run.t, x=x3, force=run.force, x0=run.x0), ideal)["unstable_reasons"] == \
        ["through_barrier"]
    x4 = run.x.copy()
    x4[-5:] = [-0.7, 0.0]  # farther than l1 + l2 = 0.6 m from the shoulder
    assert "beyond_reach" in compute_metrics(RunData(t=run.t, x=x4, force=run.force, x0=run.x0),
                                             ideal)["unstable_reasons"]


def test_contact_episodes_hysteresis_and_gap():
    t = np.arange(0.0, 0.2, 0.001)
    f = np.zeros_like(t)
    f[10:20] = 1.0
    f[20:25] = 0.6  # between off (0.5) and on (1.0 -> needs > 0.8 here): stays on
    f[40:50] = 1.0  # gap of 15 ms after the fall at 25: separate
    f[55:60] = 1.0  # 5 ms after the fall at 50: merged
    eps = contact_episodes(t, f, on_n=0.8, off_n=0.5, min_gap_s=MIN_GAP_S)
    assert eps == [(t[10], t[25]), (t[40], t[60])]
    with pytest.raises(ValueError, match="off_n"):
        contact_episodes(t, f, on_n=0.4, off_n=0.5, min_gap_s=MIN_GAP_S)


def test_bad_inputs_and_table(ideal, ideal9):
    run = RunData.from_ideal(ideal9)
    with pytest.raises(ValueError, match="RunData.force: expected 555 rows"):
        RunData(t=run.t, x=run.x, force=run.force[:-1], x0=run.x0)
    with pytest.raises(ValueError, match="RunData.t: must be strictly increasing"):
        RunData(t=run.t[::-1], x=run.x, force=run.force, x0=run.x0)
    with pytest.raises(ValueError, match="RunData.x: must be finite"):
        RunData(t=run.t, x=np.full_like(run.x, np.nan), force=run.force, x0=run.x0)
    with pytest.raises(ValueError, match="force_source"):
        compute_metrics(RunData(t=run.t, x=run.x, force=run.force, x0=run.x0), ideal, force_source="contact")
    m = compute_metrics(run, ideal)
    table = format_table({"fig3": m, "fig4": m})
    lines = table.splitlines()
    assert "fig3" in lines[0] and "fig4" in lines[0] and "ideal" in lines[0]
    assert any(line.startswith("extra impacts after first") for line in lines)
    assert len({len(line) for line in lines[:3]}) == 1  # fixed width
    # An ideal-only entry (as paper.py passes) fills the ideal column, not a column of its own.
    t2 = format_table({"ideal": ideal_metrics(ideal), "fig3": m})
    assert t2.splitlines()[0].split() == ["metric", "ideal", "fig3"]
    row = next(line for line in t2.splitlines() if line.startswith("excess impulse over ideal f_n"))
    assert f"{ideal.impacts[0][1]:.4f}" in row


def test_rig_constants_come_from_the_rig_configuration(ideal, ideal9):
    """The joystick LSB and full scale, the reach and T are the run's, not constants of the module."""
    run = RunData.from_ideal(ideal9)
    defaults = RigConstants.package_defaults()
    assert defaults.joystick_lsb_n == 40.0 / 4096 and defaults.joystick_full_scale_n == 20.0
    assert defaults.workspace_radius_m == pytest.approx(0.6) and defaults.cycle_s == T_CYCLE_S
    assert compute_metrics(run, ideal)["rig_constants"]["source"] == "package defaults (rig_sim)"
    rig = {"adc.joy_full_scale_n": 20.0, "adc.joy_bits": 8, "arm.l1_m": 0.3, "arm.l2_m": 0.3, "timing.cycle_s": 0.009}
    coarse = compute_metrics(run, ideal, rig=RigConstants.from_rig_params(rig))
    assert coarse["contact_on_threshold_N"] == pytest.approx(10 * 40.0 / 256)  # 10 LSB of 8 bits
    assert coarse["rig_constants"]["source"] == "bag"
    # A smaller full scale saturates the same force; a shorter arm is out of reach of the same path.
    small = RigConstants.from_rig_params({**rig, "adc.joy_full_scale_n": 1.0})
    assert "force_saturated" in compute_metrics(run, ideal, rig=small)["unstable_reasons"]
    short = RigConstants.from_rig_params({**rig, "arm.l1_m": 0.1, "arm.l2_m": 0.1})
    assert "beyond_reach" in compute_metrics(run, ideal, rig=short)["unstable_reasons"]
    # A configuration lacking a key takes the package default for it and says which.
    partial = RigConstants.from_rig_params({k: v for k, v in rig.items() if k != "adc.joy_bits"},
                                           defaults={"adc.joy_bits": 12})
    assert partial.joystick_lsb_n == 40.0 / 4096 and "package defaults for adc.joy_bits" in partial.source
    with pytest.raises(ValueError, match="adc.joy_bits"):
        RigConstants.from_rig_params({k: v for k, v in rig.items() if k != "adc.joy_bits"})
    with pytest.raises(ValueError, match="cycle_s"):
        RigConstants.from_rig_params({**rig, "timing.cycle_s": 0.0})
