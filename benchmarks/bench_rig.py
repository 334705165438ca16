"""Benchmark of the simulated rig: simulated seconds per wall second.

    .venv/bin/python benchmarks/bench_rig.py [--sim-s 3] [--node-sim-s 2] [--no-node]

Rows: the rig core alone (sample, truth, command, advance_cycle per cycle; a PD on the pots
pressing the tip into the barrier, so the contact is active) at the default physics step and
2x, 4x finer; then the rig_sim node in lockstep (subprocess) against a trivial in-process
responder that answers each sample with a torque. Target: the core >= 20x real time.
"""
from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from rig_bus import topics
from rig_bus.stamp import to_ns
from rig_sim.config import RigConfig
from rig_sim.rig import Rig


def bench_core(cfg: RigConfig, sim_s: float) -> float:
    """Simulated s per wall s of the core over sim_s of simulated time."""
    rig = Rig(cfg)
    goal = np.array([0.05, 0.43])  # beyond the barrier: free motion, impact, then pressing
    n = int(round(sim_s / cfg.timing.cycle_s))
    t0 = time.perf_counter()
    for _ in range(n):
        s = rig.sample()
        tr = rig.truth()
        q = s.q
        jt = np.array([[-0.3 * math.sin(q[0]), 0.3 * math.cos(q[0])], [-0.3 * math.sin(q[1]), 0.3 * math.cos(q[1])]])
        rig.command(jt @ (40.0 * (goal - tr.link_end)), sample_t=s.t)
        rig.advance_cycle()
    return n * cfg.timing.cycle_s / (time.perf_counter() - t0)


def bench_node(sim_s: float) -> tuple[float, int]:
    """Simulated s per wall s of the rig_sim node in lockstep against a trivial responder."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from hogan_lab.base.rosenv import lease_domain, ros_env

    qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=100)
    with lease_domain() as lease:
        os.environ["ROS_DOMAIN_ID"] = str(lease.domain_id)
        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        ctx = rclpy.context.Context()
        rclpy.init(context=ctx)
        node = Node("bench_responder", context=ctx)
        pub = node.create_publisher(Float64MultiArray, topics.TORQUE_CMD, qos)
        seen: dict[int, float] = {}

        def on_pots(m: JointState) -> None:
            k = to_ns(m.header.stamp)
            if k not in seen:
                seen[k] = time.perf_counter()
                pub.publish(Float64MultiArray(data=[0.5 - 0.5 * m.position[0], 2.4 - m.position[1]]))

        node.create_subscription(JointState, topics.JOINT_POTS, on_pots, qos)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        exe = Path(sys.executable).parent / "rig_sim"
        proc = subprocess.Popen([str(exe), "--ros-args", "-p", "autostart:=true", "-p", f"duration_s:={sim_s}"],
                                env=ros_env(lease.domain_id), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            while proc.poll() is None:
                ex.spin_once(timeout_sec=0.01)
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
            ex.shutdown()
            node.destroy_node()
            rclpy.try_shutdown(context=ctx)
    times = sorted(seen.values())
    if len(times) < 2:
        return float("nan"), len(times)
    # from the first sample to the last: excludes process start-up and discovery
    return (len(times) - 1) * 0.009 / (times[-1] - times[0]), len(times)


def measure_core(sim_s: float = 3.0, repeats: int = 3) -> dict:
    """The core at the default step and 2x, 4x finer: figures core_1x/2x/4x (sim s per wall s over
    `repeats` runs of sim_s each) and physics_per_cycle (wall s per cycle at the default step)."""
    base = RigConfig.default()
    n0 = base.physics.substeps
    out: dict = {}
    for mult in (1, 2, 4):
        cfg = base.replace({"physics.substeps": n0 * mult})
        xs = [bench_core(cfg, sim_s) for _ in range(repeats)]
        out[f"core_{mult}x"] = {"unit": "sim s / wall s", "n_samples": repeats, "median": float(np.median(xs)),
                                "min": float(min(xs)), "max": float(max(xs)), "substeps": n0 * mult,
                                "step_s": cfg.step_ns * 1e-9, "sim_s_each": sim_s}
        if mult == 1:
            per = [base.timing.cycle_s / x for x in xs]
            out["physics_per_cycle"] = {"unit": "s", "n_samples": repeats, "median": float(np.median(per)),
                                        "max": float(max(per)), "cycle_s": base.timing.cycle_s,
                                        "label": "sample + truth + command + advance_cycle, per cycle"}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sim-s", type=float, default=3.0, help="simulated seconds per core row")
    ap.add_argument("--node-sim-s", type=float, default=2.0, help="simulated seconds of the node row")
    ap.add_argument("--no-node", action="store_true", help="skip the node row")
    args = ap.parse_args()
    base = RigConfig.default()
    n0 = base.physics.substeps
    rows = []
    for mult in (1, 2, 4):
        cfg = base.replace({"physics.substeps": n0 * mult})
        rows.append((f"core, {n0 * mult} steps/cycle (dt {cfg.step_ns / 1e6:.4g} ms)", bench_core(cfg, args.sim_s)))
    if not args.no_node:
        x, n = bench_node(args.node_sim_s)
        rows.append((f"node lockstep + responder ({n} samples)", x))
    print(f"{'what':<48} {'sim s / wall s':>15}")
    print("-" * 64)
    for what, x in rows:
        print(f"{what:<48} {x:>15.1f}")
    print(f"target: core at the default step >= 20x real time -> {'met' if rows[0][1] >= 20 else 'NOT met'}")


if __name__ == "__main__":
    main()
