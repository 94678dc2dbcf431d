"""The reader's rules for a capture's square, a moved piece's neighbours and a lying piece.

Benchmark positions (delta_vision.bench_reader, seed 16) that the rules were made for: a
capture whose new piece still reads a little like the captured side's (a light piece in a
glare, a dark one on a light square in a 1280x720 webcam image) and a king whose lean
darkens the empty square beside it, each read `illegal` before the rules; and a pawn
knocked over onto the square in front of it, which was read as the pawn's move; and from a
single image, a knight taken off the board that was read as its move to a square a shadow
crosses.
"""

import chess
import numpy as np
import pytest

from delta_chess import motions
from delta_vision import bench_reader, reader
from delta_vision.calibration import BoardCalibration, refine_corners
from delta_vision.reader import _next_to, BoardReader, ReaderConfig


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


def test_from_one_image_a_piece_taken_off_is_not_a_move_to_a_shadowed_square(cases: dict
                                                                          ) -> None:
    # A near-top-down webcam; white's knight taken off c3. A long shadow crosses the empty
    # light square e2 (white pieces close to the light squares' colour), which then reads
    # 5.6 nats more like a white piece than empty: with no before image that made c3e2.
    case = cases[1091]
    assert case.tamper == 'removed' and case.setting == 'webcam'
    before, after, corners, _, _ = bench_reader.render_case(case)
    calib = BoardCalibration.from_corners(corners, (after.shape[1], after.shape[0]))
    calib, _ = refine_corners(after, calib)
    reader = BoardReader(calib)
    assert reader.infer_move(after, case.fen, before).status == 'illegal'
    r = reader.infer_move(after, case.fen)
    assert r.best == 'c3e2'
    assert r.status == 'ambiguous' and r.move is None, r.reason
    assert 'e2 shows a piece by only' in r.reason
    assert 4.0 < r.arrival < ReaderConfig().single_look
    # without the rule the same reading is the move (what the rule is for)
    loose = BoardReader(calib, ReaderConfig(single_look=-np.inf, single_margin=-np.inf))
    r = loose.infer_move(after, case.fen)
    assert (r.status, r.move) == ('ok', 'c3e2'), r.reason


@pytest.mark.parametrize('index, truth, misread', [(1214, 'h5a5', 'h5e8'), (1234, 'd5d4', 'd5e4')])
def test_from_one_image_a_hard_render_is_not_read_as_another_move(index: int, truth: str,
                                                                  misread: str) -> None:
    # The benchmark's hard setting (a wide lens near the board, a taller set, JPEG 60-75,
    # uneven light): a queen's and a king's move in endgames whose destination reads dark,
    # read from the after image alone as another move of the same piece onto a square that
    # reads a little like a piece (1.2 and 3.9 nats) without the arrival rule.
    case = bench_reader.choose_cases(1000, 16, 40, 60, hard=200, hard_tampered=60)[index]
    assert case.setting == bench_reader.HARD_SETTING and case.move == truth
    _, after, corners, info, _ = bench_reader.render_case(case)
    assert 60 <= info['jpeg'] <= 75
    calib = BoardCalibration.from_corners(corners, (after.shape[1], after.shape[0]))
    calib, _ = refine_corners(after, calib)
    loose = BoardReader(calib, ReaderConfig(single_look=-np.inf)).infer_move(after, case.fen)
    assert (loose.status, loose.move) == ('ok', misread), loose.reason
    r = BoardReader(calib).infer_move(after, case.fen)
    assert r.best == misread and r.status == 'ambiguous' and r.move is None, r.reason
    assert r.arrival < 4.0
