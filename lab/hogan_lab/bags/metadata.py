"""metadata.yaml (rosbag2_bagfile_information v9), the config strings stored in the bag, atomic writes."""
from __future__ import annotations

import datetime as _dt
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

from hogan_lab.bags.format import ROS_DISTRO, ROSBAG2_VERSION
from hogan_lab.bags.qos import OfferedQos


def config_strings(config: Mapping[str, Any]) -> dict[str, str]:
    """{section: JSON text} as stored in the bag; TypeError naming a section not JSON-serialisable."""
    out: dict[str, str] = {}
    for section, value in config.items():
        if not isinstance(section, str) or not section:
            raise TypeError(f"config section name {section!r} must be a non-empty string")
        try:
            out[section] = json.dumps(value, sort_keys=True, allow_nan=True)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"config section {section!r} is not JSON-serialisable: {exc}") from None
    return out


@dataclass
class TopicStats:
    """What metadata.yaml says about one topic."""

    name: str
    type: str
    offered_qos: list[OfferedQos] = field(default_factory=list)
    type_hash: str = ""  # RIHS01_<64 hex>, or '' if unknown
    message_count: int = 0
    qos_text: str | None = None  # verbatim YAML (recovered bags), used instead of offered_qos


def rosbag2_metadata(
    topics: Sequence[TopicStats],
    file_name: str,
    start_ns: int,
    end_ns: int,
    custom_data: Mapping[str, str] | None = None,
) -> dict[str, Any]:
    """The rosbag2_bagfile_information mapping (version 9, storage mcap, one file)."""
    count = sum(t.message_count for t in topics)
    duration = max(0, end_ns - start_ns) if count else 0
    start = start_ns if count else 0

    def qos_list(t: TopicStats) -> list[dict[str, Any]]:
        if t.qos_text is not None:
            return yaml.safe_load(t.qos_text) or []
        return [q.to_rosbag2() for q in t.offered_qos]

    return {
        "version": ROSBAG2_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": count,
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.type,
                    "serialization_format": "cdr",
                    "offered_qos_profiles": qos_list(t),
                    "type_description_hash": t.type_hash,
                },
                "message_count": t.message_count,
            }
            for t in topics
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [
            {
                "path": file_name,
                "starting_time": {"nanoseconds_since_epoch": start},
                "duration": {"nanoseconds": duration},
                "message_count": count,
            }
        ],
        "custom_data": dict(custom_data or {}),
        "ros_distro": ROS_DISTRO,
    }


def dump_yaml(data: Any) -> str:
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False, width=1 << 16)


def write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def default_bag_name(now: _dt.datetime | None = None) -> str:
    """rosbag2_YYYY_MM_DD-HH_MM_SS, as ros2 bag record names its folders."""
    return (now or _dt.datetime.now()).strftime("rosbag2_%Y_%m_%d-%H_%M_%S")

