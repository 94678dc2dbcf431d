"""The renderer's ground truth: projection, markers, depth, occlusion, the robot at home."""

import dataclasses
import math

import chess
import cv2
import numpy as np
import pytest

from delta_chess.board import BoardGeometry
from delta_vision import render as vr

QUIET = vr.SensorModel(noise_sigma=0.0, blur_sigma=0.0, depth_rms_at_1m=0.0,
                      depth_edge_dropout=0.0, vignetting=0.0)
"""No noise, blur or holes: exact pixels for the checks."""
FLAT = vr.Lighting(falloff=0.0, direction=(0.0, 0.0, -1.0))
"""Light from straight above, no fall-off: shadows fall under the pieces."""


def straight_down(height_above_board: float, g: BoardGeometry | None = None) -> vr.CameraModel:
    """Return a camera over the board's centre looking straight down."""
    g = BoardGeometry() if g is None else g
    return vr.CameraModel.looking_at((g.center[0], g.center[1], g.surface_z - height_above_board),
                                    (g.center[0], g.center[1], g.surface_z), (1.0, 0.0, 0.0))


def detect_markers(image_rgb: np.ndarray) -> dict[int, np.ndarray]:
    """Return cv2.aruco's corners (4, 2) by id."""
    det = cv2.aruco.ArucoDetector(vr.marker_dictionary(), cv2.aruco.DetectorParameters())
    corners, ids, _ = det.detectMarkers(cv2.cvtColor(image_rgb, cv2.COLOR_RGB2GRAY))
    if ids is None:
        return {}
    return {int(i): c.reshape(4, 2) for c, i in zip(corners, ids.ravel())}


def test_board_points_project_where_the_corner_homography_says():
    g = dataclasses.replace(BoardGeometry(), yaw=0.3, center=(0.01, -0.02))
    frame = vr.render(vr.Scene(geometry=g), sensor=QUIET)
    names = ['a1', 'h1', 'h8', 'a8']
    h = g.half
    src = np.array([[-h, -h], [h, -h], [h, h], [-h, h]], dtype=np.float64)
    dst = np.array([frame.corners_px[n] for n in names])
    hom = cv2.getPerspectiveTransform(src.astype(np.float32), dst.astype(np.float32))
    rng = np.random.default_rng(4)
    pts_b = rng.uniform(-h, h, size=(50, 2))
    via_h = cv2.perspectiveTransform(pts_b.reshape(-1, 1, 2), hom).reshape(-1, 2)
    pts = np.array([(*g.to_base(x, y), g.surface_z) for x, y in pts_b])
    direct = frame.camera.project(pts)
    assert np.abs(via_h - direct).max() < 0.02
    # and the image agrees: every light square's centre is brighter than every dark one's
    gray = cv2.cvtColor(frame.color, cv2.COLOR_RGB2GRAY).astype(float)
    light, dark = [], []
    for sq in chess.SQUARES:
        u, v = frame.squares_px[chess.square_name(sq)]
        val = gray[int(round(v)), int(round(u))]
        (light if (chess.square_file(sq) + chess.square_rank(sq)) % 2 else dark).append(val)
    assert min(light) > max(dark) + 30


def test_grid_and_square_centres_agree_with_the_corners():
    frame = vr.render(vr.Scene(), sensor=QUIET)
    assert np.allclose(frame.grid_px[0, 0], frame.corners_px['a1'])
    assert np.allclose(frame.grid_px[0, 8], frame.corners_px['h1'])
    assert np.allclose(frame.grid_px[8, 8], frame.corners_px['h8'])
    assert np.allclose(frame.grid_px[8, 0], frame.corners_px['a8'])
    e4 = np.mean(frame.grid_px[3:5, 4:6].reshape(-1, 2), axis=0)
    assert np.linalg.norm(e4 - np.array(frame.squares_px['e4'])) < 0.5


@pytest.mark.parametrize('camera', [
    vr.DEFAULT_MOUNT,
    vr.DEFAULT_MOUNT.moved((0.004, -0.003, 0.004), np.radians([1.0, -1.0, 1.0])),
    dataclasses.replace(vr.DEFAULT_MOUNT, distortion=(-0.12, 0.05, 0.001, -0.001, 0.0)),
    vr.CameraModel.looking_at((0.0, -0.3, 0.2), (0.0, 0.0, 0.499), (0.0, 1.0, 0.0)),
], ids=['default', 'perturbed', 'distorted', 'oblique'])
def test_aruco_finds_the_four_markers_where_the_truth_says(camera):
    scene = vr.Scene.from_board(chess.Board()).with_robot_at(BoardGeometry().home)
    frame = vr.render(scene, camera, seed=2)
    # (cv2.aruco also reports false markers among the pieces now and then: id 17 once)
    found = {i: c for i, c in detect_markers(frame.color).items() if i in range(4)}
    assert sorted(found) == [0, 1, 2, 3]
    for i, corners in found.items():
        assert np.abs(corners - frame.markers_px[i]).max() < 1.5, i
    # marker 0 is beside a1, 2 beside h8
    a1 = np.array(frame.corners_px['a1'])
    h8 = np.array(frame.corners_px['h8'])
    assert np.linalg.norm(found[0].mean(axis=0) - a1) < np.linalg.norm(found[2].mean(axis=0) - a1)
    assert np.linalg.norm(found[2].mean(axis=0) - h8) < np.linalg.norm(found[0].mean(axis=0) - h8)


def test_a_distorted_frame_bends_straight_lines_as_its_coefficients_say():
    cam = dataclasses.replace(vr.DEFAULT_MOUNT, distortion=(-0.25, 0.08, 0.0, 0.0, 0.0))
    frame = vr.render(vr.Scene(), cam, sensor=QUIET)
    plain = vr.render(vr.Scene(), vr.DEFAULT_MOUNT, sensor=QUIET)
    # the truth moves with the distortion (pulled toward the centre by k1 < 0: r (1 + k1 r^2
    # + k2 r^4), r = 0.31 at h8: 4.4 px)
    c = np.array([cam.cx, cam.cy])
    for n in ('a1', 'h8'):
        assert np.linalg.norm(np.array(frame.corners_px[n]) - c) < \
            np.linalg.norm(np.array(plain.corners_px[n]) - c) - 3
    # and so does the image: the board's corner a1 (dark square against the border) is
    # where corners_px says: the a1 square is dark just inside it, the border just outside
    gray = cv2.cvtColor(frame.color, cv2.COLOR_RGB2GRAY).astype(float)
    a1 = np.array(frame.corners_px['a1'])
    inside = np.array(frame.squares_px['a1'])
    probe_in = a1 + 0.3 * (inside - a1)
    probe_out = a1 - 0.25 * (inside - a1)
    g_in = gray[int(round(probe_in[1])), int(round(probe_in[0]))]
    g_out = gray[int(round(probe_out[1])), int(round(probe_out[0]))]
    look = vr.Appearance()
    assert (g_in > g_out) == (sum(look.dark_square) > sum(look.border))


def test_depth_of_the_board_surface_is_the_camera_distance():
    g = BoardGeometry()
    cam = straight_down(0.45)
    frame = vr.render(vr.Scene(), cam, sensor=QUIET)
    play, _ = vr.region_masks(cam, g)
    d = frame.depth[play].astype(float)
    assert np.all(np.abs(d - 450.0) <= 1.0)
    # tilted: the depth along the optical axis of each board point, from the pose
    frame = vr.render(vr.Scene(), vr.DEFAULT_MOUNT, sensor=QUIET)
    for name in ('a1', 'e4', 'h8'):
        u, v = frame.squares_px[name]
        z_cam = vr.DEFAULT_MOUNT.to_camera([(*g.square_xy(name), g.surface_z)])[0, 2]
        assert abs(int(frame.depth[int(round(v)), int(round(u))]) - 1000 * z_cam) <= 1.5, name


def test_depth_noise_grows_with_the_square_of_the_distance():
    cam = straight_down(0.45)
    sens = dataclasses.replace(QUIET, depth_rms_at_1m=vr.D435_DEPTH_RMS_AT_1M)
    frame = vr.render(vr.Scene(), cam, sensor=sens, seed=1)
    play, _ = vr.region_masks(cam, BoardGeometry())
    d = frame.depth[play].astype(float)
    expected = 1000 * vr.D435_DEPTH_RMS_AT_1M * 0.45 ** 2     # 0.73 mm
    assert abs(np.median(d) - 450.0) <= 0.5
    assert 0.7 * expected < np.std(d) < 1.3 * math.hypot(expected, 0.29)   # plus rounding


def test_a_piece_top_is_nearer_than_the_board_by_its_height():
    g = BoardGeometry()
    cam = straight_down(0.45)
    king = vr.Piece('king', 'white', *g.square_xy('e4'))
    frame = vr.render(vr.Scene(pieces=(king,)), cam, sensor=QUIET)
    mask = frame.labels == 0
    assert mask.sum() > 100
    top = frame.depth[mask].min()
    height = g.piece(chess.KING).height
    assert abs(top - 1000 * (0.45 - height)) <= 2.0
    assert frame.depth[mask].max() <= 450      # its foot stands on the board
    # the depth edge around the piece: the board's depth right beside it
    u, v = frame.squares_px['e4']
    ring = int(0.5 * g.square * cam.fx / 0.45) + 3
    assert abs(int(frame.depth[int(v), int(u) + ring]) - 450) <= 1


def test_occupancy_truth_is_the_position():
    board = chess.Board('r1bqkb1r/pppp1ppp/2n2n2/4p3/2B1P3/5N2/PPPP1PPP/RNBQK2R w KQkq - 4 4')
    scene = vr.Scene.from_board(board)
    lying = vr.Piece('pawn', 'black', *scene.geometry.square_xy('d4'), lying=True,
                    axis=(1.0, 0.0, 0.0))
    scene = dataclasses.replace(scene, pieces=scene.pieces + (lying,))
    frame = vr.render(scene, seed=1)
    expected = {chess.square_name(sq): ('white' if p.color else 'black',
                                        vr.PIECE_NAMES[p.piece_type])
                for sq, p in board.piece_map().items()}
    assert frame.occupancy == expected
    assert frame.lying == [('d4', 'black', 'pawn')]
    occ = frame.occupancy_array()
    assert occ[chess.E4] == 1 and occ[chess.E5] == 2 and occ[chess.E3] == 0


def test_the_nearer_object_hides_the_farther_one():
    g = BoardGeometry()
    # an oblique camera looking along +y: e2's pawn stands in front of e4's king
    cam = vr.CameraModel.looking_at((g.square_xy('e1')[0], -0.40, 0.40),
                                   (*g.square_xy('e4'), g.surface_z), (0.0, 0.0, -1.0))
    pawn = vr.Piece('pawn', 'white', *g.square_xy('e2'))
    king = vr.Piece('king', 'black', *g.square_xy('e4'))
    both = vr.render(vr.Scene(pieces=(pawn, king)), cam, sensor=QUIET)
    alone = vr.render(vr.Scene(pieces=(king,)), cam, sensor=QUIET)
    pawn_px = both.labels == 0
    behind = (alone.labels == 0) & pawn_px     # where the king would be seen without the pawn
    assert behind.sum() > 30
    assert np.all(both.labels[behind] == 0)
    assert np.all(both.depth[behind] < alone.depth[behind])
    # the robot's fingers over a square hide the piece they are about to grasp
    g_z = g.grasp_z(chess.KING)
    above = vr.Scene(pieces=(king,)).with_robot_at((*g.square_xy('e4'), g_z - 0.03))
    frame = vr.render(above, vr.DEFAULT_MOUNT, sensor=QUIET)
    seen_alone = vr.render(vr.Scene(pieces=(king,)), vr.DEFAULT_MOUNT, sensor=QUIET).labels == 0
    hidden = seen_alone & (frame.labels == vr.ROBOT)
    assert hidden.sum() > 0.3 * seen_alone.sum()


def test_the_robot_at_home_leaves_the_board_slots_and_markers_in_view():
    g = BoardGeometry()
    g.validate()
    # every slot holds a king (the tallest piece), the board the start position
    kings = tuple(vr.Piece('king', 'white', *s.xy) for s in g.slots())
    scene = vr.Scene.from_board(chess.Board(), geometry=g)
    scene = dataclasses.replace(scene, pieces=scene.pieces + kings)

    def covered(home, camera):
        frame = vr.render(scene.with_robot_at(home), camera, sensor=QUIET)
        alone = vr.render(scene, camera, sensor=QUIET)
        play, slots = vr.region_masks(camera, g)
        markers = np.zeros(play.shape, np.uint8)
        for c in alone.markers_px.values():
            cv2.fillConvexPoly(markers, np.round(c).astype(np.int32), 1)
        wanted = play | slots | markers.astype(bool) | (alone.labels >= 0)
        robot = frame.labels == vr.ROBOT
        assert robot.sum() > 1000          # the robot is in the picture, beside the board
        return int((robot & wanted).sum())

    assert covered(g.home, vr.DEFAULT_MOUNT) == 0
    for k, (dp, dr) in enumerate([((0.004, 0.004, -0.004), (0.0175, -0.0175, 0.0)),
                                  ((-0.004, -0.004, 0.004), (-0.0175, 0.0175, 0.0175))]):
        assert covered(g.home, vr.DEFAULT_MOUNT.moved(dp, dr)) == 0, k
    # the old home, 4 cm nearer the board, is in the way: the check can fail
    assert covered((0.0, 0.15, 0.41), vr.DEFAULT_MOUNT) > 100


def test_light_level_scales_the_image_and_shadows_fall_away_from_the_light():
    g = BoardGeometry()
    cam = straight_down(0.45)
    scene = vr.Scene(pieces=(vr.Piece('king', 'white', *g.square_xy('d4')),))
    light = vr.Lighting(falloff=0.0, direction=(1.0, 0.0, -1.0), ambient=0.3, shadow=0.8)
    bright = vr.render(scene, cam, light, sensor=QUIET)
    dim = vr.render(scene, cam, dataclasses.replace(light, level=0.5), sensor=QUIET)
    play, _ = vr.region_masks(cam, g)
    ratio = dim.color[play].mean() / bright.color[play].mean()
    assert 0.47 < ratio < 0.53
    # light toward +x: the shadow lies on -x of the piece, one square away
    gray = cv2.cvtColor(bright.color, cv2.COLOR_RGB2GRAY).astype(float)
    x, y = g.square_xy('d4')
    reach = 0.6 * g.piece(chess.KING).height      # shadow length h / tan(45 deg) = h
    probe = cam.project([(x - reach, y, g.surface_z), (x + reach, y, g.surface_z)])
    shadow_side, lit_side = (gray[int(round(v)), int(round(u))] for u, v in probe)
    # both probes fall on the same square colour (d4's neighbours c4 and e4 are light)
    assert shadow_side < 0.6 * lit_side


def test_each_piece_type_has_its_own_silhouette():
    g = BoardGeometry()
    z = g.surface_z - 0.02
    cam = vr.CameraModel.looking_at((0.0, -0.25, z), (0.0, 0.0, z), (0.0, 0.0, -1.0),
                                    fx=2000.0, fy=2000.0)
    masks = {}
    for t in vr.PIECE_TYPES:
        frame = vr.render(vr.Scene(pieces=(vr.Piece(t, 'white', 0.0, 0.0, yaw=0.0),)), cam,
                         sensor=QUIET)
        masks[t] = frame.labels == 0
        assert masks[t].sum() > 500, t
    for a in vr.PIECE_TYPES:
        for b in vr.PIECE_TYPES:
            if a < b:
                iou = (masks[a] & masks[b]).sum() / (masks[a] | masks[b]).sum()
                assert iou < 0.85, (a, b, iou)
    # the knight looks one way: its silhouette is not mirror-symmetric
    k = masks['knight']
    assert (k & k[:, ::-1]).sum() / (k | k[:, ::-1]).sum() < 0.9


def test_a_lying_piece_lies_on_the_board():
    g = BoardGeometry()
    cam = straight_down(0.45)
    queen = vr.Piece('queen', 'black', *g.square_xy('d4'), lying=True, axis=(0.0, 1.0, 0.0))
    frame = vr.render(vr.Scene(pieces=(queen,)), cam, sensor=QUIET)
    ys, xs = np.nonzero(frame.labels == 0)
    spec = g.piece(chess.QUEEN)
    px_per_m = cam.fx / 0.45
    # long along y (image column direction for this camera: image up is +x), its height
    # spread over the board; seen from above it is no taller than its diameter
    extent_y = (xs.max() - xs.min()) / px_per_m
    assert abs(extent_y - spec.height) < 0.15 * spec.height
    assert 1000 * 0.45 - frame.depth[frame.labels == 0].min() <= 1000 * spec.diameter + 1.5


def test_renders_repeat_with_a_seed_and_vary_without():
    scene = vr.Scene.from_board(chess.Board())
    a = vr.render(scene, seed=7)
    b = vr.render(scene, seed=7)
    c = vr.render(scene, seed=8)
    assert np.array_equal(a.color, b.color) and np.array_equal(a.depth, b.depth)
    assert not np.array_equal(a.color, c.color)


def test_perturb_stays_within_its_ranges():
    scene = vr.Scene.from_board(chess.Board())
    rng = np.random.default_rng(3)
    var = vr.Variation()
    offsets, moves, looks = [], [], set()
    for _ in range(40):
        s, cam, light, look, sens = vr.perturb(scene, vr.DEFAULT_MOUNT, rng, var)
        offsets += [math.hypot(p.x - q.x, p.y - q.y) for p, q in zip(s.pieces, scene.pieces)]
        moves.append(np.abs(np.subtract(cam.position, vr.DEFAULT_MOUNT.position)).max())
        looks.add((look.white_pieces, look.dark_square))
        assert var.light_level[0] <= light.level <= var.light_level[1]
        assert sens.jpeg_quality == 0 or 35 <= sens.jpeg_quality <= 95
        cos = float(np.clip(np.trace(cam.rotation.T @ vr.DEFAULT_MOUNT.rotation) / 2 - 0.5,
                            -1, 1))
        assert math.degrees(math.acos(cos)) <= math.sqrt(3) * var.camera_tilt_deg + 1e-6
    assert max(offsets) <= 0.006 + 1e-12 and max(offsets) > 0.005
    assert max(moves) <= 0.004 and max(moves) > 0.002
    assert len(looks) == 40


def test_a_perturbed_render_still_matches_its_own_truth():
    scene = vr.Scene.from_board(chess.Board())
    rng = np.random.default_rng(11)
    s, cam, light, look, sens = vr.perturb(scene, vr.DEFAULT_MOUNT, rng)
    frame = vr.render(s, cam, light, look, dataclasses.replace(sens, jpeg_quality=0), seed=1)
    assert frame.camera == cam
    found = {i: c for i, c in detect_markers(frame.color).items() if i in range(4)}
    assert len(found) >= 3
    for i, corners in found.items():
        assert np.abs(corners - frame.markers_px[i]).max() < 2.0


def test_bad_input_is_refused_with_its_name():
    with pytest.raises(vr.RenderError, match='piece_type'):
        vr.Piece('queenx', 'white', 0.0, 0.0)
    with pytest.raises(vr.RenderError, match='side'):
        vr.Piece('queen', 'red', 0.0, 0.0)
    with pytest.raises(vr.RenderError, match='above the board'):
        vr.Lighting(direction=(0.0, 0.0, 1.0))
    with pytest.raises(vr.RenderError, match='width'):
        vr.CameraModel(width=0)
    with pytest.raises(vr.RenderError, match='joints'):
        vr.Scene(joints=(0.0,) * 8)
    with pytest.raises(vr.RenderError, match='texture'):
        vr.Appearance(texture='marble')
    with pytest.raises(vr.RenderError, match='jpeg_quality'):
        vr.SensorModel(jpeg_quality=101)
    with pytest.raises(vr.RenderError, match='image_up'):
        vr.CameraModel.looking_at((0, 0, 0), (0, 0, 1), (0, 0, 1))


def test_camera_info_is_plumb_bob_with_k_and_p():
    info = vr.DEFAULT_MOUNT.camera_info()
    assert info['distortion_model'] == 'plumb_bob'
    assert info['k'] == [615.0, 0.0, 320.0, 0.0, 615.0, 240.0, 0.0, 0.0, 1.0]
    assert info['p'][:3] == [615.0, 0.0, 320.0] and info['p'][3] == 0.0
    assert len(info['d']) == 5


def test_a_hand_over_the_board_hides_what_is_under_it():
    g = BoardGeometry()
    scene = vr.Scene.from_board(chess.Board())
    e2 = g.square_xy('e2')
    hand = vr.Hand(*e2, g.surface_z - 0.06, heading=0.0)
    frame = vr.render(dataclasses.replace(scene, hands=(hand,)), sensor=QUIET)
    plain = vr.render(scene, sensor=QUIET)
    hand_px = frame.labels == vr.HAND
    assert hand_px.sum() > 5000
    u, v = frame.squares_px['e2']
    assert frame.labels[int(v), int(u)] == vr.HAND                 # right over e2
    pawn = next(i for i, p in enumerate(scene.pieces) if g.square_at(p.x, p.y) == chess.E2)
    seen = plain.labels == pawn
    assert (seen & hand_px).sum() > 0.9 * seen.sum()             # the e2 pawn is hidden
    # nearer than the board and the pieces under it: 6 cm above the board at the palm
    board_mm = vr.DEFAULT_MOUNT.to_camera([(*e2, g.surface_z)])[0, 2] * 1000
    assert board_mm - frame.depth[int(v), int(u)] > 45


def test_glare_brightens_the_board_where_it_is_and_grain_marks_the_pieces():
    g = BoardGeometry()
    scene = vr.Scene.from_board(chess.Board())
    plain = vr.render(scene, sensor=QUIET)
    glare = vr.render(scene, lighting=vr.Lighting(glare=0.8, glare_at=g.square_xy('d4')),
                      sensor=QUIET)
    gray_p = cv2.cvtColor(plain.color, cv2.COLOR_RGB2GRAY).astype(float)
    gray_g = cv2.cvtColor(glare.color, cv2.COLOR_RGB2GRAY).astype(float)
    for name, more in (('d4', 120), ('h8', -1)):
        u, v = plain.squares_px[name]
        diff = gray_g[int(v), int(u)] - gray_p[int(v), int(u)]
        assert (diff > more) if more > 0 else abs(diff) <= 1, (name, diff)
    flat = vr.render(scene, appearance=vr.Appearance(piece_grain=0.0), sensor=QUIET)
    grainy = vr.render(scene, appearance=vr.Appearance(piece_grain=1.0), sensor=QUIET)
    on_pieces = flat.labels >= 0
    change = np.abs(grainy.color.astype(int) - flat.color)[on_pieces].mean()
    assert change > 5.0
    assert np.array_equal(grainy.color[~on_pieces], flat.color[~on_pieces])
