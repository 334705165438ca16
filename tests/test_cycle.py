"""The controller cycle core alone (impedance_controller.cycle): exact, no ROS, no clock.

Pairing by stamp in any arrival order, never a mix of two samples' readings, the realtime
deadline, stale and recovery, the velocity rule and its restarts, the clip, refused inputs, the
watchdog, parameter changes; and that the node and the embedded path use this one core.
"""
from __future__ import annotations

import dataclasses
import itertools
import math
import re

import numpy as np
import pytest

from impedance_controller.params import default_model
from impedance_controller.cycle import JOY, POTS, X0, ControllerCycle
from rig_bus.state_layout import STATE_FIELDS
from impedance_controller.eq23 import BackwardDifference, impedance_law
from impedance_controller.params import ControllerConfig, default_params

from helpers import REPO, T_NS, T_S  # noqa: E402
LIMIT = 8.5  # N m, the YAML's torque_limit_nm
DEADLINE = 0.006  # s, the YAML's input_deadline_s
MODEL = default_model()  # the defaults of config/impedance_controller.yaml


def cfg(**overrides) -> ControllerConfig:
    values = default_params()
    values.update(overrides)
    return ControllerConfig.from_params(values)


LOCK, RT = cfg(), cfg(mode="realtime")


def inputs(k: int):
    """Sample k: a slow wiggle round q = (0.5, 2.0) rad; joystick and x0 that differ per sample."""
    q = np.array([0.5 + 0.01 * math.sin(0.3 * k), 2.0 + 0.02 * math.cos(0.2 * k)])
    f = np.array([0.5 * math.sin(0.7 * k + 1.0), -0.3 + 0.4 * math.cos(0.9 * k)])
    x0 = MODEL.tip_position(q) + np.array([0.01, -0.005 * math.cos(0.05 * k)])
    return q, f, x0


def law(q, qd, f, x0, c: ControllerConfig = LOCK) -> np.ndarray:
    return np.clip(impedance_law(q, qd, f, x0, c.impedance, c.force_feedback, c.model).torque,
                   -c.torque_limit_nm, c.torque_limit_nm)


def qd(q, prev, period_s: float = T_S) -> np.ndarray:
    """The backward difference of the law module (wrapped), rad/s: the reference estimate."""
    bd = BackwardDifference(period_s)
    bd.update(prev)
    return bd.update(q)


def offer_all(cy, k, order=(POTS, JOY, X0), now_s=0.0, stamp=None, values=None):
    q, f, x0 = values if values is not None else inputs(k)
    v = {POTS: q, JOY: f, X0: x0}
    out = []
    for kind in order:
        out += cy.offer(kind, k * T_NS if stamp is None else stamp, v[kind], now_s)
    return out


# ---- pairing -----------------------------------------------------------------------------------------

@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_pairing_by_stamp_in_any_order_bit_exact(mode):
    c = cfg(mode=mode)
    cy = ControllerCycle(c)
    vel = BackwardDifference(T_S)
    orders = list(itertools.permutations((POTS, JOY, X0)))
    answers = []
    for k in range(30):
        got = offer_all(cy, k, orders[k % 6], now_s=k * T_S)
        assert len(got) == 1 and got[0].stamp_ns == k * T_NS, got  # answered exactly when complete
        q, f, x0 = inputs(k)
        np.testing.assert_array_equal(got[0].torque, law(q, vel.update(q), f, x0, c))
        answers += got
        # a repeat of any input of an answered sample gives nothing (the rig's resend)
        assert cy.offer(JOY, k * T_NS, f, k * T_S) == []
    assert cy.counts["cycles"] == 30 and cy.counts["repeats_ignored"] == 30
    assert cy.counts["samples_skipped"] == 0 and not cy.stale
    st = answers[-1].state
    assert st["stamp"] == 29 * T_NS * 1e-9 and st["stale"] == 0.0 and st["skipped"] == 0.0


def test_two_samples_interleaved_each_uses_its_own_readings():
    """Realtime: inputs of samples k and k+1 arrive mixed up; each torque uses its own sample's."""
    cy = ControllerCycle(RT)
    offer_all(cy, 0)  # sample 0 complete: the previous sample of the velocity estimate
    k = 1
    qa, fa, xa = inputs(k)
    qb, fb, xb = inputs(k + 1)
    a, b = k * T_NS, (k + 1) * T_NS
    seq = [(POTS, b, qb), (POTS, a, qa), (JOY, b, fb), (X0, a, xa), (JOY, a, fa), (X0, b, xb)]
    out = []
    for kind, s, v in seq:
        out += cy.offer(kind, s, v, 0.001)
    assert [x.stamp_ns for x in out] == [a, b]
    q0 = inputs(0)[0]
    np.testing.assert_array_equal(out[0].torque, law(qa, qd(qa, q0), fa, xa, RT))
    np.testing.assert_array_equal(out[1].torque, law(qb, qd(qb, qa), fb, xb, RT))
    # the mix (sample k+1's pots with sample k's joystick) would have given another torque
    assert np.max(np.abs(law(qb, qd(qb, qa), fa, xb, RT) - out[1].torque)) > 1e-3


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_joystick_of_k_never_used_with_pots_of_k_plus_1(mode):
    """Sample k's joystick comes only after sample k+1 is complete: k gets no torque, k+1 uses its own."""
    c = cfg(mode=mode, input_deadline_s=10.0)
    cy = ControllerCycle(c)
    offer_all(cy, 0)
    q1, f1, x1 = inputs(1)
    q2, f2, x2 = inputs(2)
    assert cy.offer(POTS, T_NS, q1, 0.0) == [] and cy.offer(X0, T_NS, x1, 0.0) == []
    out = offer_all(cy, 2, now_s=0.001)
    stamps = [a.stamp_ns for a in out]
    if mode == "realtime":  # superseded: a state-only answer for sample 1, then sample 2
        assert stamps == [T_NS, 2 * T_NS] and out[0].torque is None
        assert out[0].state == {"stamp": T_NS * 1e-9, "skipped": 1.0, "stale": 0.0}
        assert cy.counts["samples_superseded"] == 1 and cy.counts["samples_incomplete"] == 0
    else:  # the rig gave up on sample 1 (no state message in lockstep)
        assert stamps == [2 * T_NS]
    assert cy.counts["samples_skipped"] == 1
    # sample 2 is the first complete sample after a gap of two cycles: q' = 0
    np.testing.assert_array_equal(out[-1].torque, law(q2, np.zeros(2), f2, x2, c))
    assert cy.offer(JOY, T_NS, f1, 0.002) == []  # sample 1's joystick, late: ignored
    assert cy.counts["repeats_ignored"] == 1 and cy.counts["cycles"] == 2


def test_refused_input_counts_as_arrival_not_as_reading():
    cy = ControllerCycle(LOCK)
    q, f, x0 = inputs(0)
    assert cy.offer(POTS, 0, q) == [] and cy.offer(JOY, 0, None) == [] and cy.offer(X0, 0, x0) == []
    assert cy.offer(JOY, 0, f)[0].stamp_ns == 0  # a valid copy (a resend) completes it
    # realtime: a refused reading starts the sample's deadline
    cy = ControllerCycle(RT)
    assert cy.offer(JOY, T_NS, None, 1.0) == []
    assert cy.next_deadline() == pytest.approx(1.0 + DEADLINE)
    (a,) = cy.expire(1.0 + DEADLINE)
    assert a.torque is None and a.state["skipped"] == 1.0 and cy.counts["samples_incomplete"] == 1
    with pytest.raises(ValueError, match="kind"):
        cy.offer("clock", 0, q)


# ---- realtime deadline -------------------------------------------------------------------------------

def test_deadline_from_first_arrival():
    cy = ControllerCycle(RT)
    q, f, x0 = inputs(0)
    assert cy.next_deadline() is None
    assert cy.offer(POTS, 0, q, 100.0) == [] and cy.offer(JOY, 0, f, 100.001) == []
    assert cy.next_deadline() == 100.0 + DEADLINE  # from the first input, not the last
    assert cy.expire(100.0 + DEADLINE - 1e-6) == []
    (a,) = cy.expire(100.0 + DEADLINE)
    assert a.stamp_ns == 0 and a.torque is None and a.state == {"stamp": 0.0, "skipped": 1.0, "stale": 0.0}
    assert cy.next_deadline() is None
    assert cy.counts["samples_incomplete"] == 1 and cy.counts["samples_skipped"] == 1
    assert cy.offer(X0, 0, x0, 100.006) == []  # its x0, after the deadline: ignored
    assert cy.counts["repeats_ignored"] == 1 and cy.counts["cycles"] == 0
    # a complete sample within the deadline is answered at once; expire has nothing to do
    out = offer_all(cy, 1, now_s=100.009)
    assert [a.stamp_ns for a in out] == [T_NS] and cy.expire(101.0) == []
    # only expire() gives up: an input that completes an overdue sample before it is taken
    q2, f2, x2 = inputs(2)
    assert cy.offer(POTS, 2 * T_NS, q2, 100.018) == [] and cy.offer(JOY, 2 * T_NS, f2, 100.018) == []
    assert cy.offer(POTS, 3 * T_NS, inputs(3)[0], 100.027) == []  # sample 3 begins; 2 is overdue
    (a,) = cy.offer(X0, 2 * T_NS, x2, 100.0275)
    assert a.stamp_ns == 2 * T_NS and a.state["stale"] == 0.0
    (b,) = cy.expire(100.027 + DEADLINE)  # sample 3, at its own deadline
    assert b.stamp_ns == 3 * T_NS and b.torque is None
    # lockstep never expires anything
    lk = ControllerCycle(LOCK)
    lk.offer(POTS, 0, q, 0.0)
    assert lk.expire(1e9) == [] and lk.next_deadline() is None


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_stale_after_stale_cycles_and_recovery(mode):
    c = cfg(mode=mode)
    cy = ControllerCycle(c)
    q, f, x0 = np.array([0.5, 2.0]), np.array([0.4, -0.2]), np.array([0.02, 0.3])
    t = 0.0
    offer_all(cy, 0, values=(q, f, x0), now_s=t)
    skipped = 0
    for k in range(1, 4):  # x0 stops: three samples given up
        t = k * T_S
        assert cy.offer(POTS, k * T_NS, q, t) == [] and cy.offer(JOY, k * T_NS, f, t) == []
        if mode == "realtime":
            out = cy.expire(t + DEADLINE)
            assert [(a.stamp_ns, a.state["skipped"]) for a in out] == [(k * T_NS, 1.0)]
        skipped = k
        assert not cy.stale or k == 3
    if mode == "lockstep":
        assert not cy.stale  # the third one is known given up only when a newer stamp comes
    for k in range(4, 7):  # stale: each sample answered at once on its pots, zero torque
        out = cy.offer(POTS, k * T_NS, q, k * T_S)
        assert cy.stale
        assert [a.stamp_ns for a in out] == [k * T_NS], out
        np.testing.assert_array_equal(out[0].torque, [0.0, 0.0])
        assert out[0].state["stale"] == 1.0 and out[0].state["skipped"] == 0.0
        assert cy.offer(JOY, k * T_NS, f, k * T_S) == []  # fills the answered sample, no new answer
    assert cy.counts["samples_skipped"] == skipped and cy.counts["zero_torque_stale"] == 3
    # x0 comes back, for the sample just answered: the data are back
    assert cy.offer(X0, 6 * T_NS, x0, 6 * T_S) == [] and not cy.stale
    (a,) = offer_all(cy, 7, values=(q, f, x0), now_s=7 * T_S)
    # the previous complete sample is 0 (the stale answers do not feed the estimate): q' = 0
    np.testing.assert_array_equal(a.torque, law(q, np.zeros(2), f, x0, c))
    assert a.state["stale"] == 0.0


def test_watchdog_zero_torque_without_pots_only():
    cy = ControllerCycle(RT)
    window = 3 / RT.rate_hz
    (a,) = cy.watchdog(0.0, 123)  # no pots ever
    assert a.stamp_ns == 123 and np.array_equal(a.torque, [0.0, 0.0]) and a.state["stale"] == 1.0 and cy.stale
    (a,) = offer_all(cy, 0, now_s=1.0)  # a sample stamped before the watchdog's: still answered
    assert a.state["stale"] == 0.0 and not cy.stale
    assert cy.watchdog(1.0 + window, 10**12) == []
    assert len(cy.watchdog(1.0 + window + 1e-6, 10**12)) == 1 and cy.stale
    (a,) = offer_all(cy, 1, now_s=1.1)  # pots back: answered by the law
    assert a.state["stale"] == 0.0 and not cy.stale
    assert ControllerCycle(LOCK).watchdog(1e9, 0) == []  # lockstep: the rig's watchdog only



def test_stale_logged_once_per_episode_and_when_it_ends():
    """After a realtime rig has ended the watchdog answers zero torque every cycle: one warning as the
    episode begins (not one per answer or per second), one info line when control resumes; each new
    episode warns again. Lockstep's stale episodes alike."""
    lines: list[tuple[str, str]] = []
    cy = ControllerCycle(RT, log=lambda level, msg, throttle: lines.append((level, msg)))
    offer_all(cy, 0, now_s=0.0)
    assert lines == []
    window = 3 / RT.rate_hz
    for episode in range(2):
        t0 = 0.1 + episode * 100.0
        zeros = [cy.watchdog(t0 + window + i * T_S, 10**12 + i) for i in range(1, 400)]  # 3.6 s of cycles
        assert all(len(z) == 1 and z[0].state["stale"] == 1.0 for z in zeros)
        warns = [m for lv, m in lines if lv == "warning"]
        assert len(warns) == episode + 1, lines
        assert "no valid A/D sample for 3 cycles" in warns[-1] and "zero torque" in warns[-1]
        (a,) = offer_all(cy, 1 + episode, now_s=t0 + 50.0)  # pots back
        assert a.state["stale"] == 0.0
        infos = [m for lv, m in lines if lv == "info"]
        assert len(infos) == episode + 1 and "control resumed" in infos[-1], lines
    assert cy.counts["zero_torque_stale"] == 2 * 399  # counted, every one

    lines.clear()
    lk = ControllerCycle(LOCK, log=lambda level, msg, throttle: lines.append((level, msg)))
    q, f, x0 = inputs(0)
    offer_all(lk, 0)
    for k in range(1, 60):  # x0 stops: stale after 3 given up, then answered at once, zero torque
        lk.offer(POTS, k * T_NS, q)
        lk.offer(JOY, k * T_NS, f)
    assert lk.stale and [lv for lv, _ in lines] == ["warning"], lines
    offer_all(lk, 60)
    assert not lk.stale and [lv for lv, _ in lines] == ["warning", "info"], lines

# ---- the velocity rule -----------------------------------------------------------------------------

def test_velocity_rule_restarts_and_never_stamp_differences():
    c = cfg(mode="realtime", input_deadline_s=10.0)
    cy = ControllerCycle(c)
    # stamps of complete samples (ns) -> whether q' is the difference with the previous one
    half = T_NS // 2
    plan = [(0, False), (T_NS, True), (2 * T_NS + half, True),  # exactly T/2 late: still the next sample
            (3 * T_NS + half + half + 1, False),  # T + T/2 + 1 ns after: a restart
            (4 * T_NS + 2 * half, True), (6 * T_NS + 2 * half, False),  # 2 T: a restart
            (7 * T_NS + 2 * half - half, True)]  # T/2 early: the next sample
    prev = None
    for i, (s, diff) in enumerate(plan):
        q, f, x0 = inputs(i)
        (a,) = offer_all(cy, 0, stamp=s, values=(q, f, x0))
        w = qd(q, prev) if diff else np.zeros(2)  # divided by the nominal T, never by the stamps' gap
        np.testing.assert_array_equal(a.torque, law(q, w, f, x0, c), err_msg=f"sample {i} at {s} ns")
        prev = q


def test_velocity_period_change_keeps_previous_sample_and_mode_change_resets():
    cy = ControllerCycle(LOCK)
    q0, f0, x00 = inputs(0)
    offer_all(cy, 0)
    c2 = cfg(velocity_period_s=0.01)
    cy.set_config(c2)
    q1, f1, x01 = inputs(1)
    (a,) = offer_all(cy, 1)
    np.testing.assert_array_equal(a.torque, law(q1, qd(q1, q0, 0.01), f1, x01, c2))
    cy.set_config(cfg(mode="realtime", velocity_period_s=0.01))  # mode change: start afresh
    (a,) = offer_all(cy, 0, now_s=5.0)  # stamp 0 again: no longer "already answered"
    np.testing.assert_array_equal(a.torque, law(q0, np.zeros(2), f0, x00, c2))


def test_parameter_change_takes_effect_at_the_next_cycle():
    cy = ControllerCycle(LOCK)
    offer_all(cy, 0)
    new = cfg(K=[120.0, 10.0, 10.0, 80.0], force_feedback=False)
    cy.offer(POTS, T_NS, inputs(1)[0])
    cy.set_config(new)  # between two inputs of one sample: the answer uses the new parameters
    cy.offer(JOY, T_NS, inputs(1)[1])
    (a,) = cy.offer(X0, T_NS, inputs(1)[2])
    q1, f1, x1 = inputs(1)
    np.testing.assert_array_equal(a.torque, law(q1, qd(q1, inputs(0)[0]), f1, x1, new))
    with pytest.raises(ValueError, match="cfg"):
        cy.set_config({"K": 1})


# ---- clip, law errors, state -----------------------------------------------------------------------

def test_clip_to_torque_limit_and_state_fields():
    cy = ControllerCycle(LOCK)
    q, f, _ = inputs(0)
    far = MODEL.tip_position(q) + np.array([5.0, -5.0])  # 7 m from the tip: K e is hundreds of N
    (a,) = offer_all(cy, 0, values=(q, f, far))
    raw = impedance_law(q, np.zeros(2), f, far, LOCK.impedance, True, MODEL)
    assert np.max(np.abs(raw.torque)) > LIMIT
    np.testing.assert_array_equal(a.torque, np.clip(raw.torque, -LIMIT, LIMIT))
    assert a.clipped and cy.counts["clipped"] == 1 and np.max(np.abs(a.torque)) == LIMIT
    st = a.state
    np.testing.assert_array_equal([st["x"], st["y"]], raw.x)
    np.testing.assert_array_equal([st["fx"], st["fy"]], raw.force_base)
    np.testing.assert_array_equal([[st["ma11"], st["ma12"]], [st["ma21"], st["ma22"]]], raw.m_actual)
    np.testing.assert_array_equal([[st["g11"], st["g12"]], [st["g21"], st["g22"]]], raw.ff_gain)
    assert st["singular"] == 0.0 and 0.0 < st["compute_time"] < 1.0
    assert sorted(st) == sorted(STATE_FIELDS)  # every field of the node's message
    # the numbers behind the state (the embedded path reads them without the message): the law's, the torque raw
    assert a.law_values[2:] == tuple(raw.x.tolist() + raw.xdot.tolist() + raw.force_base.tolist()
                                     + raw.m_actual.ravel().tolist() + raw.ff_gain.ravel().tolist())
    assert a.torque_values == tuple(a.torque.tolist())
    (b,) = offer_all(cy, 1)
    assert not b.clipped and cy.counts["clipped"] == 1


def test_singular_flag_and_law_error():
    cy = ControllerCycle(LOCK)
    q = np.array([0.3, 0.3])  # links parallel: sigma_min(J) = 0
    (a,) = offer_all(cy, 0, values=(q, np.zeros(2), np.array([0.5, 0.2])))
    assert a.state["singular"] == 1.0 and np.all(np.isfinite(a.torque))
    logs = []
    cy = ControllerCycle(LOCK, log=lambda lvl, msg, thr: logs.append((lvl, msg, thr)))
    (a,) = offer_all(cy, 0, values=(inputs(0)[0], np.zeros(2), np.array([1e308, 1e308])))  # overflows
    np.testing.assert_array_equal(a.torque, [0.0, 0.0])
    assert cy.counts["law_errors"] == 1 and cy.counts["cycles"] == 0 and a.state["stale"] == 0.0
    assert math.isnan(a.state.get("x", math.nan)) and logs and logs[0][0] == "error" and logs[0][2]


def test_bad_config_refused():
    with pytest.raises(ValueError, match="cfg"):
        ControllerCycle(None)
    with pytest.raises(ValueError, match="input_deadline_s"):
        cfg(input_deadline_s=0.0)
    with pytest.raises(ValueError, match="realtime_priority"):
        cfg(realtime_priority=100)
    with pytest.raises(ValueError, match="realtime_priority"):
        cfg(realtime_priority=1.5)


# ---- one core: the embedded path uses it; no second copy -----------------------------------------

def test_embedded_path_drives_the_core(monkeypatch):
    import hogan_lab.stability.inprocess as emb

    calls = []

    class Spy(ControllerCycle):
        def offer(self, kind, stamp_ns, value, now_s=0.0):
            calls.append(kind)
            return super().offer(kind, stamp_ns, value, now_s)

        def offer_sample(self, stamp_ns, q, f, x0, now_s=0.0):
            calls.append(stamp_ns)
            return super().offer_sample(stamp_ns, q, f, x0, now_s)

    monkeypatch.setattr(emb, "ControllerCycle", Spy)
    rc, cc, prof = emb.configs()
    run = emb.run_embedded(rc, cc, prof, 0.1)
    # one call a sample, each taken by the core's shortcut (no per-input offer needed in lockstep order)
    assert run.t.size == 12 and calls == [k * T_NS for k in range(12)]
    # and its torques are the core's: replay the run's inputs through a fresh cycle
    cy = ControllerCycle(cc)
    for k in range(run.t.size):
        (a,) = offer_all(cy, k, values=(run.q[k], run.f_joystick[k], run.x0[k]))
        np.testing.assert_array_equal(a.torque, run.torque[k])


def _seen(cy, answers):
    """What a cycle did: its answers (stamp, torque, state without the law's compute time, clipped),
    its counts and its stale flags."""
    rows = [(a.stamp_ns, a.torque_values, {k: v for k, v in a.state.items() if k != "compute_time"}, a.clipped)
            for a in answers]
    return rows, dict(cy.counts), cy.stale, cy._stale, cy._no_pots


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_offer_sample_is_the_three_offers(mode):
    """offer_sample(s, q, f, x0) gives what offer(POTS), offer(JOY), offer(X0) give, in answers, counts and
    state, on a stream with everything its shortcut must leave to offer: inputs already pending, gaps,
    repeats, refused readings, stale episodes and their recovery, a stream restarted from zero, the
    watchdog."""
    import random

    rng = random.Random(7)
    c = cfg(mode=mode, stale_cycles=3)
    logs_a, logs_b = [], []
    per_input = []

    class Counted(ControllerCycle):
        def offer(self, *args, **kw):
            per_input.append(args[0])
            return super().offer(*args, **kw)

    a = Counted(c, log=lambda *m: logs_a.append(m))
    b = ControllerCycle(c, log=lambda *m: logs_b.append(m))
    k = shortcuts = 0
    for step in range(600):
        r = rng.random()
        if r < 0.55:
            k += 1
        elif r < 0.65:
            k += rng.randint(2, 6)  # a gap
        elif r < 0.70:
            k = max(k - 1, 0)  # a repeat of an older sample
        if step in (300, 450):
            k = 0  # the rig restarted from t = 0
        q, f, x0 = inputs(k)
        vals = [q, f, x0]
        if rng.random() < 0.1 or step % 100 < 8:  # now and then, and in bursts (stale episodes)
            vals[rng.randrange(3)] = None  # a refused message
        now = step * 0.009
        if rng.random() < 0.2:  # one input of this sample arrives on its own first (both cycles alike)
            i = rng.randrange(3)
            one = (POTS, JOY, X0)[i]
            assert _seen(a, a.offer(one, k * T_NS, vals[i], now)) == _seen(b, b.offer(one, k * T_NS, vals[i], now))
        if mode == "realtime" and rng.random() < 0.1:
            assert _seen(a, a.expire(now + 0.01)) == _seen(b, b.expire(now + 0.01))
            assert _seen(a, a.watchdog(now + 0.5, k * T_NS)) == _seen(b, b.watchdog(now + 0.5, k * T_NS))
        before = len(per_input)
        got = a.offer_sample(k * T_NS, *vals, now_s=now)
        shortcuts += len(per_input) == before
        want = []
        for kind, v in zip((POTS, JOY, X0), vals):
            want += b.offer(kind, k * T_NS, v, now)
        assert _seen(a, got) == _seen(b, want), step
    assert logs_a == logs_b
    assert shortcuts > 50 and a.counts["cycles"] > 80 and a.counts["samples_skipped"] > 20
    assert a.counts["zero_torque_stale"] > 0 and a.counts["stream_restarts"] > 0 and a.counts["repeats_ignored"] > 0


def test_no_second_copy_of_the_cycle():
    """The law and the velocity estimate are called by the core only (src/ and lab/): eq. 23 by its
    registry entry (laws.py), the velocity estimate by the cycle."""
    core = REPO / "src/impedance_controller/impedance_controller/cycle.py"
    law_py = REPO / "src/impedance_controller/impedance_controller/eq23.py"
    laws_py = REPO / "src/impedance_controller/impedance_controller/laws.py"
    pattern = re.compile(r"\b(impedance_law|BackwardDifference)\s*\(")
    assert not re.search(r"\bimpedance_law\s*\(", core.read_text())  # the cycle runs whichever law cfg names
    offenders = []
    for root in (REPO / "src", REPO / "lab"):
        for p in root.rglob("*.py"):
            if p in (core, law_py, laws_py) or "build" in p.parts or "install" in p.parts:
                continue
            if pattern.search(p.read_text()):
                offenders.append(str(p.relative_to(REPO)))
    assert offenders == [], offenders


def test_answer_is_frozen():
    cy = ControllerCycle(LOCK)
    (a,) = offer_all(cy, 0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.torque = None


def test_a_topic_lagging_more_than_a_second_is_late_not_a_new_stream():
    """Each topic arrives in order, but one may fall behind the others (a loaded reader, a deep queue):
    its old inputs, even 2 s old, are late inputs, ignored; no stamp is answered twice (seen in
    test_fuzz when the restart was judged against the newest answered sample)."""
    cy = ControllerCycle(cfg())
    n = 300  # 2.7 s
    answered = []
    for k in range(n):  # pots and x0 in time, the joystick's reader stalled: every sample stale or skipped
        q, _, x0 = inputs(k)
        answered += [a.stamp_ns for a in cy.offer(POTS, k * T_NS, q) + cy.offer(X0, k * T_NS, x0)]
    for k in range(n):  # then the joystick's queue, in order, 2.7 s behind
        answered += [a.stamp_ns for a in cy.offer(JOY, k * T_NS, inputs(k)[1])]
    assert cy.counts["stream_restarts"] == 0
    assert len(answered) == len(set(answered)) and answered == sorted(answered)
    (a,) = offer_all(cy, n)  # and the next sample is answered as usual
    assert a.stamp_ns == n * T_NS and a.torque is not None


@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_a_stream_restarted_from_zero_is_answered(mode):
    """The rig restarted from t = 0 (or a stray stamp far ahead was taken): a stamp more than 1 s
    before the newest sample starts the pairing afresh; anything less far back stays ignored."""
    c = cfg(mode=mode)
    cy = ControllerCycle(c)
    n = 150  # 1.35 s of samples
    for k in range(n):
        (a,) = offer_all(cy, k, now_s=k * T_S)
    late = (n - 1) * T_NS - 1_000_000_000  # exactly 1 s back: still a late input, ignored
    assert cy.offer(POTS, late, inputs(0)[0], 2.0) == [] and cy.counts["repeats_ignored"] == 1
    q, f, x0 = inputs(0)
    (a,) = offer_all(cy, 0, now_s=2.0)  # a new run from t = 0
    np.testing.assert_array_equal(a.torque, law(q, np.zeros(2), f, x0, c))  # q' restarts
    (b,) = offer_all(cy, 1, now_s=2.009)
    q1, f1, x1 = inputs(1)
    np.testing.assert_array_equal(b.torque, law(q1, qd(q1, q), f1, x1, c))
    assert cy.counts["stream_restarts"] == 1 and cy.counts["cycles"] == n + 2
