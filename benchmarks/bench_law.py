"""Cost per call of the impedance law (eq. 23, errata fixed) on this machine, against the LSI-11/23's 9 ms.

Prints a table: median and p99 over N calls (default 100 000) of
  - impedance_law with numpy-array inputs (what the node passes) and with tuple inputs,
  - a plain NumPy transcription of eq. 23 (np.array, np.linalg.inv, @), the baseline,
  - BackwardDifference.update, the other per-cycle core call.
Each call is timed alone with perf_counter_ns (timer overhead, also printed, is included).
GC stays enabled, as in the node, so p99 includes its pauses.

    .venv/bin/python benchmarks/bench_law.py [--calls 100000]
"""
from __future__ import annotations

import argparse
import platform
import time
from typing import Callable

import numpy as np

from impedance_controller.arm_model import ArmModel
from impedance_controller.law import BackwardDifference, Impedance, impedance_law

LSI11_CYCLE_S = 9e-3  # the paper's computational cycle, s


def eq23_numpy(q, qd, f_joy, x0, imp: Impedance, model: ArmModel, force_feedback: bool) -> np.ndarray:
    """Baseline: eq. 23 as paper-notes.md prints it, transcribed directly with numpy 2x2 arrays."""
    l1, l2 = model.l1_m, model.l2_m
    s1, c1, s2, c2 = np.sin(q[0]), np.cos(q[0]), np.sin(q[1]), np.cos(q[1])
    J = np.array([[-l1 * s1, -l2 * s2], [l1 * c1, l2 * c2]])
    ic = model.i12_kgm2 * np.cos(q[1] - q[0])
    I = np.array([[model.i11_kgm2, ic], [ic, model.i22_kgm2]])
    si = model.i12_kgm2 * np.sin(q[1] - q[0])
    Cqd = np.array([-si * qd[1] ** 2, si * qd[0] ** 2])
    Jdqd = np.array([-l1 * c1 * qd[0] ** 2 - l2 * c2 * qd[1] ** 2, -l1 * s1 * qd[0] ** 2 - l2 * s2 * qd[1] ** 2])
    x = np.array([l1 * c1 + l2 * c2, l1 * s1 + l2 * s2])
    F = np.array([[c2, -s2], [s2, c2]]) @ f_joy if force_feedback else np.zeros(2)
    Iinv = np.linalg.inv(I)
    Ma = np.linalg.inv(J @ Iinv @ J.T)
    P = Ma @ np.linalg.inv(imp.M)
    return (J.T @ P @ (imp.K @ (x0 - x) - imp.B @ (J @ qd))
            + J.T @ Ma @ (J @ Iinv @ Cqd - Jdqd)
            + J.T @ (np.eye(2) - P) @ F)


def time_calls(fn: Callable[[int], object], n: int) -> np.ndarray:
    """Per-call wall time, s, of fn(k) for k in range(n) (after a short warm-up)."""
    for k in range(min(n, 2000)):
        fn(k)
    out = np.empty(n)
    clock = time.perf_counter_ns
    for k in range(n):
        t0 = clock()
        fn(k)
        out[k] = clock() - t0
    return out * 1e-9


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=100_000, help="calls per row (default 100000)")
    args = ap.parse_args()
    n = args.calls

    model = ArmModel()
    imp = Impedance.isotropic(0.8, 3.0, 65.67)  # fig. 3
    rng = np.random.default_rng(0)
    # A pool of realistic inputs around the test task (tip near (0, 0.35) m), cycled through so the
    # branch predictor and caches see varying data; all outside the singular band.
    m = 1024
    qs = np.column_stack([0.62 + 0.3 * rng.standard_normal(4 * m), 2.52 + 0.3 * rng.standard_normal(4 * m)])
    # outside the damped band (where the law departs from the literal eq. 23 on purpose)
    qs = qs[[model.sigma_min(q) > 2 * model.singular_sigma_m for q in qs]][:m]
    qds = rng.uniform(-3.0, 3.0, (m, 2))
    fs = rng.uniform(-5.0, 5.0, (m, 2))
    x0s = np.array([0.0, 0.35]) + rng.uniform(-0.1, 0.1, (m, 2))
    tq, tqd, tf, tx0 = ([tuple(r) for r in a.tolist()] for a in (qs, qds, fs, x0s))

    # the baseline computes the same torque (rounding apart): otherwise the comparison means nothing
    worst = max(
        float(np.abs(impedance_law(qs[i], qds[i], fs[i], x0s[i], imp, True, model).torque
                     - eq23_numpy(qs[i], qds[i], fs[i], x0s[i], imp, model, True)).max())
        for i in range(m)
    )

    est = BackwardDifference(LSI11_CYCLE_S)
    rows = [
        ("impedance_law, ndarray inputs", lambda k: impedance_law(qs[k & 1023], qds[k & 1023], fs[k & 1023],
                                                                  x0s[k & 1023], imp, True, model)),
        ("impedance_law, tuple inputs", lambda k: impedance_law(tq[k & 1023], tqd[k & 1023], tf[k & 1023],
                                                                tx0[k & 1023], imp, True, model)),
        ("impedance_law, force feedback off", lambda k: impedance_law(qs[k & 1023], qds[k & 1023], fs[k & 1023],
                                                                      x0s[k & 1023], imp, False, model)),
        ("NumPy transcription of eq. 23", lambda k: eq23_numpy(qs[k & 1023], qds[k & 1023], fs[k & 1023],
                                                               x0s[k & 1023], imp, model, True)),
        ("BackwardDifference.update", lambda k: est.update(qs[k & 1023])),
        ("(empty call: timer overhead)", lambda k: None),
    ]

    print(f"# eq. 23 cost per call, {n} calls per row; {platform.python_implementation()} "
          f"{platform.python_version()}, numpy {np.__version__}, {platform.machine()}")
    print(f"# law vs NumPy baseline, max |torque difference| over {m} inputs: {worst:.2e} N m")
    hdr = f"| {'what':36s} | {'median us':>10s} | {'p99 us':>9s} | {'9 ms / median':>13s} |"
    print(hdr)
    print("|" + "-" * 38 + "|" + "-" * 12 + "|" + "-" * 11 + "|" + "-" * 15 + "|")
    print(f"| {'LSI-11/23 (paper, one full cycle)':36s} | {LSI11_CYCLE_S * 1e6:10.0f} | {'':>9s} | {1.0:13.0f} |")
    for name, fn in rows:
        t = time_calls(fn, n)
        med, p99 = float(np.median(t)), float(np.percentile(t, 99))
        print(f"| {name:36s} | {med * 1e6:10.2f} | {p99 * 1e6:9.2f} | {LSI11_CYCLE_S / med:13.0f} |")
    print("# target (issue): impedance_law median < 20 us; at 1 kHz that is < 2 % of a cycle")


if __name__ == "__main__":
    main()
