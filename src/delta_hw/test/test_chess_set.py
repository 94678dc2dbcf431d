"""Tests of the simulated chess set (ROS-free): pieces, squares, reserve, offsets, names."""

import math
import re

import chess
import pytest

from delta_chess.board import BoardGeometry, PIECE_NAMES
from delta_hw import chess_set
from delta_hw.world import make_world, PlacementError, World, WorldInputError, WorldParams


def by_name(world: World) -> dict:
    return {o.name: o for o in world.state().objects}


def test_start_position_has_32_pieces_on_their_squares_and_4_in_the_reserve() -> None:
    geometry = BoardGeometry()
    world = make_world('chess')
    assert world is not None and world.params.surface_z == geometry.surface_z == 0.499
    objects = by_name(world)
    assert len(objects) == 36
    board = chess.BaseBoard()
    offsets = []
    for square, piece in board.piece_map().items():
        color = 'white' if piece.color else 'black'
        kind = PIECE_NAMES[piece.piece_type]
        o = objects.pop(f'{color}_{kind}_{chess.square_name(square)}')
        spec = geometry.piece(piece.piece_type)
        assert (o.piece_type, o.color, o.kind, o.lying) == (kind, color, 'cylinder', False)
        assert o.size == (spec.diameter, spec.height) and o.mass == spec.mass
        assert o.axis == (0.0, 0.0, -1.0)
        assert o.position[2] == pytest.approx(0.499 - spec.height / 2, abs=1e-12)
        x, y = geometry.square_xy(square)
        offsets.append(math.hypot(o.position[0] - x, o.position[1] - y))
        assert geometry.square_at(o.position[0], o.position[1]) == square
    for slot, name in (('rQ', 'white_queen'), ('rq', 'black_queen'), ('rN', 'white_knight'),
                       ('rn', 'black_knight')):
        o = objects.pop(f'{name}_reserve_{slot}')
        assert (o.color, o.piece_type) == tuple(name.split('_'))
        (xy,) = [s.xy for s in geometry.reserve_slots() if s.name == slot]
        offsets.append(math.hypot(o.position[0] - xy[0], o.position[1] - xy[1]))
    assert objects == {}
    # Uniform in the 3 mm disc: all inside, a mean radius near 2/3 of it (2 mm).
    assert max(offsets) <= 0.003 and min(offsets) > 0.0
    assert sum(offsets) / len(offsets) == pytest.approx(0.002, abs=0.0004)


def test_offsets_are_reproducible_by_seed_and_zero_offset_puts_pieces_on_the_centres() -> None:
    def positions(**kw: object) -> list:
        world = make_world('chess', **kw)
        assert world is not None
        return [o.position for o in world.state().objects]

    assert positions(piece_offset_seed=4) == positions(piece_offset_seed=4)
    assert positions(piece_offset_seed=4) != positions(piece_offset_seed=5)
    world = make_world('chess', piece_offset=0.0)
    assert world is not None
    geometry = BoardGeometry()
    o = world.object_state('black_king_e8')
    assert o.position[:2] == geometry.square_xy('e8')


def test_a_fen_its_surface_and_the_board_pose_are_taken() -> None:
    fen = '4k3/8/8/3q4/8/8/8/4K2R w K - 0 1'
    world = make_world('chess', 0.52, chess_fen=fen, piece_offset=0.0,
                       board_center=(0.01, -0.02), board_yaw=0.3)
    assert world is not None
    geometry = BoardGeometry(center=(0.01, -0.02), yaw=0.3, surface_z=0.52)
    names = world.object_names()
    assert names == ('white_king_e1', 'white_rook_h1', 'black_queen_d5', 'black_king_e8',
                     'white_queen_reserve_rQ', 'black_queen_reserve_rq',
                     'white_knight_reserve_rN', 'black_knight_reserve_rn')
    assert world.params.surface_z == 0.52
    d5 = world.object_state('black_queen_d5').position
    assert d5[:2] == pytest.approx(geometry.square_xy('d5'), abs=1e-12)
    assert d5[2] == pytest.approx(0.52 - geometry.piece(chess.QUEEN).height / 2)


def test_bad_fen_offset_and_overlaps_are_refused_with_the_reason() -> None:
    with pytest.raises(WorldInputError, match="chess_fen 'rnbqkbnr/ppp': invalid"):
        make_world('chess', chess_fen='rnbqkbnr/ppp')
    with pytest.raises(WorldInputError, match='piece_offset must be'):
        make_world('chess', piece_offset=-0.001)
    # Kings side by side, 28 mm apart (19 mm wide): 8 mm offsets make neighbours overlap.
    errors = []
    for seed in range(20):
        try:
            chess_set.set_up(World(WorldParams(surface_z=0.499)), BoardGeometry(),
                             '8/8/8/8/8/8/KKKKKKKK/KKKKKKKK', 0.008, seed)
        except PlacementError as exc:
            errors.append(str(exc))
    assert errors and all(
        re.match(r"object 'white_king_..' at .* would be inside object 'white_king_..'", e)
        for e in errors)


def test_piece_spec_of_names_the_types() -> None:
    spec = chess_set.piece_spec_of(BoardGeometry(), 'knight')
    assert spec.size == (BoardGeometry().piece(chess.KNIGHT).diameter,
                         BoardGeometry().piece(chess.KNIGHT).height)
    with pytest.raises(WorldInputError, match="piece_type must be one of .* got 'horse'"):
        chess_set.piece_spec_of(BoardGeometry(), 'horse')
