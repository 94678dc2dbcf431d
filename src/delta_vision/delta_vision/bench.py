"""Time the renderer: frames as sim_camera renders them, a moving robot, perturbed frames."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import time
from typing import Any, Callable

import chess
import cv2
import numpy as np

from delta_vision import render as vr


def _stats(times_s: list[float]) -> dict[str, float]:
    a = np.asarray(times_s) * 1e3
    return {'frames': int(len(a)), 'median_ms': float(np.median(a)),
            'p99_ms': float(np.percentile(a, 99)), 'max_ms': float(a.max()),
            'mean_ms': float(a.mean())}


def _time(n: int, make: Callable[[int], Any]) -> tuple[list[float], list[float]]:
    """Call make(i) n times; return wall and CPU seconds of each call."""
    wall, cpu = [], []
    for i in range(n):
        t0, c0 = time.perf_counter(), time.process_time()
        make(i)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return wall, cpu


def run(out: Path | None = None, frames: int = 300, perturbed: int = 60,
        threads: int = 1) -> dict[str, Any]:
    """Time the renderer at 640x480 (OpenCV on `threads` threads); print and return it.

    - steady: the start position with the robot at home, the default mount, look and
      light, a new noise seed each frame (what sim_camera renders while nobody moves);
    - moving: the same with the robot at a new point over the board each frame;
    - midgame: a 26-piece position, robot at home;
    - perturbed: a new random perturbation each frame (camera, light, colours, texture,
      JPEG...): each misses the renderer's caches, as the reader's benchmark does.
    """
    old_threads = cv2.getNumThreads()
    cv2.setNumThreads(threads)
    try:
        renderer = vr.Renderer()
        g = vr.BoardGeometry()
        start = vr.Scene.from_board(chess.Board(), g).with_robot_at(g.home)
        mid = vr.Scene.from_board(chess.Board(
            'r1bq1rk1/pp2bppp/2n1pn2/3p4/2PP4/2N1PN2/PP3PPP/R1BQKB1R w KQ - 0 8'), g
        ).with_robot_at(g.home)
        renderer.render(start, seed=0)       # build the texture and the camera's maps
        load_before = os.getloadavg()
        results: dict[str, Any] = {'resolution': '640x480', 'opencv_threads': threads}
        cases: dict[str, Callable[[int], Any]] = {
            'steady': lambda i: renderer.render(start, seed=i),
            'midgame': lambda i: renderer.render(mid, seed=i),
        }
        tz = g.travel_z
        rng = np.random.default_rng(1)
        points = [(float(x), float(y), tz) for x, y in rng.uniform(-0.1, 0.1, (frames, 2))]
        moving = [start.with_robot_at(p) for p in points]
        cases['moving'] = lambda i: renderer.render(moving[i], seed=i)
        for name, fn in cases.items():
            wall, cpu = _time(frames, fn)
            results[name] = _stats(wall)
            results[name]['cpu_median_ms'] = float(np.median(cpu) * 1e3)
        rngp = np.random.default_rng(2)
        draws = [vr.perturb(start, vr.DEFAULT_MOUNT, rngp) for _ in range(perturbed)]
        wall, cpu = _time(perturbed, lambda i: renderer.render(*draws[i], seed=i))
        results['perturbed'] = _stats(wall)
        results['perturbed']['cpu_median_ms'] = float(np.median(cpu) * 1e3)
        load_after = os.getloadavg()
        results['load_before'] = list(load_before)
        results['load_after'] = list(load_after)
        results['cpus'] = os.cpu_count()
    finally:
        cv2.setNumThreads(old_threads)
    for name in ('steady', 'midgame', 'moving', 'perturbed'):
        r = results[name]
        print(f'  render {name}: median {r["median_ms"]:.1f} ms, p99 {r["p99_ms"]:.1f} ms '
              f'(CPU median {r["cpu_median_ms"]:.1f} ms, {r["frames"]} frames)')
    print(f'  load average before {load_before[0]:.2f}, after {load_after[0]:.2f} '
          f'({results["cpus"]} CPUs, OpenCV threads {threads})')
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / 'render.json').write_text(json.dumps(results, indent=2))
    return results


def main(argv: list[str] | None = None) -> int:
    """Run the renderer benchmark from the shell."""
    parser = argparse.ArgumentParser(prog='python -m delta_vision.bench', description=__doc__)
    parser.add_argument('--out', type=Path, default=None, help='folder for render.json')
    parser.add_argument('--frames', type=int, default=300)
    parser.add_argument('--perturbed', type=int, default=60)
    parser.add_argument('--threads', type=int, default=1, help='OpenCV threads')
    args = parser.parse_args(argv)
    if not (args.frames > 0 and args.perturbed > 0 and args.threads >= 0):
        parser.error('frames and perturbed must be > 0, threads >= 0')
    run(args.out, args.frames, args.perturbed, args.threads)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
