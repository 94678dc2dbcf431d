"""A pawn set down on a finger through the chess graph: the supervisor stops it, the game pauses.

The chess graph in lockstep with collision_supervisor (chess_graph(supervisor=True)); a
finger lies on e4 (world/set_human_finger) and the scripted robot plays e2e4: the carried
pawn meets the finger 14 mm above the board, the supervisor reports it and retreats, and
chess_planner pauses the game with the reason.
"""

from pathlib import Path
from typing import Any

from harness import spin_until
import pytest
from test_chess_graph import arm, Chess

pytestmark = pytest.mark.ros


@pytest.fixture
def chess_node(rclpy_context: None) -> Any:
    import rclpy.node

    node = rclpy.node.Node('test_finger_chess_graph', namespace='delta')
    yield node
    node.destroy_node()


def test_a_pawn_set_down_on_a_finger_pauses_the_game_with_the_collision(
        launcher: Any, chess_node: Any, tmp_path: Path) -> None:
    from diagnostic_msgs.msg import DiagnosticStatus

    from delta_bringup.graph import chess_graph
    from delta_msgs.srv import SetHumanFinger
    from delta_runtime import topics

    specs = chess_graph('lockstep', {'move_source': 'world', 'robot_script': 'e2e4',
                                     'autostart': False, 'pgn_file': str(tmp_path / 'g.pgn')},
                        None, {'sim_hardware': {'lockstep_timeout': 0.2}}, supervisor=True)
    procs = [launcher.spawn(s.argv(), s.executable) for s in specs]
    collision: list[Any] = []
    chess_node.create_subscription(DiagnosticStatus, '/delta/collision/status',
                                   collision.append, topics.LATCHED_QOS)
    view = Chess(chess_node)
    arm(view, procs)
    res = view.call(SetHumanFinger, '/delta/world/set_human_finger',
                    SetHumanFinger.Request(operation=SetHumanFinger.Request.PLACE,
                                           square='e4'))
    assert res.success, res.message
    view.new_game()
    view.wait(lambda st: st.state in ('paused', 'over', 'opponent_to_move'), 120.0,
              'the pause', procs)
    st = view.latest()
    assert st.reason.startswith('collision: unexpected contact'), st.reason
    assert st.ply == 0 and not [m for m in view.moves if m.by_robot]   # e4 not made
    assert spin_until(chess_node, lambda: bool(collision)
                      and collision[-1].level == DiagnosticStatus.ERROR, 5.0)
    res = view.call(SetHumanFinger, '/delta/world/set_human_finger',
                    SetHumanFinger.Request(operation=SetHumanFinger.Request.QUERY))
    assert res.present and res.peak_force > 8.0
    seen = {kv.key: kv.value for kv in collision[-2].values} if len(collision) > 1 else {}
    print(f'paused: {st.reason}; finger peak {res.peak_force:.1f} N; before: {seen}')
    assert all(p.alive() for p in procs)
