"""`delta experiment grasp|admittance|trajectories|finger|all [--out DIR] [--quick]`."""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path
import time
from typing import Optional, Sequence

from delta_bringup.experiments import default_out_dir

EXPERIMENTS = {
    'grasp': ('delta_bringup.experiments.grasp',
              'soft grasp of a Jenga block, k* = 0 and 2, delta and speed sweeps (Figs. 6-7)'),
    'admittance': ('delta_bringup.experiments.admittance',
                   'x admittance, analytic vs the simulated closed loop (Fig. 5)'),
    'trajectories': ('delta_bringup.experiments.trajectories',
                     'chess-like pick-and-place moves, reference vs actual (Fig. 9)'),
    'finger': ('delta_bringup.experiments.finger',
               "a child's finger on the board: peak contact forces against ISO/TS 15066"),
}


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run one experiment (or all); print its numbers, write PNGs and JSON; return 0."""
    parser = argparse.ArgumentParser(
        prog='delta experiment', description="reproduce the paper's figures in simulation "
        '(in-process closed loop, lockstep: the same numbers as the node graph)',
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog='\n'.join(f'  {k:13s} {v[1]}' for k, v in EXPERIMENTS.items()))
    parser.add_argument('name', choices=[*EXPERIMENTS, 'all'], help='which experiment')
    parser.add_argument('--out', type=Path, default=default_out_dir(),
                        help='folder for the PNGs and JSON summaries (default: %(default)s)')
    parser.add_argument('--quick', action='store_true',
                        help='short version (what the tests run): seconds instead of minutes')
    args = parser.parse_args(list(argv) if argv is not None else None)
    names = list(EXPERIMENTS) if args.name == 'all' else [args.name]
    for name in names:
        t0 = time.perf_counter()
        module = importlib.import_module(EXPERIMENTS[name][0])
        print(f'=== {name}{" (quick)" if args.quick else ""} ===', flush=True)
        module.run(args.out, quick=args.quick)
        print(f'=== {name}: {time.perf_counter() - t0:.1f} s ===\n', flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
