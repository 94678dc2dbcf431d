"""Bags and a live robot: play refuses to drive live hardware; a full disk ends a whole bag.

* `delta bag play` with sim_hardware (or any HardwareState publisher, or a node named
  hardware_bridge) on the domain refuses to publish the driving topics, names the node
  and the topics, exits 4, and a subscriber on those topics receives nothing; remapped
  to another namespace, on another domain or with --allow-live it plays.
* `delta bag record` under a file-size limit (RLIMIT_FSIZE, SIGXFSZ ignored) stops by
  itself with one error, exits 4, and leaves a complete file holding every message it
  took, without a gap.
"""

import os
from pathlib import Path
import re
import shutil
import signal
import subprocess
import sys
from typing import Iterator

from conftest import DOMAIN_ID, NODES_DIR
from harness import Launcher, NodeProcess, spin_until
from harness import test_environment as node_environment
import pytest

from delta_bringup import bagfile
from delta_bringup.bagfile import BagReader

pytestmark = pytest.mark.ros

DRIVING = ['/delta/gains', '/delta/hardware/command', '/delta/hardware/state',
           '/delta/trajectory']
#: Domains of their own, away from the simulator on DOMAIN_ID: an empty one for a player
#: that must find nobody, one for a fake hardware node, one for the recorder's source.
EMPTY_DOMAIN, FAKE_DOMAIN, RECORD_DOMAIN = (200 + 3 * (os.getpid() % 10) + k for k in range(3))
N_EACH = 20
EXIT_LIVE = 4


def delta() -> str:
    path = shutil.which('delta')
    assert path, 'the delta command is not on PATH (source ros2_ws/env.sh)'
    return path


@pytest.fixture(scope='module')
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Write a bag with N_EACH messages on each driving topic and on controller/state."""
    from rclpy.serialization import serialize_message

    from delta_msgs.msg import (
        ControllerState,
        HardwareCommand,
        HardwareState,
        ImpedanceGains,
        TaskTrajectory,
    )

    path = tmp_path_factory.mktemp('bag') / 'driving.mcap'
    types = {'/delta/gains': ImpedanceGains, '/delta/hardware/command': HardwareCommand,
             '/delta/hardware/state': HardwareState, '/delta/trajectory': TaskTrajectory,
             '/delta/controller/state': ControllerState}
    with bagfile.BagWriter(path) as w:
        channels = {t: w.add_topic(t, f'delta_msgs/msg/{cls.__name__}')
                    for t, cls in types.items()}
        for k in range(N_EACH):
            for topic, cls in types.items():
                w.write(channels[topic], serialize_message(cls()), 1_000_000_000 + k * 10_000_000)
    return path


class Counter:
    """Subscriptions on topics of the test's node, counting what arrives (reliable QoS)."""

    def __init__(self, node, topics: list[str]) -> None:
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from delta_msgs.msg import HardwareCommand, HardwareState, ImpedanceGains, TaskTrajectory

        kinds = {'gains': ImpedanceGains, 'hardware/command': HardwareCommand,
                 'hardware/state': HardwareState, 'trajectory': TaskTrajectory}
        self.counts = {t: 0 for t in topics}
        self.node = node
        for topic in topics:
            cls = next(c for suffix, c in kinds.items() if topic.endswith('/' + suffix))
            node.create_subscription(cls, topic, self._count(topic), QoSProfile(
                depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT))

    def _count(self, topic: str):
        def on_message(_msg) -> None:
            self.counts[topic] += 1
        return on_message

    def spin(self, seconds: float) -> None:
        import time

        end = time.monotonic() + seconds
        spin_until(self.node, lambda: time.monotonic() > end, seconds + 5.0)


def play(launch: Launcher, bag: Path, *args: str, name: str = 'bag_play') -> NodeProcess:
    """Run `delta bag play` to its end, waiting 3 s for discovery and 1.5 s before it sends.

    The discovery wait allows for a loaded machine; the delay lets the test's subscribers
    match the new publishers before the first message.
    """
    proc = launch.spawn([delta(), 'bag', 'play', str(bag), '--discovery-wait', '3',
                         '--delay', '1.5', *args], name)
    launch.wait_for(lambda: not proc.alive(), 90.0, f'{name} to end')
    return proc


@pytest.fixture(scope='module')
def sim(rclpy_context: None, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Launcher]:
    """sim_hardware (lockstep, disarmed) on the test domain, its hardware/state seen."""
    from rclpy.node import Node

    launch = Launcher(tmp_path_factory.mktemp('sim'), node_environment(DOMAIN_ID))
    node = Node('test_bag_safety_sim')
    try:
        sim = launch.run('delta_hw', 'sim_hardware', ros_args=['-p', 'mode:=lockstep'])
        launch.wait_for_topics(node, ['/delta/hardware/state'], 60.0, [sim])
        yield launch
    finally:
        node.destroy_node()
        launch.stop_all()


# --- play on a live graph -------------------------------------------------------------------
def test_play_refuses_while_sim_hardware_is_live(sim: Launcher, bag: Path, ros_node) -> None:
    counter = Counter(ros_node, ['/delta/gains', '/delta/hardware/command', '/delta/trajectory'])
    player = play(sim, bag)
    counter.spin(1.0)
    text = player.output()
    assert player.popen.returncode == EXIT_LIVE, text
    assert 'refusing to play: a hardware node is live on ROS domain' in text
    assert '/delta/sim_hardware (a node named sim_hardware)' in text
    for topic in DRIVING:
        assert topic in text, (topic, text)
    assert 'Nothing was published' in text and 'published 0' not in text
    assert 'published' not in text.replace('Nothing was published', '')
    # Not a message reached the topics the simulator obeys.
    assert counter.counts == {t: 0 for t in counter.counts}

    # The same play with --allow-live does publish: the subscriber above could count.
    player = play(sim, bag, '--allow-live', name='bag_play_allowed')
    counter.spin(1.0)
    assert player.popen.returncode == 0, player.output()
    assert '--allow-live: publishing' in player.output()
    assert all(n > 0 for n in counter.counts.values()), counter.counts


def test_play_into_another_namespace_or_domain_plays(sim: Launcher, bag: Path,
                                                     ros_node) -> None:
    live = Counter(ros_node, ['/delta/gains', '/delta/hardware/command', '/delta/trajectory'])
    moved = Counter(ros_node, ['/replay/gains', '/replay/trajectory'])
    player = play(sim, bag, '--remap-prefix', '/replay', name='bag_play_prefix')
    counter_text = player.output()
    moved.spin(1.0)
    assert player.popen.returncode == 0, counter_text
    assert re.search(r'/replay/hardware/command\s+20 msgs', counter_text), counter_text
    assert moved.counts['/replay/gains'] > 0 and moved.counts['/replay/trajectory'] > 0
    # A remap of one topic moves that one: the others still count, so still refused.
    player = play(sim, bag, '--ros-args', '-r', '/delta/gains:=/replay/gains',
                  name='bag_play_one_remap')
    assert player.popen.returncode == EXIT_LIVE, player.output()
    assert '/delta/hardware/command' in player.output()
    assert '/replay/gains' not in player.output().split('Publishing', 1)[1].split('could')[0]
    # Every driving topic remapped away with --ros-args: plays.
    remaps = [a for t in DRIVING for a in ('-r', f'{t}:=/replay{t[len("/delta"):]}')]
    player = play(sim, bag, '--ros-args', *remaps, name='bag_play_remapped')
    assert player.popen.returncode == 0, player.output()
    live.spin(0.5)
    assert live.counts == {t: 0 for t in live.counts}
    # Another domain: nobody there, it plays everything.
    with Launcher(sim.log_dir, node_environment(EMPTY_DOMAIN)) as other:
        player = play(other, bag, '--discovery-wait', '1', name='bag_play_domain')
    assert player.popen.returncode == 0, player.output()
    assert f'published {5 * N_EACH} messages' in player.output()


def test_play_of_other_topics_only_is_not_refused(sim: Launcher, bag: Path) -> None:
    player = play(sim, bag, '--topics', '/delta/controller/state', name='bag_play_other')
    assert player.popen.returncode == 0, player.output()
    assert re.search(r'/delta/controller/state\s+20 msgs', player.output())


@pytest.fixture
def fake_domain(tmp_path: Path) -> Iterator[Launcher]:
    """Start nodes in FAKE_DOMAIN (no simulator there); stop them all at the end."""
    with Launcher(tmp_path, node_environment(FAKE_DOMAIN)) as launch:
        yield launch


def test_play_refuses_any_hardware_state_publisher_and_a_hardware_bridge(
        fake_domain: Launcher, bag: Path) -> None:
    launcher = fake_domain
    fake = launcher.script(NODES_DIR / 'publish_hardware_state.py')
    player = play(launcher, bag)
    assert player.popen.returncode == EXIT_LIVE, player.output()
    assert ('/delta/hardware_state_publisher (it publishes /delta/hardware/state)'
            in player.output())
    fake.stop()
    # A node named hardware_bridge in another namespace: its topics there are guarded too.
    bridge = launcher.spawn([sys.executable, '-c', (
        'import rclpy; from rclpy.node import Node; rclpy.init(); '
        "n = Node('hardware_bridge', namespace='/arm2'); rclpy.spin(n)")], 'fake_bridge')
    player = play(launcher, bag, '--remap-prefix', '/arm2', name='bag_play_arm2')
    assert player.popen.returncode == EXIT_LIVE, player.output()
    assert '/arm2/hardware_bridge (a node named hardware_bridge)' in player.output()
    assert '/arm2/hardware/command' in player.output()
    bridge.stop()


# --- the recorder on a full disk -----------------------------------------------------------
LIMIT_SHIM = ('import os, resource, signal, sys; '
              'signal.signal(signal.SIGXFSZ, signal.SIG_IGN); '
              'resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]), '
              'resource.RLIM_INFINITY)); '
              'os.execv(sys.argv[2], sys.argv[2:])')
"""Run argv[2:] with a file-size limit of argv[1] bytes (write past it: EFBIG)."""


def test_recorder_under_a_file_size_limit_ends_a_complete_bag(tmp_path: Path) -> None:
    with Launcher(tmp_path, node_environment(RECORD_DOMAIN)) as launcher:
        check_recorder_under_a_limit(launcher, tmp_path)


def check_recorder_under_a_limit(launcher: Launcher, tmp_path: Path) -> None:
    limit = 150_000
    out = tmp_path / 'limited.mcap'
    launcher.script(NODES_DIR / 'publish_hardware_state.py')
    rec = launcher.spawn([sys.executable, '-c', LIMIT_SHIM, str(limit), delta(), 'bag',
                          'record', '-o', str(out), '--compression', 'none', '--chunk-size',
                          '4096', '/delta/hardware/state'], 'bag_record_limited')
    # 200 Hz of ~130 B: the limit is reached within seconds; the recorder stops by itself.
    launcher.wait_for(lambda: not rec.alive(), 120.0, 'the recorder to stop at the limit')
    text = rec.output()
    assert rec.popen.returncode == 4, text
    error = the_one_error(text)
    assert 'RLIMIT_FSIZE' in error and f'{limit} B' in error, error
    assert out.stat().st_size <= limit
    assert_recorded_up_to_the_stop(out, text, 'RLIMIT_FSIZE')


def the_one_error(text: str) -> str:
    """Return the recorder's one error line (no traceback, no other error)."""
    assert 'Traceback' not in text, text
    errors = [line for line in text.splitlines()
              if '[ERROR]' in line and 'bag_recorder' in line]
    assert len(errors) == 1 and 'recording stopped' in errors[0], errors
    assert 'stopped by write error' in text
    return errors[0]


def assert_recorded_up_to_the_stop(out: Path, text: str, cause: str) -> None:
    """Check the file is complete and holds every sample the recorder took, without a gap."""
    info = bagfile.bag_info(out)
    assert info.report.complete and info.problems() == [], info.problems()
    state = info.topics['/delta/hardware/state']
    # Every sample the recorder took is there, in order, from its first to its last.
    assert state.count > 200 and state.seq is not None
    assert state.seq.missing == 0 and state.seq.duplicates_or_late == 0, state.seq.summary()
    printed = re.search(r'/delta/hardware/state\s+\S+\s+(\d+) msgs', text)
    assert printed and int(printed.group(1)) == state.count
    assert info.recorder_counts() == {'/delta/hardware/state': state.count}
    meta = info.report.metadata[bagfile.RECORDER_METADATA]
    assert meta['stopped_by'] == 'write error' and cause in meta['write_error']
    seqs = [int.from_bytes(m.data[4:12], 'little') for m in BagReader(out).messages()]
    assert seqs == list(range(seqs[0], seqs[0] + state.count))
    result = subprocess.run([delta(), 'bag', 'info', str(out)], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr
    assert '(' in result.stdout and 'complete)' in result.stdout
    assert 'the recording ended early, the file is complete up to the stop' in result.stdout


def stop_group(proc: NodeProcess) -> None:
    """SIGINT the process group a process leads, then SIGKILL it after 5 s."""
    proc.signal_group(signal.SIGINT)
    try:
        proc.popen.wait(timeout=5.0)
    except subprocess.TimeoutExpired:
        proc.signal_group(signal.SIGKILL)
        proc.popen.wait(timeout=5.0)


def test_recorder_on_a_full_filesystem_ends_a_complete_bag(tmp_path: Path) -> None:
    if shutil.which('unshare') is None or os.geteuid() != 0:
        pytest.skip('needs root and unshare to mount a private tmpfs')
    mnt = tmp_path / 'small'
    mnt.mkdir()
    out = tmp_path / 'full.mcap'
    # A 192 KiB tmpfs in the recorder's own mount namespace (gone with it); the file is
    # copied out once the recorder has ended, and the shell exits with its code.
    script = (f'mount -t tmpfs -o size=192k none {mnt} || exit 99; "$0" "$@"; rc=$?; '
              f'cp {mnt}/full.mcap {out}; exit $rc')
    launcher = Launcher(tmp_path, node_environment(RECORD_DOMAIN))
    rec = None
    try:
        launcher.script(NODES_DIR / 'publish_hardware_state.py')
        # A process group of its own: the shell and the recorder under it stop together.
        rec = launcher.spawn([str(shutil.which('unshare')), '--mount', '--propagation',
                              'private', 'sh', '-c', script, delta(), 'bag', 'record', '-o',
                              str(mnt / 'full.mcap'), '--compression', 'none',
                              '--chunk-size', '4096', '/delta/hardware/state'],
                             'bag_record_tmpfs', own_group=True)
        launcher.wait_for(lambda: not rec.alive(), 120.0, 'the recorder to stop, disk full')
    finally:
        if rec is not None and rec.alive():
            stop_group(rec)
        launcher.stop_all()
    text = rec.output()
    if rec.popen.returncode == 99:
        pytest.skip(f'could not mount a tmpfs: {text[-500:]}')
    assert rec.popen.returncode == 4, text
    error = the_one_error(text)
    assert 'the filesystem has' in error and 'free' in error, error
    assert not any(mnt.iterdir())
    assert_recorded_up_to_the_stop(out, text, 'the filesystem has')


def test_play_stops_when_a_hardware_node_appears(fake_domain: Launcher, bag: Path) -> None:
    player = fake_domain.spawn([delta(), 'bag', 'play', str(bag), '--loop', '--discovery-wait',
                                '0.5'], 'bag_play_loop')
    fake_domain.wait_for(lambda: 'playing ' in player.output(), 60.0, 'the player to play',
                         [player])
    fake_domain.script(NODES_DIR / 'publish_hardware_state.py')
    fake_domain.wait_for(lambda: not player.alive(), 60.0, 'the player to stop')
    text = player.output()
    assert player.popen.returncode == EXIT_LIVE, text
    assert 'stopped playing: a hardware node is live on ROS domain' in text
    assert '/delta/hardware_state_publisher (it publishes /delta/hardware/state)' in text
    sent = re.search(r'(\d+) messages were published before it was seen', text)
    assert sent and int(sent.group(1)) > 0, text
