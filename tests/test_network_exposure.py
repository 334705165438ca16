"""What reaches the graph from outside under the defaults (within rule 1: loopback only).

Every process runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (rule 1) and the loopback
profile. rmw_fastrtps then appends its own UDP transport (rig_bus.dds), whose send sockets are
bound to 0.0.0.0 and the interface addresses; the RTPS listening sockets are not. So:

- the socket-table reader (rig_bus.netcheck) against sockets this test binds itself;
- the profiles and the environment (rig_bus.dds): LOCALHOST everywhere, anything else refused;
- a real run of the orchestrator (three nodes and the recorder): every RTPS listening socket of
  every process, read from the kernel by pid while the rig runs, is on loopback; the send
  sockets beyond loopback are printed; each node logged its sockets without a warning;
- a datagram sent to such a send socket is never read (it stays in the kernel's queue);
- the control: LOCALHOST without the profile listens on 0.0.0.0, and the node warns.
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

from helpers import VENV_BIN, start_node, wait_for_log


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
    assert [a.text for a in root.iterfind(".//p:metatrafficUnicastLocatorList//p:address", ns)] == \
        ["127.0.0.1", "192.0.2.1"]
    assert root.find(".//p:metatrafficMulticastLocatorList", ns) is None
    env = dds.multihost_env(["192.0.2.1"], "/p.xml")
    assert env[dds.RANGE_VAR] == "LOCALHOST" and env[dds.INTERFACES_VAR] == "192.0.2.1" and dds.PEERS_VAR not in env
    env = dds.multihost_env(["192.0.2.1"], "/p.xml", ["192.0.2.2", "192.0.2.3"])
    assert env[dds.RANGE_VAR] == "LOCALHOST" and env[dds.PEERS_VAR] == "192.0.2.2;192.0.2.3"


@pytest.mark.parametrize("bad", [None, "", "SYSTEM_DEFAULT", "SUBNET", "OFF", "localhost"])
def test_every_range_but_localhost_is_refused(bad):
    with pytest.raises(ValueError, match="rule 1"):
        dds.check_range(bad)
    with pytest.raises(ValueError, match="rule 1"):
        dds.apply_env({}, {**dds.default_env(), dds.RANGE_VAR: bad})
    from hogan_lab.base.rosenv import ros_env

    with pytest.raises(ValueError, match="rule 1"):
        ros_env(7, {}, dds_vars={dds.RANGE_VAR: bad})
    assert dds.check_range("LOCALHOST") == "LOCALHOST"


def test_rtps_ports_and_the_split_of_a_process_sockets():
    ports = dds.rtps_ports(33)  # base 7400 + 250 * 33 = 15650
    assert ports[15650] == "metatraffic multicast" and ports[15651] == "user multicast"
    assert ports[15660] == "metatraffic unicast p0" and ports[15661] == "user unicast p0"
    assert ports[15662] == "metatraffic unicast p1" and 15652 not in ports and 15900 not in ports
    assert ports[7001] == "unique-flow reader" and 7400 not in dds.rtps_ports(1) and 6999 not in ports
    with pytest.raises(ValueError):
        dds.rtps_ports(233)
    b = [Binding("udp", "127.0.0.1", 15660, 1), Binding("udp", "0.0.0.0", 41684, 2),
         Binding("udp", "192.0.2.2", 35530, 3), Binding("tcp", "0.0.0.0", 8080, 4, True),
         Binding("udp", "127.0.0.1", 7001, 5), Binding("tcp", "127.0.0.1", 40000, 6)]
    listening, other = netcheck.split_rtps(b, 33, ephemeral=(32768, 60999))
    assert [x.inode for x in listening] == [1, 4, 5] and [x.inode for x in other] == [2, 3, 6]
    # a fixed port that is no RTPS port counts as listening too (to be safe)
    assert netcheck.split_rtps([Binding("udp", "0.0.0.0", 5000, 8)], 33, ephemeral=(32768, 60999))[0]
    # a domain whose RTPS ports fall inside the ephemeral range (base 57400): a pair is listening,
    # a send socket that the kernel put on one RTPS port (measured: 50341 in domain 171) is not
    base = 7400 + 250 * 200
    pair = [Binding("udp", "127.0.0.1", base + 10, 7), Binding("udp", "127.0.0.1", base + 11, 8)]
    lone = Binding("udp", "192.0.2.1", base + 191, 9)
    listening, other = netcheck.split_rtps([*pair, lone], 200, ephemeral=(32768, 60999))
    assert listening == pair and other == [lone]
    lo, hi = netcheck.ephemeral_range()
    assert 0 < lo <= hi <= 65535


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
    from hogan_lab.base.rosenv import ros_env

    base = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_STATIC_PEERS": "192.0.2.9", "ROS_LOCALHOST_ONLY": "1",
            dds.INTERFACES_VAR: "192.0.2.1", "FASTRTPS_DEFAULT_PROFILES_FILE": "/no/such/profile.xml"}
    env = ros_env(7, base)  # an incomplete multi-host mode (no profile file) is not kept
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == env["FASTDDS_DEFAULT_PROFILES_FILE"] == str(dds.LOOPBACK_PROFILE)
    assert "ROS_STATIC_PEERS" not in env and dds.INTERFACES_VAR not in env and env["ROS_DOMAIN_ID"] == "7"
    assert "ROS_LOCALHOST_ONLY" not in env  # =1 would force LOCALHOST, and rmw's unrestricted UDP transport


def test_env_sh_sets_the_profile(tmp_path):
    repo = Path(__file__).resolve().parents[1]
    out = subprocess.run(["bash", "-c", "export ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT ROS_LOCALHOST_ONLY=1; "
                          f"source {repo}/scripts/env.sh && echo $ROS_AUTOMATIC_DISCOVERY_RANGE "
                          "$FASTRTPS_DEFAULT_PROFILES_FILE "
                          "${ROS_LOCALHOST_ONLY:-unset}"],
                         capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["LOCALHOST", str(dds.LOOPBACK_PROFILE), "unset"]
    out = subprocess.run(["bash", "-c", f"export HOGAN_DDS_INTERFACES=not-an-address; source {repo}/scripts/env.sh"],
                         capture_output=True, text=True, timeout=30)
    assert out.returncode != 0 and "not an IPv4 interface address" in out.stderr


# ============================================================================== real processes

def _split(name: str, bindings: list[Binding], domain: int) -> tuple[list[Binding], list[Binding]]:
    listening, other = netcheck.split_rtps(bindings, domain)
    udp = [b for b in listening if b.proto.startswith("udp")]
    # a participant listens on its metatraffic and user unicast ports at least
    assert len(udp) >= 2, f"{name}: no RTPS listening socket found: the reader is broken, not the process safe " \
                          f"({netcheck.describe(bindings)})"
    return listening, other


@pytest.mark.graph
@pytest.mark.timeout(240)
def test_orchestrator_run_listens_on_loopback_only(tmp_path, capsys):
    """Every socket of the three nodes and the recorder, by pid, while the rig runs: the RTPS
    listening ones all on loopback; the send sockets beyond loopback are reported."""
    from hogan_lab.running.orchestrator import run_variant
    from hogan_lab.running.scenario import load_scenario

    sc = replace(load_scenario(None), duration_s=0.5)
    seen: dict[str, list[Binding]] = {}
    domains: dict[str, int] = {}

    def on_started(procs):
        for n, p in procs.items():
            seen[n] = netcheck.bound_sockets(p.proc.pid)
            domains[n] = int(p.env["ROS_DOMAIN_ID"])
            assert p.env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST", (n, p.env["ROS_AUTOMATIC_DISCOVERY_RANGE"])
            assert p.env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(dds.LOOPBACK_PROFILE), n

    rec = run_variant(sc, sc.variants[0], tmp_path / "run", tmp_path / "bag", progress=False, on_started=on_started)
    assert set(seen) == {"rig_sim", "trajectory_virtual", "impedance_controller", "recorder"}
    rows, sends = [], {}
    for n, b in seen.items():
        listening, other = _split(n, b, domains[n])
        bad = netcheck.exposed(listening)
        assert not bad, f"{n} listens beyond loopback: {netcheck.describe(bad)}"
        base = dds.PORT_BASE + dds.DOMAIN_GAIN * domains[n]
        assert not [x for x in listening if x.port in (base, base + 1)], f"{n}: a multicast port is bound"
        sends[n] = netcheck.exposed(other)
        rows.append(f"  {n} (domain {domains[n]}): listening {netcheck.describe(listening)}; "
                    f"send beyond loopback {netcheck.describe(sends[n])}; other on loopback "
                    f"{netcheck.describe([x for x in other if x not in sends[n]])}")
    for n in ("rig_sim", "trajectory_virtual", "impedance_controller"):
        log = rec.logs[n].read_text(errors="replace")
        assert "DDS participant listening on: 127.0.0.1:" in log and "(loopback only)" in log, \
            f"{n} did not log its sockets"
        assert "listening beyond" not in log and "rule 1" not in log, f"{n} warned:\n{log}"
        if sends[n]:  # the info line names what rmw's transport opened, and why
            assert "DDS send sockets beyond loopback:" in log and "appends under" in log, log
    with capsys.disabled():
        print("\nsockets while the rig ran (kernel table by pid, LOCALHOST + loopback profile):")
        print("\n".join(rows))


_NODE_SOCKETS_TIMEOUT_S = 30.0


def _start_node(env: dict, log_dir: Path) -> subprocess.Popen:
    """trajectory_virtual with `env` (its log log_dir/trajectory_virtual.log), once it has logged its sockets."""
    p = start_node("trajectory_virtual", [str(VENV_BIN / "trajectory_virtual")], log_dir, env)
    try:
        wait_for_log(p.log_path, "DDS participant listening on", _NODE_SOCKETS_TIMEOUT_S, p)
    except AssertionError:
        p.proc.kill()
        p.proc.wait(10)
        raise
    return p.proc


@pytest.mark.graph
@pytest.mark.timeout(60)
def test_datagrams_to_a_send_socket_are_never_read(child_env, tmp_path, capsys):
    """The send sockets that rmw's transport binds on 0.0.0.0: what arrives there stays in the
    kernel's queue (Fast DDS has no receiver on an output socket), however long one waits;
    the control: the node's listening sockets on loopback are read (their queues drain)."""
    proc = _start_node(child_env, tmp_path)
    try:
        listening, other = netcheck.split_rtps(netcheck.bound_sockets(proc.pid), int(child_env["ROS_DOMAIN_ID"]))
        wild = [b for b in other if b.proto == "udp" and ipaddress.ip_address(b.address).is_unspecified]
        assert wild, f"no send socket on 0.0.0.0 (rmw's appended transport changed?): {netcheck.describe(other)}"
        heard = [b for b in listening if b.proto == "udp"]
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            for b in wild + heard:
                for _ in range(5):
                    s.sendto(b"RTPS\x02\x03\x01\x0f" + b"\x00" * 92, ("127.0.0.1", b.port))
        finally:
            s.close()
        queued = {}
        for wait_s in (0.5, 2.0):
            time.sleep(wait_s)  # time for a reader to drain the queue, were there one
            now = {b.inode: b.rx_queue for b in netcheck.bound_sockets(proc.pid)}
            queued[wait_s] = [now.get(b.inode, 0) for b in wild]
            drained = [now.get(b.inode, 0) for b in heard]
    finally:
        proc.terminate()
        proc.wait(15)
    assert all(q > 0 for q in queued[2.0]) and queued[2.0] == queued[0.5], queued
    assert drained and all(q == 0 for q in drained), f"the listening sockets were not read either: {drained}"
    with capsys.disabled():
        print(f"\nsend sockets {netcheck.describe(wild)}: 5 datagrams each, rx_queue after 0.5 s "
              f"{queued[0.5]} B, after 2.5 s {queued[2.0]} B (never read); listening "
              f"{netcheck.describe(heard)}: rx_queue {drained} B (read)")


@pytest.mark.graph
@pytest.mark.timeout(60)
def test_localhost_range_without_the_profile_listens_everywhere_and_the_node_warns(child_env, tmp_path, capsys):
    """The control: LOCALHOST without the profile listens on 0.0.0.0 (reachable from the LAN)."""
    env = dict(child_env)
    for v in dds.PROFILE_VARS:
        env.pop(v, None)
    log = tmp_path / "trajectory_virtual.log"
    proc = _start_node(env, tmp_path)
    try:
        bound = netcheck.bound_sockets(proc.pid)
    finally:
        proc.terminate()
        proc.wait(15)
    listening, _ = netcheck.split_rtps(bound, int(env["ROS_DOMAIN_ID"]))
    bad = netcheck.exposed(listening)
    assert any(ipaddress.ip_address(b.address).is_unspecified for b in bad), netcheck.describe(bound)
    text = log.read_text(errors="replace")
    assert re.search(r"WARN.*listening beyond loopback: .*0\.0\.0\.0:", text), text
    with capsys.disabled():
        print(f"\nLOCALHOST, no profile: trajectory_virtual listening on {netcheck.describe(listening)}")
