"""The simulated chess set: delta_chess's board geometry and pieces, set up in a World.

ROS-free. One source of the set's geometry: delta_chess.board.BoardGeometry (squares,
reserve slots, each piece type's diameter, height and mass); each piece is an upright
cylinder of its type's footprint and height (delta_hw.world: it tips, lies, is gripped).
The pieces of a position (the piece-placement field of a FEN) stand on their squares and
the reserve's promotion pieces in their slots, each put down off its centre by a random
offset, uniform in a disc (the paper's position uncertainty of a placed piece).

Names: '<color>_<type>_<square>' for the pieces of the position ('white_pawn_e2'),
'<color>_<type>_reserve_<slot>' for the reserve ('white_queen_reserve_rQ'). A name says
where a piece started, not where it is: read the position from world/state.
"""

from __future__ import annotations

import dataclasses
import math
import random
from typing import Optional, Sequence

import chess

from delta_chess.board import BoardGeometry, PIECE_NAMES, PieceSpec
from delta_hw.world import ObjectSpec, World, WorldInputError, WorldParams

__all__ = ['board_geometry', 'make_chess_world', 'parse_placement', 'piece_name',
           'piece_object', 'piece_spec_of', 'reserve_name', 'set_up', 'COLOR_NAMES',
           'START_PLACEMENT']

START_PLACEMENT = chess.STARTING_BOARD_FEN
"""The start position's piece placement."""

COLOR_NAMES = {chess.WHITE: 'white', chess.BLACK: 'black'}
"""python-chess colour -> the world's colour name."""

_TYPE_OF_NAME = {name: t for t, name in PIECE_NAMES.items()}


def board_geometry(surface_z: Optional[float] = None,
                   center: Sequence[float] = (0.0, 0.0), yaw: float = 0.0) -> BoardGeometry:
    """Return delta_chess's default board moved to center, yaw and (unless None) surface_z."""
    if len(center) != 2:
        raise WorldInputError(f'board_center must be (x, y), got {list(center)!r}')
    xy = (float(center[0]), float(center[1]))
    if surface_z is None:
        return BoardGeometry(center=xy, yaw=float(yaw))
    return BoardGeometry(center=xy, yaw=float(yaw), surface_z=float(surface_z))


def piece_object(spec: PieceSpec) -> ObjectSpec:
    """Return the world's object for a piece: an upright cylinder of its size and mass."""
    return ObjectSpec.cylinder(spec.diameter, spec.height, spec.mass)


def piece_spec_of(geometry: BoardGeometry, piece_type: str) -> ObjectSpec:
    """Return the world's object for a piece type named as in the world ('pawn', ...)."""
    try:
        return piece_object(geometry.piece(_TYPE_OF_NAME[piece_type]))
    except KeyError:
        raise WorldInputError(f'piece_type must be one of {tuple(_TYPE_OF_NAME)}, got '
                              f'{piece_type!r}') from None


def piece_name(piece: chess.Piece, square: int) -> str:
    """Return the world name of a piece of the position on its starting square."""
    return (f'{COLOR_NAMES[piece.color]}_{PIECE_NAMES[piece.piece_type]}_'
            f'{chess.square_name(square)}')


def reserve_name(piece: chess.Piece, slot: str) -> str:
    """Return the world name of a reserve piece in its slot ('rQ', ...)."""
    return f'{COLOR_NAMES[piece.color]}_{PIECE_NAMES[piece.piece_type]}_reserve_{slot}'


def parse_placement(fen: str) -> chess.BaseBoard:
    """Return the pieces of a FEN (its piece-placement field; the rest is ignored)."""
    fields = fen.split() if isinstance(fen, str) else []
    if not fields:
        raise WorldInputError(f'chess_fen must be a FEN (at least its piece placement), got '
                              f'{fen!r}')
    try:
        return chess.BaseBoard(fields[0])
    except ValueError as exc:
        raise WorldInputError(f'chess_fen {fen!r}: invalid piece placement: {exc}') from None


def _offset(rng: random.Random, radius: float) -> tuple[float, float]:
    """Return a point uniform in the disc of that radius (m)."""
    rho = radius * math.sqrt(rng.random())
    phi = 2.0 * math.pi * rng.random()
    return rho * math.cos(phi), rho * math.sin(phi)


def set_up(world: World, geometry: BoardGeometry, fen: str = START_PLACEMENT,
           offset: float = 0.003, seed: int = 0) -> list[str]:
    """Put the pieces of fen on their squares and the reserve in its slots; return the names.

    Squares in python-chess order (a1, b1, ..., h8), then the reserve in slot order. Each
    piece stands off its centre by a random offset of at most `offset` m, uniform in the
    disc (random.Random(seed): equal arguments give equal sets). Raise WorldInputError for
    a bad FEN or offset, PlacementError when pieces would overlap (an offset too large).
    """
    if not (isinstance(offset, (int, float)) and math.isfinite(offset) and offset >= 0.0):
        raise WorldInputError(f'piece_offset must be a finite number >= 0 m, got {offset!r}')
    board = parse_placement(fen)
    rng = random.Random(seed)
    names = []
    places: list[tuple[str, chess.Piece, tuple[float, float]]] = []
    for square in chess.SQUARES:
        piece = board.piece_at(square)
        if piece is not None:
            places.append((piece_name(piece, square), piece, geometry.square_xy(square)))
    for slot in geometry.reserve_slots():
        piece = chess.Piece.from_symbol(slot.name[1:])
        places.append((reserve_name(piece, slot.name), piece, slot.xy))
    for name, piece, (x, y) in places:
        dx, dy = _offset(rng, offset)
        world.add_object(name, piece_object(geometry.piece(piece.piece_type)), (x + dx, y + dy),
                         PIECE_NAMES[piece.piece_type], COLOR_NAMES[piece.color])
        names.append(name)
    return names


def make_chess_world(geometry: Optional[BoardGeometry] = None,
                     fen: str = START_PLACEMENT, offset: float = 0.003,
                     seed: int = 0, params: Optional[WorldParams] = None) -> World:
    """Return a World whose surface is the board's, with the set of `set_up` on it.

    params: the world's other parameters (their surface_z is replaced by the board's).
    """
    geometry = BoardGeometry() if geometry is None else geometry
    base = WorldParams() if params is None else params
    world = World(dataclasses.replace(base, surface_z=geometry.surface_z))
    set_up(world, geometry, fen, offset, seed)
    return world
