"""ROS-free, versioned UDP protocol between the hardware bridge and the servo-board server.

The one import of the protocol: it re-exports the modules that do each job, so callers
import `delta_hw.protocol` and need not know the split: delta_hw.packets (constants,
layouts, errors, codecs, framing, tactile calibration), delta_hw.supervisor (the server's
DriveSupervisor, the command watchdog and clamp rules) and delta_hw.endpoints (the UDP
server and client endpoints, LinkStats, SequenceFilter). What is left here is the
protocol's micro-benchmark (`bench`, also `python -m delta_hw.protocol`).
"""

# The byte layouts, the version policy and the safety semantics are specified in
# PROTOCOL.md next to this package; the tests in test/test_protocol.py pin these modules to
# that document (sizes, offsets, CRC) so the two cannot drift apart silently.

import statistics
import threading
import time
from typing import Callable

# Every public name of the three modules (their __all__), re-exported.
from delta_hw.endpoints import *  # noqa: F401,F403
from delta_hw.endpoints import ClientEndpoint, SequenceFilter, ServerEndpoint
from delta_hw.link_security import TAG_SIZE  # noqa: F401 - re-exported
from delta_hw.packets import *  # noqa: F401,F403
from delta_hw.packets import (
    command_for,
    CommandFlag,
    CommandPacket,
    decode_command,
    decode_state,
    DEFAULT_HOST,
    encode_command,
    encode_state,
    StateFlag,
    StatePacket,
)
from delta_hw.supervisor import *  # noqa: F401,F403
from delta_hw.supervisor import sanitize_command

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
