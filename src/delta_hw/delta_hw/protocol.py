"""ROS-free, versioned UDP protocol between the hardware bridge and the servo-board server."""

# The byte layouts, the version policy and the safety semantics are specified in
# PROTOCOL.md next to this package; the tests in test/test_protocol.py pin this module to
# that document (sizes, offsets, CRC) so the two cannot drift apart silently.

import collections
import dataclasses
import enum
import hmac
import math
import random
import socket
import statistics
import struct
import threading
import time
from typing import Callable, cast, Final, Self
import zlib

from delta_hw.link_security import AllowList, DEFAULT_ALLOW, session_key, TAG_SIZE
from delta_hw.safety import (
    check_limits,
    Decision,
    is_stale,
    limit_command,
    LOST_SAMPLES,
    Mode,
    ServoSafety,
    STATUS_BAD_COMMAND,
    STATUS_CLAMPED,
    STATUS_SAFE_STATE,
    STATUS_STALE,
)

# --------------------------------------------------------------------------- constants

MAGIC: Final = b'DLTA'
"""First four bytes of every packet (ASCII 'DLTA', 0x44 0x4C 0x54 0x41)."""

PROTOCOL_VERSION: Final = 4
"""The only version this module speaks; receivers require an exact match.

4: authenticated links: every packet is followed by an HMAC-SHA256 tag (shared key for
HELLO and HELLO_ACK, a per-handshake session key for STATE and COMMAND); a live session is
not taken over (a HELLO from another address is refused while the peer is live); an
allow-list of client addresses; a bounded receive budget per interrupt.

3: stops that hold (the safe state is the board's category 1 stop, then the holding
brakes, status bit 11 BRAKES_ENGAGED; a command stream lost for lost_samples disarms);
only echoes of recent states are taken; a new session counts the ARM level as set.

2: the safety semantic of delta_hw.safety (a stale, non-finite or REQUEST_SAFE_STATE
command gives the safe state only while it is the newest; no latched trip, so TRIPPED is
gone and bit 4 is reserved; ARMED is the mode, SAFE_STATE says whether the drives are off).
1: the same layouts, with latched trips.
"""

DEFAULT_HOST: Final = '127.0.0.1'
DEFAULT_PORT: Final = 47001

SAMPLE_PERIOD_NS: Final = 880_000
"""The MR-MC210 interrupt period of the paper (0.88 ms, about 1.1 kHz)."""

DEFAULT_TAU_PEAK: Final = 7.2
"""Servo torque limit in N m (HG-KR73 peak torque)."""

DEFAULT_FINGER_SPEED_LIMIT: Final = 0.05
"""Finger velocity command limit in m/s (assumed; the gripper's data is not in the paper)."""

DEFAULT_MAX_COMMAND_AGE: Final = 3
"""A command older than this many samples is stale (about 2.6 ms at 0.88 ms)."""

NO_COMMAND: Final = 2**64 - 1
"""`StatePacket.applied_seq` when no command was applied at that sample."""

SEQ_MAX: Final = 2**64 - 1
NAME_SIZE: Final = 16
MAX_DATAGRAM: Final = 2048
"""Receive buffer size; longer datagrams are cut here and still rejected as oversized."""

DEFAULT_PEER_TIMEOUT: Final = 0.5
"""A peer is live while its last authenticated packet is younger than this, s."""

DEFAULT_RECEIVE_BUDGET: Final = 32
"""Datagrams a server reads at most per receive call (one interrupt's share)."""

_SO_RXQ_OVFL: Final = 40
"""Linux SO_RXQ_OVFL: the kernel reports the datagrams it dropped on a full buffer."""


class PacketType(enum.IntEnum):
    """Packet type byte (offset 6)."""

    HELLO = 1
    """Client -> server: open a session, ask for server info."""
    HELLO_ACK = 2
    """Server -> client: protocol version, session id and server info."""
    STATE = 3
    """Server -> client: one servo-board sample, sent at every interrupt."""
    COMMAND = 4
    """Client -> server: torques and finger velocity answering one state."""


class StateFlag(enum.IntFlag):
    """Status bits of a state (and hello-ack) packet; unlisted bits are reserved (0)."""

    ARMED = 1 << 0
    """The drives are armed: they apply the newest command unless SAFE_STATE is set too."""
    ESTOP = 1 << 1
    """The e-stop is latched (hardware input or software request) until a RESET."""
    SAFE_STATE = 1 << 2
    """The command is not applied: the drives stop and hold (always when not ARMED)."""
    FAULT = 1 << 3
    """Amplifier or board fault, latched; details in `fault_code`."""
    TORQUE_CLAMPED = 1 << 5
    """At least one applied torque was saturated at the servo limit in this sample."""
    FINGER_CLAMPED = 1 << 6
    """The applied finger velocity was saturated at the finger speed limit."""
    COMMAND_MISSED = 1 << 7
    """The command answering sample k - 1 had not arrived at sample k."""
    COMMAND_STALE = 1 << 8
    """Armed, in the safe state: the newest command is stale (or there is none)."""
    COMMAND_INVALID = 1 << 9
    """Armed, in the safe state: the newest command holds a non-finite value."""
    SIMULATED = 1 << 10
    """The server is an emulator or simulator, not the servo board."""
    BRAKES_ENGAGED = 1 << 11
    """The servos' holding brakes hold (after a stop ended, or while disarmed from start)."""


class CommandFlag(enum.IntFlag):
    """Request bits of a command packet; unlisted bits are reserved (0)."""

    ARM = 1 << 0
    """Level: the client wants the drives armed; a rising edge arms, clearing it disarms."""
    REQUEST_SAFE_STATE = 1 << 1
    """The safe state while this is the newest command (not latched)."""
    ESTOP = 1 << 2
    """Software e-stop (latched until RESET)."""
    RESET = 1 << 3
    """Clear a latched e-stop; the server returns to disarmed (a fault stays)."""


# --------------------------------------------------------------------------- errors


class ProtocolError(ValueError):
    """A datagram that is not a valid packet of the expected kind."""

    reason = 'malformed'
    """Short key used for the `LinkStats.malformed` counters."""


class PacketSizeError(ProtocolError):
    """The datagram length does not match the packet's fixed size."""

    reason = 'size'


class TruncatedPacketError(PacketSizeError):
    """The datagram is shorter than the packet."""


class OversizedPacketError(PacketSizeError):
    """The datagram is longer than the packet (extra bytes)."""


class BadMagicError(ProtocolError):
    """The first four bytes are not `MAGIC`."""

    reason = 'magic'


class UnsupportedVersionError(ProtocolError):
    """The packet's protocol version is not `PROTOCOL_VERSION`."""

    reason = 'version'

    def __init__(self, got: int, expected: int = PROTOCOL_VERSION) -> None:
        """Name the version received and the version expected."""
        super().__init__(f'unsupported protocol version {got}, expected {expected}')
        self.got = got
        self.expected = expected


class WrongPacketTypeError(ProtocolError):
    """The packet type byte is not the one expected (or not a known type)."""

    reason = 'type'


class ChecksumError(ProtocolError):
    """The CRC-32 trailer does not match the packet bytes."""

    reason = 'checksum'


class UnauthenticatedError(ProtocolError):
    """The datagram has the packet's size without the authentication tag (or no key yet)."""

    reason = 'unauthenticated'


class AuthenticationError(ProtocolError):
    """The HMAC-SHA256 tag does not verify: forged, altered, or of another key or session."""

    reason = 'forged'


class NonFiniteValueError(ProtocolError):
    """A float field is NaN or infinite; `packet` holds the otherwise valid packet."""

    reason = 'non_finite'

    def __init__(self, message: str, packet: object) -> None:
        """Keep the decoded packet so a server can still act on it (the safe state)."""
        super().__init__(message)
        self.packet = packet


# --------------------------------------------------------------------------- layouts

HEADER: Final = struct.Struct('<4sHBBIIQ')
"""magic, version, type, reserved, session, flags, seq (24 bytes)."""
HEADER_PREFIX: Final = struct.Struct('<4sHBB')
"""The frozen part of the header that never changes across versions (bytes 0..7)."""
CRC: Final = struct.Struct('<I')

_STATE: Final = struct.Struct('<4sHBBIIQ' 'q3d3d3ddd2hIQQ' 'I')
_COMMAND: Final = struct.Struct('<4sHBBIIQ' '3dd' 'I')
_HELLO: Final = struct.Struct('<4sHBBIIQ' f'{NAME_SIZE}s' 'I')
_HELLO_ACK: Final = struct.Struct('<4sHBBIIQ' f'QqddI{NAME_SIZE}s' 'I')

_HELLO_T: Final = int(PacketType.HELLO)
_HELLO_ACK_T: Final = int(PacketType.HELLO_ACK)
_STATE_T: Final = int(PacketType.STATE)
_COMMAND_T: Final = int(PacketType.COMMAND)

HEADER_SIZE: Final = HEADER.size
STATE_SIZE: Final = _STATE.size
COMMAND_SIZE: Final = _COMMAND.size
HELLO_SIZE: Final = _HELLO.size
HELLO_ACK_SIZE: Final = _HELLO_ACK.size

PACKET_SIZES: Final = {
    PacketType.HELLO: HELLO_SIZE,
    PacketType.HELLO_ACK: HELLO_ACK_SIZE,
    PacketType.STATE: STATE_SIZE,
    PacketType.COMMAND: COMMAND_SIZE,
}

Vector3 = tuple[float, float, float]
Buffer = bytes | bytearray | memoryview


# --------------------------------------------------------------------------- packets
# Packets are mutable slots dataclasses: a frozen one costs about 2 µs more per decode
# (object.__setattr__ per field), which is most of the decode time at 1.1 kHz.


@dataclasses.dataclass(slots=True)
class StatePacket:
    """One servo-board sample k (server -> client), sent at every 0.88 ms interrupt."""

    seq: int
    """Sample index k, uint64, 0 at server start, +1 per interrupt; never wraps."""
    session: int
    """Server session id (uint32, random per server start, never 0)."""
    flags: int
    """`StateFlag` bits."""
    server_time_ns: int
    """Hardware time stamp of the sample, ns since server start (int64)."""
    servo_angles: Vector3
    """Servo (proximal link) angles y in rad."""
    servo_velocities: Vector3
    """Servo angular velocities in rad/s."""
    applied_torques: Vector3
    """Drive torques applied at this sample in N m (after clamping; 0 in the safe state)."""
    finger_separation: float
    """Distance between the two fingers in m."""
    finger_velocity: float
    """Rate of change of the finger separation in m/s (positive opening)."""
    tactile_raw: tuple[int, int]
    """Raw A/D counts (int16) of the left and right finger sensors (f1, f2)."""
    fault_code: int
    """Server-specific fault detail (uint32), 0 when FAULT is clear."""
    commands_missed: int
    """Samples, since the session started, at which the command for k - 1 had not arrived."""
    applied_seq: int
    """Echo seq of the command applied at this sample, or `NO_COMMAND`."""


@dataclasses.dataclass(slots=True)
class CommandPacket:
    """Drive command (client -> server) answering the state with seq `seq`."""

    seq: int
    """Echo of the `StatePacket.seq` this command answers."""
    session: int
    """Echo of the `StatePacket.session` this command answers."""
    flags: int
    """`CommandFlag` bits."""
    servo_torques: Vector3
    """Requested drive torques in N m (the server clamps them to its limit)."""
    finger_velocity: float
    """Requested finger opening velocity in m/s (the gripper D/A is velocity driven)."""


@dataclasses.dataclass(slots=True)
class HelloPacket:
    """Session request (client -> server)."""

    seq: int
    """Client nonce, echoed by the answering hello-ack."""
    client_name: str = ''
    """Up to 16 ASCII characters identifying the client (logs only)."""


@dataclasses.dataclass(slots=True)
class HelloAckPacket:
    """Answer to a hello (server -> client), carrying the server's session and info."""

    seq: int
    """Echo of the hello's nonce."""
    session: int
    """Session id the server stamps on every state."""
    flags: int
    """Current `StateFlag` bits of the server."""
    sample_period_ns: int
    """Interrupt period in ns (880000 for the MR-MC210 set-up)."""
    server_time_ns: int
    """Server time when the answer was sent, ns since server start."""
    tau_peak: float
    """Torque limit applied to every servo, N m."""
    finger_speed_limit: float
    """Finger velocity limit, m/s."""
    max_command_age: int
    """Watchdog limit N: a command more than N samples old is stale."""
    server_name: str = ''
    """Up to 16 ASCII characters identifying the server."""


Packet = StatePacket | CommandPacket | HelloPacket | HelloAckPacket


# --------------------------------------------------------------------------- helpers


def _encode_name(name: str) -> bytes:
    raw = name.encode('ascii')
    if len(raw) > NAME_SIZE:
        raise ValueError(f'name {name!r} is longer than {NAME_SIZE} ASCII characters')
    return raw


def _decode_name(raw: bytes) -> str:
    return raw.rstrip(b'\0').decode('ascii', errors='replace')


def _out(out: bytearray | None, size: int, what: str) -> bytearray:
    if out is None:
        return bytearray(size)
    if len(out) < size:
        raise ValueError(f'{what} buffer has {len(out)} bytes, needs {size}')
    return out


def _seal(out: bytearray, size: int) -> None:
    """Write the CRC-32 of bytes [0, size - 4) into the last four bytes of the packet."""
    CRC.pack_into(out, size - 4, zlib.crc32(memoryview(out)[:size - 4]))


def _check_frame(buf: Buffer, size: int, ptype: int, fields: tuple) -> None:
    """Validate length, magic, version, type and CRC in that order (raise on the first)."""
    n = len(buf)
    if n != size:
        name = PacketType(ptype).name
        if n < size:
            raise TruncatedPacketError(f'{name} packet truncated: {n} bytes, expected {size}')
        raise OversizedPacketError(f'{name} packet too long: {n} bytes, expected {size}')
    if fields[0] != MAGIC:
        raise BadMagicError(f'bad magic {bytes(fields[0])!r}, expected {MAGIC!r}')
    if fields[1] != PROTOCOL_VERSION:
        raise UnsupportedVersionError(fields[1])
    if fields[2] != ptype:
        raise WrongPacketTypeError(f'wrong packet type {_type_name(fields[2])}, '
                                   f'expected {PacketType(ptype).name}')
    crc = zlib.crc32(buf[:size - 4] if isinstance(buf, bytes) else memoryview(buf)[:size - 4])
    if crc != fields[-1]:
        raise ChecksumError(f'bad checksum in {PacketType(ptype).name} packet: '
                            f'stored 0x{fields[-1]:08x}, computed 0x{crc:08x}')


def _type_name(value: int) -> str:
    try:
        return PacketType(value).name
    except ValueError:
        return f'{value} (unknown)'


def _first_non_finite(names: tuple[str, ...], values: tuple[float, ...]) -> str | None:
    """Return 'name = value' of the first non-finite value, or None when all are finite."""
    # Fast path: the sum of finite values is finite unless it overflows, which the
    # per-value loop below then tells apart from a real NaN/inf.
    if math.isfinite(sum(values)):
        return None
    for name, value in zip(names, values):
        if not math.isfinite(value):
            return f'{name} = {value}'
    return None


_STATE_FLOATS: Final = ('servo_angles[0]', 'servo_angles[1]', 'servo_angles[2]',
                        'servo_velocities[0]', 'servo_velocities[1]', 'servo_velocities[2]',
                        'applied_torques[0]', 'applied_torques[1]', 'applied_torques[2]',
                        'finger_separation', 'finger_velocity')
_COMMAND_FLOATS: Final = ('servo_torques[0]', 'servo_torques[1]', 'servo_torques[2]',
                          'finger_velocity')
_ACK_FLOATS: Final = ('tau_peak', 'finger_speed_limit')


# --------------------------------------------------------------------------- codecs


def encode_state(packet: StatePacket, out: bytearray | None = None) -> bytearray:
    """Encode a state packet into `out` (preallocated, reused) or a new buffer.

    Non-finite floats are encoded as given (the receiver rejects them); integers out of
    range of their field raise ValueError.
    """
    buf = _out(out, STATE_SIZE, 'state')
    a, v, u = packet.servo_angles, packet.servo_velocities, packet.applied_torques
    try:
        _STATE.pack_into(buf, 0, MAGIC, PROTOCOL_VERSION, _STATE_T, 0,
                         packet.session, packet.flags, packet.seq, packet.server_time_ns,
                         a[0], a[1], a[2], v[0], v[1], v[2], u[0], u[1], u[2],
                         packet.finger_separation, packet.finger_velocity,
                         packet.tactile_raw[0], packet.tactile_raw[1], packet.fault_code,
                         packet.commands_missed, packet.applied_seq, 0)
    except struct.error as exc:
        raise ValueError(f'cannot encode state packet: {exc}') from exc
    _seal(buf, STATE_SIZE)
    return buf


def decode_state(buf: Buffer) -> StatePacket:
    """Decode and validate a state packet (see `ProtocolError` subclasses for failures)."""
    fields = _STATE.unpack_from(buf) if len(buf) == STATE_SIZE else ()
    _check_frame(buf, STATE_SIZE, _STATE_T, fields)
    (_, _, _, _, session, flags, seq, t_ns, a0, a1, a2, v0, v1, v2, u0, u1, u2,
     sep, fvel, c0, c1, fault, missed, applied, _) = fields
    packet = StatePacket(seq, session, flags, t_ns, (a0, a1, a2), (v0, v1, v2),
                         (u0, u1, u2), sep, fvel, (c0, c1), fault, missed, applied)
    bad = _first_non_finite(_STATE_FLOATS, fields[8:19])
    if bad is not None:
        raise NonFiniteValueError(f'non-finite value in STATE packet seq {seq}: {bad}', packet)
    return packet


def encode_command(packet: CommandPacket, out: bytearray | None = None) -> bytearray:
    """Encode a command packet into `out` (preallocated, reused) or a new buffer.

    Non-finite values are encoded as given: on the wire they give the server's safe state.
    """
    buf = _out(out, COMMAND_SIZE, 'command')
    u = packet.servo_torques
    try:
        _COMMAND.pack_into(buf, 0, MAGIC, PROTOCOL_VERSION, _COMMAND_T, 0,
                           packet.session, packet.flags, packet.seq, u[0], u[1], u[2],
                           packet.finger_velocity, 0)
    except struct.error as exc:
        raise ValueError(f'cannot encode command packet: {exc}') from exc
    _seal(buf, COMMAND_SIZE)
    return buf


def decode_command(buf: Buffer, *, allow_non_finite: bool = False) -> CommandPacket:
    """Decode and validate a command packet.

    With `allow_non_finite` a NaN/inf torque or velocity is returned instead of raised, so
    that the server's `DriveSupervisor` can give the safe state for it.
    """
    fields = _COMMAND.unpack_from(buf) if len(buf) == COMMAND_SIZE else ()
    _check_frame(buf, COMMAND_SIZE, _COMMAND_T, fields)
    _, _, _, _, session, flags, seq, u0, u1, u2, fvel, _ = fields
    packet = CommandPacket(seq, session, flags, (u0, u1, u2), fvel)
    if not allow_non_finite:
        bad = _first_non_finite(_COMMAND_FLOATS, fields[7:11])
        if bad is not None:
            raise NonFiniteValueError(
                f'non-finite value in COMMAND packet seq {seq}: {bad}', packet)
    return packet


def encode_hello(packet: HelloPacket, out: bytearray | None = None) -> bytearray:
    """Encode a hello packet (session and flags are 0)."""
    buf = _out(out, HELLO_SIZE, 'hello')
    try:
        _HELLO.pack_into(buf, 0, MAGIC, PROTOCOL_VERSION, _HELLO_T, 0, 0, 0,
                         packet.seq, _encode_name(packet.client_name), 0)
    except struct.error as exc:
        raise ValueError(f'cannot encode hello packet: {exc}') from exc
    _seal(buf, HELLO_SIZE)
    return buf


def decode_hello(buf: Buffer) -> HelloPacket:
    """Decode and validate a hello packet."""
    fields = _HELLO.unpack_from(buf) if len(buf) == HELLO_SIZE else ()
    _check_frame(buf, HELLO_SIZE, _HELLO_T, fields)
    return HelloPacket(fields[6], _decode_name(fields[7]))


def encode_hello_ack(packet: HelloAckPacket, out: bytearray | None = None) -> bytearray:
    """Encode a hello-ack packet."""
    buf = _out(out, HELLO_ACK_SIZE, 'hello-ack')
    try:
        _HELLO_ACK.pack_into(buf, 0, MAGIC, PROTOCOL_VERSION, _HELLO_ACK_T, 0,
                             packet.session, packet.flags, packet.seq,
                             packet.sample_period_ns, packet.server_time_ns, packet.tau_peak,
                             packet.finger_speed_limit, packet.max_command_age,
                             _encode_name(packet.server_name), 0)
    except struct.error as exc:
        raise ValueError(f'cannot encode hello-ack packet: {exc}') from exc
    _seal(buf, HELLO_ACK_SIZE)
    return buf


def decode_hello_ack(buf: Buffer) -> HelloAckPacket:
    """Decode and validate a hello-ack packet."""
    fields = _HELLO_ACK.unpack_from(buf) if len(buf) == HELLO_ACK_SIZE else ()
    _check_frame(buf, HELLO_ACK_SIZE, _HELLO_ACK_T, fields)
    (_, _, _, _, session, flags, seq, period, t_ns, tau_peak, finger_limit, max_age,
     name, _) = fields
    packet = HelloAckPacket(seq, session, flags, period, t_ns, tau_peak, finger_limit,
                            max_age, _decode_name(name))
    bad = _first_non_finite(_ACK_FLOATS, (tau_peak, finger_limit))
    if bad is not None:
        raise NonFiniteValueError(f'non-finite value in HELLO_ACK packet: {bad}', packet)
    return packet


def peek_header(buf: Buffer) -> tuple[int, int]:
    """Return (version, type) of a datagram after checking only its length and magic.

    Bytes 0..7 (magic, version, type, reserved) keep their layout in every protocol
    version, so this works on packets of versions this module cannot decode.
    """
    if len(buf) < HEADER_PREFIX.size:
        raise TruncatedPacketError(
            f'datagram truncated: {len(buf)} bytes, shorter than the '
            f'{HEADER_PREFIX.size}-byte header prefix')
    magic, version, ptype, _ = HEADER_PREFIX.unpack_from(buf)
    if magic != MAGIC:
        raise BadMagicError(f'bad magic {bytes(magic)!r}, expected {MAGIC!r}')
    return version, ptype


_DECODERS: Final[dict[int, Callable[[Buffer], Packet]]] = {
    PacketType.HELLO: decode_hello,
    PacketType.HELLO_ACK: decode_hello_ack,
    PacketType.STATE: decode_state,
    PacketType.COMMAND: decode_command,
}


def decode_packet(buf: Buffer) -> Packet:
    """Decode a datagram of any type: magic, version and type first, then the full check."""
    version, ptype = peek_header(buf)
    if version != PROTOCOL_VERSION:
        raise UnsupportedVersionError(version)
    decoder = _DECODERS.get(ptype)
    if decoder is None:
        raise WrongPacketTypeError(f'unknown packet type {ptype}')
    return decoder(buf)


def seal_frame(out: bytearray, size: int, key: bytes) -> int:
    """Write the HMAC-SHA256 tag of out[:size] after it; return the datagram's length."""
    out[size:size + TAG_SIZE] = hmac.digest(key, memoryview(out)[:size], 'sha256')
    return size + TAG_SIZE


def open_frame(view: memoryview, size: int, key: bytes | None, ptype: int) -> memoryview:
    """Check a datagram's length and tag; return the packet (the bytes before the tag).

    Raise UnauthenticatedError for a packet sent without a tag (or when there is no key
    to check it with yet), a PacketSizeError for any other wrong length, and
    AuthenticationError when the tag does not verify.
    """
    n = len(view)
    name = PacketType(ptype).name
    if n != size + TAG_SIZE:
        if n == size:
            raise UnauthenticatedError(f'{name} packet without its authentication tag '
                                       f'({n} bytes, expected {size + TAG_SIZE})')
        if n < size + TAG_SIZE:
            raise TruncatedPacketError(f'{name} datagram truncated: {n} bytes, expected '
                                       f'{size + TAG_SIZE}')
        raise OversizedPacketError(f'{name} datagram too long: {n} bytes, expected '
                                   f'{size + TAG_SIZE}')
    if key is None:
        raise UnauthenticatedError(f'{name} packet before a handshake: no session key')
    body = view[:size]
    if not hmac.compare_digest(hmac.digest(key, body, 'sha256'), view[size:]):
        raise AuthenticationError(f'{name} packet with a tag that does not verify (forged, '
                                  'altered, or of another key or session)')
    return body


def command_for(state: StatePacket, servo_torques: Vector3, finger_velocity: float,
                flags: int = 0) -> CommandPacket:
    """Build the command answering `state` (echoing its seq and session)."""
    return CommandPacket(state.seq, state.session, flags, servo_torques, finger_velocity)


# --------------------------------------------------------------------------- tactile


@dataclasses.dataclass(slots=True, frozen=True)
class TactileCalibration:
    """Linear A/D conversion of one piezoelectric finger sensor: f = scale (counts - offset).

    The defaults (1 mN per count, full scale about 32.8 N, no offset) are assumed values;
    the real ones come from calibrating each sensor against a reference load.
    """

    scale_n_per_count: float = 1.0e-3
    """Newtons per A/D count (non-zero; negative if the sensor's sign is reversed)."""
    offset_counts: float = 0.0
    """A/D reading at zero force (counts)."""

    def __post_init__(self) -> None:
        """Reject a zero or non-finite scale and a non-finite offset."""
        if not math.isfinite(self.scale_n_per_count) or self.scale_n_per_count == 0.0:
            raise ValueError(f'tactile scale must be finite and non-zero, '
                             f'got {self.scale_n_per_count}')
        if not math.isfinite(self.offset_counts):
            raise ValueError(f'tactile offset must be finite, got {self.offset_counts}')

    def to_newtons(self, counts: int) -> float:
        """Convert raw A/D counts to the contact force in N."""
        return self.scale_n_per_count * (counts - self.offset_counts)

    def to_counts(self, force_n: float) -> int:
        """Convert a force in N to the nearest int16 A/D count, saturating at the range."""
        counts = round(force_n / self.scale_n_per_count + self.offset_counts)
        return max(-32768, min(32767, counts))


def tactile_forces(state: StatePacket,
                   calibration: tuple[TactileCalibration, TactileCalibration]
                   ) -> tuple[float, float]:
    """Return the finger forces (f1, f2) in N of a state packet."""
    return (calibration[0].to_newtons(state.tactile_raw[0]),
            calibration[1].to_newtons(state.tactile_raw[1]))


# --------------------------------------------------------------------------- sequencing


@dataclasses.dataclass(slots=True)
class LinkStats:
    """Counters of one receiving side.

    received == accepted + duplicate + out_of_order + wrong_session + not_recent.
    """

    received: int = 0
    """Well-formed data packets (state or command) offered to the sequence filter."""
    accepted: int = 0
    """Packets passed on (newer than every packet before)."""
    duplicate: int = 0
    """Dropped: same seq as the newest accepted packet."""
    out_of_order: int = 0
    """Dropped: older than the newest accepted packet (arrived late)."""
    wrong_session: int = 0
    """Dropped: session id other than the one the filter is bound to."""
    gaps: int = 0
    """Accepted packets that skipped at least one seq."""
    gap_samples: int = 0
    """Total number of seqs skipped (missing) at acceptance."""
    foreign: int = 0
    """Datagrams from an address other than the peer (server side)."""
    not_recent: int = 0
    """Dropped (server side): a command of this session echoing no recent state, i.e. a seq
    above the newest state sent or more than the watchdog limit below it."""
    not_allowed: int = 0
    """Datagrams from a host outside the server's allow-list (dropped unread)."""
    refused_hellos: int = 0
    """HELLOs from another address while the peer is live (server side; not answered)."""
    replayed_hellos: int = 0
    """Authenticated HELLOs whose nonce was seen before in another handshake (server)."""
    superseded: int = 0
    """Accepted commands overtaken by a newer one within the same receive (never used)."""
    budget_exhausted: int = 0
    """Receives that read their whole budget (what is left waits for the next one)."""
    overflow: int = 0
    """Datagrams the kernel dropped because the socket's buffer was full (Linux)."""
    malformed: dict[str, int] = dataclasses.field(default_factory=dict)
    """Datagrams rejected by the decoder, keyed by `ProtocolError.reason` ('forged': the
    tag does not verify; 'unauthenticated': no tag, or none expected yet)."""

    @property
    def malformed_total(self) -> int:
        """Total of the malformed counters."""
        return sum(self.malformed.values())


class SequenceFilter:
    """Newest-wins sequence filter used by both sides, with counters in `stats`.

    The bridge filters states by their sample seq; the server filters commands by their
    echo seq. A packet is accepted only if its seq is greater than the newest accepted one;
    duplicates and older packets are dropped and counted, and skipped seqs are counted as
    gap samples. Seqs are uint64 counting from 0 and never wrap in practice (2**64 samples
    at 1.1 kHz is over 5e8 years), so plain integer comparison is exact. A filter bound to
    a session drops packets of other sessions; unbound, it binds to the first accepted.
    """

    __slots__ = ('stats', 'session', 'newest')

    def __init__(self, session: int | None = None) -> None:
        """Create a filter, bound to `session` or to the first accepted packet's session."""
        self.stats = LinkStats()
        self.session = session
        self.newest: int | None = None
        """Seq of the newest accepted packet, None before the first."""

    def accept(self, seq: int, session: int | None = None) -> bool:
        """Offer a well-formed packet; return True if it is new and must be used."""
        stats = self.stats
        stats.received += 1
        if session is not None:
            if self.session is None:
                self.session = session
            elif session != self.session:
                stats.wrong_session += 1
                return False
        newest = self.newest
        if newest is not None:
            if seq <= newest:
                if seq == newest:
                    stats.duplicate += 1
                else:
                    stats.out_of_order += 1
                return False
            if seq > newest + 1:
                stats.gaps += 1
                stats.gap_samples += seq - newest - 1
        self.newest = seq
        stats.accepted += 1
        return True

    def count_malformed(self, error: ProtocolError) -> None:
        """Count a datagram the decoder rejected, under its reason."""
        malformed = self.stats.malformed
        malformed[error.reason] = malformed.get(error.reason, 0) + 1

    def reset(self, session: int | None = None) -> None:
        """Forget the newest seq and rebind (the counters are kept)."""
        self.session = session
        self.newest = None


# --------------------------------------------------------------------------- safety
# The decision itself is delta_hw.safety (shared with the simulated servo board); this
# section is the protocol's side of it: the watchdog and clamp rules for clients, and the
# server's supervisor that turns request bits into mode changes and decisions into bits.


@dataclasses.dataclass(slots=True, frozen=True)
class CommandWatchdog:
    """Stale-command rule (`delta_hw.safety.is_stale`): a command echoing e is k - e old.

    Nominally the command answering k - 1 is applied at k (age 1). It is stale when its
    age exceeds `max_age_samples`, when there is none, or when it claims a sample the
    server has not produced yet (negative age).
    """

    max_age_samples: int = DEFAULT_MAX_COMMAND_AGE
    """N: the largest accepted age in samples (>= 1)."""

    def __post_init__(self) -> None:
        """Reject N < 1 (no command could ever be fresh)."""
        if self.max_age_samples < 1:
            raise ValueError(f'max_age_samples must be >= 1, got {self.max_age_samples}')

    def age(self, sample: int, echo_seq: int | None) -> int | None:
        """Age in samples of the command echoing `echo_seq` at `sample`, None without one."""
        return None if echo_seq is None else sample - echo_seq

    def is_stale(self, sample: int, echo_seq: int | None) -> bool:
        """Return True if the command must not be applied at `sample` (safe state)."""
        return echo_seq is None or is_stale(sample, echo_seq, self.max_age_samples)


@dataclasses.dataclass(slots=True, frozen=True)
class SanitizedCommand:
    """The values to apply after `sanitize_command`, with what was changed."""

    torques: Vector3
    """Drive torques in N m, each within [-tau_peak, tau_peak] (zero if safe_state)."""
    finger_velocity: float
    """Finger velocity in m/s within the limit (zero if safe_state)."""
    torque_clamped: bool
    """At least one torque was saturated."""
    finger_clamped: bool
    """The finger velocity was saturated."""
    safe_state: bool
    """A value was NaN or infinite: the command gives the safe state."""


def sanitize_command(torques: Vector3, finger_velocity: float, tau_peak: float,
                     finger_speed_limit: float) -> SanitizedCommand:
    """Saturate each torque at +-tau_peak and the finger velocity at +-finger_speed_limit.

    The server's own rule (`delta_hw.safety.limit_command`), for a client that checks its
    commands before sending (hardware_bridge does). Any non-finite value makes the whole
    command unusable: the result is zero torque and zero finger velocity with
    `safe_state` set (the server gives the safe state for such a command).
    """
    check_limits(tau_peak, finger_speed_limit)
    limited = limit_command(torques, finger_velocity, tau_peak, finger_speed_limit)
    if limited is None:
        return SanitizedCommand((0.0, 0.0, 0.0), 0.0, False, False, True)
    out, fv, torque_clamped, finger_clamped = limited
    return SanitizedCommand(out, fv, torque_clamped, finger_clamped, False)


@dataclasses.dataclass(slots=True, frozen=True)
class DriveDecision:
    """What the server does at one interrupt."""

    torques: Vector3
    """Drive torques to write to the amplifiers, N m (zero in the safe state)."""
    finger_velocity: float
    """Finger velocity to write to the gripper D/A, m/s (zero in the safe state)."""
    flags: int
    """`StateFlag` bits to report in this sample's state packet."""
    applied_seq: int
    """Echo seq of the command applied, or `NO_COMMAND`."""
    commands_missed: int
    """Cumulative missed-command count to report."""
    safety: Decision
    """The shared decision it was made from (a simulated board integrates with it)."""

    @property
    def safe_state(self) -> bool:
        """True when the command is not applied (the drives stop and hold)."""
        return bool(self.flags & StateFlag.SAFE_STATE)


# Plain ints: an IntFlag operation costs about a microsecond, and these run per interrupt.
_REQ_ARM: Final = int(CommandFlag.ARM)
_REQ_SAFE: Final = int(CommandFlag.REQUEST_SAFE_STATE)
_REQ_ESTOP: Final = int(CommandFlag.ESTOP)
_REQ_RESET: Final = int(CommandFlag.RESET)
_F_ARMED: Final = int(StateFlag.ARMED)
_F_ESTOP: Final = int(StateFlag.ESTOP)
_F_SAFE: Final = int(StateFlag.SAFE_STATE)
_F_FAULT: Final = int(StateFlag.FAULT)
_F_TORQUE_CLAMPED: Final = int(StateFlag.TORQUE_CLAMPED)
_F_FINGER_CLAMPED: Final = int(StateFlag.FINGER_CLAMPED)
_F_MISSED: Final = int(StateFlag.COMMAND_MISSED)
_F_STALE: Final = int(StateFlag.COMMAND_STALE)
_F_INVALID: Final = int(StateFlag.COMMAND_INVALID)
_MODE_FLAGS: Final = {Mode.DISARMED: 0, Mode.ARMED: _F_ARMED, Mode.ESTOP: _F_ESTOP,
                      Mode.FAULT: _F_FAULT}


def decision_flags(decision: Decision, mode: Mode) -> int:
    """Return the `StateFlag` bits of a shared decision, with the board's mode now."""
    status = decision.status
    flags = _MODE_FLAGS[mode]
    if status & STATUS_SAFE_STATE:
        flags |= _F_SAFE
    if status & STATUS_STALE:
        flags |= _F_STALE
    if status & STATUS_BAD_COMMAND:
        flags |= _F_INVALID
    if status & STATUS_CLAMPED:
        flags |= _F_TORQUE_CLAMPED
    if decision.finger_clamped:
        flags |= _F_FINGER_CLAMPED
    if decision.missed:
        flags |= _F_MISSED
    return flags


class DriveSupervisor:
    """The server side of the safety semantic of PROTOCOL.md, ROS-free and clock-free.

    The decision is `delta_hw.safety.ServoSafety`, the very class the simulated servo
    board decides with (`over` wraps a board's own); this class adds what the wire needs.
    Call `submit` with every command the sequence filter accepts and `step` once per
    interrupt k, before writing the amplifiers. `step` first acts on the request bits of
    the newest command, once per command and only if it is fresh (the bits of a stale
    command never act): ESTOP latches the e-stop; otherwise RESET clears it and disarms;
    then a rising edge of the ARM level arms (refused while an e-stop or a fault is
    latched) and ARM cleared while armed disarms. REQUEST_SAFE_STATE stays with its
    command: the safe state while that command is the newest. The e-stop input latches the
    e-stop and the fault input a fault. Then `ServoSafety.decide(k)`: stale, non-finite and
    safe-request commands give the safe state only while they are the newest; nothing but
    the e-stop and faults latches.
    """

    __slots__ = ('safety', 'newest', '_acted', '_arm_prev')

    def __init__(self, tau_peak: float = DEFAULT_TAU_PEAK,
                 finger_speed_limit: float = DEFAULT_FINGER_SPEED_LIMIT,
                 max_command_age: int = DEFAULT_MAX_COMMAND_AGE,
                 lost_samples: int = LOST_SAMPLES) -> None:
        """Create a disarmed supervisor with the server's limits."""
        self._bind(ServoSafety(tau_peak, max_command_age, finger_speed_limit, lost_samples))

    @classmethod
    def over(cls, shared: ServoSafety) -> 'DriveSupervisor':
        """Return a supervisor that decides with `shared` (e.g. a simulated board's)."""
        supervisor = cls.__new__(cls)
        supervisor._bind(shared)
        return supervisor

    def _bind(self, shared: ServoSafety) -> None:
        self.safety = shared
        """The shared safety decision (mode, newest command, missed count)."""
        self.newest: CommandPacket | None = None
        """The newest command submitted in this session."""
        self._acted: int | None = None
        self._arm_prev = True       # as after new_session: ARM must be seen cleared first

    @property
    def tau_peak(self) -> float:
        """Torque limit, N m."""
        return self.safety.tau_peak

    @property
    def finger_speed_limit(self) -> float:
        """Finger velocity limit, m/s."""
        return self.safety.finger_speed_limit

    @property
    def max_command_age(self) -> int:
        """Watchdog limit N in samples."""
        return self.safety.max_age

    @property
    def mode(self) -> Mode:
        """The drives' mode."""
        return self.safety.mode

    @property
    def commands_missed(self) -> int:
        """Missed commands counted in this session."""
        return self.safety.missed_commands

    def submit(self, command: CommandPacket) -> None:
        """Make `command` the newest (it must have passed the sequence filter)."""
        if self.safety.submit(command.seq, command.servo_torques, command.finger_velocity,
                              bool(command.flags & _REQ_SAFE)):
            self.newest = command

    def new_session(self) -> None:
        """Disarm and forget the command stream (a new client said hello).

        The ARM level counts as set: a client whose first commands carry ARM (one that
        kept its level across a reconnect or a server restart) does not arm; it must clear
        ARM and set it again, as after a RESET.
        """
        self.newest = None
        self._acted = None
        self._arm_prev = True
        self.safety.forget()
        self.safety.disarm()

    def _act(self, req: int) -> None:
        shared = self.safety
        if req & _REQ_ESTOP:
            shared.estop()
        elif req & _REQ_RESET:
            shared.reset()
        arm = bool(req & _REQ_ARM)
        if arm and not self._arm_prev:
            shared.arm()
        elif not arm and shared.mode is Mode.ARMED:
            shared.disarm()
        self._arm_prev = arm

    def step(self, sample: int, *, estop: bool = False, fault: bool = False) -> DriveDecision:
        """Decide the drive outputs for interrupt `sample` (k)."""
        shared = self.safety
        cmd = self.newest
        if cmd is not None and cmd.seq != self._acted:
            self._acted = cmd.seq
            if not is_stale(sample, cmd.seq, shared.max_age):
                self._act(cmd.flags)
        if estop:
            shared.estop()
        if fault:
            shared.fault('fault input of the servo board')
        d = shared.decide(sample)
        return DriveDecision(d.torque, d.finger_velocity, decision_flags(d, shared.mode),
                             NO_COMMAND if d.applied_seq is None else d.applied_seq,
                             d.missed_commands, d)


# --------------------------------------------------------------------------- UDP endpoints


@dataclasses.dataclass(slots=True, frozen=True)
class ServerInfo:
    """Static facts a server reports in its hello-ack."""

    sample_period_ns: int = SAMPLE_PERIOD_NS
    """Interrupt period in ns."""
    tau_peak: float = DEFAULT_TAU_PEAK
    """Torque limit per servo, N m."""
    finger_speed_limit: float = DEFAULT_FINGER_SPEED_LIMIT
    """Finger velocity limit, m/s."""
    max_command_age: int = DEFAULT_MAX_COMMAND_AGE
    """Watchdog limit N in samples."""
    name: str = 'delta_hw'
    """Server name, up to 16 ASCII characters."""


def _recv_into(sock: socket.socket, buf: bytearray,
               timeout: float) -> tuple[int, tuple[str, int]] | None:
    """Receive one datagram into `buf` within `timeout` s (0: only if one is pending)."""
    sock.settimeout(max(0.0, timeout))
    try:
        return sock.recvfrom_into(buf)
    except (BlockingIOError, TimeoutError, InterruptedError):
        return None
    except ConnectionRefusedError:
        # An ICMP port-unreachable for an earlier send: nobody listens (yet).
        return None


class _Endpoint:
    """Socket, buffers, key and sequence filter shared by both endpoints."""

    def __init__(self, key: bytes) -> None:
        if not isinstance(key, bytes) or len(key) < 16:
            raise ValueError('the link needs a key of at least 16 bytes (see '
                             'delta_hw.link_security.load_or_create_key)')
        self.key = key
        """The shared key (HELLO and HELLO_ACK tags, session key derivation)."""
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._rx = bytearray(MAX_DATAGRAM)
        self._rx_view = memoryview(self._rx)
        self._tx = bytearray(max(PACKET_SIZES.values()) + TAG_SIZE)
        self._tx_view = memoryview(self._tx)
        self.filter = SequenceFilter()

    @property
    def stats(self) -> LinkStats:
        """Receive counters of this endpoint."""
        return self.filter.stats

    @property
    def address(self) -> tuple[str, int]:
        """Local (host, port) of the socket."""
        host, port = self._sock.getsockname()[:2]
        return host, port

    def fileno(self) -> int:
        """Socket descriptor, for select/poll loops."""
        return self._sock.fileno()

    def close(self) -> None:
        """Close the socket."""
        self._rx_view.release()
        self._tx_view.release()
        self._sock.close()

    def __enter__(self) -> Self:
        """Use as a context manager that closes the socket."""
        return self

    def __exit__(self, *exc: object) -> None:
        """Close the socket."""
        self.close()

    def _receive(self, timeout: float,
                 handle: Callable[[memoryview, tuple[str, int]], Packet | None]
                 ) -> Packet | None:
        deadline = time.monotonic() + timeout
        while True:
            got = _recv_into(self._sock, self._rx, deadline - time.monotonic())
            if got is None:
                return None
            packet = handle(self._rx_view[:got[0]], got[1])
            if packet is not None:
                return packet


class ServerEndpoint(_Endpoint):
    """Servo-board server side: answers hellos, receives commands, sends states.

    The peer is the address of the newest authenticated hello; states go there and
    commands from any other address are dropped (`stats.foreign`). While the peer is live
    (an authenticated packet from it within `peer_timeout` s) a HELLO from any other
    address is refused (`stats.refused_hellos`); datagrams from hosts outside `allow`
    are dropped unread (`stats.not_allowed`).
    """

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, *, key: bytes,
                 info: ServerInfo = ServerInfo(), session: int | None = None,
                 clock: Callable[[], int] | None = None,
                 allow: AllowList | None = None,
                 peer_timeout: float = DEFAULT_PEER_TIMEOUT,
                 receive_budget: int = DEFAULT_RECEIVE_BUDGET) -> None:
        """Bind to host:port (port 0 picks a free one, see `address`).

        `key`: the shared key; `session` defaults to a random non-zero uint32; `clock`
        returns the server time in ns (default: monotonic time since construction);
        `allow`: client hosts (default: this host); `receive_budget`: datagrams read at
        most per `receive_latest_command`.
        """
        super().__init__(key)
        if not (isinstance(receive_budget, int) and receive_budget >= 1):
            raise ValueError(f'receive_budget must be an int >= 1, got {receive_budget!r}')
        if not (math.isfinite(peer_timeout) and peer_timeout > 0.0):
            raise ValueError(f'peer_timeout must be a positive time, got {peer_timeout!r}')
        try:
            self._sock.bind((host, port))
        except OSError as exc:
            self._sock.close()
            raise OSError(exc.errno, f'cannot bind servo-board server to {host}:{port}: '
                          f'{exc.strerror}') from exc
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, _SO_RXQ_OVFL, 1)
            self._ovfl = True
        except OSError:
            self._ovfl = False
        self._anc = socket.CMSG_SPACE(4)
        self.info = info
        self.allow = allow if allow is not None else AllowList(DEFAULT_ALLOW)
        self.peer_timeout = float(peer_timeout)
        self.receive_budget = receive_budget
        self.session = session if session is not None else random.randrange(1, 2**32)
        start = time.monotonic_ns()
        self.clock = clock if clock is not None else (lambda: time.monotonic_ns() - start)
        self.peer: tuple[str, int] | None = None
        self.sent_seq: int | None = None
        """Seq of the newest state sent (commands must echo one of the recent ones)."""
        self.status_flags = 0
        """`StateFlag` bits reported in hello-acks; the server loop keeps it current."""
        self.hellos = 0
        """Authenticated hellos that started a session."""
        self.session_key: bytes | None = None
        """Key of the current handshake (STATE and COMMAND tags), None before the first."""
        self._peer_seen = -math.inf
        self._handshake: tuple[tuple[str, int], int, bytes] | None = None
        self._nonces: collections.OrderedDict[int, None] = collections.OrderedDict()
        self._kernel_drops = 0
        self.filter.reset(self.session)
        self._on_hello: Callable[[HelloPacket, tuple[str, int]], None] | None = None

    def on_hello(self, callback: Callable[[HelloPacket, tuple[str, int]], None]) -> None:
        """Call `callback(hello, address)` after each new session (e.g. to disarm)."""
        self._on_hello = callback

    def peer_live(self) -> bool:
        """Return whether the peer's last authenticated packet is younger than peer_timeout."""
        return (self.peer is not None
                and time.monotonic() - self._peer_seen < self.peer_timeout)

    def receive_command(self, timeout: float = 0.0) -> CommandPacket | None:
        """Return the next accepted command within `timeout` s, answering hellos meanwhile.

        Non-finite commands are returned (not dropped): `DriveSupervisor` gives the safe
        state for them.
        """
        return cast(CommandPacket | None, self._receive(timeout, self._handle))

    def receive_latest_command(self, budget: int | None = None) -> CommandPacket | None:
        """Read at most `budget` pending datagrams; return the newest accepted command.

        `budget` defaults to `receive_budget`: a flood costs one call a bounded time. The
        accepted commands it overtakes count as superseded; a call that ends at the budget
        counts in budget_exhausted (what is left waits for the next call, or the kernel
        drops it when the buffer is full: overflow).
        """
        limit = self.receive_budget if budget is None else budget
        sock = self._sock
        sock.settimeout(0.0)
        newest = None
        stats = self.filter.stats
        for _ in range(limit):
            try:
                n, anc, _, addr = sock.recvmsg_into((self._rx,), self._anc)
            except (BlockingIOError, InterruptedError, ConnectionRefusedError):
                return newest
            if anc:
                self._count_overflow(anc)
            cmd = self._handle(self._rx_view[:n], addr)
            if cmd is not None:
                if newest is not None:
                    stats.superseded += 1
                newest = cmd
        stats.budget_exhausted += 1
        return newest

    def _count_overflow(self, anc: list[tuple[int, int, bytes]]) -> None:
        for level, kind, data in anc:
            if level == socket.SOL_SOCKET and kind == _SO_RXQ_OVFL and len(data) >= 4:
                total = struct.unpack_from('<I', data)[0]
                self.filter.stats.overflow += (total - self._kernel_drops) % 2**32
                self._kernel_drops = total

    def send_state(self, packet: StatePacket) -> bool:
        """Send a state to the peer; False when no client has said hello yet."""
        if self.peer is None or self.session_key is None:
            return False
        encode_state(packet, self._tx)
        n = seal_frame(self._tx, STATE_SIZE, self.session_key)
        self._sock.sendto(self._tx_view[:n], self.peer)
        self.sent_seq = packet.seq
        return True

    def _handle(self, view: memoryview, addr: tuple[str, int]) -> CommandPacket | None:
        if not self.allow.allows(addr[0]):
            self.filter.stats.not_allowed += 1
            return None
        try:
            version, ptype = peek_header(view)
            if ptype == _HELLO_T:
                self._answer_hello(view, addr, version)
                return None
            if addr != self.peer:
                self.stats.foreign += 1
                return None
            if version != PROTOCOL_VERSION:
                raise UnsupportedVersionError(version)
            if ptype != _COMMAND_T:
                raise WrongPacketTypeError(f'wrong packet type {_type_name(ptype)}, '
                                           'expected COMMAND')
            body = open_frame(view, COMMAND_SIZE, self.session_key, _COMMAND_T)
            cmd = decode_command(body, allow_non_finite=True)
        except ProtocolError as exc:
            self.filter.count_malformed(exc)
            return None
        self._peer_seen = time.monotonic()
        filt = self.filter
        if cmd.session == filt.session:
            # Only an echo of a recent state can be used: a seq from the future (2**64 - 1)
            # would otherwise stay the newest and block every later command.
            sent = self.sent_seq
            if sent is None or not sent - self.info.max_command_age <= cmd.seq <= sent:
                filt.stats.received += 1
                filt.stats.not_recent += 1
                return None
        return cmd if filt.accept(cmd.seq, cmd.session) else None

    def _answer_hello(self, view: memoryview, addr: tuple[str, int], version: int) -> None:
        if addr != self.peer and self.peer_live():
            # A live session is not taken over: refused before any other check (no answer).
            self.filter.stats.refused_hellos += 1
            return
        if version != PROTOCOL_VERSION:
            # Answered (in this version) so that the client can report the mismatch
            # instead of a timeout; it does not become the peer.
            self.filter.count_malformed(UnsupportedVersionError(version))
            self._send_ack(HelloPacket(0), addr, None)
            return
        hello = decode_hello(open_frame(view, HELLO_SIZE, self.key, _HELLO_T))
        shake = self._handshake
        if shake is not None and shake[0] == addr and shake[1] == hello.seq:
            # The client repeats its hello until answered: the same answer again.
            self._sock.sendto(shake[2], addr)
            self._peer_seen = time.monotonic()
            return
        if hello.seq in self._nonces:
            self.filter.stats.replayed_hellos += 1
            return
        self._nonces[hello.seq] = None
        if len(self._nonces) > 4096:
            self._nonces.popitem(last=False)
        self._send_ack(hello, addr, hello)

    def _send_ack(self, hello: HelloPacket, addr: tuple[str, int],
                  new: HelloPacket | None) -> None:
        info = self.info
        ack = HelloAckPacket(hello.seq, self.session, self.status_flags,
                             info.sample_period_ns, self.clock(), info.tau_peak,
                             info.finger_speed_limit, info.max_command_age, info.name)
        encode_hello_ack(ack, self._tx)
        n = seal_frame(self._tx, HELLO_ACK_SIZE, self.key)
        datagram = bytes(self._tx_view[:n])
        self._sock.sendto(datagram, addr)
        if new is None:
            return
        self.hellos += 1
        self.peer = addr
        self._peer_seen = time.monotonic()
        self._handshake = (addr, new.seq, datagram)
        self.session_key = session_key(self.key, new.seq, self.session, ack.server_time_ns)
        self.sent_seq = None
        self.filter.reset(self.session)
        if self._on_hello is not None:
            self._on_hello(new, addr)


class ClientEndpoint(_Endpoint):
    """Hardware-bridge side: handshake, receive states, send commands."""

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, *, key: bytes,
                 client_name: str = 'hardware_bridge',
                 bind: tuple[str, int] | None = None) -> None:
        """Create a socket connected to the server at host:port (no packet is sent yet).

        `key` is the shared key of the link (the server's).
        """
        super().__init__(key)
        self.host = host
        self.port = port
        self.client_name = client_name
        _encode_name(client_name)
        if bind is not None:
            self._sock.bind(bind)
        self._sock.connect((host, port))
        self.server: HelloAckPacket | None = None
        """The hello-ack of the current session, None before `handshake`."""
        self.session_key: bytes | None = None
        """Key of the current handshake, None before `handshake`."""

    def handshake(self, timeout: float = 1.0, retry_interval: float = 0.1) -> HelloAckPacket:
        """Say hello until a server answers; raise ConnectionError naming host:port if not.

        The hello is repeated every `retry_interval` s (the server may still be starting,
        or still serving a live peer). On success the sequence filter is bound to the
        server's session and the session key is derived. Answers whose tag does not verify
        (another key) are counted as forged; the error then names the likely cause.
        """
        where = f'{self.host}:{self.port}'
        nonce = random.getrandbits(64)
        hello = bytearray(HELLO_SIZE + TAG_SIZE)
        encode_hello(HelloPacket(nonce, self.client_name), hello)
        seal_frame(hello, HELLO_SIZE, self.key)
        forged_before = self.stats.malformed.get(AuthenticationError.reason, 0)
        deadline = time.monotonic() + timeout
        next_send = time.monotonic()
        while True:
            now = time.monotonic()
            if now >= deadline:
                forged = self.stats.malformed.get(AuthenticationError.reason, 0)
                hint = (' (its answers did not verify: the server has another key)'
                        if forged > forged_before else
                        ' (or it serves another client, or refuses this address)')
                raise ConnectionError(f'no servo-board server answered at {where} within '
                                      f'{float(timeout)} s{hint}')
            if now >= next_send:
                try:
                    self._sock.send(hello)
                except ConnectionRefusedError:
                    pass
                next_send = now + retry_interval
            got = _recv_into(self._sock, self._rx, min(next_send, deadline) - now)
            if got is None:
                continue
            view = self._rx_view[:got[0]]
            try:
                version, ptype = peek_header(view)
                if ptype != _HELLO_ACK_T:
                    continue
                if version != PROTOCOL_VERSION:
                    raise ConnectionError(
                        f'servo-board server at {where} speaks protocol version {version}, '
                        f'this client speaks {PROTOCOL_VERSION}')
                ack = decode_hello_ack(open_frame(view, HELLO_ACK_SIZE, self.key,
                                                  _HELLO_ACK_T))
            except ProtocolError as exc:
                self.filter.count_malformed(exc)
                continue
            if ack.seq != nonce:
                continue
            self.filter.reset(ack.session)
            self.session_key = session_key(self.key, nonce, ack.session, ack.server_time_ns)
            self.server = ack
            return ack

    def receive_state(self, timeout: float = 0.0) -> StatePacket | None:
        """Return the next accepted state within `timeout` s (0: only a pending one)."""
        return cast(StatePacket | None, self._receive(timeout, self._handle))

    def receive_latest_state(self) -> StatePacket | None:
        """Drain every pending datagram; return the newest accepted state, if any."""
        newest = None
        while (state := self.receive_state(0.0)) is not None:
            newest = state
        return newest

    def send_command(self, packet: CommandPacket) -> None:
        """Encode, tag and send (lost silently if nobody listens; dropped before a handshake)."""
        key = self.session_key
        if key is None:
            return
        encode_command(packet, self._tx)
        n = seal_frame(self._tx, COMMAND_SIZE, key)
        try:
            self._sock.send(self._tx_view[:n])
        except ConnectionRefusedError:
            pass

    def _handle(self, view: memoryview, addr: tuple[str, int]) -> StatePacket | None:
        try:
            version, ptype = peek_header(view)
            if ptype == _HELLO_ACK_T:
                return None  # a late answer to a repeated hello
            if version != PROTOCOL_VERSION:
                raise UnsupportedVersionError(version)
            if ptype != _STATE_T:
                raise WrongPacketTypeError(f'wrong packet type {_type_name(ptype)}, '
                                           'expected STATE')
            state = decode_state(open_frame(view, STATE_SIZE, self.session_key, _STATE_T))
        except ProtocolError as exc:
            self.filter.count_malformed(exc)
            return None
        return state if self.filter.accept(state.seq, state.session) else None


# --------------------------------------------------------------------------- benchmark


def bench(n: int = 20000, repeat: int = 7, loopback: int = 2000) -> dict[str, float]:
    """Time encode/decode of state and command packets; return and print µs per call.

    Each codec figure is the median over `repeat` runs of `n` calls, encoding into a
    reused buffer as the hot path does. With `loopback` > 0 it also times that many
    state -> command round trips through two loopback UDP endpoints of this process
    (median and 99th percentile; one thread, so no scheduling between the two sides).
    """
    state = StatePacket(123456, 0xDEADBEEF, int(StateFlag.ARMED), 108_641_280,
                        (0.49175, 0.49175, 0.49175), (0.01, -0.02, 0.03),
                        (-1.1001, -1.1001, -1.1001), 0.031, -0.002, (512, -17), 0, 3,
                        123455)
    command = CommandPacket(123456, 0xDEADBEEF, int(CommandFlag.ARM),
                            (-1.1, -1.2, -1.3), 0.001)
    state_buf = encode_state(state)
    command_buf = encode_command(command)
    state_bytes = bytes(state_buf)
    command_bytes = bytes(command_buf)
    cases: dict[str, Callable[[], object]] = {
        'encode_state': lambda: encode_state(state, state_buf),
        'decode_state': lambda: decode_state(state_bytes),
        'encode_command': lambda: encode_command(command, command_buf),
        'decode_command': lambda: decode_command(command_bytes),
        'sequence_filter.accept': _filter_case(),
        'sanitize_command': lambda: sanitize_command((-1.1, 9.0, 0.3), 0.01, 7.2, 0.05),
    }
    results: dict[str, float] = {}
    for name, fn in cases.items():
        runs = []
        for _ in range(repeat):
            t0 = time.perf_counter_ns()
            for _ in range(n):
                fn()
            runs.append((time.perf_counter_ns() - t0) / n / 1000.0)
        results[name] = statistics.median(runs)
        print(f'{name:24s} {results[name]:7.3f} µs/call (median of {repeat} x {n})')
    if loopback > 0:
        rtt = _loopback_round_trips(state, loopback)
        results['loopback_rtt_median'] = statistics.median(rtt)
        results['loopback_rtt_p99'] = rtt[min(len(rtt) - 1, int(0.99 * len(rtt)))]
        print(f"{'loopback round trip':24s} {results['loopback_rtt_median']:7.3f} µs median, "
              f"{results['loopback_rtt_p99']:.3f} µs p99 ({loopback} state/command pairs)")
    return results


def _serve_until_peer(server: ServerEndpoint, limit_s: float) -> None:
    deadline = time.monotonic() + limit_s
    while server.peer is None and time.monotonic() < deadline:
        server.receive_command(0.01)


def _loopback_round_trips(state: StatePacket, count: int) -> list[float]:
    """Return sorted µs of `count` state -> command round trips over loopback UDP."""
    key = bytes(range(32))
    with ServerEndpoint(DEFAULT_HOST, 0, key=key, session=state.session) as server, \
            ClientEndpoint(*server.address, key=key, client_name='bench') as client:
        answer = threading.Thread(target=_serve_until_peer, args=(server, 2.0), daemon=True)
        answer.start()
        client.handshake(timeout=2.0)
        answer.join()
        times = []
        for k in range(count):
            state.seq = k
            t0 = time.perf_counter_ns()
            server.send_state(state)
            got = client.receive_state(1.0)
            if got is None:
                raise RuntimeError('loopback bench lost a state packet')
            client.send_command(command_for(got, (0.0, 0.0, 0.0), 0.0))
            if server.receive_command(1.0) is None:
                raise RuntimeError('loopback bench lost a command packet')
            times.append((time.perf_counter_ns() - t0) / 1000.0)
    return sorted(times)


def _filter_case() -> Callable[[], object]:
    filt = SequenceFilter()
    counter = iter(range(2**62))
    return lambda: filt.accept(next(counter), 1)


if __name__ == '__main__':
    bench()
