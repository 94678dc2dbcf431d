"""sim_camera's rules without ROS: parameters to a render configuration, world objects to pieces.

The node (delta_vision.sim_camera) hands plain values in and gets plain values out: the
parameter values become a `RenderConfig` (a bad combination is refused with the reason, so
a set request can be rejected before anything changes), and each chess piece of
world/state becomes a `render.Piece`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Iterable, Mapping, Sequence

from delta_vision import render as vr

COLOR_WHITE = 1
"""delta_msgs/WorldObject.COLOR_WHITE."""
COLOR_BLACK = 2
"""delta_msgs/WorldObject.COLOR_BLACK."""


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """Everything sim_camera renders with, but the scene."""

    camera: vr.CameraModel
    lighting: vr.Lighting
    appearance: vr.Appearance
    sensor: vr.SensorModel
    gripper_opening: float
    """Pad separation drawn (m): world/state does not carry the fingers."""


def render_config(p: Mapping[str, Any]) -> RenderConfig:
    """Build the configuration from sim_camera's parameter values; RenderError if invalid.

    Keys: width, height, fx, fy, cx, cy, distortion (5), mount_position (3),
    mount_look_at (3), mount_image_up (3), light_level, light_direction (3), ambient,
    shadow, falloff, noise_sigma, blur_sigma, jpeg_quality, depth_rms_at_1m,
    light_square, dark_square, white_pieces, black_pieces (RGB), texture, gripper_opening.
    """
    try:
        cam = vr.CameraModel.looking_at(
            _floats(p['mount_position'], 3, 'mount_position'),
            _floats(p['mount_look_at'], 3, 'mount_look_at'),
            _floats(p['mount_image_up'], 3, 'mount_image_up'),
            width=int(p['width']), height=int(p['height']), fx=float(p['fx']),
            fy=float(p['fy']), cx=float(p['cx']), cy=float(p['cy']),
            distortion=tuple(_floats(p['distortion'], 5, 'distortion')))
        light = vr.Lighting(level=float(p['light_level']),
                            direction=tuple(_floats(p['light_direction'], 3,
                                                    'light_direction')),  # type: ignore[arg-type]
                            ambient=float(p['ambient']), shadow=float(p['shadow']),
                            falloff=float(p['falloff']))
        look = vr.Appearance(light_square=_rgb(p['light_square'], 'light_square'),
                             dark_square=_rgb(p['dark_square'], 'dark_square'),
                             white_pieces=_rgb(p['white_pieces'], 'white_pieces'),
                             black_pieces=_rgb(p['black_pieces'], 'black_pieces'),
                             texture=str(p['texture']))
        sensor = vr.SensorModel(noise_sigma=float(p['noise_sigma']),
                                blur_sigma=float(p['blur_sigma']),
                                jpeg_quality=int(p['jpeg_quality']),
                                depth_rms_at_1m=float(p['depth_rms_at_1m']))
    except KeyError as exc:
        raise vr.RenderError(f'missing parameter {exc.args[0]!r}') from None
    opening = float(p['gripper_opening'])
    if not (math.isfinite(opening) and 0.0 <= opening <= 0.1):
        raise vr.RenderError(f'gripper_opening must be in [0, 0.1] m, got {opening!r}')
    return RenderConfig(cam, light, look, sensor, opening)


def _floats(v: Sequence[float], n: int, what: str) -> list[float]:
    out = [float(c) for c in v]
    if len(out) != n or not all(math.isfinite(c) for c in out):
        raise vr.RenderError(f'{what} must be {n} finite numbers, got {list(v)!r}')
    return out


def _rgb(v: Sequence[int], what: str) -> tuple[int, int, int]:
    out = [int(c) for c in v]
    if len(out) != 3 or not all(0 <= c <= 255 for c in out):
        raise vr.RenderError(f'{what} must be 3 integers in [0, 255], got {list(v)!r}')
    return (out[0], out[1], out[2])


@dataclasses.dataclass(frozen=True)
class WorldPiece:
    """The fields of a delta_msgs/WorldObject that the renderer needs."""

    piece_type: str
    color: int
    position: tuple[float, float, float]
    lying: bool
    axis: tuple[float, float, float]
    size: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """WorldObject.size: (diameter, diameter, height) of a cylinder; zeros: the board's."""


def pieces_from_world(objects: Iterable[WorldPiece]) -> tuple[vr.Piece, ...]:
    """Return the chess pieces among the world's objects, in their order.

    Objects with no piece type (a Jenga block) or no side are not drawn. The position is
    the object's centre, as world/state gives it, so a carried piece is drawn where it is;
    a size given (a piece placed with its own) is drawn at that size.
    """
    out = []
    for o in objects:
        if o.piece_type not in vr.PIECE_TYPES or o.color not in (COLOR_WHITE, COLOR_BLACK):
            continue
        side = 'white' if o.color == COLOR_WHITE else 'black'
        x, y, z = o.position
        axis = tuple(float(c) for c in o.axis)
        norm = math.hypot(*axis)
        if not (math.isfinite(norm) and norm > 1e-9):       # no axis given: a default
            axis = (1.0, 0.0, 0.0) if o.lying else (0.0, 0.0, -1.0)
        d, h = float(o.size[0]), float(o.size[2])
        size = (d, h) if d > 0.0 and h > 0.0 else None
        out.append(vr.Piece(o.piece_type, side, float(x), float(y), float(z),
                            lying=bool(o.lying), axis=(axis[0], axis[1], axis[2]), size=size))
    return tuple(out)


def joints_by_name(names: Sequence[str], positions: Sequence[float]) -> tuple[float, ...] | None:
    """Return q11..q33 from a JointState's names and positions, None if any is missing."""
    wanted = [f'q{arm}{j}' for arm in (1, 2, 3) for j in (1, 2, 3)]
    if len(names) != len(positions):
        return None
    index = {n: i for i, n in enumerate(names)}
    if not all(n in index for n in wanted):
        return None
    q = tuple(float(positions[index[n]]) for n in wanted)
    return q if all(math.isfinite(v) for v in q) else None
