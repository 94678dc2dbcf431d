"""Tests of the ROS-free servo-board UDP protocol (codecs, sequencing, safety, loopback).

One module though over 800 lines: the protocol's packets, supervisor and endpoints are
tested together, since most tests run a client and a server endpoint against each other.
"""

import ast
import contextlib
import math
from pathlib import Path
import socket
import struct
import threading
import time
from typing import Any, Callable, Iterator
import zlib

from emulator_rig import fake_server, HOST, KEY
import pytest

from delta_hw import endpoints, link_security, packets, supervisor
from delta_hw import protocol as p
from delta_hw.protocol import (
    ClientEndpoint,
    CommandFlag,
    CommandPacket,
    CommandWatchdog,
    DriveSupervisor,
    HelloAckPacket,
    HelloPacket,
    SequenceFilter,
    ServerEndpoint,
    ServerInfo,
    StateFlag,
    StatePacket,
    TactileCalibration,
)
from delta_hw.safety import Mode

SESSION = 0x0BADCAFE
V = p.PROTOCOL_VERSION
OTHER = V + 1
"""A protocol version this module does not speak."""


def make_state(seq: int = 41, **changes: Any) -> StatePacket:
    """Return a state packet with distinct, exactly representable field values."""
    state = StatePacket(
        seq=seq, session=SESSION, flags=int(StateFlag.ARMED | StateFlag.TORQUE_CLAMPED),
        server_time_ns=seq * p.SAMPLE_PERIOD_NS, servo_angles=(0.49175, -0.125, math.pi),
        servo_velocities=(1.5, -2.25, 5e-324), applied_torques=(-1.1001, 7.2, -7.2),
        finger_separation=0.0315, finger_velocity=-0.004, tactile_raw=(-32768, 32767),
        fault_code=0xA5A5, commands_missed=12,
        applied_seq=seq - 1 if seq > 0 else p.NO_COMMAND)
    for name, value in changes.items():
        setattr(state, name, value)
    return state


def make_command(seq: int = 41) -> CommandPacket:
    """Return a command packet answering `make_state(seq)`."""
    return CommandPacket(seq, SESSION, int(CommandFlag.ARM), (-1.1, 0.25, 6.5), 0.0125)


def make_ack(seq: int = 7) -> HelloAckPacket:
    """Return a hello-ack packet."""
    return HelloAckPacket(seq, SESSION, int(StateFlag.SAFE_STATE | StateFlag.SIMULATED),
                          880_000, 123_456_789, 7.2, 0.05, 3, 'emulator')


def reseal(buf: bytearray) -> bytearray:
    """Recompute the CRC-32 trailer after a test edited the packet."""
    struct.pack_into('<I', buf, len(buf) - 4, zlib.crc32(bytes(buf[:-4])))
    return buf


def sealed(buf: bytes | bytearray, key: bytes = KEY) -> bytes:
    """Return a packet followed by its HMAC-SHA256 tag (a datagram of version 4)."""
    return bytes(buf) + link_security.tag(key, bytes(buf))


def free_udp_port() -> int:
    """Return a loopback UDP port that nothing listens on (right now)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


Codec = tuple[str, object, Callable[..., bytearray], Callable[..., object]]
CODECS: list[Codec] = [
    ('STATE', make_state(), p.encode_state, p.decode_state),
    ('COMMAND', make_command(), p.encode_command, p.decode_command),
    ('HELLO', HelloPacket(2**64 - 1, 'hardware_bridge'), p.encode_hello, p.decode_hello),
    ('HELLO_ACK', make_ack(), p.encode_hello_ack, p.decode_hello_ack),
]
CODEC_IDS = [c[0] for c in CODECS]


# --------------------------------------------------------------------------- layout


@pytest.mark.parametrize('module', [p, packets, supervisor, endpoints],
                         ids=lambda m: m.__name__)
def test_module_imports_no_ros(module: Any) -> None:
    """The protocol layer (the facade and each module it re-exports) imports no ROS."""
    tree = ast.parse(Path(module.__file__).read_text())
    names = {a.name.split('.')[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
             for a in n.names}
    names |= {(n.module or '').split('.')[0] for n in ast.walk(tree)
              if isinstance(n, ast.ImportFrom)}
    assert not names & {'rclpy', 'rosidl_runtime_py', 'std_msgs', 'delta_msgs'}


def test_protocol_reexports_every_public_name_of_its_modules() -> None:
    """Whatever the split modules define publicly is importable from delta_hw.protocol."""
    for module in (packets, supervisor, endpoints):
        for name, value in vars(module).items():
            if name.startswith('_') or getattr(value, '__module__', None) != module.__name__:
                continue
            assert getattr(p, name, None) is value, (module.__name__, name)


def test_packet_sizes_match_protocol_md() -> None:
    """The fixed sizes are the ones PROTOCOL.md documents."""
    assert (p.HEADER_SIZE, p.STATE_SIZE, p.COMMAND_SIZE) == (24, 148, 60)
    assert (p.HELLO_SIZE, p.HELLO_ACK_SIZE) == (44, 80)


def test_state_field_offsets_match_protocol_md() -> None:
    """Every documented offset of the state packet holds the field it names."""
    s = make_state(seq=2**40 + 3)
    buf = p.encode_state(s)
    table = [(0, '4s', p.MAGIC), (4, 'H', V), (6, 'B', 3), (7, 'B', 0), (8, 'I', SESSION),
             (12, 'I', s.flags), (16, 'Q', s.seq), (24, 'q', s.server_time_ns),
             (32, 'd', s.servo_angles[0]), (40, 'd', s.servo_angles[1]),
             (48, 'd', s.servo_angles[2]), (56, 'd', s.servo_velocities[0]),
             (72, 'd', s.servo_velocities[2]), (80, 'd', s.applied_torques[0]),
             (96, 'd', s.applied_torques[2]), (104, 'd', s.finger_separation),
             (112, 'd', s.finger_velocity), (120, 'h', -32768), (122, 'h', 32767),
             (124, 'I', 0xA5A5), (128, 'Q', 12), (136, 'Q', s.applied_seq),
             (144, 'I', zlib.crc32(bytes(buf[:144])))]
    for offset, fmt, value in table:
        assert struct.unpack_from('<' + fmt, buf, offset)[0] == value, (offset, fmt)


def test_command_and_hello_offsets_match_protocol_md() -> None:
    """Documented offsets of command, hello and hello-ack packets."""
    c = p.encode_command(make_command(seq=99))
    assert struct.unpack_from('<4sHBBIIQ3ddI', c) == (
        p.MAGIC, V, 4, 0, SESSION, 1, 99, -1.1, 0.25, 6.5, 0.0125, zlib.crc32(bytes(c[:56])))
    h = p.encode_hello(HelloPacket(5, 'bridge'))
    assert struct.unpack_from('<4sHBBIIQ16sI', h)[:8] == (
        p.MAGIC, V, 1, 0, 0, 0, 5, b'bridge'.ljust(16, b'\0'))
    a = p.encode_hello_ack(make_ack(seq=5))
    assert struct.unpack_from('<QqddI16s', a, 24) == (
        880_000, 123_456_789, 7.2, 0.05, 3, b'emulator'.ljust(16, b'\0'))


def test_checksum_is_standard_crc32_over_all_preceding_bytes() -> None:
    """CRC-32/ISO-HDLC (zlib.crc32) of bytes [0, n - 4), stored little-endian last."""
    assert zlib.crc32(b'123456789') == 0xCBF43926  # the check value PROTOCOL.md quotes
    for _, packet, encode, _ in CODECS:
        buf = encode(packet)
        assert buf[-4:] == struct.pack('<I', zlib.crc32(bytes(buf[:-4])))


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize('codec', CODECS, ids=CODEC_IDS)
def test_round_trip_exact(codec: Codec) -> None:
    """Decoding an encoded packet gives back exactly the same values."""
    _, packet, encode, decode = codec
    assert decode(bytes(encode(packet))) == packet


def test_state_round_trip_extreme_values() -> None:
    """Integer fields at their limits and extreme doubles survive exactly."""
    s = make_state(seq=2**64 - 1, session=2**32 - 1, flags=2**32 - 1,
                   server_time_ns=-2**63, servo_angles=(1.7976931348623157e308, -0.0, 1e-300),
                   commands_missed=2**64 - 1, applied_seq=p.NO_COMMAND, fault_code=2**32 - 1)
    got = p.decode_state(p.encode_state(s))
    assert got == s
    assert math.copysign(1.0, got.servo_angles[1]) == -1.0


def test_decode_accepts_bytes_bytearray_memoryview() -> None:
    """All buffer types a socket layer may hand over decode the same."""
    buf = p.encode_state(make_state())
    for view in (bytes(buf), bytearray(buf), memoryview(buf)):
        assert p.decode_state(view) == make_state()


def test_encode_into_preallocated_buffer_reuses_it() -> None:
    """The hot path packs into the caller's buffer and returns that same object."""
    out = bytearray(p.STATE_SIZE)
    assert p.encode_state(make_state(seq=1), out) is out
    assert p.decode_state(out).seq == 1
    assert p.encode_state(make_state(seq=2), out) is out
    assert p.decode_state(out).seq == 2
    cmd_out = bytearray(p.COMMAND_SIZE)
    assert p.encode_command(make_command(), cmd_out) is cmd_out
    with pytest.raises(ValueError, match='needs 148'):
        p.encode_state(make_state(), bytearray(100))


@pytest.mark.parametrize('change', [{'seq': 2**64}, {'seq': -1}, {'session': 2**32},
                                    {'tactile_raw': (40000, 0)}, {'commands_missed': -1}])
def test_encode_rejects_out_of_range_integers(change: dict[str, Any]) -> None:
    """Sequence numbers do not wrap: an out-of-range value is refused, not truncated."""
    with pytest.raises(ValueError, match='cannot encode state packet'):
        p.encode_state(make_state(**change))


def test_encode_rejects_bad_names() -> None:
    """Names are at most 16 ASCII characters."""
    with pytest.raises(ValueError, match='longer than 16'):
        p.encode_hello(HelloPacket(1, 'x' * 17))
    with pytest.raises(ValueError):
        p.encode_hello(HelloPacket(1, 'grün'))


# --------------------------------------------------------------------------- malformed


@pytest.mark.parametrize('codec', CODECS, ids=CODEC_IDS)
def test_truncated_packet(codec: Codec) -> None:
    """One byte short, or empty, is a TruncatedPacketError naming both lengths."""
    name, packet, encode, decode = codec
    buf = encode(packet)
    with pytest.raises(p.TruncatedPacketError,
                       match=f'{name} packet truncated: {len(buf) - 1} bytes, '
                             f'expected {len(buf)}'):
        decode(bytes(buf[:-1]))
    with pytest.raises(p.TruncatedPacketError):
        decode(b'')


@pytest.mark.parametrize('codec', CODECS, ids=CODEC_IDS)
def test_extra_bytes(codec: Codec) -> None:
    """One byte too many is an OversizedPacketError."""
    name, packet, encode, decode = codec
    buf = encode(packet)
    with pytest.raises(p.OversizedPacketError, match=f'{name} packet too long'):
        decode(bytes(buf) + b'\0')


@pytest.mark.parametrize('codec', CODECS, ids=CODEC_IDS)
def test_bad_magic(codec: Codec) -> None:
    """Wrong first four bytes are a BadMagicError showing what arrived."""
    _, packet, encode, decode = codec
    buf = encode(packet)
    buf[0:4] = b'XXXX'
    with pytest.raises(p.BadMagicError, match="bad magic b'XXXX', expected b'DLTA'"):
        decode(bytes(reseal(buf)))


@pytest.mark.parametrize('codec', CODECS, ids=CODEC_IDS)
def test_unsupported_version(codec: Codec) -> None:
    """Another version is an UnsupportedVersionError naming got and expected."""
    _, packet, encode, decode = codec
    buf = encode(packet)
    struct.pack_into('<H', buf, 4, OTHER)
    with pytest.raises(p.UnsupportedVersionError,
                       match=f'unsupported protocol version {OTHER}, expected {V}') as info:
        decode(bytes(reseal(buf)))
    assert (info.value.got, info.value.expected) == (OTHER, V)


def test_wrong_packet_type() -> None:
    """A validly sealed packet of the right size but another type is refused."""
    buf = p.encode_state(make_state())
    buf[6] = p.PacketType.COMMAND
    with pytest.raises(p.WrongPacketTypeError,
                       match='wrong packet type COMMAND, expected STATE'):
        p.decode_state(bytes(reseal(buf)))
    buf[6] = 200
    with pytest.raises(p.WrongPacketTypeError, match='200 \\(unknown\\)'):
        p.decode_state(bytes(reseal(buf)))


@pytest.mark.parametrize('codec', CODECS, ids=CODEC_IDS)
def test_bad_checksum(codec: Codec) -> None:
    """Any flipped bit after the type byte is caught by the CRC."""
    _, packet, encode, decode = codec
    for offset in (8, 20, p.HEADER_SIZE + 3, -1):
        buf = encode(packet)
        buf[offset] ^= 0x10
        with pytest.raises(p.ChecksumError, match='bad checksum .* stored 0x'):
            decode(bytes(buf))


@pytest.mark.parametrize('offset,field', [(32, 'servo_angles\\[0\\]'),
                                          (64, 'servo_velocities\\[1\\]'),
                                          (96, 'applied_torques\\[2\\]'),
                                          (104, 'finger_separation'),
                                          (112, 'finger_velocity')])
@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_state_non_finite(offset: int, field: str, bad: float) -> None:
    """NaN or inf in any float of a state is a NonFiniteValueError naming the field."""
    buf = p.encode_state(make_state(seq=77))
    struct.pack_into('<d', buf, offset, bad)
    with pytest.raises(p.NonFiniteValueError, match=f'seq 77: {field} = ') as info:
        p.decode_state(bytes(reseal(buf)))
    assert isinstance(info.value.packet, StatePacket)
    assert info.value.packet.seq == 77


def test_state_large_finite_values_are_not_flagged() -> None:
    """Finite values whose sum overflows must not be mistaken for NaN/inf."""
    big = 1.7976931348623157e308
    s = make_state(servo_angles=(big, big, big))
    assert p.decode_state(p.encode_state(s)) == s


def test_command_non_finite_raises_or_passes_on_request() -> None:
    """NaN torque: decode_command raises; with allow_non_finite the server gets the packet."""
    cmd = CommandPacket(5, SESSION, 0, (0.1, math.nan, 0.3), 0.0)
    buf = bytes(p.encode_command(cmd))
    with pytest.raises(p.NonFiniteValueError, match='servo_torques\\[1\\] = nan'):
        p.decode_command(buf)
    got = p.decode_command(buf, allow_non_finite=True)
    assert got.seq == 5 and math.isnan(got.servo_torques[1])
    inf_velocity = CommandPacket(5, SESSION, 0, (0.0, 0.0, 0.0), math.inf)
    with pytest.raises(p.NonFiniteValueError, match='finger_velocity = inf'):
        p.decode_command(bytes(p.encode_command(inf_velocity)))


def test_hello_ack_non_finite() -> None:
    """A hello-ack with a NaN torque limit is refused."""
    ack = make_ack()
    ack.tau_peak = math.nan
    with pytest.raises(p.NonFiniteValueError, match='tau_peak = nan'):
        p.decode_hello_ack(bytes(p.encode_hello_ack(ack)))


def test_validation_order() -> None:
    """Size, magic, version, type, checksum, finiteness: the first failure is reported."""
    good = p.encode_state(make_state())

    def broken(*, size: int = 0, magic: bool = False, version: bool = False,
               ptype: bool = False, crc: bool = False, nan: bool = False) -> bytes:
        buf = bytearray(good)
        if nan:
            struct.pack_into('<d', buf, 32, math.nan)
        if magic:
            buf[0] = ord('x')
        if version:
            buf[4] = 9
        if ptype:
            buf[6] = p.PacketType.HELLO
        reseal(buf)
        if crc:
            buf[40] ^= 1
        return bytes(buf) + b'\0' * size

    everything = dict(magic=True, version=True, ptype=True, crc=True, nan=True)
    cases = [({'size': 1, **everything}, p.OversizedPacketError),
             (everything, p.BadMagicError),
             ({**everything, 'magic': False}, p.UnsupportedVersionError),
             (dict(ptype=True, crc=True, nan=True), p.WrongPacketTypeError),
             (dict(crc=True, nan=True), p.ChecksumError),
             (dict(nan=True), p.NonFiniteValueError)]
    for flaws, error in cases:
        with pytest.raises(error):
            p.decode_state(broken(**flaws))  # type: ignore[arg-type]


def test_errors_are_value_errors_with_reasons() -> None:
    """Each error class has its own counter key and is a ProtocolError/ValueError."""
    classes: list[type[p.ProtocolError]] = [
        p.TruncatedPacketError, p.OversizedPacketError, p.BadMagicError,
        p.UnsupportedVersionError, p.WrongPacketTypeError, p.ChecksumError,
        p.NonFiniteValueError]
    assert all(issubclass(c, p.ProtocolError) and issubclass(c, ValueError) for c in classes)
    reasons = {c.reason for c in classes}
    assert reasons == {'size', 'magic', 'version', 'type', 'checksum', 'non_finite'}


def test_decode_packet_dispatch_and_peek() -> None:
    """decode_packet picks the decoder by type; version is checked before size."""
    for _, packet, encode, _ in CODECS:
        assert p.decode_packet(bytes(encode(packet))) == packet
    assert p.peek_header(p.encode_command(make_command())) == (V, 4)
    future = bytearray(p.encode_state(make_state())) + b'\0' * 16  # a longer future state
    struct.pack_into('<H', future, 4, OTHER)
    with pytest.raises(p.UnsupportedVersionError):
        p.decode_packet(bytes(future))
    with pytest.raises(p.OversizedPacketError):
        p.decode_state(bytes(future))
    unknown = p.encode_state(make_state())
    unknown[6] = 99
    with pytest.raises(p.WrongPacketTypeError, match='unknown packet type 99'):
        p.decode_packet(bytes(unknown))
    with pytest.raises(p.TruncatedPacketError):
        p.peek_header(b'DLT')
    with pytest.raises(p.BadMagicError):
        p.peek_header(b'\0' * 24)


def test_command_for_echoes_state() -> None:
    """A command built for a state answers its seq and session."""
    cmd = p.command_for(make_state(seq=1234), (1.0, 2.0, 3.0), -0.01, CommandFlag.ARM)
    assert (cmd.seq, cmd.session, cmd.flags) == (1234, SESSION, CommandFlag.ARM)


# --------------------------------------------------------------------------- tactile


def test_tactile_calibration_conversion() -> None:
    """Force = scale (counts - offset); the inverse rounds and saturates to int16."""
    cal = TactileCalibration(scale_n_per_count=0.002, offset_counts=100.0)
    assert cal.to_newtons(100) == 0.0
    assert cal.to_newtons(600) == pytest.approx(1.0, abs=1e-15)
    assert cal.to_newtons(-400) == pytest.approx(-1.0, abs=1e-15)
    assert cal.to_counts(1.0) == 600
    assert cal.to_counts(1e6) == 32767 and cal.to_counts(-1e6) == -32768
    for counts in (-32768, -1, 0, 1, 12345, 32767):
        assert cal.to_counts(cal.to_newtons(counts)) == counts
    state = make_state(tactile_raw=(1100, 100))
    assert p.tactile_forces(state, (cal, TactileCalibration())) == pytest.approx((2.0, 0.1))


@pytest.mark.parametrize('kwargs', [{'scale_n_per_count': 0.0},
                                    {'scale_n_per_count': math.nan},
                                    {'offset_counts': math.inf}])
def test_tactile_calibration_rejects_bad_values(kwargs: dict[str, float]) -> None:
    """A zero or non-finite scale and a non-finite offset are refused."""
    with pytest.raises(ValueError):
        TactileCalibration(**kwargs)


# --------------------------------------------------------------------------- sequencing


def feed(filt: SequenceFilter, seqs: list[int]) -> list[int]:
    """Offer seqs to the filter; return the accepted ones."""
    return [s for s in seqs if filt.accept(s, SESSION)]


def check_invariant(stats: p.LinkStats) -> None:
    """Every offered packet is accepted or dropped for exactly one reason."""
    assert stats.received == (stats.accepted + stats.duplicate + stats.out_of_order
                              + stats.wrong_session)


def test_sequence_filter_in_order() -> None:
    """A clean stream is passed unchanged with zero drop counters."""
    filt = SequenceFilter()
    assert feed(filt, list(range(10))) == list(range(10))
    assert filt.stats == p.LinkStats(received=10, accepted=10)
    assert filt.session == SESSION and filt.newest == 9


def test_sequence_filter_duplicates() -> None:
    """Repeated seqs are dropped and counted."""
    filt = SequenceFilter()
    assert feed(filt, [0, 1, 1, 1, 2, 2]) == [0, 1, 2]
    assert (filt.stats.duplicate, filt.stats.out_of_order, filt.stats.gap_samples) == (3, 0, 0)
    check_invariant(filt.stats)


def test_sequence_filter_reordering() -> None:
    """A late packet is dropped as out of order; the hole it left counts as a gap."""
    filt = SequenceFilter()
    assert feed(filt, [0, 2, 1, 3, 0]) == [0, 2, 3]
    s = filt.stats
    assert (s.out_of_order, s.duplicate, s.gaps, s.gap_samples) == (2, 0, 1, 1)
    check_invariant(s)


def test_sequence_filter_gaps_count_missing_samples() -> None:
    """gap_samples is the number of seqs skipped, gaps the number of jumps."""
    filt = SequenceFilter()
    assert feed(filt, [10, 15, 16, 20, 21]) == [10, 15, 16, 20, 21]
    assert (filt.stats.gaps, filt.stats.gap_samples) == (2, 4 + 3)
    check_invariant(filt.stats)


def test_sequence_filter_sessions_and_reset() -> None:
    """Packets of another session are dropped until the filter is rebound."""
    filt = SequenceFilter(session=1)
    assert filt.accept(100, 1)
    assert not filt.accept(0, 2)  # a restarted server counts from 0 again
    assert filt.stats.wrong_session == 1 and filt.stats.out_of_order == 0
    filt.reset(session=2)
    assert filt.accept(0, 2) and filt.accept(1, 2)
    assert filt.stats.accepted == 3 and filt.newest == 1
    check_invariant(filt.stats)


def test_sequence_filter_near_uint64_limit_and_malformed_counts() -> None:
    """No wrap: the largest uint64 seqs compare as plain integers; malformed by reason."""
    filt = SequenceFilter()
    top = 2**64 - 1
    assert feed(filt, [top - 3, top - 1, top, top - 2, top]) == [top - 3, top - 1, top]
    assert (filt.stats.gap_samples, filt.stats.out_of_order, filt.stats.duplicate) == (1, 1, 1)
    filt.count_malformed(p.ChecksumError('x'))
    filt.count_malformed(p.ChecksumError('y'))
    filt.count_malformed(p.TruncatedPacketError('z'))
    assert filt.stats.malformed == {'checksum': 2, 'size': 1}
    assert filt.stats.malformed_total == 3


# --------------------------------------------------------------------------- watchdog


def test_watchdog_stale_at_boundary() -> None:
    """With N = 3, age 3 is still fresh and age 4 is stale."""
    dog = CommandWatchdog(max_age_samples=3)
    assert not dog.is_stale(100, 97)
    assert dog.is_stale(100, 96)
    assert not dog.is_stale(100, 99) and not dog.is_stale(100, 100)
    assert dog.age(100, 96) == 4 and dog.age(100, None) is None
    one = CommandWatchdog(max_age_samples=1)
    assert not one.is_stale(5, 4) and one.is_stale(5, 3)


def test_watchdog_missing_and_future_commands_are_stale() -> None:
    """No command at all, or one echoing a sample not yet produced, is never applied."""
    dog = CommandWatchdog()
    assert dog.max_age_samples == p.DEFAULT_MAX_COMMAND_AGE
    assert dog.is_stale(0, None)
    assert dog.is_stale(10, 11)
    with pytest.raises(ValueError, match='>= 1'):
        CommandWatchdog(0)


# --------------------------------------------------------------------------- sanitize


def test_sanitize_within_limits_is_unchanged() -> None:
    """Values inside (and exactly at) the limits pass with no flags."""
    r = p.sanitize_command((1.0, -7.2, 7.2), -0.05, 7.2, 0.05)
    assert r == p.SanitizedCommand((1.0, -7.2, 7.2), -0.05, False, False, False)


def test_sanitize_clamps_each_component() -> None:
    """Torques saturate per servo at +-tau_peak; the finger velocity at its limit."""
    r = p.sanitize_command((9.0, -100.0, 0.5), 0.2, 7.2, 0.05)
    assert r.torques == (7.2, -7.2, 0.5)
    assert r.finger_velocity == 0.05
    assert r.torque_clamped and r.finger_clamped and not r.safe_state
    r = p.sanitize_command((0.0, 0.0, 0.0), -1.0, 7.2, 0.05)
    assert r.finger_velocity == -0.05 and r.finger_clamped and not r.torque_clamped


@pytest.mark.parametrize('torques,velocity', [((math.nan, 0.0, 0.0), 0.0),
                                              ((0.0, math.inf, 0.0), 0.0),
                                              ((0.0, 0.0, -math.inf), 0.0),
                                              ((1.0, 1.0, 1.0), math.nan)])
def test_sanitize_non_finite_requires_safe_state(torques: p.Vector3, velocity: float) -> None:
    """Any NaN/inf gives zero torque, zero finger velocity and the safe-state flag."""
    r = p.sanitize_command(torques, velocity, 7.2, 0.05)
    assert r == p.SanitizedCommand((0.0, 0.0, 0.0), 0.0, False, False, True)


@pytest.mark.parametrize('tau_peak,finger_limit', [(0.0, 0.05), (math.nan, 0.05),
                                                   (7.2, -1.0), (7.2, math.inf)])
def test_sanitize_rejects_bad_limits(tau_peak: float, finger_limit: float) -> None:
    """The limits themselves must be finite and positive."""
    with pytest.raises(ValueError):
        p.sanitize_command((0.0, 0.0, 0.0), 0.0, tau_peak, finger_limit)


# --------------------------------------------------------------------------- supervisor


def cmd(seq: int, flags: int = CommandFlag.ARM, torques: p.Vector3 = (1.0, -2.0, 3.0),
        finger: float = 0.01) -> CommandPacket:
    """Return a command echoing `seq`."""
    return CommandPacket(seq, SESSION, int(flags), torques, finger)


def armed_supervisor() -> tuple[DriveSupervisor, int]:
    """Return a supervisor armed at sample 2 (ARM clear at 0, set at 1) and the next, 3.

    Sample 2 applied the command echoing 1; a command echoing 2 is the next one.
    """
    sup = DriveSupervisor(7.2, 0.05, max_command_age=3)
    sup.submit(cmd(0, flags=0))
    assert not sup.step(1).flags & StateFlag.ARMED
    sup.submit(cmd(1))
    d = sup.step(2)
    assert d.flags & StateFlag.ARMED
    return sup, 3


def test_supervisor_starts_in_safe_state() -> None:
    """Before any command the drives get zero torque and the brake; nothing is latched."""
    sup = DriveSupervisor()
    d = sup.step(0)
    assert d.torques == (0.0, 0.0, 0.0) and d.finger_velocity == 0.0 and d.safe_state
    assert d.flags == StateFlag.SAFE_STATE  # disarmed: no reason bits
    assert d.applied_seq == p.NO_COMMAND and d.commands_missed == 0
    assert sup.mode is Mode.DISARMED and d.safety.seq == 0


def test_supervisor_applies_command_one_sample_later() -> None:
    """The command answering k - 1 is applied at k, clamped, and reported as applied."""
    sup, k = armed_supervisor()
    for sample in range(k + 1, k + 6):
        sup.submit(cmd(sample - 1, torques=(0.1 * sample, 8.0, -1.0)))
        d = sup.step(sample)
        assert d.applied_seq == sample - 1
        assert d.torques == (0.1 * sample, 7.2, -1.0)
        assert d.flags == StateFlag.ARMED | StateFlag.TORQUE_CLAMPED
    assert sup.commands_missed == 0


def test_supervisor_holds_through_misses_then_is_safe_while_the_command_is_stale() -> None:
    """Misses are counted and the last command held until N samples old; then safe, no latch."""
    sup, k = armed_supervisor()  # newest echo is k - 2 = 1
    d = sup.step(k)  # age 2
    assert d.flags & StateFlag.ARMED and d.flags & StateFlag.COMMAND_MISSED
    assert d.torques == (1.0, -2.0, 3.0) and d.applied_seq == 1
    d = sup.step(k + 1)  # age 3 == N: still fresh
    assert d.flags & StateFlag.ARMED and d.commands_missed == 2
    d = sup.step(k + 2)  # age 4 > N: stale -> safe state within this sample
    assert d.safe_state and d.torques == (0.0, 0.0, 0.0) and d.applied_seq == p.NO_COMMAND
    assert d.flags == (StateFlag.ARMED | StateFlag.SAFE_STATE | StateFlag.COMMAND_STALE
                       | StateFlag.COMMAND_MISSED)
    assert d.commands_missed == 3
    # Still armed: the next fresh command drives again, with no reset and no new ARM edge.
    sup.submit(cmd(k + 2))
    d = sup.step(k + 3)
    assert d.flags == StateFlag.ARMED and d.torques == (1.0, -2.0, 3.0)
    assert d.applied_seq == k + 2 and d.commands_missed == 3


def test_supervisor_safe_request_holds_only_while_it_is_the_newest_command() -> None:
    """REQUEST_SAFE_STATE: the safe state for that command; the next one drives again."""
    sup, k = armed_supervisor()
    sup.submit(cmd(k - 1, flags=CommandFlag.ARM | CommandFlag.REQUEST_SAFE_STATE))
    d = sup.step(k)
    assert d.flags == StateFlag.ARMED | StateFlag.SAFE_STATE and d.torques == (0.0, 0.0, 0.0)
    d = sup.step(k + 1)  # no new command: the request still holds (and one miss)
    assert d.safe_state and d.flags & StateFlag.COMMAND_MISSED
    sup.submit(cmd(k + 1))
    d = sup.step(k + 2)
    assert d.flags == StateFlag.ARMED and d.torques == (1.0, -2.0, 3.0)


def test_supervisor_reset_then_rearm_needs_a_new_arm_edge() -> None:
    """After an e-stop: ARM held does nothing, RESET disarms cleanly, a new ARM edge arms."""
    sup, k = armed_supervisor()
    sup.submit(cmd(k - 1, flags=CommandFlag.ARM | CommandFlag.ESTOP))
    assert sup.step(k).flags == StateFlag.ESTOP | StateFlag.SAFE_STATE
    sup.submit(cmd(k))
    d = sup.step(k + 1)
    assert d.flags & StateFlag.ESTOP and d.safe_state  # latched
    sup.submit(cmd(k + 1, flags=CommandFlag.ARM | CommandFlag.RESET))
    d = sup.step(k + 2)
    assert d.flags == StateFlag.SAFE_STATE and sup.mode is Mode.DISARMED  # no ARM edge
    sup.submit(cmd(k + 2, flags=0))
    assert sup.step(k + 3).flags == StateFlag.SAFE_STATE
    sup.submit(cmd(k + 3))
    assert sup.step(k + 4).flags == StateFlag.ARMED


def test_supervisor_non_finite_command_gives_the_safe_state_for_that_command() -> None:
    """A NaN torque from an armed client: the safe state in the same sample, not latched."""
    sup, k = armed_supervisor()
    sup.submit(cmd(k - 1, torques=(0.0, math.nan, 0.0)))
    d = sup.step(k)
    assert d.safe_state and d.torques == (0.0, 0.0, 0.0) and d.finger_velocity == 0.0
    assert d.flags == StateFlag.ARMED | StateFlag.SAFE_STATE | StateFlag.COMMAND_INVALID
    sup.submit(cmd(k, finger=math.inf))
    assert sup.step(k + 1).flags & StateFlag.COMMAND_INVALID
    sup.submit(cmd(k + 1))
    assert sup.step(k + 2).flags == StateFlag.ARMED


def test_supervisor_estop_and_fault_latch() -> None:
    """The e-stop (input or command) latches until a reset; a fault latches for good."""
    sup, k = armed_supervisor()
    sup.submit(cmd(k - 1))
    d = sup.step(k, estop=True)
    assert d.safe_state and d.flags == StateFlag.ESTOP | StateFlag.SAFE_STATE
    sup.submit(cmd(k, flags=CommandFlag.RESET))
    assert sup.step(k + 1, estop=True).flags & StateFlag.ESTOP  # input still active
    sup.submit(cmd(k + 1, flags=CommandFlag.ARM))
    assert sup.step(k + 2).flags & StateFlag.ESTOP  # released, but latched: ARM refused
    sup.submit(cmd(k + 2, flags=CommandFlag.RESET))
    d = sup.step(k + 3)
    assert d.flags == StateFlag.SAFE_STATE and sup.mode is Mode.DISARMED

    sup, k = armed_supervisor()
    sup.submit(cmd(k - 1, flags=CommandFlag.ARM | CommandFlag.ESTOP))
    d = sup.step(k)
    assert d.flags & StateFlag.ESTOP and d.safe_state
    sup.submit(cmd(k))
    assert sup.step(k + 1).flags & StateFlag.ESTOP  # latched

    sup, k = armed_supervisor()
    sup.submit(cmd(k - 1))
    d = sup.step(k, fault=True)
    assert d.flags == StateFlag.FAULT | StateFlag.SAFE_STATE
    sup.submit(cmd(k, flags=CommandFlag.RESET))
    assert sup.step(k + 1).flags & StateFlag.FAULT and sup.mode is Mode.FAULT


def test_supervisor_disarm_and_rearm_by_the_arm_level() -> None:
    """Clearing ARM disarms into the safe state; setting it again arms (nothing latched)."""
    sup, k = armed_supervisor()
    sup.submit(cmd(k - 1, flags=0))
    d = sup.step(k)
    assert d.flags == StateFlag.SAFE_STATE and sup.mode is Mode.DISARMED
    sup.submit(cmd(k))
    assert sup.step(k + 1).flags == StateFlag.ARMED


def test_supervisor_requests_act_once_and_never_from_a_stale_command() -> None:
    """An old RESET or ARM never acts; a held RESET does not clear a later e-stop."""
    sup = DriveSupervisor(max_command_age=3)
    sup.submit(cmd(0))  # ARM, but 5 samples old when first seen: stale
    d = sup.step(5)
    assert d.flags == StateFlag.SAFE_STATE | StateFlag.COMMAND_MISSED
    assert sup.mode is Mode.DISARMED
    sup.submit(cmd(5, flags=CommandFlag.RESET))
    assert sup.step(6).flags == StateFlag.SAFE_STATE
    d = sup.step(7, estop=True)  # the e-stop input, while the RESET is still the newest
    assert d.flags & StateFlag.ESTOP
    assert sup.step(8).flags & StateFlag.ESTOP  # the RESET acted once, at 6


def test_supervisor_new_session_disarms_and_forgets_the_stream() -> None:
    """A new session: disarmed, miss count 0, no command; a latched e-stop stays."""
    sup, k = armed_supervisor()
    sup.step(k + 1)
    assert sup.commands_missed == 1 and sup.mode is Mode.ARMED
    sup.new_session()
    assert sup.mode is Mode.DISARMED and sup.commands_missed == 0 and sup.newest is None
    assert sup.step(k + 5).flags == StateFlag.SAFE_STATE
    sup.submit(cmd(k + 5, flags=CommandFlag.ESTOP))
    sup.step(k + 6)
    sup.new_session()
    assert sup.mode is Mode.ESTOP


# --------------------------------------------------------------------------- loopback UDP


def serve_until_peer(server: ServerEndpoint, limit_s: float = 3.0) -> threading.Thread:
    """Run the server's receive loop in a thread until a client has said hello."""
    def run() -> None:
        deadline = time.monotonic() + limit_s
        while server.peer is None and time.monotonic() < deadline:
            server.receive_command(timeout=0.01)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


@contextlib.contextmanager
def connected(**server_options: Any) -> Iterator[tuple[ServerEndpoint, ClientEndpoint]]:
    """Yield a server (the test key, SESSION) and a client that completed its handshake."""
    with ServerEndpoint(HOST, 0, key=KEY, session=SESSION, **server_options) as server:
        thread = serve_until_peer(server)
        with ClientEndpoint(*server.address, key=KEY) as client:
            client.handshake(timeout=2.0)
            thread.join(3.0)
            yield server, client


def test_loopback_hello_states_and_commands() -> None:
    """Hello, then five state/command round trips between two sockets of this process."""
    info = ServerInfo(name='test-server', max_command_age=4)
    with ServerEndpoint(HOST, 0, key=KEY, info=info, session=SESSION, clock=lambda: 42) as server:
        host, port = server.address
        hellos: list[tuple[str, tuple[str, int]]] = []
        server.on_hello(lambda hello, addr: hellos.append((hello.client_name, addr)))
        assert not server.send_state(make_state())  # nobody said hello yet
        thread = serve_until_peer(server)
        with ClientEndpoint(host, port, key=KEY, client_name='test-bridge') as client:
            ack = client.handshake(timeout=2.0)
            thread.join(3.0)
            assert not thread.is_alive()
            assert (ack.session, ack.sample_period_ns, ack.server_time_ns) == (SESSION,
                                                                               880_000, 42)
            assert (ack.tau_peak, ack.max_command_age, ack.server_name) == (7.2, 4,
                                                                            'test-server')
            assert server.peer == client.address and server.hellos == 1
            assert hellos == [('test-bridge', client.address)]
            for k in range(5):
                state = make_state(seq=k, applied_seq=p.NO_COMMAND if k == 0 else k - 1)
                assert server.send_state(state)
                got = client.receive_state(timeout=1.0)
                assert got == state
                client.send_command(p.command_for(got, (0.5 * k, -0.25, 1.0), 0.002,
                                                  CommandFlag.ARM))
                command = server.receive_command(timeout=1.0)
                assert command is not None
                assert command == CommandPacket(k, SESSION, int(CommandFlag.ARM),
                                                (0.5 * k, -0.25, 1.0), 0.002)
            assert client.stats == p.LinkStats(received=5, accepted=5)
            assert server.stats == p.LinkStats(received=5, accepted=5)


def test_loopback_duplicates_reordering_and_latest() -> None:
    """Over the wire: duplicates and late states are dropped; latest drains the queue."""
    with connected() as (server, client):
        for seq in (0, 1, 1, 4, 2, 5):
            server.send_state(make_state(seq=seq))
        got = [client.receive_state(timeout=1.0) for _ in range(4)]
        assert [s.seq for s in got if s is not None] == [0, 1, 4, 5]
        s = client.stats
        assert (s.duplicate, s.out_of_order, s.gap_samples) == (1, 1, 2)
        for seq in (6, 7, 8):
            server.send_state(make_state(seq=seq))
        deadline = time.monotonic() + 1.0
        last = None
        while client.stats.received < 9 and time.monotonic() < deadline:
            latest = client.receive_latest_state()
            if latest is not None:
                last = latest
        assert last is not None and last.seq == 8
        assert client.receive_state(timeout=0.0) is None


def test_loopback_server_counts_malformed_foreign_and_old_session() -> None:
    """Malformed datagrams are counted by reason; strangers and old sessions are dropped."""
    with ServerEndpoint(HOST, 0, key=KEY, session=SESSION) as server, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as peer, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stranger:
        peer.settimeout(1.0)
        peer.sendto(sealed(p.encode_hello(HelloPacket(9, 'raw'))), server.address)
        assert server.receive_command(timeout=0.5) is None
        raw = peer.recv(p.MAX_DATAGRAM)
        ack = p.decode_hello_ack(raw[:p.HELLO_ACK_SIZE])
        assert raw[p.HELLO_ACK_SIZE:] == link_security.tag(KEY, raw[:p.HELLO_ACK_SIZE])
        assert ack.seq == 9 and ack.session == SESSION
        skey = link_security.session_key(KEY, 9, SESSION, ack.server_time_ns)
        assert server.send_state(make_state(seq=3))         # the state the command echoes
        good = p.encode_command(make_command(seq=3))
        bad_crc = bytearray(good)
        bad_crc[30] ^= 1
        old_session = p.encode_command(CommandPacket(4, SESSION + 1, 0, (0.0, 0.0, 0.0), 0.0))
        other_key = sealed(good, bytes(32))
        for datagram in (b'not a delta packet', sealed(good, skey)[:-2], sealed(bad_crc, skey),
                         sealed(old_session, skey), bytes(good), other_key,
                         sealed(good, KEY)):    # the shared key is not the session key
            peer.sendto(datagram, server.address)
        stranger.sendto(sealed(good, skey), server.address)
        peer.sendto(sealed(good, skey), server.address)
        assert server.receive_command(timeout=1.0) == make_command(seq=3)
        s = server.stats
        assert s.malformed == {'size': 1, 'magic': 1, 'checksum': 1, 'unauthenticated': 1,
                               'forged': 2}
        assert (s.foreign, s.wrong_session, s.accepted) == (1, 1, 1)


def test_loopback_server_passes_non_finite_commands_to_safety() -> None:
    """A NaN command is delivered by the server endpoint, for the supervisor's safe state."""
    with connected() as (server, client):
        assert server.send_state(make_state(seq=0))
        client.send_command(CommandPacket(0, SESSION, 0, (math.nan, 0.0, 0.0), 0.0))
        got = server.receive_command(timeout=1.0)
        assert got is not None and math.isnan(got.servo_torques[0])


@pytest.mark.parametrize('forged', [2**64 - 1, 8, 1])
def test_loopback_server_drops_a_command_echoing_no_recent_state(forged: int) -> None:
    """A seq above the newest state sent (2**64 - 1) or too old is counted; none blocks."""
    with connected(info=ServerInfo(max_command_age=3)) as (server, client):
        for k in range(8):
            assert server.send_state(make_state(seq=k))
        client.send_command(CommandPacket(forged, SESSION, 0, (7.2, 7.2, 7.2), 0.0))
        assert server.receive_command(timeout=0.2) is None
        assert server.stats.not_recent == 1 and server.stats.accepted == 0
        for k in range(7, 12):                  # the path stays open
            if k > 7:
                assert server.send_state(make_state(seq=k))
            client.send_command(CommandPacket(k, SESSION, 0, (0.1 * k, 0.0, 0.0), 0.0))
            got = server.receive_command(timeout=1.0)
            assert got is not None and got.seq == k
        s = server.stats
        assert (s.accepted, s.not_recent, s.out_of_order) == (5, 1, 0)
        assert s.received == s.accepted + s.duplicate + s.out_of_order + s.not_recent


def test_client_startup_fails_naming_host_and_port() -> None:
    """With nothing listening, handshake fails within its timeout, naming host:port."""
    port = free_udp_port()
    with ClientEndpoint(HOST, port, key=KEY) as client:
        t0 = time.monotonic()
        with pytest.raises(ConnectionError) as info:
            client.handshake(timeout=0.3, retry_interval=0.05)
        elapsed = time.monotonic() - t0
    assert str(info.value).startswith(
        f'no servo-board server answered at 127.0.0.1:{port} within 0.3 s')
    assert 0.25 < elapsed < 2.0


def test_client_reports_server_version_mismatch() -> None:
    """A server of another protocol version is reported as such, not as a timeout."""
    def reply(data: bytes) -> bytes:
        ack = p.encode_hello_ack(make_ack(seq=p.decode_hello(data[:p.HELLO_SIZE]).seq))
        struct.pack_into('<H', ack, 4, OTHER)
        return bytes(reseal(ack))

    with fake_server(reply) as addr, ClientEndpoint(*addr, key=KEY) as client:
        with pytest.raises(ConnectionError, match=f'speaks protocol version {OTHER}, '
                                                  f'this client speaks {V}'):
            client.handshake(timeout=2.0)


def test_server_answers_other_version_hello_without_adopting_peer() -> None:
    """A hello of another version gets a hello-ack of ours (so the client can say why)."""
    with ServerEndpoint(HOST, 0, key=KEY, session=SESSION) as server, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as old:
        old.settimeout(1.0)
        hello = p.encode_hello(HelloPacket(1, 'other-client')) + b'\0' * 8
        struct.pack_into('<H', hello, 4, OTHER)
        old.sendto(bytes(hello), server.address)
        assert server.receive_command(timeout=0.5) is None
        assert p.peek_header(old.recv(p.MAX_DATAGRAM)) == (V, p.PacketType.HELLO_ACK)
        assert server.peer is None and server.stats.malformed == {'version': 1}


def test_server_bind_error_names_address() -> None:
    """Binding a port already in use fails with a message naming host and port."""
    with ServerEndpoint(HOST, 0, key=KEY) as first:
        host, port = first.address
        with pytest.raises(OSError, match=f'cannot bind servo-board server to {host}:{port}'):
            ServerEndpoint(host, port, key=KEY)
