"""Bag recorder: any running graph -> a rosbag2 folder (metadata.yaml + one MCAP file).

The bag is what ``ros2 bag record -s mcap`` (Jazzy, metadata version 9) writes:
MCAP profile ``ros2``, CDR messages, ``ros2msg`` schemas built like rosbag2's
LocalMessageDefinitionSource, channel metadata ``offered_qos_profiles`` (YAML)
and ``topic_type_hash`` (RIHS01_...), a ``rosbag2`` metadata record at the end,
and the rosbag2 ``metadata.yaml``. On top, the run configuration travels inside
the bag: the MCAP metadata record ``hogan/config`` ({section: JSON}) and the
same strings in ``metadata.yaml`` ``custom_data`` (keys ``hogan/config/<section>``).

Time stamps: MCAP ``log_time`` = receive time in ns on the recorder node's clock
(wall time, or simulated time with ``--use-sim-time``, as rosbag2 does);
``publish_time`` = the DDS source time stamp in ns (wall clock, as rosbag2
Jazzy's send_timestamp); ``sequence`` = the publisher's sequence number
(truncated to 32 bit), so that gaps are visible. Lockstep analysis should use
the header stamps inside the messages, which are t_k.

Crash safety: chunks are small and flushed every ``flush_period_s``; after a
SIGKILL every complete chunk is recoverable with ``hogan-record --recover BAG``.

The module imports no rclpy at import time: everything above ``Recorder`` is a
plain core (format, QoS, schemas, config, recovery); ``Recorder`` is the thin node.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import re
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import yaml
from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

ROSBAG2_VERSION = 9  # rosbag2 Jazzy metadata version
ROS_DISTRO = "jazzy"
CONFIG_RECORD = "hogan/config"
RECORDER_RECORD = "hogan/recorder"
CUSTOM_DATA_PREFIX = "hogan/config/"
DEFAULT_QOS_DEPTH = 1000
DEFAULT_CHUNK_BYTES = 64 * 1024
LIBRARY = "hogan_lab.bags.recorder (mcap-python)"
_DELIMITER = "=" * 80 + "\n"
# rmw's "infinite" duration, which rosbag2 writes as sec/nsec of INT64_MAX ns.
INFINITE_NS = 2**63 - 1
RECOVER_HINT = "hogan-record --recover {bag}"
NODE_PARAMS_SECTION = "node_parameters"  # config section: {node: {parameter: value}} (--all)


class BagError(RuntimeError):
    """A bag folder or file that cannot be written or read as asked (message names it)."""


# --------------------------------------------------------------------------- schemas

_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_IDL_INCLUDE = re.compile(r'(?:^|\n)#include\s+(?:"|<)([a-zA-Z0-9_/]+)\.idl(?:"|>)')
_PRIMITIVES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 string".split()
)
_TYPE_NAME = re.compile(r"^([a-zA-Z][a-zA-Z0-9_]*)/(?:([a-zA-Z][a-zA-Z0-9_]*)/)?([a-zA-Z][a-zA-Z0-9_]*)$")


def split_type_name(type_name: str) -> tuple[str, str, str]:
    """'pkg/msg/Type' or 'pkg/Type' -> (pkg, 'msg', 'Type'); ValueError naming a bad type_name."""
    m = _TYPE_NAME.match(type_name)
    if not m:
        raise ValueError(f"type_name {type_name!r} is not of the form pkg/msg/Type")
    return m.group(1), m.group(2) or "msg", m.group(3)


def interface_share_dirs(package: str) -> list[Path]:
    """Where `package`'s share/ folder may be: the ament index, else the venv's sys.prefix/share."""
    dirs: list[Path] = []
    try:
        from ament_index_python.packages import get_package_share_directory

        dirs.append(Path(get_package_share_directory(package)))
    except Exception:  # no AMENT_PREFIX_PATH (pip install) or package not indexed
        pass
    dirs.append(Path(sys.prefix) / "share" / package)
    return dirs


def _read_interface(type_name: str, ext: str) -> str | None:
    pkg, ns, name = split_type_name(type_name)
    for d in interface_share_dirs(pkg):
        f = d / ns / f"{name}{ext}"
        if f.is_file():
            return f.read_text(encoding="utf-8")
    return None


def _msg_dependencies(text: str, package: str) -> list[str]:
    deps = set()
    for m in _MSG_FIELD_TYPE.finditer(text):
        t = m.group(1)
        if t in _PRIMITIVES:
            continue
        deps.add(t if "/" in t else f"{package}/{t}")
    return sorted(deps)  # rosbag2 keeps them in a std::set


def message_definition(
    type_name: str, read: Callable[[str, str], str | None] = _read_interface
) -> tuple[str, str]:
    """The complete definition of `type_name` as rosbag2 Jazzy stores it: (encoding, text).

    ros2msg: the .msg text, then each dependency once (depth first, sorted), each after a
    line of 80 '=' and a line 'MSG: <name as written>'. Falls back to ros2idl if no .msg
    exists. `read(type_name, ext)` returns a file's text or None. LookupError if neither.
    """
    seen: set[str] = set()

    def walk(name: str, ext: str, depth: int) -> str:
        if depth <= 0:
            raise LookupError(f"message definition of {type_name!r}: dependencies nest too deep")
        text = read(name, ext)
        if text is None:
            raise FileNotFoundError(name)
        if ext == ".msg":
            deps = _msg_dependencies(text, split_type_name(name)[0])
            tag = "MSG: "
        else:
            deps = sorted(set(_IDL_INCLUDE.findall(text)))
            tag = "IDL: "
        out = text
        for dep in deps:
            if dep not in seen:
                seen.add(dep)
                out += "\n" + _DELIMITER + tag + dep + "\n" + walk(dep, ext, depth - 1)
        return out

    split_type_name(type_name)
    try:
        return "ros2msg", walk(type_name, ".msg", 50)
    except FileNotFoundError:
        seen.clear()
    try:
        return "ros2idl", _DELIMITER + "IDL: " + type_name + "\n" + walk(type_name, ".idl", 50)
    except FileNotFoundError as exc:
        raise LookupError(f"no .msg or .idl definition found for {type_name!r} (missing {exc})") from None


def lookup_type_hash(type_name: str) -> str:
    """RIHS01 type hash of `type_name` from the rosidl type description (share/<pkg>/msg/<T>.json).

    '' if that file is absent. The recorder prefers the hash the publishers announce.
    """
    text = _read_interface(type_name, ".json")
    if text is None:
        return ""
    full = "{}/{}/{}".format(*split_type_name(type_name))
    for entry in json.loads(text).get("type_hashes", []):
        if entry.get("type_name") == full:
            return str(entry.get("hash_string", ""))
    return ""


# --------------------------------------------------------------------------- QoS


@dataclass(frozen=True)
class OfferedQos:
    """One publisher's offered QoS, in rmw terms (strings as rmw_qos_*_policy_to_str, times in ns)."""

    history: str = "unknown"  # keep_last | keep_all | system_default | unknown
    depth: int = 0  # messages (0 when the middleware does not report it)
    reliability: str = "reliable"  # reliable | best_effort | system_default | best_available | unknown
    durability: str = "volatile"  # volatile | transient_local | system_default | best_available | unknown
    deadline_ns: int = INFINITE_NS  # ns
    lifespan_ns: int = INFINITE_NS  # ns
    liveliness: str = "automatic"  # automatic | manual_by_topic | system_default | best_available | unknown
    liveliness_lease_duration_ns: int = INFINITE_NS  # ns
    avoid_ros_namespace_conventions: bool = False

    def to_rosbag2(self) -> dict[str, Any]:
        """The v9 YAML mapping rosbag2_storage writes for one QoS profile."""

        def t(ns: int) -> dict[str, int]:
            return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}

        return {
            "history": self.history,
            "depth": self.depth,
            "reliability": self.reliability,
            "durability": self.durability,
            "deadline": t(self.deadline_ns),
            "lifespan": t(self.lifespan_ns),
            "liveliness": self.liveliness,
            "liveliness_lease_duration": t(self.liveliness_lease_duration_ns),
            "avoid_ros_namespace_conventions": self.avoid_ros_namespace_conventions,
        }


def qos_yaml(profiles: Sequence[OfferedQos]) -> str:
    """The string rosbag2 puts in the MCAP channel metadata 'offered_qos_profiles'."""
    if not profiles:
        return ""
    return yaml.safe_dump([p.to_rosbag2() for p in profiles], sort_keys=False, default_flow_style=False)


def request_for_offers(offers: Sequence[OfferedQos]) -> tuple[bool, bool]:
    """(reliable, transient_local) for a subscription that matches every offer (rosbag2's rule)."""
    if not offers:
        return True, False
    return (
        all(o.reliability == "reliable" for o in offers),
        all(o.durability == "transient_local" for o in offers),
    )


# --------------------------------------------------------------------------- config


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


def load_config_args(json_files: Sequence[str] = (), pairs: Sequence[str] = ()) -> dict[str, Any]:
    """Merge ``--config-json [SECTION=]FILE`` and ``--config KEY=VALUE`` into {section: value}.

    FILE is JSON or YAML; without SECTION= it must be a mapping of sections. KEY may be
    dotted (``impedance.K``) to set a nested key; VALUE is parsed as JSON, else kept a string.
    """
    config: dict[str, Any] = {}
    for spec in json_files:
        section, sep, fname = spec.partition("=")
        if not sep:
            section, fname = "", spec
        path = Path(fname)
        if not path.is_file():
            raise ValueError(f"--config-json {spec!r}: file {fname!r} not found")
        try:
            value = yaml.safe_load(path.read_text(encoding="utf-8"))
        except yaml.YAMLError as exc:
            raise ValueError(f"--config-json {spec!r}: not JSON/YAML: {exc}") from None
        if section:
            config[section] = value
        elif isinstance(value, dict):
            config.update({str(k): v for k, v in value.items()})
        else:
            raise ValueError(f"--config-json {spec!r}: without SECTION= the file must hold a mapping")
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"--config {pair!r}: expected KEY=VALUE")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        *parents, leaf = key.split(".")
        node = config
        for p in parents:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ValueError(f"--config {pair!r}: {p!r} already holds a non-mapping value")
        node[leaf] = value
    config_strings(config)  # fail now, not at the end of a run
    return config


# --------------------------------------------------------------------------- metadata.yaml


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


def _dump_yaml(data: Any) -> str:
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=False, width=1 << 16)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def default_bag_name(now: _dt.datetime | None = None) -> str:
    """rosbag2_YYYY_MM_DD-HH_MM_SS, as ros2 bag record names its folders."""
    return (now or _dt.datetime.now()).strftime("rosbag2_%Y_%m_%d-%H_%M_%S")


# --------------------------------------------------------------------------- writer


@dataclass(frozen=True)
class BagSummary:
    """What a finished bag holds."""

    path: Path  # the bag folder
    mcap_path: Path
    counts: dict[str, int]  # topic -> messages written
    start_ns: int  # first log_time, ns
    end_ns: int  # last log_time, ns

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())

    def table(self) -> str:
        width = max([len(t) for t in self.counts] + [5])
        lines = [f"bag: {self.path}", f"{'topic':<{width}}  messages"]
        lines += [f"{t:<{width}}  {n:8d}" for t, n in sorted(self.counts.items())]
        lines.append(f"{'total':<{width}}  {self.message_count:8d}")
        return "\n".join(lines)


class BagWriter:
    """Writes one rosbag2 folder; no ROS needed (serialized CDR in, bag out).

    Refuses an existing folder. Writes the configuration first (so that a killed run
    keeps it), chunks of `chunk_bytes`, and metadata.yaml on close().
    """

    def __init__(
        self,
        bag_dir: str | os.PathLike[str],
        config: Mapping[str, Any] | None = None,
        recorder_info: Mapping[str, str] | None = None,
        chunk_bytes: int = DEFAULT_CHUNK_BYTES,
    ) -> None:
        self.path = Path(bag_dir)
        if self.path.exists():
            raise BagError(f"bag folder {str(self.path)!r} already exists; refusing to overwrite it")
        if chunk_bytes <= 0:
            raise ValueError(f"chunk_bytes must be > 0 (got {chunk_bytes})")
        self._config = config_strings(config or {})
        self.path.mkdir(parents=True)
        self.mcap_path = self.path / f"{self.path.name}_0.mcap"
        self._fh = open(self.mcap_path, "wb")
        self._mcap = Writer(self._fh, chunk_size=chunk_bytes, compression=CompressionType.NONE)
        self._mcap.start(profile="ros2", library=LIBRARY)
        self._lock = threading.Lock()
        self._topics: dict[str, TopicStats] = {}
        self._channel: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._start_ns: int | None = None
        self._end_ns = 0
        self._closed = False
        if self._config:
            self._mcap.add_metadata(CONFIG_RECORD, self._config)
        if recorder_info:
            self._mcap.add_metadata(RECORDER_RECORD, dict(recorder_info))
        self._mcap.flush()

    @property
    def counts(self) -> dict[str, int]:
        with self._lock:
            return {t: s.message_count for t, s in self._topics.items()}

    @property
    def config(self) -> dict[str, str]:
        return dict(self._config)

    def add_config(self, section: str, value: Any) -> None:
        """Set one configuration section while recording (a new hogan/config record: the last wins)."""
        strings = config_strings({section: value})
        with self._lock:
            if self._closed:
                raise BagError(f"bag {self.path} is closed")
            self._config.update(strings)
            self._mcap.add_metadata(CONFIG_RECORD, dict(self._config))

    def add_topic(
        self,
        topic: str,
        type_name: str,
        offered_qos: Sequence[OfferedQos] = (),
        type_hash: str | None = None,
        definition: tuple[str, str] | None = None,
    ) -> int:
        """Register a topic (schema + channel); returns its channel id. BagError if re-typed.

        type_hash None: looked up from the rosidl type description; definition None: built
        from the .msg files (message_definition).
        """
        if type_hash is None:
            type_hash = lookup_type_hash(type_name)
        with self._lock:
            if topic in self._topics:
                if self._topics[topic].type != type_name:
                    raise BagError(f"topic {topic!r} already recorded as {self._topics[topic].type}")
                return self._channel[topic]
            if type_name not in self._schemas:
                enc, text = definition if definition is not None else message_definition(type_name)
                self._schemas[type_name] = self._mcap.register_schema(
                    name=type_name, encoding=enc, data=text.encode("utf-8")
                )
            # metadata.yaml must repeat the channel's QoS exactly: readers (rosbags) match on it
            stats = TopicStats(topic, type_name, list(offered_qos), type_hash)
            cid = self._mcap.register_channel(
                topic=topic,
                message_encoding="cdr",
                schema_id=self._schemas[type_name],
                metadata={"offered_qos_profiles": qos_yaml(stats.offered_qos), "topic_type_hash": type_hash},
            )
            self._topics[topic] = stats
            self._channel[topic] = cid
            return cid

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None,
              sequence: int = 0) -> None:
        """Append one serialized message (log_time in ns on the recorder's clock)."""
        with self._lock:
            if self._closed:
                return  # late callback during shutdown: the file is already final
            cid = self._channel[topic]
            self._mcap.add_message(
                channel_id=cid,
                log_time=log_time_ns,
                data=data,
                publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
                sequence=sequence & 0xFFFFFFFF,
            )
            self._topics[topic].message_count += 1
            if self._start_ns is None or log_time_ns < self._start_ns:
                self._start_ns = log_time_ns
            self._end_ns = max(self._end_ns, log_time_ns)

    def flush(self) -> None:
        """Close the chunk in progress and hand it to the OS (survives SIGKILL of this process)."""
        with self._lock:
            if not self._closed:
                self._mcap.flush()

    def close(self) -> BagSummary:
        """Finish the MCAP (summary, footer) and write metadata.yaml. Idempotent."""
        with self._lock:
            if not self._closed:
                self._closed = True
                meta = self._metadata()
                self._mcap.add_metadata("rosbag2", {"serialized_metadata": _dump_yaml(meta)})
                self._mcap.finish()
                self._fh.close()
                _write_atomic(self.path / "metadata.yaml", _dump_yaml({"rosbag2_bagfile_information": meta}))
            return BagSummary(
                self.path, self.mcap_path, {t: s.message_count for t, s in self._topics.items()},
                self._start_ns or 0, self._end_ns,
            )

    def _metadata(self) -> dict[str, Any]:
        custom = {CUSTOM_DATA_PREFIX + k: v for k, v in self._config.items()}
        return rosbag2_metadata(
            list(self._topics.values()), self.mcap_path.name, self._start_ns or 0, self._end_ns, custom
        )


# --------------------------------------------------------------------------- recovery


@dataclass(frozen=True)
class RecoverReport:
    """Outcome of recover_bag()."""

    path: Path  # bag folder
    mcap_path: Path  # the rebuilt, finished MCAP
    original: Path | None  # the truncated original, kept beside it (None if nothing was done)
    counts: dict[str, int]
    complete: bool  # True if the original already had a footer (nothing was lost)
    stop_reason: str  # why reading stopped ('' if the file was complete)


def _find_mcap(bag_dir: Path) -> Path:
    files = sorted(p for p in bag_dir.glob("*.mcap"))
    if len(files) != 1:
        raise BagError(f"bag folder {str(bag_dir)!r}: expected exactly one .mcap file, found {len(files)}")
    return files[0]


def recover_bag(bag_dir: str | os.PathLike[str]) -> RecoverReport:
    """Rebuild a finished MCAP + metadata.yaml from a recorder killed mid-run (SIGKILL, power loss).

    Streams every complete record from the (possibly truncated) MCAP, writes them into a new
    finished file of the same name, and keeps the original as '<name>.mcap.truncated'. The
    chunk that was being written when the process died is lost (at most flush_period_s).
    """
    bag = Path(bag_dir)
    if not bag.is_dir():
        raise BagError(f"recover: {str(bag)!r} is not a bag folder")
    src = _find_mcap(bag)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    metadata: list[Metadata] = []
    complete, reason = False, ""
    with open(src, "rb") as fh:
        reader = StreamReader(fh, record_size_limit=1 << 30)
        it = iter(reader.records)
        while True:
            try:
                rec = next(it)
            except StopIteration:
                complete = True
                break
            except (McapError, EOFError, ValueError, OSError, IndexError) as exc:
                # the tail of a killed writer: a half-written record or chunk
                reason = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
                break
            except Exception as exc:  # struct.error, zstd errors: also a damaged tail
                reason = f"{type(exc).__name__}: {exc}"
                break
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                messages.append(rec)
            elif isinstance(rec, Metadata) and rec.name != "rosbag2":
                metadata.append(rec)
    counts: dict[str, int] = {c.topic: 0 for c in channels.values()}
    if complete and (bag / "metadata.yaml").is_file():
        for m in messages:
            counts[channels[m.channel_id].topic] += 1
        return RecoverReport(bag, src, None, counts, True, "")
    original = src.with_name(src.name + ".truncated")
    os.replace(src, original)
    with open(src, "wb") as out:
        w = Writer(out, chunk_size=1 << 20, compression=CompressionType.NONE)
        w.start(profile="ros2", library=LIBRARY + " recover")
        for md in metadata:
            w.add_metadata(md.name, dict(md.metadata))
        sid_map = {
            sid: w.register_schema(name=s.name, encoding=s.encoding, data=s.data) for sid, s in schemas.items()
        }
        cid_map: dict[int, int] = {}
        topics: dict[int, TopicStats] = {}
        for cid, c in channels.items():
            if c.schema_id and c.schema_id not in sid_map:
                continue  # its schema was in the lost tail: its messages cannot be decoded
            cid_map[cid] = w.register_channel(
                topic=c.topic, message_encoding=c.message_encoding,
                schema_id=sid_map.get(c.schema_id, 0), metadata=dict(c.metadata),
            )
            schema = schemas.get(c.schema_id)
            topics[cid] = TopicStats(
                c.topic, schema.name if schema else "", type_hash=c.metadata.get("topic_type_hash", ""),
                qos_text=c.metadata.get("offered_qos_profiles", ""),
            )
        start, end = None, 0
        for m in messages:
            if m.channel_id not in cid_map:
                continue
            w.add_message(cid_map[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
            topics[m.channel_id].message_count += 1
            start = m.log_time if start is None else min(start, m.log_time)
            end = max(end, m.log_time)
        custom: dict[str, str] = {}
        for md in metadata:
            if md.name == CONFIG_RECORD:
                custom.update({CUSTOM_DATA_PREFIX + k: v for k, v in md.metadata.items()})
        custom["hogan/recovered_from"] = original.name
        meta = rosbag2_metadata(list(topics.values()), src.name, start or 0, end, custom)
        w.add_metadata("rosbag2", {"serialized_metadata": _dump_yaml(meta)})
        w.finish()
    _write_atomic(bag / "metadata.yaml", _dump_yaml({"rosbag2_bagfile_information": meta}))
    return RecoverReport(
        bag, src, original, {t.name: t.message_count for t in topics.values()}, complete, reason
    )


# --------------------------------------------------------------------------- selection


@dataclass(frozen=True)
class TopicSelection:
    """Which topics to record: an explicit list, a regex (re.search, like ros2 bag -e), or all."""

    topics: tuple[str, ...] = ()
    regex: str | None = None
    all_topics: bool = False

    def __post_init__(self) -> None:
        if not (self.topics or self.regex or self.all_topics):
            raise ValueError("topic selection is empty: give topics, a regex or all_topics=True")
        for t in self.topics:
            if not t.startswith("/"):
                raise ValueError(f"topic {t!r} must be absolute (start with '/')")
        if self.regex is not None:
            try:
                re.compile(self.regex)
            except re.error as exc:
                raise ValueError(f"regex {self.regex!r} is invalid: {exc}") from None

    def selects(self, topic: str) -> bool:
        """True if `topic` is to be recorded (regex: re.search, like ros2 bag record -e)."""
        return (
            self.all_topics
            or topic in self.topics
            or (self.regex is not None and re.search(self.regex, topic) is not None)
        )


# --------------------------------------------------------------------------- the node


def message_class(type_name: str) -> type:
    """'sensor_msgs/msg/JointState' -> the Python class; LookupError naming the type if absent."""
    import importlib

    pkg, ns, name = split_type_name(type_name)
    try:
        return getattr(importlib.import_module(f"{pkg}.{ns}"), name)
    except (ImportError, AttributeError):
        raise LookupError(f"message type {type_name!r} is not importable in this Python") from None


def _offered_from_rclpy(profile: Any) -> OfferedQos:
    def ns(d: Any) -> int:
        return int(d.nanoseconds)

    return OfferedQos(
        history=profile.history.name.lower(),
        depth=int(profile.depth),
        reliability=profile.reliability.name.lower(),
        durability=profile.durability.name.lower(),
        deadline_ns=ns(profile.deadline),
        lifespan_ns=ns(profile.lifespan),
        liveliness=profile.liveliness.name.lower(),
        liveliness_lease_duration_ns=ns(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


class Recorder:
    """Thin ROS layer: discovers topics, subscribes raw with matching QoS, feeds a BagWriter."""

    def __init__(
        self,
        writer: BagWriter,
        selection: TopicSelection,
        context: Any = None,
        use_sim_time: bool = False,
        qos_depth: int = DEFAULT_QOS_DEPTH,
        node_name: str = "hogan_recorder",
        log: Callable[[str], None] | None = None,
        node_params: bool = False,
    ) -> None:
        import rclpy
        from rclpy.node import Node
        from rclpy.parameter import Parameter

        if qos_depth < 1:
            raise ValueError(f"qos_depth must be >= 1 message (got {qos_depth})")
        self._rclpy = rclpy
        self.writer = writer
        self.selection = selection
        self.qos_depth = qos_depth
        self.node = Node(
            node_name,
            context=context,
            parameter_overrides=[Parameter("use_sim_time", value=bool(use_sim_time))],
        )
        self._subs: dict[str, Any] = {}
        self._warned: set[str] = set()
        self.node_params = node_params
        self._param_clients: dict[str, tuple[Any, Any]] = {}  # node -> (list, get) clients, until answered
        self._param_busy: set[str] = set()
        self.parameters: dict[str, dict[str, Any]] = {}  # node -> {parameter: value} at its discovery
        self._log = log or (lambda s: self.node.get_logger().info(s))
        self.received = 0  # all messages taken so far (drain detection)

    def discover(self) -> None:
        """Subscribe to every selected topic that has publishers and is not subscribed yet."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        for topic, types in self.node.get_topic_names_and_types():
            if not self.selection.selects(topic):
                continue
            if topic in self._subs:
                continue
            infos = self.node.get_publishers_info_by_topic(topic)
            if not infos:
                continue  # QoS comes from the publishers; wait for one
            if len(types) != 1:
                self._warn_once(topic, f"not recording {topic}: more than one type {types}")
                continue
            type_name = types[0]
            try:
                cls = message_class(type_name)
                definition = message_definition(type_name)
            except LookupError as exc:
                self._warn_once(topic, f"not recording {topic}: {exc}")
                continue
            offers = [_offered_from_rclpy(i.qos_profile) for i in infos]
            announced = next((str(i.topic_type_hash) for i in infos if str(i.topic_type_hash)), "")
            hash_str = announced or lookup_type_hash(type_name)
            reliable, latched = request_for_offers(offers)
            # Reliable: KEEP_ALL, so a full reader queue back-pressures the writer instead of
            # dropping its oldest samples (KEEP_LAST would, silently, when Python falls behind).
            qos = QoSProfile(
                history=HistoryPolicy.KEEP_ALL if reliable else HistoryPolicy.KEEP_LAST,
                depth=self.qos_depth,
                reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
            )
            self.writer.add_topic(topic, type_name, offers, hash_str, definition)
            self._subs[topic] = self.node.create_subscription(
                cls, topic, self._callback_for(topic), qos, raw=True
            )
            self._log(f"subscribed {topic} [{type_name}] {'reliable' if reliable else 'best_effort'}"
                      f"{' transient_local' if latched else ''}")

    def snapshot_parameters(self) -> None:
        """Ask every node of the graph once for all its parameters (list_parameters, get_parameters);
        the answers go into the bag's configuration, section NODE_PARAMS_SECTION {node: {name: value}},
        so that a bag of a graph started by hand says what produced it. Later changes: /parameter_events."""
        from rcl_interfaces.srv import GetParameters, ListParameters

        me = self.node.get_fully_qualified_name()
        for name, ns in self.node.get_node_names_and_namespaces():
            full = ns.rstrip("/") + "/" + name
            if full == me or full in self.parameters or full in self._param_busy:
                continue
            if full not in self._param_clients:
                self._param_clients[full] = (self.node.create_client(ListParameters, f"{full}/list_parameters"),
                                             self.node.create_client(GetParameters, f"{full}/get_parameters"))
            cli_l, cli_g = self._param_clients[full]
            if not (cli_l.service_is_ready() and cli_g.service_is_ready()):
                continue  # a request before the service is matched would be lost: next pass
            self._param_busy.add(full)
            fut = cli_l.call_async(ListParameters.Request())
            fut.add_done_callback(lambda f, full=full: self._on_param_list(full, f))

    def _on_param_list(self, full: str, fut: Any) -> None:
        from rcl_interfaces.srv import GetParameters

        names = sorted(fut.result().result.names)
        g = self._param_clients[full][1].call_async(GetParameters.Request(names=names))
        g.add_done_callback(lambda f: self._on_param_values(full, names, f))

    def _on_param_values(self, full: str, names: list[str], fut: Any) -> None:
        from rclpy.parameter import parameter_value_to_python

        values = {}
        for n, v in zip(names, fut.result().values):
            x = parameter_value_to_python(v)
            values[n] = list(x) if hasattr(x, "tolist") or isinstance(x, tuple) else x
        self.parameters[full] = values
        self._param_busy.discard(full)
        for cli in self._param_clients.pop(full):
            self.node.destroy_client(cli)
        self.writer.add_config(NODE_PARAMS_SECTION, self.parameters)
        self._log(f"parameters of {full}: {len(values)} in the bag's configuration")

    def _warn_once(self, topic: str, text: str) -> None:
        if topic not in self._warned:
            self._warned.add(topic)
            self.node.get_logger().warning(text)

    def _callback_for(self, topic: str) -> Callable[[bytes, Any], None]:
        clock = self.node.get_clock()
        writer = self.writer

        def on_message(data: bytes, info: Any) -> None:
            now = clock.now().nanoseconds
            src = info.get("source_timestamp") if isinstance(info, dict) else None
            seq = info.get("publication_sequence_number") if isinstance(info, dict) else None
            writer.write(topic, data, now, src or now, seq or 0)
            self.received += 1

        return on_message

    def matched(self, topics: Iterable[str]) -> bool:
        """True if every topic in `topics` is subscribed and sees at least one publisher."""
        return all(t in self._subs and self._subs[t].get_publisher_count() > 0 for t in topics)

    @property
    def topics(self) -> list[str]:
        return sorted(self._subs)

    def close(self) -> None:
        """Stop the subscriptions and destroy the node (the writer stays open)."""
        for sub in self._subs.values():
            self.node.destroy_subscription(sub)
        self._subs.clear()
        self.node.destroy_node()


def record(
    output: str | os.PathLike[str],
    selection: TopicSelection,
    config: Mapping[str, Any] | None = None,
    duration_s: float | None = None,
    use_sim_time: bool = False,
    ready_file: str | os.PathLike[str] | None = None,
    wait_topics: Sequence[str] = (),
    stop: threading.Event | None = None,
    context: Any = None,
    qos_depth: int = DEFAULT_QOS_DEPTH,
    discovery_period_s: float = 0.2,
    flush_period_s: float = 0.25,
    chunk_bytes: int = DEFAULT_CHUNK_BYTES,
    log: Callable[[str], None] = lambda s: print(s, flush=True),
    node_params: bool = False,
) -> BagSummary:
    """Record until `stop` is set or `duration_s` (wall s) passed; then finish the bag.

    `context` is an initialised rclpy Context (None: the default one, already init'ed).
    The ready file (JSON: pid, bag, topics) appears once every topic of selection.topics and
    `wait_topics` is subscribed and matched to a publisher (or after the first discovery
    pass when none is listed).
    """
    if duration_s is not None and duration_s <= 0:
        raise ValueError(f"duration_s must be > 0 s (got {duration_s})")
    for name, v in (("discovery_period_s", discovery_period_s), ("flush_period_s", flush_period_s)):
        if v <= 0:
            raise ValueError(f"{name} must be > 0 s (got {v})")
    from rclpy.executors import SingleThreadedExecutor

    stop = stop or threading.Event()
    bag = Path(output)
    info = {
        "argv": json.dumps(sys.argv),
        "started": _dt.datetime.now().astimezone().isoformat(),
        "log_time_clock": "ros_sim_time" if use_sim_time else "system_time",
        "publish_time": "dds_source_timestamp",
    }
    writer = BagWriter(bag, config, info, chunk_bytes)
    required = list(dict.fromkeys(list(selection.topics) + list(wait_topics)))
    rec = None
    executor = None
    try:
        rec = Recorder(writer, selection, context, use_sim_time, qos_depth, log=log, node_params=node_params)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(rec.node)
        log(f"recording into {bag} (if this process is killed: {RECOVER_HINT.format(bag=bag)})")
        t0 = time.monotonic()
        next_discovery = next_flush = t0
        ready = False
        while not stop.is_set():
            now = time.monotonic()
            if duration_s is not None and now - t0 >= duration_s:
                break
            if now >= next_discovery:
                rec.discover()
                if rec.node_params:
                    rec.snapshot_parameters()
                next_discovery = now + discovery_period_s
                if not ready and rec.matched(required):
                    ready = True
                    log(f"recording: {len(rec.topics)} topics")
                    if ready_file is not None:
                        _write_atomic(Path(ready_file), json.dumps(
                            {"pid": os.getpid(), "bag": str(bag), "topics": rec.topics}) + "\n")
            if now >= next_flush:
                writer.flush()
                next_flush = now + flush_period_s
            executor.spin_once(timeout_sec=min(0.05, discovery_period_s))
        # Drain what DDS already delivered: spin until 0.1 s pass without a message (max 2 s).
        t_end = time.monotonic() + 2.0
        quiet_since, last = time.monotonic(), rec.received
        while time.monotonic() < t_end and time.monotonic() - quiet_since < 0.1:
            executor.spin_once(timeout_sec=0.02)
            if rec.received != last:
                last, quiet_since = rec.received, time.monotonic()
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if rec is not None:
            rec.close()
        summary = writer.close()
    return summary


def _parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(
        prog="hogan-record",
        description="Record ROS 2 topics into a rosbag2 folder (mcap), with the run configuration inside.",
    )
    p.add_argument("-o", "--output", help="bag folder to create (default bags/rosbag2_<date-time>); never overwritten")
    p.add_argument("--topics", nargs="+", default=[], metavar="T", help="topics to record")
    p.add_argument("--regex", "-e", help="also record topics matching this regular expression (re.search)")
    p.add_argument("--all", "-a", action="store_true", help="record every topic")
    p.add_argument("--config-json", action="append", default=[], metavar="[SECTION=]FILE",
                   help="a JSON/YAML file stored in the bag as SECTION (or a mapping of sections)")
    p.add_argument("--config", action="append", default=[], metavar="KEY=VALUE",
                   help="one config value (dotted KEY, VALUE parsed as JSON if it is)")
    p.add_argument("--duration", type=float, help="stop after this many seconds of wall time")
    p.add_argument("--use-sim-time", action="store_true", help="log_time from /clock instead of system time")
    p.add_argument("--ready-file", help="written (JSON) once the listed topics are subscribed and matched")
    p.add_argument("--wait-topics", default="", metavar="T1,T2",
                   help="comma-separated topics that must be matched before the ready file appears")
    p.add_argument("--qos-depth", type=int, default=DEFAULT_QOS_DEPTH, help="queue depth (messages) for best-effort topics; reliable ones are KEEP_ALL")
    p.add_argument("--flush-period", type=float, default=0.25, help="flush a chunk to disk every S seconds")
    p.add_argument("--node-params", action=argparse.BooleanOptionalAction, default=None,
                   help="store every node's parameters (asked once per node) in the bag's configuration, "
                        f"section {NODE_PARAMS_SECTION!r} (default: on with --all)")
    p.add_argument("--recover", metavar="BAG", help="rebuild a finished bag from one whose recorder was killed")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point (hogan-record). Exit 0 on a finished bag, 2 on bad input."""
    args = _parse_args(argv)
    if args.recover:
        try:
            rep = recover_bag(args.recover)
        except BagError as exc:
            print(f"hogan-record: {exc}", file=sys.stderr)
            return 2
        if rep.complete and rep.original is None:
            print(f"{rep.path}: already complete, nothing to recover")
        else:
            print(f"recovered {rep.path}: {sum(rep.counts.values())} messages "
                  f"(stopped at: {rep.stop_reason or 'end of file'}); original kept as {rep.original}")
        for t, n in sorted(rep.counts.items()):
            print(f"  {t}  {n}")
        return 0
    wait = [t for t in args.wait_topics.split(",") if t]
    try:
        selection = TopicSelection(tuple(args.topics), args.regex, args.all)
        config = load_config_args(args.config_json, args.config)
        output = Path(args.output) if args.output else Path("bags") / default_bag_name()
        if output.exists():
            raise BagError(f"bag folder {str(output)!r} already exists; refusing to overwrite it")
    except (ValueError, TypeError, BagError) as exc:
        print(f"hogan-record: {exc}", file=sys.stderr)
        return 2

    import rclpy
    from rclpy.signals import SignalHandlerOptions

    stop = threading.Event()

    def on_signal(signum: int, _frame: Any) -> None:
        stop.set()  # the loop finishes the file; a second signal changes nothing

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    # Our own handlers: rclpy's would shut the context down before the bag is finished.
    from hogan_lab.running.rosenv import ensure_local_discovery

    ensure_local_discovery()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    try:
        summary = record(
            output, selection, config, args.duration, args.use_sim_time, args.ready_file, wait, stop,
            qos_depth=args.qos_depth, flush_period_s=args.flush_period,
            node_params=args.all if args.node_params is None else args.node_params,
        )
    except (ValueError, BagError) as exc:
        print(f"hogan-record: {exc}", file=sys.stderr)
        return 2
    finally:
        rclpy.try_shutdown()
    print(summary.table(), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
