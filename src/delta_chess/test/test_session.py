"""delta_chess.session: the planner's game loop with a stand-in robot (no ROS)."""

from __future__ import annotations

import io
from pathlib import Path
import sys
from typing import Optional, Sequence

import chess
import chess.pgn
import pytest

from delta_chess.board import BoardGeometry
from delta_chess.engine import EngineSettings, EngineSupervisor
from delta_chess.game import BOTH
from delta_chess.motions import PlannedWaypoint
from delta_chess.reading import SeenPiece
from delta_chess.script import Script
from delta_chess.session import ExecutionResult, failed_waypoint, Session, SessionConfig

G = BoardGeometry()
FAKE = Path(__file__).parent / 'fake_uci.py'


class FakeRobot:
    """Time runs 2.5 s per path; results can be scripted per call."""

    def __init__(self, results: Optional[list[ExecutionResult]] = None) -> None:
        self.t = 0.0
        self.paths: list[list[PlannedWaypoint]] = []
        self.results = list(results or [])

    def now(self) -> Optional[float]:
        return self.t

    def reference(self) -> Optional[Sequence[float]]:
        return G.home

    def execute(self, path: Sequence[PlannedWaypoint]) -> ExecutionResult:
        self.paths.append(list(path))
        self.t += 2.5
        if self.results:
            return self.results.pop(0)
        return ExecutionResult(True, 'reached')


def session(script: str = '', source: str = 'typed', **kw) -> Session:
    cfg = SessionConfig(geometry=G, move_source=source,
                        robot_script=Script.parse(script) if script else None, **kw)
    s = Session(cfg)
    s.new_game(0.0)
    return s


def world_of(board: chess.Board) -> list[SeenPiece]:
    return [SeenPiece(f'p{sq}', p, *G.square_xy(sq)) for sq, p in board.piece_map().items()]


def grasp_index(path: list[PlannedWaypoint], motion: int) -> int:
    return next(i for i, w in enumerate(path) if w.role == 'grasp' and w.motion == motion)


# --- typed moves and the clock ------------------------------------------------------------------

def test_a_scripted_robot_and_typed_opponent_play_and_the_clock_follows() -> None:
    s = session('e2e4 e7e5 g1f3')
    robot = FakeRobot()
    assert s.status(0.0).state == 'thinking'
    s.step(robot)
    assert [r.san for r in s.drain_records()] == ['e4']
    assert len(robot.paths) == 1 and robot.paths[0][-1].role == 'home'
    st = s.status(robot.t)
    assert (st.state, st.turn, st.clock_running, st.white_clock) == (
        'opponent_to_move', 'black', 'black', 180.0 - 2.5 + 2.0)
    ok, msg, uci, san = s.typed_move('e5', False, robot.t)
    assert ok and (uci, san) == ('e7e5', 'e5') and 'at the clock press' in msg
    assert 'typed: waiting for the clock press' in s.status(robot.t).reason
    robot.t += 4.0
    assert s.press(robot.t) == (True, 'pressed after 4.0 s; the typed move is played')
    rec = s.drain_records()[0]
    assert (rec.san, rec.by_robot, rec.clock_time, rec.black_clock) == ('e5', False, 4.0,
                                                                         178.0)
    s.step(robot)
    assert [r.san for r in s.drain_records()] == ['Nf3']


def test_an_illegal_typed_move_is_refused_with_the_reason_and_nothing_changes() -> None:
    s = session('e2e4')
    robot = FakeRobot()
    ok, msg, _, _ = s.typed_move('e5', True, robot.t)
    assert not ok and msg == "refused: it is the robot's move (white)"
    s.step(robot)
    before = s.status(robot.t)
    ok, msg, uci, _ = s.typed_move('e7e4', True, robot.t)
    assert not ok and uci == '' and msg.startswith('refused: e7e4 is illegal in')
    after = s.status(robot.t)
    assert (after.fen, after.ply, after.clock_running) == (before.fen, before.ply, 'black')
    assert s.drain_records()[-1].san == 'e4'
    ok, msg, _, _ = s.typed_move('Ke2', False, robot.t)
    assert not ok and 'illegal' in msg


def test_a_press_before_the_typed_move_waits_for_it() -> None:
    s = session('d2d4')
    robot = FakeRobot()
    s.step(robot)
    assert s.press(robot.t)[0]
    st = s.status(robot.t)
    assert st.state == 'reading' and st.clock_running == 'white'
    assert s.typed_move('d5', False, robot.t)[:2] == (True, 'd5 played (the clock was '
                                                            'pressed already)')
    assert s.status(robot.t).ply == 2


# --- the world as the move source --------------------------------------------------------------

def test_world_source_reads_the_move_from_a_world_state_after_the_press() -> None:
    s = session('e2e4', source='world')
    robot = FakeRobot()
    s.step(robot)
    board = chess.Board()
    board.push_uci('e2e4')
    moved = board.copy()
    moved.push_uci('c7c5')
    s.on_world(world_of(moved), robot.t)                     # before the press: not read
    assert s.status(robot.t).ply == 1
    s.press(robot.t + 1.0)
    s.on_world(world_of(moved), robot.t + 0.5)               # stamped before the press
    assert s.status(robot.t).ply == 1
    wrong = [p for p in world_of(moved) if G.square_at(p.x, p.y) != chess.E4]
    s.on_world(wrong, robot.t + 1.1)
    st = s.status(robot.t + 1.1)
    assert st.state == 'reading' and st.reason.startswith('board_disagrees: no legal move') \
        and 'e4: empty, not white pawn' in st.reason
    s.on_world(world_of(moved), robot.t + 1.2)
    assert [r.san for r in s.drain_records()] == ['e4', 'c5']


# --- the robot's execution --------------------------------------------------------------------

def _capture_game() -> Session:
    s = session('e2e4 d7d5 e4d5')
    robot = FakeRobot()
    s.step(robot)
    s.typed_move('d5', True, robot.t)
    return s


def test_a_grasp_that_feels_nothing_is_tried_again_from_above() -> None:
    s = _capture_game()
    s.drain_records()
    first = None

    def failing() -> ExecutionResult:
        return ExecutionResult(False, f'waypoint {first}: close_until_contact: the tactile '
                               f'forces did not both exceed 0.5 N', first)

    from delta_chess.motions import Ledger, move_waypoints, plan_move
    board = chess.Board()
    board.push_uci('e2e4')
    board.push_uci('d7d5')
    path = move_waypoints(plan_move(board, chess.Move.from_uci('e4d5'), G, Ledger.initial(G)),
                          G)
    first = grasp_index(path, 1)                            # the pawn's grasp, after the capture
    robot = FakeRobot([failing()])
    robot.t = 10.0
    s.step(robot)
    records = s.drain_records()
    assert [(r.san, r.grasp_retries) for r in records] == [('exd5', 1)]
    assert len(robot.paths) == 2
    again = robot.paths[1]
    assert again[0].role == 'above_pick' and again[0].motion == 1 and again[1].role == 'grasp'
    assert again[1:] == path[first:]
    assert s.status(robot.t).ledger.endswith('g0:p')


def test_a_grasp_failing_twice_pauses_with_the_reason_and_the_position_intact() -> None:
    s = _capture_game()
    fen = s.status(0.0).fen
    from delta_chess.motions import Ledger, move_waypoints, plan_move
    board = chess.Board(fen)
    path = move_waypoints(plan_move(board, chess.Move.from_uci('e4d5'), G, Ledger.initial(G)),
                          G)
    i = grasp_index(path, 1)
    fail = ExecutionResult(False, f'waypoint {i}: close_until_contact: nothing felt', i)
    fail_again = ExecutionResult(False, 'waypoint 1: close_until_contact: nothing felt', 1)
    robot = FakeRobot([fail, fail_again])
    s.step(robot)
    st = s.status(robot.t)
    assert st.state == 'paused' and st.fen == fen and st.ply == 2
    assert 'exd5: the grasp failed twice (down to e4 and grasp the white pawn)' in st.reason
    assert st.ledger.endswith('g0:p')                      # the captured pawn is out already
    assert [w.role for w in robot.paths[2]] == ['lift', 'home']   # up and home
    s.step(robot)
    assert len(robot.paths) == 3                           # paused: nothing more
    ok, msg = s.resume()
    assert ok and msg == 'resuming exd5: 1 motion(s) left'
    s.step(robot)
    assert [w.motion for w in robot.paths[3] if w.role == 'grasp'] == [1]
    assert [r.san for r in s.drain_records()][-1] == 'exd5'
    assert s.status(robot.t).ledger.count('g0:p') == 1


def test_the_flag_falls_while_the_robot_moves() -> None:
    s = session('e2e4', base_time=2.0, increment=0.0)
    robot = FakeRobot()
    s.step(robot)                                          # 2.5 s to make it: too long
    st = s.status(robot.t)
    assert (st.state, st.result, st.termination) == ('over', '0-1', 'time_forfeit')
    assert st.ply == 0 and s.drain_records() == []


def test_without_execution_the_move_is_made_at_once() -> None:
    s = session('e2e4', execute_moves=False)
    robot = FakeRobot()
    s.step(robot)
    assert robot.paths == [] and s.status(robot.t).ply == 1


def test_failed_waypoint_reads_the_generators_message() -> None:
    assert failed_waypoint('waypoint 7: close_until_contact: x') == 7
    assert failed_waypoint('busy: goal 1 is executing') is None


# --- the engine ---------------------------------------------------------------------------

def test_the_engine_chooses_only_among_moves_the_robot_can_make(tmp_path: Path) -> None:
    # The stand-in engine plays the first legal move in sorted UCI: a7a8b, which the robot
    # cannot make (no white bishop in the reserve or graveyard): a7a8n is the first it can.
    engine = EngineSupervisor(EngineSettings(command=(sys.executable, str(FAKE), 'ok',
                                                      str(tmp_path / 's'))))
    cfg = SessionConfig(geometry=G, move_source='typed',
                        start_fen='8/P6k/8/8/8/8/7K/8 w - - 0 1')
    s = Session(cfg, engine)
    s.new_game(0.0)
    robot = FakeRobot()
    try:
        s.step(robot)
    finally:
        engine.close()
    rec = s.drain_records()
    assert [r.uci for r in rec] == ['a7a8n'] and rec[0].kind == 'promotion'
    assert 'rN' not in s.status(robot.t).ledger


# --- vision ---------------------------------------------------------------------------------

def test_vision_applies_only_accepted_readings_of_the_position_and_pauses_on_disagreement(
        ) -> None:
    s = session('e2e4', source='vision')
    robot = FakeRobot()
    s.step(robot)
    fen = s.status(robot.t).fen
    s.on_observation(fen, 'ok', True, 'e7e5', '')           # seen before the press: kept
    s.on_observation('some other fen', 'board_disagrees', False, '', 'x')   # not this game
    assert s.status(robot.t).state == 'opponent_to_move'
    s.on_observation(fen, 'board_disagrees', False, '', 'e2 is not empty')
    st = s.status(robot.t)
    assert st.state == 'paused' and 'the board disagrees: e2 is not empty' in st.reason
    s.on_observation(fen, 'no_change', False, '', '')        # agrees again
    assert s.status(robot.t).state == 'opponent_to_move'
    s.press(robot.t + 1.0)                                  # the kept reading is applied
    assert [r.san for r in s.drain_records()] == ['e4', 'e5']
    s2 = session('e2e4', source='vision')
    s2.step(robot)
    s2.press(robot.t)
    s2.on_observation(s2.status(robot.t).fen, 'ok', False, 'e7e5', 'unstable')
    assert s2.status(robot.t).ply == 1                      # not accepted yet
    s2.on_observation(s2.status(robot.t).fen, 'ok', True, 'e7e5', '')
    assert s2.status(robot.t).ply == 2


def test_new_game_refuses_a_bad_request() -> None:
    s = session()
    with pytest.raises(ValueError, match='colour'):
        s.new_game(0.0, robot_color='green')
    with pytest.raises(ValueError, match='invalid FEN'):
        s.new_game(0.0, fen='nonsense')
    text = s.new_game(0.0, robot_color='black', base=60.0, increment=0.0)
    assert text.startswith('new game: robot black, 60+0')
    assert s.status(0.0).state == 'opponent_to_move'


def test_a_path_the_generator_refuses_pauses_without_moving() -> None:
    s = session('e2e4')
    # (waypoint 0 is 'ready': the pads open at home; 1 above e2, 2 the grasp)
    refusal = ExecutionResult(False, 'execute_path refused the path: waypoint 2 [0.014, -0.07, '
                              '0.467] is unreachable: servo 3 angle 1.21 rad', 2, refused=True)
    robot = FakeRobot([refusal])
    s.step(robot)
    st = s.status(robot.t)
    assert st.state == 'paused' and st.ply == 0 and st.fen == chess.STARTING_FEN
    assert st.reason.startswith('e4 cannot be executed (down to e2 and grasp the white pawn): '
                                'execute_path refused the path: waypoint 2')
    assert len(robot.paths) == 1                  # nothing moved: no way home sent


def test_a_failed_open_at_home_pauses_without_asking_for_a_piece_back() -> None:
    s = session('e2e4')
    fail = ExecutionResult(False, 'waypoint 0: open to 0.021 m did not complete within 1.0 s',
                           0)
    robot = FakeRobot([fail])
    s.step(robot)
    st = s.status(robot.t)
    assert robot.paths[0][0].role == 'ready' and st.state == 'paused'
    assert st.reason.startswith('e4: home, opening to') and 'back on' not in st.reason


def test_the_robot_gets_ready_before_the_clock_starts() -> None:
    s = session('e2e4', ready_opening=0.021)
    robot = FakeRobot([ExecutionResult(False, 'controller is not ARMED', refused=True)])
    assert s.status(robot.t).state == 'starting'
    s.step(robot)
    st = s.status(robot.t)
    assert st.state == 'paused' and 'could not get ready' in st.reason
    assert st.clock_running == '' and st.white_clock == 180.0
    assert s.resume() == (True, 'resumed')
    s.step(robot)                       # ready now: home, pads at 21 mm, then the move
    ready = robot.paths[1]
    assert [(w.role, w.request.gripper_target) for w in ready] == [('home', 0.021)]
    assert ready[0].request.position == G.home
    rec = s.drain_records()
    assert [r.san for r in rec] == ['e4']
    assert rec[0].clock_time == 2.5     # the move's path only: the clock started once ready


# --- self-play --------------------------------------------------------------------------------

def test_self_play_makes_both_sides_moves_each_on_its_own_clock() -> None:
    s = session('e2e4 e7e5 g1f3 b8c6', robot_color=BOTH)
    robot = FakeRobot()
    for _ in range(4):
        s.step(robot)
    records = s.drain_records()
    assert all(r.grasp_retries == 0 for r in records)
    assert [(r.san, r.by_robot, r.color) for r in records] == [
        ('e4', True, chess.WHITE), ('e5', True, chess.BLACK), ('Nf3', True, chess.WHITE),
        ('Nc6', True, chess.BLACK)]
    # Each move's 2.5 s went on its mover's clock, the increment after it.
    assert [r.clock_time for r in records] == [2.5] * 4
    assert (records[-1].white_clock, records[-1].black_clock) == (179.0, 179.0)
    st = s.status(robot.t)
    assert (st.robot_color, st.turn, st.clock_running) == ('both', 'white', 'white')
    # Nobody else moves or presses in self-play.
    ok, msg, _, _ = s.typed_move('d2d4', True, robot.t)
    assert not ok and "it is the robot's move (white)" in msg
    assert s.press(robot.t)[0] is False
    assert s.resign(robot.t) == (True, '0-1: White resigned')
    game = chess.pgn.read_game(io.StringIO(s.game.pgn()))
    assert game.headers['White'] == game.headers['Black'] == 'delta robot'


def test_the_ply_limit_stops_the_game_and_its_clocks() -> None:
    s = session('e2e4 e7e5 g1f3 b8c6', robot_color=BOTH, max_plies=3)
    robot = FakeRobot()
    for _ in range(6):
        s.step(robot)
    assert [r.san for r in s.drain_records()] == ['e4', 'e5', 'Nf3']
    st = s.status(robot.t)
    assert (st.state, st.reason, st.clock_running, st.result) == (
        'stopped', 'ply limit 3 reached', '', '*')
    robot.t += 100.0
    assert s.status(robot.t).black_clock == st.black_clock      # no clock runs
    assert '[Termination "unterminated"]' in s.game.pgn()


def test_an_outside_pause_stops_the_next_move_keeps_its_reason_and_resumes() -> None:
    s = session('e2e4 e7e5 g1f3')
    robot = FakeRobot()
    ok, msg = s.pause('collision: unexpected contact away from the board: 13.5 N')
    assert ok and msg.startswith('paused: collision')
    st = s.status(0.0)
    assert st.state == 'paused' and 'collision: unexpected contact' in st.reason
    s.step(robot)
    assert robot.paths == []                               # nothing started
    assert s.pause('again')[0] is False
    assert s.resume() == (True, 'resumed')
    s.step(robot)
    assert [r.san for r in s.drain_records()] == ['e4']


def test_a_move_failing_after_an_outside_pause_joins_both_reasons() -> None:
    s = session('e2e4')
    robot = FakeRobot([ExecutionResult(False, 'waypoint 3: trajectory replaced', 3)])
    # The pause arrives while the move runs: simulate it by pausing inside execute.
    real = robot.execute

    def execute(path: Sequence[PlannedWaypoint]) -> ExecutionResult:
        if not s.paused:
            s.pause('collision: 20 N')
        return real(path)

    robot.execute = execute  # type: ignore[method-assign]
    s.step(robot)
    st = s.status(robot.t)
    assert st.state == 'paused'
    assert st.reason.startswith('collision: 20 N; then ') and 'trajectory replaced' in st.reason
