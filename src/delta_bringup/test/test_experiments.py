"""The paper's experiments, short versions (the --quick settings): the numbers they give."""

import dataclasses
import json
import math

import numpy as np
import pytest

from delta_bringup.experiments import admittance, cli, grasp, trajectories


@pytest.fixture(scope='module')
def grasps():
    base = grasp.GraspSettings()
    return {k: grasp.simulate_grasp(dataclasses.replace(base, k_star=k)) for k in (0.0, 2.0)}


def test_grasp_without_tactile_feedback_ends_the_block_3_to_5_mm_away(grasps) -> None:
    """Paper Fig. 7: about 4 mm with k* = 0 (acceptance: 3-5 mm); the model: 4.14 mm."""
    s0 = grasps[0.0].summary()
    assert 3.0 <= s0['block_displacement_mm'] <= 5.0, s0
    # The experiment's numbers (grasp's docstring; k* = 0 is untouched by the tactile noise):
    # Pi = mu_k m g delta / (m_x r4_dot^2) = 0.61 < 1, the first finger slides the block
    # 6.87 mm towards the centre and the drag gives 2.7 mm of it back.
    assert s0['pi'] == pytest.approx(0.61, abs=0.02), s0
    assert s0['block_shift_x_mm'] == pytest.approx(-4.14, abs=0.3), s0
    assert s0['block_slide_toward_centre_mm'] == pytest.approx(6.87, abs=0.3), s0


def test_grasp_with_tactile_feedback_ends_the_block_within_1_mm(grasps) -> None:
    """Paper Fig. 7: < 1 mm with k* = 2 (acceptance); the model: -0.04 mm after 3.46 mm."""
    s2 = grasps[2.0].summary()
    assert s2['block_displacement_mm'] < 1.0, s2
    # k* = 2 takes Pi past 1 (1.61): the drag gives the whole slide back. The tactile
    # noise's phase moves the end by about +-0.06 mm (-0.06 to +0.06 mm measured).
    assert s2['pi'] == pytest.approx(1.61, abs=0.05), s2
    assert s2['block_shift_x_mm'] == pytest.approx(-0.04, abs=0.25), s2
    # The block is not kept still: its peak slide is not small (Fig. 7 shows only the ends).
    assert s2['block_slide_toward_centre_mm'] == pytest.approx(3.46, abs=0.3), s2


def test_grasp_of_a_block_centred_between_the_fingers_does_not_move_it() -> None:
    run = grasp.simulate_grasp(grasp.GraspSettings(delta_m=0.0, k_star=2.0))
    assert run.summary()['block_displacement_mm'] < 0.1


@pytest.fixture(scope='module')
def admittance_result():
    return admittance.compute(admittance.QUICK)


def test_admittance_simulated_matches_the_analytic_within_1_db(admittance_result) -> None:
    r = admittance_result
    assert r.m_x == pytest.approx(0.86, abs=0.005)
    assert r.omega[0] == pytest.approx(0.1) and np.max(r.omega) >= 100.0
    for k in (0.0, 2.0):
        assert r.error_db(k, 100.0) < 1.0, (k, r.error_db(k, 100.0))


def test_admittance_rise_inside_the_bandwidth_is_1_plus_kstar_mx(admittance_result) -> None:
    r = admittance_result
    predicted = 20 * math.log10(1 + 2.0 * r.m_x)
    assert predicted == pytest.approx(8.69, abs=0.02)
    assert abs(r.rise_db(2.0, 'measured') - predicted) < 1.0
    assert abs(r.rise_db(2.0, 'analytic') - predicted) < 0.05


def test_force_probe_applies_the_mean_force_and_reports_it_on_the_pads() -> None:
    probe = admittance.ForceProbe(np.array([10.0]), np.array([2.0]), np.array([0.0]))
    dt = 1e-3
    out = probe.step(dt, np.zeros(3), np.zeros(3), 0.0)
    exact = 2.0 * (1 - math.cos(10.0 * dt)) / (10.0 * dt)
    assert out.force_on_gripper[0] == pytest.approx(exact)
    assert out.tactile_force == (0.0, pytest.approx(2.0 * math.sin(10.0 * dt)))


def test_trajectories_track_well_in_travel_and_worse_in_z3_near_the_board() -> None:
    run = trajectories.simulate(trajectories.QUICK_MOVES)
    e = run.errors()
    assert max(e['all']['max_mm']) < 2.0, e
    assert e['near_board']['rms_mm'][2] > 2.0 * e['away_from_board']['rms_mm'][2], e
    assert e['near_board']['rms_mm'][2] > e['near_board']['rms_mm'][0], e
    placed = run.placements[-1]
    assert placed['error_mm'] is not None and placed['error_mm'] < 1.0, placed
    assert not placed['held_at_end']


def test_cli_writes_the_grasp_json_and_the_figures(tmp_path, capsys) -> None:
    assert cli.main(['grasp', '--quick', '--out', str(tmp_path)]) == 0
    summary = json.loads((tmp_path / 'grasp.json').read_text())
    final = summary['block_displacement_mm']
    assert set(final) == {'0', '2'}
    # The acceptance criterion, on the JSON: k* = 0 ends 3-5 mm away, k* = 2 below 1 mm.
    assert 3.0 <= final['0'] <= 5.0 and final['2'] < 1.0, final
    for name in ('grasp_fig6.png', 'grasp_fig7.png', 'grasp_contact_force.png'):
        assert (tmp_path / name).stat().st_size > 10000
    assert 'k* = 0' in capsys.readouterr().out
