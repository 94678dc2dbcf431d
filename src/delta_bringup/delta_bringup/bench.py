"""`delta bench`: run every benchmark of the workspace, print it and write it as JSON."""

import argparse
import importlib
import json
import os
from pathlib import Path
import platform
import time
from typing import Any, Callable, Optional


def _control_step(out: Path) -> dict[str, Any]:
    from delta_control import bench as control_bench

    control_bench.main(['--out', str(out / 'control_step.json')])
    return json.loads((out / 'control_step.json').read_text())


def _reach(out: Path) -> dict[str, Any]:
    from delta_control import bench as control_bench

    result = control_bench.run_reach()
    one, seg = result['single_point_call'], result['segment']
    print(f'  check_reachable, one point per call: median {one["median_us"]:.1f} us, p99 '
          f'{one["p99_us"]:.1f} us ({result["points"]} points)')
    print(f'  reachability, {result["points"]} points in one call: '
          f'{result["batch_us_per_point"]:.2f} us per point')
    print(f'  check_segment_reachable: median {seg["median_us"]:.1f} us, p99 '
          f'{seg["p99_us"]:.1f} us (median {result["segment_samples_median"]:.0f} samples)')
    return result


def _protocol(out: Path) -> dict[str, Any]:
    from delta_hw import protocol

    result = protocol.bench()
    for name, value in result.items():
        print(f'  {name}: {value:.2f}')
    return dict(result)


def _world(out: Path) -> dict[str, Any]:
    from delta_hw import world_bench

    return world_bench.run()


def _link_flood(out: Path) -> dict[str, Any]:
    from delta_hw import flood_bench

    return flood_bench.run(3.0)


def _loop_timing(out: Path) -> dict[str, Any]:
    from delta_bringup import bench_loop

    return bench_loop.run(out)


def _render(out: Path) -> dict[str, Any]:
    from delta_vision import bench as vision_bench

    return vision_bench.run(out)


def _chess(out: Path) -> dict[str, Any]:
    from delta_bringup import bench_chess

    return bench_chess.run(out)


def _recorder(out: Path) -> dict[str, Any]:
    module = importlib.import_module('delta_bringup.bag_recorder')
    return dict(module.bench(out))


def _recorder_soak(out: Path) -> dict[str, Any]:
    module = importlib.import_module('delta_bringup.bag_recorder')
    return dict(module.soak(out))


def _board_reader(out: Path) -> dict[str, Any]:
    from delta_vision import bench_reader

    return bench_reader.run(1000, out=out)


# (name, function): each takes the output folder and returns a JSON-able dict. They run
# one after the other, never in parallel (2-core machines).
BENCHMARKS: list[tuple[str, Callable[[Path], dict]]] = [
    ('control_step', _control_step),
    ('reach', _reach),
    ('protocol', _protocol),
    ('world', _world),
    ('link_flood', _link_flood),
    ('loop_timing', _loop_timing),
    ('render', _render),
    ('chess', _chess),
    ('recorder', _recorder),
    ('recorder_soak', _recorder_soak),
    ('board_reader', _board_reader),
]
#: Run only when asked for with --only (it takes 10 minutes).
ON_REQUEST = {'recorder_soak'}


def machine_load() -> dict[str, Any]:
    """Describe the machine and its load now (1-, 5-, 15-minute load averages)."""
    load1, load5, load15 = os.getloadavg()
    return {'cpus': os.cpu_count(), 'load_1min': load1, 'load_5min': load5,
            'load_15min': load15, 'python': platform.python_version(),
            'machine': platform.machine(), 'time': time.strftime('%Y-%m-%dT%H:%M:%S%z')}


def default_out_dir() -> Path:
    """Return bench_results/ next to ros2_ws/ (git-ignored)."""
    ws = os.environ.get('DELTA_WS')
    return (Path(ws).parent if ws else Path.cwd()) / 'bench_results'


def main(argv: Optional[list[str]] = None) -> int:
    """Run the selected benchmarks; write <out>/bench.json; return 0 if all ran."""
    parser = argparse.ArgumentParser(prog='delta bench', description=__doc__)
    parser.add_argument('--out', type=Path, default=default_out_dir(),
                        help='folder for the JSON results (default: %(default)s)')
    parser.add_argument('--only', nargs='*', choices=[name for name, _ in BENCHMARKS],
                        help='run only these benchmarks')
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    results: dict[str, Any] = {'machine_before': machine_load(), 'benchmarks': {}}
    failed = []
    for name, fn in BENCHMARKS:
        if (args.only and name not in args.only) or (not args.only and name in ON_REQUEST):
            continue
        print(f'=== {name} ===', flush=True)
        try:
            results['benchmarks'][name] = fn(args.out)
        except (ImportError, AttributeError, RuntimeError, OSError) as exc:
            print(f'  {name} failed: {exc}')
            results['benchmarks'][name] = {'error': str(exc)}
            failed.append(name)
    results['machine_after'] = machine_load()
    path = args.out / 'bench.json'
    path.write_text(json.dumps(results, indent=2))
    print(f'wrote {path}')
    return 1 if failed else 0
