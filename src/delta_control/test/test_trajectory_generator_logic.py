"""Tests of generator_core, trajectory_generator's ROS-free logic (nothing here imports ROS).

Validation, segment plans, points, gains, stop, progress and statistics.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from delta_control import kinematics as kin
from delta_control.control import GainSchedule
from delta_control.errors import ParameterError, UnreachableError
from delta_control.generator_core import (
    ErrorStats,
    GainPlan,
    GainsRequest,
    goal_key,
    goal_key_of,
    GoalLimits,
    GoalRejectedError,
    GRIPPER_CLOSE_UNTIL_CONTACT,
    GRIPPER_OPEN,
    GRIPPER_OPEN_PASSING,
    GRIPPER_WAIT,
    open_complete,
    open_time,
    PassingOpen,
    path_progress,
    plan_run,
    plan_segment,
    point_times,
    reach_check,
    requests_from_msgs,
    run_of,
    schedule_from,
    segment_arrays,
    stop_arrays,
    validate_goal,
    WaypointRequest,
)
from delta_control.loop import OPEN_DEADBAND, ReferenceTrack
from delta_control.model import DeltaParams
from delta_control.trajectory import (
    GainProfile,
    GripperAction,
    GripperCommand,
    PathError,
    plan_path,
    SegmentLimits,
    Waypoint,
)

PERIOD = 1.0 / 1100.0
LIMITS = GoalLimits(1.0, 10.0, 200.0, 2.0, 20.0, 500.0, 0.08)
START = (0.0, 0.0, 0.45)
PARAMS = DeltaParams()


def wp(x: float, y: float, z: float, **kw: object) -> WaypointRequest:
    return WaypointRequest((x, y, z), **kw)  # type: ignore[arg-type]


def rejected(requests: list[WaypointRequest], start: tuple = START) -> GoalRejectedError:
    with pytest.raises(GoalRejectedError) as info:
        validate_goal(start, requests, LIMITS, PARAMS)
    return info.value


def distance_from_line(points: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    d = (p1 - p0) / np.linalg.norm(p1 - p0)
    rel = points - p0
    return np.linalg.norm(rel - np.outer(rel @ d, d), axis=1)


# --- validation ---------------------------------------------------------------------------

def test_valid_goal_resolves_zero_limits_to_the_defaults_and_keeps_explicit_ones() -> None:
    goal = validate_goal(START, [wp(0.05, 0.0, 0.45),
                                 wp(0.05, 0.0, 0.50, max_velocity=0.25, max_acceleration=4.0,
                                    max_jerk=100.0)], LIMITS, PARAMS)
    assert goal.waypoints[0].limits == SegmentLimits(1.0, 10.0, 200.0)
    assert goal.waypoints[1].limits == SegmentLimits(0.25, 4.0, 100.0)
    assert len(goal.plan.segments) == 2
    assert goal.plan.end == (0.05, 0.0, 0.50)
    # The plan starts where the controller's reference is.
    assert goal.plan.segments[0].start_position == START


@pytest.mark.parametrize('bad, words', [
    (wp(math.nan, 0.0, 0.45), 'position is not a finite'),
    (wp(0.0, 0.0, 0.45, max_velocity=math.nan), 'max_velocity nan is not finite'),
    (wp(0.0, 0.0, 0.45, max_jerk=math.inf), 'max_jerk inf is not finite'),
    (wp(0.0, 0.0, 0.45, max_acceleration=-1.0), 'must be > 0 (or 0 for the default'),
    (wp(0.0, 0.0, 0.45, max_velocity=2.5), 'exceeds the maximum 2.0'),
    (wp(0.0, 0.0, 0.45, gripper_action=7), 'unknown gripper_action 7'),
    (wp(0.0, 0.0, 0.45, gripper_action=GRIPPER_WAIT), 'wait needs gripper_duration > 0'),
    (wp(0.0, 0.0, 0.45, gripper_action=GRIPPER_OPEN, gripper_target=0.2), 'open target'),
    (wp(0.0, 0.0, 0.45, gripper_action=GRIPPER_OPEN, gripper_target=0.0), 'open target'),
    (wp(0.0, 0.0, 0.45, gripper_action=GRIPPER_CLOSE_UNTIL_CONTACT, gripper_duration=-1.0),
     'gripper_duration -1.0 must be >= 0'),
    (wp(0.0, 0.0, 0.45, gains=GainsRequest((1.0, -1.0, 1.0), (1.0, 1.0, 1.0))), 'bad gains'),
    (wp(0.0, 0.0, 0.45, gains=GainsRequest((1.0, 1.0), (1.0, 1.0, 1.0))), '3 kp and 3 kv'),
    (wp(0.0, 0.0, 0.70), 'is unreachable'),
    (wp(0.0, 0.0, 0.45, blend_radius=-0.001), 'blend_radius -0.001 must be in [0, 0.1] m'),
    (wp(0.0, 0.0, 0.45, blend_radius=math.inf), 'blend_radius inf must be in'),
    (wp(0.0, 0.0, 0.45, blend_radius=0.2), 'blend_radius 0.2 must be in [0, 0.1] m'),
])
def test_first_bad_waypoint_is_named_with_the_reason(bad: WaypointRequest, words: str) -> None:
    # Waypoint 1 is bad, waypoint 2 is bad too (unreachable): the first one is reported.
    error = rejected([wp(0.02, 0.0, 0.45), bad, wp(0.0, 0.0, 0.80)])
    assert error.index == 1
    assert 'waypoint 1' in str(error) and words in str(error), str(error)


def test_zero_limits_mean_default_not_rejection() -> None:
    goal = validate_goal(START, [wp(0.05, 0.0, 0.45, max_velocity=0.0, max_acceleration=0.0,
                                    max_jerk=0.0)], LIMITS, PARAMS)
    assert goal.waypoints[0].limits == LIMITS.default


def test_a_segment_that_leaves_the_workspace_is_rejected_though_its_ends_are_reachable() -> None:
    # Both ends inside the servo hard-stop margins; the straight line between them is not.
    start = (0.153, 0.083, 0.337)
    end = (0.072, -0.174, 0.369)
    assert kin.is_reachable(start, PARAMS) and kin.is_reachable(end, PARAMS)
    error = rejected([wp(*end)], start=start)
    assert error.index == 0 and 'segment to waypoint 0' in str(error)
    assert 'leaves the workspace' in str(error)


def test_unreachable_start_and_empty_goal_are_rejected_without_an_index() -> None:
    error = rejected([wp(0.0, 0.0, 0.45)], start=(0.0, 0.0, 0.70))
    assert error.index is None and 'current reference' in str(error)
    with pytest.raises(GoalRejectedError, match='no waypoints'):
        validate_goal(START, [], LIMITS, PARAMS)


def test_goal_limits_refuse_defaults_above_the_maxima() -> None:
    with pytest.raises(ParameterError, match='default_max_velocity'):
        GoalLimits(3.0, 10.0, 200.0, 2.0, 20.0, 500.0)
    with pytest.raises(ParameterError, match='max_jerk'):
        GoalLimits(1.0, 10.0, 200.0, 2.0, 20.0, 0.0)


def test_gripper_actions_get_nominal_durations_in_the_plan() -> None:
    goal = validate_goal(START, [
        wp(0.0, 0.0, 0.45, gripper_action=GRIPPER_OPEN, gripper_target=0.05),
        wp(0.0, 0.0, 0.45, gripper_action=GRIPPER_CLOSE_UNTIL_CONTACT, gripper_duration=3.0),
        wp(0.0, 0.0, 0.45, gripper_action=GRIPPER_WAIT, gripper_duration=0.4)], LIMITS, PARAMS)
    commands = [w.action.command for w in goal.waypoints]
    assert commands == [GripperCommand.OPEN, GripperCommand.CLOSE_UNTIL_CONTACT,
                        GripperCommand.WAIT]
    assert goal.waypoints[0].action.target == 0.05
    assert goal.waypoints[2].action.duration_s == 0.4
    assert goal.plan.duration == pytest.approx(0.25 + 0.35 + 0.4)


def pick_goal(passing: int = 0) -> list[WaypointRequest]:
    """Return a pick as the chess planner makes one: open at the start, above, down, grasp."""
    return [wp(*START, gripper_action=passing or GRIPPER_OPEN, gripper_target=0.03),
            wp(0.06, 0.0, 0.45, blend_radius=0.02),
            wp(0.06, 0.0, 0.50, max_velocity=0.5, gripper_action=GRIPPER_CLOSE_UNTIL_CONTACT),
            wp(0.06, 0.0, 0.45, blend_radius=0.02),
            wp(0.0, 0.05, 0.45)]


def test_an_open_while_passing_does_not_stop_and_must_be_done_before_the_next_approach() -> None:
    stopping = validate_goal(START, pick_goal(), LIMITS, PARAMS)
    passing = validate_goal(START, pick_goal(GRIPPER_OPEN_PASSING), LIMITS, PARAMS)
    # In the plan it is no action: nothing held for it, the rest of the plan the same.
    assert passing.waypoints[0].action.command is GripperCommand.NONE
    assert stopping.waypoints[0].action.command is GripperCommand.OPEN
    assert passing.plan.duration == pytest.approx(stopping.plan.duration - 0.25, abs=1e-9)
    assert passing.plan.runs() == stopping.plan.runs() == [(0, 0), (1, 2), (3, 4)]
    assert stopping.passing == ()
    # Its deadline: the approach to the grasp (segment 2), which starts in the blend at 1.
    assert passing.passing == (PassingOpen(0, 0.03, 0.0, 2),)
    assert passing.passing_at(0) == passing.passing[0] and passing.passing_at(1) is None
    seg = passing.plan.segments
    assert seg[1].blend_s > 0.0 and seg[2].start_s < seg[1].motion_end_s
    # Inside a blended run: commanded at the waypoint's time, done by the approach's start.
    goal = pick_goal()
    goal[0] = wp(*START)
    goal.insert(1, wp(0.03, 0.0, 0.45, blend_radius=0.01, gripper_action=GRIPPER_OPEN_PASSING,
                      gripper_target=0.04, gripper_duration=0.6))
    inside = validate_goal(START, goal, LIMITS, PARAMS)
    assert inside.passing == (PassingOpen(1, 0.04, 0.6, 3),)
    assert inside.plan.runs() == [(0, 0), (1, 3), (4, 5)]
    assert not inside.plan.segments[1].stops
    # With no later action the deadline is the goal's end.
    tail = validate_goal(START, [wp(*START, gripper_action=GRIPPER_OPEN_PASSING,
                                    gripper_target=0.02), wp(0.05, 0.0, 0.45)], LIMITS, PARAMS)
    assert tail.passing == (PassingOpen(0, 0.02, 0.0, None),)


def test_an_open_while_passing_is_refused_where_it_could_let_go_or_come_late() -> None:
    goal = pick_goal()
    goal.append(wp(0.0, 0.05, 0.47, gripper_action=GRIPPER_OPEN_PASSING, gripper_target=0.03))
    goal.append(wp(0.0, 0.05, 0.50, gripper_action=GRIPPER_OPEN, gripper_target=0.03))
    err = rejected(goal)                 # the pads hold the piece grasped at waypoint 2
    assert err.index == 5 and 'hold what waypoint 2 grasped' in str(err)
    goal[5] = wp(0.0, 0.05, 0.47, gripper_action=GRIPPER_OPEN, gripper_target=0.03)
    goal.append(wp(0.0, 0.05, 0.45, gripper_action=GRIPPER_OPEN_PASSING, gripper_target=0.02))
    err = rejected(goal)                 # after a release it may, but not at the last one
    assert err.index == 7 and 'last waypoint' in str(err)
    goal.append(wp(0.0, 0.0, 0.45))
    assert validate_goal(START, goal, LIMITS, PARAMS).passing == (PassingOpen(7, 0.02, 0.0,
                                                                              None),)
    # Commanded where the approach it must precede has begun already (in its blend): late.
    late = pick_goal()
    late[0] = wp(*START)
    late[1] = wp(0.06, 0.0, 0.45, blend_radius=0.02, gripper_action=GRIPPER_OPEN_PASSING,
                 gripper_target=0.03)
    err = rejected(late)
    assert err.index == 1 and 'after the approach to waypoint 2 starts' in str(err)
    for target in (0.0, 0.2, math.nan):
        bad = pick_goal(GRIPPER_OPEN_PASSING)
        bad[0] = wp(*START, gripper_action=GRIPPER_OPEN_PASSING, gripper_target=target)
        err = rejected(bad)
        assert err.index == 0 and 'target' in str(err)


def test_open_time_is_the_finger_travel_at_the_gripper_speed() -> None:
    assert open_time(0.025, 0.021, 0.04) == pytest.approx(0.1)
    assert open_time(0.01, 0.03, 0.04) == pytest.approx(0.5)
    with pytest.raises(ValueError, match='speed'):
        open_time(0.01, 0.02, 0.0)


def test_requests_from_messages_and_goal_key() -> None:
    def point(x: float, y: float, z: float) -> SimpleNamespace:
        return SimpleNamespace(x=x, y=y, z=z)

    gains = SimpleNamespace(kp=np.array([1.0, 2.0, 3.0]), kv=np.array([4.0, 5.0, 6.0]),
                            k_star=0.5, ramp_time=0.1)
    msgs = [SimpleNamespace(position=point(0.1, 0.0, 0.45), max_velocity=0.5,
                            max_acceleration=0.0, max_jerk=0.0, gripper_action=1,
                            gripper_target=0.05, gripper_duration=0.0, use_gains=True,
                            gains=gains, blend_radius=0.01),
            SimpleNamespace(position=point(0.0, 0.0, 0.45), max_velocity=0.0,
                            max_acceleration=0.0, max_jerk=0.0, gripper_action=0,
                            gripper_target=0.0, gripper_duration=0.0, use_gains=False,
                            gains=gains)]
    reqs = requests_from_msgs(msgs)
    assert reqs[0] == WaypointRequest((0.1, 0.0, 0.45), 0.5, 0.0, 0.0, 1, 0.05, 0.0,
                                      GainsRequest((1.0, 2.0, 3.0), (4.0, 5.0, 6.0), 0.5, 0.1),
                                      0.01)
    assert reqs[1].gains is None and reqs[1].blend_radius == 0.0   # a message without it
    key = goal_key(reqs, False)
    assert key == goal_key_of(SimpleNamespace(waypoints=msgs, use_gain_schedule=False))
    assert len(key) == 16 and key != goal_key(reqs, True)
    assert key != goal_key([reqs[1], reqs[0]], False)
    nan_key = goal_key([wp(math.nan, 0.0, 0.45)], False)
    assert nan_key == goal_key([wp(math.nan, 0.0, 0.45)], False)


def blended_goal() -> list[WaypointRequest]:
    """Up, across (blended), down to a wait, up, across (blended), down."""
    return [wp(0.0, 0.0, 0.42, blend_radius=0.01), wp(0.06, 0.02, 0.42, blend_radius=0.01),
            wp(0.06, 0.02, 0.47, gripper_action=GRIPPER_WAIT, gripper_duration=0.1,
               blend_radius=0.01),
            wp(0.06, 0.02, 0.42, blend_radius=0.02), wp(-0.03, 0.05, 0.42, blend_radius=0.02),
            wp(-0.03, 0.05, 0.46)]


def test_blend_radii_pass_to_the_plan_and_runs_end_at_the_stops() -> None:
    goal = validate_goal(START, blended_goal(), LIMITS, PARAMS, period=PERIOD)
    assert [w.blend_radius for w in goal.waypoints] == [0.01, 0.01, 0.01, 0.02, 0.02, 0.0]
    assert [s.stops for s in goal.plan.segments] == [False, False, True, False, False, True]
    assert goal.plan.runs() == [(0, 2), (3, 5)]
    # Each run planned again from its start is the validated plan's run.
    for first, last in goal.plan.runs():
        seg0 = goal.plan.segments[first]
        run = plan_run(seg0.start_position, goal.waypoints[first:last + 1],
                       seg0.start_position, LIMITS.default, PARAMS)
        times = np.linspace(0.0, run.duration, 301)
        mine, whole = run.sample_many(times), goal.plan.sample_many(seg0.start_s + times)
        for a, b in zip(mine[:3], whole[:3]):
            assert np.max(np.abs(a - b)) < 1e-12
        assert run.segments[-1].motion_end_s == pytest.approx(
            goal.plan.segments[last].motion_end_s - seg0.start_s, abs=1e-12)
    # The generator takes a run from the validated plan when the reference is at its start
    # (the same samples), and plans it again (and checks its segments) when it is not.
    for first, last in goal.plan.runs():
        seg0 = goal.plan.segments[first]
        run = run_of(goal, first, last, seg0.start_position, LIMITS.default, PARAMS)
        assert [s.index for s in run.segments] == list(range(last - first + 1))
        times = np.linspace(0.0, run.duration, 211)
        for a, b in zip(run.sample_many(times)[:3],
                        goal.plan.sample_many(seg0.start_s + times)[:3]):
            assert np.max(np.abs(a - b)) < 1e-10     # (the time shift rounds)
        assert run.sample(-1.0).r.tolist() == list(seg0.start_position)
        moved = run_of(goal, first, last, np.add(seg0.start_position, 0.001), LIMITS.default,
                       PARAMS)
        assert moved.start == tuple(np.add(seg0.start_position, 0.001))
    # A part of a run (split at a blended waypoint) is planned again, ending at rest there;
    # so is the rest of it, from exactly where the part ended.
    head = run_of(goal, 0, 1, goal.plan.segments[0].start_position, LIMITS.default, PARAMS)
    assert head.segments[-1].stops and head.end == goal.waypoints[1].position
    tail = run_of(goal, 2, 2, goal.waypoints[1].position, LIMITS.default, PARAMS)
    assert tail.start == goal.waypoints[1].position and tail.end == goal.waypoints[2].position
    assert tail.segments[0].start_s == 0.0 and tail.sample(0.0).rd.tolist() == [0.0] * 3
    with pytest.raises(ValueError, match='not a run'):
        goal.plan.run(0, 1)
    with pytest.raises(ValueError, match='inside a blend'):
        goal.plan.run(1, 2)
    # Progress over a run: from its start to the end of its last motion.
    plan = goal.plan
    end = plan.segments[2].motion_end_s
    assert path_progress(plan, 0, motion_time=0.5 * end, last=2) == pytest.approx(
        0.5 * end / plan.duration)
    assert path_progress(plan, 0, motion_time=99.0, last=2) == pytest.approx(
        end / plan.duration)


def test_a_waypoint_before_new_gains_stops_so_a_run_keeps_one_set() -> None:
    goal = blended_goal()
    goal[2] = wp(0.06, 0.02, 0.47, blend_radius=0.01)   # no wait: waypoints 0-4 could blend
    soft = GainsRequest((100.0, 100.0, 100.0), (20.0, 20.0, 20.0))
    goal[2] = WaypointRequest(goal[2].position, gains=soft, blend_radius=0.01)
    validated = validate_goal(START, goal, LIMITS, PARAMS)
    assert [s.stops for s in validated.plan.segments] == [False, True, False, False, False,
                                                          True]


def test_a_blend_out_of_the_workspace_is_rejected_though_its_lines_are_inside() -> None:
    # The margins of the check turned so that the corner region fails: a check that sees
    # only the straight segments would pass them, the blends' samples do not.
    goal = [wp(0.0, 0.0, 0.42, blend_radius=0.02), wp(0.06, 0.0, 0.42)]
    plan = validate_goal(START, goal, LIMITS, PARAMS).plan
    t0, t1 = plan.segments[1].start_s, plan.segments[0].motion_end_s
    r, _, _, _ = plan.sample_many(np.linspace(t0, t1, 50))
    assert np.all(kin.reachability(r, PARAMS).reachable)
    calls: list[int] = []

    def refusing(points: np.ndarray) -> None:
        calls.append(len(points))
        raise ValueError('no blends here')

    with pytest.raises(PathError, match='a blend leaves the workspace: ValueError: no blends'):
        plan_path(START, validate_goal(START, goal, LIMITS, PARAMS).waypoints, LIMITS.default,
                  check_points=refusing)
    assert calls and calls[0] > 10
    # The generator's check of those samples is the kinematics' reachability, N at once.
    check = reach_check(PARAMS)
    check(r)
    with pytest.raises(UnreachableError):
        check(np.vstack([r, [0.0, 0.0, 0.70]]))


# --- segment plans and the gain schedule ---------------------------------------------------

def test_a_segment_is_checked_again_only_when_the_reference_moved() -> None:
    # Both ends reachable, the straight line between them is not (as above).
    start, end = (0.153, 0.083, 0.337), (0.072, -0.174, 0.369)
    target = Waypoint(end, LIMITS.default)
    plan = plan_segment(start, target, start, LIMITS.default, PARAMS)
    assert plan.segments[0].start_position == start and plan.end == end
    with pytest.raises(PathError, match='segment'):
        plan_segment(start, target, (0.15, 0.08, 0.337), LIMITS.default, PARAMS)


def test_schedule_from_parameter_values() -> None:
    values = {'board_z': 0.55, 'schedule_near_height': 0.01, 'schedule_far_height': 0.08,
              'schedule_near_kp': [100.0] * 3, 'schedule_near_kv': [20.0] * 3,
              'schedule_far_kp': [400.0] * 3, 'schedule_far_kv': [40.0] * 3}
    schedule = schedule_from(values)
    expected = GainSchedule.near_far(0.55, [100.0] * 3, [20.0] * 3, [400.0] * 3, [40.0] * 3,
                                     0.01, 0.08)
    for z in (0.40, 0.50, 0.52, 0.545):
        for a, b in zip(schedule.evaluate(z), expected.evaluate(z)):
            assert np.array_equal(a, b)
    with pytest.raises(ParameterError, match='must be > schedule_near_height = 0.08'):
        schedule_from({**values, 'schedule_near_height': 0.08})


# --- points -------------------------------------------------------------------------------

def test_point_times_lie_on_the_sample_grid_and_end_exactly() -> None:
    t = point_times(0.0, 0.1234, PERIOD, 10000)
    assert t[0] == 0.0 and t[-1] == 0.1234
    inner = t[1:-1]
    assert np.allclose(inner / PERIOD, np.round(inner / PERIOD), atol=1e-9)
    assert np.all(np.diff(t) > 1e-6) and np.all(np.diff(t) <= PERIOD + 1e-12)
    # A window not starting at 0 stays on the same grid (anchored at the trajectory start).
    t2 = point_times(0.0105, 0.0301, PERIOD, 10000)
    assert t2[0] == 0.0105 and t2[-1] == 0.0301
    assert np.allclose(t2[1:-1] / PERIOD, np.round(t2[1:-1] / PERIOD), atol=1e-9)
    # Too many points: spread evenly within the cap.
    long = point_times(0.0, 100.0, PERIOD, 1000)
    assert long.size == 1000 and long[-1] == 100.0
    assert point_times(0.5, 0.5, PERIOD, 100).tolist() == [0.5]


def test_segment_points_are_straight_within_limits_and_end_at_rest() -> None:
    start, end = np.array(START), np.array([0.08, -0.05, 0.50])
    limits = SegmentLimits(1.0, 10.0, 200.0)
    path = plan_path(START, [Waypoint(tuple(end), limits)], limits)
    arr = segment_arrays(path, PERIOD, 20000)
    assert arr.gains is None
    assert np.array_equal(arr.r[0], start) and np.array_equal(arr.r[-1], end)
    assert np.all(arr.rd[[0, -1]] == 0.0) and np.all(arr.rdd[[0, -1]] == 0.0)
    assert arr.t[-1] == pytest.approx(path.duration)
    assert float(np.max(distance_from_line(arr.r, start, end))) < 1e-9
    assert float(np.max(np.abs(arr.rd))) <= 1.0 + 1e-9
    assert float(np.max(np.abs(arr.rdd))) <= 10.0 + 1e-9


def test_segment_arrays_end_with_the_motion_not_with_the_gripper_actions_nominal_time() -> None:
    limits = SegmentLimits(0.25, 4.0, 100.0)
    close = Waypoint((0.0, 0.0, 0.5), limits, GripperAction.close_until_contact(0.35))
    path = plan_path((0.0, 0.0, 0.45), [close], limits)
    assert path.duration == pytest.approx(path.segments[0].motion_end_s + 0.35)
    arr = segment_arrays(path, PERIOD, 20000)
    assert arr.t[-1] == pytest.approx(path.segments[0].motion_end_s)
    assert np.array_equal(arr.r[-1], [0.0, 0.0, 0.5]) and np.all(arr.rd[-1] == 0.0)


# The quintic Hermite interpolant's worst error over one interval [0, h] holding a jump dj
# of the third derivative (a ruckig switching time), as multiples of dj h^3, dj h^2, dj h
# (scanned numerically over the switch's place and the sample's; 1/768 and 1/16 exactly).
HERMITE_SWITCH_ERROR = (1.0 / 768.0, 0.004736, 1.0 / 16.0)


@pytest.mark.parametrize('period', [PERIOD, 0.002])
def test_the_controllers_interpolation_between_points_is_the_plan(period: float) -> None:
    """Between points the reference errs by at most the module doc's dj h^n bounds."""
    assert HERMITE_SWITCH_ERROR[0] * 400.0 * PERIOD ** 3 == pytest.approx(0.39e-9, rel=0.01)
    limits = SegmentLimits(0.83, 7.3, 173.0)  # switching times off any grid
    path = plan_path(START, [Waypoint((0.1371, 0.0213, 0.47), limits)], limits)
    arr = segment_arrays(path, period, 100000)
    track = ReferenceTrack(arr.t, arr.r, arr.rd, arr.rdd)
    times = np.linspace(0.0, float(arr.t[-1]), 8001)
    exact = path.sample_many(times)[:3]
    err = np.zeros(3)
    for k, t in enumerate(times):
        got = track.sample(float(t))[:3]
        for n in range(3):
            err[n] = max(err[n], float(np.max(np.abs(got[n] - exact[n][k]))))
    dj = 2.0 * 173.0  # a jerk bound per axis: a switch jumps by at most twice it
    bound = np.array([c * dj * period ** (3 - n) for n, c in enumerate(HERMITE_SWITCH_ERROR)])
    assert np.all(err <= bound * (1.0 + 1e-6)), (err, bound)
    # Not exact either (so the check can fail): the switches do cost something, and a
    # linear interpolation's h^2/8 max|r''| would be over 1000 times the r bound.
    assert np.all(err > 0.05 * bound), (err, bound)
    assert period ** 2 / 8.0 * 7.3 > 1000.0 * bound[0]


# --- gains --------------------------------------------------------------------------------

def test_waypoint_gains_apply_from_their_waypoint_on_and_beat_the_schedule() -> None:
    schedule = GainSchedule.near_far(0.55, 100.0, 20.0, 400.0, 40.0, 0.01, 0.08)
    soft = GainProfile((50.0, 60.0, 70.0), (5.0, 6.0, 7.0), 0.2, 0.05)
    plan = GainPlan([None, soft, None], schedule, schedule_k_star=0.3)
    r = np.array([[0.0, 0.0, 0.40], [0.0, 0.0, 0.50], [0.0, 0.0, 0.545]])
    g0 = plan.gains_for(0, r)
    assert g0 is not None
    for k in range(3):
        kp, kv = schedule.evaluate(r[k, 2])
        assert np.array_equal(g0.kp[k], kp) and np.array_equal(g0.kv[k], kv)
    assert g0.kp[0].tolist() == [400.0] * 3 and g0.kp[2].tolist() == [100.0] * 3
    assert np.all(g0.k_star == 0.3) and np.all(g0.ramp_time == 0.0)
    for segment in (1, 2):  # waypoint 1's gains stay in force at waypoint 2
        g = plan.gains_for(segment, r)
        assert g is not None
        assert np.all(g.kp == [50.0, 60.0, 70.0]) and np.all(g.kv == [5.0, 6.0, 7.0])
        assert np.all(g.k_star == 0.2) and np.all(g.ramp_time == 0.05)
    no_schedule = GainPlan([None, soft], None)
    assert no_schedule.gains_for(0, r) is None and no_schedule.gains_for(1, r) is not None


def test_segment_arrays_carry_one_gain_entry_per_point() -> None:
    schedule = GainSchedule.near_far(0.55, 100.0, 20.0, 400.0, 40.0, 0.01, 0.08)
    limits = SegmentLimits(0.25, 4.0, 100.0)
    path = plan_path((0.0, 0.0, 0.45), [Waypoint((0.0, 0.0, 0.54), limits)], limits)
    arr = segment_arrays(path, PERIOD, 20000, GainPlan([None], schedule), 0)
    assert arr.gains is not None and arr.gains.kp.shape == (arr.t.size, 3)
    # Descending towards the board (z grows): kp falls from far to near, never rising.
    assert arr.gains.kp[0, 2] == 400.0 and arr.gains.kp[-1, 2] < 200.0
    assert np.all(np.diff(arr.gains.kp[:, 2]) <= 1e-9)


# --- stop ---------------------------------------------------------------------------------

def test_stop_follows_the_path_to_the_stop_time_then_brakes_to_rest_on_the_line() -> None:
    limits = SegmentLimits(0.5, 5.0, 100.0)
    start, end = np.array(START), np.array([0.15, 0.05, 0.45])
    path = plan_path(START, [Waypoint(tuple(end), limits)], limits)
    t_now, lead = 0.3 * path.duration, 0.02
    arr = stop_arrays(path, t_now, lead, limits, PERIOD, 20000)
    assert arr is not None
    assert arr.t[0] <= t_now < arr.t[1] and np.all(np.diff(arr.t) > 0)
    t_stop = t_now + lead
    head = arr.t <= t_stop + 1e-12
    r_path, rd_path, rdd_path, _ = path.sample_many(arr.t[head])
    assert np.array_equal(arr.r[head], r_path) and np.array_equal(arr.rd[head], rd_path)
    # Continuous across the switch and at rest at the end, short of the waypoint.
    k = int(np.argmax(arr.t > t_stop))
    assert np.linalg.norm(arr.r[k] - arr.r[k - 1]) < 1.01 * 0.5 * PERIOD * math.sqrt(3)
    assert np.all(arr.rd[-1] == 0.0) and np.all(arr.rdd[-1] == 0.0)
    assert float(np.max(distance_from_line(arr.r, start, end))) < 1e-9
    assert float(np.max(np.abs(arr.rd))) <= 0.5 + 1e-9
    assert float(np.max(np.abs(arr.rdd))) <= 5.0 + 1e-9
    assert np.linalg.norm(arr.r[-1] - start) < np.linalg.norm(end - start)
    # Velocity never reverses: the stop brakes along the motion.
    direction = (end - start) / np.linalg.norm(end - start)
    assert float(np.min(arr.rd @ direction)) >= -1e-12
    # Points after t_stop are on the grid anchored at the trajectory start.
    tail = arr.t[~head][:-1]
    assert np.allclose(tail / PERIOD, np.round(tail / PERIOD), atol=1e-9)


@pytest.mark.parametrize('fraction', np.linspace(0.01, 0.9, 37).tolist())
def test_every_stop_ends_exactly_at_rest(fraction: float) -> None:
    limits = SegmentLimits(0.1, 2.0, 50.0)
    path = plan_path(START, [Waypoint((0.15, 0.0, 0.45), limits)], limits)
    arr = stop_arrays(path, fraction * path.duration, 0.02, limits, PERIOD, 20000)
    assert arr is not None
    assert np.all(arr.rd[-1] == 0.0) and np.all(arr.rdd[-1] == 0.0)
    assert np.all(np.diff(arr.t) > 0.0)


def test_no_stop_is_needed_when_the_segment_ends_within_the_lead_time() -> None:
    limits = SegmentLimits(0.5, 5.0, 100.0)
    path = plan_path(START, [Waypoint((0.05, 0.0, 0.45), limits)], limits)
    assert stop_arrays(path, path.duration - 0.01, 0.02, limits, PERIOD, 20000) is None


# --- progress and statistics ----------------------------------------------------------------

def test_progress_runs_from_zero_to_one_over_motions_and_actions() -> None:
    goal = validate_goal(START, [
        wp(0.05, 0.0, 0.45),
        wp(0.05, 0.0, 0.45, gripper_action=GRIPPER_WAIT, gripper_duration=0.5)], LIMITS,
        PARAMS)
    plan = goal.plan
    assert path_progress(plan, 0) == 0.0
    m0 = plan.segments[0].motion_end_s
    assert path_progress(plan, 0, motion_time=m0 / 2) == pytest.approx(m0 / 2 / plan.duration)
    assert path_progress(plan, 0, motion_time=10.0) == pytest.approx(m0 / plan.duration)
    assert path_progress(plan, 1, action_time=0.25) == pytest.approx(
        (m0 + 0.25) / plan.duration)
    assert path_progress(plan, 1, action_time=99.0) == 1.0


def test_error_stats_match_numpy() -> None:
    rng = np.random.default_rng(3)
    e = rng.normal(0.0, 1e-3, (500, 3))
    stats = ErrorStats()
    assert stats.rms() == [0.0, 0.0, 0.0]
    for row in e:
        stats.add(*row.tolist())
    assert stats.count == 500
    assert np.allclose(stats.rms(), np.sqrt(np.mean(e ** 2, axis=0)), rtol=1e-12)
    assert np.array_equal(stats.max(), np.max(np.abs(e), axis=0))


def test_open_completes_from_either_side_as_the_controller_moves_the_fingers() -> None:
    tol = 2e-4
    # Narrower than the target at the start: done once the fingers reach it.
    assert not open_complete(0.01, 0.02, 0.0197, tol)
    assert open_complete(0.01, 0.02, 0.0199, tol) and open_complete(0.01, 0.02, 0.03, tol)
    # Wider (by more than the controller's dead band): done once closed down to it.
    assert not open_complete(0.05, 0.02, 0.03, tol)
    assert not open_complete(0.05, 0.02, 0.02 + OPEN_DEADBAND + 2 * tol, tol)
    assert open_complete(0.05, 0.02, 0.0201, tol) and open_complete(0.05, 0.02, 0.019, tol)
    # Within the dead band: the controller stops at once, and so does the wait.
    assert open_complete(0.02 + OPEN_DEADBAND, 0.02, 0.02 + OPEN_DEADBAND, tol)
