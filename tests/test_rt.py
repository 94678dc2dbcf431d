"""delta_runtime.rt: the C take/publish path and its CDR layouts, against rclpy itself."""

from __future__ import annotations

import ctypes
import threading
import time
from typing import TypeVar

from harness import spin_until
import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402

from delta_msgs.msg import HardwareCommand, HardwareState  # noqa: E402
from delta_runtime import rt, topics  # noqa: E402
from delta_runtime.hot_path import OutsideExecutor  # noqa: E402

Message = TypeVar('Message', HardwareState, HardwareCommand)


def _stamped(msg: Message, seq: int, rng: np.random.Generator) -> Message:
    """Set the header both loop messages have, seq and a random stamp; return the message."""
    msg.seq = seq
    msg.stamp.sec = int(rng.integers(0, 2**31 - 1))
    msg.stamp.nanosec = int(rng.integers(0, 10**9))
    return msg


def _state(seq: int, rng: np.random.Generator) -> HardwareState:
    m = _stamped(HardwareState(), seq, rng)
    m.servo_angle = rng.normal(size=3).tolist()
    m.servo_velocity = rng.normal(size=3).tolist()
    m.servo_torque = rng.normal(size=3).tolist()
    m.finger_position = float(rng.uniform(0, 0.05))
    m.finger_velocity = float(rng.normal())
    m.tactile_force = rng.uniform(0, 5, size=2).tolist()
    m.status = int(rng.integers(0, 256))
    m.missed_commands = int(rng.integers(0, 2**32 - 1))
    return m


def _command(seq: int, rng: np.random.Generator) -> HardwareCommand:
    c = _stamped(HardwareCommand(), seq, rng)
    c.servo_torque = rng.normal(size=3).tolist()
    c.finger_velocity = float(rng.normal())
    c.flags = int(rng.integers(0, 2))
    return c


def _same_state(rec: np.ndarray, m: HardwareState) -> bool:
    return bool(rec['seq'] == m.seq and rec['sec'] == m.stamp.sec
                and rec['nanosec'] == m.stamp.nanosec
                and np.array_equal(rec['servo_angle'], m.servo_angle)
                and np.array_equal(rec['servo_velocity'], m.servo_velocity)
                and np.array_equal(rec['servo_torque'], m.servo_torque)
                and rec['finger_position'] == m.finger_position
                and rec['finger_velocity'] == m.finger_velocity
                and np.array_equal(rec['tactile_force'], m.tactile_force)
                and rec['status'] == m.status and rec['missed_commands'] == m.missed_commands)


def test_cdr_layouts_match_rclpy_serialization() -> None:
    rng = np.random.default_rng(1)
    for seq in (0, 1, 2**40 + 3, 2**64 - 1):
        m = _state(seq, rng)
        data = serialize_message(m)
        # rclpy may append non-CDR bytes that vary per run: compare the prefix.
        rec = np.frombuffer(data[:rt.STATE_DTYPE.itemsize], dtype=rt.STATE_DTYPE)[0]
        assert rec['encapsulation'] == rt.CDR_LE
        assert _same_state(rec, m)
        ours = rt.record(rt.STATE_DTYPE)
        ours[0] = rec
        back = deserialize_message(ours.tobytes(), HardwareState)
        assert back == m

        c = _command(seq, rng)
        data = serialize_message(c)
        crec = rt.record(rt.COMMAND_DTYPE)
        crec['seq'] = c.seq
        crec['sec'] = c.stamp.sec
        crec['nanosec'] = c.stamp.nanosec
        crec['servo_torque'][0] = c.servo_torque
        crec['finger_velocity'] = c.finger_velocity
        crec['flags'] = c.flags
        assert crec.tobytes() == data[:rt.COMMAND_DTYPE.itemsize]
        assert deserialize_message(crec.tobytes(), HardwareCommand) == c


def test_the_struct_codecs_write_the_bytes_rclpy_serializes() -> None:
    rng = np.random.default_rng(2)
    for seq in (0, 7, 2**64 - 1):
        m = _state(seq, rng)
        packed = rt.STATE_STRUCT.pack(
            rt.CDR_LE, m.seq, m.stamp.sec, m.stamp.nanosec, *m.servo_angle, *m.servo_velocity,
            *m.servo_torque, m.finger_position, m.finger_velocity, *m.tactile_force, m.status,
            m.missed_commands)
        assert packed == serialize_message(m)[:rt.STATE_STRUCT.size]
        c = _command(seq, rng)
        packed = rt.COMMAND_STRUCT.pack(rt.CDR_LE, c.seq, c.stamp.sec, c.stamp.nanosec,
                                        *c.servo_torque, c.finger_velocity, c.flags)
        assert packed == serialize_message(c)[:rt.COMMAND_STRUCT.size]
        assert rt.SEQ_OFFSET + rt.ECHO_LEN == rt.field_offset(rt.COMMAND_DTYPE, 'servo_torque')


def test_the_c_librarys_layout_constants_agree_and_a_disagreement_is_named() -> None:
    rt.check_c_layout(rt.library())     # library() checks too: this names what it compares

    class Skewed:
        @staticmethod
        def rt_cdr_layout(which: int) -> int:
            return rt.library().rt_cdr_layout(which) + (8 if which == 1 else 0)

    with pytest.raises(rt.RtError, match='echo length: C 24, Python 16'):
        rt.check_c_layout(Skewed())


def _endpoints(node, msg_type, topic):
    pub = node.create_publisher(msg_type, topic, topics.LOOP_QOS)
    sub = node.create_subscription(msg_type, topic, lambda _m: None, topics.LOOP_QOS,
                                   callback_group=OutsideExecutor())
    deadline = time.monotonic() + 10.0
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert pub.get_subscription_count() >= 1, 'publisher and subscription never matched'
    time.sleep(0.2)     # matched on one side; give the other side a moment too
    return pub, sub


def test_next_takes_what_rclpy_published(ros_node) -> None:
    pub, sub = _endpoints(ros_node, HardwareState, 'rt_test/state')
    ch = rt.Channel(ros_node, sub, rt.STATE_DTYPE)
    try:
        assert ch.next(0.05) == 0           # nothing yet: a timeout, not an error
        rng = np.random.default_rng(2)
        for seq in range(3):
            m = _state(seq, rng)
            before = time.monotonic_ns()
            pub.publish(m)
            arrival = ch.next(2.0)
            assert before <= arrival <= time.monotonic_ns()
            assert _same_state(ch.view[0], m)
    finally:
        ch.close()
        ch.close()                          # idempotent
    with pytest.raises(rt.RtError, match='closed'):
        ch.next(0.01)


def test_raw_publish_reaches_an_rclpy_subscription(ros_node) -> None:
    got: list[HardwareCommand] = []
    pub = ros_node.create_publisher(HardwareCommand, 'rt_test/cmd', topics.LOOP_QOS)
    ros_node.create_subscription(HardwareCommand, 'rt_test/cmd', got.append, topics.LOOP_QOS)
    assert spin_until(ros_node, lambda: pub.get_subscription_count() > 0, 10.0)
    raw = rt.RawPublisher(pub)
    rec = rt.record(rt.COMMAND_DTYPE)
    rec['seq'] = 42
    rec['servo_torque'][0] = (0.5, -1.25, 7.0)
    rec['finger_velocity'] = -0.02
    rec['flags'] = HardwareCommand.FLAG_REQUEST_SAFE_STATE

    def received() -> bool:
        raw.publish(rec)
        return bool(got)

    assert spin_until(ros_node, received, 10.0)
    c = got[-1]
    assert c.seq == 42 and list(c.servo_torque) == [0.5, -1.25, 7.0]
    assert c.finger_velocity == -0.02 and c.flags == HardwareCommand.FLAG_REQUEST_SAFE_STATE


def test_thread_mode_keeps_the_newest_and_logs_every_arrival(ros_node) -> None:
    pub, sub = _endpoints(ros_node, HardwareCommand, 'rt_test/thread')
    ch = rt.Channel(ros_node, sub, rt.COMMAND_DTYPE)
    try:
        assert ch.latest() == (0, 0)
        ch.start_thread()
        assert ch.thread_alive and ch.thread_priority == 0
        rng = np.random.default_rng(3)
        sent = []
        for seq in range(1, 6):
            c = _command(seq, rng)
            sent.append(c)
            pub.publish(c)
            assert ch.wait_seq(seq, 2.0), f'command {seq} never arrived'
        assert not ch.wait_seq(100, 0.05)   # a timeout, returned in time
        arrival, count = ch.latest()
        assert count == 5 and arrival > 0
        assert int(ch.view[0]['seq']) == 5
        assert list(ch.view[0]['servo_torque']) == list(sent[-1].servo_torque)
        seqs, times = ch.drain()
        assert seqs.tolist() == [1, 2, 3, 4, 5]
        assert np.all(np.diff(times) >= 0) and times[-1] == arrival
        assert ch.drain()[0].size == 0      # drained
        assert ch.log_dropped == 0
        # A limit (what a clock sets at each tick): a later seq is dropped and counted.
        ch.set_seq_limit(6)
        for n, seq in enumerate((7, 2**64 - 1), 1):   # one at a time: the QoS keeps one
            pub.publish(_command(seq, rng))
            deadline = time.monotonic() + 2.0
            while ch.ahead < n and time.monotonic() < deadline:
                time.sleep(0.01)
            assert ch.ahead == n, f'{seq} was not dropped'
        assert ch.latest()[1] == 5 and int(ch.view[0]['seq']) == 5
        pub.publish(_command(6, rng))
        assert ch.wait_seq(6, 2.0)
        assert ch.drain()[0].tolist() == [6]
    finally:
        ch.close()
    assert ch._handle is None


def test_listener_mode_takes_in_the_middlewares_thread_and_runs_the_handler(ros_node) -> None:
    pub, sub = _endpoints(ros_node, HardwareCommand, 'rt_test/listen')
    ch = rt.Channel(ros_node, sub, rt.COMMAND_DTYPE)
    seen: list[tuple[int, int, int]] = []

    def handler(_user, buf, length, arrival_ns) -> None:
        rt.keep_thread_state()
        seq = int(np.frombuffer(ctypes.string_at(buf, length), dtype=rt.COMMAND_DTYPE)[0]['seq'])
        seen.append((seq, arrival_ns, threading.get_ident()))

    keep = rt.HANDLER(handler)
    try:
        assert ch.next_listened(0.02) == 0              # nothing yet: a timeout
        ch.listen(keep)
        with pytest.raises(rt.RtError, match='already has a reader'):
            ch.start_thread()
        rng = np.random.default_rng(4)
        sent = []
        for seq in range(1, 6):
            c = _command(seq, rng)
            sent.append(c)
            before = time.monotonic_ns()
            pub.publish(c)
            assert ch.wait_seq(seq, 2.0), f'command {seq} never arrived'
            arrival = ch.next_listened(1.0)
            assert before <= arrival <= time.monotonic_ns()
            assert int(ch.view[0]['seq']) == seq
        assert ch.next_listened(0.02) == 0              # each message is handed out once
        assert list(ch.view[0]['servo_torque']) == list(sent[-1].servo_torque)
        deadline = time.monotonic() + 2.0
        while len(seen) < 5 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert [s[0] for s in seen] == [1, 2, 3, 4, 5]
        # (Which thread ran it is the middleware's choice: within one process Fast DDS
        # delivers in the publishing thread, across processes in its receive thread.)
        seqs, times = ch.drain()
        assert seqs.tolist() == [1, 2, 3, 4, 5] and times.tolist() == [s[1] for s in seen]
        assert ch.listen_errors == 0
    finally:
        ch.close()
    # After close no callback runs: a message now reaches nobody, nothing crashes.
    pub.publish(_command(99, np.random.default_rng(5)))
    time.sleep(0.2)
    assert [s[0] for s in seen] == [1, 2, 3, 4, 5]


def test_a_message_of_the_wrong_layout_is_an_error_naming_the_sizes(ros_node) -> None:
    pub, sub = _endpoints(ros_node, HardwareState, 'rt_test/size')
    ch = rt.Channel(ros_node, sub, rt.COMMAND_DTYPE)    # wrong layout for this topic
    try:
        pub.publish(HardwareState())
        with pytest.raises(rt.RtError, match='132 bytes, expected 56'):
            ch.next(2.0)
    finally:
        ch.close()


@pytest.mark.parametrize('path', ['rt', 'rt_listen', 'rt_inline', 'rt_c', 'c_clock', 'rclpy',
                                  'udp'])
def test_transport_floor_benchmark_answers_samples(path: str, tmp_path) -> None:
    """The loop benchmark's baseline runs and measures (no timing asserted: shared machine)."""
    from delta_bringup.bench_loop import transport_floor

    result = transport_floor(path, 2.0, tmp_path)
    assert 'error' not in result, result.get('error')
    assert result['path'] == path and result['samples'] == 2200
    assert result['answered_fraction'] > 0.5          # the echo answered most samples
    assert 0.0 <= result['on_time_fraction'] <= result['answered_fraction']
    lat = result['latency_us']
    assert 0.0 < lat['p50'] <= lat['p99'] <= lat['max']


def test_the_simulator_answered_by_the_c_echo_runs_and_measures(tmp_path) -> None:
    """The benchmark's bound (sim_hardware + a controller that costs nothing) runs."""
    from delta_bringup.bench_loop import sim_with_c_echo

    result = sim_with_c_echo(3.0, tmp_path)
    assert 'error' not in result, result
    assert result['mode'] == 'realtime' and result['samples'] > 1000
    assert 0 < result['answered'] <= result['samples']
    assert 0.0 <= result['on_time_fraction'] <= 1.0
    assert result['command_take_errors'] == 0


# --- rt.Clock: the loop's clock in C ----------------------------------------------------
def _clock_rig(node, name: str):
    """Return a clock's state publisher, a C thread observing it, and a command topic."""
    spub, ssub = _endpoints(node, HardwareState, f'rt_test/{name}_state')
    cpub, csub = _endpoints(node, HardwareCommand, f'rt_test/{name}_cmd')
    seen = rt.Channel(node, ssub, rt.STATE_DTYPE)
    seen.start_thread()
    commands = rt.Channel(node, csub, rt.COMMAND_DTYPE)
    commands.listen()
    return spub, cpub, seen, commands


def _sample(seq: int) -> np.ndarray:
    rec = rt.record(rt.STATE_DTYPE)
    rec['seq'] = seq
    rec['servo_angle'][0] = (0.1 * seq, -0.2, 0.3)
    return rec


def _observed(seen: rt.Channel, last: int) -> list[int]:
    assert seen.wait_seq(last, 2.0), f'sample {last} never arrived'
    return seen.drain()[0].tolist()


def _assert_seen_in_order(got: list[int], first: int, last: int) -> None:
    """Check what a subscriber saw of samples first..last: the last, none twice or out of order.

    The loop's QoS keeps the last sample only: a tick may overwrite one before a slow
    observer takes it (the clock's own log is the exact record of what was published).
    """
    assert got and got[-1] == last, got
    assert got == sorted(set(got)) and set(got) <= set(range(first, last + 1)), got


def test_clock_publishes_each_handed_over_sample_once_and_latches_the_newest_command(
        ros_node) -> None:
    spub, cpub, seen, commands = _clock_rig(ros_node, 'clock_rt')
    period = 0.002
    clock = rt.Clock(spub, commands, rt.STATE_DTYPE, period)
    try:
        assert clock.submit(_sample(0))
        assert not clock.submit(_sample(99)), 'a second sample before the tick is refused'
        assert clock.wait_tick(0.05) is None, 'no tick before start'
        clock.start()
        seq, t0, _, length, count = clock.wait_tick(2.0)
        assert (seq, length, count) == (0, 0, 0)        # no command had arrived
        assert _observed(seen, 0) == [0]
        rng = np.random.default_rng(6)
        sent = _command(0, rng)
        cpub.publish(sent)
        assert commands.wait_seq(0, 2.0)
        # Not handed a sample, the clock publishes nothing (and never the last one again).
        assert clock.wait_tick(0.05) is None
        assert seen.drain()[0].size == 0
        assert clock.submit(_sample(1))
        seq, t1, late, length, count = clock.wait_tick(2.0)
        assert (seq, length, count) == (1, rt.COMMAND_DTYPE.itemsize, 1)
        latched = clock.command[0]
        assert int(latched['seq']) == 0
        assert list(latched['servo_torque']) == list(sent.servo_torque)
        # Handed over 50 ms after its deadline: late by about that, an overrun and (max_lag
        # 0) a slip, and the deadlines restart from then.
        assert late > 0.04e9 and t1 - t0 > 0.04e9
        for k in range(2, 40):
            cpub.publish(_command(k - 1, rng))
            assert clock.submit(_sample(k))
            tick = clock.wait_tick(2.0)
            assert tick is not None and tick[0] == k
        seqs, times = clock.drain()
        assert seqs.tolist() == list(range(40))     # each published once, in order
        _assert_seen_in_order(_observed(seen, 39), 1, 39)
        seen.latest()                                   # the newest into seen.view
        assert float(seen.view[0]['servo_angle'][0]) == 0.1 * 39   # the bytes handed over
        # Never faster than the period: ticks 1..39 span at least 38 periods.
        assert times[39] - times[1] >= 38 * period * 1e9 - 1e5, np.diff(times)
        counts = clock.counts()
        assert counts['ticks'] == 40 and counts['publish_errors'] == 0
        assert counts['overruns'] >= 1 and counts['slips'] >= 1 and counts['running'] == 1
        assert counts['worst_late_ns'] >= late
    finally:
        clock.close()
        clock.close()                                   # idempotent
        seen.close()
        commands.close()
    with pytest.raises(rt.RtError, match='closed'):
        clock.submit(_sample(41))


def test_lockstep_clock_ticks_on_the_command_echoing_the_last_sample(ros_node) -> None:
    spub, cpub, seen, commands = _clock_rig(ros_node, 'clock_ls')
    clock = rt.Clock(spub, commands, rt.STATE_DTYPE, 1e-3, lockstep=True, wait_s=0.3)
    rng = np.random.default_rng(7)
    try:
        assert clock.submit(_sample(0))
        clock.start()
        assert clock.wait_tick(2.0)[0] == 0             # the first sample waits for nothing
        assert clock.submit(_sample(1))
        # No answer to sample 0: sample 1 waits the whole wait_s (0.3 s), then goes out.
        assert clock.wait_tick(0.1) is None
        tick = clock.wait_tick(2.0)
        assert tick is not None and tick[0] == 1 and tick[3] == 0
        assert clock.counts()['lockstep_timeouts'] == 1
        for k in range(2, 30):                         # answered: no more timeouts
            cpub.publish(_command(k - 1, rng))
            assert clock.submit(_sample(k))
            seq, _, late, length, _ = clock.wait_tick(2.0)
            assert seq == k and late == 0 and length == rt.COMMAND_DTYPE.itemsize
            assert int(clock.command[0]['seq']) == k - 1   # the answer it waited for
        # An answer to an older sample does not release the next one.
        cpub.publish(_command(5, rng))
        assert clock.submit(_sample(30))
        assert clock.wait_tick(0.1) is None
        cpub.publish(_command(29, rng))
        assert clock.wait_tick(2.0)[0] == 30
        # A forged seq from the future arriving after the real answer and before the tick
        # neither becomes the newest nor holds the tick back: it is dropped and counted.
        cpub.publish(_command(30, rng))
        assert commands.wait_seq(30, 2.0)
        cpub.publish(_command(2**64 - 1, rng))
        deadline = time.monotonic() + 2.0
        while commands.ahead < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert commands.ahead == 1 and int(commands.latest()[1]) > 0
        assert clock.submit(_sample(31))
        tick = clock.wait_tick(0.2)                    # at once, not after wait_s
        assert tick is not None and tick[0] == 31
        assert int(clock.command[0]['seq']) == 30      # the real answer was latched
        assert clock.counts()['lockstep_timeouts'] == 1
        assert clock.drain()[0].tolist() == list(range(32))     # each published once
        _assert_seen_in_order(_observed(seen, 31), 0, 31)
    finally:
        clock.close()
        seen.close()
        commands.close()


def test_an_auto_seq_clock_ticks_alone_and_stops(ros_node) -> None:
    spub, _cpub, seen, commands = _clock_rig(ros_node, 'clock_auto')
    clock = rt.Clock(spub, None, rt.STATE_DTYPE, 1e-3, auto_seq=True)
    try:
        assert clock.submit(_sample(1000))
        clock.start()
        assert seen.wait_seq(1050, 5.0)
        clock.stop()
        assert clock.wait_tick(0.05) is not None        # the newest tick, once
        assert clock.wait_tick(0.05) is None            # stopped: nothing more
        seqs = clock.drain()[0]
        assert seqs[0] == 1000 and np.all(np.diff(seqs.astype(np.int64)) == 1)
        assert clock.counts()['running'] == 0
    finally:
        clock.close()
        seen.close()
        commands.close()


def test_a_clock_refuses_what_it_cannot_run(ros_node) -> None:
    pub = ros_node.create_publisher(HardwareState, 'rt_test/clock_bad', topics.LOOP_QOS)
    with pytest.raises(rt.RtError, match='period 0'):
        rt.Clock(pub, None, rt.STATE_DTYPE, 0.0)
    with pytest.raises(rt.RtError, match='lockstep True with channel False'):
        rt.Clock(pub, None, rt.STATE_DTYPE, 1e-3, lockstep=True)
    clock = rt.Clock(pub, None, rt.STATE_DTYPE, 1e-3)
    try:
        with pytest.raises(rt.RtError, match='sample of 4 bytes'):
            clock.submit(np.zeros(4, dtype=np.uint8))
        clock.start()
        with pytest.raises(rt.RtError, match='already started'):
            clock.start()
    finally:
        clock.close()


def test_the_stall_probe_counts_gaps_per_cpu() -> None:
    """The benchmark's machine floor runs on every CPU and reports consistent numbers."""
    import os

    result = rt.stall_probe(0.2)
    assert [r['cpu'] for r in result] == sorted(os.sched_getaffinity(0))
    for r in result:
        counts = [r[f'gaps_over_{t}us'] for t in rt.STALL_THRESHOLDS_US]
        assert counts == sorted(counts, reverse=True), r     # longer gaps are fewer
        assert 0.0 <= r['stalled_fraction'] <= 1.0 and r['worst_ms'] >= 0.0
        assert (r['worst_ms'] * 1e3 > rt.STALL_THRESHOLDS_US[-1]) == (counts[-1] > 0), r
