"""ROS-free logic of trajectory_generator: goals, segment plans, points, stop, progress.

Plain values in, plain values out (tested without ROS in
test/test_trajectory_generator_logic.py); the node converts messages and does the rest:

* goals: :class:`WaypointRequest` per PathWaypoint (:func:`requests_from_msgs`, which
  reads the message attributes only), :func:`goal_key` (the digest published with every
  execute_path/status message), :func:`validate_goal` (every waypoint finite, reachable
  with margins, every segment inside the workspace, limits 0 or in (0, maximum], blend
  radius in [0, maximum], gripper fields consistent, gains finite and >= 0; the whole path
  planned with nominal gripper durations and checked at the loop's period, the blends'
  samples inside the workspace) raising :class:`GoalRejectedError` naming the first bad
  waypoint; the opens done while the path goes on (GRIPPER_OPEN_PASSING) found with
  their deadlines (:class:`PassingOpen`, :func:`open_time`);
* plans: :func:`run_of` and :func:`plan_run`, one run of the path (from a stop to the
  next: straight ruckig segments, blended where the waypoints ask) from the controller's
  actual reference, and :func:`schedule_from`, the gain schedule of the node's parameters;
* points: :class:`GainPlan` (which gains each segment's points carry),
  :func:`point_times` (the hardware sample grid anchored at the trajectory start),
  :func:`segment_arrays` and :func:`stop_arrays` (a jerk-limited stop that continues the
  followed trajectory seamlessly), as :class:`TrajectoryArrays`;
* bookkeeping: :func:`path_progress` (the action feedback) and :class:`ErrorStats`
  (running RMS and maximum of the tracking error).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
import hashlib
import math
from typing import Any, Iterable, Mapping, Optional, Sequence

import numpy as np

from delta_control import kinematics as kin
from delta_control.control import GainSchedule
from delta_control.errors import ParameterError, UnreachableError
from delta_control.loop import OPEN_DEADBAND
from delta_control.model import DeltaParams
from delta_control.trajectory import (
    CHECK_PERIOD_S,
    GainProfile,
    GripperAction,
    NOMINAL_CLOSE_S,
    NOMINAL_OPEN_S,
    PathError,
    plan_path,
    PlannedPath,
    PointsCheck,
    SegmentCheck,
    SegmentLimits,
    stop_trajectory,
    Waypoint,
)

Vector3Tuple = tuple[float, float, float]

GRIPPER_NONE = 0
"""PathWaypoint.GRIPPER_NONE."""
GRIPPER_OPEN = 1
"""PathWaypoint.GRIPPER_OPEN."""
GRIPPER_CLOSE_UNTIL_CONTACT = 2
"""PathWaypoint.GRIPPER_CLOSE_UNTIL_CONTACT."""
GRIPPER_WAIT = 3
"""PathWaypoint.GRIPPER_WAIT."""
GRIPPER_OPEN_PASSING = 4
"""PathWaypoint.GRIPPER_OPEN_PASSING: open to a width as the reference passes, no stop."""
GRIPPER_NAMES = {GRIPPER_NONE: 'none', GRIPPER_OPEN: 'open',
                 GRIPPER_CLOSE_UNTIL_CONTACT: 'close_until_contact', GRIPPER_WAIT: 'wait',
                 GRIPPER_OPEN_PASSING: 'open_passing'}
"""Names of the gripper actions, for messages."""

MAX_VELOCITY = 2.0
"""Default of the largest per-axis velocity bound a trajectory may ask for, m/s."""
MAX_ACCELERATION = 20.0
"""Default of the largest per-axis acceleration bound a trajectory may ask for, m/s^2."""

TIME_EPS_S = 1e-6
"""Points closer than this in time (s) are merged when building point times."""


class GoalRejectedError(ValueError):
    """A goal cannot be executed; the message says why, naming the first bad waypoint."""

    def __init__(self, message: str, index: Optional[int] = None) -> None:
        """Keep the message and the index of the offending waypoint (None: not one)."""
        super().__init__(message)
        self.index = index
        """Index of the first bad waypoint in the goal, or None."""


@dataclass(frozen=True)
class GainsRequest:
    """ImpedanceGains as plain values, unvalidated (1/s^2, 1/s, 1/kg, s)."""

    kp: tuple[float, ...]
    """Position gains per axis."""
    kv: tuple[float, ...]
    """Velocity gains per axis."""
    k_star: float = 0.0
    """Tactile gain k*."""
    ramp_time: float = 0.0
    """Ramp time (s)."""


@dataclass(frozen=True)
class WaypointRequest:
    """One PathWaypoint as plain values, unvalidated (m, s; delta_base, z down)."""

    position: tuple[float, ...]
    """Target gripper position (m)."""
    max_velocity: float = 0.0
    """Per-axis velocity bound of the segment ending here (m/s), 0: default."""
    max_acceleration: float = 0.0
    """Per-axis acceleration bound (m/s^2), 0: default."""
    max_jerk: float = 0.0
    """Per-axis jerk bound (m/s^3), 0: default."""
    gripper_action: int = GRIPPER_NONE
    """GRIPPER_* done on arrival."""
    gripper_target: float = 0.0
    """Finger separation for GRIPPER_OPEN (m)."""
    gripper_duration: float = 0.0
    """GRIPPER_WAIT: dwell (s); open/close: time-out (s), 0: the node's default."""
    gains: Optional[GainsRequest] = None
    """Gains from this waypoint on (use_gains), or None."""
    blend_radius: float = 0.0
    """Blend tolerance (m): pass within this without stopping; 0: come to rest here."""


def requests_from_msgs(waypoints: Iterable[Any]) -> list[WaypointRequest]:
    """Convert PathWaypoint messages (or anything with their attributes) to requests."""
    out = []
    for wp in waypoints:
        gains = None
        if wp.use_gains:
            g = wp.gains
            gains = GainsRequest(tuple(float(x) for x in g.kp), tuple(float(x) for x in g.kv),
                                 float(g.k_star), float(g.ramp_time))
        out.append(WaypointRequest(
            (float(wp.position.x), float(wp.position.y), float(wp.position.z)),
            float(wp.max_velocity), float(wp.max_acceleration), float(wp.max_jerk),
            int(wp.gripper_action), float(wp.gripper_target), float(wp.gripper_duration),
            gains, float(getattr(wp, 'blend_radius', 0.0))))
    return out


def goal_key(requests: Sequence[WaypointRequest], use_gain_schedule: bool) -> str:
    """Return a short digest of a goal's content (16 hex digits), the same in every process.

    Published with every execute_path/status message so that a client can tell which
    of its goals a rejection is about (a rejected goal has no result to carry it).
    """
    digest = hashlib.sha256()
    for wp in requests:
        digest.update(repr(dataclasses.astuple(wp)).encode())
    digest.update(b'schedule' if use_gain_schedule else b'-')
    return digest.hexdigest()[:16]


def goal_key_of(goal: Any) -> str:
    """Return goal_key of an ExecutePath goal message (waypoints, use_gain_schedule)."""
    return goal_key(requests_from_msgs(goal.waypoints), bool(goal.use_gain_schedule))


@dataclass(frozen=True)
class GoalLimits:
    """What a goal may ask for: default and maximum segment limits, finger range."""

    default_velocity: float
    """Per-axis velocity bound used when a waypoint gives 0 (m/s)."""
    default_acceleration: float
    """Per-axis acceleration bound used when a waypoint gives 0 (m/s^2)."""
    default_jerk: float
    """Per-axis jerk bound used when a waypoint gives 0 (m/s^3)."""
    max_velocity: float
    """Largest velocity bound a waypoint may ask for (m/s)."""
    max_acceleration: float
    """Largest acceleration bound a waypoint may ask for (m/s^2)."""
    max_jerk: float
    """Largest jerk bound a waypoint may ask for (m/s^3)."""
    max_finger_opening: float = 0.08
    """Largest finger separation an open target may ask for (m)."""
    max_blend_radius: float = 0.1
    """Largest blend radius a waypoint may ask for (m)."""

    def __post_init__(self) -> None:
        """Check: all finite and > 0, defaults within the maxima."""
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not (math.isfinite(value) and value > 0.0):
                raise ParameterError(f.name, value, 'must be finite and > 0')
        for name in ('velocity', 'acceleration', 'jerk'):
            default, maximum = getattr(self, 'default_' + name), getattr(self, 'max_' + name)
            if default > maximum:
                raise ParameterError('default_max_' + name, default,
                                     f'exceeds max_{name} = {maximum}')

    @property
    def default(self) -> SegmentLimits:
        """The default limits as SegmentLimits."""
        return SegmentLimits(self.default_velocity, self.default_acceleration,
                             self.default_jerk)


@dataclass(frozen=True)
class PassingOpen:
    """An open that does not stop the path (GRIPPER_OPEN_PASSING), as validate_goal found it.

    The generator commands it when the reference passes waypoint ``index`` (at the end of
    that segment's motion: at rest there if the waypoint stops, at its nominal time in the
    blend otherwise) and goes on; the fingers must be at the target before the motion of
    segment ``deadline`` starts (the approach to the next waypoint with a gripper action),
    or, without one, before the goal ends.
    """

    index: int
    """The waypoint where it is commanded."""
    target: float
    """Finger separation (m)."""
    timeout: float
    """Time-out (s of hardware time) from the command; 0: the generator's default."""
    deadline: Optional[int]
    """Segment whose motion may start only with the open done; None: the goal's end."""


@dataclass(frozen=True)
class ValidatedGoal:
    """A goal that passed validate_goal: the waypoints resolved and the whole path planned."""

    waypoints: tuple[Waypoint, ...]
    """trajectory.Waypoint per request: limits resolved, nominal action, gains."""
    requests: tuple[WaypointRequest, ...]
    """The requests as given."""
    plan: PlannedPath
    """All segments planned from the start (nominal gripper durations): progress, timing."""
    passing: tuple[PassingOpen, ...] = ()
    """The opens done while the path goes on (GRIPPER_OPEN_PASSING), in order."""

    def passing_at(self, index: int) -> Optional[PassingOpen]:
        """Return the open commanded at waypoint ``index``, or None."""
        for p in self.passing:
            if p.index == index:
                return p
        return None


def _finite(values: Iterable[float]) -> bool:
    return all(math.isfinite(v) for v in values)


def _resolve_limit(value: float, default: float, maximum: float, name: str,
                   label: str, index: int) -> float:
    if not math.isfinite(value):
        raise GoalRejectedError(f'{label}: {name} {value!r} is not finite', index)
    if value < 0.0:
        raise GoalRejectedError(f'{label}: {name} {value!r} must be > 0 (or 0 for the default '
                                f'{default})', index)
    if value > maximum:
        raise GoalRejectedError(f'{label}: {name} {value!r} exceeds the maximum {maximum}', index)
    return default if value == 0.0 else value


def _resolve_action(req: WaypointRequest, limits: GoalLimits, label: str,
                    index: int) -> GripperAction:
    action = req.gripper_action
    if action not in GRIPPER_NAMES:
        raise GoalRejectedError(f'{label}: unknown gripper_action {action}', index)
    target, duration = req.gripper_target, req.gripper_duration
    if not _finite((target, duration)):
        raise GoalRejectedError(f'{label}: gripper_target {target!r} / gripper_duration '
                                f'{duration!r} must be finite', index)
    if duration < 0.0:
        raise GoalRejectedError(f'{label}: gripper_duration {duration!r} must be >= 0', index)
    if action == GRIPPER_OPEN:
        if not 0.0 < target <= limits.max_finger_opening:
            raise GoalRejectedError(f'{label}: open target {target!r} m must be in (0, '
                                    f'{limits.max_finger_opening}] m', index)
        return GripperAction.open(NOMINAL_OPEN_S, target)
    if action == GRIPPER_CLOSE_UNTIL_CONTACT:
        return GripperAction.close_until_contact(NOMINAL_CLOSE_S)
    if action == GRIPPER_WAIT:
        if duration <= 0.0:
            raise GoalRejectedError(f'{label}: wait needs gripper_duration > 0', index)
        return GripperAction.wait(duration)
    if action == GRIPPER_OPEN_PASSING and not 0.0 < target <= limits.max_finger_opening:
        raise GoalRejectedError(f'{label}: open_passing target {target!r} m must be in (0, '
                                f'{limits.max_finger_opening}] m', index)
    return GripperAction()   # none, or an open while passing: neither stops the path


def _resolve_gains(gains: Optional[GainsRequest], label: str,
                   index: int) -> Optional[GainProfile]:
    if gains is None:
        return None
    if len(gains.kp) != 3 or len(gains.kv) != 3:
        raise GoalRejectedError(f'{label}: gains need 3 kp and 3 kv', index)
    try:
        return GainProfile(gains.kp, gains.kv, gains.k_star, gains.ramp_time)
    except ValueError as exc:
        raise GoalRejectedError(f'{label}: bad gains: {exc}', index) from exc


def reach_check(params: DeltaParams,
                margins: Optional[kin.WorkspaceMargins] = None) -> PointsCheck:
    """Return a check of N points at once (kinematics.reachability) for plan_path's blends.

    It raises the first failing point's UnreachableError (or SingularityError).
    """
    margins = kin.WorkspaceMargins() if margins is None else margins

    def check_points(points: np.ndarray) -> None:
        result = kin.reachability(points, params, margins)
        k = result.first_failure()
        if k is not None:
            raise result.error(k)

    return check_points


def _resolve_blend(req: WaypointRequest, limits: GoalLimits, label: str, index: int) -> float:
    radius = req.blend_radius
    if not math.isfinite(radius) or not 0.0 <= radius <= limits.max_blend_radius:
        raise GoalRejectedError(f'{label}: blend_radius {radius!r} must be in [0, '
                                f'{limits.max_blend_radius}] m', index)
    return float(radius)


def validate_goal(start: Sequence[float], requests: Sequence[WaypointRequest],
                  limits: GoalLimits, params: DeltaParams,
                  margins: Optional[kin.WorkspaceMargins] = None,
                  period: float = CHECK_PERIOD_S) -> ValidatedGoal:
    """Validate every waypoint in order and plan the whole path from ``start``.

    Raises GoalRejectedError naming the first bad waypoint: a non-finite position, a limit
    that is not finite, negative or above its maximum (0 means the default), a blend
    radius outside [0, max_blend_radius], inconsistent gripper fields, bad gains, a point
    outside the workspace margins (kinematics.check_reachable) or a segment that leaves
    them (kinematics.check_segment_reachable), a segment ruckig cannot plan, or a plan
    that fails trajectory.check_path sampled every ``period`` s (the blends' samples
    checked against the workspace margins too). A waypoint followed by one that sets gains
    (use_gains) comes to rest whatever its blend radius, so that one set of gains is in
    force through each run. A GRIPPER_OPEN_PASSING is no action in the plan (it neither
    stops nor holds the path); ValidatedGoal.passing has it with its deadline
    (`_passing_opens`, which refuses one at the last waypoint, one while the pads hold a
    grasped piece, and one commanded after its deadline).
    """
    margins = kin.WorkspaceMargins() if margins is None else margins
    if len(requests) == 0:
        raise GoalRejectedError('the goal has no waypoints')
    start_vec = tuple(float(x) for x in start)
    if len(start_vec) != 3 or not _finite(start_vec):
        raise GoalRejectedError(f'the current reference {list(start_vec)} is not a finite '
                                f'3-vector')
    try:
        kin.check_reachable(start_vec, params, margins)
    except UnreachableError as exc:
        raise GoalRejectedError(f'the current reference {list(start_vec)} is outside the '
                                f'workspace margins: {exc.condition}') from exc
    waypoints: list[Waypoint] = []
    previous = np.array(start_vec)
    for index, req in enumerate(requests):
        pos = tuple(float(x) for x in req.position)
        label = f'waypoint {index} {list(pos)}'
        if len(pos) != 3 or not _finite(pos):
            raise GoalRejectedError(f'{label}: position is not a finite 3-vector', index)
        v = _resolve_limit(req.max_velocity, limits.default_velocity, limits.max_velocity,
                           'max_velocity', label, index)
        a = _resolve_limit(req.max_acceleration, limits.default_acceleration,
                           limits.max_acceleration, 'max_acceleration', label, index)
        j = _resolve_limit(req.max_jerk, limits.default_jerk, limits.max_jerk, 'max_jerk',
                           label, index)
        radius = _resolve_blend(req, limits, label, index)
        action = _resolve_action(req, limits, label, index)
        gains = _resolve_gains(req.gains, label, index)
        position = np.array(pos)
        try:
            kin.check_reachable(position, params, margins)
        except UnreachableError as exc:
            raise GoalRejectedError(f'{label} is unreachable: {exc.condition}', index) from exc
        try:
            kin.check_segment_reachable(previous, position, params, margins)
        except UnreachableError as exc:
            raise GoalRejectedError(f'segment to {label} leaves the workspace: {exc.condition}',
                                    index) from exc
        if index + 1 < len(requests) and requests[index + 1].gains is not None:
            radius = 0.0   # new gains start with the next segment: a run keeps one set
        waypoints.append(Waypoint((pos[0], pos[1], pos[2]), SegmentLimits(v, a, j), action,
                                  gains, radius))
        previous = position
    try:
        plan = plan_path(start_vec, waypoints, limits.default,
                         check_points=reach_check(params, margins), period=period)
    except PathError as exc:
        raise GoalRejectedError(str(exc), exc.index) from exc
    return ValidatedGoal(tuple(waypoints), tuple(requests), plan,
                         _passing_opens(requests, plan))


def _passing_opens(requests: Sequence[WaypointRequest], plan: PlannedPath
                   ) -> tuple[PassingOpen, ...]:
    """Return the goal's passing opens with their deadlines; GoalRejectedError for a bad one.

    Refused: one at the last waypoint (nothing passes it: GRIPPER_OPEN stops there), one
    while the pads hold what a close_until_contact grasped with no open since (letting
    go must stop), and one whose deadline comes before it (the approach to the next
    action starts inside the blend at the waypoint itself).
    """
    out: list[PassingOpen] = []
    holding: Optional[int] = None
    for i, req in enumerate(requests):
        if req.gripper_action == GRIPPER_CLOSE_UNTIL_CONTACT:
            holding = i
        elif req.gripper_action == GRIPPER_OPEN:
            holding = None
        if req.gripper_action != GRIPPER_OPEN_PASSING:
            continue
        label = f'waypoint {i} {list(req.position)}'
        if i == len(requests) - 1:
            raise GoalRejectedError(f'{label}: open_passing at the last waypoint (nothing '
                                    f'passes it: use open)', i)
        if holding is not None:
            raise GoalRejectedError(f'{label}: open_passing while the pads hold what waypoint '
                                    f'{holding} grasped (letting go must stop: use open)', i)
        deadline = next((k for k in range(i + 1, len(requests))
                         if requests[k].gripper_action != GRIPPER_NONE), None)
        if deadline is not None and \
                plan.segments[deadline].start_s < plan.segments[i].motion_end_s - 1e-12:
            raise GoalRejectedError(f'{label}: open_passing here would be commanded after the '
                                    f'approach to waypoint {deadline} starts (in the blend '
                                    f'at this waypoint): put it earlier', i)
        out.append(PassingOpen(i, float(req.gripper_target), float(req.gripper_duration),
                               deadline))
    return tuple(out)


def open_time(start: float, target: float, speed: float) -> float:
    """Return how long (s) the fingers take from separation ``start`` to ``target`` at ``speed``.

    The controller moves them at the commanded speed from either side (loop.GripperLogic).
    """
    if not speed > 0.0:
        raise ValueError(f'gripper speed must be > 0, got {speed!r}')
    return abs(float(target) - float(start)) / float(speed)


def plan_run(start: Sequence[float], waypoints: Sequence[Waypoint],
             expected_start: Sequence[float], default_limits: SegmentLimits,
             params: DeltaParams, period: float = CHECK_PERIOD_S) -> PlannedPath:
    """Plan one run of a validated path (``waypoints``) from the controller's reference.

    A run goes from one stop to the next (PlannedPath.runs: the last waypoint stops, the
    others are blended), so the plan is the validated plan's run when ``start`` is
    ``expected_start``; when the reference is elsewhere (someone moved it), every segment
    is checked again (kinematics.check_segment_reachable). The plan is checked
    (trajectory.check_path every ``period`` s, the blends' samples inside the workspace)
    before it is returned. Raises PathError.
    """
    start_vec = tuple(float(x) for x in start)
    check: Optional[SegmentCheck] = None
    if max(abs(a - b) for a, b in zip(start_vec, expected_start)) > 1e-9:
        def check_segment(p0: np.ndarray, p1: np.ndarray) -> None:
            kin.check_segment_reachable(p0, p1, params)

        check = check_segment
    return plan_path(start_vec, list(waypoints), default_limits, None, check,
                     check_points=reach_check(params), period=period)


def run_of(goal: ValidatedGoal, first: int, last: int, start: Sequence[float],
           default_limits: SegmentLimits, params: DeltaParams,
           period: float = CHECK_PERIOD_S) -> PlannedPath:
    """Return the plan of a validated goal's run from the controller's reference ``start``.

    Where the run was planned to start (the reference left at rest by the previous run):
    the validated plan's run (PlannedPath.run: planned and checked with the goal);
    elsewhere it is planned again from there (plan_run). So is a part of a run (one
    split at a blended waypoint: it starts or ends inside the validated plan's blend),
    its last waypoint then a stop. Raises PathError.
    """
    segments = goal.plan.segments
    expected = segments[first].start_position
    part = not segments[last].stops or (first > 0 and not segments[first - 1].stops)
    if not part and max(abs(float(a) - b) for a, b in zip(start, expected)) <= 1e-12:
        return goal.plan.run(first, last)
    return plan_run(start, goal.waypoints[first:last + 1], expected, default_limits, params,
                    period)


def plan_segment(start: Sequence[float], waypoint: Waypoint, expected_start: Sequence[float],
                 default_limits: SegmentLimits, params: DeltaParams) -> PlannedPath:
    """Plan the straight segment to ``waypoint`` from ``start`` (a run of one waypoint)."""
    return plan_run(start, [waypoint], expected_start, default_limits, params)


def open_complete(start: float, target: float, finger: float, tol: float) -> bool:
    """Return whether an OPEN to `target` is done, the fingers now at `finger` (m).

    The controller moves the fingers to the target from either side (loop.GripperLogic):
    found wider than target + OPEN_DEADBAND at the start it closes to it, otherwise it
    opens until the separation reaches it. `start` is the separation when the command
    went out, `tol` the generator's finger_tolerance.
    """
    if start > target + OPEN_DEADBAND:
        return finger <= target + OPEN_DEADBAND + tol
    return finger >= target - tol


def schedule_from(values: Mapping[str, Any]) -> GainSchedule:
    """Return the near/far gain schedule of the node's ``board_z`` and ``schedule_*`` values.

    Raises ParameterError (or ValueError, TypeError) on an inconsistent schedule.
    """
    near, far = values['schedule_near_height'], values['schedule_far_height']
    if not near < far:
        raise ParameterError('schedule_far_height', far,
                             f'must be > schedule_near_height = {near}')
    return GainSchedule.near_far(values['board_z'], values['schedule_near_kp'],
                                 values['schedule_near_kv'], values['schedule_far_kp'],
                                 values['schedule_far_kv'], near, far)


@dataclass(frozen=True)
class GainArrays:
    """Per-point gains of a trajectory (n points)."""

    kp: np.ndarray
    """(n, 3) position gains (1/s^2)."""
    kv: np.ndarray
    """(n, 3) velocity gains (1/s)."""
    k_star: np.ndarray
    """(n,) tactile gains (1/kg)."""
    ramp_time: np.ndarray
    """(n,) ramp times (s)."""


class GainPlan:
    """Which gains the points of each segment carry.

    Explicit waypoint gains (use_gains) apply to the segment ending at that waypoint and
    every later one until the next waypoint with gains; they take precedence over the
    height schedule. Without explicit gains in force, a goal with use_gain_schedule gets
    the schedule's kp, kv at each point's height above the board (k* =
    ``schedule_k_star``, ramp 0); otherwise the segment carries no gains (the controller
    keeps its own).
    """

    def __init__(self, waypoint_gains: Sequence[Optional[GainProfile]],
                 schedule: Optional[GainSchedule] = None,
                 schedule_k_star: float = 0.0) -> None:
        """Build from the gains of each waypoint (None: none) and an optional schedule."""
        in_force: list[Optional[GainProfile]] = []
        current: Optional[GainProfile] = None
        for gains in waypoint_gains:
            current = gains if gains is not None else current
            in_force.append(current)
        self._in_force = in_force
        self._schedule = schedule
        self._k_star = float(schedule_k_star)

    def gains_for(self, segment: int, positions: np.ndarray) -> Optional[GainArrays]:
        """Return the gains of the points at ``positions`` (n, 3) of ``segment``, or None."""
        n = positions.shape[0]
        explicit = self._in_force[segment] if segment < len(self._in_force) else None
        if explicit is not None:
            return GainArrays(np.tile(explicit.kp, (n, 1)), np.tile(explicit.kv, (n, 1)),
                              np.full(n, explicit.k_star), np.full(n, explicit.ramp_s))
        if self._schedule is None:
            return None
        kp = np.empty((n, 3))
        kv = np.empty((n, 3))
        for k in range(n):
            kp[k], kv[k] = self._schedule.evaluate(float(positions[k, 2]))
        return GainArrays(kp, kv, np.full(n, self._k_star), np.zeros(n))


@dataclass(frozen=True)
class TrajectoryArrays:
    """The points of one TaskTrajectory as arrays (s, m, m/s, m/s^2; delta_base)."""

    t: np.ndarray
    """(n,) time_from_start, ascending (s)."""
    r: np.ndarray
    """(n, 3) positions."""
    rd: np.ndarray
    """(n, 3) velocities."""
    rdd: np.ndarray
    """(n, 3) accelerations."""
    gains: Optional[GainArrays] = None
    """Per-point gains, or None for an empty gain profile."""


def point_times(t0: float, t1: float, period: float, max_points: int) -> np.ndarray:
    """Return ascending times: t0, the grid k * period strictly inside (t0, t1), and t1.

    The grid is anchored at 0 (the trajectory start), so a controller sampling every
    ``period`` from the start hits the points. When that would give more than
    ``max_points`` points, they are spread evenly instead (wider spacing).
    """
    if not (math.isfinite(t0) and math.isfinite(t1) and t1 >= t0):
        raise ValueError(f'need finite t0 <= t1, got {t0!r}, {t1!r}')
    if not period > 0.0 or max_points < 2:
        raise ValueError(f'need period > 0 and max_points >= 2, got {period!r}, {max_points}')
    if t1 - t0 <= TIME_EPS_S:
        return np.array([t0]) if t1 == t0 else np.array([t0, t1])
    if (t1 - t0) / period + 2 > max_points:
        return np.linspace(t0, t1, max_points)
    k0 = math.floor(t0 / period) + 1
    k1 = math.ceil(t1 / period) - 1
    grid = np.arange(k0, k1 + 1, dtype=float) * period
    grid = grid[(grid > t0 + TIME_EPS_S) & (grid < t1 - TIME_EPS_S)]
    return np.concatenate(([t0], grid, [t1]))


def trajectory_arrays(path: PlannedPath, times: np.ndarray, gains: Optional[GainPlan] = None,
                      segment: int = 0) -> TrajectoryArrays:
    """Sample ``path`` at ``times`` (s) and attach the gains of ``segment`` (if any)."""
    r, rd, rdd, _ = path.sample_many(times)
    g = gains.gains_for(segment, r) if gains is not None else None
    return TrajectoryArrays(np.asarray(times, dtype=float), r, rd, rdd, g)


def segment_arrays(path: PlannedPath, period: float, max_points: int,
                   gains: Optional[GainPlan] = None, segment: int = 0) -> TrajectoryArrays:
    """Return the points of a planned segment from 0 to the end of its motion (at rest).

    The plan's time for the waypoint's gripper action (its nominal duration) is not in the
    points: the generator does the action itself once the controller reports the motion
    done (holding the last point meanwhile), so a hold in the reference would only make
    the action wait that long first.
    """
    end = max(seg.motion_end_s for seg in path.segments) if path.segments else 0.0
    return trajectory_arrays(path, point_times(0.0, end, period, max_points), gains, segment)


def stop_arrays(path: PlannedPath, t_now: float, lead: float, limits: SegmentLimits,
                period: float, max_points: int, gains: Optional[GainPlan] = None,
                segment: int = 0) -> Optional[TrajectoryArrays]:
    """Return a trajectory that follows ``path`` up to t_now + lead, then stops (jerk-limited).

    Times are those of ``path`` (publish it with the start of the trajectory being
    followed): the points of ``path`` from the grid point at or before ``t_now`` up to
    ``t_stop = t_now + lead``, then ruckig's time-optimal stop from the reference state
    at t_stop (trajectory.stop_trajectory), the last point at rest. Returns None when the
    path is at rest by t_stop anyway (nothing to stop).
    """
    t_stop = max(t_now, 0.0) + lead
    moving_until = max(seg.motion_end_s for seg in path.segments)
    if t_stop >= moving_until:
        return None
    s = path.sample(t_stop)
    stop = stop_trajectory(s.r, s.rd, s.rdd, limits)
    t_first = max(0.0, math.floor(max(t_now, 0.0) / period) * period)
    head_t = point_times(t_first, t_stop, period, max_points)
    tail_t = point_times(t_stop, t_stop + stop.duration, period, max_points)[1:]
    tau = tail_t - t_stop
    if tau.size:
        tau[-1] = stop.duration  # exactly: the last point is the stop's end, at rest
    r0, rd0, rdd0, _ = path.sample_many(head_t)
    r1, rd1, rdd1, _ = stop.sample_many(tau)
    r = np.vstack([r0, r1])
    g = gains.gains_for(segment, r) if gains is not None else None
    return TrajectoryArrays(np.concatenate([head_t, tail_t]), r, np.vstack([rd0, rd1]),
                            np.vstack([rdd0, rdd1]), g)


def path_progress(plan: PlannedPath, segment: int, motion_time: Optional[float] = None,
                  action_time: Optional[float] = None, last: Optional[int] = None) -> float:
    """Return progress in [0, 1] of the planned duration (motions + nominal actions).

    ``motion_time``: time into the motion of the run from ``segment`` to ``last``
    (default: ``segment`` alone); ``action_time``: time into the gripper action of
    ``segment`` (its motion is then complete). Both None: the segment's start.
    """
    if plan.duration <= 0.0:
        return 1.0
    seg = plan.segments[segment]
    t = seg.start_s
    if action_time is not None:
        t = seg.motion_end_s + min(max(action_time, 0.0), seg.end_s - seg.motion_end_s)
    elif motion_time is not None:
        end = plan.segments[segment if last is None else last].motion_end_s
        t = seg.start_s + min(max(motion_time, 0.0), end - seg.start_s)
    return min(1.0, max(0.0, t / plan.duration))


class ErrorStats:
    """Running RMS and maximum of |error| per axis (m)."""

    def __init__(self) -> None:
        self.count = 0
        """Samples added."""
        self._sum_sq = [0.0, 0.0, 0.0]
        self._max = [0.0, 0.0, 0.0]

    def add(self, e0: float, e1: float, e2: float) -> None:
        """Add one error sample (three floats, so it stays cheap at 1.1 kHz)."""
        self.count += 1
        s, m = self._sum_sq, self._max
        s[0] += e0 * e0
        s[1] += e1 * e1
        s[2] += e2 * e2
        a0, a1, a2 = abs(e0), abs(e1), abs(e2)
        if a0 > m[0]:
            m[0] = a0
        if a1 > m[1]:
            m[1] = a1
        if a2 > m[2]:
            m[2] = a2

    def rms(self) -> list[float]:
        """Return the RMS error per axis (0 without samples)."""
        if self.count == 0:
            return [0.0, 0.0, 0.0]
        return [math.sqrt(x / self.count) for x in self._sum_sq]

    def max(self) -> list[float]:
        """Return the largest |error| per axis."""
        return list(self._max)

