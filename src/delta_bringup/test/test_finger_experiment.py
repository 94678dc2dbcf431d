"""Tests of the finger-safety experiment: simulated contact forces against ISO/TS 15066."""

import json
import math
from pathlib import Path

import pytest

from delta_bringup.experiments import finger as fx
from delta_control.speed_limit import peak_transient_force
from delta_hw.world import HumanFingerParams


def test_simulated_hit_at_full_speed_matches_the_standards_formula() -> None:
    # Undamped finger: the standard's spring; the gains cannot act within the ~7 ms hit.
    run = fx.simulate('travel_through', 'soft', finger_params=HumanFingerParams(damping_ratio=0))
    lim = fx.speed_limit()
    assert run.contact_speed is not None and run.contact_speed > 0.9
    predicted = peak_transient_force(run.contact_speed, lim.reduced_mass, 75.0e3)
    assert run.peak_force == pytest.approx(predicted, rel=0.06)
    assert run.peak_force > fx.TRANSIENT_TARGET_N         # the demo's travel speed is too fast


def test_human_present_caps_keep_every_scene_within_its_target() -> None:
    caps = fx.human_present()
    travel = fx.limits_capped(fx.CHESS_TRAVEL_LIMITS, caps.travel)
    approach = fx.limits_capped(fx.CHESS_APPROACH_LIMITS, caps.approach)
    assert caps.travel == pytest.approx(fx.speed_limit().v_max, rel=0.02)
    for scenario in fx.SCENARIOS:
        run = fx.simulate(scenario, 'soft', travel, approach)
        assert 0.0 < run.peak_force <= run.target, scenario


def test_baseline_presses_a_clamped_finger_harder_than_the_soft_schedule() -> None:
    soft = fx.simulate('place_on_finger', 'soft')
    base = fx.simulate('place_on_finger', 'baseline')
    assert base.peak_force > soft.peak_force
    assert base.sustained_force > 2.0 * fx.CLAMPED_TARGET_N > soft.sustained_force


def test_no_finger_no_force() -> None:
    run = fx.simulate('close_on_finger', 'soft', finger=False)
    assert run.peak_force == 0.0 and run.contact_speed is None


def test_run_writes_table_json_and_figure(tmp_path: Path) -> None:
    summary = fx.run(tmp_path, quick=True)
    data = json.loads((tmp_path / 'finger.json').read_text())
    assert (tmp_path / 'finger_forces.png').stat().st_size > 10_000
    table = (tmp_path / 'finger.md').read_text()
    assert table.count('\n') == len(data['rows']) + 2
    assert {r['controller'] for r in data['rows']} >= {'soft', 'baseline', 'soft, human_present'}
    for r in summary['rows']:
        assert math.isfinite(r['peak_force_n'])
        assert r['target_n'] == (35.0 if r['kind'] == 'clamped' else 70.0)


def test_unknown_names_are_refused() -> None:
    with pytest.raises(ValueError, match='known'):
        fx.scene('elbow')
    with pytest.raises(ValueError, match='known'):
        fx.make_loop('pid')
