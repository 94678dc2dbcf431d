"""The simulated opponent's hand: a move as the world operations a person's hand would do.

A capture takes the captured piece off the board (out of the world: a person puts it aside,
not into the robot's graveyard); en passant takes the pawn beside; castling moves the king
and the rook; a promotion takes the pawn off and puts a new piece of the promoted type on
the square. Every piece is put down near its square's centre: within `offset` (m) in a
random direction, or, with probability `large_probability`, up to `large_offset`.
"""

from __future__ import annotations

import dataclasses
import math
import random
from typing import Iterable, Optional

import chess

from delta_chess.board import BoardGeometry, PIECE_NAMES
from delta_chess.motions import piece_words
from delta_chess.reading import read_placement, SeenPiece

__all__ = ['HandError', 'WorldOp', 'hand_ops', 'put_down_offset']


class HandError(ValueError):
    """The world does not hold the pieces the move needs (or the move is illegal)."""


@dataclasses.dataclass(frozen=True)
class WorldOp:
    """One world/set_object request."""

    op: str
    """'move' (put the object standing at xy), 'remove', 'place' (a new object)."""
    name: str
    """The object."""
    xy: tuple[float, float] = (0.0, 0.0)
    """Where it goes (move, place), delta_base (m)."""
    piece: Optional[chess.Piece] = None
    """Type and colour of a new object (place)."""


def put_down_offset(rng: random.Random, offset: float, large_offset: float,
                    large_probability: float) -> tuple[float, float]:
    """Return a random offset (m) from a square's centre, uniform over a disc.

    Radius up to `offset`; with probability `large_probability` the disc of radius
    `large_offset` beyond `offset` instead (the hand was careless).
    """
    if rng.random() < large_probability:
        r = math.sqrt(rng.uniform(offset * offset, large_offset * large_offset))
    else:
        r = offset * math.sqrt(rng.random())
    a = rng.uniform(0.0, 2.0 * math.pi)
    return r * math.cos(a), r * math.sin(a)


def hand_ops(board: chess.Board, move: chess.Move, pieces: Iterable[SeenPiece],
             geometry: BoardGeometry, rng: random.Random, offset: float = 0.003,
             large_offset: float = 0.008, large_probability: float = 0.0,
             new_name: str = 'piece') -> list[WorldOp]:
    """Return the world operations that make a legal move, in order.

    `pieces` are the world's pieces (the standing ones on the board are used); HandError
    when the move is illegal or a piece it needs does not stand on its square.
    """
    if move not in board.legal_moves:
        raise HandError(f'{move.uci()} is illegal in {board.fen()}')
    reading = read_placement(pieces, geometry)
    names = reading.names

    def name_on(sq: int) -> str:
        want = board.piece_at(sq)
        assert want is not None
        if sq not in names or reading.placement[sq] != want:
            raise HandError(f'no {piece_words(want)} stands on {chess.square_name(sq)} in the '
                            f'world')
        return names[sq]

    def spot(sq: int) -> tuple[float, float]:
        x, y = geometry.square_xy(sq)
        dx, dy = put_down_offset(rng, offset, large_offset, large_probability)
        return x + dx, y + dy

    ops: list[WorldOp] = []
    if board.is_castling(move):
        rank = chess.square_rank(move.from_square)
        kingside = board.is_kingside_castling(move)
        rook_from = chess.square(7 if kingside else 0, rank)
        rook_to = chess.square(5 if kingside else 3, rank)
        ops.append(WorldOp('move', name_on(move.from_square), spot(move.to_square)))
        ops.append(WorldOp('move', name_on(rook_from), spot(rook_to)))
        return ops
    if board.is_en_passant(move):
        taken = chess.square(chess.square_file(move.to_square),
                             chess.square_rank(move.from_square))
        ops.append(WorldOp('remove', name_on(taken)))
    elif board.is_capture(move):
        ops.append(WorldOp('remove', name_on(move.to_square)))
    if move.promotion:
        color = board.turn
        ops.append(WorldOp('remove', name_on(move.from_square)))
        promoted = chess.Piece(move.promotion, color)
        label = f'{"white" if color else "black"}_{PIECE_NAMES[move.promotion]}_' \
                f'{new_name}_{chess.square_name(move.to_square)}'
        ops.append(WorldOp('place', label, spot(move.to_square), promoted))
    else:
        ops.append(WorldOp('move', name_on(move.from_square), spot(move.to_square)))
    return ops
