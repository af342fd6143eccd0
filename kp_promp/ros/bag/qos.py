"""QoS profiles as rosbag2 stores them, and its adaptation of them for recording and replay.

A channel's ``offered_qos_profiles`` metadata holds the publishers' offered QoS as yaml-cpp dumps
them (bag metadata version 9: policies as strings, a list of profiles), as
``rosbag2_storage/src/rosbag2_storage/qos.cpp`` encodes them: :func:`qos_profiles_yaml` and
:func:`qos_profiles_from_yaml`. :func:`adapt_request_to_offers` and
:func:`adapt_offer_to_recorded_offers` are rosbag2's choices of the recorder's subscription and the
player's publisher QoS.
"""

from __future__ import annotations

from typing import Any, Sequence

from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy

from kp_promp.ros.bag.yaml_cpp import load_yaml, yaml_cpp_dump

__all__ = ["DEFAULT_QOS_DEPTH", "adapt_offer_to_recorded_offers", "adapt_request_to_offers", "qos_from_dict",
           "qos_profiles_from_yaml", "qos_profiles_yaml", "qos_to_dict"]

DEFAULT_QOS_DEPTH = 10  # rmw_qos_profile_default.depth, what rosbag2 gives replayed and default offers

_POLICIES = (("history", HistoryPolicy), ("reliability", ReliabilityPolicy), ("durability", DurabilityPolicy),
             ("liveliness", LivelinessPolicy))
_DURATIONS = ("deadline", "lifespan", "liveliness_lease_duration")


def _rmw_time(duration: Duration) -> dict[str, int]:
    seconds, nanoseconds = divmod(duration.nanoseconds, 10**9)
    return {"sec": seconds, "nsec": nanoseconds}


def qos_to_dict(profile: QoSProfile) -> dict[str, Any]:
    """A QoS profile as rosbag2's ``convert<Rosbag2QoS>::encode`` (version 9) lays it out."""
    return {
        "history": profile.history.name.lower(),
        "depth": profile.depth,
        "reliability": profile.reliability.name.lower(),
        "durability": profile.durability.name.lower(),
        "deadline": _rmw_time(profile.deadline),
        "lifespan": _rmw_time(profile.lifespan),
        "liveliness": profile.liveliness.name.lower(),
        "liveliness_lease_duration": _rmw_time(profile.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(profile.avoid_ros_namespace_conventions),
    }


def _policy(enum: type, value: Any) -> Any:
    """A policy from a version-9 string ("reliable") or an older integer (rmw enum value)."""
    return enum(value) if isinstance(value, int) else enum[str(value).upper()]


def qos_from_dict(entry: dict[str, Any]) -> QoSProfile:
    """The inverse of :func:`qos_to_dict`; also reads the integer policies of bags older than Jazzy."""
    policies = {name: _policy(enum, entry[name]) for name, enum in _POLICIES}
    durations = {name: Duration(seconds=entry[name]["sec"], nanoseconds=entry[name]["nsec"])
                 for name in _DURATIONS}
    return QoSProfile(depth=int(entry.get("depth", 0)), **policies, **durations,
                      avoid_ros_namespace_conventions=bool(entry.get("avoid_ros_namespace_conventions", False)))


def qos_profiles_yaml(profiles: Sequence[QoSProfile]) -> str:
    """The ``offered_qos_profiles`` text: ``YAML::Dump`` of the list, byte for byte as rosbag2 writes it."""
    return yaml_cpp_dump([qos_to_dict(profile) for profile in profiles])


def qos_profiles_from_yaml(text: str) -> list[QoSProfile]:
    """Parse ``offered_qos_profiles`` metadata (empty text: no profiles).

    Raises
    ------
    ValueError
        If the text is not YAML, not a list, or an entry is not a QoS profile as rosbag2 writes it.
    """
    entries = load_yaml(text, "offered_qos_profiles") if text.strip() else []
    if not isinstance(entries, list):
        raise ValueError(f"offered_qos_profiles is not a YAML list: {text[:80]!r}")
    profiles = []
    for index, entry in enumerate(entries):
        try:
            profiles.append(qos_from_dict(entry))
        except (KeyError, TypeError, ValueError, AttributeError) as error:
            raise ValueError(f"offered_qos_profiles[{index}] is not a QoS profile ({type(error).__name__}: "
                             f"{error}): {str(entry)[:80]!r}") from None
    return profiles


def adapt_request_to_offers(offers: Sequence[QoSProfile], depth: int) -> QoSProfile:
    """The subscription QoS that matches every offer (rosbag2's ``Rosbag2QoS::adapt_request_to_offers``).

    Reliable only if every publisher is reliable, transient local only if every publisher is (so
    latched messages are received); deadline and liveliness stay unspecified, which matches any
    offer. ``depth`` is the subscription's history: keep last ``depth``, or keep all for 0.
    """
    best_effort = any(o.reliability != ReliabilityPolicy.RELIABLE for o in offers)
    latched = bool(offers) and all(o.durability == DurabilityPolicy.TRANSIENT_LOCAL for o in offers)
    history = HistoryPolicy.KEEP_ALL if depth == 0 else HistoryPolicy.KEEP_LAST
    return QoSProfile(history=history, depth=depth,
                      reliability=ReliabilityPolicy.BEST_EFFORT if best_effort else ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def _compatibility(profile: QoSProfile) -> tuple:
    return (profile.reliability, profile.durability, profile.deadline.nanoseconds, profile.liveliness,
            profile.liveliness_lease_duration.nanoseconds)


def adapt_offer_to_recorded_offers(recorded: Sequence[QoSProfile]) -> QoSProfile:
    """The publisher QoS for replay (rosbag2's ``Rosbag2QoS::adapt_offer_to_recorded_offers``).

    The recorded offer when every recorded publisher offered the same compatibility policies
    (history set to keep last 10: discovery does not report history), else the default offer.
    """
    if not recorded or len({_compatibility(p) for p in recorded}) != 1:
        return QoSProfile(depth=DEFAULT_QOS_DEPTH)
    first = recorded[0]
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DEFAULT_QOS_DEPTH, reliability=first.reliability,
                      durability=first.durability, deadline=first.deadline, lifespan=first.lifespan,
                      liveliness=first.liveliness, liveliness_lease_duration=first.liveliness_lease_duration,
                      avoid_ros_namespace_conventions=first.avoid_ros_namespace_conventions)
