"""The chess demo's graph: who runs, and at which speeds (no person at a simulated board)."""

from pathlib import Path

from delta_bringup import chess_demo
from delta_bringup.graph import chess_graph
from delta_chess import chess_planner


def planner_params(specs: list) -> dict:
    found = [s for s in specs if s.executable == 'chess_planner']
    assert len(found) == 1
    return found[0].params


def test_a_person_at_the_board_is_the_planners_default() -> None:
    default = {p.name: p.default for p in chess_planner.PARAMS}
    assert default['human_present'] is True


def test_the_simulated_graphs_play_at_full_speed_unless_asked(tmp_path: Path) -> None:
    assert planner_params(chess_graph('lockstep', {}, None))['human_present'] is False
    asked = chess_graph('lockstep', {'human_present': True}, None)
    assert planner_params(asked)['human_present'] is True
    demo = chess_demo.graph_specs(chess_demo.DemoSettings(), tmp_path)
    assert planner_params(demo)['human_present'] is False
    slow = chess_demo.graph_specs(chess_demo.DemoSettings(human_present=True), tmp_path)
    assert planner_params(slow)['human_present'] is True
    names = [s.executable for s in demo]
    assert {'sim_camera', 'board_reader', 'sim_opponent', 'bag_recorder'} <= set(names)
