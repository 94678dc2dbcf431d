"""Replay regression: recorded samples through the controller loop give the recorded torques.

The committed bag (bags/hold_and_gain_step.mcap) holds every hardware/state sample, every
hardware/command answer and every controller/state of a lockstep run. The controller's
asynchronous inputs are put back where the recording shows the node took them: the arm
state and hold point from the first controller/state, the gain step just after the sample
before the first one whose gains moved (the ramp starts at that sample's stamp), the
trajectory just before the first sample that names it. Then every sample goes through
delta_control.loop.ImpedanceLoop (the specification) and through its compiled twin
delta_control.native_loop.NativeLoop (what the node runs by default), and each torque must
equal the recorded command to 1e-9 N m. A change of the control law fails here with the first
differing sample; re-record on purpose as bags/README.md says.
"""

from pathlib import Path

import numpy as np
import pytest

from delta_control.control import ControllerCore
from delta_control.loop import ImpedanceLoop, LoopConfig, LoopState, ReferenceTrack
from delta_control.model import DeltaParams

BAG = Path(__file__).resolve().parents[3] / 'bags' / 'hold_and_gain_step.mcap'
TOL_NM = 1e-9


def read_bag(path: Path) -> dict[str, list]:
    """Decode the bag's messages by topic with its own schemas (no delta_msgs needed)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict[str, list] = {}
    with open(path, 'rb') as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages():
            out.setdefault(channel.topic, []).append(msg)
    return out


def stamp_s(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


def track_from(msg) -> ReferenceTrack:
    n = len(msg.points)
    t = np.array([stamp_s(p.time_from_start) for p in msg.points])

    def vec(field: str) -> np.ndarray:
        return np.array([[getattr(p, field).x, getattr(p, field).y, getattr(p, field).z]
                         for p in msg.points]).reshape(n, 3)

    start = stamp_s(msg.start) or None
    return ReferenceTrack(t, vec('position'), vec('velocity'), vec('acceleration'),
                          track_id=msg.id, start=start)


@pytest.fixture(scope='module')
def bag() -> dict[str, list]:
    if not BAG.exists():
        pytest.fail(f'{BAG} is missing (see bags/README.md)')
    return read_bag(BAG)


@pytest.mark.parametrize('kind', ['python', 'native'])
def test_recorded_commands_are_reproduced_by_the_controller_loop(bag, kind: str) -> None:
    states = {m.seq: m for m in bag['/delta/hardware/state']}
    commands = {m.seq: m for m in bag['/delta/hardware/command']}
    ctl = {m.seq: m for m in bag['/delta/controller/state']}
    seqs = sorted(s for s in states if s in commands and s in ctl)
    assert len(seqs) > 2000, 'the bag should hold a few thousand answered samples'
    assert seqs == list(range(seqs[0], seqs[-1] + 1)), 'sequence gap in the bag'
    first = ctl[seqs[0]]
    assert first.state == LoopState.ARMED and first.mode == 0   # projected

    gains0 = first.gains
    loop = ImpedanceLoop(ControllerCore(DeltaParams(), backend='fast',
                                        kp=list(gains0.kp), kv=list(gains0.kv),
                                        k_star=gains0.k_star), LoopConfig())
    if kind == 'native':
        native_loop = pytest.importorskip('delta_control.native_loop')
        if not native_loop.AVAILABLE:
            pytest.skip('numba is not importable')
        loop = native_loop.NativeLoop(loop)
    s0 = states[seqs[0]]
    # The sample before the bag's first: the loop learns the pose, is armed, holds r.
    loop.on_sample(s0.seq - 1, stamp_s(s0.stamp) - 1.0 / 1100.0, s0.servo_angle,
                   s0.servo_velocity, 0.0, 0.0, s0.finger_position)
    assert loop.arm()[0]
    if kind == 'native':
        with loop.editing() as spec:
            spec.hold = np.array(first.r)
    else:
        loop.hold = np.array(first.r)

    gain_msgs = bag.get('/delta/gains', [])
    trajectories = {m.id: m for m in bag.get('/delta/trajectory', [])}
    gain_step_at = next(k for k in seqs if not np.allclose(ctl[k].gains.kp, gains0.kp))
    traj_at = {next(k for k in seqs if ctl[k].trajectory_id == tid): tid
               for tid in trajectories}
    assert len(gain_msgs) == 1 and traj_at, 'the bag should hold one gain step and a move'

    worst = 0.0
    for k in seqs:
        if k == gain_step_at:
            g = gain_msgs[0]
            loop.set_gains(list(g.kp), list(g.kv), g.k_star, g.ramp_time)
        if k in traj_at:
            loop.set_trajectory(track_from(trajectories[traj_at[k]]))
        s = states[k]
        out = loop.on_sample(k, stamp_s(s.stamp), s.servo_angle, s.servo_velocity,
                             float(s.tactile_force[0]), float(s.tactile_force[1]),
                             s.finger_position)
        recorded = np.asarray(commands[k].servo_torque)
        diff = float(np.max(np.abs(out.torque - recorded)))
        assert diff <= TOL_NM, (
            f'sample {k} (t = {stamp_s(s.stamp):.6f} s): replayed torque '
            f'{out.torque.tolist()} differs from the recorded {recorded.tolist()} by '
            f'{diff:.3e} N m (> {TOL_NM}); if the control law changed on purpose, re-record '
            'the bag (bags/README.md)')
        worst = max(worst, diff)
    assert loop.state == LoopState.ARMED
    # The replay really exercised the law: torques moved with the gain step and the move.
    torques = np.array([commands[k].servo_torque for k in seqs])
    assert np.ptp(torques, axis=0).max() > 0.01
