"""SCHED_FIFO for the rig's sampling thread (parameter realtime_priority).

The controller asks for every thread of its process (impedance_controller.node.apply_realtime_priority:
its DDS threads deliver the inputs); the rig asks for the thread that runs the sampling loop only.
"""
from __future__ import annotations

import os
from typing import Any


def ask_priority(priority: int, log: Any) -> int:
    """SCHED_FIFO at `priority` (1-99) for the calling thread if > 0; returns the priority granted (0: none).
    `log`: a logger with info and warn; a refusal is logged, never raised."""
    if priority <= 0:
        return 0
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError) as exc:  # not Linux, or no CAP_SYS_NICE / RLIMIT_RTPRIO
        log.warn(f"realtime_priority={priority}: SCHED_FIFO refused ({exc}); running on the normal scheduler")
        return 0
    granted = os.sched_getparam(0).sched_priority if os.sched_getscheduler(0) == os.SCHED_FIFO else 0
    log.info(f"realtime_priority: SCHED_FIFO {granted} granted (asked {priority})")
    return granted
