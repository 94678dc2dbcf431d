"""The reader's rules for a capture's square, a moved piece's neighbours and a lying piece.

Benchmark positions (delta_vision.bench_reader, seed 16) that the rules were made for: a
capture whose new piece still reads a little like the captured side's (a light piece in a
glare, a dark one on a light square in a 1280x720 webcam image) and a king whose lean
darkens the empty square beside it, each read `illegal` before the rules; and a pawn
knocked over onto the square in front of it, which was read as the pawn's move.
"""

import chess
import numpy as np
import pytest

from delta_chess import motions
from delta_vision import bench_reader, reader
from delta_vision.calibration import BoardCalibration, refine_corners
from delta_vision.reader import _next_to, BoardReader


def test_the_reader_classifies_moves_with_the_one_move_kind_of_delta_chess() -> None:
    """One source: the reader's move_kind is delta_chess.motions.move_kind."""
    assert reader.move_kind is motions.move_kind
    board = chess.Board('r3k2r/1P6/8/3pP3/8/8/8/R3K2R w KQkq d6 0 1')
    kinds = {uci: reader.move_kind(board, chess.Move.from_uci(uci))
             for uci in ('e1g1', 'e5d6', 'b7a8q', 'a1a8', 'e5e6')}
    assert kinds == {'e1g1': 'castling', 'e5d6': 'en_passant', 'b7a8q': 'promotion',
                     'a1a8': 'capture', 'e5e6': 'quiet'}


def test_next_to_is_the_eight_neighbours() -> None:
    mask = np.zeros(64, dtype=bool)
    mask[0] = True          # a1
    assert sorted(np.flatnonzero(_next_to(mask))) == [1, 8, 9]     # b1, a2, b2
    mask[:] = False
    mask[27] = True         # d4
    assert sorted(np.flatnonzero(_next_to(mask))) == [18, 19, 20, 26, 28, 34, 35, 36]
    mask[28] = True         # d4 and e4: neither counts as the other's neighbour
    got = set(np.flatnonzero(_next_to(mask)))
    assert 27 not in got and 28 not in got and len(got) == 10


@pytest.fixture(scope='module')
def cases() -> dict[int, bench_reader.Case]:
    return {c.index: c for c in bench_reader.choose_cases(1000, 16, 40, 60)}


@pytest.mark.parametrize('index', [501, 727, 841])
def test_benchmark_positions_the_rules_were_made_for(cases: dict, index: int) -> None:
    case = cases[index]
    before, after, corners, _, _ = bench_reader.render_case(case)
    calib = BoardCalibration.from_corners(corners, (after.shape[1], after.shape[0]))
    calib, _ = refine_corners(after, calib)
    r = BoardReader(calib).infer_move(after, case.fen, before)
    assert (r.status, r.move) == ('ok', case.move), r.reason


def test_a_pawn_lying_across_two_squares_is_not_its_move(cases: dict) -> None:
    case = cases[1133]
    assert case.tamper == 'knocked'
    before, after, corners, _, _ = bench_reader.render_case(case)
    calib = BoardCalibration.from_corners(corners, (after.shape[1], after.shape[0]))
    calib, _ = refine_corners(after, calib)
    r = BoardReader(calib).infer_move(after, case.fen, before)
    assert r.best == 'f7f6'         # the pawn lies over f6, as if it had moved there
    assert r.status == 'illegal' and r.move is None, r.reason
    assert 'nothing on a board' in r.reason
