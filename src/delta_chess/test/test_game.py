"""delta_chess.game: the clock, turns, every end of a game, the PGN (no ROS)."""

from __future__ import annotations

import datetime
import io

import chess
import chess.pgn
import pytest

from delta_chess.board import BoardGeometry
from delta_chess.game import ChessClock, Game, GameError, think_limit, ThinkSettings
from delta_chess.motions import Ledger

G = BoardGeometry()


def robot_move(game: Game, uci: str, now: float, think: float = 0.5, exe: float = 2.5) -> None:
    game.apply_robot_move(chess.Move.from_uci(uci), now, think, exe, None)


def opponent_move(game: Game, text: str, now: float) -> None:
    move = game.check_opponent_move(text)
    game.opponent_press(now)
    game.apply_opponent_move(move)


# --- the clock ---------------------------------------------------------------------------------

def test_the_clock_runs_one_side_and_a_press_adds_the_increment() -> None:
    c = ChessClock(180.0, 2.0)
    c.start(chess.WHITE, 10.0)
    assert c.left(chess.WHITE, 13.0) == 177.0 and c.left(chess.BLACK, 13.0) == 180.0
    assert c.press(14.5) == 4.5
    assert c.left(chess.WHITE, 100.0) == 180.0 - 4.5 + 2.0           # stopped, with increment
    assert c.running == chess.BLACK and c.left(chess.BLACK, 20.5) == 174.0
    assert c.time_of_flag() == 14.5 + 180.0
    assert c.flag(194.4) is None and c.flag(194.5) == chess.BLACK
    assert c.stop(200.0) == 185.5 and c.running is None
    with pytest.raises(GameError, match='not running'):
        c.press(201.0)
    assert c.time_control() == '180+2'
    with pytest.raises(GameError, match='base time'):
        ChessClock(0.0, 2.0)
    with pytest.raises(GameError, match='increment'):
        ChessClock(60.0, float('nan'))


def test_think_limit_shares_the_clock_and_keeps_the_execution_reserve() -> None:
    s = ThinkSettings(moves_to_go=30.0, increment_share=0.8, execution_reserve=4.0,
                      min_think=0.1, max_think=10.0)
    assert think_limit(180.0, 2.0, s) == pytest.approx(6.0 + 1.6 - 4.0)
    assert think_limit(1800.0, 0.0, s) == 10.0                       # capped
    assert think_limit(30.0, 2.0, s) == 0.1                          # never below the minimum
    assert think_limit(4.05, 60.0, s) == pytest.approx(0.1)          # never past the reserve


# --- turns and clocks ------------------------------------------------------------------------

def test_clocks_follow_the_presses_robot_white() -> None:
    game = Game(G, chess.WHITE, 180.0, 2.0, now=0.0)
    assert game.robot_to_move and game.clock.running == chess.WHITE
    with pytest.raises(GameError, match="robot's move"):
        game.check_opponent_move('e5')
    robot_move(game, 'e2e4', 4.0)                                     # home at 4 s: press
    rec = game.records[-1]
    assert (rec.ply, rec.san, rec.by_robot, rec.clock_time) == (1, 'e4', True, 4.0)
    assert rec.white_clock == 178.0 and rec.black_clock == 180.0
    assert game.clock.running == chess.BLACK
    with pytest.raises(GameError, match='e2e4 is illegal'):
        game.check_opponent_move('e2e4')
    game.opponent_press(10.0)                                         # the opponent's press
    assert game.clock.running == chess.WHITE and game.pending_press == 10.0
    rec = game.apply_opponent_move(game.parse('c5'))                  # learnt after the press
    assert (rec.san, rec.uci, rec.by_robot, rec.clock_time) == ('c5', 'c7c5', False, 6.0)
    assert rec.black_clock == 176.0 and rec.stamp == 10.0
    assert game.clock.left(chess.WHITE, 12.0) == 176.0                # ran since 10 s


def test_moves_parse_as_uci_or_san_and_bad_ones_say_why() -> None:
    game = Game(G, chess.BLACK, now=0.0)
    assert game.parse('e2e4') == chess.Move.from_uci('e2e4')
    assert game.parse('Nf3') == chess.Move.from_uci('g1f3')
    assert game.parse('E2E4') == chess.Move.from_uci('e2e4')
    with pytest.raises(GameError, match='e2e5 is illegal'):
        game.parse('e2e5')
    with pytest.raises(GameError, match='neither UCI'):
        game.parse('hello')
    with pytest.raises(GameError, match='no move'):
        game.parse('  ')
    knights = Game(G, chess.WHITE, fen='4k3/8/8/8/8/8/8/1N2KN2 w - - 0 1', now=0.0)
    with pytest.raises(GameError, match='ambiguous'):
        knights.parse('Nd2')


# --- the ends -------------------------------------------------------------------------------

def test_fools_mate_ends_the_game_with_checkmate() -> None:
    game = Game(G, chess.BLACK, now=0.0)
    opponent_move(game, 'f3', 1.0)
    robot_move(game, 'e7e5', 2.0)
    opponent_move(game, 'g4', 3.0)
    robot_move(game, 'd8h4', 4.0)
    assert (game.result, game.termination) == ('0-1', 'checkmate')
    assert game.over and game.clock.running is None and not game.robot_to_move
    with pytest.raises(GameError, match='over'):
        game.check_opponent_move('e4')
    assert game.describe_end() == '0-1: checkmate'


@pytest.mark.parametrize('fen, uci, result, termination', [
    ('7k/5K2/8/6Q1/8/8/8/8 w - - 0 1', 'g5g6', '1/2-1/2', 'stalemate'),
    ('7k/8/5K2/8/8/8/6n1/5B2 w - - 0 1', 'f1g2', '1/2-1/2', 'insufficient_material'),
    ('7k/8/6K1/8/8/8/8/R7 w - - 99 80', 'a1a2', '1/2-1/2', 'fifty_moves'),
    ('7k/8/6K1/8/8/8/8/R7 w - - 98 80', 'a1a2', '*', ''),
])
def test_draws_end_the_game(fen: str, uci: str, result: str, termination: str) -> None:
    game = Game(G, chess.WHITE, fen=fen, now=0.0)
    robot_move(game, uci, 1.0)
    assert (game.result, game.termination) == (result, termination)
    assert game.over == (result != '*')


def test_a_position_that_is_over_cannot_start_a_game() -> None:
    with pytest.raises(GameError, match='over already'):
        Game(G, chess.WHITE, fen='7k/8/6K1/8/8/8/8/6b1 w - - 0 1', now=0.0)
    with pytest.raises(GameError, match='invalid FEN'):
        Game(G, chess.WHITE, fen='not a fen', now=0.0)
    with pytest.raises(GameError, match='not a legal position'):
        Game(G, chess.WHITE, fen='8/8/8/8/8/8/8/8 w - - 0 1', now=0.0)


def test_threefold_repetition_is_claimed_at_once() -> None:
    game = Game(G, chess.WHITE, now=0.0)
    t = 0.0
    for i, uci in enumerate(['g1f3', 'g8f6', 'f3g1', 'f6g8'] * 2):
        t += 1.0
        if i % 2 == 0:
            robot_move(game, uci, t)
        else:
            opponent_move(game, uci, t)
    assert (game.result, game.termination) == ('1/2-1/2', 'threefold_repetition')


def test_a_flag_fall_loses_unless_the_other_side_cannot_mate() -> None:
    game = Game(G, chess.WHITE, 60.0, 0.0, now=0.0)
    assert not game.check_flag(59.9)
    assert game.check_flag(60.0)
    assert (game.result, game.termination) == ('0-1', 'time_forfeit')
    assert game.describe_end() == '0-1: White lost on time'
    lone = Game(G, chess.BLACK, 60.0, 0.0, fen='7k/8/6K1/8/8/8/8/R7 w - - 0 1', now=0.0)
    opponent_move(lone, 'Ra2', 1.0)
    assert lone.check_flag(61.0)                        # Black's flag; White has a rook
    assert lone.result == '1-0'
    bare = Game(G, chess.WHITE, 60.0, 0.0, fen='7k/8/6K1/8/8/8/8/R7 b - - 0 1', now=0.0)
    assert bare.check_flag(60.5)                        # Black's flag, but Black only a king
    assert (bare.result, bare.termination) == ('1-0', 'time_forfeit')
    rook = Game(G, chess.BLACK, 60.0, 0.0, fen='7k/8/6K1/8/8/8/8/R7 w - - 0 1', now=0.0)
    assert rook.check_flag(60.0)                        # White's flag; Black cannot mate
    assert (rook.result, rook.termination) == ('1/2-1/2', 'time_forfeit')


def test_resignation() -> None:
    game = Game(G, chess.WHITE, now=0.0)
    game.resign(chess.BLACK, 5.0)
    assert (game.result, game.termination) == ('1-0', 'resignation')
    assert game.describe_end() == '1-0: Black resigned'
    with pytest.raises(GameError, match='over'):
        game.resign(chess.WHITE, 6.0)


# --- the PGN -------------------------------------------------------------------------------

def test_the_pgn_has_the_headers_clocks_and_result() -> None:
    game = Game(G, chess.BLACK, 180.0, 2.0, now=0.0, date=datetime.date(2026, 12, 17))
    opponent_move(game, 'f3', 3.2)
    robot_move(game, 'e7e5', 7.9)
    opponent_move(game, 'g4', 10.0)
    assert '{ [%clk 0:02:58] }' in game.pgn() and game.pgn().rstrip().endswith('*')
    robot_move(game, 'd8h4', 14.6)
    text = game.pgn()
    parsed = chess.pgn.read_game(io.StringIO(text))
    h = parsed.headers
    assert (h['White'], h['Black'], h['Result']) == ('opponent', 'delta robot', '0-1')
    assert (h['TimeControl'], h['Date'], h['Termination']) == ('180+2', '2026.12.17', 'normal')
    assert [m.uci() for m in parsed.mainline_moves()] == ['f2f3', 'e7e5', 'g2g4', 'd8h4']
    clocks = [n.clock() for n in parsed.mainline()]
    # White: 180 - 3.2 + 2 = 178.8, then - 2.1 + 2 = 178.7; Black: 180 - 4.7 + 2, - 4.6 + 2.
    assert clocks == [178.0, 177.0, 178.0, 174.0]
    assert '[%clk 0:02:58]' in text and text.rstrip().endswith('0-1')
    assert parsed.end().comments[-1] == '0-1: checkmate'


def test_a_pgn_from_a_set_up_position_says_so() -> None:
    fen = '8/P6k/8/8/8/8/7K/8 w - - 0 1'
    game = Game(G, chess.WHITE, fen=fen, now=0.0, ledger=Ledger.initial(G))
    robot_move(game, 'a7a8q', 3.0)
    parsed = chess.pgn.read_game(io.StringIO(game.pgn()))
    assert parsed.headers['FEN'] == fen and parsed.headers['SetUp'] == '1'
    assert parsed.headers['Termination'] == 'unterminated'
    assert [m.uci() for m in parsed.mainline_moves()] == ['a7a8q']
