"""Rebuilding a finished bag from one whose recorder was killed (hogan-record --recover)."""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from hogan_lab.bags.format import CONFIG_RECORD, CUSTOM_DATA_PREFIX, LIBRARY, RECORDING_LOCK, BagError, recording_pid
from hogan_lab.bags.metadata import TopicStats, dump_yaml, rosbag2_metadata, write_atomic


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
    pid = recording_pid(bag)
    if pid is not None:  # rewriting the file under a live writer would lose what it writes next
        raise BagError(f"recover: bag {bag} is still being recorded{f' by process {pid}' if pid else ''}; nothing "
                       "to recover: stop its recorder (SIGINT) and it finishes the bag itself")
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
            except Exception as exc:  # noqa: BLE001 - struct.error, zstd errors: also a damaged tail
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
        w.add_metadata("rosbag2", {"serialized_metadata": dump_yaml(meta)})
        w.finish()
    write_atomic(bag / "metadata.yaml", dump_yaml({"rosbag2_bagfile_information": meta}))
    (bag / RECORDING_LOCK).unlink(missing_ok=True)  # the dead writer's, nobody holds it: finished now
    return RecoverReport(
        bag, src, original, {t.name: t.message_count for t in topics.values()}, complete, reason
    )

