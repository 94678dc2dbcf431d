"""chess_planner pauses the game with the reason when collision/status reports a hit."""

from pathlib import Path
import sys
from typing import Any

from harness import spin_until
import pytest

pytestmark = pytest.mark.ros


def test_a_collision_report_pauses_the_game_with_its_reason(launcher: Any, ros_node: Any,
                                                           tmp_path: Path) -> None:
    from diagnostic_msgs.msg import DiagnosticStatus

    from delta_msgs.msg import ChessStatus
    from delta_msgs.srv import ChessNewGame
    from delta_runtime import topics

    # The planner needs a UCI engine to start; the robot's moves come from the script.
    fake = Path(__file__).resolve().parents[1] / 'src/delta_chess/test/fake_uci.py'
    engine = tmp_path / 'engine'
    engine.write_text(f'#!/bin/sh\nexec {sys.executable} {fake} ok {tmp_path / "state"}\n')
    engine.chmod(0o755)
    proc = launcher.run('delta_chess', 'chess_planner', ros_args=[
        '-p', 'execute_moves:=false', '-p', 'clock_source:=system', '-p', 'autostart:=false',
        '-p', f'pgn_file:={tmp_path / "g.pgn"}', '-p', 'robot_color:=black',
        '-p', 'robot_script:=e2e4 e7e5', '-p', f'engine_path:={engine}'])
    status: list[Any] = []
    ros_node.create_subscription(ChessStatus, '/chess/status', status.append,
                                 topics.LATCHED_QOS)
    pub = ros_node.create_publisher(DiagnosticStatus, '/delta/collision/status',
                                    topics.LATCHED_QOS)
    client = ros_node.create_client(ChessNewGame, '/chess/new_game')
    launcher.wait_for(lambda: client.wait_for_service(timeout_sec=0.2), 60.0,
                      '/chess/new_game', [proc])
    future = client.call_async(ChessNewGame.Request(increment=-1.0))
    assert spin_until(ros_node, future.done, 10.0) and future.result().success
    assert spin_until(ros_node, lambda: bool(status)
                      and status[-1].state == 'opponent_to_move', 20.0)
    # OK is no reason to pause; ERROR is, with its message.
    pub.publish(DiagnosticStatus(level=DiagnosticStatus.OK, message='watching'))
    spin_until(ros_node, lambda: False, 1.0)
    assert status[-1].state == 'opponent_to_move'
    pub.publish(DiagnosticStatus(level=DiagnosticStatus.ERROR, message='unexpected contact '
                                 'away from the board: 13.5 N on the gripper'))
    assert spin_until(ros_node, lambda: status[-1].state == 'paused', 10.0), status[-1]
    assert status[-1].reason.startswith('collision: unexpected contact away from the board')
    assert proc.alive()
