"""The raw trajectory topic's tracks are held to the goals' rules (delta_control.track_check).

Against the simulated board in lockstep: a refused track changes nothing (the arm keeps
holding its pose, the loop keeps its reference); a generator-like track passes and moves.
"""

import numpy as np
import pytest

from delta_control import kinematics as kin
from delta_control import trajectory as tr
from delta_control.control import ControllerCore, gravity_compensation
from delta_control.errors import UnreachableError
from delta_control.loop import ImpedanceLoop, LoopConfig, ReferenceTrack
from delta_control.model import DeltaParams
from delta_control.track_check import (
    check_against,
    spaced_points,
    TrackLimits,
    TrackRejectedError,
)
from delta_hw import closed_loop, plant

P = DeltaParams()
A = (0.092, -0.11, 0.4)
B = (0.135, 0.08, 0.326)
"""Both reachable; the straight segment between them is not (checked below)."""


def armed_pair(z0=(0.0, 0.0, 0.45)):
    board = plant.SimulatedServoBoard(P, plant.SimConfig(start_position=z0), backend='fast')
    loop = ImpedanceLoop(ControllerCore(P, backend='fast', kp=2500.0, kv=100.0), LoopConfig())
    board.arm()
    sample = board.measure()
    loop.on_sample(sample.seq, sample.t, sample.y, sample.y_dot, 0.0, 0.0, 0.04)
    assert loop.arm()[0]
    board.submit(plant.Command(-1, tuple(gravity_compensation(board.q, P))))
    closed_loop.run(board, loop, 200)
    return board, loop


def track(points, times, velocities=None) -> ReferenceTrack:
    r = np.array(points, dtype=float)
    rd = np.zeros_like(r) if velocities is None else np.array(velocities, dtype=float)
    return ReferenceTrack(np.array(times, dtype=float), r, rd, np.zeros_like(r))


def offer(board, loop, new: ReferenceTrack, reason: str) -> None:
    """Offer a track that must be refused naming `reason`; check the arm holds its pose."""
    before = loop.track
    z0 = board.gripper_position()
    with pytest.raises(TrackRejectedError, match=reason):
        check_against(loop, new, P)
    assert loop.track is before
    closed_loop.run(board, loop, 600)
    moved = float(np.linalg.norm(board.gripper_position() - z0))
    assert moved < 1e-4, f'the arm moved {moved * 1e3:.3f} mm after a refused track'


def test_a_planned_track_from_the_reference_passes_and_drives() -> None:
    board, loop = armed_pair()
    hold = np.array(loop.hold)
    planned = tr.plan_path(hold, [tr.Waypoint((0.05, 0.02, 0.47))], tr.TRAVEL_LIMITS,
                           lambda p: kin.check_reachable(p, P))
    new = ReferenceTrack.from_planned(planned, 1.0 / 1100.0)
    check_against(loop, new, P)
    loop.set_trajectory(new)
    closed_loop.run(board, loop, int(planned.duration * 1100) + 300)
    assert np.linalg.norm(board.gripper_position() - (0.05, 0.02, 0.47)) < 5e-4


def test_a_point_outside_the_workspace_is_refused() -> None:
    board, loop = armed_pair()
    h = np.array(loop.hold)
    offer(board, loop, track([h, (0.0, 0.0, 0.46), (0.0, 0.0, 0.9)], [0.0, 1.0, 10.0]),
          'point is outside the workspace')


def test_a_segment_leaving_the_workspace_is_refused() -> None:
    with pytest.raises(UnreachableError):
        kin.check_segment_reachable(A, B, P)
    kin.check_reachable(A, P)
    kin.check_reachable(B, P)
    board, loop = armed_pair(z0=A)
    offer(board, loop, track([loop.hold, B], [0.0, 2.0]),
          'segment from point 0 to 1 leaves the workspace')


@pytest.mark.parametrize('velocity, reason', [((0.0, 3.0, 0.0), 'point 1 velocity'),
                                              ((0.0, 0.0, 0.0), 'imply a velocity')])
def test_velocities_over_the_limit_are_refused(velocity, reason) -> None:
    board, loop = armed_pair()
    h = np.array(loop.hold)
    # 'imply': 3 cm in 5 ms is 6 m/s, whatever the points' own velocities say.
    offer(board, loop, track([h, h + (0.0, 0.03, 0.0), h + (0.0, 0.03, 0.0)],
                             [0.0, 0.005, 1.0], [(0, 0, 0), velocity, (0, 0, 0)]), reason)


def test_an_acceleration_over_the_limit_is_refused() -> None:
    board, loop = armed_pair()
    h = np.array(loop.hold)
    new = track([h, h, h], [0.0, 0.5, 1.0])
    new.rdd[1] = (0.0, 0.0, 25.0)
    offer(board, loop, new, 'point 1 acceleration')


def test_a_start_away_from_the_current_reference_is_refused() -> None:
    board, loop = armed_pair()
    h = np.array(loop.hold)
    offer(board, loop, track([h + (0.015, 0.0, 0.0), h + (0.015, 0.0, 0.0)], [0.0, 1.0]),
          r'15\.00 mm from the current reference')
    offer(board, loop, track([h, h + (0.05, 0.0, 0.0)], [0.0, 1.0],
                             [(0.1, 0.0, 0.0), (0.0, 0.0, 0.0)]),
          'start velocity')


def half_way():
    """Return (board, loop, hold) half way through a 60 mm move from the held pose."""
    board, loop = armed_pair()
    hold = np.array(loop.hold)
    planned = tr.plan_path(hold, [tr.Waypoint((0.06, 0.0, 0.45))], tr.TRAVEL_LIMITS,
                           lambda p: kin.check_reachable(p, P))
    loop.set_trajectory(ReferenceTrack.from_planned(planned, 1.0 / 1100.0))
    closed_loop.run(board, loop, int(planned.duration * 1100 / 2))
    return board, loop, hold


def test_a_track_replacing_a_moving_one_must_continue_it() -> None:
    """Mid-move, the reference is the followed track's: a track from the hold is refused."""
    board, loop, hold = half_way()
    followed = loop.track
    with pytest.raises(TrackRejectedError, match='from the current reference'):
        check_against(loop, track([hold, hold], [0.0, 1.0]), P)
    assert loop.track is followed
    # The same track continuing the followed one (its reference now, same velocity) passes.
    t_rel = loop.last_t - followed.start
    r, rd, _, _, _, _ = followed.sample(t_rel)
    check_against(loop, track([r, r + 0.02 * rd], [0.0, 0.02], [rd, rd]), P)


def test_a_stop_where_the_robot_is_takes_over_from_a_moving_reference() -> None:
    """A track at rest at the measured pose (a collision's retreat) replaces a moving one."""
    board, loop, hold = half_way()
    followed = loop.track
    r, rd, _, _, _, _ = followed.sample(loop.last_t - followed.start)
    assert float(np.linalg.norm(rd)) > 0.1          # mid-move: the reference is moving
    z = loop.position()
    assert float(np.linalg.norm(z - board.gripper_position())) < 1e-3  # a sample behind
    # At rest 15 mm from where the robot is: neither a continuation nor a stop, refused.
    with pytest.raises(TrackRejectedError, match='from the current reference'):
        check_against(loop, track([z + (0.0, 0.015, 0.0)] * 2, [0.0, 0.5]), P)
    assert loop.track is followed
    # At rest where the robot is: accepted, and the arm stops there.
    stop = track([z, z], [0.0, 0.5])
    check_against(loop, stop, P)
    loop.set_trajectory(stop)
    closed_loop.run(board, loop, 1100)
    assert float(np.linalg.norm(board.gripper_position() - z)) < 0.01
    before = board.gripper_position()
    closed_loop.run(board, loop, 550)
    assert float(np.linalg.norm(board.gripper_position() - before)) < 2e-4


def test_track_limits_refuse_bad_values() -> None:
    with pytest.raises(ValueError, match='max_velocity'):
        TrackLimits(max_velocity=0.0)


def test_dense_points_are_checked_at_the_segment_step() -> None:
    r = np.linspace((0.0, 0.0, 0.40), (0.0, 0.1, 0.40), 10001)       # 10 µm apart
    kept = spaced_points(r)
    gaps = np.linalg.norm(np.diff(kept, axis=0), axis=1)
    assert np.array_equal(kept[0], r[0]) and np.array_equal(kept[-1], r[-1])
    assert len(kept) == 51 and float(gaps.max()) <= kin.SEGMENT_STEP_M + 1e-5
