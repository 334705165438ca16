"""Realtime soak at 111 Hz on the real node graph: nothing lost, memory flat, no watchdog.

By default this is a 60 s MINI SOAK; the full 10-minute soak of the issue runs the same test with
the same assertions when HOGAN_SOAK_S is set:

    HOGAN_SOAK_S=600 ./test.sh tests/test_soak.py

The run: the orchestrator (hogan_lab.running.orchestrator.run_variant) in realtime mode, the paper's task
and controller, every topic recorded. Checked:

- no message lost in the bag: for every topic, the count in the bag equals the count the
  publishing node reports at its exit (rig_sim's "done" stats line, the controller's final stats,
  trajectory_virtual's final stats message);
- the converter clock: every instant of the run published or, after an overrun, skipped and
  counted; no command refused; every watchdog trip reported (zero trips and zero misses on an
  idle machine are the benchmark's figures, benchmarks/run_all.py --only realtime: a loaded
  machine, HOGAN_BUSY=2, may trip it, and that is the watchdog doing its job);
- memory flat: the resident set (VmRSS) of each of the four processes, sampled every 2 s, has a
  least-squares slope below RSS_SLOPE_MAX over the run after a warm-up (see there).
"""
from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.graph

from hogan_lab.bags.bagio import open_bag  # noqa: E402
from hogan_lab.running.orchestrator import run_variant  # noqa: E402
from hogan_lab.running.scenario import parse_scenario  # noqa: E402
from helpers import json_line  # noqa: E402

SOAK_S = float(os.environ.get("HOGAN_SOAK_S", "60"))  # wall (= simulated) s of the realtime run
WARMUP_S = min(20.0, SOAK_S / 3)  # DDS histories (KEEP_LAST 1000 at 111 Hz: 9 s) and caches fill up first
RSS_PERIOD_S = 2.0
# A leak that matters grows with the messages: one retained 100-byte message per 9 ms cycle is
# 11 kB/s = 0.67 MB/min per topic. Flat = below 1.0 MB/min per process, which the sampling noise of a
# Python process (measured: about +-0.2 MB around a constant) stays well under over >= 40 s of fit.
RSS_SLOPE_MAX_MB_PER_MIN = 1.0


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


@pytest.mark.timeout(int(SOAK_S) + 240)
def test_realtime_soak_nothing_lost_memory_flat_no_watchdog(tmp_path):
    sc = parse_scenario({"name": "soak", "mode": "realtime", "duration_s": SOAK_S,
                         "variants": [{"name": "ff", "controller": {"force_feedback": True}}]})
    rss: dict[str, list[tuple[float, float]]] = {}
    stop = threading.Event()

    def sample_memory(procs) -> None:
        def loop() -> None:
            t0 = time.monotonic()
            while not stop.is_set():
                for n, p in procs.items():
                    if p.alive():
                        mb = _rss_mb(p.proc.pid)
                        if mb is not None:
                            rss.setdefault(n, []).append((time.monotonic() - t0, mb))
                stop.wait(RSS_PERIOD_S)

        threading.Thread(target=loop, daemon=True).start()

    try:
        rec = run_variant(sc, sc.variants[0], tmp_path / "run", tmp_path / "bag", progress=False,
                          wall_timeout_s=SOAK_S + 120, on_started=sample_memory)
    finally:
        stop.set()
    assert all(c == 0 for c in rec.exit_codes.values()), rec.exit_codes
    bag = open_bag(rec.bag)
    counts = bag.counts()
    rig = json_line(rec.logs["rig_sim"].read_text(), "done at t=")
    ctl = json_line(rec.logs["impedance_controller"].read_text(), "impedance_controller: stats")
    trj = json.loads(list(bag.messages("/trajectory_virtual/stats"))[-1][1].data)
    published = {**rig["published"], **ctl["published"], "/virtual_position": trj["x0_published"]}
    # In realtime the controller (zero torque while stale) and trajectory_virtual publish from their
    # start, before the recorder has joined: those messages precede the recording. Each message's
    # publisher sequence number (1, 2, ... per publisher, kept by the recorder) shows the rest: the
    # bag must hold every number from its first one up to the count the node published, no gap.
    seqs: dict[str, list[int]] = {}
    for _s, ch, m in bag._reader_iter("iter_messages", log_time_order=False):
        seqs.setdefault(ch.topic, []).append(m.sequence)
    lost = {}
    for t, n in published.items():
        q = sorted(seqs.get(t, []))
        if not q or q != list(range(q[0], n + 1)):
            lost[t] = (n, counts.get(t, 0), q[:1], q[-1:])
    assert not lost, f"topic: (published, in the bag, first and last sequence number): {lost}"
    assert all(seqs[t][0] == 1 for t in rig["published"]), "the rig published before the recording began"
    n_expected = int(np.ceil(SOAK_S / 0.009 - 1e-9))  # 111.1 Hz for SOAK_S of the rig's time
    assert rig["published"]["/rig/joint_pots"] + rig["instants_skipped"] == n_expected, rig
    slopes = {}
    for n, series in rss.items():
        t, mb = np.array(series).T
        keep = t >= WARMUP_S
        assert keep.sum() >= 10, (n, len(t))
        slopes[n] = float(np.polyfit(t[keep], mb[keep], 1)[0] * 60.0)  # MB/min
    assert set(slopes) == {"recorder", "rig_sim", "trajectory_virtual", "impedance_controller"}, slopes
    print("RSS slopes, MB/min:", {n: round(s, 3) for n, s in slopes.items()},
          "first/last MB:", {n: (round(v[0][1], 1), round(v[-1][1], 1)) for n, v in rss.items()})
    assert all(s < RSS_SLOPE_MAX_MB_PER_MIN for s in slopes.values()), slopes
    rig_log = rec.logs["rig_sim"].read_text()
    assert rig["commands_refused"] == 0, rig
    assert rig["watchdog_trips"] == rig_log.count("watchdog: no torque command for"), rig
    print("rig:", {k: rig[k] for k in ("commands_missed", "watchdog_trips", "overruns", "instants_skipped",
                                       "instant_error_s")})
