"""Reproductions of the paper's figures on the simulator (ROS-free, in-process, lockstep).

``delta experiment grasp|admittance|trajectories [--out DIR] [--quick]`` runs them
(:mod:`delta_bringup.experiments.cli`). Each experiment module computes with no plotting
and no ROS: grasp (section 3.1, Figs. 6-7), admittance (section 3, Fig. 5) and
trajectories (section 4, Fig. 9); :mod:`.plots` draws the figures (matplotlib, Agg).
Everything runs the controller loop (delta_control.loop.ImpedanceLoop) against the
simulated servo board (delta_hw.plant) through delta_hw.closed_loop, which has the node
graph's order of events, so a lockstep run of the nodes gives the same numbers.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
import time
from typing import Any, Callable, Optional, Sequence

import numpy as np

from delta_control.model import DeltaParams

SAMPLE_PERIOD = 1.0 / 1100.0
"""Servo interrupt period of the simulated board, s (delta_hw.plant.SimConfig default)."""

DEFAULT_PARAMS = DeltaParams()
"""Robot parameters of every experiment (docs/model.md defaults)."""


def default_out_dir() -> Path:
    """Return experiments_out/ at the repository root (next to ros2_ws/), git-ignored."""
    ws = os.environ.get('DELTA_WS')
    if ws:
        return Path(ws).parent / 'experiments_out'
    for parent in Path(__file__).resolve().parents:
        if (parent / 'ros2_ws').is_dir() and (parent / 'src').is_dir():
            return parent / 'experiments_out'
    return Path.cwd() / 'experiments_out'


def jsonable(value: Any) -> Any:
    """Return value with numpy scalars/arrays as plain Python; non-finite floats as None."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (np.floating, float)):
        x = float(value)
        return x if math.isfinite(x) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def write_summary(out_dir: Path, name: str, summary: dict[str, Any]) -> Path:
    """Write summary as <out_dir>/<name>.json (indented); return the path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f'{name}.json'
    path.write_text(json.dumps(jsonable(summary), indent=2) + '\n')
    return path


def finish(name: str, summary: dict[str, Any], wall0: float, out_dir: Optional[Path],
           draw: Callable[[Any, Path], Sequence[Path]]) -> dict[str, Any]:
    """End an experiment: its wall time, and with out_dir its figures and <name>.json.

    draw(plots, out_dir) draws the figures with the :mod:`.plots` module (imported only here, so a
    run without out_dir needs no matplotlib) and returns the files it wrote.
    """
    summary['wall_s'] = time.perf_counter() - wall0
    if out_dir is not None:
        from delta_bringup.experiments import plots

        files = [Path(f) for f in draw(plots, out_dir)]
        summary['files'] = [str(f) for f in files]
        path = write_summary(out_dir, name, summary)
        print(f'wrote {path} and ' + ', '.join(f.name for f in files))
    print(f'{name}: {summary["wall_s"]:.1f} s wall')
    return summary
