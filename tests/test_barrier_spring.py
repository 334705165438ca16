"""The barrier on a spring and damper (barrier.mount_*): the pymunk core against the analytic mount."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rig_sim.config import RigConfig
from rig_sim.mechanism import Mechanism, inverse_kinematics

K_E, M_E = 2000.0, 0.1  # N/m, kg: the mount of these tests (omega = 141 rad/s, 22.5 Hz)


def _mounted(k: float = K_E, b: float = 0.0, m: float = M_E, **extra) -> RigConfig:
    return RigConfig.default().replace({"barrier.mount_stiffness_npm": k, "barrier.mount_damping_nspm": b,
                                        "barrier.mount_mass_kg": m, **extra})


def _push_barrier(mech: Mechanism, force_n: float, steps: int, dt: float) -> np.ndarray:
    """Step the mechanism with zero motor torque and force_n pushing the barrier body into itself
    (along -normal); the deflection after each step, m."""
    nx, ny = mech.cfg.barrier_normal
    out = np.empty(steps)
    body = mech.barrier_body
    for i in range(steps):
        body.force = (-force_n * nx, -force_n * ny)  # pymunk clears forces after each step
        mech.step(dt, (0.0, 0.0))
        out[i] = mech.barrier_deflection_m()
    return out


def test_static_deflection_is_force_over_stiffness():
    cfg = _mounted(b=5.0)  # zeta = 0.18: settled to e^-40 within 1.5 s
    mech = Mechanism(cfg)
    dt = cfg.step_ns * 1e-9
    f = 3.0
    d = _push_barrier(mech, f, int(1.5 / dt), dt)
    assert d[-1] == pytest.approx(f / K_E, rel=1e-6)
    assert np.ptp(d[-400:]) < 1e-9  # at rest


def test_free_oscillation_frequency_and_decay():
    # released from a deflection: x(t) = x0 e^{-zeta w t} cos(w_d t); w = sqrt(k/m)
    for b in (0.0, 1.0):
        cfg = _mounted(b=b)
        mech = Mechanism(cfg)
        dt = cfg.step_ns * 1e-9
        mech.barrier_body.position = mech.barrier_body.position + 0.002 * np.array(cfg.barrier_normal) * -1.0
        x = _push_barrier(mech, 0.0, int(0.5 / dt), dt)
        t = (np.arange(x.size) + 1) * dt
        w = math.sqrt(K_E / M_E)
        zeta = b / (2.0 * math.sqrt(K_E * M_E))
        wd = w * math.sqrt(1.0 - zeta**2)
        # period from the downward zero crossings (linear interpolation)
        idx = np.nonzero((x[:-1] > 0) & (x[1:] <= 0))[0]
        tc = t[idx] + dt * x[idx] / (x[idx] - x[idx + 1])
        period = float(np.mean(np.diff(tc)))
        # symplectic Euler at w dt = 0.035: frequency error ~ (w dt)^2 / 24 = 5e-5
        assert period == pytest.approx(2.0 * math.pi / wd, rel=1e-3)
        peaks = x[np.nonzero((x[1:-1] > x[:-2]) & (x[1:-1] >= x[2:]))[0] + 1]
        decay = peaks[-1] / peaks[0]
        want = math.exp(-zeta * w * (len(peaks) - 1) * 2.0 * math.pi / wd)
        assert decay == pytest.approx(want, rel=2e-2, abs=1e-3)


def test_arm_pressing_the_mounted_barrier_deflects_it_by_f_over_k():
    # the tip, pressed by constant motor torques tau = J^T F, comes to rest on the mounted barrier:
    # the barrier's deflection times its stiffness, the joystick reading and J^-T tau along n agree
    cfg = _mounted(b=5.0, **{"arm.friction_coulomb_nm": 0.0, "barrier.friction": 1.0,
                             "initial.tip_m": [0.02, 0.398]})
    mech = Mechanism(cfg)
    dt = cfg.step_ns * 1e-9
    l1, l2 = cfg.arm.l1_m, cfg.arm.l2_m

    def jac(q: np.ndarray) -> np.ndarray:
        return np.array([[-l1 * math.sin(q[0]), -l2 * math.sin(q[1])], [l1 * math.cos(q[0]), l2 * math.cos(q[1])]])

    n_in = -np.array(cfg.barrier_normal)  # into the barrier
    q0 = np.array(inverse_kinematics(l1, l2, (0.02, 0.398)))
    tau = jac(q0).T @ (2.0 * n_in)
    mech.run(int(3.5 / dt), dt, (float(tau[0]), float(tau[1])))  # a slow mode (the dampers in series) settles
    st = mech.state()
    f_n = float(np.linalg.solve(jac(st.q).T, tau) @ n_in)
    c2, s2 = math.cos(st.q[1]), math.sin(st.q[1])
    f_joy = np.array((c2 * st.joystick_link2[0] - s2 * st.joystick_link2[1],
                      s2 * st.joystick_link2[0] + c2 * st.joystick_link2[1]))
    defl = mech.barrier_deflection_m()
    assert defl == pytest.approx(f_n / K_E, rel=1e-3)
    assert float(f_joy @ n_in) == pytest.approx(f_n, rel=1e-3)
    assert np.linalg.norm(st.qd) < 1e-4  # at rest


# sha256 of the float64 bytes of _rigid_run()'s (600, 10) array, produced once with the code from before the
# mount existed (718d95b^), on x86_64 Linux, numpy + pymunk of the venv:
#   git worktree add --detach /tmp/ref 718d95b^ && PYTHONPATH=/tmp/ref/src/rig_sim .venv/bin/python -c \
#     "<_rigid_run() below, with RigConfig.default_yaml_path -> /tmp/ref/src/rig_sim/config/rig_sim.yaml>"
# (a change of the rig's physics or of its default YAML made on purpose changes it: regenerate it the same way)
RIGID_BEFORE_MOUNT_SHA256 = "89aa55bed3c60d44e04d9d97df9fd4c64fd0413ee4bb05d56513d5383b8a00cf"


def _rigid_run(cfg: RigConfig) -> np.ndarray:
    """600 steps of 0.25 ms at tau = (0.3, -0.3) N m from the tip at (0, 0.39) m: the tip reaches the
    barrier (y = 0.4 m) at step 335 and presses on it; per step q, qd, tip, joystick_link2, impulse."""
    mech = Mechanism(cfg)
    assert mech.barrier_body is None and mech.barrier_deflection_m() == 0.0
    dt = cfg.step_ns * 1e-9
    rows = []
    for _ in range(600):
        mech.step(dt, (0.3, -0.3))
        st = mech.state()
        rows.append(np.concatenate([st.q, st.qd, st.tip, st.joystick_link2, mech.impulse_on_barrier]))
    return np.asarray(rows, dtype=np.float64)


def test_rigid_default_is_the_static_space_bit_for_bit():
    # mount_stiffness 0 = rigid: the other mount parameters change nothing, and the run is the one of the code
    # before the mount existed, to the bit
    import hashlib

    base = RigConfig.default().replace({"initial.tip_m": [0.0, 0.39]})
    other = base.replace({"barrier.mount_damping_nspm": 77.0, "barrier.mount_mass_kg": 3.0})
    run = _rigid_run(base)
    assert run[-1, 9] > 0.1 and np.count_nonzero(run[:, 9]) > 200  # it pressed on the barrier (impulse, N s)
    assert np.any(run[:, 6:8] != 0.0)  # the joystick felt it
    assert hashlib.sha256(run.tobytes()).hexdigest() == RIGID_BEFORE_MOUNT_SHA256
    assert np.array_equal(run, _rigid_run(other))


@pytest.mark.parametrize("over,match", [
    ({"barrier.mount_stiffness_npm": 1000.0, "barrier.mount_mass_kg": 0.0}, "mount_mass_kg"),
    ({"barrier.mount_stiffness_npm": 1e6, "barrier.mount_mass_kg": 0.1}, "physics step"),
    ({"barrier.mount_stiffness_npm": -1.0}, "mount_stiffness_npm"),
    ({"barrier.mount_damping_nspm": -0.5}, "mount_damping_nspm"),
])
def test_bad_mount_is_refused_with_a_reason(over, match):
    with pytest.raises(ValueError, match=match):
        RigConfig.default().replace(over)


def test_sweep_environment_axis_keeps_rigid_keys():
    from hogan_lab.stability.cells import Cell, cell_key, grid

    rigid = Cell("circle", True, 65.67, 3.0, 2.0)
    assert cell_key(rigid) == cell_key(Cell("circle", True, 65.67, 3.0, 2.0, env_k_npm=float("inf")))
    soft = Cell("circle", True, 65.67, 3.0, 2.0, env_k_npm=1000.0)
    assert soft.env_k_npm == 1000.0 and not soft.rigid and rigid.rigid
    keys = {cell_key(soft), cell_key(rigid), cell_key(Cell("circle", True, 65.67, 3.0, 2.0, env_k_npm=3000.0)),
            cell_key(soft, {"barrier.mount_mass_kg": 0.2})}
    assert len(keys) == 4
    # a rigid cell's key ignores the mount's (unused) mass and damping
    assert cell_key(rigid, {"barrier.mount_mass_kg": 0.2}) == cell_key(rigid)
    assert [c.env_k_npm for c in grid(("circle",), (True,), (65.67,), (3.0,), (2.0,), env_k=(0.0, 1000.0))] == [0.0,
                                                                                                              1000.0]
    with pytest.raises(ValueError, match="env_k_npm"):
        Cell("circle", True, 65.67, 3.0, 2.0, env_k_npm=-1.0)


def test_admittance_loses_the_stiff_mount_where_eq23_holds_it():
    # docs/laws.md's headline cell: K = 65.67 N/m, B = 3 N s/m, M/m_n = 2, no force feedback, the barrier on
    # 10 000 N/m: the admittance PD's delayed damping drives the oscillation the sampled analysis predicts
    # (|z| > 1 at its frequency), eq. 23 stays quiet; 3 s cover the circle's whole contact
    from hogan_lab.stability.sampled import OneDofLoop, eigenvalues
    from hogan_lab.stability.cells import Cell, analysis_params, cell_setup, run_cell

    rows = {law: run_cell(Cell("circle", False, 65.67, 3.0, 2.0, duration_s=3.0, env_k_npm=10000.0, law=law))
            for law in ("admittance", "eq23")}
    assert (rows["admittance"]["label"], rows["admittance"]["predicted"]) == ("chattering", "chattering")
    assert (rows["eq23"]["label"], rows["eq23"]["predicted"]) == ("stable", "stable")
    rig_cfg, ctrl_cfg, _, _, m_n, M = cell_setup(Cell("circle", False, 65.67, 3.0, 2.0, env_k_npm=10000.0,
                                                  law="admittance"))
    kw = analysis_params(rig_cfg.to_dict(), ctrl_cfg)
    lam = eigenvalues(OneDofLoop(m_n, M, 65.67, 3.0, False, True, law="admittance", **kw))[0]
    f_pred = abs(np.angle(lam)) / (2.0 * np.pi * rig_cfg.timing.cycle_s)
    assert abs(lam) > 1.0
    # the measured force spectrum's peak (bins of 1/(sustained window) ~ 0.4 Hz) at the predicted mode
    assert rows["admittance"]["force_peak_hz"] == pytest.approx(f_pred, abs=1.0)
