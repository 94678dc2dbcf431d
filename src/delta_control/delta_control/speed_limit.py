"""Speed limit for transient contact with a person, ISO/TS 15066 Annex A (ROS-free).

ISO/TS 15066:2016 Annex A models a transient contact (the robot hits a body region that is
free to move away) as the transfer of the relative kinetic energy into the region's
spring: 1/2 mu v^2 = 1/2 F^2 / k, so the peak force is F = v sqrt(mu k) and the largest
relative speed that keeps it at F_max is

    v_max = F_max / sqrt(mu k),    mu = (1 / m_H + 1 / m_R)^-1,

with m_H the region's effective mass, k its effective spring constant and m_R the
robot's effective mass. The standard takes m_R = M / 2 + m_L (half the moving mass plus
the payload); here m_R is the model's own effective mass along the travel direction u,
m_R = 1 / (u^T Lambda^-1 u), Lambda = Jc^-T M_y Jc^-1 the task-space inertia at the
gripper (control.task_space_inertia), plus the payload. That is the inertia a short hit
meets: the impedance gains add nothing within the few milliseconds of the impact.

A clamped region (a finger lying on the board) cannot recoil: m_H -> infinity, mu = m_R,
the same energy balance's limit case (ours, not a formula of the standard):
v_max = F_max / sqrt(m_R k) for the approach towards the board. human_present_speeds
takes the smallest of each over the poses and directions a move uses.
Source of the numbers: ISO/TS 15066:2016 Annex A, hand and fingers: m_H = 0.6 kg,
k = 75 N/mm; docs/finger_safety.md compares this with the simulated collision.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

from delta_control import kinematics as kin
from delta_control.control import task_space_inertia
from delta_control.errors import ParameterError
from delta_control.model import DeltaParams

__all__ = ['BodyRegion', 'CHILD_CLAMPED_FORCE_N', 'CHILD_TRANSIENT_FORCE_N',
           'clamped_speed_limit', 'HumanPresentSpeeds', 'human_present_speeds',
           'ISO_TS_15066_HAND', 'TransientLimit', 'effective_mass', 'peak_transient_force',
           'reduced_mass', 'transient_speed_limit']


@dataclasses.dataclass(frozen=True)
class BodyRegion:
    """A body region's effective mass and spring constant (ISO/TS 15066 Annex A's model)."""

    name: str
    mass: float
    """Effective mass m_H (kg)."""
    stiffness: float
    """Effective spring constant k (N/m)."""

    def __post_init__(self) -> None:
        """Check that both are finite and positive."""
        for field in ('mass', 'stiffness'):
            value = getattr(self, field)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ParameterError(field, value, 'must be finite and > 0')


ISO_TS_15066_HAND = BodyRegion('hand and fingers', 0.6, 75.0e3)
"""ISO/TS 15066:2016 Annex A, hand and fingers: 0.6 kg, 75 N/mm."""

CHILD_CLAMPED_FORCE_N = 35.0
"""The project's target for a clamped (quasi-static) contact with a child's finger (N): a
quarter of ISO/TS 15066:2016 Annex A's 140 N for adults' hands and fingers."""
CHILD_TRANSIENT_FORCE_N = 70.0
"""The project's transient target (N): a quarter of the standard's 280 N (2 x 140 N)."""


@dataclasses.dataclass(frozen=True)
class TransientLimit:
    """The speed limit at one pose and direction, with the masses it comes from."""

    v_max: float
    """Largest relative speed keeping the transient force at force_max (m/s)."""
    force_max: float
    """Force limit used (N)."""
    robot_mass: float
    """Robot effective mass along the direction, payload included (kg)."""
    reduced_mass: float
    """mu = (1/m_H + 1/m_R)^-1 (kg)."""
    region: BodyRegion
    direction: tuple[float, float, float]
    """Unit travel direction (delta_base)."""


def _unit(u: Sequence[float]) -> np.ndarray:
    arr = np.asarray(u, dtype=np.float64)
    if arr.shape != (3,) or not np.isfinite(arr).all():
        raise ParameterError('direction', u, 'must be a finite 3-vector')
    norm = float(np.linalg.norm(arr))
    if norm <= 0.0:
        raise ParameterError('direction', u, 'must not be zero')
    return arr / norm


def effective_mass(position: Sequence[float], direction: Sequence[float],
                   params: DeltaParams | None = None, payload: float = 0.0) -> float:
    """Return the robot's effective mass 1 / (u^T Lambda^-1 u) + payload at a pose (kg).

    position: gripper centre (m, delta_base); raises kinematics' UnreachableError if it
    cannot be reached, ParameterError for a bad direction or payload.
    """
    p = DeltaParams() if params is None else params
    u = _unit(direction)
    if not (math.isfinite(payload) and payload >= 0.0):
        raise ParameterError('payload', payload, 'must be finite and >= 0')
    q = kin.inverse_kinematics(np.asarray(position, dtype=np.float64), p)
    lam = task_space_inertia(q, p)
    return float(1.0 / (u @ np.linalg.solve(lam, u))) + float(payload)


def reduced_mass(m_h: float, m_r: float) -> float:
    """Return mu = (1/m_H + 1/m_R)^-1 (kg) of two positive masses."""
    for name, m in (('m_h', m_h), ('m_r', m_r)):
        if not (math.isfinite(m) and m > 0.0):
            raise ParameterError(name, m, 'must be finite and > 0')
    return 1.0 / (1.0 / m_h + 1.0 / m_r)


def peak_transient_force(speed: float, mu: float, stiffness: float) -> float:
    """Return F = v sqrt(mu k) (N): the standard's peak force of a hit at relative speed v."""
    return abs(speed) * math.sqrt(mu * stiffness)


def transient_speed_limit(position: Sequence[float], direction: Sequence[float],
                          force_max: float, region: BodyRegion = ISO_TS_15066_HAND,
                          params: DeltaParams | None = None,
                          payload: float = 0.0) -> TransientLimit:
    """Return v_max = F_max / sqrt(mu k) for a hit along direction at position."""
    return _speed_limit(position, direction, force_max, region, params, payload, False)


def clamped_speed_limit(position: Sequence[float], direction: Sequence[float],
                        force_max: float, region: BodyRegion = ISO_TS_15066_HAND,
                        params: DeltaParams | None = None,
                        payload: float = 0.0) -> TransientLimit:
    """Return v_max = F_max / sqrt(m_R k) for a region that cannot recoil (mu = m_R)."""
    return _speed_limit(position, direction, force_max, region, params, payload, True)


def _speed_limit(position: Sequence[float], direction: Sequence[float], force_max: float,
                 region: BodyRegion, params: DeltaParams | None, payload: float,
                 clamped: bool) -> TransientLimit:
    """Return v_max = F_max / sqrt(mu k); mu = m_R when clamped, else reduced with the region's."""
    if not (math.isfinite(force_max) and force_max > 0.0):
        raise ParameterError('force_max', force_max, 'must be finite and > 0')
    m_r = effective_mass(position, direction, params, payload)
    mu = m_r if clamped else reduced_mass(region.mass, m_r)
    u = _unit(direction)
    return TransientLimit(force_max / math.sqrt(mu * region.stiffness), float(force_max), m_r,
                          mu, region, (float(u[0]), float(u[1]), float(u[2])))


@dataclasses.dataclass(frozen=True)
class HumanPresentSpeeds:
    """Speed caps of a move while a person may reach into the workspace (m/s)."""

    travel: float
    """Horizontal travel: the smallest transient limit over the travel poses, x and y."""
    approach: float
    """Down to the board: the smallest clamped limit over the grasp poses, along z."""
    travel_limit: TransientLimit
    """The pose and masses of the travel cap."""
    approach_limit: TransientLimit
    """The pose and masses of the approach cap."""


def human_present_speeds(travel_points: Sequence[Sequence[float]],
                         approach_points: Sequence[Sequence[float]],
                         transient_force: float, clamped_force: float,
                         region: BodyRegion = ISO_TS_15066_HAND,
                         params: DeltaParams | None = None,
                         payload: float = 0.0) -> HumanPresentSpeeds:
    """Return the travel and approach caps over the given gripper poses (m, delta_base).

    travel_points: poses at the travel height (hit along x and along y, transient);
    approach_points: grasp poses (pressing down along z onto a clamped region). ValueError
    when either list is empty.
    """
    if len(travel_points) == 0 or len(approach_points) == 0:
        raise ValueError('human_present_speeds needs at least one travel and one approach '
                         'point')
    travel = min((transient_speed_limit(p, u, transient_force, region, params, payload)
                  for p in travel_points for u in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0))),
                 key=lambda lim: lim.v_max)
    approach = min((clamped_speed_limit(p, (0.0, 0.0, 1.0), clamped_force, region, params,
                                        payload) for p in approach_points),
                   key=lambda lim: lim.v_max)
    return HumanPresentSpeeds(travel.v_max, approach.v_max, travel, approach)
