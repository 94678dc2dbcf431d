"""experiments.blend_methods: the clothoid blend it compares with is right (no ROS)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from delta_bringup.experiments import blend_methods as bm
from delta_control import trajectory as tr


@pytest.mark.parametrize('turn_deg', [10.0, 60.0, 90.0, 150.0])
def test_the_clothoid_pair_turns_by_its_angle_and_its_tangents_meet_at_w(turn_deg: float
                                                                          ) -> None:
    turn = math.radians(turn_deg)
    c = bm.clothoid_pair(turn)
    t_end = c['t'][-1]
    assert math.atan2(t_end[1], t_end[0]) == pytest.approx(turn, abs=1e-9)
    # Symmetric: the end is as far from where the tangents meet as the start.
    w = float(c['w'])
    corner = np.array([w, 0.0])
    assert np.linalg.norm(c['p'][-1] - corner) == pytest.approx(w, rel=1e-6)
    # Curvature: 0 at both ends, its integral the turn.
    assert c['kappa'][0] == 0.0 and c['kappa'][-1] == pytest.approx(0.0, abs=1e-12)
    assert np.trapezoid(c['kappa'], c['s']) == pytest.approx(turn, rel=1e-6)


def test_the_clothoid_corner_keeps_the_limits_it_was_given() -> None:
    u1, u2 = np.array([0.0, 0.0, -1.0]), np.array([0.0, -1.0, 0.0])
    limits = tr.SegmentLimits(1.0, 10.0, 300.0).per_axis()
    length, speed = bm.clothoid_corner(u1, u2, 0.02, limits)
    c = bm.clothoid_pair(math.pi / 2)
    kappa, dkappa = c['kappa'] / length, c['dkappa'] / length ** 2
    e2 = u2
    t3 = np.outer(c['t'][:, 0], u1) + np.outer(c['t'][:, 1], e2)
    n3 = np.outer(c['n'][:, 0], u1) + np.outer(c['n'][:, 1], e2)
    acc = speed ** 2 * kappa[:, None] * n3
    jerk = speed ** 3 * (dkappa[:, None] * n3 - (kappa ** 2)[:, None] * t3)
    assert np.max(np.abs(speed * t3)) <= 1.0 + 1e-9
    assert np.max(np.abs(acc)) <= 10.0 * (1 + 1e-9)
    assert np.max(np.abs(jerk)) <= 300.0 * (1 + 1e-9)
    # One of them is the bound (the highest speed).
    assert max(np.max(np.abs(acc)) / 10.0, np.max(np.abs(jerk)) / 300.0) == pytest.approx(1.0)


def test_on_the_chess_corners_the_overlap_beats_the_clothoid_and_rest_to_rest() -> None:
    home, waypoints = bm.chess_quiet_move()
    overlap = tr.plan_path(home, waypoints, tr.TRAVEL_LIMITS)
    rest = tr.plan_path(home, [tr.Waypoint(w.position, w.limits, w.action) for w in waypoints],
                        tr.TRAVEL_LIMITS)
    motion = [p.duration - sum(s.action.duration_s for s in p.segments) for p in (overlap, rest)]
    clothoid = bm.clothoid_path_time(home, waypoints)
    assert motion[0] < clothoid < motion[1]
    # ruckig between the overlap blend's two end states is no faster, and stays close.
    for k, seg in enumerate(overlap.segments):
        if seg.blend_s > 0.0:
            r = bm.ruckig_corner(overlap, k)
            assert r['ruckig_s'] >= r['overlap_s'] - 2e-3
