"""Why a realtime command misses its instant: the nodes' per-cycle traces joined, each late sample sorted by cause.

    .venv/bin/python benchmarks/realtime_causes.py --run [--duration 60] [--no-recorder] [--priority 50] [--busy 2]
    .venv/bin/python benchmarks/realtime_causes.py --run --composed ...  # the same graph in hogan-composed
    .venv/bin/python benchmarks/realtime_causes.py TRACE_DIR          # the table of a traced run already made

--run starts the README's realtime recipe by hand (docs/running-by-hand.md: hogan-record --all,
trajectory_virtual, impedance_controller, rig_sim; the rig last) with HOGAN_TRACE_DIR set
(rig_bus.trace), lets the rig run `duration` s, stops the others (the recorder last), and prints,
beside the 1-minute load and a fixed pure-Python loop's time (a slow machine told from a slow graph):
the rig's counters, each process's CPU share over the run, the stages' latencies and the cause table.
--composed runs the same nodes (and the recorder, unless --no-recorder) in one hogan-composed process
(docs/running-by-hand.md), the same trace: one CPU share then, the process's.

The path of sample k, every instant on the monotonic clock: its target t_k -> the rig publishes the
pots (`rig late`) -> DDS receives them at the controller (`pots delivery`) -> the controller's
callback (`controller wake-up`); the joystick likewise; x0 through trajectory_virtual (delivery,
wake-up, its work, delivery back, the controller's wake-up); the torque published after the last
input (`controller compute`) -> DDS receives it at the rig (`torque delivery`). The rig takes the
command at its wake-up for t_{k+1}; a command received after that is missed.

A missed command's cause is the stage of its critical path (the last input to reach the controller)
with the largest excess over that stage's median, then named more closely:
- `GC pause (<node>)`: a garbage collection of that process overlapped the stage for at least half the excess;
- `machine: <node> runnable, not running`: the thread's run-queue wait over the stage (schedstat) is at
  least half the excess: the CPU went to someone else;
- otherwise the stage itself (the node's own work, its executor, or DDS's threads for a delivery).
An instant skipped by an overrun (no sample, no command due) and a sample published more than
LATE_SAMPLE_S after its instant are sorted the same way, on the rig's thread alone.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from common import PYTHON_LOOP_N as LOOP_N, python_loop_s  # noqa: E402
from rig_bus import trace  # noqa: E402

LATE_SAMPLE_S = 1e-3  # a sample out later than this after its instant is a late sample
NODES = ("rig_sim", "impedance_controller", "trajectory_virtual")


# ---- the traces ---------------------------------------------------------------------------------------
class NodeTrace:
    """One node's trace: first event per (event, stamp), GC pauses, the thread's counters in time order."""

    def __init__(self, rows: np.ndarray, meta: dict[str, Any]) -> None:
        self.meta = meta
        self.codes = meta["events"]
        self.rows = rows
        own = rows[rows[:, 4] > 0]  # the thread's events (GC rows carry no counters)
        order = np.argsort(own[:, 2], kind="stable")
        self.mono, self.cpu, self.wait = own[order, 2], own[order, 4], own[order, 5]
        g = rows[(rows[:, 0] == self.codes["gc_start"]) | (rows[:, 0] == self.codes["gc_stop"])]
        starts, stops = g[g[:, 0] == self.codes["gc_start"], 2], g[g[:, 0] == self.codes["gc_stop"], 2]
        n = min(len(starts), len(stops))
        self.gc = np.stack([starts[:n], stops[:n], g[g[:, 0] == self.codes["gc_start"], 3][:n]], axis=1) \
            if n else np.zeros((0, 3), np.int64)
        self._first: dict[str, dict[int, tuple[int, int]]] = {}

    def first(self, name: str) -> dict[int, tuple[int, int]]:
        """stamp -> (mono, aux) of the first event `name` for that stamp."""
        if name not in self._first:
            r = self.rows[self.rows[:, 0] == self.codes[name]]
            out: dict[int, tuple[int, int]] = {}
            for s, m, a in zip(r[:, 1].tolist(), r[:, 2].tolist(), r[:, 3].tolist()):
                out.setdefault(s, (m, a))
            self._first[name] = out
        return self._first[name]

    def stamps(self, name: str) -> list[int]:
        return sorted(self.first(name))

    def gc_overlap(self, a: int, b: int) -> int:
        """ns of garbage collection inside [a, b]."""
        if not len(self.gc):
            return 0
        lo, hi = np.maximum(self.gc[:, 0], a), np.minimum(self.gc[:, 1], b)
        return int(np.clip(hi - lo, 0, None).sum())

    def run_wait(self, a: int, b: int) -> int:
        """Run-queue wait of the node's thread between its last event at or before a and its first at or after b, ns."""
        if not len(self.mono):
            return 0
        i = max(int(np.searchsorted(self.mono, a, "right")) - 1, 0)
        j = min(int(np.searchsorted(self.mono, b, "left")), len(self.mono) - 1)
        return int(self.wait[j] - self.wait[i]) if j >= i else 0

    def cpu_in(self, a: int, b: int) -> int:
        """CPU time of the node's thread between the events bounding [a, b], ns."""
        if not len(self.mono):
            return 0
        i = max(int(np.searchsorted(self.mono, a, "right")) - 1, 0)
        j = min(int(np.searchsorted(self.mono, b, "left")), len(self.mono) - 1)
        return int(self.cpu[j] - self.cpu[i]) if j >= i else 0


def load_dir(d: Path) -> dict[str, NodeTrace]:
    out = {}
    for f in sorted(Path(d).glob("*.trace.npz")):
        rows, meta = trace.load(f)
        out[meta["node"]] = NodeTrace(rows, meta)
    missing = [n for n in NODES if n not in out]
    if missing:
        raise SystemExit(f"{d}: no trace of {', '.join(missing)} (was HOGAN_TRACE_DIR set for every node?)")
    return out


STAGES = ("rig wake-up", "rig work", "pots delivery", "controller wake-up (pots)", "joystick delivery",
          "controller wake-up (joystick)", "x0: delivery to trajectory_virtual", "x0: trajectory_virtual wake-up",
          "x0: trajectory_virtual work", "x0: delivery to the controller", "controller wake-up (x0)",
          "controller compute", "torque delivery")
STAGE_NODE = {"rig wake-up": "rig_sim", "rig work": "rig_sim", "controller wake-up (pots)": "impedance_controller",
              "controller wake-up (joystick)": "impedance_controller",
              "controller wake-up (x0)": "impedance_controller",
              "controller compute": "impedance_controller", "x0: trajectory_virtual wake-up": "trajectory_virtual",
              "x0: trajectory_virtual work": "trajectory_virtual"}


def sample_paths(tr: dict[str, NodeTrace]) -> list[dict[str, Any]]:
    """Per published sample: its stages [(name, start, end)] on the critical path, whether its command
    made the instant, and the rig's take instant."""
    rig, ctl, trj = tr["rig_sim"], tr["impedance_controller"], tr["trajectory_virtual"]
    pub, da, miss = rig.first("rig_pub"), rig.first("rig_da"), rig.first("rig_miss")
    wake = rig.first("rig_wake")
    wake_stamps = np.array(sorted(wake), dtype=np.int64)
    cmd = rig.first("rig_cmd_rx")
    rx = {k: ctl.first(f"ctl_rx_{k}") for k in ("pots", "joy", "x0")}
    tau, skip = ctl.first("ctl_tau"), ctl.first("ctl_skip")
    trx, tpub = trj.first("trj_rx"), trj.first("trj_pub")
    out = []
    for s in sorted(pub):
        p_mono, target = pub[s]
        if s in da:
            made, take = True, da[s][0]
        elif s in miss:
            made, take = False, miss[s][0]
        else:
            continue  # the run ended before the next instant
        paths: dict[str, list[tuple[str, int, int]]] = {}
        arrive: dict[str, int | None] = {}
        for kind, label in (("pots", "pots"), ("joy", "joystick")):
            if s in rx[kind]:
                cb, dds = rx[kind][s]
                paths[kind] = [(f"{label} delivery", p_mono, dds), (f"controller wake-up ({label})", dds, cb)]
                arrive[kind] = cb
            else:
                arrive[kind] = None
        if s in rx["x0"] and s in trx and s in tpub:
            cb, dds = rx["x0"][s]
            tcb, tdds = trx[s]
            paths["x0"] = [("x0: delivery to trajectory_virtual", p_mono, tdds),
                           ("x0: trajectory_virtual wake-up", tdds, tcb),
                           ("x0: trajectory_virtual work", tcb, tpub[s][0]),
                           ("x0: delivery to the controller", tpub[s][0], dds), ("controller wake-up (x0)", dds, cb)]
            arrive["x0"] = cb
        else:
            arrive["x0"] = None
        # the wake-up that served s: the latest for an instant at or before s (an overrun serves a later one)
        i = int(np.searchsorted(wake_stamps, s, "right")) - 1
        if i >= 0:
            w = wake[int(wake_stamps[i])][0]
            stages = [("rig wake-up", target, w), ("rig work", w, p_mono)]
        else:
            stages = [("rig wake-up", target, p_mono)]
        rig_stages = list(stages)
        absent = [k for k, v in arrive.items() if v is None]
        if absent:  # an input never reached the controller: its path is the critical one, as far as it got
            k = absent[0]
            if k == "x0" and s in trx:
                stages += [("x0: delivery to trajectory_virtual", p_mono, trx[s][1])]
                stages += [("x0: trajectory_virtual wake-up", trx[s][1], trx[s][0])]
                if s in tpub:
                    stages += [("x0: trajectory_virtual work", trx[s][0], tpub[s][0]),
                               ("x0: delivery to the controller", tpub[s][0], take)]
                else:
                    stages += [("x0: trajectory_virtual work", trx[s][0], take)]
            else:
                stages += [({"pots": "pots", "joy": "joystick", "x0": "x0: delivery to trajectory_virtual"}[k]
                            + ("" if k == "x0" else " delivery"), p_mono, take)]
            last = None
        else:
            last = max(arrive, key=lambda k: arrive[k])
            stages += paths[last]
            end = tau[s][0] if s in tau else (skip[s][0] if s in skip else take)
            stages.append(("controller compute", arrive[last], end))
            if s in tau:
                stages.append(("torque delivery", tau[s][0], cmd[s][1] if s in cmd else take))
        every = rig_stages + [st for k in paths for st in paths[k]] + [st for st in stages[len(rig_stages):]
                                                                      if st[0] in ("controller compute",
                                                                                   "torque delivery")]
        out.append({"stamp": s, "made": made, "take": take, "stages": stages, "every": every, "answered": s in tau,
                    "given_up": s in skip, "critical": last, "rig_late": p_mono - target})
    return out


def classify(tr: dict[str, NodeTrace], paths: list[dict[str, Any]]) -> dict[str, Any]:
    """Stage medians (over the samples answered in time), the cause of each miss, skip and late sample."""
    dur: dict[str, list[int]] = {n: [] for n in STAGES}
    for p in paths:
        if p["made"]:
            for name, a, b in p["every"]:
                dur[name].append(b - a)
    med = {n: float(np.median(v)) if v else 0.0 for n, v in dur.items()}

    def name_cause(name: str, a: int, b: int, excess: float) -> str:
        excess = excess if excess > 0 else b - a  # no stage over its median: the whole stage is the basis
        node = STAGE_NODE.get(name)
        if node is None:  # a delivery: DDS's threads in two processes; GC cannot stop those
            return f"DDS: {name}"
        nt = tr[node]
        if nt.gc_overlap(a, b) >= 0.5 * excess:
            return f"GC pause ({node})"
        if nt.run_wait(a, b) >= 0.5 * excess:
            return f"machine: {node} runnable, not running"
        if name == "rig wake-up":
            return "rig sampling thread woke late: " + ("busy in a callback (CPU)" if nt.cpu_in(a, b) >= 0.5 * excess
                                                        else "slept past the instant")
        return name

    misses: dict[str, int] = {}
    miss_detail = []
    for p in paths:
        if p["made"]:
            continue
        best = max(p["stages"], key=lambda st: (st[2] - st[1]) - med[st[0]])
        excess = (best[2] - best[1]) - med[best[0]]
        cause = name_cause(best[0], best[1], best[2], excess)
        if not p["answered"]:
            cause += " (given up)" if p["given_up"] else " (never answered)"
        misses[cause] = misses.get(cause, 0) + 1
        miss_detail.append({"stamp": p["stamp"], "cause": cause, "stage": best[0], "excess_s": excess * 1e-9})

    rig = tr["rig_sim"]
    wake = rig.first("rig_wake")
    skipped: dict[str, int] = {}
    for s in rig.stamps("rig_skip"):
        # the wake-up that served past s: the first after s's target
        w = [(m, a) for st, (m, a) in wake.items() if a <= s - rig.meta.get("t0_ns", 0) + rig.meta.get("m0_ns", 0) < m]
        if not w:
            continue
        m, a = min(w)
        c = name_cause("rig wake-up", a, m, m - a)
        skipped[c] = skipped.get(c, 0) + 1
    late: dict[str, int] = {}
    for p in paths:
        if p["rig_late"] > LATE_SAMPLE_S * 1e9:
            rs = [st for st in p["stages"] if st[0].startswith("rig ")]
            best = max(rs, key=lambda st: (st[2] - st[1]) - med[st[0]])
            c = name_cause(best[0], best[1], best[2], (best[2] - best[1]) - med[best[0]])
            late[c] = late.get(c, 0) + 1
    q = {n: ({"p50_ms": float(np.percentile(v, 50)) * 1e-6, "p99_ms": float(np.percentile(v, 99)) * 1e-6,
              "max_ms": float(np.max(v)) * 1e-6, "n": len(v)} if v else {"n": 0}) for n, v in dur.items()}
    gcs = {n: {"pauses": int(len(t.gc)), "max_ms": float((t.gc[:, 1] - t.gc[:, 0]).max() * 1e-6) if len(t.gc) else 0.0,
               "gen2": int((t.gc[:, 2] == 2).sum()) if len(t.gc) else 0} for n, t in tr.items()}
    total = [p["take"] - p["stages"][0][1] for p in paths if p["answered"]]
    cmd = tr["rig_sim"].first("rig_cmd_rx")
    s2t = np.array([cmd[p["stamp"]][1] - p["stages"][0][1] for p in paths if p["stamp"] in cmd], dtype=float) * 1e-6
    err = np.array([p["rig_late"] for p in paths], dtype=float) * 1e-6

    def pct(x: np.ndarray) -> dict[str, float]:
        return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)), "max": float(x.max())} \
            if x.size else {}
    return {"samples": len(paths), "missed": sum(1 for p in paths if not p["made"]), "miss_causes": misses,
            "skip_causes": skipped, "late_sample_causes": late, "stages": q, "gc": gcs,
            "sample_to_torque_ms": pct(s2t), "instant_error_ms": pct(err),
            "miss_detail": miss_detail[:200], "take_minus_instant_p50_ms":
                float(np.median(total)) * 1e-6 if total else float("nan")}


def cause_table(res: dict[str, Any]) -> list[str]:
    """The cause table (Markdown): what missed, skipped or came late, by cause, with counts."""
    rows: dict[str, list[int]] = {}
    for col, key in enumerate(("miss_causes", "skip_causes", "late_sample_causes")):
        for c, n in res[key].items():
            rows.setdefault(c, [0, 0, 0])[col] += n
    L = [f"| cause | missed commands (of {res['samples']}) | instants skipped | samples > "
         f"{LATE_SAMPLE_S * 1e3:g} ms late |", "|---|---|---|---|"]
    for c, v in sorted(rows.items(), key=lambda kv: (-kv[1][0], -kv[1][1], -kv[1][2], kv[0])):
        L.append(f"| {c} | {v[0]} | {v[1]} | {v[2]} |")
    if not rows:
        L.append("| (none) | 0 | 0 | 0 |")
    return L


def group(cause: str) -> str:
    """A cause in coarse classes: the machine's (per node), DDS's, GC's, a node's own work."""
    c = cause.replace(" (given up)", "").replace(" (never answered)", "")
    if c.startswith("machine: "):
        return c
    if c.startswith("DDS: "):
        return "DDS: a delivery between processes"
    if c.startswith("GC pause"):
        return c
    if c.startswith("rig sampling thread woke late"):
        return "rig sampling thread woke late (timer, callback)"
    return "a node's own work (its callback, the rig's physics, the executor)"


def grouped(res: dict[str, Any]) -> dict[str, list[int]]:
    """Coarse class -> [missed commands, instants skipped, samples late] (the cause table in classes)."""
    rows: dict[str, list[int]] = {}
    for col, key in enumerate(("miss_causes", "skip_causes", "late_sample_causes")):
        for c, n in res[key].items():
            rows.setdefault(group(c), [0, 0, 0])[col] += n
    return rows


def stage_table(res: dict[str, Any]) -> list[str]:
    L = ["| stage | p50 ms | p99 ms | max ms |", "|---|---|---|---|"]
    for n in STAGES:
        s = res["stages"][n]
        if s.get("n"):
            L.append(f"| {n} | {s['p50_ms']:.3f} | {s['p99_ms']:.3f} | {s['max_ms']:.2f} |")
    return L


def analyse(d: Path) -> dict[str, Any]:
    tr = load_dir(d)
    return classify(tr, sample_paths(tr))


# ---- a run -------------------------------------------------------------------------------------------------
def _proc_cpu_s(pid: int) -> float | None:
    """utime + stime of a process (all its threads), s."""
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def _stats_line(log: Path, name: str) -> dict[str, Any]:
    m = re.findall(rf"^{re.escape(name)}: stats (\{{.*\}})$", log.read_text(errors="replace"), re.M)
    return json.loads(m[-1]) if m else {}


def _composed_argv(duration_s: float, out: Path, recorder: bool, priority: int,
                   trajectory_priority: bool) -> list[str]:
    """hogan-composed with the by-hand recipe's parameters (a params file: -p would go to every node)."""
    from hogan_lab.base.nodeparams import write_params_file
    from hogan_lab.running.process import console_script

    prio = {"realtime_priority": priority} if priority else {}
    params = {
        "rig_sim": {"mode": "realtime", "autostart": True, "duration_s": duration_s, "exit_when_done": True,
                    "start.wait_for_readers": "trajectory_virtual", **prio},
        "trajectory_virtual": {"use_sim_time": False, **(prio if trajectory_priority else {})},
        "impedance_controller": {"mode": "realtime", **prio},
    }
    argv = [console_script("hogan-composed")]
    if recorder:  # its default topics: every topic of the realtime graph (the 16 hogan-record --all finds)
        argv += ["--record", str(out / "bag")]
    argv.append("--ros-args")
    for n, p in params.items():
        argv += ["--params-file", str(write_params_file(n, p, out / "params" / f"{n}.yaml"))]
    return argv


def run_by_hand(duration_s: float, out: Path, recorder: bool = True, priority: int = 0, busy: int = 0,
                trajectory_priority: bool = False, profile: bool = False, composed: bool = False) -> dict[str, Any]:
    """The README's realtime recipe by hand (composed: in one hogan-composed process), traced into out/trace;
    the rig's counters and CPU shares."""
    import subprocess

    from hogan_lab.base.rosenv import lease_domain, ros_env
    from hogan_lab.running.process import NodeProcess, console_script

    tdir = out / "trace"
    tdir.mkdir(parents=True, exist_ok=True)
    prio = ["-p", f"realtime_priority:={priority}"] if priority else []
    argv = {
        "recorder": [console_script("hogan-record"), "--all", "-o", str(out / "bag")],
        "trajectory_virtual": [console_script("trajectory_virtual"), "--ros-args",
                               *(prio if trajectory_priority else [])],
        "impedance_controller": [console_script("impedance_controller"), "--ros-args", "-p", "mode:=realtime", *prio],
        "rig_sim": [console_script("rig_sim"), "--ros-args", "-p", "mode:=realtime", "-p", "autostart:=true",
                    "-p", f"duration_s:={duration_s}", "-p", "start.wait_for_readers:=trajectory_virtual",
                    "-p", "start.wait_for_recorders:=hogan_recorder", *prio],
    }
    if not recorder:
        del argv["recorder"]
        r = argv["rig_sim"]
        i = r.index("start.wait_for_recorders:=hogan_recorder")
        del r[i - 1:i + 1]
    rig_key = "composed" if composed else "rig_sim"
    if composed:  # hogan-composed waits for its recorder itself before the rig's start
        argv = {rig_key: _composed_argv(duration_s, out, recorder, priority, trajectory_priority)}
    if profile:  # each process under cProfile: out/profile/<name>.prof, written at its exit
        (out / "profile").mkdir(parents=True, exist_ok=True)
        argv = {n: [sys.executable, "-m", "cProfile", "-o", str(out / "profile" / f"{n}.prof"), *a]
                for n, a in argv.items()}
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"], stdin=subprocess.DEVNULL)
            for _ in range(busy)]
    res: dict[str, Any] = {"duration_s": duration_s, "recorder": recorder, "priority": priority, "busy": busy,
                           "trajectory_priority": bool(priority and trajectory_priority), "composed": composed}
    try:
        with lease_domain() as lease:
            env = ros_env(lease.domain_id)
            env[trace.TRACE_ENV] = str(tdir)
            procs = {n: NodeProcess(n, a, out / "logs" / f"{n}.log", env) for n, a in argv.items()}
            for n, p in procs.items():  # the rig last (any order works; this is the README's)
                p.start()
            rig = procs[rig_key]
            t_end = time.monotonic() + 60 + 2 * duration_s
            while rig.alive() and "start: realtime" not in rig.log_path.read_text(errors="replace"):
                if time.monotonic() > t_end:
                    raise RuntimeError(f"the rig did not start:\n{rig.tail()}")
                time.sleep(0.1)
            # CPU over the run's middle (after the start-up's discovery, before the stops)
            time.sleep(min(2.0, duration_s / 4))
            c0, w0 = {n: _proc_cpu_s(p.proc.pid) for n, p in procs.items()}, time.monotonic()
            load0 = os.getloadavg()[0]
            time.sleep(max(duration_s - min(2.0, duration_s / 4) - 1.0, 1.0))
            c1, w1 = {n: _proc_cpu_s(p.proc.pid) for n, p in procs.items()}, time.monotonic()
            res["cpu_share"] = {n: (c1[n] - c0[n]) / (w1 - w0) for n in procs
                                if c0[n] is not None and c1[n] is not None}
            res["load_1min"] = [load0, os.getloadavg()[0]]
            while rig.alive() and time.monotonic() < t_end:
                time.sleep(0.2)
            rig.stop()
            for n in ("trajectory_virtual", "impedance_controller"):
                if n in procs:
                    procs[n].interrupt()
            for n in ("trajectory_virtual", "impedance_controller"):
                if n in procs:
                    procs[n].stop()
            if "recorder" in procs:
                procs["recorder"].stop(30.0)
    finally:
        for h in hogs:
            h.kill()
            h.wait(10)
    log_of = (lambda n: out / "logs" / "composed.log") if composed else (lambda n: out / "logs" / f"{n}.log")
    st = _stats_line(log_of("rig_sim"), "rig_sim")
    res["rig"] = {k: st.get(k) for k in ("cycles", "commands_missed", "commands_late", "watchdog_trips", "overruns",
                                         "instants_skipped", "instant_error_s", "realtime_priority_granted")}
    res["controller"] = {k: v for k, v in _stats_line(log_of("impedance_controller"), "impedance_controller").items()
                         if k in ("samples_skipped", "samples_incomplete", "samples_superseded",
                                  "realtime_priority_granted", "answered")}
    return res


def print_profiles(d: Path, top: int = 12) -> None:
    """The functions with the most own time in each process's profile."""
    import pstats

    for f in sorted(d.glob("*.prof")):
        st = pstats.Stats(str(f))
        print(f"\n{f.stem}: {st.total_tt:.2f} s of CPU in Python's view")
        st.sort_stats("tottime").print_stats(top)


def report(res: dict[str, Any]) -> list[str]:
    L = [f"load (1 min) {res['load_1min'][0]:.2f} -> {res['load_1min'][1]:.2f}; pure-Python loop "
         f"({LOOP_N:,} additions) {res['python_loop_s'][0]:.2f} s before, {res['python_loop_s'][1]:.2f} s after",
         f"recorder {'on' if res['recorder'] else 'off'}, busy {res['busy']}, SCHED_FIFO {res['priority'] or 'off'} "
         f"(granted: rig {res['rig'].get('realtime_priority_granted')}, controller "
         f"{res['controller'].get('realtime_priority_granted')})",
         "rig: " + json.dumps(res["rig"]),
         "CPU share (of one core): " + ", ".join(f"{n} {v * 100:.0f} %" for n, v in res["cpu_share"].items())
         + f"; total {sum(res['cpu_share'].values()):.2f} cores", ""]
    return L


CASES = [(rec, prio, busy) for busy in (0, 2) for rec in (True, False) for prio in (0, 50)]


def one_case(duration_s: float, rec: bool, prio: int, busy: int, out: Path, trj: bool = False,
             composed: bool = False) -> dict[str, Any]:
    """One traced by-hand run with its figures and its cause table."""
    loop0 = python_loop_s()
    res = run_by_hand(duration_s, out, rec, prio, busy, trj, composed=composed)
    res["python_loop_s"] = [loop0, python_loop_s()]
    res["causes"] = analyse(out / "trace")
    return res


def cases_table(results: list[dict[str, Any]]) -> list[str]:
    """The cases side by side (Markdown), with the load and the pure-Python loop beside each."""
    L = ["| recorder | SCHED_FIFO (granted rig / controller) | busy | 1-min load | Python loop, s | missed | "
         "skipped | watchdog trips | sample-instant error (rig's stats) p50 / p99 / max, ms | "
         "sample-to-torque p50 / p99, ms | "
         "CPU, % of a core: recorder / rig / controller / trajectory |", "|" + "---|" * 11]
    for r in results:
        c, rig, cpu = r["causes"], r["rig"], r["cpu_share"]
        st = c["sample_to_torque_ms"]
        ie = {k: v * 1e3 for k, v in (rig.get("instant_error_s") or {}).items() if k != "n"}  # the rig's own count
        prio = f"{r['priority']} ({rig.get('realtime_priority_granted')} / " \
               f"{r['controller'].get('realtime_priority_granted')}" \
               f"{', trajectory too' if r.get('trajectory_priority') else ''})" if r["priority"] else "off"
        L.append(f"| {'yes' if r['recorder'] else 'no'} | {prio} | {r['busy']} | {r['load_1min'][0]:.2f} | "
                 f"{r['python_loop_s'][0]:.2f} | {rig.get('commands_missed')} of {rig.get('cycles')} | "
                 f"{rig.get('instants_skipped')} | {rig.get('watchdog_trips')} | "
                 f"{ie['p50']:.2f} / {ie['p99']:.2f} / {ie['max']:.1f} | {st['p50']:.2f} / {st['p99']:.2f} | "
                 + " / ".join("-" if n not in cpu else f"{cpu[n] * 100:.0f}" for n in
                              ("recorder", "rig_sim", "impedance_controller", "trajectory_virtual")) + " |")
    return L


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("trace_dir", nargs="?", type=Path, help="a traced run's HOGAN_TRACE_DIR (without --run)")
    ap.add_argument("--run", action="store_true", help="make a traced run of the by-hand recipe first")
    ap.add_argument("--duration", type=float, default=60.0, help="s of the rig's run (--run)")
    ap.add_argument("--no-recorder", action="store_true", help="without hogan-record (--run)")
    ap.add_argument("--priority", type=int, default=0,
                    help="realtime_priority of the rig and the controller (--run; --cases: of its FIFO cases, "
                         "default 50)")
    ap.add_argument("--busy", type=int, default=0, help="busy processes beside the graph (--run)")
    ap.add_argument("--profile", action="store_true",
                    help="each process under cProfile (--run): the top functions by own time (slower: CPU shares "
                         "and misses are not those of a plain run)")
    ap.add_argument("--trajectory-priority", action="store_true",
                    help="trajectory_virtual at --priority too (its realtime_priority parameter)")
    ap.add_argument("--composed", action="store_true",
                    help="the nodes (and the recorder) in one hogan-composed process (--run, --cases)")
    ap.add_argument("--out", type=Path, help="where the run's logs, bag and traces go (--run; default: a temp dir)")
    ap.add_argument("--json", type=Path, help="write the results as JSON here")
    ap.add_argument("--cases", action="store_true",
                    help="every case side by side: recorder on/off x SCHED_FIFO off/--priority x busy 0/2")
    args = ap.parse_args()
    if args.cases and not args.priority:
        args.priority = 50
    if args.cases:
        out = args.out or Path(tempfile.mkdtemp(prefix="hogan-rt-cases-"))
        results = []
        for rec, prio, busy in CASES:
            prio = args.priority if prio else 0
            print(f"case: recorder {rec}, SCHED_FIFO {prio or 'off'}, busy {busy}", file=sys.stderr, flush=True)
            results.append(one_case(args.duration, rec, prio, busy,
                                    out / f"rec{int(rec)}_fifo{prio}_busy{busy}", args.trajectory_priority,
                                    args.composed))
        print("\n".join(cases_table(results)))
        for r in results:
            print(f"\nrecorder {r['recorder']}, SCHED_FIFO {r['priority'] or 'off'}, busy {r['busy']}, "
                  f"load {r['load_1min'][0]:.2f}:")
            print("\n".join(cause_table(r["causes"])))
        if args.json:
            args.json.write_text(json.dumps(results, indent=1, default=float))
        return
    if args.run:
        out = args.out or Path(tempfile.mkdtemp(prefix="hogan-rt-causes-"))
        loop0 = python_loop_s()
        res = run_by_hand(args.duration, out, not args.no_recorder, args.priority, args.busy,
                          args.trajectory_priority, args.profile, args.composed)
        res["python_loop_s"] = [loop0, python_loop_s()]
        res["out"] = str(out)
        tdir = out / "trace"
        print("\n".join(report(res)))
        if args.profile:
            print_profiles(out / "profile")
    elif args.trace_dir is not None:
        res, tdir = {}, args.trace_dir
    else:
        ap.error("give a TRACE_DIR or --run")
    res["causes"] = analyse(tdir)
    print("\n".join(cause_table(res["causes"])))
    print()
    print("\n".join(stage_table(res["causes"])))
    print("GC: " + json.dumps(res["causes"]["gc"]))
    if args.json:
        args.json.write_text(json.dumps(res, indent=1, default=float))


if __name__ == "__main__":
    main()
