"""sim_hardware's world/state bytes against rclpy's own serialisation of delta_msgs/WorldState."""

import math

import pytest

from delta_hw import world as world_mod

pytestmark = pytest.mark.ros


def test_world_state_cdr_is_what_rclpy_serialises_and_carries_every_field() -> None:
    from rclpy.serialization import deserialize_message, serialize_message

    from delta_hw.sim_hardware import world_state_cdr
    from delta_msgs.msg import WorldObject, WorldState

    world = world_mod.make_world('chess', piece_offset_seed=3)
    assert world is not None
    world.add_object('jenga', world_mod.JENGA_BLOCK, (0.0, 0.2))
    world.add_object('x', world_mod.ObjectSpec.cylinder(0.01, 0.02, 0.005), (0.1, 0.2))
    world.add_object('long_name_of_seven', world_mod.ObjectSpec.box(0.01, 0.01, 0.01, 0.001),
                     (-0.1, 0.2))
    # A lying piece with a diagonal axis (pushed high by a finger along +x+y).
    b = world._bodies['x']
    b.lie(math.sqrt(0.5), math.sqrt(0.5))
    state = world.state()
    t = 12.345678901
    data = world_state_cdr(state, t)
    msg = deserialize_message(data, WorldState)
    # As long as rclpy's bytes (which leave its padding bytes uninitialised, so they are
    # not compared), and every field read back is the world's.
    assert len(serialize_message(msg)) == len(data)
    assert (msg.stamp.sec, msg.stamp.nanosec) == (12, 345678901)
    assert msg.surface_z == state.surface_z == 0.499
    assert len(msg.objects) == len(state.objects) == 39
    colors = {'': WorldObject.COLOR_NONE, 'white': WorldObject.COLOR_WHITE,
              'black': WorldObject.COLOR_BLACK}
    for m, o in zip(msg.objects, state.objects):
        assert m.name == o.name and m.piece_type == o.piece_type
        assert m.color == colors[o.color] and m.lying == o.lying and m.held == o.held
        assert (m.position.x, m.position.y, m.position.z) == o.position
        assert (m.axis.x, m.axis.y, m.axis.z) == o.axis
        assert m.mass == o.mass
        if o.kind == world_mod.BOX:
            assert m.kind == WorldObject.KIND_BOX
            assert (m.size.x, m.size.y, m.size.z) == o.size
        else:
            assert m.kind == WorldObject.KIND_CYLINDER
            assert (m.size.x, m.size.y, m.size.z) == (o.size[0], o.size[0], o.size[1])
    x = msg.objects[-2]
    assert x.lying and x.axis.x == x.axis.y == pytest.approx(math.sqrt(0.5))
    assert msg.objects[0].name == 'white_rook_a1' and msg.objects[0].piece_type == 'rook'
