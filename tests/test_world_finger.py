"""sim_hardware world/set_human_finger and `delta world finger` through DDS."""

import shutil
import subprocess
from typing import Any

from harness import spin_until
import pytest

from delta_chess.board import BoardGeometry

pytestmark = pytest.mark.ros

SERVICE = '/delta/world/set_human_finger'


def call(node: Any, client: Any, request: Any) -> Any:
    future = client.call_async(request)
    assert spin_until(node, future.done, 10.0), 'world/set_human_finger did not answer'
    return future.result()


def test_a_finger_is_placed_refused_read_and_removed(launcher: Any, ros_node: Any) -> None:
    from delta_msgs.srv import SetHumanFinger

    sim = launcher.spawn([shutil.which('delta'), 'run', 'delta_hw', 'sim_hardware',
                          '--ros-args', '-p', 'world:=chess'], 'sim_hardware')
    client = ros_node.create_client(SetHumanFinger, SERVICE)
    launcher.wait_for(lambda: client.wait_for_service(timeout_sec=0.2), 60.0,
                      'world/set_human_finger', [sim])
    geometry = BoardGeometry()
    place = SetHumanFinger.Request(operation=SetHumanFinger.Request.PLACE, square='e4')
    answer = call(ros_node, client, place)
    assert answer.success, answer.message
    x, y = geometry.square_xy('e4')
    assert answer.present and answer.clamped
    # Lying on the board: its axis one radius (7 mm) above the surface (z down).
    assert tuple(answer.position) == pytest.approx((x, y, geometry.surface_z - 0.007))
    assert answer.force == 0.0 and answer.peak_force == 0.0
    # Refused with the reason, the finger on e4 kept: a square with a piece, an unknown one.
    place.square = 'e2'
    answer = call(ros_node, client, place)
    # (60 mm long along the file, it reaches from e2 over the king on e1 too.)
    assert not answer.success and "would be inside object 'white_" in answer.message
    assert answer.present and tuple(answer.position)[:2] == pytest.approx((x, y))
    place.square = 'z9'
    answer = call(ros_node, client, place)
    assert not answer.success and 'unknown square' in answer.message and answer.present
    # The CLI reads it (in this test's DDS domain).
    out = subprocess.run([shutil.which('delta'), 'world', 'finger', '--query'],
                         env=launcher.env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    assert 'clamped' in out.stdout and 'peak 0.00 N' in out.stdout
    # Held free 40 mm above b6 along x (clear of the gripper), replacing the first.
    held = SetHumanFinger.Request(operation=SetHumanFinger.Request.PLACE, square='b6',
                                  axis='x', height=0.04)
    answer = call(ros_node, client, held)
    assert answer.success and not answer.clamped, answer.message
    assert answer.position[2] == pytest.approx(geometry.surface_z - 0.04 - 0.007)
    answer = call(ros_node, client,
                  SetHumanFinger.Request(operation=SetHumanFinger.Request.REMOVE))
    assert answer.success and not answer.present and answer.message == 'finger removed'
    assert sim.alive()
