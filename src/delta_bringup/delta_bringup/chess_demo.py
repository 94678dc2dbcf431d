"""`delta demo chess`: a game of speed chess on the simulator, the camera in the loop.

Starts the whole simulated graph as separate processes (sim_hardware with the chess set,
impedance_controller, trajectory_generator, chess_planner, sim_opponent, sim_camera,
board_reader and the bag recorder), arms the robot and plays a game: the robot (Stockfish,
a short think) against the simulated opponent (Stockfish at a low skill, its moves made by
a hand in the simulated world), the opponent's moves read by the camera
(`move_source: vision`), to the end of the game or a ply cap. Each move is printed as it is
made; at the end the folder `--out` holds the MCAP bag of the game, its PGN with clock
comments, `summary.json` and the paper's Fig. 9 for this game (`game_z.png`).

With `--self-play` the robot plays both sides (no opponent, no camera), as in the paper's
Fig. 9. Anything that goes wrong (a grasp that failed twice, a reading refused for long, a
node that dies, the wall-clock limit) ends the demo with a message naming it and exit 1;
the bag and the PGN so far are kept.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path
import re
import sys
import tempfile
import time
from typing import Any, Optional

import chess

DEFAULT_PLIES = 150
"""Ply cap of the default game: a game seldom lasts longer, and 150 plies take about 6
minutes of wall time on a 2-core machine in lockstep (2.3 s a ply measured; README)."""

BAG_TOPICS = (
    '/delta/hardware/state', '/delta/controller/state', '/delta/world/state',
    '/delta/camera/color/image_raw/compressed', '/chess/board', '/chess/move', '/chess/status',
    '/chess/observed',
)
"""What the demo's bag holds: the loop, the world, the camera at a reduced rate (JPEG), the
game and the board reader's observations."""

CAMERA_RECORD_HZ = 1.0
"""Compressed camera frames in the bag, per second of simulated time."""

HAND_LARGE_OFFSET = 0.005
"""The simulated hand's careless put-downs reach this far from a square's centre (m): the
demo holds every piece to 5 mm at the end, and a person's 8 mm (the node's default) is not
the robot's error."""


@dataclasses.dataclass
class DemoSettings:
    """What the command line chose."""

    mode: str = 'lockstep'
    plies: int = DEFAULT_PLIES
    self_play: bool = False
    seed: int = 1
    think: float = 0.5
    opponent_skill: int = 1
    pause_timeout: float = 60.0
    reading_timeout: float = 90.0
    timeout: float = 900.0
    fifo: int = 0
    script: str = ''
    """UCI moves both sides play while the game follows them (then the engines)."""
    supervisor: bool = False
    """Run collision_supervisor in the graph (its verdict goes into the summary)."""
    human_present: bool = False
    """Play at the speeds for a person at the board (chess_planner human_present): no
    person reaches into the simulated board, so the demo plays at full speed unless asked."""


def graph_specs(s: DemoSettings, out: Path) -> list[Any]:
    """Return the demo's node graph (delta_bringup.graph NodeSpecs)."""
    from delta_bringup.graph import chess_graph, NodeSpec, with_fifo

    planner: dict[str, object] = {
        'autostart': False, 'robot_color': 'both' if s.self_play else 'white',
        'move_source': 'world' if s.self_play else 'vision',
        'pgn_file': str(out / 'game.pgn'), 'max_think': s.think, 'max_plies': s.plies,
        'min_think': min(0.1, s.think), 'robot_script': s.script,
        'human_present': s.human_present,
    }
    opponent: Optional[dict[str, object]] = None if s.self_play else {
        'color': 'black', 'skill_level': s.opponent_skill, 'seed': s.seed,
        'script': s.script, 'large_offset': HAND_LARGE_OFFSET, 'wait_for_reader': True}
    specs = chess_graph(s.mode, planner, opponent, {
        'sim_hardware': {'lockstep_timeout': 0.2, 'piece_offset_seed': s.seed,
                         'stats_file': str(out / 'sim_timing.json')}}, s.supervisor)
    if not s.self_play:
        specs += [
            NodeSpec('delta_vision', 'sim_camera', {'compressed_rate': CAMERA_RECORD_HZ,
                                                   'seed': s.seed}),
            NodeSpec('delta_vision', 'board_reader', {}),
        ]
    specs.append(NodeSpec('delta_bringup', 'bag_recorder', {
        'output': str(out / 'game.mcap'), 'overwrite': True,
        'topics': [t for t in BAG_TOPICS if not (s.self_play and 'camera' in t)]}))
    return with_fifo(specs, s.fifo)


class DemoView:
    """The demo process's view of the game: the chess topics, the world, the controller."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.node import Node

        from delta_msgs.msg import (
            BoardObservation,
            ChessMove,
            ChessStatus,
            ControllerState,
            WorldState,
        )
        from delta_runtime import topics

        self.rclpy = rclpy
        rclpy.init()
        self.node = Node('delta_chess_demo', namespace='delta')
        self.status: Optional[Any] = None
        self.moves: list[Any] = []
        self.new_moves: list[Any] = []
        self.world: Optional[Any] = None
        self.state: Optional[Any] = None
        self.observations: dict[str, int] = {}
        """Non-ok statuses of the board reader's observations, counted by 'status: reason'."""
        self.observed = 0
        self.single_image = 0
        """Observations of a move read with no before image (the opponent beat the camera)."""
        self.collision: Optional[Any] = None
        """The last collision/status (collision_supervisor), None without one."""
        n = self.node
        from diagnostic_msgs.msg import DiagnosticStatus
        n.create_subscription(DiagnosticStatus, topics.COLLISION_STATUS, self._on_collision,
                              topics.LATCHED_QOS)
        n.create_subscription(ChessStatus, '/chess/status', self._on_status,
                              topics.LATCHED_QOS)
        n.create_subscription(ChessMove, '/chess/move', self._on_move, topics.STATUS_QOS)
        n.create_subscription(WorldState, topics.WORLD_STATE, self._on_world,
                              topics.STATUS_QOS)
        n.create_subscription(ControllerState, topics.CONTROLLER_STATE, self._on_state,
                              topics.DIAGNOSTIC_QOS)
        from rclpy.qos import qos_profile_sensor_data
        n.create_subscription(BoardObservation, '/chess/observed', self._on_observed,
                              qos_profile_sensor_data)

    def _on_status(self, msg: Any) -> None:
        self.status = msg

    def _on_collision(self, msg: Any) -> None:
        self.collision = msg

    def _on_move(self, msg: Any) -> None:
        self.moves.append(msg)
        self.new_moves.append(msg)

    def _on_world(self, msg: Any) -> None:
        self.world = msg

    def _on_state(self, msg: Any) -> None:
        self.state = msg

    def _on_observed(self, msg: Any) -> None:
        self.observed += 1
        if 'single image' in msg.reason or 'without a before image' in msg.reason:
            self.single_image += 1
        if msg.status not in ('ok', 'no_change'):
            # counted by status and reason, its numbers left out ('changed by # grey levels')
            key = f'{msg.status}: ' + re.sub(r'(?<![a-h])\d+(\.\d+)?', '#', msg.reason)[:120]
            self.observations[key] = self.observations.get(key, 0) + 1

    def spin_for(self, seconds: float) -> None:
        """Spin the node for a while (wall clock)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.rclpy.spin_once(self.node, timeout_sec=0.02)

    def wait(self, predicate: Any, timeout: float, what: str, graph: Any) -> None:
        """Spin until predicate(); RuntimeError naming what (or a dead node) after timeout."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if predicate():
                return
            self.rclpy.spin_once(self.node, timeout_sec=0.05)
            dead_nodes(graph)
        raise RuntimeError(f'timed out after {timeout:.0f} s waiting for {what}')

    def call(self, srv_type: Any, name: str, request: Any, timeout: float = 20.0) -> Any:
        """Call a service; RuntimeError if it is not there or does not answer."""
        client = self.node.create_client(srv_type, name)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise RuntimeError(f'no service {name}')
            future = client.call_async(request)
            end = time.monotonic() + timeout
            while not future.done():
                if time.monotonic() > end:
                    raise RuntimeError(f'{name} did not answer in {timeout:.0f} s')
                self.rclpy.spin_once(self.node, timeout_sec=0.05)
            return future.result()
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        """Destroy the node and shut rclpy down."""
        self.node.destroy_node()
        self.rclpy.try_shutdown()


def dead_nodes(graph: Any) -> None:
    """Raise RuntimeError naming a node of the graph that has exited."""
    dead = graph.dead()
    if dead:
        n = dead[0]
        raise RuntimeError(f'{n.name} exited with code {n.popen.returncode}:\n'
                           f'{graph.tail(n.name, 1500)}')


def clock_text(seconds: float) -> str:
    """Return a chess clock reading, m:ss.s."""
    seconds = max(0.0, seconds)
    return f'{int(seconds // 60)}:{seconds % 60:04.1f}'


def move_line(m: Any) -> str:
    """Return the line printed for one move."""
    who = 'robot' if m.by_robot else 'opponent'
    timing = (f'think {m.think_time:5.2f} s  execution {m.execution_time:5.2f} s'
              if m.by_robot else f'{"":12s}  clock used {m.clock_time:5.2f} s')
    retry = f'  ({m.grasp_retries} grasp retried)' if m.grasp_retries else ''
    return (f'{m.ply:4d}  {m.san:8s} {m.side:5s} {who:8s} {m.kind:10s} {timing}  '
            f'clocks {clock_text(m.white_clock)} / {clock_text(m.black_clock)}{retry}')


def placement_errors(before_fen: str, move: Any, world: Any, ledger_before: str,
                     ledger_after: str) -> dict[str, float]:
    """Return the robot's placements of one move and their errors from the centres (m).

    The squares the move filled or changed and the slots it filled, read from the world as
    it stands after the move (delta_chess.reading.check_world's distances).
    """
    from delta_chess.board import BoardGeometry
    from delta_chess.reading import check_world, pieces_from_world

    before = chess.Board(before_fen)
    after = chess.Board(move.fen_after)
    check = check_world(after, pieces_from_world(world.objects), BoardGeometry(),
                        [tuple(i.split(':')) for i in ledger_after.split()])
    changed = [chess.square_name(sq) for sq in chess.SQUARES
               if after.piece_at(sq) is not None and after.piece_at(sq) != before.piece_at(sq)]
    filled = set(ledger_after.split()) - set(ledger_before.split())
    names = changed + [f'slot {i.split(":")[0]}' for i in sorted(filled)]
    return {n: check.errors[n] for n in names if n in check.errors}


def run_game(view: DemoView, graph: Any, s: DemoSettings, t_start: float,
             summary: dict[str, Any]) -> None:
    """Arm, start the game and follow it to its end or the ply cap; fill summary."""
    from delta_bringup.ops import OperatorNode
    from delta_msgs.srv import ChessNewGame

    view.wait(lambda: view.state is not None and view.world is not None
              and view.status is not None, 180.0,
              'the simulator, the controller and the chess planner to start', graph)
    ops = OperatorNode(node=view.node)
    for target in ('controller', 'hardware'):
        ok, message = ops.set_mode(target, 1, 10.0)
        print(f'  arm {target}: {message}', flush=True)
        if not ok:
            raise RuntimeError(f'could not arm the {target}: {message}')
    view.wait(lambda: view.state is not None and view.state.state == 1, 10.0,
              'controller/state to report ARMED', graph)
    res = view.call(ChessNewGame, '/chess/new_game', ChessNewGame.Request(
        fen='', robot_color='both' if s.self_play else '', base_time=0.0, increment=-1.0))
    if not res.success:
        raise RuntimeError(f'new game refused: {res.message}')
    print(f'  {res.message}', flush=True)
    print(f'\n{"ply":>4s}  {"move":8s} {"side":5s} {"by":8s} {"kind":10s} timing'
          f'{"":38s} clocks white / black', flush=True)
    fen, ledger = chess.STARTING_FEN, view.status.ledger if view.status else ''
    paused_since: Optional[float] = None
    reading_since: Optional[float] = None
    records: list[dict[str, Any]] = []
    summary['moves'] = records
    while True:
        view.rclpy.spin_once(view.node, timeout_sec=0.05)
        dead_nodes(graph)
        now = time.monotonic()
        if now - t_start > s.timeout:
            raise RuntimeError(f'the demo took longer than --timeout {s.timeout:.0f} s')
        st = view.status
        for m in view.new_moves:
            print(move_line(m), flush=True)
            rec: dict[str, Any] = {
                'ply': m.ply, 'san': m.san, 'uci': m.uci, 'side': m.side,
                'by_robot': m.by_robot, 'kind': m.kind, 'think_time_s': m.think_time,
                'execution_time_s': m.execution_time, 'clock_time_s': m.clock_time,
                'robot_time_s': m.clock_time - m.think_time if m.by_robot else 0.0,
                'white_clock_s': m.white_clock, 'black_clock_s': m.black_clock,
                'grasp_retries': m.grasp_retries}
            records.append(rec)
            if m.by_robot:
                # the world as it stands once the robot is home (world/state at 30 Hz)
                view.spin_for(0.3)
                led_after = view.status.ledger if view.status else ledger
                rec['placement_error_mm'] = {k: 1e3 * v for k, v in placement_errors(
                    fen, m, view.world, ledger, led_after).items()}
                ledger = led_after
            fen = m.fen_after
        view.new_moves.clear()
        if st is None:
            continue
        if st.state in ('over', 'stopped') and len(records) >= st.ply:
            summary['end'] = st.reason
            return
        paused_since = _overdue(st.state == 'paused', paused_since, now, s.pause_timeout,
                                f'the game paused for more than {s.pause_timeout:.0f} s: '
                                f'{st.reason}')
        reading_since = _overdue(st.state == 'reading', reading_since, now, s.reading_timeout,
                                 f"the opponent's move was not read in "
                                 f'{s.reading_timeout:.0f} s: {st.reason}')


def _overdue(active: bool, since: Optional[float], now: float, limit: float,
             message: str) -> Optional[float]:
    """Return when a state began (None when not in it); RuntimeError(message) past limit s."""
    if not active:
        return None
    since = since or now
    if now - since > limit:
        raise RuntimeError(message)
    return since


def final_check(view: DemoView) -> dict[str, Any]:
    """Hold the world to the final position and ledger (every piece within 5 mm, none lying)."""
    from delta_chess.board import BoardGeometry
    from delta_chess.reading import check_world, pieces_from_world

    st = view.status
    if st is None or view.world is None:
        return {'ok': False, 'problems': ['no chess status or world state']}
    check = check_world(chess.Board(st.fen), pieces_from_world(view.world.objects),
                        BoardGeometry(), [tuple(i.split(':')) for i in st.ledger.split()])
    return {'ok': check.ok, 'problems': list(check.problems), 'fen': st.fen,
            'ledger': st.ledger, 'worst_mm': 1e3 * check.worst}


def per_kind(records: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Robot time (clock press to home, the search apart) per move kind: median and max."""
    import statistics

    kinds: dict[str, list[float]] = {}
    for r in records:
        if r['by_robot']:
            kinds.setdefault(r['kind'], []).append(r['robot_time_s'])
    return {k: {'moves': len(v), 'median_s': statistics.median(v), 'max_s': max(v)}
            for k, v in sorted(kinds.items())}


def bag_report(path: Path) -> dict[str, Any]:
    """Open the bag; return its counts per topic and the moves it holds (UCI, in order)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    counts: dict[str, int] = {}
    moves: list[str] = []
    with open(path, 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=['/chess/move']):
            moves.append(msg.uci)
        summary = reader.get_summary()
        if summary is not None:
            for cid, n in summary.statistics.channel_message_counts.items():
                counts[summary.channels[cid].topic] = n
    return {'file': str(path), 'bytes': path.stat().st_size, 'messages': counts,
            'moves': moves}


def game_figure(bag: Path, png: Path) -> dict[str, Any]:
    """Draw Fig. 9 of the paper for this game from the bag's controller/state; return stats.

    Top: the gripper's z1, z2, z3 (x, y, height) and their references against time; below:
    the tracking error, with the time the height schedule softened the gains (kp_z below its
    travel value) shaded.
    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    import numpy as np

    from delta_bringup.experiments.plots import _pyplot, _save

    t, z, r, kp = [], [], [], []
    with open(bag, 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, _, _, m in reader.iter_decoded_messages(topics=['/delta/controller/state']):
            if m.state != 1:            # armed only
                continue
            t.append(m.stamp.sec + 1e-9 * m.stamp.nanosec)
            z.append(list(m.z))
            r.append(list(m.r))
            kp.append(m.gains.kp[2])
    if not t:
        return {'samples': 0}
    ta, za, ra, kpa = np.array(t), np.array(z), np.array(r), np.array(kp)
    ta -= ta[0]
    soft = kpa < 0.99 * kpa.max()
    e = za - ra
    plt = _pyplot()
    fig, (ax, ax_e) = plt.subplots(2, 1, sharex=True, figsize=(11.0, 7.0),
                                   gridspec_kw={'height_ratios': [2, 1]})
    names, colors = ('z1', 'z2', 'z3'), ('tab:blue', 'tab:orange', 'tab:green')
    for i in range(3):
        ax.plot(ta, 1e3 * ra[:, i], color=colors[i], linestyle='--', linewidth=0.8,
                label=f'{names[i]} reference')
        ax.plot(ta, 1e3 * za[:, i], color=colors[i], linewidth=0.8, label=f'{names[i]} actual')
        ax_e.plot(ta, 1e3 * e[:, i], color=colors[i], linewidth=0.8, label=f'{names[i]} error')
    lo, hi = ax_e.get_ylim()
    ax_e.fill_between(ta, lo, hi, where=soft, color='0.85', step='mid',
                      label='gains softened near the board (kp_z below travel)')
    ax_e.set_ylim(lo, hi)
    ax.set_ylabel('gripper position (mm, delta_base, z down)')
    ax_e.set_ylabel('tracking error z - r (mm)')
    ax_e.set_xlabel('hardware time (s)')
    ax.set_title('The game: gripper position and tracking error (paper Fig. 9)')
    for a in (ax, ax_e):
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7, ncol=3, loc='upper right')
    _save(fig, png)

    def rms(mask: Any) -> list[float]:
        sel = e[mask]
        return (1e3 * np.sqrt(np.mean(sel ** 2, axis=0))).tolist() if sel.size else []

    return {'samples': int(len(ta)), 'duration_s': float(ta[-1]),
            'z_error_rms_mm': rms(np.ones(len(ta), dtype=bool)), 'near_board_rms_mm': rms(soft),
            'travel_rms_mm': rms(~soft), 'max_error_mm': (1e3 * np.abs(e).max(axis=0)).tolist()}


def main(argv: Optional[list[str]] = None) -> int:
    """Run the chess demo; return 0 when the game was played and the world matches it."""
    from delta_bringup.graph import Graph

    p = argparse.ArgumentParser(prog='delta demo chess', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--mode', choices=('lockstep', 'realtime'), default='lockstep',
                   help='simulator clock (default: %(default)s, deterministic)')
    p.add_argument('--plies', type=int, default=DEFAULT_PLIES,
                   help='stop after this many plies if the game has not ended (default: '
                   '%(default)s)')
    p.add_argument('--self-play', action='store_true',
                   help='the robot plays both sides (no opponent, no camera)')
    p.add_argument('--seed', type=int, default=1, help="pieces' offsets, opponent, camera "
                   'noise (default: %(default)s)')
    p.add_argument('--think', type=float, default=0.5,
                   help="the robot's longest engine search per move, s (default: %(default)s)")
    p.add_argument('--opponent-skill', type=int, default=1,
                   help="the simulated opponent's Stockfish Skill Level 0-20 (default: "
                   '%(default)s)')
    p.add_argument('--script', default='', metavar='UCI',
                   help='moves both sides play while the game follows them, as UCI words '
                   "('e2e4 e7e5 ...'; then the engines)")
    p.add_argument('--out', type=Path, default=None,
                   help='output folder (default: a new temp folder, printed)')
    p.add_argument('--timeout', type=float, default=900.0, help='wall-clock limit, s')
    p.add_argument('--fifo', type=int, default=0, metavar='PRIORITY',
                   help='sim_hardware and impedance_controller under SCHED_FIFO (0: off)')
    p.add_argument('--supervisor', action='store_true',
                   help='run collision_supervisor too; its verdict (a collision pauses the '
                   'game) and counts go into the summary')
    p.add_argument('--human-present', action='store_true',
                   help='move at the speeds for a person at the board (chess_planner '
                   'human_present; ISO/TS 15066 hand model): slower moves')
    a = p.parse_args(argv)
    if a.plies < 1:
        p.error(f'--plies {a.plies}: must be >= 1')
    if not 0.05 <= a.think <= 30.0:
        p.error(f'--think {a.think}: must be in [0.05, 30] s')
    if not 0 <= a.opponent_skill <= 20:
        p.error(f'--opponent-skill {a.opponent_skill}: must be in 0..20')
    if not 0 <= a.fifo <= 99:
        p.error(f'--fifo {a.fifo}: the priority must be 0..99')
    if a.script:
        from delta_chess.script import Script, ScriptError

        try:
            Script.parse(a.script)
        except ScriptError as exc:
            p.error(f'--script: {exc}')
    s = DemoSettings(mode=a.mode, plies=a.plies, self_play=a.self_play, seed=a.seed,
                     think=a.think, opponent_skill=a.opponent_skill, timeout=a.timeout,
                     fifo=a.fifo, script=a.script, supervisor=a.supervisor,
                     human_present=a.human_present)
    out = a.out or Path(tempfile.mkdtemp(prefix='delta_chess_demo_'))
    out.mkdir(parents=True, exist_ok=True)
    graph = Graph(graph_specs(s, out), out / 'logs')
    what = 'self-play' if s.self_play else 'robot (white) against the simulated opponent'
    pace = ('the speeds for a person at the board (human_present)' if s.human_present else
            'full speed: no person at a simulated board (--human-present for their speeds)')
    print(f'delta demo chess: {what}, {s.mode}, up to {s.plies} plies, {pace}; output in '
          f'{out}', flush=True)
    t_start = time.monotonic()
    summary: dict[str, Any] = {'mode': s.mode, 'self_play': s.self_play, 'ply_cap': s.plies,
                               'seed': s.seed, 'move_source': 'world' if s.self_play
                               else 'vision', 'human_present': s.human_present}
    view: Optional[DemoView] = None
    code = 1
    try:
        graph.start()
        view = DemoView()
        run_game(view, graph, s, t_start, summary)
        view.spin_for(1.0)
        summary['final_world'] = final_check(view)
        st = view.status
        summary['result'] = st.result if st else '*'
        summary['termination'] = st.termination if st else ''
        summary['fen'] = st.fen if st else ''
        code = 0 if summary['final_world']['ok'] else 1
        if code:
            print('delta demo chess: the world does not match the game: '
                  + '; '.join(summary['final_world']['problems']), file=sys.stderr)
    except (RuntimeError, KeyboardInterrupt) as exc:
        summary['error'] = str(exc) or type(exc).__name__
        print(f'delta demo chess: {summary["error"]}', file=sys.stderr)
    finally:
        if view is not None:
            summary['vision_abstentions'] = view.observations
            summary['observations'] = view.observed
            summary['single_image_observations'] = view.single_image
            if view.collision is not None:
                c = view.collision
                summary['collision'] = {'level': int.from_bytes(c.level, 'little')
                                        if isinstance(c.level, bytes) else int(c.level),
                                        'message': c.message,
                                        **{kv.key: kv.value for kv in c.values}}
            view.close()
        stopped = graph.stop()
        summary['stopped'] = {k: list(v) for k, v in stopped.items()}
    summary['wall_s'] = time.monotonic() - t_start
    finish(out, summary)
    if code == 0 and summary.get('bag', {}).get('moves') != [m['uci'] for m in
                                                             summary.get('moves', [])]:
        print("delta demo chess: the bag does not hold the game's moves", file=sys.stderr)
        code = 1
    return code


def finish(out: Path, summary: dict[str, Any]) -> None:
    """Read the bag and the timing, draw the figure, write and print the summary."""
    stats = out / 'sim_timing.json'
    if stats.exists():
        summary['loop_timing'] = json.loads(stats.read_text())
    bag = out / 'game.mcap'
    if bag.exists():
        try:
            summary['bag'] = bag_report(bag)
            summary['figure'] = game_figure(bag, out / 'game_z.png')
        except Exception as exc:  # noqa: BLE001 - a cut bag: say so, keep the rest
            summary['bag_error'] = f'{type(exc).__name__}: {exc}'
    pgn = out / 'game.pgn'
    summary['pgn'] = str(pgn) if pgn.exists() else ''
    summary['robot_time_per_kind'] = per_kind(summary.get('moves', []))
    (out / 'summary.json').write_text(json.dumps(summary, indent=2))
    print_summary(summary)
    print(f'output: {out} (game.mcap, game.pgn, summary.json, game_z.png, logs/)')


def print_summary(s: dict[str, Any]) -> None:
    """Print the summary as a few lines."""
    print('\n=== delta demo chess summary ===')
    moves = s.get('moves', [])
    print(f'{len(moves)} plies; {s.get("end", "")}; result {s.get("result", "*")}')
    for kind, v in s.get('robot_time_per_kind', {}).items():
        print(f'  robot {kind:10s} {v["moves"]:3d} moves: robot time median {v["median_s"]:.2f}'
              f' s, max {v["max_s"]:.2f} s (clock press to home, the search apart)')
    errs = [e for m in moves for e in m.get('placement_error_mm', {}).values()]
    if errs:
        print(f'  placements: {len(errs)}, error from the centre median '
              f'{sorted(errs)[len(errs) // 2]:.2f} mm, max {max(errs):.2f} mm')
    retries = sum(m.get('grasp_retries', 0) for m in moves)
    print(f'  grasps retried: {retries}')
    fw = s.get('final_world')
    if fw:
        print(f'  final world: {"matches the FEN" if fw["ok"] else "DOES NOT match"}'
              + (f' (worst {fw["worst_mm"]:.2f} mm)' if fw.get('worst_mm') is not None else '')
              + ('' if fw['ok'] else ': ' + '; '.join(fw['problems'][:5])))
    if s.get('observations'):
        ab = s.get('vision_abstentions', {})
        print(f'  board reader: {s["observations"]} observations, '
              f'{sum(ab.values())} abstentions' + ''.join(
                  f'\n    {n:4d} x {k}' for k, n in sorted(ab.items(), key=lambda kv: -kv[1])[:6]))
    col = s.get('collision')
    if col:
        print(f'  collision_supervisor: {col["message"]}' + (
            f' ({col["samples"]} samples seen, {col["gaps"]} gaps, largest observed force '
            f'{col["peak_away_n"]} N away from the board, {col["peak_zone_n"]} N near it)'
            if 'samples' in col else ''))
    timing = s.get('loop_timing', {})
    if timing:
        if s['mode'] == 'lockstep':
            print(f'  loop: {timing["samples"]} samples in lockstep, '
                  f'{timing["rate_hz"] / 1100.0:.2f}x real time, missed '
                  f'{timing["missed_commands"]}')
        else:
            print(f'  loop: on time {100 * timing["on_time_fraction"]:.2f} %, missed '
                  f'{timing["missed_commands"]}')
    fig = s.get('figure', {})
    if fig.get('samples'):
        near, far = fig['near_board_rms_mm'], fig['travel_rms_mm']
        print(f'  z3 tracking error RMS: {near[2]:.3f} mm near the board (soft gains), '
              f'{far[2]:.3f} mm in travel' if near and far else '')
    if 'error' in s:
        print(f'FAILED: {s["error"]}')
    print(f'wall time {s["wall_s"]:.1f} s')
