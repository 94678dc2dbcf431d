"""The opponent's move from where the pieces stand: the legal move that explains the board.

For `move_source: world` (the simulator's ground truth) and anything else that knows each
piece's type, colour and position: `read_placement` puts every standing piece on the square
under its centre (board.square_at) and notes what cannot be read (a piece lying on the
board, two on one square, one in the gripper); `infer_move` finds the legal moves of the
current position whose result is exactly that placement: one is the move, none means the
board disagrees (the reason lists the squares that differ), an unchanged board means no
move yet. `check_world` holds the world against a position and the ledger of slots (what a
test or the demo checks at the end of a game).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Iterable, Mapping, Optional, Sequence

import chess

from delta_chess.board import BoardGeometry
from delta_chess.motions import piece_words

__all__ = ['BoardReading', 'MoveReading', 'SeenPiece', 'WorldCheck', 'check_world',
           'differences', 'infer_move', 'pieces_from_world', 'read_placement']

COLOR_WHITE = 1
"""delta_msgs/WorldObject.COLOR_WHITE."""
COLOR_BLACK = 2
"""delta_msgs/WorldObject.COLOR_BLACK."""


@dataclasses.dataclass(frozen=True)
class SeenPiece:
    """A chess piece where it is (delta_base x, y in m)."""

    name: str
    """Its name (the world's object name)."""
    piece: chess.Piece
    """Type and colour."""
    x: float
    """Centre x (m)."""
    y: float
    """Centre y (m)."""
    lying: bool = False
    """Knocked over."""
    held: bool = False
    """Between the gripper's pads."""


@dataclasses.dataclass(frozen=True)
class BoardReading:
    """The pieces standing on the board's squares, and what could not be read."""

    placement: Mapping[int, chess.Piece]
    """Square -> piece, for every standing piece on the board."""
    names: Mapping[int, str]
    """Square -> the name of the piece standing there."""
    problems: tuple[str, ...]
    """Lying or held pieces on the board, squares with two pieces (empty: a clean read)."""


@dataclasses.dataclass(frozen=True)
class MoveReading:
    """What the board says about the move made."""

    status: str
    """ok | no_change | board_disagrees | unreadable."""
    move: Optional[chess.Move]
    """The move (status ok)."""
    reason: str
    """In words."""


def pieces_from_world(objects: Iterable[Any]) -> list[SeenPiece]:
    """Return the chess pieces among world objects (delta_msgs/WorldObject, read by attribute).

    An object is a piece when its piece_type names one ('pawn' ... 'king') and its colour
    is COLOR_WHITE or COLOR_BLACK; anything else (a Jenga block) is left out.
    """
    out = []
    for o in objects:
        name = getattr(o, 'piece_type', '')
        if name not in chess.PIECE_NAMES[1:]:
            continue
        color = int(getattr(o, 'color', 0))
        if color not in (COLOR_WHITE, COLOR_BLACK):
            continue
        out.append(SeenPiece(str(o.name), chess.Piece(chess.PIECE_NAMES.index(name),
                                                      color == COLOR_WHITE),
                             float(o.position.x), float(o.position.y),
                             bool(getattr(o, 'lying', False)), bool(getattr(o, 'held', False))))
    return out


def read_placement(pieces: Iterable[SeenPiece], geometry: BoardGeometry) -> BoardReading:
    """Return the placement the pieces make on the board (pieces off the board are ignored)."""
    placement: dict[int, chess.Piece] = {}
    names: dict[int, str] = {}
    problems: list[str] = []
    for p in pieces:
        sq = geometry.square_at(p.x, p.y)
        if sq is None:
            continue
        where = chess.square_name(sq)
        if p.lying:
            problems.append(f'the {piece_words(p.piece)} {p.name} lies on {where}')
            continue
        if p.held:
            problems.append(f'the {piece_words(p.piece)} {p.name} on {where} is in the gripper')
            continue
        if sq in placement:
            problems.append(f'two pieces stand on {where}: {names[sq]} and {p.name}')
            continue
        placement[sq] = p.piece
        names[sq] = p.name
    return BoardReading(placement, names, tuple(problems))


def differences(expected: Mapping[int, chess.Piece], seen: Mapping[int, chess.Piece]) -> list[str]:
    """Return the squares where two placements differ, in words ('e4: white pawn, not empty')."""
    out = []
    for sq in chess.SQUARES:
        a, b = expected.get(sq), seen.get(sq)
        if a != b:
            out.append(f'{chess.square_name(sq)}: {piece_words(b) if b else "empty"}, '
                       f'not {piece_words(a) if a else "empty"}')
    return out


def infer_move(board: chess.Board, reading: BoardReading) -> MoveReading:
    """Return the legal move of `board` that leaves exactly the reading's placement."""
    if reading.problems:
        return MoveReading('unreadable', None, '; '.join(reading.problems))
    seen = dict(reading.placement)
    if board.piece_map() == seen:
        return MoveReading('no_change', None, 'the board still shows the position before the '
                           'move')
    found = []
    for move in board.legal_moves:
        after = board.copy(stack=False)
        after.push(move)
        if after.piece_map() == seen:
            found.append(move)
    if len(found) == 1:
        return MoveReading('ok', found[0], f'{board.san(found[0])} explains the board')
    if found:   # cannot happen in standard chess: distinct moves leave distinct placements
        return MoveReading('board_disagrees', None,
                           f'moves {", ".join(m.uci() for m in found)} all explain the board')
    diff = differences(board.piece_map(), seen)
    shown = '; '.join(diff[:6]) + (f'; and {len(diff) - 6} more' if len(diff) > 6 else '')
    return MoveReading('board_disagrees', None, f'no legal move explains the board ({shown})')


@dataclasses.dataclass(frozen=True)
class WorldCheck:
    """How well the pieces in the world agree with a position and a ledger of slots."""

    errors: Mapping[str, float]
    """Square ('e4') or slot ('slot g0') -> distance of the piece standing there from the
    centre, m: every piece the position or the ledger puts somewhere."""
    problems: tuple[str, ...]
    """Everything that disagrees, in words (empty: the world matches)."""
    tolerance: float
    """The largest distance from a centre that still counts as placed (m)."""

    @property
    def ok(self) -> bool:
        """Whether the world matches: every piece where it belongs, within the tolerance."""
        return not self.problems

    @property
    def worst(self) -> float:
        """The largest distance of a piece from its centre (m; 0 with no piece)."""
        return max(self.errors.values(), default=0.0)


def check_world(board: chess.BaseBoard, pieces: Iterable[SeenPiece], geometry: BoardGeometry,
                ledger: Sequence[tuple[str, str]] = (), tolerance: float = 0.005) -> WorldCheck:
    """Check the world against a position: square by square, and slot by slot.

    Every square of `board` holds exactly its piece (type and colour), standing, within
    `tolerance` of the square's centre, and no other square holds one; each slot of
    `ledger` ((slot name, symbol) pairs, as Ledger.occupied gives) holds its piece within
    `tolerance` of the slot's centre; no piece lies anywhere, and no piece off the board
    stands outside the ledger's slots.
    """
    problems: list[str] = []
    errors: dict[str, float] = {}
    slots = {s.name: s.xy for s in geometry.slots()}
    on_board: dict[int, list[SeenPiece]] = {}
    off_board: list[SeenPiece] = []
    for p in pieces:
        if p.lying:
            problems.append(f'the {piece_words(p.piece)} {p.name} lies at '
                            f'({p.x:.4f}, {p.y:.4f}) m')
            continue
        sq = geometry.square_at(p.x, p.y)
        (off_board if sq is None else on_board.setdefault(sq, [])).append(p)
    expected = board.piece_map()
    for sq in chess.SQUARES:
        name = chess.square_name(sq)
        want, there = expected.get(sq), on_board.get(sq, [])
        if len(there) > 1:
            problems.append(f'{name}: {len(there)} pieces ({", ".join(p.name for p in there)})')
            continue
        got = there[0] if there else None
        if want is None:
            if got is not None:
                problems.append(f'{name}: the {piece_words(got.piece)} {got.name}, not empty')
            continue
        if got is None:
            problems.append(f'{name}: empty, not the {piece_words(want)}')
            continue
        if got.piece != want:
            problems.append(f'{name}: the {piece_words(got.piece)} {got.name}, not the '
                            f'{piece_words(want)}')
            continue
        cx, cy = geometry.square_xy(sq)
        errors[name] = math.hypot(got.x - cx, got.y - cy)
        if errors[name] > tolerance:
            problems.append(f'{name}: the {piece_words(want)} stands {errors[name] * 1e3:.1f} '
                            f'mm from the centre (more than {tolerance * 1e3:.1f} mm)')
    left = list(off_board)
    for slot, sym in ledger:
        want = chess.Piece.from_symbol(sym)
        if slot not in slots:
            problems.append(f'slot {slot}: no such slot')
            continue
        sx, sy = slots[slot]
        near = [p for p in left if math.hypot(p.x - sx, p.y - sy) <= tolerance]
        if len(near) != 1 or near[0].piece != want:
            problems.append(f'slot {slot}: {", ".join(p.name for p in near) or "nothing"}, '
                            f'not the {piece_words(want)}')
            continue
        left.remove(near[0])
        errors[f'slot {slot}'] = math.hypot(near[0].x - sx, near[0].y - sy)
    for p in left:
        problems.append(f'the {piece_words(p.piece)} {p.name} stands off the board at '
                        f'({p.x:.4f}, {p.y:.4f}) m, in no slot of the ledger')
    return WorldCheck(errors, tuple(problems), tolerance)
