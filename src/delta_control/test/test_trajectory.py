"""Tests of the ROS-free trajectory layer: geometry, continuity, limits, timing, errors.

One module though over 800 lines: it tests one module (delta_control.trajectory), section by
section in that module's order, with the shared paths and limits at the top.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
import time
from typing import Iterator

import numpy as np
import pytest
import ruckig

from delta_control.errors import DeltaControlError, SingularityError, UnreachableError
from delta_control.trajectory import (
    APPROACH_LIMITS,
    check_path,
    GainProfile,
    GripperAction,
    GripperCommand,
    Path,
    PathError,
    pick_and_place_path,
    plan_path,
    PlannedPath,
    SegmentLimits,
    stop_trajectory,
    TRAVEL_LIMITS,
    Waypoint,
)

DT = 1e-4
"""Sampling step (s) of the fine checks."""

LIMITS = SegmentLimits(v_max=1.0, a_max=10.0, j_max=200.0)
PER_AXIS = SegmentLimits(v_max=(1.0, 0.5, 0.8), a_max=(10.0, 100.0, 6.0),
                         j_max=(200.0, 20000.0, 300.0))


def random_point(rng: np.random.Generator) -> np.ndarray:
    """Return a point in a small delta robot's workspace (m, delta_base, z down)."""
    return np.array([rng.uniform(-0.15, 0.15), rng.uniform(-0.15, 0.15),
                     rng.uniform(0.30, 0.50)])


def fine_samples(path: PlannedPath, dt: float = DT, margin: float = 0.01
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Sample the path every dt from slightly before 0 to slightly after the end."""
    times = np.arange(-margin, path.duration + margin, dt)
    r, rd, rdd, idx = path.sample_many(times)
    return times, r, rd, rdd, idx


def one_dof_duration(distance: float, v: float, a: float, j: float) -> float:
    """Return ruckig's 1-DoF minimum time from rest to rest over ``distance``."""
    otg = ruckig.Ruckig(1)
    inp = ruckig.InputParameter(1)
    traj = ruckig.Trajectory(1)
    inp.current_position = [0.0]
    inp.target_position = [distance]
    inp.max_velocity = [v]
    inp.max_acceleration = [a]
    inp.max_jerk = [j]
    assert otg.calculate(inp, traj) in (ruckig.Result.Working, ruckig.Result.Finished)
    return float(traj.duration)


def segment_pairs(seed: int, n: int) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Yield n random (p0, p1) pairs, with a few special directions mixed in."""
    rng = np.random.default_rng(seed)
    for k in range(n):
        p0 = random_point(rng)
        p1 = random_point(rng)
        if k % 5 == 1:
            p1[1] = p0[1]  # one axis does not move
        elif k % 5 == 2:
            p1[:2] = p0[:2] + 1e-12  # nearly vertical: two axes move a picometre
        elif k % 5 == 3:
            p1[2] = p0[2]  # horizontal
        yield p0, p1


def assert_within_limits(path: PlannedPath, limits: SegmentLimits) -> None:
    """Check |ṙ|, |r̈| per axis and the finite-difference jerk against the limits."""
    v_max, a_max, j_max = limits.per_axis()
    _, _, rd, rdd, _ = fine_samples(path)
    assert np.all(np.abs(rd) <= v_max * (1 + 1e-9))
    assert np.all(np.abs(rdd) <= a_max * (1 + 1e-9))
    jerk = np.diff(rdd, axis=0) / DT  # the mean jerk over each step
    assert np.all(np.abs(jerk) <= j_max * (1 + 1e-6))


# ---------------------------------------------------------------- value objects


@pytest.mark.parametrize('field', ['v_max', 'a_max', 'j_max'])
@pytest.mark.parametrize('bad', [0.0, -1.0, math.nan, math.inf, (1.0, 0.0, 1.0),
                                 (1.0, 1.0), 'fast'])
def test_segment_limits_reject_bad_values_naming_the_field(field: str, bad: object) -> None:
    kwargs = {'v_max': 1.0, 'a_max': 10.0, 'j_max': 200.0, field: bad}
    with pytest.raises(ValueError, match=field):
        SegmentLimits(**kwargs)  # type: ignore[arg-type]


def test_segment_limits_per_axis_broadcasts_scalars() -> None:
    v, a, j = SegmentLimits(1.0, (1.0, 2.0, 3.0), 5).per_axis()
    assert v.tolist() == [1.0, 1.0, 1.0]
    assert a.tolist() == [1.0, 2.0, 3.0]
    assert j.tolist() == [5.0, 5.0, 5.0]


def test_waypoint_rejects_non_finite_or_wrong_shape() -> None:
    with pytest.raises(ValueError, match='finite'):
        Waypoint((0.0, math.nan, 0.4))
    with pytest.raises(ValueError, match='3-vector'):
        Waypoint((0.0, 0.4))  # type: ignore[arg-type]


def test_gripper_action_validation() -> None:
    with pytest.raises(ValueError, match='duration_s > 0'):
        GripperAction.wait(0.0)
    with pytest.raises(ValueError, match='no target'):
        GripperAction(GripperCommand.WAIT, 0.5, 1.0)
    with pytest.raises(ValueError, match='duration_s'):
        GripperAction.open(-0.1)
    with pytest.raises(ValueError, match='unknown'):
        GripperAction('explode', 0.1)  # type: ignore[arg-type]
    assert GripperAction('open', 0.2).command is GripperCommand.OPEN  # type: ignore[arg-type]


def test_gain_profile_validation() -> None:
    GainProfile(kp=(0.0, 0.0, 0.0), kv=(0.1, 2.0, 2.0), k_star=2.0)
    with pytest.raises(ValueError, match='kp'):
        GainProfile(kp=(-1.0, 0.0, 0.0), kv=(1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match='k_star'):
        GainProfile(kp=(1.0, 1.0, 1.0), kv=(1.0, 1.0, 1.0), k_star=math.nan)


# ---------------------------------------------------------------- geometry and timing


@pytest.mark.parametrize('limits', [LIMITS, PER_AXIS], ids=['scalar', 'per_axis'])
def test_every_sample_lies_on_the_line_between_waypoints(limits: SegmentLimits) -> None:
    for p0, p1 in segment_pairs(seed=1, n=40):
        path = plan_path(p0, [p1], limits)
        _, r, _, _, _ = fine_samples(path, dt=5e-4)
        d = p1 - p0
        rel = r - p0
        s = rel @ d / (d @ d)
        off = np.linalg.norm(rel - np.outer(s, d), axis=1)
        assert off.max() < 1e-9, (p0, p1, off.max())
        # ... and it moves monotonically from p0 to p1 without overshoot.
        assert np.all(np.diff(s) >= -1e-12)
        assert s.min() >= -1e-12 and s.max() <= 1.0 + 1e-12


def test_per_axis_limits_stay_straight_where_plain_phase_sync_would_not() -> None:
    # With these raw per-axis limits ruckig's Phase synchronisation falls back to Time
    # synchronisation (y would need 0.9 m/s against its 0.5 m/s) and leaves the line.
    p0, p1 = np.zeros(3), np.array([0.1, 0.09, 0.0])
    path = plan_path(p0, [p1], SegmentLimits((1.0, 0.5, 1.0), (10.0, 100.0, 10.0),
                                             (200.0, 2e4, 200.0)))
    _, r, _, _, _ = fine_samples(path)
    assert np.max(np.abs(r[:, 1] - 0.9 * r[:, 0])) < 1e-9


def test_duration_equals_one_dof_minimum_time_of_the_longest_axis() -> None:
    for p0, p1 in segment_pairs(seed=2, n=40):
        d = np.abs(p1 - p0)
        path = plan_path(p0, [p1], LIMITS)
        expected = one_dof_duration(float(d.max()), 1.0, 10.0, 200.0)
        assert abs(path.duration - expected) < 1e-6, (p0, p1)


def test_duration_with_per_axis_limits_is_minimum_time_along_the_line() -> None:
    v, a, j = PER_AXIS.per_axis()
    for p0, p1 in segment_pairs(seed=3, n=40):
        d = p1 - p0
        length = float(np.linalg.norm(d))
        u = np.abs(d) / length
        moving = u > 0
        # The straight line p0 + u s obeys |ẋ_i| <= v_i iff ṡ <= v_i / |u_i|, etc.
        expected = one_dof_duration(length, float(np.min(v[moving] / u[moving])),
                                    float(np.min(a[moving] / u[moving])),
                                    float(np.min(j[moving] / u[moving])))
        path = plan_path(p0, [p1], PER_AXIS)
        assert abs(path.duration - expected) < 1e-6, (p0, p1)
        # No axis can be faster than its own 1-DoF minimum time.
        for axis in range(3):
            lower = one_dof_duration(abs(float(d[axis])), v[axis], a[axis], j[axis])
            assert path.duration >= lower - 1e-9


def multi_waypoint_path(seed: int) -> tuple[np.ndarray, list[Waypoint], PlannedPath]:
    """Plan a random path with mixed limits, a repeated point, a dwell and events."""
    rng = np.random.default_rng(seed)
    start = random_point(rng)
    pts = [random_point(rng) for _ in range(5)]
    waypoints = [
        Waypoint(tuple(pts[0])),
        Waypoint(tuple(pts[1]), limits=PER_AXIS, action=GripperAction.wait(0.1)),
        Waypoint(tuple(pts[1]), action=GripperAction.close_until_contact(0.2)),
        Waypoint(tuple(pts[2]), limits=SegmentLimits(0.3, 3.0, 50.0)),
        Waypoint(tuple(pts[3]), action=GripperAction.open(0.15, width_m=0.02)),
        Waypoint(tuple(pts[4])),
    ]
    return start, waypoints, plan_path(start, waypoints, LIMITS)


@pytest.mark.parametrize('seed', [10, 11, 12])
def test_reference_is_c2_everywhere_including_segment_boundaries(seed: int) -> None:
    _, _, path = multi_waypoint_path(seed)
    # Steps over the whole path (boundaries included) are bounded by the limits: r, ṙ
    # and r̈ are Lipschitz, so a jump in any of them at a boundary fails here.
    times, r, rd, rdd, _ = fine_samples(path)
    slack = 1e-12
    assert np.all(np.abs(np.diff(r, axis=0)) <= 1.0 * DT + slack)
    assert np.all(np.abs(np.diff(rd, axis=0)) <= 100.0 * DT + slack)  # largest a_max
    assert np.all(np.abs(np.diff(rdd, axis=0)) <= 20000.0 * DT + slack)  # largest j_max
    # Straddle every boundary with a tiny step.
    eps = 1e-9
    for seg in path.segments:
        for tb in (seg.start_s, seg.motion_end_s, seg.end_s):
            a, b = path.sample(tb - eps), path.sample(tb + eps)
            assert np.max(np.abs(a.r - b.r)) < 1e-9
            assert np.max(np.abs(a.rd - b.rd)) < 1e-6
            assert np.max(np.abs(a.rdd - b.rdd)) < 1e-4


@pytest.mark.parametrize('seed', [10, 11, 12])
def test_limits_respected_on_every_segment(seed: int) -> None:
    _, waypoints, path = multi_waypoint_path(seed)
    for seg in path.segments:
        v_max, a_max, j_max = seg.limits.per_axis()
        times = np.arange(seg.start_s, seg.end_s, DT)
        if times.size < 2:
            continue
        _, rd, rdd, _ = path.sample_many(times)
        assert np.all(np.abs(rd) <= v_max * (1 + 1e-9))
        assert np.all(np.abs(rdd) <= a_max * (1 + 1e-9))
        assert np.all(np.abs(np.diff(rdd, axis=0)) / DT <= j_max * (1 + 1e-6))
    assert_within_limits(plan_path(waypoints[0].position, [waypoints[1]], LIMITS), PER_AXIS)


@pytest.mark.parametrize('seed', [10, 11])
def test_finite_differences_of_r_match_rd_and_of_rd_match_rdd(seed: int) -> None:
    _, _, path = multi_waypoint_path(seed)
    h = 1e-5
    times = np.linspace(0.0, path.duration, 4001)
    r_p, rd_p, _, _ = path.sample_many(times + h)
    r_m, rd_m, _, _ = path.sample_many(times - h)
    _, rd, rdd, _ = path.sample_many(times)
    # Central difference errors: ≤ j h²/6 for r (r''' = jerk), ≤ j h/2 for ṙ (r̈ is
    # Lipschitz with constant j); j = 20000 m/s³ is the largest jerk bound used here.
    j = 20000.0
    assert np.max(np.abs((r_p - r_m) / (2 * h) - rd)) <= j * h * h / 6 + 1e-9
    assert np.max(np.abs((rd_p - rd_m) / (2 * h) - rdd)) <= j * h / 2 + 1e-7
    # And a wrong derivative would not pass: the velocity is far from zero somewhere.
    assert np.max(np.abs(rd)) > 0.1


@pytest.mark.parametrize('seed', [10, 11, 12])
def test_rest_at_each_waypoint_and_hold_during_actions(seed: int) -> None:
    start, waypoints, path = multi_waypoint_path(seed)
    assert len(path.segments) == len(waypoints)
    for seg, wp in zip(path.segments, waypoints):
        for t in (seg.motion_end_s, 0.5 * (seg.motion_end_s + seg.end_s), seg.end_s):
            s = path.sample(t)
            np.testing.assert_allclose(s.r, wp.position, rtol=0, atol=1e-12)
            np.testing.assert_allclose(s.rd, 0.0, rtol=0, atol=1e-9)
            np.testing.assert_allclose(s.rdd, 0.0, rtol=0, atol=1e-9)
        assert seg.end_s - seg.motion_end_s == pytest.approx(wp.action.duration_s, abs=1e-12)
    np.testing.assert_allclose(path.sample(0.0).r, start, rtol=0, atol=1e-15)


def test_sample_clamps_before_start_and_after_end() -> None:
    _, waypoints, path = multi_waypoint_path(10)
    before = path.sample(-1.0)
    np.testing.assert_array_equal(before.r, path.start)
    assert before.segment_index == 0 and not before.done
    after = path.sample(path.duration + 5.0)
    np.testing.assert_array_equal(after.r, waypoints[-1].position)
    assert after.done and after.segment_index == len(waypoints) - 1
    assert not np.any(after.rd) and not np.any(after.rdd)
    assert path.sample(path.duration).done
    assert not path.sample(path.duration - 1e-3).done
    with pytest.raises(ValueError):
        path.sample(math.nan)


def test_segment_index_and_schedule() -> None:
    _, waypoints, path = multi_waypoint_path(11)
    previous_end = 0.0
    for seg in path.segments:
        assert seg.start_s == pytest.approx(previous_end, abs=1e-12)
        assert seg.start_s <= seg.motion_end_s <= seg.end_s
        previous_end = seg.end_s
        if seg.end_s > seg.start_s:
            mid = 0.5 * (seg.start_s + seg.end_s)
            assert path.sample(mid).segment_index == seg.index
    assert path.duration == pytest.approx(previous_end)
    # Waypoint 2 repeats waypoint 1: no motion, only the close event.
    assert path.segments[2].motion_end_s == path.segments[2].start_s


def test_gripper_events_scheduled_when_at_rest() -> None:
    _, _, path = multi_waypoint_path(12)
    commands = [e.command for e in path.events]
    assert commands == [GripperCommand.WAIT, GripperCommand.CLOSE_UNTIL_CONTACT,
                        GripperCommand.OPEN]
    for event in path.events:
        seg = path.segments[event.segment_index]
        assert event.start_s == seg.motion_end_s and event.end_s == seg.end_s
        assert event.position == seg.end_position
    close = path.events[1]
    assert close.end_s - close.start_s == pytest.approx(0.2)
    assert path.events[2].target == 0.02


def test_gains_attach_to_their_segment() -> None:
    soft = GainProfile(kp=(100.0, 100.0, 25.0), kv=(20.0, 20.0, 10.0), k_star=2.0)
    path = plan_path((0.0, 0.0, 0.40), [Waypoint((0.05, 0.0, 0.40)),
                                        Waypoint((0.05, 0.0, 0.44), gains=soft)], LIMITS)
    assert path.gains_at(0.5 * path.segments[0].end_s) is None
    assert path.gains_at(path.segments[1].start_s + 1e-3) == soft
    assert path.segments[1].gains == soft


# ---------------------------------------------------------------- bad inputs


def test_nan_waypoint_is_named_by_index() -> None:
    with pytest.raises(PathError, match=r'waypoint 1 .*nan') as info:
        plan_path((0.0, 0.0, 0.4), [(0.1, 0.0, 0.4), (math.nan, 0.0, 0.4)], LIMITS)
    assert info.value.index == 1


def test_wrong_shape_waypoint_and_bad_start() -> None:
    with pytest.raises(PathError, match='waypoint 0') as info:
        plan_path((0.0, 0.0, 0.4), [(0.1, 0.0)], LIMITS)
    assert info.value.index == 0
    with pytest.raises(PathError, match='start'):
        plan_path((0.0, math.inf, 0.4), [(0.1, 0.0, 0.4)], LIMITS)
    with pytest.raises(PathError, match='no waypoints'):
        plan_path((0.0, 0.0, 0.4), [], LIMITS)


@pytest.mark.parametrize('bad', [0.0, -2.0])
def test_zero_or_negative_limits_rejected(bad: float) -> None:
    with pytest.raises(ValueError, match='a_max'):
        Waypoint((0.1, 0.0, 0.4), limits=SegmentLimits(1.0, bad, 200.0))
    # A limits object forced past its own validation is still caught by plan_path.
    forged = SegmentLimits(1.0, 10.0, 200.0)
    object.__setattr__(forged, 'j_max', bad)
    with pytest.raises(PathError, match=r'waypoint 1 .*j_max') as info:
        plan_path((0.0, 0.0, 0.4), [(0.1, 0.0, 0.4), Waypoint((0.2, 0.0, 0.4), forged)],
                  LIMITS)
    assert info.value.index == 1
    with pytest.raises(PathError, match='j_max'):
        plan_path((0.0, 0.0, 0.4), [(0.1, 0.0, 0.4)], forged)


def test_check_point_error_names_first_bad_waypoint_and_reason() -> None:
    def check_point(p: np.ndarray) -> None:
        if p[2] > 0.5:
            raise UnreachableError(p, 'below the workspace')

    waypoints = [(0.0, 0.0, 0.45), (0.1, 0.0, 0.45), (0.1, 0.0, 0.55), (0.0, 0.0, 0.6)]
    with pytest.raises(PathError) as info:
        plan_path((0.0, 0.0, 0.4), waypoints, LIMITS, check_point=check_point)
    message = str(info.value)
    assert info.value.index == 2
    assert 'waypoint 2 [0.1, 0.0, 0.55]' in message
    assert 'UnreachableError' in message and 'below the workspace' in message
    assert isinstance(info.value.__cause__, UnreachableError)
    assert info.value.position == (0.1, 0.0, 0.55)


def test_check_segment_gets_each_pair_in_order_and_its_error_is_named() -> None:
    seen = []

    def check_segment(p0: np.ndarray, p1: np.ndarray) -> None:
        seen.append((p0.tolist(), p1.tolist()))
        if p1[0] < -0.1:
            raise SingularityError('passes through a singular configuration')

    start = (0.0, 0.0, 0.4)
    good = [(0.1, 0.0, 0.4), (0.0, 0.1, 0.45)]
    plan_path(start, good, LIMITS, check_segment=check_segment)
    assert seen == [([0.0, 0.0, 0.4], [0.1, 0.0, 0.4]), ([0.1, 0.0, 0.4], [0.0, 0.1, 0.45])]
    with pytest.raises(PathError, match=r'waypoint 2 \[-0.2, 0.0, 0.4\].*singular') as info:
        plan_path(start, good + [(-0.2, 0.0, 0.4)], LIMITS, check_segment=check_segment)
    assert info.value.index == 2
    # The kinematics' SingularityError is no ValueError, and is still reported by index;
    # PathError itself is both a ValueError and a DeltaControlError.
    assert isinstance(info.value.__cause__, SingularityError)
    assert isinstance(info.value, ValueError) and isinstance(info.value, DeltaControlError)


def test_check_start_and_non_value_errors_propagate() -> None:
    def reject_all(p: np.ndarray) -> None:
        raise UnreachableError(p, 'nowhere')

    with pytest.raises(PathError, match='start') as info:
        plan_path((0.0, 0.0, 0.4), [(0.1, 0.0, 0.4)], LIMITS, check_point=reject_all)
    assert info.value.index is None

    def broken(p: np.ndarray) -> None:
        raise RuntimeError('bug in the checker')

    with pytest.raises(RuntimeError, match='bug'):
        plan_path((0.0, 0.0, 0.4), [(0.1, 0.0, 0.4)], LIMITS, check_point=broken)


# ---------------------------------------------------------------- stop


def test_stop_from_mid_segment_is_c2_straight_and_within_limits() -> None:
    p0, p1 = np.array([0.0, 0.0, 0.4]), np.array([0.12, -0.08, 0.46])
    path = plan_path(p0, [p1], LIMITS)
    for fraction in (0.1, 0.3, 0.5, 0.8):  # accelerating, cruising, braking
        s = path.sample(fraction * path.duration)
        stop = stop_trajectory(s.r, s.rd, s.rdd, LIMITS)
        first = stop.sample(0.0)
        np.testing.assert_allclose(first.r, s.r, atol=1e-15)
        np.testing.assert_allclose(first.rd, s.rd, atol=1e-12)
        np.testing.assert_allclose(first.rdd, s.rdd, atol=1e-9)
        end = stop.sample(stop.duration)
        assert end.done and not np.any(end.rd) and not np.any(end.rdd)
        last_motion = stop.sample(stop.duration - 1e-9)
        assert np.max(np.abs(last_motion.rd)) < 1e-9
        assert_within_limits(stop, LIMITS)
        _, r, _, _, _ = fine_samples(stop)
        d = p1 - p0
        rel = r - p0
        off = np.linalg.norm(rel - np.outer(rel @ d / (d @ d), d), axis=1)
        assert off.max() < 1e-9
        # It stops no later than the plan would have, and no farther than p1 allows
        # in time: a stop at full speed takes at least v/a_max.
        assert stop.duration <= path.duration * (1 - fraction) + 0.2
        assert stop.duration >= np.max(np.abs(s.rd)) / 10.0 - 1e-12


def stoppable_state(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Return a random (ṙ, r̈) within LIMITS from which a stop need not exceed v_max.

    An axis accelerating away from rest keeps speeding up while its acceleration ramps
    down at j_max: its speed peaks at |ṙ| + r̈²/(2 j_max), which must stay <= v_max.
    """
    while True:
        rd = rng.uniform(-1.0, 1.0, 3)
        rdd = rng.uniform(-10.0, 10.0, 3)
        outward = np.sign(rd) == np.sign(rdd)
        peak = np.abs(rd) + np.where(outward, rdd**2 / (2 * 200.0), 0.0)
        if np.all(peak <= 1.0):
            return rd, rdd


def test_stop_from_arbitrary_state_ends_at_rest_within_limits() -> None:
    rng = np.random.default_rng(5)
    for _ in range(40):
        rd, rdd = stoppable_state(rng)
        stop = stop_trajectory(random_point(rng), rd, rdd, LIMITS)
        assert stop.duration > 0.0
        first = stop.sample(0.0)
        np.testing.assert_allclose(first.rd, rd, atol=1e-12)
        np.testing.assert_allclose(first.rdd, rdd, atol=1e-9)
        end = stop.sample(stop.duration)
        assert not np.any(end.rd) and not np.any(end.rdd)
        assert np.max(np.abs(stop.sample(stop.duration - 1e-9).rd)) < 1e-9
        assert_within_limits(stop, LIMITS)


def test_stop_at_rest_is_immediate() -> None:
    stop = stop_trajectory((0.0, 0.0, 0.4), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), LIMITS)
    assert stop.duration == 0.0
    assert stop.sample(0.0).done
    np.testing.assert_array_equal(stop.sample(1.0).r, (0.0, 0.0, 0.4))
    with pytest.raises(PathError):
        stop_trajectory((0.0, 0.0, 0.4), (math.nan, 0.0, 0.0), (0.0, 0.0, 0.0), LIMITS)


# ---------------------------------------------------------------- demo path and cost


def test_pick_and_place_path_shape_and_plan() -> None:
    pick, place = np.array([0.05, 0.02, 0.45]), np.array([-0.08, 0.10, 0.45])
    waypoints = pick_and_place_path(pick, place, safe_height=0.04)
    above_pick, above_place = pick - [0, 0, 0.04], place - [0, 0, 0.04]
    expected = [above_pick, pick, pick, above_pick, above_place, place, place, above_place]
    for wp, p in zip(waypoints, expected, strict=True):
        np.testing.assert_allclose(wp.position, p, atol=1e-15)
    commands = [wp.action.command for wp in waypoints]
    assert commands[2] is GripperCommand.CLOSE_UNTIL_CONTACT
    assert commands[6] is GripperCommand.OPEN
    assert commands.count(GripperCommand.NONE) == 6
    assert waypoints[4].limits == TRAVEL_LIMITS and waypoints[5].limits == APPROACH_LIMITS
    assert [wp.blend_radius for wp in waypoints] == [0.01, 0, 0, 0.01, 0.01, 0, 0, 0.01]
    rest = plan_path((0.0, 0.0, 0.38), pick_and_place_path(pick, place, 0.04, blend_radius=0.0),
                     TRAVEL_LIMITS)
    assert 1.0 < rest.duration < 4.0
    # Rest to rest: the vertical approach and lift keep x, y fixed.
    for k in (1, 3, 5, 7):
        seg = rest.segments[k]
        r, _, _, _ = rest.sample_many(np.linspace(seg.start_s, seg.end_s, 50))
        assert np.max(np.abs(r[:, :2] - r[0, :2])) < 1e-12
    assert_within_limits(rest, TRAVEL_LIMITS)
    # Blended: no stop but at the grasp and the release (and the end), shorter, and off
    # the vertical lines only above three quarters of the safe height.
    path = plan_path((0.0, 0.0, 0.38), waypoints, TRAVEL_LIMITS)
    assert [s.stops for s in path.segments] == [False, True, True, False, False, True,
                                                True, True]
    assert path.duration < rest.duration - 0.1
    assert_within_limits(path, TRAVEL_LIMITS)
    times, r, _, _, _ = fine_samples(path)
    for p in (pick, place):
        off = np.hypot(r[:, 0] - p[0], r[:, 1] - p[1]) > 1e-12
        near = np.hypot(r[:, 0] - p[0], r[:, 1] - p[1]) < 0.01
        assert np.all(r[off & near, 2] <= p[2] - 0.75 * 0.04 + 1e-12)
    with pytest.raises(ValueError, match='safe_height'):
        pick_and_place_path(pick, place, safe_height=0.0)
    with pytest.raises(ValueError, match='blend_radius'):
        pick_and_place_path(pick, place, 0.04, blend_radius=-1.0)


def test_sample_is_cheap() -> None:
    _, _, path = multi_waypoint_path(10)
    times = np.linspace(0.0, path.duration, 2000).tolist()
    per_call = []
    for _ in range(5):
        begin = time.perf_counter()
        for t in times:
            path.sample(t)
        per_call.append((time.perf_counter() - begin) / len(times))
    cost_us = statistics.median(per_call) * 1e6
    print(f'PlannedPath.sample: {cost_us:.2f} us per call')
    assert cost_us < 100.0  # a few µs on the 2-core dev machine; generous for CI


def test_move_on_a_ruckig_profile_boundary_is_planned() -> None:
    # d = 2 a³/j² = 5 cm at 10 m/s², 200 m/s³ just reaches a_max: community ruckig 0.19
    # fails on such inputs ("error in step 1") unless the limits are nudged.
    for z0 in (0.30, 0.38, 0.41):
        p0, p1 = (0.0, 0.0, z0), (0.0, 0.0, z0 + 0.05)
        path = plan_path(p0, [p1], TRAVEL_LIMITS)
        assert path.duration == pytest.approx(4 * 10.0 / 200.0, abs=1e-6)  # T = 4 a/j
        assert_within_limits(path, TRAVEL_LIMITS)
        np.testing.assert_allclose(path.sample(path.duration).r, p1, atol=1e-12)


def test_ruckig_error_result_becomes_path_error(monkeypatch: pytest.MonkeyPatch) -> None:
    class FailingRuckig:
        def __init__(self, dofs: int) -> None:
            self.dofs = dofs

        def calculate(self, inp: object, traj: object) -> object:
            return ruckig.Result.ErrorExecutionTimeCalculation

    monkeypatch.setattr(ruckig, 'Ruckig', FailingRuckig)
    with pytest.raises(PathError, match=r'waypoint 0 .*ErrorExecutionTimeCalculation') as info:
        plan_path((0.0, 0.0, 0.4), [(0.1, 0.0, 0.4)], LIMITS)
    assert info.value.index == 0


def test_path_value_object_round_trip() -> None:
    start, waypoints, planned = multi_waypoint_path(12)
    path = Path(tuple(waypoints), tuple(start))
    again = path.plan(LIMITS)
    assert again.duration == planned.duration
    # The planned path reports the limits it used: the default where none was given.
    assert planned.path.waypoints[0].limits == LIMITS
    assert planned.path.waypoints[1] == waypoints[1]
    assert planned.path.start == path.start
    with pytest.raises(ValueError, match='Waypoint'):
        Path(((0.0, 0.0, 0.4),), (0.0, 0.0, 0.4))  # type: ignore[arg-type]


# ---------------------------------------------------------------- blends


def test_blend_radius_is_validated() -> None:
    assert Waypoint((0.0, 0.0, 0.4), blend_radius=0.01).blend_radius == 0.01
    for bad in (-0.001, math.nan, math.inf):
        with pytest.raises(ValueError, match='blend_radius must be finite and >= 0'):
            Waypoint((0.0, 0.0, 0.4), blend_radius=bad)
    for bad in (True, '0.01', None):
        with pytest.raises(ValueError, match='blend_radius must be a number'):
            Waypoint((0.0, 0.0, 0.4), blend_radius=bad)  # type: ignore[arg-type]
    bypassed = Waypoint((0.0, 0.0, 0.42))
    object.__setattr__(bypassed, 'blend_radius', -1.0)    # plan_path validates again
    with pytest.raises(PathError, match='waypoint 1 .*blend_radius'):
        plan_path((0.0, 0.0, 0.4), [(0.0, 0.0, 0.45), bypassed], LIMITS)


def test_line_motions_match_ruckig_at_time() -> None:
    # The planner evaluates ruckig's jerk phases itself (vectorised, and exact extrema of
    # two motions added up); that evaluation must be ruckig's own trajectory.
    rng = np.random.default_rng(5)
    for p0, p1 in segment_pairs(seed=6, n=12):
        path = plan_path(p0, [p1], PER_AXIS)
        motion = path._motions[0]
        assert motion is not None
        for tau in np.linspace(-0.01, motion.duration + 0.01, 101):
            p, v, a = motion._traj.at_time(min(max(tau, 0.0), motion.duration))
            s, sd, sdd, _ = motion.scalar(float(tau))
            assert abs(s - p[0]) < 1e-12 and abs(sd - v[0]) < 1e-10 and abs(sdd - a[0]) < 1e-8
        many = motion.many(np.linspace(0.0, motion.duration, 57))
        single = [motion.scalar(float(x)) for x in np.linspace(0.0, motion.duration, 57)]
        np.testing.assert_allclose(np.array(many[:3]).T, np.array(single)[:, :3], atol=1e-12)
    # A stop from outside the limits starts with ruckig's brake phases.
    for _ in range(10):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        stop = stop_trajectory((0.0, 0.0, 0.4), 2.5 * u, 30.0 * u, LIMITS)
        motion = stop._motions[0]
        assert motion is not None and motion._traj.profiles[0][0].brake.duration > 0.0
        for tau in np.linspace(0.0, motion.duration, 41):
            p, v, a = motion._traj.at_time(float(tau))
            s, sd, sdd, _ = motion.scalar(float(tau))
            assert abs(s - p[0]) < 1e-12 and abs(sd - v[0]) < 1e-9 and abs(sdd - a[0]) < 1e-7


def random_blended_path(seed: int, n: int = 8) -> tuple[np.ndarray, list[Waypoint]]:
    """Return a random start and waypoints with reversals, collinear points, short segments.

    Radii range from 0 to far more than half a segment; some waypoints carry a dwell.
    """
    rng = np.random.default_rng(seed)
    start = random_point(rng)
    pts = [start]
    waypoints = []
    for k in range(n):
        kind = k % 6 if k else 5
        prev = pts[-1]
        if kind == 0:                            # collinear, same way
            p = prev + (prev - pts[-2]) * rng.uniform(0.3, 1.5)
        elif kind == 1:                          # reversal
            p = pts[-2].copy()
        elif kind == 2:                          # a very short segment
            p = prev + rng.normal(0.0, 0.0005, 3)
        elif kind == 3:                          # a right angle
            d = prev - pts[-2]
            p = prev + np.cross(d, rng.normal(size=3)) * rng.uniform(1.0, 5.0)
        else:
            p = random_point(rng)
        p = np.clip(p, [-0.15, -0.15, 0.30], [0.15, 0.15, 0.50])
        radius = float(rng.choice([0.0, 0.003, 0.02, 0.08, 0.5]))
        action = GripperAction.wait(0.05) if rng.random() < 0.15 else GripperAction()
        limits = [LIMITS, PER_AXIS, SegmentLimits(0.5, 10.0, 300.0)][int(rng.integers(3))]
        waypoints.append(Waypoint(tuple(p), limits, action, blend_radius=radius))
        pts.append(p)
    return start, waypoints


def blend_windows(path: PlannedPath) -> list[tuple[float, float, int]]:
    """Return (start, end, waypoint index) of every blend: where two motions add up."""
    segs = path.segments
    return [(segs[k + 1].start_s, segs[k].motion_end_s, k) for k in range(len(segs) - 1)
            if segs[k].blend_s > 0.0]


@pytest.mark.parametrize('seed', range(40))
def test_random_blended_paths_keep_limits_tolerance_continuity_and_lines(seed: int) -> None:
    start, waypoints = random_blended_path(seed)
    seen: list[np.ndarray] = []
    path = plan_path(start, waypoints, LIMITS, check_points=seen.append)
    segs = path.segments
    windows = blend_windows(path)
    times, r, rd, rdd, idx = fine_samples(path, dt=2e-4)
    in_blend = np.zeros(times.size, dtype=bool)
    for t0, t1, k in windows:
        inside = (times >= t0) & (times < t1)
        in_blend |= inside
        wp = waypoints[k]
        assert wp.action.command is GripperCommand.NONE and wp.blend_radius > 0.0
        # Within the tolerance: on one of the two lines or within the radius of the
        # waypoint.
        corner = np.array(wp.position)
        lines = [(np.array(segs[k].start_position), corner),
                 (corner, np.array(waypoints[k + 1].position))]
        off = np.min([line_distance(r[inside], a, b) for a, b in lines], axis=0)
        near = np.linalg.norm(r[inside] - corner, axis=1) <= wp.blend_radius * (1 + 1e-9)
        assert np.all((off < 1e-9) | near), (k, wp.blend_radius)
        # The limits in force there: the larger of the two segments' on each axis.
        lim = [np.maximum(x, y) for x, y in zip(segs[k].limits.per_axis(),
                                                segs[k + 1].limits.per_axis())]
        assert np.all(np.abs(rd[inside]) <= lim[0] * (1 + 1e-9))
        assert np.all(np.abs(rdd[inside]) <= lim[1] * (1 + 1e-9))
    # Outside the blends: exactly on the segment, within its own limits.
    for seg in segs:
        own = ~in_blend & (idx == seg.index)
        a, b = np.array(seg.start_position), np.array(seg.end_position)
        assert np.all(line_distance(r[own], a, b) < 1e-12), seg.index
        v_max, a_max, _ = seg.limits.per_axis()
        assert np.all(np.abs(rd[own]) <= v_max * (1 + 1e-9))
        assert np.all(np.abs(rdd[own]) <= a_max * (1 + 1e-9))
    # C2 with bounded jerk: r, ṙ, r̈ Lipschitz over the whole path (20000 m/s³ is the
    # largest jerk bound used), the mean jerk of each step within the largest bound.
    assert np.all(np.abs(np.diff(rd, axis=0)) <= 100.0 * 2e-4 + 1e-12)
    assert np.all(np.abs(np.diff(rdd, axis=0)) <= 20000.0 * 2e-4 + 1e-9)
    assert np.all(np.abs(np.diff(r, axis=0)) <= 1.0 * 2e-4 + 1e-12)
    # Rest at the stops (actions, radius 0, the end), the action's time held there.
    for seg in segs:
        if seg.stops:
            s = path.sample(seg.motion_end_s)
            np.testing.assert_allclose(s.r, seg.end_position, atol=1e-12)
            assert not np.any(np.abs(s.rd) > 1e-9)
    # Every blend sample went to the workspace check, in one call per plan.
    assert len(seen) == (1 if windows else 0)
    check = check_path(path, 1e-4)
    assert max(check.limit_ratio) <= 1.0 + 1e-6 and check.blend_ratio <= 1.0 + 1e-6


def line_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Return the distances of points from the segment a-b."""
    d = b - a
    if not np.any(d):
        return np.linalg.norm(points - a, axis=1)
    s = np.clip((points - a) @ d / (d @ d), 0.0, 1.0)
    return np.linalg.norm(points - a - np.outer(s, d), axis=1)


def test_random_sets_include_the_hard_cases_and_blend_most_corners() -> None:
    # The random sets above do exercise what they claim: reversals, collinear points,
    # short segments and radii beyond half a segment, most of them blended. A corner
    # whose two jerks would add beyond the limit is blended with both segments' jerk
    # lowered, or not at all where that costs more than the blend saves.
    angles: dict[bool, list[float]] = {True: [], False: []}
    beyond_half = short = 0
    for seed in range(40):
        start, waypoints = random_blended_path(seed)
        path = plan_path(start, waypoints, LIMITS)
        for k, seg in enumerate(path.segments[:-1]):
            nxt = path.segments[k + 1]
            d1, d2 = (np.subtract(s.end_position, s.start_position) for s in (seg, nxt))
            l1, l2 = float(np.linalg.norm(d1)), float(np.linalg.norm(d2))
            eligible = (waypoints[k].blend_radius > 0.0 and min(l1, l2) > 0.0 and
                        waypoints[k].action.command is GripperCommand.NONE)
            assert eligible or seg.blend_s == 0.0, (seed, k)
            if not eligible:
                continue
            cos = float(np.clip(d1 @ d2 / (l1 * l2), -1.0, 1.0))
            angles[seg.blend_s > 0.0].append(math.degrees(math.acos(cos)))
            beyond_half += seg.blend_s > 0.0 and waypoints[k].blend_radius > 0.5 * min(l1, l2)
            short += seg.blend_s > 0.0 and min(l1, l2) < 0.002
    blended = np.array(angles[True])
    assert blended.size > 0.75 * (blended.size + len(angles[False])) and blended.size > 120
    assert np.sum(blended < 1.0) >= 3 and np.sum(blended > 179.0) >= 20     # collinear, back
    assert np.sum((blended > 10.0) & (blended < 170.0)) >= 50
    assert beyond_half >= 20 and short >= 10


def test_a_right_angle_blend_overlaps_by_the_time_of_the_last_radius() -> None:
    # z up 57 mm then x across 100 mm, the chess corner: with box limits the axes do not
    # add, so the overlap is the time the lift needs for its last r (the shorter).
    a, b = SegmentLimits(0.5, 10.0, 300.0), SegmentLimits(1.0, 10.0, 200.0)
    start, corner, end = (0.0, 0.0, 0.467), (0.0, 0.0, 0.41), (0.1, 0.0, 0.41)
    stop = plan_path(start, [Waypoint(corner, a), Waypoint(end, b)], b)
    for radius in (0.005, 0.01, 0.02):
        path = plan_path(start, [Waypoint(corner, a, blend_radius=radius), Waypoint(end, b)], b)
        lift, travel = path._motions
        last = lift.duration - lift.time_at(lift.length - radius)
        first = travel.time_at(radius)
        assert path.segments[0].blend_s == pytest.approx(min(last, first), abs=1e-12)
        assert path.duration == pytest.approx(stop.duration - min(last, first), abs=1e-9)
        # It leaves the vertical line exactly r below the corner and is r across on the
        # horizontal one when the lift ends (whichever side is shorter).
        t0, t1, _ = blend_windows(path)[0]
        gone_up = 0.467 - path.sample(t0).r[2]
        across = path.sample(t1).r[0]
        assert max(0.057 - gone_up, across) == pytest.approx(radius, rel=1e-9)


def test_gripper_actions_stop_whatever_the_radius() -> None:
    wps = [Waypoint((0.05, 0.0, 0.42), blend_radius=0.05),
           Waypoint((0.05, 0.05, 0.42), action=GripperAction.open(0.2, 0.02), blend_radius=0.05),
           Waypoint((0.0, 0.05, 0.45), blend_radius=0.05),
           Waypoint((0.0, 0.0, 0.45), action=GripperAction.close_until_contact(0.3),
                    blend_radius=0.05),
           Waypoint((0.0, 0.0, 0.40), blend_radius=0.05)]
    path = plan_path((0.0, 0.0, 0.42), wps, LIMITS)
    assert [s.stops for s in path.segments] == [False, True, False, True, True]
    assert path.runs() == [(0, 1), (2, 3), (4, 4)]
    for seg in path.segments:
        if seg.action.command is not GripperCommand.NONE:
            for t in np.linspace(seg.motion_end_s, seg.end_s, 7):
                s = path.sample(float(t))
                np.testing.assert_array_equal(s.r, seg.end_position)
                assert not np.any(s.rd) and not np.any(s.rdd)
            assert seg.blend_radius == 0.0
    # The last waypoint and one before a zero-length segment stop too.
    path = plan_path((0.0, 0.0, 0.42), [Waypoint((0.05, 0.0, 0.42), blend_radius=0.05),
                                        Waypoint((0.05, 0.0, 0.42), blend_radius=0.05),
                                        Waypoint((0.05, 0.05, 0.42), blend_radius=0.05)],
                     LIMITS)
    assert [s.stops for s in path.segments] == [True, True, True]


def test_blends_shorten_a_path_and_zero_keeps_rest_to_rest() -> None:
    start, waypoints = random_blended_path(3, n=10)
    flat = [dataclasses.replace(w, blend_radius=0.0) for w in waypoints]
    rest = plan_path(start, flat, LIMITS)
    blended = plan_path(start, waypoints, LIMITS)
    saved = sum(s.blend_s for s in blended.segments)
    busy = sum(s.end_s - s.start_s for s in blended.segments)
    assert blended.duration == pytest.approx(busy - saved, abs=1e-9)
    assert blended.duration < rest.duration - 0.05
    # Radius 0 everywhere: the same plan as before blends existed (rest to rest).
    for seg, (p0, p1) in zip(rest.segments, zip([start, *[w.position for w in flat]],
                                                [w.position for w in flat])):
        d = np.subtract(p1, p0)
        if np.any(d):
            length = float(np.linalg.norm(d))
            u = np.abs(d) / length
            v, a, j = (float(np.min(x[u > 0] / u[u > 0])) for x in seg.limits.per_axis())
            assert seg.motion_end_s - seg.start_s == pytest.approx(
                one_dof_duration(length, v, a, j), abs=1e-9)
        assert seg.stops


def test_check_path_finds_jumps_limit_violations_and_a_blend_out_of_tolerance() -> None:
    start, waypoints = random_blended_path(7)
    path = plan_path(start, waypoints, LIMITS)
    segs = list(path.segments)

    def rebuilt(new: list) -> PlannedPath:
        return PlannedPath(path.start, new, path._motions)

    # Limits lower than those planned with.
    k = next(i for i, s in enumerate(segs) if s.motion_end_s > s.start_s)
    slow = dataclasses.replace(segs[k], limits=SegmentLimits(0.01, 10.0, 200.0))
    with pytest.raises(PathError, match=rf'segment to waypoint {k} .*velocity'):
        check_path(rebuilt(segs[:k] + [slow] + segs[k + 1:]))
    # A blend tolerance smaller than the one planned with.
    def turn(i: int) -> float:
        d1 = np.subtract(segs[i].end_position, segs[i].start_position)
        d2 = np.subtract(segs[i + 1].end_position, segs[i].end_position)
        return float(np.linalg.norm(np.cross(d1, d2)) / (np.linalg.norm(d1) * np.linalg.norm(d2)))

    b = max((i for i, s in enumerate(segs[:-1]) if s.blend_s > 0.0 and turn(i) > 0.1),
            key=lambda i: segs[i].blend_s)
    tight = dataclasses.replace(segs[b], blend_radius=1e-4)
    with pytest.raises(PathError, match='leaves its tolerance'):
        check_path(rebuilt(segs[:b] + [tight] + segs[b + 1:]))
    # A motion that starts somewhere else: off its line and a jump.
    moved = dataclasses.replace(segs[k], start_position=tuple(
        np.add(segs[k].start_position, 1e-4)))
    with pytest.raises(PathError, match='off its straight segment|jumps'):
        check_path(rebuilt(segs[:k] + [moved] + segs[k + 1:]))
    # The workspace check of the blends: its error is named.
    def refuse(points: np.ndarray) -> None:
        raise UnreachableError(points[0], 'outside the test workspace')

    with pytest.raises(PathError, match='blend leaves the workspace.*outside the test'):
        plan_path(start, waypoints, LIMITS, check_points=refuse)
    with pytest.raises(PathError, match='period'):
        check_path(path, 0.0)
