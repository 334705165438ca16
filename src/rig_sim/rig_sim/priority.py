"""SCHED_FIFO for the rig's process (parameter realtime_priority): every thread, as the controller's
(rig_bus.priority): the sampling loop's, and the DDS threads that bring the torque commands."""
from __future__ import annotations

from typing import Any

from rig_bus.priority import apply_realtime_priority


def ask_priority(priority: int, log: Any) -> int:
    """SCHED_FIFO at `priority` (1-99) for every thread of the process if > 0; returns the priority granted
    (0: none). `log`: a logger with info and warn; a refusal is logged, never raised."""
    if priority <= 0:
        return 0
    got, line = apply_realtime_priority(priority)
    (log.info if got else log.warn)(line)
    return got
