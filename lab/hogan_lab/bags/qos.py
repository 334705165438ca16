"""QoS as rosbag2 stores it (offered_qos_profiles) and the subscription QoS that matches every offer."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import yaml

from rig_bus.stamp import split_ns

DEFAULT_QOS_DEPTH = 1000  # messages: subscription depth for best-effort topics (reliable ones are KEEP_ALL)
# rmw's "infinite" duration, which rosbag2 writes as sec/nsec of INT64_MAX ns.
INFINITE_NS = 2**63 - 1


@dataclass(frozen=True)
class OfferedQos:
    """One publisher's offered QoS, in rmw terms (strings as rmw_qos_*_policy_to_str, times in ns)."""

    history: str = "unknown"  # keep_last | keep_all | system_default | unknown
    depth: int = 0  # messages (0 when the middleware does not report it)
    reliability: str = "reliable"  # reliable | best_effort | system_default | best_available | unknown
    durability: str = "volatile"  # volatile | transient_local | system_default | best_available | unknown
    deadline_ns: int = INFINITE_NS  # ns
    lifespan_ns: int = INFINITE_NS  # ns
    liveliness: str = "automatic"  # automatic | manual_by_topic | system_default | best_available | unknown
    liveliness_lease_duration_ns: int = INFINITE_NS  # ns
    avoid_ros_namespace_conventions: bool = False

    def to_rosbag2(self) -> dict[str, Any]:
        """The v9 YAML mapping rosbag2_storage writes for one QoS profile."""

        def t(ns: int) -> dict[str, int]:
            sec, nsec = split_ns(ns)
            return {"sec": sec, "nsec": nsec}

        return {
            "history": self.history,
            "depth": self.depth,
            "reliability": self.reliability,
            "durability": self.durability,
            "deadline": t(self.deadline_ns),
            "lifespan": t(self.lifespan_ns),
            "liveliness": self.liveliness,
            "liveliness_lease_duration": t(self.liveliness_lease_duration_ns),
            "avoid_ros_namespace_conventions": self.avoid_ros_namespace_conventions,
        }


def qos_yaml(profiles: Sequence[OfferedQos]) -> str:
    """The string rosbag2 puts in the MCAP channel metadata 'offered_qos_profiles'."""
    if not profiles:
        return ""
    return yaml.safe_dump([p.to_rosbag2() for p in profiles], sort_keys=False, default_flow_style=False)


def request_for_offers(offers: Sequence[OfferedQos]) -> tuple[bool, bool]:
    """(reliable, transient_local) for a subscription that matches every offer (rosbag2's rule)."""
    if not offers:
        return True, False
    return (
        all(o.reliability == "reliable" for o in offers),
        all(o.durability == "transient_local" for o in offers),
    )


def offered_from_rclpy(profile: Any) -> OfferedQos:
    """An rclpy QoSProfile (from get_publishers_info_by_topic) -> OfferedQos."""

    def ns(d: Any) -> int:
        return int(d.nanoseconds)

    return OfferedQos(
        history=profile.history.name.lower(),
        depth=int(profile.depth),
        reliability=profile.reliability.name.lower(),
        durability=profile.durability.name.lower(),
        deadline_ns=ns(profile.deadline),
        lifespan_ns=ns(profile.lifespan),
        liveliness=profile.liveliness.name.lower(),
        liveliness_lease_duration_ns=ns(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )

