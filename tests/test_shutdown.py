"""Every executable stops cleanly as a terminal and ros2 launch stop it: exit 0 within 2 s.

Each node starts as from a terminal: in a process group of its own, SIGINT and SIGTERM at
their default action (tests/harness.py's own_group). Three ways to stop it, one process
each, the three started together:

* ctrl_c_under_launch: SIGINT to the group (the terminal's Ctrl-C), then SIGINT to the
  node (what ros2 launch forwards on its own SIGINT);
* sigterm: SIGTERM to the group, then to the node (kill, launch's escalation);
* signals_during_shutdown: SIGINT to the group, then SIGTERM and SIGINT to the node by
  turns every 2 ms until it has exited: signals land in every step of its stop, the
  interpreter's exit included.

Every one must exit with code 0 within 2 s of the first signal and print no traceback
and no error while stopping. Each node runs in a namespace of its own per case, so the
three do not meet.
"""

from dataclasses import dataclass
from pathlib import Path
import re
import signal
import time
from typing import Callable, Optional

from harness import Launcher, NodeProcess
import pytest

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[1]
COMMITTED_BAG = ROOT / 'bags' / 'hold_and_gain_step.mcap'
PACKAGES = ('delta_hw', 'delta_control', 'delta_bringup', 'delta_chess', 'delta_vision')
STOP_BOUND_S = 2.0
STORM_PERIOD_S = 0.002
LAUNCH_FORWARD_S = 0.01
"""Between the group's signal and the node's own: launch handles its own first."""


@dataclass(frozen=True)
class Case:
    """A node to start: its command-line arguments and what it prints once it is up."""

    package: str
    executable: str
    ready: str
    args: Callable[[Path, str], list[str]] = lambda tmp, case: []
    ros: bool = True
    emulator: bool = False
    """hardware_bridge: start a servo_board_emulator first, for its port."""


NODES = [
    Case('delta_hw', 'sim_hardware', 'disarmed (call hardware/set_mode)'),
    Case('delta_hw', 'hardware_bridge', 'connected to servo-board server', emulator=True),
    Case('delta_hw', 'servo_board_emulator', 'listening on',
         lambda tmp, case: ['--port', '0'], ros=False),
    Case('delta_control', 'impedance_controller', 'disarmed until controller/set_mode ARM'),
    Case('delta_control', 'trajectory_generator', 'ready:'),
    Case('delta_control', 'collision_supervisor', 'watching hardware/state'),
    Case('delta_bringup', 'hardware_monitor', 'no samples on'),
    Case('delta_bringup', 'bag_recorder', 'recording every topic',
         lambda tmp, case: ['-o', str(tmp / f'{case}.mcap')]),
    Case('delta_bringup', 'bag_player', 'playing',
         lambda tmp, case: [str(COMMITTED_BAG), '--loop']),
    Case('delta_vision', 'sim_camera', 'rendering'),
    Case('delta_vision', 'board_reader', 'board_reader: calibration'),
    Case('delta_chess', 'chess_planner', 'chess_planner: robot'),
    Case('delta_chess', 'sim_opponent', 'sim_opponent: plays'),
]

NO_RUN_HERE = {
    ('delta_vision', 'realsense_camera'):
        'needs a RealSense device: exits 1 at start without one (tests/test_vision_graph.py)',
}
"""Executables that cannot run on a test machine, and why."""


def ctrl_c_under_launch(proc: NodeProcess) -> int:
    proc.signal_group(signal.SIGINT)
    time.sleep(LAUNCH_FORWARD_S)
    proc.signal(signal.SIGINT)
    return 2


def sigterm(proc: NodeProcess) -> int:
    proc.signal_group(signal.SIGTERM)
    time.sleep(LAUNCH_FORWARD_S)
    proc.signal(signal.SIGTERM)
    return 2


def signals_during_shutdown(proc: NodeProcess) -> int:
    proc.signal_group(signal.SIGINT)
    sent = 1
    deadline = time.monotonic() + STOP_BOUND_S
    while time.monotonic() < deadline:
        time.sleep(STORM_PERIOD_S)
        if proc.popen.poll() is not None:
            break
        proc.signal((signal.SIGTERM, signal.SIGINT)[sent % 2])  # send_signal skips a reaped pid
        sent += 1
    return sent


STOPS = [ctrl_c_under_launch, sigterm, signals_during_shutdown]


def test_every_installed_executable_is_covered() -> None:
    from delta_bringup.executables import package_executables

    installed = {(p, e) for p in PACKAGES for e in package_executables(p)}
    covered = {(c.package, c.executable) for c in NODES} | set(NO_RUN_HERE)
    assert installed <= covered, (
        f'executables with no shutdown case in tests/test_shutdown.py NODES: '
        f'{sorted(installed - covered)}')


def _start(launcher: Launcher, tmp: Path, node: Case, case: str) -> list[NodeProcess]:
    """Start the node for one case (after its emulator, for the bridge); return them."""
    started = []
    ros_args = ['-r', f'__ns:=/shutdown_{case}'] if node.ros else []
    if node.emulator:
        emu = launcher.run('delta_hw', 'servo_board_emulator', '--port', '0',
                           name=f'emulator_{case}')
        launcher.wait_for(lambda: 'listening on' in emu.output(), 60.0, 'the emulator', [emu])
        port = re.search(r'listening on [\d.]+:(\d+)', emu.output()).group(1)
        ros_args += ['-p', f'port:={port}']
        started.append(emu)
    started.append(launcher.run(node.package, node.executable, *node.args(tmp, case),
                                ros_args=ros_args, name=f'{node.executable}_{case}',
                                own_group=True))
    return started


@pytest.mark.parametrize('node', NODES, ids=[n.executable for n in NODES])
def test_node_stops_cleanly_on_ctrl_c_under_launch_sigterm_and_signals_during_shutdown(
        launcher: Launcher, tmp_path: Path, node: Case) -> None:
    procs = {}
    for stop in STOPS:
        *helpers, procs[stop.__name__] = _start(launcher, tmp_path, node, stop.__name__)
    for case, proc in procs.items():
        launcher.wait_for(lambda p=proc: node.ready in p.output(), 90.0,
                          f'{node.executable} ({case}) to start', [proc])
        assert signal.SIGINT not in proc.ignored_signals(), (
            f'{node.executable} ({case}) ignores SIGINT: the test would hide the bug')
    failures = []
    for stop in STOPS:
        proc = procs[stop.__name__]
        t0 = time.monotonic()
        sent = stop(proc)
        code: Optional[int]
        try:
            code = proc.popen.wait(timeout=max(0.0, t0 + STOP_BOUND_S - time.monotonic()))
        except Exception:  # noqa: BLE001 - reported below with the output
            code = None
        out = proc.output()
        problems = []
        if code is None:
            problems.append(f'still running {STOP_BOUND_S} s after the first signal')
        elif code != 0:
            problems.append(f'exit code {code}')
        problems += [f'printed {text!r}' for text in ('Traceback', 'while stopping')
                     if text in out]
        if stop is signals_during_shutdown and sent < 3:
            problems.append(f'only {sent} signals went out before it exited: none landed '
                            'in the shutdown')
        if problems:
            failures.append(f'{node.executable}, {stop.__name__} ({sent} signals): '
                            f'{"; ".join(problems)}\n{out[-2500:]}')
    assert not failures, '\n\n'.join(failures)


def test_ctrl_c_of_delta_launch_stops_every_node_with_exit_code_0(launcher: Launcher,
                                                                 tmp_path: Path) -> None:
    """The terminal's SIGINT reaches delta launch and its nodes; it then SIGINTs each node."""
    import shutil

    logs = tmp_path / 'graph'
    proc = launcher.spawn([shutil.which('delta'), 'launch', '--mode', 'lockstep', '--world',
                           'none', '--log-dir', str(logs)], 'delta_launch', own_group=True)
    ready = {'sim_hardware': 'disarmed (call hardware/set_mode)',
             'impedance_controller': 'disarmed until controller/set_mode ARM',
             'trajectory_generator': 'ready:'}

    def up() -> bool:
        return all(ready[n] in (logs / f'{n}.log').read_text(errors='replace')
                   for n in ready if (logs / f'{n}.log').exists()) and \
            all((logs / f'{n}.log').exists() for n in ready)
    launcher.wait_for(up, 90.0, 'the graph of delta launch', [proc])
    proc.signal_group(signal.SIGINT)
    code = proc.popen.wait(timeout=3 * STOP_BOUND_S)
    out = proc.output()
    assert code == 0, out
    for name in ready:
        log = (logs / f'{name}.log').read_text(errors='replace')
        assert re.search(rf'{name} stopped \((SIGINT|exited), exit 0\)', out), out
        assert 'Traceback' not in log and 'while stopping' not in log, log[-2500:]
    assert 'Traceback' not in out, out
