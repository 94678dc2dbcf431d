"""live_guard: which hardware nodes are live, which replayed topics they would take (no ROS)."""

from delta_bringup import live_guard
from delta_bringup.live_guard import LiveNode

BAG_TOPICS = ['/delta/controller/state', '/delta/gains', '/delta/hardware/command',
              '/delta/hardware/state', '/delta/trajectory', '/delta/world/state']
DRIVING = ['/delta/gains', '/delta/hardware/command', '/delta/hardware/state',
           '/delta/trajectory']


def test_hardware_nodes_by_name_and_by_hardware_state_publisher() -> None:
    nodes = [('sim_hardware', '/delta'), ('impedance_controller', '/delta'),
             ('hardware_bridge', '/arm2'), ('bag_player', '/delta'), ('logger', '/')]
    publishers = [('/delta/hardware/state', 'sim_hardware', '/delta'),
                  ('/lab/hardware/state', 'my_driver', '/tools'),
                  ('/delta/hardware/state', 'bag_player', '/delta')]
    live = live_guard.hardware_nodes(nodes, publishers, own_name='/delta/bag_player')
    assert live == [
        LiveNode('/arm2/hardware_bridge', '/arm2', 'a node named hardware_bridge'),
        LiveNode('/delta/sim_hardware', '/delta', 'a node named sim_hardware'),
        # Named otherwise, in another namespace: its topic's namespace is what it obeys.
        LiveNode('/tools/my_driver', '/lab', 'it publishes /lab/hardware/state'),
    ]


def test_a_replay_and_the_asking_node_are_not_hardware() -> None:
    publishers = [('/delta/hardware/state', 'bag_player', '/delta'),
                  ('/delta/hardware/state', 'checker', '/delta')]
    assert live_guard.hardware_nodes([('bag_player', '/delta')], publishers[:1]) == []
    assert live_guard.hardware_nodes([], publishers[1:], own_name='/delta/checker') == []


def test_a_publisher_not_yet_named_counts_only_alone() -> None:
    unknown = ('/delta/hardware/state', live_guard.UNKNOWN_NODE_NAME, '/')
    alone = live_guard.hardware_nodes([], [unknown])
    assert alone == [LiveNode('a node not yet named', '/delta',
                              'it publishes /delta/hardware/state')]
    named = live_guard.hardware_nodes([('sim_hardware', '/delta')], [unknown])
    assert [n.name for n in named] == ['/delta/sim_hardware']


def test_nothing_is_refused_without_live_hardware() -> None:
    assert live_guard.refused_topics(BAG_TOPICS, []) == []


def test_the_driving_topics_of_delta_and_of_the_hardware_namespace_are_refused() -> None:
    sim = LiveNode('/delta/sim_hardware', '/delta', 'a node named sim_hardware')
    assert live_guard.refused_topics(BAG_TOPICS, [sim]) == DRIVING
    # Moved to another namespace, nothing is left that the simulator listens to.
    moved = [live_guard.remap_prefix(t, '/delta', '/replay') for t in BAG_TOPICS]
    assert moved[1] == '/replay/gains'
    assert live_guard.refused_topics(moved, [sim]) == []
    # A robot in /arm2: its own topics are refused, and /delta's still are.
    arm2 = LiveNode('/arm2/hardware_bridge', '/arm2', 'a node named hardware_bridge')
    into_arm2 = [live_guard.remap_prefix(t, '/delta', '/arm2') for t in BAG_TOPICS]
    assert live_guard.refused_topics(into_arm2, [arm2]) == [
        '/arm2/gains', '/arm2/hardware/command', '/arm2/hardware/state', '/arm2/trajectory']
    assert live_guard.refused_topics(BAG_TOPICS, [arm2]) == DRIVING


def test_the_refusal_names_the_nodes_the_topics_the_domain_and_the_ways_out() -> None:
    sim = LiveNode('/delta/sim_hardware', '/delta', 'a node named sim_hardware')
    text = live_guard.refusal_text([sim], DRIVING, 42)
    assert text.startswith('refusing to play: a hardware node is live on ROS domain 42: '
                           '/delta/sim_hardware (a node named sim_hardware).')
    assert 'Publishing /delta/gains, /delta/hardware/command, /delta/hardware/state, ' \
           '/delta/trajectory could drive the robot. Nothing was published.' in text
    for way_out in ('--remap-prefix', '--ros-args -r', 'ROS_DOMAIN_ID', '--topics',
                    '--allow-live'):
        assert way_out in text


def test_remap_prefix_moves_only_what_is_under_the_prefix() -> None:
    assert live_guard.remap_prefix('/delta/hardware/state', '/delta', '/replay') == \
        '/replay/hardware/state'
    assert live_guard.remap_prefix('/deltax/gains', '/delta', '/replay') == '/deltax/gains'
    assert live_guard.remap_prefix('/other/gains', '/delta/', '/replay/') == '/other/gains'
    assert live_guard.topic_namespace('/lab/hardware/state') == '/lab'
    assert live_guard.topic_namespace('/hardware/state') == '/'
