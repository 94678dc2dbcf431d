"""A chess move as the robot makes it: ordered pick-and-place motions and their waypoints.

`plan_move` turns a python-chess move on a board into the piece motions that make it, in
order: a capture first takes the captured piece to the next free graveyard slot (en
passant: the pawn beside the target square); castling moves the king, then the rook; a
promotion takes the pawn to the graveyard and brings the promoted piece from the reserve
(or, when the reserve has none, a piece of that type and colour from the graveyard). Each
motion picks the piece at its own grasp height with the pads opened as wide as its
tolerance wants and no wider than its neighbours allow (board.grasp_window, the board as
it stands at that moment of the move), and lets go as far as the target's neighbours allow
(board.release_opening). Nothing is planned when any part is impossible: PlanError names
the piece, the square or slot and why, before anything moves.

The `Ledger` is what stands in the graveyard and reserve slots: part of the game state,
advanced by each executed motion, written out as text with the game.

`move_waypoints` gives the path of a plan for execute_path: for each motion, above the
piece at the travel height (the pads open there), down slowly and close until both pads
feel it, up slowly, across fast at the travel height, down slowly, open, up slowly; home
at the end. The heights are the board's (travel_z, grasp_z); the gains come from the
height schedule of the trajectory generator (softer near the board). With blends
(`MotionLimits.blend_radius` > 0) the path does not stop where no gripper action is: the
corners above the pick and the place (lift to travel, travel to descent, retreat to the
next travel) are blended, and the first motion's pads open as it sets out from home
(role 'ready', GRIPPER_OPEN_PASSING: the path does not stop for it, the generator sees it
done before the descent to the grasp) so that it stops neither at home nor above the
piece; a later motion's pads open on the way too, from the corner of the retreat before
it. Each corner's radius is
the largest that keeps the gripper and a carried piece clear of the pieces it can pass
over (`blend_radius_at`); `check_clearance` checks the planned path against them.
`check_reach` checks every waypoint and every straight segment with delta_control's
reachability check (a cache keeps repeated segments cheap); `validate_waypoints` runs the
trajectory generator's own goal validation (reach, limits, ruckig, the plan's check at the
loop period) on the whole path before it is sent.

One module though over 800 lines: the plan of a move, its waypoints and their checks are
one pipeline over the same types (plan_move, then move_waypoints, then validate_waypoints
and check_clearance), each step feeding the next.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Iterator, Mapping, Optional, Sequence

import chess
import numpy as np

from delta_chess.board import (
    BoardGeometry,
    FINGER_HALF_WIDTH,
    FINGER_LENGTH,
    FINGER_THICKNESS,
    GeometryError,
    MAX_OPENING,
    PIECE_NAMES,
)
from delta_control import kinematics as kin
from delta_control.errors import UnreachableError
from delta_control.generator_core import (
    GoalLimits,
    GoalRejectedError,
    GRIPPER_CLOSE_UNTIL_CONTACT,
    GRIPPER_NONE,
    GRIPPER_OPEN,
    GRIPPER_OPEN_PASSING,
    validate_goal,
    ValidatedGoal,
    WaypointRequest,
)
from delta_control.model import DeltaParams
from delta_control.speed_limit import (
    CHILD_CLAMPED_FORCE_N,
    CHILD_TRANSIENT_FORCE_N,
    human_present_speeds,
    HumanPresentSpeeds,
)
from delta_control.trajectory import CHECK_PERIOD_S, PlannedPath, SegmentLimits, TRAVEL_LIMITS

__all__ = [
    'blend_radius_at', 'check_clearance', 'check_reach', 'CHESS_APPROACH_LIMITS',
    'CHESS_BLEND_RADIUS', 'CHESS_TRAVEL_LIMITS', 'home_waypoint', 'human_present_caps',
    'human_present_limits', 'Ledger',
    'motion_waypoints', 'MotionLimits', 'move_kind', 'MOVE_KINDS', 'move_waypoints',
    'MovePlan', 'piece_words', 'PieceMotion', 'plan_move', 'PlanError', 'PlannedWaypoint',
    'ReachCache', 'recovery_waypoints', 'retry_waypoints', 'validate_waypoints',
]

MOVE_KINDS = ('quiet', 'capture', 'castling', 'en_passant', 'promotion')
"""What a move is, for timing it: a promotion that captures counts as a promotion."""


class PlanError(ValueError):
    """The robot cannot make a move (or a path is out of reach); the message says why."""

    def __init__(self, message: str, index: Optional[int] = None) -> None:
        """Keep the message and, for a path, the index of the offending waypoint."""
        super().__init__(message)
        self.index = index
        """Index of the first bad waypoint, or None."""


def piece_words(piece: chess.Piece) -> str:
    """Return 'white knight' for a piece."""
    return f'{"white" if piece.color else "black"} {PIECE_NAMES[piece.piece_type]}'


def move_kind(board: chess.Board, move: chess.Move) -> str:
    """Return the kind of a legal move (MOVE_KINDS)."""
    if move.promotion:
        return 'promotion'
    if board.is_castling(move):
        return 'castling'
    if board.is_en_passant(move):
        return 'en_passant'
    if board.is_capture(move):
        return 'capture'
    return 'quiet'


# --- the slots ------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Ledger:
    """What stands in each graveyard and reserve slot (python-chess symbols, None: empty)."""

    slots: Mapping[str, Optional[str]]
    """Slot name -> piece symbol ('Q', 'p', ...) or None, for every slot of the geometry."""

    @classmethod
    def initial(cls, geometry: BoardGeometry) -> Ledger:
        """Return the start of a game: the reserve full, the graveyard empty."""
        slots: dict[str, Optional[str]] = {s.name: None for s in geometry.slots()}
        for sym in geometry.reserve:
            slots[f'r{sym}'] = sym
        return cls(slots)

    @classmethod
    def from_text(cls, text: str, geometry: BoardGeometry) -> Ledger:
        """Parse `to_text` ('rQ:Q rn:n g0:p', occupied slots only); ValueError naming a bad one."""
        slots: dict[str, Optional[str]] = {s.name: None for s in geometry.slots()}
        for item in text.split():
            name, _, sym = item.partition(':')
            if name not in slots:
                raise ValueError(f'ledger: unknown slot {name!r} (slots: {", ".join(slots)})')
            try:
                chess.Piece.from_symbol(sym)
            except ValueError:
                raise ValueError(f'ledger: {sym!r} in slot {name} is not a piece symbol') \
                    from None
            slots[name] = sym
        return cls(slots)

    def to_text(self) -> str:
        """Return the occupied slots as 'name:symbol' words, in the geometry's slot order."""
        return ' '.join(f'{n}:{s}' for n, s in self.slots.items() if s is not None)

    def occupied(self) -> Iterator[tuple[str, str]]:
        """Yield (slot name, symbol) of every occupied slot."""
        for name, sym in self.slots.items():
            if sym is not None:
                yield name, sym

    def graveyard_pieces(self) -> list[str]:
        """Return the symbols standing in graveyard slots, in slot order."""
        return [s for n, s in self.occupied() if n.startswith('g')]

    def next_free(self) -> Optional[str]:
        """Return the slot a captured piece goes to: the first free graveyard slot in order.

        When the graveyard is full, an emptied reserve slot takes it; None when every slot
        holds a piece.
        """
        free = [n for n, s in self.slots.items() if s is None]
        grave = [n for n in free if n.startswith('g')]
        if grave:
            return grave[0]
        return free[0] if free else None

    def source_for(self, piece: chess.Piece) -> Optional[str]:
        """Return the slot to take a promoted piece from: the reserve first, then the graveyard."""
        sym = piece.symbol()
        holding = [n for n, s in self.slots.items() if s == sym]
        reserve = [n for n in holding if n.startswith('r')]
        return (reserve or holding)[0] if holding else None

    def placed(self, name: str, symbol: str) -> Ledger:
        """Return the ledger with `symbol` put into the empty slot `name`."""
        if self.slots.get(name, 'missing') is not None:
            raise ValueError(f'ledger: slot {name} is not an empty slot')
        return Ledger({**self.slots, name: symbol})

    def taken(self, name: str) -> Ledger:
        """Return the ledger with the piece of slot `name` taken out."""
        if self.slots.get(name) is None:
            raise ValueError(f'ledger: slot {name} holds no piece')
        return Ledger({**self.slots, name: None})


# --- the motions of a move --------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class PieceMotion:
    """One piece carried from one place (square or slot) to another."""

    piece: chess.Piece
    """The piece carried."""
    role: str
    """'move' (the moving piece), 'capture' (a captured piece to the graveyard),
    'en_passant' (the pawn taken en passant), 'rook' (castling's rook), 'pawn_out' (a
    promoting pawn to the graveyard), 'promoted_in' (the promoted piece to its square)."""
    source: str
    """Where it stands: a square name ('e2') or 'slot <name>'."""
    target: str
    """Where it goes."""
    pick: tuple[float, float, float]
    """Gripper centre at the grasp, delta_base (m): the pads' window offset included."""
    place: tuple[float, float, float]
    """Gripper centre where it is set down (m)."""
    opening: float
    """Pad separation the gripper opens to above the piece (m)."""
    release: float
    """Pad separation that lets go of it at the target (m)."""
    ledger_after: Ledger
    """The slots once this motion is done."""
    standing: tuple[tuple[str, float, float, int], ...] = ()
    """The other pieces standing while it is carried: (square or slot, x, y, python-chess
    type), centres in delta_base (m); its own target is empty."""
    source_xy: Optional[tuple[float, float]] = None
    """Centre of its square or slot (m); None: the pick's x, y."""

    def describe(self) -> str:
        """Return 'the white knight from g1 to f3'."""
        return f'the {piece_words(self.piece)} from {self.source} to {self.target}'


@dataclasses.dataclass(frozen=True)
class MovePlan:
    """The motions that make one move, in order, and the slots before and after."""

    uci: str
    """The move (UCI)."""
    san: str
    """The move (SAN, on the board before it)."""
    kind: str
    """MOVE_KINDS."""
    motions: tuple[PieceMotion, ...]
    """In execution order."""
    ledger_before: Ledger
    """The slots before the move."""

    @property
    def ledger_after(self) -> Ledger:
        """The slots once every motion is done."""
        return self.motions[-1].ledger_after if self.motions else self.ledger_before


def _slot_place(name: str) -> str:
    return f'slot {name}'


class _Table:
    """What stands where while a move is made: squares and slots, each with its piece."""

    def __init__(self, board: chess.Board, ledger: Ledger, geometry: BoardGeometry) -> None:
        self.g = geometry
        self.where: dict[str, tuple[tuple[float, float], chess.Piece]] = {}
        for sq, piece in board.piece_map().items():
            self.where[chess.square_name(sq)] = (geometry.square_xy(sq), piece)
        xy = {s.name: s.xy for s in geometry.slots()}
        for name, sym in ledger.occupied():
            self.where[_slot_place(name)] = (xy[name], chess.Piece.from_symbol(sym))
        self.slot_xy = xy
        self.ledger = ledger
        self.motions: list[PieceMotion] = []

    def xy_of(self, place: str) -> tuple[float, float]:
        if place.startswith('slot '):
            return self.slot_xy[place[5:]]
        return self.g.square_xy(place)

    def neighbours(self, exclude: str) -> list[tuple[tuple[float, float], int]]:
        return [(xy, p.piece_type) for name, (xy, p) in self.where.items() if name != exclude]

    def carry(self, source: str, target: str, role: str) -> None:
        """Plan one motion from the table as it stands; update the table."""
        xy, piece = self.where[source]
        what = f'{piece_words(piece)} on {source}'
        if target in self.where:
            raise PlanError(f'cannot put the {piece_words(piece)} on {target}: the '
                            f'{piece_words(self.where[target][1])} stands there')
        try:
            window = self.g.grasp_window(xy, piece.piece_type, self.neighbours(source))
        except GeometryError as exc:
            raise PlanError(f'cannot grasp the {what}: {exc}') from None
        del self.where[source]
        txy = self.xy_of(target)
        try:
            release = self.g.release_opening(txy, piece.piece_type, self.neighbours(target))
        except GeometryError as exc:
            raise PlanError(f'cannot set the {piece_words(piece)} down on {target}: {exc}') \
                from None
        self.where[target] = (txy, piece)
        if source.startswith('slot '):
            self.ledger = self.ledger.taken(source[5:])
        if target.startswith('slot '):
            self.ledger = self.ledger.placed(target[5:], piece.symbol())
        z = self.g.grasp_z(piece.piece_type)
        standing = tuple((name, float(pxy[0]), float(pxy[1]), p.piece_type)
                         for name, (pxy, p) in self.where.items() if name != target)
        self.motions.append(PieceMotion(
            piece, role, source, target, (xy[0] + window.center_dx, xy[1], z),
            (txy[0], txy[1], z), window.opening, release, self.ledger, standing,
            (float(xy[0]), float(xy[1]))))

    def to_graveyard(self, source: str, role: str) -> None:
        slot = self.ledger.next_free()
        if slot is None:
            piece = self.where[source][1]
            raise PlanError(f'no free slot for the {piece_words(piece)} from {source}: every '
                            f'graveyard and reserve slot holds a piece')
        self.carry(source, _slot_place(slot), role)


def plan_move(board: chess.Board, move: chess.Move, geometry: BoardGeometry,
              ledger: Ledger) -> MovePlan:
    """Return the motions that make a legal move on the board as it stands.

    Raises PlanError (naming the piece, square or slot) for an illegal move, a Chess960
    board, a promotion with no piece of that type and colour in the reserve or graveyard,
    a full graveyard, or fingers with no room at a grasp or release.
    """
    if board.chess960:
        raise PlanError('Chess960 castling is not supported')
    if not board.is_legal(move):
        raise PlanError(f'{move.uci()} is not a legal move in {board.fen()}')
    mover = board.piece_at(move.from_square)
    assert mover is not None
    table = _Table(board, ledger, geometry)
    frm, to = chess.square_name(move.from_square), chess.square_name(move.to_square)
    kind = move_kind(board, move)
    if kind == 'castling':
        rank = chess.square_rank(move.from_square)
        kingside = board.is_kingside_castling(move)
        rook_from = chess.square(7 if kingside else 0, rank)
        rook_to = chess.square(5 if kingside else 3, rank)
        table.carry(frm, to, 'move')
        table.carry(chess.square_name(rook_from), chess.square_name(rook_to), 'rook')
    elif kind == 'en_passant':
        taken = chess.square(chess.square_file(move.to_square),
                             chess.square_rank(move.from_square))
        table.to_graveyard(chess.square_name(taken), 'en_passant')
        table.carry(frm, to, 'move')
    else:
        if board.is_capture(move):
            table.to_graveyard(to, 'capture')
        if move.promotion:
            promoted = chess.Piece(move.promotion, mover.color)
            # The promoted piece's slot, chosen on the slots before the pawn goes out (the
            # pawn cannot be it, and a promotion never takes the slot it frees).
            source = table.ledger.source_for(promoted)
            if source is None:
                raise PlanError(f'promotion to a {PIECE_NAMES[move.promotion]} on {to}: no '
                                f'{piece_words(promoted)} in the reserve or the graveyard')
            table.to_graveyard(frm, 'pawn_out')
            table.carry(_slot_place(source), to, 'promoted_in')
        else:
            table.carry(frm, to, 'move')
    return MovePlan(move.uci(), board.san(move), kind, tuple(table.motions), ledger)


# --- waypoints ----------------------------------------------------------------------------------

CHESS_TRAVEL_LIMITS = TRAVEL_LIMITS
"""Across the board at the travel height: delta_control's travel limits (1 m/s, 10 m/s^2,
200 m/s^3; the acceleration ramps over 50 ms, little content above 10 Hz for the arms)."""

CHESS_APPROACH_LIMITS = SegmentLimits(v_max=0.5, a_max=10.0, j_max=300.0)
"""Down to a piece and up again (57 mm at the default board): twice delta_control's
approach speed (0.25 m/s) with its travel acceleration. Each move is rest-to-rest and ends
at rest where the piece meets the board, under the soft near-board gains; measured in the
chess graph: every piece placed within the 3 mm it stood off (`delta bench --only chess`,
README). 0.25 m/s made a quiet move 0.4 s slower."""

CHESS_BLEND_RADIUS = 0.03
"""Largest blend radius of a move's corners (m): about half the 57 mm lift, so a corner may
take up to half of it; each corner gets less where the pieces it can pass over need it
(`blend_radius_at`)."""

MIN_BLEND_RADIUS = 0.001
"""A corner whose pieces leave less room than this (m) stops instead."""

BLEND_MARGIN = 0.001
"""Clearance (m) a blend keeps above the pieces it may pass over, beyond the disc model's."""


@dataclasses.dataclass(frozen=True)
class MotionLimits:
    """Segment limits, blend radius and gripper time-outs of a move's path."""

    travel: SegmentLimits = CHESS_TRAVEL_LIMITS
    """Across the board at the travel height (and home)."""
    approach: SegmentLimits = CHESS_APPROACH_LIMITS
    """Down to a grasp or set-down and up again (near the board: slower)."""
    close_timeout: float = 1.0
    """A close until contact not felt within this (s of hardware time) fails the grasp."""
    open_timeout: float = 1.0
    """An open not done within this fails the move (s)."""
    blend_radius: float = CHESS_BLEND_RADIUS
    """Largest blend radius at a corner with no gripper action (m); 0: stop at every
    waypoint, the pads opening above the piece (rest to rest)."""
    open_on_the_way: bool = True
    """With blends: the first motion's pads open as the robot leaves home
    (GRIPPER_OPEN_PASSING, done before the descent), not at home at rest first."""

    def __post_init__(self) -> None:
        """Check the time-outs, the radius, and that the limits are scalars (one bound)."""
        for name in ('travel', 'approach'):
            lim = getattr(self, name)
            if not all(isinstance(x, (int, float)) for x in (lim.v_max, lim.a_max, lim.j_max)):
                raise ValueError(f'MotionLimits.{name} must bound every axis alike (scalars)')
        for name in ('close_timeout', 'open_timeout'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 < v < 600.0):
                raise ValueError(f'MotionLimits.{name} must be in (0, 600) s, got {v!r}')
        r = self.blend_radius
        if not (isinstance(r, (int, float)) and math.isfinite(r) and 0.0 <= r <= 0.1):
            raise ValueError(f'MotionLimits.blend_radius must be in [0, 0.1] m, got {r!r}')


def human_present_caps(geometry: BoardGeometry,
                       params: DeltaParams | None = None) -> HumanPresentSpeeds:
    """Return the ISO/TS 15066 speed caps over this board (docs/finger_safety.md).

    Travel: the transient limit (CHILD_TRANSIENT_FORCE_N on the standard's hand: 0.6 kg,
    75 N/mm) along x and y at every square at the travel height; approach: the clamped
    limit (CHILD_CLAMPED_FORCE_N, the finger cannot recoil) down at every square at each
    piece type's grasp height; the robot's effective mass from the model's task-space
    inertia with the heaviest piece as payload; the smallest of each.
    """
    assert geometry.pieces is not None
    squares = [geometry.square_xy(sq) for sq in chess.SQUARES]
    heights = sorted({geometry.grasp_z(t) for t in geometry.pieces})
    payload = max(p.mass for p in geometry.pieces.values())
    return human_present_speeds([(x, y, geometry.travel_z) for x, y in squares],
                                [(x, y, z) for x, y in squares for z in heights],
                                CHILD_TRANSIENT_FORCE_N, CHILD_CLAMPED_FORCE_N,
                                params=params, payload=payload)


def human_present_limits(limits: MotionLimits, geometry: BoardGeometry,
                         params: DeltaParams | None = None) -> MotionLimits:
    """Return limits with travel and approach speeds capped by human_present_caps."""
    caps = human_present_caps(geometry, params)

    def cap(lim: SegmentLimits, v: float) -> SegmentLimits:
        return SegmentLimits(min(float(lim.v_max), v), lim.a_max, lim.j_max)  # type: ignore

    return dataclasses.replace(limits, travel=cap(limits.travel, caps.travel),
                               approach=cap(limits.approach, caps.approach))


@dataclasses.dataclass(frozen=True)
class PlannedWaypoint:
    """One waypoint of a move's path, with what it is for."""

    request: WaypointRequest
    """The waypoint as execute_path takes it (plain values)."""
    motion: int
    """Index of its PieceMotion in the plan; -1 for home."""
    role: str
    """'ready' (at home, the pads open for the first motion, on the way unless
    MotionLimits.open_on_the_way is off: with blends), 'above_pick' (open there, unless
    'ready' did), 'grasp' (down, close), 'lift', 'carry', 'release'
    (down, open), 'retreat', 'home'."""
    what: str
    """In words, for messages: 'down to g1 and grasp the white knight'."""


def _limits(lim: SegmentLimits) -> tuple[float, float, float]:
    """Return a scalar SegmentLimits' (v, a, j): execute_path takes one bound per axis."""
    return float(lim.v_max), float(lim.a_max), float(lim.j_max)  # type: ignore[arg-type]


def _request(p: Sequence[float], lim: SegmentLimits, action: int = GRIPPER_NONE,
             target: float = 0.0, duration: float = 0.0,
             blend: float = 0.0) -> WaypointRequest:
    v, a, j = _limits(lim)
    return WaypointRequest((float(p[0]), float(p[1]), float(p[2])), v, a, j, action,
                           float(target), float(duration), None, float(blend))


def _footprint(opening: Optional[float], carried: Optional[int],
               geometry: BoardGeometry) -> tuple[float, float]:
    """Return (radius of a disc around the fingers, depth of the lowest point below the centre).

    Open to ``opening`` (m) and empty: the fingers' outer faces at opening/2 + their
    thickness, their tips FINGER_LENGTH down. Carrying a piece of type ``carried``: the
    pads on its sides, its bottom at its grasp height below the centre.
    """
    if carried is not None:
        spec = geometry.piece(carried)
        return (math.hypot(0.5 * spec.diameter + FINGER_THICKNESS, FINGER_HALF_WIDTH),
                spec.grasp_height)
    assert opening is not None
    return math.hypot(0.5 * opening + FINGER_THICKNESS, FINGER_HALF_WIDTH), FINGER_LENGTH


def blend_radius_at(column: Sequence[float], away: Optional[Sequence[float]],
                    standing: Sequence[tuple[str, float, float, int]],
                    footprint: tuple[float, float], geometry: BoardGeometry,
                    cap: float) -> float:
    """Return the largest blend radius (<= cap, m) of a corner above ``column`` (x, y).

    The corner joins the vertical above ``column`` and the travel height; in the blend the
    gripper is off the column by b <= r along ``away`` (a horizontal unit vector toward
    where it comes from or goes to; None: any way) and at most r - b below the travel
    height (the blend lies in the triangle of the corner and the two points where it
    leaves the lines). At the travel height the lowest point (fingertips, or a carried
    piece's bottom: ``footprint``) clears the tallest piece; a standing piece n (tolerance
    disc: its radius plus offset_tolerance) that the footprint's disc meets once off the
    column by b_n lets it sink by its clearance there less BLEND_MARGIN, so
    r <= b_n + clearance_n - BLEND_MARGIN. Below MIN_BLEND_RADIUS: 0 (stop).
    """
    radius, depth = footprint
    tallest = max(p.height for p in geometry.pieces.values())  # type: ignore[union-attr]
    low_at_travel = geometry.travel_z + depth          # z of the lowest point in travel
    top_tallest = geometry.surface_z - tallest
    best = cap
    cx, cy = float(column[0]), float(column[1])
    base = (top_tallest - low_at_travel) - BLEND_MARGIN
    for _, x, y, kind in standing:
        spec = geometry.piece(kind)
        clearance = base + (tallest - spec.height)
        if clearance >= best:
            continue                                  # cannot lower it
        reach = radius + 0.5 * spec.diameter + geometry.offset_tolerance
        wx, wy = cx - x, cy - y
        excess = wx * wx + wy * wy - reach * reach
        if excess < 0.0 or away is None:
            b = 0.0
        else:
            we = wx * away[0] + wy * away[1]
            disc = we * we - excess
            if disc < 0.0 or -we - math.sqrt(disc) < 0.0:
                continue                              # never reached on the way out
            b = -we - math.sqrt(disc)
        best = min(best, b + clearance)
    return best if best >= MIN_BLEND_RADIUS else 0.0


def _unit_xy(a: Sequence[float], b: Sequence[float]) -> Optional[tuple[float, float]]:
    """Return the horizontal unit vector from a to b, None when they are one above the other."""
    dx, dy = float(b[0]) - float(a[0]), float(b[1]) - float(a[1])
    n = math.hypot(dx, dy)
    return None if n < 1e-12 else (dx / n, dy / n)


def _with_placed(m: PieceMotion) -> tuple[tuple[str, float, float, int], ...]:
    """Return the pieces standing once motion m has set its piece down."""
    return (*m.standing, (m.target, float(m.place[0]), float(m.place[1]),
                          m.piece.piece_type))


def _with_source(m: PieceMotion) -> tuple[tuple[str, float, float, int], ...]:
    """Return the pieces standing before motion m takes its piece (at the square's centre)."""
    x, y = m.source_xy if m.source_xy is not None else (m.pick[0], m.pick[1])
    return (*m.standing, (m.source, float(x), float(y), m.piece.piece_type))


def motion_waypoints(m: PieceMotion, index: int, geometry: BoardGeometry,
                     limits: MotionLimits, came_from: Optional[Sequence[float]] = None,
                     goes_to: Optional[Sequence[float]] = None,
                     opened: bool = False,
                     next_opening: Optional[float] = None) -> list[PlannedWaypoint]:
    """Return the six waypoints of one motion (above, grasp, lift, carry, release, retreat).

    With blends (limits.blend_radius > 0), the corners get `blend_radius_at`'s radii:
    above the pick when ``opened`` (the pads opened before: at 'ready', or on the way
    from the motion before; coming from ``came_from``), the lift and the carry, and the
    retreat (going to ``goes_to``). ``next_opening`` (m): the pads open to it for the
    next motion as the retreat's corner is passed (GRIPPER_OPEN_PASSING); that corner's
    radius then keeps the wider of the release and that opening clear of the pieces.
    """
    tz = geometry.travel_z
    name = piece_words(m.piece)
    above_pick = (m.pick[0], m.pick[1], tz)
    above_place = (m.place[0], m.place[1], tz)
    cap = limits.blend_radius
    r_above = r_lift = r_carry = r_retreat = 0.0
    if cap > 0.0:
        carried = _footprint(None, m.piece.piece_type, geometry)
        across = _unit_xy(m.pick, m.place)
        back = None if across is None else (-across[0], -across[1])
        r_lift = blend_radius_at(m.pick, across, m.standing, carried, geometry, cap)
        r_carry = blend_radius_at(m.place, back, m.standing, carried, geometry, cap)
        r_retreat = blend_radius_at(
            m.place, None if goes_to is None else _unit_xy(m.place, goes_to),
            _with_placed(m), _footprint(max(m.release, next_opening or 0.0), None, geometry),
            geometry, cap)
        if opened:
            r_above = blend_radius_at(
                m.pick, None if came_from is None else _unit_xy(m.pick, came_from),
                _with_source(m), _footprint(m.opening, None, geometry), geometry, cap)
    above = (_request(above_pick, limits.travel, blend=r_above) if opened else
             _request(above_pick, limits.travel, GRIPPER_OPEN, m.opening, limits.open_timeout))
    return [
        PlannedWaypoint(above, index, 'above_pick',
                        f'above {m.source}' + ('' if opened else
                                               f', opening to {m.opening * 1e3:.1f} mm for '
                                               f'the {name}')),
        PlannedWaypoint(_request(m.pick, limits.approach, GRIPPER_CLOSE_UNTIL_CONTACT, 0.0,
                                 limits.close_timeout), index, 'grasp',
                        f'down to {m.source} and grasp the {name}'),
        PlannedWaypoint(_request(above_pick, limits.approach, blend=r_lift), index, 'lift',
                        f'lift the {name} from {m.source}'),
        PlannedWaypoint(_request(above_place, limits.travel, blend=r_carry), index, 'carry',
                        f'carry the {name} above {m.target}'),
        PlannedWaypoint(_request(m.place, limits.approach, GRIPPER_OPEN, m.release,
                                 limits.open_timeout), index, 'release',
                        f'set the {name} down on {m.target} and let go'),
        PlannedWaypoint(
            _request(above_place, limits.approach, blend=r_retreat) if next_opening is None
            else _request(above_place, limits.approach, GRIPPER_OPEN_PASSING, next_opening,
                          limits.open_timeout, blend=r_retreat), index, 'retreat',
            f'up from {m.target}' + ('' if next_opening is None else
                                     f', opening to {next_opening * 1e3:.1f} mm on the way')),
    ]


def home_waypoint(geometry: BoardGeometry, limits: MotionLimits) -> PlannedWaypoint:
    """Return the way home (travel limits)."""
    return PlannedWaypoint(_request(geometry.home, limits.travel), -1, 'home', 'home')


def move_waypoints(plan: MovePlan | Sequence[PieceMotion], geometry: BoardGeometry,
                   limits: MotionLimits = MotionLimits(), first: int = 0) -> list[PlannedWaypoint]:
    """Return the path of a plan's motions from index `first` on, then home.

    The path starts at home (where every move starts). With blends the first motion's
    pads open there ('ready': as the robot leaves, without stopping it, when
    limits.open_on_the_way) and its corner above the piece is blended; later motions
    open as the retreat of the one before passes its corner (limits.open_on_the_way;
    otherwise above their piece, at rest).
    """
    motions = plan.motions if isinstance(plan, MovePlan) else tuple(plan)
    out: list[PlannedWaypoint] = []
    blends = limits.blend_radius > 0.0
    if blends and first < len(motions):
        m = motions[first]
        out.append(PlannedWaypoint(
            _request(geometry.home, limits.travel,
                     GRIPPER_OPEN_PASSING if limits.open_on_the_way else GRIPPER_OPEN,
                     m.opening, limits.open_timeout), first, 'ready',
            f'home, opening to {m.opening * 1e3:.1f} mm for the {piece_words(m.piece)}' +
            (' on the way' if limits.open_on_the_way else '')))
    on_the_way = blends and limits.open_on_the_way
    for i in range(first, len(motions)):
        more = i + 1 < len(motions)
        goes_to = motions[i + 1].pick if more else geometry.home
        came_from = geometry.home if i == first else motions[i - 1].place
        out += motion_waypoints(motions[i], i, geometry, limits, came_from, goes_to,
                                opened=blends and (i == first or on_the_way),
                                next_opening=motions[i + 1].opening if on_the_way and more
                                else None)
    out.append(home_waypoint(geometry, limits))
    return out


def _opening_for(path: Sequence[PlannedWaypoint], motion: int) -> tuple[float, float]:
    """Return (opening, time-out) of the open that prepares a motion's grasp."""
    for wp in path:
        ours = (wp.motion == motion and wp.role in ('ready', 'above_pick')) or (
            wp.motion == motion - 1 and wp.role == 'retreat')
        if ours and wp.request.gripper_action in (GRIPPER_OPEN, GRIPPER_OPEN_PASSING):
            return wp.request.gripper_target, wp.request.gripper_duration
    raise ValueError(f'the path has no open before the grasp of motion {motion}')


def retry_waypoints(path: Sequence[PlannedWaypoint], failed: int, geometry: BoardGeometry,
                    limits: MotionLimits) -> list[PlannedWaypoint]:
    """Return the path that tries a failed grasp once more from above, then goes on.

    `failed` is the index in `path` of the grasp waypoint whose close felt nothing: the
    gripper stands there with the pads (partly) closed. Up slowly to the travel height,
    open there again (as wide as before the grasp), and the rest of the path from that
    grasp on.
    """
    wp = path[failed]
    if wp.role != 'grasp':
        raise ValueError(f'waypoint {failed} is a {wp.role}, not a grasp')
    above = path[failed - 1]
    opening, timeout = _opening_for(path, wp.motion)
    approach = _limits(limits.approach)
    again = PlannedWaypoint(dataclasses.replace(
        above.request, max_velocity=approach[0], max_acceleration=approach[1],
        max_jerk=approach[2], gripper_action=GRIPPER_OPEN, gripper_target=opening,
        gripper_duration=timeout, blend_radius=0.0), above.motion, 'above_pick',
        above.what.replace('above', 'up again above', 1) +
        ('' if 'opening' in above.what else f', opening to {opening * 1e3:.1f} mm'))
    return [again, *path[failed:]]


def recovery_waypoints(position: Sequence[float], geometry: BoardGeometry,
                       limits: MotionLimits, opening: float) -> list[PlannedWaypoint]:
    """Return the way out after a failed motion: straight up (opening the pads), then home."""
    up = (float(position[0]), float(position[1]), geometry.travel_z)
    return [PlannedWaypoint(_request(up, limits.approach, GRIPPER_OPEN, opening,
                                     limits.open_timeout), -1, 'lift', 'up, the pads open'),
            home_waypoint(geometry, limits)]


# --- checks -------------------------------------------------------------------------------------

class ReachCache:
    """Points and straight segments already found reachable (exact coordinates)."""

    def __init__(self, params: Optional[DeltaParams] = None,
                 margins: Optional[kin.WorkspaceMargins] = None) -> None:
        self.params = DeltaParams() if params is None else params
        self.margins = kin.WorkspaceMargins() if margins is None else margins
        self._points: set[tuple[float, ...]] = set()
        self._segments: set[tuple[tuple[float, ...], tuple[float, ...]]] = set()
        self.checked_segments = 0
        """Segments checked by delta_control (cache misses), for the curious."""

    def point(self, p: tuple[float, ...]) -> None:
        """Raise UnreachableError unless p is reachable with the margins."""
        if p not in self._points:
            kin.check_reachable(p, self.params, self.margins)
            self._points.add(p)

    def segment(self, a: tuple[float, ...], b: tuple[float, ...]) -> None:
        """Raise UnreachableError unless every sample of the segment a-b is reachable."""
        key = (a, b) if a <= b else (b, a)
        if key not in self._segments:
            self.checked_segments += 1
            kin.check_segment_reachable(key[0], key[1], self.params, self.margins)
            self._segments.add(key)


def check_reach(start: Sequence[float], path: Sequence[PlannedWaypoint],
                cache: ReachCache, goal_limits: Optional[GoalLimits] = None) -> None:
    """Check every waypoint and segment of a path from `start` (delta_control's checks).

    The same checks as the trajectory generator's goal validation without its ruckig
    plan: each waypoint reachable with the margins, each straight segment too (sampled 2
    mm apart), the limits within `goal_limits` when given. Raises PlanError naming the
    waypoint and what it is for.
    """
    prev = tuple(float(x) for x in start)
    try:
        cache.point(prev)
    except UnreachableError as exc:
        raise PlanError(f'the start {list(prev)} is out of reach: {exc.condition}') from None
    for i, wp in enumerate(path):
        p = wp.request.position
        label = f'waypoint {i} ({wp.what}) at ({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) m'
        if goal_limits is not None:
            for name, value, high in (
                    ('max_velocity', wp.request.max_velocity, goal_limits.max_velocity),
                    ('max_acceleration', wp.request.max_acceleration,
                     goal_limits.max_acceleration),
                    ('max_jerk', wp.request.max_jerk, goal_limits.max_jerk)):
                if not 0.0 <= value <= high:
                    raise PlanError(f'{label}: {name} {value} outside [0, {high}]', i)
            if wp.request.gripper_action in (GRIPPER_OPEN, GRIPPER_OPEN_PASSING) and not (
                    0.0 < wp.request.gripper_target <= goal_limits.max_finger_opening):
                raise PlanError(f'{label}: opening {wp.request.gripper_target} m outside (0, '
                                f'{goal_limits.max_finger_opening}]', i)
        try:
            cache.point(p)
        except UnreachableError as exc:
            raise PlanError(f'{label} is out of reach: {exc.condition}', i) from None
        try:
            cache.segment(prev, p)
        except UnreachableError as exc:
            raise PlanError(f'the way to {label} leaves the workspace: {exc.condition}', i) \
                from None
        prev = p


def validate_waypoints(start: Sequence[float], path: Sequence[PlannedWaypoint],
                       goal_limits: GoalLimits, params: Optional[DeltaParams] = None
                       ) -> ValidatedGoal:
    """Validate a whole path as the trajectory generator will (generator_core.validate_goal).

    Raises PlanError naming the first bad waypoint and what it is for.
    """
    params = DeltaParams() if params is None else params
    try:
        return validate_goal(start, [wp.request for wp in path], goal_limits, params)
    except GoalRejectedError as exc:
        what = f' ({path[exc.index].what})' if exc.index is not None else ''
        raise PlanError(f'{exc}{what}', exc.index) from None


def _carried_state(path: Sequence[PlannedWaypoint], i: int, motions: Sequence[PieceMotion],
                   geometry: BoardGeometry
                   ) -> Optional[tuple[PieceMotion, tuple[float, float], tuple, bool]]:
    """Return what moves on the segment to path[i]: its motion, footprint, pieces, carrying.

    The pads are as the last open left them: the grasp's opening after 'ready' or above
    the piece, a release's after it (on the retreat and on to the next piece or home);
    MAX_OPENING where the path does not say. None for a segment of no motion (a
    recovery's, or home without a motion before it).
    """
    wp = path[i]
    prev = path[i - 1] if i > 0 else None
    after_release = prev is not None and prev.role == 'retreat'
    if wp.role == 'home':
        if not after_release:
            return None
        assert prev is not None
        m = motions[prev.motion]
        return m, _footprint(m.release, None, geometry), _with_placed(m), False
    k = wp.motion
    if k < 0 or k >= len(motions):
        return None
    m = motions[k]
    if wp.role in ('lift', 'carry', 'release'):
        return m, _footprint(None, m.piece.piece_type, geometry), m.standing, True
    if wp.role == 'retreat':
        return m, _footprint(m.release, None, geometry), _with_placed(m), False
    opened = any(w.motion == k and w.role == 'ready' for w in path[:i])
    if wp.role == 'grasp' or opened:
        opening = m.opening
    elif after_release and prev is not None and \
            prev.request.gripper_action == GRIPPER_OPEN_PASSING:
        # Opening on the way from the release's width to this grasp's (done by the grasp).
        opening = max(motions[prev.motion].release, m.opening)
    elif after_release:
        assert prev is not None
        opening = motions[prev.motion].release
    else:
        opening = MAX_OPENING
    return m, _footprint(opening, None, geometry), _with_source(m), False


def check_clearance(planned: PlannedPath, path: Sequence[PlannedWaypoint],
                    motions: Sequence[PieceMotion], geometry: BoardGeometry,
                    period: float = CHECK_PERIOD_S) -> float:
    """Check that a planned move keeps the gripper and its piece above the pieces it passes.

    ``planned`` is the plan of ``path`` (validate_waypoints' ValidatedGoal.plan: one
    segment per waypoint), ``motions`` the move's. Sampled every ``period`` s; a sample
    off the vertical lines above the motion's pick and place (those are the grasp and
    release windows' business) must have its lowest point (fingertips, or a carried
    piece's bottom) above the top of every standing piece whose tolerance disc the
    footprint's disc meets (`_footprint`, `blend_radius_at`). Returns the smallest such
    clearance (m; inf when the footprint met none off the columns); raises PlanError
    naming the waypoint, the piece and the time.
    """
    end = planned.duration
    times = np.arange(int(math.floor(end / period)) + 1) * period
    r, _, _, idx = planned.sample_many(times)
    if len(planned.segments) != len(path):
        raise ValueError(f'the plan has {len(planned.segments)} segments for a path of '
                         f'{len(path)} waypoints')
    least = math.inf
    for i in np.unique(idx):
        state = _carried_state(path, int(i), motions, geometry)
        if state is None:
            continue
        m, (radius, depth), pieces, carrying = state
        rows = np.flatnonzero(idx == i)
        pts = r[rows]
        off = np.ones(rows.size, dtype=bool)
        for x, y in ((m.pick[0], m.pick[1]), (m.place[0], m.place[1])):
            off &= np.hypot(pts[:, 0] - x, pts[:, 1] - y) > 1e-9
        if not off.any() or not pieces:
            continue
        pts, rows = pts[off], rows[off]
        xy = np.array([(p[1], p[2]) for p in pieces])
        reach = np.array([radius + 0.5 * geometry.piece(p[3]).diameter +
                          geometry.offset_tolerance for p in pieces])
        tops = np.array([geometry.surface_z - geometry.piece(p[3]).height for p in pieces])
        dist = np.hypot(pts[:, None, 0] - xy[None, :, 0], pts[:, None, 1] - xy[None, :, 1])
        met = dist < reach[None, :]
        if not met.any():
            continue
        clearance = tops[None, :] - (pts[:, 2:3] + depth)      # z down: top above the low
        worst = np.where(met, clearance, np.inf)
        least = min(least, float(np.min(worst)))
        if float(np.min(worst)) < 0.0:
            s, n = np.unravel_index(int(np.argmin(worst)), worst.shape)
            what = f'the {piece_words(m.piece)}' if carrying else 'the fingertips'
            kind = PIECE_NAMES[pieces[n][3]]
            t = float(times[rows[s]])
            k = int(i)
            where = f'waypoint {k} ({path[k].what})'
            if k > 0 and t < planned.segments[k - 1].motion_end_s:   # in the blend before
                k -= 1
                where = f'the blend at waypoint {k} ({path[k].what})'
            raise PlanError(f'{where}: at t = {t:.3f} s {what} pass {-worst[s, n] * 1e3:.1f} '
                            f'mm below the top of the {kind} on {pieces[n][0]}', k)
    return least
