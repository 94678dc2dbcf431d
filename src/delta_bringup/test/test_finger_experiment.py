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
    assert {r['controller'] for r in data['rows']} == {
        'soft', 'baseline', 'soft + supervisor', 'soft + supervisor, human_present'}
    assert data['false_alarms']['false_alarms'] == 0
    for r in summary['rows']:
        assert math.isfinite(r['peak_force_n'])
        assert r['target_n'] == (35.0 if r['kind'] == 'clamped' else 70.0)


def test_unknown_names_are_refused() -> None:
    with pytest.raises(ValueError, match='known'):
        fx.scene('elbow')
    with pytest.raises(ValueError, match='known'):
        fx.make_loop('pid')


@pytest.mark.parametrize(('scenario', 'controller'), [('place_on_finger', 'baseline'),
                                                      ('travel_through', 'soft')])
def test_supervisor_detects_within_two_samples_and_stops_pressing(scenario: str,
                                                                  controller: str) -> None:
    free = fx.simulate(scenario, controller)
    run = fx.simulate(scenario, controller, supervised=fx.Supervised())
    sv = run.supervisor
    assert sv is not None and sv['tripped'] and sv['source'] == 'force'
    assert 0 <= sv['latency_samples'] <= 2
    # The first impact is over before anything can act (it stays, within the baseline's
    # later push: 153 -> 119 N); the pressing after it does not.
    assert 0.7 * free.peak_force < run.peak_force <= 1.01 * free.peak_force
    assert run.sustained_force == 0.0
    assert run.contact_s < free.contact_s or free.sustained_force == 0.0
    if controller == 'baseline':
        assert free.sustained_force > 2.0 * fx.CLAMPED_TARGET_N


def test_pads_closing_on_a_finger_are_detected_by_its_width() -> None:
    run = fx.simulate('close_on_finger', 'soft', supervised=fx.Supervised())
    sv = run.supervisor
    assert sv is not None and sv['tripped'] and sv['source'] == 'tactile'
    assert '14 mm' in sv['reason'] and sv['latency_samples'] <= 10


def test_no_false_alarm_over_normal_moves_and_a_scripted_game() -> None:
    result = fx.false_alarms()
    assert len(result['runs']) == 9
    assert result['false_alarms'] == 0, [r['reason'] for r in result['runs'] if r['tripped']]
    # Margins: what the observer saw against the thresholds (8 N away, 25 N near the board).
    assert result['largest_force_away_n'] < 0.5 * 8.0
    assert result['largest_force_zone_n'] < 0.5 * 25.0
