"""The Fast DDS transport profiles of the rig and the environment that selects them (pure).

Default (closed): `fastdds_loopback.xml`, shipped next to this module. Every participant has
two transports, shared memory and UDPv4 restricted to 127.0.0.1 (interface allowlist), no
built-in transports, unicast discovery to 127.0.0.1 only and no multicast. Nothing is bound
to an address another machine can reach.

It is selected with FASTRTPS_DEFAULT_PROFILES_FILE (the name Fast DDS 2.14, the one of the
ROS 2 Jazzy wheels, reads; FASTDDS_DEFAULT_PROFILES_FILE is set too, the name of Fast DDS 3)
and ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT. Why not LOCALHOST: rmw_fastrtps (Jazzy,
8.4) answers LOCALHOST by *appending* its own shared-memory and UDPv4 transports to the
profile's, and that UDPv4 transport has no allowlist, so it binds sockets on 0.0.0.0 and on
every interface address whatever the profile says. SYSTEM_DEFAULT makes rmw leave the
profile's transports and discovery alone (ROS_STATIC_PEERS is then ignored: peers are the
profile's).

Multi-host mode (opened by a person): `HOGAN_DDS_INTERFACES` names this machine's interface
addresses to open (IPv4, comma-separated); `write_profile()` makes a profile whose UDPv4
allowlist is 127.0.0.1 plus exactly those addresses. Discovery then is either multicast
(ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET: group 239.255.0.1, joined on those interfaces only) or,
when peers are named (ROS_STATIC_PEERS, IPv4), unicast to exactly those peers and no
multicast at all (the peers go into the profile; the range stays SYSTEM_DEFAULT). See
docs/multihost.md and docs/security.md.

CLI: ``python -m rig_bus.dds profile --interfaces 192.168.1.10 [--no-shm] -o FILE`` writes a
multi-host profile; ``python -m rig_bus.dds env [--interfaces ...] [--out-dir DIR]`` prints
the shell ``export`` lines of either mode.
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
DEFAULT_RANGE = "SYSTEM_DEFAULT"  # rmw leaves the profile alone (see the module docstring)
MULTIHOST_RANGE = "SUBNET"  # multicast discovery, on the allowlisted interfaces only
LOOPBACK = "127.0.0.1"
# Participants found per host by unicast discovery: the ports of participant ids 0..31 are
# tried (rmw_fastrtps uses 32 for LOCALHOST; Fast DDS's default of 4 is too few for a graph
# of 5 processes plus tools).
MAX_INITIAL_PEERS_RANGE = 32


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

    No interfaces: discovery by unicast to 127.0.0.1 only, no multicast locators (the shipped
    loopback profile is exactly profile_xml()). Interfaces and `peers`: discovery by unicast
    only, listening on the allowlisted addresses, announcing to 127.0.0.1 and the peers, no
    multicast. Interfaces without peers: the locator lists are left to Fast DDS, which puts them
    on the allowlisted addresses and the multicast group (joined on those interfaces only).
    """
    addrs = (LOOPBACK, *parse_interfaces(list(interfaces)))
    peer_addrs = parse_peers(list(peers))
    if peer_addrs and len(addrs) == 1:
        raise ValueError("peers need multi-host mode: name this machine's interface addresses too")
    allow = "\n".join(f"          <interface name={quoteattr(a)}/>" for a in addrs)
    transports = ["hogan_shm", "hogan_udpv4"] if shm else ["hogan_udpv4"]
    shm_desc = ("    <transport_descriptor>\n      <transport_id>hogan_shm</transport_id>\n"
                "      <type>SHM</type>\n    </transport_descriptor>\n") if shm else ""
    listen = addrs if len(addrs) == 1 or peer_addrs else ()  # () : Fast DDS's defaults, multicast included
    builtin = "" if not listen else (
        "      <builtin>\n"
        "        <metatrafficUnicastLocatorList>\n"
        + "".join(f"          {_locator(a)}\n" for a in listen)
        + "        </metatrafficUnicastLocatorList>\n"
        "        <initialPeersList>\n"
        + "".join(f"          {_locator(a)}\n" for a in (LOOPBACK, *peer_addrs))
        + "        </initialPeersList>\n"
        "      </builtin>\n")
    name = "hogan_loopback" if len(addrs) == 1 else "hogan_multihost"
    what = ("loopback only: UDPv4 on 127.0.0.1 and shared memory, discovery by unicast to 127.0.0.1"
            if len(addrs) == 1 else
            f"multi-host: UDPv4 on {', '.join(addrs)} only{' and shared memory' if shm else ''}, discovery "
            + (f"by unicast to {', '.join(peer_addrs)} only" if peer_addrs else "by multicast on those interfaces"))
    users = "\n".join(f"        <transport_id>{t}</transport_id>" for t in transports)
    return (
        '<?xml version="1.0" encoding="UTF-8" ?>\n'
        f"<!-- The rig's Fast DDS profile, {what}. Generated by rig_bus.dds.profile_xml; -->\n"
        "<!-- select it with FASTRTPS_DEFAULT_PROFILES_FILE and ROS_AUTOMATIC_DISCOVERY_RANGE="
        f"{MULTIHOST_RANGE if len(addrs) > 1 and not peer_addrs else DEFAULT_RANGE}. -->\n"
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
    return {**{v: str(LOOPBACK_PROFILE) for v in PROFILE_VARS}, RANGE_VAR: DEFAULT_RANGE}


def multihost_env(interfaces: Sequence[str], profile: str | Path, peers: Sequence[str] = ()) -> dict[str, str]:
    """The variables of multi-host mode: `profile` written for the same interfaces and peers (write_profile).

    With peers the range is SYSTEM_DEFAULT (the profile's unicast peers, no multicast; rmw would
    add the multicast group for SUBNET + ROS_STATIC_PEERS); ROS_STATIC_PEERS is kept to say whom.
    """
    addrs = parse_interfaces(list(interfaces))
    if not addrs:
        raise ValueError(f"multi-host mode needs at least one interface address ({INTERFACES_VAR})")
    peer_addrs = parse_peers(list(peers))
    env = {**{v: str(profile) for v in PROFILE_VARS}, INTERFACES_VAR: ",".join(addrs),
           RANGE_VAR: DEFAULT_RANGE if peer_addrs else MULTIHOST_RANGE}
    if peer_addrs:
        env[PEERS_VAR] = ";".join(peer_addrs)
    return env


def apply_env(env: MutableMapping[str, str], dds: Mapping[str, str]) -> MutableMapping[str, str]:
    """Put `dds` (default_env or multihost_env) into `env`, dropping what belongs to the other mode."""
    env.pop(LOCALHOST_ONLY_VAR, None)
    if INTERFACES_VAR not in dds:
        env.pop(INTERFACES_VAR, None)
        env.pop(PEERS_VAR, None)  # ignored by rmw under SYSTEM_DEFAULT; dropped so no one thinks it applies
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
