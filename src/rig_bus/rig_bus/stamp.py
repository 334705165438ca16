"""Time stamps as integer ns (to_ns, from_ns, split_ns; to_s: float s) and the torque command's sample-stamp label.

A /rig/torque_cmd names the sample it answers in `layout.dim[0].label` as
``sample_stamp_ns=<t_k in ns>`` (docs/architecture.md): the controller writes it, the rig reads it,
the lab's analysis reads it from a bag.
"""
from __future__ import annotations

from functools import lru_cache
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


@lru_cache(maxsize=1)
def _time_class() -> type:
    # imported where a message is built only (the lab reads bags without ROS messages), and once: an import
    # statement per call would double from_ns's cost
    from builtin_interfaces.msg import Time

    return Time


def from_ns(t_ns: int) -> Any:
    """Integer ns -> builtin_interfaces/Time (exact; the inverse of to_ns)."""
    sec, nsec = split_ns(t_ns)
    return _time_class()(sec=sec, nanosec=nsec)


def seconds(sec: int, nanosec: int) -> float:
    """(sec, nanosec) -> float s, as sec + nanosec 1e-9: not t_ns * 1e-9, which differs in the last bit at
    about a quarter of the instants (~0.2 us resolution at today's epoch: for time arithmetic, not for
    pairing by stamp, which uses to_ns)."""
    return sec + nanosec * 1e-9


def to_s(stamp: Any) -> float:
    """A builtin_interfaces/Time -> float s (seconds(sec, nanosec))."""
    return seconds(stamp.sec, stamp.nanosec)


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
