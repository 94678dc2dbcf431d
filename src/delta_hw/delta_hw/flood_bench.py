"""Benchmark: what a datagram flood from one Python sender costs the server's interrupts.

The server runs the emulator's realtime loop shape at 1.1 kHz (a bounded receive before
each interrupt, then bounded receives until the next deadline) and measures, per
interrupt, the time of the receive before it and how late it started. The sender, a
separate process, sends forged COMMAND frames (right size, tag of another key) as fast as
it can *from the peer's own address* (SO_REUSEPORT on the peer's port), so every datagram
passes the allow-list and address checks and costs the server a full HMAC check: the
worst a sender without the key can do. Run `python -m delta_hw.flood_bench`.
"""

import json
import os
import select
import socket
import statistics
import subprocess
import sys
import threading
import time
from typing import Any, Optional

from delta_hw import link_security
from delta_hw import protocol as p

HOST = '127.0.0.1'
PERIOD = 1.0 / 1100.0

_SENDER = r"""
import socket, sys, time
port, seconds, frame = int(sys.argv[1]), float(sys.argv[2]), bytes.fromhex(sys.argv[3])
server = (sys.argv[4], int(sys.argv[5]))
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
s.bind(('127.0.0.1', port))
print('ready', flush=True)
sys.stdin.readline()
n, send, t0 = 0, s.sendto, time.monotonic()
end = t0 + seconds
while True:
    for _ in range(1000):
        try:
            send(frame, server)
        except OSError:
            pass
    n += 1000
    if time.monotonic() >= end:
        break
print(n, time.monotonic() - t0, flush=True)
"""


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def run_one(budget: Optional[int], seconds: float = 2.0) -> dict[str, Any]:
    """Flood one server for `seconds`; `budget` None: drain everything (no budget)."""
    key = bytes(range(32))
    with p.ServerEndpoint(HOST, 0, key=key, session=7) as server:
        peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        peer.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        peer.bind((HOST, 0))
        peer.settimeout(2.0)
        shake = threading.Thread(target=lambda: server.receive_command(2.0))
        shake.start()
        hello = p.encode_hello(p.HelloPacket(1, 'bench'))
        peer.sendto(bytes(hello) + link_security.tag(key, hello), server.address)
        peer.recv(p.MAX_DATAGRAM)
        shake.join()
        body = p.encode_command(p.CommandPacket(0, 7, 0, (7.2, 7.2, 7.2), 0.0))
        frame = bytes(body) + link_security.tag(bytes(32), body)
        sender = subprocess.Popen(
            [sys.executable, '-c', _SENDER, str(peer.getsockname()[1]), str(seconds),
             frame.hex(), *map(str, server.address)],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        try:
            assert sender.stdout is not None and sender.stdin is not None
            assert sender.stdout.readline().strip() == 'ready'
            sender.stdin.write('go\n')
            sender.stdin.flush()
            result = _serve(server, budget, seconds)
            line = sender.stdout.readline().split()
            sender.wait(timeout=10.0)
        finally:
            if sender.poll() is None:
                sender.kill()
                sender.wait()
            peer.close()
        sent, elapsed = int(line[0]), float(line[1])
        s = server.stats
        result.update(budget=budget, sent=sent, sender_rate_per_s=sent / elapsed,
                      read=s.malformed.get('forged', 0), overflow=s.overflow,
                      budget_exhausted=s.budget_exhausted, load_1min=os.getloadavg()[0],
                      cpus=os.cpu_count())
    return result


def _serve(server: p.ServerEndpoint, budget: Optional[int], seconds: float) -> dict[str, Any]:
    limit = budget if budget is not None else 10**9
    fd = server.fileno()
    state = p.StatePacket(0, 7, 0, 0, (0.0,) * 3, (0.0,) * 3, (0.0,) * 3, 0.0, 0.0, (0, 0),
                          0, 0, p.NO_COMMAND)
    receive_us: list[float] = []
    cpu_us: list[float] = []
    late_us: list[float] = []
    overruns = 0
    deadline = time.monotonic()
    end = deadline + seconds
    k = 0
    while time.monotonic() < end:
        start = time.monotonic()
        late_us.append((start - deadline) * 1e6)
        cpu = time.thread_time_ns()
        server.receive_latest_command(limit)
        cpu_us.append((time.thread_time_ns() - cpu) / 1e3)
        receive_us.append((time.monotonic() - start) * 1e6)
        state.seq = k
        server.send_state(state)
        k += 1
        deadline += PERIOD
        if time.monotonic() > deadline + PERIOD:
            overruns += 1
            deadline = time.monotonic()
            continue
        while (remaining := deadline - time.monotonic()) > 0.0:
            readable, _, _ = select.select([fd], [], [], remaining)
            if readable:
                server.receive_latest_command(limit)
    return {'interrupts': k, 'overruns': overruns,
            'receive_us_median': statistics.median(receive_us),
            'receive_us_p99': _percentile(receive_us, 0.99), 'receive_us_max': max(receive_us),
            'receive_cpu_us_median': statistics.median(cpu_us),
            'receive_cpu_us_p99': _percentile(cpu_us, 0.99), 'receive_cpu_us_max': max(cpu_us),
            'late_us_median': statistics.median(late_us), 'late_us_p99':
            _percentile(late_us, 0.99), 'late_us_max': max(late_us)}


def run(seconds: float = 2.0) -> dict[str, Any]:
    """Flood with the default budget and with none; print and return both."""
    results = {}
    for name, budget in (('budget', p.DEFAULT_RECEIVE_BUDGET), ('unbounded', None)):
        r = run_one(budget, seconds)
        results[name] = r
        print(f"{name:9s}: sender {r['sender_rate_per_s'] / 1e3:.0f}k datagrams/s, "
              f"{r['interrupts']} interrupts, {r['overruns']} overruns; receive before an "
              f"interrupt median {r['receive_us_median']:.0f} us, p99 "
              f"{r['receive_us_p99']:.0f} us, max {r['receive_us_max']:.0f} us (CPU time "
              f"median {r['receive_cpu_us_median']:.0f} us, p99 {r['receive_cpu_us_p99']:.0f} "
              f"us, max {r['receive_cpu_us_max']:.0f} us); start late "
              f"median {r['late_us_median']:.0f} us, max {r['late_us_max']:.0f} us; read "
              f"{r['read']}, kernel dropped {r['overflow']} (load {r['load_1min']:.1f} on "
              f"{r['cpus']} cores)", flush=True)
    return results


if __name__ == '__main__':
    print(json.dumps(run(float(sys.argv[1]) if len(sys.argv) > 1 else 2.0), indent=2))
