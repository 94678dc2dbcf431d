"""`delta demo chess` end to end: a short scripted game, camera in the loop, its outputs."""

import io
import json
from pathlib import Path
import shutil
import subprocess

import chess
import chess.pgn
import harness
import pytest

pytestmark = pytest.mark.ros

SCRIPT = 'e2e4 e7e5 g1f3 b8c6 f1c4 g8f6 e1g1 f6e4 c4f7 e8f7'
"""1. e4 e5 2. Nf3 Nc6 3. Bc4 Nf6 4. O-O Nxe4 5. Bxf7+ Kxf7: the robot (White) castles and
captures; the opponent's two captures are read by the camera."""


@pytest.mark.slow
def test_a_short_game_is_played_read_by_the_camera_recorded_and_plotted(tmp_path: Path) -> None:
    from conftest import DOMAIN_ID

    out = tmp_path / 'demo'
    delta = shutil.which('delta')
    assert delta, 'the delta command is not on PATH (source ros2_ws/env.sh)'
    n = len(SCRIPT.split())
    run = subprocess.run([delta, 'demo', 'chess', '--plies', str(n), '--script', SCRIPT,
                          '--out', str(out), '--timeout', '480'],
                         capture_output=True, text=True, timeout=600,
                         env=harness.test_environment(DOMAIN_ID))
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-4000:]
    summary = json.loads((out / 'summary.json').read_text())
    moves = [m['uci'] for m in summary['moves']]
    assert moves == SCRIPT.split()
    # The PGN says the same moves, each with its clock; the game did not end: unterminated.
    game = chess.pgn.read_game(io.StringIO((out / 'game.pgn').read_text()))
    assert [m.uci() for m in game.mainline_moves()] == moves
    assert all(node.clock() is not None for node in game.mainline())
    assert game.headers['Result'] == '*'
    # The world matches the final position square by square (5 mm, none lying).
    final = chess.Board()
    for uci in moves:
        final.push_uci(uci)
    assert summary['final_world']['ok'], summary['final_world']['problems']
    assert summary['final_world']['fen'] == final.fen()
    # Every opponent move came from the camera (move_source vision) and the robot's moves
    # are timed per kind; its placements were measured.
    assert summary['move_source'] == 'vision' and summary['observations'] > 0
    # sim_opponent waits for the reader to have read its turn's position (wait_for_reader):
    # every opponent move is read against the image before it, none from one image.
    assert summary['single_image_observations'] == 0, summary['vision_abstentions']
    assert summary['human_present'] is False        # no person at a simulated board
    kinds = summary['robot_time_per_kind']
    assert {'quiet', 'castling', 'capture'} <= set(kinds)
    assert all(0.0 < v['median_s'] <= v['max_s'] < 30.0 for v in kinds.values())
    robot = [m for m in summary['moves'] if m['by_robot']]
    assert all(m['placement_error_mm'] for m in robot)
    assert max(e for m in robot for e in m['placement_error_mm'].values()) < 5.0
    # The bag opens and holds the game's moves, the loop and the camera's frames.
    bag = summary['bag']
    assert bag['moves'] == moves
    assert bag['messages']['/delta/hardware/state'] > 1000
    assert bag['messages']['/delta/camera/color/image_raw/compressed'] > 5
    assert bag['messages']['/chess/observed'] > 0
    assert (out / 'game_z.png').stat().st_size > 10_000 and summary['figure']['samples'] > 100
    assert all(code == 0 for code, _ in summary['stopped'].values()), summary['stopped']


def test_a_bad_script_is_refused_before_anything_starts(tmp_path: Path) -> None:
    delta = shutil.which('delta')
    run = subprocess.run([delta, 'demo', 'chess', '--script', 'e2e4 e2e4', '--out',
                          str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 2
    assert '--script' in run.stderr and 'e2e4' in run.stderr, run.stderr
    assert not (tmp_path / 'summary.json').exists()
