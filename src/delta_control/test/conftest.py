"""Shared fixtures for the delta_control tests (no ROS import)."""

from __future__ import annotations

from typing import Callable

import numpy as np
from numpy.typing import NDArray
import pytest

from delta_control import kinematics as kin
from delta_control.model import DeltaParams


@pytest.fixture(scope='session')
def params() -> DeltaParams:
    """Return the default parameters of docs/model.md."""
    return DeltaParams()


def random_points(n: int, seed: int = 0) -> NDArray[np.float64]:
    """Return n random gripper positions (m, delta_base, z down) well inside the workspace."""
    rng = np.random.default_rng(seed)
    pts = np.column_stack([rng.uniform(-0.12, 0.12, n), rng.uniform(-0.12, 0.12, n),
                           rng.uniform(0.36, 0.56, n)])
    return pts


def random_states(n: int, seed: int = 0, speed: float = 3.0
                  ) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """Return n random consistent states (q on h = 0, v = T ydot) with |ydot| <= speed."""
    p = DeltaParams()
    rng = np.random.default_rng(seed + 1000)
    states = []
    for point in random_points(n, seed):
        q = kin.inverse_kinematics(point, p)
        ydot = rng.uniform(-speed, speed, 3)
        v = kin.velocity_map(q, p) @ ydot
        states.append((q, v))
    return states


PointFactory = Callable[..., NDArray[np.float64]]
StateFactory = Callable[..., list[tuple[NDArray[np.float64], NDArray[np.float64]]]]


@pytest.fixture(scope='session')
def make_points() -> PointFactory:
    """Return the random_points factory."""
    return random_points


@pytest.fixture(scope='session')
def make_states() -> StateFactory:
    """Return the random_states factory."""
    return random_states
