"""QoS profiles in rosbag2's channel metadata ('offered_qos_profiles'), and how to match them."""

from dataclasses import dataclass
from typing import Sequence


@dataclass(frozen=True)
class QosOffer:
    """One publisher's offered QoS, as rmw enum integers and nanoseconds (rosbag2 format 8)."""

    history: int = 3            # RMW_QOS_POLICY_HISTORY_UNKNOWN: what discovery reports
    depth: int = 0
    reliability: int = 1        # 1 reliable, 2 best effort
    durability: int = 2         # 1 transient local, 2 volatile
    deadline_ns: int = 0
    lifespan_ns: int = 0
    liveliness: int = 1         # automatic
    liveliness_lease_duration_ns: int = 0
    avoid_ros_namespace_conventions: bool = False


RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
_INFINITE_NS = 0x7FFFFFFFFFFFFFFF
_ENUM_NAMES = {
    'history': {'system_default': 0, 'keep_last': 1, 'keep_all': 2, 'unknown': 3},
    'reliability': {'system_default': 0, 'reliable': 1, 'best_effort': 2, 'unknown': 3,
                    'best_available': 4},
    'durability': {'system_default': 0, 'transient_local': 1, 'volatile': 2, 'unknown': 3,
                   'best_available': 4},
    'liveliness': {'system_default': 0, 'automatic': 1, 'manual_by_topic': 3, 'unknown': 4,
                   'best_available': 5},
}


def _duration_yaml(ns: int) -> str:
    sec, nsec = divmod(max(0, ns), 1_000_000_000)
    return f'\n    sec: {sec}\n    nsec: {nsec}'


def qos_profiles_yaml(offers: Sequence[QosOffer]) -> str:
    """Serialise offered QoS profiles as rosbag2's 'offered_qos_profiles' (integer enums)."""
    items = []
    for q in offers:
        items.append(
            f'- history: {q.history}\n  depth: {q.depth}\n  reliability: {q.reliability}\n'
            f'  durability: {q.durability}\n  deadline:{_duration_yaml(q.deadline_ns)}\n'
            f'  lifespan:{_duration_yaml(q.lifespan_ns)}\n  liveliness: {q.liveliness}\n'
            f'  liveliness_lease_duration:{_duration_yaml(q.liveliness_lease_duration_ns)}\n'
            f'  avoid_ros_namespace_conventions: '
            f'{"true" if q.avoid_ros_namespace_conventions else "false"}')
    return '\n'.join(items) if items else ''


def parse_qos_profiles(text: str) -> list[QosOffer]:
    """Parse 'offered_qos_profiles' (integer or string enums); [] when empty or unreadable."""
    if not text.strip():
        return []
    import yaml

    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError:
        return []
    if not isinstance(data, list):
        return []

    def enum(item: dict, key: str, default: int) -> int:
        value = item.get(key, default)
        if isinstance(value, str):
            return _ENUM_NAMES[key].get(value.lower(), default)
        return int(value)

    def dur(item: dict, key: str) -> int:
        value = item.get(key) or {}
        ns = int(value.get('sec', 0)) * 1_000_000_000 + int(value.get('nsec', 0))
        return min(ns, _INFINITE_NS)

    out = []
    for item in data:
        if not isinstance(item, dict):
            continue
        out.append(QosOffer(
            history=enum(item, 'history', 3), depth=int(item.get('depth', 0)),
            reliability=enum(item, 'reliability', RELIABLE),
            durability=enum(item, 'durability', VOLATILE),
            deadline_ns=dur(item, 'deadline'), lifespan_ns=dur(item, 'lifespan'),
            liveliness=enum(item, 'liveliness', 1),
            liveliness_lease_duration_ns=dur(item, 'liveliness_lease_duration'),
            avoid_ros_namespace_conventions=bool(item.get('avoid_ros_namespace_conventions',
                                                          False))))
    return out


def adapt_to_offers(offers: Sequence[QosOffer]) -> tuple[int, int]:
    """Return (reliability, durability) a subscriber needs to match every offer (rosbag2's rule).

    Reliable only when every publisher is reliable, transient local only when every one is.
    """
    if not offers:
        return RELIABLE, VOLATILE
    reliability = RELIABLE if all(o.reliability == RELIABLE for o in offers) else BEST_EFFORT
    durability = (TRANSIENT_LOCAL if all(o.durability == TRANSIENT_LOCAL for o in offers)
                  else VOLATILE)
    return reliability, durability
