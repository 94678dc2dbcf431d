"""sim_hardware: the simulated robot behind the same interface as the real hardware bridge.

The loop's clock. Each tick publishes sample k on hardware/state, then integrates the
interval [t_k, t_k+1] with the newest command held (the one answering sample k-1: one
sample of delay, as on the robot). Two modes, each a dedicated thread (``sim_clock``):

* ``realtime``: ticks on the wall clock at 1/sample_period (absolute deadlines, so the
  mean rate does not drift); at each tick the newest command that has arrived is handed
  to the board before it steps; counts its own overruns;
* ``lockstep``: after publishing sample k and integrating [t_k, t_k+1], the clock waits
  for the command echoing k (or ``lockstep_timeout`` s of wall time: the board counts it
  as a miss at the next decision), hands it to the board and ticks again. A lockstep run
  is deterministic and as fast as the machine allows.

hardware/command is taken in C (delta_runtime.rt.Channel): rcl's on-new-message callback
takes each command in the middleware's receive thread as it is delivered and stamps it
with CLOCK_MONOTONIC; no Python runs per command. The clock
reads the newest (decoded to exactly the plant.Command that interface.to_command builds,
non-finite values included: the board's safety decides on them) and publishes the sample
as CDR through rcl (rt.RawPublisher). The loop timing statistics pair each sample's
publish time with the C thread's arrival stamp of the command echoing it (one clock).
Should the C thread stop (an rcl error) the node logs it as an error and submits nothing
more: the board's watchdog then gives the stale safe state, as for a silent controller.
``clock_priority`` > 0 runs the clock threads (Python's and C's) under SCHED_FIFO.

``clock:=c`` (the default, the production path) moves the ticking and the publish into C
(delta_runtime.rt.Clock): at each tick it latches the newest command and publishes the
sample handed over before (realtime: a C thread sleeping to each deadline,
clock_nanosleep on absolute time; lockstep: as soon as the command echoing the last
sample has arrived, from the thread that takes it, without waking any Python), and the
Python clock thread then submits that command, steps the interval and hands the next
sample over. The board sees the same commands at the same samples as with
``clock:=reference`` (the earlier implementation, the readable specification of the
C clock and the benchmark's same-run baseline), where the Python thread sleeps,
publishes and steps itself. The command reader measured slower and removed (a C thread
of ours woken through a wait set) is in docs/performance.md.

The executor (main thread) serves only set_mode and world/set_object. Stamps are
simulated time (seq * sample_period), never the wall clock.

One module though over 800 lines: it is one node (one Node subclass per module), whose
clock threads, command input and timing counters share its state; the physics is in
delta_hw.plant and delta_hw.world.
"""

import json
import os
import struct
import sys
import threading
import time
from typing import Any, Callable, Optional

import numpy as np
import rclpy
from rclpy.executors import Executor
from rclpy.node import Node

from delta_control.model import DeltaParams
from delta_hw import chess_set, interface, plant
from delta_hw import world as world_mod
from delta_msgs.msg import WorldObject, WorldState
from delta_msgs.srv import SetHumanFinger, SetObject
from delta_runtime import rt, topics
from delta_runtime.node_main import run_node
from delta_runtime.ros_params import declare, ParamSpec
from delta_runtime.shutdown import StopSignals

SURFACE_Z_MIN = 0.3
"""Lowest surface_z (m) other than 0 (the world's own)."""
COLOR_OF_MSG = {WorldObject.COLOR_NONE: '', WorldObject.COLOR_WHITE: 'white',
                WorldObject.COLOR_BLACK: 'black'}
"""WorldObject.color -> the world's colour name."""
MSG_OF_COLOR = {name: code for code, name in COLOR_OF_MSG.items()}

PARAMS = [
    ParamSpec('mode', 'realtime', 'realtime: wall-clock ticks; lockstep: tick on the command '
              'echoing the last sample', read_only=True, choices=('realtime', 'lockstep')),
    ParamSpec('sample_period', 1.0 / 1100.0, 'servo interrupt period, s', 1e-4, 0.1,
              read_only=True),
    ParamSpec('substeps', 2, 'RK4 steps per sample', 2, 50, read_only=True),
    ParamSpec('stale_samples', 5, 'a command older than this many samples gives the safe '
              'state', 1, 1000, read_only=True),
    ParamSpec('lost_samples', 110, 'armed and stale for this many samples in a '
              'row: the command stream is lost, the drives stop, disarm and brake', 2, 100000,
              read_only=True),
    ParamSpec('lockstep_timeout', 0.05, 'lockstep: wall time to wait for a command before '
              'the tick goes on without it (a miss), s', 1e-3, 10.0, read_only=True),
    ParamSpec('start_position', [0.0, 0.0, 0.45], 'gripper position at start, m, delta_base '
              '(z down)', -1.0, 1.0, read_only=True, size=3),
    ParamSpec('backend', 'fast', 'dynamics implementation', read_only=True,
              choices=('fast', 'reference')),
    ParamSpec('arm_on_start', False, 'arm the servos at start (otherwise call set_mode)',
              read_only=True),
    ParamSpec('world', 'table', 'simulated world: none (free robot), table (a surface), '
              'jenga (a surface and a Jenga block), chess (the board of delta_chess with the '
              'pieces of chess_fen on their squares and the promotion reserve in its slots)',
              read_only=True, choices=world_mod.WORLD_KINDS),
    ParamSpec('surface_z', 0.0, 'height of the table/board surface in delta_base (z down), m; '
              f"0 (default): the world's own, {world_mod.WorldParams().surface_z} for table and "
              f"jenga, the board's {chess_set.board_geometry().surface_z} (delta_chess "
              'BoardGeometry) for chess', 0.0, 0.8, read_only=True),
    ParamSpec('block_position', [0.0, 0.0], 'jenga world: block centre (x, y) on the surface, '
              'm', -0.3, 0.3, read_only=True, size=2),
    ParamSpec('chess_fen', chess_set.START_PLACEMENT, 'chess world: the position (a FEN; its '
              'piece placement is enough)', read_only=True),
    ParamSpec('piece_offset', 0.003, 'chess world: largest distance of a piece from its '
              "square's or slot's centre at start (random, uniform in the disc), m", 0.0,
              0.008, read_only=True),
    ParamSpec('piece_offset_seed', 0, 'chess world: seed of the random offsets (equal seeds '
              'give equal sets)', 0, 2**31 - 1, read_only=True),
    ParamSpec('board_center', [0.0, 0.0], 'chess world: centre of the playing area (x, y) in '
              'delta_base, m', -0.3, 0.3, read_only=True, size=2),
    ParamSpec('board_yaw', 0.0, 'chess world: rotation of the board about the base z axis, '
              'rad', -3.15, 3.15, read_only=True),
    ParamSpec('world_rate', 30.0, 'world/state rate, Hz of simulated time', 1.0, 1100.0,
              read_only=True),
    ParamSpec('stats_file', '', 'write loop timing statistics (JSON) here at exit',
              read_only=True),
    ParamSpec('max_samples', 0, 'stop after this many samples (0: run until stopped)', 0,
              10**9, read_only=True),
    ParamSpec('clock_priority', 0, 'SCHED_FIFO priority of the clock threads, the Python '
              'one and the C one (0: normal scheduling; needs root or CAP_SYS_NICE)', 0, 99,
              read_only=True),
    ParamSpec('clock', 'c', 'who keeps the time and publishes hardware/state: c (a C thread '
              'publishing each sample at its tick and latching the newest command, the '
              'Python thread stepping the plant in between) or reference (the Python thread '
              'does both; the earlier implementation, kept as the readable specification and '
              'the benchmark baseline)', read_only=True, choices=('c', 'reference')),
    # Realtime: how far behind its deadlines the clock may fall and still catch up, s.
    #
    # 0 (default): a tick later than one period moves the deadlines (a slip, counted) instead of
    # sending the missed samples back to back, so the mean rate falls by the time lost. Measured
    # on 2 cores with the whole graph (README, Performance): under normal scheduling, catching
    # up 5 ms gave bursts that depth-1 subscribers see as gaps (the controller latched errors);
    # with the loop's processes under SCHED_FIFO it kept the rate within 0.5 % of 1.1 kHz, at
    # a few points of on-time fraction.
    ParamSpec('max_lag', 0.0, 'realtime: how far behind its deadlines the clock may fall '
              'and catch up by ticking back to back, s (0: a late tick moves the deadlines)',
              0.0, 0.1, read_only=True),
]


DRAIN_EVERY = 128
"""Ticks between two reads of the channel's arrival log into the timing statistics."""


class LoopTiming:
    """Sample-to-command latency per sequence number (CLOCK_MONOTONIC ns: diagnostics only).

    The clock notes when it publishes each sample (:meth:`published`); the arrival stamps
    of the commands, taken by the C thread as each arrived, come in batches from the
    channel's log (:meth:`answered`). The first command echoing a sample counts.
    """

    RING = 4096

    def __init__(self) -> None:
        self._sent = np.zeros(self.RING, dtype=np.int64)
        self._seq = np.full(self.RING, -1, dtype=np.int64)
        self._latencies: list[np.ndarray] = []
        self.first_ns: Optional[int] = None
        self.last_ns = 0
        self.samples = 0

    def published(self, seq: int, now_ns: int) -> None:
        """Note that sample seq went out at now_ns (time.monotonic_ns())."""
        i = seq % self.RING
        self._sent[i] = now_ns
        self._seq[i] = seq
        self.samples += 1
        if self.first_ns is None:
            self.first_ns = now_ns
        self.last_ns = now_ns

    def published_many(self, seqs: np.ndarray, times_ns: np.ndarray) -> None:
        """Note samples seqs[i] published at times_ns[i], in order (a C clock's tick log)."""
        if len(seqs) == 0:
            return
        seqs = seqs.astype(np.int64)
        idx = seqs % self.RING
        self._sent[idx] = times_ns
        self._seq[idx] = seqs
        self.samples += len(seqs)
        if self.first_ns is None:
            self.first_ns = int(times_ns[0])
        self.last_ns = int(times_ns[-1])

    def answered(self, seqs: np.ndarray, arrivals_ns: np.ndarray) -> None:
        """Note commands echoing seqs[i] that arrived at arrivals_ns[i] (same clock)."""
        if len(seqs) == 0:
            return
        seqs = seqs.astype(np.int64)        # a uint64 beyond int64 wraps: it matches nothing
        idx = seqs % self.RING
        hit = self._seq[idx] == seqs
        if not hit.any():
            return
        seqs, times, idx = seqs[hit], arrivals_ns[hit], idx[hit]
        _, first = np.unique(seqs, return_index=True)    # the first answer only
        self._latencies.append(times[first] - self._sent[idx[first]])
        self._seq[idx[first]] = -1

    @property
    def latencies_ns(self) -> np.ndarray:
        """Every latency so far, ns."""
        return (np.concatenate(self._latencies) if self._latencies
                else np.zeros(0, dtype=np.int64))

    def summary(self, period: float, missed: int, overruns: int) -> dict:
        """Return rate, on-time fraction and latency percentiles (us)."""
        lat = np.sort(self.latencies_ns) * 1e-3
        wall = (self.last_ns - self.first_ns) * 1e-9 if self.first_ns is not None else 0.0

        def pct(q: float) -> float:
            return float(lat[min(len(lat) - 1, int(q * len(lat)))]) if len(lat) else float('nan')

        on_time = int(np.count_nonzero(lat < period * 1e6))
        return {
            'samples': self.samples, 'answered': int(len(lat)), 'missed_commands': missed,
            'overruns': overruns, 'wall_s': wall,
            'rate_hz': (self.samples - 1) / wall if wall > 0 else float('nan'),
            'on_time_fraction': on_time / self.samples if self.samples else float('nan'),
            'latency_us': {'p50': pct(0.5), 'p90': pct(0.9), 'p99': pct(0.99),
                           'p999': pct(0.999), 'max': pct(1.0)},
        }


class CommandInput:
    """hardware/command as the C thread of a delta_runtime.rt.Channel takes it.

    The clock asks for the newest command (:meth:`newest`, decoded only when one arrived
    since the last call) and, in lockstep, waits for one (:meth:`wait`). If the C thread
    stops while the node runs (an rcl error), that is logged as an error once and no
    command is returned from then on (`failed`): the board's watchdog then gives the
    stale safe state. A command whose bytes are not a HardwareCommand is never applied
    (logged once per run of them).
    """

    WAIT_SLICE_S = 0.05
    """Lockstep waits are cut into slices this long, so a stop request is seen."""

    def __init__(self, channel: Any, logger: Any, stopping: Callable[[], bool]) -> None:
        self.channel = channel
        self._logger = logger
        self._stopping = stopping
        self._count = 0
        self.failed = False
        self.malformed = 0
        self.take_errors = 0
        """rcl take errors of the listener (each lost one command; counted at close)."""
        self._ahead = 0
        self._in_malformed = False

    @property
    def received(self) -> int:
        """Commands the C thread had taken at the last look (all of them after close)."""
        return self._count

    def close(self) -> None:
        """Stop the C thread and free the channel (after the clock has stopped)."""
        try:
            self._count = self.channel.latest()[1]
            self.take_errors = self.channel.listen_errors
            self._ahead = self.channel.ahead
        except rt.RtError:
            pass
        self.channel.close()

    @property
    def ahead(self) -> int:
        """Commands dropped for echoing a sample not yet published (all after close).

        2**64 - 1 from a forger: such a command never stands in for the real answer.
        """
        try:
            self._ahead = self.channel.ahead
        except rt.RtError:                # closed: the count taken at close
            pass
        return self._ahead

    def limit(self, seq: int) -> None:
        """Sample `seq` goes out next: no command echoing a later one becomes the newest."""
        self.channel.set_seq_limit(seq)

    def newest(self) -> Optional[plant.Command]:
        """Return the newest command if one arrived since the last call, else None."""
        if self.failed:
            return None
        try:
            _, count = self.channel.latest()
        except rt.RtError as exc:             # the newest has the wrong size
            self._malformed(str(exc))
            return None
        return self._take(self.channel.view, count)

    def latched(self, view: np.ndarray, length: int, count: int) -> Optional[plant.Command]:
        """Decode the command a C clock latched at its tick (rt.Clock.wait_tick's values).

        As `newest`: None when no command arrived since the last call (the same count),
        when the latched bytes are not a HardwareCommand (logged once per run of them) or
        after a failure of the C thread taking commands.
        """
        if self.failed:
            return None
        if count != self._count and length != view.dtype.itemsize:
            self._count = count
            self._malformed(f'hardware/command: message of {length} bytes, expected '
                            f'{view.dtype.itemsize}')
            return None
        return self._take(view, count)

    def _take(self, view: np.ndarray, count: int) -> Optional[plant.Command]:
        """Decode `view` if `count` (the channel's message count) moved since the last take."""
        if count == self._count:
            self._check_alive()
            return None
        self._count = count
        command = interface.command_from_cdr(view)
        if command is None:
            self._malformed('hardware/command: not little-endian plain CDR')
            return None
        self._in_malformed = False
        return command

    def wait(self, want: int, timeout_s: float, stop: threading.Event) -> bool:
        """Wait until the newest command echoes sample `want`; False on timeout or stop.

        A command claiming a later sample (2**64 - 1 from a forger) does not end the wait.

        After a failure of the C thread every wait lasts its timeout (as for a silent
        controller), never returning at once.
        """
        deadline = time.monotonic() + timeout_s
        while not stop.is_set():
            left = deadline - time.monotonic()
            if left <= 0.0:
                return False
            if self.failed or not self.channel.thread_alive:
                self._check_alive()
                stop.wait(min(left, self.WAIT_SLICE_S))
                continue
            if self.channel.wait_seq(want, min(left, self.WAIT_SLICE_S)):
                return True
        return False

    def _check_alive(self) -> None:
        if self.failed or self.channel.thread_alive or self._stopping():
            return
        self.failed = True
        self._logger.error(
            f'hardware/command: the C thread taking commands stopped '
            f'({self.channel.error or "no error reported"}) after {self._count} commands; '
            'no command is applied from now on: the board goes to the stale safe state')

    def _malformed(self, why: str) -> None:
        if not self._in_malformed:
            self._in_malformed = True
            self.malformed += 1
            self._logger.error(f'{why}; not applied')


def apply_fifo(priority: int, what: str, logger: Any) -> None:
    """Put the calling thread under SCHED_FIFO at priority (> 0); warn if refused."""
    if priority <= 0:
        return
    rc = rt.set_thread_fifo(priority)
    if rc != 0:
        logger.warning(
            f'clock_priority {priority}: the kernel refused SCHED_FIFO for {what} '
            f'({os.strerror(rc)}: needs root, CAP_SYS_NICE or an RLIMIT_RTPRIO of at least '
            f'{priority}); it runs with normal scheduling')


class SimHardware(Node):
    """The simulated servo board, gripper and world as a ROS 2 node."""

    def __init__(self) -> None:
        super().__init__('sim_hardware', namespace='delta')
        p = declare(self, PARAMS)
        config = plant.SimConfig(
            sample_period=p['sample_period'], substeps=p['substeps'],
            stale_samples=p['stale_samples'], lost_samples=p['lost_samples'],
            start_position=tuple(p['start_position']))
        surface_z = float(p['surface_z'])
        if 0.0 < surface_z < SURFACE_Z_MIN:
            raise ValueError(f"surface_z {surface_z} m: must be 0 (the world's own) or in "
                             f'[{SURFACE_Z_MIN}, 0.8] m')
        surface = surface_z if surface_z > 0.0 else None
        # The chess world's board; also the sizes of a chess piece PLACEd without them.
        self.board_geometry = chess_set.board_geometry(
            surface, p['board_center'], p['board_yaw'])
        self.world = world_mod.make_world(
            p['world'], surface, p['block_position'], chess_fen=p['chess_fen'],
            piece_offset=p['piece_offset'], piece_offset_seed=p['piece_offset_seed'],
            board_center=p['board_center'], board_yaw=p['board_yaw'])
        self.board = plant.SimulatedServoBoard(DeltaParams(), config, world=self.world,
                                               backend=p['backend'])
        self._world_every = max(1, round(1.0 / (p['world_rate'] * config.sample_period)))
        self.mode = p['mode']
        self.max_samples = int(p['max_samples'])
        self.lockstep_timeout = float(p['lockstep_timeout'])
        self.clock_priority = int(p['clock_priority'])
        self.max_lag = float(p['max_lag'])
        self.clock_kind = str(p['clock'])
        self._c_clock: Optional[rt.Clock] = None
        # Compile the fast path (numba, cached on disk) before the clock starts.
        plant.SimulatedServoBoard(DeltaParams(), config, backend=p['backend']).step()
        if p['arm_on_start']:
            self.board.arm()
        self._lock = threading.Lock()
        self._pending = self.board.measure()
        self._last_fault = ''
        self.overruns = 0
        self.slips = 0
        self._publish_errors = 0
        self._clock_counts: dict[str, int] = {}
        self.finished = threading.Event()
        self.clock_error: Optional[BaseException] = None
        state_pub, command_sub = interface.create_hardware_endpoints(self, self._on_set_mode)
        self._state_pub = state_pub
        self._state_out = rt.RawPublisher(state_pub)
        self._state_rec = rt.record(rt.STATE_DTYPE)
        self._state_buf = self._state_rec.view(np.uint8)
        self.commands = CommandInput(
            rt.Channel(self, command_sub, rt.COMMAND_DTYPE), self.get_logger(),
            lambda: self.finished.is_set() or not self.context.ok())
        self._world_pub = None
        if self.world is not None:
            self._world_pub = self.create_publisher(WorldState, topics.WORLD_STATE,
                                                    topics.STATUS_QOS)
            self._world_out = rt.RawPublisher(self._world_pub)
            self.create_service(SetObject, topics.WORLD_SET_OBJECT, self._on_set_object)
            self.create_service(SetHumanFinger, topics.WORLD_SET_HUMAN_FINGER,
                                self._on_set_human_finger)
        self._channel_closed = False
        self._thread: Optional[threading.Thread] = None
        self.stats_file = str(p['stats_file'])
        self.timing = LoopTiming()
        self.get_logger().info(
            f'{self.mode} at {1.0 / config.sample_period:.1f} Hz, {config.substeps} RK4 '
            f'substeps, backend {p["backend"]}, start {list(config.start_position)} m; '
            f'{"armed" if p["arm_on_start"] else "disarmed (call hardware/set_mode)"}'
            + (f'; SCHED_FIFO {self.clock_priority}' if self.clock_priority else ''))

    # --- the clock ----------------------------------------------------------------------
    def start(self) -> None:
        """Start taking commands (rcl's on-new-message callback) and the mode's clock thread."""
        channel = self.commands.channel
        channel.listen()
        if self.clock_kind == 'c':
            self._c_clock = rt.Clock(self._state_pub, channel, rt.STATE_DTYPE,
                                     self.board.config.sample_period,
                                     lockstep=self.mode == 'lockstep', max_lag_s=self.max_lag,
                                     wait_s=self.lockstep_timeout)
            interface.pack_state(self._state_buf, self._pending)
            self._c_clock.submit(self._state_rec)
            self._c_clock.start(self.clock_priority)
            if self.clock_priority > 0:
                time.sleep(0.02)        # the C thread sets its own scheduling first thing
                self._check_priority('the C clock thread', self._c_clock.counts()['priority'])
            loop = self._c_loop
        else:
            loop = self._realtime_loop if self.mode == 'realtime' else self._lockstep_loop
        self._thread = threading.Thread(target=self._run_clock, args=(loop,),
                                        name='sim_clock', daemon=True)
        self._thread.start()

    def _check_priority(self, what: str, got: int) -> None:
        """Warn if a C thread did not get clock_priority (got: it, -errno, or 0: no reason)."""
        if got != self.clock_priority:
            why = os.strerror(-got) if got < 0 else 'no reason given'
            self.get_logger().warning(
                f'clock_priority {self.clock_priority}: the kernel refused SCHED_FIFO for '
                f'{what} ({why}); it runs with normal scheduling')

    def stop(self, timeout: float = 1.0) -> None:
        """Stop the clock, read the last arrivals, then stop and free the C channel."""
        self.finished.set()
        if self._thread is not None:
            self._thread.join(timeout)
            if self._thread.is_alive():
                # Never free a channel (nor, after it, the node) under a running clock.
                self.get_logger().error('the clock thread did not stop; channel left open')
                return
        if not self._channel_closed:
            if self._c_clock is not None:
                self._c_clock.stop()
                self._clock_counts = self._c_clock.counts()
            self._drain()
            if self._c_clock is not None:
                self._c_clock.close()       # before the channel it latches commands from
            self.commands.close()
            self._channel_closed = True

    def destroy_node(self) -> None:
        """Stop the clock and close the C channel first (it reads the subscription)."""
        self.stop()
        if self._thread is not None and self._thread.is_alive():
            return              # the channel is still open: leave the node to the exit
        super().destroy_node()

    def _run_clock(self, loop: Callable[[], None]) -> None:
        apply_fifo(self.clock_priority, 'the clock thread', self.get_logger())
        try:
            loop()
        except Exception as exc:  # noqa: BLE001 - reported, and the node stops
            if self.context.ok() and not self.finished.is_set():
                self.clock_error = exc
                self.get_logger().fatal(f'the clock stopped: {exc!r}')
        finally:
            self.finished.set()

    def _tick(self, submit: bool) -> None:
        """Take the newest command (if submit), publish the pending sample, step.

        The command is read first, at the tick as the board's interrupt reads it: so it
        is never the answer to the sample this tick publishes (which a preempted clock
        thread could otherwise see arrive between publishing and reading).
        """
        commands = self.commands
        with self._lock:
            if submit:
                command = commands.newest()
                if command is not None:
                    self.board.submit(command)
            sample = self._pending
            commands.limit(sample.seq)
            interface.pack_state(self._state_buf, sample)
            self.timing.published(sample.seq, time.monotonic_ns())
            self._state_out.publish(self._state_rec)
            self._pending = self.board.step()
            self._publish_world(sample)
        if sample.seq % DRAIN_EVERY == 0:
            self._drain()
        self._log_fault()
        if self.max_samples and sample.seq + 1 >= self.max_samples:
            self.finished.set()

    def _publish_world(self, sample: plant.Sample) -> None:
        """Publish world/state after the step following `sample`, every world_rate."""
        if self._world_pub is not None and sample.seq % self._world_every == 0:
            data = world_state_cdr(self.world.state(), sample.t)
            self._world_out.publish(np.frombuffer(data, np.uint8))

    def _log_fault(self) -> None:
        """Log the board's fault once when it latches one."""
        if self.board.mode == plant.Mode.FAULT and self.board.fault_message != self._last_fault:
            self._last_fault = self.board.fault_message
            self.get_logger().error(self._last_fault)

    def _overrun(self, seq: int, late_ns: int) -> None:
        """Count a tick more than a period late; log at 1, 10, 100 and every 1000th."""
        self.overruns += 1
        if self.overruns in (1, 10, 100) or self.overruns % 1000 == 0:
            self.get_logger().warning(
                f'overrun: tick {seq} late by {late_ns * 1e-6:.2f} ms '
                f'({self.overruns} overruns so far)')

    def _drain(self) -> None:
        if self._c_clock is not None:
            self.timing.published_many(*self._c_clock.drain())
        seqs, arrivals = self.commands.channel.drain()
        self.timing.answered(seqs, arrivals)

    def _running(self) -> bool:
        return not self.finished.is_set() and self.context.ok()

    def _realtime_loop(self) -> None:
        """Tick on absolute deadlines k * period, as the servo board's interrupt does.

        A tick that starts more than one period late is an overrun (counted, logged at
        1, 10, 100 and every 1000th). Within max_lag the next ticks run without sleeping
        until the clock is back on its deadlines; beyond it the deadlines move (a slip,
        counted), so the mean rate falls below 1/period by the time lost.
        """
        period = round(self.board.config.sample_period * 1e9)
        max_lag = round(self.max_lag * 1e9)
        deadline = time.monotonic_ns()
        while self._running():
            now = time.monotonic_ns()
            late = now - deadline
            if late > period:
                self._overrun(self._pending.seq, late)
                if late > max_lag:
                    self.slips += 1
                    deadline = now
            if not self._guarded_tick(True):
                return
            deadline += period
            remaining = deadline - time.monotonic_ns()
            if remaining > 0:
                time.sleep(remaining * 1e-9)

    def _lockstep_loop(self) -> None:
        """Publish sample k and integrate [t_k, t_k+1]; wait for the command echoing k.

        The wait ends after lockstep_timeout without it (the board counts the miss at its
        next decision); the newest command is handed to the board before the next tick.
        """
        commands = self.commands
        while self._running():
            k = self._pending.seq
            if not self._guarded_tick(False):
                return
            commands.wait(k, self.lockstep_timeout, self.finished)
            command = commands.newest()
            if command is not None:
                with self._lock:
                    self.board.submit(command)

    def _c_loop(self) -> None:
        """Step the plant between the C clock's ticks (clock:=c; both modes).

        At each tick the C thread has latched the newest command and published the sample
        handed over before; this thread then submits that command to the board, steps the
        interval and hands the next sample over, so the tick after it can go out on time
        (realtime) or as soon as its command has come (lockstep). The board's semantics
        are the Python clock's: the interval after sample k runs with the command newest
        at tick k (lockstep: the answer to k-1).
        """
        clock = self._c_clock
        assert clock is not None
        commands = self.commands
        view = clock.command
        period_ns = round(self.board.config.sample_period * 1e9)
        finished = self.finished
        while not finished.is_set():
            if clock.seen % DRAIN_EVERY == 0 and not self._running():   # context shut down
                return
            tick = clock.wait_tick(CommandInput.WAIT_SLICE_S)
            if tick is None:
                if not self._running():
                    return
                counts = clock.counts()
                if not counts['running']:
                    raise RuntimeError('the C clock thread stopped')
                continue
            seq, _, late_ns, length, count = tick
            if late_ns > period_ns:
                self._overrun(seq, late_ns)
            last = bool(self.max_samples) and seq + 1 >= self.max_samples
            with self._lock:
                command = commands.latched(view, length, count)
                if command is not None:
                    self.board.submit(command)
                sample = self._pending          # the one the tick published
                self._pending = self.board.step()
                if not last:
                    interface.pack_state(self._state_buf, self._pending)
                    clock.submit(self._state_rec)
                self._publish_world(sample)
            if seq % DRAIN_EVERY == 0:
                self._drain()
                errors = clock.counts()['publish_errors']
                if errors and errors != self._publish_errors:
                    self._publish_errors = errors
                    self.get_logger().error(f'hardware/state: {errors} publish errors, last: '
                                            f'{clock.error}')
            self._log_fault()
            if last:
                self.finished.set()

    def _guarded_tick(self, submit: bool) -> bool:
        """Tick; False when a tick raced shutdown (nothing more is published)."""
        try:
            self._tick(submit)
        except Exception:  # noqa: BLE001 - a tick racing shutdown publishes no more
            if self._running():
                raise
            return False
        return True

    # --- endpoints ----------------------------------------------------------------------
    def _on_set_object(self, request: SetObject.Request,
                       response: SetObject.Response) -> SetObject.Response:
        obj = request.object
        try:
            with self._lock:
                if request.operation == SetObject.Request.PLACE:
                    self._place(obj)
                elif request.operation == SetObject.Request.MOVE:
                    self.world.move_object(obj.name, (obj.position.x, obj.position.y))
                elif request.operation == SetObject.Request.REMOVE:
                    self.world.remove_object(obj.name)
                else:
                    raise ValueError(f'unknown operation {request.operation}')
            response.success, response.message = True, f'{obj.name}: done'
        except (ValueError, KeyError) as exc:
            response.success, response.message = False, f'{obj.name}: {exc}'
        return response

    def _on_set_human_finger(self, request: SetHumanFinger.Request,
                             response: SetHumanFinger.Response) -> SetHumanFinger.Response:
        try:
            with self._lock:
                if request.operation == SetHumanFinger.Request.PLACE:
                    square = str(request.square).strip()
                    if square:
                        try:
                            xy = self.board_geometry.square_xy(square)
                        except (ValueError, KeyError, IndexError):
                            raise ValueError(f'unknown square {square!r} (a1 to h8)') from None
                    else:
                        xy = (request.x, request.y)
                    height = float(request.height)
                    self.world.place_human_finger(xy, str(request.axis) or 'y', height == 0.0,
                                                  height)
                    where = square or f'({xy[0]:.4f}, {xy[1]:.4f}) m'
                    text = (f'finger placed at {where}, '
                            + ('lying on the board' if height == 0.0
                               else f'held {height * 1e3:.1f} mm above the board'))
                elif request.operation == SetHumanFinger.Request.REMOVE:
                    had = self.world.remove_human_finger()
                    text = 'finger removed' if had else 'there was no finger'
                elif request.operation == SetHumanFinger.Request.QUERY:
                    text = 'finger state'
                else:
                    raise ValueError(f'unknown operation {request.operation}')
            response.success, response.message = True, text
        except (ValueError, KeyError) as exc:
            response.success, response.message = False, str(exc)
        with self._lock:
            state = self.world.human_finger_state()
        if state is not None:                 # after a refusal too: the finger it kept
            response.present = True
            response.position = [float(v) for v in state.position]
            response.clamped = state.clamped
            response.force, response.peak_force = state.force, state.peak_force
        return response

    def _place(self, obj: WorldObject) -> None:
        """Add the object of a PLACE request (a chess piece without size: the board's)."""
        if obj.color not in COLOR_OF_MSG:
            raise ValueError(f'color must be one of {sorted(COLOR_OF_MSG)} (COLOR_*), got '
                             f'{obj.color}')
        size = (obj.size.x, obj.size.y, obj.size.z)
        if obj.piece_type and size == (0.0, 0.0, 0.0) and obj.mass == 0.0:
            spec = chess_set.piece_spec_of(self.board_geometry, obj.piece_type)
        elif obj.kind == WorldObject.KIND_BOX:
            spec = world_mod.ObjectSpec.box(*size, obj.mass)
        else:
            spec = world_mod.ObjectSpec.cylinder(obj.size.x, obj.size.z, obj.mass)
        self.world.add_object(obj.name, spec, (obj.position.x, obj.position.y),
                              obj.piece_type, COLOR_OF_MSG[obj.color])

    def write_stats(self) -> None:
        """Write the timing summary to stats_file (if set)."""
        if not self.stats_file:
            return
        summary = self.timing.summary(self.board.config.sample_period,
                                      self.board.missed_commands, self.overruns)
        summary['mode'] = self.mode
        summary['clock'] = self.clock_kind
        summary['slips'] = self._clock_counts.get('slips', self.slips)
        if self._clock_counts:
            summary['lockstep_timeouts'] = self._clock_counts['lockstep_timeouts']
            summary['publish_errors'] = self._clock_counts['publish_errors']
            summary['clock_thread_priority'] = self._clock_counts['priority']
            summary['ticks_waiting_for_the_step'] = self._clock_counts['waited_for_owner']
            summary['ticks_woken_late'] = self._clock_counts['woke_late']
        summary['clock_priority'] = self.clock_priority
        summary['command_take_errors'] = self.commands.take_errors
        summary['commands_received'] = self.commands.received
        summary['commands_ignored'] = self.board.safety.ignored + self.commands.ahead
        summary['command_streams_lost'] = self.board.safety.lost_streams
        summary['brake_engagements'] = self.board.brake_engagements
        summary['command_path_failed'] = self.commands.failed
        with open(self.stats_file, 'w') as fh:
            json.dump(summary, fh, indent=2)

    def _on_set_mode(self, command: int) -> tuple[bool, str]:
        with self._lock:
            return interface.apply_mode(self.board, command)


_PAD = (b'', b'\0', b'\0\0', b'\0\0\0', b'\0\0\0\0', b'\0' * 5, b'\0' * 6, b'\0' * 7)
_HEAD = struct.Struct('<IiIdI')        # CDR header, stamp, surface_z, object count
_POSE = struct.Struct('<7dB')          # position, size, mass, held
_AXIS = struct.Struct('<3d')


def world_state_cdr(state: 'world_mod.WorldState', t: float) -> bytes:
    """Return the CDR bytes of delta_msgs/WorldState for a snapshot stamped t (s).

    Written field by field in the order of WorldState.msg and WorldObject.msg (plain
    little-endian CDR: each primitive aligned to its size from the end of the 4-byte
    header, strings as uint32 length with the NUL, then the bytes and NUL): a tenth of the
    time of building the Python message (15 us an object) and serialising it through
    rclpy, so the chess world's 36 pieces fit into a tick of the clock thread. Tested
    against rclpy's serialisation.
    """
    sec, nanosec = divmod(round(t * 1e9), 1_000_000_000)
    parts = [_HEAD.pack(rt.CDR_LE, sec, nanosec, float(state.surface_z), len(state.objects))]
    n = 20                              # payload bytes so far (after the header)
    for o in state.objects:
        pad = -n % 4
        name = o.name.encode()
        ptype = o.piece_type.encode()
        kind = WorldObject.KIND_BOX if o.kind == world_mod.BOX else WorldObject.KIND_CYLINDER
        size = o.size if o.kind == world_mod.BOX else (o.size[0], o.size[0], o.size[1])
        n += pad + 4 + len(name) + 2   # name (with its NUL), kind
        pad8 = -n % 8
        parts += [_PAD[pad], struct.pack('<I', len(name) + 1), name, b'\0', bytes((kind,)),
                  _PAD[pad8], _POSE.pack(*o.position, *size, o.mass, o.held)]
        n += pad8 + 57
        pad = -n % 4
        n += pad + 4 + len(ptype) + 3  # piece_type (with its NUL), color, lying
        pad8 = -n % 8
        parts += [_PAD[pad], struct.pack('<I', len(ptype) + 1), ptype, b'\0',
                  bytes((MSG_OF_COLOR[o.color], o.lying)), _PAD[pad8], _AXIS.pack(*o.axis)]
        n += pad8 + 24
    return b''.join(parts)


def main(args: Optional[list[str]] = None) -> None:
    """Run sim_hardware until SIGINT/SIGTERM (or max_samples); exit 1 if the clock failed."""
    sys.exit(run_node(SimHardware, args, start=_start, spin=_spin, stop=_stop,
                      errors={ValueError: 2, world_mod.WorldError: 2}))


def _start(node: SimHardware) -> None:
    # Hand the GIL between the clock and executor threads every 0.2 ms, not every 5 ms
    # (Python's default), so a tick never waits long for a service call.
    sys.setswitchinterval(2e-4)
    node.start()


def _spin(node: SimHardware, executor: Executor, signals: StopSignals) -> None:
    while rclpy.ok() and not node.finished.is_set() and not signals.is_set():
        executor.spin_once(timeout_sec=0.1)


def _stop(node: SimHardware, signals: StopSignals) -> int:
    node.stop()          # the C channel is closed before the node is destroyed
    node.write_stats()
    # After a signal the context is gone (no /rosout): print, do not log.
    print(f'sim_hardware: stopped at seq {node.board.seq}, t = {node.board.t:.3f} s, missed '
          f'commands {node.board.missed_commands}, commands ignored (echoing no recent '
          f'sample) {node.board.safety.ignored + node.commands.ahead}, command streams lost '
          f'{node.board.safety.lost_streams}, brake engagements {node.board.brake_engagements}, '
          f'overruns {node.overruns}', file=sys.stderr, flush=True)
    return 1 if node.clock_error is not None else 0


if __name__ == '__main__':
    main(sys.argv)
