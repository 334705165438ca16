"""Cost per step of each control law of impedance_controller.laws, against eq. 23 called directly.

Prints a table: median and p99 over N steps (default 20 000) of impedance_law itself and of each
registry law's step (eq23, jt_pd, admittance) with numpy-array inputs (what the cycle passes), the
default parameters of config/impedance_controller.yaml. Each call is timed alone with perf_counter_ns;
GC stays enabled, as in the node.

    .venv/bin/python benchmarks/bench_laws.py [--calls 20000]
"""
from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from impedance_controller.eq23 import impedance_law
from impedance_controller.laws import LAWS
from impedance_controller.params import ControllerConfig, default_params


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--calls", type=int, default=20000)
    n = ap.parse_args(argv).calls
    rng = np.random.default_rng(1)
    q = np.array([1.2, 2.6]) + rng.uniform(-0.05, 0.05, (n, 2))
    qd = rng.uniform(-1, 1, (n, 2))
    f = rng.uniform(-3, 3, (n, 2))
    x0 = np.array([0.0, 0.38]) + rng.uniform(-0.01, 0.01, (n, 2))
    T = 0.009
    cases = {}
    base = ControllerConfig.from_params(default_params())
    cases["impedance_law (direct)"] = lambda k: impedance_law(q[k], qd[k], f[k], x0[k], base.impedance, True,
                                                              base.model)
    for name in LAWS:
        law = ControllerConfig.from_params({**default_params(), "law": name}).make_law()
        cases[f"{name}.step"] = (lambda lw: lambda k: lw.step(q[k], qd[k], f[k], x0[k], T))(law)
    clock = time.perf_counter_ns
    print(f"# bench_laws: {n} calls each; python {platform.python_version()}, load {os.getloadavg()[0]:.2f}")
    print("| law | median | p99 |")
    print("|---|---|---|")
    for name, fn in cases.items():
        for k in range(min(n, 2000)):
            fn(k)
        t = np.empty(n)
        for k in range(n):
            t0 = clock()
            fn(k)
            t[k] = clock() - t0
        print(f"| {name} | {np.median(t) * 1e-3:.1f} us | {np.percentile(t, 99) * 1e-3:.1f} us |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
