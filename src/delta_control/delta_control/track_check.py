"""ROS-free checks of a raw reference track (the trajectory topic) before the loop takes it.

execute_path goals are validated by the generator (generator_core.validate_goal); a
TaskTrajectory published on the trajectory topic by anyone else reaches the controller
directly. :func:`accept_track` holds it to the same rules, by the same functions, and
hands it to the loop only if it passes (nothing changes otherwise):

* every point inside the workspace margins (generator_core.reach_check, the check of the
  generator's blends) and every straight piece between two points longer than the
  segment check's step inside them too (kinematics.check_segment_reachable);
* each axis's velocity and acceleration, given at the points and implied by consecutive
  points (finite differences), within the limits (the generator's maxima by default);
* a start that continues the reference the loop gives at the track's start time (the
  held pose, or the followed track there): position and velocity within tolerances; or a
  stop where the robot is: a start at rest within `stop_position_tol` of the gripper's
  measured position. The second is how a collision reaction (collision_supervisor's
  retreat) takes over from a moving reference: moving the reference onto the measured
  pose at rest lowers what the controller commands (the error and its rate go to about
  zero), so it cannot make a jump; the rest of the track is held to the same shape rules.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Optional

import numpy as np

from delta_control import kinematics as kin
from delta_control.errors import DeltaControlError, UnreachableError
from delta_control.generator_core import MAX_ACCELERATION, MAX_VELOCITY, reach_check
from delta_control.loop import ImpedanceLoop, LoopState, ReferenceTrack
from delta_control.model import DeltaParams

FloatArray = np.ndarray

LIMIT_SLACK = 0.05
"""Relative slack on the limits for the finite differences of sampled profiles."""


class TrackRejectedError(ValueError):
    """A reference track that breaks a rule; the message names the point and the rule."""


@dataclass(frozen=True)
class TrackLimits:
    """What a raw track may do."""

    max_velocity: float = MAX_VELOCITY
    """Per-axis velocity bound, m/s (the generator's max_velocity)."""
    max_acceleration: float = MAX_ACCELERATION
    """Per-axis acceleration bound, m/s^2 (the generator's max_acceleration)."""
    start_position_tol: float = 1e-3
    """Largest distance of the first point from the loop's reference at the start, m."""
    start_velocity_tol: float = 0.05
    """Largest difference of the first velocity from the reference's, m/s."""
    stop_position_tol: float = 10e-3
    """Largest distance of a start at rest from the measured position, m: the robot moves
    (pushed back by what it hit) between the sample a reaction was computed from and the
    check (7.8 mm measured once); the error the controller then sees is at most this."""

    def __post_init__(self) -> None:
        """Check: every field finite and > 0."""
        for name in ('max_velocity', 'max_acceleration', 'start_position_tol',
                     'start_velocity_tol', 'stop_position_tol'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} must be finite and > 0, got {value!r}')


def _first_over(values: FloatArray, bound: float) -> Optional[int]:
    over = np.flatnonzero(np.any(np.abs(values) > bound, axis=1))
    return int(over[0]) if over.size else None


def spaced_points(r: FloatArray, step: float = kin.SEGMENT_STEP_M) -> FloatArray:
    """Return the rows of r that lie at least `step` apart along the path, both ends kept.

    The workspace check of the points then has the resolution of the segment check
    (samples at most `step` apart) however densely a track is sampled.
    """
    if len(r) <= 2:
        return r
    arc = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(r, axis=0), axis=1))))
    cell = np.floor(arc / step)
    keep = np.flatnonzero(np.diff(cell) > 0) + 1
    return r[np.unique(np.concatenate(([0], keep, [len(r) - 1])))]


def check_track(track: ReferenceTrack, reference: FloatArray, reference_velocity: FloatArray,
                t_rel: float, params: DeltaParams, limits: TrackLimits = TrackLimits(),
                margins: Optional[kin.WorkspaceMargins] = None) -> None:
    """Raise TrackRejectedError unless `track` keeps every rule (module docstring).

    `reference`, `reference_velocity`: the loop's reference at the time the new track
    takes over, `t_rel` s after the track's start (0 when it starts then).
    """
    check_shape(track, params, limits, margins)
    check_start(track, reference, reference_velocity, t_rel, limits)


def check_shape(track: ReferenceTrack, params: DeltaParams,
                limits: TrackLimits = TrackLimits(),
                margins: Optional[kin.WorkspaceMargins] = None) -> None:
    """Check the rules that need no reference: workspace, segments, limits (the costly part).

    About 8 µs per point checked (points at least kinematics.SEGMENT_STEP_M apart).
    """
    margins = kin.WorkspaceMargins() if margins is None else margins
    r, rd, rdd, t = track.r, track.rd, track.rdd, track.t
    try:
        reach_check(params, margins)(spaced_points(r))
    except (UnreachableError, DeltaControlError) as exc:
        raise TrackRejectedError(f'a point is outside the workspace: {exc}') from exc
    steps = np.linalg.norm(np.diff(r, axis=0), axis=1)
    for i in np.flatnonzero(steps > kin.SEGMENT_STEP_M):
        try:
            kin.check_segment_reachable(r[i], r[i + 1], params, margins)
        except UnreachableError as exc:
            raise TrackRejectedError(f'the segment from point {int(i)} to {int(i) + 1} '
                                     f'leaves the workspace: {exc}') from exc
    v_max, a_max = limits.max_velocity, limits.max_acceleration
    for name, values, bound in (('velocity', rd, v_max), ('acceleration', rdd, a_max)):
        k = _first_over(values, bound)
        if k is not None:
            raise TrackRejectedError(f'point {k} {name} {np.round(values[k], 4).tolist()} is '
                                     f'over the per-axis limit {bound:g}')
    if len(t) > 1:
        dt = np.diff(t)[:, None]
        for name, values, bound in (('velocity', np.diff(r, axis=0) / dt, v_max),
                                    ('acceleration', np.diff(rd, axis=0) / dt, a_max)):
            k = _first_over(values, bound * (1.0 + LIMIT_SLACK))
            if k is not None:
                raise TrackRejectedError(
                    f'points {k} to {k + 1} imply a {name} of '
                    f'{np.round(values[k], 4).tolist()}, over the per-axis limit {bound:g}')


def check_start(track: ReferenceTrack, reference: FloatArray, reference_velocity: FloatArray,
                t_rel: float, limits: TrackLimits = TrackLimits()) -> None:
    """Check that `track` at `t_rel` continues the reference (position, velocity)."""
    r0, rd0, _, _, _, _ = track.sample(max(0.0, t_rel))
    jump = float(np.linalg.norm(r0 - reference))
    if jump > limits.start_position_tol:
        raise TrackRejectedError(
            f'it starts at {np.round(r0, 5).tolist()}, {jump * 1e3:.2f} mm from the current '
            f'reference {np.round(reference, 5).tolist()} (at most '
            f'{limits.start_position_tol * 1e3:g} mm)')
    kick = float(np.linalg.norm(rd0 - reference_velocity))
    if kick > limits.start_velocity_tol:
        raise TrackRejectedError(
            f'its start velocity {np.round(rd0, 4).tolist()} differs from the current '
            f"reference's {np.round(reference_velocity, 4).tolist()} by {kick:.3f} m/s (at "
            f'most {limits.start_velocity_tol:g} m/s)')


def reference_at(loop: ImpedanceLoop, t: float) -> tuple[FloatArray, FloatArray]:
    """Return the (r, r_dot) the loop gives at hardware time t (its track, or the hold)."""
    track = loop.track
    if track is None or loop.state != LoopState.ARMED:
        return np.array(loop.hold, dtype=np.float64), np.zeros(3)
    start = track.start if track.start is not None else t
    if t < start:
        return np.array(loop.hold, dtype=np.float64), np.zeros(3)
    r, rd, _, _, _, _ = track.sample(t - start)
    return np.array(r, dtype=np.float64), np.array(rd, dtype=np.float64)


def takeover(loop: ImpedanceLoop, track: ReferenceTrack) -> tuple[float, float]:
    """Return (hardware time the new track takes over, its t_rel then)."""
    now = loop.last_t if loop.last_t is not None else 0.0
    if track.start is None:
        return now, 0.0
    at = max(now, track.start)
    return at, at - track.start


def check_start_against(loop: ImpedanceLoop, track: ReferenceTrack,
                        limits: TrackLimits = TrackLimits()) -> None:
    """check_start against the reference `loop` (an up-to-date one) gives at the takeover."""
    at, t_rel = takeover(loop, track)
    r, rd = reference_at(loop, at)
    try:
        check_start(track, r, rd, t_rel, limits)
    except TrackRejectedError as exc:
        if not starts_at_rest_where_it_is(track, loop.position(), t_rel, limits):
            raise
        del exc  # a stop where the robot is: accepted (module docstring)


def starts_at_rest_where_it_is(track: ReferenceTrack, position: FloatArray, t_rel: float,
                               limits: TrackLimits = TrackLimits()) -> bool:
    """Return True if `track` at `t_rel` is at rest within stop_position_tol of `position`."""
    r0, rd0, _, _, _, _ = track.sample(max(0.0, t_rel))
    return (float(np.linalg.norm(r0 - position)) <= limits.stop_position_tol
            and float(np.linalg.norm(rd0)) <= limits.start_velocity_tol)


def check_against(loop: ImpedanceLoop, track: ReferenceTrack, params: DeltaParams,
                  limits: TrackLimits = TrackLimits()) -> None:
    """Check every rule, the start against the reference `loop` gives at the takeover."""
    check_shape(track, params, limits)
    check_start_against(loop, track, limits)
