"""UDP endpoints of the servo-board protocol (server and client) and their sequence filter.

ROS-free: sockets, buffers, the handshake and session keys (delta_hw.link_security), the
per-side counters and the filter that takes only new samples. Re-exported by
`delta_hw.protocol`.
"""

import collections
import dataclasses
import math
import random
import socket
import struct
import time
from typing import Callable, cast, Final, Self

from delta_hw.link_security import AllowList, DEFAULT_ALLOW, session_key, TAG_SIZE
from delta_hw.packets import (
    _COMMAND_T,
    _encode_name,
    _HELLO_ACK_T,
    _HELLO_T,
    _STATE_T,
    _type_name,
    AuthenticationError,
    COMMAND_SIZE,
    CommandPacket,
    decode_command,
    decode_hello,
    decode_hello_ack,
    decode_state,
    DEFAULT_FINGER_SPEED_LIMIT,
    DEFAULT_HOST,
    DEFAULT_MAX_COMMAND_AGE,
    DEFAULT_PEER_TIMEOUT,
    DEFAULT_PORT,
    DEFAULT_RECEIVE_BUDGET,
    DEFAULT_TAU_PEAK,
    encode_command,
    encode_hello,
    encode_hello_ack,
    encode_state,
    HELLO_ACK_SIZE,
    HELLO_SIZE,
    HelloAckPacket,
    HelloPacket,
    MAX_DATAGRAM,
    open_frame,
    Packet,
    PACKET_SIZES,
    peek_header,
    PROTOCOL_VERSION,
    ProtocolError,
    SAMPLE_PERIOD_NS,
    seal_frame,
    STATE_SIZE,
    StatePacket,
    UnsupportedVersionError,
    WrongPacketTypeError,
)

__all__ = [
    'ClientEndpoint', 'LinkStats', 'SequenceFilter', 'ServerEndpoint', 'ServerInfo',
]

_SO_RXQ_OVFL: Final = 40
"""Linux SO_RXQ_OVFL: the kernel reports the datagrams it dropped on a full buffer."""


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
