"""MCAP bags on the graph: record the lockstep loop, survive SIGKILL, play -> record, bad input."""

from dataclasses import dataclass
import hashlib
import os
from pathlib import Path
import re
import shutil
import signal
import struct
import subprocess
import time
from typing import Iterator

from conftest import DOMAIN_ID
from harness import Launcher, NodeProcess, spin_until
from harness import test_environment as node_environment
import pytest

from delta_bringup import bagfile
from delta_bringup.bagfile import BagReader

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = ROOT / 'bags' / 'hold_and_gain_step.mcap'
LOOP_TOPICS = ['/delta/hardware/state', '/delta/hardware/command', '/delta/controller/state']
#: Lag allowed between the test's observer and the recorder when the recorder is killed, s.
LAG_S = 0.05
#: The player and its recorder run in a second private domain, away from the loop.
PLAY_DOMAIN = 101 + os.getpid() % 100


def delta() -> str:
    path = shutil.which('delta')
    assert path, 'the delta command is not on PATH (source ros2_ws/env.sh)'
    return path


def hardware_seq(data: bytes) -> int:
    """Return the seq of a HardwareState CDR (little endian; checked against mcap_ros2)."""
    assert data[:2] == b'\x00\x01'
    return struct.unpack_from('<Q', data, 4)[0]


def wait_subscribed(launch: Launcher, rec: NodeProcess, topics: list[str],
                    timeout: float = 30.0) -> None:
    """Wait until the recorder writes messages of every topic (DDS matching can lag)."""
    launch.wait_for(lambda: all(f'first message on {t}\n' in rec.output() for t in topics),
                    timeout, f'the recorder to receive {topics}', [rec])


def printed_counts(output: str) -> dict[str, int]:
    """Parse the per-topic counts the recorder printed at its end."""
    return {m.group(1): int(m.group(2))
            for m in re.finditer(r'^\s+(/\S+)\s+\S+\s+(\d+) msgs', output, re.MULTILINE)}


@dataclass
class Loop:
    launch: Launcher
    sim: NodeProcess
    controller: NodeProcess


@pytest.fixture(scope='module')
def loop(rclpy_context: None, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Loop]:
    """sim_hardware (lockstep, armed at start) and impedance_controller, armed.

    The simulator runs its reference clock (in Python) here: with the C clock, lockstep runs
    at about 2x real time, about 4,800 loop messages a second, above what the recorder takes
    (3,145 a second measured, README), and a best-effort subscriber behind by more than its
    queue loses samples. These tests are about the recorder's files, at a rate it keeps up with.
    """
    import rclpy
    from rclpy.node import Node

    from delta_msgs.msg import ControllerState
    from delta_msgs.srv import SetMode
    from delta_runtime import topics

    launch = Launcher(tmp_path_factory.mktemp('loop'), node_environment(DOMAIN_ID))
    node = Node('test_bags_loop')
    try:
        sim = launch.run('delta_hw', 'sim_hardware',
                         ros_args=['-p', 'mode:=lockstep', '-p', 'arm_on_start:=true',
                                   '-p', 'clock:=reference'])
        ctl = launch.run('delta_control', 'impedance_controller')
        states: list = []
        sub = node.create_subscription(ControllerState, '/delta/controller/state',
                                       states.append, topics.DIAGNOSTIC_QOS)
        # Arm only once the controller has samples: it refuses before, and a refusal
        # followed by success from the same logging line is an rclpy error.
        launch.wait_for(lambda: spin_until(node, lambda: bool(states), 0.2), 60.0,
                        'controller/state', [sim, ctl])
        node.destroy_subscription(sub)
        client = node.create_client(SetMode, '/delta/controller/set_mode')
        assert client.wait_for_service(timeout_sec=20.0)
        future = client.call_async(SetMode.Request(command=SetMode.Request.ARM))
        rclpy.spin_until_future_complete(node, future, timeout_sec=10.0)
        result = future.result()
        assert result is not None and result.success, (result, ctl.output()[-2000:])
        yield Loop(launch, sim, ctl)
    finally:
        node.destroy_node()
        launch.stop_all()


# --- recording the loop ---------------------------------------------------------------------
def test_recording_the_lockstep_loop_keeps_every_sample(loop: Loop, tmp_path: Path) -> None:
    out = tmp_path / 'loop.mcap'
    rec = loop.launch.spawn([delta(), 'bag', 'record', '-o', str(out)], 'bag_record')
    wait_subscribed(loop.launch, rec, LOOP_TOPICS)
    time.sleep(3.0)
    assert rec.stop(grace_s=10.0) == 0 and rec.stopped_by == 'SIGINT', rec.output()[-3000:]
    text = rec.output()
    assert 'stopped by SIGINT' in text
    assert loop.sim.alive() and loop.controller.alive()

    info = bagfile.bag_info(out)
    assert info.report.complete and info.problems() == [], info.problems()
    state = info.topics['/delta/hardware/state']
    assert state.seq is not None and state.count > 1000, state.count
    # Every sample from the first recorded to the last is there, once, in order.
    assert state.seq.missing == 0 and state.seq.duplicates_or_late == 0, state.seq.summary()
    assert state.count == state.seq.span
    counts = {t: s.count for t, s in info.topics.items()}
    assert printed_counts(text) == counts
    assert info.recorder_counts() == counts
    # The file opens with mcap's reader and mcap_ros2's decoder, from its own schemas.
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(out, 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        decoded = [m.seq for _, _, _, m in reader.iter_decoded_messages(
            topics=['/delta/hardware/state'], log_time_order=False)]
    assert decoded == list(range(state.seq.first, state.seq.highest + 1))
    raw = [hardware_seq(m.data) for m in BagReader(out).messages(['/delta/hardware/state'])]
    assert raw == decoded
    # In lockstep every sample is answered before the next one: once both topics are
    # recorded (subscriptions start one after the other), the command echoing each
    # recorded sample but the last was recorded too.
    commands = {hardware_seq(m.data) for m in
                BagReader(out).messages(['/delta/hardware/command'])}
    both = max(state.seq.first, min(commands))
    assert state.seq.highest - both > 1000
    unanswered = set(range(both, state.seq.highest)) - commands
    assert not unanswered, sorted(unanswered)[:20]


def test_recorder_killed_with_sigkill_loses_at_most_its_open_chunk(
        loop: Loop, tmp_path: Path, ros_node) -> None:
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from delta_msgs.msg import HardwareState

    chunk_size = 16384
    observed: list[int] = []
    arrivals: list[float] = []

    def observe(m: HardwareState) -> None:
        observed.append(int(m.seq))
        arrivals.append(time.monotonic())

    ros_node.create_subscription(
        HardwareState, '/delta/hardware/state', observe,
        QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT))
    out = tmp_path / 'killed.mcap'
    rec = loop.launch.spawn([delta(), 'bag', 'record', '-o', str(out), '--chunk-size',
                             str(chunk_size), *LOOP_TOPICS], 'bag_record_killed')
    wait_subscribed(loop.launch, rec, LOOP_TOPICS)
    end = time.monotonic() + 3.0
    spin_until(ros_node, lambda: time.monotonic() > end, 10.0)
    t_kill = time.monotonic()
    rec.signal(signal.SIGKILL)
    seen_at_kill = max(observed)
    # What the observer saw in the last LAG_S before the kill may not have reached the
    # recorder yet (a Python process on a shared machine): not a lost chunk.
    lag = sum(1 for t in arrivals if t >= t_kill - LAG_S)
    rec.popen.wait(timeout=5.0)
    assert rec.popen.returncode == -signal.SIGKILL

    reader = BagReader(out)
    msgs = list(reader.messages())
    rep = reader.report
    assert rep.truncated and not rep.data_end and rep.chunks >= 10, rep
    # 1. Everything in complete chunks: the same count as mcap's own stream reader gives
    #    before it stops at the cut.
    from mcap.records import Message
    from mcap.stream_reader import StreamReader

    mcap_count = 0
    with open(out, 'rb') as fh:
        try:
            for record in StreamReader(fh, validate_crcs=True).records:
                mcap_count += isinstance(record, Message)
        except Exception:  # noqa: BLE001 - the cut: EndOfFile, CRC or zstd error
            pass
    assert len(msgs) == mcap_count
    # 2. No hole: the recovered samples run without a gap from the first to the last.
    seqs = [hardware_seq(m.data) for m in msgs if m.topic == '/delta/hardware/state']
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    # 3. At most one chunk lost: the samples the observer had seen past the last recovered
    #    one fit in one chunk (chunk_size bytes of message records), plus the samples of
    #    the last LAG_S the recorder may not have received yet.
    record_bytes = sum(31 + len(m.data) for m in msgs)
    samples_per_chunk = chunk_size / (record_bytes / len(seqs))
    lost = seen_at_kill - seqs[-1]
    assert lost <= samples_per_chunk + lag + 5, (lost, samples_per_chunk, lag)
    # 4. `delta bag info` says so, with exit code 3.
    result = subprocess.run([delta(), 'bag', 'info', str(out)], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == bagfile.EXIT_INCOMPLETE, result.stderr
    assert 'INCOMPLETE' in result.stdout and f'recovered: {len(msgs)} messages' in result.stdout
    assert 'lost:' in result.stdout and '0 missing' in result.stdout


# --- play -> record -------------------------------------------------------------------------
def test_play_then_record_gives_back_the_same_bytes(tmp_path: Path) -> None:
    info = bagfile.bag_info(COMMITTED)
    topics = [t for t, s in info.topics.items() if s.count]
    launch = Launcher(tmp_path, node_environment(PLAY_DOMAIN))
    out = tmp_path / 'replayed.mcap'
    try:
        rec = launch.spawn([delta(), 'bag', 'record', '-o', str(out), '--discovery-period',
                            '0.1', *topics], 'bag_record')
        # --reliable: the loop topics were recorded best effort, and a best-effort replay at
        # the recorded rate may drop a sample on a loaded 2-core machine (seen: 1 of 7,500).
        # Offered reliable, the recorder subscribes reliable and the comparison is exact.
        player = launch.spawn([delta(), 'bag', 'play', str(COMMITTED), '--wait-for-subscribers',
                               '30', '--delay', '0.5', '--reliable'], 'bag_play')
        launch.wait_for(lambda: not player.alive(), 60.0, 'the player to finish', [rec])
        assert player.popen.returncode == 0, player.output()
        assert f'published {info.message_count} messages' in player.output()
        time.sleep(0.5)
        rec.signal(signal.SIGTERM)
        rec.popen.wait(timeout=10.0)
        assert rec.popen.returncode == 0 and 'stopped by SIGTERM' in rec.output(), rec.output()
    finally:
        launch.stop_all()
    again = bagfile.bag_info(out)
    assert again.report.complete
    for topic in topics:
        original = [m.data for m in BagReader(COMMITTED).messages([topic])]
        replayed = [m.data for m in BagReader(out).messages([topic])]
        assert replayed == original, (topic, len(original), len(replayed))
    # The recorded timing is kept (within scheduling noise of a loaded 2-core machine).
    assert abs(again.duration_s - info.duration_s) < 0.25 * info.duration_s + 0.2


# --- bad input ------------------------------------------------------------------------------
def run_delta(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([delta(), *args], capture_output=True, text=True, timeout=timeout,
                          env=node_environment(PLAY_DOMAIN))


def test_bad_input_gives_clear_errors_and_overwrites_nothing(tmp_path: Path) -> None:
    result = run_delta('bag')
    assert result.returncode == 2 and 'record' in result.stdout and 'info' in result.stdout
    missing = tmp_path / 'missing.mcap'
    for cmd in (['info'], ['play']):
        result = run_delta('bag', *cmd, str(missing))
        assert result.returncode == 1 and 'no such file' in result.stderr, result
    text = tmp_path / 'notes.mcap'
    text.write_text('not a bag at all\n')
    for cmd in (['info'], ['play']):
        result = run_delta('bag', *cmd, str(text))
        assert result.returncode == 1 and 'not an MCAP file' in result.stderr, result
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(COMMITTED.read_bytes()[:300_000])
    result = run_delta('bag', 'info', str(cut))
    assert result.returncode == bagfile.EXIT_INCOMPLETE and 'lost:' in result.stdout
    result = run_delta('bag', 'play', str(COMMITTED), '--topics', '/delta/nope')
    assert result.returncode == 1
    assert 'has no topic /delta/nope' in result.stderr and '/delta/hardware/state' in result.stderr
    precious = tmp_path / 'precious.mcap'
    shutil.copy(COMMITTED, precious)
    digest = hashlib.sha256(precious.read_bytes()).hexdigest()
    result = run_delta('bag', 'record', '-o', str(precious), '--duration', '1')
    assert result.returncode == 1 and 'exists; not overwriting it' in result.stderr
    assert hashlib.sha256(precious.read_bytes()).hexdigest() == digest


def test_a_topic_whose_type_is_not_installed_is_named(tmp_path: Path) -> None:
    path = tmp_path / 'foreign.mcap'
    with bagfile.BagWriter(path) as w:
        foreign = w.add_topic('/delta/foreign', 'foreign_msgs/msg/Thing', definition='int32 x\n')
        state = w.add_topic('/delta/hardware/state', 'delta_msgs/msg/HardwareState')
        data = next(BagReader(COMMITTED).messages(['/delta/hardware/state'])).data
        for k in range(5):
            w.write(foreign, b'\x00\x01\x00\x00' + struct.pack('<i', k), 1000 + k)
            w.write(state, data, 1000 + k)
    result = run_delta('bag', 'play', str(path), '--fast')
    assert result.returncode == 0, result.stderr
    assert '/delta/foreign' in result.stderr and 'foreign_msgs/msg/Thing' in result.stderr
    assert re.search(r'/delta/hardware/state\s+5 msgs', result.stdout), result.stdout
    result = run_delta('bag', 'play', str(path), '--fast', '--topics', '/delta/foreign')
    assert result.returncode == 1
    assert 'cannot play /delta/foreign' in result.stderr
    assert 'foreign_msgs/msg/Thing' in result.stderr
