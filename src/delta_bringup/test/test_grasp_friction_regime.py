"""The soft grasp (paper 3.1, Figs. 6-7): the mechanism behind the numbers (grasp's docstring).

Everything follows from Pi = mu_k m g delta / (m_x r4_dot^2): below 1 the block ends about
delta (1 - Pi) from its start, at or above 1 the drag gives the slide back (final ~0).
test_experiments.py checks the acceptance numbers; this file checks the model behind them,
and that the result is a threshold in Pi (the former mu_k = 0.35 gives Pi = 1.06 and ~0).
"""

import dataclasses

import pytest

from delta_bringup.experiments import admittance, grasp
from delta_hw import world as world_mod


@pytest.fixture(scope='module')
def grasps():
    """Return the default grasp run with k* = 0 and k* = 2."""
    base = grasp.GraspSettings()
    return {k: grasp.simulate_grasp(dataclasses.replace(base, k_star=k)) for k in (0.0, 2.0)}


def _numbers(run):
    s = run.settings
    wp = s.world_params
    m_x = admittance.effective_mass(s.start_position)
    a = wp.mu_kinetic * world_mod.JENGA_BLOCK.mass * wp.g / m_x
    return m_x, a, 0.5 * s.closing_speed, s.delta_m


def test_grasp_without_tactile_feedback_ends_the_block_delta_1_minus_pi_away(grasps) -> None:
    """Paper Fig. 7: ~4 mm with k* = 0. The model: delta (1 - Pi), Pi = a delta / r4_dot^2."""
    run = grasps[0.0]
    s0 = run.summary()
    m_x, a, r4_dot, delta = _numbers(run)
    pi = a * delta / r4_dot ** 2
    assert s0['pi'] == pytest.approx(pi) and 0.5 < pi < 0.7, pi
    # The acceptance criterion, and the mechanism's prediction for it (3.92 mm).
    assert 3.0 <= s0['block_displacement_mm'] <= 5.0, s0
    assert -s0['block_shift_x_mm'] == pytest.approx(1e3 * delta * (1 - pi), abs=0.4), s0
    # The second pad arrives before the robot has caught up: it moves at a t2, t2 =
    # delta / r4_dot, and the block has slid delta (1 - Pi / 2) by then.
    assert s0['robot_speed_at_second_contact_mm_s'] == pytest.approx(
        1e3 * a * delta / r4_dot, rel=0.1), s0
    assert s0['robot_speed_at_second_contact_mm_s'] < 0.7e3 * r4_dot
    assert s0['block_slide_toward_centre_mm'] == pytest.approx(
        1e3 * delta * (1 - pi / 2), rel=0.05), s0
    # Then the block's table friction stops the robot's momentum: drag v^2 / (2 a).
    drag = s0['block_shift_x_mm'] - s0['block_shift_at_second_contact_mm']
    v = 1e-3 * s0['robot_speed_at_second_contact_mm_s']
    assert drag == pytest.approx(1e3 * v ** 2 / (2 * a), rel=0.15), s0


def test_grasp_tactile_feedback_moves_pi_past_1_and_ends_within_1_mm(grasps) -> None:
    """Paper Fig. 7: < 1 mm with k* = 2: the robot yields (1 + k* m_x) times faster."""
    s0, s2 = grasps[0.0].summary(), grasps[2.0].summary()
    m_x, a, r4_dot, delta = _numbers(grasps[2.0])
    assert s2['pi'] == pytest.approx(s0['pi'] * (1 + 2.0 * m_x)) and s2['pi'] > 1.0
    assert s2['block_displacement_mm'] < 1.0, s2
    assert abs(s2['block_shift_x_mm']) < 0.3, s2      # tactile noise phase: +-0.06 mm
    # The robot catches up with the finger before the second pad arrives ...
    assert s2['robot_speed_at_second_contact_mm_s'] == pytest.approx(1e3 * r4_dot, rel=0.05)
    # ... after a slide m_x r4_dot^2 / (2 mu_k m g (1 + k* m_x)), lengthened by the lag
    # of the two 100 rad/s filters (pad sensor, controller); not small (Fig. 7 shows ends).
    slide = r4_dot ** 2 / (2 * a * (1 + 2.0 * m_x))
    assert 1e3 * slide < s2['block_slide_toward_centre_mm'] < 1.25e3 * slide, s2


def test_both_grasps_end_held_on_the_table_with_the_drive_force(grasps) -> None:
    """Squeezed on the table by kv4 r4_dot on each pad, the robot at rest."""
    for run in grasps.values():
        s = run.summary()
        assert s['held'] and not s['carried'] and s['settled'], s
        f1, f2 = s['final_force_n']
        assert f1 == pytest.approx(s['final_force_predicted_n'], rel=0.02)
        assert f2 == pytest.approx(s['final_force_predicted_n'], rel=0.02)
        assert s['final_force_predicted_n'] == pytest.approx(5.0)     # kv4 r4_dot


@pytest.mark.parametrize('change, pi, final_mm, tolerance_mm', [
    ({'mu_kinetic': 0.35}, 1.06, 0.13, 0.3),    # the former, unsourced mu_k: Pi >= 1
    ({'closing_speed': 0.04}, 0.95, 1.05, 0.4),  # 40 mm/s: just below 1, about 1 mm
])
def test_grasp_k0_result_is_a_threshold_in_pi(change, pi, final_mm, tolerance_mm) -> None:
    """Near or past Pi = 1 the k* = 0 grasp gives its slide back: not the paper's 4 mm."""
    base = grasp.GraspSettings()
    if 'mu_kinetic' in change:
        settings = dataclasses.replace(base, world=dataclasses.replace(
            base.world_params, mu_kinetic=change['mu_kinetic']))
    else:
        settings = dataclasses.replace(base, **change)
    s = grasp.simulate_grasp(settings).summary()
    assert s['pi'] == pytest.approx(pi, abs=0.02), s
    assert s['block_displacement_mm'] == pytest.approx(final_mm, abs=tolerance_mm), s
    assert s['block_slide_toward_centre_mm'] > 4.0, s      # the slide itself is large
