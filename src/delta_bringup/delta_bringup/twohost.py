"""The graph split over two hosts (network namespaces), with faults injected and measured.

Host A (the robot's PC): servo_board_emulator (realtime), a UDP relay in front of it
(delta_bringup.udp_proxy: a pass-through tap, or the lossy link of the proxy fault) and
hardware_bridge, all on A's loopback, and a bag_recorder. Host B (the control PC):
impedance_controller, trajectory_generator and a bag_recorder. The ROS graph crosses the
veth between them (DDS over UDPv4 only, discovery by unicast peers: `dds_environment`).
The operator's commands (`delta arm`, `delta reset`, `delta move`) run on host B, as a
user types them.

Each fault gets a fresh graph: start, arm, a slow straight move, the fault in the middle
of it, an observation window with no operator action, then the least operator action that
drives again (restart what died, `delta arm`, else `delta reset` + `delta arm`), then the
graph is stopped (the recorders finish their files) and the run is measured from the
relay's tap (what the server sent, even while no bridge published) and the two bags
(`analyse`). Every node is started as a user would (its executable with ROS parameters:
`NodeSpec`); the servo-board link's options go through `LinkOptions` only.

ROS-free: processes, `ip`, MCAP files; no rclpy in this process.

One module though over 800 lines: the processes of a run, the measurement of its recordings
and the report are one experiment (`delta twohost`), read and changed together; splitting
it is left for later.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
import json
import math
import os
from pathlib import Path
import signal
import subprocess
import sys
import time
from typing import Any, Callable, Iterable, Sequence

from delta_bringup.graph import fifo_prefix, NodeSpec, sim_params_file, stop_process
from delta_bringup.netns import NamespacePair

SERVER_PORT = 47001
"""The emulator's UDP port on host A's loopback (each namespace has its own ports)."""
RELAY_PORT = 47002
"""The relay's front port, which hardware_bridge talks to."""

ARMED, ESTOP, SAFE_STATE, COMMAND_MISSED, COMMAND_STALE = 1, 2, 4, 1 << 7, 1 << 8
"""StateFlag bits of a STATE packet (delta_hw.protocol.StateFlag, PROTOCOL.md)."""

START_POSITION = (0.0, 0.0, 0.45)
"""Where the emulated robot starts (sim_hardware's default), delta_base, m."""
MOVE_TO = (0.06, 0.0, 0.47)
"""The move during which the fault strikes."""
MOVE_VELOCITY = 0.04
"""m/s: a move of about 2 s, so a fault after FAULT_AFTER_S lands in its middle."""
FAULT_AFTER_S = 0.7
"""Wall time from the goal's acceptance to the fault, s (the drives are checked in it)."""
OBSERVE_S = 3.0
"""Wall time after the fault (its end) with no operator action, s."""
RESTART_WAIT_S = 8.0
"""After an operator restarted a node: wait this long before anything else, s."""
RECORDED_TOPICS = ('/delta/hardware/state', '/delta/hardware/command',
                   '/delta/controller/state')
STATE, COMMAND, CONTROLLER = RECORDED_TOPICS

FIELDS_PUBLISHED_ON = {STATE: 'a', COMMAND: 'b', CONTROLLER: 'b'}
"""Which host publishes each recorded topic (the other host's recorder is 'the other side')."""


@dataclass(frozen=True)
class Fault:
    """One injected fault."""

    name: str
    kind: str
    """link_cut, kill_controller, kill_bridge, restart_server, lossy_link."""
    text: str
    duration_s: float = 0.0
    """How long the fault lasts (a cut, the impaired period), s."""


FAULTS: dict[str, Fault] = {f.name: f for f in (
    Fault('link_cut_50ms', 'link_cut', 'veth down on host A for 50 ms', 0.05),
    Fault('link_cut_2s', 'link_cut', 'veth down on host A for 2 s', 2.0),
    Fault('controller_kill', 'kill_controller', 'impedance_controller SIGKILLed mid-move'),
    Fault('bridge_kill', 'kill_bridge', 'hardware_bridge SIGKILLed mid-move'),
    Fault('server_restart', 'restart_server',
          'servo-board server (emulator) SIGKILLed and started again'),
    Fault('lossy_link', 'lossy_link',
          'relay bridge<->server: 20 % dropped, 2-5 ms delay, 10 % reordered, for 2 s', 2.0),
)}
SHORT_FAULTS = ('link_cut_50ms', 'controller_kill')
"""The faults the test runs."""


@dataclass(frozen=True)
class LinkOptions:
    """The servo-board link's options: the one place where they reach the two ends."""

    emulator_args: tuple[str, ...] = ()
    """Extra command-line options of servo_board_emulator (e.g. a key file)."""
    bridge_params: tuple[tuple[str, object], ...] = ()
    """Extra ROS parameters of hardware_bridge (e.g. a key file)."""
    impairment: tuple[str, ...] = ('--drop', '0.2', '--delay-ms', '2', '--jitter-ms', '3',
                                   '--reorder', '0.1', '--seed', '7')
    """The relay's impairment while the lossy_link fault lasts."""


def dds_environment(pair: NamespacePair, host: str, domain_id: int) -> dict[str, str]:
    """Return the DDS settings of a process on `host`: UDPv4 only, the peer by unicast.

    Fast DDS's shared-memory transport would carry the data between the namespaces of one
    machine past the veth (it shares /dev/shm), so a cut link would cut nothing: only the
    UDPv4 transport is used (FASTDDS_BUILTIN_TRANSPORTS). Discovery stays on the subnet
    (ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET) with the other host as a static peer
    (ROS_STATIC_PEERS, Jazzy), so it needs no multicast across the link.
    """
    other = 'b' if host == 'a' else 'a'
    return {
        'ROS_DOMAIN_ID': str(domain_id),
        'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET',
        'ROS_STATIC_PEERS': pair.address(other),
        'FASTDDS_BUILTIN_TRANSPORTS': 'UDPv4',
        'PYTHONUNBUFFERED': '1',
        'RCUTILS_COLORIZED_OUTPUT': '0',
    }


# --------------------------------------------------------------------------- processes


@dataclass
class Proc:
    """A process started on one host."""

    name: str
    host: str
    popen: subprocess.Popen
    log: Path

    def output(self) -> str:
        """Return what it printed so far."""
        try:
            return self.log.read_text(errors='replace')
        except FileNotFoundError:
            return ''

    def alive(self) -> bool:
        """Return whether it still runs."""
        return self.popen.poll() is None


class Hosts:
    """Starts processes in the two namespaces and stops every one of them by PID."""

    def __init__(self, pair: NamespacePair, out_dir: Path, domain_id: int) -> None:
        self.pair = pair
        self.out_dir = out_dir
        self.domain_id = domain_id
        self.procs: list[Proc] = []
        self._n = 0

    def env(self, host: str) -> dict[str, str]:
        """Return the environment of a process on host."""
        env = dict(os.environ)
        for key in ('ROS_LOCALHOST_ONLY', 'FASTRTPS_DEFAULT_PROFILES_FILE',
                    'FASTDDS_DEFAULT_PROFILES_FILE'):
            env.pop(key, None)
        env.update(dds_environment(self.pair, host, self.domain_id))
        return env

    def start(self, host: str, name: str, argv: Sequence[str]) -> Proc:
        """Start argv on host ('a' or 'b'); `ip netns exec` execs it, so the PID is its own."""
        self._n += 1
        log = self.out_dir / f'{self._n:02d}-{host}-{name}.log'
        with open(log, 'wb') as fh:
            popen = subprocess.Popen([*self.pair.exec_prefix(host), *argv], stdout=fh,
                                     stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                     env=self.env(host))
        proc = Proc(name, host, popen, log)
        self.procs.append(proc)
        return proc

    def node(self, host: str, spec: NodeSpec, name: str = '') -> Proc:
        """Start a node from its spec (as `ros2 run` with its parameters)."""
        return self.start(host, name or spec.executable, spec.argv())

    def run(self, host: str, argv: Sequence[str], timeout: float) -> tuple[int, str]:
        """Run a short command on host to its end (killed after timeout); return code, output."""
        try:
            done = subprocess.run([*self.pair.exec_prefix(host), *argv], capture_output=True,
                                  text=True, timeout=timeout, env=self.env(host),
                                  stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired as exc:
            out = exc.stdout if isinstance(exc.stdout, str) else ''
            return 124, f'{out}\n(timed out after {timeout} s)'
        return done.returncode, done.stdout + done.stderr

    def stop(self, proc: Proc) -> tuple[int, str]:
        """Stop one process: SIGINT, SIGKILL after 3 s."""
        return stop_process(proc.popen, 3.0)

    def stop_all(self) -> dict[str, tuple[int, str]]:
        """Stop every process, last started first."""
        return {f'{p.host}/{p.name}#{i}': self.stop(p)
                for i, p in reversed(list(enumerate(self.procs)))}


def wait_until(predicate: Callable[[], bool], timeout: float, what: str,
               watch: Iterable[Proc] = ()) -> None:
    """Poll until predicate() holds; raise RuntimeError naming `what` (and a dead process)."""
    deadline = time.monotonic() + timeout
    watch = list(watch)
    while time.monotonic() < deadline:
        if predicate():
            return
        for p in watch:
            if not p.alive():
                raise RuntimeError(f'{p.host}/{p.name} exited ({p.popen.returncode}) while '
                                   f'waiting for {what}:\n{p.output()[-2000:]}')
        time.sleep(0.05)
    raise RuntimeError(f'timed out after {timeout} s waiting for {what}')


class Tap:
    """Reads the relay's tap file (JSON lines, one per STATE the server sent)."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def samples(self) -> list[dict[str, Any]]:
        """Return every complete line written so far."""
        try:
            text = self.path.read_text()
        except FileNotFoundError:
            return []
        out = []
        for line in text.splitlines():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                break  # the line being written
        return out

    def last(self, n: int = 50) -> list[dict[str, Any]]:
        """Return the last n samples (reads the file's end only)."""
        try:
            with open(self.path, 'rb') as fh:
                fh.seek(0, os.SEEK_END)
                size = fh.tell()
                fh.seek(max(0, size - 400 * n))
                lines = fh.read().decode(errors='replace').splitlines()[1:]
        except FileNotFoundError:
            return []
        out = []
        for line in lines[-n - 1:]:
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError:
                continue
        return out[-n:]


def active(sample: dict[str, Any]) -> bool:
    """Return whether the drives applied a command at this sample (armed, not safe state)."""
    return bool(sample['flags'] & ARMED and not sample['flags'] & SAFE_STATE)


DRIVING_FRACTION = 0.5
"""`driving`: at least this share of the samples driven (a loaded machine misses some)."""
SAFE_RUN = 20
"""The safe state counts as reached at the first of this many inactive samples in a row
(shorter runs are the watchdog's answer to a late command, seen before any fault too)."""


def driving(samples: Sequence[dict[str, Any]]) -> bool:
    """Return whether the drives were armed and applying commands in most of the samples."""
    return bool(samples) and (sum(map(active, samples)) >= DRIVING_FRACTION * len(samples))


# --------------------------------------------------------------------------- one fault


@dataclass
class FaultRun:
    """What happened in one fault's run (times are wall-clock ns, time.time_ns())."""

    fault: str
    out_dir: str
    t_fault_ns: int = 0
    t_fault_end_ns: int = 0
    t_operator_ns: int = 0
    t_arm_ns: int = 0
    operator_actions: list[str] = field(default_factory=list)
    recovered: bool = False
    notes: list[str] = field(default_factory=list)
    relay_counters: dict[str, Any] = field(default_factory=dict)


class TwoHostRun:
    """One graph on the two hosts, started for one fault."""

    def __init__(self, pair: NamespacePair, out_dir: Path, domain_id: int,
                 link: LinkOptions = LinkOptions(), log: Callable[[str], None] = print,
                 fifo: int = 0) -> None:
        self.hosts = Hosts(pair, out_dir, domain_id)
        self.loop_prefix = list(fifo_prefix(fifo))
        """Command prefix of the loop's processes (emulator, relay, bridge, controller)."""
        self.out_dir = out_dir
        self.link = link
        self.log = log
        self.tap = Tap(out_dir / 'tap.jsonl')
        self.procs: dict[str, Proc] = {}

    # --- the nodes ------------------------------------------------------------------
    def start_emulator(self) -> Proc:
        """Start the servo-board emulator on A (realtime) and wait until it listens."""
        argv = [*self.loop_prefix, str(_executable('delta_hw', 'servo_board_emulator')),
                '--host', '127.0.0.1', '--port', str(SERVER_PORT), '--mode', 'realtime',
                '--world', 'none', '--stats-period', '5', *self.link.emulator_args]
        emu = self.hosts.start('a', 'servo_board_emulator', argv)
        wait_until(lambda: 'listening on' in emu.output(), 60.0, 'the emulator to listen',
                   [emu])
        self.procs['emulator'] = emu
        return emu

    def start_relay(self, impaired_args: Sequence[str]) -> Proc:
        """Start the relay (the tap) in front of the emulator on A."""
        argv = [*self.loop_prefix, sys.executable, '-m', 'delta_bringup.udp_proxy',
                '--listen', f'127.0.0.1:{RELAY_PORT}', '--server', f'127.0.0.1:{SERVER_PORT}',
                '--tap', str(self.tap.path), *impaired_args]
        relay = self.hosts.start('a', 'udp_proxy', argv)
        wait_until(lambda: 'listening on' in relay.output(), 20.0, 'the relay', [relay])
        self.procs['relay'] = relay
        return relay

    def start_bridge(self) -> Proc:
        """Start hardware_bridge on A, talking to the relay."""
        params: dict[str, object] = {'host': '127.0.0.1', 'port': RELAY_PORT,
                                     'connect_timeout': 5.0, 'diagnostics_period': 1.0}
        params.update(dict(self.link.bridge_params))
        bridge = self.hosts.node('a', NodeSpec('delta_hw', 'hardware_bridge', params,
                                               prefix=tuple(self.loop_prefix)))
        self.procs['bridge'] = bridge
        return bridge

    def start_controller(self) -> Proc:
        """Start impedance_controller on B (sim.yaml parameters, as `delta launch`)."""
        files = ('--params-file', sim_params_file())
        ctrl = self.hosts.node('b', NodeSpec('delta_control', 'impedance_controller', {}, files,
                                             prefix=tuple(self.loop_prefix)))
        self.procs['controller'] = ctrl
        return ctrl

    def start_generator(self) -> Proc:
        """Start trajectory_generator on B."""
        files = ('--params-file', sim_params_file())
        gen = self.hosts.node('b', NodeSpec('delta_control', 'trajectory_generator', {}, files))
        self.procs['generator'] = gen
        return gen

    def start_recorder(self, host: str) -> Proc:
        """Start a bag_recorder on host for RECORDED_TOPICS."""
        argv = [str(_executable('delta_bringup', 'bag_recorder')), *RECORDED_TOPICS,
                '--ros-args', '-p', f'output:={self.out_dir / f"host_{host}.mcap"}',
                '-p', 'overwrite:=true', '-p', 'compression:=none']
        rec = self.hosts.start(host, f'bag_recorder_{host}', argv)
        self.procs[f'recorder_{host}'] = rec
        return rec

    def start(self, fault: Fault) -> None:
        """Start the whole graph and wait until the server's samples flow."""
        self.start_emulator()
        self.start_relay(self.link.impairment if fault.kind == 'lossy_link' else ())
        self.start_recorder('a')
        self.start_recorder('b')
        self.start_controller()
        self.start_generator()
        self.start_bridge()
        wait_until(lambda: len(self.tap.last(5)) >= 5, 60.0, 'samples through the bridge',
                   self.procs.values())

    # --- the operator ---------------------------------------------------------------
    def operator(self, *words: str, timeout: float = 40.0) -> tuple[bool, str]:
        """Run `delta WORDS` on host B; return (exit code 0, its output)."""
        code, out = self.hosts.run('b', [str(_delta()), *words], timeout)
        self.log(f'  delta {" ".join(words)}: exit {code}: {out.strip()[-300:]}')
        return code == 0, out

    def drives(self, seconds: float = 0.5) -> bool:
        """Return whether the drives stay armed and applying commands for `seconds`."""
        time.sleep(seconds)
        return driving(self.tap.last(int(seconds * 1000)))

    def arm(self, attempts: int = 3) -> tuple[bool, str]:
        """`delta arm` until the drives apply commands; return (driving, why not)."""
        why = ''
        for _ in range(attempts):
            ok, out = self.operator('arm', '--timeout', '15')
            if ok and self.drives():
                return True, ''
            failed = [line for line in out.splitlines() if 'FAILED' in line]
            why = failed[0].strip() if failed else 'armed, but the drives stay in the safe state'
            if 'refused' in why:  # a latched state: arming again changes nothing
                break
            time.sleep(1.0)
        return False, why

    # --- the fault ------------------------------------------------------------------
    def inject(self, fault: Fault, run: FaultRun) -> None:
        """Inject `fault` now; return at its end."""
        pair = self.hosts.pair
        run.t_fault_ns = time.time_ns()
        if fault.kind == 'link_cut':
            pair.set_link('a', False)
            time.sleep(fault.duration_s)
            pair.set_link('a', True)
        elif fault.kind == 'kill_controller':
            self.procs['controller'].popen.send_signal(signal.SIGKILL)
        elif fault.kind == 'kill_bridge':
            self.procs['bridge'].popen.send_signal(signal.SIGKILL)
        elif fault.kind == 'restart_server':
            self.procs['emulator'].popen.send_signal(signal.SIGKILL)
            self.procs['emulator'].popen.wait(timeout=5.0)
            self.start_emulator()
        elif fault.kind == 'lossy_link':
            relay = self.procs['relay']
            relay.popen.send_signal(signal.SIGUSR1)
            time.sleep(fault.duration_s)
            relay.popen.send_signal(signal.SIGUSR2)
        else:
            raise ValueError(f'unknown fault kind {fault.kind!r}')
        run.t_fault_end_ns = time.time_ns()

    def recover(self, fault: Fault, run: FaultRun) -> None:
        """Do the least an operator must do to drive again; record the actions."""
        run.t_operator_ns = time.time_ns()
        if fault.kind == 'kill_controller':
            run.operator_actions.append('restart impedance_controller')
            self.start_controller()
        elif fault.kind == 'kill_bridge':
            run.operator_actions.append('restart hardware_bridge')
            self.start_bridge()
        if run.operator_actions:
            # Long enough for the node to start, discover and answer: would it drive?
            time.sleep(RESTART_WAIT_S)
        run.t_arm_ns = time.time_ns()
        if self.drives(0.3):
            run.recovered = True
            run.notes.append('driving again before any delta arm')
            return
        ok, why = self.arm(attempts=2)
        if ok:
            run.operator_actions.append('delta arm')
            run.recovered = True
            return
        run.notes.append(f'delta arm alone: {why}')
        run.operator_actions.append('delta reset')
        self.operator('reset', '--timeout', '15')
        run.operator_actions.append('delta arm')
        run.recovered, why = self.arm(attempts=2)
        if not run.recovered:
            run.notes.append(f'after delta reset, delta arm: {why}')

    def stop(self) -> dict[str, tuple[int, str]]:
        """Stop every process (the recorders finish their files)."""
        return self.hosts.stop_all()


def _executable(package: str, name: str) -> Path:
    from delta_bringup.executables import find_executable

    return find_executable(package, name)


def _delta() -> Path:
    """Return the `delta` command of this install."""
    found = Path(sys.argv[0]).resolve()
    if found.name == 'delta' and found.exists():
        return found
    import shutil

    path = shutil.which('delta')
    if path is None:
        raise RuntimeError('no `delta` command on PATH (source ros2_ws/env.sh)')
    return Path(path)


def _prepare(graph: TwoHostRun, fault: Fault) -> None:
    """Start the graph, arm, start the move; raise RuntimeError if the robot does not drive."""
    graph.start(fault)
    ok, why = graph.arm()
    if not ok:
        raise RuntimeError(f'the robot could not be armed before the fault: {why}')
    time.sleep(1.0)  # the recorders have matched every topic by now
    ok, out = graph.operator('move', *map(str, MOVE_TO), '--velocity', str(MOVE_VELOCITY))
    if not ok:
        raise RuntimeError(f'the move was refused: {out.strip()[-500:]}')
    if not graph.drives(FAULT_AFTER_S):
        raise RuntimeError('the drives were not driving the move before the fault')


def _stop(graph: TwoHostRun, run: FaultRun) -> None:
    for name, (_code, how) in graph.stop().items():
        if how == 'SIGKILL':
            run.notes.append(f'{name} needed SIGKILL to stop')
    relay = graph.procs.get('relay')
    if relay is not None:
        run.relay_counters = _relay_counters(relay.output())


def _set_aside(out_dir: Path, name: str) -> None:
    """Move the files of an abandoned attempt into out_dir/name."""
    aside = out_dir / name
    aside.mkdir(exist_ok=True)
    for f in out_dir.iterdir():
        if f.is_file():
            f.rename(aside / f.name)


ATTEMPTS = 2
"""A fresh graph is tried this often when the robot does not drive before the fault (a
stall of the loaded machine can latch the controller's gap error, and the arm sinks)."""


def run_fault(pair: NamespacePair, fault: Fault, out_dir: Path, domain_id: int,
              link: LinkOptions = LinkOptions(), log: Callable[[str], None] = print,
              fifo: int = 0) -> dict[str, Any]:
    """Run one fault on a fresh graph; return its measurements (see `analyse`).

    fifo: SCHED_FIFO priority of the loop's processes (0: normal scheduling).
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    run = FaultRun(fault.name, str(out_dir))
    log(f'{fault.name}: {fault.text}')
    for attempt in range(1, ATTEMPTS + 1):
        graph = TwoHostRun(pair, out_dir, domain_id, link, log, fifo)
        try:
            _prepare(graph, fault)
        except RuntimeError as exc:
            _stop(graph, run)
            if attempt == ATTEMPTS:
                raise
            run.notes.append(f'attempt {attempt} abandoned before the fault ({exc}); '
                             'a fresh graph')
            log(f'  {run.notes[-1]}')
            _set_aside(out_dir, f'abandoned-{attempt}')
            continue
        try:
            graph.inject(fault, run)
            time.sleep(OBSERVE_S)
            graph.recover(fault, run)
            time.sleep(0.5)
        finally:
            _stop(graph, run)
        break
    result = analyse(run, out_dir)
    (out_dir / 'result.json').write_text(json.dumps(result, indent=2))
    return result


def _relay_counters(text: str) -> dict[str, Any]:
    for line in reversed(text.splitlines()):
        if line.startswith('udp_proxy: {'):
            return dict(json.loads(line[len('udp_proxy: '):]))
    return {}


# --------------------------------------------------------------------------- measuring


def gripper_positions(angles: Sequence[Sequence[float]]) -> list[tuple[float, float, float]]:
    """Return the gripper position (delta_base, m) of each servo-angle triple (warm-started FK)."""
    from delta_control import kinematics
    from delta_control.model import DeltaParams

    params = DeltaParams()
    out: list[tuple[float, float, float]] = []
    q = None
    for y in angles:
        try:
            q, _ = kinematics.forward_kinematics(y, params, q)
            p = kinematics.end_effector_position(q, params)
            out.append((float(p[0]), float(p[1]), float(p[2])))
        except Exception:  # noqa: BLE001 (a pose outside the chart: no position)
            q = None
            out.append((math.nan, math.nan, math.nan))
    return out


def safe_kind(flags: int) -> str:
    """Name the safe state a STATE's flags show."""
    if flags & ESTOP:
        return 'e-stop'
    if not flags & ARMED:
        return 'disarmed'
    if flags & COMMAND_STALE:
        return 'armed, no fresh command (watchdog)'
    return 'armed, safe state requested by the controller'


def _displacement_mm(samples: Sequence[dict[str, Any]]) -> tuple[float, float]:
    """Return the largest z and 3-D displacement from the first sample, per session, mm."""
    worst_z = worst_3d = 0.0
    for session in dict.fromkeys(s['session'] for s in samples):
        part = [s for s in samples if s['session'] == session][::5]
        pos = [p for p in gripper_positions([s['angles'] for s in part]) if not math.isnan(p[0])]
        if pos:
            worst_z = max(worst_z, max(abs(p[2] - pos[0][2]) for p in pos))
            worst_3d = max(worst_3d, max(math.dist(p, pos[0]) for p in pos))
    return round(worst_z * 1e3, 2), round(worst_3d * 1e3, 2)


def analyse_tap(samples: Sequence[dict[str, Any]], t_fault_ns: int,
                t_operator_ns: int) -> dict[str, Any]:
    """Measure what the robot did from the server's samples (the relay's tap).

    Samples to the safe state: from the onset (the first of the samples in a row whose
    command had not arrived, up to the safe state) to the first of SAFE_RUN samples in a
    row with no drive torque (SAFE_STATE set or not ARMED). A restarted server (a new
    session) is measured apart: how long it was silent and from which of its samples it
    drove. Motion: the largest displacement of the gripper from the safe state's first
    sample (in a new session: from its first sample), up to the operator's first action.
    Resumed: a driven sample after the safe state (or in the new session) before the
    operator did anything.
    """
    out: dict[str, Any] = {'tap_samples': len(samples)}
    after = [s for s in samples if t_fault_ns <= s['t_ns'] < t_operator_ns]
    before = [s for s in samples if s['t_ns'] < t_fault_ns]
    out['driving_at_fault'] = driving(before[-20:])
    if len(before) >= 120:
        z = gripper_positions([before[-111]['angles'], before[-1]['angles']])
        out['speed_at_fault_mm_s'] = round(1e3 * math.dist(z[0], z[1]) / 0.1, 1)
    window = before[-2200:]
    if window:
        out['inactive_before_fault_pct'] = round(
            100.0 * sum(not active(s) for s in window) / len(window), 1)
    old_session = before[-1]['session'] if before else None
    new = [s for s in after if s['session'] != old_session]
    after = [s for s in after if s['session'] == old_session]
    resumed = False
    if new:
        out['new_session'] = True
        out['server_silent_s'] = round(
            (new[0]['t_ns'] - (after[-1] if after else before[-1])['t_ns']) * 1e-9, 3)
        driven_new = [s for s in new if active(s)]
        out['new_session_driven_from_sample'] = driven_new[0]['seq'] if driven_new else None
        out['new_session_driven_samples'] = len(driven_new)
        resumed = bool(driven_new)
        out['motion_new_session_z_mm'], out['motion_new_session_mm'] = _displacement_mm(new)
    safe_i = None
    run = 0
    for i, s in enumerate(after):
        run = 0 if active(s) else run + 1
        if run == SAFE_RUN:
            safe_i = i - SAFE_RUN + 1
            break
    if safe_i is None:
        # A server that died: whether its successor drove; otherwise it drove throughout.
        out.update(samples_to_safe=None, resumed_without_arm=resumed if new else bool(after),
                   safe_state=('the server stopped' if new and len(after) < SAFE_RUN
                               else 'never (driving throughout)'))
        if new:
            out['motion_after_safe_z_mm'] = out['motion_new_session_z_mm']
            out['motion_after_safe_mm'] = out['motion_new_session_mm']
        return out
    safe = after[safe_i]
    # The onset: the first of the samples in a row, up to the safe state, whose command had
    # not arrived (the last command came just before it); `ip` or a kill takes a few ms.
    onset = safe_i
    while onset > 0 and after[onset - 1]['flags'] & COMMAND_MISSED:
        onset -= 1
    out['fault_to_safe_samples'] = int(safe['seq'] - after[0]['seq'])
    out['samples_to_safe'] = int(safe['seq'] - after[onset]['seq'])
    out['safe_state'] = safe_kind(safe['flags'])
    rest = after[safe_i:]
    driven = [s for s in rest if active(s)]
    out['resumed_without_arm'] = resumed or bool(driven)
    out['driven_samples_after_safe'] = len(driven)
    out['max_torque_in_safe_state'] = max(
        (abs(t) for s in rest if not active(s) for t in s['torques']), default=0.0)
    z_mm, d_mm = _displacement_mm(rest)
    if new:
        z_mm = max(z_mm, out['motion_new_session_z_mm'])
        d_mm = max(d_mm, out['motion_new_session_mm'])
    out['motion_after_safe_z_mm'], out['motion_after_safe_mm'] = z_mm, d_mm
    out['observed_s'] = round((after[-1]['t_ns'] - safe['t_ns']) * 1e-9, 2)
    return out


Message = tuple[int, int, int, int]
"""(source time stamp ns, receive time ns, the message's seq, DDS sequence number)."""


def read_bag(path: Path, topics: Iterable[str]) -> dict[str, list[Message]]:
    """Return per topic the (publish ns, log ns, seq, DDS sequence) of each message."""
    from mcap_ros2._dynamic import generate_dynamic

    from delta_bringup.bagfile import BagReader

    wanted = set(topics)
    out: dict[str, list[Message]] = {t: [] for t in wanted}
    if not path.exists():
        return out
    reader = BagReader(path)
    decoders: dict[int, Any] = {}
    for m in reader.messages(wanted):
        decode = decoders.get(m.channel_id)
        if decode is None:
            channel = reader.report.channels[m.channel_id]
            schema = reader.report.schemas[channel.schema_id]
            decode = generate_dynamic(schema.name, schema.data.decode())[schema.name]
            decoders[m.channel_id] = decode
        out[m.topic].append((m.publish_time_ns, m.log_time_ns, int(decode(m.data).seq),
                             m.sequence))
    return out


def _writers(sent: Sequence[Message]) -> list[list[Message]]:
    """Split a recording into its writers: a DDS sequence number going back is a new one."""
    parts: list[list[Message]] = []
    for m in sorted(sent, key=lambda m: m[1]):
        if not parts or m[3] < parts[-1][-1][3]:
            parts.append([])
        parts[-1].append(m)
    return parts


def recorder_loss(sent: Sequence[Message], received: Sequence[Message],
                  down: Sequence[tuple[int, int]]) -> dict[str, int]:
    """Count what the far recorder lost of what was sent while the link was up.

    A message is identified by its source timestamp and seq (the same at both recorders).
    `sent` is what the publisher's own host recorded; for each writer (a restarted node
    is a new one) it is counted from the first to the last of its messages the far
    recorder received (before, discovery had not matched it yet). Messages sent during a
    link-down interval (`down`, wall ns, padded) cannot arrive and are counted apart.
    """
    got = {(m[0], m[2]) for m in received}
    counted: list[Message] = []
    for writer in _writers(sent):
        seen = [i for i, m in enumerate(writer) if (m[0], m[2]) in got]
        if seen:
            counted += writer[seen[0]:seen[-1] + 1]
    in_down = [m for m in counted if any(a <= m[1] <= b for a, b in down)]
    up = [m for m in counted if not any(a <= m[1] <= b for a, b in down)]
    lost = [m for m in up if (m[0], m[2]) not in got]
    return {'sent_link_up': len(up), 'lost_link_up': len(lost),
            'sent_link_down': len(in_down),
            'received_of_link_down': sum(1 for m in in_down if (m[0], m[2]) in got),
            'writers': len(_writers(sent))}


# HardwareState.STATUS_* bits (delta_msgs/msg/HardwareState.msg).
_HW_ARMED, _HW_ESTOP, _HW_SAFE, _HW_STALE = 1, 2, 4, 32


def samples_from_bag(path: Path) -> list[dict[str, Any]]:
    """Return host A's recorded hardware/state as tap samples (when the tap has none).

    The fallback for a servo-board protocol the relay cannot decode: the bridge's view,
    with a gap wherever no bridge ran. A sample's command counts as missed when the
    hardware's missed-command count rose; a new session where the seq goes back.
    """
    from mcap_ros2._dynamic import generate_dynamic

    from delta_bringup.bagfile import BagReader

    if not path.exists():
        return []
    reader = BagReader(path)
    decode = None
    out: list[dict[str, Any]] = []
    session, last_seq, last_missed = 1, -1, 0
    for m in reader.messages([STATE]):
        if decode is None:
            schema = reader.report.schemas[reader.report.channels[m.channel_id].schema_id]
            decode = generate_dynamic(schema.name, schema.data.decode())[schema.name]
        msg = decode(m.data)
        if msg.seq < last_seq:
            session += 1
            last_missed = 0
        flags = ((ARMED if msg.status & _HW_ARMED else 0) | (ESTOP if msg.status & _HW_ESTOP
                                                              else 0)
                 | (SAFE_STATE if msg.status & _HW_SAFE else 0)
                 | (COMMAND_STALE if msg.status & _HW_STALE else 0)
                 | (COMMAND_MISSED if msg.missed_commands > last_missed else 0))
        last_seq, last_missed = msg.seq, msg.missed_commands
        out.append({'t_ns': m.log_time_ns, 'seq': int(msg.seq), 'session': session,
                    'flags': flags, 'angles': [float(v) for v in msg.servo_angle],
                    'torques': [float(v) for v in msg.servo_torque],
                    'missed': int(msg.missed_commands)})
    return out


def analyse(run: FaultRun, out_dir: Path) -> dict[str, Any]:
    """Return the measurements of one fault's run (the tap and both bags)."""
    tap = Tap(out_dir / 'tap.jsonl').samples()
    source = 'the server (relay tap)'
    if not tap:
        tap = samples_from_bag(out_dir / 'host_a.mcap')
        source = "host A's hardware/state (the tap decoded nothing)"
    result: dict[str, Any] = asdict(run)
    result['samples_source'] = source
    result.update(analyse_tap(tap, run.t_fault_ns, run.t_operator_ns))
    restarted = [s for s in tap if run.t_operator_ns <= s['t_ns'] < run.t_arm_ns]
    if run.t_arm_ns > run.t_operator_ns and restarted:
        driven = sum(map(active, restarted))
        result['driven_after_restart_before_arm'] = driven
        result['resumed_without_arm'] = bool(result.get('resumed_without_arm')) or driven > 0
    bags = {h: read_bag(out_dir / f'host_{h}.mcap', RECORDED_TOPICS) for h in 'ab'}
    down: list[tuple[int, int]] = []
    if FAULTS[run.fault].kind == 'link_cut':
        down = [(run.t_fault_ns - 20_000_000, run.t_fault_end_ns + 100_000_000)]
    loss = {}
    for topic, host in FIELDS_PUBLISHED_ON.items():
        other = 'b' if host == 'a' else 'a'
        loss[topic] = recorder_loss(bags[host][topic], bags[other][topic], down)
        loss[topic]['recorded_by_publisher_host'] = len(bags[host][topic])
    result['recorder_loss'] = loss
    result['bags'] = {h: bag_check(out_dir / f'host_{h}.mcap') for h in 'ab'}
    return result


def bag_check(path: Path) -> dict[str, Any]:
    """Return whether a recorder's file is complete (footer, its counts all read back)."""
    from delta_bringup.bagfile import bag_info, BagError

    try:
        info = bag_info(path)
    except BagError as exc:
        return {'complete': False, 'problems': [str(exc)], 'messages': 0}
    problems = info.problems()
    if not info.recorder_counts():
        problems.append('no per-topic counts: the recorder did not finish')
    return {'complete': not problems, 'problems': problems, 'messages': info.message_count}


# --------------------------------------------------------------------------- reporting


def _yes_no(value: Any) -> str:
    return 'n/a' if value is None else ('**yes**' if value else 'no')


def markdown_table(results: Sequence[dict[str, Any]]) -> str:
    """Return the fault table (one row per fault) in markdown."""
    head = ('| fault | samples to safe state | safe state | arm motion after it (z / 3-D) '
            '| drive resumed with no new arm | operator had to | lost by the far recorder '
            '(link up): state / command / controller state |\n'
            '|---|---|---|---|---|---|---|\n')
    rows = []
    for r in results:
        fault = FAULTS[r['fault']]
        if 'error' in r:
            rows.append(f"| {fault.text} | not measured: {r['error'].splitlines()[0]} "
                        '| | | | | |')
            continue
        sts = r.get('samples_to_safe')
        sts_text = 'n/a' if sts is None else str(sts)
        if r.get('new_session'):
            sts_text += f" (server silent {r['server_silent_s']} s"
            first = r.get('new_session_driven_from_sample')
            sts_text += (f'; its successor drove from its sample {first})' if first is not None
                         else '; its successor never drove)')
        motion = (f"{r.get('motion_after_safe_z_mm', 'n/a')} / "
                  f"{r.get('motion_after_safe_mm', 'n/a')} mm")
        loss = r['recorder_loss']
        lost = ' / '.join(f"{loss[t]['lost_link_up']} of {loss[t]['sent_link_up']}"
                          for t in RECORDED_TOPICS)
        actions = ', '.join(r['operator_actions']) or 'nothing'
        if not r['recovered']:
            actions += ' (did not drive again)'
        rows.append(f"| {fault.text} | {sts_text} | {r.get('safe_state', 'n/a')} | {motion} "
                    f"| {_yes_no(r.get('resumed_without_arm'))} | {actions} | {lost} |")
    return head + '\n'.join(rows) + '\n'


def reanalyse(out_dir: Path) -> list[dict[str, Any]]:
    """Measure again the runs saved under out_dir (each fault's result.json, tap, bags)."""
    results = []
    names = set(FaultRun.__dataclass_fields__)
    for path in sorted(out_dir.glob('*/result.json'),
                       key=lambda p: list(FAULTS).index(p.parent.name)
                       if p.parent.name in FAULTS else len(FAULTS)):
        saved = json.loads(path.read_text())
        if 'error' in saved or saved.get('fault') not in FAULTS:
            results.append(saved)
            continue
        run = FaultRun(**{k: v for k, v in saved.items() if k in names})
        result = analyse(run, path.parent)
        path.write_text(json.dumps(result, indent=2))
        results.append(result)
    (out_dir / 'faults.json').write_text(json.dumps(results, indent=2))
    (out_dir / 'faults.md').write_text(markdown_table(results))
    return results


def run_faults(names: Sequence[str], out_dir: Path, link: LinkOptions = LinkOptions(),
               log: Callable[[str], None] = print, fifo: int = 0) -> list[dict[str, Any]]:
    """Run the named faults, each on a fresh graph, in one namespace pair; write the report.

    Writes out_dir/faults.json and out_dir/faults.md. The namespaces are removed at the
    end, also on an error or a signal (the caller may add SignalsAsExceptions).
    """
    unknown = [n for n in names if n not in FAULTS]
    if unknown:
        raise ValueError(f'unknown faults {unknown} (known: {", ".join(FAULTS)})')
    out_dir.mkdir(parents=True, exist_ok=True)
    domain_id = 1 + os.getpid() % 100
    results = []
    with NamespacePair() as pair:
        log(f'hosts: A {pair.ns_a} {pair.addr_a}, B {pair.ns_b} {pair.addr_b}')
        for name in names:
            try:
                results.append(run_fault(pair, FAULTS[name], out_dir / name, domain_id, link,
                                         log, fifo))
            except (RuntimeError, OSError) as exc:
                log(f'{name}: not measured: {exc}')
                results.append({'fault': name, 'error': str(exc)})
    (out_dir / 'faults.json').write_text(json.dumps(results, indent=2))
    (out_dir / 'faults.md').write_text(markdown_table(results))
    return results
