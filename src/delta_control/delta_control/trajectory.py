"""Jerk-limited, C2 task-space reference trajectories along straight lines between waypoints.

Each straight segment is a 1-DoF ruckig profile along its line (minimum time within the
per-axis limits, rest to rest). A waypoint with a blend radius is passed without stopping:
the next segment's profile starts before the previous one has ended, and the two are added
(`plan_path`, docs/trajectories.md), so the path leaves the first line and joins the
second within the radius, and is exactly on the lines elsewhere. `check_path` samples a
plan at the control loop's period and checks limits, lines, blends, workspace and
continuity.

One module though over 800 lines: planning (plan_path), sampling and checking (check_path)
share the segment, blend and limit types and form one layer under the trajectory generator.
"""

from __future__ import annotations

import bisect
import dataclasses
from dataclasses import dataclass
import enum
import math
from typing import Callable, Iterable, Sequence

import numpy as np
import numpy.typing as npt
import ruckig

from delta_control.errors import DeltaControlError, KinematicsError

__all__ = [
    'APPROACH_LIMITS',
    'CHECK_ERRORS',
    'CHECK_PERIOD_S',
    'NOMINAL_CLOSE_S',
    'NOMINAL_OPEN_S',
    'STOP_COLLINEAR_TOL',
    'STRAIGHTNESS_TOL_M',
    'TRAVEL_LIMITS',
    'GainProfile',
    'GripperAction',
    'GripperCommand',
    'GripperEvent',
    'Path',
    'PathCheck',
    'PathError',
    'PlannedPath',
    'SegmentLimits',
    'SegmentTiming',
    'TrajectoryError',
    'TrajectorySample',
    'Waypoint',
    'check_path',
    'pick_and_place_path',
    'plan_path',
    'stop_trajectory',
]

Vector3 = tuple[float, float, float]
"""A 3-vector in frame ``delta_base`` (x, y, z with z pointing down)."""

LimitValue = float | Vector3
"""One limit: a scalar (the same bound on each axis) or one bound per axis."""

PointCheck = Callable[[np.ndarray], object]
"""``check_point(p)``: raises a ValueError or KinematicsError when ``p`` is unreachable."""

SegmentCheck = Callable[[np.ndarray, np.ndarray], object]
"""``check_segment(p0, p1)``: raises a ValueError or KinematicsError when p0->p1 is bad."""

PointsCheck = Callable[[np.ndarray], object]
"""``check_points(points)``: points (N, 3); raises a ValueError or KinematicsError naming the
first bad one (e.g. with delta_control.kinematics.reachability, N points in one call)."""

CHECK_ERRORS = (ValueError, KinematicsError)
"""Errors of the injected checks that plan_path reports as PathError; others propagate.

KinematicsError is listed because errors.SingularityError is not a ValueError.
"""

STRAIGHTNESS_TOL_M = 1e-9
"""Largest distance (m) of a sample from its segment's line that check_path accepts outside
the blends (relative to max(1 m, |position|))."""

CHECK_PERIOD_S = 1.0 / 1100.0
"""Sampling period (s) of check_path by default: the hardware loop's (1.1 kHz)."""

# Nominal durations of the gripper events. The executing node watches the finger state
# and may hold the path clock inside an event (the reference is at rest there); these
# numbers only make the schedule and the demo timing realistic. The paper's gripper is
# velocity-driven through a large gear ratio: about 10 mm of finger travel per event.
NOMINAL_OPEN_S = 0.25
"""Nominal time (s) for the fingers to open."""

NOMINAL_CLOSE_S = 0.35
"""Nominal time (s) for the fingers to close until both touch the piece."""


class TrajectoryError(DeltaControlError, ValueError):
    """Base class of the errors raised by this module (a ValueError: bad input)."""


class PathError(TrajectoryError):
    """A path cannot be planned; the message names the first bad waypoint and the reason."""

    def __init__(self, message: str, index: int | None = None,
                 position: Sequence[float] | None = None) -> None:
        """Keep the waypoint index (None: the start or the whole path) and its position."""
        super().__init__(message)
        self.index = index
        """Index of the first bad waypoint in the list given to plan_path; None for start."""
        self.position = None if position is None else tuple(float(x) for x in position)
        """The offending position (m, delta_base), when there is one."""


def _vector3(value: object, name: str) -> Vector3:
    """Return ``value`` as a tuple of three finite floats or raise ValueError naming it."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be a 3-vector of numbers, got {value!r}') from exc
    if arr.shape != (3,):
        raise ValueError(f'{name} must be a 3-vector, got shape {arr.shape}: {value!r}')
    if not np.all(np.isfinite(arr)):
        raise ValueError(f'{name} must be finite, got {arr.tolist()}')
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _positive_limit(value: object, name: str) -> LimitValue:
    """Return a limit as a float or a 3-tuple of floats; finite and > 0 or ValueError."""
    if isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool):
        scalar = float(value)
        if not (math.isfinite(scalar) and scalar > 0.0):
            raise ValueError(f'SegmentLimits.{name} must be finite and > 0, got {scalar!r}')
        return scalar
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f'SegmentLimits.{name} must be a number or a 3-vector, got {value!r}') from exc
    if arr.shape != (3,):
        raise ValueError(
            f'SegmentLimits.{name} must be a number or a 3-vector, got shape {arr.shape}')
    if not (np.all(np.isfinite(arr)) and np.all(arr > 0.0)):
        raise ValueError(
            f'SegmentLimits.{name} must be finite and > 0 on every axis, got {arr.tolist()}')
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _nonnegative_vector3(value: object, name: str) -> Vector3:
    """Return a finite, non-negative 3-vector or raise ValueError naming it."""
    vec = _vector3(value, name)
    if min(vec) < 0.0:
        raise ValueError(f'{name} must be >= 0 on every axis, got {list(vec)}')
    return vec


@dataclass(frozen=True)
class SegmentLimits:
    """Kinematic bounds of one segment, per task-space axis of frame ``delta_base``.

    A scalar bounds each axis by the same value (a bound on |ẋ|, |ẏ|, |ż| separately, not on
    the speed norm); a 3-sequence bounds x, y, z separately.
    """

    v_max: LimitValue
    """Velocity bound (m/s), > 0."""
    a_max: LimitValue
    """Acceleration bound (m/s²), > 0."""
    j_max: LimitValue
    """Jerk bound (m/s³), > 0."""

    def __post_init__(self) -> None:
        """Validate every field: finite and > 0, scalar or 3-vector."""
        for name in ('v_max', 'a_max', 'j_max'):
            object.__setattr__(self, name, _positive_limit(getattr(self, name), name))

    def per_axis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return (v_max, a_max, j_max) as three (3,) arrays (m/s, m/s², m/s³)."""
        return (np.broadcast_to(np.asarray(self.v_max, dtype=float), (3,)).copy(),
                np.broadcast_to(np.asarray(self.a_max, dtype=float), (3,)).copy(),
                np.broadcast_to(np.asarray(self.j_max, dtype=float), (3,)).copy())


@dataclass(frozen=True)
class GainProfile:
    """Outer-loop gains to attach to a segment: v = kp e + kv ė + r̈ (paper eq. 21) and k*.

    The gain schedule "softer near the board" lives in control.py; this is only the hook
    that lets a waypoint carry explicit gains to the controller.
    """

    kp: Vector3
    """Position gains per axis (1/s²), >= 0 (kp = 0 is common for contact, paper sec. 3)."""
    kv: Vector3
    """Velocity gains per axis (1/s), >= 0."""
    k_star: float = 0.0
    """Tactile force feedback gain k* (m/(s²·N)), >= 0; 0 disables it."""
    ramp_s: float = 0.0
    """Time (s) over which the controller ramps to these gains, >= 0."""

    def __post_init__(self) -> None:
        """Validate: finite and non-negative."""
        object.__setattr__(self, 'kp', _nonnegative_vector3(self.kp, 'GainProfile.kp'))
        object.__setattr__(self, 'kv', _nonnegative_vector3(self.kv, 'GainProfile.kv'))
        for name in ('k_star', 'ramp_s'):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f'GainProfile.{name} must be finite and >= 0, got {value!r}')
            object.__setattr__(self, name, value)


class GripperCommand(enum.Enum):
    """What the gripper does once the reference has come to rest at a waypoint."""

    NONE = 'none'
    """Nothing; the path continues at once."""
    OPEN = 'open'
    """Open the fingers (event; target: finger opening in m, None = fully open)."""
    CLOSE_UNTIL_CONTACT = 'close_until_contact'
    """Close until both fingers touch (event; target: contact force in N, None = default)."""
    WAIT = 'wait'
    """Dwell: hold the reference for ``duration_s``."""


@dataclass(frozen=True)
class GripperAction:
    """A gripper action at a waypoint; the reference is held there for ``duration_s``."""

    command: GripperCommand = GripperCommand.NONE
    """What to do (a GripperCommand or its string value)."""
    duration_s: float = 0.0
    """Nominal duration (s) of the action, during which the reference is held."""
    target: float | None = None
    """OPEN: finger opening (m); CLOSE_UNTIL_CONTACT: contact force (N); None: default."""

    def __post_init__(self) -> None:
        """Validate the combination of command, duration and target."""
        try:
            command = GripperCommand(self.command)
        except ValueError as exc:
            raise ValueError(f'GripperAction.command unknown: {self.command!r}') from exc
        object.__setattr__(self, 'command', command)
        duration = float(self.duration_s)
        if not (math.isfinite(duration) and duration >= 0.0):
            raise ValueError(f'GripperAction.duration_s must be finite and >= 0, got {duration}')
        object.__setattr__(self, 'duration_s', duration)
        if command is GripperCommand.NONE and duration != 0.0:
            raise ValueError('GripperAction none must have duration_s 0 (use wait)')
        if command is GripperCommand.WAIT and duration <= 0.0:
            raise ValueError('GripperAction wait needs duration_s > 0')
        if self.target is not None:
            if command in (GripperCommand.NONE, GripperCommand.WAIT):
                raise ValueError(f'GripperAction {command.value} takes no target')
            target = float(self.target)
            if not math.isfinite(target) or target < 0.0:
                raise ValueError(f'GripperAction.target must be finite and >= 0, got {target}')
            object.__setattr__(self, 'target', target)

    @classmethod
    def wait(cls, duration_s: float) -> GripperAction:
        """Hold the reference at the waypoint for ``duration_s`` seconds."""
        return cls(GripperCommand.WAIT, duration_s)

    @classmethod
    def open(cls, duration_s: float = NOMINAL_OPEN_S,
             width_m: float | None = None) -> GripperAction:
        """Open the fingers (to ``width_m`` if given), nominally taking ``duration_s``."""
        return cls(GripperCommand.OPEN, duration_s, width_m)

    @classmethod
    def close_until_contact(cls, duration_s: float = NOMINAL_CLOSE_S,
                            force_n: float | None = None) -> GripperAction:
        """Close the fingers until contact (force ``force_n``), nominally ``duration_s``."""
        return cls(GripperCommand.CLOSE_UNTIL_CONTACT, duration_s, force_n)


_NO_ACTION = GripperAction()


@dataclass(frozen=True)
class Waypoint:
    """A point the reference moves to in a straight line; it stops there or blends past it."""

    position: Vector3
    """Target gripper centre (m) in frame ``delta_base`` (z down)."""
    limits: SegmentLimits | None = None
    """Limits of the segment that ends here; None: plan_path's ``default_limits``."""
    action: GripperAction = _NO_ACTION
    """Gripper action (or dwell) once at rest here."""
    gains: GainProfile | None = None
    """Gains for the segment ending here and its action; None: the controller's schedule."""
    blend_radius: float = 0.0
    """Blend tolerance (m), >= 0: the path may leave the lines to and from this waypoint
    within this distance of it and not stop; 0: come to rest here. A waypoint with an
    action, the last one, and one next to a zero-length segment always come to rest."""

    def __post_init__(self) -> None:
        """Validate: a finite 3-vector, typed limits/action/gains, a blend radius >= 0."""
        object.__setattr__(self, 'position', _vector3(self.position, 'Waypoint.position'))
        radius = self.blend_radius
        if isinstance(radius, bool) or not isinstance(radius, (int, float, np.floating,
                                                              np.integer)):
            raise ValueError(f'Waypoint.blend_radius must be a number, got {radius!r}')
        if not (math.isfinite(float(radius)) and float(radius) >= 0.0):
            raise ValueError(f'Waypoint.blend_radius must be finite and >= 0, got {radius!r}')
        object.__setattr__(self, 'blend_radius', float(radius))
        if self.limits is not None and not isinstance(self.limits, SegmentLimits):
            raise ValueError(f'Waypoint.limits must be SegmentLimits or None, '
                             f'got {type(self.limits).__name__}')
        if not isinstance(self.action, GripperAction):
            raise ValueError(f'Waypoint.action must be a GripperAction, '
                             f'got {type(self.action).__name__}')
        if self.gains is not None and not isinstance(self.gains, GainProfile):
            raise ValueError(f'Waypoint.gains must be GainProfile or None, '
                             f'got {type(self.gains).__name__}')


@dataclass(frozen=True)
class Path:
    """A start position and the waypoints to visit from it, in order."""

    waypoints: tuple[Waypoint, ...]
    """The waypoints, in order."""
    start: Vector3
    """Where the reference starts, at rest (m, ``delta_base``)."""

    def __post_init__(self) -> None:
        """Validate: Waypoint objects (a list is stored as a tuple), a finite start."""
        waypoints = tuple(self.waypoints)
        for index, wp in enumerate(waypoints):
            if not isinstance(wp, Waypoint):
                raise ValueError(f'Path.waypoints[{index}] must be a Waypoint, '
                                 f'got {type(wp).__name__}')
        object.__setattr__(self, 'waypoints', waypoints)
        object.__setattr__(self, 'start', _vector3(self.start, 'Path.start'))

    def plan(self, default_limits: SegmentLimits, check_point: PointCheck | None = None,
             check_segment: SegmentCheck | None = None) -> PlannedPath:
        """Plan this path: ``plan_path(self.start, self.waypoints, ...)``."""
        return plan_path(self.start, self.waypoints, default_limits, check_point,
                         check_segment)


@dataclass(frozen=True, eq=False, slots=True)
class TrajectorySample:
    """The reference at one time: r, ṙ, r̈ in frame ``delta_base`` (z down)."""

    t: float
    """Time (s) since the start of the planned path."""
    r: np.ndarray
    """Reference position (m), shape (3,)."""
    rd: np.ndarray
    """Reference velocity ṙ (m/s), shape (3,)."""
    rdd: np.ndarray
    """Reference acceleration r̈ (m/s²), shape (3,)."""
    segment_index: int
    """Index of the segment (= waypoint it moves to or acts at) that contains t."""
    done: bool
    """True once t >= duration: the reference holds the last point."""


@dataclass(frozen=True)
class SegmentTiming:
    """Schedule of one segment: the motion to waypoint ``index``, then its action."""

    index: int
    """Segment index = index of its waypoint in the planned list."""
    start_s: float
    """Time (s) the motion starts."""
    motion_end_s: float
    """Time (s) this segment's motion ends at the waypoint (= action start); the reference
    is at rest there unless the waypoint is blended (``blend_s`` > 0)."""
    end_s: float
    """Time (s) the action ends; the next segment's motion starts at ``end_s - blend_s``."""
    start_position: Vector3
    """Where the motion starts (m, ``delta_base``)."""
    end_position: Vector3
    """Where the motion ends (m, ``delta_base``)."""
    limits: SegmentLimits
    """The limits the motion was planned with (per axis, as given)."""
    action: GripperAction
    """The action at the end of the segment."""
    gains: GainProfile | None
    """Gains attached to the segment (None: the controller's schedule)."""
    blend_radius: float = 0.0
    """The waypoint's blend tolerance (m) as planned: 0 where the reference comes to rest."""
    blend_s: float = 0.0
    """How long (s) before this motion ends the next one starts (they add up: the blend);
    0: at rest at the waypoint."""

    @property
    def stops(self) -> bool:
        """Return whether the reference comes to rest at the end of this segment."""
        return self.blend_s == 0.0


@dataclass(frozen=True)
class GripperEvent:
    """A scheduled gripper action (open, close until contact, or dwell)."""

    segment_index: int
    """Segment/waypoint at which it happens."""
    command: GripperCommand
    """What to do."""
    start_s: float
    """Time (s) at which it starts (the reference is at rest from then on)."""
    end_s: float
    """Nominal end time (s); the reference is held until then."""
    position: Vector3
    """Where the gripper is held meanwhile (m, ``delta_base``)."""
    target: float | None
    """The action's target (see GripperAction.target)."""


class _LineMotion:
    """A 1-DoF ruckig motion s(τ) along the straight line r = origin + s u, by jerk phases.

    The phases (constant jerk each: s piecewise cubic) are integrated from the start state,
    so that many times are evaluated at once and the extrema of two motions added together
    are found exactly at their knots; test_trajectory holds it equal to ruckig's at_time.
    Before 0 the motion is at its start state, after ``duration`` at its end state.
    """

    __slots__ = ('origin', 'u', 'length', 'duration', 'knots', 'end_state', '_knot_list',
                 '_s', '_v', '_a', '_j', '_traj')

    def __init__(self, origin: np.ndarray, u: np.ndarray, length: float,
                 traj: ruckig.Trajectory, v0: float = 0.0, a0: float = 0.0) -> None:
        """Build from a solved 1-DoF trajectory starting at s = 0 with ṡ = v0, s̈ = a0."""
        self.origin = np.array(origin, dtype=float)
        self.u = np.array(u, dtype=float)
        self.length = float(length)
        """Planned length (m) for a segment to a waypoint; the stop's travel for a stop."""
        self.duration = float(traj.duration)
        self._traj = traj
        prof = traj.profiles[0][0]
        phases: list[tuple[float, float]] = []
        if prof.brake.duration > 0.0:
            phases += list(zip(prof.brake.t, prof.brake.j))
        phases += list(zip(prof.t, prof.j))
        if prof.accel.duration > 0.0:
            phases += list(zip(prof.accel.t, prof.accel.j))
        phases = [(float(dt), float(j)) for dt, j in phases if dt > 0.0] or [(0.0, 0.0)]
        knots, s_list, v_list, a_list, j_list = [0.0], [], [], [], []
        s, v, a = 0.0, float(v0), float(a0)
        for dt, j in phases:
            s_list.append(s)
            v_list.append(v)
            a_list.append(a)
            j_list.append(j)
            s, v, a = (s + dt * (v + dt * (a / 2.0 + dt * j / 6.0)), v + dt * (a + dt * j / 2.0),
                       a + dt * j)
            knots.append(knots[-1] + dt)
        self.knots = np.array(knots)
        """Phase boundaries (s), from 0 to the sum of the phases (= duration, rounding)."""
        self.end_state = (s, v, a)
        """(s, ṡ, s̈) at the end."""
        self._knot_list = knots[:-1]
        self._s, self._v = np.array(s_list), np.array(v_list)
        self._a, self._j = np.array(a_list), np.array(j_list)

    def scalar(self, tau: float) -> tuple[float, float, float, float]:
        """Return s, ṡ, s̈, s⃛ at local time ``tau`` (s), clamped to [0, duration]."""
        if tau <= 0.0:
            k, dt = 0, 0.0
        else:
            tau = min(tau, float(self.knots[-1]))
            k = bisect.bisect_right(self._knot_list, tau) - 1
            dt = tau - self._knot_list[k]
        s, v, a, j = (float(self._s[k]), float(self._v[k]), float(self._a[k]),
                      float(self._j[k]))
        return (s + dt * (v + dt * (a / 2.0 + dt * j / 6.0)), v + dt * (a + dt * j / 2.0),
                a + dt * j, j)

    def many(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Return s, ṡ, s̈, s⃛ at many local times (clamped; s⃛ = 0 outside (0, duration))."""
        tc = np.clip(tau, 0.0, self.knots[-1])
        k = np.clip(np.searchsorted(self.knots, tc, side='right') - 1, 0, self._s.size - 1)
        dt = tc - self.knots[k]
        s, v, a, j = self._s[k], self._v[k], self._a[k], self._j[k]
        jerk = np.where((tau > 0.0) & (tau < self.knots[-1]), j, 0.0)
        return (s + dt * (v + dt * (a / 2.0 + dt * j / 6.0)), v + dt * (a + dt * j / 2.0),
                a + dt * j, jerk)

    def state(self, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return r, ṙ, r̈ at local time ``tau`` (s)."""
        s, v, a, _ = self.scalar(tau)
        return self.origin + s * self.u, v * self.u, a * self.u

    def time_at(self, s: float) -> float:
        """Return the first local time (s) at which the motion reaches arc length ``s``."""
        if s <= 0.0:
            return 0.0
        found = self._traj.get_first_time_at_position(0, s)
        if found is not None:
            return float(found)
        lo, hi = 0.0, self.duration        # monotone s: bisect
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if self.scalar(mid)[0] < s else (lo, mid)
        return hi


class _FreeMotion:
    """A 3-DoF ruckig trajectory (a stop that is not along a line), sampled by at_time."""

    __slots__ = ('traj', 'duration')

    def __init__(self, traj: ruckig.Trajectory) -> None:
        """Wrap a solved 3-DoF trajectory."""
        self.traj = traj
        self.duration = float(traj.duration)

    def state(self, tau: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return r, ṙ, r̈ at local time ``tau`` (s)."""
        p, v, a = self.traj.at_time(min(max(tau, 0.0), self.duration))
        return np.array(p), np.array(v), np.array(a)


_Motion = _LineMotion | _FreeMotion


class PlannedPath:
    """A planned reference: one motion per segment (or none), holds, blends; sampled by time.

    Segment i's motion runs from ``start_s`` to ``motion_end_s``; at a blended waypoint
    the next motion starts ``blend_s`` before that and, while both run, the reference is
    the sum of the two (at most two run at once).
    """

    def __init__(self, start: Vector3, segments: Sequence[SegmentTiming],
                 motions: Sequence[_Motion | None]) -> None:
        """Build from the segment schedule and one motion (or None) per segment.

        Use plan_path or stop_trajectory rather than this constructor.
        """
        if not segments or len(segments) != len(motions):
            raise TrajectoryError('PlannedPath needs one motion slot per segment, >= 1')
        self._start = start
        self._segments = tuple(segments)
        self._motions = tuple(motions)
        self._starts = [seg.start_s for seg in self._segments]
        self._motion_ends = [seg.motion_end_s for seg in self._segments]
        self._motion_durations = [seg.motion_end_s - seg.start_s for seg in self._segments]
        self._ends = [seg.end_position for seg in self._segments]
        self._ends_arr = np.array(self._ends)
        self._first_arr = np.array([seg.start_position for seg in self._segments])
        self._duration = self._segments[-1].end_s
        self._events = tuple(
            GripperEvent(seg.index, seg.action.command, seg.motion_end_s, seg.end_s,
                         seg.end_position, seg.action.target)
            for seg in self._segments if seg.action.command is not GripperCommand.NONE)

    @property
    def start(self) -> Vector3:
        """Start position (m, ``delta_base``)."""
        return self._start

    @property
    def path(self) -> Path:
        """The planned path: start and waypoints with the limits actually used."""
        return Path(tuple(Waypoint(seg.end_position, seg.limits, seg.action, seg.gains,
                                   seg.blend_radius)
                          for seg in self._segments), self._start)

    @property
    def end(self) -> Vector3:
        """Final position (m, ``delta_base``), held after ``duration``."""
        return self._ends[-1]

    @property
    def duration(self) -> float:
        """Total time (s), motions plus actions, less the blends' overlaps."""
        return self._duration

    @property
    def segments(self) -> tuple[SegmentTiming, ...]:
        """Schedule of every segment, in order."""
        return self._segments

    @property
    def events(self) -> tuple[GripperEvent, ...]:
        """Gripper events and dwells in time order (every action that is not none)."""
        return self._events

    def runs(self) -> list[tuple[int, int]]:
        """Return (first, last) segment indices of each stretch that ends at rest, in order.

        The reference is at rest at the start and at the end of each run, and moves without
        stopping through the waypoints inside one (their blends).
        """
        out, first = [], 0
        for seg in self._segments:
            if seg.stops:
                out.append((first, seg.index))
                first = seg.index + 1
        return out

    def run(self, first: int, last: int) -> PlannedPath:
        """Return segments ``first``..``last`` (a run: see runs) as a plan of their own.

        Its time starts at segment ``first``'s start, its segments are numbered from 0, and
        it samples as this plan does from there (the same motions).
        """
        if not (0 <= first <= last < len(self._segments)) or not self._segments[last].stops:
            raise TrajectoryError(f'segments {first}-{last} are not a run of this plan')
        if first > 0 and not self._segments[first - 1].stops:
            raise TrajectoryError(f'segment {first} starts inside a blend')
        t0 = self._segments[first].start_s
        segs = [dataclasses.replace(seg, index=seg.index - first, start_s=seg.start_s - t0,
                                    motion_end_s=seg.motion_end_s - t0, end_s=seg.end_s - t0)
                for seg in self._segments[first:last + 1]]
        return PlannedPath(self._segments[first].start_position, segs,
                           self._motions[first:last + 1])

    def segment_index_at(self, t: float) -> int:
        """Return the index of the segment containing time ``t`` (s), clamped to the path.

        Within a blend that is the segment after the blended waypoint.
        """
        i = bisect.bisect_right(self._starts, t) - 1
        return 0 if i < 0 else i

    def gains_at(self, t: float) -> GainProfile | None:
        """Return the gains attached to the segment containing time ``t`` (s), if any."""
        return self._segments[self.segment_index_at(t)].gains

    def sample(self, t: float) -> TrajectorySample:
        """Return r, ṙ, r̈ at time ``t`` (s) from the start (before 0: the start state).

        After ``duration`` the last point is held at rest. Cost: one bisect and one or two
        motion evaluations.
        """
        if not math.isfinite(t):
            raise ValueError(f'sample time must be finite, got {t!r}')
        tc = t if t > 0.0 else 0.0
        i = bisect.bisect_right(self._starts, tc) - 1
        if i < 0:
            i = 0
        tau = tc - self._starts[i]
        motion = self._motions[i]
        if motion is not None and tau < self._motion_durations[i]:
            r, v, a = motion.state(tau)
            if i > 0 and tc < self._motion_ends[i - 1]:
                before = self._motions[i - 1]
                assert before is not None
                r0, v0, a0 = before.state(tc - self._starts[i - 1])
                r, v, a = r + (r0 - self._ends_arr[i - 1]), v + v0, a + a0
            return TrajectorySample(t, r, v, a, i, False)
        return TrajectorySample(t, np.array(self._ends[i]), np.zeros(3), np.zeros(3), i,
                                tc >= self._duration)

    def sample_many(self, times: Iterable[float]) -> tuple[np.ndarray, np.ndarray,
                                                            np.ndarray, np.ndarray]:
        """Sample at many times; return r, ṙ, r̈ as (n, 3) arrays and the segment indices."""
        r, rd, rdd, _, idx = self._sample_arrays(np.asarray(list(times), dtype=float))
        return r, rd, rdd, idx

    def _sample_arrays(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                     np.ndarray, np.ndarray]:
        """Return r, ṙ, r̈, r⃛ (n, 3) and segment indices at times ``t`` (vectorised).

        r⃛ is exact for line motions and 0 for a 3-DoF stop (not needed there). Sorted
        times are cut into each motion's stretch with searchsorted; others are sorted first.
        """
        order = None
        if t.size > 1 and np.any(np.diff(t) < 0.0):
            order = np.argsort(t, kind='stable')
            t = t[order]
        tc = np.maximum(t, 0.0)
        starts = np.asarray(self._starts)
        idx = np.maximum(np.searchsorted(starts, tc, side='right') - 1, 0)
        moving = tc < np.asarray(self._motion_ends)[idx]
        r = np.where(moving[:, None], self._first_arr[idx], self._ends_arr[idx])
        rd = np.zeros((t.size, 3))
        rdd = np.zeros((t.size, 3))
        rddd = np.zeros((t.size, 3))
        n = len(self._motions)
        for k, motion in enumerate(self._motions):
            if motion is None:
                continue
            # Its own stretch: from its start to its end or the next start; then, in a
            # blend, the next segment's first part that it overlaps.
            own_end = self._motion_ends[k] if k + 1 == n else min(self._motion_ends[k],
                                                                  self._starts[k + 1])
            spans = [(self._starts[k], own_end, None)]
            if self._segments[k].blend_s > 0.0:
                spans.append((self._starts[k + 1], self._motion_ends[k], self._ends_arr[k]))
            for t0, t1, base in spans:
                lo, hi = np.searchsorted(tc, [t0, t1], side='left')
                if hi <= lo:
                    continue
                sl = slice(int(lo), int(hi))
                tau = tc[sl] - self._starts[k]
                if isinstance(motion, _LineMotion):
                    # r starts as the segment's start (= the motion's origin): add s u.
                    s, v, a, j = motion.many(tau)
                    step = np.outer(s, motion.u)
                    r[sl] += step if base is None else step + (motion.origin - base)
                    rd[sl] += np.outer(v, motion.u)
                    rdd[sl] += np.outer(a, motion.u)
                    rddd[sl] += np.outer(j, motion.u)
                else:
                    states = [motion.state(float(x)) for x in tau]
                    r[sl] = np.array([x[0] for x in states])
                    rd[sl] = np.array([x[1] for x in states])
                    rdd[sl] = np.array([x[2] for x in states])
        if order is not None:
            back = np.empty_like(order)
            back[order] = np.arange(order.size)
            r, rd, rdd, rddd, idx = r[back], rd[back], rdd[back], rddd[back], idx[back]
        return r, rd, rdd, rddd, idx


def _line_limits(u: np.ndarray, limits: SegmentLimits) -> tuple[float, float, float]:
    """Return the bounds on ṡ, s̈, s⃛ along r = r0 + s u that the per-axis limits give.

    |ẋ_i| = |u_i| ṡ: the path bound is min over the moving axes of limit_i / |u_i|.
    """
    moving = np.abs(u) > 0.0
    return tuple(float(np.min(lim[moving] / np.abs(u[moving])))  # type: ignore[return-value]
                 for lim in limits.per_axis())


def _calculate_once(otg: ruckig.Ruckig, inp: ruckig.InputParameter, what: str,
                    index: int | None, position: Sequence[float] | None) -> ruckig.Trajectory:
    """Run ruckig offline once and check the result; raise PathError naming ``what``."""
    traj = ruckig.Trajectory(inp.degrees_of_freedom)
    try:
        result = otg.calculate(inp, traj)
    except (ruckig.RuckigError, RuntimeError, ValueError) as exc:
        text = str(exc).strip()
        first_line = text.splitlines()[0] if text else repr(exc)
        raise PathError(f'{what}: ruckig failed: {first_line}', index, position) from exc
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise PathError(f'{what}: ruckig returned {result}', index, position)
    duration = traj.duration
    if not (math.isfinite(duration) and duration >= 0.0):
        raise PathError(f'{what}: ruckig gave a non-finite duration {duration!r}', index,
                        position)
    return traj


_RETRY_SHRINK = (0.0, 1e-9, 1e-6, 1e-4)
"""Relative reductions of all limits tried in turn when ruckig fails on a segment.

Community ruckig 0.19 fails ("error in step 1") on inputs that sit exactly on a boundary
between profile types, e.g. a rest-to-rest move of d = 2 a³/j² that just reaches a_max:
5 cm at 1 m/s, 10 m/s², 200 m/s³ (our travel limits) or 3 cm at 0.6, 6, 120. About 0.5 %
of round-number moves hit one. Scaling the limits by (1 - δ) is the same as scaling the
distance by 1/(1 - δ), which leaves the boundary; the plan is then slower by a relative
δ at most and still within the limits.
"""


def _calculate(otg: ruckig.Ruckig, inp: ruckig.InputParameter, what: str,
               index: int | None, position: Sequence[float] | None,
               verify: Callable[[ruckig.Trajectory], None] | None = None
               ) -> ruckig.Trajectory:
    """Run ruckig offline and verify the result, retrying with the limits shrunk a little.

    Raises the first attempt's PathError when every attempt fails.
    """
    limits = (list(inp.max_velocity), list(inp.max_acceleration), list(inp.max_jerk))
    first_error: PathError | None = None
    for shrink in _RETRY_SHRINK:
        factor = 1.0 - shrink
        inp.max_velocity = [x * factor for x in limits[0]]
        inp.max_acceleration = [x * factor for x in limits[1]]
        inp.max_jerk = [x * factor for x in limits[2]]
        try:
            traj = _calculate_once(otg, inp, what, index, position)
            if verify is not None:
                verify(traj)
            return traj
        except PathError as exc:
            first_error = exc if first_error is None else first_error
    assert first_error is not None
    raise first_error


def _waypoint_label(index: int, position: Sequence[float]) -> str:
    """Return 'waypoint 3 [x, y, z]' for error messages."""
    return f'waypoint {index} {[float(x) for x in position]}'


def _as_waypoint(item: Waypoint | npt.ArrayLike, index: int) -> Waypoint:
    """Return ``item`` as a validated Waypoint, or raise PathError naming its index."""
    try:
        if isinstance(item, Waypoint):
            # Re-validate: a frozen dataclass can still be bypassed with object.__setattr__.
            return Waypoint(item.position, item.limits, item.action, item.gains,
                            item.blend_radius)
        return Waypoint(item)  # type: ignore[arg-type]
    except ValueError as exc:
        position = item.position if isinstance(item, Waypoint) else item
        raise PathError(f'waypoint {index} {position!r} is invalid: {exc}', index) from exc


def _run_check(check: Callable[..., object], args: tuple[np.ndarray, ...], what: str,
               index: int | None, position: Sequence[float]) -> None:
    """Call an injected check; re-raise its CHECK_ERRORS as a PathError naming ``what``."""
    try:
        check(*args)
    except CHECK_ERRORS as exc:
        raise PathError(f'{what}: {type(exc).__name__}: {exc}', index, position) from exc


def _plan_line(p0: np.ndarray, p1: np.ndarray, limits: SegmentLimits, label: str,
               index: int, jerk_scale: float = 1.0) -> _LineMotion | None:
    """Plan the rest-to-rest, minimum-time 1-DoF motion along p0 -> p1 (None: no motion).

    ``jerk_scale`` (<= 1) lowers the jerk bound, for a segment whose blends would add two
    motions' jerks beyond the limits.
    """
    d = p1 - p0
    length = float(np.linalg.norm(d))
    if length == 0.0:
        return None
    u = d / length
    v, a, j = _line_limits(u, limits)
    j *= jerk_scale
    inp = ruckig.InputParameter(1)
    inp.control_interface = ruckig.ControlInterface.Position
    inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [0.0], [0.0]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [length], [0.0], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v], [a], [j]
    what = f'segment to {label}'
    holder: list[_LineMotion] = []

    def verify(traj: ruckig.Trajectory) -> None:
        motion = _LineMotion(p0, u, length, traj)
        s_end, v_end, a_end = motion.end_state
        if abs(s_end - length) > STRAIGHTNESS_TOL_M * max(1.0, length):
            raise PathError(f'{what}: ruckig ended {s_end - length:.3g} m off the waypoint',
                            index, p1.tolist())
        if abs(v_end) > 1e-9 or abs(a_end) > 1e-6 or float(np.min(motion._v)) < -1e-12:
            raise PathError(f'{what}: ruckig did not end at rest or went backwards '
                            f'(v {v_end}, a {a_end})', index, p1.tolist())
        holder.append(motion)

    _calculate(ruckig.Ruckig(1), inp, what, index, p1.tolist(), verify)
    motion = holder[-1]
    return motion if motion.duration > 0.0 else None


def _window_extrema(first: _LineMotion, second: _LineMotion, delta: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return the exact per-axis maxima of |ṙ|, |r̈|, |r⃛| while two motions overlap.

    The first motion's last ``delta`` seconds run with the second's first ``delta``
    seconds; between the knots of both each axis is one cubic, so |r̈| peaks at a knot,
    |r⃛| is constant and |ṙ| peaks at a knot or where r̈ = 0.
    """
    off = first.duration - delta
    x = np.concatenate(([0.0, delta], first.knots - off, second.knots))
    x = np.unique(x[(x >= 0.0) & (x <= delta)])
    _, v1, a1, _ = first.many(off + x)
    _, v2, a2, _ = second.many(x)
    vel = np.outer(v1, first.u) + np.outer(v2, second.u)
    acc = np.outer(a1, first.u) + np.outer(a2, second.u)
    mid = 0.5 * (x[:-1] + x[1:])
    _, _, _, j1 = first.many(off + mid)
    _, _, _, j2 = second.many(mid)
    jerk = np.outer(j1, first.u) + np.outer(j2, second.u)
    v_max = np.max(np.abs(vel), axis=0)
    if mid.size:
        with np.errstate(divide='ignore', invalid='ignore'):
            root = -acc[:-1] / jerk             # where r̈ = 0 inside the piece, per axis
            inside = (jerk != 0.0) & (root > 0.0) & (root < np.diff(x)[:, None])
            peak = np.abs(vel[:-1] - acc[:-1] ** 2 / (2.0 * jerk))
        v_max = np.maximum(v_max, np.max(np.where(inside, peak, 0.0), axis=0))
    a_max = np.max(np.abs(acc), axis=0)
    j_max = np.max(np.abs(jerk), axis=0) if mid.size else np.zeros(3)
    return v_max, a_max, j_max


_BLEND_BISECTIONS = 24
"""Bisection steps for the largest overlap within the limits (2^-24 of the longest)."""

_LIMIT_SLACK = 1e-9
"""Relative slack on the limits in the blend search (rounding of the sums)."""


def _blend_overlap(first: _LineMotion, second: _LineMotion, radius: float,
                   limits: tuple[np.ndarray, np.ndarray, np.ndarray]) -> float:
    """Return how long (s) the second motion may start before the first one ends.

    The largest overlap with (1) the path leaving the first line no more than ``radius``
    before the waypoint and joining the second no more than ``radius`` after it (not
    needed when both run the same way: the sum stays on the line), (2) neither motion
    overlapped for more than half its duration (so a segment's middle belongs to it
    alone, and at most two motions ever add up), (3) the sum within ``limits`` on every
    axis (velocity, acceleration, jerk). (1) and (2) bound the overlap from above; (3) is
    found by bisection. While they overlap, the first motion is decelerating and the second
    accelerating, so the blend stays in the triangle of the waypoint and the two points
    where it leaves and joins the lines: within ``radius`` of the waypoint.
    """
    same_way = float(first.u @ second.u) >= 1.0 - 1e-12
    d1 = 0.5 * first.length if same_way else min(radius, 0.5 * first.length)
    d2 = 0.5 * second.length if same_way else min(radius, 0.5 * second.length)
    cap = min(first.duration - first.time_at(first.length - d1), second.time_at(d2),
              0.5 * first.duration, 0.5 * second.duration)
    if not cap > 0.0:
        return 0.0
    v_lim, a_lim, j_lim = (x * (1.0 + _LIMIT_SLACK) for x in limits)

    def within(delta: float) -> bool:
        v, a, j = _window_extrema(first, second, delta)
        return bool(np.all(v <= v_lim) and np.all(a <= a_lim) and np.all(j <= j_lim))

    if within(cap):
        return cap
    lo, hi = 0.0, cap
    for _ in range(_BLEND_BISECTIONS):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if within(mid) else (lo, mid)
    return lo


def _corner_jerk_scale(first: _LineMotion, second: _LineMotion, j_lim: np.ndarray) -> float:
    """Return the jerk scale (<= 1) of both motions that lets their blend keep the jerk limit.

    While two motions overlap, the first one's last phase (jerk +j1 along u1, its
    deceleration ending) runs with the second's first (+j2 along u2); per axis the sum
    must stay within the limit. Along box axes at right angles it does (scale 1).
    """
    j1 = float(np.max(np.abs(first._j)))
    j2 = float(np.max(np.abs(second._j)))
    total = np.abs(j1 * first.u + j2 * second.u)
    with np.errstate(divide='ignore'):
        scale = float(np.min(np.where(total > 0.0, j_lim / total, np.inf)))
    if scale >= 1.0 - _LIMIT_SLACK:        # within the limit, up to rounding
        return 1.0
    return scale * (1.0 - _LIMIT_SLACK)


def _jerk_scales(motions: list[_LineMotion | None], waypoints: Sequence[Waypoint],
                 blend_limits: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]],
                 line: Callable[[int, float], _LineMotion | None]) -> list[float]:
    """Return each segment's jerk scale, dropping blends that would not save time.

    A blend whose corner needs a lower jerk (`_corner_jerk_scale`) is kept only if its
    overlap, planned with both segments at that jerk, saves more than the slower segments
    cost (each corner judged on its own; a segment takes the lowest scale of its kept
    blends). Dropped blends are removed from ``blend_limits``: the waypoint stops.
    """
    scales = [1.0] * len(motions)
    for k in list(blend_limits):
        first, second = motions[k], motions[k + 1]
        assert first is not None and second is not None
        scale = _corner_jerk_scale(first, second, blend_limits[k][2])
        if scale >= 1.0:
            continue
        slow_first, slow_second = line(k, scale), line(k + 1, scale)
        assert slow_first is not None and slow_second is not None
        overlap = _blend_overlap(slow_first, slow_second, waypoints[k].blend_radius,
                                 blend_limits[k])
        cost = (slow_first.duration - first.duration + slow_second.duration
                - second.duration)
        if overlap > cost:
            scales[k] = min(scales[k], scale)
            scales[k + 1] = min(scales[k + 1], scale)
        else:
            del blend_limits[k]
    return scales


def plan_path(start: npt.ArrayLike, waypoints: Sequence[Waypoint | npt.ArrayLike],
              default_limits: SegmentLimits,
              check_point: PointCheck | None = None,
              check_segment: SegmentCheck | None = None,
              check_points: PointsCheck | None = None,
              period: float = CHECK_PERIOD_S) -> PlannedPath:
    """Plan straight, jerk-limited segments from ``start`` through waypoints, blending some.

    Every input is validated before anything is planned: positions finite 3-vectors,
    limits finite and > 0, blend radii finite and >= 0, ``check_point(p)`` for the start
    and each waypoint and ``check_segment(p0, p1)`` for each segment. Both checks raise
    ValueError or KinematicsError (e.g. the kinematics' UnreachableError,
    SingularityError); other exceptions propagate. The first problem is raised as a
    PathError naming the waypoint by index and value.

    Each segment is a 1-DoF ruckig motion along its line, rest to rest in minimum time
    within the segment's per-axis limits (projected on the line). At a waypoint with a
    blend radius, no action, and motions on both sides, the next motion starts before this
    one ends and the two add up (`_blend_overlap`: the path within the radius, at most
    half of either motion overlapped, the sum within the larger of the two segments'
    limits on each axis); everywhere else the path is exactly on the lines. The plan is
    then checked (`check_path`, sampled every ``period`` s, ``check_points`` for the
    blends' samples) and any failure raised as a PathError.
    """
    try:
        start_vec = _vector3(start, 'start')
    except ValueError as exc:
        raise PathError(f'start is invalid: {exc}') from exc
    if not isinstance(default_limits, SegmentLimits):
        raise PathError(f'default_limits must be SegmentLimits, '
                        f'got {type(default_limits).__name__}')
    if len(waypoints) == 0:
        raise PathError('path has no waypoints')
    if check_point is not None:
        _run_check(check_point, (np.array(start_vec),), f'start {list(start_vec)}', None,
                   start_vec)

    # Validate everything first, in waypoint order, so the first bad one is named.
    checked: list[Waypoint] = []
    previous = np.array(start_vec)
    for index, item in enumerate(waypoints):
        wp = _as_waypoint(item, index)
        label = _waypoint_label(index, wp.position)
        limits = wp.limits if wp.limits is not None else default_limits
        try:
            limits = SegmentLimits(limits.v_max, limits.a_max, limits.j_max)
        except ValueError as exc:
            raise PathError(f'{label}: bad limits: {exc}', index, wp.position) from exc
        position = np.array(wp.position)
        if check_point is not None:
            _run_check(check_point, (position.copy(),), f'{label} is unreachable', index,
                       wp.position)
        if check_segment is not None:
            _run_check(check_segment, (previous.copy(), position.copy()),
                       f'segment to {label} from {previous.tolist()} is not allowed', index,
                       wp.position)
        checked.append(Waypoint(wp.position, limits, wp.action, wp.gains, wp.blend_radius))
        previous = position

    starts = [np.array(start_vec)] + [np.array(wp.position) for wp in checked[:-1]]
    labels = [_waypoint_label(i, wp.position) for i, wp in enumerate(checked)]

    def line(k: int, scale: float = 1.0) -> _LineMotion | None:
        limits = checked[k].limits
        assert limits is not None  # filled in above
        return _plan_line(starts[k], np.array(checked[k].position), limits, labels[k], k,
                          scale)

    motions = [line(k) for k in range(len(checked))]
    blend_limits: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    for k in range(len(checked) - 1):
        wp, first, second = checked[k], motions[k], motions[k + 1]
        if (wp.blend_radius > 0.0 and wp.action.command is GripperCommand.NONE
                and first is not None and second is not None):
            lim_a, lim_b = checked[k].limits, checked[k + 1].limits
            assert lim_a is not None and lim_b is not None
            (va, aa, ja), (vb, ab, jb) = lim_a.per_axis(), lim_b.per_axis()
            blend_limits[k] = (np.maximum(va, vb), np.maximum(aa, ab), np.maximum(ja, jb))
    scales = _jerk_scales(motions, checked, blend_limits, line)
    for k, scale in enumerate(scales):
        if scale < 1.0:
            motions[k] = line(k, scale)
    overlaps = [0.0] * len(checked)
    for k, bounds in blend_limits.items():
        first, second = motions[k], motions[k + 1]
        assert first is not None and second is not None
        overlaps[k] = _blend_overlap(first, second, checked[k].blend_radius, bounds)

    segments: list[SegmentTiming] = []
    t = 0.0
    p0_tuple = start_vec
    for index, wp in enumerate(checked):
        assert wp.limits is not None
        motion = motions[index]
        motion_s = motion.duration if motion is not None else 0.0
        end_s = t + motion_s + wp.action.duration_s
        segments.append(SegmentTiming(
            index=index, start_s=t, motion_end_s=t + motion_s, end_s=end_s,
            start_position=p0_tuple, end_position=wp.position, limits=wp.limits,
            action=wp.action, gains=wp.gains,
            blend_radius=wp.blend_radius if overlaps[index] > 0.0 else 0.0,
            blend_s=overlaps[index]))
        t = end_s - overlaps[index]
        p0_tuple = wp.position
    planned = PlannedPath(start_vec, segments, motions)
    check_path(planned, period, check_points)
    return planned


@dataclass(frozen=True)
class PathCheck:
    """What check_path measured on a plan (ratios: 1 is the bound)."""

    samples: int
    """Number of sample times (every ``period`` from 0, and the end)."""
    limit_ratio: tuple[float, float, float]
    """Largest |ṙ_i| / v_max_i, |r̈_i| / a_max_i, |r⃛_i| / j_max_i over samples and axes,
    the limits in force at each sample (in a blend: the larger of its two segments')."""
    line_deviation_m: float
    """Largest distance (m) of a sample outside the blends from its straight segment."""
    blend_ratio: float
    """Largest distance from the blended waypoint / blend radius over the blends' samples
    that are off both lines (0 without such samples)."""
    continuity_ratio: tuple[float, float, float]
    """Largest sample-to-sample residuals of r, ṙ, r̈ over what a continuous r̈ with the
    jerk bound allows: |Δr - h ṙ_mean| / (J h³/12), |Δṙ - h r̈_mean| / (J h²/4),
    |Δr̈| / (J h) (above 1: a jump)."""
    blend_samples: int
    """Samples inside blends (given to check_points)."""


_CHECK_SLACK = 1e-6
"""Relative slack of check_path on the limits, the tolerances and the continuity bounds."""


def check_path(path: PlannedPath, period: float = CHECK_PERIOD_S,
               check_points: PointsCheck | None = None) -> PathCheck:
    """Check a plan sampled every ``period`` s (and at its end); raise PathError on a fault.

    At every sample: each axis within the velocity, acceleration and jerk limits in force
    (the segment's; in a blend the larger of its two segments'); outside the blends the
    position on its straight segment (STRAIGHTNESS_TOL_M); inside a blend either on one of
    its two segments or within the blend radius of the waypoint; between samples r, ṙ, r̈
    continuous (the residuals of PathCheck.continuity_ratio at most 1); at rest at the
    start and the end. ``check_points`` gets the blends' samples in one call (the straight
    segments are checked as segments by plan_path's ``check_segment``). The PathError
    names the segment and the time.
    """
    if not (math.isfinite(period) and period > 0.0):
        raise PathError(f'check period must be finite and > 0, got {period!r}')
    end = path.duration
    n = int(math.floor(end / period))
    t = np.arange(n + 1) * period
    if t[-1] < end:
        t = np.append(t, end)
    r, rd, rdd, rddd, idx = path._sample_arrays(t)
    segs = path.segments
    lims = np.array([[lim for lim in seg.limits.per_axis()] for seg in segs])   # (n, 3, 3)
    in_force = lims[idx]
    starts = np.array([seg.start_s for seg in segs])
    motion_ends = np.array([seg.motion_end_s for seg in segs])
    moving = t < motion_ends[idx]
    prev = np.maximum(idx - 1, 0)
    blending = moving & (idx > 0) & (t < motion_ends[prev]) & (t >= starts[idx])
    in_force[blending] = np.maximum(lims[prev[blending]], lims[idx[blending]])
    ratios = []
    for k, values in enumerate((rd, rdd, rddd)):
        ratios.append(float(np.max(np.abs(values) / in_force[:, k, :])))

    def fail(what: str, where: np.ndarray) -> PathError:
        k = int(np.flatnonzero(where)[0])
        i = int(idx[k])
        return PathError(f'planned path fails its check at t = {t[k]:.4f} s (segment to '
                         f'{_waypoint_label(i, segs[i].end_position)}): {what}', i,
                         segs[i].end_position)

    for k, (name, values) in enumerate((('velocity', rd), ('acceleration', rdd),
                                        ('jerk', rddd))):
        if ratios[k] > 1.0 + _CHECK_SLACK:
            over = np.any(np.abs(values) > in_force[:, k, :] * (1.0 + _CHECK_SLACK), axis=1)
            raise fail(f'{name} {np.abs(values[np.flatnonzero(over)[0]]).tolist()} over its '
                       f'limits {in_force[np.flatnonzero(over)[0], k, :].tolist()}', over)

    first = np.array([seg.start_position for seg in segs])
    last = np.array([seg.end_position for seg in segs])
    scale = np.maximum(1.0, np.max(np.abs(r), axis=1))
    off_own = _distances_from_rows(r, first[idx], last[idx])
    off_prev = _distances_from_rows(r, first[prev], last[prev])
    straight = off_own <= STRAIGHTNESS_TOL_M * scale
    line_dev = float(np.max(np.where(blending, 0.0, off_own)))
    if np.any(~blending & ~straight):
        raise fail(f'{line_dev:.3g} m off its straight segment outside any blend',
                   ~blending & ~straight)
    off_lines = blending & ~straight & (off_prev > STRAIGHTNESS_TOL_M * scale)
    blend_ratio = 0.0
    if np.any(off_lines):
        radius = np.array([seg.blend_radius for seg in segs])[prev]
        dist = np.linalg.norm(r - last[prev], axis=1)
        ratio = np.where(off_lines, dist / np.where(radius > 0.0, radius, np.nan), 0.0)
        bad = off_lines & ~(ratio <= 1.0 + _CHECK_SLACK)
        blend_ratio = float(np.nanmax(np.where(off_lines, ratio, 0.0)))
        if np.any(bad):
            raise fail(f'the blend leaves its tolerance ({blend_ratio:.4g} of the radius)',
                       bad)
    if check_points is not None and np.any(blending):
        try:
            check_points(r[blending].copy())
        except CHECK_ERRORS as exc:
            raise fail(f'a blend leaves the workspace: {type(exc).__name__}: {exc}',
                       blending) from exc

    j_bound = np.max(in_force[:, 2, :], axis=1)
    h = np.diff(t)[:, None]
    j_step = np.maximum(j_bound[:-1], j_bound[1:])[:, None]
    residuals = (np.abs(np.diff(r, axis=0) - h * 0.5 * (rd[:-1] + rd[1:]))
                 / (j_step * h ** 3 / 12.0 + 1e-15 * scale[:-1, None]),
                 np.abs(np.diff(rd, axis=0) - h * 0.5 * (rdd[:-1] + rdd[1:]))
                 / (j_step * h ** 2 / 4.0 + 1e-12),
                 np.abs(np.diff(rdd, axis=0)) / (j_step * h + 1e-9))
    cont = [float(np.max(x)) if x.size else 0.0 for x in residuals]
    continuity = (cont[0], cont[1], cont[2])
    for name, res in zip(('position', 'velocity', 'acceleration'), residuals):
        if res.size and float(np.max(res)) > 1.0 + _CHECK_SLACK:
            bad = np.append(np.any(res > 1.0 + _CHECK_SLACK, axis=1), False)
            raise fail(f'the {name} jumps between samples', bad)
    for k, what in ((0, 'start'), (-1, 'end')):
        if np.any(rd[k] != 0.0) or np.any(rdd[k] != 0.0):
            raise fail(f'not at rest at the {what}', np.arange(t.size) == (k % t.size))
    return PathCheck(int(t.size), (ratios[0], ratios[1], ratios[2]), line_dev, blend_ratio,
                     continuity, int(np.count_nonzero(blending)))


def _distances_from_rows(points: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """Return the distance of each row of ``points`` from the segment of the same row."""
    d = p1 - p0
    rel = points - p0
    length2 = np.einsum('ij,ij->i', d, d)
    with np.errstate(divide='ignore', invalid='ignore'):
        s = np.where(length2 > 0.0, np.einsum('ij,ij->i', rel, d) / length2, 0.0)
    s = np.clip(s, 0.0, 1.0)
    return np.linalg.norm(rel - s[:, None] * d, axis=1)


STOP_COLLINEAR_TOL = 1e-9
"""Largest ṙ-perpendicular part of r̈ (m/s²) for which a stop is planned on ṙ's line."""


def stop_trajectory(r: npt.ArrayLike, rd: npt.ArrayLike, rdd: npt.ArrayLike,
                    limits: SegmentLimits) -> PlannedPath:
    """Plan a jerk-limited, time-optimal stop from the state (r, ṙ, r̈) to rest, for a cancel.

    Ruckig's velocity interface (target ṙ = 0, r̈ = 0, the position free). When r̈ is
    parallel to ṙ (its perpendicular part below STOP_COLLINEAR_TOL), as anywhere on a
    planned straight segment, the stop is solved in 1-DoF along that line with the
    per-axis limits projected onto it, so it stays exactly on the line; ruckig's own
    Phase check compares with an absolute 2.2e-16 and rejects such states after mere
    rounding. Otherwise the three axes are stopped together (Time synchronisation). If
    the state is outside the limits ruckig first brakes into them, so the limits then
    hold only after that brake phase. Returns a one-segment PlannedPath (index 0).
    """
    try:
        r_vec = _vector3(r, 'r')
        rd_vec = _vector3(rd, 'rd')
        rdd_vec = _vector3(rdd, 'rdd')
    except ValueError as exc:
        raise PathError(f'stop state is invalid: {exc}') from exc
    if not isinstance(limits, SegmentLimits):
        raise PathError(f'limits must be SegmentLimits, got {type(limits).__name__}')
    v_max, a_max, j_max = limits.per_axis()
    p0, v0, a0 = np.array(r_vec), np.array(rd_vec), np.array(rdd_vec)
    what = f'stop from {list(r_vec)}'

    direction: np.ndarray | None = None
    speed = float(np.linalg.norm(v0))
    if speed > 0.0:
        u = v0 / speed
        if float(np.linalg.norm(a0 - (a0 @ u) * u)) <= STOP_COLLINEAR_TOL:
            direction = u
    elif float(np.linalg.norm(a0)) > 0.0:
        direction = a0 / float(np.linalg.norm(a0))

    line: tuple[np.ndarray, np.ndarray] | None = None
    if direction is not None:
        # Along r = r0 + s u the per-axis bounds are bounds on ṡ, s̈, s⃛ (see _line_limits).
        moving = np.abs(direction) > 0.0
        inp = ruckig.InputParameter(1)
        inp.current_position = [0.0]
        inp.current_velocity = [float(v0 @ direction)]
        inp.current_acceleration = [float(a0 @ direction)]
        for name, bound in (('max_velocity', v_max), ('max_acceleration', a_max),
                            ('max_jerk', j_max)):
            setattr(inp, name, [float(np.min(bound[moving] / np.abs(direction[moving])))])
        otg = ruckig.Ruckig(1)
        line = (p0, direction)
    else:
        inp = ruckig.InputParameter(3)
        inp.synchronization = ruckig.Synchronization.Time
        inp.current_position = p0.tolist()
        inp.current_velocity = v0.tolist()
        inp.current_acceleration = a0.tolist()
        inp.max_velocity = v_max.tolist()
        inp.max_acceleration = a_max.tolist()
        inp.max_jerk = j_max.tolist()
        otg = ruckig.Ruckig(3)
    inp.control_interface = ruckig.ControlInterface.Velocity
    inp.target_velocity = [0.0] * inp.degrees_of_freedom
    inp.target_acceleration = [0.0] * inp.degrees_of_freedom
    traj = _calculate(otg, inp, what, None, r_vec)
    duration = float(traj.duration)
    final = np.array(traj.at_time(duration)[0])
    end = _vector3(p0 + final[0] * line[1] if line is not None else final, 'stop end')
    segment = SegmentTiming(index=0, start_s=0.0, motion_end_s=duration, end_s=duration,
                            start_position=r_vec, end_position=end, limits=limits,
                            action=_NO_ACTION, gains=None)
    if duration == 0.0:
        return PlannedPath(r_vec, [segment], [None])
    if line is None:
        return PlannedPath(r_vec, [segment], [_FreeMotion(traj)])
    motion = _LineMotion(line[0], line[1], float(final[0]), traj,
                         float(inp.current_velocity[0]), float(inp.current_acceleration[0]))
    return PlannedPath(r_vec, [segment], [motion])


# Demo limits for a small delta robot like the paper's (proximal links l1 = 0.2 m, joint
# speeds "rarely exceed 5 rad/s", direct drive, low-mass arms):
# - travel 1 m/s: about 5 rad/s × 0.2 m at the gripper, the paper's practical joint speed;
# - 10 m/s² (about 1 g): reached in 50 ms, a chess move of 0.2-0.3 m then takes ~0.4 s,
#   and the torque for it stays a fraction of what 2.4 Nm direct-drive servos give a
#   few hundred grams of moving mass;
# - 200 m/s³: the acceleration ramps over 50 ms, so the reference has little content
#   above ~10 Hz and excites no arm vibration (the paper's reason for bounded jerk).
# Near the board the gains are detuned (softer), so approach and lift are slower:
# 0.25 m/s, 4 m/s², 100 m/s³ keep the tracking error small with soft gains and a piece
# set down hits the board at low speed.
TRAVEL_LIMITS = SegmentLimits(v_max=1.0, a_max=10.0, j_max=200.0)
"""Limits for moves above the board (m/s, m/s², m/s³)."""

APPROACH_LIMITS = SegmentLimits(v_max=0.25, a_max=4.0, j_max=100.0)
"""Limits for the vertical approach to and lift from the board (m/s, m/s², m/s³)."""


def pick_and_place_path(pick: npt.ArrayLike, place: npt.ArrayLike, safe_height: float,
                        travel_limits: SegmentLimits = TRAVEL_LIMITS,
                        approach_limits: SegmentLimits = APPROACH_LIMITS,
                        close: GripperAction | None = None,
                        release: GripperAction | None = None,
                        travel_gains: GainProfile | None = None,
                        approach_gains: GainProfile | None = None,
                        blend_radius: float | None = None) -> list[Waypoint]:
    """Return the waypoints of one pick-and-place move, in frame ``delta_base`` (z down).

    ``pick`` and ``place`` are grasp positions of the gripper centre (m); ``safe_height``
    (m, > 0) is the clearance above them for travel (so "above" means z - safe_height).
    Order: above pick, down, close until contact, up, above place, down, open, up. The
    corners above the pick and the place (and the last "up", toward whatever follows) are
    blended with ``blend_radius`` (m; None: a quarter of ``safe_height``, so a blend
    stays at least three quarters of it above the pick and place heights; 0: stop at
    every waypoint); the grasp and the release stop.
    """
    pick_vec = np.array(_vector3(pick, 'pick'))
    place_vec = np.array(_vector3(place, 'place'))
    height = float(safe_height)
    if not (math.isfinite(height) and height > 0.0):
        raise ValueError(f'safe_height must be finite and > 0, got {safe_height!r}')
    radius = 0.25 * height if blend_radius is None else float(blend_radius)
    if not (math.isfinite(radius) and radius >= 0.0):
        raise ValueError(f'blend_radius must be finite and >= 0, got {blend_radius!r}')
    up = np.array([0.0, 0.0, -height])  # z points down: "up" is negative z
    close = GripperAction.close_until_contact() if close is None else close
    release = GripperAction.open() if release is None else release

    def wp(p: np.ndarray, limits: SegmentLimits, gains: GainProfile | None,
           action: GripperAction = _NO_ACTION, blend: float = 0.0) -> Waypoint:
        return Waypoint(tuple(p.tolist()), limits, action, gains, blend)

    return [
        wp(pick_vec + up, travel_limits, travel_gains, blend=radius),
        wp(pick_vec, approach_limits, approach_gains),
        wp(pick_vec, approach_limits, approach_gains, close),
        wp(pick_vec + up, approach_limits, approach_gains, blend=radius),
        wp(place_vec + up, travel_limits, travel_gains, blend=radius),
        wp(place_vec, approach_limits, approach_gains),
        wp(place_vec, approach_limits, approach_gains, release),
        wp(place_vec + up, approach_limits, approach_gains, blend=radius),
    ]
