"""sim_camera's rules without ROS: parameters to a render configuration, world to pieces."""

import dataclasses
import math

import pytest

from delta_vision import render as vr
from delta_vision import sim_camera_core as core


def defaults() -> dict:
    """Return sim_camera's default parameter values, as the node declares them."""
    m, light, look, s = vr.DEFAULT_MOUNT, vr.Lighting(), vr.Appearance(), vr.SensorModel()
    return {'width': m.width, 'height': m.height, 'fx': m.fx, 'fy': m.fy, 'cx': m.cx,
            'cy': m.cy, 'distortion': list(m.distortion),
            'mount_position': list(vr.MOUNT_POSITION), 'mount_look_at': list(vr.MOUNT_TARGET),
            'mount_image_up': list(vr.MOUNT_IMAGE_UP), 'light_level': light.level,
            'light_direction': list(light.direction), 'ambient': light.ambient,
            'shadow': light.shadow, 'falloff': light.falloff, 'noise_sigma': s.noise_sigma,
            'blur_sigma': s.blur_sigma, 'jpeg_quality': 0, 'depth_rms_at_1m': s.depth_rms_at_1m,
            'light_square': list(look.light_square), 'dark_square': list(look.dark_square),
            'white_pieces': list(look.white_pieces), 'black_pieces': list(look.black_pieces),
            'texture': look.texture, 'gripper_opening': 0.03}


def test_the_default_parameters_are_the_default_mount_and_look():
    cfg = core.render_config(defaults())
    assert cfg.camera.position == vr.DEFAULT_MOUNT.position
    assert cfg.camera.orientation == pytest.approx(vr.DEFAULT_MOUNT.orientation, abs=1e-12)
    assert cfg.lighting == vr.Lighting()
    assert cfg.appearance == vr.Appearance()
    assert cfg.sensor == vr.SensorModel()


def test_each_parameter_reaches_the_configuration():
    p = defaults()
    p.update(width=1280, height=720, fx=920.0, distortion=[0.1, 0.0, 0.0, 0.0, 0.0],
             mount_position=[0.0, -0.1, 0.0], light_level=0.5, jpeg_quality=70,
             texture='paper', dark_square=[10, 20, 30], gripper_opening=0.02)
    cfg = core.render_config(p)
    assert (cfg.camera.width, cfg.camera.height, cfg.camera.fx) == (1280, 720, 920.0)
    assert cfg.camera.distortion[0] == 0.1 and cfg.camera.position == (0.0, -0.1, 0.0)
    # the optical axis still passes through the look-at point
    axis = cfg.camera.rotation[:, 2]
    to_target = [a - b for a, b in zip(vr.MOUNT_TARGET, cfg.camera.position)]
    cross = [axis[1] * to_target[2] - axis[2] * to_target[1],
             axis[2] * to_target[0] - axis[0] * to_target[2],
             axis[0] * to_target[1] - axis[1] * to_target[0]]
    assert max(abs(c) for c in cross) < 1e-12
    assert cfg.lighting.level == 0.5 and cfg.sensor.jpeg_quality == 70
    assert cfg.appearance.texture == 'paper' and cfg.appearance.dark_square == (10, 20, 30)
    assert cfg.gripper_opening == 0.02


@pytest.mark.parametrize('change, words', [
    ({'mount_image_up': [0.0, 0.09, 0.469]}, 'parallel'),     # along the optical axis
    ({'mount_look_at': list(vr.MOUNT_POSITION)}, 'target - position'),
    ({'light_direction': [0.0, 0.0, 1.0]}, 'above the board'),
    ({'distortion': [0.0, 0.0]}, 'distortion must be 5'),
    ({'dark_square': [0, 0, 300]}, 'dark_square'),
    ({'texture': 'marble'}, 'texture'),
    ({'gripper_opening': 0.5}, 'gripper_opening'),
])
def test_a_bad_combination_is_refused_with_the_reason(change, words):
    p = defaults()
    p.update(change)
    with pytest.raises(vr.RenderError, match=words):
        core.render_config(p)


def test_a_missing_parameter_is_named():
    p = defaults()
    del p['fx']
    with pytest.raises(vr.RenderError, match="'fx'"):
        core.render_config(p)


def test_world_objects_become_pieces():
    objs = [
        core.WorldPiece('queen', core.COLOR_WHITE, (0.01, 0.02, 0.47), False, (0.0, 0.0, -1.0)),
        core.WorldPiece('', 0, (0.0, 0.0, 0.48), False, (0.0, 0.0, -1.0)),       # a block
        core.WorldPiece('pawn', 0, (0.0, 0.0, 0.48), False, (0.0, 0.0, -1.0)),   # no side
        core.WorldPiece('knight', core.COLOR_BLACK, (0.03, 0.0, 0.49), True, (0.0, 2.0, 0.0)),
        core.WorldPiece('rook', core.COLOR_BLACK, (0.0, 0.05, 0.45), True, (0.0, 0.0, 0.0)),
        core.WorldPiece('knight', core.COLOR_BLACK, (0.0, 0.0, 0.48), False, (0.0, 0.0, -1.0),
                        (0.012, 0.012, 0.02)),
    ]
    pieces = core.pieces_from_world(objs)
    assert [(p.piece_type, p.side) for p in pieces] == [
        ('queen', 'white'), ('knight', 'black'), ('rook', 'black'), ('knight', 'black')]
    q = pieces[0]
    assert (q.x, q.y, q.z, q.lying) == (0.01, 0.02, 0.47, False)
    assert pieces[1].lying and pieces[1].axis == (0.0, 1.0, 0.0)       # normalised
    assert pieces[2].axis == (1.0, 0.0, 0.0)                           # none given: a default
    assert q.size is None and pieces[3].size == (0.012, 0.02)


def test_a_piece_of_its_own_size_is_drawn_at_that_size():
    g = vr.BoardGeometry()
    cam = vr.CameraModel.looking_at((0.0, 0.0, g.surface_z - 0.45), (0.0, 0.0, g.surface_z))
    quiet = vr.SensorModel(noise_sigma=0.0, blur_sigma=0.0, depth_rms_at_1m=0.0,
                           depth_edge_dropout=0.0)
    big = vr.Piece('rook', 'white', 0.0, 0.0)
    small = dataclasses.replace(big, size=(0.012, 0.02))
    n_big = (vr.render(vr.Scene(pieces=(big,)), cam, sensor=quiet).labels == 0).sum()
    frame = vr.render(vr.Scene(pieces=(small,)), cam, sensor=quiet)
    n_small = (frame.labels == 0).sum()
    spec = g.piece(4)      # chess.ROOK
    assert n_small / n_big == pytest.approx((0.012 / spec.diameter) ** 2, rel=0.25)
    assert frame.depth[frame.labels == 0].min() == pytest.approx(1000 * (0.45 - 0.02), abs=2)


def test_joint_states_are_read_by_name():
    names = [f'q{a}{j}' for a in (1, 2, 3) for j in (1, 2, 3)]
    q = [0.1 * i for i in range(9)]
    assert core.joints_by_name(names, q) == tuple(q)
    shuffled = list(reversed(names))
    assert core.joints_by_name(shuffled, q) == tuple(reversed(q))
    assert core.joints_by_name(names[:8], q[:8]) is None
    assert core.joints_by_name(names, q[:8]) is None
    assert core.joints_by_name(names, [math.nan] + q[1:]) is None
