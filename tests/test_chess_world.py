"""sim_hardware world:=chess through DDS: the set on world/state, world/set_object on pieces."""

import math
import shutil
from typing import Any

import chess
from harness import spin_until
import pytest

from delta_chess.board import BoardGeometry, PIECE_NAMES

pytestmark = pytest.mark.ros

STATE = '/delta/world/state'
SET_OBJECT = '/delta/world/set_object'


class Worlds:
    """The world/state messages received by the test node."""

    def __init__(self, node: Any) -> None:
        from delta_msgs.msg import WorldState
        from delta_runtime import topics

        self.msgs: list[Any] = []
        node.create_subscription(WorldState, STATE, self.msgs.append, topics.STATUS_QOS)

    def by_name(self) -> dict[str, Any]:
        return {o.name: o for o in self.msgs[-1].objects}


def call(node: Any, client: Any, request: Any) -> Any:
    future = client.call_async(request)
    assert spin_until(node, future.done, 10.0), 'world/set_object did not answer'
    return future.result()


def newer(node: Any, worlds: Worlds, stamp_ns: int) -> dict[str, Any]:
    """Spin until a world/state stamped after stamp_ns arrives; return its objects."""
    def ns(msg: Any) -> int:
        return msg.stamp.sec * 1_000_000_000 + msg.stamp.nanosec

    assert spin_until(node, lambda: worlds.msgs and ns(worlds.msgs[-1]) > stamp_ns, 10.0)
    return worlds.by_name()


def stamp(worlds: Worlds) -> int:
    s = worlds.msgs[-1].stamp
    return s.sec * 1_000_000_000 + s.nanosec


def test_chess_world_publishes_the_set_and_set_object_moves_removes_and_places_pieces(
        launcher: Any, ros_node: Any) -> None:
    from delta_msgs.msg import WorldObject
    from delta_msgs.srv import SetObject

    worlds = Worlds(ros_node)
    sim = launcher.spawn([shutil.which('delta'), 'run', 'delta_hw', 'sim_hardware',
                          '--ros-args', '-p', 'world:=chess'], 'sim_hardware')
    launcher.wait_for(lambda: spin_until(ros_node, lambda: bool(worlds.msgs), 0.2), 60.0,
                      'world/state', [sim])
    geometry = BoardGeometry()
    msg = worlds.msgs[-1]
    assert msg.surface_z == geometry.surface_z == 0.499
    objects = worlds.by_name()
    assert len(objects) == 36
    colors = {chess.WHITE: WorldObject.COLOR_WHITE, chess.BLACK: WorldObject.COLOR_BLACK}
    expected = {}
    for square, piece in chess.BaseBoard().piece_map().items():
        side = 'white' if piece.color else 'black'
        name = f'{side}_{PIECE_NAMES[piece.piece_type]}_{chess.square_name(square)}'
        expected[name] = (piece, geometry.square_xy(square))
    for slot in geometry.reserve_slots():
        piece = chess.Piece.from_symbol(slot.name[1:])
        side = 'white' if piece.color else 'black'
        expected[f'{side}_{PIECE_NAMES[piece.piece_type]}_reserve_{slot.name}'] = (piece,
                                                                                  slot.xy)
    assert set(objects) == set(expected)
    for name, (piece, (x, y)) in expected.items():
        o = objects[name]
        spec = geometry.piece(piece.piece_type)
        assert o.piece_type == PIECE_NAMES[piece.piece_type] and o.color == colors[piece.color]
        assert o.kind == WorldObject.KIND_CYLINDER and not o.lying and not o.held
        assert (o.axis.x, o.axis.y, o.axis.z) == (0.0, 0.0, -1.0)
        assert (o.size.x, o.size.z, o.mass) == (spec.diameter, spec.height, spec.mass)
        assert math.hypot(o.position.x - x, o.position.y - y) <= 0.003      # piece_offset
        assert o.position.z == pytest.approx(0.499 - spec.height / 2, abs=1e-12)

    client = ros_node.create_client(SetObject, SET_OBJECT)
    assert client.wait_for_service(timeout_sec=20.0), 'no world/set_object service'
    e4 = geometry.square_xy('e4')
    move = SetObject.Request(operation=SetObject.Request.MOVE)
    move.object.name = 'white_pawn_e2'
    move.object.position.x, move.object.position.y = e4
    answer = call(ros_node, client, move)
    assert answer.success, answer.message
    remove = SetObject.Request(operation=SetObject.Request.REMOVE)
    remove.object.name = 'black_pawn_d7'
    answer = call(ros_node, client, remove)
    assert answer.success, answer.message
    # A queen placed with no size takes the board's; one with a size keeps it.
    place = SetObject.Request(operation=SetObject.Request.PLACE)
    place.object = WorldObject(name='white_queen_promoted', piece_type='queen',
                               color=WorldObject.COLOR_WHITE, kind=WorldObject.KIND_CYLINDER)
    place.object.position.x, place.object.position.y = geometry.square_xy('d4')
    answer = call(ros_node, client, place)
    assert answer.success, answer.message
    place.object = WorldObject(name='black_knight_small', piece_type='knight',
                               color=WorldObject.COLOR_BLACK, kind=WorldObject.KIND_CYLINDER,
                               mass=0.005)
    place.object.size.x = place.object.size.y = 0.012
    place.object.size.z = 0.02
    place.object.position.x, place.object.position.y = geometry.square_xy('c5')
    answer = call(ros_node, client, place)
    assert answer.success, answer.message
    # Refused with the reason: a piece with no colour, a move onto another piece, unknown.
    place.object = WorldObject(name='x', piece_type='pawn', kind=WorldObject.KIND_CYLINDER)
    answer = call(ros_node, client, place)
    assert not answer.success and 'a pawn needs a color' in answer.message
    move.object.name = 'white_rook_a1'
    answer = call(ros_node, client, move)
    assert not answer.success and "inside object 'white_pawn_e2'" in answer.message
    remove.object.name = 'black_pawn_d7'
    answer = call(ros_node, client, remove)
    assert not answer.success and "no object named 'black_pawn_d7'" in answer.message

    objects = newer(ros_node, worlds, stamp(worlds))
    assert len(objects) == 37 and 'black_pawn_d7' not in objects and 'x' not in objects
    pawn = objects['white_pawn_e2']
    assert (pawn.position.x, pawn.position.y) == e4 and not pawn.lying
    assert geometry.square_at(pawn.position.x, pawn.position.y) == chess.E4
    queen = objects['white_queen_promoted']
    spec = geometry.piece(chess.QUEEN)
    assert (queen.piece_type, queen.color) == ('queen', WorldObject.COLOR_WHITE)
    assert (queen.size.x, queen.size.z, queen.mass) == (spec.diameter, spec.height, spec.mass)
    assert (queen.position.x, queen.position.y) == geometry.square_xy('d4')
    knight = objects['black_knight_small']
    assert (knight.piece_type, knight.color) == ('knight', WorldObject.COLOR_BLACK)
    assert (knight.size.x, knight.size.z, knight.mass) == (0.012, 0.02, 0.005)
    rook = objects['white_rook_a1']
    assert geometry.square_at(rook.position.x, rook.position.y) == chess.A1
    assert sim.alive()
