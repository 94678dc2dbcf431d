"""`delta bag record|play|info`: the command line, apart from the library (bagfile)."""

import argparse
from collections.abc import Callable
import importlib
import json
from pathlib import Path
import sys
from typing import Sequence

from delta_bringup.bag_errors import BagError
from delta_bringup.bag_info import bag_info, format_info, info_json

#: Exit code of `delta bag info` for a file that is readable but incomplete.
EXIT_INCOMPLETE = 3


def info_main(argv: Sequence[str]) -> int:
    """`delta bag info FILE [--json]`: topics, counts, duration, seq gaps, what a cut lost."""
    parser = argparse.ArgumentParser(prog='delta bag info', description=(
        'Describe an MCAP bag: topics, types, counts, duration, sequence gaps of seq-bearing '
        'messages; for a file whose recorder was killed, what was recovered and what is '
        'lost. Exit code 0 for a complete file, 3 for an incomplete one, 1 if unreadable.'))
    parser.add_argument('file', type=Path)
    parser.add_argument('--json', action='store_true', help='print JSON instead of text')
    args = parser.parse_args(list(argv))
    try:
        info = bag_info(args.file)
    except BagError as exc:
        print(f'delta bag info: {exc}', file=sys.stderr)
        return 1
    print(json.dumps(info_json(info), indent=2) if args.json else format_info(info))
    if info.report.truncated:
        print(f'delta bag info: warning: {args.file} is incomplete (see above)',
              file=sys.stderr)
        return EXIT_INCOMPLETE
    return 1 if info.problems() else 0


# Subcommand -> (module, function): the ROS ones are imported only when asked for.
BAG_COMMANDS: dict[str, tuple[str, str, str]] = {
    'record': ('delta_bringup.bag_recorder', 'record_main',
               'record topics of the graph into an MCAP file'),
    'play': ('delta_bringup.bag_player', 'play_main',
             'republish a bag with its timing, scaled, or as fast as possible'),
    'info': ('delta_bringup.bag_cli', 'info_main',
             'topics, counts, duration, sequence gaps; what a killed recorder lost'),
}


def bag_main(argv: Sequence[str]) -> int:
    """`delta bag record|play|info ...`: dispatch to the subcommand."""
    args = list(argv)
    if not args or args[0] in ('-h', '--help'):
        print('usage: delta bag {record,play,info} ...\n\nMCAP bags (rosbag2-compatible).\n')
        for name, (_, _, text) in BAG_COMMANDS.items():
            print(f'  {name:8s} {text}')
        return 0 if args else 2
    if args[0] not in BAG_COMMANDS:
        print(f"delta bag: unknown subcommand '{args[0]}' (one of: {', '.join(BAG_COMMANDS)})",
              file=sys.stderr)
        return 2
    module, func, _ = BAG_COMMANDS[args[0]]
    handler: Callable[[Sequence[str]], int] = getattr(importlib.import_module(module), func)
    return handler(args[1:])
