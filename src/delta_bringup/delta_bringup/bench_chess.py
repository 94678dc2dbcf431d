"""Chess benchmark: the robot's time per move by kind, from the opponent's press to home.

Three games on the simulated chess graph in lockstep (delta_bringup.graph.chess_graph):

* the scripted game delta_chess.script.SPECIAL_MOVES_GAME (the robot, White, makes quiet
  moves, an en passant, castles, captures and promotes with a capture; no engine), with
  the planner's blends (its default);
* the same game rest to rest (chess_planner blend_radius 0, the same limits), to compare
  the robot time per move and the z tracking error near the board (where the height
  schedule softens the gains) of the same moves;
* a game against sim_opponent's Stockfish at skill 1, the robot's moves from Stockfish at
  the planner's defaults (3+2), for `engine_plies` plies: more moves of each kind and the
  engine's think time.

And, without ROS, the planning time of one chess move (`planning`): the planner's side
(plan the motions, the waypoints, the generator's validation with the plan's check, the
clearance check) and the generator's (its validation again, then each run's plan from
the reference), over the robot's moves of the scripted game and of random games.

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
    from delta_msgs.msg import ChessMove, ChessStatus, ControllerState
    from delta_msgs.srv import ChessNewGame
    from delta_runtime import topics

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
    def on_state(m: Any) -> None:
        states.append(m)
        if m.state == 1:                # armed: the tracking error and the gains in force
            track.append((m.z[0] - m.r[0], m.z[1] - m.r[1], m.z[2] - m.r[2], m.gains.kp[2]))

    track: list[tuple[float, float, float, float]] = []
    node.create_subscription(ControllerState, '/delta/controller/state', on_state,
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
        result['tracking'] = tracking(track)
    finally:
        node.destroy_node()
        if own:
            rclpy.try_shutdown()
        result['stopped'] = {k: list(v) for k, v in graph.stop().items()}
    return result


def tracking(samples: list[tuple[float, float, float, float]]) -> dict[str, Any]:
    """Return the tracking error z - r (mm) near the board and overall, per axis.

    Near the board: where the height schedule has softened the gains (kp_z below its
    largest value), as in the game's figure (chess_demo.game_figure).
    """
    import numpy as np

    if not samples:
        return {'samples': 0}
    a = np.array(samples)
    e, kp = 1e3 * a[:, :3], a[:, 3]
    near = kp < 0.99 * kp.max()

    def stats(mask: Any) -> dict[str, Any]:
        sel = e[mask]
        if not sel.size:
            return {'samples': 0}
        return {'samples': int(mask.sum()), 'rms_mm': np.sqrt(np.mean(sel ** 2, axis=0)).tolist(),
                'max_mm': np.max(np.abs(sel), axis=0).tolist()}

    return {'samples': int(len(a)), 'near_board': stats(near), 'all': stats(np.ones(len(a),
                                                                                   bool))}


def planning(repeats: int = 3, random_games: int = 2, plies: int = 60,
             seed: int = 5) -> dict[str, Any]:
    """Time the planning of one robot move (ms; median, p99), three ways.

    Blended, rest to rest, and at the human_present speed caps (a person at the board:
    chess_planner's default).

    Moves: the robot's of SPECIAL_MOVES_GAME and every move of `random_games` random
    games of `plies` plies, each planned `repeats` times from home. planner: plan_move,
    move_waypoints, validate_waypoints (the generator's validation: reach, ruckig, blends,
    the plan's check at the loop period) and check_clearance; generator: validate_goal
    again (it validates every goal it accepts) and run_of for each run (the validated
    plan's run: the reference is where it starts).
    """
    import random
    import time as clock

    import chess
    import numpy as np

    from delta_chess.board import BoardGeometry
    from delta_chess.motions import (
        check_clearance,
        human_present_limits,
        Ledger,
        MotionLimits,
        move_waypoints,
        plan_move,
        PlanError,
        validate_waypoints,
    )
    from delta_chess.script import SPECIAL_MOVES_GAME
    from delta_control.generator_core import GoalLimits, run_of, validate_goal
    from delta_control.model import DeltaParams

    geometry, params = BoardGeometry(), DeltaParams()
    limits = GoalLimits(1.0, 10.0, 200.0, 2.0, 20.0, 500.0)
    positions: list[tuple[chess.Board, chess.Move, Ledger]] = []
    board, ledger = chess.Board(), Ledger.initial(geometry)
    for k, uci in enumerate(SPECIAL_MOVES_GAME.split()):
        move = chess.Move.from_uci(uci)
        if k % 2 == 0:
            positions.append((board.copy(), move, ledger))
        ledger = plan_move(board, move, geometry, ledger).ledger_after
        board.push(move)
    rng = random.Random(seed)
    for _ in range(random_games):
        board, ledger = chess.Board(), Ledger.initial(geometry)
        for _ in range(plies):
            moves = sorted(board.legal_moves, key=lambda m: m.uci())
            if not moves:
                break
            move = rng.choice(moves)
            try:
                plan = plan_move(board, move, geometry, ledger)
            except PlanError:
                continue
            positions.append((board.copy(), move, ledger))
            ledger = plan.ledger_after
            board.push(move)
    out: dict[str, Any] = {'moves': len(positions), 'repeats': repeats}
    # human_present: the default of a real game (a person at the board), planned only.
    for name, motion_limits in (('blended', MotionLimits()),
                                ('rest_to_rest', MotionLimits(blend_radius=0.0)),
                                ('human_present', human_present_limits(MotionLimits(),
                                                                       geometry))):
        side: dict[str, list[float]] = {'planner_ms': [], 'generator_ms': [], 'total_ms': []}
        durations = []
        for _ in range(repeats):
            for board, move, ledger in positions:
                t0 = clock.perf_counter()
                plan = plan_move(board, move, geometry, ledger)
                path = move_waypoints(plan, geometry, motion_limits)
                goal = validate_waypoints(geometry.home, path, limits)
                check_clearance(goal.plan, path, plan.motions, geometry)
                t1 = clock.perf_counter()
                again = validate_goal(geometry.home, [w.request for w in path], limits, params)
                for first, last in again.plan.runs():
                    run_of(again, first, last, again.plan.segments[first].start_position,
                           limits.default, params)
                t2 = clock.perf_counter()
                side['planner_ms'].append(1e3 * (t1 - t0))
                side['generator_ms'].append(1e3 * (t2 - t1))
                side['total_ms'].append(1e3 * (t2 - t0))
                durations.append(goal.plan.duration)
        out[name] = {key: {'median': float(np.median(v)), 'p99': float(np.percentile(v, 99)),
                           'max': float(np.max(v))} for key, v in side.items()}
        out[name]['planned_s_median'] = float(np.median(durations))
    return out


def compare(blended: list[dict[str, Any]], rest: list[dict[str, Any]]) -> dict[str, Any]:
    """Return per kind the medians of the robot time (search apart), blended vs rest to rest.

    The two lists are the same moves (the scripted game twice); reduction: 1 - blended /
    rest of the medians.
    """
    out: dict[str, Any] = {}
    for kind in sorted({r['kind'] for r in blended} | {r['kind'] for r in rest}):
        a = [r['robot_s'] - r['think_s'] for r in blended if r['kind'] == kind]
        b = [r['robot_s'] - r['think_s'] for r in rest if r['kind'] == kind]
        if a and b:
            ma, mb = statistics.median(a), statistics.median(b)
            out[kind] = {'n': len(a), 'blended_s': ma, 'rest_to_rest_s': mb,
                         'reduction': 1.0 - ma / mb}
    return out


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
    script_planner = {'move_source': 'world', 'robot_script': SPECIAL_MOVES_GAME,
                      'autostart': False, 'base_time': 3600.0}
    script_opponent = {'script': SPECIAL_MOVES_GAME, 'engine_path': '',
                       'large_offset_probability': 0.0, 'move_delay': 0.2, 'seed': 3}
    scripted = play(out, 'scripted',
                    {**script_planner, 'pgn_file': str(out / 'bench_scripted.pgn')},
                    script_opponent, plies, 900.0)
    rest = play(out, 'scripted_rest',
                {**script_planner, 'blend_radius': 0.0,
                 'pgn_file': str(out / 'bench_scripted_rest.pgn')},
                script_opponent, plies, 900.0)
    engine = play(out, 'engine',
                  {'move_source': 'world', 'autostart': False,
                   'pgn_file': str(out / 'bench_engine.pgn')},
                  {'skill_level': 1, 'think_time': 0.1, 'large_offset_probability': 0.0,
                   'move_delay': 0.2, 'seed': 4},
                  engine_plies, 900.0)
    rows = scripted.get('moves', []) + engine.get('moves', [])
    results.update({'scripted': scripted, 'scripted_rest': rest, 'engine': engine,
                    'summary': summarize(rows),
                    'blends': compare(scripted.get('moves', []), rest.get('moves', [])),
                    'planning': planning(), 'machine_after': machine_load()})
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
    print('  the scripted game blended vs rest to rest (same moves, same limits), robot s '
          'less think, medians:')
    for kind, c in results.get('blends', {}).items():
        target = ' (target >= 25 %)' if kind == 'quiet' else ''
        print(f'    {kind:10s} {c["n"]:2d}  {c["blended_s"]:5.2f} vs {c["rest_to_rest_s"]:5.2f} s:'
              f' {100.0 * c["reduction"]:4.1f} % shorter{target}')
    for name in ('scripted', 'scripted_rest'):
        near = results.get(name, {}).get('tracking', {}).get('near_board', {})
        if near.get('samples'):
            print(f'    z tracking error near the board, {name}: RMS {near["rms_mm"][2]:.3f} mm,'
                  f' max {near["max_mm"][2]:.3f} mm ({near["samples"]} samples)')
    plan = results.get('planning', {})
    for name in ('blended', 'rest_to_rest', 'human_present'):
        if name in plan:
            t = plan[name]['total_ms']
            print(f'  planning one move ({plan["moves"]} moves x {plan["repeats"]}), {name}: '
                  f'median {t["median"]:.1f} ms, p99 {t["p99"]:.1f} ms (planner '
                  f'{plan[name]["planner_ms"]["median"]:.1f}, generator '
                  f'{plan[name]["generator_ms"]["median"]:.1f} ms median); planned move '
                  f'{plan[name]["planned_s_median"]:.2f} s median')
