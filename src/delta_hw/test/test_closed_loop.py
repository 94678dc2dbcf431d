"""Controller loop against the simulated board, in-process lockstep: hold and tracking."""

import numpy as np
import pytest

from delta_control import kinematics as kin
from delta_control import trajectory as tr
from delta_control.control import ControllerCore, gravity_compensation
from delta_control.loop import ImpedanceLoop, LoopConfig, ReferenceTrack
from delta_control.model import DeltaParams
from delta_hw import closed_loop, plant

P = DeltaParams()
DT = 1.0 / 1100.0


def armed_pair(z0=(0.0, 0.0, 0.45), kp=2500.0, kv=100.0, backend='fast'):
    board = plant.SimulatedServoBoard(P, plant.SimConfig(start_position=z0), backend=backend)
    loop = ImpedanceLoop(ControllerCore(P, backend=backend, kp=kp, kv=kv), LoopConfig())
    board.arm()
    sample = board.measure()                 # the loop sees a sample before arming
    loop.on_sample(sample.seq, sample.t, sample.y, sample.y_dot, 0.0, 0.0, 0.04)
    assert loop.arm()[0]
    # The robot was held before t = 0: the interval after sample 0 has a command too.
    board.submit(plant.Command(-1, tuple(gravity_compensation(board.q, P))))
    return board, loop


def test_gravity_compensation_alone_holds_the_pose() -> None:
    """Holding (no trajectory, kp = kv = 0): gravity compensation alone keeps the pose."""
    board, loop = armed_pair(z0=(0.02, -0.03, 0.47), kp=0.0, kv=0.0)
    z0 = board.gripper_position()
    rec = closed_loop.run(board, loop, 1100)
    drift = np.max(np.abs(np.asarray(rec.z) - z0))
    assert drift < 1e-7, f'drifted {drift * 1e3:.4f} mm in 1 s'
    assert board.missed_commands == 0


def test_pick_and_place_at_1_m_s_tracks_within_half_a_millimetre_rms() -> None:
    board, loop = armed_pair()
    start = board.gripper_position()
    waypoints = [tr.Waypoint((0.08, 0.05, 0.45)), tr.Waypoint((0.08, 0.05, 0.52)),
                 tr.Waypoint((0.08, 0.05, 0.45)), tr.Waypoint((-0.09, -0.06, 0.45)),
                 tr.Waypoint((-0.09, -0.06, 0.52)), tr.Waypoint((0.0, 0.0, 0.45))]
    planned = tr.plan_path(start, waypoints, tr.TRAVEL_LIMITS,
                           lambda p: kin.check_reachable(p, P))
    peak = max(np.max(np.linalg.norm(planned.sample_many(np.linspace(
        s.start_s, s.motion_end_s, 50))[1], axis=1)) for s in planned.segments
        if s.motion_end_s > s.start_s)
    assert peak > 0.95, f'the path should reach ~1 m/s, peaked at {peak:.3f} m/s'
    loop.set_trajectory(ReferenceTrack.from_planned(planned, 0.01, track_id='plan'))
    rec = closed_loop.run(board, loop, int((planned.duration + 0.1) / DT))
    err = rec.tracking_error()
    rms = np.sqrt(np.mean(err**2, axis=0))
    worst = np.max(np.abs(err), axis=0)
    assert np.all(rms <= 0.5e-3), f'RMS error {rms * 1e3} mm'
    assert np.all(worst <= 2e-3), f'max error {worst * 1e3} mm'
    assert np.linalg.norm(board.gripper_position() - [0.0, 0.0, 0.45]) < 1e-4
    assert board.missed_commands == 0 and not np.any(np.asarray(rec.status) & plant.STATUS_CLAMPED)


def test_a_lost_command_stream_stops_where_it_is_and_the_brakes_take_over() -> None:
    """Commands stop: a category 1 stop (servo lock), disarmed, then the brakes; no sinking."""
    board = plant.SimulatedServoBoard(P, plant.SimConfig(), backend='fast')
    board.arm()
    for _ in range(300):                        # driving: gravity compensation
        board.submit(plant.Command(board.seq - 1, tuple(gravity_compensation(board.q, P))))
        s = board.step()
    assert not s.status & (plant.STATUS_BRAKED | plant.STATUS_SAFE_STATE)
    z0 = board.gripper_position()
    statuses, z = [], []
    for _ in range(2200):                       # 2 s without a command
        s = board.step()
        statuses.append(s.status)
        z.append(board.gripper_position())
    cfg = board.config
    # Fresh up to the watchdog limit, then stale (the servo lock), the lost_samples-th
    # safe decision disarms, and the brakes engage brake_engage_delay later (at rest).
    stale = next(i for i, st in enumerate(statuses) if st & plant.STATUS_STALE)
    disarmed = next(i for i, st in enumerate(statuses) if not st & plant.STATUS_ARMED)
    braked = next(i for i, st in enumerate(statuses) if st & plant.STATUS_BRAKED)
    assert disarmed == stale + cfg.lost_samples - 1 and board.safety.lost_streams == 1
    delay = round(cfg.brake_engage_delay / cfg.sample_period)
    assert disarmed + delay <= braked <= disarmed + delay + 2, (disarmed, braked)
    assert board.brake_engagements == 1 and board.mode is plant.Mode.DISARMED
    assert s.status & plant.STATUS_SAFE_STATE and s.status & plant.STATUS_BRAKED
    assert np.all(np.isfinite(s.y)) and np.all(np.abs(s.y_dot) < 1e-6)
    moved = float(np.max(np.linalg.norm(np.asarray(z) - z0, axis=1)))
    assert moved < 1e-3, f'the arm moved {moved * 1e3:.3f} mm after the commands stopped'


@pytest.mark.parametrize('torque, flag', [((float('nan'), 0.0, 0.0), plant.STATUS_BAD_COMMAND),
                                          ((20.0, -20.0, 0.0), plant.STATUS_CLAMPED)])
def test_bad_command_gives_safe_state_or_clamp_within_one_sample(torque, flag) -> None:
    board = plant.SimulatedServoBoard(P, plant.SimConfig(), backend='fast')
    board.arm()
    board.submit(plant.Command(board.seq - 1, torque))
    s = board.step()
    assert s.status & flag
    if flag == plant.STATUS_CLAMPED:
        assert np.allclose(s.torque, [7.2, -7.2, 0.0])
    else:
        assert s.status & plant.STATUS_SAFE_STATE and np.all(np.isfinite(s.y))


def test_stale_command_gives_the_safe_state() -> None:
    board = plant.SimulatedServoBoard(P, plant.SimConfig(stale_samples=3), backend='fast')
    board.arm()
    board.submit(plant.Command(0, (-1.1, -1.1, -1.1)))
    flags = [board.step().status & plant.STATUS_STALE for _ in range(6)]
    # Command 0 answers sample 0; over the interval after sample k its age is k samples
    # (1 is the normal one-sample delay): fresh up to age 3, stale from age 4 on.
    assert flags[:4] == [0, 0, 0, 0] and all(flags[4:])


def test_estop_gives_the_safe_state_at_the_next_sample_and_needs_reset() -> None:
    board, loop = armed_pair()
    closed_loop.run(board, loop, 10)
    board.estop()
    s = board.step()
    assert s.status & plant.STATUS_ESTOP and s.status & plant.STATUS_SAFE_STATE
    assert not board.arm()[0]
    assert board.reset()[0] and board.arm()[0]


def test_disarmed_holding_brakes_keep_the_pose_and_driving_releases_them() -> None:
    board = plant.SimulatedServoBoard(P, plant.SimConfig(), backend='fast')
    z0 = board.gripper_position()
    for _ in range(2200):
        s = board.step()
    sag = np.linalg.norm(board.gripper_position() - z0)
    # Sag of the brakes' compliance under gravity: 1.1 N m / 3000 N m/rad ~ 0.37 mrad.
    assert 1e-5 < sag < 2e-4, f'sag {sag * 1e3:.3f} mm'
    assert s.status & plant.STATUS_SAFE_STATE and s.status & plant.STATUS_BRAKED
    assert np.all(np.abs(s.y_dot) < 1e-6)
    board.arm()
    for _ in range(50):                         # armed, no command: the brakes stay on
        s = board.step()
    assert s.status & plant.STATUS_BRAKED and s.status & plant.STATUS_STALE
    assert np.all(np.abs(board.y_dot) < 1e-6)
    q_hold = board.q.copy()
    for _ in range(50):                         # commands drive: the brakes are released
        board.submit(plant.Command(board.seq - 1, tuple(gravity_compensation(board.q, P))))
        s = board.step()
    assert not s.status & (plant.STATUS_BRAKED | plant.STATUS_SAFE_STATE)
    assert np.linalg.norm(board.q - q_hold) < 1e-4


@pytest.mark.parametrize('moving', [False, True], ids=['holding', 'mid-move'])
def test_an_estop_stops_the_arm_and_the_brakes_hold_it_until_reset_and_arm(moving) -> None:
    """A category 1 stop: servo lock to rest, then the brakes; z still after the stop."""
    board, loop = armed_pair()
    if moving:
        planned = tr.plan_path(board.gripper_position(), [tr.Waypoint((0.08, 0.05, 0.45))],
                               tr.TRAVEL_LIMITS, lambda p: kin.check_reachable(p, P))
        loop.set_trajectory(ReferenceTrack.from_planned(planned, 0.01, track_id='move'))
        closed_loop.run(board, loop, int(planned.duration / 2 / DT))   # at full speed
    else:
        closed_loop.run(board, loop, 500)
    speed_before = float(np.max(np.abs(board.y_dot)))
    board.estop()
    cfg = board.config
    record = []
    for _ in range(1100):                       # 1 s after the e-stop, no command applies
        s = board.step()
        record.append((s.status, board.gripper_position().copy(), float(np.max(np.abs(s.y_dot)))))
    braked = next(i for i, (st, _, _) in enumerate(record) if st & plant.STATUS_BRAKED)
    assert all(st & plant.STATUS_ESTOP and st & plant.STATUS_SAFE_STATE for st, _, _ in record)
    # The brakes are commanded once at rest (or after max_stop_time) and hold after the delay.
    delay = round(cfg.brake_engage_delay / cfg.sample_period)
    at_rest = next(i for i, (_, _, v) in enumerate(record) if v < cfg.zero_speed)
    assert at_rest + delay <= braked <= at_rest + delay + 2
    assert braked < round(cfg.max_stop_time / cfg.sample_period) + delay + 2
    z_stop = record[braked][1]
    still = max(float(np.linalg.norm(z - z_stop)) for _, z, _ in record[braked:])
    assert still < 1e-3, f'z moved {still * 1e3:.3f} mm after the brakes engaged'
    if moving:
        assert speed_before > 1.0 and braked > delay + 5   # it was moving: a real stop
    else:
        z_before = record[0][1]
        moved = max(float(np.linalg.norm(z - z_before)) for _, z, _ in record)
        assert moved < 1e-3, f'z moved {moved * 1e3:.3f} mm after the e-stop'
    # Only a reset and a new arm release them: reset alone, or armed without commands, not.
    board.reset()
    for _ in range(20):
        s = board.step()
    assert s.status & plant.STATUS_BRAKED and board.mode is plant.Mode.DISARMED
    board.arm()
    for _ in range(20):
        s = board.step()
    assert s.status & plant.STATUS_BRAKED
    board.submit(plant.Command(board.seq - 1, tuple(gravity_compensation(board.q, P))))
    s = board.step()
    assert not s.status & plant.STATUS_BRAKED and s.status & plant.STATUS_ARMED
