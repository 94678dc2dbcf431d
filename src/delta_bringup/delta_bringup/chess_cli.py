"""`delta chess ...`: play against the robot from the shell (the chess_planner's services)."""

from __future__ import annotations

import argparse
import time
from typing import Any, Optional, Sequence

CHESS_NS = '/chess'


def _clock(seconds: float) -> str:
    s = max(0.0, seconds)
    return f'{int(s // 60)}:{s % 60:04.1f}'


def format_status(st: Any) -> str:
    """Return a ChessStatus as a few lines for a person."""
    if st.state == 'idle':
        return f'no game ({st.reason})'
    lines = [f'{st.state}: {st.reason}' if st.reason else st.state,
             f'position   {st.fen}',
             f'to move    {st.turn} (robot plays {st.robot_color}; opponent moves from '
             f'{st.move_source})',
             f'clocks     white {_clock(st.white_clock)}  black {_clock(st.black_clock)}'
             f'  ({st.time_control}; running: {st.clock_running or "none"})',
             f'moves      {st.ply}' + (f', last {st.last_move_san} ({st.last_move_uci})'
                                       if st.last_move_san else '')]
    if st.result != '*':
        lines.append(f'result     {st.result} ({st.termination})')
    if st.ledger:
        lines.append(f'slots      {st.ledger}')
    if st.pgn_file:
        lines.append(f'pgn        {st.pgn_file}')
    return '\n'.join(lines)


class ChessClient:
    """A short-lived node calling the chess_planner's services."""

    def __init__(self, namespace: str = CHESS_NS) -> None:
        import rclpy
        from rclpy.node import Node

        self.rclpy = rclpy
        if not rclpy.ok():
            rclpy.init()
        self.node = Node('delta_chess_cli')
        self.ns = '/' + namespace.strip('/')

    def close(self) -> None:
        """Destroy the node, shut rclpy down."""
        self.node.destroy_node()
        self.rclpy.try_shutdown()

    def call(self, srv_type: Any, name: str, request: Any, timeout: float) -> Any:
        """Call a service; return the response (RuntimeError naming it when it is not there)."""
        client = self.node.create_client(srv_type, f'{self.ns}/{name}')
        if not client.wait_for_service(timeout_sec=timeout):
            raise RuntimeError(f'no service {self.ns}/{name} (is the chess_planner running?)')
        deadline = time.monotonic() + timeout
        while True:
            future = client.call_async(request)
            left = deadline - time.monotonic()
            self.rclpy.spin_until_future_complete(self.node, future,
                                                  timeout_sec=max(0.1, min(left, 2.0)))
            if future.done() and future.result() is not None:
                return future.result()
            client.remove_pending_request(future)
            if time.monotonic() >= deadline:
                raise RuntimeError(f'{self.ns}/{name} did not answer within {timeout} s')

    def status(self, timeout: float) -> Any:
        """Return the latest /chess/status (transient local: the planner's last one)."""
        from delta_msgs.msg import ChessStatus
        from delta_runtime import topics

        got: list[Any] = []
        self.node.create_subscription(ChessStatus, f'{self.ns}/status', got.append,
                                      topics.LATCHED_QOS)
        deadline = time.monotonic() + timeout
        while not got and time.monotonic() < deadline:
            self.rclpy.spin_once(self.node, timeout_sec=0.1)
        if not got:
            raise RuntimeError(f'nothing on {self.ns}/status within {timeout} s (is the '
                               f'chess_planner running?)')
        return got[-1]


def main(argv: Optional[Sequence[str]] = None) -> int:
    """`delta chess new|move|play|press|resign|resume|status`; return the exit code."""
    parser = argparse.ArgumentParser(prog='delta chess', description=__doc__)
    parser.add_argument('--timeout', type=float, default=10.0, help='seconds per request')
    parser.add_argument('--namespace', default=CHESS_NS, help='the chess_planner namespace')
    sub = parser.add_subparsers(dest='command', required=True)
    new = sub.add_parser('new', help='start a new game')
    new.add_argument('--fen', default='', help='starting position (default: the standard one)')
    new.add_argument('--robot-color', choices=('white', 'black', 'both'), default='',
                     help="the robot's side (default: the planner's parameter)")
    new.add_argument('--base', type=float, default=0.0, help='s on each clock (default: the '
                     "planner's parameter)")
    new.add_argument('--inc', type=float, default=-1.0, help='s added per move')
    move = sub.add_parser('move', help='your move, UCI (e7e5) or SAN (e5, Nf3, O-O)')
    move.add_argument('move')
    move.add_argument('--press', action='store_true', help='and press the clock')
    play = sub.add_parser('play', help='simulator: your move made in the simulated world by '
                          "sim_opponent's hand, then your clock pressed")
    play.add_argument('move')
    play.add_argument('--no-press', action='store_true', help='do not press the clock')
    sub.add_parser('press', help='press your clock')
    sub.add_parser('resign', help='resign')
    sub.add_parser('resume', help='go on after a pause (put the piece back first)')
    status = sub.add_parser('status', help='position, clocks, whose turn, last move')
    status.add_argument('--watch', action='store_true', help='print every change (Ctrl-C)')
    args = parser.parse_args(argv)

    from std_srvs.srv import Trigger

    from delta_msgs.srv import ChessNewGame, ChessTypedMove

    client = ChessClient(args.namespace)
    try:
        if args.command == 'status':
            if not args.watch:
                print(format_status(client.status(args.timeout)))
                return 0
            return _watch(client, args.timeout)
        if args.command == 'new':
            res = client.call(ChessNewGame, 'new_game', ChessNewGame.Request(
                fen=args.fen, robot_color=args.robot_color, base_time=args.base,
                increment=args.inc), args.timeout)
        elif args.command == 'move':
            res = client.call(ChessTypedMove, 'move', ChessTypedMove.Request(
                move=args.move, press=args.press), args.timeout)
        elif args.command == 'play':
            res = client.call(ChessTypedMove, 'hand', ChessTypedMove.Request(
                move=args.move, press=not args.no_press), args.timeout)
        else:
            name = {'press': 'press', 'resign': 'resign', 'resume': 'resume'}[args.command]
            res = client.call(Trigger, name, Trigger.Request(), args.timeout)
        refused = not res.success and not res.message.lower().startswith('refused')
        print(('REFUSED: ' if refused else '') + res.message)
        return 0 if res.success else 1
    except RuntimeError as exc:
        print(f'delta chess: {exc}')
        return 2
    except KeyboardInterrupt:
        return 130
    finally:
        client.close()


def _watch(client: ChessClient, timeout: float) -> int:
    from delta_msgs.msg import ChessStatus
    from delta_runtime import topics

    last = ['']

    def show(st: Any) -> None:
        key = (st.state, st.reason, st.fen, st.result)
        if str(key) != last[0]:
            last[0] = str(key)
            print(format_status(st), end='\n\n', flush=True)

    client.node.create_subscription(ChessStatus, f'{client.ns}/status', show,
                                    topics.LATCHED_QOS)
    try:
        while True:
            client.rclpy.spin_once(client.node, timeout_sec=0.2)
    except KeyboardInterrupt:
        return 0
