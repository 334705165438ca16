"""The environment of every ROS process the project starts: loopback only, a domain of its own.

Every process: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (the project's rule 1, in both modes)
plus the loopback-only Fast DDS profile of `rig_bus.dds` (UDPv4 on 127.0.0.1 and shared
memory): the RTPS listening ports stay on 127.0.0.1; the send sockets of the UDP transport
that rmw_fastrtps appends under LOCALHOST do not (rig_bus.dds, docs/security.md).
Multi-host mode is kept only when the environment holds a complete one (HOGAN_DDS_INTERFACES
and its profile file), i.e. a person opened it: `multihost_dds_env`, scripts/env.sh.
"""
from __future__ import annotations

import argparse

import fcntl
import os
import random
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, MutableMapping, Sequence

from rig_bus import dds

LOCK_DIR = Path(os.environ.get("HOGAN_DOMAIN_LOCK_DIR", "/tmp/hogan-ros-domains"))
# Fast DDS maps a domain to UDP ports 7400 + 250 * id; ids above 232 overflow the port range.
DOMAIN_RANGE = range(1, 233)


@dataclass
class DomainLease:
    """A ROS_DOMAIN_ID held for this process by an exclusive file lock (released on close)."""

    domain_id: int
    _fh: object = field(repr=False, default=None)

    def release(self) -> None:
        if self._fh is not None:
            try:
                fcntl.flock(self._fh, fcntl.LOCK_UN)
            finally:
                self._fh.close()
                self._fh = None

    def __enter__(self) -> "DomainLease":
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


DOMAIN_IDS = range(0, 233)  # what a person may name (--domain-id): every id Fast DDS maps to valid ports


class DomainBusy(RuntimeError):
    """The domain asked for is held by another process on this machine (message says which)."""


def _try_lock(did: int) -> DomainLease | None:
    """The lease of `did` if no other process holds it (the holder's pid written into the lock file)."""
    LOCK_DIR.mkdir(parents=True, exist_ok=True)
    fh = open(LOCK_DIR / f"{did}.lock", "a+")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.close()
        return None
    fh.seek(0)
    fh.truncate()
    fh.write(f"{os.getpid()}\n")
    fh.flush()
    return DomainLease(did, fh)


def lease_domain(rng: random.Random | None = None) -> DomainLease:
    """Take a domain id that no other experiment or test on this machine holds right now."""
    ids = list(DOMAIN_RANGE)
    (rng or random.Random()).shuffle(ids)
    for did in ids:
        lease = _try_lock(did)
        if lease is not None:
            return lease
    raise RuntimeError(f"no free ROS_DOMAIN_ID in {DOMAIN_RANGE} (locks in {LOCK_DIR})")


def claim_domain(domain_id: int) -> DomainLease:
    """Hold the domain a person named (--domain-id), as lease_domain holds one it picks; ValueError
    outside DOMAIN_IDS, DomainBusy if another process of this machine holds it (a run or a test).
    Participants started by hand without a lease are not detected: DDS discovery would need seconds
    to say 'nobody here' with any confidence."""
    if isinstance(domain_id, bool) or not isinstance(domain_id, int) or domain_id not in DOMAIN_IDS:
        raise ValueError(f"ROS domain id must be a whole number in [{DOMAIN_IDS[0]}, {DOMAIN_IDS[-1]}], "
                         f"got {domain_id!r}")
    lease = _try_lock(domain_id)
    if lease is None:
        try:
            pid = (LOCK_DIR / f"{domain_id}.lock").read_text().strip()
        except OSError:
            pid = ""
        who = f"process {pid}" if pid.isdigit() else "another process"
        raise DomainBusy(f"ROS domain {domain_id} is busy: {who} holds {LOCK_DIR / f'{domain_id}.lock'} "
                         "(a run or a test); choose another --domain-id, or none to lease a free one")
    return lease


def domain_id_arg(text: str) -> int:
    """argparse type of --domain-id (bad values: argparse's error, exit 2)."""
    try:
        did = int(text)
    except ValueError:
        did = None
    if did is None or did not in DOMAIN_IDS:
        raise argparse.ArgumentTypeError(f"expected a whole number in [{DOMAIN_IDS[0]}, {DOMAIN_IDS[-1]}], "
                                         f"got {text!r}")
    return did


def _dds_vars(env: Mapping[str, str]) -> dict[str, str]:
    """The DDS variables `env` should run with: its own complete multi-host mode, else the closed default."""
    prof = env.get(dds.PROFILE_VARS[0], "")
    if dds.current_interfaces(env) and prof and Path(prof).is_file():
        peers = dds.parse_peers(env.get(dds.PEERS_VAR) or None)
        return {v: prof for v in dds.PROFILE_VARS} | {dds.RANGE_VAR: dds.REQUIRED_RANGE} \
            | {dds.INTERFACES_VAR: env[dds.INTERFACES_VAR]} | ({dds.PEERS_VAR: ";".join(peers)} if peers else {})
    return dds.default_env()


def multihost_dds_env(interfaces: Sequence[str], profile: Path, peers: Sequence[str] = (),
                      shm: bool = True) -> dict[str, str]:
    """Multi-host mode for `interfaces` (this machine's addresses): writes `profile`, returns its variables.

    peers: unicast discovery to these addresses (ROS_STATIC_PEERS too); (): only answering the
    hosts that name this one. Never multicast (LOCALHOST).
    shm=False: UDP only (namespaces on one machine share /dev/shm).
    """
    dds.write_profile(profile, interfaces, shm=shm, peers=peers)
    return dds.multihost_env(interfaces, profile, peers)


def ensure_local_discovery(env: MutableMapping[str, str] | None = None) -> None:
    """Before rclpy.init in this process: the closed default, unless a person opened multi-host mode."""
    e = os.environ if env is None else env
    dds.apply_env(e, _dds_vars(e))


def ros_env(domain_id: int, base: dict[str, str] | None = None,
            dds_vars: Mapping[str, str] | None = None) -> dict[str, str]:
    """An environment for a child ROS process: the given domain, loopback only (or `dds_vars`).

    dds_vars: the variables of a DDS mode (`multihost_dds_env`); None: the closed default, or
    the multi-host mode `base` holds already (opened by a person, e.g. with scripts/env.sh).
    """
    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    dds.apply_env(env, dict(dds_vars) if dds_vars is not None else _dds_vars(env))
    env["PYTHONUNBUFFERED"] = "1"
    return env
