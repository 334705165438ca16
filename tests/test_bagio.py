"""Bag format and reading, without DDS: BagWriter -> rosbags (independent reader) and bagio.

Messages are serialized by rosbags, written with the recorder's BagWriter, and read back
both by rosbags' AnyReader and by hogan_lab.bags.bagio (rclpy deserialization): two readers.
"""
from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from hogan_lab.bags import bagio
from hogan_lab.bags.cli import load_config_args
from hogan_lab.bags.format import BagError
from hogan_lab.bags.qos import INFINITE_NS, OfferedQos, qos_yaml, request_for_offers
from hogan_lab.bags.recorder import TopicSelection
from hogan_lab.bags.recovery import recover_bag
from hogan_lab.bags.schemas import message_definition, split_type_name
from hogan_lab.bags.writer import BagWriter
from helpers import T_NS

STATE_LABELS = "stamp,x,y,xdot,ydot,fx,fy,ma11,ma12,ma21,ma22,g11,g12,g21,g22,compute_time,singular,stale"
CONFIG = {
    "rig": {"l1_m": 0.3, "l2_m": 0.3, "i11_kgm2": 0.0765, "adc_bits": 12},
    "controller": {"M": [[0.8, 0.0], [0.0, 0.8]], "K": 65.67, "force_feedback": True},
    "scenario": "fig3",
}
# Different counts per topic, so that a swapped or dropped topic changes a count.
N = {"/rig/joint_pots": 7, "/rig/joystick": 6, "/rig/torque_cmd": 5, "/virtual_position": 4,
     "/clock": 3, "/impedance_controller/state": 2, "/rig/joystick_clipped": 1}
TYPES = {"/rig/joint_pots": "sensor_msgs/msg/JointState", "/rig/joystick": "geometry_msgs/msg/WrenchStamped",
         "/rig/torque_cmd": "std_msgs/msg/Float64MultiArray", "/virtual_position": "geometry_msgs/msg/PointStamped",
         "/clock": "rosgraph_msgs/msg/Clock", "/impedance_controller/state": "std_msgs/msg/Float64MultiArray",
         "/rig/joystick_clipped": "std_msgs/msg/Bool"}


def _store():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def make_msg(topic: str, k: int):
    """The k-th message of `topic` (a rosbags object: rclpy's serialize_message pads its output,
    which rosbags' strict CDR length check refuses); every field a distinct function of k."""
    T = _store().types
    f64 = lambda v: np.array(v, dtype=np.float64)  # noqa: E731
    stamp = T["builtin_interfaces/msg/Time"](sec=(k * T_NS) // 10**9, nanosec=(k * T_NS) % 10**9)
    header = lambda frame: T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)  # noqa: E731
    vec = lambda x, y, z: T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)  # noqa: E731
    layout = lambda dims: T["std_msgs/msg/MultiArrayLayout"](dim=dims, data_offset=0)  # noqa: E731
    if topic == "/rig/joint_pots":
        return T["sensor_msgs/msg/JointState"](header=header(""), name=["q1", "q2"],
                                               position=f64([0.001 * k, 1.5 - 0.002 * k]),
                                               velocity=f64([]), effort=f64([]))
    if topic == "/rig/joystick":
        w = T["geometry_msgs/msg/Wrench"](force=vec(0.5 * k, -0.25 * k, 0.0), torque=vec(0.0, 0.0, 0.01 * k))
        return T["geometry_msgs/msg/WrenchStamped"](header=header("joystick"), wrench=w)
    if topic == "/rig/torque_cmd":
        return T["std_msgs/msg/Float64MultiArray"](layout=layout([]), data=f64([0.1 * k, -0.3 * k]))
    if topic == "/virtual_position":
        p = T["geometry_msgs/msg/Point"](x=0.01 * k, y=0.35 - 0.01 * k, z=0.0)
        return T["geometry_msgs/msg/PointStamped"](header=header("base"), point=p)
    if topic == "/clock":
        return T["rosgraph_msgs/msg/Clock"](clock=stamp)
    if topic == "/impedance_controller/state":
        dim = T["std_msgs/msg/MultiArrayDimension"](label=STATE_LABELS, size=18, stride=18)
        return T["std_msgs/msg/Float64MultiArray"](layout=layout([dim]), data=f64([k * 100 + i for i in range(18)]))
    if topic == "/rig/joystick_clipped":
        return T["std_msgs/msg/Bool"](data=bool(k % 2 == 0))
    raise KeyError(topic)


QOS = [OfferedQos(history="keep_last", depth=10, reliability="reliable", durability="volatile")]


def write_bag(path: Path, flush_every: int | None = None, close: bool = True,
              sizes: list[int] | None = None) -> BagWriter:
    """All messages of N, in sample order; flush every `flush_every` messages (file sizes after
    each flush appended to `sizes`)."""
    store = _store()
    w = BagWriter(path, CONFIG, {"log_time_clock": "test"})
    for topic, type_name in TYPES.items():
        w.add_topic(topic, type_name, QOS)  # hash from the rosidl type description
    i = 0
    for k in range(max(N.values())):
        for topic in TYPES:
            if k < N[topic]:
                w.write(topic, store.serialize_cdr(make_msg(topic, k), TYPES[topic]), log_time_ns=10**9 + k * T_NS + i,
                        publish_time_ns=5, sequence=k)
                i += 1
                if flush_every and i % flush_every == 0:
                    w.flush()
                    if sizes is not None:
                        sizes.append(w.mcap_path.stat().st_size)
    if close:
        w.close()
    return w


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("bags") / "run1"
    write_bag(path)
    return path


# ----------------------------------------------------------------- the bag as others see it


def test_rosbags_reads_every_message_with_its_values(bag):
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        assert {c.topic: c.msgtype for c in reader.connections} == TYPES
        assert {c.topic: c.msgcount for c in reader.connections} == N
        seen = {t: 0 for t in N}
        for conn, _t, raw in reader.messages():
            m = reader.deserialize(raw, conn.msgtype)
            k = seen[conn.topic]
            ref = make_msg(conn.topic, k)
            if conn.topic == "/rig/joint_pots":
                assert list(m.position) == list(ref.position) and list(m.name) == ["q1", "q2"]
                assert (m.header.stamp.sec, m.header.stamp.nanosec) == (ref.header.stamp.sec, ref.header.stamp.nanosec)
            elif conn.topic == "/rig/joystick":
                assert (m.wrench.force.x, m.wrench.force.y) == (ref.wrench.force.x, ref.wrench.force.y)
            elif conn.topic == "/impedance_controller/state":
                assert list(m.data) == list(ref.data) and m.layout.dim[0].label == STATE_LABELS
            elif conn.topic == "/clock":
                assert m.clock.nanosec == ref.clock.nanosec
            seen[conn.topic] += 1
        assert seen == N


def test_rosbag2_layout(bag):
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap" and meta["ros_distro"] == "jazzy"
    assert meta["relative_file_paths"] == ["run1_0.mcap"] and (bag / "run1_0.mcap").is_file()
    assert meta["message_count"] == sum(N.values())
    assert {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]} == N
    first = meta["topics_with_message_count"][0]["topic_metadata"]
    assert first["serialization_format"] == "cdr"
    # rosbags (AnyReader, test above) recomputes RIHS01 from the schema and checks this very hash
    assert re.fullmatch(r"RIHS01_[0-9a-f]{64}", first["type_description_hash"])
    assert first["offered_qos_profiles"][0]["reliability"] == "reliable"
    # log times run from 1 s to 1 s + 6 samples + 27 message offsets (ns), see write_bag
    assert meta["starting_time"]["nanoseconds_since_epoch"] == 10**9
    assert meta["duration"]["nanoseconds"] == 6 * T_NS + sum(N.values()) - 1
    assert json.loads(meta["custom_data"]["hogan/config/rig"]) == CONFIG["rig"]

    from mcap.reader import make_reader

    with open(bag / "run1_0.mcap", "rb") as fh:
        r = make_reader(fh)
        assert r.get_header().profile == "ros2"
        s = r.get_summary()
        assert {sc.encoding for sc in s.schemas.values()} == {"ros2msg"}
        for ch in s.channels.values():
            assert ch.message_encoding == "cdr"
            assert set(ch.metadata) == {"offered_qos_profiles", "topic_type_hash"}
            assert yaml.safe_load(ch.metadata["offered_qos_profiles"]) == first["offered_qos_profiles"]


def test_refuses_to_overwrite(bag):
    before = sorted(p.name for p in bag.iterdir())
    with pytest.raises(BagError, match="already exists"):
        BagWriter(bag)
    assert sorted(p.name for p in bag.iterdir()) == before


# ----------------------------------------------------------------- bagio


def test_bagio_topics_counts_config(bag):
    b = bagio.open_bag(bag)
    assert b.topics() == TYPES
    assert b.counts() == N
    assert b.config() == CONFIG
    assert b.recorder_info() == {"log_time_clock": "test"}
    assert b.channel_metadata("/clock")["topic_type_hash"].startswith("RIHS01_")


def test_bagio_config_falls_back_to_metadata_yaml(tmp_path, bag):
    """A bare copy of the MCAP without the hogan/config record still has custom_data."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    dst = tmp_path / "stripped"
    shutil.copytree(bag, dst)
    src_mcap = dst / "run1_0.mcap"
    tmp = dst / "x.mcap.tmp"
    with open(src_mcap, "rb") as fi, open(tmp, "wb") as fo:
        r = make_reader(fi)
        w = Writer(fo)
        w.start("ros2", "test")
        s = r.get_summary()
        sid = {k: w.register_schema(v.name, v.encoding, v.data) for k, v in s.schemas.items()}
        cid = {k: w.register_channel(v.topic, v.message_encoding, sid[v.schema_id], v.metadata)
               for k, v in s.channels.items()}
        for _s, ch, m in r.iter_messages():
            w.add_message(cid[ch.id], m.log_time, m.data, m.publish_time)
        w.finish()
    tmp.replace(src_mcap)
    b = bagio.open_bag(dst)
    assert "hogan/config" not in b.mcap_metadata()
    assert b.config() == CONFIG


def test_bagio_to_arrays(bag):
    b = bagio.open_bag(bag)
    k7 = np.arange(7)
    a = b.to_arrays("/rig/joint_pots")
    assert a["name"] == ("q1", "q2") and a["position"].shape == (7, 2) and a["velocity"].shape == (7, 0)
    np.testing.assert_array_equal(a["position"][:, 0], 0.001 * k7)
    np.testing.assert_array_equal(a["stamp_ns"], k7 * T_NS)
    np.testing.assert_allclose(a["stamp"], k7 * 0.009, rtol=0, atol=1e-12)
    assert a["log_time"].dtype == np.int64 and np.all(np.diff(a["log_time"]) > 0)

    w = b.to_arrays("/rig/joystick")
    np.testing.assert_array_equal(w["force"], np.c_[0.5 * np.arange(6), -0.25 * np.arange(6)])
    np.testing.assert_array_equal(w["torque_z"], 0.01 * np.arange(6))
    assert w["frame_id"] == "joystick"

    p = b.to_arrays("/virtual_position")
    np.testing.assert_array_equal(p["xy"], np.c_[0.01 * np.arange(4), 0.35 - 0.01 * np.arange(4)])

    s = b.to_arrays("/impedance_controller/state")
    assert s["labels"] == tuple(STATE_LABELS.split(","))
    np.testing.assert_array_equal(s["columns"]["fx"], [5.0, 105.0])  # fx is column 5
    np.testing.assert_array_equal(s["columns"]["stale"], [17.0, 117.0])

    t = b.to_arrays("/rig/torque_cmd")
    assert t["labels"] == () and t["columns"] == {} and t["data"].shape == (5, 2)
    c = b.to_arrays("/clock")
    np.testing.assert_array_equal(c["clock_ns"], np.arange(3) * T_NS)
    np.testing.assert_array_equal(b.to_arrays("/rig/joystick_clipped")["data"], [True])


def test_bagio_messages_and_errors(bag, tmp_path):
    b = bagio.open_bag(bag)
    msgs = list(b.messages("/virtual_position"))
    assert [m.point.x for _, m in msgs] == [0.0, 0.01, 0.02, 0.03]
    with pytest.raises(KeyError, match="/nope"):
        list(b.messages("/nope"))
    with pytest.raises(BagError, match="neither"):
        bagio.open_bag(tmp_path / "missing")
    # the .mcap alone also opens
    assert bagio.open_bag(bag / "run1_0.mcap").counts() == N


# ----------------------------------------------------------------- SIGKILL recovery


def _kill_copy(src_writer: BagWriter, dst: Path, cut: int | None = None) -> Path:
    """What a SIGKILL leaves: the folder as it is now, without metadata.yaml, optionally cut at byte `cut`."""
    shutil.copytree(src_writer.path, dst)
    f = dst / src_writer.mcap_path.name
    if cut is not None:
        data = f.read_bytes()
        f.write_bytes(data[:cut])
    (dst / f"{src_writer.path.name}_0.mcap").rename(dst / f"{dst.name}_0.mcap")
    return dst


def test_recover_after_kill(tmp_path):
    from rosbags.highlevel import AnyReader

    total = sum(N.values())  # 28 messages, flushed in chunks of 4
    w = write_bag(tmp_path / "live", flush_every=4, close=False)
    killed = _kill_copy(w, tmp_path / "killed")
    with pytest.raises(BagError, match="--recover"):
        bagio.open_bag(killed)
    rep = recover_bag(killed)
    # every message was in a flushed chunk (28 = 7 x 4), so nothing is lost
    assert sum(rep.counts.values()) == total and rep.counts == N
    assert rep.original is not None and rep.original.is_file()
    with AnyReader([killed]) as r:
        assert {c.topic: c.msgcount for c in r.connections} == N
        assert sum(1 for _ in r.messages()) == total
    b = bagio.open_bag(killed)
    assert b.config() == CONFIG and b.counts() == N
    assert recover_bag(killed).complete  # second run: nothing to do
    w.close()


@pytest.mark.parametrize("where, lost", [
    ("chunk_start", 4),      # cut exactly where the last chunk begins
    ("chunk_start+1", 4),    # cut into the last chunk's record header
    ("chunk_start+100", 4),  # cut inside its data (4 messages of >= 40 bytes: chunk > 160 bytes)
    ("end-1", 0),            # only its message index is damaged: the chunk itself is whole
])
def test_recover_truncated(tmp_path, where, lost):
    """A cut loses the chunk it falls into (flush_every=4 messages), nothing before it."""
    from rosbags.highlevel import AnyReader

    sizes: list[int] = []
    w = write_bag(tmp_path / "live", flush_every=4, close=False, sizes=sizes)
    chunk_start, end = sizes[-2], sizes[-1]  # the last flush wrote [chunk_start, end)
    cut = {"chunk_start": chunk_start, "chunk_start+1": chunk_start + 1,
           "chunk_start+100": chunk_start + 100, "end-1": end - 1}[where]
    killed = _kill_copy(w, tmp_path / "killed", cut=cut)
    rep = recover_bag(killed)
    assert sum(rep.counts.values()) == sum(N.values()) - lost
    assert rep.stop_reason  # it says why it stopped
    with AnyReader([killed]) as r:
        assert sum(1 for _ in r.messages()) == sum(N.values()) - lost
    w.close()


# ----------------------------------------------------------------- schemas, QoS, config, selection


def test_ros2msg_definition_matches_rosbag2_layout():
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    enc, text = message_definition("geometry_msgs/msg/WrenchStamped")
    assert enc == "ros2msg"
    lines = text.split("\n")
    # dependencies once each, sorted per level, depth first, names as written in the .msg
    assert [l for l in lines if l.startswith("MSG: ")] == [
        "MSG: geometry_msgs/Wrench", "MSG: geometry_msgs/Vector3", "MSG: std_msgs/Header",
        "MSG: builtin_interfaces/Time"]
    for i, l in enumerate(lines):
        if l.startswith("MSG: "):
            assert lines[i - 1] == "=" * 80
    # an independent parser gets the same field layout as its own Jazzy type store
    store = get_typestore(Stores.ROS2_JAZZY)
    for name, fields in get_types_from_msg(text, "geometry_msgs/msg/WrenchStamped").items():
        assert fields == store.fielddefs[name], name


def test_definition_resolution_rules():
    files = {
        ("a/msg/Top", ".msg"): "# comment with b/Skip word\nMid m\nb/Leaf l1\nb/Leaf[] l2\nuint8 X=1\n",
        ("a/Mid", ".msg"): "b/Leaf leaf\nstring<=5 s\n",
        ("b/Leaf", ".msg"): "float64 v\n",
        ("c/msg/OnlyIdl", ".idl"): '#include "b/msg/Other.idl"\nmodule c {};\n',
        ("b/msg/Other", ".idl"): "module b {};\n",
    }

    def read(name, ext):
        return files.get((name, ext))

    _, text = message_definition("a/msg/Top", read)
    assert [l for l in text.split("\n") if l.startswith("MSG:")] == ["MSG: a/Mid", "MSG: b/Leaf"]
    enc, text = message_definition("c/msg/OnlyIdl", read)
    assert enc == "ros2idl" and text.startswith("=" * 80 + "\nIDL: c/msg/OnlyIdl\n") and "IDL: b/msg/Other" in text
    with pytest.raises(LookupError, match="z/msg/Nothing"):
        message_definition("z/msg/Nothing", read)
    with pytest.raises(ValueError, match="type_name"):
        split_type_name("no_slash")


def test_qos_yaml_is_what_rosbags_parses():
    from rosbags.rosbag2.metadata import parse_qos

    q = OfferedQos(history="keep_last", depth=7, reliability="best_effort", durability="transient_local",
                   deadline_ns=1_500_000_000)
    (p,) = parse_qos(qos_yaml([q]))
    assert (p.history.name, p.depth, p.reliability.name, p.durability.name) == (
        "KEEP_LAST", 7, "BEST_EFFORT", "TRANSIENT_LOCAL")
    assert (p.deadline.sec, p.deadline.nsec) == (1, 500_000_000)
    assert (p.lifespan.sec, p.lifespan.nsec) == divmod(INFINITE_NS, 10**9)
    assert qos_yaml([]) == ""
    assert request_for_offers([q]) == (False, True)
    assert request_for_offers([q, QOS[0]]) == (False, False)
    assert request_for_offers(QOS) == (True, False)


def test_config_args(tmp_path):
    rig = tmp_path / "rig.yaml"
    rig.write_text("l1_m: 0.3\nadc_bits: 12\n")
    whole = tmp_path / "run.json"
    whole.write_text(json.dumps({"scenario": {"name": "fig3"}, "controller": {"K": 65.67}}))
    cfg = load_config_args([f"rig={rig}", str(whole)], ["controller.B=3", "note=hello", "controller.ff=true"])
    assert cfg == {"rig": {"l1_m": 0.3, "adc_bits": 12}, "scenario": {"name": "fig3"},
                   "controller": {"K": 65.67, "B": 3, "ff": True}, "note": "hello"}
    with pytest.raises(ValueError, match="not found"):
        load_config_args([f"rig={tmp_path / 'nope.json'}"])
    with pytest.raises(ValueError, match="KEY=VALUE"):
        load_config_args([], ["novalue"])
    with pytest.raises(ValueError, match="mapping"):
        (tmp_path / "list.json").write_text("[1, 2]")
        load_config_args([str(tmp_path / "list.json")])


def test_topic_selection():
    s = TopicSelection(("/clock",), regex=r"^/rig/truth/")
    assert s.selects("/clock") and s.selects("/rig/truth/tip") and not s.selects("/rig/joint_pots")
    assert TopicSelection(all_topics=True).selects("/anything")
    with pytest.raises(ValueError, match="empty"):
        TopicSelection()
    with pytest.raises(ValueError, match="absolute"):
        TopicSelection(("clock",))
    with pytest.raises(ValueError, match="regex"):
        TopicSelection(regex="(")


# ----------------------------------------------------------------- a live bag and a killed recorder's
LIVE_WRITER = """
import sys
from hogan_lab.bags.writer import BagWriter
w = BagWriter(sys.argv[1], {"scenario": {"name": "live"}})
w.add_topic("/rig/torque_cmd", "std_msgs/msg/Float64MultiArray")
w.write("/rig/torque_cmd", bytes(4), 1)  # an empty CDR header: the chunk holds the channel and a message
w.flush()
print("recording", flush=True)
sys.stdin.read()  # until the test closes stdin (or kills this process)
w.close()
print("closed", flush=True)
"""


def _live_writer(bag: Path):
    import subprocess
    import sys

    p = subprocess.Popen([sys.executable, "-c", LIVE_WRITER, str(bag)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                         text=True)
    assert p.stdout.readline().strip() == "recording", p.communicate(timeout=30)
    return p


def _cli(name: str, *args: str):
    import subprocess

    from helpers import VENV_BIN

    return subprocess.run([str(VENV_BIN / name), *args], capture_output=True, text=True, timeout=120)


def test_a_live_bag_is_told_from_a_killed_recorders(tmp_path):
    """A bag whose writer is alive (a process holding its recording lock): 'still being recorded', from
    open_bag and from hogan-analyze and hogan-animate alike, and --recover refuses to touch it; the same
    bag once that process is killed: the recover advice, and --recover works."""
    bag = tmp_path / "bag"
    p = _live_writer(bag)
    try:
        with pytest.raises(BagError, match=f"still being recorded by process {p.pid}") as e:
            bagio.open_bag(bag)
        assert "--recover" not in str(e.value)
        for cli in ("hogan-analyze", "hogan-animate"):
            r = _cli(cli, str(bag))
            assert r.returncode != 0 and "still being recorded" in r.stderr and "--recover" not in r.stderr, \
                (cli, r.stderr)
        with pytest.raises(BagError, match="still being recorded"):
            recover_bag(bag)
        assert not list(bag.glob("*.truncated"))
    finally:
        p.kill()
        p.wait(10)
    with pytest.raises(BagError, match=r"recorder killed\?\); recover with hogan-record --recover"):
        bagio.open_bag(bag)
    for cli in ("hogan-analyze", "hogan-animate"):
        r = _cli(cli, str(bag))
        assert r.returncode != 0 and f"hogan-record --recover {bag}" in r.stderr, (cli, r.stderr)
    recover_bag(bag)
    assert bagio.open_bag(bag).topics() == {"/rig/torque_cmd": "std_msgs/msg/Float64MultiArray"}
    assert not (bag / ".recording.lock").exists()


def test_a_bag_finished_normally_leaves_no_lock(tmp_path):
    bag = tmp_path / "bag"
    p = _live_writer(bag)
    out, _ = p.communicate("", timeout=30)
    assert p.returncode == 0 and "closed" in out
    assert not (bag / ".recording.lock").exists()
    assert bagio.open_bag(bag).topics() == {"/rig/torque_cmd": "std_msgs/msg/Float64MultiArray"}
