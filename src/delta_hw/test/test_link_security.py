"""The servo-board link is not taken over: key file, authentication, allow-list, flood budget.

Each test asserts what the robot (the emulator's simulated board) did: the intruder's
torques never applied, the legitimate client's e-stop still latched, and the counters.
"""

import os
from pathlib import Path
import socket
import threading
import time
from typing import Any, ContextManager

from emulator_rig import drive, fake_server, handshake_and_arm, HOST, KEY, serving, TAU_G
import pytest

from delta_hw import link_security, plant
from delta_hw import protocol as p
from delta_hw.link_security import AllowList, KeyFileError
from delta_hw.protocol import (
    ClientEndpoint,
    command_for,
    CommandFlag,
    CommandPacket,
    HelloPacket,
    ServerEndpoint,
    StateFlag,
    StatePacket,
)
from delta_hw.servo_board_emulator import EmulatorConfig, ServoBoardEmulator

ZERO = (0.0, 0.0, 0.0)


# --------------------------------------------------------------------------- key files


def test_a_created_key_is_owner_only_and_read_back(tmp_path: Path) -> None:
    path = tmp_path / 'sub' / 'servo_board.key'
    key, created = link_security.load_or_create_key(path)
    assert created and len(key) == link_security.KEY_SIZE
    assert os.stat(path).st_mode & 0o777 == 0o600
    assert os.stat(path.parent).st_mode & 0o077 == 0
    again, created = link_security.load_or_create_key(path)
    assert again == key and not created
    assert [f.name for f in path.parent.iterdir()] == ['servo_board.key']   # no temp left
    with pytest.raises(FileExistsError):
        link_security.create_key(path)


@pytest.mark.parametrize('mode', [0o640, 0o604, 0o620, 0o644])
def test_a_key_file_others_may_access_is_refused(tmp_path: Path, mode: int) -> None:
    path = tmp_path / 'k'
    link_security.create_key(path)
    os.chmod(path, mode)
    with pytest.raises(KeyFileError, match=f'mode {mode:04o}.*refused'):
        link_security.load_key(path)
    with pytest.raises(KeyFileError, match='refused'):
        link_security.load_or_create_key(path)      # never replaced, never used


def test_bad_key_files_are_named(tmp_path: Path) -> None:
    with pytest.raises(KeyFileError, match='does not exist'):
        link_security.load_key(tmp_path / 'missing')
    for text, why in (('zz' * 32, 'hex digits'), ('ab' * 8 + 'c', 'hex digits'),
                      ('ab' * 15, 'at least 16')):
        path = tmp_path / 'k'
        path.unlink(missing_ok=True)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT, 0o600)
        os.write(fd, text.encode())
        os.close(fd)
        with pytest.raises(KeyFileError, match=why):
            link_security.load_key(path)
    with pytest.raises(ValueError, match='key of at least 16 bytes'):
        ServerEndpoint(HOST, 0, key=b'short')


def test_the_default_key_path_follows_ros_home(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv('ROS_HOME', '/somewhere')
    assert link_security.resolve_key_path('') == Path('/somewhere/delta_hw/servo_board.key')
    assert link_security.resolve_key_path('~/k') == Path.home() / 'k'


def test_allow_list_entries() -> None:
    allow = AllowList(['10.0.0.0/24', '192.168.1.7'])
    assert allow.allows('10.0.0.200') and allow.allows('192.168.1.7')
    assert not allow.allows('10.0.1.1') and not allow.allows('127.0.0.1')
    assert not allow.allows('not an address')
    with pytest.raises(ValueError, match="'10.0.0.300'"):
        AllowList(['10.0.0.300'])
    with pytest.raises(ValueError, match='empty'):
        AllowList([])


# --------------------------------------------------------------------------- the robot


def served(**endpoint: Any) -> ContextManager[tuple[ServoBoardEmulator, tuple[str, int]]]:
    """Run a lockstep emulator (reference dynamics) in a thread on a free loopback port."""
    return serving(EmulatorConfig(mode='lockstep', lockstep_timeout=2.0), session=0x5EC,
                   join_timeout=3.0, **endpoint)


def arm_then_estop(client: ClientEndpoint) -> StatePacket:
    """Arm, drive gravity compensation, then e-stop; return the first e-stopped state."""
    state = drive(client, handshake_and_arm(client), (CommandFlag.ARM | CommandFlag.ESTOP,))
    assert state.flags & StateFlag.ESTOP and state.applied_torques == ZERO
    return state


def test_a_second_client_cannot_take_over_a_live_session() -> None:
    """An intruder with the key, from another address: refused; the e-stop stays latched."""
    with served(peer_timeout=0.3) as (emu, addr), \
            ClientEndpoint(*addr, key=KEY, client_name='operator') as client, \
            ClientEndpoint(*addr, key=KEY, client_name='intruder') as intruder:
        state = arm_then_estop(client)
        refused: list[Exception] = []

        def take_over() -> None:
            try:
                intruder.handshake(timeout=0.6, retry_interval=0.05)
            except ConnectionError as exc:
                refused.append(exc)

        thread = threading.Thread(target=take_over)
        thread.start()
        states = []
        # The operator keeps answering (ARM still set, the e-stop latched) meanwhile; the
        # intruder also sends RESET | ARM with 7.2 N m for every state the operator sees.
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
            while thread.is_alive() or len(states) < 50:
                forged = p.encode_command(command_for(
                    state, (7.2, 7.2, 7.2), 0.0, CommandFlag.RESET | CommandFlag.ARM))
                raw.sendto(bytes(forged) + link_security.tag(KEY, forged), addr)
                state = drive(client, state, (CommandFlag.ARM,))
                states.append(state)
        thread.join()
        assert refused and 'no servo-board server answered' in str(refused[0])
        assert intruder.server is None and intruder.session_key is None
        stats = emu.endpoint.stats
        assert stats.refused_hellos >= 5 and stats.foreign >= 45
        assert emu.sessions == 1 and emu.endpoint.peer == client.address
        # What the robot did: e-stopped, no torque, the brakes on, all along.
        assert all(s.flags & StateFlag.ESTOP and not s.flags & StateFlag.ARMED
                   for s in states)
        assert all(s.applied_torques == ZERO for s in states)
        assert states[-1].flags & StateFlag.BRAKES_ENGAGED
        assert emu.board.mode is plant.Mode.ESTOP
        # And the operator's own reset and arm still work.
        state = drive(client, state, (CommandFlag.RESET, 0, CommandFlag.ARM, CommandFlag.ARM))
        assert state.flags & StateFlag.ARMED and state.applied_torques == TAU_G


class RawClient:
    """A client by hand on one socket, the legitimate one and an attacker at its address.

    An attacker who can send with the peer's source address is modelled by sending its
    frames from the same socket.
    """

    def __init__(self, addr: tuple[str, int]) -> None:
        self.addr = addr
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(2.0)
        self.sock.bind((HOST, 0))
        self.hello = p.encode_hello(HelloPacket(0xC0FFEE, 'raw'))
        self.hello += link_security.tag(KEY, self.hello)
        self.sock.sendto(self.hello, addr)
        raw = self.sock.recv(p.MAX_DATAGRAM)
        ack = p.decode_hello_ack(raw[:p.HELLO_ACK_SIZE])
        self.skey = link_security.session_key(KEY, 0xC0FFEE, ack.session, ack.server_time_ns)

    def state(self) -> StatePacket:
        raw = self.sock.recv(p.MAX_DATAGRAM)
        assert link_security.verify(self.skey, raw[:p.STATE_SIZE], raw[p.STATE_SIZE:])
        return p.decode_state(raw[:p.STATE_SIZE])

    def frame(self, state: StatePacket, torques: p.Vector3, flags: int) -> bytes:
        body = p.encode_command(command_for(state, torques, 0.0, flags))
        return bytes(body) + link_security.tag(self.skey, body)

    def answer(self, state: StatePacket, torques: p.Vector3, flags: int) -> tuple[bytes,
                                                                                 StatePacket]:
        frame = self.frame(state, torques, flags)
        self.sock.sendto(frame, self.addr)
        return frame, self.state()


def test_replayed_forged_and_unauthenticated_frames_are_rejected_and_counted() -> None:
    """From the peer's own address: old frames replayed, tags forged, no tag at all."""
    with served(peer_timeout=0.2) as (emu, addr):
        c = RawClient(addr)
        state = c.state()
        recorded = {}
        for name, flags in (('unarmed', 0), ('arm', CommandFlag.ARM), ('', CommandFlag.ARM),
                            ('estop', CommandFlag.ARM | CommandFlag.ESTOP),
                            ('reset', CommandFlag.RESET), ('', 0), ('', CommandFlag.ARM),
                            ('', CommandFlag.ARM | CommandFlag.ESTOP)):
            frame, state = c.answer(state, TAU_G, flags)
            recorded[name] = frame
        assert state.flags & StateFlag.ESTOP
        stats = emu.endpoint.stats
        before = (stats.not_recent, stats.malformed.get('forged', 0),
                  stats.malformed.get('unauthenticated', 0))
        states = []
        for _ in range(30):
            for name in ('reset', 'unarmed', 'arm'):        # replayed: old seqs
                c.sock.sendto(recorded[name], addr)
            reset = p.encode_command(command_for(state, (7.2,) * 3, 0.0, CommandFlag.RESET))
            altered = bytearray(c.frame(state, TAU_G, CommandFlag.ARM))
            altered[24] ^= 0x40                              # a torque byte changed
            for datagram in (bytes(reset) + link_security.tag(KEY, reset),   # shared key
                             bytes(reset) + bytes(32), bytes(altered),       # forged
                             bytes(reset)):                                  # no tag
                c.sock.sendto(datagram, addr)
            _, state = c.answer(state, TAU_G, CommandFlag.ARM)   # the operator: ARM kept
            states.append(state)
        assert stats.not_recent - before[0] == 90
        assert stats.malformed['forged'] - before[1] == 90
        assert stats.malformed['unauthenticated'] - before[2] == 30
        assert all(s.flags & StateFlag.ESTOP and s.applied_torques == ZERO for s in states)
        assert emu.board.mode is plant.Mode.ESTOP and emu.sessions == 1
        # The operator's hello replayed from elsewhere while it is live: refused; once it is
        # silent, replayed from elsewhere: a nonce seen before, refused too.
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
            other.settimeout(0.3)
            other.sendto(c.hello, addr)
            time.sleep(0.1)
            assert stats.refused_hellos == 1
            time.sleep(0.3)                                  # the operator went silent
            other.sendto(c.hello, addr)
            with pytest.raises(TimeoutError):
                other.recv(p.MAX_DATAGRAM)
        assert stats.replayed_hellos == 1 and emu.sessions == 1
        assert emu.board.mode is plant.Mode.ESTOP
        c.sock.close()


def test_a_client_outside_the_allow_list_gets_no_answer() -> None:
    with served(allow=AllowList(['10.11.12.0/24'])) as (emu, addr), \
            ClientEndpoint(*addr, key=KEY) as client:
        with pytest.raises(ConnectionError):
            client.handshake(timeout=0.3, retry_interval=0.05)
        assert emu.endpoint.stats.not_allowed >= 3 and emu.endpoint.peer is None
        assert emu.interrupts == 0 and emu.board.mode is plant.Mode.DISARMED


def test_a_client_with_another_key_gets_no_session() -> None:
    with served() as (emu, addr), ClientEndpoint(*addr, key=bytes(32)) as client:
        with pytest.raises(ConnectionError):
            client.handshake(timeout=0.3, retry_interval=0.05)
        assert emu.endpoint.stats.malformed['forged'] >= 3 and emu.endpoint.peer is None
        assert emu.interrupts == 0


def test_a_server_with_another_key_is_not_believed() -> None:
    """The client checks the server too: a hello-ack tagged with another key is dropped."""
    def reply(data: bytes) -> bytes:
        hello = p.decode_hello(data[:p.HELLO_SIZE])
        ack = p.encode_hello_ack(p.HelloAckPacket(hello.seq, 9, 0, 880_000, 1, 7.2, 0.05, 3,
                                                  'fake'))
        return bytes(ack) + link_security.tag(bytes(32), ack)

    with fake_server(reply) as addr, ClientEndpoint(*addr, key=KEY) as client:
        with pytest.raises(ConnectionError, match='another key'):
            client.handshake(timeout=0.5)
        assert client.stats.malformed == {'forged': 1} and client.session_key is None


# --------------------------------------------------------------------------- flood budget


def handshaken(server: ServerEndpoint) -> RawClient:
    """Return a raw client that completed a handshake with `server` (no emulator loop)."""
    thread = threading.Thread(target=lambda: server.receive_command(2.0))
    thread.start()
    c = RawClient(server.address)
    thread.join()
    return c


def test_a_receive_reads_at_most_its_budget_and_the_newest_command_wins() -> None:
    with ServerEndpoint(HOST, 0, key=KEY, session=3, receive_budget=32) as server:
        c = handshaken(server)
        junk = bytes(p.encode_command(CommandPacket(0, 3, 0, (7.2,) * 3, 0.0))) + bytes(32)
        for _ in range(100):
            c.sock.sendto(junk, server.address)
        time.sleep(0.05)
        reads = []
        while True:
            before = server.stats.malformed.get('forged', 0)
            assert server.receive_latest_command() is None
            reads.append(server.stats.malformed.get('forged', 0) - before)
            if reads[-1] == 0:
                break
        assert reads == [32, 32, 32, 4, 0] and server.stats.budget_exhausted == 3
        # Commands echoing three states: the newest wins, the two before are superseded.
        states = [StatePacket(k, 3, 0, 0, ZERO, ZERO, ZERO, 0.0, 0.0, (0, 0), 0, 0,
                              p.NO_COMMAND) for k in range(3)]
        for s in states:
            server.send_state(s)
            c.state()
        for s in states:
            c.sock.sendto(c.frame(s, (0.1 * s.seq,) * 3, 0), server.address)
        time.sleep(0.05)
        got = server.receive_latest_command()
        assert got is not None and got.seq == 2 and got.servo_torques == (0.2,) * 3
        assert server.stats.superseded == 2 and server.stats.accepted == 3
        c.sock.close()


def test_what_the_kernel_drops_on_a_full_buffer_is_counted() -> None:
    with ServerEndpoint(HOST, 0, key=KEY, session=3) as server:
        c = handshaken(server)
        server._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        junk = bytes(p.encode_command(CommandPacket(0, 3, 0, ZERO, 0.0))) + bytes(32)
        sent = 2000
        for _ in range(sent):
            c.sock.sendto(junk, server.address)
        time.sleep(0.05)
        server.receive_latest_command(budget=10 * sent)
        # The kernel reports its drop count with the next datagram it queues: one more.
        c.sock.sendto(junk, server.address)
        time.sleep(0.05)
        server.receive_latest_command(budget=10 * sent)
        read = server.stats.malformed['forged']
        assert server.stats.overflow > 0 and read + server.stats.overflow == sent + 1
        c.sock.close()
