"""The two-host harness without namespaces: the relay's impairments, the measurements."""

import json
import math
import socket
import threading
import time
from typing import Any

import pytest

from delta_bringup import netns, twohost, udp_proxy
from delta_control import kinematics
from delta_control.model import DeltaParams
from delta_runtime.shutdown import StopSignals

ACTIVE = twohost.ARMED | 1024
STALE = twohost.ARMED | twohost.SAFE_STATE | twohost.COMMAND_STALE | twohost.COMMAND_MISSED


def _servo_angles(z: float) -> list[float]:
    q = kinematics.inverse_kinematics([0.0, 0.0, z], DeltaParams())
    return [float(v) for v in kinematics.split_xy(q)[1]]


Q_HOME, Q_LOW = _servo_angles(0.45), _servo_angles(0.50)


def _sample(seq: int, flags: int, angles: list[float], session: int = 7,
            torques: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> dict[str, Any]:
    return {'t_ns': 1_000_000 * seq, 'seq': seq, 'session': session, 'flags': flags,
            'angles': angles, 'torques': list(torques), 'missed': 0}


def test_analyse_tap_counts_from_the_first_missed_command_to_a_lasting_safe_state() -> None:
    # Driven to seq 199 (one stray stale sample at 150), the fault at 200, commands
    # missed from 203, the safe state from 205 on; the arm sinks 50 mm afterwards.
    samples = [_sample(k, ACTIVE, Q_HOME, torques=(1.0, 1.0, 1.0)) for k in range(200)]
    samples[150] = _sample(150, STALE, Q_HOME)
    samples += [_sample(k, ACTIVE, Q_HOME) for k in range(200, 203)]
    samples += [_sample(k, ACTIVE | twohost.COMMAND_MISSED, Q_HOME) for k in range(203, 205)]
    samples += [_sample(k, STALE, Q_HOME if k < 300 else Q_LOW) for k in range(205, 400)]
    out = twohost.analyse_tap(samples, 200_000_000, 400_000_000)
    assert out['driving_at_fault']
    assert out['fault_to_safe_samples'] == 5
    assert out['samples_to_safe'] == 2
    assert out['safe_state'] == 'armed, no fresh command (watchdog)'
    assert out['resumed_without_arm'] is False
    assert out['max_torque_in_safe_state'] == 0.0
    assert out['motion_after_safe_z_mm'] == pytest.approx(50.0, abs=0.1)


def test_analyse_tap_sees_a_drive_that_resumes_by_itself() -> None:
    samples = [_sample(k, ACTIVE, Q_HOME) for k in range(100)]
    samples += [_sample(k, STALE, Q_HOME) for k in range(100, 150)]
    samples += [_sample(k, ACTIVE, Q_HOME) for k in range(150, 160)]
    out = twohost.analyse_tap(samples, 100_000_000, 160_000_000)
    assert out['samples_to_safe'] == 0
    assert out['resumed_without_arm'] is True
    assert out['driven_samples_after_safe'] == 10


def test_analyse_tap_short_stale_runs_are_not_the_safe_state() -> None:
    """Fewer than SAFE_RUN inactive samples in a row: the watchdog's answer to a late one."""
    samples = [_sample(k, ACTIVE, Q_HOME) for k in range(100)]
    samples += [_sample(k, STALE if k % 10 == 0 else ACTIVE, Q_HOME) for k in range(100, 300)]
    out = twohost.analyse_tap(samples, 100_000_000, 300_000_000)
    assert out['samples_to_safe'] is None
    assert out['resumed_without_arm'] is True


def test_analyse_tap_a_restarted_server_starts_a_new_session() -> None:
    samples = [_sample(k, ACTIVE, Q_HOME) for k in range(100)]
    new = [_sample(k, STALE if k < 30 else ACTIVE, Q_LOW if k < 30 else Q_HOME, session=8)
           for k in range(0, 60)]
    for s in new:
        s['t_ns'] += 150_000_000
    out = twohost.analyse_tap(samples + new, 100_000_000, 400_000_000)
    assert out['new_session'] is True
    assert out['samples_to_safe'] is None and out['safe_state'] == 'the server stopped'
    assert out['server_silent_s'] == pytest.approx(0.051, abs=1e-3)
    assert out['new_session_driven_from_sample'] == 30
    assert out['resumed_without_arm'] is True
    assert out['motion_new_session_z_mm'] == pytest.approx(50.0, abs=0.1)
    # A successor that never drives: no drive resumed, though the old server drove to its
    # end (the samples it sent after the fault's command, before it died).
    dying = [_sample(k, ACTIVE, Q_HOME) for k in range(100, 110)]
    quiet = [dict(s, flags=STALE) for s in new]
    out = twohost.analyse_tap(samples + dying + quiet, 100_000_000, 400_000_000)
    assert out['new_session'] is True and out['new_session_driven_from_sample'] is None
    assert out['resumed_without_arm'] is False


def test_recorder_loss_ignores_link_down_and_what_discovery_had_not_matched() -> None:
    sent = [(1000 + k, 1000 + k, k, k + 1) for k in range(100)]
    # A restarted writer: DDS sequence numbers from 1 again, seen from its 5th message.
    sent += [(2000 + k, 2000 + k, k, k + 1) for k in range(20)]
    received = [m for m in sent if (m[0] < 2000 and m[2] >= 10 and not 40 <= m[2] < 60
                                    and m[2] != 80) or (m[0] >= 2000 and m[2] >= 5)]
    loss = twohost.recorder_loss(sent, received, [(1040, 1059)])
    assert loss == {'sent_link_up': 70 + 15, 'lost_link_up': 1, 'sent_link_down': 20,
                    'received_of_link_down': 0, 'writers': 2}


def test_gripper_positions_round_trip() -> None:
    pos = twohost.gripper_positions([Q_HOME, Q_LOW])
    assert math.dist(pos[0], (0.0, 0.0, 0.45)) < 1e-9
    assert math.dist(pos[1], (0.0, 0.0, 0.50)) < 1e-9


def test_markdown_table_has_a_row_per_fault() -> None:
    loss = {t: {'lost_link_up': 1, 'sent_link_up': 10} for t in twohost.RECORDED_TOPICS}
    rows = [{'fault': 'link_cut_50ms', 'samples_to_safe': 3, 'safe_state': 'x',
             'motion_after_safe_z_mm': 1.0, 'motion_after_safe_mm': 2.0,
             'resumed_without_arm': False, 'operator_actions': ['delta arm'],
             'recovered': True, 'recorder_loss': loss},
            {'fault': 'bridge_kill', 'error': 'could not arm\nmore'}]
    table = twohost.markdown_table(rows).splitlines()
    assert len(table) == 4
    assert '| 3 | x | 1.0 / 2.0 mm | no | delta arm | 1 of 10 / 1 of 10 / 1 of 10 |' in table[2]
    assert 'not measured: could not arm |' in table[3]


def test_namespace_names_carry_the_creator_and_fit_an_interface_name() -> None:
    pair = netns.NamespacePair(run=12)
    assert pair.ns_a.endswith('n12a') and pair.ns_b.endswith('n12b')
    assert pair.ns_a.startswith(f'{netns.PREFIX}{__import__("os").getpid()}n')
    assert len(pair.dev_a) <= 15
    assert (pair.addr_a, pair.addr_b, pair.prefixlen) == ('10.213.0.1', '10.213.0.2', 30)
    with pytest.raises(ValueError, match='fewer than two'):
        netns.NamespacePair(subnet='10.213.0.0/32')
    with pytest.raises(ValueError, match="host must be 'a' or 'b'"):
        pair.address('c')


# --------------------------------------------------------------------------- the relay


def test_impairment_rejects_bad_values() -> None:
    with pytest.raises(ValueError, match='drop must be a probability'):
        udp_proxy.Impairment(drop=1.5)
    with pytest.raises(ValueError, match='delay_ms must be in'):
        udp_proxy.Impairment(delay_ms=-1.0)


def test_decider_is_seeded() -> None:
    imp = udp_proxy.Impairment(drop=0.3, delay_ms=1.0, jitter_ms=2.0, reorder=0.2)
    one, two = udp_proxy.Decider(imp, 5), udp_proxy.Decider(imp, 5)
    draws = [one.decide() for _ in range(2000)]
    assert draws == [two.decide() for _ in range(2000)]
    assert all(1e-3 <= d <= 3e-3 for _, d, _ in draws)
    assert 0.25 < sum(drop for drop, _, _ in draws) / 2000 < 0.35
    assert 0.15 < sum(hold for _, _, hold in draws) / 2000 < 0.25


class _Server:
    """Echoes every datagram back with a prefix; counts them."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(('127.0.0.1', 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.seen: list[bytes] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(4096)
            except OSError:
                continue
            self.seen.append(data)
            self.sock.sendto(b'echo:' + data, addr)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


def _relay(impairment: udp_proxy.Impairment, impaired: bool, tap: Any = None) -> tuple:
    server = _Server()
    relay = udp_proxy.Relay(('127.0.0.1', 0), ('127.0.0.1', server.port), impairment,
                            seed=3, impaired=impaired, tap=tap)
    stop = StopSignals()
    toggle: list = [None]
    thread = threading.Thread(target=relay.run, args=(stop, toggle), daemon=True)
    thread.start()
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.settimeout(0.5)
    return server, relay, stop, thread, client


def _close(server: _Server, relay: udp_proxy.Relay, stop: StopSignals,
           thread: threading.Thread, client: socket.socket) -> None:
    stop.request('test over')
    thread.join(2.0)
    relay.close()
    server.close()
    client.close()


def _receive(client: socket.socket, n: int) -> list[bytes]:
    got = []
    try:
        while len(got) < n:
            got.append(client.recv(4096))
    except socket.timeout:
        pass
    return got


def test_relay_passes_everything_unimpaired_and_unchanged() -> None:
    parts = _relay(udp_proxy.Impairment(drop=1.0), impaired=False)
    server, relay, _, _, client = parts
    try:
        for k in range(50):
            client.sendto(b'%03d' % k, relay.address)
        got = _receive(client, 50)
    finally:
        _close(*parts)
    assert server.seen == [b'%03d' % k for k in range(50)]
    assert got == [b'echo:%03d' % k for k in range(50)]
    assert relay.counters.dropped == {'to_server': 0, 'to_client': 0}


def test_relay_drops_delays_and_reorders_while_impaired() -> None:
    imp = udp_proxy.Impairment(drop=0.2, delay_ms=1.0, jitter_ms=1.0, reorder=0.2)
    parts = _relay(imp, impaired=True)
    server, relay, _, _, client = parts
    try:
        for k in range(300):
            client.sendto(b'%03d' % k, relay.address)
            time.sleep(0.0005)
        got = _receive(client, 300)
    finally:
        _close(*parts)
    c = relay.counters
    sent = [int(x) for x in server.seen]
    assert 0 < c.dropped['to_server'] < 120 and len(sent) == 300 - c.dropped['to_server']
    assert c.reordered['to_server'] > 0 and sent != sorted(sent)
    assert c.delayed['to_server'] > 0
    # A datagram held back waits for the next one: the last may still be held.
    expected = len(sent) - c.dropped['to_client']
    assert expected - 1 <= len(got) <= expected


def test_relay_taps_state_packets() -> None:
    from delta_hw import protocol

    class Sink(list):
        def write(self, line: str) -> None:
            self.append(line)

    sink = Sink()
    parts = _relay(udp_proxy.Impairment(), impaired=False, tap=sink)
    server, relay, _, _, client = parts
    state = protocol.StatePacket(42, 9, 5, 0, (0.1, 0.2, 0.3), (0.0, 0.0, 0.0),
                                 (1.0, 2.0, 3.0), 0.04, 0.0, (0, 0), 0, 0, 41)
    try:
        client.sendto(b'hello', relay.address)
        _receive(client, 1)
        # The server side: a STATE from the server address is tapped and forwarded.
        server.sock.sendto(bytes(protocol.encode_state(state)),
                           ('127.0.0.1', relay.back.getsockname()[1]))
        _receive(client, 2)
    finally:
        _close(*parts)
    assert len(sink) == 1
    line = json.loads(sink[0])
    assert (line['seq'], line['session'], line['flags']) == (42, 9, 5)
    assert line['torques'] == [1.0, 2.0, 3.0]


def test_samples_from_bag_map_hardware_state(tmp_path: Any) -> None:
    """The fallback reads host A's hardware/state: flags mapped, a new session at seq 0."""
    from mcap_ros2._dynamic import serialize_dynamic

    from delta_bringup import bagfile

    type_name = 'delta_msgs/msg/HardwareState'
    try:
        text = bagfile.message_definition(type_name)
    except bagfile.BagError as exc:
        pytest.skip(f'delta_msgs is not installed: {exc}')
    encode = serialize_dynamic(type_name, text)[type_name]
    path = tmp_path / 'host_a.mcap'
    with bagfile.BagWriter(path) as writer:
        channel = writer.add_topic(twohost.STATE, type_name, definition=text)
        # (seq, status, missed): armed; armed + missed; safe + stale (watchdog); new session.
        for i, (seq, status, missed) in enumerate(((7, 1, 0), (8, 1, 1), (9, 1 | 4 | 32, 2),
                                                   (0, 4, 0))):
            data = encode({'seq': seq, 'stamp': {'sec': 0, 'nanosec': 0},
                           'servo_angle': Q_HOME, 'servo_velocity': [0.0] * 3,
                           'servo_torque': [0.5, 0.0, 0.0] if status == 1 else [0.0] * 3,
                           'finger_position': 0.04, 'finger_velocity': 0.0,
                           'tactile_force': [0.0, 0.0], 'status': status,
                           'missed_commands': missed})
            writer.write(channel, bytes(data), 1000 + i)
    got = twohost.samples_from_bag(path)
    assert [s['seq'] for s in got] == [7, 8, 9, 0]
    assert [s['session'] for s in got] == [1, 1, 1, 2]
    assert [twohost.active(s) for s in got] == [True, True, False, False]
    assert got[1]['flags'] & twohost.COMMAND_MISSED and not got[0]['flags'] & 128
    assert got[2]['flags'] & twohost.COMMAND_STALE
    assert got[3]['flags'] == twohost.SAFE_STATE
    assert got[0]['torques'] == [0.5, 0.0, 0.0] and got[0]['angles'] == pytest.approx(Q_HOME)


def test_tap_reads_an_authenticated_state_without_its_key() -> None:
    from delta_hw import protocol
    packet = protocol.StatePacket(41, 7, 0, 123, (0.1, 0.2, 0.3), (0.0, 0.0, 0.0),
                                  (1.0, -1.0, 0.5), 0.02, 0.0, (0, 0), 0, 3, 40)
    body = protocol.encode_state(packet)
    sealed = bytearray(body) + bytearray(protocol.TAG_SIZE)
    protocol.seal_frame(sealed, protocol.STATE_SIZE, b'k' * 32)
    line = json.loads(udp_proxy._tap_line(bytes(sealed), 5) or 'null')
    assert (line['seq'], line['session'], line['missed']) == (41, 7, 3)
    assert line['torques'] == [1.0, -1.0, 0.5]
    # Not a state: nothing tapped.
    assert udp_proxy._tap_line(bytes(sealed[:20]), 5) is None
