"""chess_planner and sim_opponent through the graph: a scripted game in lockstep, and faults.

The game: sim_hardware (lockstep, world:=chess), impedance_controller, trajectory_generator,
chess_planner (move_source world, the robot's side from the script) and sim_opponent (the
other side from the same script, no engine). The robot (White) takes en passant, castles,
captures and promotes with a capture. At the end every piece stands within 5 mm of its
square's centre as the final FEN says, none lies, the robot's captures stand in the
graveyard slots the ledger names, and the PGN's moves are the script's.

Faults: Stockfish killed with SIGKILL by its PID during a search (the move still comes and
the game goes on), a missing engine binary (one clear error naming the path, a non-zero
exit), an illegal typed move (refused with the reason, nothing changed), and a failed
grasp (the piece taken out of the world under the gripper: the game pauses with the
reason, the position intact).
"""

from __future__ import annotations

import io
import math
import os
from pathlib import Path
import signal
import time
from typing import Any, Optional

import chess
import chess.pgn
from harness import spin_until
import pytest

from delta_chess.board import BoardGeometry
from delta_chess.reading import check_world, pieces_from_world
from delta_chess.script import SPECIAL_MOVES_GAME

pytestmark = pytest.mark.ros

STOCKFISH = '/usr/games/stockfish'
needs_stockfish = pytest.mark.skipif(not os.access(STOCKFISH, os.X_OK),
                                     reason='Stockfish not installed at /usr/games/stockfish')

SCRIPT = SPECIAL_MOVES_GAME
"""33 plies: 3. exd6 e.p., 6. O-O, 7. dxc7, 8. cxb8=Q (a capturing promotion) by the robot;
the opponent captures the promoted queen (8... Rxb8). The last move is the robot's, so the
game then waits for an opponent who has no move left."""


class Chess:
    """The test process's view of the chess topics and the world."""

    def __init__(self, node: Any) -> None:
        from delta_msgs.msg import ChessMove, ChessStatus, ControllerState, WorldState
        from delta_runtime import topics

        self.node = node
        self.status: list[Any] = []
        self.moves: list[Any] = []
        self.worlds: list[Any] = []
        self.states: list[Any] = []
        node.create_subscription(ChessStatus, '/chess/status', self.status.append,
                                 topics.LATCHED_QOS)
        node.create_subscription(ChessMove, '/chess/move', self.moves.append,
                                 topics.STATUS_QOS)
        node.create_subscription(WorldState, '/delta/world/state', self.worlds.append,
                                 topics.STATUS_QOS)
        node.create_subscription(ControllerState, '/delta/controller/state',
                                 self.states.append, topics.DIAGNOSTIC_QOS)

    def call(self, srv_type: Any, name: str, request: Any, timeout: float = 20.0) -> Any:
        client = self.node.create_client(srv_type, name)
        assert client.wait_for_service(timeout_sec=timeout), f'no service {name}'
        future = client.call_async(request)
        assert spin_until(self.node, future.done, timeout), f'{name} did not answer'
        return future.result()

    def new_game(self, **kw: Any) -> Any:
        from delta_msgs.srv import ChessNewGame

        kw.setdefault('increment', -1.0)
        res = self.call(ChessNewGame, '/chess/new_game', ChessNewGame.Request(**kw))
        assert res.success, res.message
        return res

    def latest(self) -> Any:
        return self.status[-1]

    def wait(self, predicate: Any, timeout: float, what: str, procs: list[Any]) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            spin_until(self.node, lambda: False, 0.1)
            if self.status and predicate(self.latest()):
                return
            dead = [p for p in procs if not p.alive()]
            assert not dead, f'{dead[0].name} exited:\n{dead[0].output()[-3000:]}'
        st = self.latest() if self.status else None
        raise AssertionError(f'timed out waiting for {what}; status '
                             f'{st.state if st else None}: {st.reason if st else ""}\n'
                             + '\n'.join(f'--- {p.name}:\n{p.output()[-1500:]}' for p in procs))


def start_chess_graph(launcher: Any, planner: dict, opponent: Optional[dict],
                      seed: int = 1) -> list[Any]:
    from delta_bringup.graph import chess_graph

    specs = chess_graph('lockstep', planner, opponent,
                        {'sim_hardware': {'lockstep_timeout': 0.2, 'piece_offset_seed': seed}})
    return [launcher.spawn(s.argv(), s.executable) for s in specs]


def arm(chess_view: Chess, procs: list[Any]) -> None:
    from delta_bringup.ops import OperatorNode

    node = chess_view.node
    assert spin_until(node, lambda: bool(chess_view.worlds) and bool(chess_view.states)
                      and bool(chess_view.status), 120.0), \
        'the graph did not come up:\n' + '\n'.join(p.output()[-1500:] for p in procs)
    ops = OperatorNode(node=node)
    for target in ('controller', 'hardware'):
        ok, message = ops.set_mode(target, 1, 10.0)
        assert ok, f'arm {target}: {message}'
    assert spin_until(node, lambda: chess_view.states[-1].state == 1, 10.0)


@pytest.fixture
def chess_node(rclpy_context: None) -> Any:
    import rclpy.node

    node = rclpy.node.Node('test_chess_graph', namespace='delta')
    yield node
    node.destroy_node()


# --- the scripted game --------------------------------------------------------------------------

@pytest.mark.slow
def test_a_scripted_game_with_every_special_move_ends_with_the_pieces_on_their_squares(
        launcher: Any, chess_node: Any, tmp_path: Path) -> None:
    pgn = tmp_path / 'game.pgn'
    procs = start_chess_graph(
        launcher,
        {'move_source': 'world', 'robot_script': SCRIPT, 'autostart': False,
         'pgn_file': str(pgn), 'base_time': 3600.0},
        {'script': SCRIPT, 'engine_path': '', 'large_offset_probability': 0.0,
         'move_delay': 0.2, 'seed': 3})
    view = Chess(chess_node)
    arm(view, procs)
    view.new_game()
    n = len(SCRIPT.split())
    view.wait(lambda st: st.ply == n and st.state == 'opponent_to_move', 900.0,
              f'{n} plies', procs)
    spin_until(chess_node, lambda: False, 1.0)           # a world state after the last move

    st = view.latest()
    final = chess.Board()
    for uci in SCRIPT.split():
        final.push_uci(uci)
    assert st.fen == final.fen() and st.result == '*'
    # Every piece stands on the square the final FEN says, within 5 mm of its centre, none
    # lies; the robot's captures (and its promoted pawn) stand in the graveyard slots the
    # ledger names, in order; the reserve's white queen left its slot.
    ledger = [tuple(item.split(':')) for item in st.ledger.split()]
    assert dict(ledger) == {'rq': 'q', 'rN': 'N', 'rn': 'n', 'g0': 'p', 'g1': 'p', 'g2': 'n',
                            'g3': 'P'}
    check = check_world(final, pieces_from_world(view.worlds[-1].objects), BoardGeometry(),
                        ledger, tolerance=0.005)
    assert check.ok, check.problems
    worst = check.worst
    # The PGN has the script's moves, with clocks.
    game = chess.pgn.read_game(io.StringIO(pgn.read_text()))
    assert [m.uci() for m in game.mainline_moves()] == SCRIPT.split()
    assert all(node.clock() is not None for node in game.mainline())
    assert game.headers['TimeControl'] == '3600+2'
    robot = [m for m in view.moves if m.by_robot]
    assert {m.kind for m in robot} == {'quiet', 'en_passant', 'castling', 'capture',
                                       'promotion'}
    print(f'worst placement {worst * 1e3:.2f} mm; robot move times (s): '
          + ', '.join(f'{m.san} {m.clock_time:.2f}' for m in robot))


def test_a_grasp_of_a_piece_taken_away_pauses_the_game_with_the_position_intact(
        launcher: Any, chess_node: Any, tmp_path: Path) -> None:
    from delta_msgs.srv import SetObject

    procs = start_chess_graph(
        launcher, {'move_source': 'world', 'robot_script': 'e2e4', 'autostart': False,
                   'pgn_file': str(tmp_path / 'g.pgn')}, None)
    view = Chess(chess_node)
    arm(view, procs)
    view.new_game()
    view.wait(lambda st: st.state == 'executing', 60.0, 'the robot to start e4', procs)
    remove = SetObject.Request(operation=SetObject.Request.REMOVE)
    remove.object.name = 'white_pawn_e2'
    res = view.call(SetObject, '/delta/world/set_object', remove)
    assert res.success, res.message
    view.wait(lambda st: st.state == 'paused', 120.0, 'the pause', procs)
    st = view.latest()
    assert 'e4: the grasp failed twice (down to e2 and grasp the white pawn)' in st.reason
    assert 'close_until_contact' in st.reason and 'resume' in st.reason
    assert st.fen == chess.STARTING_FEN and st.ply == 0 and st.clock_running == 'white'
    assert not [m for m in view.moves if m.by_robot]
    # The gripper went home (out of the way) and nothing else moved.
    spin_until(chess_node, lambda: False, 1.0)
    r = view.states[-1].r
    assert math.dist((r[0], r[1], r[2]), BoardGeometry().home) < 1e-3
    assert 'planner' not in ''.join(p.name for p in procs if not p.alive())


# --- faults without the robot --------------------------------------------------------------------

def planner_alone(launcher: Any, tmp_path: Path, *params: str) -> Any:
    args = ['-p', 'execute_moves:=false', '-p', 'clock_source:=system', '-p', 'autostart:=false',
            '-p', f'pgn_file:={tmp_path / "g.pgn"}', *params]
    return launcher.run('delta_chess', 'chess_planner', ros_args=args)


def test_a_missing_engine_binary_is_one_clear_error_and_a_non_zero_exit(
        launcher: Any, tmp_path: Path) -> None:
    proc = planner_alone(launcher, tmp_path, '-p', 'engine_path:=/nonexistent/stockfish')
    assert proc.popen.wait(timeout=60.0) != 0
    out = proc.output()
    assert out.count('chess engine /nonexistent/stockfish: not found') == 1, out
    assert 'Traceback' not in out


@needs_stockfish
def test_an_illegal_typed_move_is_refused_with_the_reason_and_changes_nothing(
        launcher: Any, chess_node: Any, tmp_path: Path) -> None:
    from delta_msgs.srv import ChessTypedMove

    proc = planner_alone(launcher, tmp_path, '-p', 'robot_color:=black')
    view = Chess(chess_node)
    view.new_game()
    view.wait(lambda st: st.state == 'opponent_to_move', 30.0, 'the game', [proc])
    before = view.latest()
    res = view.call(ChessTypedMove, '/chess/move', ChessTypedMove.Request(move='e2e5',
                                                                          press=True))
    assert not res.success
    assert res.message.startswith('refused: e2e5 is illegal in rnbqkbnr/pppppppp')
    assert res.fen == chess.STARTING_FEN
    res = view.call(ChessTypedMove, '/chess/move', ChessTypedMove.Request(move='Qh5',
                                                                          press=True))
    assert not res.success and 'Qh5 is illegal' in res.message
    spin_until(chess_node, lambda: False, 1.5)            # a status or two later
    after = view.latest()
    assert (after.fen, after.ply, after.state, after.turn) == (
        before.fen, 0, 'opponent_to_move', 'white')
    assert view.moves == []


@needs_stockfish
def test_the_engine_killed_during_a_search_still_gives_the_move_and_the_game_goes_on(
        launcher: Any, chess_node: Any, tmp_path: Path) -> None:
    from delta_msgs.srv import ChessTypedMove

    proc = planner_alone(launcher, tmp_path, '-p', 'min_think:=3.0', '-p', 'max_think:=3.0',
                         '-p', 'engine_margin:=1.0')
    view = Chess(chess_node)
    view.new_game(base_time=600.0)
    view.wait(lambda st: st.state == 'thinking' and st.engine_pid > 0, 30.0, 'the search',
              [proc])
    pid = view.latest().engine_pid
    assert pid in _children(proc.pid), "the engine is the planner's child"
    time.sleep(0.5)
    os.kill(pid, signal.SIGKILL)
    view.wait(lambda st: st.ply == 1, 60.0, "the robot's first move", [proc])
    assert [m.by_robot for m in view.moves] == [True]
    assert view.latest().engine_pid not in (0, pid)
    assert 'the engine died during the search' in proc.output()
    # The game goes on: the opponent's move, and the robot's next one from the new engine.
    reply = 'e7e5' if view.moves[0].uci != 'e7e5' else 'd7d5'
    res = view.call(ChessTypedMove, '/chess/move', ChessTypedMove.Request(move=reply,
                                                                          press=True))
    assert res.success, res.message
    view.wait(lambda st: st.ply == 3, 60.0, "the robot's second move", [proc])
    assert [m.by_robot for m in view.moves] == [True, False, True]


def _children(pid: int) -> list[int]:
    out = []
    for entry in os.listdir('/proc'):
        if entry.isdigit():
            try:
                stat = Path(f'/proc/{entry}/stat').read_text()
            except OSError:
                continue
            if int(stat.rsplit(')', 1)[1].split()[1]) == pid:
                out.append(int(entry))
    return out
