"""`delta twohost`: the graph over two network namespaces, faults injected, a table measured."""

import argparse
import json
from pathlib import Path
import sys
import tempfile
from typing import Optional, Sequence

from delta_bringup import netns, twohost


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Parse the options, run the faults, print the table; return the exit code."""
    parser = argparse.ArgumentParser(
        prog='delta twohost', description=(
            'Run the graph split over two network namespaces joined by a veth pair (host A: '
            'servo_board_emulator, a UDP relay, hardware_bridge; host B: '
            'impedance_controller, trajectory_generator; a bag recorder on each), inject '
            'faults mid-move and measure what the robot did. Needs root. The namespaces are '
            'removed at the end, also on an error or Ctrl-C.'))
    parser.add_argument('faults', nargs='*', metavar='FAULT',
                        help=f'faults to run (default: all): {", ".join(twohost.FAULTS)}')
    parser.add_argument('--out', type=Path, default=None,
                        help='folder for the logs, bags, faults.json and faults.md '
                        '(default: a new temporary folder)')
    parser.add_argument('--short', action='store_true',
                        help=f'only {", ".join(twohost.SHORT_FAULTS)} (as the test)')
    parser.add_argument('--fifo', type=int, default=0, metavar='PRIORITY',
                        help='run the loop (emulator, relay, bridge, controller) under '
                        'SCHED_FIFO at this priority (1-99; 0: off, default)')
    parser.add_argument('--emulator-arg', action='append', default=[], metavar='ARG',
                        help='an extra servo_board_emulator argument (repeat; e.g. '
                        '--emulator-arg=--key-file --emulator-arg=/path)')
    parser.add_argument('--bridge-param', action='append', default=[], metavar='NAME:=VALUE',
                        help='an extra hardware_bridge ROS parameter (repeat)')
    parser.add_argument('--reanalyse', type=Path, default=None, metavar='DIR',
                        help='measure again the runs saved in DIR (an earlier --out); '
                        'no namespaces, no nodes')
    parser.add_argument('--cleanup', action='store_true',
                        help='only remove namespaces left by dead runs, then exit')
    args = parser.parse_args(argv)
    if args.reanalyse is not None:
        results = twohost.reanalyse(args.reanalyse)
        print(twohost.markdown_table(results))
        return 0
    ok, why = netns.can_create_namespaces()
    if not ok:
        print(f'delta twohost: {why}', file=sys.stderr)
        return 2
    if args.cleanup:
        removed = netns.remove_stale()
        print('removed: ' + (', '.join(removed) or 'nothing'))
        return 0
    params = []
    for item in args.bridge_param:
        name, sep, value = item.partition(':=')
        if not sep or not name:
            parser.error(f'--bridge-param {item!r}: expected NAME:=VALUE')
        params.append((name, value))
    link = twohost.LinkOptions(emulator_args=tuple(args.emulator_arg),
                               bridge_params=tuple(params))
    names = list(args.faults) or list(twohost.SHORT_FAULTS if args.short else twohost.FAULTS)
    unknown = [n for n in names if n not in twohost.FAULTS]
    if unknown:
        parser.error(f'unknown faults {unknown} (known: {", ".join(twohost.FAULTS)})')
    out = args.out or Path(tempfile.mkdtemp(prefix='delta_twohost_'))
    try:
        with netns.SignalsAsExceptions():
            results = twohost.run_faults(names, out, link, fifo=args.fifo)
    except KeyboardInterrupt as exc:
        print(f'delta twohost: stopped ({exc}); namespaces removed', file=sys.stderr)
        return 130
    except (ValueError, RuntimeError, netns.NamespaceError) as exc:
        print(f'delta twohost: {exc}', file=sys.stderr)
        return 1
    print(twohost.markdown_table(results))
    print(f'results: {out / "faults.json"}, {out / "faults.md"}')
    summary = {r['fault']: {k: r.get(k) for k in ('samples_to_safe', 'resumed_without_arm',
                                                    'motion_after_safe_z_mm')}
               for r in results}
    print(json.dumps(summary))
    return 0
