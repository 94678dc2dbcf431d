"""Piece heights from an aligned depth image, and the promoted piece told by its height."""

import json

import chess
import cv2
import numpy as np
import pytest

from delta_bringup import cli as delta_cli
from delta_chess.board import default_pieces
from delta_vision import depth as dp
from delta_vision import render
from delta_vision.calibration import BoardCalibration
from delta_vision.reader import BoardReader, labels_of

NOMINAL = {t: p.height for t, p in default_pieces(1.0).items()}


def frame(board: chess.Board, seed: int) -> render.Frame:
    return render.render(render.Scene.from_board(board), seed=seed)


def metres(f: render.Frame) -> np.ndarray:
    d = f.depth.astype(np.float32) / 1000.0
    d[f.depth == 0] = np.nan
    return d


def calib(f: render.Frame) -> BoardCalibration:
    corners = np.array([f.corners_px[n] for n in ('a1', 'h1', 'h8', 'a8')])
    return BoardCalibration.from_corners(corners, (f.camera.width, f.camera.height))


def test_heights_of_every_piece_type() -> None:
    b = chess.Board('rnbqkbnr/8/8/8/8/8/8/RNBQKBNR w KQkq - 0 1')
    f = frame(b, 1)
    cal = calib(f)
    plane = dp.fit_plane(metres(f), f.camera.K, cal, labels_of(b) == 0)
    assert plane is not None
    assert plane.square_m == pytest.approx(0.028, abs=0.0005)
    heights = dp.square_heights(metres(f), f.camera.K, cal, plane, b.piece_map())
    assert set(heights) == set(b.piece_map())
    for sq, h in heights.items():
        t = b.piece_at(sq).piece_type
        assert h == pytest.approx(NOMINAL[t], abs=0.06), chess.square_name(sq)


@pytest.mark.parametrize('fen, uci', [
    ('8/4P3/8/8/8/2k5/8/4K3 w - - 0 1', 'e7e8q'),
    ('8/4P3/8/8/8/2k5/8/4K3 w - - 0 1', 'e7e8n'),
    ('8/4P3/8/8/8/2k5/8/4K3 w - - 0 1', 'e7e8b'),
    ('r3k3/1P6/8/8/8/8/8/R3K3 w - - 0 1', 'b7b8r'),      # a rook on the board to compare
    ('r3k3/1P6/8/8/8/8/8/R3K3 w - - 0 1', 'b7a8q'),      # a capture that promotes
])
def test_a_promotion_is_read_with_depth_and_ambiguous_without(fen: str, uci: str) -> None:
    b = chess.Board(fen)
    before = frame(b, 1)
    b.push_uci(uci)
    after = frame(b, 2)
    reader = BoardReader(calib(after))
    r = reader.infer_move(after.bgr(), fen, before.bgr(), metres(after), after.camera.K)
    assert (r.status, r.move) == ('ok', uci), r.reason
    for prev in (before.bgr(), None):
        r = reader.infer_move(after.bgr(), fen, prev)
        assert r.move is None and r.status in ('ambiguous', 'illegal'), r.reason


def test_a_rook_with_no_rook_to_compare_is_not_guessed() -> None:
    fen = '8/4P3/8/8/8/2k5/8/4K3 w - - 0 1'
    b = chess.Board(fen)
    before = frame(b, 1)
    b.push_uci('e7e8r')
    after = frame(b, 2)
    r = BoardReader(calib(after)).infer_move(after.bgr(), fen, before.bgr(), metres(after),
                                             after.camera.K)
    assert r.move in (None, 'e7e8r'), r.reason


def test_the_cli_takes_a_depth_png(tmp_path, capsys) -> None:
    fen = '8/4P3/8/8/8/2k5/8/4K3 w - - 0 1'
    b = chess.Board(fen)
    cv2.imwrite(str(tmp_path / 'before.png'), frame(b, 4).bgr())
    b.push_uci('e7e8q')
    f = frame(b, 3)
    cv2.imwrite(str(tmp_path / 'after.png'), f.bgr())
    cv2.imwrite(str(tmp_path / 'depth.png'), f.depth)
    corners = [f'{v:.2f}' for n in ('a1', 'h1', 'h8', 'a8') for v in f.corners_px[n]]
    k = f.camera.K
    argv = ['vision', 'infer-move', '--image', str(tmp_path / 'after.png'), '--before',
            str(tmp_path / 'before.png'), '--fen', fen, '--corners', *corners, '--depth',
            str(tmp_path / 'depth.png')]
    assert delta_cli.main(argv) == 2
    assert '--intrinsics' in capsys.readouterr().err
    intr = [str(v) for v in (k[0, 0], k[1, 1], k[0, 2], k[1, 2])]
    assert delta_cli.main(argv + ['--intrinsics', *intr]) == 0
    res = json.loads(capsys.readouterr().out)
    assert (res['status'], res['move']) == ('ok', 'e7e8q'), res['reason']


def test_promotion_type_decides_a_clear_height_and_refuses_a_midway_one() -> None:
    cands = (chess.QUEEN, chess.ROOK, chess.BISHOP, chess.KNIGHT)
    kings = {chess.KING: [0.983 * NOMINAL[chess.KING]] * 2}     # a king's cross reads low
    # a knight reading a little above its nominal height, towards the far-away bishop
    assert dp.promotion_type(1.18, kings, NOMINAL, cands) == chess.KNIGHT
    assert dp.promotion_type(1.13, kings, NOMINAL, cands) == chess.KNIGHT
    # midway between a rook and a knight, with no rook on the board to compare: no guess
    mid = 0.5 * (NOMINAL[chess.ROOK] + NOMINAL[chess.KNIGHT])
    assert dp.promotion_type(mid, kings, NOMINAL, cands) is None
    # a rook on the board to compare: its own measured height is expected
    with_rook = {**kings, chess.ROOK: [1.09]}
    assert dp.promotion_type(1.09, with_rook, NOMINAL, cands) == chess.ROOK
    # far above every candidate (a hand, a stack): not the queen
    assert dp.promotion_type(2.5, kings, NOMINAL, cands) is None
    assert dp.promotion_type(NOMINAL[chess.QUEEN], kings, NOMINAL, cands) == chess.QUEEN
