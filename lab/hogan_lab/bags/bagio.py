"""Reading a recorded run from its bag alone (the MCAP file; metadata.yaml only as a fallback).

Uses the `mcap` reader directly (no rosbags), and rclpy.serialization with the message
classes imported from the type names, so analysis needs nothing but the bag and the
interface packages.

    bag = open_bag("bags/fig3")
    bag.topics()                      # {topic: type}
    bag.config()                      # {"rig": {...}, "controller": {...}, ...}
    for t_ns, msg in bag.messages("/rig/joint_pots"): ...
    a = bag.to_arrays("/impedance_controller/state"); a["columns"]["fx"]

Times: ``log_time`` is the recorder's receive time (ns, its clock: see format.py);
``stamp`` / ``stamp_ns`` are the header stamps (s / ns), i.e. t_k in lockstep runs.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import yaml
from mcap.reader import make_reader

from rig_bus.stamp import to_ns
from hogan_lab.bags.format import (CONFIG_RECORD, CUSTOM_DATA_PREFIX, MCAP_MAGIC, RECORDER_RECORD, RECOVER_HINT,
                                    BagError, recording_pid)
from hogan_lab.bags.schemas import message_class


def _rows(topic: str, name: str, rows: list[Any]) -> np.ndarray:
    """Stack per-message sequences into (N, k) float64; ValueError naming topic if k varies."""
    lens = {len(r) for r in rows}
    if len(lens) > 1:
        raise ValueError(f"{topic}: field {name!r} has varying lengths {sorted(lens)}; cannot stack")
    k = lens.pop() if lens else 0
    return np.asarray(rows, dtype=np.float64).reshape(len(rows), k)


@dataclass(frozen=True)
class Bag:
    """A finished bag (folder with metadata.yaml, or a bare .mcap)."""

    path: Path  # bag folder (or the .mcap itself when opened bare)
    mcap_path: Path
    # topic -> [(log_time ns, CDR bytes)] of the topics preload() read; raw_messages serves them from here
    _preloaded: dict = field(default_factory=dict, compare=False, repr=False)

    def preload(self, topics: Iterator[str] | list[str]) -> None:
        """Read these topics' messages in one pass over the file (each later read of them is from memory).
        Why: the MCAP reader decompresses every chunk for each topic it is asked for, and every chunk
        holds every topic: an analysis reading 9 topics one by one read the file 9 times."""
        want = [t for t in dict.fromkeys(topics) if t in self.topics() and t not in self._preloaded]
        if not want:
            return
        got: dict[str, list[tuple[int, bytes]]] = {t: [] for t in want}
        for _schema, channel, m in self._reader_iter("iter_messages", topics=want, log_time_order=False):
            got[channel.topic].append((m.log_time, m.data))
        self._preloaded.update(got)

    def _reader_iter(self, fn: str, **kw: Any) -> Iterator[Any]:
        with open(self.mcap_path, "rb") as fh:
            yield from getattr(make_reader(fh), fn)(**kw)

    def _summary(self) -> Any:
        with open(self.mcap_path, "rb") as fh:
            s = make_reader(fh).get_summary()
        if s is None:
            raise BagError(f"{self.mcap_path}: no MCAP summary; recover with {RECOVER_HINT.format(bag=self.path)}")
        return s

    def topics(self) -> dict[str, str]:
        """{topic: 'pkg/msg/Type'} of every recorded channel."""
        s = self._summary()
        return {c.topic: s.schemas[c.schema_id].name for c in s.channels.values()}

    def counts(self) -> dict[str, int]:
        """{topic: number of messages} from the MCAP statistics."""
        s = self._summary()
        per = s.statistics.channel_message_counts if s.statistics else {}
        return {c.topic: int(per.get(cid, 0)) for cid, c in s.channels.items()}

    def channel_metadata(self, topic: str) -> dict[str, str]:
        """The MCAP channel metadata of `topic` (offered_qos_profiles, topic_type_hash)."""
        for c in self._summary().channels.values():
            if c.topic == topic:
                return dict(c.metadata)
        raise KeyError(f"topic {topic!r} is not in bag {self.path}")

    def mcap_metadata(self) -> dict[str, dict[str, str]]:
        """Every MCAP metadata record, {name: {key: value}} (later records win)."""
        return {m.name: dict(m.metadata) for m in self._reader_iter("iter_metadata")}

    def rosbag2_metadata(self) -> dict[str, Any]:
        """rosbag2_bagfile_information from metadata.yaml ({} for a bare .mcap)."""
        f = self.path / "metadata.yaml"
        if not self.path.is_dir() or not f.is_file():
            return {}
        return yaml.safe_load(f.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]

    def config(self) -> dict[str, Any]:
        """The run configuration the recorder was given: {section: value}."""
        strings = self.mcap_metadata().get(CONFIG_RECORD)
        if strings is None:  # e.g. an MCAP rewritten by a tool that drops metadata records
            custom = self.rosbag2_metadata().get("custom_data") or {}
            strings = {k[len(CUSTOM_DATA_PREFIX):]: v for k, v in custom.items() if k.startswith(CUSTOM_DATA_PREFIX)}
        return {k: json.loads(v) for k, v in strings.items()}

    def recorder_info(self) -> dict[str, str]:
        """How the bag was recorded (argv, start time, which clock log_time uses)."""
        return self.mcap_metadata().get(RECORDER_RECORD, {})

    def raw_messages(self, topic: str) -> Iterator[tuple[int, bytes]]:
        """(log_time ns, CDR bytes) of `topic` in the order received. KeyError if absent."""
        if topic in self._preloaded:
            yield from self._preloaded[topic]
            return
        if topic not in self.topics():
            raise KeyError(f"topic {topic!r} is not in bag {self.path}; it has {sorted(self.topics())}")
        for _schema, _channel, m in self._reader_iter("iter_messages", topics=[topic], log_time_order=False):
            yield m.log_time, m.data

    def messages(self, topic: str) -> Iterator[tuple[int, Any]]:
        """(log_time ns, deserialized ROS message) of `topic` in the order received."""
        from rclpy.serialization import deserialize_message

        cls = message_class(self.topics()[topic]) if topic in self.topics() else None
        for t, data in self.raw_messages(topic):
            yield t, deserialize_message(data, cls)

    def to_arrays(self, topic: str) -> dict[str, Any]:
        """numpy arrays of one of the project's topics (N = messages, in the order received).

        Always: log_time (N,) int64 ns. Stamped types: stamp_ns (N,) int64, stamp (N,) s.
        JointState: name (tuple), position/velocity/effort (N, k). WrenchStamped: force (N, 2)
        N (x, y), torque_z (N,) N m, frame_id. PointStamped: xy (N, 2) m, frame_id.
        Float64MultiArray: data (N, k), labels (tuple from layout.dim[0].label, comma-separated),
        columns {label: (N,)} when labels match k. Clock: clock_ns (N,), clock (N,) s. Bool: data (N,).
        ValueError naming the topic for other types.
        """
        type_name = self.topics().get(topic)
        if type_name is None:
            raise KeyError(f"topic {topic!r} is not in bag {self.path}")
        msgs = list(self.messages(topic))
        out: dict[str, Any] = {"log_time": np.array([t for t, _ in msgs], dtype=np.int64)}
        ms = [m for _, m in msgs]
        if type_name in ("sensor_msgs/msg/JointState", "geometry_msgs/msg/WrenchStamped",
                         "geometry_msgs/msg/PointStamped"):
            out["stamp_ns"] = np.array([to_ns(m.header.stamp) for m in ms], dtype=np.int64)
            out["stamp"] = out["stamp_ns"] * 1e-9
            out["frame_id"] = ms[0].header.frame_id if ms else ""
        if type_name == "sensor_msgs/msg/JointState":
            out["name"] = tuple(ms[0].name) if ms else ()
            for f in ("position", "velocity", "effort"):
                out[f] = _rows(topic, f, [list(getattr(m, f)) for m in ms])
        elif type_name == "geometry_msgs/msg/WrenchStamped":
            out["force"] = np.array([[m.wrench.force.x, m.wrench.force.y] for m in ms], dtype=np.float64).reshape(-1, 2)
            out["torque_z"] = np.array([m.wrench.torque.z for m in ms], dtype=np.float64)
        elif type_name == "geometry_msgs/msg/PointStamped":
            out["xy"] = np.array([[m.point.x, m.point.y] for m in ms], dtype=np.float64).reshape(-1, 2)
        elif type_name == "std_msgs/msg/Float64MultiArray":
            out["data"] = _rows(topic, "data", [list(m.data) for m in ms])
            label = ms[0].layout.dim[0].label if ms and ms[0].layout.dim else ""
            out["labels"] = tuple(s.strip() for s in label.split(",")) if label else ()
            if out["labels"] and len(out["labels"]) == out["data"].shape[1]:
                out["columns"] = {k: out["data"][:, i] for i, k in enumerate(out["labels"])}
            else:
                out["columns"] = {}
        elif type_name == "rosgraph_msgs/msg/Clock":
            out["clock_ns"] = np.array([to_ns(m.clock) for m in ms], dtype=np.int64)
            out["clock"] = out["clock_ns"] * 1e-9
        elif type_name == "std_msgs/msg/Bool":
            out["data"] = np.array([m.data for m in ms], dtype=bool)
        else:
            raise ValueError(f"to_arrays: no array layout for topic {topic!r} of type {type_name}")
        return out


def unfinished_bag_error(bag_dir: Path, what: str, pid: int | None) -> BagError:
    """The error for an unfinished bag (`what` it lacks): still being recorded (pid: its recorder's, from
    format.recording_pid; wait for the recorder to stop), else its recorder died (recover it). One wording
    for every reader (hogan-analyze, hogan-animate, the orchestrator's analysis)."""
    if pid is not None:
        by = f" by process {pid}" if pid else ""
        return BagError(f"bag {bag_dir} is still being recorded{by} ({what} yet): open it once its recorder has "
                        "stopped (SIGINT finishes the bag)")
    return BagError(f"bag {bag_dir} {what} (recorder killed?); recover with " + RECOVER_HINT.format(bag=bag_dir))


def open_bag(path: str | os.PathLike[str]) -> Bag:
    """Open a finished bag folder (or a .mcap file). BagError if unfinished: still being recorded, or
    saying how to recover."""
    p = Path(path)
    if p.is_dir():
        files = sorted(p.glob("*.mcap"))
        meta = p / "metadata.yaml"
        if meta.is_file():
            info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
            if info.get("storage_identifier") != "mcap":
                raise BagError(f"bag {p}: storage {info.get('storage_identifier')!r} is not mcap")
            files = [p / Path(f).name for f in info["relative_file_paths"]]
        if len(files) != 1:
            raise BagError(f"bag {p}: expected exactly one .mcap file, found {[f.name for f in files]}")
        mcap_path = files[0]
        if not meta.is_file():
            pid = recording_pid(p)
            if pid is None and meta.is_file():  # its recorder finished between the two looks
                return open_bag(p)
            raise unfinished_bag_error(p, "has no metadata.yaml", pid)
    elif p.is_file() and p.suffix == ".mcap":
        mcap_path = p
    else:
        raise BagError(f"{str(p)!r} is neither a bag folder nor an .mcap file")
    if not mcap_path.is_file():
        raise BagError(f"bag {p}: {mcap_path.name} is missing")
    with open(mcap_path, "rb") as fh:
        head = fh.read(len(MCAP_MAGIC))
        fh.seek(max(0, mcap_path.stat().st_size - len(MCAP_MAGIC)))
        tail = fh.read(len(MCAP_MAGIC))
    if head != MCAP_MAGIC:
        raise BagError(f"{mcap_path} is not an MCAP file")
    if tail != MCAP_MAGIC:
        where = p if p.is_dir() else mcap_path.parent
        raise unfinished_bag_error(where, f"has no footer in {mcap_path.name}", recording_pid(where))
    return Bag(p, mcap_path)
