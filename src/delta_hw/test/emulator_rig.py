"""The delta_hw tests' loopback rig: the link's test key, a served emulator, a fake server.

Shared by the protocol, safety, emulator and link-security tests (imported by name: the
conftest beside this file puts this folder on the path).
"""

import contextlib
import socket
import threading
from typing import Any, Callable, Iterable, Iterator, Optional

from delta_hw import plant
from delta_hw.protocol import (
    ClientEndpoint,
    command_for,
    CommandFlag,
    MAX_DATAGRAM,
    ServerEndpoint,
    StatePacket,
)
from delta_hw.servo_board_emulator import (
    EmulatorConfig,
    server_info,
    ServoBoardEmulator,
    sim_config,
)

HOST = '127.0.0.1'
KEY = bytes(range(100, 132))
"""The link's shared key in these tests."""
TAU_G = (-1.1001022, -1.1001022, -1.1001022)
"""About gravity compensation at the start pose (N m, each servo)."""

ARM_EDGE = (0, CommandFlag.ARM, CommandFlag.ARM)
"""An arm request: a session's first command carries ARM cleared, the server arms on the edge."""

Address = tuple[str, int]


@contextlib.contextmanager
def serving(config: EmulatorConfig, session: int, sim: Optional[plant.SimConfig] = None,
            join_timeout: float = 2.0, **endpoint: Any
            ) -> Iterator[tuple[ServoBoardEmulator, Address]]:
    """Run an emulator in a thread on a free loopback port, with the test key.

    Its board is the simulated one (reference dynamics), by default with the protocol's
    limits (`sim_config()`: watchdog N = 3, 0.05 m/s) as the emulator process has them.
    endpoint: further ServerEndpoint options (peer_timeout, allow). Yields the emulator and
    its address; at the end the loop must have stopped within join_timeout s.
    """
    board = plant.SimulatedServoBoard(config=sim_config() if sim is None else sim,
                                      backend='reference')
    server = ServerEndpoint(HOST, 0, key=KEY, info=server_info(board, config),
                            session=session, **endpoint)
    emu = ServoBoardEmulator(server, board, config, log=lambda line: None)
    stop = threading.Event()
    thread = threading.Thread(target=emu.run, args=(stop,), daemon=True)
    thread.start()
    try:
        yield emu, server.address
    finally:
        stop.set()
        thread.join(timeout=join_timeout)
        server.close()
    assert not thread.is_alive(), f'the emulator loop did not stop within {join_timeout} s'


def next_state(client: ClientEndpoint, timeout: float = 2.0) -> StatePacket:
    """Return the client's next state; fail if none comes within timeout s."""
    state = client.receive_state(timeout)
    assert state is not None, f'no state within {timeout} s'
    return state


def drive(client: ClientEndpoint, state: StatePacket, flags_each: Iterable[int],
           torques: tuple[float, float, float] = TAU_G) -> StatePacket:
    """Answer `state`, then each next state, with `torques` and the next flags in turn.

    Returns the state that follows the last answer.
    """
    for flags in flags_each:
        client.send_command(command_for(state, torques, 0.0, flags))
        state = next_state(client)
    return state


def handshake_and_arm(client: ClientEndpoint) -> StatePacket:
    """Handshake, then answer the first states with TAU_G and ARM_EDGE; return the next one."""
    client.handshake(timeout=2.0)
    return drive(client, next_state(client), ARM_EDGE)


@contextlib.contextmanager
def fake_server(reply: Callable[[bytes], bytes]) -> Iterator[Address]:
    """Answer the first datagram to a loopback port with reply(datagram), from a thread.

    Yields the port's address (for a client to handshake with).
    """
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as fake:
        fake.bind((HOST, 0))
        fake.settimeout(2.0)

        def serve() -> None:
            data, where = fake.recvfrom(MAX_DATAGRAM)
            fake.sendto(reply(data), where)

        thread = threading.Thread(target=serve, daemon=True)
        thread.start()
        try:
            yield fake.getsockname()
        finally:
            thread.join(3.0)
