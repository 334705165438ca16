"""Nothing from outside the machine reaches the graph by default (issue 16).

- the socket-table reader (rig_bus.netcheck) against sockets this test binds itself;
- the profiles (rig_bus.dds): the shipped loopback file is the generated one, bad input refused;
- a real run of the orchestrator (three nodes and the recorder): every UDP/TCP socket of every
  process, read from the kernel by pid while the rig runs, is bound to loopback, and each node
  logged its bindings without a warning;
- the control: one node started the way the project did before (ROS_AUTOMATIC_DISCOVERY_RANGE=
  LOCALHOST, no profile) is bound beyond loopback, the check says so and the node warns.
"""
from __future__ import annotations

import ipaddress
import re
import socket
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import pytest

from rig_bus import dds, netcheck
from rig_bus.netcheck import Binding

from conftest import VENV_BIN


# ============================================================================== the reader

def test_decode_address_little_endian_words():
    assert netcheck.decode_address("0100007F") == "127.0.0.1"
    assert netcheck.decode_address("00000000") == "0.0.0.0"
    assert netcheck.decode_address("0202000A") == "10.0.2.2"
    assert netcheck.decode_address("00000000000000000000000001000000") == "::1"
    mapped = ipaddress.ip_address(netcheck.decode_address("0000000000000000FFFF00000100007F"))
    assert mapped.ipv4_mapped == ipaddress.IPv4Address("127.0.0.1")
    with pytest.raises(ValueError):
        netcheck.decode_address("0100")


def test_parse_table_rows_and_listen_state():
    text = (
        "  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid  timeout inode\n"
        "   0: 0100007F:1F90 00000000:0000 0A 00000000:00000000 00:00000000 00000000     0        0 4242 1\n"
        "   1: 00000000:1A0A 0100007F:9C40 06 00000000:00000000 03:00000DFE 00000000     0        0 0 3\n"
    )
    rows = netcheck.parse_table(text, "tcp")
    assert rows == {4242: Binding("tcp", "127.0.0.1", 8080, 4242, True)}  # TIME_WAIT (inode 0) dropped


def test_bound_sockets_of_this_process_are_read_from_the_kernel():
    lo = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    anyaddr = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tcp = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        lo.bind(("127.0.0.1", 0))
        anyaddr.bind(("0.0.0.0", 0))
        tcp.bind(("127.0.0.1", 0))
        tcp.listen(1)
        got = {(b.proto, b.address, b.port) for b in netcheck.bound_sockets()}
        assert ("udp", "127.0.0.1", lo.getsockname()[1]) in got
        assert ("udp", "0.0.0.0", anyaddr.getsockname()[1]) in got
        assert ("tcp", "127.0.0.1", tcp.getsockname()[1]) in got
        bad = netcheck.exposed(netcheck.bound_sockets())
        assert [(b.address, b.port) for b in bad if b.port == anyaddr.getsockname()[1]] == \
            [("0.0.0.0", anyaddr.getsockname()[1])]
        assert not [b for b in bad if b.port in (lo.getsockname()[1], tcp.getsockname()[1])]
    finally:
        for s in (lo, anyaddr, tcp):
            s.close()


def test_exposed_rules():
    b = lambda a: Binding("udp6" if ":" in a else "udp", a, 1, 1)  # noqa: E731
    allb = [b(a) for a in ("127.0.0.1", "127.0.1.1", "::1", "::ffff:127.0.0.1", "0.0.0.0", "::",
                           "192.0.2.1", "239.255.0.1")]
    assert [x.address for x in netcheck.exposed(allb)] == ["0.0.0.0", "::", "192.0.2.1", "239.255.0.1"]
    # multi-host mode: the named address and the discovery group are expected; wildcards never are
    assert [x.address for x in netcheck.exposed(allb, ["192.0.2.1"])] == ["0.0.0.0", "::"]


# ============================================================================== the profiles

def test_shipped_loopback_profile_is_the_generated_one():
    assert dds.LOOPBACK_PROFILE.read_text() == dds.profile_xml()
    import xml.etree.ElementTree as ET

    ns = {"p": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    root = ET.fromstring(dds.profile_xml())
    assert [i.get("name") for i in root.iterfind(".//p:allowlist/p:interface", ns)] == ["127.0.0.1"]
    assert root.find(".//p:useBuiltinTransports", ns).text == "false"
    assert {t.text for t in root.iterfind(".//p:transport_descriptor/p:type", ns)} == {"UDPv4", "SHM"}
    assert [a.text for a in root.iterfind(".//p:initialPeersList//p:address", ns)] == ["127.0.0.1"]
    assert root.find(".//p:metatrafficMulticastLocatorList", ns) is None


def test_multihost_profile_opens_exactly_the_named_addresses():
    import xml.etree.ElementTree as ET

    ns = {"p": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    root = ET.fromstring(dds.profile_xml(["192.0.2.1", "198.51.100.7"], shm=False))
    assert [i.get("name") for i in root.iterfind(".//p:allowlist/p:interface", ns)] == \
        ["127.0.0.1", "192.0.2.1", "198.51.100.7"]
    assert {t.text for t in root.iterfind(".//p:transport_descriptor/p:type", ns)} == {"UDPv4"}
    root = ET.fromstring(dds.profile_xml(["192.0.2.1"], peers=["192.0.2.2"]))
    assert [a.text for a in root.iterfind(".//p:initialPeersList//p:address", ns)] == ["127.0.0.1", "192.0.2.2"]
    env = dds.multihost_env(["192.0.2.1"], "/p.xml")
    assert env[dds.RANGE_VAR] == "SUBNET" and env[dds.INTERFACES_VAR] == "192.0.2.1"
    assert dds.multihost_env(["192.0.2.1"], "/p.xml", ["192.0.2.2"])[dds.RANGE_VAR] == "SYSTEM_DEFAULT"


@pytest.mark.parametrize("bad", ["0.0.0.0", "127.0.0.1", "239.255.0.1", "eth0", "10.0.0.256", "::1"])
def test_multihost_refuses_addresses_that_are_not_one_interface(bad):
    with pytest.raises(ValueError, match=dds.INTERFACES_VAR):
        dds.parse_interfaces(bad)


def test_peers_without_interfaces_refused():
    with pytest.raises(ValueError, match="peers"):
        dds.profile_xml(peers=["192.0.2.2"])
    with pytest.raises(ValueError, match=dds.PEERS_VAR):
        dds.parse_peers("host.example.org")


def test_env_defaults_close_and_drop_the_other_mode():
    from hogan_lab.rosenv import ros_env

    base = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_STATIC_PEERS": "192.0.2.9", "ROS_LOCALHOST_ONLY": "1",
            dds.INTERFACES_VAR: "192.0.2.1", "FASTRTPS_DEFAULT_PROFILES_FILE": "/no/such/profile.xml"}
    env = ros_env(7, base)  # an incomplete multi-host mode (no profile file) is not kept
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SYSTEM_DEFAULT"
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == env["FASTDDS_DEFAULT_PROFILES_FILE"] == str(dds.LOOPBACK_PROFILE)
    assert "ROS_STATIC_PEERS" not in env and dds.INTERFACES_VAR not in env and env["ROS_DOMAIN_ID"] == "7"
    assert "ROS_LOCALHOST_ONLY" not in env  # =1 would force LOCALHOST, and rmw's unrestricted UDP transport


def test_env_sh_sets_the_profile(tmp_path):
    repo = Path(__file__).resolve().parents[1]
    out = subprocess.run(["bash", "-c", "export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_LOCALHOST_ONLY=1; "
                          f"source {repo}/scripts/env.sh && echo $ROS_AUTOMATIC_DISCOVERY_RANGE $FASTRTPS_DEFAULT_PROFILES_FILE "
                          "${ROS_LOCALHOST_ONLY:-unset}"],
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["SYSTEM_DEFAULT", str(dds.LOOPBACK_PROFILE), "unset"]
    out = subprocess.run(["bash", "-c", f"export HOGAN_DDS_INTERFACES=not-an-address; source {repo}/scripts/env.sh"],
                         capture_output=True, text=True, timeout=30)
    assert out.returncode != 0 and "not an IPv4 interface address" in out.stderr


# ============================================================================== real processes

def _assert_loopback_only(name: str, bindings: list[Binding]) -> None:
    udp = [b for b in bindings if b.proto.startswith("udp")]
    assert udp, f"{name}: no UDP socket found at all: the reader is broken, not the process safe"
    bad = netcheck.exposed(bindings)
    assert not bad, f"{name} is bound beyond loopback: {netcheck.describe(bad)}"


@pytest.mark.graph
@pytest.mark.timeout(240)
def test_orchestrator_run_binds_loopback_only(tmp_path, capsys):
    """Every socket of the three nodes and the recorder, by pid, while the rig runs."""
    from hogan_lab.orchestrator import run_variant
    from hogan_lab.scenario import load_scenario

    sc = replace(load_scenario(None), duration_s=0.5)
    seen: dict[str, list[Binding]] = {}

    def on_started(procs):
        for n, p in procs.items():
            seen[n] = netcheck.bound_sockets(p.proc.pid)

    rec = run_variant(sc, sc.variants[0], tmp_path / "run", tmp_path / "bag", progress=False, on_started=on_started)
    assert set(seen) == {"rig_sim", "trajectory_virtual", "impedance_controller", "recorder"}
    for n, b in seen.items():
        _assert_loopback_only(n, b)
    for n in ("rig_sim", "trajectory_virtual", "impedance_controller"):
        log = rec.logs[n].read_text(errors="replace")
        assert "DDS participant bound to: 127.0.0.1:" in log and "(loopback only)" in log, f"{n} did not log its bindings"
        assert "reachable beyond" not in log, f"{n} warned:\n{log}"
    with capsys.disabled():
        print("\nsockets while the rig ran (kernel table by pid):")
        for n, b in seen.items():
            print(f"  {n}: {netcheck.describe(b)}")


@pytest.mark.graph
@pytest.mark.timeout(60)
def test_localhost_range_without_the_profile_is_exposed_and_the_node_warns(child_env, tmp_path, capsys):
    """The control: the old environment (LOCALHOST, no profile) binds 0.0.0.0 and the LAN address."""
    env = dict(child_env, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    for v in dds.PROFILE_VARS:
        env.pop(v, None)
    log = tmp_path / "trajectory_virtual.log"
    with open(log, "wb") as fh:
        proc = subprocess.Popen([str(VENV_BIN / "trajectory_virtual")], env=env, stdout=fh, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 30
        while "DDS participant bound to" not in log.read_text(errors="replace"):
            assert proc.poll() is None and time.monotonic() < deadline, log.read_text(errors="replace")
            time.sleep(0.1)  # polling a child's log, not waiting for discovery
        bound = netcheck.bound_sockets(proc.pid)
    finally:
        proc.terminate()
        proc.wait(15)
    bad = netcheck.exposed(bound)
    assert any(ipaddress.ip_address(b.address).is_unspecified for b in bad), netcheck.describe(bound)
    text = log.read_text(errors="replace")
    assert re.search(r"WARN.*reachable beyond loopback: .*0\.0\.0\.0:", text), text
    with capsys.disabled():
        print(f"\nold environment (LOCALHOST, no profile): trajectory_virtual bound to {netcheck.describe(bound)}")
