"""Tests of the ISO/TS 15066 transient speed limit (delta_control.speed_limit)."""

import math

import numpy as np
import pytest

from delta_control import kinematics as kin
from delta_control.control import task_space_inertia
from delta_control.errors import ParameterError
from delta_control.model import DeltaParams
from delta_control.speed_limit import (
    BodyRegion,
    clamped_speed_limit,
    effective_mass,
    human_present_speeds,
    ISO_TS_15066_HAND,
    peak_transient_force,
    reduced_mass,
    transient_speed_limit,
)

P = (0.0175, 0.0, 0.458)
"""A travel pose over the board (m, delta_base, z down)."""


def test_hand_region_is_the_standards_numbers() -> None:
    assert ISO_TS_15066_HAND.mass == 0.6
    assert ISO_TS_15066_HAND.stiffness == 75.0e3


@pytest.mark.parametrize('u', [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0),
                               (1.0, 1.0, 0.0)])
def test_effective_mass_is_the_inertia_a_force_along_u_meets(u: tuple[float, ...]) -> None:
    params = DeltaParams()
    lam = task_space_inertia(kin.inverse_kinematics(np.array(P), params), params)
    unit = np.asarray(u) / np.linalg.norm(u)
    # A force F u accelerates the gripper by Lambda^-1 F u; along u that is F / m_u.
    acc_along_u = unit @ np.linalg.solve(lam, 10.0 * unit)
    m = effective_mass(P, u, params)
    assert m == pytest.approx(10.0 / acc_along_u, rel=1e-12)
    assert 0.3 < m < 3.0                      # the arm's ~0.85 kg, not a unit mix-up
    assert effective_mass(P, 3.0 * unit, params) == pytest.approx(m, rel=1e-12)
    assert effective_mass(P, u, params, payload=0.008) == pytest.approx(m + 0.008, rel=1e-12)


def test_speed_limit_inverts_the_energy_balance() -> None:
    lim = transient_speed_limit(P, (0.0, 1.0, 0.0), 70.0)
    mu = reduced_mass(0.6, lim.robot_mass)
    assert lim.reduced_mass == pytest.approx(mu)
    assert mu == pytest.approx(0.6 * lim.robot_mass / (0.6 + lim.robot_mass))
    assert lim.v_max == pytest.approx(70.0 / math.sqrt(mu * 75.0e3))
    assert peak_transient_force(lim.v_max, mu, 75.0e3) == pytest.approx(70.0)
    # The energy of the relative motion ends in the spring.
    assert 0.5 * mu * lim.v_max ** 2 == pytest.approx(0.5 * 70.0 ** 2 / 75.0e3)
    # Clamped (no recoil): mu = m_R, a lower limit.
    cl = clamped_speed_limit(P, (0.0, 1.0, 0.0), 70.0)
    assert cl.v_max == pytest.approx(70.0 / math.sqrt(lim.robot_mass * 75.0e3))
    assert cl.v_max < lim.v_max


def test_human_present_speeds_take_the_smallest_over_poses_and_directions() -> None:
    pts = [(x, y, 0.458) for x in (-0.05, 0.0, 0.05) for y in (-0.05, 0.05)]
    low = [(x, y, 0.518) for x, y, _ in pts]
    caps = human_present_speeds(pts, low, 70.0, 35.0)
    each = [transient_speed_limit(p, u, 70.0).v_max for p in pts
            for u in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0))]
    assert caps.travel == pytest.approx(min(each))
    assert caps.approach == pytest.approx(min(clamped_speed_limit(p, (0, 0, 1), 35.0).v_max
                                              for p in low))
    with pytest.raises(ValueError, match='at least one'):
        human_present_speeds([], low, 70.0, 35.0)


def test_bad_inputs_name_the_field() -> None:
    with pytest.raises(ParameterError, match='direction'):
        effective_mass(P, (0.0, 0.0, 0.0))
    with pytest.raises(ParameterError, match='force_max'):
        transient_speed_limit(P, (1.0, 0.0, 0.0), -1.0)
    with pytest.raises(ParameterError, match='payload'):
        effective_mass(P, (1.0, 0.0, 0.0), payload=-0.1)
    with pytest.raises(ParameterError, match='stiffness'):
        BodyRegion('x', 1.0, 0.0)
