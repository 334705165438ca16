"""SCHED_FIFO for every thread of a node process (the rig's and the controller's realtime_priority).

Every thread, not the node's main thread alone: the DDS threads receive the messages the cycle waits
for (the controller's inputs, the rig's commands), and at the normal priority they wait behind any
busy process of the machine.
"""
from __future__ import annotations

import os


def apply_realtime_priority(priority: int) -> tuple[int, str]:
    """Ask for SCHED_FIFO at `priority` (1-99) for every thread of this process (the DDS threads
    deliver the inputs), or normal scheduling for 0. Returns (priority granted, 0 = none; a line
    for the log). Never raises: a refusal (no CAP_SYS_NICE / RLIMIT_RTPRIO) is reported."""
    if not hasattr(os, "sched_setscheduler"):
        return 0, "realtime_priority: this OS has no sched_setscheduler; normal scheduling"
    policy = os.SCHED_FIFO if priority > 0 else os.SCHED_OTHER
    try:
        tids = sorted(int(t) for t in os.listdir("/proc/self/task"))
    except OSError:
        tids = [0]
    try:
        for tid in tids:
            try:
                os.sched_setscheduler(tid, policy, os.sched_param(priority))
            except ProcessLookupError:  # a thread that has ended meanwhile
                pass
    except OSError as exc:
        if priority > 0:
            try:  # back to normal for the threads already changed
                for tid in tids:
                    os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
            except OSError:
                pass
        return 0, f"realtime_priority {priority}: SCHED_FIFO refused by the OS ({exc}); normal scheduling"
    if priority == 0:
        return 0, "realtime_priority 0: normal scheduling"
    got = os.sched_getparam(0).sched_priority if os.sched_getscheduler(0) == os.SCHED_FIFO else 0
    return got, f"realtime_priority {priority}: SCHED_FIFO priority {got} granted for {len(tids)} threads"
