"""Smoke test of the benchmark: a short run agrees across backends and writes its JSON."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from delta_control import bench, fast
from delta_control.model import DeltaParams


def test_trajectory_is_reachable_and_within_speed_limit(params: DeltaParams) -> None:
    segments = bench.build_trajectory(params)
    r, rd, rdd = bench.reference_samples(segments)
    speed = np.linalg.norm(rd, axis=1)
    assert 0.9 < float(np.max(speed)) <= bench.V_MAX + 1e-9
    assert float(np.max(r[:, 2])) == pytest.approx(bench.BOARD_Z - bench.GRASP_DEPTH)
    np.testing.assert_allclose(r[0], [0.0, 0.0, 0.45])
    # r_dot is the derivative of r (the profile is consistent).
    np.testing.assert_allclose(np.gradient(r, 1.0 / bench.RATE_HZ, axis=0)[1:-1],
                               rd[1:-1], atol=2e-3)


def test_bench_main_writes_json(tmp_path: Path) -> None:
    if not fast.AVAILABLE:
        pytest.skip('numba not importable')
    out = tmp_path / 'bench.json'
    assert bench.main(['--quick', '--reference-limit', '60', '--out', str(out)]) == 0
    data = json.loads(out.read_text(encoding='utf-8'))
    assert data['control_step_fast']['count'] == 400
    assert data['control_step_reference']['count'] == 60
    assert data['max_abs_tau_diff_fast_vs_reference_Nm'] < 1e-9
    assert data['newton_iterations']['max'] <= 2
    assert data['machine']['cpu_count'] >= 1
    assert data['simulator']['rk4_steps_per_sim_second'] == 2200
    answer = data['sample_answer']
    assert answer['python']['count'] == answer['native']['count'] == 400
    assert answer['max_abs_tau_diff_Nm'] < 1e-9     # both answered the same samples alike
