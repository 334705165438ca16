"""The Fast DDS transport profiles of the rig and the environment that selects them (pure).

Every ROS process of the project runs with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (the
project's rule 1; `check_range` refuses anything else) and a profile of this module, selected
with FASTRTPS_DEFAULT_PROFILES_FILE (the name Fast DDS 2.14, the one of the ROS 2 Jazzy wheels,
reads; FASTDDS_DEFAULT_PROFILES_FILE is set too, the name of Fast DDS 3).

Default: `fastdds_loopback.xml`, shipped next to this module: shared memory and UDPv4
restricted to 127.0.0.1 (interface allowlist), no built-in transports, discovery by unicast to
127.0.0.1, no multicast. What LOCALHOST adds (rmw_fastrtps 8.4, Jazzy,
rmw_fastrtps_shared_cpp/src/participant.cpp, create_participant(), case
RMW_AUTOMATIC_DISCOVERY_RANGE_LOCALHOST): rmw *appends* its own shared-memory transport and a
UDPv4 transport without an allowlist to the profile's transports. Measured (docs/security.md):
the RTPS listening ports (7400 + 250 d + 10/11 + 2 p) stay on 127.0.0.1 (the profile's
transport binds them first), but the appended transport opens *send* sockets on 0.0.0.0 and on
each interface address (ephemeral ports). Fast DDS never reads a send socket: a datagram sent
to one stays in its kernel queue. `rtps_listening` tells the two apart (rig_bus.netcheck).

Multi-host mode (opened by a person): `HOGAN_DDS_INTERFACES` names this machine's interface
addresses to open (IPv4, comma-separated); `write_profile()` makes a profile whose UDPv4
allowlist and listening locators are 127.0.0.1 plus exactly those addresses. Discovery is
unicast only (LOCALHOST has no multicast): to the peers named in ROS_STATIC_PEERS (IPv4,
';'-separated; rmw adds them as initial peers), and from any host that names this one as its
peer. See docs/multihost.md and docs/security.md.

CLI: ``python -m rig_bus.dds profile --interfaces 192.168.1.10 [--no-shm] -o FILE`` writes a
multi-host profile; ``python -m rig_bus.dds env [--interfaces ...] [--peers ...] [--out-dir DIR]``
prints the shell ``export`` lines of either mode.
"""
from __future__ import annotations

import argparse
import ipaddress
import os
import sys
from pathlib import Path
from typing import Mapping, MutableMapping, Sequence
from xml.sax.saxutils import quoteattr

LOOPBACK_PROFILE = Path(__file__).resolve().with_name("fastdds_loopback.xml")
PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")
INTERFACES_VAR = "HOGAN_DDS_INTERFACES"  # multi-host mode: the interface addresses opened
RANGE_VAR = "ROS_AUTOMATIC_DISCOVERY_RANGE"
PEERS_VAR = "ROS_STATIC_PEERS"
# Deprecated in Jazzy but honoured: =1 forces LOCALHOST (and so rmw's unrestricted UDP transport).
LOCALHOST_ONLY_VAR = "ROS_LOCALHOST_ONLY"
# The only discovery range the project runs with, in both modes (rule 1; see the module docstring).
REQUIRED_RANGE = "LOCALHOST"
LOOPBACK = "127.0.0.1"
# RTPS well-known ports (RTPS 2.2 9.6.1.1, Fast DDS's defaults): PB + DG d (+ PG p) + offset.
PORT_BASE, DOMAIN_GAIN, PARTICIPANT_GAIN = 7400, 250, 2
OFFSET_META_MULTICAST, OFFSET_USER_MULTICAST, OFFSET_META_UNICAST, OFFSET_USER_UNICAST = 0, 1, 10, 11
# Participant ids whose unicast ports count as RTPS listening ports (Fast DDS gives a process
# the lowest free id; 120 ids = 240 ports, the domain's whole 250-port block).
MAX_PARTICIPANT_ID = 120
# Fast DDS 2.14 binds the readers that ask for unique network flows to a port of PB - 400 ..
# PB - 1 (RTPSParticipantImpl.cpp, get_unique_flows_parameters): one such socket per process
# here (7000 + n), read like the others.
UNIQUE_FLOW_PORTS = range(PORT_BASE - 400, PORT_BASE)
# Participants found per host by unicast discovery: the ports of participant ids 0..31 are
# tried (rmw_fastrtps uses 32 for LOCALHOST; Fast DDS's default of 4 is too few for a graph
# of 5 processes plus tools).
MAX_INITIAL_PEERS_RANGE = 32
# Loopback profile: every DataWriter's periodic heartbeat, ns (Fast DDS's default: 3 s). A node's final flush
# (wait_for_all_acked) waits for a reader's acknowledgement, which the reader sends when a heartbeat asks for
# it: with 3 s, the rig's end of run and each node's SIGINT took about 3 s more (measured: rig start -> done
# for 0.5 s simulated 3.0 s -> 0.6 s, trajectory_virtual's SIGINT -> exit 2.9 s -> 0.3 s; benchmarks/
# bench_mainjob.py). 10 heartbeats a second per reliable writer are nothing on loopback. Multi-host
# profiles keep Fast DDS's default (their traffic is measured in docs/multihost.md).
LOOPBACK_HEARTBEAT_NS = 100_000_000
# Loopback profile: a participant's periodic discovery announcement, ns (Fast DDS's default: 3 s). A process
# learns of a participant created after its own initial announcements only at the next periodic one: an
# orchestrator run's processes, started together, met up to 3 s late (graph connected in 3.8-4.6 s for
# one process per node; with 0.5 s: 1.9-2.5 s, measured at load 2-3; benchmarks/bench_mainjob.py). A few
# hundred bytes per announcement on loopback.
LOOPBACK_ANNOUNCEMENT_NS = 500_000_000


def check_range(value: str | None) -> str:
    """`value` if it is LOCALHOST (the project's rule 1); ValueError naming the rule otherwise.

    None/empty counts as not set (rclpy's default is then SUBNET): refused as well.
    """
    if value != REQUIRED_RANGE:
        raise ValueError(f"{RANGE_VAR}={value or '(unset)'}: every ROS process of the project runs with "
                         f"{RANGE_VAR}={REQUIRED_RANGE} (rule 1; docs/security.md says why not SYSTEM_DEFAULT "
                         "or SUBNET). Use scripts/env.sh or ros_env of hogan_lab's rosenv")
    return value


def rtps_ports(domain_id: int) -> dict[int, str]:
    """The RTPS well-known UDP ports of domain `domain_id` -> what each is (unicast for ids 0..119).

    base = 7400 + 250 d: 'metatraffic multicast' base + 0, 'user multicast' base + 1,
    'metatraffic unicast p<id>' base + 10 + 2 id, 'user unicast p<id>' base + 11 + 2 id; and
    'unique-flow reader' for 7000..7399 (any domain).
    """
    if not 0 <= domain_id <= 232:
        raise ValueError(f"ROS_DOMAIN_ID {domain_id}: not in 0..232 (UDP ports overflow above)")
    base = PORT_BASE + DOMAIN_GAIN * domain_id
    out = {p: "unique-flow reader" for p in UNIQUE_FLOW_PORTS}
    out |= {base + OFFSET_META_MULTICAST: "metatraffic multicast", base + OFFSET_USER_MULTICAST: "user multicast"}
    for pid in range(MAX_PARTICIPANT_ID):
        out[base + OFFSET_META_UNICAST + PARTICIPANT_GAIN * pid] = f"metatraffic unicast p{pid}"
        out[base + OFFSET_USER_UNICAST + PARTICIPANT_GAIN * pid] = f"user unicast p{pid}"
    return out


def parse_interfaces(text: str | Sequence[str] | None) -> tuple[str, ...]:
    """IPv4 interface addresses from 'a,b' or a sequence; () for None/empty. ValueError naming a bad one.

    Loopback and wildcard/multicast addresses are refused: loopback is always open, and
    0.0.0.0 or a group would open every interface, which this mode exists to avoid.
    """
    if text is None:
        return ()
    items = [s.strip() for s in (text.split(",") if isinstance(text, str) else text)]
    out: list[str] = []
    for s in items:
        if not s:
            continue
        try:
            a = ipaddress.IPv4Address(s)
        except ValueError:
            raise ValueError(f"{INTERFACES_VAR}: {s!r} is not an IPv4 interface address "
                             "(give this machine's address on the link, e.g. 192.168.1.10)") from None
        if a.is_loopback or a.is_unspecified or a.is_multicast or a == ipaddress.IPv4Address("255.255.255.255"):
            raise ValueError(f"{INTERFACES_VAR}: {s} is loopback, unspecified, broadcast or multicast; "
                             "name the interface address of the link to the other machines")
        if str(a) not in out:
            out.append(str(a))
    return tuple(out)


def parse_peers(text: str | Sequence[str] | None) -> tuple[str, ...]:
    """IPv4 peer addresses from 'a;b' (ROS_STATIC_PEERS' separator) or a sequence. ValueError naming a bad one."""
    if text is None:
        return ()
    items = [x.strip() for x in (text.split(";") if isinstance(text, str) else text)]
    out: list[str] = []
    for x in items:
        if not x:
            continue
        try:
            a = ipaddress.IPv4Address(x)
        except ValueError:
            raise ValueError(f"{PEERS_VAR}: {x!r} is not an IPv4 address (multi-host mode takes peers by "
                             "address, so that the profile names exactly whom it talks to)") from None
        if a.is_unspecified or a.is_multicast:
            raise ValueError(f"{PEERS_VAR}: {x} is not a host address")
        if str(a) not in out:
            out.append(str(a))
    return tuple(out)


def _locator(address: str) -> str:
    return f"<locator><udpv4><address>{address}</address></udpv4></locator>"


def profile_xml(interfaces: Sequence[str] = (), shm: bool = True, peers: Sequence[str] = ()) -> str:
    """The Fast DDS XML profile: UDPv4 on 127.0.0.1 (+ `interfaces`), shared memory if `shm`.

    Always: discovery by unicast, listening (metatraffic) on the allowlisted addresses only, no
    multicast locator (LOCALHOST has none either). No interfaces: announcing to 127.0.0.1 only
    (the shipped loopback profile is exactly profile_xml()). Interfaces: announcing to 127.0.0.1
    and `peers`; hosts that name this one as their peer are found too.
    """
    addrs = (LOOPBACK, *parse_interfaces(list(interfaces)))
    peer_addrs = parse_peers(list(peers))
    if peer_addrs and len(addrs) == 1:
        raise ValueError("peers need multi-host mode: name this machine's interface addresses too")
    allow = "\n".join(f"          <interface name={quoteattr(a)}/>" for a in addrs)
    transports = ["hogan_shm", "hogan_udpv4"] if shm else ["hogan_udpv4"]
    shm_desc = ("    <transport_descriptor>\n      <transport_id>hogan_shm</transport_id>\n"
                "      <type>SHM</type>\n    </transport_descriptor>\n") if shm else ""
    listen = addrs  # explicit: Fast DDS's default lists would name every interface and the group
    builtin = (
        "      <builtin>\n"
        "        <metatrafficUnicastLocatorList>\n"
        + "".join(f"          {_locator(a)}\n" for a in listen)
        + "        </metatrafficUnicastLocatorList>\n"
        "        <initialPeersList>\n"
        + "".join(f"          {_locator(a)}\n" for a in (LOOPBACK, *peer_addrs))
        + "        </initialPeersList>\n"
        + ("        <discovery_config><leaseAnnouncement><sec>0</sec>"
           f"<nanosec>{LOOPBACK_ANNOUNCEMENT_NS}</nanosec></leaseAnnouncement></discovery_config>\n"
           if len(addrs) == 1 else "")
        + "      </builtin>\n")
    name = "hogan_loopback" if len(addrs) == 1 else "hogan_multihost"
    what = ("loopback only: UDPv4 on 127.0.0.1 and shared memory, discovery by unicast to 127.0.0.1"
            if len(addrs) == 1 else
            f"multi-host: UDPv4 on {', '.join(addrs)} only{' and shared memory' if shm else ''}, discovery "
            + (f"by unicast to {', '.join(peer_addrs)} and from the hosts that name this one" if peer_addrs
               else "by unicast from the hosts that name this one as their peer"))
    users = "\n".join(f"        <transport_id>{t}</transport_id>" for t in transports)
    writer = ("  <data_writer profile_name=\"hogan_writer\" is_default_profile=\"true\">\n"
              "    <times>\n"
              f"      <heartbeatPeriod><sec>0</sec><nanosec>{LOOPBACK_HEARTBEAT_NS}</nanosec></heartbeatPeriod>\n"
              "    </times>\n"
              "  </data_writer>\n") if len(addrs) == 1 else ""
    return (
        '<?xml version="1.0" encoding="UTF-8" ?>\n'
        f"<!-- The rig's Fast DDS profile, {what}. Generated by rig_bus.dds.profile_xml; -->\n"
        "<!-- select it with FASTRTPS_DEFAULT_PROFILES_FILE and ROS_AUTOMATIC_DISCOVERY_RANGE="
        f"{REQUIRED_RANGE}. -->\n"
        '<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">\n'
        "  <transport_descriptors>\n"
        "    <transport_descriptor>\n"
        "      <transport_id>hogan_udpv4</transport_id>\n"
        "      <type>UDPv4</type>\n"
        f"      <maxInitialPeersRange>{MAX_INITIAL_PEERS_RANGE}</maxInitialPeersRange>\n"
        "      <interfaces>\n"
        "        <allowlist>\n"
        f"{allow}\n"
        "        </allowlist>\n"
        "      </interfaces>\n"
        "    </transport_descriptor>\n"
        f"{shm_desc}"
        "  </transport_descriptors>\n"
        f'  <participant profile_name="{name}" is_default_profile="true">\n'
        "    <rtps>\n"
        "      <useBuiltinTransports>false</useBuiltinTransports>\n"
        "      <userTransports>\n"
        f"{users}\n"
        "      </userTransports>\n"
        f"{builtin}"
        "    </rtps>\n"
        "  </participant>\n"
        f"{writer}"
        "</profiles>\n"
    )


def write_profile(path: str | Path, interfaces: Sequence[str] = (), shm: bool = True,
                  peers: Sequence[str] = ()) -> Path:
    """profile_xml(...) written to `path` (folders made); returns the path."""
    p = Path(path)
    text = profile_xml(interfaces, shm, peers)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(text)
    return p


def default_env() -> dict[str, str]:
    """The variables of the closed default (apply with apply_env)."""
    return {**{v: str(LOOPBACK_PROFILE) for v in PROFILE_VARS}, RANGE_VAR: REQUIRED_RANGE}


def multihost_env(interfaces: Sequence[str], profile: str | Path, peers: Sequence[str] = ()) -> dict[str, str]:
    """The variables of multi-host mode: `profile` written for the same interfaces and peers (write_profile).

    The range is LOCALHOST as everywhere; the peers are in the profile and in ROS_STATIC_PEERS
    (rmw adds them as initial peers under LOCALHOST). No peers: this host only answers the
    hosts that name it as their peer.
    """
    addrs = parse_interfaces(list(interfaces))
    if not addrs:
        raise ValueError(f"multi-host mode needs at least one interface address ({INTERFACES_VAR})")
    peer_addrs = parse_peers(list(peers))
    env = {**{v: str(profile) for v in PROFILE_VARS}, INTERFACES_VAR: ",".join(addrs),
           RANGE_VAR: REQUIRED_RANGE}
    if peer_addrs:
        env[PEERS_VAR] = ";".join(peer_addrs)
    return env


def apply_env(env: MutableMapping[str, str], dds: Mapping[str, str]) -> MutableMapping[str, str]:
    """Put `dds` (default_env or multihost_env) into `env`, dropping what belongs to the other mode.

    ValueError if `dds` names a range other than LOCALHOST (check_range).
    """
    check_range(dds.get(RANGE_VAR))
    env.pop(LOCALHOST_ONLY_VAR, None)
    if INTERFACES_VAR not in dds:
        env.pop(INTERFACES_VAR, None)
        env.pop(PEERS_VAR, None)  # the default announces to 127.0.0.1 only: no peer may be added
    else:
        env.pop(PEERS_VAR, None)  # multi-host mode: exactly the peers of `dds` (none if it names none)
    env.update(dds)
    return env


def current_interfaces(env: Mapping[str, str] | None = None) -> tuple[str, ...]:
    """The addresses multi-host mode opened in `env` (os.environ by default); () outside that mode."""
    return parse_interfaces((os.environ if env is None else env).get(INTERFACES_VAR) or None)


def _shell_exports(env: Mapping[str, str], unset: Sequence[str]) -> str:
    lines = [f"unset {v}" for v in unset]
    lines += [f"export {k}='{v}'" for k, v in env.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rig_bus.dds", description="The rig's Fast DDS profiles.")
    sub = ap.add_subparsers(dest="cmd", required=True)
    pr = sub.add_parser("profile", help="write a profile (loopback only, or multi-host for --interfaces)")
    pr.add_argument("--interfaces", default="", help="this machine's interface addresses to open, comma-separated")
    pr.add_argument("--no-shm", action="store_true", help="no shared-memory transport (UDP only)")
    pr.add_argument("-o", "--output", required=True, help="file to write")
    en = sub.add_parser("env", help="print the export lines of the default or of multi-host mode")
    en.add_argument("--interfaces", default="", help="multi-host mode: interface addresses to open")
    en.add_argument("--peers", default="", help="multi-host mode: ROS_STATIC_PEERS (other machines, ';'-separated)")
    en.add_argument("--out-dir", default=None, help="multi-host mode: folder for the generated profile")
    a = ap.parse_args(argv)
    try:
        addrs = parse_interfaces(a.interfaces or None)
        if a.cmd == "profile":
            print(write_profile(a.output, addrs, shm=not a.no_shm))
        elif not addrs:
            print(_shell_exports(default_env(), (INTERFACES_VAR, PEERS_VAR, LOCALHOST_ONLY_VAR)))
        else:
            if not a.out_dir:
                raise ValueError("--out-dir is needed for a multi-host profile")
            peers = parse_peers(a.peers or None)
            name = "_".join(addrs) + ("_peers_" + "_".join(peers) if peers else "")
            prof = write_profile(Path(a.out_dir) / f"fastdds_multihost_{name}.xml", addrs, peers=peers)
            print(_shell_exports(multihost_env(addrs, prof, peers),
                                 (LOCALHOST_ONLY_VAR,) if peers else (PEERS_VAR, LOCALHOST_ONLY_VAR)))
    except (ValueError, OSError) as exc:
        print(f"rig_bus.dds: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
