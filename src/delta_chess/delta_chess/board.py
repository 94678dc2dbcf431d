"""The chess set's geometry in the robot's frame: board, squares, pieces, graveyard, reserve, home.

Frame ``delta_base`` (origin at the robot's base centre, z pointing DOWN, metres). The board
has its own frame: origin at the centre of the 8x8 playing area, x along the files (a to
h), y along the ranks (1 to 8), its normal pointing up (toward the base), so that seen from
above it is a real board (a1, h1, h8, a8 counter-clockwise). Since delta_base's z points
down, the ranks run along -y of delta_base at yaw 0: a1 is at (-x, +y) and h8 at (+x, -y).
``yaw`` turns the board about the base's z axis; it lies at ``surface_z``.

Why this board. The reachable workspace of the delta (delta_control.kinematics with its
margins) is a disc whose radius peaks near z = 0.40-0.42 m (0.19 m) and shrinks below it
(0.165 m at 0.46, 0.14 m at 0.50, 0.105 m at 0.54) and, fast, above it (the arms meet their
upper hard stop: 0.095 m at 0.36). A move needs two heights: the grasp (fingertips a few
millimetres above the board) and the travel height, where a carried piece clears the
tallest standing one; with the tallest piece h_max tall the two are
h_max + clearance + tip clearance apart. Travel as high as the disc allows (0.41 m) puts a
board of 28 mm squares at 0.499 m, its grasp height at 0.467 m (disc 0.16 m): the corner
squares' centres (0.139 m from the centre) keep 20 mm from the edge and a ring of
graveyard and reserve slots fits beside the board. A tournament board (50-65 mm squares)
is far out of reach, and a 35 mm board's corner squares need the disc at 0.173 m, which
exists only above z = 0.45 m, where a 64 mm king no longer leaves a travel height inside
the workspace. The pieces are scaled to the square, slimmer than a tournament set's, so
that the fingers fit between any two neighbours (see `_PROPORTIONS` and `finger_room`).
"""

from __future__ import annotations

import dataclasses
import math
import types
from typing import Final, Iterable, Mapping, Sequence

import chess
import numpy as np

from delta_control import kinematics as kin
from delta_control.model import DeltaParams

__all__ = [
    'BoardGeometry', 'GeometryError', 'GraspWindow', 'PieceSpec', 'Slot', 'default_pieces',
    'PIECE_NAMES',
]

PIECE_NAMES: Final[Mapping[int, str]] = types.MappingProxyType({
    chess.PAWN: 'pawn', chess.KNIGHT: 'knight', chess.BISHOP: 'bishop',
    chess.ROOK: 'rook', chess.QUEEN: 'queen', chess.KING: 'king',
})
"""python-chess piece type -> the name used in the world and in messages."""

FINGER_LENGTH: Final = 0.03
"""Fingertips below the gripper centre (m): delta_hw.world.GripperParams.finger_length."""
FINGER_THICKNESS: Final = 0.005
"""Finger thickness along x (m): delta_hw.world.GripperParams.finger_thickness."""
FINGER_HALF_WIDTH: Final = 0.01
"""Half the finger width along y (m): delta_hw.world.GripperParams.finger_width / 2."""
MAX_OPENING: Final = 0.05
"""Largest pad separation (m): delta_hw.world.GripperParams.max_separation."""
GRASP_MARGIN: Final = 0.0005
"""Pads this much beyond a piece's tolerance band when the neighbours leave room (m)."""
MIN_GRASP_CLEARANCE: Final = 0.001
"""Least gap between a pad and a piece standing at its square's centre on the way down (m):
less, and the neighbours leave no room to grasp it."""
RELEASE_MARGIN: Final = 0.0015
"""A release opens the pads this much beyond the piece on each side when there is room (m)."""
MIN_RELEASE_CLEARANCE: Final = 0.0005
"""Least gap a release must open between a pad and the piece (m)."""


class GeometryError(ValueError):
    """A board geometry is invalid or puts a square, slot or home out of reach."""


@dataclasses.dataclass(frozen=True)
class GraspWindow:
    """Where the pads go down around a piece: the gripper's offset along x and the opening."""

    center_dx: float
    """Gripper centre minus the piece's nominal centre, along delta_base x (m)."""
    opening: float
    """Pad separation to open to before going down (m)."""
    clearance: tuple[float, float]
    """Gap between each pad (-x, +x) and the piece standing at its nominal centre (m)."""


@dataclasses.dataclass(frozen=True)
class PieceSpec:
    """One piece type as the robot and the world see it: an upright cylinder."""

    diameter: float
    """Footprint diameter (m): the widest part, its base."""
    height: float
    """Height (m)."""
    mass: float
    """Mass (kg)."""
    grasp_height: float
    """Height of the gripper centre above the board when grasping it (m): the fingertips
    are `FINGER_LENGTH` below it."""

    def __post_init__(self) -> None:
        """Check every field is finite and positive."""
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                raise GeometryError(f'piece {f.name} must be a finite number > 0, got {v!r}')
        if self.grasp_height < FINGER_LENGTH:
            raise GeometryError(f'grasp_height {self.grasp_height} m puts the fingertips '
                                f'into the board (fingers reach {FINGER_LENGTH} m below)')


# Proportions to the square (diameter, height) and masses. A tournament set's king has a
# base of 0.75-0.8 of the square and the pawn's half of it; here the bases are slimmer
# (king 0.60, queen 0.575, minor pieces 0.55-0.56, pawn 0.50) so that the fingers (5 mm
# thick) fit between any two neighbours on a rank with each piece up to offset_tolerance
# (3 mm) off its centre: the half-opening a piece needs (r + 3 mm + 0.5 mm) and the room a
# neighbour leaves (28 mm - its r - 3 mm - the finger) meet when the two bases sum to
# 33 mm; king beside queen sums to 32.9 mm. Heights: king 1.75 squares down to the pawn's
# 0.95 (FIDE's 9.5 : 8.5 : 7 : 6 : 5.5 : 5 of king, queen, bishop, knight, rook, pawn,
# roughly). Masses: weighted boxwood pieces of this size (assumed).
_PROPORTIONS: Final = {
    chess.KING: (0.60, 1.75, 0.014),
    chess.QUEEN: (0.575, 1.55, 0.012),
    chess.BISHOP: (0.55, 1.30, 0.010),
    chess.KNIGHT: (0.56, 1.15, 0.010),
    chess.ROOK: (0.56, 1.05, 0.010),
    chess.PAWN: (0.50, 0.95, 0.007),
}


def default_pieces(square: float, tip_clearance: float = 0.002) -> dict[int, PieceSpec]:
    """Return the piece set scaled to a square of `square` m, grasped tips-down.

    Each piece is grasped with the fingertips `tip_clearance` above the board: the lower
    the grasp, the less a carried piece hangs below the fingertips in travel.
    """
    return {t: PieceSpec(d * square, h * square, m, FINGER_LENGTH + tip_clearance)
            for t, (d, h, m) in _PROPORTIONS.items()}


@dataclasses.dataclass(frozen=True)
class Slot:
    """A place beside the board for one piece: a graveyard or reserve slot."""

    name: str
    """'g0', 'g1', ... for the graveyard, 'rQ', 'rq', 'rN', 'rn' for the reserve."""
    xy: tuple[float, float]
    """Centre in delta_base (m)."""


def _ring_slots(half: float, offset: float, pitch_x_side: float, n_x_side: int,
               pitch_y_side: float, n_y_side: int, outer: float,
               ) -> list[tuple[float, float]]:
    """Return slot centres in the board frame, nearest the middles of the sides first.

    The fingers close along x. On the two x sides (beyond files a and h) the slots run
    along y, so neighbours are beside the fingers' width: `pitch_x_side` need only clear
    the finger's half width and a piece. On the two y sides they run along x, in the
    fingers' way: `pitch_y_side` leaves room for open fingers between neighbours. Beyond
    the middle of each y side, `outer` further out, one more slot (its neighbour is along
    y, clear of the fingers).
    """
    def along(n: int) -> list[int]:
        return [(k + 1) // 2 * (1 if k % 2 else -1) for k in range(n)]

    d = half + offset
    out: list[tuple[float, float]] = []
    for k in along(max(n_x_side, n_y_side)):
        if abs(k) < (n_x_side + 1) // 2 + (1 if n_x_side % 2 == 0 and k > 0 else 0):
            out += [(d, k * pitch_x_side), (-d, k * pitch_x_side)]
        if abs(k) < (n_y_side + 1) // 2 + (1 if n_y_side % 2 == 0 and k > 0 else 0):
            out += [(k * pitch_y_side, d), (k * pitch_y_side, -d)]
    if outer > 0.0:
        out += [(0.0, d + outer), (0.0, -d - outer)]
    return out


@dataclasses.dataclass(frozen=True)
class BoardGeometry:
    """The board's pose, its squares, the pieces, the graveyard, the reserve and home."""

    center: tuple[float, float] = (0.0, 0.0)
    """Centre of the playing area in delta_base (m)."""
    yaw: float = 0.0
    """Rotation of the board frame about the base's z axis (rad)."""
    surface_z: float = 0.499
    """Height of the board's surface in delta_base (m, z down)."""
    square: float = 0.028
    """Side of a square (m)."""
    border: float = 0.012
    """Frame around the playing area (m): the fiducial markers sit in its corners."""
    tip_clearance: float = 0.002
    """Fingertips above the board at a grasp (m)."""
    travel_clearance: float = 0.008
    """A carried piece's bottom above the tallest standing piece in travel (m)."""
    offset_tolerance: float = 0.003
    """How far a piece may stand off its square's centre and still be grasped wherever its
    neighbours stand (m): the room kept clear of each neighbour, and the least a grasp
    opens for."""
    grasp_reach: float = 0.005
    """How far off its centre a piece is still taken where the neighbours leave room (m, at
    least offset_tolerance): the pads open that much wider when they can. A person puts a
    piece down a few millimetres off; closing the extra 4 mm at 50 mm/s costs 0.08 s."""
    slot_offset: float = 0.016
    """Slot centres beyond the playing area's edge (m)."""
    slot_pitch: float = 0.024
    """Slot spacing along the x sides (m): neighbours beside the fingers' width."""
    slots_per_side: int = 7
    """Slots on each x side of the board (beyond files a and h)."""
    slot_pitch_y_side: float = 0.036
    """Slot spacing along the y sides (m): neighbours in the fingers' way, room for them."""
    slots_per_y_side: int = 5
    """Slots on each y side of the board (beyond ranks 1 and 8)."""
    outer_slot: float = 0.024
    """A second row's one slot beyond the middle of each y side, this much further (m);
    0 for none."""
    marker_side: float = 0.024
    """Side of the square fiducial markers at the four corners (m)."""
    home: tuple[float, float, float] = (0.0, 0.19, 0.41)
    """Home between moves, delta_base (m): beside the board's rank-8 side, up at travel
    height, far enough out that the fixed camera (delta_vision.render's default mount, under
    the base 9 cm toward rank 1) sees the playing area, the slots, their pieces and the
    markers past the robot's rods and gripper (at y = 0.15 the rods cover slots and a
    marker in its view)."""
    pieces: Mapping[int, PieceSpec] | None = None
    """Piece specs by python-chess type; None: default_pieces(square, tip_clearance)."""
    reserve: Sequence[str] = ('Q', 'q', 'N', 'n')
    """Promotion pieces standing in the reserve at the start (python-chess symbols)."""

    def __post_init__(self) -> None:
        """Check the numbers, fill in the pieces."""
        for name in ('surface_z', 'square', 'border', 'tip_clearance', 'travel_clearance',
                     'offset_tolerance', 'grasp_reach', 'slot_offset', 'slot_pitch',
                     'slot_pitch_y_side',
                     'outer_slot', 'marker_side', 'yaw'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v)):
                raise GeometryError(f'{name} must be a finite number, got {v!r}')
            if name != 'yaw' and v < 0.0:
                raise GeometryError(f'{name} must be >= 0, got {v!r}')
        if not self.square > 0.0:
            raise GeometryError(f'square must be > 0, got {self.square}')
        if self.grasp_reach < self.offset_tolerance:
            raise GeometryError(f'grasp_reach {self.grasp_reach} m must be at least '
                                f'offset_tolerance {self.offset_tolerance} m')
        for name, size in (('center', 2), ('home', 3)):
            v = getattr(self, name)
            if len(v) != size or not all(math.isfinite(c) for c in v):
                raise GeometryError(f'{name} must be {size} finite numbers, got {v!r}')
            object.__setattr__(self, name, tuple(float(c) for c in v))
        for name in ('slots_per_side', 'slots_per_y_side'):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise GeometryError(f'{name} must be an int >= 0, got {v!r}')
        pieces = (default_pieces(self.square, self.tip_clearance) if self.pieces is None
                  else dict(self.pieces))
        if set(pieces) != set(PIECE_NAMES):
            raise GeometryError('pieces must give a spec for each of the six piece types')
        object.__setattr__(self, 'pieces', types.MappingProxyType(pieces))
        for sym in self.reserve:
            try:
                chess.Piece.from_symbol(sym)
            except ValueError:
                raise GeometryError(f'reserve: {sym!r} is not a piece symbol') from None
        n_slots = len(self._slot_points())
        if len(self.reserve) >= n_slots:
            raise GeometryError(f'reserve of {len(self.reserve)} leaves no graveyard slot of '
                                f'{n_slots}')

    # --- frames -------------------------------------------------------------------------
    def to_base(self, x_b: float, y_b: float) -> tuple[float, float]:
        """Map board-frame (x along files, y along ranks) to delta_base x, y (m).

        The ranks run along -y of delta_base at yaw 0 (the board's normal points up, -z).
        """
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return (self.center[0] + c * x_b + s * y_b, self.center[1] + s * x_b - c * y_b)

    def to_board(self, x: float, y: float) -> tuple[float, float]:
        """Map delta_base x, y to the board frame (m)."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx, dy = x - self.center[0], y - self.center[1]
        return (c * dx + s * dy, s * dx - c * dy)

    @property
    def half(self) -> float:
        """Half the side of the playing area (m)."""
        return 4.0 * self.square

    def square_xy(self, square: int | str) -> tuple[float, float]:
        """Return the centre of a square (python-chess index or 'e4') in delta_base (m)."""
        sq = chess.parse_square(square) if isinstance(square, str) else int(square)
        f, r = chess.square_file(sq), chess.square_rank(sq)
        return self.to_base((f - 3.5) * self.square, (r - 3.5) * self.square)

    def square_at(self, x: float, y: float) -> int | None:
        """Return the square whose area holds delta_base (x, y), None off the playing area."""
        xb, yb = self.to_board(x, y)
        f = math.floor(xb / self.square + 4.0)
        r = math.floor(yb / self.square + 4.0)
        if 0 <= f < 8 and 0 <= r < 8:
            return chess.square(f, r)
        return None

    def corners(self) -> dict[str, tuple[float, float]]:
        """Return the playing area's outer corners beside a1, h1, h8, a8 in delta_base (m)."""
        h = self.half
        return {'a1': self.to_base(-h, -h), 'h1': self.to_base(h, -h),
                'h8': self.to_base(h, h), 'a8': self.to_base(-h, h)}

    def marker_centers(self) -> dict[str, tuple[float, float]]:
        """Return the centres of the four fiducial markers beyond the corners a1, h1, h8, a8 (m).

        Each lies diagonally out from its corner of the playing area, past the border, where
        no square or slot is.
        """
        d = self.half + self.border + 0.5 * self.marker_side
        return {'a1': self.to_base(-d, -d), 'h1': self.to_base(d, -d),
                'h8': self.to_base(d, d), 'a8': self.to_base(-d, d)}

    # --- heights ------------------------------------------------------------------------
    def piece(self, piece_type: int) -> PieceSpec:
        """Return the spec of a python-chess piece type."""
        assert self.pieces is not None
        return self.pieces[piece_type]

    def grasp_z(self, piece_type: int) -> float:
        """Return the gripper-centre z for grasping (and setting down) a piece of that type (m)."""
        return self.surface_z - self.piece(piece_type).grasp_height

    @property
    def travel_z(self) -> float:
        """Gripper-centre z in travel (m): a carried piece clears the tallest standing one."""
        assert self.pieces is not None
        tallest = max(p.height for p in self.pieces.values())
        hang = max(p.grasp_height for p in self.pieces.values())   # p to a carried bottom
        return self.surface_z - tallest - self.travel_clearance - hang

    # --- slots --------------------------------------------------------------------------
    def _slot_points(self) -> list[tuple[float, float]]:
        return _ring_slots(self.half, self.slot_offset, self.slot_pitch, self.slots_per_side,
                           self.slot_pitch_y_side, self.slots_per_y_side, self.outer_slot)

    def slots(self) -> tuple[Slot, ...]:
        """Return every slot: the reserve first (in `reserve` order), then the graveyard."""
        pts = self._slot_points()
        names = [f'r{sym}' for sym in self.reserve]
        names += [f'g{i}' for i in range(len(pts) - len(self.reserve))]
        return tuple(Slot(n, self.to_base(*p)) for n, p in zip(names, pts))

    def graveyard(self) -> tuple[Slot, ...]:
        """Return the graveyard's slots, in the order they are filled."""
        return tuple(s for s in self.slots() if s.name.startswith('g'))

    def reserve_slots(self) -> tuple[Slot, ...]:
        """Return the reserve's slots, one per piece of `reserve`."""
        return tuple(s for s in self.slots() if s.name.startswith('r'))

    # --- fingers ------------------------------------------------------------------------
    def opening_needed(self, piece_type: int) -> float:
        """Return the pad separation that takes the piece anywhere within offset_tolerance (m)."""
        return (self.piece(piece_type).diameter + 2.0 * self.offset_tolerance
                + 2.0 * GRASP_MARGIN)

    def finger_room(self, xy: Sequence[float],
                    neighbours: Iterable[tuple[Sequence[float], int]]) -> float:
        """Return the widest pad separation the neighbours allow at a grasp centred at xy (m).

        The gripper closes along delta_base x; a finger is `FINGER_THICKNESS` thick and
        `2 FINGER_HALF_WIDTH` wide along y. A neighbour (centre, type) that overlaps a
        finger's y band, allowing for `offset_tolerance` on its position, limits how far
        that finger's outer face may go along x (`finger_limits`); the pads open
        symmetrically about xy.
        """
        lo, hi = self.finger_limits(xy, neighbours)
        return max(0.0, min(MAX_OPENING, 2.0 * min(-lo, hi)))

    def finger_limits(self, xy: Sequence[float],
                      neighbours: Iterable[tuple[Sequence[float], int]],
                      own_radius: float | None = None) -> tuple[float, float]:
        """Return how far the pads' inner faces may go along x from xy: (-x side, +x side) (m).

        Same model as `finger_room`: a neighbour (centre, type) whose tolerance band
        (radius plus `offset_tolerance`) overlaps a finger's y band bounds the finger on its
        side, the finger's thickness included. With `own_radius` (the radius of a piece
        standing at xy, to be grasped) a neighbour too close for both tolerances leaves the
        pad in the middle of the gap between the two pieces' nominal surfaces instead:
        the two offsets towards each other then share the gap evenly. Returns (lo, hi)
        with lo < 0 < hi relative to xy, -inf / inf where nothing is in the way. A
        neighbour on the fingers' own line (dx = 0) blocks both: GeometryError.
        """
        lo, hi = -math.inf, math.inf
        for (nx, ny), t in neighbours:
            rn = 0.5 * self.piece(t).diameter
            r = rn + self.offset_tolerance
            dx, dy = nx - xy[0], ny - xy[1]
            if abs(dy) >= FINGER_HALF_WIDTH + r:
                continue
            if abs(dx) < 1e-9:
                raise GeometryError(f'a {PIECE_NAMES[t]} stands {abs(dy) * 1e3:.1f} mm beside the '
                                    f'grasp on the line of the fingers')
            limit = abs(dx) - r - FINGER_THICKNESS
            if own_radius is not None:
                limit = max(limit, 0.5 * (own_radius + abs(dx) - rn - FINGER_THICKNESS))
            if dx > 0.0:
                hi = min(hi, limit)
            else:
                lo = max(lo, -limit)
        return lo, hi

    def grasp_window(self, xy: Sequence[float], piece_type: int,
                     neighbours: Iterable[tuple[Sequence[float], int]]) -> GraspWindow:
        """Return where to open the pads for grasping the piece standing (nominally) at xy.

        Wanted: pads `GRASP_MARGIN` beyond the piece's reach band (its radius plus
        `grasp_reach`) on both sides. A neighbour that leaves less room on one side
        moves that pad in (clear of the neighbour's tolerance band, or half-way across the
        gap when that leaves the piece less: `finger_limits` with its radius), and the
        gripper centre moves away from it (the closing pads and the tactile loop centre
        the piece again). Raises GeometryError when the pads would pass closer than
        `MIN_GRASP_CLEARANCE` to the piece at its nominal centre.
        """
        a = 0.5 * self.piece(piece_type).diameter
        want = a + self.grasp_reach + GRASP_MARGIN
        lo, hi = self.finger_limits(xy, neighbours, a)
        lo, hi = max(lo, -want), min(hi, want)
        if hi - lo > MAX_OPENING:
            c = 0.5 * (lo + hi)
            lo, hi = c - 0.5 * MAX_OPENING, c + 0.5 * MAX_OPENING
        left, right = -a - lo, hi - a
        if min(left, right) < MIN_GRASP_CLEARANCE:
            side = '-x' if left < right else '+x'
            raise GeometryError(
                f'no room for the fingers around the {PIECE_NAMES[piece_type]}: its neighbours '
                f'leave {min(left, right) * 1e3:.2f} mm on the {side} side (at least '
                f'{MIN_GRASP_CLEARANCE * 1e3:.1f} mm needed)')
        return GraspWindow(0.5 * (lo + hi), hi - lo, (left, right))

    def release_opening(self, xy: Sequence[float], piece_type: int,
                        neighbours: Iterable[tuple[Sequence[float], int]]) -> float:
        """Return the pad separation that lets go of the piece set down at xy (m).

        The pads open `RELEASE_MARGIN` beyond the piece on each side, less where a
        neighbour is closer (symmetric: the piece stays where it was put); GeometryError
        when less than `MIN_RELEASE_CLEARANCE` is left.
        """
        a = 0.5 * self.piece(piece_type).diameter
        lo, hi = self.finger_limits(xy, neighbours)
        half = min(a + RELEASE_MARGIN, -lo, hi, 0.5 * MAX_OPENING)
        if half - a < MIN_RELEASE_CLEARANCE:
            raise GeometryError(
                f'no room to release the {PIECE_NAMES[piece_type]}: its neighbours leave '
                f'{(half - a) * 1e3:.2f} mm beside it (at least '
                f'{MIN_RELEASE_CLEARANCE * 1e3:.1f} mm needed)')
        return 2.0 * half

    # --- reach --------------------------------------------------------------------------
    def named_points(self) -> list[tuple[str, tuple[float, float]]]:
        """Return every square and slot with its name, in delta_base (m)."""
        pts: list[tuple[str, tuple[float, float]]] = [
            (chess.square_name(sq), self.square_xy(sq)) for sq in chess.SQUARES]
        pts += [(f'slot {s.name}', s.xy) for s in self.slots()]
        return pts

    def check_reachable(self, params: DeltaParams | None = None,
                        margins: kin.WorkspaceMargins | None = None,
                        grid_step: float = 0.005) -> None:
        """Raise GeometryError naming the first square or slot (or home) out of reach.

        Checked with delta_control's reachability check (its margins): every square and
        slot at every piece's grasp height and at the travel height, the vertical segment
        between them, home and the straight segment from home to each travel point, and
        every point of the travel plane inside the convex hull of the travel points, on a
        `grid_step` grid: any straight travel segment between two of them lies in that
        hull, so this covers every travel segment to the grid's resolution.
        """
        params = DeltaParams() if params is None else params
        margins = kin.WorkspaceMargins() if margins is None else margins
        tz = self.travel_z
        assert self.pieces is not None
        zs = sorted({self.grasp_z(t) for t in self.pieces}, reverse=True)
        if not tz < min(zs):
            raise GeometryError(f'travel height {tz:.4f} m is not above the grasp heights')

        # Every point to check, in the order the first failure is reported, with what it is.
        points: list[tuple[float, float, float]] = [self.home]
        labels: list[str] = ['home']
        named = self.named_points()
        for name, (x, y) in named:
            # the vertical from travel to the lowest grasp, 2 mm apart (both ends included)
            n = max(1, math.ceil((zs[0] - tz) / 0.002))
            for k in range(n + 1):
                points.append((x, y, tz + (zs[0] - tz) * k / n))
                labels.append(f'{name} ({"travel" if k == 0 else "grasp descent"})')
            hx, hy, hz = self.home
            m = max(1, math.ceil(math.dist((hx, hy, hz), (x, y, tz)) / 0.002))
            for k in range(1, m):
                f = k / m
                points.append((hx + f * (x - hx), hy + f * (y - hy), hz + f * (tz - hz)))
                labels.append(f'the way from home to {name}')
        for x, y in _hull_grid(np.array([xy for _, xy in named]), grid_step):
            points.append((x, y, tz))
            labels.append('a travel segment between squares and slots, at the point')
        # One batched check of them all (delta_control's rule, its margins).
        result = kin.reachability(np.array(points), params, margins)
        i = result.first_failure()
        if i is None:
            return
        x, y, z = points[i]
        text = (f'{labels[i]} at ({x:.4f}, {y:.4f}, {z:.4f}) m is out of reach: '
                f'{result.condition(i)}')
        raise GeometryError(text + ('; move home' if i == 0 else ''))

    def validate(self, params: DeltaParams | None = None) -> BoardGeometry:
        """Check the geometry as a whole (reach, slot spacing); return self."""
        assert self.pieces is not None
        widest = max(p.diameter for p in self.pieces.values())
        need = FINGER_HALF_WIDTH + 0.5 * widest + self.offset_tolerance
        if self.slots_per_side > 1 and self.slot_pitch < need:
            raise GeometryError(f'slot_pitch {self.slot_pitch} m: neighbours along y must be '
                                f'{need:.4f} m apart to clear the fingers')
        self.check_reachable(params)
        return self


def _hull_grid(points: np.ndarray, step: float) -> list[tuple[float, float]]:
    """Grid points (step apart) inside the convex hull of points (n, 2), hull vertices too."""
    hull = _convex_hull(points)
    lo, hi = points.min(axis=0), points.max(axis=0)
    xs = np.arange(lo[0], hi[0] + step, step)
    ys = np.arange(lo[1], hi[1] + step, step)
    out = [(float(x), float(y)) for x, y in hull]
    n = len(hull)
    for x in xs:
        for y in ys:
            inside = True
            for i in range(n):
                (x0, y0), (x1, y1) = hull[i], hull[(i + 1) % n]
                if (x1 - x0) * (y - y0) - (y1 - y0) * (x - x0) < -1e-12:
                    inside = False
                    break
            if inside:
                out.append((float(x), float(y)))
    return out


def _convex_hull(points: np.ndarray) -> list[tuple[float, float]]:
    """Counter-clockwise convex hull (monotone chain)."""
    pts = sorted({(float(x), float(y)) for x, y in points})
    if len(pts) < 3:
        return pts

    def cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple[float, float]] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list[tuple[float, float]] = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return lower[:-1] + upper[:-1]
