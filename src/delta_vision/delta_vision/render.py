"""Render the chess scene as a fixed RealSense D435 above the board sees it: colour, depth, truth.

ROS-free (numpy and OpenCV only). One call::

    frame = render(Scene.from_board(chess.Board()), camera=CameraModel(), seed=1)
    frame.color      # (H, W, 3) uint8, RGB channel order (cv2.imwrite wants BGR: flip it)
    frame.depth      # (H, W) uint16, millimetres along the optical axis, 0 = no data,
                     # aligned to colour (same pixel grid and intrinsics)
    frame.camera     # the CameraModel: K, plumb_bob distortion, pose in delta_base
    frame.corners_px # {'a1': (u, v), 'h1': ..., 'h8': ..., 'a8': ...}: the playing area's
                     # outer corners beside those squares, in distorted pixels
    frame.occupancy  # {'e2': ('white', 'pawn'), ...}: standing pieces by square

Inputs, all frozen dataclasses (hashable, so the renderer caches per camera and per look):

- `Scene`: the board geometry (delta_chess.board.BoardGeometry: delta_base, z DOWN, metres),
  the pieces (`Piece`: type, side, x, y, optional z, lying and axis, yaw, optional size),
  the robot's nine joint angles q11..q33 (or None: no robot), the gripper's pad separation
  and hands over the board (`Hand`: a palm, fingers and the forearm reaching in).
- `CameraModel`: pinhole intrinsics (640x480, fx = fy = 615 px by default: see below),
  Brown-Conrady (plumb_bob) distortion k1 k2 p1 p2 k3, and the mount: the optical frame's
  position and orientation (quaternion x y z w) in delta_base; `CameraModel.looking_at`
  builds one from a position, a target and the base direction that is up in the image.
- `Lighting`: exposure level, direction toward the light, ambient share, shadow darkness,
  a brightness gradient across the scene (a lamp's fall-off), a colour tint and a lamp's
  reflection (glare) on the board.
- `Appearance`: square, border, table, graveyard-mat and piece colours, robot and skin
  colour, wood / paper / plain texture, piece gloss and wood grain.
- `SensorModel`: pixel noise, optical blur, JPEG quality, vignetting, depth noise, the
  depth sensor's minimum range and the invalid depth at edges.

The output's `labels` image says which object each pixel shows (`BACKGROUND` = board,
table or mat; `ROBOT`; `HAND`; else the index of the piece in `scene.pieces`), `markers_px` where
the four ArUco markers' corners are (DICT_4X4_50, ids 0..3 beside a1, h1, h8, a8, corners in
the order cv2.aruco reports them), `grid_px` the 9 x 9 crossings of the playing area's
lines and `squares_px` each square's centre on the board surface.

For benchmarks: `Variation` holds the ranges of a random perturbation (light level and
direction, glare, noise, blur, JPEG, pieces off centre up to 6 mm, the camera off by
millimetres and a degree, piece and board colour schemes, textures, piece grain) and
`perturb(scene, camera, rng)` draws one.

How it draws: the board, its markers, the mat and the table are one texture in the board's
plane (built once per geometry and look), warped into the image by the plane's homography
and lit per pixel (direct light, ambient, soft cast shadows of every piece and robot part
along the light direction). Pieces (turned profiles, a crenellated rook, a knight's head
of boxes, a king's cross, a queen's coronet, a pawn's ball) and the robot (proximal links,
the six distal rods, the flange, the gripper's palm and fingers, from
delta_control.kinematics) are meshes of planar quads, back-face culled, flat shaded
(Lambert plus a Blinn-Phong highlight) and drawn far to near (painter's algorithm) into a
face-id image, from which colour, per-pixel depth (each face's plane) and labels are read.
Lens distortion is applied last by remapping an undistorted canvas.

The default intrinsics: the D435's colour sensor has a 69 x 42 degree field of view at
16:9 (Intel RealSense D400 series datasheet); its 640x480 stream is a 4:3 crop with about
the same vertical field: fy = 240 / tan(21 deg) = 625 px. Factory calibrations of real
units report fx, fy = 614-617 px, principal point within a few pixels of the centre and
zero distortion for this stream (published camera_info dumps of D435 units), so we take
fx = fy = 615, cx = 320, cy = 240, no distortion.

One module though over 800 lines: the scene, the camera model and the passes of the
renderer (colour, depth, truth) are the one pipeline of one call, render().
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import math
import statistics
from typing import Any, Callable, Final, Iterable, Mapping, Sequence, TypeVar

import chess
import cv2
import numpy as np
from numpy.typing import NDArray

from delta_chess.board import (
    BoardGeometry,
    FINGER_HALF_WIDTH,
    FINGER_LENGTH,
    FINGER_THICKNESS,
    PIECE_NAMES,
    PieceSpec,
)
from delta_control import kinematics as kin
from delta_control.model import DeltaParams

__all__ = [
    'Appearance', 'BACKGROUND', 'BOARD_PALETTES', 'CameraModel', 'DEFAULT_MOUNT', 'Frame',
    'HAND', 'Hand',
    'Lighting', 'MARKER_IDS', 'MOUNT_IMAGE_UP', 'MOUNT_POSITION', 'MOUNT_TARGET',
    'PIECE_PALETTES', 'PIECE_TYPES', 'Piece', 'ROBOT', 'RenderError', 'Renderer', 'Scene',
    'SensorModel', 'Variation', 'look_rotation', 'marker_dictionary', 'perturb',
    'region_masks', 'render',
]

FloatArray = NDArray[np.float64]
RGB = tuple[int, int, int]
Vec = Sequence[float] | NDArray[np.float64]
Image = NDArray[Any]
"""An OpenCV image (uint8, uint16, int16 or float32, by context)."""
T = TypeVar('T')

PIECE_TYPES: Final = ('pawn', 'knight', 'bishop', 'rook', 'queen', 'king')
"""Piece type names, as in delta_msgs/WorldObject.piece_type."""
SIDES: Final = ('white', 'black')
"""Side names; WorldObject.color 1 is white, 2 black."""
_TYPE_BY_NAME: Final = {name: t for t, name in PIECE_NAMES.items()}

BACKGROUND: Final = -1
"""`Frame.labels` value of the board, the mat, the table."""
ROBOT: Final = -2
"""`Frame.labels` value of the robot."""
HAND: Final = -3
"""`Frame.labels` value of a hand (Scene.hands)."""

MARKER_DICT: Final = cv2.aruco.DICT_4X4_50
"""ArUco dictionary of the four board markers."""
MARKER_IDS: Final = {'a1': 0, 'h1': 1, 'h8': 2, 'a8': 3}
"""Marker id beside each corner of the playing area."""

D435_COLOR_640x480: Final = {'width': 640, 'height': 480, 'fx': 615.0, 'fy': 615.0,
                             'cx': 320.0, 'cy': 240.0}
"""D435-like colour intrinsics at 640x480 (see the module docstring for the sources)."""
D435_DEPTH_MIN_M: Final = 0.28
"""Nearest depth the D435 reports at its full depth resolution (datasheet's Min-Z, m)."""
D435_DEPTH_RMS_AT_1M: Final = 0.0036
"""Depth RMS error at 1 m (m), growing with z^2: Intel's stereo formula z^2 * subpixel /
(focal_px * baseline) with subpixel 0.08, a 448 px focal length (848 px over 87 deg) and the
D435's 50 mm baseline."""

NEAR_M: Final = 0.02
"""Faces with a vertex nearer than this to the camera plane are not drawn (m)."""


class RenderError(ValueError):
    """A scene, camera or look cannot be rendered (the message names what is wrong)."""


# --- small math -----------------------------------------------------------------------------
def _unit(v: Vec, what: str) -> FloatArray:
    a = np.asarray(v, dtype=np.float64)
    n = float(np.linalg.norm(a))
    if a.shape != (3,) or not math.isfinite(n) or n < 1e-12:
        raise RenderError(f'{what} must be a non-zero finite 3-vector, got {v!r}')
    return a / n


def quat_to_matrix(q: Sequence[float]) -> FloatArray:
    """Return the rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = (float(c) for c in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def matrix_to_quat(r: FloatArray) -> tuple[float, float, float, float]:
    """Return the unit quaternion (x, y, z, w) of a rotation matrix, w >= 0."""
    m = np.asarray(r, dtype=np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x = 0.25 * s, (m[2, 1] - m[1, 2]) / s
        y, z = (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        w, x = (m[2, 1] - m[1, 2]) / s, 0.25 * s
        y, z = (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        w, x = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s
        y, z = 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        w, x = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s
        y, z = (m[1, 2] + m[2, 1]) / s, 0.25 * s
    q = np.array([x, y, z, w])
    q /= np.linalg.norm(q)
    if q[3] < 0:
        q = -q
    return (float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def _tuple3(v: Vec) -> tuple[float, float, float]:
    """Return three floats as a tuple."""
    a = [float(c) for c in v]
    return (a[0], a[1], a[2])


def _rotvec_matrix(v: Vec) -> FloatArray:
    """Return the rotation of a rotation vector (axis * angle, rad)."""
    r, _ = cv2.Rodrigues(np.asarray(v, dtype=np.float64).reshape(3, 1))
    return np.asarray(r, dtype=np.float64)


# --- camera ---------------------------------------------------------------------------------
def look_rotation(position: Vec, target: Vec, image_up: Vec) -> FloatArray:
    """Return the optical frame's rotation (3, 3) in delta_base for a camera looking at target.

    `image_up` is a delta_base direction that appears up in the image; it must not be
    parallel to the optical axis.
    """
    c = np.asarray(position, dtype=np.float64)
    z = _unit(np.asarray(target, dtype=np.float64) - c, 'target - position')
    up = _unit(image_up, 'image_up')
    y = -(up - np.dot(up, z) * z)
    if np.linalg.norm(y) < 1e-6:
        raise RenderError('image_up is parallel to the optical axis')
    y /= np.linalg.norm(y)
    return np.column_stack([np.cross(y, z), y, z])


MOUNT_POSITION: Final = (0.0, -0.09, 0.03)
"""The default mount's optical centre, delta_base (m): just under the base plate, 9 cm from
its centre toward the board's rank-1 side, away from home (see docs/vision.md)."""
MOUNT_TARGET: Final = (0.0, 0.0, 0.499)
"""The default mount looks at the board's centre (11 degrees from straight down)."""
MOUNT_IMAGE_UP: Final = (1.0, 0.0, 0.0)
"""Base +x (the h-file side) is up in the default image; rank 8 and home are to the right."""


@dataclasses.dataclass(frozen=True)
class CameraModel:
    """A pinhole camera with plumb_bob distortion, mounted in delta_base.

    The optical frame is the ROS one (camera_color_optical_frame): x right, y down in the
    image, z forward along the optical axis. `orientation` rotates optical-frame vectors
    into delta_base; `position` is the optical centre in delta_base (m, z down).
    """

    width: int = 640
    """Image width (px)."""
    height: int = 480
    """Image height (px)."""
    fx: float = 615.0
    """Focal length along x (px)."""
    fy: float = 615.0
    """Focal length along y (px)."""
    cx: float = 320.0
    """Principal point x (px; pixel centres at integers, as OpenCV)."""
    cy: float = 240.0
    """Principal point y (px)."""
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    """Brown-Conrady (OpenCV, ROS plumb_bob) coefficients k1, k2, p1, p2, k3."""
    position: tuple[float, float, float] = MOUNT_POSITION
    """Optical centre in delta_base (m); the default mount's by default."""
    orientation: tuple[float, float, float, float] = matrix_to_quat(
        look_rotation(MOUNT_POSITION, MOUNT_TARGET, MOUNT_IMAGE_UP))
    """Unit quaternion (x, y, z, w): optical frame -> delta_base; the default mount's."""

    def __post_init__(self) -> None:
        """Check the numbers; normalise the quaternion."""
        for name in ('width', 'height'):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 16 <= v <= 8192:
                raise RenderError(f'camera {name} must be an int in [16, 8192], got {v!r}')
        for name in ('fx', 'fy'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 1.0):
                raise RenderError(f'camera {name} must be a finite number > 1 px, got {v!r}')
        for name in ('cx', 'cy'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise RenderError(f'camera {name} must be finite, got {v!r}')
        d = tuple(float(c) for c in self.distortion)
        if len(d) != 5 or not all(math.isfinite(c) and abs(c) < 10.0 for c in d):
            raise RenderError(f'camera distortion must be 5 finite numbers k1 k2 p1 p2 k3 '
                              f'(|k| < 10), got {self.distortion!r}')
        p = tuple(float(c) for c in self.position)
        if len(p) != 3 or not all(math.isfinite(c) for c in p):
            raise RenderError(f'camera position must be 3 finite numbers, got {self.position!r}')
        q = np.asarray(self.orientation, dtype=np.float64)
        n = float(np.linalg.norm(q)) if q.shape == (4,) else float('nan')
        if not (math.isfinite(n) and n > 1e-9):
            raise RenderError('camera orientation must be a non-zero quaternion (x, y, z, w), '
                              f'got {self.orientation!r}')
        object.__setattr__(self, 'distortion', d)
        object.__setattr__(self, 'position', p)
        object.__setattr__(self, 'orientation', tuple(float(c) for c in q / n))
        object.__setattr__(self, 'fx', float(self.fx))
        object.__setattr__(self, 'fy', float(self.fy))
        object.__setattr__(self, 'cx', float(self.cx))
        object.__setattr__(self, 'cy', float(self.cy))

    @classmethod
    def looking_at(cls, position: Vec, target: Vec, image_up: Vec = (1.0, 0.0, 0.0),
                   **intrinsics: object,
                   ) -> CameraModel:
        """Return a camera at `position` whose optical axis passes through `target`.

        `image_up` is a delta_base direction that appears up in the image (it must not be
        parallel to the optical axis). Other fields (width, fx, distortion...) by keyword.
        """
        c = np.asarray(position, dtype=np.float64)
        r = look_rotation(c, target, image_up)
        return cls(position=_tuple3(c), orientation=matrix_to_quat(r),
                   **intrinsics)  # type: ignore[arg-type]

    @property
    def rotation(self) -> FloatArray:
        """Return R (3, 3): optical-frame vectors to delta_base."""
        return quat_to_matrix(self.orientation)

    @property
    def K(self) -> FloatArray:  # noqa: N802 - the name every camera text uses
        """Return the 3x3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        """Whether any distortion coefficient is non-zero."""
        return any(c != 0.0 for c in self.distortion)

    def moved(self, offset: Vec = (0.0, 0.0, 0.0),
              rotation_vector: Vec = (0.0, 0.0, 0.0)) -> CameraModel:
        """Return this camera shifted and turned.

        `offset` is in delta_base (m), `rotation_vector` (axis times angle, rad) about the
        optical frame's axes.
        """
        r = self.rotation @ _rotvec_matrix(rotation_vector)
        p = np.asarray(self.position) + np.asarray(offset, dtype=np.float64)
        return dataclasses.replace(self, position=_tuple3(p), orientation=matrix_to_quat(r))

    def to_camera(self, points: ArrayLike3) -> FloatArray:
        """Map delta_base points (N, 3) to the optical frame (N, 3)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return (p - np.asarray(self.position)) @ self.rotation

    def project(self, points: ArrayLike3, distort: bool = True) -> FloatArray:
        """Return the pixels (N, 2) of delta_base points (N, 3); NaN behind the camera."""
        pc = self.to_camera(points)
        out = np.full((len(pc), 2), np.nan)
        ok = pc[:, 2] > 1e-9
        if not np.any(ok):
            return out
        if distort and self.has_distortion:
            px, _ = cv2.projectPoints(pc[ok].reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
                                      self.K, np.asarray(self.distortion))
            out[ok] = px.reshape(-1, 2)
        else:
            xn = pc[ok, :2] / pc[ok, 2:3]
            out[ok, 0] = self.fx * xn[:, 0] + self.cx
            out[ok, 1] = self.fy * xn[:, 1] + self.cy
        return out

    def camera_info(self) -> dict[str, object]:
        """Return sensor_msgs/CameraInfo fields: plumb_bob D, K, R = I, P = [K | 0]."""
        k = self.K
        p = np.zeros((3, 4))
        p[:, :3] = k
        return {'width': self.width, 'height': self.height, 'distortion_model': 'plumb_bob',
                'd': list(self.distortion), 'k': k.ravel().tolist(),
                'r': np.eye(3).ravel().tolist(), 'p': p.ravel().tolist()}


ArrayLike3 = Sequence[Sequence[float]] | NDArray[np.float64]


DEFAULT_MOUNT: Final = CameraModel()
"""The default mount (CameraModel's defaults): see MOUNT_POSITION, MOUNT_TARGET."""


# --- scene ----------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Piece:
    """One chess piece of the scene (delta_base, m, z down)."""

    piece_type: str
    """'pawn', 'knight', 'bishop', 'rook', 'queen' or 'king'."""
    side: str
    """'white' or 'black' (the colour drawn comes from `Appearance`)."""
    x: float
    """Centre x (m)."""
    y: float
    """Centre y (m)."""
    z: float | None = None
    """Centre z (m); None: resting on the board (standing, or lying on its side)."""
    lying: bool = False
    """Knocked over: lies on its side."""
    axis: tuple[float, float, float] = (0.0, 0.0, -1.0)
    """Unit vector along the piece from its base to its top ((0, 0, -1) standing: z is
    down); for a lying piece a horizontal one. Not used when standing."""
    yaw: float | None = None
    """Turn about its own axis (rad, about base z for a standing piece: the direction a
    knight faces); None: facing the other side (a knight looks across the board)."""
    size: tuple[float, float] | None = None
    """(diameter, height) in m; None: the board geometry's PieceSpec of its type."""

    def __post_init__(self) -> None:
        """Check the type, side and numbers."""
        if self.size is not None:
            sz = tuple(float(c) for c in self.size)
            if len(sz) != 2 or not all(math.isfinite(c) and 0.001 <= c <= 0.2 for c in sz):
                raise RenderError(f'piece size must be (diameter, height) in [0.001, 0.2] m, '
                                  f'got {self.size!r}')
            object.__setattr__(self, 'size', (sz[0], sz[1]))
        if self.piece_type not in PIECE_TYPES:
            raise RenderError(f'piece_type must be one of {PIECE_TYPES}, got '
                              f'{self.piece_type!r}')
        if self.side not in SIDES:
            raise RenderError(f'side must be one of {SIDES}, got {self.side!r}')
        for name in ('x', 'y'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise RenderError(f'piece {name} must be finite, got {v!r}')
        if self.z is not None and not math.isfinite(self.z):
            raise RenderError(f'piece z must be finite or None, got {self.z!r}')
        a = tuple(float(c) for c in self.axis)
        if self.lying:
            v = _unit(a, "a lying piece's axis")
            a = (float(v[0]), float(v[1]), float(v[2]))
        object.__setattr__(self, 'axis', a)

    @property
    def symbol(self) -> str:
        """Return the python-chess symbol ('P', 'n', ...)."""
        s = chess.piece_symbol(_TYPE_BY_NAME[self.piece_type])
        return s.upper() if self.side == 'white' else s


@dataclasses.dataclass(frozen=True)
class Hand:
    """A person's hand over the board, its forearm reaching in from outside the picture."""

    x: float
    """Palm centre x, delta_base (m)."""
    y: float
    z: float
    """Palm centre height, delta_base (m, z down: e.g. the board's surface_z - 0.05)."""
    heading: float = math.pi / 2
    """Direction from the wrist to the fingertips in the base's xy plane (rad)."""
    rise_deg: float = 25.0
    """How steeply the forearm rises behind the wrist, degrees above horizontal."""

    def __post_init__(self) -> None:
        """Check the numbers."""
        for name in ('x', 'y', 'z', 'heading', 'rise_deg'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise RenderError(f'hand {name} must be finite, got {v!r}')
        if not 0.0 <= self.rise_deg <= 80.0:
            raise RenderError(f'hand rise_deg must be in [0, 80], got {self.rise_deg!r}')


@dataclasses.dataclass(frozen=True)
class Scene:
    """What is in front of the camera: the board, the pieces, the robot."""

    geometry: BoardGeometry = dataclasses.field(default_factory=BoardGeometry)
    """The board's geometry and pose (delta_chess.board)."""
    pieces: tuple[Piece, ...] = ()
    """The pieces, in any order (Frame.labels refers to this order)."""
    joints: tuple[float, ...] | None = None
    """The robot's nine joint angles q11, q12, q13, q21, ... q33 (rad); None: no robot."""
    gripper_opening: float = 0.03
    """Pad separation of the gripper (m)."""
    robot: DeltaParams = dataclasses.field(default_factory=DeltaParams)
    """The robot's geometry (l0..l4)."""
    hands: tuple[Hand, ...] = ()
    """Hands over the board (labelled HAND): a person moving a piece."""

    def __post_init__(self) -> None:
        """Check the joints and the opening."""
        object.__setattr__(self, 'pieces', tuple(self.pieces))
        object.__setattr__(self, 'hands', tuple(self.hands))
        for hnd in self.hands:
            if not isinstance(hnd, Hand):
                raise RenderError(f'scene hands must be Hand objects, got {hnd!r}')
        for p in self.pieces:
            if not isinstance(p, Piece):
                raise RenderError(f'scene pieces must be Piece objects, got {p!r}')
        if self.joints is not None:
            q = tuple(float(v) for v in self.joints)
            if len(q) != 9 or not all(math.isfinite(v) for v in q):
                raise RenderError(f'joints must be 9 finite angles (rad), got {self.joints!r}')
            object.__setattr__(self, 'joints', q)
        if not (math.isfinite(self.gripper_opening) and 0.0 <= self.gripper_opening <= 0.2):
            raise RenderError(f'gripper_opening must be in [0, 0.2] m, got '
                              f'{self.gripper_opening!r}')

    @classmethod
    def from_board(cls, board: chess.Board | str, geometry: BoardGeometry | None = None,
                   **fields: object) -> Scene:
        """Return a scene with the pieces of a python-chess board (or a FEN) on their squares."""
        g = BoardGeometry() if geometry is None else geometry
        b = chess.Board(board) if isinstance(board, str) else board
        pieces = []
        for sq, pc in sorted(b.piece_map().items()):
            x, y = g.square_xy(sq)
            pieces.append(Piece(PIECE_NAMES[pc.piece_type],
                                'white' if pc.color == chess.WHITE else 'black', x, y))
        return cls(geometry=g, pieces=tuple(pieces), **fields)  # type: ignore[arg-type]

    def with_robot_at(self, position: Sequence[float]) -> Scene:
        """Return this scene with the robot's gripper centre at a delta_base point (IK)."""
        q = kin.inverse_kinematics(np.asarray(position, dtype=np.float64), self.robot)
        return dataclasses.replace(self, joints=tuple(float(v) for v in q))


# --- look -----------------------------------------------------------------------------------
def _rgb(v: Sequence[int], what: str) -> RGB:
    t = tuple(int(c) for c in v)
    if len(t) != 3 or not all(0 <= c <= 255 for c in t):
        raise RenderError(f'{what} must be 3 integers in [0, 255], got {v!r}')
    return (t[0], t[1], t[2])


@dataclasses.dataclass(frozen=True)
class Lighting:
    """The light on the scene."""

    level: float = 1.0
    """Exposure: 1 nominal; below 1 darker (and noisier, the sensor's gain), above 1 clips."""
    direction: tuple[float, float, float] = (-0.35, -0.25, -1.0)
    """Direction from the scene toward the light, delta_base (z down: a light above has
    z < 0); normalised. At least 10 degrees above the board."""
    ambient: float = 0.4
    """Share of the light that is ambient (no direction, no shadow), 0..1."""
    shadow: float = 0.6
    """Darkness of a cast shadow: the share of the direct light it removes, 0..1."""
    falloff: float = 0.2
    """Brightness drop from the brightest point of the board to 0.25 m away from it, 0..0.9."""
    spot: tuple[float, float] = (0.05, -0.08)
    """Brightest point of the board plane, delta_base x, y (m)."""
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    """Per-channel gains R, G, B (a warm or cold light, white balance)."""
    glare: float = 0.0
    """A lamp's reflection on the board: its peak brightness added (0 none, 1 white)."""
    glare_at: tuple[float, float] = (0.03, 0.04)
    """Where on the board plane the reflection is, delta_base x, y (m)."""
    glare_radius: float = 0.03
    """Its size on the plane (m, one standard deviation)."""

    def __post_init__(self) -> None:
        """Check the ranges."""
        d = _unit(self.direction, 'light direction')
        if not d[2] < -math.sin(math.radians(10.0)):
            raise RenderError('light direction must point at least 10 degrees above the board '
                              f'(z < 0 is up), got {self.direction!r}')
        object.__setattr__(self, 'direction', (float(d[0]), float(d[1]), float(d[2])))
        for name, lo, hi in (('level', 0.05, 4.0), ('ambient', 0.0, 1.0), ('shadow', 0.0, 1.0),
                             ('falloff', 0.0, 0.9)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and lo <= v <= hi):
                raise RenderError(f'light {name} must be in [{lo}, {hi}], got {v!r}')
        if len(self.tint) != 3 or not all(0.3 <= float(c) <= 3.0 for c in self.tint):
            raise RenderError(f'light tint must be 3 gains in [0.3, 3], got {self.tint!r}')
        if not 0.0 <= self.glare <= 1.0:
            raise RenderError(f'light glare must be in [0, 1], got {self.glare!r}')
        if not 0.002 <= self.glare_radius <= 0.5:
            raise RenderError(f'glare_radius must be in [0.002, 0.5] m, got '
                              f'{self.glare_radius!r}')


TEXTURES: Final = ('none', 'wood', 'paper')
"""Surface textures of the board and the table."""


@dataclasses.dataclass(frozen=True)
class Appearance:
    """Colours (RGB) and surfaces of the set."""

    light_square: RGB = (232, 208, 166)
    dark_square: RGB = (160, 110, 72)
    border: RGB = (98, 64, 42)
    table: RGB = (128, 118, 104)
    mat: RGB = (64, 84, 70)
    """The graveyard and reserve area beside the board."""
    slot_ring: RGB = (120, 140, 120)
    """The painted ring of each slot on the mat."""
    white_pieces: RGB = (232, 222, 196)
    black_pieces: RGB = (52, 40, 34)
    robot: RGB = (58, 60, 64)
    """Distal rods and links; the flange is lighter, the palm darker."""
    texture: str = 'wood'
    """'none', 'wood' or 'paper' (board and table)."""
    texture_strength: float = 0.6
    """0 plain .. 1 strong grain."""
    texture_seed: int = 0
    piece_gloss: float = 0.25
    """Specular highlight on the pieces, 0 matte .. 1 glossy."""
    piece_grain: float = 0.3
    """Wood grain on the pieces: 0 none .. 1 strong (a brightness pattern of +-15 %)."""
    skin: RGB = (214, 166, 136)
    """Colour of a hand (Scene.hands)."""

    def __post_init__(self) -> None:
        """Check colours and ranges."""
        for f in dataclasses.fields(self):
            if f.type == 'RGB':
                object.__setattr__(self, f.name, _rgb(getattr(self, f.name), f.name))
        if self.texture not in TEXTURES:
            raise RenderError(f'texture must be one of {TEXTURES}, got {self.texture!r}')
        for name in ('texture_strength', 'piece_gloss', 'piece_grain'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise RenderError(f'{name} must be in [0, 1], got {v!r}')

    def piece_color(self, side: str) -> RGB:
        """Return the colour of a side's pieces."""
        return self.white_pieces if side == 'white' else self.black_pieces


@dataclasses.dataclass(frozen=True)
class SensorModel:
    """The camera's imperfections."""

    noise_sigma: float = 2.0
    """Pixel noise standard deviation at exposure level 1 (grey levels); it grows as
    1/sqrt(level) (the gain a dim scene needs)."""
    blur_sigma: float = 0.6
    """Gaussian blur of the optics (px); 0: none."""
    jpeg_quality: int = 0
    """JPEG compression quality 1..100; 0: none."""
    vignetting: float = 0.15
    """Brightness drop at the image corners, 0..0.8."""
    depth_rms_at_1m: float = D435_DEPTH_RMS_AT_1M
    """Depth noise RMS at 1 m (m), scaled by z^2."""
    depth_min: float = D435_DEPTH_MIN_M
    """Nearer than this: no depth (0) (m)."""
    depth_max: float = 6.0
    """Farther than this: no depth (0) (m)."""
    depth_edge_dropout: float = 0.5
    """Probability that a pixel at a depth edge (a jump of 10 mm or more) has no depth."""

    def __post_init__(self) -> None:
        """Check the ranges."""
        for name, lo, hi in (('noise_sigma', 0.0, 64.0), ('blur_sigma', 0.0, 10.0),
                             ('vignetting', 0.0, 0.8), ('depth_rms_at_1m', 0.0, 0.1),
                             ('depth_min', 0.0, 10.0), ('depth_max', 0.01, 65.0),
                             ('depth_edge_dropout', 0.0, 1.0)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and lo <= v <= hi):
                raise RenderError(f'sensor {name} must be in [{lo}, {hi}], got {v!r}')
        q = self.jpeg_quality
        if isinstance(q, bool) or not isinstance(q, int) or not 0 <= q <= 100:
            raise RenderError(f'jpeg_quality must be an int in [0, 100], got {q!r}')


# --- output ---------------------------------------------------------------------------------
@dataclasses.dataclass
class Frame:
    """One rendered frame and its ground truth."""

    color: NDArray[np.uint8]
    """(H, W, 3) uint8, RGB."""
    depth: NDArray[np.uint16]
    """(H, W) uint16 depth along the optical axis (mm), aligned to colour; 0 = no data."""
    camera: CameraModel
    """The camera (intrinsics, distortion, pose) that took it."""
    labels: NDArray[np.int16]
    """(H, W): BACKGROUND, ROBOT, HAND or the index of the piece in scene.pieces."""
    corners_px: dict[str, tuple[float, float]]
    """The playing area's outer corners beside a1, h1, h8, a8 (distorted pixels)."""
    grid_px: NDArray[np.float64]
    """(9, 9, 2): pixel of the crossing of rank line i and file line j (i, j = 0..8 from
    the a1 corner), on the board surface."""
    squares_px: dict[str, tuple[float, float]]
    """Each square's centre on the board surface (pixel)."""
    markers_px: dict[int, NDArray[np.float64]]
    """Marker id -> (4, 2) corner pixels, in the order cv2.aruco reports them."""
    occupancy: dict[str, tuple[str, str]]
    """Square -> (side, type) for every standing piece whose centre is on that square."""
    lying: list[tuple[str | None, str, str]]
    """(square under its centre or None, side, type) of each lying piece."""
    robot_pixels: int
    """How many pixels show the robot."""

    @property
    def robot_mask(self) -> NDArray[np.bool_]:
        """Return the (H, W) mask of the robot's pixels."""
        return self.labels == ROBOT

    def occupancy_array(self) -> NDArray[np.int8]:
        """Return (64,) by python-chess square index: 0 empty, 1 white, 2 black."""
        out = np.zeros(64, dtype=np.int8)
        for name, (side, _) in self.occupancy.items():
            out[chess.parse_square(name)] = 1 if side == 'white' else 2
        return out

    def bgr(self) -> NDArray[np.uint8]:
        """Return the colour image in BGR order (for cv2.imwrite)."""
        return np.ascontiguousarray(self.color[:, :, ::-1])


# --- meshes ---------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class _Mesh:
    """Planar quads (triangles repeat a vertex) with outward normals, in a local frame."""

    verts: FloatArray
    """(V, 3)."""
    quads: NDArray[np.int64]
    """(F, 4) vertex indices, counter-clockwise seen from outside."""
    normals: FloatArray
    """(F, 3) unit outward normals."""


class _MeshBuilder:
    def __init__(self) -> None:
        self.verts: list[FloatArray] = []
        self.quads: list[NDArray[np.int64]] = []
        self.n = 0

    def add(self, verts: FloatArray, quads: Iterable[Sequence[int]]) -> None:
        q = np.asarray(list(quads), dtype=np.int64).reshape(-1, 4)
        self.verts.append(np.asarray(verts, dtype=np.float64).reshape(-1, 3))
        self.quads.append(q + self.n)
        self.n += len(self.verts[-1])

    def revolve(self, profile: Sequence[tuple[float, float]], n: int, cap_bottom: bool = True,
                cap_top: bool = True) -> None:
        """Add a surface of revolution about +z: profile (z, r) from bottom to top."""
        th = np.arange(n) * (2.0 * math.pi / n)
        ring = np.column_stack([np.cos(th), np.sin(th)])
        verts = np.concatenate([np.column_stack([r * ring, np.full(n, z)])
                                for z, r in profile])
        quads = []
        for k in range(len(profile) - 1):
            for j in range(n):
                j1 = (j + 1) % n
                quads.append((k * n + j, k * n + j1, (k + 1) * n + j1, (k + 1) * n + j))
        last = (len(profile) - 1) * n
        if cap_top and profile[-1][1] > 0:
            quads += [(last, last + j, last + j + 1, last + j + 1) for j in range(1, n - 1)]
        if cap_bottom and profile[0][1] > 0:
            quads += [(0, j + 1, j, j) for j in range(1, n - 1)]
        self.add(verts, quads)

    def hexahedron(self, bottom: FloatArray, top: FloatArray) -> None:
        """Six quads between a bottom and a top quad, both counter-clockwise about +z."""
        self.add(np.vstack([bottom, top]),
                 [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6),
                  (3, 0, 4, 7)])

    def box(self, center: Sequence[float], half: Sequence[float], tilt: float = 0.0) -> None:
        """Add a box, tilted by `tilt` about the local y axis (+x end down for tilt > 0)."""
        a, b, c = half
        corners = np.array([[-a, -b, -c], [a, -b, -c], [a, b, -c], [-a, b, -c],
                            [-a, -b, c], [a, -b, c], [a, b, c], [-a, b, c]])
        ct, st = math.cos(tilt), math.sin(tilt)
        rot = np.array([[ct, 0.0, st], [0.0, 1.0, 0.0], [-st, 0.0, ct]])
        v = corners @ rot.T + np.asarray(center, dtype=np.float64)
        self.hexahedron(v[:4], v[4:])

    def pyramid(self, base: FloatArray, apex: Sequence[float]) -> None:
        """Add a four-sided pyramid on a base quad counter-clockwise about +z."""
        v = np.vstack([base, np.asarray(apex, dtype=np.float64)])
        self.add(v, [(0, 3, 2, 1), (0, 1, 4, 4), (1, 2, 4, 4), (2, 3, 4, 4), (3, 0, 4, 4)])

    def build(self) -> _Mesh:
        verts = np.concatenate(self.verts)
        quads = np.concatenate(self.quads)
        normals = _newell(verts[quads])
        return _Mesh(verts, quads, normals)


def _newell(faces: FloatArray) -> FloatArray:
    """Return the unit normals (F, 3) of polygons (F, 4, 3) by Newell's method."""
    nxt = np.roll(faces, -1, axis=1)
    n = np.stack([np.sum((faces[..., 1] - nxt[..., 1]) * (faces[..., 2] + nxt[..., 2]), axis=1),
                  np.sum((faces[..., 2] - nxt[..., 2]) * (faces[..., 0] + nxt[..., 0]), axis=1),
                  np.sum((faces[..., 0] - nxt[..., 0]) * (faces[..., 1] + nxt[..., 1]), axis=1)],
                 axis=1)
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    return np.asarray(n / np.maximum(norm, 1e-15), dtype=np.float64)


def _sphere(zc: float, rz: float, rr: float, phi0: float, rings: int) -> list[tuple[float, float]]:
    """Profile rings of a spheroid (centre zc, half-height rz, radius rr) from angle phi0 up."""
    out = []
    for k in range(rings + 1):
        phi = phi0 + (0.5 * math.pi - phi0) * k / rings
        out.append((zc + rz * math.sin(phi), rr * math.cos(phi)))
    return out


_SEGMENTS: Final = 12


@functools.lru_cache(maxsize=32)
def _piece_mesh(piece_type: str, diameter: float, height: float) -> _Mesh:
    """Return one piece type's mesh in its own frame: base at z = 0, top at z = height, +z up.

    A knight looks along +x.
    """
    r, h, n = 0.5 * diameter, height, _SEGMENTS
    b = _MeshBuilder()

    def prof(pts: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
        return [(zf * h, rf * r) for zf, rf in pts]

    foot = [(0.0, 1.0), (0.07, 1.0), (0.12, 0.85), (0.18, 0.72)]
    if piece_type == 'pawn':
        body = prof(foot + [(0.26, 0.56), (0.50, 0.38), (0.53, 0.62), (0.58, 0.62),
                            (0.61, 0.36)])
        ball = _sphere(0.80 * h, 0.20 * h, 0.20 * h * 1.05, math.radians(-50.0), 5)
        b.revolve(body + ball, n)
    elif piece_type == 'rook':
        b.revolve(prof(foot + [(0.30, 0.66), (0.70, 0.62), (0.74, 0.88), (0.80, 0.88)]), n)
        # six merlons on the rim, a crenel between each two
        for j in range(0, n, 2):
            t0, t1 = 2 * math.pi * j / n, 2 * math.pi * (j + 1) / n
            ro, ri = 0.88 * r, 0.55 * r
            bottom = np.array([[ri * math.cos(t0), ri * math.sin(t0), 0.80 * h],
                               [ro * math.cos(t0), ro * math.sin(t0), 0.80 * h],
                               [ro * math.cos(t1), ro * math.sin(t1), 0.80 * h],
                               [ri * math.cos(t1), ri * math.sin(t1), 0.80 * h]])
            top = bottom.copy()
            top[:, 2] = h
            b.hexahedron(bottom, top)
    elif piece_type == 'knight':
        # a turned foot, then a neck leaning back, a long head dipping forward over the
        # front of the foot (empty below the muzzle), a mane behind, ears on top
        b.revolve(prof(foot + [(0.26, 0.70), (0.30, 0.70)]), n)
        b.box((-0.10 * r, 0.0, 0.50 * h), (0.48 * r, 0.38 * r, 0.21 * h), tilt=-0.3)
        b.box((0.42 * r, 0.0, 0.76 * h), (0.88 * r, 0.33 * r, 0.10 * h), tilt=0.62)
        b.box((-0.48 * r, 0.0, 0.66 * h), (0.26 * r, 0.30 * r, 0.26 * h))
        b.box((-0.22 * r, 0.0, 0.95 * h), (0.12 * r, 0.30 * r, 0.05 * h))
    elif piece_type == 'bishop':
        body = prof(foot + [(0.26, 0.52), (0.52, 0.36), (0.55, 0.62), (0.59, 0.62),
                            (0.62, 0.40), (0.66, 0.55), (0.72, 0.66), (0.80, 0.64),
                            (0.87, 0.46), (0.92, 0.22), (0.93, 0.14)])
        ball = _sphere(0.965 * h, 0.035 * h, 0.22 * r, math.radians(-40.0), 3)
        b.revolve(body + ball, n)
    elif piece_type == 'queen':
        b.revolve(prof(foot + [(0.22, 0.54), (0.60, 0.34), (0.63, 0.58), (0.66, 0.58),
                               (0.69, 0.38), (0.84, 0.70), (0.86, 0.74)]), n)
        for j in range(n):
            t0, t1 = 2 * math.pi * j / n, 2 * math.pi * (j + 1) / n
            tm = 0.5 * (t0 + t1)
            ri, ro = 0.50 * r, 0.74 * r
            base = np.array([[ro * math.cos(t0), ro * math.sin(t0), 0.86 * h],
                             [ro * math.cos(t1), ro * math.sin(t1), 0.86 * h],
                             [ri * math.cos(t1), ri * math.sin(t1), 0.86 * h],
                             [ri * math.cos(t0), ri * math.sin(t0), 0.86 * h]])
            b.pyramid(base, (0.70 * r * math.cos(tm), 0.70 * r * math.sin(tm), 0.95 * h))
        b.revolve(_sphere(0.95 * h, 0.05 * h, 0.05 * h, math.radians(-60.0), 3), n)
    elif piece_type == 'king':
        b.revolve(prof(foot + [(0.22, 0.54), (0.60, 0.36), (0.63, 0.58), (0.66, 0.58),
                               (0.69, 0.40), (0.80, 0.64), (0.84, 0.66), (0.86, 0.44)]), n)
        b.box((0.0, 0.0, 0.93 * h), (0.11 * r, 0.11 * r, 0.07 * h))
        b.box((0.0, 0.0, 0.945 * h), (0.40 * r, 0.11 * r, 0.025 * h))
    else:
        raise RenderError(f'unknown piece type {piece_type!r}')
    return b.build()


# --- textures -------------------------------------------------------------------------------
# Region codes of the board-plane texture.
_R_TABLE, _R_MAT, _R_BORDER, _R_LIGHT, _R_DARK, _R_MK_BLACK, _R_MK_WHITE, _R_RING = range(8)
_TEXEL: Final = 0.0005
"""Texture resolution in the board's plane (m per texel)."""


def marker_dictionary() -> cv2.aruco.Dictionary:
    """Return the ArUco dictionary of the board's markers (DICT_4X4_50)."""
    return cv2.aruco.getPredefinedDictionary(MARKER_DICT)


def _extent(g: BoardGeometry) -> float:
    """Half side of the square of the board plane the texture covers (board frame, m)."""
    return g.half + g.border + g.marker_side + 0.13


class _Lru:
    """A small least-recently-used cache keyed by anything hashable."""

    def __init__(self, size: int) -> None:
        self.size = size
        self.data: collections.OrderedDict[object, object] = collections.OrderedDict()

    def get(self, key: object, make: Callable[[], T]) -> T:
        if key in self.data:
            self.data.move_to_end(key)
            return self.data[key]  # type: ignore[return-value]
        value = make()
        self.data[key] = value
        if len(self.data) > self.size:
            self.data.popitem(last=False)
        return value


_REGIONS = _Lru(4)
_MODULATIONS = _Lru(8)
_TEXTURES = _Lru(8)


def _geometry_key(g: BoardGeometry) -> str:
    """Return a hashable key of a geometry (its pieces mapping is not hashable)."""
    return repr(g)


def _regions(g: BoardGeometry) -> NDArray[np.uint8]:
    """Region codes of the board plane (cached)."""
    return _REGIONS.get(_geometry_key(g), lambda: _make_regions(g))


def _make_regions(g: BoardGeometry) -> NDArray[np.uint8]:
    """Region codes (N, N) of the board plane around the board, in the board's frame.

    Texel (row i, col j) is at board x = -S + (j + 0.5) texel, y = -S + (i + 0.5) texel.
    """
    s = _extent(g)
    n = int(round(2 * s / _TEXEL))
    c = -s + (np.arange(n) + 0.5) * _TEXEL
    xx, yy = np.meshgrid(c, c)
    reg = np.full((n, n), _R_TABLE, dtype=np.uint8)
    half, edge = g.half, g.half + g.border
    slot_r = 0.5 * max(p.diameter for p in g.pieces.values()) + 0.0015  # type: ignore[union-attr]
    slot_pts = [g.to_board(*sl.xy) for sl in g.slots()]
    reach = max(max(abs(px), abs(py)) for px, py in slot_pts) + slot_r + 0.004
    mat = (np.maximum(np.abs(xx), np.abs(yy)) <= reach)
    reg[mat] = _R_MAT
    reg[(np.abs(xx) <= edge) & (np.abs(yy) <= edge)] = _R_BORDER
    inside = (np.abs(xx) < half) & (np.abs(yy) < half)
    f = np.floor(xx / g.square + 4.0).astype(np.int64)
    r = np.floor(yy / g.square + 4.0).astype(np.int64)
    light = ((f + r) % 2) == 1
    reg[inside & light] = _R_LIGHT
    reg[inside & ~light] = _R_DARK
    for px, py in slot_pts:
        d = np.hypot(xx - px, yy - py)
        reg[(d <= slot_r) & (d >= slot_r - 0.0012)] = _R_RING
    # markers: a white pad one cell wide around each, then the 6x6 cells of the marker
    dic = marker_dictionary()
    side = g.marker_side
    cell = side / 6.0
    for name, (mx, my) in g.marker_centers().items():
        bx, by = g.to_board(mx, my)
        img = cv2.aruco.generateImageMarker(dic, MARKER_IDS[name], 6)
        pad = (np.abs(xx - bx) <= 0.5 * side + cell) & (np.abs(yy - by) <= 0.5 * side + cell)
        reg[pad] = _R_MK_WHITE
        inm = (np.abs(xx - bx) < 0.5 * side) & (np.abs(yy - by) < 0.5 * side)
        # marker image column grows along board +x, row along board -y: seen from above
        # (the board's normal points up) it is the marker as printed, not its mirror image
        ci = np.clip(np.floor((xx[inm] - (bx - 0.5 * side)) / cell), 0, 5).astype(np.int64)
        ri = np.clip(np.floor(((by + 0.5 * side) - yy[inm]) / cell), 0, 5).astype(np.int64)
        reg[inm] = np.where(img[ri, ci] > 127, _R_MK_WHITE, _R_MK_BLACK)
    return reg


def _smooth_noise(rng: np.random.Generator, n: int, cells: int) -> NDArray[np.float32]:
    """Noise of unit scale, smooth over n / cells texels (n x n)."""
    small = rng.standard_normal((cells + 3, cells + 3)).astype(np.float32)
    big = cv2.resize(small, (n + 3 * n // cells, n + 3 * n // cells),
                     interpolation=cv2.INTER_CUBIC)
    o = n // cells
    return np.ascontiguousarray(big[o:o + n, o:o + n])


def _modulation(g: BoardGeometry, kind: str, strength: float, seed: int) -> NDArray[np.float32]:
    """Return the texture's brightness modulation (N, N) around 1: grain or fibres.

    Cached at full strength per kind and seed; `strength` scales it.
    """
    full = _MODULATIONS.get((_geometry_key(g), kind, seed),
                            lambda: _make_modulation(g, kind, 1.0, seed))
    if strength == 1.0:
        return full
    return np.clip(1.0 + np.float32(strength) * (full - 1.0), 0.3, 1.6).astype(np.float32)


def _make_modulation(g: BoardGeometry, kind: str, strength: float,
                     seed: int) -> NDArray[np.float32]:
    n = _regions(g).shape[0]
    if kind == 'none' or strength == 0.0:
        return np.ones((n, n), dtype=np.float32)
    rng = np.random.default_rng(seed)
    s = _extent(g)
    c = (-s + (np.arange(n) + 0.5) * _TEXEL).astype(np.float32)
    xx, yy = np.meshgrid(c, c)
    if kind == 'wood':
        warp = _smooth_noise(rng, n, 12) * 0.004 + _smooth_noise(rng, n, 60) * 0.0007
        # each square's veneer runs along x or y (alternating), the table's along x
        f = np.floor(xx / g.square).astype(np.int32)
        r = np.floor(yy / g.square).astype(np.int32)
        along_y = ((f + r) % 2 == 0) & (np.maximum(np.abs(xx), np.abs(yy)) < g.half)
        coord = np.where(along_y, xx, yy) + warp
        phase = rng.uniform(0, 2 * math.pi, size=(16, 16)).astype(np.float32)
        ph = phase[(f % 16), (r % 16)]
        period = 0.0021
        grain = np.sin(coord * (2 * math.pi / period) + ph) ** 8
        fine = _smooth_noise(rng, n, 500)
        mod = 1.0 - 0.22 * grain + 0.05 * fine + 0.05 * _smooth_noise(rng, n, 8)
    else:  # paper
        fibres = _smooth_noise(rng, n, 700) * 0.05
        blotch = _smooth_noise(rng, n, 10) * 0.05
        speck = (rng.standard_normal((n, n)) * 0.02).astype(np.float32)
        mod = 1.0 + fibres + blotch + speck
    out = 1.0 + strength * (mod - 1.0)
    # the printed markers keep most of their contrast
    reg = _regions(g)
    printed = (reg == _R_MK_BLACK) | (reg == _R_MK_WHITE)
    out = np.where(printed, 1.0 + 0.3 * (out - 1.0), out)
    return np.clip(out, 0.3, 1.6).astype(np.float32)


def _texture(g: BoardGeometry, look: Appearance) -> NDArray[np.uint8]:
    """Return the board plane's colour texture (N, N, 3) uint8 RGB, board frame (cached)."""
    return _TEXTURES.get((_geometry_key(g), look), lambda: _make_texture(g, look))


def _make_texture(g: BoardGeometry, look: Appearance) -> NDArray[np.uint8]:
    reg = _regions(g)
    lut = np.zeros((8, 3), dtype=np.uint8)
    lut[_R_TABLE] = look.table
    lut[_R_MAT] = look.mat
    lut[_R_BORDER] = look.border
    lut[_R_LIGHT] = look.light_square
    lut[_R_DARK] = look.dark_square
    lut[_R_MK_BLACK] = (18, 18, 18)
    lut[_R_MK_WHITE] = (238, 238, 232)
    lut[_R_RING] = look.slot_ring
    mod = _modulation(g, look.texture, float(look.texture_strength), int(look.texture_seed))
    return np.asarray(cv2.multiply(lut[reg], cv2.merge([mod] * 3), dtype=cv2.CV_8U),
                      dtype=np.uint8)


# --- the renderer ---------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class _CameraCache:
    """What depends only on the camera (and the board plane's height)."""

    k_canvas: FloatArray
    """Intrinsics of the undistorted canvas (principal point shifted by the padding)."""
    canvas: tuple[int, int]
    """Canvas (width, height)."""
    maps: tuple[NDArray, NDArray] | None
    """cv2.remap maps from output pixels into the canvas (None: no distortion)."""
    rays: NDArray[np.float32]
    """(Hc, Wc, 3) optical-frame ray directions (x/z, y/z, 1) of each canvas pixel."""
    plane_depth: NDArray[np.float32]
    """(Hc, Wc) depth of the board plane (m); inf where the plane is behind or parallel."""
    vignette: NDArray[np.float32]
    """(H, W) radial brightness factor shape r^2 (0 centre, 1 corners) of the output."""


_ROBOT_SHADES: Final = {'rod': 1.0, 'link': 1.6, 'flange': 2.2, 'palm': 0.55, 'finger': 1.25}
"""Brightness of each robot part against Appearance.robot."""


class _Parts:
    """The objects of a frame: their quads (delta_base), normals, albedo and labels."""

    def __init__(self) -> None:
        self.objects: list[tuple[FloatArray, int]] = []
        self.casters: list[FloatArray] = []
        """Vertex sets (V, 3) that cast one shadow each."""
        self._quads: list[FloatArray] = []
        self._normals: list[FloatArray] = []
        self._albedo: list[FloatArray] = []
        self._obj: list[NDArray[np.int64]] = []

    def add(self, verts: FloatArray, quads: NDArray[np.int64], normals: FloatArray,
            albedo: Sequence[float] | FloatArray, label: int) -> None:
        """Add one object: vertices (V, 3), quads (F, 4), normals (F, 3), one colour."""
        f = len(quads)
        self._quads.append(verts[quads])
        self._normals.append(normals)
        self._albedo.append(np.broadcast_to(np.asarray(albedo, dtype=np.float64), (f, 3)))
        self._obj.append(np.full(f, len(self.objects)))
        self.objects.append((verts, label))
        self.casters.append(verts)

    def add_many(self, verts: FloatArray, quads: NDArray[np.int64], normals: FloatArray,
                 albedo: FloatArray, labels: Sequence[int], shadows: bool = True) -> None:
        """Add k objects of one mesh: vertices (k, V, 3), normals (k, F, 3), albedo (k, 3).

        With `shadows`, each casts its own shadow.
        """
        k, f = len(verts), len(quads)
        self._quads.append(verts[:, quads].reshape(k * f, 4, 3))
        self._normals.append(np.asarray(normals).reshape(k * f, 3))
        self._albedo.append(np.repeat(albedo, f, axis=0))
        self._obj.append(np.repeat(np.arange(len(self.objects), len(self.objects) + k), f))
        self.objects += [(verts[j], int(labels[j])) for j in range(k)]
        if shadows:
            self.casters += [verts[j] for j in range(k)]

    def arrays(self) -> tuple[FloatArray, FloatArray, FloatArray, NDArray[np.int64]]:
        """Return quads (F, 4, 3), normals (F, 3), albedo (F, 3), object index (F,)."""
        return (np.concatenate(self._quads), np.concatenate(self._normals),
                np.concatenate(self._albedo), np.concatenate(self._obj))

    def labels(self) -> NDArray[np.int16]:
        """Return each object's label (piece index or ROBOT)."""
        return np.array([lab for _, lab in self.objects], dtype=np.int16)


class Renderer:
    """Renders frames; caches per camera and per look (not thread-safe)."""

    def __init__(self) -> None:
        """Create empty caches."""
        self._cameras: collections.OrderedDict[tuple, _CameraCache] = collections.OrderedDict()
        self._warped: collections.OrderedDict[tuple, Image] = \
            collections.OrderedDict()
        self._lit: collections.OrderedDict[tuple, Image] = collections.OrderedDict()
        self._bank: dict[tuple[int, int], tuple[NDArray[np.int8], NDArray[np.float32]]] = {}
        self._grain_map: NDArray[np.float32] | None = None

    # --- caches ---
    def _camera(self, cam: CameraModel, surface_z: float) -> _CameraCache:
        key = (cam, surface_z)
        hit = self._cameras.get(key)
        if hit is not None:
            self._cameras.move_to_end(key)
            return hit
        w, h = cam.width, cam.height
        k = cam.K
        maps = None
        ox = oy = 0
        wc, hc = w, h
        if cam.has_distortion:
            uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
            pts = np.stack([uu.ravel(), vv.ravel()], axis=1).reshape(-1, 1, 2)
            und = cv2.undistortPoints(
                pts, k, np.asarray(cam.distortion), R=None, P=k,
                criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-6),
            ).reshape(h, w, 2)
            if not np.all(np.isfinite(und)):
                raise RenderError('camera distortion cannot be inverted over the image')
            lo = np.floor(und.reshape(-1, 2).min(axis=0))
            hi = np.ceil(und.reshape(-1, 2).max(axis=0))
            ox = int(max(0.0, -lo[0])) + 2
            oy = int(max(0.0, -lo[1])) + 2
            wc = int(max(hi[0] + 1, w)) + ox + 2
            hc = int(max(hi[1] + 1, h)) + oy + 2
            if wc > 4 * w or hc > 4 * h:
                raise RenderError('camera distortion is too strong: the undistorted image '
                                  f'would be {wc}x{hc} for {w}x{h}')
            mx = (und[..., 0] + ox).astype(np.float32)
            my = (und[..., 1] + oy).astype(np.float32)
            maps = cv2.convertMaps(mx, my, cv2.CV_16SC2)
        kc = k.copy()
        kc[0, 2] += ox
        kc[1, 2] += oy
        uc, vc = np.meshgrid(np.arange(wc, dtype=np.float32), np.arange(hc, dtype=np.float32))
        rays = np.stack([(uc - kc[0, 2]) / kc[0, 0], (vc - kc[1, 2]) / kc[1, 1],
                         np.ones_like(uc)], axis=-1).astype(np.float32)
        rz = cam.rotation[2].astype(np.float32)            # base z of each optical axis
        dz = rays @ rz                                      # base-z growth per unit depth
        dist = np.float32(surface_z - cam.position[2])
        with np.errstate(divide='ignore', invalid='ignore'):
            pd = np.where(dz * dist > 0, dist / dz, np.inf).astype(np.float32)
        uo, vo = np.meshgrid((np.arange(w) - cam.cx) / (0.5 * w),
                             (np.arange(h) - cam.cy) / (0.5 * h))
        vig = ((uo * uo + vo * vo) / 2.0).astype(np.float32)
        entry = _CameraCache(kc, (wc, hc), maps, rays, pd, vig)
        self._cameras[key] = entry
        if len(self._cameras) > 4:
            self._cameras.popitem(last=False)
        return entry

    def _grain(self, w: int, h: int) -> NDArray[np.float32]:
        """Return the pieces' grain pattern (h, w), about +-0.15 around 0 (cached)."""
        if self._grain_map is None or self._grain_map.shape != (h, w):
            rng = np.random.default_rng(777)
            n = max(w, h)
            warp = _smooth_noise(rng, n, 24)[:h, :w]
            vv, uu = np.mgrid[0:h, 0:w].astype(np.float32)
            rings = np.sin(2 * math.pi * (0.09 * vv + 0.03 * uu + 2.5 * warp)) ** 3
            fine = _smooth_noise(rng, n, n // 3)[:h, :w]
            self._grain_map = (0.12 * rings + 0.03 * fine).astype(np.float32)
        return self._grain_map

    def _banks(self, w: int, h: int) -> tuple[NDArray[np.int8], NDArray[np.float32]]:
        """Return the noise banks: pixel noise (int8, sigma 32) and unit normal noise.

        Both are 64 px larger than the image: a frame takes a crop at a random offset.
        """
        banks = self._bank.get((w, h))
        if banks is None:
            rng = np.random.default_rng(12345)
            pix = np.clip(rng.normal(0.0, 32.0, (h + 64, w + 64, 3)), -127, 127).astype(np.int8)
            unit = rng.standard_normal((h + 64, w + 64), dtype=np.float32)
            banks = (pix, unit)
            self._bank = {(w, h): banks}
        return banks

    def _lit_board(self, cam: CameraModel, cc: _CameraCache, g: BoardGeometry,
                   look: Appearance, light: Lighting, vignetting: float,
                   ) -> Image:
        """Return the lit board plane as the camera sees it, without shadows (cached).

        The canvas (uint8 RGB) with the direct and ambient light, the lamp's fall-off
        across the plane, the tint and the lens's vignetting.
        """
        key = (cam, _geometry_key(g), look, light, vignetting)
        hit = self._lit.get(key)
        if hit is not None:
            self._lit.move_to_end(key)
            return hit
        wc, hc = cc.canvas
        warped_key = (cam, _geometry_key(g), look)
        warped = self._warped.get(warped_key)
        if warped is None:
            warped = self._warp_board(cam, cc, g, look)
            self._warped[warped_key] = warped
            if len(self._warped) > 4:
                self._warped.popitem(last=False)
        else:
            self._warped.move_to_end(warped_key)
        # the gain map: brightest at the spot, falling off across the plane; vignetting
        gw, gh = (160, 120) if light.glare > 0.0 else (40, 30)
        us = (np.arange(gw) + 0.5) * wc / gw
        vs = (np.arange(gh) + 0.5) * hc / gh
        uu, vv = np.meshgrid(us, vs)
        kc = cc.k_canvas
        rays = np.stack([(uu - kc[0, 2]) / kc[0, 0], (vv - kc[1, 2]) / kc[1, 1],
                         np.ones_like(uu)], axis=-1) @ cam.rotation.T
        with np.errstate(divide='ignore', invalid='ignore'):
            t = (g.surface_z - cam.position[2]) / rays[..., 2]
        t = np.where(t > 0, t, 1e3)
        hx = cam.position[0] + t * rays[..., 0] - light.spot[0]
        hy = cam.position[1] + t * rays[..., 1] - light.spot[1]
        fall = np.maximum(1.0 - light.falloff * np.minimum((hx * hx + hy * hy) / 0.0625, 2.0),
                          0.05)
        ru = (uu - kc[0, 2]) / (0.5 * cam.width)
        rv = (vv - kc[1, 2]) / (0.5 * cam.height)
        vig = 1.0 - vignetting * np.minimum((ru * ru + rv * rv) / 2.0, 1.5)
        gain = (fall * vig)[..., None] * np.asarray(light.tint)
        gain_small = gain.astype(np.float32)
        direct = (1.0 - light.ambient) * max(0.0, -light.direction[2])
        plane = np.float32(light.level * (light.ambient + direct))
        full = cv2.resize(gain_small * plane, (wc, hc), interpolation=cv2.INTER_LINEAR)
        out = cv2.multiply(warped, full, dtype=cv2.CV_8U)
        if light.glare > 0.0:
            gx = hx + light.spot[0] - light.glare_at[0]
            gy = hy + light.spot[1] - light.glare_at[1]
            blob = light.glare * 255.0 * np.exp(-(gx * gx + gy * gy)
                                                / (2.0 * light.glare_radius ** 2))
            small = np.where(t < 1e3, blob, 0.0).astype(np.float32)
            add = cv2.resize(small, (wc, hc), interpolation=cv2.INTER_CUBIC)
            out = cv2.add(out, cv2.merge([np.clip(add, 0, 255).astype(np.uint8)] * 3))
        self._lit[key] = out
        if len(self._lit) > 4:
            self._lit.popitem(last=False)
        return out

    def _warp_board(self, cam: CameraModel, cc: _CameraCache, g: BoardGeometry,
                    look: Appearance) -> Image:
        """Warp the board plane's texture into the canvas by the plane's homography."""
        tex = _texture(g, look)
        s = _extent(g)
        cpos = np.asarray(cam.position)
        # texel (col j, row i) -> delta_base (x, y): the board frame's own map, affine
        x0 = -s + 0.5 * _TEXEL
        ox, oy = g.to_base(x0, x0)
        ax, ay = g.to_base(x0 + _TEXEL, x0)
        bx, by = g.to_base(x0, x0 + _TEXEL)
        m_tex = np.array([[ax - ox, bx - ox, ox], [ay - oy, by - oy, oy], [0.0, 0.0, 1.0]])
        t_plane = np.array([[1.0, 0.0, -cpos[0]], [0.0, 1.0, -cpos[1]],
                            [0.0, 0.0, g.surface_z - cpos[2]]])
        hom = cc.k_canvas @ cam.rotation.T @ t_plane @ m_tex
        wc, hc = cc.canvas
        warped = cv2.warpPerspective(tex, hom, (wc, hc), flags=cv2.INTER_LINEAR,
                                     borderMode=cv2.BORDER_CONSTANT,
                                     borderValue=tuple(int(c) for c in look.table))
        behind = ~np.isfinite(cc.plane_depth)
        if np.any(behind):
            warped[behind] = (40, 40, 44)
        return warped

    # --- geometry of the objects ---
    def _piece_faces(self, scene: Scene, look: Appearance, parts: _Parts) -> None:
        """Add every piece's quads, normals, albedo and object to parts (delta_base)."""
        g = scene.geometry
        by_type: dict[tuple[str, float, float], list[tuple[int, FloatArray, FloatArray]]] = {}
        for i, p in enumerate(scene.pieces):
            diameter, height = _piece_size(p, g)
            if p.lying:
                up = np.asarray(p.axis)
                zc = g.surface_z - 0.5 * diameter if p.z is None else p.z
            else:
                up = np.array([0.0, 0.0, -1.0])
                zc = g.surface_z - 0.5 * height if p.z is None else p.z
            yaw = p.yaw
            if yaw is None:
                yaw = g.yaw + (0.5 * math.pi if p.side == 'white' else -0.5 * math.pi)
            c, s_ = math.cos(yaw), math.sin(yaw)
            if not p.lying:   # columns: along yaw, up x that, up (0, 0, -1)
                rot = np.array([[c, s_, 0.0], [s_, -c, 0.0], [0.0, 0.0, -1.0]])
            else:
                ref = np.array([c, s_, 0.0])
                if abs(float(np.dot(ref, up))) > 0.95:
                    ref = np.array([0.0, 0.0, 1.0])
                ea = ref - np.dot(ref, up) * up
                ea /= np.linalg.norm(ea)
                rot = np.column_stack([ea, np.cross(up, ea), up])
            origin = np.array([p.x, p.y, zc]) - up * (0.5 * height)
            by_type.setdefault((p.piece_type, diameter, height), []).append((i, rot, origin))
        for (ptype, diameter, height), items in by_type.items():
            mesh = _piece_mesh(ptype, diameter, height)
            rots = np.stack([r for _, r, _ in items])
            origins = np.stack([o for _, _, o in items])
            verts = np.einsum('vj,kij->kvi', mesh.verts, rots) + origins[:, None, :]
            normals = np.einsum('fj,kij->kfi', mesh.normals, rots)
            albedo = np.array([look.piece_color(scene.pieces[i].side) for i, _, _ in items],
                              dtype=np.float64)
            parts.add_many(verts, mesh.quads, normals, albedo, [i for i, _, _ in items])

    def _robot_faces(self, scene: Scene, look: Appearance, parts: _Parts) -> None:
        """Add the robot's parts (links, rods, flange, gripper) to parts (delta_base).

        Each rod is drawn as five segments (painter's order along its length) and casts
        one shadow.
        """
        if scene.joints is None:
            return
        prm = scene.robot
        q = np.asarray(scene.joints)
        p = kin.end_effector_position(q, prm)
        base = np.asarray(look.robot, dtype=np.float64)

        def shade(name: str) -> FloatArray:
            return np.clip(base * _ROBOT_SHADES[name], 0, 255)

        rots = kin.ARM_ROTATIONS                                   # (3, 3, 3)
        q1 = q[[0, 3, 6]]
        servo = np.einsum('kij,j->ki', rots, [0.0, prm.l0, 0.0])
        elbow = np.einsum('kij,kj->ki', rots, np.column_stack(
            [np.zeros(3), prm.l0 + prm.l1 * np.cos(q1), prm.l1 * np.sin(q1)]))
        wrist = p + np.einsum('kij,j->ki', rots, [0.0, prm.l3, -prm.l4])
        side = rots[:, :, 0]                                       # each arm's x axis
        links = _prisms(servo, elbow, 0.012, 4, side)
        parts.add_many(links.verts, links.quads, links.normals,
                       np.tile(shade('link'), (3, 1)), [ROBOT] * 3)
        # two parallel rods per arm, 25 mm either side of the arm's plane
        gap = 0.025
        a0 = np.concatenate([elbow - gap * side, elbow + gap * side])     # (6, 3)
        a1 = np.concatenate([wrist - gap * side, wrist + gap * side])
        ref = np.concatenate([side, side])
        segs = 5
        f = np.arange(segs + 1) / segs
        pts = a0[:, None, :] + f[None, :, None] * (a1 - a0)[:, None, :]  # (6, 6, 3)
        starts = pts[:, :-1].reshape(-1, 3)
        ends = pts[:, 1:].reshape(-1, 3)
        rods = _prisms(starts, ends, 0.004, 6, np.repeat(ref, segs, axis=0))
        parts.add_many(rods.verts, rods.quads, rods.normals,
                       np.tile(shade('rod'), (6 * segs, 1)), [ROBOT] * (6 * segs),
                       shadows=False)
        whole = _prisms(a0, a1, 0.004, 6, ref)
        for v in whole.verts:
            parts.casters.append(v)
        # the flange: a 12-sided plate at the rods' lower ends
        flange_z = p[2] - prm.l4
        r_fl = prm.l3 + 0.012
        unit = _unit_plate()
        verts = unit.verts * np.array([r_fl, r_fl, 0.008]) + np.array([p[0], p[1], flange_z])
        parts.add_many(verts[None], unit.quads, unit.normals[None], shade('flange')[None],
                       [ROBOT])
        # the gripper: a column, the palm, two fingers closing along x
        zc = p[2]
        col_half = 0.5 * (prm.l4 - 0.05)
        half_open = 0.5 * scene.gripper_opening
        centres = np.array([[p[0], p[1], flange_z + col_half],
                            [p[0], p[1], zc - 0.04],
                            [p[0] - half_open - 0.5 * FINGER_THICKNESS, p[1], zc],
                            [p[0] + half_open + 0.5 * FINGER_THICKNESS, p[1], zc]])
        halves = np.array([[0.012, 0.012, col_half], [0.035, 0.015, 0.01],
                           [0.5 * FINGER_THICKNESS, FINGER_HALF_WIDTH, FINGER_LENGTH],
                           [0.5 * FINGER_THICKNESS, FINGER_HALF_WIDTH, FINGER_LENGTH]])
        box = _unit_box()
        verts = centres[:, None, :] + halves[:, None, :] * box.verts[None]
        colors = np.stack([shade('palm'), shade('palm'), shade('finger'), shade('finger')])
        parts.add_many(verts, box.quads, np.broadcast_to(box.normals, (4, 6, 3)), colors,
                       [ROBOT] * 4)

    # --- the frame ---
    def render(self, scene: Scene, camera: CameraModel | None = None,
               lighting: Lighting | None = None, appearance: Appearance | None = None,
               sensor: SensorModel | None = None, seed: int | None = None) -> Frame:
        """Render one frame (see the module docstring)."""
        cam = DEFAULT_MOUNT if camera is None else camera
        light = Lighting() if lighting is None else lighting
        look = Appearance() if appearance is None else appearance
        sens = SensorModel() if sensor is None else sensor
        rng = np.random.default_rng(seed)
        g = scene.geometry
        cc = self._camera(cam, g.surface_z)
        color: Image = self._lit_board(cam, cc, g, look, light, float(sens.vignetting)).copy()
        parts = _Parts()
        self._piece_faces(scene, look, parts)
        self._robot_faces(scene, look, parts)
        for hand in scene.hands:
            _hand_faces(hand, look, parts)
        self._shadows(parts, g, cam, cc, light, color)
        depth: Image = cc.plane_depth.copy()
        labels: Image = np.full(depth.shape, BACKGROUND, dtype=np.int16)
        roi = None
        if parts.objects:
            roi = self._draw_faces(parts, cam, cc, light, look, float(sens.vignetting), color,
                                   depth, labels)
        # the lens: canvas -> distorted output
        if cc.maps is not None:
            m0, m1 = cc.maps
            color = cv2.remap(color, m0, m1, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            depth = cv2.remap(depth, m0, m1, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REPLICATE)
            labels = cv2.remap(labels, m0, m1, cv2.INTER_NEAREST,
                               borderMode=cv2.BORDER_REPLICATE)
            roi = None if roi is None else (0, 0, cam.width, cam.height)
        color = self._sensor_color(color, cam, light, sens, rng)
        depth_mm = self._sensor_depth(depth, cam, sens, rng, roi)
        return self._truth(scene, cam, color, depth_mm, labels)

    def _shadows(self, parts: _Parts, g: BoardGeometry, cam: CameraModel, cc: _CameraCache,
                 light: Lighting, color: Image) -> None:
        """Darken the board where the objects' shadows fall (along the light direction)."""
        direct = (1.0 - light.ambient) * max(0.0, -light.direction[2])
        share = light.shadow * direct / max(light.ambient + direct, 1e-6)
        if share <= 0.0 or not parts.objects:
            return
        wc, hc = cc.canvas
        ldir = np.asarray(light.direction)
        cpos = np.asarray(cam.position)
        rot = cam.rotation
        shadow = np.zeros((hc, wc), dtype=np.uint8)
        verts = np.concatenate(parts.casters)
        bounds = np.cumsum([0] + [len(v) for v in parts.casters])
        t = (g.surface_z - verts[:, 2]) / -ldir[2]
        pc = (verts - t[:, None] * ldir - cpos) @ rot
        kc = cc.k_canvas
        ok = pc[:, 2] > NEAR_M
        with np.errstate(divide='ignore', invalid='ignore'):
            px = np.column_stack([kc[0, 0] * pc[:, 0] / pc[:, 2] + kc[0, 2],
                                  kc[1, 1] * pc[:, 1] / pc[:, 2] + kc[1, 2]])
        ok &= np.all(np.abs(px) < 1e5, axis=1)
        fixed = np.round(np.where(ok[:, None], px, 0.0) * 16).astype(np.int32)
        lo = np.array([np.inf, np.inf])
        hi = -lo
        for j in range(len(parts.casters)):
            a, b = bounds[j], bounds[j + 1]
            if not ok[a:b].all():
                continue
            cv2.fillConvexPoly(shadow, cv2.convexHull(fixed[a:b]), 255, cv2.LINE_8, 4)
        if np.any(ok):
            lo, hi = px[ok].min(axis=0), px[ok].max(axis=0)
        if not np.all(np.isfinite(lo)):
            return
        k = max(3, int(0.004 * cc.k_canvas[0, 0] / max(0.1, g.surface_z - cpos[2])) | 1)
        x0, y0 = (max(0, int(v) - k) for v in lo)
        x1, y1 = min(wc, int(hi[0]) + k + 1), min(hc, int(hi[1]) + k + 1)
        if x1 <= x0 or y1 <= y0:
            return
        roi = cv2.blur(shadow[y0:y1, x0:x1], (k, k))
        factor = cv2.convertScaleAbs(roi, alpha=-share, beta=255.0)
        color[y0:y1, x0:x1] = cv2.multiply(color[y0:y1, x0:x1], cv2.merge([factor] * 3),
                                           scale=1.0 / 255.0)

    def _draw_faces(self, parts: _Parts, cam: CameraModel, cc: _CameraCache, light: Lighting,
                    look: Appearance, vignetting: float,
                    color: Image, depth: Image, labels: Image,
                    ) -> tuple[int, int, int, int] | None:
        """Cull, shade, sort and draw every face; write colour, depth and labels.

        Return the canvas rectangle (x0, y0, x1, y1) drawn into, None if nothing was.
        """
        quads, normals, albedo, obj = parts.arrays()
        rot = cam.rotation
        cpos = np.asarray(cam.position)
        f = len(quads)
        pc = ((quads.reshape(-1, 3) - cpos) @ rot).reshape(f, 4, 3)
        centre = quads.mean(axis=1)
        view = cpos - centre
        vis = (np.einsum('ij,ij->i', normals, view) > 0.0) & (pc[..., 2].min(axis=1) > NEAR_M)
        idx = np.nonzero(vis)[0]
        if len(idx) == 0:
            return None
        pcv = pc[idx]
        kc = cc.k_canvas
        u = kc[0, 0] * pcv[..., 0] / pcv[..., 2] + kc[0, 2]
        v = kc[1, 1] * pcv[..., 1] / pcv[..., 2] + kc[1, 2]
        wc, hc = cc.canvas
        umin, umax, vmin, vmax = u.min(axis=1), u.max(axis=1), v.min(axis=1), v.max(axis=1)
        inside = (umax >= 0) & (umin < wc) & (vmax >= 0) & (vmin < hc) & \
            (umin > -1e5) & (umax < 1e5) & (vmin > -1e5) & (vmax < 1e5)
        idx, u, v, pcv = idx[inside], u[inside], v[inside], pcv[inside]
        if len(idx) == 0:
            return None
        n = normals[idx]
        ldir = np.asarray(light.direction)
        vd = view[idx]
        vd = vd / np.linalg.norm(vd, axis=1, keepdims=True)
        diff = np.maximum(0.0, n @ ldir)
        hv = vd + ldir
        hv /= np.maximum(np.linalg.norm(hv, axis=1, keepdims=True), 1e-9)
        # a highlight on the pieces only: on the robot's large flat parts a per-face
        # highlight would show the facets
        obj_ids = obj[idx]
        is_piece = parts.labels()[obj_ids] >= 0
        spec = (look.piece_gloss * is_piece) * np.maximum(
            0.0, np.einsum('ij,ij->i', n, hv)) ** 24
        shade = light.ambient + (1.0 - light.ambient) * diff
        # the lamp's fall-off at the face itself, the lens's vignetting at its pixel
        cw = centre[idx]
        d2 = (cw[:, 0] - light.spot[0]) ** 2 + (cw[:, 1] - light.spot[1]) ** 2
        fall = np.maximum(1.0 - light.falloff * np.minimum(d2 / 0.0625, 2.0), 0.05)
        ru = (u.mean(axis=1) - kc[0, 2]) / (0.5 * cam.width)
        rv = (v.mean(axis=1) - kc[1, 2]) / (0.5 * cam.height)
        vig = 1.0 - vignetting * np.minimum((ru * ru + rv * rv) / 2.0, 1.5)
        gain = (light.level * fall * vig)[:, None] * np.asarray(light.tint)
        col = (albedo[idx] * shade[:, None] + 200.0 * spec[:, None]) * gain
        nf = len(idx)
        lut_col = np.zeros((nf + 1, 3), dtype=np.uint8)
        lut_col[1:] = np.clip(col, 0, 255)
        # each face's plane in the optical frame: n_c . p = d, so depth = d / (n_c . ray)
        nc = n @ rot
        lut_plane = np.zeros((nf + 1, 4), dtype=np.float32)
        lut_plane[1:, :3] = nc
        lut_plane[1:, 3] = np.einsum('ij,ij->i', nc, pcv.mean(axis=1))
        lut_plane[0, 2] = 1.0
        lut_range = np.zeros((nf + 1, 2), dtype=np.float32)   # a face's nearest, farthest
        lut_range[1:, 0] = pcv[..., 2].min(axis=1) - 0.0002
        lut_range[1:, 1] = pcv[..., 2].max(axis=1) + 0.0002
        lut_lab = np.zeros(nf + 1, dtype=np.int16)
        lut_lab[1:] = parts.labels()[obj_ids]
        # far to near: by object (its mean depth), then by face within the object
        face_depth = pcv[..., 2].mean(axis=1)
        sums = np.bincount(obj_ids, weights=face_depth, minlength=len(parts.objects))
        counts = np.bincount(obj_ids, minlength=len(parts.objects))
        obj_depth = sums / np.maximum(counts, 1)
        order = np.lexsort((-face_depth, -obj_depth[obj_ids]))
        pts = np.round(np.stack([u, v], axis=-1)[order] * 16.0).astype(np.int32)
        x0 = max(0, int(umin[inside].min()))
        y0 = max(0, int(vmin[inside].min()))
        x1 = min(wc, int(umax[inside].max()) + 2)
        y1 = min(hc, int(vmax[inside].max()) + 2)
        ids = np.zeros((y1 - y0, x1 - x0), dtype=np.int32)
        pts -= np.array([x0 * 16, y0 * 16], dtype=np.int32)
        fill = cv2.fillConvexPoly
        line = cv2.LINE_8
        for face_id, poly in zip((order + 1).tolist(), pts):
            fill(ids, poly, face_id, line, 4)
        drawn = ids > 0
        fid = ids[drawn]
        vals = lut_col[fid]
        lab = lut_lab[fid]
        labels[y0:y1, x0:x1][drawn] = lab
        if look.piece_grain > 0.0:
            on_piece = lab >= 0
            if np.any(on_piece):
                grain = self._grain(wc, hc)[y0:y1, x0:x1][drawn][on_piece]
                k = 1.0 + np.float32(look.piece_grain) * grain
                vals[on_piece] = np.clip(vals[on_piece] * k[:, None], 0, 255).astype(np.uint8)
        color[y0:y1, x0:x1][drawn] = vals
        pl = lut_plane[fid]
        ray = cc.rays[y0:y1, x0:x1][drawn]
        denom = np.einsum('ij,ij->i', pl[:, :3], ray)
        with np.errstate(divide='ignore', invalid='ignore'):
            dz = pl[:, 3] / denom
        bad = ~np.isfinite(dz)
        if np.any(bad):  # a face seen edge-on: its mean depth
            dz[bad] = np.concatenate([[0.0], face_depth]).astype(np.float32)[fid[bad]]
        rng_ = lut_range[fid]
        depth[y0:y1, x0:x1][drawn] = np.clip(dz, rng_[:, 0], rng_[:, 1])
        return (x0, y0, x1, y1)

    def _sensor_color(self, color: Image, cam: CameraModel, light: Lighting,
                      sens: SensorModel, rng: np.random.Generator) -> Image:
        """Blur, noise and JPEG."""
        h, w = cam.height, cam.width
        out = color
        if sens.blur_sigma > 0:
            ks = 3 if sens.blur_sigma < 0.8 else 2 * int(math.ceil(3 * sens.blur_sigma)) + 1
            out = cv2.GaussianBlur(out, (ks, ks), sens.blur_sigma)
        if sens.noise_sigma > 0:
            pix, _ = self._banks(w, h)
            oy, ox = (int(v) for v in rng.integers(0, 64, size=2))
            sigma = sens.noise_sigma / math.sqrt(max(light.level, 0.05))
            out = cv2.addWeighted(out, 1.0, pix[oy:oy + h, ox:ox + w], sigma / 32.0, 0.0,
                                  dtype=cv2.CV_8U)
        if sens.jpeg_quality > 0:
            ok, buf = cv2.imencode('.jpg', cv2.cvtColor(out, cv2.COLOR_RGB2BGR),
                                   [cv2.IMWRITE_JPEG_QUALITY, int(sens.jpeg_quality)])
            if not ok:
                raise RenderError('JPEG encoding failed')
            decoded = cv2.imdecode(buf, cv2.IMREAD_COLOR)
            if decoded is None:
                raise RenderError('JPEG decoding failed')
            out = cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB)
        return out

    def _sensor_depth(self, depth: Image, cam: CameraModel, sens: SensorModel,
                      rng: np.random.Generator,
                      roi: tuple[int, int, int, int] | None) -> Image:
        """Add depth noise growing with z^2, the range limits, holes at depth edges; to mm.

        Depth edges are looked for only inside `roi` (where objects were drawn): the
        board plane has none.
        """
        h, w = cam.height, cam.width
        _, unit = self._banks(w, h)
        finite = np.isfinite(depth)
        d = np.where(finite, depth, np.float32(0.0))
        if sens.depth_rms_at_1m > 0:
            oy, ox = (int(v) for v in rng.integers(0, 64, size=2))
            d = d + unit[oy:oy + h, ox:ox + w] * (np.float32(sens.depth_rms_at_1m) * d * d)
        valid = finite & (d >= sens.depth_min) & (d <= sens.depth_max)
        mm = (np.clip(d, 0.0, 65.535) * np.float32(1000.0) + np.float32(0.5)).astype(np.uint16)
        mm[~valid] = 0
        if sens.depth_edge_dropout > 0 and roi is not None:
            x0, y0 = max(0, roi[0] - 2), max(0, roi[1] - 2)
            x1, y1 = min(w, roi[2] + 2), min(h, roi[3] + 2)
            part = mm[y0:y1, x0:x1]
            kernel = np.ones((3, 3), np.uint8)
            edge = cv2.absdiff(cv2.dilate(part, kernel), cv2.erode(part, kernel)) >= 10
            if np.any(edge):
                oy, ox = (int(v) for v in rng.integers(0, 64, size=2))
                thr = np.float32(statistics.NormalDist().inv_cdf(
                    min(max(sens.depth_edge_dropout, 1e-6), 1 - 1e-6)))
                noise = unit[oy + y0:oy + y1, ox + x0:ox + x1]
                part[edge & (noise < thr)] = 0
        return mm

    def _truth(self, scene: Scene, cam: CameraModel, color: Image, depth: Image,
               labels: Image) -> Frame:
        g = scene.geometry
        z = g.surface_z
        corners = g.corners()
        cpx = cam.project([(x, y, z) for x, y in corners.values()])
        corners_px = {n: (float(p[0]), float(p[1])) for n, p in zip(corners, cpx)}
        h = g.half
        lines = np.linspace(-h, h, 9)
        grid = np.array([[(*g.to_base(xb, yb), z) for xb in lines] for yb in lines])
        grid_px = cam.project(grid.reshape(-1, 3)).reshape(9, 9, 2)
        names = [chess.square_name(sq) for sq in chess.SQUARES]
        sq_px = cam.project([(*g.square_xy(sq), z) for sq in chess.SQUARES])
        squares_px = {n: (float(p[0]), float(p[1])) for n, p in zip(names, sq_px)}
        markers = {}
        half_m = 0.5 * g.marker_side
        for corner, (mx, my) in g.marker_centers().items():
            bx, by = g.to_board(mx, my)
            # cv2.aruco order: the marker image's top-left, top-right, bottom-right,
            # bottom-left; its rows grow along board -y, columns along board +x
            pts = [(bx - half_m, by + half_m), (bx + half_m, by + half_m),
                   (bx + half_m, by - half_m), (bx - half_m, by - half_m)]
            markers[MARKER_IDS[corner]] = cam.project([(*g.to_base(*p), z) for p in pts])
        occupancy: dict[str, tuple[str, str]] = {}
        lying: list[tuple[str | None, str, str]] = []
        for p in scene.pieces:
            sq = g.square_at(p.x, p.y)
            name = None if sq is None else chess.square_name(sq)
            if p.lying:
                lying.append((name, p.side, p.piece_type))
            elif name is not None and (p.z is None
                                       or abs(p.z - (z - 0.5 * _piece_size(p, g)[1])) < 0.002):
                occupancy[name] = (p.side, p.piece_type)
        return Frame(color=np.asarray(color, dtype=np.uint8),
                     depth=np.asarray(depth, dtype=np.uint16), camera=cam,
                     labels=np.asarray(labels, dtype=np.int16),
                     corners_px=corners_px, grid_px=grid_px, squares_px=squares_px,
                     markers_px=markers, occupancy=occupancy, lying=lying,
                     robot_pixels=int(np.count_nonzero(labels == ROBOT)))


def _hand_faces(hand: Hand, look: Appearance, parts: _Parts) -> None:
    """Add a hand: palm, four fingers curling down, a thumb, and the forearm behind it."""
    h = hand.heading
    a = np.array([math.cos(h), math.sin(h), 0.0])
    up = np.array([0.0, 0.0, -1.0])
    left = np.cross(up, a)
    rot = np.column_stack([a, left, up])        # hand frame: x to the fingers, z up
    centre = np.array([hand.x, hand.y, hand.z])
    b = _MeshBuilder()
    b.box((0.0, 0.0, 0.0), (0.045, 0.042, 0.013))                       # palm
    for k, off in enumerate((-0.03, -0.01, 0.01, 0.03)):                # fingers
        length = 0.032 if k in (0, 3) else 0.038
        b.box((0.045 + length * 0.9, off, -0.012), (length, 0.0085, 0.008), tilt=0.35)
    b.box((0.012, 0.055, -0.006), (0.026, 0.011, 0.01), tilt=0.2)       # thumb
    mesh = b.build()
    verts = mesh.verts @ rot.T + centre
    skin = np.asarray(look.skin, dtype=np.float64)
    parts.add(verts, mesh.quads, mesh.normals @ rot.T, skin, HAND)
    rise = math.radians(hand.rise_deg)
    wrist = centre - 0.04 * a
    elbow = wrist - 0.40 * math.cos(rise) * a + 0.40 * math.sin(rise) * up
    arm = _prisms(wrist[None], elbow[None], 0.032, 8, left[None])
    parts.add_many(arm.verts, arm.quads, arm.normals, (skin * 0.92)[None], [HAND])


def _piece_size(p: Piece, g: BoardGeometry) -> tuple[float, float]:
    """Return a piece's (diameter, height): its own, or its type's in the geometry."""
    if p.size is not None:
        return p.size
    spec: PieceSpec = g.piece(_TYPE_BY_NAME[p.piece_type])
    return spec.diameter, spec.height


def _prisms(a: FloatArray, c: FloatArray, radius: float, sides: int,
            ref: FloatArray) -> _Mesh:
    """Return n open prisms (rods) from a (n, 3) to c (n, 3).

    Vertices (n, 2 sides, 3), normals (n, sides, 3), the quads shared; `ref` (n, 3) fixes
    the direction of each prism's first side.
    """
    axis = c - a
    ez = axis / np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-12)
    ex = ref - np.sum(ref * ez, axis=1, keepdims=True) * ez
    ex /= np.maximum(np.linalg.norm(ex, axis=1, keepdims=True), 1e-12)
    ey = np.stack([ez[:, 1] * ex[:, 2] - ez[:, 2] * ex[:, 1],
                   ez[:, 2] * ex[:, 0] - ez[:, 0] * ex[:, 2],
                   ez[:, 0] * ex[:, 1] - ez[:, 1] * ex[:, 0]], axis=1)
    th = np.arange(sides) * (2 * math.pi / sides)
    ring = (np.cos(th)[None, :, None] * ex[:, None, :]
            + np.sin(th)[None, :, None] * ey[:, None, :])            # (n, sides, 3)
    verts = np.concatenate([a[:, None, :] + radius * ring, c[:, None, :] + radius * ring],
                           axis=1)
    mid = ring + np.roll(ring, -1, axis=1)
    normals = mid / np.linalg.norm(mid, axis=2, keepdims=True)
    quads = np.array([(j, (j + 1) % sides, sides + (j + 1) % sides, sides + j)
                      for j in range(sides)], dtype=np.int64)
    return _Mesh(verts, quads, normals)


@functools.lru_cache(maxsize=1)
def _unit_box() -> _Mesh:
    """Return the box [-1, 1]^3 (normals stay right under a per-axis positive scale)."""
    b = _MeshBuilder()
    b.box((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    return b.build()


@functools.lru_cache(maxsize=1)
def _unit_plate() -> _Mesh:
    """Return a 12-sided plate of radius 1 from z = -1 to 0 (z down: 0 is its lower face)."""
    b = _MeshBuilder()
    b.revolve([(-1.0, 1.0), (0.0, 1.0)], 12)
    return b.build()


def _project_canvas(points: FloatArray, cpos: FloatArray, rot: FloatArray,
                    k: FloatArray) -> FloatArray | None:
    pc = (points - cpos) @ rot
    if np.any(pc[:, 2] <= NEAR_M):
        pc = pc[pc[:, 2] > NEAR_M]
        if len(pc) < 3:
            return None
    u = k[0, 0] * pc[:, 0] / pc[:, 2] + k[0, 2]
    v = k[1, 1] * pc[:, 1] / pc[:, 2] + k[1, 2]
    out = np.column_stack([u, v])
    if np.abs(out).max() > 1e5:
        return None
    return out


_RENDERER = Renderer()


def render(scene: Scene, camera: CameraModel | None = None, lighting: Lighting | None = None,
           appearance: Appearance | None = None, sensor: SensorModel | None = None,
           seed: int | None = None) -> Frame:
    """Render one frame with the module's shared renderer (see the module docstring)."""
    return _RENDERER.render(scene, camera, lighting, appearance, sensor, seed)


def region_masks(camera: CameraModel, geometry: BoardGeometry
                 ) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Return the image masks (H, W) of the playing area and of the slots on the board.

    A slot's mask is the footprint of the widest piece standing in it.
    """
    z = geometry.surface_z
    play = np.zeros((camera.height, camera.width), dtype=np.uint8)
    px = camera.project([(x, y, z) for x, y in geometry.corners().values()])
    cv2.fillConvexPoly(play, np.round(px * 16).astype(np.int32), 1, cv2.LINE_8, 4)
    slots = np.zeros_like(play)
    r = 0.5 * max(p.diameter for p in geometry.pieces.values())  # type: ignore[union-attr]
    th = np.linspace(0, 2 * math.pi, 24, endpoint=False)
    for sl in geometry.slots():
        ring = [(sl.xy[0] + r * math.cos(t), sl.xy[1] + r * math.sin(t), z) for t in th]
        cv2.fillConvexPoly(slots, np.round(camera.project(ring) * 16).astype(np.int32), 1,
                           cv2.LINE_8, 4)
    return play.astype(bool), slots.astype(bool)


# --- variations for benchmarks --------------------------------------------------------------
PIECE_PALETTES: Final[Mapping[str, tuple[RGB, RGB]]] = {
    'boxwood_ebony': ((232, 222, 196), (52, 40, 34)),
    'cream_brown': ((236, 214, 170), (120, 72, 40)),
    'red_black': ((176, 34, 30), (28, 26, 26)),
    'white_black_plastic': ((246, 246, 242), (20, 20, 22)),
    'yellow_blue': ((230, 196, 60), (40, 60, 140)),
    'ivory_red': ((240, 232, 210), (150, 30, 36)),
    'light_dark_wood': ((214, 170, 110), (96, 58, 32)),
    'grey_graphite': ((170, 170, 166), (64, 64, 68)),
}
"""(white side, black side) piece colours, RGB; some on purpose close to the squares."""

BOARD_PALETTES: Final[Mapping[str, tuple[RGB, RGB, RGB]]] = {
    'maple_walnut': ((232, 208, 166), (160, 110, 72), (98, 64, 42)),
    'green_buff': ((238, 238, 210), (118, 150, 86), (60, 80, 50)),
    'tournament_vinyl': ((240, 236, 224), (70, 120, 80), (235, 235, 230)),
    'blue_grey': ((222, 227, 230), (120, 145, 170), (80, 90, 110)),
    'paper_print': ((250, 250, 248), (150, 150, 150), (250, 250, 248)),
    'brown_tan': ((204, 170, 120), (130, 90, 60), (70, 45, 30)),
    'dark_wood': ((170, 130, 90), (92, 60, 40), (50, 34, 24)),
}
"""(light square, dark square, border) colours, RGB."""


@dataclasses.dataclass(frozen=True)
class Variation:
    """Ranges of a random perturbation of a render (for the board reader's benchmark)."""

    light_level: tuple[float, float] = (0.35, 1.4)
    light_elevation_deg: tuple[float, float] = (30.0, 88.0)
    """Angle of the light above the board's plane."""
    ambient: tuple[float, float] = (0.15, 0.6)
    shadow: tuple[float, float] = (0.3, 0.85)
    falloff: tuple[float, float] = (0.0, 0.45)
    tint: float = 0.15
    """Largest per-channel deviation of the light's colour from white."""
    noise_sigma: tuple[float, float] = (0.5, 7.0)
    blur_sigma: tuple[float, float] = (0.0, 1.3)
    jpeg_quality: tuple[int, int] = (35, 95)
    jpeg_probability: float = 0.6
    vignetting: tuple[float, float] = (0.0, 0.4)
    piece_offset: float = 0.006
    """Largest distance of a piece from its square's centre (m), uniform over the disc."""
    camera_offset: float = 0.004
    """Largest shift of the camera along each axis (m)."""
    camera_tilt_deg: float = 1.0
    """Largest turn of the camera about each of its axes (deg)."""
    piece_palettes: tuple[str, ...] = tuple(PIECE_PALETTES)
    board_palettes: tuple[str, ...] = tuple(BOARD_PALETTES)
    textures: tuple[str, ...] = TEXTURES
    gloss: tuple[float, float] = (0.0, 0.7)
    piece_grain: tuple[float, float] = (0.0, 0.8)
    glare_probability: float = 0.3
    """Share of the draws with a lamp's reflection somewhere on the board."""
    glare: tuple[float, float] = (0.2, 0.8)
    color_jitter: float = 18.0
    """Largest change of each colour channel of the palette drawn (grey levels)."""


def perturb(scene: Scene, camera: CameraModel, rng: np.random.Generator,
            variation: Variation | None = None,
            ) -> tuple[Scene, CameraModel, Lighting, Appearance, SensorModel]:
    """Draw one random perturbation of a scene and camera: (scene, camera, light, look, sensor).

    The pieces move off their centres (each its own offset and yaw), the camera moves and
    turns a little; the light, the colours and the sensor are drawn from the ranges.
    """
    var = Variation() if variation is None else variation

    def uni(r: tuple[float, float]) -> float:
        return float(rng.uniform(r[0], r[1]))

    pieces = []
    for p in scene.pieces:
        rad = var.piece_offset * math.sqrt(float(rng.uniform()))
        ang = float(rng.uniform(0, 2 * math.pi))
        yaw = None if p.piece_type == 'knight' and rng.uniform() < 0.5 else \
            float(rng.uniform(0, 2 * math.pi))
        pieces.append(dataclasses.replace(p, x=p.x + rad * math.cos(ang),
                                          y=p.y + rad * math.sin(ang), yaw=yaw))
    new_scene = dataclasses.replace(scene, pieces=tuple(pieces))
    tilt = math.radians(var.camera_tilt_deg)
    new_cam = camera.moved(rng.uniform(-var.camera_offset, var.camera_offset, 3),
                           rng.uniform(-tilt, tilt, 3))
    elev = math.radians(uni(var.light_elevation_deg))
    az = float(rng.uniform(0, 2 * math.pi))
    direction = (math.cos(elev) * math.cos(az), math.cos(elev) * math.sin(az), -math.sin(elev))
    g = scene.geometry
    glare = uni(var.glare) if rng.uniform() < var.glare_probability else 0.0
    light = Lighting(level=uni(var.light_level), direction=direction,
                     ambient=uni(var.ambient), shadow=uni(var.shadow), falloff=uni(var.falloff),
                     spot=(g.center[0] + float(rng.uniform(-0.2, 0.2)),
                           g.center[1] + float(rng.uniform(-0.2, 0.2))),
                     tint=_tuple3(1.0 + rng.uniform(-var.tint, var.tint, 3)), glare=glare,
                     glare_at=g.to_base(*(float(v) for v in rng.uniform(-g.half, g.half, 2))),
                     glare_radius=float(rng.uniform(0.015, 0.05)))

    def jitter(c: RGB) -> RGB:
        d = rng.uniform(-var.color_jitter, var.color_jitter, 3)
        return _rgb([int(v) for v in np.clip(np.asarray(c) + d, 0, 255)], 'colour')

    wp, bp = PIECE_PALETTES[var.piece_palettes[int(rng.integers(len(var.piece_palettes)))]]
    ls, ds, bd = BOARD_PALETTES[var.board_palettes[int(rng.integers(len(var.board_palettes)))]]
    look = Appearance(light_square=jitter(ls), dark_square=jitter(ds), border=jitter(bd),
                      table=jitter((128, 118, 104)), mat=jitter((64, 84, 70)),
                      white_pieces=jitter(wp), black_pieces=jitter(bp),
                      texture=var.textures[int(rng.integers(len(var.textures)))],
                      texture_strength=float(rng.uniform(0.2, 1.0)),
                      texture_seed=int(rng.integers(0, 4)), piece_gloss=uni(var.gloss),
                      piece_grain=uni(var.piece_grain))
    jpeg = (int(rng.integers(var.jpeg_quality[0], var.jpeg_quality[1] + 1))
            if rng.uniform() < var.jpeg_probability else 0)
    sensor = SensorModel(noise_sigma=uni(var.noise_sigma), blur_sigma=uni(var.blur_sigma),
                         jpeg_quality=jpeg, vignetting=uni(var.vignetting))
    return new_scene, new_cam, light, look, sensor
