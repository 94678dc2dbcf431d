"""Packets of the servo-board UDP protocol: constants, layouts, errors, codecs, framing.

ROS-free. `delta_hw.protocol` re-exports every name here; the supervisor and the
endpoints build on this module.
"""

# The byte layouts, the version policy and the safety semantics are specified in
# PROTOCOL.md next to this package; the tests in test/test_protocol.py pin this module to
# that document (sizes, offsets, CRC) so the two cannot drift apart silently.

import dataclasses
import enum
import hmac
import math
import struct
from typing import Callable, Final
import zlib

from delta_hw.link_security import TAG_SIZE

__all__ = [
    'AuthenticationError', 'BadMagicError', 'Buffer', 'ChecksumError', 'command_for',
    'COMMAND_SIZE', 'CommandFlag', 'CommandPacket', 'CRC', 'decode_command', 'decode_hello',
    'decode_hello_ack', 'decode_packet', 'decode_state', 'DEFAULT_FINGER_SPEED_LIMIT',
    'DEFAULT_HOST', 'DEFAULT_MAX_COMMAND_AGE', 'DEFAULT_PEER_TIMEOUT', 'DEFAULT_PORT',
    'DEFAULT_RECEIVE_BUDGET', 'DEFAULT_TAU_PEAK', 'encode_command', 'encode_hello',
    'encode_hello_ack', 'encode_state', 'HEADER', 'HEADER_PREFIX', 'HEADER_SIZE',
    'HELLO_ACK_SIZE', 'HELLO_SIZE', 'HelloAckPacket', 'HelloPacket', 'MAGIC', 'MAX_DATAGRAM',
    'NAME_SIZE', 'NO_COMMAND', 'NonFiniteValueError', 'open_frame', 'OversizedPacketError',
    'Packet', 'PACKET_SIZES', 'PacketSizeError', 'PacketType', 'peek_header',
    'PROTOCOL_VERSION', 'ProtocolError', 'SAMPLE_PERIOD_NS', 'seal_frame', 'SEQ_MAX',
    'STATE_SIZE', 'StateFlag', 'StatePacket', 'tactile_forces', 'TactileCalibration',
    'TruncatedPacketError', 'UnauthenticatedError', 'UnsupportedVersionError', 'Vector3',
    'WrongPacketTypeError',
]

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
