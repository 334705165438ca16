"""Time stamps as integer ns, and the torque command's sample-stamp label (no rclpy).

A /rig/torque_cmd names the sample it answers in `layout.dim[0].label` as
``sample_stamp_ns=<t_k in ns>`` (docs/architecture.md): the controller writes it, the rig reads it,
the lab's analysis reads it from a bag.
"""
from __future__ import annotations

from typing import Any

SAMPLE_STAMP_LABEL = "sample_stamp_ns="
NS_PER_S = 1_000_000_000


def to_ns(stamp: Any) -> int:
    """A builtin_interfaces/Time (anything with sec and nanosec) -> integer ns (exact)."""
    return int(stamp.sec) * NS_PER_S + int(stamp.nanosec)


def split_ns(t_ns: int) -> tuple[int, int]:
    """Integer ns -> (sec, nanosec) of a builtin_interfaces/Time (nanosec in [0, 1e9))."""
    sec, nsec = divmod(int(t_ns), NS_PER_S)
    return sec, nsec


def sample_label(sample_stamp_ns: int) -> str:
    """The label naming the sample a command answers."""
    return f"{SAMPLE_STAMP_LABEL}{int(sample_stamp_ns)}"


def parse_sample_label(label: str) -> int | None:
    """The sample stamp (ns) a label names, or None (a plain command, or a label that is not one)."""
    if not label.startswith(SAMPLE_STAMP_LABEL):
        return None
    try:
        return int(label[len(SAMPLE_STAMP_LABEL):])
    except ValueError:
        return None
