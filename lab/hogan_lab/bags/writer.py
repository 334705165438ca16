"""BagWriter: serialized CDR in, one rosbag2 folder (MCAP + metadata.yaml) out; no ROS needed."""
from __future__ import annotations

import os
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

from mcap.writer import CompressionType, Writer

from hogan_lab.bags.format import (
    CONFIG_RECORD,
    CUSTOM_DATA_PREFIX,
    DEFAULT_CHUNK_BYTES,
    LIBRARY,
    RECORDER_RECORD,
    RECORDING_LOCK,
    BagError,
    hold_recording_lock,
)
from hogan_lab.bags.metadata import TopicStats, config_strings, dump_yaml, rosbag2_metadata, write_atomic
from hogan_lab.bags.qos import OfferedQos, qos_yaml
from hogan_lab.bags.schemas import lookup_type_hash, message_definition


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
        self._recording = hold_recording_lock(self.path)  # readers tell this live bag from a killed writer's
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
                self._mcap.add_metadata("rosbag2", {"serialized_metadata": dump_yaml(meta)})
                self._mcap.finish()
                self._fh.close()
                write_atomic(self.path / "metadata.yaml", dump_yaml({"rosbag2_bagfile_information": meta}))
                (self.path / RECORDING_LOCK).unlink(missing_ok=True)  # finished: metadata.yaml is there first
                self._recording.close()
            return BagSummary(
                self.path, self.mcap_path, {t: s.message_count for t, s in self._topics.items()},
                self._start_ns or 0, self._end_ns,
            )

    def _metadata(self) -> dict[str, Any]:
        custom = {CUSTOM_DATA_PREFIX + k: v for k, v in self._config.items()}
        return rosbag2_metadata(
            list(self._topics.values()), self.mcap_path.name, self._start_ns or 0, self._end_ns, custom
        )

