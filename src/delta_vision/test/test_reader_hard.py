"""The reader on hard renders: each gives the right move or the right status, never a wrong move.

Knocked-over piece, the robot's arm in view, a hand over the board, an illegal move, no
change, colours used nowhere else, a near-top-down webcam with strong shadows, wood and
JPEG 60, 1280x720 and 320x240 images, a1 at the top right of the image.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import chess
import cv2
import numpy as np
import pytest

from delta_vision import render
from delta_vision.calibration import BoardCalibration
from delta_vision.reader import BoardReader, MoveReading

ITALIAN = 'r1bqkbnr/pppp1ppp/2n5/4p3/2B1P3/5N2/PPPP1PPP/RNBQK2R b KQkq - 3 3'
"""After 1. e4 e5 2. Nf3 Nc6 3. Bc4: black to move."""


def after_move(fen: str, uci: str) -> str:
    b = chess.Board(fen)
    b.push_uci(uci)
    return b.fen()


def scenes(fen: str, uci: str) -> tuple[render.Scene, render.Scene]:
    """Return the scenes of the position `fen` and of the position after the move `uci`."""
    return render.Scene.from_board(fen), render.Scene.from_board(after_move(fen, uci))


def webcam(width: int = 640, height: int = 480, height_m: float = 0.38, turn_deg: float = 20.0,
           tilt_deg: float = 3.0) -> render.CameraModel:
    """Return a webcam almost straight above the board's centre, turned about its axis."""
    g = render.Scene().geometry
    cx, cy = g.center
    pos = (cx + 0.01, cy - 0.008, g.surface_z - height_m)
    t = math.radians(tilt_deg)
    target = (pos[0] + height_m * math.tan(t), pos[1], g.surface_z)
    a = math.radians(turn_deg)
    f = 0.95 * height
    return render.CameraModel.looking_at(pos, target, (math.cos(a), math.sin(a), 0.0),
                                         width=width, height=height, fx=f, fy=f,
                                         cx=width / 2 - 0.5, cy=height / 2 - 0.5)


def shoot(scene_before: render.Scene, scene_after: render.Scene,
          camera: render.CameraModel | None = None, **look: object
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Render both scenes the same way; return before, after (BGR) and the corners."""
    cam = render.DEFAULT_MOUNT if camera is None else camera
    kw = {'lighting': look.get('lighting'), 'appearance': look.get('appearance'),
          'sensor': look.get('sensor')}
    fb = render.render(scene_before, cam, seed=11, **kw)   # type: ignore[arg-type]
    fa = render.render(scene_after, cam, seed=12, **kw)    # type: ignore[arg-type]
    corners = np.array([fa.corners_px[n] for n in ('a1', 'h1', 'h8', 'a8')])
    return fb.bgr(), fa.bgr(), corners


def read(before: np.ndarray, after: np.ndarray, corners: np.ndarray,
         fen: str) -> list[MoveReading]:
    """Read with the before image and without it."""
    cal = BoardCalibration.from_corners(corners, (after.shape[1], after.shape[0]))
    reader = BoardReader(cal)
    return [reader.infer_move(after, fen, before), reader.infer_move(after, fen)]


def expect_move(readings: Sequence[MoveReading], uci: str) -> None:
    for r, mode in zip(readings, ('with before', 'after only')):
        assert (r.status, r.move) == ('ok', uci), f'{mode}: {r.status} {r.move}: {r.reason}'


def expect_status(readings: Sequence[MoveReading], statuses: Sequence[str],
                  after_only: Sequence[str] | None = None) -> None:
    """Assert no move was read, each status in `statuses` (`after_only` for the second)."""
    allowed = (statuses, statuses if after_only is None else after_only)
    for r, mode, ok in zip(readings, ('with before', 'after only'), allowed):
        assert r.move is None, f'{mode}: read a move {r.move} ({r.reason})'
        assert r.status in ok, f'{mode}: {r.status}: {r.reason}'


def knock(scene: render.Scene, square: str, towards: str) -> render.Scene:
    """Return the scene with the piece on `square` tipped over towards `towards`.

    A piece tipping over turns about its base's edge: lying, its middle is half its height
    from where its base stood.
    """
    g = scene.geometry
    (x0, y0), (x1, y1) = g.square_xy(square), g.square_xy(towards)
    n = math.hypot(x1 - x0, y1 - y0)
    ux, uy = (x1 - x0) / n, (y1 - y0) / n
    sq = chess.parse_square(square)
    out = []
    for p in scene.pieces:
        if g.square_at(p.x, p.y) == sq:
            half = 0.5 * g.piece(chess.PIECE_NAMES.index(p.piece_type)).height
            p = dataclasses.replace(p, lying=True, axis=(ux, uy, 0.0), x=p.x + half * ux,
                                    y=p.y + half * uy)
        out.append(p)
    return dataclasses.replace(scene, pieces=tuple(out))


def test_a_knocked_over_piece_is_not_a_move() -> None:
    fen = ITALIAN
    scene = render.Scene.from_board(fen)
    # white's bishop c4 knocked over onto c5 (empty) while black moves nothing
    before, after, corners = shoot(scene, knock(scene, 'c4', 'c5'))
    expect_status(read(before, after, corners, fen), ('illegal',))


def test_a_dark_piece_knocked_onto_a_dark_square_is_not_a_move() -> None:
    fen = ITALIAN
    scene = render.Scene.from_board(fen)
    # black's knight c6 onto c5: black on a dark square looks much like a shadow there, so
    # the reader may see no change at all (the limit of reading occupancy); never a move
    before, after, corners = shoot(scene, knock(scene, 'c6', 'c5'))
    expect_status(read(before, after, corners, fen), ('illegal', 'no_change', 'ambiguous'))


def test_the_robot_arm_over_the_board_is_occluded() -> None:
    fen = ITALIAN
    scene, moved = scenes(fen, 'g8f6')
    g = scene.geometry
    x, y = g.square_xy('e5')
    arm = moved.with_robot_at((x, y, 0.44))
    before, after, corners = shoot(scene, arm)
    expect_status(read(before, after, corners, fen), ('occluded',))


def test_a_hand_over_the_board_is_occluded() -> None:
    fen = ITALIAN
    scene, moved = scenes(fen, 'd7d6')
    g = scene.geometry
    x, y = g.square_xy('d6')
    # the renderer's hand: palm, fingers and forearm reaching in over d6, 5 cm up
    hand = dataclasses.replace(moved, hands=(render.Hand(x, y, g.surface_z - 0.05,
                                                         heading=-math.pi / 2),))
    before, after, corners = shoot(scene, hand)
    # From the one image a hand may not be told from an odd board: no move is read, but it
    # may be called ambiguous or illegal rather than occluded.
    expect_status(read(before, after, corners, fen), ('occluded',),
                  after_only=('occluded', 'ambiguous', 'illegal'))


def test_a_flat_skin_coloured_shape_over_the_board_is_occluded() -> None:
    fen = ITALIAN
    scene, moved = scenes(fen, 'd7d6')
    before, after, corners = shoot(scene, moved)
    cal = BoardCalibration.from_corners(corners, (640, 480))
    hand = after.copy()
    # a palm over d6-f7 and four fingers towards rank 3, skin coloured, shaded
    palm = cal.to_image(np.array([[3.0, 5.2], [6.2, 5.2], [6.4, 7.6], [2.8, 7.6]]))
    cv2.fillConvexPoly(hand, np.round(palm).astype(np.int32), (120, 150, 205), cv2.LINE_AA)
    for k in range(4):
        u = 3.3 + 0.8 * k
        finger = cal.to_image(np.array([[u, 2.6 + 0.3 * k], [u + 0.5, 2.6 + 0.3 * k],
                                        [u + 0.55, 5.4], [u - 0.05, 5.4]]))
        cv2.fillConvexPoly(hand, np.round(finger).astype(np.int32), (105, 135, 190),
                           cv2.LINE_AA)
    hand = cv2.GaussianBlur(hand, (0, 0), 1.0)
    expect_status(read(before, hand, corners, fen), ('occluded',),
                  after_only=('occluded', 'ambiguous', 'illegal'))


def test_an_illegal_move_is_illegal() -> None:
    fen = ITALIAN
    scene = render.Scene.from_board(fen)
    b = chess.Board(fen)
    b.set_piece_at(chess.D5, b.remove_piece_at(chess.F8))     # a bishop to a square off its
    before, after, corners = shoot(scene, render.Scene.from_board(b))   # diagonals
    expect_status(read(before, after, corners, fen), ('illegal',))


def test_no_change_is_no_change() -> None:
    scene = render.Scene.from_board(ITALIAN)
    before, after, corners = shoot(scene, scene)
    expect_status(read(before, after, corners, ITALIAN), ('no_change',))


def test_colours_used_nowhere_else() -> None:
    look = render.Appearance(light_square=(196, 180, 226), dark_square=(96, 60, 120),
                             border=(40, 30, 60), white_pieces=(250, 150, 40),
                             black_pieces=(20, 104, 112), texture='paper',
                             texture_strength=0.5)
    fen = ITALIAN
    before, after, corners = shoot(render.Scene.from_board(fen),
                                   render.Scene.from_board(after_move(fen, 'f8c5')),
                                   appearance=look)
    expect_move(read(before, after, corners, fen), 'f8c5')


def test_near_top_down_webcam_with_strong_shadows_wood_and_jpeg_60() -> None:
    light = render.Lighting(level=0.9, direction=(0.8, 0.35, -0.45), ambient=0.15,
                            shadow=0.9, falloff=0.35)
    look = render.Appearance(texture='wood', texture_strength=1.0)
    sensor = render.SensorModel(noise_sigma=4.0, jpeg_quality=60, blur_sigma=0.8)
    fen = after_move(ITALIAN, 'g8f6')     # white to move: castles
    before, after, corners = shoot(render.Scene.from_board(fen),
                                   render.Scene.from_board(after_move(fen, 'e1g1')),
                                   webcam(), lighting=light, appearance=look, sensor=sensor)
    expect_move(read(before, after, corners, fen), 'e1g1')


@pytest.mark.parametrize('width, height', [(1280, 720), (320, 240)])
def test_large_and_small_images(width: int, height: int) -> None:
    fen = ITALIAN
    before, after, corners = shoot(render.Scene.from_board(fen),
                                   render.Scene.from_board(after_move(fen, 'c6d4')),
                                   webcam(width, height, height_m=0.40, turn_deg=-35.0))
    assert after.shape == (height, width, 3)
    expect_move(read(before, after, corners, fen), 'c6d4')


def test_a1_at_the_top_right_of_the_image() -> None:
    fen = ITALIAN
    g = render.Scene().geometry
    # The image's up is the delta_base direction (cos t, sin t) and its right (-sin t, cos t)
    # (the camera looks down +z): a1's corner, at angle theta from the board's centre, is
    # up and right for t = theta - 45 deg; 15 deg more keeps the board turned in the image.
    (ax, ay), (cx, cy) = g.corners()['a1'], g.center
    cam = webcam(turn_deg=math.degrees(math.atan2(ay - cy, ax - cx)) - 45.0 + 15.0)
    before, after, corners = shoot(render.Scene.from_board(fen),
                                   render.Scene.from_board(after_move(fen, 'a7a5')), cam)
    a1 = corners[0]
    assert a1[0] > 320 and a1[1] < 240, f'a1 corner at {a1}: not the top right'
    expect_move(read(before, after, corners, fen), 'a7a5')
