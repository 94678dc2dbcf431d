"""Board calibration: corners checked, orientation kept, camera position, ArUco markers."""

import cv2
import numpy as np
import pytest

from delta_vision.calibration import (
    BOARD_CORNERS_UV,
    BoardCalibration,
    MarkerLayout,
    refine_corners,
)
from delta_vision.errors import BoardNotFoundError

SQUARE_CORNERS = np.array([[120.0, 440.0], [520.0, 440.0], [520.0, 40.0], [120.0, 40.0]])


def project(K: np.ndarray, R: np.ndarray, t: np.ndarray, uvw: np.ndarray) -> np.ndarray:
    p = (K @ (R @ uvw.T + t[:, None])).T
    return p[:, :2] / p[:, 2:]


def look_at(eye: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation board->camera (z forward, y down in the image) and translation."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 1.0, 0.0])
    if np.linalg.norm(x) < 1e-6:
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.vstack([x, y, z])
    return R, -R @ eye


def test_corners_map_to_the_board_corners_and_back() -> None:
    cal = BoardCalibration.from_corners(SQUARE_CORNERS, (640, 480))
    np.testing.assert_allclose(cal.to_image(BOARD_CORNERS_UV), SQUARE_CORNERS, atol=1e-6)
    np.testing.assert_allclose(cal.to_board([[320.0, 240.0]]), [[4.0, 4.0]], atol=1e-9)
    assert cal.px_per_square == pytest.approx(50.0)


def test_any_rotation_of_the_board_in_the_image() -> None:
    # a1 at the top right: the board seen from black's side, turned
    rotated = np.roll(SQUARE_CORNERS, 2, axis=0)
    cal = BoardCalibration.from_corners(rotated, (640, 480))
    # the centre of a1 lies in the top-right square of the image
    x, y = cal.to_image([[0.5, 0.5]])[0]
    assert x > 470 and y < 90
    mirrored = SQUARE_CORNERS[[1, 0, 3, 2]]   # a mirrored webcam image
    x, y = BoardCalibration.from_corners(mirrored, (640, 480)).to_image([[0.5, 0.5]])[0]
    assert x > 470 and y > 390


@pytest.mark.parametrize('corners, words', [
    (SQUARE_CORNERS[[0, 2, 1, 3]], 'convex'),                       # crossed
    ([[100, 100], [300, 100], [500, 100], [100, 300]], 'convex'),    # three collinear
    (SQUARE_CORNERS + [0.0, 100.0], 'outside'),
    (SQUARE_CORNERS * 0.05, 'too small'),
    ([[1, 2], [3, 4]], r'4 \(x, y\)'),
    ([[np.nan, 0]] * 4, 'finite'),
])
def test_bad_corners_are_refused_with_the_reason(corners: object, words: str) -> None:
    with pytest.raises(BoardNotFoundError, match=words):
        BoardCalibration.from_corners(corners, (640, 480))  # type: ignore[arg-type]


def test_camera_position_from_an_oblique_view() -> None:
    K = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
    eye = np.array([5.0, -3.0, 14.0])        # squares: beyond rank 1, 14 squares up
    R, t = look_at(eye, np.array([4.0, 4.5, 0.0]))
    corners = project(K, R, t, np.column_stack([BOARD_CORNERS_UV, np.zeros(4)]))
    cal = BoardCalibration.from_corners(corners, (640, 480))
    assert cal.focal_px == pytest.approx(600.0, rel=0.05)
    np.testing.assert_allclose(cal.camera_uvw, eye, atol=0.6)


def test_camera_position_from_a_top_down_view_with_the_focal_length() -> None:
    K = np.array([[615.0, 0, 319.5], [0, 615.0, 239.5], [0, 0, 1]])
    eye = np.array([4.2, 3.7, 11.0])
    R, t = look_at(eye, eye - [0.0, 0.0, 1.0])
    corners = project(K, R, t, np.column_stack([BOARD_CORNERS_UV, np.zeros(4)]))
    cal = BoardCalibration.from_corners(corners, (640, 480), focal_px=615.0)
    np.testing.assert_allclose(cal.camera_uvw, eye, atol=0.05)
    # a point 2 squares up over h8's centre appears further out, on the line from the nadir
    top = cal.lean(np.array([[7.5, 7.5]]), 2.0)[0]
    expect = eye[:2] + (np.array([7.5, 7.5]) - eye[:2]) * 11.0 / 9.0
    np.testing.assert_allclose(top, expect, atol=1e-6)
    # and that is where the camera sees it
    seen = project(K, R, t, np.array([[7.5, 7.5, 2.0]]))
    np.testing.assert_allclose(cal.to_board(seen)[0], expect, atol=0.05)


def marker_image(layout: MarkerLayout, hide: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Markers and a board outline drawn top-down, then seen in perspective."""
    px = 40.0        # pixels per square on the top-down sheet
    margin = 3.0     # squares around the playing area
    n = int((8 + 2 * margin) * px)
    sheet = np.full((n, n), 235, np.uint8)
    aruco = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    side = layout.marker_side / layout.square

    def to_sheet(u: float, v: float) -> tuple[float, float]:
        return (u + margin) * px, (8 + margin - v) * px

    for k, (i, c) in enumerate(zip(layout.ids, layout.centers_uv())):
        if k == hide:
            continue
        m = int(side * px)
        img = cv2.aruco.generateImageMarker(aruco, i, m)
        # a white quiet zone around the marker
        x0, y0 = to_sheet(c[0] - side / 2, c[1] + side / 2)
        sheet[int(y0):int(y0) + m, int(x0):int(x0) + m] = img
    a = np.array([to_sheet(u, v) for u, v in BOARD_CORNERS_UV], np.float32)
    cv2.polylines(sheet, [a.astype(np.int32)], True, 60, 2)
    dst = np.array([[180, 380], [470, 395], [450, 100], [190, 85]], np.float32)
    H = cv2.getPerspectiveTransform(a, dst)
    img = cv2.warpPerspective(sheet, H, (640, 480), borderValue=200)
    return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR), dst.astype(np.float64)


def test_markers_give_the_playing_area() -> None:
    layout = MarkerLayout()
    img, truth = marker_image(layout)
    cal = BoardCalibration.from_markers(img, layout)
    assert cal.source == 'markers'
    np.testing.assert_allclose(cal.corners_px, truth, atol=2.5)


def test_a_hidden_marker_is_named() -> None:
    layout = MarkerLayout()
    img, _ = marker_image(layout, hide=2)
    with pytest.raises(BoardNotFoundError, match=r'id 2 \(h8\)'):
        BoardCalibration.from_markers(img, layout)


START = 'rnbqkbnr/pppppppp/8/8/8/8/PPPPPPPP/RNBQKBNR w KQkq - 0 1'


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_corners_a_few_pixels_off_are_moved_onto_the_grid(seed: int) -> None:
    from synthetic import draw

    truth = np.array([[150.0, 420.0], [490.0, 430.0], [480.0, 70.0], [160.0, 60.0]])
    img, _ = draw(START, corners=truth, seed=seed)
    rng = np.random.default_rng(seed)
    clicked = truth + rng.uniform(-5.0, 5.0, truth.shape)
    cal = BoardCalibration.from_corners(clicked, (640, 480))
    refined, fit = refine_corners(img, cal)
    assert fit['accepted'] == 1.0 and fit['crossings'] >= 40, fit
    assert np.abs(clicked - truth).max() > 2.5
    np.testing.assert_allclose(refined.corners_px, truth, atol=1.0)


def test_a_rendered_board_with_pieces_and_a_tilted_webcam() -> None:
    import chess

    from delta_vision import render

    scene = render.Scene.from_board(chess.Board())
    g = scene.geometry
    cam = render.CameraModel.looking_at((g.center[0] + 0.01, g.center[1], g.surface_z - 0.36),
                                        (g.center[0] + 0.03, g.center[1], g.surface_z),
                                        (0.6, 0.8, 0.0), fx=450.0, fy=450.0)
    f = render.render(scene, cam, sensor=render.SensorModel(noise_sigma=4.0, jpeg_quality=70),
                      seed=3)
    truth = np.array([f.corners_px[n] for n in ('a1', 'h1', 'h8', 'a8')])
    clicked = truth + np.array([[3.0, -3.0], [-4.0, 2.0], [2.0, 4.0], [-3.0, -4.0]])
    refined, fit = refine_corners(f.bgr(), BoardCalibration.from_corners(clicked, (640, 480)))
    assert fit['accepted'] == 1.0, fit
    # every square's centre where the renderer put it, within a twentieth of a square
    names = [f'{c}{r}' for r in range(1, 9) for c in 'abcdefgh']
    centres = np.array([f.squares_px[n] for n in names])
    uv = np.array([[(k % 8) + 0.5, (k // 8) + 0.5] for k in range(64)])
    before = np.linalg.norm(BoardCalibration.from_corners(clicked, (640, 480)).to_image(uv)
                            - centres, axis=1).max()
    after = np.linalg.norm(refined.to_image(uv) - centres, axis=1).max()
    assert after < 0.05 * refined.px_per_square < before, (before, after)


def test_no_grid_or_corners_in_the_wrong_order_leave_the_calibration_as_given() -> None:
    from synthetic import draw

    img, corners = draw(START)
    for image, pts in ((np.full((480, 640, 3), 128, np.uint8), corners),
                       (img, np.roll(corners, 1, axis=0))):
        cal = BoardCalibration.from_corners(pts, (640, 480))
        refined, fit = refine_corners(image, cal)
        assert fit['accepted'] == 0.0 and refined is cal, fit
