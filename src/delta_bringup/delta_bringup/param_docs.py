"""The nodes' parameter tables, generated from their declarations (docs/parameters.md).

Every node declares its parameters from one list of `ParamSpec` (delta_runtime.ros_params):
name, default, description, range, array size, read-only, choices. This writes them as one
Markdown table per node, so the page cannot disagree with the code; a test holds the
committed page to this output.

    python -m delta_bringup.param_docs > docs/parameters.md
"""

from __future__ import annotations

import importlib
import sys
from typing import Any, Sequence

NODES: tuple[tuple[str, str, str], ...] = (
    ('delta_hw', 'sim_hardware', 'delta_hw.sim_hardware'),
    ('delta_hw', 'hardware_bridge', 'delta_hw.hardware_bridge'),
    ('delta_control', 'impedance_controller', 'delta_control.impedance_controller'),
    ('delta_control', 'trajectory_generator', 'delta_control.trajectory_generator'),
    ('delta_control', 'collision_supervisor', 'delta_control.collision_supervisor'),
    ('delta_chess', 'chess_planner', 'delta_chess.chess_planner'),
    ('delta_chess', 'sim_opponent', 'delta_chess.sim_opponent'),
    ('delta_vision', 'sim_camera', 'delta_vision.sim_camera'),
    ('delta_vision', 'realsense_camera', 'delta_vision.realsense_camera'),
    ('delta_vision', 'board_reader', 'delta_vision.board_reader'),
    ('delta_bringup', 'bag_recorder', 'delta_bringup.bag_recorder'),
)
"""(package, executable, module holding its PARAMS list), in the README's order."""

HEADER = """# Parameters of the nodes

Generated from each node's declarations (`python -m delta_bringup.param_docs >
docs/parameters.md`; a test fails when this page and the code differ). Every parameter is
declared with its description, range and array size, so `ros2 param describe` says the
same. A set request outside a range or a list of choices, of the wrong size, or refused by
the node's own checks is refused with the reason. Read-only parameters are set at start
(`--ros-args -p name:=value` or a params file); the others take effect when set.
"""


def _text(value: Any) -> str:
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return f'{value:.6g}'
    if isinstance(value, (list, tuple)):
        return '[' + ', '.join(_text(v) for v in value) + ']'
    if value == '':
        return "''"
    return str(value)


def _cell(text: str) -> str:
    return text.replace('|', '\\|').replace('\n', ' ')


def table(specs: Sequence[Any]) -> list[str]:
    """Return the Markdown lines of one node's parameter table."""
    lines = ['| name | default | range / choices | set | description |',
             '|---|---|---|---|---|']
    for s in specs:
        allowed = ''
        if s.choices:
            allowed = ', '.join(s.choices)
        elif s.low is not None and s.high is not None:
            allowed = f'[{_text(s.low)}, {_text(s.high)}]'
        if getattr(s, 'size', None):
            allowed = (allowed + ' ' if allowed else '') + f'({s.size} values)'
        when = 'at start' if s.read_only else 'any time'
        lines.append(f'| `{s.name}` | `{_cell(_text(s.default))}` | {_cell(allowed)} | '
                     f'{when} | {_cell(s.description)} |')
    return lines


def render() -> str:
    """Return the whole page."""
    out = [HEADER]
    for package, executable, module in NODES:
        specs = importlib.import_module(module).PARAMS
        out += [f'## {executable} ({package})', '', *table(specs), '']
    return '\n'.join(out).rstrip('\n') + '\n'


def main() -> int:
    """Print the page."""
    sys.stdout.write(render())
    return 0


if __name__ == '__main__':
    sys.exit(main())
