"""bag_recorder: record topics of the graph into an MCAP file, as `ros2 bag record` would.

Subscribes with `raw=True` (the exact CDR as it arrived; never re-serialised), with each
topic's QoS adapted to its publishers (rosbag2's rule) and a deep queue so the 1.1 kHz loop
topics are not dropped by the recorder's own history. Log time is the receive time (system
clock), publish time the publisher's source timestamp, the MCAP sequence the DDS
publication sequence number. Without explicit topics it records every topic under
/delta, discovered at start and again every discovery_period. SIGINT or SIGTERM (or the
duration) end the recording: the file is finished, per-topic counts go to stdout and into
the 'delta_bag_record' metadata record. Gaps in hardware/state sequence numbers are
warned about while recording.

A full disk or a file-size limit (or any error writing the file) stops the recording:
one error is logged naming the file and the cause, the file is ended with everything
written up to the stop (summary, footer and the counts; see bagfile.BagWriter for the
room kept for that), and the process exits with EXIT_WRITE_FAILED.

The hot path does not go through an rclpy executor, whose per-callback overhead took
0.5 CPU s/s for 1,800 messages/s here. The run loop instead takes every queued message of
every subscription directly (`take_message`, ~1 us when empty), writes what arrived more
than REORDER_WINDOW_NS ago in receive order (so the file is in log-time order across
topics, as rosbag2 plays it), and sleeps poll_period when nothing was queued; discovery,
chunk ageing and the node's services (spin_once(0)) run every HOUSEKEEPING_PERIOD. That
costs 0.14-0.24 CPU s/s at 2,400-4,000 messages/s. A SIGKILL loses the open chunk, the
last REORDER_WINDOW_NS of messages and what the DDS queues held.
"""

import argparse
import bisect
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Any, Callable, Optional, Sequence

from rcl_interfaces.msg import ParameterDescriptor
import rclpy
from rclpy.exceptions import ParameterUninitializedException
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from rclpy.utilities import remove_ros_args

from delta_bringup import bagfile
from delta_bringup.bagfile import BagError, BagWriteError, QosOffer, SeqTracker
from delta_runtime import topics as graph
from delta_runtime.node_main import run_node
from delta_runtime.ros_params import declare, ParamSpec
from delta_runtime.shutdown import StopSignals

PARAMS = [
    ParamSpec('output', '', 'MCAP file to write (default: delta_<date-time>.mcap in the '
              'working directory); an existing file is an error unless overwrite',
              read_only=True),
    ParamSpec('overwrite', False, 'replace an existing output file', read_only=True),
    ParamSpec('compression', 'zstd', 'chunk compression', read_only=True,
              choices=tuple(bagfile.COMPRESSIONS)),
    ParamSpec('chunk_size', bagfile.DEFAULT_CHUNK_SIZE, 'chunk size before compression, '
              'bytes: the most a recorder killed with SIGKILL loses', *bagfile.CHUNK_SIZE_RANGE,
              read_only=True),
    ParamSpec('max_chunk_age', 1.0, 'close a chunk open longer than this, s (bounds what a '
              'kill loses on slow topics)', 0.05, 600.0, read_only=True),
    ParamSpec('prefix', '/' + graph.NAMESPACE, 'without explicit topics: record every topic '
              'under this namespace', read_only=True),
    ParamSpec('include_hidden', False, "also record hidden topics (a '/_' in the name)",
              read_only=True),
    ParamSpec('discovery_period', 0.5, 'look for new topics this often, s', 0.05, 60.0,
              read_only=True),
    ParamSpec('queue_depth', 1000, 'subscription history depth per topic (deep enough for '
              'the 1.1 kHz topics while a chunk is compressed)', 1, 100000, read_only=True),
    ParamSpec('duration', 0.0, 'stop after this many seconds of wall time (0: until SIGINT '
              'or SIGTERM)', 0.0, 1e7, read_only=True),
    ParamSpec('poll_period', 0.002, 'sleep when no message is queued, s (latency only: the '
              'queues hold queue_depth messages)', 1e-4, 0.1, read_only=True),
]
TOPICS_DESCRIPTION = ('topics to record (absolute, or relative to /delta); empty: every topic '
                      'under prefix, re-discovered every discovery_period')
#: Exit code when explicitly requested topics could not be recorded.
EXIT_TOPICS_MISSING = 3
#: Exit code when writing the file failed (disk full, file-size limit): it ends at the stop.
EXIT_WRITE_FAILED = 4
#: `stopped_by` of a recording a write error ended.
STOPPED_BY_WRITE_ERROR = 'write error'
#: Report hardware/state sequence gaps at most this often, s.
GAP_WARNING_PERIOD = 1.0
#: Discovery, chunk ageing and services are looked after this often, s.
HOUSEKEEPING_PERIOD = 0.05
#: Most messages taken in one round (bounds the memory of a round after a stall).
MAX_ROUND = 20000
#: Messages are written this long after they arrived, in arrival order across topics, ns.
REORDER_WINDOW_NS = 20_000_000


def _log_time(item: tuple) -> int:
    return item[0]


def default_output() -> Path:
    """Return delta_YYYY_MM_DD-HH_MM_SS.mcap in the working directory (rosbag2's naming)."""
    return Path(time.strftime('delta_%Y_%m_%d-%H_%M_%S.mcap'))


def offer_of(info: Any) -> QosOffer:
    """Convert an rclpy TopicEndpointInfo's QoS into a bagfile.QosOffer."""
    q = info.qos_profile
    return QosOffer(
        history=int(q.history), depth=int(q.depth), reliability=int(q.reliability),
        durability=int(q.durability), deadline_ns=int(q.deadline.nanoseconds),
        lifespan_ns=int(q.lifespan.nanoseconds), liveliness=int(q.liveliness),
        liveliness_lease_duration_ns=int(q.liveliness_lease_duration.nanoseconds),
        avoid_ros_namespace_conventions=bool(q.avoid_ros_namespace_conventions))


def subscription_qos(offers: Sequence[QosOffer], depth: int) -> QoSProfile:
    """Return the QoS that matches every offer, with a KEEP_LAST history of depth."""
    reliability, durability = bagfile.adapt_to_offers(offers)
    return graph.qos(depth, reliability == bagfile.RELIABLE,
                     durability == bagfile.TRANSIENT_LOCAL)


class _Recorded:
    """One topic being recorded: channel, subscription, seq tracking."""

    def __init__(self, topic: str, type_name: str, channel_id: int,
                 seq: Optional[Callable[[bytes], int]]) -> None:
        self.topic = topic
        self.type_name = type_name
        self.channel_id = channel_id
        self.seq_of = seq
        self.seq = SeqTracker() if seq is not None else None
        self.subscription: Any = None
        self.msg_type: Any = None
        self.flowing = False            # a message was written


class BagRecorder(Node):
    """Records raw CDR of the graph's topics into one MCAP file."""

    def __init__(self, parameter_overrides: Sequence[Parameter] = ()) -> None:
        super().__init__('bag_recorder', namespace=graph.NAMESPACE,
                         parameter_overrides=list(parameter_overrides))
        p = declare(self, PARAMS)
        self.declare_parameter('topics', Parameter.Type.STRING_ARRAY,
                               ParameterDescriptor(description=TOPICS_DESCRIPTION,
                                                   read_only=True))
        try:
            requested = list(self.get_parameter('topics').value or [])
        except ParameterUninitializedException:
            requested = []
        self.requested = [self.resolve_topic_name(t) for t in requested if t]
        self.prefix = str(p['prefix']).rstrip('/') + '/'
        self.include_hidden = bool(p['include_hidden'])
        self.queue_depth = int(p['queue_depth'])
        self.max_chunk_age = float(p['max_chunk_age'])
        self.duration = float(p['duration'])
        self.poll_period = float(p['poll_period'])
        self.discovery_period = float(p['discovery_period'])
        output = Path(p['output']) if p['output'] else default_output()
        self.writer = bagfile.BagWriter(output, chunk_size=int(p['chunk_size']),
                                        compression=str(p['compression']),
                                        overwrite=bool(p['overwrite']),
                                        library='delta_bringup bag_recorder')
        self.recorded: dict[str, _Recorded] = {}
        self.failed: dict[str, str] = {}       # topic -> why it cannot be recorded
        self.started_ns = time.time_ns()
        self.started = time.monotonic()
        self.stopped_by = ''
        #: The error that stopped the writing (None while the file takes messages).
        self.write_error: Optional[BagWriteError] = None
        self._finished = False
        self._last_gap_warning = 0.0
        self._next_discovery = 0.0
        self._pending: list[tuple[int, _Recorded, bytes, dict]] = []
        what = ', '.join(self.requested) if self.requested else f'every topic under {self.prefix}'
        self.get_logger().info(
            f'recording {what} into {output} (chunks of {self.writer.chunk_size} B, '
            f'{self.writer.compression})')
        self.discover()
        self._next_discovery = time.monotonic() + self.discovery_period

    # --- discovery ------------------------------------------------------------------------
    def _wanted(self, name: str) -> bool:
        if self.requested:
            return name in self.requested
        if not name.startswith(self.prefix):
            return False
        return self.include_hidden or '/_' not in name

    def discover(self) -> None:
        """Subscribe to every wanted topic that has publishers and is not recorded yet."""
        for name, types in self.get_topic_names_and_types():
            if name in self.recorded or name in self.failed or not self._wanted(name):
                continue
            publishers = self.get_publishers_info_by_topic(name)
            if not publishers:
                continue
            if len(types) != 1:
                self._fail(name, f'it has several types {types}: not recorded')
                continue
            self._subscribe(name, types[0], publishers)

    def _fail(self, name: str, why: str) -> None:
        self.failed[name] = why
        self.get_logger().error(f'cannot record {name}: {why}')

    def _subscribe(self, name: str, type_name: str, publishers: list) -> None:
        if self.write_error is not None:
            return
        try:
            msg_type = bagfile.import_message_type(type_name)
            definition = bagfile.message_definition(type_name)
        except BagError as exc:
            self._fail(name, str(exc))
            return
        offers = [offer_of(i) for i in publishers]
        hashes = {str(i.topic_type_hash) for i in publishers
                  if getattr(i, 'topic_type_hash', None) is not None
                  and i.topic_type_hash.version > 0}
        try:
            channel_id = self.writer.add_topic(
                name, type_name, definition=definition,
                qos_profiles=bagfile.qos_profiles_yaml(offers),
                type_hash=hashes.pop() if len(hashes) == 1 else '')
        except BagWriteError as exc:
            self._stop_writing(exc)
            return
        seq = None
        if bagfile.normalize_type_name(type_name) == bagfile.HARDWARE_STATE_TYPE:
            seq = bagfile.seq_reader(bagfile.HARDWARE_STATE_TYPE, definition)
        rec = _Recorded(name, bagfile.normalize_type_name(type_name), channel_id, seq)
        qos = subscription_qos(offers, self.queue_depth)
        rec.msg_type = msg_type
        rec.subscription = self.create_subscription(
            msg_type, name, self._callback(rec), qos, raw=True)
        self.recorded[name] = rec
        self.get_logger().info(
            f'+ {name} [{rec.type_name}] {qos.reliability.name.lower()}, '
            f'{qos.durability.name.lower()}, depth {qos.depth}')

    # --- the hot path ---------------------------------------------------------------------
    def drain(self, window_ns: Optional[int] = REORDER_WINDOW_NS) -> int:
        """Take every queued message of every topic and write them in receive order.

        Log time is the rmw receive timestamp (system clock; the time of taking if the rmw
        gives none), publish time the source timestamp, the MCAP sequence the publication
        sequence number. The rmw stamps a message when it arrives but queues it a little
        later (a few ms on a loaded machine): writing only what arrived REORDER_WINDOW
        before this round began, and keeping the rest for the next round, keeps the file
        in log-time order across topics (rosbag2 plays in file order). window_ns None
        writes everything (the last round). Return how many messages were taken.
        """
        round_start = time.time_ns()
        batch = self._pending
        taken = 0
        for rec in self.recorded.values():
            sub = rec.subscription
            if sub is None:
                continue
            handle = sub.handle
            with handle:
                take = handle.take_message
                msg_type = rec.msg_type
                while taken < MAX_ROUND:
                    got = take(msg_type, True)
                    if got is None:
                        break
                    data, info = got
                    batch.append((info.get('received_timestamp') or round_start, rec, data,
                                  info))
                    taken += 1
        if len(batch) > 1:
            batch.sort(key=_log_time)
        split = (len(batch) if window_ns is None
                 else bisect.bisect_right(batch, round_start - window_ns, key=_log_time))
        self._pending = batch[split:]
        self._write(batch[:split])
        return taken

    def _write(self, batch: list[tuple[int, _Recorded, bytes, dict]]) -> None:
        if self.write_error is not None:
            return
        write = self.writer.write
        for log_ns, rec, data, info in batch:
            try:
                write(rec.channel_id, data, log_ns, info.get('source_timestamp') or log_ns,
                      info.get('publication_sequence_number') or 0)
            except BagWriteError as exc:
                self._stop_writing(exc)
                return
            if not rec.flowing:
                rec.flowing = True
                self.get_logger().info(f'first message on {rec.topic}')
            if rec.seq is not None and rec.seq_of is not None and rec.seq.add(rec.seq_of(data)):
                self._warn_gaps(rec)

    def _stop_writing(self, exc: BagWriteError) -> None:
        """Take no more messages after a write error; log it once."""
        if self.write_error is not None:
            return
        self.write_error = exc
        self._pending = []
        self.get_logger().error(f'recording stopped, ending the file with the '
                                f'{self.writer.message_count} messages it holds: {exc}')

    def _callback(self, rec: _Recorded) -> Callable[[bytes, dict], None]:
        """Return the subscription callback: a message an executor delivers joins the round."""
        def on_message(data: bytes, info: dict) -> None:
            self._pending.append((info.get('received_timestamp') or time.time_ns(), rec, data,
                                  info))
        return on_message

    def _warn_gaps(self, rec: _Recorded) -> None:
        now = time.monotonic()
        if now - self._last_gap_warning < GAP_WARNING_PERIOD or rec.seq is None:
            return
        self._last_gap_warning = now
        a, b = rec.seq.gaps[-1] if rec.seq.gaps else (0, 0)
        self.get_logger().warning(
            f'{rec.topic}: sequence gap ({rec.seq.missing} samples missing so far, '
            f'latest listed after seq {a} before {b}): samples were lost before the recorder '
            f'(DDS, or the publisher skipped them)')

    def housekeeping(self, now: float) -> None:
        """Discover new topics when due; close a chunk that has been open too long."""
        if now >= self._next_discovery:
            self._next_discovery = now + self.discovery_period
            self.discover()
        try:
            self.writer.flush_if_older(self.max_chunk_age)
        except BagWriteError as exc:
            self._stop_writing(exc)

    # --- the end --------------------------------------------------------------------------
    def finish(self, stopped_by: str) -> None:
        """Write the counts, close the file, print the summary. Idempotent."""
        if self._finished:
            return
        self._finished = True
        if self.write_error is not None:
            stopped_by = STOPPED_BY_WRITE_ERROR
        self.stopped_by = stopped_by
        if self.write_error is None:
            try:
                self.drain(window_ns=None)       # what the queues hold at the stop
            except Exception as exc:  # noqa: BLE001 - still write what was taken
                self.get_logger().error(f'last round failed: {exc}')
            self._write(self._pending)
        self._pending = []
        for rec in self.recorded.values():
            if rec.subscription is not None:
                self.destroy_subscription(rec.subscription)
                rec.subscription = None
        w = self.writer
        meta = {'recorder': 'delta_bringup bag_recorder', 'stopped_by': stopped_by,
                'started_ns': str(self.started_ns), 'stopped_ns': str(time.time_ns()),
                'chunk_size': str(w.chunk_size), 'compression': w.compression,
                'message_count': str(w.message_count)}
        for t in w.topics.values():
            meta[f'count:{t.topic}'] = str(t.count)
        for rec in self.recorded.values():
            if rec.seq is not None:
                meta[f'seq_missing:{rec.topic}'] = str(rec.seq.missing)
        for name, why in self.failed.items():
            meta[f'failed:{name}'] = why
        if self.write_error is not None:
            meta['write_error'] = str(self.write_error)
        w.add_metadata(bagfile.RECORDER_METADATA, meta)
        w.add_metadata(bagfile.ROSBAG2_METADATA, {'ROS_DISTRO': os.environ.get('ROS_DISTRO',
                                                                               'jazzy')})
        w.close()
        print(self.summary(), flush=True)

    def missing_topics(self) -> list[str]:
        """Explicitly requested topics that were never recorded (absent or failed)."""
        return [t for t in self.requested if t not in self.recorded]

    def summary(self) -> str:
        """Return the per-topic counts as printed at the end."""
        w = self.writer
        wall = time.monotonic() - self.started
        lines = [f'bag_recorder: wrote {w.path} ({w.message_count} messages, '
                 f'{w.chunks_written} chunks, {w.bytes_written / 1e6:.2f} MB, {wall:.1f} s, '
                 f'stopped by {self.stopped_by})']
        width = max([len(t.topic) for t in w.topics.values()] + [10])
        for t in sorted(w.topics.values(), key=lambda t: t.topic):
            line = f'  {t.topic:{width}s} {t.type_name:32s} {t.count:9d} msgs'
            rec = self.recorded.get(t.topic)
            if rec is not None and rec.seq is not None:
                line += f'  {rec.seq.summary()}'
            lines.append(line)
        for name in self.missing_topics():
            lines.append(f'  {name}: not recorded: '
                         f'{self.failed.get(name, "no publisher appeared")}')
        return '\n'.join(lines)


RECORDER_STOP_TIMEOUT_S = 5.0
"""Bound on the stop (the last chunk is compressed and the file finished meanwhile), s."""


def run(args: Optional[list[str]] = None, parameter_overrides: Sequence[Parameter] = (),
        prog: str = 'bag_recorder') -> int:
    """Record until SIGINT/SIGTERM or the duration; return the exit code."""
    # No rclpy signal handlers (rclpy_signals=False): the signal only sets a flag, the
    # context stays up to take what the queues hold, and no KeyboardInterrupt can leave a
    # half-added message behind in the writer.
    return run_node(lambda: BagRecorder(parameter_overrides), args, spin=_record,
                    stop=lambda node, signals: _finish(node, signals, prog),
                    errors={BagError: 1, ValueError: 1}, prog=prog, rclpy_signals=False,
                    stop_timeout=RECORDER_STOP_TIMEOUT_S)


def _record(node: BagRecorder, executor: Executor, signals: StopSignals) -> None:
    next_housekeeping = 0.0
    while not signals.is_set():
        taken = node.drain()
        now = time.monotonic()
        if now >= next_housekeeping:
            next_housekeeping = now + HOUSEKEEPING_PERIOD
            node.housekeeping(now)
            executor.spin_once(timeout_sec=0.0)      # parameter services
        if node.write_error is not None:
            signals.request(STOPPED_BY_WRITE_ERROR)
            break
        if node.duration and now - node.started >= node.duration:
            signals.request('duration')
            break
        if not taken:
            time.sleep(node.poll_period)


def _finish(node: BagRecorder, signals: StopSignals, prog: str) -> int:
    """Finish the file (whatever ended the recording); exit code 3 if a topic is missing.

    Exit code EXIT_WRITE_FAILED after a write error (the file ends at the stop), 1 if the
    file could not be finished at all.
    """
    try:
        node.finish(signals.reason or 'error')
    except Exception as exc:  # noqa: BLE001 - report, still shut down
        print(f'{prog}: could not finish the file: {exc}', file=sys.stderr)
        return 1
    if node.write_error is not None:
        return EXIT_WRITE_FAILED
    missing = node.missing_topics()
    if missing:
        print(f'{prog}: not recorded: {", ".join(missing)}', file=sys.stderr)
        return EXIT_TOPICS_MISSING
    return 0


def record_main(argv: Sequence[str], ros_args: Optional[list[str]] = None,
                prog: str = 'delta bag record') -> int:
    """`delta bag record [-o FILE] [TOPICS...]`: record the graph into an MCAP file.

    Options not given keep the node's parameter values (its defaults, or --ros-args -p).
    """
    parser = argparse.ArgumentParser(prog=prog, description=(
        'Record topics into an MCAP file (rosbag2-compatible: profile ros2, ros2msg '
        'schemas, CDR) until SIGINT/SIGTERM or --duration. Without TOPICS: every topic '
        'under --prefix, discovered at start and again every --discovery-period. Exit code '
        '0 when done, 1 for bad options or an existing file, 3 if a TOPIC asked for could '
        'not be recorded, 4 if writing failed (disk full, file-size limit): the file then '
        'ends, complete, at the stop.'))
    parser.add_argument('topics', nargs='*', metavar='TOPIC',
                        help='topics to record (absolute, or relative to /delta)')
    parser.add_argument('-o', '--output', type=Path,
                        help='MCAP file to write (default: delta_<date-time>.mcap)')
    parser.add_argument('--overwrite', action='store_true', default=None,
                        help='replace an existing file')
    parser.add_argument('--compression', choices=list(bagfile.COMPRESSIONS),
                        help='chunk compression (default: zstd)')
    parser.add_argument('--chunk-size', type=int, metavar='BYTES',
                        help=f'chunk size before compression (default: '
                             f'{bagfile.DEFAULT_CHUNK_SIZE})')
    parser.add_argument('--max-chunk-age', type=float, metavar='S',
                        help='close a chunk open longer than this (default: 1.0)')
    parser.add_argument('--prefix', help='namespace recorded without TOPICS (default: /delta)')
    parser.add_argument('--include-hidden', action='store_true', default=None)
    parser.add_argument('--discovery-period', type=float, metavar='S',
                        help='time between topic discoveries (default: 0.5)')
    parser.add_argument('--queue-depth', type=int, metavar='N',
                        help='subscription depth per topic (default: 1000)')
    parser.add_argument('--duration', type=float, metavar='S',
                        help='stop after S seconds (default: at SIGINT/SIGTERM)')
    parser.add_argument('--poll-period', type=float, metavar='S',
                        help='sleep when nothing is queued (default: 0.002)')
    a = parser.parse_args(list(argv))
    if a.output is not None and a.output.exists() and not a.overwrite:
        # Say it before ROS starts; the writer refuses too (O_EXCL).
        print(f'{prog}: {a.output} exists; not overwriting it (pass --overwrite to replace '
              'it)', file=sys.stderr)
        return 1
    values = {'output': None if a.output is None else str(a.output),
              'overwrite': a.overwrite, 'compression': a.compression,
              'chunk_size': a.chunk_size, 'max_chunk_age': a.max_chunk_age,
              'prefix': a.prefix, 'include_hidden': a.include_hidden,
              'discovery_period': a.discovery_period, 'queue_depth': a.queue_depth,
              'duration': a.duration, 'poll_period': a.poll_period,
              'topics': list(a.topics) or None}
    overrides = [Parameter(k, value=float(v) if isinstance(v, int) and k in _FLOAT_PARAMS
                           else v) for k, v in values.items() if v is not None]
    return run(ros_args, overrides, prog)


_FLOAT_PARAMS = {'max_chunk_age', 'discovery_period', 'duration', 'poll_period'}


def main(args: Optional[list[str]] = None) -> None:
    """Entry point of the bag_recorder executable: the same options, plus --ros-args."""
    argv = list(sys.argv if args is None else args)
    sys.exit(record_main(remove_ros_args(argv)[1:], argv, prog='bag_recorder'))


# --- benchmark ----------------------------------------------------------------------------
def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process, s (from /proc/<pid>/stat)."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _arm_controller(domain_id: int, timeout: float = 30.0) -> str:
    """Call /delta/controller/set_mode ARM in a private rclpy context; return the answer."""
    from delta_msgs.srv import SetMode

    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=domain_id)
    try:
        node = rclpy.create_node('bag_bench_arm', context=context)
        client = node.create_client(SetMode, '/delta/controller/set_mode')
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        if not client.wait_for_service(timeout_sec=timeout):
            raise RuntimeError('no /delta/controller/set_mode service')
        future = client.call_async(SetMode.Request(command=SetMode.Request.ARM))
        executor.spin_until_future_complete(future, timeout_sec=timeout)
        result = future.result()
        node.destroy_node()
        return result.message if result is not None else 'no answer'
    finally:
        rclpy.try_shutdown(context=context)


def _bench_one(mode: str, out_dir: Path, seconds: float, domain_id: int) -> dict:
    from delta_bringup.executables import find_executable

    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1')
    path = out_dir / f'bag_record_{mode}.mcap'
    logs = {name: open(out_dir / f'bag_record_{mode}_{name}.log', 'wb')
            for name in ('sim', 'controller', 'recorder')}
    procs: list[subprocess.Popen] = []
    try:
        procs.append(subprocess.Popen(
            [str(find_executable('delta_hw', 'sim_hardware')), '--ros-args', '-p',
             f'mode:={mode}', '-p', 'arm_on_start:=true'], stdout=logs['sim'],
            stderr=subprocess.STDOUT, env=env))
        procs.append(subprocess.Popen(
            [str(find_executable('delta_control', 'impedance_controller'))],
            stdout=logs['controller'], stderr=subprocess.STDOUT, env=env))
        armed = _arm_controller(domain_id)
        recorder = subprocess.Popen(
            [sys.executable, '-m', 'delta_bringup.bag_recorder', '-o', str(path), '--overwrite'],
            stdout=logs['recorder'], stderr=subprocess.STDOUT, env=env)
        procs.append(recorder)
        time.sleep(3.0)                           # discovery, subscriptions, steady state
        cpu0, wall0, size0 = _cpu_seconds(recorder.pid), time.monotonic(), path.stat().st_size
        t0_ns = time.time_ns()
        load0 = os.getloadavg()[0]
        time.sleep(seconds)
        cpu1, wall1, size1 = _cpu_seconds(recorder.pid), time.monotonic(), path.stat().st_size
        t1_ns = time.time_ns()
        recorder.send_signal(signal.SIGINT)
        recorder.wait(timeout=10.0)
    finally:
        from delta_bringup.graph import stop_process

        for proc in reversed(procs):
            stop_process(proc, 3.0)
        for fh in logs.values():
            fh.close()
    info = bagfile.bag_info(path)
    state = info.topics.get('/delta/hardware/state')
    duration = info.duration_s
    in_window = sum(1 for m in bagfile.read_messages(path) if t0_ns <= m.log_time_ns < t1_ns)
    cpu = (cpu1 - cpu0) / (wall1 - wall0)
    rate = in_window / ((t1_ns - t0_ns) * 1e-9)
    return {
        'mode': mode, 'controller': armed, 'window_s': wall1 - wall0,
        'recorder_cpu_s_per_s': cpu, 'window_messages_per_s': rate,
        'recorder_cpu_us_per_message': cpu / rate * 1e6 if rate > 0 else None,
        'file_bytes_per_s': (size1 - size0) / (wall1 - wall0),
        'messages': info.message_count, 'duration_s': duration,
        'messages_per_s': (info.message_count - 1) / duration if duration > 0 else 0.0,
        'per_topic': {t: s.count for t, s in info.topics.items()},
        'hardware_state_missing': state.seq.missing if state and state.seq else None,
        'hardware_state_rate_hz': ((state.count - 1) / ((state.last_log_ns - state.first_log_ns)
                                                         * 1e-9) if state and state.count > 1
                                   else 0.0),
        'load_1min_before': load0, 'complete': info.report.complete,
    }


def bench(out_dir: Path) -> dict:
    """Measure recorder throughput and CPU share while the simulated loop runs.

    Starts sim_hardware + impedance_controller (armed) in a private DDS domain, then
    `python -m delta_bringup.bag_recorder` recording everything under /delta; measures the
    recorder's CPU seconds per wall second from /proc/<pid>/stat over a steady window,
    messages per second from the file, and the hardware/state samples it lost.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    domain_id = 150 + os.getpid() % 80
    results = {}
    for mode in ('realtime', 'lockstep'):
        results[mode] = _bench_one(mode, out_dir, 8.0, domain_id)
        r = results[mode]
        print(f'  {mode:9s} {r["window_messages_per_s"]:7.0f} msgs/s recorded, recorder CPU '
              f'{r["recorder_cpu_s_per_s"]:.3f} s/s ({r["recorder_cpu_us_per_message"]:.0f} '
              f'us/msg), {r["file_bytes_per_s"] / 1e6:.2f} MB/s, hardware/state '
              f'{r["hardware_state_rate_hz"]:.0f} Hz, missing {r["hardware_state_missing"]}',
              flush=True)
    (out_dir / 'bag_record.json').write_text(json.dumps(results, indent=2))
    return results


def soak(out_dir: Path, seconds: float = 600.0) -> dict:
    """Record the realtime loop for `seconds` (default 10 minutes); report what was lost.

    Run by `delta bench --only recorder_soak` (not part of the default `delta bench`);
    DELTA_SOAK_S overrides the duration.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    seconds = float(os.environ.get('DELTA_SOAK_S', seconds))
    r = _bench_one('realtime', out_dir, seconds, 150 + os.getpid() % 80)
    print(f'  soak {seconds:.0f} s: {r["window_messages_per_s"]:.0f} msgs/s, recorder CPU '
          f'{r["recorder_cpu_s_per_s"]:.3f} s/s, hardware/state {r["hardware_state_rate_hz"]:.0f}'
          f' Hz, missing {r["hardware_state_missing"]}', flush=True)
    (out_dir / 'bag_soak.json').write_text(json.dumps(r, indent=2))
    return r


if __name__ == '__main__':
    sys.exit(record_main(sys.argv[1:]))
