"""A UDP relay between hardware_bridge and the servo-board server that can drop, delay, reorder.

The bridge says hello to the relay's front port; the relay forwards every datagram to the
server and the server's answers back to the client address it last heard from. It is a
user-space stand-in for netem (absent on these machines): while impaired (from the start
with ``--impaired``, or between a SIGUSR1 and a SIGUSR2) each datagram, in each direction,
is dropped with probability ``--drop``, held for ``--delay-ms`` (plus up to
``--jitter-ms``), and with probability ``--reorder`` held back until the next one of its
direction has gone (a swap). The randomness is seeded (``--seed``): a run is repeatable
up to the timing of the datagrams.

It also taps what the server sends: with ``--tap FILE`` every server datagram that decodes
as a STATE (delta_hw.protocol, the one place the relay knows the format) is written as a
JSON line (wall time ns, seq, flags, servo angles, applied torques, commands missed), so a
test sees what the robot did while no bridge was there to publish it. The relay never
changes a byte it forwards. SIGINT or SIGTERM stop it; the counters go to stdout as JSON.
ROS-free.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, field
import heapq
import json
import random
import select
import signal
import socket
import sys
import time
from typing import IO, Optional, Sequence

from delta_runtime.shutdown import StopSignals

MAX_DATAGRAM = 4096
TO_SERVER, TO_CLIENT = 'to_server', 'to_client'


@dataclass(frozen=True)
class Impairment:
    """What the relay does to each datagram while impaired."""

    drop: float = 0.0
    """Probability that a datagram is dropped."""
    delay_ms: float = 0.0
    """Fixed delay added to each datagram, ms."""
    jitter_ms: float = 0.0
    """Uniform extra delay in [0, jitter_ms], ms."""
    reorder: float = 0.0
    """Probability that a datagram is held back until the next one of its direction went."""

    def __post_init__(self) -> None:
        for name in ('drop', 'reorder'):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f'{name} must be a probability in [0, 1], got {value}')
        for name in ('delay_ms', 'jitter_ms'):
            value = getattr(self, name)
            if not 0.0 <= value <= 10000.0:
                raise ValueError(f'{name} must be in [0, 10000] ms, got {value}')


@dataclass
class Counters:
    """What the relay did, per direction."""

    received: dict[str, int] = field(default_factory=lambda: {TO_SERVER: 0, TO_CLIENT: 0})
    forwarded: dict[str, int] = field(default_factory=lambda: {TO_SERVER: 0, TO_CLIENT: 0})
    dropped: dict[str, int] = field(default_factory=lambda: {TO_SERVER: 0, TO_CLIENT: 0})
    delayed: dict[str, int] = field(default_factory=lambda: {TO_SERVER: 0, TO_CLIENT: 0})
    reordered: dict[str, int] = field(default_factory=lambda: {TO_SERVER: 0, TO_CLIENT: 0})
    send_errors: int = 0
    states_tapped: int = 0
    impaired_periods: int = 0

    def as_dict(self) -> dict[str, object]:
        """Return the counters as plain JSON data."""
        return dict(self.__dict__)


class Decider:
    """The seeded random decisions of the impairment (pure: no sockets, no clock)."""

    def __init__(self, impairment: Impairment, seed: int) -> None:
        self.impairment = impairment
        self.rng = random.Random(seed)

    def decide(self) -> tuple[bool, float, bool]:
        """Return (drop, delay s, hold back) for the next datagram."""
        imp = self.impairment
        # Always draw three numbers, so a run's decisions depend only on the seed and count.
        u_drop, u_jitter, u_reorder = self.rng.random(), self.rng.random(), self.rng.random()
        delay = (imp.delay_ms + imp.jitter_ms * u_jitter) * 1e-3
        return u_drop < imp.drop, delay, u_reorder < imp.reorder


def _tap_line(data: bytes, now_ns: int) -> Optional[str]:
    """Return the JSON line of a STATE datagram, or None if it does not decode as one."""
    from delta_hw import protocol

    try:
        _, ptype = protocol.peek_header(data)
        if ptype != protocol.PacketType.STATE:
            return None
        # The packet before its authentication tag: the relay has no session key and
        # trusts nothing it reads; the tap is a measurement, the server's peer verifies.
        if len(data) == protocol.STATE_SIZE + protocol.TAG_SIZE:
            data = data[:protocol.STATE_SIZE]
        s = protocol.decode_state(data)
    except (ValueError, TypeError):
        return None
    return json.dumps({'t_ns': now_ns, 'seq': s.seq, 'session': s.session, 'flags': s.flags,
                       'angles': list(s.servo_angles), 'torques': list(s.applied_torques),
                       'missed': s.commands_missed}, separators=(',', ':'))


class Relay:
    """The relay's sockets and queues; `run` serves until stopped."""

    def __init__(self, listen: tuple[str, int], server: tuple[str, int],
                 impairment: Impairment, seed: int = 1, impaired: bool = False,
                 tap: Optional[IO[str]] = None) -> None:
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(listen)
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.server = server
        self.decider = Decider(impairment, seed)
        self.impaired = impaired
        self.tap = tap
        self.client: Optional[tuple[str, int]] = None
        self.counters = Counters()
        self._queue: list[tuple[float, int, str, bytes]] = []
        self._held: dict[str, Optional[bytes]] = {TO_SERVER: None, TO_CLIENT: None}
        self._order = 0

    @property
    def address(self) -> tuple[str, int]:
        """Return the front (client-facing) address."""
        host, port = self.front.getsockname()[:2]
        return str(host), int(port)

    def set_impaired(self, on: bool) -> None:
        """Start or end an impaired period (held datagrams are released at its end)."""
        if on and not self.impaired:
            self.counters.impaired_periods += 1
        self.impaired = on
        if not on:
            for direction, data in self._held.items():
                if data is not None:
                    self._held[direction] = None
                    self._send(direction, data)

    def _send(self, direction: str, data: bytes) -> None:
        try:
            if direction == TO_SERVER:
                self.back.sendto(data, self.server)
            elif self.client is not None:
                self.front.sendto(data, self.client)
            else:
                return
        except OSError:
            self.counters.send_errors += 1
            return
        self.counters.forwarded[direction] += 1

    def _handle(self, direction: str, data: bytes, now: float) -> None:
        c = self.counters
        c.received[direction] += 1
        if not self.impaired:
            self._send(direction, data)
            return
        drop, delay, hold = self.decider.decide()
        if drop:
            c.dropped[direction] += 1
            return
        if delay > 0.0:
            c.delayed[direction] += 1
            self._order += 1
            heapq.heappush(self._queue, (now + delay, self._order, direction, data))
            return
        self._pass(direction, data, hold)

    def _pass(self, direction: str, data: bytes, hold: bool) -> None:
        held = self._held[direction]
        if hold and held is None:
            self.counters.reordered[direction] += 1
            self._held[direction] = data
            return
        self._send(direction, data)
        if held is not None:  # the one held back goes after the one that overtook it
            self._held[direction] = None
            self._send(direction, held)

    def _release_due(self, now: float) -> None:
        while self._queue and self._queue[0][0] <= now:
            _, _, direction, data = heapq.heappop(self._queue)
            _, _, hold = self.decider.decide() if self.impaired else (False, 0.0, False)
            self._pass(direction, data, hold)

    def run(self, stop: StopSignals, toggle: list[Optional[bool]]) -> None:
        """Relay until `stop`; `toggle[0]` set to True/False by a signal switches impairment."""
        socks = [self.front, self.back]
        while not stop.is_set():
            if toggle[0] is not None:
                self.set_impaired(bool(toggle[0]))
                toggle[0] = None
            now = time.monotonic()
            self._release_due(now)
            wait = 0.05 if not self._queue else max(0.0, min(0.05, self._queue[0][0] - now))
            try:
                readable, _, _ = select.select(socks, [], [], wait)
            except InterruptedError:
                continue
            for sock in readable:
                try:
                    data, addr = sock.recvfrom(MAX_DATAGRAM)
                except OSError:
                    continue
                now = time.monotonic()
                if sock is self.front:
                    self.client = addr
                    self._handle(TO_SERVER, data, now)
                else:
                    if self.tap is not None:
                        line = _tap_line(data, time.time_ns())
                        if line is not None:
                            self.tap.write(line + '\n')
                            self.counters.states_tapped += 1
                    self._handle(TO_CLIENT, data, now)

    def close(self) -> None:
        """Close both sockets."""
        self.front.close()
        self.back.close()


def _address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(':')
    if not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f'expected HOST:PORT, got {text!r}')
    return host, int(port)


def build_parser() -> argparse.ArgumentParser:
    """Command-line options."""
    ap = argparse.ArgumentParser(prog='python -m delta_bringup.udp_proxy',
                                 description=__doc__.split('\n\n')[0])
    ap.add_argument('--listen', type=_address, required=True,
                    help='HOST:PORT the client (hardware_bridge) talks to')
    ap.add_argument('--server', type=_address, required=True,
                    help='HOST:PORT of the servo-board server')
    ap.add_argument('--drop', type=float, default=0.0, help='drop probability')
    ap.add_argument('--delay-ms', type=float, default=0.0, help='added delay, ms')
    ap.add_argument('--jitter-ms', type=float, default=0.0, help='extra random delay, ms')
    ap.add_argument('--reorder', type=float, default=0.0, help='probability of a swap')
    ap.add_argument('--seed', type=int, default=1, help='random seed')
    ap.add_argument('--impaired', action='store_true',
                    help='impair from the start (else from SIGUSR1 to SIGUSR2)')
    ap.add_argument('--tap', default='', help='write the STATE packets seen as JSON lines')
    return ap


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the relay until SIGINT/SIGTERM; print the counters as JSON; return 0."""
    args = build_parser().parse_args(argv)
    try:
        impairment = Impairment(args.drop, args.delay_ms, args.jitter_ms, args.reorder)
    except ValueError as exc:
        print(f'udp_proxy: {exc}', file=sys.stderr)
        return 2
    toggle: list[Optional[bool]] = [None]
    signal.signal(signal.SIGUSR1, lambda *_: toggle.__setitem__(0, True))
    signal.signal(signal.SIGUSR2, lambda *_: toggle.__setitem__(0, False))
    stop = StopSignals().install()
    tap = open(args.tap, 'w', buffering=1 << 16) if args.tap else None
    try:
        relay = Relay(args.listen, args.server, impairment, args.seed, args.impaired, tap)
    except OSError as exc:
        print(f'udp_proxy: cannot bind {args.listen}: {exc}', file=sys.stderr)
        return 1
    host, port = relay.address
    print(f'udp_proxy: listening on {host}:{port}, server {args.server[0]}:{args.server[1]}',
          flush=True)
    try:
        relay.run(stop, toggle)
    finally:
        relay.close()
        if tap is not None:
            tap.close()
        print('udp_proxy: ' + json.dumps(relay.counters.as_dict()), flush=True)
        stop.ignore()
    return 0


if __name__ == '__main__':
    sys.exit(main())
