"""The loop's transport alone: a 1.1 kHz HardwareState -> HardwareCommand ping-pong.

The baseline of the loop benchmark: the same topics' types and QoS as the control loop,
two processes, no physics and no control law, so its on-time fraction is what the DDS
path itself allows on this machine. The clock side paces and publishes from Python and
stamps each answer's arrival in C; `--path` picks how both sides take and answer:

- `rt`: delta_runtime.rt, the echo in a Python thread waiting in an rcl wait set, the
  clock's arrivals taken by a C thread of its own (one wake-up more on each side; what
  the controller's hot_path:=rt and sim_hardware's command_reader:=thread did, options
  since removed: docs/performance.md);
- `rt_listen`: the same, but taken in the middleware's receive thread (rcl's
  on-new-message callback), which wakes the echo's Python thread;
- `rt_inline`: the echo's Python runs in the middleware's receive thread itself (as
  impedance_controller's hot_path:=reference);
- `rt_c`: the echo answered in C in that thread, no Python at all: the middleware alone;
- `c_clock`: that echo, and the clock side paced and published by a C thread too
  (delta_runtime.rt.Clock, as sim_hardware's clock:=c): no Python on either side;
- `rclpy`: rclpy's take/publish (delta_runtime.hot_path) on both sides (the controller's
  removed hot_path:=rclpy);
- `udp`: the same bytes over a plain loopback UDP socket, without DDS (what the machine
  allows below the middleware).

    python -m delta_bringup.pingpong echo --path rt --seconds 12
    python -m delta_bringup.pingpong clock --path rt --seconds 10 --out floor.json
"""

from __future__ import annotations

import argparse
import ctypes
import json
from pathlib import Path
import sys
import threading
import time
from typing import Any, Optional

import numpy as np

PATHS = ('rt', 'rt_listen', 'rt_inline', 'rt_c', 'c_clock', 'rclpy', 'udp')
"""The transports measured (module docstring)."""

PERIOD = 1.0 / 1100.0
UDP_PORT = 47311
"""Loopback port of the udp path's echo."""
TOPIC_STATE = 'pingpong/state'
TOPIC_COMMAND = 'pingpong/command'


def _udp_echo(seconds: float) -> None:
    import socket

    from delta_runtime import rt

    out = rt.record(rt.COMMAND_DTYPE)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(('127.0.0.1', UDP_PORT))
        sock.settimeout(0.05)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data, peer = sock.recvfrom(256)
            except socket.timeout:
                continue
            out['seq'] = np.frombuffer(data, dtype=np.uint64, count=1, offset=4)[0]
            sock.sendto(out.tobytes(), peer)


def _udp_clock(seconds: float, warmup: float) -> dict[str, Any]:
    import socket

    from delta_runtime import rt

    n = int(round(seconds / PERIOD))
    published = np.zeros(n, dtype=np.int64)
    answered = np.zeros(n, dtype=np.int64)
    state = rt.record(rt.STATE_DTYPE)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(0.05)
    stop = threading.Event()

    def receive() -> None:
        while not stop.is_set():
            try:
                data = sock.recv(256)
            except (socket.timeout, OSError):
                continue
            seq = int(np.frombuffer(data, dtype=np.uint64, count=1, offset=4)[0])
            if 0 <= seq < n and answered[seq] == 0:
                answered[seq] = time.monotonic_ns()

    sock.sendto(state.tobytes(), ('127.0.0.1', UDP_PORT))      # bind a local port first
    receiver = threading.Thread(target=receive, daemon=True)
    receiver.start()
    def send(seq: int) -> None:
        state['seq'] = seq
        sock.sendto(state.tobytes(), ('127.0.0.1', UDP_PORT))

    _pace(n, warmup, published, send)
    time.sleep(0.1)
    stop.set()
    receiver.join(1.0)
    sock.close()
    return _summary('udp', published, answered)


def _pace(n: int, warmup: float, published: np.ndarray, send: Any,
          after_warmup: Any = None) -> None:
    """Send warm-up samples (seq >= n) for `warmup` s, then samples 0..n-1 at 1.1 kHz.

    after_warmup() runs between the two (the C path forgets the warm-up's arrivals).
    """
    t_start = time.monotonic()
    next_t = t_start
    seq = 0
    while time.monotonic() - t_start < warmup:
        send(n + seq)
        seq += 1
        next_t += PERIOD
        time.sleep(max(0.0, next_t - time.monotonic()))
    if after_warmup is not None:
        after_warmup()
    next_t = time.monotonic()
    for k in range(n):
        published[k] = time.monotonic_ns()
        send(k)
        next_t += PERIOD
        left = next_t - time.monotonic()
        if left > 0:
            time.sleep(left)


def _summary(path: str, published: np.ndarray, answered: np.ndarray) -> dict[str, Any]:
    ok = answered > 0
    lat = (answered - published) * 1e-3
    on_time = ok & (lat < PERIOD * 1e6)
    lat_ok = lat[ok]

    def pct(q: float) -> float:
        return float(np.percentile(lat_ok, q)) if lat_ok.size else float('nan')

    return {'path': path, 'samples': int(published.size),
            'answered_fraction': float(ok.mean()),
            'on_time_fraction': float(on_time.mean()),
            'latency_us': {'p50': pct(50), 'p90': pct(90), 'p99': pct(99), 'max': pct(100)}}


def _echo(node: Any, path: str, seconds: float) -> None:
    from delta_msgs.msg import HardwareCommand, HardwareState
    from delta_runtime import rt, topics
    from delta_runtime.hot_path import HotSubscription, OutsideExecutor

    pub = node.create_publisher(HardwareCommand, TOPIC_COMMAND, topics.LOOP_QOS)
    end = time.monotonic() + seconds
    if path in ('rt_c', 'c_clock', 'rt_inline'):
        sub = node.create_subscription(HardwareState, TOPIC_STATE, lambda _m: None,
                                       topics.LOOP_QOS, callback_group=OutsideExecutor())
        ch = rt.Channel(node, sub, rt.STATE_DTYPE, log_slots=1)
        if path in ('rt_c', 'c_clock'):          # the publisher outlives the channel
            ch.listen(rt.library().rt_echo_handler, pub.handle.pointer)
        else:
            raw = rt.RawPublisher(pub)
            out = rt.record(rt.COMMAND_DTYPE)
            rec = ch.view

            def inline(_user: Any, buf: Any, length: int, _arrival: int) -> None:
                rt.keep_thread_state()
                ctypes.memmove(rec.ctypes.data, buf, min(length, rec.nbytes))
                out['seq'] = rec['seq']
                out['sec'] = rec['sec']
                out['nanosec'] = rec['nanosec']
                raw.publish(out)

            handler = rt.HANDLER(inline)
            ch.listen(handler)
        try:
            while time.monotonic() < end and node.context.ok():
                time.sleep(0.05)
        finally:
            ch.close()
        return
    if path in ('rt', 'rt_listen'):
        sub = node.create_subscription(HardwareState, TOPIC_STATE, lambda _m: None,
                                       topics.LOOP_QOS, callback_group=OutsideExecutor())
        ch = rt.Channel(node, sub, rt.STATE_DTYPE, log_slots=1)
        if path == 'rt_listen':
            ch.listen()
        wait = ch.next_listened if path == 'rt_listen' else ch.next
        raw = rt.RawPublisher(pub)
        out = rt.record(rt.COMMAND_DTYPE)
        rec = ch.view
        try:
            while time.monotonic() < end and node.context.ok():
                if wait(0.05):
                    out['seq'] = rec['seq']
                    out['sec'] = rec['sec']
                    out['nanosec'] = rec['nanosec']
                    raw.publish(out)
        finally:
            ch.close()
        return
    cmd = HardwareCommand()

    def answer(msg: HardwareState) -> None:
        cmd.seq = msg.seq
        cmd.stamp = msg.stamp
        pub.publish(cmd)

    hot = HotSubscription(node, HardwareState, TOPIC_STATE, topics.LOOP_QOS, answer)
    hot.start()
    try:
        while time.monotonic() < end and node.context.ok():
            time.sleep(0.05)
    finally:
        hot.stop()


def _c_clock(node: Any, seconds: float, warmup: float, priority: int) -> dict[str, Any]:
    """Run the clock side in C: rt.Clock ticking on its own (auto_seq), arrivals taken in C."""
    from delta_msgs.msg import HardwareCommand, HardwareState
    from delta_runtime import rt, topics
    from delta_runtime.hot_path import OutsideExecutor

    n = int(round(seconds / PERIOD))
    skip = int(round(warmup / PERIOD))
    pub = node.create_publisher(HardwareState, TOPIC_STATE, topics.LOOP_QOS)
    sub = node.create_subscription(HardwareCommand, TOPIC_COMMAND, lambda _m: None,
                                   topics.LOOP_QOS, callback_group=OutsideExecutor())
    ch = rt.Channel(node, sub, rt.COMMAND_DTYPE)
    ch.listen()
    deadline = time.monotonic() + 30.0
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    clock = rt.Clock(pub, None, rt.STATE_DTYPE, PERIOD, auto_seq=True)
    clock.submit(rt.record(rt.STATE_DTYPE))
    published = np.zeros(n, dtype=np.int64)
    answered = np.zeros(n, dtype=np.int64)
    try:
        clock.start(priority)
        while clock.counts()['ticks'] < skip + n:
            time.sleep(0.05)
        clock.stop()
        time.sleep(0.1)
        for (seqs, times), out in ((clock.drain(), published), (ch.drain(), answered)):
            idx = seqs.astype(np.int64) - skip
            keep = (idx >= 0) & (idx < n)
            out[idx[keep]] = times[keep]
        counts = clock.counts()
    finally:
        clock.close()
        ch.close()
    result = _summary('c_clock', published, answered)
    result['clock'] = counts
    return result


def _clock(node: Any, path: str, seconds: float, warmup: float,
           priority: int = 0) -> dict[str, Any]:
    from delta_msgs.msg import HardwareCommand, HardwareState
    from delta_runtime import rt, topics
    from delta_runtime.hot_path import HotSubscription, OutsideExecutor

    if path == 'c_clock':
        return _c_clock(node, seconds, warmup, priority)
    n = int(round(seconds / PERIOD))
    published = np.zeros(n, dtype=np.int64)
    answered = np.zeros(n, dtype=np.int64)
    pub = node.create_publisher(HardwareState, TOPIC_STATE, topics.LOOP_QOS)
    ch: Optional[rt.Channel] = None
    hot: Optional[HotSubscription] = None
    if path.startswith('rt'):
        sub = node.create_subscription(HardwareCommand, TOPIC_COMMAND, lambda _m: None,
                                       topics.LOOP_QOS, callback_group=OutsideExecutor())
        ch = rt.Channel(node, sub, rt.COMMAND_DTYPE)
        if path == 'rt':
            ch.start_thread()
        else:
            ch.listen()
    else:
        def arrived(msg: HardwareCommand) -> None:
            if 0 <= msg.seq < n:
                answered[msg.seq] = time.monotonic_ns()

        hot = HotSubscription(node, HardwareCommand, TOPIC_COMMAND, topics.LOOP_QOS, arrived)
        hot.start()
    deadline = time.monotonic() + 30.0
    while pub.get_subscription_count() < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    msg = HardwareState()

    def send(seq: int) -> None:
        msg.seq = seq
        pub.publish(msg)

    _pace(n, warmup, published, send, after_warmup=ch.drain if ch is not None else None)
    time.sleep(0.1)
    if ch is not None:
        seqs, times = ch.drain()
        keep = seqs < n
        answered[seqs[keep].astype(np.int64)] = times[keep]
        ch.close()
    if hot is not None:
        hot.stop()
    return _summary(path, published, answered)


def main(argv: Optional[list[str]] = None) -> int:
    """Run one side of the ping-pong (see the module docstring)."""
    parser = argparse.ArgumentParser(prog='python -m delta_bringup.pingpong',
                                     description=__doc__.split('\n')[0])
    parser.add_argument('role', choices=('echo', 'clock'))
    parser.add_argument('--path', choices=PATHS, default='rt')
    parser.add_argument('--seconds', type=float, default=10.0)
    parser.add_argument('--loop-topics', action='store_true',
                        help='echo: answer /delta/hardware/state on /delta/hardware/command '
                        '(a controller that costs nothing, for sim_hardware)')
    parser.add_argument('--warmup', type=float, default=1.0, help='clock: warm-up, s')
    parser.add_argument('--out', type=Path, help='clock: write the summary JSON here')
    parser.add_argument('--priority', type=int, default=0,
                        help='clock, c_clock path: SCHED_FIFO priority of the C clock thread')
    args = parser.parse_args(argv)
    if args.path == 'udp':
        try:
            if args.role == 'echo':
                _udp_echo(args.seconds)
                return 0
            result = _udp_clock(args.seconds, args.warmup)
        except KeyboardInterrupt:
            return 0
        text = json.dumps(result, indent=2)
        if args.out is not None:
            args.out.write_text(text)
        print(text)
        return 0
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    rclpy.init()
    executor = SingleThreadedExecutor()
    if args.loop_topics:
        from delta_runtime import topics

        global TOPIC_STATE, TOPIC_COMMAND
        TOPIC_STATE, TOPIC_COMMAND = topics.HARDWARE_STATE, topics.HARDWARE_COMMAND
        node = rclpy.create_node(f'pingpong_{args.role}', namespace=topics.NAMESPACE)
    else:
        node = rclpy.create_node(f'pingpong_{args.role}')
    executor.add_node(node)

    def spin() -> None:
        try:
            executor.spin()
        except ExternalShutdownException:
            pass

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    try:
        if args.role == 'echo':
            _echo(node, args.path, args.seconds)
            return 0
        result = _clock(node, args.path, args.seconds, args.warmup, args.priority)
        text = json.dumps(result, indent=2)
        if args.out is not None:
            args.out.write_text(text)
        print(text)
        return 0
    except KeyboardInterrupt:
        return 0
    finally:
        executor.shutdown(timeout_sec=0.5)
        spinner.join(1.0)
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
