"""A node's counters as a standard `diagnostic_msgs/DiagnosticArray` on /diagnostics (rig_bus.topics).

One place builds the message for all three nodes (rqt_robot_monitor and Foxglove read it): one
DiagnosticStatus per node, name "<node>: <what>", hardware_id HARDWARE_ID, one KeyValue per counter
(nested dicts flattened with '.', values as JSON text, so the numbers are exactly the JSON stats'),
level from the node's own rules: ERROR if any `error_keys` counter is non-zero (or true), else WARN
if any `warn_keys` counter is, else OK; the message names the counters that raised the level.
The nodes publish it beside their JSON stats, from the same counters at the same moment.
"""
from __future__ import annotations

import json
from typing import Any, Iterable, Mapping

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from .config import flatten

HARDWARE_ID = "hogan_rig"
LEVEL_NAMES = {DiagnosticStatus.OK: "OK", DiagnosticStatus.WARN: "WARN", DiagnosticStatus.ERROR: "ERROR"}



def _raised(flat: Mapping[str, Any], keys: Iterable[str]) -> list[str]:
    # a key absent from this node's counters (e.g. a realtime-only one in lockstep) raises nothing
    return [k for k in keys if k in flat and isinstance(flat[k], (int, float, bool)) and flat[k]]


def status(node: str, what: str, counters: Mapping[str, Any], warn_keys: Iterable[str] = (),
           error_keys: Iterable[str] = ()) -> DiagnosticStatus:
    """One node's DiagnosticStatus from its counters (keys as in its JSON stats, dotted when nested)."""
    flat = flatten(counters)
    errors, warns = _raised(flat, error_keys), _raised(flat, warn_keys)
    level = DiagnosticStatus.ERROR if errors else DiagnosticStatus.WARN if warns else DiagnosticStatus.OK
    raised = errors or warns
    msg = "OK" if not raised else ", ".join(f"{k}={json.dumps(flat[k])}" for k in raised)
    return DiagnosticStatus(
        level=level, name=f"{node}: {what}", message=msg, hardware_id=HARDWARE_ID,
        values=[KeyValue(key=k, value=json.dumps(v, sort_keys=True)) for k, v in sorted(flat.items())])


def array(stamp: Time, *statuses: DiagnosticStatus) -> DiagnosticArray:
    """The /diagnostics message."""
    m = DiagnosticArray(status=list(statuses))
    m.header.stamp = stamp
    return m


def values(st: DiagnosticStatus) -> dict[str, Any]:
    """The counters back from a DiagnosticStatus (flattened keys, JSON-decoded values)."""
    return {kv.key: json.loads(kv.value) for kv in st.values}
