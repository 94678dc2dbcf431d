"""`delta demo grasp` (the block demo) end to end, and its client's start-up retry."""

import json
from pathlib import Path
import shutil
import subprocess
import sys
import textwrap
import time

import harness
import pytest

pytestmark = pytest.mark.ros


def test_delta_demo_moves_the_block_and_writes_its_summary(tmp_path: Path) -> None:
    from conftest import DOMAIN_ID

    out = tmp_path / 'demo'
    delta = shutil.which('delta')
    assert delta, 'the delta command is not on PATH (source ros2_ws/env.sh)'
    run = subprocess.run([delta, 'demo', 'grasp', '--out', str(out)],
                         capture_output=True, text=True, timeout=300,
                         env=harness.test_environment(DOMAIN_ID))
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert 'placement error' in run.stdout, run.stdout
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['success'], summary['message']
    assert summary['placement_error_mm'] < 5.0
    assert all(x <= 0.5 for x in summary['tracking_rms_mm']), summary['tracking_rms_mm']
    assert all(x <= 2.0 for x in summary['tracking_max_mm']), summary['tracking_max_mm']
    # Lockstep waits for every answer; only the first samples, before the controller
    # answers at all, may time out (seen: 0 or 1).
    assert summary['timing']['missed_commands'] <= 5, summary['timing']
    assert all(code == 0 for code, _ in summary['stopped'].values()), summary['stopped']


CLIENT = textwrap.dedent("""
    import json, sys, time
    from delta_bringup import demo
    from delta_msgs.msg import PathWaypoint
    demo.START_RETRY_S = float(sys.argv[1])
    client = demo.DemoClient()
    wp = PathWaypoint()
    wp.position.z = 0.45
    t0 = time.monotonic()
    try:
        client.execute([wp], 10.0)
        error = ''
    except RuntimeError as exc:
        error = str(exc)
    print(json.dumps({'error': error, 'elapsed': time.monotonic() - t0,
                      'rejections': len(client.rejections)}))
    client.close()
""")


def test_a_goal_refused_for_want_of_controller_state_is_retried_then_named(
        launcher, tmp_path: Path) -> None:
    """No controller: the generator refuses; the client retries, then raises the reason."""
    from conftest import DOMAIN_ID

    gen = launcher.run('delta_control', 'trajectory_generator')
    script = tmp_path / 'client.py'
    script.write_text(CLIENT)
    time.sleep(1.0)
    run = subprocess.run([sys.executable, str(script), '1.5'], capture_output=True, text=True,
                         timeout=120, env=harness.test_environment(DOMAIN_ID))
    assert run.returncode == 0, run.stderr[-3000:]
    result = json.loads(run.stdout.strip().splitlines()[-1])
    assert 'rejected the goal (rejected: no controller/state received' in result['error'], result
    assert result['elapsed'] >= 1.5 and result['rejections'] >= 2, result
    assert gen.alive()
