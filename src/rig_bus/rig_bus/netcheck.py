"""Which addresses a process's sockets are bound to, from the kernel's socket tables (Linux).

A process's sockets are the `socket:[inode]` links under /proc/<pid>/fd; their local
addresses are in /proc/<pid>/net/{udp,udp6,tcp,tcp6} (the tables of the process's network
namespace), matched by inode. Nothing here imports rclpy: the nodes call
`report_dds_bindings(node)` once at start-up, after their node (and so their DDS participant)
exists, and the tests call `bound_sockets(pid)` on the processes of a run.

`split_rtps` tells a participant's listening sockets (the RTPS well-known ports of its domain,
rig_bus.dds.rtps_ports, where other participants send to it, among them Fast DDS's unique-flow
reader port 7000 + n, and any other socket on a port outside the ephemeral range) from its send sockets (port 0 at bind,
so an ephemeral port; Fast DDS never reads them). Under ROS_AUTOMATIC_DISCOVERY_RANGE=
LOCALHOST, rmw_fastrtps's appended UDP transport opens send sockets on 0.0.0.0 and each
interface address whatever the profile says (rig_bus.dds); only the listening ones are a
finding.
"""
from __future__ import annotations

import ipaddress
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

from .dds import DOMAIN_GAIN, INTERFACES_VAR, PORT_BASE, RANGE_VAR, check_range, current_interfaces, rtps_ports

TABLES = ("udp", "udp6", "tcp", "tcp6")
TCP_LISTEN = "0A"  # /proc/net/tcp st column


@dataclass(frozen=True, order=True)
class Binding:
    """One socket's local end: protocol ('udp', 'udp6', 'tcp', 'tcp6'), address, port, inode."""

    proto: str
    address: str  # textual IP (IPv6 shown compressed; IPv4-mapped IPv6 as ::ffff:a.b.c.d)
    port: int
    inode: int
    listening: bool = False  # TCP LISTEN (UDP sockets have no such state)
    rx_queue: int = field(default=0, compare=False)  # bytes received and not yet read (kernel's rx_queue)

    def __str__(self) -> str:
        host = f"[{self.address}]" if ":" in self.address else self.address
        return f"{host}:{self.port}/{self.proto}"


def decode_address(hex_addr: str) -> str:
    """The address of a /proc/net table's 'ADDR:PORT' hex field, as text (ValueError if malformed).

    The kernel prints each 32-bit word in host byte order (little-endian on x86 and ARM).
    """
    raw = bytes.fromhex(hex_addr)
    if len(raw) == 4:
        return str(ipaddress.IPv4Address(raw[::-1]))
    if len(raw) == 16:
        return str(ipaddress.IPv6Address(b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))))
    raise ValueError(f"socket table address {hex_addr!r} is neither 4 nor 16 bytes")


def parse_table(text: str, proto: str) -> dict[int, Binding]:
    """inode -> Binding for every row of one /proc/net/{udp,udp6,tcp,tcp6} table."""
    out: dict[int, Binding] = {}
    for line in text.splitlines()[1:]:
        f = line.split()
        if len(f) < 10:
            continue
        addr, port = f[1].rsplit(":", 1)
        inode = int(f[9])
        if inode == 0:  # e.g. TIME_WAIT: owned by no file any more
            continue
        out[inode] = Binding(proto, decode_address(addr), int(port, 16), inode,
                             proto.startswith("tcp") and f[3] == TCP_LISTEN, int(f[4].split(":")[1], 16))
    return out


def socket_inodes(pid: int | str = "self") -> set[int]:
    """Inodes of the sockets the process holds open (its /proc/<pid>/fd links)."""
    fd_dir = Path(f"/proc/{pid}/fd")
    inodes = set()
    for fd in fd_dir.iterdir():
        try:
            target = os.readlink(fd)
        except OSError:  # closed between listing and reading
            continue
        if target.startswith("socket:["):
            inodes.add(int(target[8:-1]))
    return inodes


def bound_sockets(pid: int | str = "self") -> list[Binding]:
    """Every UDP/TCP (v4 and v6) socket of process `pid`, sorted; OSError if the process is gone."""
    mine = socket_inodes(pid)
    found: list[Binding] = []
    for proto in TABLES:
        try:
            text = Path(f"/proc/{pid}/net/{proto}").read_text()
        except FileNotFoundError:  # a kernel without IPv6
            continue
        found += [b for i, b in parse_table(text, proto).items() if i in mine]
    return sorted(found)


def is_loopback(address: str) -> bool:
    a = ipaddress.ip_address(address)
    if isinstance(a, ipaddress.IPv6Address) and a.ipv4_mapped is not None:
        a = a.ipv4_mapped
    return a.is_loopback


def exposed(bindings: Iterable[Binding], interfaces: Sequence[str] = ()) -> list[Binding]:
    """The bindings another machine could reach: not loopback and not one of `interfaces`.

    A wildcard address (0.0.0.0, ::) is always exposed: it receives on every interface. A
    multicast group address is accepted only in multi-host mode (`interfaces` given): what it
    receives depends on the interfaces the group was joined on, which that mode restricts.
    """
    allowed = {str(ipaddress.ip_address(i)) for i in interfaces}
    out = []
    for b in bindings:
        a = ipaddress.ip_address(b.address)
        if isinstance(a, ipaddress.IPv6Address) and a.ipv4_mapped is not None:
            a = a.ipv4_mapped
        if a.is_loopback or str(a) in allowed or (allowed and a.is_multicast):
            continue
        out.append(b)
    return out


EPHEMERAL_RANGE_FILE = Path("/proc/sys/net/ipv4/ip_local_port_range")


def ephemeral_range() -> tuple[int, int]:
    """The kernel's ephemeral port range (ports it gives a socket bound to port 0), inclusive."""
    lo, hi = EPHEMERAL_RANGE_FILE.read_text().split()
    return int(lo), int(hi)


def split_rtps(bindings: Iterable[Binding], domain_id: int,
               ephemeral: tuple[int, int] | None = None) -> tuple[list[Binding], list[Binding]]:
    """(listening, send): which of a process's sockets others send to, and the rest.

    Listening: TCP LISTEN; UDP on a port outside the ephemeral range (a port chosen on purpose:
    the RTPS ports of domains below 102, the unique-flow ports 7000-7399, anything else, to be
    safe); UDP on an RTPS port of `domain_id` inside the ephemeral range when its partner is
    bound by the same process on the same address too (RTPS listens in pairs: multicast base +0
    / +1, unicast +10 / +11 + 2p; a send socket that the kernel happened to put on one such
    port has no partner). Send: the other UDP sockets (ephemeral ports: Fast DDS's output
    sockets) and unconnected TCP ones. ephemeral: (low, high) inclusive, None = the kernel's.
    """
    ports = rtps_ports(domain_id)
    lo, hi = ephemeral_range() if ephemeral is None else ephemeral
    bindings = list(bindings)
    udp = {(b.address, b.port) for b in bindings if b.proto.startswith("udp")}
    base = PORT_BASE + DOMAIN_GAIN * domain_id

    def partner(port: int) -> int:
        # base+0 <-> base+1, base+10+2p <-> base+11+2p: the even/odd pair of a block
        return port + 1 if (port - base) % 2 == 0 else port - 1

    listening, other = [], []
    for b in bindings:
        if b.proto.startswith("udp"):
            fixed = not lo <= b.port <= hi
            paired = b.port in ports and (b.address, partner(b.port)) in udp
            is_listening = fixed or paired
        else:
            is_listening = b.listening
        (listening if is_listening else other).append(b)
    return listening, other


def describe(bindings: Sequence[Binding]) -> str:
    """'127.0.0.1:7410/udp, ...' in one line (or 'none')."""
    return ", ".join(map(str, bindings)) or "none"


def report_dds_bindings(node) -> list[Binding]:
    """Log the addresses this process's sockets (its DDS participant's) are bound to; warn if exposed.

    Call once, after the node is created (the participant and its sockets exist then). A warning
    for an RTPS listening socket beyond loopback (multi-host mode: beyond loopback and the
    opened addresses, HOGAN_DDS_INTERFACES), and for a range other than LOCALHOST. Send
    sockets beyond loopback are logged at info level with the reason: rmw's appended UDP
    transport opens them under LOCALHOST (rule 1) and Fast DDS never reads them. Returns the
    exposed listening bindings. Never raises: a node must not fail to start because /proc is
    unreadable (it says so).
    """
    log = node.get_logger()
    try:
        check_range(os.environ.get(RANGE_VAR))
    except ValueError as exc:
        log.warning(str(exc))
    try:
        interfaces = current_interfaces()
        domain = int(os.environ.get("ROS_DOMAIN_ID") or 0)
        bindings = bound_sockets()
        listening, other = split_rtps(bindings, domain)
    except (OSError, ValueError) as exc:
        log.warning(f"DDS bindings could not be read ({exc}); the exposure check did not run")
        return []
    bad = exposed(listening, interfaces)
    mode = (f"multi-host mode, {INTERFACES_VAR}={','.join(interfaces)}" if interfaces
            else "loopback only")
    log.info(f"DDS participant listening on: {describe(listening)} ({mode})")
    sends = exposed(other, interfaces)
    if sends:
        log.info(f"DDS send sockets beyond loopback: {describe(sends)}: opened by rmw_fastrtps's UDP transport, "
                 f"which it appends under {RANGE_VAR}=LOCALHOST whatever the profile says; Fast DDS never reads "
                 "them (docs/security.md)")
    if bad:
        where = "loopback and " + ",".join(interfaces) if interfaces else "loopback"
        log.warning(
            f"DDS participant listening beyond {where}: {describe(bad)}. Any host that can reach these "
            "addresses can command the rig. Use the project's environment (source scripts/env.sh; see "
            "docs/security.md): FASTRTPS_DEFAULT_PROFILES_FILE=<rig_bus>/fastdds_loopback.xml with "
            f"{RANGE_VAR}=LOCALHOST")
    return bad
