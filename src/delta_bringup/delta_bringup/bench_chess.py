"""Chess benchmark: the robot's time per move by kind, from the opponent's press to home.

Two games on the simulated chess graph in lockstep (delta_bringup.graph.chess_graph):

* the scripted game delta_chess.script.SPECIAL_MOVES_GAME (the robot, White, makes quiet
  moves, an en passant, castles, captures and promotes with a capture; no engine);
* a game against sim_opponent's Stockfish at skill 1, the robot's moves from Stockfish at
  the planner's defaults (3+2), for `engine_plies` plies: more moves of each kind and the
  engine's think time.

Per robot move: robot time (its clock's time for the move, hardware time: from the
opponent's press until the robot is home and presses) less the engine's search, its
execution (from the chosen move until home), the search apart, and wall time (from the
status that shows the robot's clock running to the move's message; moves without a
search). Medians and maxima per kind; the targets of issue 15 at the default limits: a
quiet move within 3.0 s of robot time, a capture within 5.0 s (rest-to-rest at every
waypoint). In lockstep the hardware clock runs at the simulation's speed (about 1.5-2x
real time here), so the wall-clock latencies between segments count that much more in
robot time than on the robot.
"""

from __future__ import annotations

import json
from pathlib import Path
import statistics
import time
from typing import Any, Optional

from delta_bringup.bench import machine_load

TARGETS = {'quiet': 3.0, 'capture': 5.0}
"""Robot time targets per kind, s."""


def play(out: Path, name: str, planner: dict[str, object], opponent: dict[str, object],
         plies: int, timeout: float, extra: Optional[dict[str, dict[str, object]]] = None
         ) -> dict[str, Any]:
    """Play one game on the graph until `plies` plies (or its end); return the robot's moves."""
    import rclpy
    from rclpy.node import Node

    from delta_bringup.graph import chess_graph, Graph
    from delta_bringup.ops import OperatorNode
    from delta_control import topics
    from delta_msgs.msg import ChessMove, ChessStatus, ControllerState
    from delta_msgs.srv import ChessNewGame

    extra = {'sim_hardware': {'lockstep_timeout': 0.2, 'piece_offset_seed': 1},
             **(extra or {})}
    graph = Graph(chess_graph('lockstep', planner, opponent, extra), out / f'logs_{name}')
    own = not rclpy.ok()
    if own:
        rclpy.init()
    node = Node(f'bench_chess_{name}', namespace='delta')
    status: list[Any] = []
    moves: list[tuple[float, Any]] = []
    states: list[Any] = []
    clock_starts: list[float] = []
    robot_color = str(planner.get('robot_color', 'white'))

    def on_status(msg: Any) -> None:
        prev = status[-1] if status else None
        status.append(msg)
        if msg.clock_running == robot_color and (prev is None or
                                                 prev.clock_running != robot_color):
            clock_starts.append(time.monotonic())

    node.create_subscription(ChessStatus, '/chess/status', on_status, topics.LATCHED_QOS)
    node.create_subscription(ChessMove, '/chess/move',
                             lambda m: moves.append((time.monotonic(), m)), topics.STATUS_QOS)
    node.create_subscription(ControllerState, '/delta/controller/state', states.append,
                             topics.DIAGNOSTIC_QOS)
    result: dict[str, Any] = {'plies_wanted': plies}
    try:
        graph.start()

        def spin(seconds: float) -> None:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                rclpy.spin_once(node, timeout_sec=0.02)

        deadline = time.monotonic() + 120.0
        while not (states and status) and time.monotonic() < deadline:
            spin(0.1)
            if graph.dead():
                raise RuntimeError(f'{graph.dead()[0].name} exited: '
                                   f'{graph.tail(graph.dead()[0].name)}')
        ops = OperatorNode(node=node)
        for target in ('controller', 'hardware'):
            ok, message = ops.set_mode(target, 1, 10.0)
            if not ok:
                raise RuntimeError(f'arm {target}: {message}')
        spin(0.3)
        client = node.create_client(ChessNewGame, '/chess/new_game')
        client.wait_for_service(timeout_sec=20.0)
        future = client.call_async(ChessNewGame.Request(increment=-1.0))
        rclpy.spin_until_future_complete(node, future, timeout_sec=20.0)
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            spin(0.2)
            st = status[-1]
            if st.ply >= plies or st.state in ('paused', 'over') or graph.dead():
                break
        st = status[-1]
        result.update({'plies': int(st.ply), 'state': st.state, 'reason': st.reason,
                       'fen': st.fen, 'wall_s': time.monotonic() - t0})
        rows = []
        for wall, m in moves:
            if not m.by_robot:
                continue
            before = [t for t in clock_starts if t <= wall]
            start = before[-1] if before else None
            rows.append({'ply': int(m.ply), 'san': m.san, 'kind': m.kind,
                         'robot_s': m.clock_time, 'think_s': m.think_time,
                         'execution_s': m.execution_time,
                         'wall_s': wall - start if start is not None else None})
        result['moves'] = rows
    finally:
        node.destroy_node()
        if own:
            rclpy.try_shutdown()
        result['stopped'] = {k: list(v) for k, v in graph.stop().items()}
    return result


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Return medians and maxima per kind, the engine's think time apart.

    moving_s: the robot's clock for the move less the engine's search (reading the move,
    planning, executing, home), the figure the targets are for; execution_s: from the
    chosen move until home; wall_s: press to the move's message, for moves without a
    search (the scripted game's); think: the searches, apart.
    """
    out: dict[str, Any] = {}
    for r in rows:
        r['moving_s'] = r['robot_s'] - r['think_s']
    for kind in sorted({r['kind'] for r in rows}):
        sel = [r for r in rows if r['kind'] == kind]
        entry: dict[str, Any] = {'n': len(sel)}
        for key in ('moving_s', 'execution_s', 'robot_s', 'wall_s'):
            vals = [r[key] for r in sel if r[key] is not None and
                    (key != 'wall_s' or r['think_s'] == 0.0)]
            if vals:
                entry[key] = {'median': statistics.median(vals), 'max': max(vals),
                              'n': len(vals)}
        target = TARGETS.get(kind)
        if target is not None and 'moving_s' in entry:
            entry['target_s'] = target
            entry['meets_target'] = entry['moving_s']['max'] <= target
        out[kind] = entry
    thinks = [r['think_s'] for r in rows if r['think_s'] > 0.0]
    if thinks:
        out['think'] = {'n': len(thinks), 'median': statistics.median(thinks),
                        'max': max(thinks)}
    return out


def run(out: Path, engine_plies: int = 40) -> dict[str, Any]:
    """Run both games; print the table; return the results (the JSON of `delta bench`)."""
    from delta_chess.script import SPECIAL_MOVES_GAME

    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, Any] = {'machine_before': machine_load()}
    plies = len(SPECIAL_MOVES_GAME.split())
    scripted = play(out, 'scripted',
                    {'move_source': 'world', 'robot_script': SPECIAL_MOVES_GAME,
                     'autostart': False, 'base_time': 3600.0,
                     'pgn_file': str(out / 'bench_scripted.pgn')},
                    {'script': SPECIAL_MOVES_GAME, 'engine_path': '',
                     'large_offset_probability': 0.0, 'move_delay': 0.2, 'seed': 3},
                    plies, 900.0)
    engine = play(out, 'engine',
                  {'move_source': 'world', 'autostart': False,
                   'pgn_file': str(out / 'bench_engine.pgn')},
                  {'skill_level': 1, 'think_time': 0.1, 'large_offset_probability': 0.0,
                   'move_delay': 0.2, 'seed': 4},
                  engine_plies, 900.0)
    rows = scripted.get('moves', []) + engine.get('moves', [])
    results.update({'scripted': scripted, 'engine': engine, 'summary': summarize(rows),
                    'machine_after': machine_load()})
    print_table(results)
    (out / 'chess.json').write_text(json.dumps(results, indent=2))
    return results


def print_table(results: dict[str, Any]) -> None:
    """Print the summary as a table."""
    for name in ('scripted', 'engine'):
        g = results.get(name, {})
        print(f'  {name} game: {g.get("plies")} plies ({g.get("state")}: '
              f'{g.get("reason", "")[:80]}), {g.get("wall_s", 0.0):.0f} s wall')
    print('  kind        n  robot s less think   execution s    wall s (no search)  target')
    print('                 median / max         median / max   median / max')
    for kind, e in results['summary'].items():
        if kind == 'think':
            continue
        r, x, w = e.get('moving_s', {}), e.get('execution_s', {}), e.get('wall_s', {})
        target = f'<= {e["target_s"]:.1f} s: {"met" if e["meets_target"] else "NOT met"}' \
            if 'target_s' in e else ''
        wall = f'{w["median"]:5.2f} / {w["max"]:5.2f}' if w else '     -       '
        print(f'  {kind:10s} {e["n"]:2d}  {r.get("median", 0):6.2f} / {r.get("max", 0):5.2f}'
              f'        {x.get("median", 0):5.2f} / {x.get("max", 0):5.2f}'
              f'   {wall}        {target}')
    think = results['summary'].get('think')
    if think:
        print(f'  engine think (apart): {think["n"]} searches, median {think["median"]:.2f} s, '
              f'max {think["max"]:.2f} s of robot time')
