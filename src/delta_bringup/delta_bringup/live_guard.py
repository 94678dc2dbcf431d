"""Whether replaying a bag could drive a live robot: hardware nodes and the topics they obey.

ROS-free: the player hands in what its view of the graph shows (node names, the nodes
publishing HardwareState) and the topics it would publish; this module says which of
them a live hardware node would act on, and words the refusal.
"""

from dataclasses import dataclass
from typing import Iterable, Sequence

#: Names of the nodes that drive a robot (simulated or real).
HARDWARE_NODE_NAMES = ('sim_hardware', 'hardware_bridge')
#: A node publishing this type is taken for hardware too, whatever its name.
HARDWARE_STATE_TYPE = 'delta_msgs/msg/HardwareState'
#: Topics, relative to a hardware namespace, that move the robot or feed its controller.
DRIVING_TOPICS = ('hardware/command', 'hardware/state', 'trajectory', 'gains')
#: The graph's namespace: its driving topics are guarded even before a hardware node shows.
DEFAULT_NAMESPACE = '/delta'
#: Nodes whose HardwareState is a replay, not a robot (another `delta bag play`).
REPLAY_NODE_NAMES = ('bag_player',)
#: The node name the rmw gives a publisher whose node it has not discovered yet.
UNKNOWN_NODE_NAME = '_NODE_NAME_UNKNOWN_'


@dataclass(frozen=True)
class LiveNode:
    """A hardware node seen on the graph: its full name, its namespace and how it was told."""

    name: str
    namespace: str
    why: str


def full_name(namespace: str, name: str) -> str:
    """Return '/ns/name' from a namespace ('/' for none) and a node name."""
    return f'{namespace.rstrip("/")}/{name}'


def topic_namespace(topic: str) -> str:
    """Return the namespace a hardware topic lives in ('/delta/hardware/state' -> '/delta')."""
    for suffix in DRIVING_TOPICS:
        if topic.endswith('/' + suffix):
            return topic[:-len(suffix) - 1] or '/'
    return topic.rsplit('/', 1)[0] or '/'


def hardware_nodes(nodes: Iterable[tuple[str, str]],
                   state_publishers: Iterable[tuple[str, str, str]],
                   own_name: str = '') -> list[LiveNode]:
    """Return the live hardware nodes, sorted by name.

    nodes: (name, namespace) of every node on the graph; state_publishers: (topic, node
    name, node namespace) of every publisher of a HardwareState topic. A node is live
    hardware if it has one of HARDWARE_NODE_NAMES, or publishes HardwareState and is not a
    replay (REPLAY_NODE_NAMES) nor own_name (the full name of the asking node). A publisher
    whose node is not discovered yet (UNKNOWN_NODE_NAME) counts only if no named node does,
    as 'a node not yet named'.
    """
    found: dict[str, LiveNode] = {}
    unnamed: dict[str, LiveNode] = {}
    for name, namespace in nodes:
        full = full_name(namespace, name)
        if name in HARDWARE_NODE_NAMES and full != own_name:
            found.setdefault(full, LiveNode(full, namespace or '/', f'a node named {name}'))
    for topic, name, namespace in state_publishers:
        full = full_name(namespace, name)
        if full == own_name or name in REPLAY_NODE_NAMES:
            continue
        if name == UNKNOWN_NODE_NAME:
            unnamed.setdefault(topic, LiveNode('a node not yet named', topic_namespace(topic),
                                               f'it publishes {topic}'))
        elif full not in found:
            found[full] = LiveNode(full, topic_namespace(topic), f'it publishes {topic}')
    return sorted((found or unnamed).values(), key=lambda n: (n.name, n.namespace))


def guarded_topics(live: Sequence[LiveNode]) -> set[str]:
    """Return the driving topics of DEFAULT_NAMESPACE and of every live node's namespace."""
    namespaces = {DEFAULT_NAMESPACE} | {n.namespace for n in live}
    return {f'{ns.rstrip("/")}/{t}' for ns in namespaces for t in DRIVING_TOPICS}


def refused_topics(publish: Iterable[str], live: Sequence[LiveNode]) -> list[str]:
    """Return the topics (as they would be published) a live hardware node would act on.

    Empty when no hardware node is live: then nothing is refused.
    """
    if not live:
        return []
    guarded = guarded_topics(live)
    return sorted({t for t in publish if t in guarded})


def refusal_text(live: Sequence[LiveNode], topics: Sequence[str], domain_id: int) -> str:
    """Say why the player will not publish, naming the live nodes and the topics."""
    nodes = '; '.join(f'{n.name} ({n.why})' for n in live)
    return (f'refusing to play: a hardware node is live on ROS domain {domain_id}: {nodes}. '
            f'Publishing {", ".join(topics)} could drive the robot. Nothing was published. '
            'Play into another namespace (--remap-prefix /replay, or --ros-args -r '
            'OLD:=NEW), on another domain (ROS_DOMAIN_ID), without those topics (--topics '
            '...), or pass --allow-live if the robot may move.')


def remap_prefix(topic: str, prefix: str, new_prefix: str) -> str:
    """Move a topic from under prefix to under new_prefix ('/delta/x' -> '/replay/x').

    A topic outside prefix is returned as it is.
    """
    old = prefix.rstrip('/')
    if topic == old or topic.startswith(old + '/'):
        return new_prefix.rstrip('/') + topic[len(old):]
    return topic
