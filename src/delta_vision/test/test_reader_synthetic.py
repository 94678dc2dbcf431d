"""The reader on quick top-down test boards: every kind of move, and what it refuses."""

import chess
import numpy as np
import pytest
from synthetic import draw

from delta_vision.reader import infer_move, labels_of

START = chess.STARTING_FEN


def play(fen: str, *ucis: str) -> str:
    b = chess.Board(fen)
    for u in ucis:
        b.push_uci(u)
    return b.fen()


@pytest.mark.parametrize('fen, uci', [
    (START, 'e2e4'),
    (START, 'g1f3'),
    (play(START, 'e2e4', 'd7d5'), 'e4d5'),                                       # capture
    ('r3k2r/pppq1ppp/2npbn2/4p3/2B1P3/2NP1N2/PPP2PPP/R1BQK2R w KQkq - 0 8', 'e1g1'),
    ('r3k2r/pppq1ppp/2npbn2/4p3/2B1P3/2NP1N2/PPP2PPP/R3K2R b KQkq - 0 8', 'e8c8'),
    ('rnbqkbnr/ppp2ppp/4p3/3pP3/8/8/PPPP1PPP/RNBQKBNR w KQkq d6 0 3', 'e5d6'),     # e.p.
])
@pytest.mark.parametrize('with_before', [False, True])
def test_the_move_is_read(fen: str, uci: str, with_before: bool) -> None:
    before, corners = draw(fen, seed=1)
    after, _ = draw(play(fen, uci), seed=2)
    r = infer_move(after, fen, corners, before if with_before else None)
    assert (r.status, r.move) == ('ok', uci), r.reason
    assert r.confidence >= 0.9
    assert r.squares == ''.join('.wb'[v] for v in labels_of(chess.Board(play(fen, uci))))


def test_no_change() -> None:
    img, corners = draw(START, seed=3)
    r = infer_move(img, START, corners)
    assert (r.status, r.move) == ('no_change', None)


def test_a_vanished_piece_is_illegal_not_a_move() -> None:
    fen = play(START, 'e2e4', 'e7e5')
    b = chess.Board(fen)
    b.remove_piece_at(chess.D2)         # no legal move only takes a piece away
    img, corners = draw(b.fen(), seed=4)
    r = infer_move(img, fen, corners)
    assert r.move is None
    assert r.status == 'illegal' and 'd2' in r.reason


def test_two_moves_at_once_is_not_a_move() -> None:
    img, corners = draw(play(START, 'e2e4', 'e7e5'), seed=5)
    r = infer_move(img, START, corners)
    assert r.move is None and r.status in ('illegal', 'ambiguous')


def test_a_promotion_whose_piece_is_not_told_is_ambiguous() -> None:
    fen = '8/4P3/8/8/8/2k5/8/4K3 w - - 0 1'
    img, corners = draw(play(fen, 'e7e8q'), seed=6)
    r = infer_move(img, fen, corners)
    assert r.move is None and r.status == 'ambiguous'
    assert {'e7e8q', 'e7e8r', 'e7e8b', 'e7e8n'} <= {r.best} | {m for m, _ in r.alternatives}


def test_rotated_corners_read_the_same_move() -> None:
    fen = START
    # a1 at the top right of the image: the board seen from black's side
    side, x0, y0 = 384.0, 128.0, 48.0
    corners = np.array([[x0 + side, y0], [x0, y0], [x0, y0 + side], [x0 + side, y0 + side]])
    after, _ = draw(play(fen, 'd2d4'), corners=corners, seed=7)
    r = infer_move(after, fen, corners)
    assert (r.status, r.move) == ('ok', 'd2d4'), r.reason
    # the same image with the corners in the wrong order is not read as a move
    wrong = infer_move(after, fen, np.roll(corners, 1, axis=0))
    assert wrong.move is None


def test_degenerate_corners_are_no_board() -> None:
    img, _ = draw(START)
    r = infer_move(img, START, [10, 10, 20, 20, 30, 30, 40, 40])
    assert (r.status, r.move) == ('no_board', None)
    assert 'convex' in r.reason or 'small' in r.reason


def test_corners_on_no_board_are_no_board() -> None:
    rng = np.random.default_rng(0)
    img = rng.integers(90, 110, (480, 640, 3)).astype(np.uint8)
    r = infer_move(img, START, [100, 400, 500, 400, 500, 50, 100, 50])
    assert (r.status, r.move) == ('no_board', None)
