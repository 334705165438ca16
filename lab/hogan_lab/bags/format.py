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

This module holds the facts the writer, the recovery and the reader share (record names,
versions, the error type). The layers of bags/: format (this), schemas, qos, metadata
(metadata.yaml and the config strings), writer, recovery, bagio (the reader), recorder
(the ROS node; it imports rclpy only inside its functions) and cli (hogan-record).
"""
from __future__ import annotations

import fcntl
import os
from pathlib import Path
from typing import IO

ROSBAG2_VERSION = 9  # rosbag2 Jazzy metadata version
ROS_DISTRO = "jazzy"
CONFIG_RECORD = "hogan/config"
RECORDER_RECORD = "hogan/recorder"
CUSTOM_DATA_PREFIX = "hogan/config/"
DEFAULT_CHUNK_BYTES = 64 * 1024
LIBRARY = "hogan_lab.bags.writer (mcap-python)"
RECOVER_HINT = "hogan-record --recover {bag}"
NODE_PARAMS_SECTION = "node_parameters"  # config section: {node: {parameter: value}} (--all)
# config section: the parameter changes (not a starting node's declarations) seen on /parameter_events
# while recording (--all), in order:
# [{"t_ns": recorder clock (the bag's log time), "stamp_ns": the event's stamp, "node": "/name",
#   "new": {name: value}, "changed": {name: value}, "deleted": [names]}]
NODE_PARAM_CHANGES_SECTION = "node_parameter_changes"
PARAMETER_EVENTS = "/parameter_events"  # rcl_interfaces/msg/ParameterEvent, every node's changes
MCAP_MAGIC = b"\x89MCAP0\r\n"  # the first and last 8 bytes of a finished MCAP file
# In the bag folder while it is written: an exclusive flock held by the writing process (its pid inside),
# removed once metadata.yaml is written. Held: a live recording; there but free: its writer died.
RECORDING_LOCK = ".recording.lock"


class BagError(RuntimeError):
    """A bag folder or file that cannot be written or read as asked (message names it)."""



def hold_recording_lock(bag_dir: Path) -> IO[str]:
    """Take the bag's recording lock for this process (the writer, as it creates the folder); the open
    file holds it until closed or the process ends, however it ends."""
    fh = open(Path(bag_dir) / RECORDING_LOCK, "w")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        fh.close()
        raise BagError(f"bag {bag_dir}: another process is recording into it") from None
    fh.write(f"{os.getpid()}\n")
    fh.flush()
    return fh


def recording_pid(bag_dir: Path) -> int | None:
    """The pid of the process still recording into bag_dir (0 if it wrote none), None if none is: no
    lock file (finished, or written before the lock existed) or a lock nobody holds (the writer died)."""
    try:
        fh = open(Path(bag_dir) / RECORDING_LOCK)
    except OSError:
        return None
    with fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            text = fh.read().strip()
            return int(text) if text.isdigit() else 0
        fcntl.flock(fh, fcntl.LOCK_UN)
        return None
