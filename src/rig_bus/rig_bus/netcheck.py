"""Which addresses a process's sockets are bound to, from the kernel's socket tables (Linux).

A process's sockets are the `socket:[inode]` links under /proc/<pid>/fd; their local
addresses are in /proc/<pid>/net/{udp,udp6,tcp,tcp6} (the tables of the process's network
namespace), matched by inode. Nothing here imports rclpy: the nodes call
`report_dds_bindings(node)` once at start-up, after their node (and so their DDS participant)
exists, and the tests call `bound_sockets(pid)` on the processes of a run.
"""
from __future__ import annotations

import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

from .dds import INTERFACES_VAR, current_interfaces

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
                             proto.startswith("tcp") and f[3] == TCP_LISTEN)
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


def describe(bindings: Sequence[Binding]) -> str:
    """'127.0.0.1:7410/udp, ...' in one line (or 'none')."""
    return ", ".join(map(str, bindings)) or "none"


def report_dds_bindings(node) -> list[Binding]:
    """Log the addresses this process's sockets (its DDS participant's) are bound to; warn if exposed.

    Call once, after the node is created (the participant and its sockets exist then). Outside
    multi-host mode anything beyond loopback is a warning; in multi-host mode anything beyond
    loopback and the opened addresses (HOGAN_DDS_INTERFACES). Returns the exposed bindings.
    Never raises: a node must not fail to start because /proc is unreadable (it says so).
    """
    log = node.get_logger()
    try:
        interfaces = current_interfaces()
        bindings = bound_sockets()
    except (OSError, ValueError) as exc:
        log.warning(f"DDS bindings could not be read ({exc}); the exposure check did not run")
        return []
    bad = exposed(bindings, interfaces)
    mode = (f"multi-host mode, {INTERFACES_VAR}={','.join(interfaces)}" if interfaces
            else "loopback only")
    log.info(f"DDS participant bound to: {describe(bindings)} ({mode})")
    if bad:
        log.warning(
            f"DDS participant reachable beyond {'loopback and ' + ','.join(interfaces) if interfaces else 'loopback'}: "
            f"{describe(bad)}. Any host that can reach these addresses can command the rig. Use the project's "
            "environment (source scripts/env.sh; see docs/security.md): FASTRTPS_DEFAULT_PROFILES_FILE="
            "<rig_bus>/fastdds_loopback.xml with ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT (LOCALHOST makes "
            "rmw_fastrtps add a UDP transport bound to every interface)")
    return bad
