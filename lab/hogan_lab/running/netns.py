"""Hosts on one machine: Linux network namespaces joined by veth pairs (no ROS in here).

A `Topology` is a plan (pure): one namespace per host, each with its loopback up and one
interface ``eth0`` holding an address from a documentation or link-local range, and, for
three hosts or more, one more namespace holding a bridge that joins them (two hosts: a
single veth pair). Nothing is attached to the root namespace: every veth is created with
both ends already inside namespaces, and there is no default route, so no packet can leave
the namespaces. `create` / `remove` carry the plan out (root, iproute2).

By hand (root):

    python -m hogan_lab.running.netns up --hosts rig,ctl,trj     # prints the namespaces and addresses
    ip netns exec hgmh<pid>-ctl <venv>/bin/impedance_controller --ros-args ...
    python -m hogan_lab.running.netns down --prefix hgmh<pid>
    python -m hogan_lab.running.netns cleanup                    # namespaces of runs that are gone

Names are ``<prefix>-<host>`` with prefix ``hgmh<pid>``, so that a run's namespaces are
found again, and those of a killed run (its pid no longer alive) are removed by the next.
"""
from __future__ import annotations

import argparse
import ipaddress
import json
import os
import re
import shutil
import subprocess
import sys
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Iterator, Sequence

NAME_ROOT = "hgmh"  # every namespace this module makes starts with it
DEFAULT_SUBNET = "192.0.2.0/24"  # TEST-NET-1 (RFC 5737): routed nowhere, never a real network
IFNAME = "eth0"  # the interface of each host, inside its namespace
BRIDGE = "br0"
# Ranges that cannot collide with a network of this machine: documentation and link-local.
ALLOWED_RANGES = tuple(ipaddress.ip_network(n) for n in
                       ("192.0.2.0/24", "198.51.100.0/24", "203.0.113.0/24", "169.254.0.0/16"))
_HOST_NAME = re.compile(r"^[a-z][a-z0-9]{0,9}$")  # 'v-<host>' must fit IFNAMSIZ (15 chars)
_PREFIX = re.compile(rf"^{NAME_ROOT}(\d+)$")
CMD_TIMEOUT_S = 10.0


class NetnsError(RuntimeError):
    """A namespace operation that failed or cannot run here; the message says which and why."""


@dataclass(frozen=True)
class Host:
    """One emulated machine: a network namespace with `ifname` at `address`/`prefix_len`."""

    name: str  # logical name, e.g. "rig"
    netns: str  # namespace name, "<prefix>-<name>"
    address: str  # IPv4 address of ifname, inside the namespace only
    prefix_len: int  # bits of the subnet mask
    ifname: str = IFNAME

    def exec_argv(self, argv: Sequence[str]) -> list[str]:
        """`argv` run inside this host's namespace."""
        return ["ip", "netns", "exec", self.netns, *argv]


@dataclass(frozen=True)
class Topology:
    """A set of hosts on one subnet; `switch` is the namespace of the bridge (None: 2 hosts, one veth pair)."""

    prefix: str
    subnet: str
    hosts: tuple[Host, ...]
    switch: str | None

    def host(self, name: str) -> Host:
        for h in self.hosts:
            if h.name == name:
                return h
        raise KeyError(f"host {name!r} is not in the topology; it has {[h.name for h in self.hosts]}")

    def namespaces(self) -> list[str]:
        return [h.netns for h in self.hosts] + ([self.switch] if self.switch else [])

    def static_peers(self, of: str | None = None) -> str:
        """ROS_STATIC_PEERS for host `of` (every other host's address, ';'-separated); all if None."""
        return ";".join(h.address for h in self.hosts if h.name != of)


def default_prefix(pid: int | None = None) -> str:
    return f"{NAME_ROOT}{os.getpid() if pid is None else int(pid)}"


def plan(hosts: Sequence[str] = ("rig", "ctl", "trj"), prefix: str | None = None,
         subnet: str = DEFAULT_SUBNET) -> Topology:
    """The topology for `hosts` (2 or more short lower-case names) on `subnet` (a test or link-local range).

    Addresses are the subnet's first hosts, in the order given. ValueError naming the bad input.
    """
    prefix = default_prefix() if prefix is None else prefix
    if not _PREFIX.match(prefix):
        raise ValueError(f"prefix: {prefix!r} must be {NAME_ROOT!r} followed by a pid (digits)")
    hosts = tuple(hosts)
    if len(hosts) < 2:
        raise ValueError(f"hosts: need at least 2, got {list(hosts)}")
    if len(set(hosts)) != len(hosts):
        raise ValueError(f"hosts: names must be unique, got {list(hosts)}")
    for h in hosts:
        if not isinstance(h, str) or not _HOST_NAME.match(h):
            raise ValueError(f"hosts: {h!r} must be 1-10 lower-case letters/digits, starting with a letter")
    try:
        net = ipaddress.ip_network(subnet, strict=True)
    except ValueError as exc:
        raise ValueError(f"subnet: {subnet!r} is not an IPv4 network ({exc})") from None
    if net.version != 4 or not any(net.subnet_of(r) for r in ALLOWED_RANGES):
        raise ValueError(f"subnet: {subnet} must lie in a documentation (TEST-NET) or link-local range: "
                         + ", ".join(map(str, ALLOWED_RANGES)))
    addrs = list(net.hosts())
    if len(addrs) < len(hosts):
        raise ValueError(f"subnet: {subnet} has {len(addrs)} host addresses, {len(hosts)} needed")
    hs = tuple(Host(n, f"{prefix}-{n}", str(a), net.prefixlen) for n, a in zip(hosts, addrs))
    return Topology(prefix, str(net), hs, f"{prefix}-sw" if len(hs) > 2 else None)


# ------------------------------------------------------------------------------------ commands

def _run(argv: Sequence[str], check: bool = True) -> subprocess.CompletedProcess:
    try:
        r = subprocess.run(list(argv), capture_output=True, text=True, timeout=CMD_TIMEOUT_S)
    except FileNotFoundError as exc:
        raise NetnsError(f"{argv[0]}: not found ({exc})") from None
    except subprocess.TimeoutExpired:
        raise NetnsError(f"`{' '.join(argv)}` did not finish in {CMD_TIMEOUT_S:g} s") from None
    if check and r.returncode != 0:
        raise NetnsError(f"`{' '.join(argv)}` failed ({r.returncode}): {r.stderr.strip() or r.stdout.strip()}")
    return r


def unavailable_reason() -> str | None:
    """Why namespaces cannot be made here (not root, no iproute2, kernel refuses), or None."""
    if os.geteuid() != 0:
        return "network namespaces need root (euid is not 0)"
    if shutil.which("ip") is None:
        return "iproute2 `ip` is not installed"
    probe = f"{default_prefix()}-probe"
    r = _run(["ip", "netns", "add", probe], check=False)
    if r.returncode != 0:
        return f"`ip netns add` is refused: {r.stderr.strip()}"
    _run(["ip", "netns", "del", probe], check=False)
    return None


def list_namespaces() -> list[str]:
    """Names of every named network namespace (ip netns list)."""
    out = _run(["ip", "netns", "list"]).stdout
    return [line.split()[0] for line in out.splitlines() if line.strip()]


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def cleanup_stale(keep_pid: int | None = None) -> list[str]:
    """Remove namespaces of this module whose creating process is gone; returns their names."""
    removed = []
    for ns in list_namespaces():
        m = re.match(rf"^{NAME_ROOT}(\d+)-", ns)
        if not m:
            continue
        pid = int(m.group(1))
        if pid == keep_pid or (pid != os.getpid() and _pid_alive(pid)):
            continue
        _run(["ip", "netns", "del", ns], check=False)
        removed.append(ns)
    return removed


def create(topo: Topology) -> None:
    """Make the namespaces, veths, bridge and addresses of `topo`; on failure, remove what was made."""
    existing = set(list_namespaces())
    clash = [n for n in topo.namespaces() if n in existing]
    if clash:
        raise NetnsError(f"namespaces exist already: {clash} (remove them: python -m hogan_lab.running.netns down "
                         f"--prefix {topo.prefix})")
    try:
        for ns in topo.namespaces():
            _run(["ip", "netns", "add", ns])
            _run(["ip", "-n", ns, "link", "set", "lo", "up"])
        if topo.switch is None:
            a, b = topo.hosts
            # Both ends made inside their namespaces: they never exist in the root namespace.
            _run(["ip", "link", "add", a.ifname, "netns", a.netns, "type", "veth",
                  "peer", "name", b.ifname, "netns", b.netns])
        else:
            sw = topo.switch
            _run(["ip", "-n", sw, "link", "add", BRIDGE, "type", "bridge"])
            # No IGMP snooping: every port gets the DDS discovery multicast, querier or not.
            _run(["ip", "-n", sw, "link", "set", BRIDGE, "type", "bridge", "mcast_snooping", "0"])
            _run(["ip", "-n", sw, "link", "set", BRIDGE, "up"])
            for h in topo.hosts:
                port = f"v-{h.name}"
                _run(["ip", "link", "add", h.ifname, "netns", h.netns, "type", "veth",
                      "peer", "name", port, "netns", sw])
                _run(["ip", "-n", sw, "link", "set", port, "master", BRIDGE])
                _run(["ip", "-n", sw, "link", "set", port, "up"])
        for h in topo.hosts:
            _run(["ip", "-n", h.netns, "addr", "add", f"{h.address}/{h.prefix_len}", "dev", h.ifname])
            _run(["ip", "-n", h.netns, "link", "set", h.ifname, "multicast", "on", "up"])
            # DDS discovery multicast (239.255.0.1) needs a route; this one stays on the link.
            _run(["ip", "-n", h.netns, "route", "add", "224.0.0.0/4", "dev", h.ifname])
    except BaseException:
        remove(topo)
        raise


def remove(topo: Topology) -> list[str]:
    """Delete every namespace of `topo` that exists (their veths and bridge go with them)."""
    gone = []
    existing = set(list_namespaces())
    for ns in topo.namespaces():
        if ns in existing:
            _run(["ip", "netns", "del", ns], check=False)
            gone.append(ns)
    return gone


@contextmanager
def namespaces(hosts: Sequence[str] = ("rig", "ctl", "trj"), prefix: str | None = None,
               subnet: str = DEFAULT_SUBNET) -> Iterator[Topology]:
    """Stale namespaces cleaned, `plan(...)` created, yielded, and removed whatever happens."""
    topo = plan(hosts, prefix, subnet)
    cleanup_stale()
    create(topo)
    try:
        yield topo
    finally:
        remove(topo)


# ------------------------------------------------------------------------------------ inspection

def link_info(host: Host) -> dict:
    """`ip -j -s link show` of the host's interface: flags, stats64 (rx/tx bytes, packets)."""
    out = _run(["ip", "-n", host.netns, "-j", "-s", "link", "show", "dev", host.ifname]).stdout
    data = json.loads(out)
    if not data:
        raise NetnsError(f"{host.netns}: no interface {host.ifname}")
    return data[0]


def counters(host: Host) -> dict[str, int]:
    """{rx_bytes, rx_packets, tx_bytes, tx_packets} of the host's interface (since it was made)."""
    st = link_info(host)["stats64"]
    return {"rx_bytes": int(st["rx"]["bytes"]), "rx_packets": int(st["rx"]["packets"]),
            "tx_bytes": int(st["tx"]["bytes"]), "tx_packets": int(st["tx"]["packets"]),
            "rx_dropped": int(st["rx"].get("dropped", 0))}


def counters_all(host: Host) -> dict[str, int]:
    """`counters` and `udp_errors` together."""
    return {**counters(host), **udp_errors(host)}


def udp_errors(host: Host) -> dict[str, int]:
    """The namespace's UDP counters of datagrams dropped on receipt (/proc/net/snmp: InErrors, RcvbufErrors)."""
    lines = [l.split() for l in _run(host.exec_argv(["cat", "/proc/net/snmp"])).stdout.splitlines()
             if l.startswith("Udp:")]
    if len(lines) < 2:
        raise NetnsError(f"{host.netns}: no Udp lines in /proc/net/snmp")
    row = dict(zip(lines[0][1:], map(int, lines[1][1:])))
    return {"udp_in_errors": row.get("InErrors", 0), "udp_rcvbuf_errors": row.get("RcvbufErrors", 0)}


def multicast_on(host: Host) -> bool:
    """True when the host's interface carries MULTICAST and is UP."""
    flags = link_info(host).get("flags", [])
    return "MULTICAST" in flags and "UP" in flags


def interfaces(ns: str) -> list[str]:
    """Interface names inside namespace `ns`."""
    return [d["ifname"] for d in json.loads(_run(["ip", "-n", ns, "-j", "link", "show"]).stdout)]


def routes(ns: str) -> list[dict]:
    """IPv4 routes of namespace `ns` (main table)."""
    return json.loads(_run(["ip", "-n", ns, "-j", "route", "show"]).stdout or "[]")


def netem(host: Host, args: Sequence[str]) -> None:
    """`tc qdisc replace dev eth0 root netem ARGS` on the host (egress); NetnsError if the kernel has none."""
    _run(["ip", "netns", "exec", host.netns, "tc", "qdisc", "replace", "dev", host.ifname, "root", "netem", *args])


def netem_unavailable_reason(host: Host) -> str | None:
    """Why `tc ... netem` cannot be used on the host (e.g. no sch_netem module), or None."""
    if shutil.which("tc") is None:
        return "tc (iproute2) is not installed"
    try:
        netem(host, ["delay", "5ms"])
    except NetnsError as exc:
        return f"tc netem refused: {exc}"
    _run(["ip", "netns", "exec", host.netns, "tc", "qdisc", "del", "dev", host.ifname, "root"], check=False)
    return None


# ------------------------------------------------------------------------------------ CLI

def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m hogan_lab.running.netns",
                                 description="Emulated hosts as network namespaces (needs root).")
    sub = ap.add_subparsers(dest="cmd", required=True)
    up = sub.add_parser("up", help="create namespaces, veths (and a bridge for 3+ hosts)")
    up.add_argument("--hosts", default="rig,ctl,trj", help="comma-separated host names (default rig,ctl,trj)")
    up.add_argument("--prefix", default=None, help=f"name prefix, {NAME_ROOT}<pid> (default: this pid)")
    up.add_argument("--subnet", default=DEFAULT_SUBNET,
                    help=f"IPv4 test or link-local subnet (default {DEFAULT_SUBNET})")
    down = sub.add_parser("down", help="remove the namespaces of a prefix")
    down.add_argument("--prefix", required=True)
    down.add_argument("--hosts", default="rig,ctl,trj")
    sub.add_parser("cleanup", help="remove namespaces of runs whose process is gone")
    sub.add_parser("status", help="list this module's namespaces with addresses and counters")
    args = ap.parse_args(argv)
    try:
        if args.cmd == "up":
            # By hand the namespaces must outlive this process: keep them out of cleanup by the pid.
            topo = plan(args.hosts.split(","), args.prefix or default_prefix(os.getppid()), args.subnet)
            cleanup_stale(keep_pid=int(topo.prefix[len(NAME_ROOT):]))
            create(topo)
            for h in topo.hosts:
                print(f"{h.name}: netns {h.netns}  {h.ifname} {h.address}/{h.prefix_len}  "
                      f"ROS_STATIC_PEERS={topo.static_peers(h.name)}")
            if topo.switch:
                print(f"bridge: netns {topo.switch}")
            print(f"remove with: python -m hogan_lab.running.netns down --prefix {topo.prefix} --hosts {args.hosts}")
        elif args.cmd == "down":
            print("removed:", " ".join(remove(plan(args.hosts.split(","), args.prefix))) or "nothing")
        elif args.cmd == "cleanup":
            print("removed:", " ".join(cleanup_stale()) or "nothing")
        else:
            for ns in list_namespaces():
                if ns.startswith(NAME_ROOT):
                    print(ns, " ".join(interfaces(ns)))
    except (NetnsError, ValueError) as exc:
        print(f"netns: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
