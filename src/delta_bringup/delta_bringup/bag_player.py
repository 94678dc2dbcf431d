"""bag_player: republish an MCAP bag's messages, as `ros2 bag play` would.

The recorded CDR bytes are published as they are (rclpy's `Publisher.publish(bytes)`
publishes serialised data), with the original timing, scaled by --rate, or as fast as
possible (--fast), once or in a --loop. Publishers offer the recorded QoS (reliability
and durability of the recorded publishers), or reliable on every topic (--reliable). A
topic whose type is not installed here is skipped with a warning naming topic and type,
or is an error if it was asked for by --topics. A file cut short (a killed recorder)
plays what can be recovered and exits 3.

A bag never drives a live robot by accident: while a hardware node (sim_hardware,
hardware_bridge, or any other node publishing HardwareState) is on the domain, the
player refuses to publish hardware/command, hardware/state, trajectory or gains of
/delta or of that node's namespace (delta_bringup.live_guard), before it creates a
single publisher, and exits EXIT_LIVE_GRAPH naming the node and the topics. It looks for
DISCOVERY_WAIT_S before it starts (discovery takes a moment) and every
GRAPH_CHECK_PERIOD_S while it plays, and stops if one appears. Remapped elsewhere
(--remap-prefix, --ros-args -r), on another ROS_DOMAIN_ID, or with --allow-live, it plays.
"""

import argparse
from pathlib import Path
import sys
import time
from typing import Any, Optional, Sequence

from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.utilities import remove_ros_args

from delta_bringup import bagfile, live_guard
from delta_bringup.bagfile import BagError, BagReader, TypeNotInstalledError, UnknownTopicError
from delta_runtime import topics as graph
from delta_runtime.node_main import run_node
from delta_runtime.shutdown import StopFlag, StopSignals

#: Longest single sleep while waiting for a message's time, s (keeps SIGINT responsive).
MAX_SLEEP_S = 0.05
#: Default time to look for hardware nodes before playing, s (DDS discovery on one host
#: takes some 0.1-0.5 s; a node found earlier ends the wait at once).
DISCOVERY_WAIT_S = 1.5
#: While playing, the graph is looked at again this often, s.
GRAPH_CHECK_PERIOD_S = 0.25
#: Exit code when the player refused to publish onto a live robot's topics.
EXIT_LIVE_GRAPH = 4


def publisher_qos(qos_yaml: str, depth: int, reliable: bool = False) -> QoSProfile:
    """Return the QoS to offer for a topic from its recorded 'offered_qos_profiles'.

    reliable: offer reliable whatever was recorded (best-effort subscribers still match;
    reliable ones, such as a recorder adapting to this offer, then lose nothing).
    """
    offers = bagfile.parse_qos_profiles(qos_yaml)
    if offers:
        reliability, durability = bagfile.adapt_to_offers(offers)
    else:
        reliability, durability = bagfile.RELIABLE, bagfile.VOLATILE
    if reliable:
        reliability = bagfile.RELIABLE
    return graph.qos(depth, reliability == bagfile.RELIABLE,
                     durability == bagfile.TRANSIENT_LOCAL)


NAME_GRACE_S = 2.0
"""How long past the discovery wait a refusal waits for the live node's name, s."""

class BagPlayer(Node):
    """Publishers for a bag's topics; `play` sends the messages with their timing."""

    def __init__(self, path: Path, topics: Sequence[str] = (), queue_depth: int = 1000,
                 reliable: bool = False, remap_prefix: str = '') -> None:
        super().__init__('bag_player', namespace=graph.NAMESPACE)
        self.path = Path(path)
        reader = BagReader(self.path)
        self.report = reader.scan()          # channels, schemas, whether the file is cut
        by_topic = {c.topic: c for c in self.report.channels.values()}
        requested = [self.resolve_topic_name(t) for t in topics]
        unknown = [t for t in requested if t not in by_topic]
        if unknown:
            raise UnknownTopicError(
                f'{self.path} has no topic {", ".join(unknown)} (it has: '
                f'{", ".join(sorted(by_topic)) or "none"})')
        self.publishers_by_channel: dict[int, Any] = {}
        self.published: dict[str, int] = {}
        self.skipped: dict[str, str] = {}
        #: channel id -> (message type, topic published (prefix and remaps applied), QoS).
        self.plan: dict[int, tuple[Any, str, QoSProfile]] = {}
        #: Messages sent when a hardware node appeared and stopped the play (None: it did not).
        self.stopped_after: Optional[int] = None
        for topic in (requested or sorted(by_topic)):
            channel = by_topic[topic]
            if not self.report.channel_counts.get(channel.id):
                self.skipped[topic] = 'no messages'
                continue
            schema = self.report.schemas.get(channel.schema_id)
            type_name = schema.name if schema is not None else ''
            if channel.message_encoding != bagfile.MESSAGE_ENCODING:
                why = f"message encoding '{channel.message_encoding}' is not cdr"
            else:
                try:
                    msg_type = bagfile.import_message_type(type_name)
                    why = ''
                except TypeNotInstalledError as exc:
                    why = str(exc)
            if why:
                if requested:
                    raise TypeNotInstalledError(f'cannot play {topic}: {why}')
                self.skipped[topic] = why
                self.get_logger().warning(f'skipping {topic} [{type_name}]: {why}')
                continue
            qos = publisher_qos(channel.metadata.get('offered_qos_profiles', ''), queue_depth,
                                reliable)
            target = (live_guard.remap_prefix(topic, '/' + graph.NAMESPACE, remap_prefix)
                      if remap_prefix else topic)
            self.plan[channel.id] = (msg_type, self.resolve_topic_name(target), qos)
        if not self.plan:
            raise BagError(f'{self.path}: nothing to play (no topic with an installed type)')

    @property
    def publish_topics(self) -> list[str]:
        """The topics the player publishes, as the graph sees them (prefix, remaps)."""
        return sorted(t for _, t, _ in self.plan.values())

    def live_conflicts(self) -> tuple[list[live_guard.LiveNode], list[str]]:
        """Look at the graph once: the live hardware nodes and the topics they would take."""
        nodes = self.get_node_names_and_namespaces()
        publishers = []
        for name, types in self.get_topic_names_and_types():
            if live_guard.HARDWARE_STATE_TYPE in types:
                publishers.extend((name, i.node_name, i.node_namespace)
                                  for i in self.get_publishers_info_by_topic(name))
        live = live_guard.hardware_nodes(nodes, publishers, self.get_fully_qualified_name())
        return live, live_guard.refused_topics(self.publish_topics, live)

    def wait_for_conflicts(self, timeout: float, stop: StopFlag
                           ) -> tuple[list[live_guard.LiveNode], list[str]]:
        """Look for live hardware for up to timeout s (discovery); return at the first seen.

        A publisher seen before its node's name (discovery brings endpoints first) is
        waited on, up to NAME_GRACE_S past the timeout, until the name is known (the
        refusal is certain by then; the wait is for the message to name the node).
        """
        deadline = time.monotonic() + timeout
        extended = False
        while True:
            live, refused = self.live_conflicts()
            named = all(n.name.startswith('/') for n in live)
            if refused and not named and not extended and time.monotonic() >= deadline:
                deadline, extended = time.monotonic() + NAME_GRACE_S, True
            if (refused and named) or time.monotonic() >= deadline or stop.is_set():
                return live, refused
            time.sleep(0.05)

    def refusal(self, live: Sequence[live_guard.LiveNode], refused: Sequence[str]) -> str:
        """Return the refusal, in words."""
        return live_guard.refusal_text(live, refused, self.context.get_domain_id())

    def open_publishers(self) -> None:
        """Create the publishers (only after the live-graph check)."""
        for channel_id, (msg_type, topic, qos) in self.plan.items():
            self.publishers_by_channel[channel_id] = self.create_publisher(msg_type, topic, qos)
            self.published[topic] = 0

    def wait_for_subscribers(self, timeout: float, stop: StopFlag) -> bool:
        """Wait until every publisher has a subscriber (or timeout); return if they all do."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not stop.is_set():
            if all(p.get_subscription_count() > 0 for p in self.publishers_by_channel.values()):
                return True
            time.sleep(0.02)
        return all(p.get_subscription_count() > 0 for p in self.publishers_by_channel.values())

    def play(self, rate: Optional[float], loop: bool, stop: StopFlag,
             guard: bool = True) -> int:
        """Publish the messages; rate None: as fast as possible. Return how many were sent.

        guard: look at the graph every GRAPH_CHECK_PERIOD_S and stop, with `stopped_after`
        set to the messages sent, when a hardware node that would take these topics appears.
        """
        sent = 0
        channels = self.publishers_by_channel
        topic_of = {cid: p.topic_name for cid, p in channels.items()}
        next_check = time.monotonic() + GRAPH_CHECK_PERIOD_S
        while not stop.is_set() and self.stopped_after is None:
            t0_wall: Optional[float] = None
            t0_bag = 0
            for msg in BagReader(self.path).messages():
                if stop.is_set():
                    break
                pub = channels.get(msg.channel_id)
                if pub is None:
                    continue
                if t0_wall is None:
                    t0_wall, t0_bag = time.monotonic(), msg.log_time_ns
                elif rate is not None:
                    target = t0_wall + (msg.log_time_ns - t0_bag) * 1e-9 / rate
                    while not stop.is_set():
                        wait = target - time.monotonic()
                        if wait <= 0:
                            break
                        time.sleep(min(wait, MAX_SLEEP_S))
                    if stop.is_set():
                        break
                if guard and time.monotonic() >= next_check:
                    next_check = time.monotonic() + GRAPH_CHECK_PERIOD_S
                    if self.live_conflicts()[1]:
                        self.stopped_after = sent
                        break
                pub.publish(msg.data)
                self.published[topic_of[msg.channel_id]] += 1
                sent += 1
            if not loop:
                break
        return sent

    def summary(self, wall_s: float) -> str:
        """Per-topic counts of what was published."""
        lines = [f'bag_player: published {sum(self.published.values())} messages from '
                 f'{self.path} in {wall_s:.2f} s']
        width = max([len(t) for t in self.published] + [10])
        for topic, n in sorted(self.published.items()):
            lines.append(f'  {topic:{width}s} {n:9d} msgs')
        for topic, why in sorted(self.skipped.items()):
            lines.append(f'  {topic:{width}s} skipped: {why}')
        return '\n'.join(lines)


def _parser(prog: str) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=(
        'Republish the messages of an MCAP bag (raw CDR) with their recorded timing, scaled '
        'by --rate, or as fast as possible (--fast). It refuses to publish hardware/command, '
        'hardware/state, trajectory or gains while a hardware node (sim_hardware, '
        'hardware_bridge, any HardwareState publisher) is on the domain, unless '
        '--allow-live. Exit code 0 when done, 1 for bad input, 3 if the file was incomplete '
        '(what could be recovered was played), 4 if refused or stopped for a live robot.'))
    parser.add_argument('file', type=Path)
    speed = parser.add_mutually_exclusive_group()
    speed.add_argument('--rate', type=float, default=1.0,
                       help='time scale: 2 plays twice as fast (default: %(default)s)')
    speed.add_argument('--fast', action='store_true', help='no waiting between messages')
    parser.add_argument('--loop', action='store_true', help='start again at the end')
    parser.add_argument('--topics', nargs='+', default=[], metavar='TOPIC',
                        help='play only these (absolute, or relative to /delta)')
    parser.add_argument('--wait-for-subscribers', type=float, default=0.0, metavar='S',
                        help='wait up to S seconds for every topic to have a subscriber')
    parser.add_argument('--delay', type=float, default=0.0, metavar='S',
                        help='wait S seconds after creating the publishers (discovery)')
    parser.add_argument('--queue-depth', type=int, default=1000,
                        help='publisher history depth (default: %(default)s)')
    parser.add_argument('--reliable', action='store_true',
                        help='offer reliable QoS on every topic, whatever was recorded '
                             '(lossless into reliable subscribers, such as a recorder)')
    parser.add_argument('--remap-prefix', default='', metavar='NS',
                        help='publish every /delta/... topic as NS/... (e.g. /replay): away '
                             "from a live robot's topics")
    parser.add_argument('--allow-live', action='store_true',
                        help='publish even onto the topics of a live hardware node (the '
                             'robot may move)')
    parser.add_argument('--discovery-wait', type=float, default=DISCOVERY_WAIT_S, metavar='S',
                        help='look for hardware nodes this long before playing (default: '
                             '%(default)s)')
    return parser


def play_main(argv: Sequence[str], ros_args: Optional[list[str]] = None,
              prog: str = 'delta bag play') -> int:
    """`delta bag play FILE [--rate R | --fast] [--loop] [--topics ...] [--allow-live] ...`.

    ROS arguments (`--ros-args -r OLD:=NEW ...`) may follow; remaps apply to the topics
    played, and the live-graph check sees the remapped names.
    """
    argv = list(argv)
    if ros_args is None and '--ros-args' in argv:     # `delta bag play FILE --ros-args -r ...`
        ros_args = [prog] + argv
        argv = remove_ros_args(ros_args)[1:]
    a = _parser(prog).parse_args(argv)
    if a.rate is not None and not a.rate > 0:
        print(f'{prog}: --rate must be > 0, got {a.rate}', file=sys.stderr)
        return 2
    if a.discovery_wait < 0:
        print(f'{prog}: --discovery-wait must be >= 0, got {a.discovery_wait}', file=sys.stderr)
        return 2
    if a.remap_prefix and not a.remap_prefix.startswith('/'):
        print(f"{prog}: --remap-prefix must be an absolute namespace such as /replay, got "
              f"'{a.remap_prefix}'", file=sys.stderr)
        return 2
    try:
        BagReader(a.file)                      # missing / not MCAP: say so before ROS starts
    except BagError as exc:
        print(f'{prog}: {exc}', file=sys.stderr)
        return 1
    return run_node(lambda: BagPlayer(a.file, a.topics, a.queue_depth, a.reliable,
                                      a.remap_prefix), ros_args,
                    spin=lambda node, executor, signals: _play(node, a, signals, prog),
                    errors={BagError: 1, ValueError: 2}, prog=prog, rclpy_signals=False)


def _play(node: BagPlayer, a: argparse.Namespace, stop: StopSignals, prog: str) -> int:
    live, refused = node.wait_for_conflicts(a.discovery_wait, stop)
    if refused and not a.allow_live:
        print(f'{prog}: {node.refusal(live, refused)}', file=sys.stderr, flush=True)
        return EXIT_LIVE_GRAPH
    if refused:
        node.get_logger().warning(
            f'--allow-live: publishing {", ".join(refused)} while '
            f'{", ".join(n.name for n in live)} is live: the robot may move')
    if stop.is_set():
        return 0
    node.open_publishers()
    node.get_logger().info(
        f'playing {a.file}: {len(node.published)} topics'
        + (', in a loop' if a.loop else '') + (', as fast as possible' if a.fast else
                                               f', rate {a.rate:g}'))
    if node.report.truncated:
        print(f'{prog}: warning: {a.file} is incomplete ({node.report.truncation}); '
              f'playing the {node.report.messages} messages recovered', file=sys.stderr)
    if a.wait_for_subscribers > 0 and not node.wait_for_subscribers(
            a.wait_for_subscribers, stop):
        lonely = [p.topic_name for p in node.publishers_by_channel.values()
                  if p.get_subscription_count() == 0]
        print(f'{prog}: warning: no subscriber after {a.wait_for_subscribers} s on '
              f'{", ".join(lonely)}; playing anyway', file=sys.stderr)
    if a.delay > 0:
        stop.wait(a.delay)
    t0 = time.monotonic()
    node.play(None if a.fast else a.rate, a.loop, stop, guard=not a.allow_live)
    print(node.summary(time.monotonic() - t0), flush=True)
    if node.stopped_after is not None:
        # Nothing is sent any more: wait, within the discovery wait, for the node's name.
        live, refused = node.wait_for_conflicts(a.discovery_wait, stop)
        sent = f'{node.stopped_after} messages were published before it was seen'
        if refused:
            text = node.refusal(live, refused).replace('refusing to play', 'stopped playing', 1)
            text = text.replace('Nothing was published', sent, 1)
        else:
            text = ('stopped playing: a hardware node appeared on ROS domain '
                    f'{node.context.get_domain_id()} and is gone again; {sent}')
        print(f'{prog}: {text}', file=sys.stderr, flush=True)
        return EXIT_LIVE_GRAPH
    return bagfile.EXIT_INCOMPLETE if node.report.truncated else 0


def main(args: Optional[list[str]] = None) -> None:
    """Entry point of the bag_player executable: the same options, plus --ros-args."""
    argv = list(sys.argv if args is None else args)
    sys.exit(play_main(remove_ros_args(argv)[1:], argv, prog='bag_player'))


if __name__ == '__main__':
    main()
