"""Start the node graph as separate processes and stop it by PID (what ros2 launch would do).

`delta launch` uses this on machines without the launch package; on a full ROS 2 install
launch/sim.launch.py starts the same nodes with the same parameters.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
import os
from pathlib import Path
import signal
import subprocess
import sys
from typing import IO, Optional, Sequence

from delta_bringup.executables import find_executable

STOP_GRACE_S = 2.0


@dataclass(frozen=True)
class NodeSpec:
    """One node of a graph: package, executable, parameters, extra ROS arguments."""

    package: str
    executable: str
    params: dict[str, object] = field(default_factory=dict)
    ros_args: tuple[str, ...] = ()
    prefix: tuple[str, ...] = ()
    """Command words before the executable, as launch_ros's Node(prefix=...): e.g.
    ('chrt', '-f', '50') runs the whole process, DDS threads included, under SCHED_FIFO
    (chrt execs it: the PID stays the node's)."""

    def argv(self) -> list[str]:
        """Return the command line, as `ros2 run PKG EXE --ros-args -p k:=v ...`."""
        args = [*self.prefix, str(find_executable(self.package, self.executable))]
        ros = list(self.ros_args)
        for key, value in self.params.items():
            ros += ['-p', f'{key}:={_param_text(value)}']
        if ros:
            args += ['--ros-args', *ros]
        return args


def _param_text(value: object) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, (list, tuple)):
        return '[' + ','.join(_param_text(v) for v in value) + ']'
    if isinstance(value, float):
        return repr(value)
    if value == '':
        return "''"   # an empty string, in the YAML of a parameter override
    return str(value)


def sim_params_file() -> str:
    """Return the installed config/sim.yaml of delta_bringup (shared with sim.launch.py)."""
    from ament_index_python.packages import get_package_share_directory

    return str(Path(get_package_share_directory('delta_bringup')) / 'config' / 'sim.yaml')


def sim_graph(mode: str = 'realtime', world: str = 'jenga',
              extra: Optional[dict[str, dict[str, object]]] = None) -> list[NodeSpec]:
    """Return the simulated graph: sim_hardware, impedance_controller, trajectory_generator.

    Parameters come from config/sim.yaml (as in launch/sim.launch.py), then `extra`
    (per executable) overrides them.
    """
    extra = extra or {}
    files = ('--params-file', sim_params_file())
    return [
        NodeSpec('delta_hw', 'sim_hardware',
                 {'mode': mode, 'world': world, **extra.get('sim_hardware', {})}, files),
        NodeSpec('delta_control', 'impedance_controller',
                 dict(extra.get('impedance_controller', {})), files),
        NodeSpec('delta_control', 'trajectory_generator',
                 dict(extra.get('trajectory_generator', {})), files),
    ]


def chess_graph(mode: str = 'lockstep', planner: Optional[dict[str, object]] = None,
                opponent: Optional[dict[str, object]] = None,
                extra: Optional[dict[str, dict[str, object]]] = None,
                supervisor: bool = False) -> list[NodeSpec]:
    """Return the simulated chess graph: sim_graph on world:=chess, chess_planner, sim_opponent.

    supervisor: add collision_supervisor (on the board's height; docs/finger_safety.md).

    The board's height (delta_chess BoardGeometry().surface_z) goes to sim_hardware and to
    the gain schedules of impedance_controller and trajectory_generator; the robot starts
    at the board's home. chess_planner runs with human_present false (its default is true:
    a person at a real board) unless `planner` says otherwise. `planner` and `opponent` are
    the two chess nodes' parameters
    (opponent None: no sim_opponent); `extra` overrides per executable as in sim_graph.
    """
    from delta_chess.board import BoardGeometry

    g = BoardGeometry()
    base: dict[str, dict[str, object]] = {
        'sim_hardware': {'surface_z': g.surface_z, 'start_position': list(g.home)},
        'impedance_controller': {'board_z': g.surface_z},
        # The fingers at the drive's speed limit (delta_hw GripperParams.speed_limit,
        # loop.GripperLogic.max_speed): a grasp then presses with kv4 * 0.05 / 2 = 5 N.
        'trajectory_generator': {'board_z': g.surface_z, 'gripper_speed': 0.05},
    }
    for name, values in (extra or {}).items():
        base[name] = {**base.get(name, {}), **values}
    specs = sim_graph(mode, 'chess', base)
    if supervisor:
        specs.append(NodeSpec('delta_control', 'collision_supervisor',
                              {'board_z': g.surface_z, **base.get('collision_supervisor', {})}))
    # No person reaches into a simulated board: the planner's full speeds unless asked.
    specs.append(NodeSpec('delta_chess', 'chess_planner',
                          {'human_present': False, **(planner or {})}))
    if opponent is not None:
        specs.append(NodeSpec('delta_chess', 'sim_opponent', dict(opponent)))
    return specs


LOOP_EXECUTABLES = ('sim_hardware', 'hardware_bridge', 'impedance_controller')
"""The processes on the 1.1 kHz loop's path."""


def with_fifo(specs: Sequence[NodeSpec], priority: int) -> list[NodeSpec]:
    """Run the loop's processes (LOOP_EXECUTABLES), every thread, under SCHED_FIFO.

    Measured on a 2-core machine (README, Performance): whole processes under SCHED_FIFO
    keep the 1.1 kHz clock and answer far more samples in time; raising only the loop's
    own threads starves the DDS threads that carry its messages and measured worse. Needs
    root or CAP_SYS_NICE (chrt then fails at start with the reason). 0: unchanged.
    """
    chrt = fifo_prefix(priority)
    if not chrt:
        return list(specs)
    return [replace(s, prefix=chrt) if s.executable in LOOP_EXECUTABLES else s
            for s in specs]


def fifo_prefix(priority: int) -> tuple[str, ...]:
    """Return the command prefix that starts a process under SCHED_FIFO (0: none)."""
    if not 0 <= priority <= 99:
        raise ValueError(f'SCHED_FIFO priority {priority} is outside 0..99')
    return ('chrt', '-f', str(priority)) if priority else ()


@dataclass
class RunningNode:
    """A started node process."""

    spec: NodeSpec
    popen: subprocess.Popen
    log: Optional[Path]

    @property
    def name(self) -> str:
        """Return the executable name."""
        return self.spec.executable

    def stop(self, grace_s: float = STOP_GRACE_S) -> tuple[int, str]:
        """SIGINT, then SIGKILL after grace_s; return (exit code, how it was stopped)."""
        return stop_process(self.popen, grace_s)


def stop_process(popen: subprocess.Popen, grace_s: float = STOP_GRACE_S) -> tuple[int, str]:
    """Stop a process by PID: SIGINT, SIGKILL after grace_s; return (exit code, how)."""
    if popen.poll() is not None:
        return popen.returncode, 'exited'
    popen.send_signal(signal.SIGINT)
    try:
        return popen.wait(timeout=grace_s), 'SIGINT'
    except subprocess.TimeoutExpired:
        popen.kill()
        return popen.wait(timeout=5.0), 'SIGKILL'


class Graph:
    """Processes of a node graph; a context manager that always stops them by PID."""

    def __init__(self, specs: Sequence[NodeSpec], log_dir: Optional[Path] = None,
                 echo: bool = False) -> None:
        self.specs = list(specs)
        self.log_dir = log_dir
        self.echo = echo
        self.nodes: list[RunningNode] = []

    def start(self) -> 'Graph':
        """Start every node (in order); output to log files, or to this terminal if echo."""
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        for spec in self.specs:
            out: Optional[IO[bytes]] = None
            log = None
            if self.log_dir is not None and not self.echo:
                log = self.log_dir / f'{spec.executable}.log'
                out = open(log, 'wb')
            popen = subprocess.Popen(spec.argv(), stdout=out, stderr=subprocess.STDOUT if out
                                     else None, stdin=subprocess.DEVNULL, env=dict(os.environ))
            if out is not None:
                out.close()
            self.nodes.append(RunningNode(spec, popen, log))
        return self

    def dead(self) -> list[RunningNode]:
        """Return the nodes that have exited."""
        return [n for n in self.nodes if n.popen.poll() is not None]

    def stop(self) -> dict[str, tuple[int, str]]:
        """Stop every node, last started first; return their exit codes."""
        return {n.name: n.stop() for n in reversed(self.nodes)}

    def __enter__(self) -> 'Graph':
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def tail(self, name: str, chars: int = 2000) -> str:
        """Return the end of a node's log."""
        for n in self.nodes:
            if n.name == name and n.log is not None and n.log.exists():
                return n.log.read_text(errors='replace')[-chars:]
        return ''


def run_until_interrupted(graph: Graph) -> int:
    """Keep the graph running until Ctrl-C/SIGTERM or a node exits; return an exit code.

    Like ros2 launch: a Ctrl-C (which the terminal also sends to every node, all in this
    process group) is followed by a SIGINT to each node by PID; signals arriving while
    the nodes stop are absorbed (delta_runtime.shutdown.StopSignals).
    """
    from delta_runtime.shutdown import StopSignals

    stop = StopSignals().install()
    code = 0
    try:
        while not stop.is_set():
            dead = graph.dead()
            if dead:
                for n in dead:
                    print(f'delta launch: {n.name} exited with {n.popen.returncode}',
                          file=sys.stderr)
                code = 1
                break
            stop.wait(0.2)
    finally:
        for name, (rc, how) in graph.stop().items():
            print(f'delta launch: {name} stopped ({how}, exit {rc})', flush=True)
        stop.ignore()
    return code
