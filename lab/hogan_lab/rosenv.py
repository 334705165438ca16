"""The environment of every ROS process the project starts: loopback only, a domain of its own."""
from __future__ import annotations

import fcntl
import os
import random
from dataclasses import dataclass, field
from pathlib import Path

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


def lease_domain(rng: random.Random | None = None) -> DomainLease:
    """Take a domain id that no other experiment or test on this machine holds right now."""
    LOCK_DIR.mkdir(parents=True, exist_ok=True)
    ids = list(DOMAIN_RANGE)
    (rng or random.Random()).shuffle(ids)
    for did in ids:
        fh = open(LOCK_DIR / f"{did}.lock", "a+")
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            fh.close()
            continue
        return DomainLease(did, fh)
    raise RuntimeError(f"no free ROS_DOMAIN_ID in {DOMAIN_RANGE} (locks in {LOCK_DIR})")


def ensure_local_discovery() -> None:
    """Keep this process's own ROS participants on loopback unless the user chose otherwise."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def ros_env(domain_id: int, base: dict[str, str] | None = None) -> dict[str, str]:
    """An environment for a child ROS process: loopback discovery, the given domain."""
    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    # The user may widen discovery on purpose (multi-host runs); never by default.
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env["PYTHONUNBUFFERED"] = "1"
    return env
