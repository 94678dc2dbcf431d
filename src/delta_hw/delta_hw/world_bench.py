"""Benchmark of World.step on the chess start position (`delta bench --only world`).

Each case stands n pieces (rooks and pawns) on a 35 mm grid, as on ranks 1, 2, 7 and 8
of a chess board, and times every call of `World.step` (0.44 ms steps, the robot's
substep) with perf_counter_ns: the gripper 100 mm above the board (nothing near, the
cost of a step between moves) or at grasp height over the ninth piece (a pawn) closing
on it (the piece and its neighbours near, 3 substeps a step). Several runs of each case
alternate, so a change of the machine's load falls on every case alike.
"""

from __future__ import annotations

import statistics
import time
from typing import Any

from delta_hw.world import CHESS_PIECES, World

DT = 0.00044
"""Step of the robot's integrator (s): World.step's dt in sim_hardware."""
CASES = (('no pieces (the table world), the gripper 100 mm above the board', 0, False),
         ('32 pieces, the gripper 100 mm above the board', 32, False),
         ('32 pieces, closing on a pawn', 32, True),
         ('4 pieces, closing on a pawn', 4, True))
"""(label, pieces, grasping) of each case."""


def chess_start(n_objects: int, grasping: bool) -> tuple[World, tuple[float, float, float],
                                                          float]:
    """Return a world with n_objects pieces, the gripper position and the finger command."""
    world = World()
    zs = world.params.surface_z
    square = 0.035
    ranks = (0, 1, 6, 7)
    names = []
    for i in range(n_objects):
        file, rank = i % 8, ranks[(i // 8) % 4]
        kind = 'pawn' if rank in (1, 6) else 'rook'
        name = f'piece{i}'
        world.add_object(name, CHESS_PIECES[kind],
                         ((file - 3.5) * square, (rank - 3.5) * square + (i // 32) * 0.3))
        names.append(name)
    finger = world.params.gripper.finger_length
    if grasping and names:
        target = world.object_state(names[min(8, len(names) - 1)]).position
        return world, (target[0], target[1], zs - 0.002 - finger), -0.01
    return world, (0.0, 0.0, zs - 0.1 - finger), 0.0


def step_times_ns(n_objects: int, grasping: bool, steps: int = 3000) -> tuple[list[int], int]:
    """Return each step's wall time (ns) after 200 warm-up steps; and the last one's substeps."""
    world, p, cmd = chess_start(n_objects, grasping)
    pd = (0.0, 0.0, 0.0)
    for _ in range(200):
        world.step(DT, p, pd, cmd)
    clock = time.perf_counter_ns
    times = []
    out = None
    for _ in range(steps):
        t0 = clock()
        out = world.step(DT, p, pd, cmd)
        times.append(clock() - t0)
    return times, out.substeps if out is not None else 0


def run(steps: int = 3000, repeats: int = 5) -> dict[str, Any]:
    """Time every case `repeats` times, interleaved; print and return median, p99, mean (us)."""
    samples: dict[str, list[int]] = {label: [] for label, _, _ in CASES}
    substeps: dict[str, int] = {}
    for _ in range(repeats):
        for label, n, grasping in CASES:
            times, substeps[label] = step_times_ns(n, grasping, steps)
            samples[label].extend(times)
    result: dict[str, Any] = {}
    for label, _, _ in CASES:
        ts = sorted(samples[label])
        row = {'median_us': statistics.median(ts) / 1e3,
               'p99_us': ts[int(0.99 * (len(ts) - 1))] / 1e3,
               'mean_us': sum(ts) / len(ts) / 1e3, 'steps': len(ts),
               'substeps': substeps[label]}
        result[label] = row
        print(f'  World.step, {label}: median {row["median_us"]:.1f} us, p99 '
              f'{row["p99_us"]:.1f} us, mean {row["mean_us"]:.1f} us '
              f'({row["substeps"]} substeps, {row["steps"]} steps)')
    return result


if __name__ == '__main__':
    run()
