"""sim_hardware's command path in C (delta_runtime.rt): codecs, timing, failure, the graph.

The graph tests answer hardware/state from a small rclpy node of this process (its own
executor thread) and check, in lockstep and in realtime, that the commands reach the board
(the torque a sample reports is the command applied over the interval before it, clamped
at the servo peak), that a NaN command gives the safe state with STATUS_BAD_COMMAND at the
sample after it was applied, that the stats file counts answered samples with a sensible
latency, and that SIGINT / SIGTERM stop the node cleanly. The ROS-free tests check the CDR
codecs against rclpy's serialization and the handling of a C thread that stops.
"""

import json
import math
import signal
import threading
import time
from typing import Optional

from harness import installed_executable
import numpy as np
import pytest

from delta_control.model import DeltaParams
from delta_hw import interface, plant
from delta_hw.sim_hardware import CommandInput, LoopTiming
from delta_msgs.msg import HardwareCommand, HardwareState
from delta_runtime import rt

P = DeltaParams()
PEAK = P.tau_peak
LOCK_K = plant.SimConfig().lock_stiffness
LOCK_D = plant.SimConfig().lock_damping
PERIOD = 1.0 / 1100.0
NAN_PHASE, OVER_PHASE, CYCLE = 150, 350, 500
"""The responder answers seq % CYCLE == NAN_PHASE with NaN, == OVER_PHASE over the peak."""


# --- ROS-free: codecs, timing, failure handling ----------------------------------------
def _sample(seq: int = 12345) -> plant.Sample:
    return plant.Sample(seq, seq * PERIOD, np.array([0.1, -0.2, 0.3]),
                        np.array([1e-3, -2e-3, 3.5]), np.array([0.5, -7.2, 7.2]), 0.041,
                        -0.002, np.array([1.5, 0.0]), 1 | 16 | 128, 7)


def test_pack_state_writes_the_bytes_rclpy_serializes() -> None:
    from rclpy.serialization import serialize_message

    sample = _sample()
    rec = rt.record(rt.STATE_DTYPE)
    interface.pack_state(rec.view(np.uint8), sample)
    assert rec.tobytes() == serialize_message(interface.fill_state(HardwareState(), sample))


@pytest.mark.parametrize('torque,finger,flags,seq', [
    ((0.25, -1.5, 3.0), 0.01, 0, 41),
    ((float('nan'), 0.0, 0.0), 0.0, 0, 7),
    ((float('inf'), -float('inf'), 1e300), float('nan'), 0xFFFFFFFF, 2**64 - 1),
    ((20.0, -20.0, 0.0), -5.0, 1, 0),
])
def test_command_from_cdr_gives_what_to_command_gives(torque, finger, flags, seq) -> None:
    from rclpy.serialization import serialize_message

    msg = HardwareCommand(seq=seq, servo_torque=list(torque), finger_velocity=finger,
                          flags=flags)
    msg.stamp.sec, msg.stamp.nanosec = 3, 999
    got = interface.command_from_cdr(serialize_message(msg))
    want = interface.to_command(msg)
    assert got is not None
    # repr compares NaN with NaN (and the types: Python ints and floats, as to_command's)
    assert repr(got) == repr(want)
    assert all(type(x) is float for x in got.torque) and type(got.seq) is int


def test_command_from_cdr_refuses_a_foreign_encapsulation() -> None:
    raw = bytearray(rt.record(rt.COMMAND_DTYPE).tobytes())
    raw[0:2] = b'\x00\x00'                 # big-endian CDR
    assert interface.command_from_cdr(bytes(raw)) is None


def test_loop_timing_pairs_arrivals_with_publish_times_first_answer_only() -> None:
    timing = LoopTiming()
    for k in range(10):
        timing.published(k, 1_000_000 * k)
    # seq 3 answered twice (the first counts), 99 never published, 5 unanswered
    seqs = np.array([0, 1, 2, 3, 3, 4, 99, 6, 7, 8, 9], dtype=np.uint64)
    arrivals = np.array([k * 1_000_000 + 300_000 for k in (0, 1, 2, 3)]
                        + [3_900_000, 4_950_000, 5, 6_300_000, 7_300_000, 8_300_000,
                           9_300_000], dtype=np.int64)
    timing.answered(seqs[:4], arrivals[:4])
    timing.answered(seqs[4:], arrivals[4:])
    s = timing.summary(PERIOD, missed=1, overruns=0)
    assert s['samples'] == 10 and s['answered'] == 9
    assert s['on_time_fraction'] == pytest.approx(8 / 10)        # 950 us > one period
    assert s['latency_us']['p50'] == pytest.approx(300.0)
    assert s['latency_us']['max'] == pytest.approx(950.0)
    assert s['rate_hz'] == pytest.approx(1000.0)


class FakeChannel:
    """A delta_runtime.rt.Channel stand-in: commands in `latest`, a thread that can die."""

    def __init__(self) -> None:
        self.view = rt.record(rt.COMMAND_DTYPE)
        self.count = 0
        self.thread_alive = True
        self.error = ''
        self.bad_size = False

    def put(self, seq: int, torque=(0.1, 0.2, 0.3)) -> None:
        self.view['seq'] = seq
        self.view['servo_torque'] = torque
        self.count += 1

    def latest(self) -> tuple[int, int]:
        if self.bad_size:
            raise rt.RtError('hardware/command: message of 60 bytes, expected 56')
        return (1, self.count) if self.count else (0, 0)

    def wait_seq(self, want: int, timeout_s: float) -> bool:
        if not self.thread_alive:
            return False                       # as the C side: at once when dead
        time.sleep(timeout_s)
        return False


class Logger:
    def __init__(self) -> None:
        self.errors: list[str] = []

    def error(self, text: str) -> None:
        self.errors.append(text)


def test_a_dead_c_thread_is_logged_once_and_the_board_goes_stale_safe() -> None:
    channel, log = FakeChannel(), Logger()
    commands = CommandInput(channel, log, lambda: False)
    board = plant.SimulatedServoBoard(P, plant.SimConfig(stale_samples=5))
    board.arm()
    sample = board.measure()
    for _ in range(20):                         # a controller answering every sample
        channel.put(sample.seq, (0.01, 0.0, 0.0))
        command = commands.newest()
        assert command is not None and command.seq == sample.seq
        board.submit(command)
        sample = board.step()
        assert command is not None and commands.newest() is None   # nothing new since
    assert not sample.status & plant.STATUS_SAFE_STATE
    channel.thread_alive, channel.error = False, 'rcl_wait: boom'   # no command from now on
    statuses = []
    for _ in range(10):
        assert commands.newest() is None
        sample = board.step()
        statuses.append(sample.status)
    assert commands.failed
    assert len(log.errors) == 1 and 'rcl_wait: boom' in log.errors[0]
    # The command answering k-1 drives [t_k, t_k+1]; it is stale after 5 samples.
    assert statuses[-1] & plant.STATUS_STALE and statuses[-1] & plant.STATUS_SAFE_STATE
    channel.thread_alive = True                 # even if it came back: failed stays failed
    channel.put(sample.seq)
    assert commands.newest() is None


def test_after_a_c_failure_a_lockstep_wait_lasts_its_timeout_and_stops_on_request() -> None:
    channel, log = FakeChannel(), Logger()
    channel.thread_alive = False
    commands = CommandInput(channel, log, lambda: False)
    stop = threading.Event()
    t0 = time.monotonic()
    assert not commands.wait(5, 0.12, stop)
    assert 0.11 < time.monotonic() - t0 < 1.0, 'a wait on a dead channel must not spin'
    assert commands.failed and len(log.errors) == 1
    stop.set()
    t0 = time.monotonic()
    assert not commands.wait(5, 10.0, stop)
    assert time.monotonic() - t0 < 0.1


def test_no_error_is_logged_for_a_c_thread_ending_at_shutdown() -> None:
    channel, log = FakeChannel(), Logger()
    channel.thread_alive = False
    commands = CommandInput(channel, log, lambda: True)
    assert commands.newest() is None
    assert not commands.failed and not log.errors


def test_a_command_of_the_wrong_size_is_never_applied() -> None:
    channel, log = FakeChannel(), Logger()
    commands = CommandInput(channel, log, lambda: False)
    channel.put(3)
    channel.bad_size = True
    assert commands.newest() is None and commands.newest() is None
    assert len(log.errors) == 1 and 'expected 56' in log.errors[0]
    channel.bad_size = False
    channel.put(4)
    command = commands.newest()
    assert command is not None and command.seq == 4


def test_a_latched_command_is_decoded_once_and_a_wrong_size_is_never_applied() -> None:
    # What clock:=c hands over at each tick: the latched bytes, their length, the count.
    channel, log = FakeChannel(), Logger()
    commands = CommandInput(channel, log, lambda: False)
    view = rt.record(rt.COMMAND_DTYPE)
    assert commands.latched(view, 0, 0) is None and not log.errors     # none arrived yet
    view['seq'], view['servo_torque'] = 7, (0.5, -0.25, 1.0)
    command = commands.latched(view, 56, 1)
    assert command is not None and command.seq == 7
    assert command.torque == (0.5, -0.25, 1.0)
    assert commands.latched(view, 56, 1) is None                       # nothing new since
    assert commands.latched(view, 60, 2) is None and commands.latched(view, 60, 3) is None
    assert len(log.errors) == 1 and '60 bytes, expected 56' in log.errors[0]
    view['encapsulation'] = 0x01000000                                 # big-endian CDR
    assert commands.latched(view, 56, 4) is None and len(log.errors) == 1   # same run
    view['encapsulation'], view['seq'] = rt.CDR_LE, 9
    command = commands.latched(view, 56, 5)
    assert command is not None and command.seq == 9
    channel.thread_alive, channel.error = False, 'rcl_take: boom'
    assert commands.latched(view, 56, 5) is None and commands.failed
    assert len(log.errors) == 2 and 'rcl_take: boom' in log.errors[1]
    assert commands.latched(view, 56, 6) is None                       # failed stays failed


# --- the graph ------------------------------------------------------------------------
class Responder:
    """Answer each hardware/state with a command echoing it (own node, own thread).

    The torque is a small seq-dependent pattern on top of gravity compensation (updated
    every 20 samples, so that Python answers within a period most of the time), NaN at
    seq % CYCLE == NAN_PHASE and +-20 N m (over the peak) at OVER_PHASE. Records every
    sample received and every command sent.
    """

    def __init__(self) -> None:
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        from delta_control import kinematics as kin
        from delta_control.control import gravity_compensation
        from delta_runtime import topics

        self.kin, self.gravity = kin, gravity_compensation
        self.node = Node('sim_rt_responder', namespace=topics.NAMESPACE)
        self.pub = self.node.create_publisher(HardwareCommand, topics.HARDWARE_COMMAND,
                                              topics.LOOP_QOS)
        self.node.create_subscription(HardwareState, topics.HARDWARE_STATE, self._on,
                                      topics.LOOP_QOS)
        self.samples: dict[int, tuple[int, tuple, int]] = {}   # seq -> status, torque, missed
        self.sent: dict[int, tuple[float, float, float]] = {}
        self.velocity: dict[int, tuple[float, float, float]] = {}
        self._q = kin.inverse_kinematics(kin.HOME_POSITION, P)
        self._g: Optional[np.ndarray] = None
        self._cmd = HardwareCommand()
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._stop = threading.Event()
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def _on(self, msg: HardwareState) -> None:
        k = int(msg.seq)
        self.samples[k] = (int(msg.status), tuple(msg.servo_torque), int(msg.missed_commands))
        self.velocity[k] = tuple(msg.servo_velocity)
        if k % 20 == 0 or self._g is None:     # light enough to answer in time mostly
            q, _ = self.kin.forward_kinematics(np.asarray(msg.servo_angle), P,
                                               self._q[self.kin.X_INDEX])
            self._q, self._g = q, self.gravity(q, P)
        tau = self._g + np.array([1e-3 * (k % 7), -1e-3 * (k % 5), 0.0])
        if k % CYCLE == NAN_PHASE:
            tau = np.array([float('nan'), 0.0, 0.0])
        elif k % CYCLE == OVER_PHASE:
            tau = np.array([20.0, -20.0, tau[2]])
        self._cmd.seq = msg.seq
        self._cmd.stamp = msg.stamp
        self._cmd.servo_torque = tau
        self.pub.publish(self._cmd)
        self.sent[k] = (float(tau[0]), float(tau[1]), float(tau[2]))

    @property
    def last(self) -> int:
        return max(self.samples) if self.samples else -1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


@pytest.fixture
def responder(rclpy_context):
    r = Responder()
    yield r
    r.close()


def clamp(torque) -> tuple[float, ...]:
    return tuple(min(PEAK, max(-PEAK, t)) for t in torque)


def start_sim(launcher, tmp_path, mode: str, wrap: tuple[str, ...] = (), **params):
    stats = tmp_path / f'stats_{mode}.json'
    args = []
    for key, value in {'mode': mode, 'world': 'none', 'arm_on_start': True,
                       'stats_file': str(stats), **params}.items():
        text = str(value).lower() if isinstance(value, bool) else str(value)
        args += ['-p', f'{key}:={text}']
    argv = [*wrap, str(installed_executable('delta_hw', 'sim_hardware')), '--ros-args', *args]
    return launcher.spawn(argv, 'sim_hardware'), stats


def wait_until(predicate, timeout: float, sim) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not predicate():
        assert sim.alive(), f'sim_hardware exited:\n{sim.output()[-3000:]}'
        time.sleep(0.05)
    assert predicate(), f'timed out; sim_hardware said:\n{sim.output()[-3000:]}'


def stop_cleanly(sim, sig: int = signal.SIGINT) -> float:
    """Send sig, require an exit with code 0 within 2 s; return how long it took."""
    t0 = time.monotonic()
    sim.signal(sig)
    try:
        rc = sim.popen.wait(timeout=2.0)
    except Exception:  # noqa: BLE001 - reported below
        rc = None
    took = time.monotonic() - t0
    assert rc == 0, f'{signal.Signals(sig).name}: exit {rc} after {took:.2f} s\n{sim.output()}'
    assert 'Traceback' not in sim.output(), sim.output()
    return took


def applied_ok(r: Responder, k: int) -> Optional[bool]:
    """Whether sample k+2 reports the command answering k as applied, clamped.

    None when that cannot be judged: a sample not received, a miss at the decision after
    k+1 (an older command held), or a NaN/over-limit command involved.
    """
    need = (k, k + 1, k + 2)
    if not all(j in r.samples for j in need[1:]) or k not in r.sent or k + 1 not in r.sent:
        return None
    if any(j % CYCLE in (NAN_PHASE, OVER_PHASE) for j in need):
        return None
    status, torque, missed = r.samples[k + 2]
    if missed != r.samples[k + 1][2] or status & plant.STATUS_SAFE_STATE:
        return None
    return bool(np.allclose(torque, clamp(r.sent[k]), rtol=0, atol=1e-12))


def check_nan_and_clamp(r: Responder, exact: bool) -> int:
    """Check every judged NaN and over-limit event; return how many NaN events were judged."""
    judged = 0
    for k in sorted(r.sent):
        if not all(j in r.samples for j in (k + 1, k + 2, k + 3)):
            continue
        no_miss = r.samples[k + 2][2] == r.samples[k + 1][2]
        if not (exact or no_miss):
            continue
        status, torque, _ = r.samples[k + 2]

        if k % CYCLE == NAN_PHASE:
            judged += 1
            assert status & plant.STATUS_SAFE_STATE and status & plant.STATUS_BAD_COMMAND, (
                f'NaN command answering {k}: sample {k + 2} status {status}')
            if exact and k - 1 in r.sent:
                # The command is not applied: the servo lock of a stop holds the pose of
                # sample k + 1 with the torque applied last (the clamped answer to k - 1) as
                # feed-forward, minus lock_damping * velocity (the pose moves within the
                # interval: the spring's share is bounded by lock_stiffness * |v| * period).
                # In realtime the interval's motion depends on earlier misses: status only.
                v = np.asarray(r.velocity[k + 1])
                np.testing.assert_allclose(torque, np.asarray(clamp(r.sent[k - 1])) - LOCK_D * v,
                                           rtol=0, atol=LOCK_K * float(np.max(np.abs(v))) * PERIOD
                                           + 1e-3)
                assert not r.samples[k + 3][0] & plant.STATUS_SAFE_STATE
        elif k % CYCLE == OVER_PHASE:
            assert status & plant.STATUS_CLAMPED, f'sample {k + 2} status {status}'
            np.testing.assert_allclose(torque[:2], [PEAK, -PEAK], rtol=0, atol=1e-12)
    return judged


@pytest.mark.ros
@pytest.mark.parametrize('clock', ['c', 'reference'])
def test_lockstep_applies_every_command_and_stops_on_sigint(
        launcher, tmp_path, responder, clock) -> None:
    sim, stats = start_sim(launcher, tmp_path, 'lockstep', lockstep_timeout=0.5, clock=clock)
    # Lockstep runs at speed only once the answers come: 2 NaN cycles in the window.
    wait_until(lambda: responder.last > min(responder.samples, default=0) + 3 * CYCLE, 90.0,
               sim)
    took = stop_cleanly(sim)
    judged = [applied_ok(responder, k) for k in sorted(responder.sent)]
    assert judged.count(True) > 2 * CYCLE and judged.count(False) == 0, (
        f'{judged.count(False)} samples did not report the command answering 2 before')
    assert check_nan_and_clamp(responder, exact=True) >= 2
    summary = json.loads(stats.read_text())
    assert summary['mode'] == 'lockstep' and summary['samples'] > 3 * CYCLE
    # Every sample once the responder is up is answered (the sim waits for the answer).
    assert summary['answered'] >= summary['samples'] - min(responder.samples) - 2
    assert summary['commands_received'] >= summary['answered']
    assert 0.0 < summary['latency_us']['p50'] < 0.5e6
    assert not summary['command_path_failed']
    assert summary['command_take_errors'] == 0
    assert summary['clock'] == clock
    assert took < 2.0


@pytest.mark.ros
@pytest.mark.parametrize('clock', ['c', 'reference'])
def test_realtime_applies_commands_reports_latency_and_stops_on_sigterm(
        launcher, tmp_path, responder, clock) -> None:
    sim, stats = start_sim(launcher, tmp_path, 'realtime', clock=clock)
    wait_until(lambda: len(responder.sent) > 50, 60.0, sim)
    first = min(responder.sent)
    wait_until(lambda: responder.last > first + 3 * CYCLE + 10, 30.0, sim)
    stop_cleanly(sim, signal.SIGTERM)
    judged = [applied_ok(responder, k) for k in sorted(responder.sent)]
    # How many can be judged depends on the load (misses are not judged): at least 100.
    assert judged.count(True) > 100, f'{judged.count(True)} judged samples'
    assert judged.count(False) == 0
    check_nan_and_clamp(responder, exact=False)
    summary = json.loads(stats.read_text())
    assert summary['mode'] == 'realtime' and summary['clock'] == clock
    # No timing thresholds (a loaded machine is slower); but the clock never runs fast.
    assert 0.0 < summary['rate_hz'] <= 1100.0 * 1.01, summary
    assert 0 < summary['answered'] <= summary['samples'], summary
    lat = summary['latency_us']
    assert 0.0 < lat['p50'] <= lat['p99'] <= lat['max'], lat
    assert math.isfinite(summary['on_time_fraction'])


@pytest.mark.ros
def test_a_refused_clock_priority_is_a_warning_and_the_sim_runs_on(
        launcher, tmp_path, responder) -> None:
    # Without CAP_SYS_NICE (and with RLIMIT_RTPRIO 0) the kernel refuses SCHED_FIFO.
    sim, stats = start_sim(launcher, tmp_path, 'lockstep',
                           wrap=('setpriv', '--bounding-set', '-sys_nice'), clock_priority=10,
                           lockstep_timeout=0.5)
    wait_until(lambda: len(responder.sent) > 200, 90.0, sim)
    stop_cleanly(sim)
    out = sim.output()
    assert 'refused SCHED_FIFO for the clock thread' in out, out
    assert 'refused SCHED_FIFO for the C clock thread' in out, out
    assert json.loads(stats.read_text())['answered'] > 100
