"""The opponent's move from where the pieces stand: the legal move that explains the board.

For `move_source: world` (the simulator's ground truth) and anything else that knows each
piece's type, colour and position: `read_placement` puts every standing piece on the square
under its centre (board.square_at) and notes what cannot be read (a piece lying on the
board, two on one square, one in the gripper); `infer_move` finds the legal moves of the
current position whose result is exactly that placement: one is the move, none means the
board disagrees (the reason lists the squares that differ), an unchanged board means no
move yet.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Iterable, Mapping, Optional

import chess

from delta_chess.board import BoardGeometry
from delta_chess.motions import piece_words

__all__ = ['BoardReading', 'MoveReading', 'SeenPiece', 'differences', 'infer_move',
           'pieces_from_world', 'read_placement']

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
