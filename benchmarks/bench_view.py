"""What watching costs the bench: realtime 111 Hz runs without and with hogan-view and one Foxglove client
subscribed to everything (tests/js/view_client.mjs: Foxglove's npm packages; installed by tests/test_view.py's
fixture into .venv/hogan-view-js, which this script reuses).

Prints a table:
- missed commands: the rig's commands_missed of its cycles, without and with the client, each with the nodes at
  normal priority and at SCHED_FIFO (realtime_priority on the rig, the controller and trajectory_virtual, as
  benchmarks/bench_realtime.py's priority cases; the bridge keeps its default niceness);
- messages forwarded per second: what the client received (every topic), over the run's wall time;
- added latency at the client: per /rig/joint_pots sample, the client's receipt minus the receipt of an rclpy
  subscriber in this process (same clock), p50 and p99; and the client's receipt minus the sample's instant t_k.

Usage: .venv/bin/python benchmarks/bench_view.py [--duration 10] [--priority 50]   (run tests/test_view.py once first)
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
CLIENT = REPO / ".venv" / "hogan-view-js" / "view_client.mjs"


def _client_argv() -> list[str]:
    node = shutil.which("node")
    if not node or not CLIENT.exists():
        sys.exit(f"bench_view: needs node and {CLIENT} (run tests/test_view.py once: it installs the client)")
    has_ws = subprocess.run([node, "-e", "process.exit(typeof WebSocket === 'undefined' ? 1 : 0)"]).returncode == 0
    return [node, *([] if has_ws else ["--experimental-websocket"]), str(CLIENT)]


class _DirectReader:
    """An rclpy subscriber of /rig/joint_pots in this process: each sample's receipt time (ns, wall clock)."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from sensor_msgs.msg import JointState

        from rig_bus import topics
        from rig_bus.qos import QOS

        self.ctx = rclpy.context.Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = Node("bench_view_direct", context=self.ctx)
        self.recv: dict[int, int] = {}
        self.node.create_subscription(JointState, topics.JOINT_POTS, self._on, QOS)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self._stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _on(self, m: Any) -> None:
        self.recv.setdefault(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec, time.time_ns())

    def _spin(self) -> None:
        while not self._stop:
            self.ex.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        import rclpy

        self._stop = True
        self.thread.join(5)
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def one_run(duration_s: float, with_client: bool, work: Path, priority: int = 0) -> dict[str, Any]:
    from hogan_lab.bags.bagio import open_bag
    from hogan_lab.running.orchestrator import run_variant
    from hogan_lab.running.scenario import parse_scenario
    from rig_bus import topics

    prio = {"realtime_priority": priority} if priority else {}
    sc = parse_scenario({"name": "bench_view", "mode": "realtime", "duration_s": duration_s,
                         "variants": [{"name": "v", "rig": prio, "controller": prio, "trajectory": prio}]})
    tag = ("client" if with_client else "alone") + (f"_fifo{priority}" if priority else "")
    got: dict[str, Any] = {}

    def before_start(procs: dict[str, Any]) -> None:
        got["direct"] = _DirectReader(int(procs["rig_sim"].env["ROS_DOMAIN_ID"]))
        if not with_client:
            return
        ready = work / tag / "run" / "view.ready"
        while not ready.exists():
            time.sleep(0.05)
        port = json.loads(ready.read_text())["port"]
        plan = {"subscribe": "all", "call_start": True, "idle_end_s": 2.0, "max_s": duration_s + 60}
        p = subprocess.Popen([*_client_argv(), f"ws://127.0.0.1:{port}", json.dumps(plan)], stdout=subprocess.PIPE,
                             text=True)
        got["client"], got["lines"] = p, []
        for line in p.stdout:
            got["lines"].append(line)
            if line.startswith('{"event":"serviceCallResponse"'):
                return

    try:
        rec = run_variant(sc, sc.variants[0], work / tag / "run", work / tag / "bag", progress=False,
                          before_start=before_start, view_port=0 if with_client else None)
    finally:
        if "direct" in got:
            got["direct"].close()
    bag = open_bag(rec.bag)
    rig = json.loads(list(bag.messages(topics.RIG_STATS))[-1][1].data)
    out: dict[str, Any] = {"case": "bridge + 1 client on every topic" if with_client else "no bridge",
                           "priority": f"SCHED_FIFO {priority}" if priority else "normal",
                           "load_1min": os.getloadavg()[0],
                           "cycles": int(rig["cycles"]), "missed": int(rig["commands_missed"]),
                           "overruns": int(rig.get("overruns", 0)), "wall_s": rec.phases.get("stepping", float("nan"))}
    if with_client:
        o, _e = got["client"].communicate(timeout=120)
        summary = [json.loads(ln) for ln in got["lines"] + o.splitlines() if ln.startswith('{"event":"summary"')][-1]
        n = sum(v for k, v in summary["counts"].items() if not k.startswith("__"))
        out["forwarded_per_s"] = n / out["wall_s"]
        out["forwarded"] = n
        direct = got["direct"].recv
        added = np.array([int(r) - direct[int(s)] for s, _q1, _q2, r in summary["pots"] if int(s) in direct]) * 1e-9
        since = np.array([int(r) - int(s) for s, _q1, _q2, r in summary["pots"]]) * 1e-9
        out["added_latency_s"] = {"n": int(added.size), "p50": float(np.percentile(added, 50)),
                                  "p99": float(np.percentile(added, 99))}
        out["sample_to_client_s"] = {"n": int(since.size), "p50": float(np.percentile(since, 50)),
                                     "p99": float(np.percentile(since, 99))}
    return out


def table(rows: list[dict[str, Any]]) -> list[str]:
    def ms(x: float) -> str:
        return f"{x * 1e3:.2f} ms"

    L = ["| nodes at | case | missed commands | overruns | messages forwarded /s | added latency p50 / p99 (n) | "
         "sample to client p50 / p99 | 1-min load after |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "added_latency_s" in r:
            a, s = r["added_latency_s"], r["sample_to_client_s"]
            extra = (f"{r['forwarded_per_s']:.0f} | {ms(a['p50'])} / {ms(a['p99'])} ({a['n']}) | "
                     f"{ms(s['p50'])} / {ms(s['p99'])} |")
        else:
            extra = "- | - | - |"
        L.append(f"| {r['priority']} | {r['case']} | {r['missed']} of {r['cycles']} | {r['overruns']} | {extra} "
                 f"{r['load_1min']:.2f} |")
    return L


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=10.0, help="realtime s per case")
    ap.add_argument("--priority", type=int, default=50, help="SCHED_FIFO priority of the priority cases (0: none)")
    args = ap.parse_args()
    from hogan_lab.base.rosenv import ensure_local_discovery

    ensure_local_discovery()
    with tempfile.TemporaryDirectory(prefix="bench_view_") as d:
        rows = [one_run(args.duration, with_client, Path(d), prio)
                for prio in ((0, args.priority) if args.priority else (0,)) for with_client in (False, True)]
    print("\n".join(table(rows)))
    print(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
