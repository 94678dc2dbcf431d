"""servo_board_emulator: a servo-board server on UDP that drives the simulated robot.

A stand-alone process (no ROS) that speaks the protocol of PROTOCOL.md exactly as the
server on the control PC does, so that hardware_bridge can be tested end to end without
hardware. Behind the protocol it runs the same :class:`delta_hw.plant.SimulatedServoBoard`
as sim_hardware (with the same ``--world``: none, table, jenga or chess; default table, as
sim_hardware). The protocol's :class:`DriveSupervisor` is built over the board's own
:class:`delta_hw.safety.ServoSafety`, so there is one safety decision, the simulator's:
the supervisor turns the request bits of the commands into the board's mode changes (a
rising edge of ARM arms, ARM cleared disarms, ESTOP latches the e-stop, RESET clears it)
and the board integrates each interval with the very decision the supervisor reported in
the state (armed: the clamped torques; stale, non-finite or safe-request command, e-stop,
fault: the safe state, the board's category 1 stop (a servo lock) while the cause lasts;
disarmed or e-stopped and at rest: the holding brakes; a command stream lost for
``--lost-samples`` disarms).

Interrupt k (PROTOCOL.md, "Timing"): take the newest accepted command, decide the drive
outputs (normally from the command echoing k - 1), send STATE k (the measurement at t_k
and the torque written for [t_k, t_k+1]), then integrate that interval. Two clocks:

* ``realtime``: an interrupt every sample period of the wall clock (absolute deadlines,
  commands are received while waiting; a late interrupt counts an overrun);
* ``lockstep``: STATE k+1 is sent as soon as the command echoing k arrives, or after
  ``--lockstep-timeout`` s, which the supervisor then counts as a missed command.

The interrupt clock starts at the first valid HELLO (so every session of a test starts
from the same robot state) and the time stamps are simulated time, k * sample_period,
the same as sim_hardware's. SIGINT or SIGTERM stops it within one wait (<= 0.1 s).

The link is authenticated (PROTOCOL.md, "Authentication"): ``--key-file`` (created with a
new random key, mode 0600, when it does not exist; refused when its group or others may
read it), ``--allow`` (the client hosts), ``--peer-timeout`` (no takeover of a live
session) and ``--receive-budget`` (datagrams read at most per receive).
"""

from __future__ import annotations

import argparse
import dataclasses
import select
import sys
import time
from typing import Any, Callable, Optional, Sequence

from delta_control.model import DeltaParams
from delta_hw import plant
from delta_hw import world as world_mod
from delta_hw.link_security import (
    AllowList,
    DEFAULT_ALLOW,
    load_or_create_key,
    resolve_key_path,
)
from delta_hw.protocol import (
    CommandPacket,
    DEFAULT_FINGER_SPEED_LIMIT,
    DEFAULT_HOST,
    DEFAULT_MAX_COMMAND_AGE,
    DEFAULT_PEER_TIMEOUT,
    DEFAULT_PORT,
    DEFAULT_RECEIVE_BUDGET,
    DriveSupervisor,
    HelloPacket,
    ServerEndpoint,
    ServerInfo,
    StateFlag,
    StatePacket,
    TactileCalibration,
)
from delta_runtime.shutdown import StopFlag, StopSignals

FAULT_SIMULATION_STOPPED = 1
"""`fault_code` while the simulated robot is stopped in a latched fault (see the log)."""

MAX_WAIT_S = 0.1
"""Longest blocking wait, so a stop request is seen within this time."""

_SIMULATED = int(StateFlag.SIMULATED)  # a plain int: an IntFlag operation costs ~1 µs
_BRAKES = int(StateFlag.BRAKES_ENGAGED)


@dataclasses.dataclass(frozen=True)
class EmulatorConfig:
    """How the emulator's interrupts are clocked and what it tells clients."""

    mode: str = 'realtime'
    """'realtime' (wall-clock interrupts) or 'lockstep' (interrupt on the answer)."""
    lockstep_timeout: float = 0.05
    """Lockstep: wall time to wait for the command echoing k before sending k + 1, s."""
    max_samples: int = 0
    """Stop after this many interrupts (0: run until stopped)."""
    name: str = 'servo_board_emu'
    """Server name in the hello-ack (up to 16 ASCII characters)."""
    stats_period: float = 0.0
    """Print a counter line every this many wall seconds (0: only at the end)."""

    def __post_init__(self) -> None:
        if self.mode not in ('realtime', 'lockstep'):
            raise ValueError(f"mode must be 'realtime' or 'lockstep', got {self.mode!r}")
        if not 1e-4 <= self.lockstep_timeout <= 60.0:
            raise ValueError(f'lockstep_timeout must be in [1e-4, 60] s, got '
                             f'{self.lockstep_timeout}')
        if self.max_samples < 0 or self.stats_period < 0.0:
            raise ValueError('max_samples and stats_period must be >= 0')


def sim_config(max_command_age: int = DEFAULT_MAX_COMMAND_AGE,
               finger_speed_limit: float = DEFAULT_FINGER_SPEED_LIMIT,
               **changes: Any) -> plant.SimConfig:
    """Return the SimConfig of an emulated board: the protocol's limits, else sim_hardware's.

    The watchdog limit N and the finger speed limit are the board's (``stale_samples``,
    ``finger_speed_limit``): the emulator decides with the board's own safety.
    """
    return plant.SimConfig(stale_samples=max_command_age,
                           finger_speed_limit=finger_speed_limit, **changes)


def server_info(board: plant.SimulatedServoBoard, config: EmulatorConfig) -> ServerInfo:
    """Return the hello-ack facts of an emulator running `board` (its safety's limits)."""
    safety = board.safety
    return ServerInfo(sample_period_ns=round(board.config.sample_period * 1e9),
                      tau_peak=safety.tau_peak, finger_speed_limit=safety.finger_speed_limit,
                      max_command_age=safety.max_age, name=config.name)


class ServoBoardEmulator:
    """The server loop: protocol endpoint + DriveSupervisor over the board's safety."""

    def __init__(self, endpoint: ServerEndpoint, board: plant.SimulatedServoBoard,
                 config: EmulatorConfig = EmulatorConfig(),
                 log: Callable[[str], None] = print) -> None:
        """Serve `board` on `endpoint` (built with `server_info(board, config)`)."""
        self.endpoint = endpoint
        self.board = board
        self.config = config
        self.log = log
        self.supervisor = DriveSupervisor.over(board.safety)
        self.calibration = (TactileCalibration(), TactileCalibration())
        self.interrupts = 0
        self.overruns = 0
        self.lockstep_timeouts = 0
        self.sessions = 0
        self._pending = board.measure()
        self._peer_hello: tuple[tuple[str, int], int] | None = None
        self._new_peer = False
        self._fault_logged = False
        self._next_stats = 0.0
        # Before the first interrupt: disarmed (the safe state, no reason bits).
        endpoint.status_flags = int(StateFlag.SAFE_STATE | StateFlag.SIMULATED
                                    | StateFlag.BRAKES_ENGAGED)
        endpoint.on_hello(self._on_hello)

    # --- protocol events ----------------------------------------------------------------
    def _on_hello(self, hello: HelloPacket, addr: tuple[str, int]) -> None:
        # A client repeats the same hello (same nonce) until it is answered: a repeat from
        # the current peer is a retry of the same handshake, not a new session.
        key = (addr, hello.seq)
        if key == self._peer_hello:
            return
        self._peer_hello = key
        self.sessions += 1
        self.supervisor.new_session()
        self._new_peer = True
        self.log(f'servo_board_emulator: session {self.sessions} with '
                 f'{hello.client_name or "?"} at {addr[0]}:{addr[1]}')

    def _submit(self, command: Optional[CommandPacket]) -> None:
        if command is not None:
            self.supervisor.submit(command)

    # --- one interrupt ------------------------------------------------------------------
    def interrupt(self) -> StatePacket:
        """Decide the drive outputs for sample k, send STATE k, integrate [t_k, t_k+1]."""
        sample = self._pending
        board = self.board
        k = sample.seq
        decision = self.supervisor.step(k)  # the board's own safety decides
        fault = board.mode is plant.Mode.FAULT
        flags = decision.flags | _SIMULATED
        if board.braked:                    # the brakes as measured at t_k
            flags |= _BRAKES
        self.endpoint.status_flags = flags
        y, yd, tf = sample.y, sample.y_dot, sample.tactile_force
        cal = self.calibration
        state = StatePacket(
            k, self.endpoint.session, flags, round(sample.t * 1e9),
            (float(y[0]), float(y[1]), float(y[2])), (float(yd[0]), float(yd[1]), float(yd[2])),
            decision.torques, float(sample.finger_position), float(sample.finger_velocity),
            (cal[0].to_counts(float(tf[0])), cal[1].to_counts(float(tf[1]))),
            FAULT_SIMULATION_STOPPED if fault else 0, decision.commands_missed,
            decision.applied_seq)
        self.endpoint.send_state(state)
        self._pending = board.step(decision.safety)
        if board.mode is plant.Mode.FAULT and not self._fault_logged:
            self._fault_logged = True
            print(f'servo_board_emulator: {board.fault_message}', file=sys.stderr, flush=True)
        self.interrupts += 1
        return state

    # --- loops --------------------------------------------------------------------------
    def wait_for_peer(self, stop: StopFlag) -> bool:
        """Answer hellos until a client is the peer; False if stopped first."""
        while not stop.is_set():
            if self.endpoint.peer is not None:
                return True
            self.endpoint.receive_command(MAX_WAIT_S)
        return False

    def run(self, stop: StopFlag) -> None:
        """Serve until `stop` is set (or max_samples): the first hello starts the clock."""
        if not self.wait_for_peer(stop):
            return
        self._next_stats = time.monotonic() + self.config.stats_period
        if self.config.mode == 'lockstep':
            self._run_lockstep(stop)
        else:
            self._run_realtime(stop)

    def _done(self, stop: StopFlag) -> bool:
        if self.config.stats_period and time.monotonic() >= self._next_stats:
            self._next_stats += self.config.stats_period
            self.log(self.summary())
        return stop.is_set() or bool(self.config.max_samples
                                     and self.interrupts >= self.config.max_samples)

    def _run_realtime(self, stop: StopFlag) -> None:
        period = self.board.config.sample_period
        endpoint = self.endpoint
        fd = endpoint.fileno()
        deadline = time.monotonic()
        while not self._done(stop):
            self._submit(endpoint.receive_latest_command())
            self.interrupt()
            deadline += period
            now = time.monotonic()
            if now > deadline + period:
                self.overruns += 1
                deadline = now
                continue
            # Receive the answers until the next interrupt; select() waits with µs
            # resolution (a socket timeout rounds up to whole milliseconds).
            while (remaining := deadline - time.monotonic()) > 0.0:
                readable, _, _ = select.select([fd], [], [], min(remaining, MAX_WAIT_S))
                if readable:
                    self._submit(endpoint.receive_latest_command())

    def _answered(self, k: int) -> bool:
        newest = self.supervisor.newest
        return newest is not None and newest.seq >= k

    def _run_lockstep(self, stop: StopFlag) -> None:
        endpoint = self.endpoint
        timeout = self.config.lockstep_timeout
        while not self._done(stop):
            self._new_peer = False
            k = self.interrupt().seq
            deadline = time.monotonic() + timeout
            while not stop.is_set() and not self._answered(k) and not self._new_peer:
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    self.lockstep_timeouts += 1
                    break
                self._submit(endpoint.receive_command(min(remaining, MAX_WAIT_S)))

    def summary(self) -> str:
        """One line of counters."""
        s = self.endpoint.stats
        malformed = ', '.join(f'{k} {v}' for k, v in sorted(s.malformed.items())) or 'none'
        return (f'servo_board_emulator: {self.interrupts} interrupts (seq {self._pending.seq}), '
                f'commands missed {self.supervisor.commands_missed}, command streams lost '
                f'{self.board.safety.lost_streams}, brake engagements '
                f'{self.board.brake_engagements}, overruns {self.overruns}, '
                f'lockstep timeouts {self.lockstep_timeouts}; commands received {s.received}, '
                f'accepted {s.accepted}, duplicate {s.duplicate}, out of order '
                f'{s.out_of_order}, wrong session {s.wrong_session}, not recent '
                f'{s.not_recent}, foreign {s.foreign}, not allowed {s.not_allowed}, refused '
                f'hellos {s.refused_hellos}, replayed hellos {s.replayed_hellos}, superseded '
                f'{s.superseded}, budget exhausted {s.budget_exhausted}, overflow '
                f'{s.overflow}, malformed {malformed}')


def build_parser() -> argparse.ArgumentParser:
    """Command-line options (defaults: sim_hardware's robot, the protocol's address)."""
    sim = plant.SimConfig()
    emu = EmulatorConfig()
    ap = argparse.ArgumentParser(
        prog='servo_board_emulator',
        description='Servo-board server emulator: the UDP protocol of delta_hw/PROTOCOL.md '
                    'in front of the simulated robot (no ROS needed).')
    ap.add_argument('--host', default=DEFAULT_HOST, help='address to bind (default %(default)s)')
    ap.add_argument('--port', type=int, default=DEFAULT_PORT,
                    help='UDP port to bind, 0 picks a free one (default %(default)s)')
    ap.add_argument('--mode', choices=('realtime', 'lockstep'), default=emu.mode,
                    help='interrupt clock (default %(default)s)')
    ap.add_argument('--sample-period', type=float, default=sim.sample_period,
                    help='interrupt period in s (default %(default)s, as sim_hardware)')
    ap.add_argument('--lockstep-timeout', type=float, default=emu.lockstep_timeout,
                    help='lockstep: s to wait for the answer before the next interrupt')
    ap.add_argument('--substeps', type=int, default=sim.substeps, help='RK4 steps per sample')
    ap.add_argument('--lost-samples', type=int, default=sim.lost_samples,
                    help='armed and stale for this many samples in a row: the '
                         'command stream is lost, the drives stop, disarm and brake (default '
                         '%(default)s, 100 ms)')
    ap.add_argument('--start-position', type=float, nargs=3, default=list(sim.start_position),
                    metavar=('X', 'Y', 'Z'), help='gripper position at start, m, delta_base')
    ap.add_argument('--world', choices=world_mod.WORLD_KINDS, default='table',
                    help='simulated world: none (free robot), table (a surface), jenga (a '
                         'surface and a Jenga block), chess (the chess set in its start '
                         'position, as sim_hardware with its defaults); default %(default)s, '
                         'as sim_hardware')
    ap.add_argument('--surface-z', type=float, default=None,
                    help="height of the surface in delta_base (z down), m (default: the "
                         "world's own, as sim_hardware)")
    ap.add_argument('--block-position', type=float, nargs=2, default=[0.0, 0.0],
                    metavar=('X', 'Y'), help='jenga world: block centre on the surface, m')
    ap.add_argument('--backend', choices=('fast', 'reference'), default='fast',
                    help='dynamics implementation (default %(default)s)')
    ap.add_argument('--max-command-age', type=int, default=DEFAULT_MAX_COMMAND_AGE,
                    help="watchdog limit N in samples, the board's stale_samples (default "
                         "%(default)s, the protocol's)")
    ap.add_argument('--finger-speed-limit', type=float, default=DEFAULT_FINGER_SPEED_LIMIT,
                    help='finger velocity limit, m/s (default %(default)s)')
    ap.add_argument('--key-file', default='',
                    help='shared key of the link (hex, mode 0600); created with a new random '
                         'key if it does not exist (default: $ROS_HOME/delta_hw/'
                         "servo_board.key, ROS_HOME defaulting to ~/.ros: the bridge's "
                         'default too)')
    ap.add_argument('--allow', nargs='+', default=list(DEFAULT_ALLOW), metavar='NET',
                    help='client addresses or networks allowed to connect (default '
                         '%(default)s: this host only)')
    ap.add_argument('--peer-timeout', type=float, default=DEFAULT_PEER_TIMEOUT,
                    help='the peer is live while its last authenticated packet is younger '
                         'than this, s; meanwhile a hello from another address is refused '
                         '(default %(default)s)')
    ap.add_argument('--receive-budget', type=int, default=DEFAULT_RECEIVE_BUDGET,
                    help='datagrams read at most per receive, so a flood costs an '
                         'interrupt a bounded time (default %(default)s)')
    ap.add_argument('--session', type=lambda s: int(s, 0), default=None,
                    help='session id (default: random non-zero uint32)')
    ap.add_argument('--max-samples', type=int, default=0,
                    help='stop after this many interrupts (0: until SIGINT/SIGTERM)')
    ap.add_argument('--stats-period', type=float, default=0.0,
                    help='print the counters every this many s (0: only at the end)')
    return ap


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the emulator until SIGINT/SIGTERM; return the exit code."""
    args = build_parser().parse_args(argv)
    # A signal during the start-up (the numba kernel loading) abandons it; once serving,
    # the first one ends the loop and every later one is absorbed.
    stop = StopSignals().install(starting=True)
    try:
        return _serve(args, stop)
    except KeyboardInterrupt:
        return 0
    finally:
        stop.running()
        stop.bound('servo_board_emulator')
        stop.ignore()


def _serve(args: argparse.Namespace, stop: StopSignals) -> int:
    try:
        config = EmulatorConfig(mode=args.mode, lockstep_timeout=args.lockstep_timeout,
                                max_samples=args.max_samples,
                                stats_period=args.stats_period)
        sim = sim_config(args.max_command_age, args.finger_speed_limit,
                         sample_period=args.sample_period, substeps=args.substeps,
                         lost_samples=args.lost_samples,
                         start_position=tuple(args.start_position))
        world = world_mod.make_world(args.world, args.surface_z, args.block_position)
        board = plant.SimulatedServoBoard(DeltaParams(), sim, world=world, backend=args.backend)
        info = server_info(board, config)
        # Warm up on a throw-away board: the first step of the numba backend loads or
        # compiles its code (about 1 s from the cache), which must not stall interrupt 0.
        plant.SimulatedServoBoard(DeltaParams(), sim, world=None, backend=args.backend).step()
    except (ValueError, world_mod.WorldError) as exc:
        print(f'servo_board_emulator: {exc}', file=sys.stderr)
        return 2
    try:
        key_path = resolve_key_path(args.key_file)
        key, created = load_or_create_key(key_path)
        if created:
            print(f'servo_board_emulator: created a new key in {key_path} (mode 0600); '
                  'the bridge must use the same file', flush=True)
        endpoint = ServerEndpoint(args.host, args.port, key=key, info=info,
                                  session=args.session, allow=AllowList(args.allow),
                                  peer_timeout=args.peer_timeout,
                                  receive_budget=args.receive_budget)
    except (OSError, ValueError) as exc:
        print(f'servo_board_emulator: {exc}', file=sys.stderr)
        return 1
    with endpoint:
        emulator = ServoBoardEmulator(endpoint, board, config,
                                      log=lambda line: print(line, flush=True))
        host, port = endpoint.address
        stop.running()
        print(f'servo_board_emulator: listening on {host}:{port} ({config.mode}, '
              f'{1.0 / sim.sample_period:.1f} Hz, session 0x{endpoint.session:08x}, '
              f'backend {args.backend}, world {args.world}; clients {endpoint.allow}, '
              f'key {key_path})', flush=True)
        emulator.run(stop)
        print(emulator.summary(), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
