"""The `delta` command line: one entry point for the graph's everyday jobs."""

import argparse
import importlib
import os
import sys
from typing import Any, Callable, Optional, Sequence

from delta_bringup.executables import ExecutableError, find_executable, package_executables


def _cmd_run(argv: Sequence[str]) -> int:
    """`delta run PKG [EXE [args...]]`: exec a node as `ros2 run` would, or list them."""
    if not argv or argv[0] in ('-h', '--help'):
        print('usage: delta run PKG [EXE [--ros-args ...]]\n'
              '  start executable EXE of package PKG (found under lib/PKG/ through the ament\n'
              "  index), replacing this process so its PID is the node's; with PKG alone,\n"
              '  list the executables of PKG.')
        return 0 if argv else 2
    package, rest = argv[0], list(argv[1:])
    try:
        if not rest:
            names = package_executables(package)
            print('\n'.join(names) if names else f"package '{package}' has no executables")
            return 0
        path = find_executable(package, rest[0])
    except ExecutableError as exc:
        print(f'delta run: {exc}', file=sys.stderr)
        return 1
    sys.stdout.flush()
    os.execv(str(path), [str(path)] + rest[1:])
    return 0  # not reached


def _cmd_demo(argv: Sequence[str]) -> int:
    """`delta demo [chess|grasp] ...`: the main job on the simulator (default: chess)."""
    args = list(argv)
    if args and args[0] == 'grasp':
        return importlib.import_module('delta_bringup.demo').main(args[1:])
    if args and args[0] == 'chess':
        args = args[1:]
    return importlib.import_module('delta_bringup.chess_demo').main(args)


def _cmd_bench(argv: Sequence[str]) -> int:
    """`delta bench`: every benchmark, printed and written as JSON."""
    from delta_bringup import bench

    return bench.main(list(argv))


def _ops() -> Any:
    """Import the operator commands lazily: rclpy loads only for commands that need it."""
    return importlib.import_module('delta_bringup.ops')


COMMANDS: dict[str, tuple[Callable[[Sequence[str]], int], str]] = {
    'run': (_cmd_run, 'start one node by package and executable name (like ros2 run)'),
    'launch': (lambda a: _ops().cmd_launch(a), 'start the simulated graph (separate processes)'),
    'arm': (lambda a: _ops().cmd_mode('arm', a), 'arm the hardware, then the controller'),
    'disarm': (lambda a: _ops().cmd_mode('disarm', a), 'disarm the controller and the hardware'),
    'estop': (lambda a: _ops().cmd_mode('estop', a), 'e-stop the hardware and the controller'),
    'reset': (lambda a: _ops().cmd_mode('reset', a), 'clear a latched e-stop or error'),
    'gains': (lambda a: _ops().cmd_gains(a), 'send impedance gains (kp, kv, k*, ramp)'),
    'world': (lambda a: _ops().cmd_world(a), "the simulated world: put a person's finger "
              'on the board (ISO/TS 15066 hand model)'),
    'move': (lambda a: _ops().cmd_move(a), 'move the gripper in a straight line to X Y Z'),
    'twohost': (lambda a: importlib.import_module('delta_bringup.twohost_cli').main(a),
                'the graph split over two network namespaces, with injected faults (root)'),
    'demo': (_cmd_demo, 'the main job on the simulator: a game of speed chess (grasp: the '
             'block demo)'),
    'bench': (_cmd_bench, 'run the benchmarks (medians, p99, machine load) into JSON'),
    'bag': (lambda argv: importlib.import_module('delta_bringup.bagfile').bag_main(argv),
            'record, play and inspect MCAP bags'),
    'experiment': (lambda a: importlib.import_module('delta_bringup.experiments.cli').main(a),
                   "reproduce the paper's figures"),
    'chess': (lambda a: importlib.import_module('delta_bringup.chess_cli').main(a),
              'play against the robot: new, move, press, resign, resume, status'),
    'vision': (lambda a: importlib.import_module('delta_vision.cli').main(a),
               'read the board from saved images (infer-move, read-board)'),
}


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Dispatch `delta COMMAND ...`; return the process exit code."""
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ('-h', '--help'):
        parser = argparse.ArgumentParser(prog='delta', description=__doc__)
        parser.print_help()
        print('\ncommands:')
        for name, (_, text) in COMMANDS.items():
            print(f'  {name:12s} {text}')
        return 0 if args else 2
    name = args[0]
    if name not in COMMANDS:
        print(f"delta: unknown command '{name}' (commands: {', '.join(COMMANDS)})",
              file=sys.stderr)
        return 2
    return COMMANDS[name][0](args[1:])
