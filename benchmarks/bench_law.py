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

from impedance_controller.params import default_model
from impedance_controller.arm_model import ArmModel
from impedance_controller.eq23 import BackwardDifference, Impedance, impedance_law

LSI11_CYCLE_S = 9e-3  # the paper's computational cycle, s


def eq23_numpy(q, qd, f_joy, x0, imp: Impedance, model: ArmModel, force_feedback: bool) -> np.ndarray:
    """Baseline: eq. 23 as docs/paper.md writes it (errata fixed), transcribed directly with numpy 2x2 arrays."""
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


# Arithmetic of the law on its usual (non-singular) path, counted from law.py: 129 additions,
# multiplications and divisions, and 6 sin/cos calls (about 25 flops each in libm): ~280 flops.
LAW_ARITH_OPS = 129
LAW_TRIG_CALLS = 6
LAW_FLOPS = LAW_ARITH_OPS + 25 * LAW_TRIG_CALLS


def _inv2(a: np.ndarray) -> np.ndarray:
    """Inverses of a stack of 2x2 matrices (N, 2, 2), closed form (LAPACK per 2x2 costs more)."""
    det = a[:, 0, 0] * a[:, 1, 1] - a[:, 0, 1] * a[:, 1, 0]
    out = np.empty_like(a)
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1] = (
        a[:, 1, 1] / det, -a[:, 0, 1] / det, -a[:, 1, 0] / det, a[:, 0, 0] / det)
    return out


def eq23_numpy_batch(q, qd, f_joy, x0, imp: Impedance, model: ArmModel) -> np.ndarray:
    """eq. 23 for N inputs at once ((N, 2) arrays, force feedback on), (N, 2) torques, N m.

    Vectorised, the interpreter's cost per evaluation vanishes: what is left approaches what the
    arithmetic itself costs on this machine (the floor the per-call law is compared with).
    """
    l1, l2 = model.l1_m, model.l2_m
    s1, c1, s2, c2 = np.sin(q[:, 0]), np.cos(q[:, 0]), np.sin(q[:, 1]), np.cos(q[:, 1])
    n = q.shape[0]
    J = np.empty((n, 2, 2))
    J[:, 0, 0], J[:, 0, 1], J[:, 1, 0], J[:, 1, 1] = -l1 * s1, -l2 * s2, l1 * c1, l2 * c2
    ic = model.i12_kgm2 * np.cos(q[:, 1] - q[:, 0])
    I = np.empty((n, 2, 2))
    I[:, 0, 0], I[:, 0, 1], I[:, 1, 0], I[:, 1, 1] = model.i11_kgm2, ic, ic, model.i22_kgm2
    si = model.i12_kgm2 * np.sin(q[:, 1] - q[:, 0])
    Cqd = np.column_stack([-si * qd[:, 1] ** 2, si * qd[:, 0] ** 2])
    Jdqd = np.column_stack([-l1 * c1 * qd[:, 0] ** 2 - l2 * c2 * qd[:, 1] ** 2,
                            -l1 * s1 * qd[:, 0] ** 2 - l2 * s2 * qd[:, 1] ** 2])
    x = np.column_stack([l1 * c1 + l2 * c2, l1 * s1 + l2 * s2])
    F = np.column_stack([c2 * f_joy[:, 0] - s2 * f_joy[:, 1], s2 * f_joy[:, 0] + c2 * f_joy[:, 1]])
    Iinv = _inv2(I)
    JT = np.swapaxes(J, 1, 2)
    Ma = _inv2(J @ Iinv @ JT)
    P = Ma @ np.linalg.inv(imp.M)
    u = (x0 - x) @ imp.K.T - np.einsum("ij,nj->ni", imp.B, np.einsum("nij,nj->ni", J, qd))
    v = (np.einsum("nij,nj->ni", P, u)
         + np.einsum("nij,nj->ni", Ma, np.einsum("nij,nj->ni", J @ Iinv, Cqd) - Jdqd)
         + F - np.einsum("nij,nj->ni", P, F))
    return np.einsum("nij,nj->ni", JT, v)


def _stat(t: np.ndarray) -> dict:
    return {"unit": "s", "n_samples": int(t.size), "median": float(np.median(t)),
            "p99": float(np.percentile(t, 99)), "max": float(t.max()), "min": float(t.min())}


BATCH = 32768  # inputs per batched evaluation: large enough that NumPy's per-call cost is < 1 %


def measure(n: int = 100_000, batch_repeats: int = 10) -> dict:
    """Every row of the table as figures (s per call) plus the baseline check and the arithmetic floor.

    Keys: impedance_law, impedance_law_tuple, impedance_law_no_ff, numpy_baseline,
    backward_difference, timer_overhead (each {unit, n_samples, median, p99, max, min});
    baseline_agreement (max |torque difference| N m) and arithmetic_floor (s per evaluation of the
    batched eq. 23 over BATCH inputs, median of batch_repeats batches).
    """
    model = default_model()
    imp = Impedance.isotropic(0.8, 3.0, 65.67)  # fig. 3
    rng = np.random.default_rng(0)
    # A pool of realistic inputs around the test task (tip near (0, 0.35) m), cycled through so the
    # branch predictor and caches see varying data; all outside the singular band.
    m = 1024
    qs = np.column_stack([0.62 + 0.3 * rng.standard_normal(4 * m), 2.52 + 0.3 * rng.standard_normal(4 * m)])
    # outside the damped band (where the law departs from the literal eq. 23 on purpose)
    qs = qs[[model.sigma_min(q) > 2 * model.singular_sigma_m for q in qs]][:m]
    m = len(qs)
    qds = rng.uniform(-3.0, 3.0, (m, 2))
    fs = rng.uniform(-5.0, 5.0, (m, 2))
    x0s = np.array([0.0, 0.35]) + rng.uniform(-0.1, 0.1, (m, 2))
    tq, tqd, tf, tx0 = ([tuple(r) for r in a.tolist()] for a in (qs, qds, fs, x0s))
    mask = 1023 if m == 1024 else None
    idx = (lambda k: k & 1023) if mask else (lambda k: k % m)

    # the baseline computes the same torque (rounding apart): otherwise the comparison means nothing
    law_t = np.array([impedance_law(qs[i], qds[i], fs[i], x0s[i], imp, True, model).torque for i in range(m)])
    worst = float(np.abs(law_t - np.array([eq23_numpy(qs[i], qds[i], fs[i], x0s[i], imp, model, True)
                                           for i in range(m)])).max())
    batch = eq23_numpy_batch(qs, qds, fs, x0s, imp, model)
    worst = max(worst, float(np.abs(law_t - batch).max()))
    reps = -(-BATCH // m)
    bq, bqd, bf, bx0 = (np.tile(a, (reps, 1))[:BATCH] for a in (qs, qds, fs, x0s))

    est = BackwardDifference(LSI11_CYCLE_S)
    rows = {
        "impedance_law": ("impedance_law, ndarray inputs",
                          lambda k: impedance_law(qs[idx(k)], qds[idx(k)], fs[idx(k)], x0s[idx(k)], imp, True, model)),
        "impedance_law_tuple": ("impedance_law, tuple inputs",
                                lambda k: impedance_law(tq[idx(k)], tqd[idx(k)], tf[idx(k)], tx0[idx(k)],
                                                        imp, True, model)),
        "impedance_law_no_ff": ("impedance_law, force feedback off",
                                lambda k: impedance_law(qs[idx(k)], qds[idx(k)], fs[idx(k)], x0s[idx(k)],
                                                        imp, False, model)),
        "numpy_baseline": ("NumPy transcription of eq. 23",
                           lambda k: eq23_numpy(qs[idx(k)], qds[idx(k)], fs[idx(k)], x0s[idx(k)], imp, model, True)),
        "backward_difference": ("BackwardDifference.update", lambda k: est.update(qs[idx(k)])),
        "timer_overhead": ("(empty call: timer overhead)", lambda k: None),
    }
    out: dict = {}
    for key, (label, fn) in rows.items():
        out[key] = dict(_stat(time_calls(fn, n)), label=label)
    bt = []
    for _ in range(batch_repeats):
        t0 = time.perf_counter()
        eq23_numpy_batch(bq, bqd, bf, bx0, imp, model)
        bt.append((time.perf_counter() - t0) / BATCH)
    out["arithmetic_floor"] = {"unit": "s", "n_samples": batch_repeats, "value": float(np.median(bt)),
                               "batch": BATCH, "label": f"eq. 23 batched over {BATCH} inputs (NumPy), per evaluation",
                               "flops_counted": LAW_FLOPS}
    out["baseline_agreement"] = {"unit": "N m", "n_samples": m, "value": worst,
                                 "label": "max |torque law - torque NumPy baseline (per call and batched)|"}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=100_000, help="calls per row (default 100000)")
    args = ap.parse_args()
    n = args.calls
    res = measure(n)
    print(f"# eq. 23 cost per call, {n} calls per row; {platform.python_implementation()} "
          f"{platform.python_version()}, numpy {np.__version__}, {platform.machine()}")
    print(f"# law vs NumPy baseline, max |torque difference| over {res['baseline_agreement']['n_samples']} inputs: "
          f"{res['baseline_agreement']['value']:.2e} N m")
    hdr = f"| {'what':36s} | {'median us':>10s} | {'p99 us':>9s} | {'9 ms / median':>13s} |"
    print(hdr)
    print("|" + "-" * 38 + "|" + "-" * 12 + "|" + "-" * 11 + "|" + "-" * 15 + "|")
    print(f"| {'LSI-11/23 (paper, one full cycle)':36s} | {LSI11_CYCLE_S * 1e6:10.0f} | {'':>9s} | {1.0:13.0f} |")
    for key in ("impedance_law", "impedance_law_tuple", "impedance_law_no_ff", "numpy_baseline",
                "backward_difference", "timer_overhead"):
        r = res[key]
        print(f"| {r['label']:36s} | {r['median'] * 1e6:10.2f} | {r['p99'] * 1e6:9.2f} | "
              f"{LSI11_CYCLE_S / r['median']:13.0f} |")
    fl = res["arithmetic_floor"]["value"]
    print(f"| {'eq. 23 batched (arithmetic floor)':36s} | {fl * 1e6:10.3f} | {'':>9s} | {LSI11_CYCLE_S / fl:13.0f} |")
    print(f"# ~{LAW_FLOPS} flops per evaluation; the per-call law costs "
          f"{res['impedance_law']['median'] / fl:.0f}x the batched floor (interpreter overhead, not arithmetic)")
    print("# target (issue): impedance_law median < 20 us; at 1 kHz that is < 2 % of a cycle")


if __name__ == "__main__":
    main()
