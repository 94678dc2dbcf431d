"""The compiled loop (delta_control.native_loop) against ImpedanceLoop, its specification.

Each scenario feeds the very same samples to an ImpedanceLoop and to a NativeLoop (each
with its own state) and applies the same commands to both; every output must agree:
discrete fields exactly (state, safe, done, message, iterations), numbers to round-off
(the compiled reference sampling sums in another order than numpy's product). The board
of delta_hw.plant closes the loop on the reference's torques, so the poses, speeds and
contacts are those of a real run.
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
from typing import Any, Callable, Optional

import numpy as np
import pytest

from delta_control import kinematics as kin
from delta_control import trajectory as tr
from delta_control.control import (
    ControllerCore,
    ControlStepResult,
    GainSchedule,
    gravity_compensation,
)
from delta_control.loop import (
    GainError,
    ImpedanceLoop,
    LoopConfig,
    LoopRecord,
    LoopState,
    ReferenceTrack,
)
from delta_control.model import DeltaParams
from delta_runtime import rt

native_loop = pytest.importorskip('delta_control.native_loop')
if not native_loop.AVAILABLE:
    pytest.skip('numba is not importable', allow_module_level=True)

from delta_hw import closed_loop, plant  # noqa: E402

P = DeltaParams()
DT = 1.0 / 1100.0
TORQUE_TOL = 1e-9       # N m
POSE_TOL = 1e-11        # m, rad


def make_loop(**kw: Any) -> ImpedanceLoop:
    core = ControllerCore(P, backend='fast', kp=kw.pop('kp', 2500.0), kv=kw.pop('kv', 100.0),
                          k_star=kw.pop('k_star', 0.0), **kw)
    return ImpedanceLoop(core, LoopConfig())


class Twin:
    """An ImpedanceLoop and a NativeLoop fed the same samples and commands."""

    def __init__(self, **kw: Any) -> None:
        self.ref = make_loop(**kw)
        self.nat = native_loop.NativeLoop(make_loop(**kw))
        self.samples = 0

    def command(self, name: str, *args: Any) -> Any:
        """Apply a command to both: the same result, or the same error."""
        self.assert_same_record(f'before {name}')
        results = []
        for loop in (self.ref, self.nat):
            try:
                results.append(('ok', getattr(loop, name)(*args)))
            except (GainError, ValueError) as exc:
                results.append((type(exc).__name__, str(exc)))
        assert results[0] == results[1], (name, results)
        return results[0]

    def sample(self, seq: int, t: float, y: Any, ydot: Any, f1: float = 0.0, f2: float = 0.0,
               finger: float = 0.04, estop: bool = False) -> Any:
        a = self.ref.on_sample(seq, t, y, ydot, f1, f2, finger, estop)
        b = self.nat.on_sample(seq, t, y, ydot, f1, f2, finger, estop)
        assert_same(a, b, f'sample {self.samples} (seq {seq})')
        if self.samples % 100 == 0:
            self.assert_same_record(f'after sample {self.samples}')
        self.samples += 1
        return a

    def assert_same_record(self, where: str) -> None:
        """Both loops hold the same state between samples: every field of a LoopRecord."""
        a, b = self.ref.record(), self.nat.snapshot().record()
        for f in dataclasses.fields(LoopRecord):
            va, vb = getattr(a, f.name), getattr(b, f.name)
            at = f'{where}: LoopRecord.{f.name}'
            assert (va is None) == (vb is None), (at, va, vb)
            if va is None or isinstance(va, (ReferenceTrack, GainSchedule)):
                continue            # objects of their own: compared by what they do
            if isinstance(va, ControlStepResult):
                for name in ('tau', 'q', 'kp', 'kv', 'z', 'v_cmd'):
                    np.testing.assert_allclose(getattr(vb, name), getattr(va, name), rtol=1e-12,
                                               atol=1e-9, err_msg=f'{at}.{name}')
                assert va.iterations == vb.iterations, at
            elif isinstance(va, (np.ndarray, tuple)):
                np.testing.assert_allclose(vb, va, rtol=1e-12, atol=1e-9, err_msg=at)
            else:
                assert va == vb, (at, va, vb)


def assert_same(a: Any, b: Any, where: str) -> None:
    assert (a.seq, a.safe, a.state, a.trajectory_done, a.message) == (
        b.seq, b.safe, b.state, b.trajectory_done, b.message), (where, a, b)
    np.testing.assert_allclose(b.torque, a.torque, rtol=0, atol=TORQUE_TOL, err_msg=where)
    np.testing.assert_allclose(b.r, a.r, rtol=0, atol=POSE_TOL, err_msg=where)
    np.testing.assert_allclose(b.rd, a.rd, rtol=0, atol=1e-9, err_msg=where)
    np.testing.assert_allclose(b.tactile, a.tactile, rtol=0, atol=1e-12, err_msg=where)
    assert b.finger_velocity == a.finger_velocity, where
    assert math.isclose(b.trajectory_time, a.trajectory_time, abs_tol=1e-12), where
    assert (a.result is None) == (b.result is None), where
    if a.result is not None:
        ra, rb = a.result, b.result
        assert ra.iterations == rb.iterations, where
        np.testing.assert_allclose(rb.q, ra.q, rtol=0, atol=POSE_TOL, err_msg=where)
        for name in ('kp', 'kv'):
            np.testing.assert_allclose(getattr(rb, name), getattr(ra, name), rtol=1e-12,
                                       atol=1e-9, err_msg=f'{where}: {name}')
        for name in ('z', 'zdot', 'error', 'u', 'tau_u'):
            np.testing.assert_allclose(getattr(rb, name), getattr(ra, name), rtol=0,
                                       atol=TORQUE_TOL, err_msg=f'{where}: {name}')
        assert np.array_equal(ra.saturated, rb.saturated), where


def y_at(z: Any) -> np.ndarray:
    return kin.inverse_kinematics(np.asarray(z, dtype=float), P)[[0, 3, 6]]


Event = Callable[[Twin], Any]


def closed_run(twin: Twin, board: plant.SimulatedServoBoard, samples: int,
               events: Optional[dict[int, list[Event]]] = None,
               tactile: Optional[Callable[[int], tuple[float, float]]] = None,
               finger: Optional[Callable[[int, float], float]] = None) -> list[Any]:
    """closed_loop.run's order of events, both loops fed, the reference's command applied."""
    outs = []
    sample = board.measure()
    for k in range(samples):
        for event in (events or {}).get(k, []):
            event(twin)
        f1, f2 = tactile(k) if tactile else (float(sample.tactile_force[0]),
                                             float(sample.tactile_force[1]))
        fp = finger(k, sample.finger_position) if finger else sample.finger_position
        out = twin.sample(sample.seq, sample.t, sample.y, sample.y_dot, f1, f2, fp)
        outs.append(out)
        nxt = board.step()
        board.submit(closed_loop.to_command(out))
        sample = nxt
    return outs


def armed(z0: Any = (0.0, 0.0, 0.45), **kw: Any) -> tuple[Twin, plant.SimulatedServoBoard]:
    board = plant.SimulatedServoBoard(P, plant.SimConfig(start_position=z0), backend='fast')
    twin = Twin(**kw)
    board.arm()
    s = board.measure()
    twin.sample(s.seq, s.t, s.y, s.y_dot)
    assert twin.command('arm')[1][0]
    board.submit(plant.Command(-1, tuple(gravity_compensation(board.q, P))))
    return twin, board


def planned_track(start: Any, points: list[Any], profile: bool, track_id: str) -> ReferenceTrack:
    planned = tr.plan_path(np.asarray(start), [tr.Waypoint(p) for p in points],
                           tr.TRAVEL_LIMITS, lambda p: kin.check_reachable(p, P))
    track = ReferenceTrack.from_planned(planned, 0.01, track_id=track_id)
    if not profile:
        return track
    n = track.t.shape[0]
    ramp = np.linspace(0.0, 1.0, n)[:, None]
    kp = 2500.0 - 1500.0 * ramp * np.ones((1, 3))
    kv = 100.0 - 40.0 * ramp * np.ones((1, 3))
    ks = 0.01 * np.linspace(0.0, 1.0, n)
    return ReferenceTrack(track.t, track.r, track.rd, track.rdd, kp, kv, ks, track_id)


def test_a_pick_and_place_with_profiles_ramps_schedule_tactile_and_gripper_agrees() -> None:
    twin, board = armed()
    start = board.gripper_position()
    points = [(0.08, 0.05, 0.45), (0.08, 0.05, 0.52), (-0.09, -0.06, 0.45), (0.0, 0.0, 0.45)]
    first = planned_track(start, points[:2], profile=True, track_id='with profile')
    second = planned_track(points[1], points[2:], profile=False, track_id='plain')

    def both_tracks(track: ReferenceTrack) -> Event:
        # Each loop gets its own copy: a track's start is set by the loop following it.
        return lambda t: [loop.set_trajectory(ReferenceTrack(
            track.t, track.r, track.rd, track.rdd, track.kp, track.kv, track.k_star,
            track.track_id, track.start)) for loop in (t.ref, t.nat)]

    n1 = int(first.duration / DT) + 200
    events: dict[int, list[Event]] = {
        0: [both_tracks(first), lambda t: t.command('set_gripper', 1, 0.06, 0.02)],
        300: [lambda t: t.command('set_gripper', 2, 0.0, 0.01)],
        n1: [both_tracks(second),
             lambda t: t.command('set_gains', [900.0, 1000.0, 1100.0], [60.0, 62.0, 64.0],
                                 0.02, 0.3)],
        n1 + 150: [lambda t: t.command('set_gains', [-1.0, 1.0, 1.0], [1.0] * 3, 0.0, 0.0),
                   lambda t: t.command('set_gains', [1e9, 1.0, 1.0], [1.0] * 3, 0.0, 0.0)],
        n1 + 400: [lambda t: t.command('set_schedule', [0.0, 0.05, 0.1],
                                       [[300.0] * 3, [800.0] * 3, [2000.0] * 3],
                                       [[30.0] * 3, [50.0] * 3, [90.0] * 3], 0.55, 0.2)],
        n1 + 900: [lambda t: t.command('set_schedule', [0.1, 0.05], [[1.0] * 3] * 2,
                                       [[1.0] * 3] * 2, 0.55)],
        n1 + 1200: [lambda t: t.command('set_schedule', [], [], [], 0.55)],
        n1 + 1300: [lambda t: t.command('set_gripper', 1, 0.09, 0.05),
                    lambda t: t.command('set_gripper', 7, 0.0, 0.01)],
    }
    total = n1 + int(second.duration / DT) + 300
    outs = closed_run(twin, board, total, events,
                      tactile=lambda k: (2.0 + math.sin(0.01 * k), 1.5 * abs(math.cos(0.02 * k))),
                      finger=lambda k, fp: 0.03 + 2e-5 * (k % 3000))
    states = {o.state for o in outs}
    assert states == {LoopState.ARMED}, states
    # The scenario did what it says: profile gains, ramps and schedule all in play.
    kps = np.array([o.result.kp for o in outs])
    assert kps.min() < 1100.0 and kps.max() > 2000.0
    assert any(o.finger_velocity > 0 for o in outs) and any(o.finger_velocity < 0 for o in outs)
    assert max(abs(o.tactile[0] - o.tactile[1]) for o in outs) > 0.5
    assert outs[-1].trajectory_done and twin.samples == total + 1


def test_an_open_to_a_narrower_width_closes_to_it_in_both_loops() -> None:
    twin, board = armed()
    # The fingers read 50 mm, closing 20 um a sample: an OPEN to 30 mm closes to it, stops.
    events: dict[int, list[Event]] = {10: [lambda t: t.command('set_gripper', 1, 0.03, 0.02)]}
    outs = closed_run(twin, board, 1200, events, finger=lambda k, fp: 0.05 - 2e-5 * max(k - 10, 0))
    vel = [o.finger_velocity for o in outs]
    closing = [k for k, v in enumerate(vel) if v != 0.0]
    # Closing from the command until 50 - 0.02 * 1000 = 30 mm (one sample more when the
    # rounding of the ramp leaves it a hair above), then stopped for good.
    assert closing == list(range(10, 10 + len(closing))) and len(closing) in (1000, 1001)
    assert set(vel[closing[0]:closing[-1] + 1]) == {-0.02}


def test_faults_latch_the_same_errors_with_the_same_messages() -> None:
    twin = Twin()
    home = y_at((0.0, 0.0, 0.45))
    zero = np.zeros(3)
    assert twin.command('arm')[1] == (False, 'refused: no hardware sample received yet')
    seq = 0

    def run(n: int, **kw: Any) -> Any:
        nonlocal seq
        out = None
        for _ in range(n):
            seq += 1
            out = twin.sample(seq, seq * DT, kw.get('y', home), kw.get('ydot', zero),
                              estop=kw.get('estop', False))
        return out

    run(5)
    twin.command('arm')
    track = ReferenceTrack(np.array([0.0]), np.array([[0.01, 0.0, 0.46]]), np.zeros((1, 3)),
                           np.zeros((1, 3)), track_id='one point')
    for loop in (twin.ref, twin.nat):
        loop.set_trajectory(ReferenceTrack(track.t, track.r, track.rd, track.rdd,
                                           track_id=track.track_id))
    assert run(50).trajectory_done
    seq += 30                                     # 30 lost > max_gap_samples (10)
    out = run(1)
    assert out.state == LoopState.ERROR and '30 samples lost before' in out.message
    assert twin.command('arm')[1][0] is False
    twin.command('reset')
    twin.command('arm')
    out = run(3, y=np.array([home[0], math.nan, home[2]]))
    assert out.state == LoopState.ERROR and 'non-finite hardware sample' in out.message
    twin.command('reset')
    twin.command('arm')
    run(3)
    out = run(2, y=np.array([2.9, -1.2, 2.9]))    # no assembly: forward kinematics fails
    assert out.state == LoopState.ERROR and 'forward kinematics failed' in out.message, out
    twin.command('reset')
    run(20)
    twin.command('arm')
    out = run(3, estop=True)
    assert out.state == LoopState.ESTOP and out.message == 'e-stop reported by the hardware'
    twin.command('reset')
    twin.command('arm')
    run(10)
    twin.command('estop')
    out = run(3)
    assert out.safe and out.state == LoopState.ESTOP and out.message == 'e-stop'
    twin.command('reset')
    twin.command('disarm')
    out = run(5)
    assert out.safe and out.state == LoopState.DISARMED


def test_a_restarted_or_replayed_hardware_and_a_stamp_jump_latch_in_both_loops() -> None:
    """No unexpected start: seq back or a stamp jump latch an error, armed or not.

    And a trajectory whose start lies ahead holds the pose (no first point, no
    feed-forward, trajectory_time negative) until its start.
    """
    twin = Twin()
    home = y_at((0.0, 0.0, 0.45))
    zero = np.zeros(3)
    seq = 100

    def run(n: int, step: int = 1, t_extra: float = 0.0) -> Any:
        nonlocal seq
        out = None
        for _ in range(n):
            seq += step
            out = twin.sample(seq, seq * DT + t_extra, home, zero)
        return out

    run(5)
    twin.command('arm')
    t_now = seq * DT
    track = ReferenceTrack(np.array([0.0, 0.05]), np.array([[0.0, 0.0, 0.45], [0.0, 0.0, 0.46]]),
                           np.array([[0.0, 0.0, 0.2], [0.0, 0.0, 0.2]]), np.zeros((2, 3)),
                           track_id='later', start=t_now + 0.02)
    for loop in (twin.ref, twin.nat):
        loop.set_trajectory(ReferenceTrack(track.t, track.r, track.rd, track.rdd,
                                           track_id=track.track_id, start=track.start))
    before = [run(1) for _ in range(15)]          # 13.6 ms of the 20 ms before the start
    assert all(o.trajectory_time < 0.0 and not o.trajectory_done for o in before)
    assert all(np.array_equal(o.rd, zero) for o in before)          # no feed-forward
    assert all(np.allclose(o.r, [0.0, 0.0, 0.45], atol=1e-9) for o in before)
    after = [run(1) for _ in range(30)]
    assert any(o.rd[2] > 0.1 for o in after)      # it started on time
    # The hardware restarted (its counter back at 0): latched, the command is safe.
    back = seq
    seq = -1
    out = run(1)
    assert out.state == LoopState.ERROR and out.safe
    assert out.message == (f'hardware sequence went back from {back} to 0 (restarted, or '
                           'samples replayed)')
    assert twin.command('arm')[1][0] is False
    twin.command('reset')
    run(3)
    seq -= 2                                      # one sample back, while disarmed
    out = run(1)
    assert out.state == LoopState.ERROR and 'went back from' in out.message
    twin.command('reset')
    run(1, step=0)                                # the same sample offered again: no latch
    assert twin.ref.state == LoopState.DISARMED
    twin.command('reset')
    run(3)
    twin.command('arm')
    out = run(1, t_extra=0.5)                     # 500 ms later than one sample's worth
    assert out.state == LoopState.ERROR and out.safe
    assert out.message.startswith(f'hardware stamp jumped by {(DT + 0.5) * 1e3:.3f} ms over 1 '
                                  f'samples at seq {seq}')
    twin.command('reset')
    run(20, t_extra=0.5)                          # steady again (the offset stays)
    assert twin.command('arm')[1][0]
    out = run(5, step=3, t_extra=0.5)             # small gaps with consistent stamps: fine
    assert out.state == LoopState.ARMED and not out.safe


@pytest.mark.parametrize('mode', [dict(), dict(inertia_mode='paper'), dict(law='exact')],
                         ids=['projected', 'paper', 'exact'])
def test_the_c_entry_answers_cdr_as_the_loop_does_and_refuses_a_wrong_size(mode) -> None:
    """The cfunc the C listener calls: the command's bytes, the records' flags."""
    ref = make_loop(**mode)
    nat = native_loop.NativeLoop(make_loop(**mode), state_decimation=4, joint_period=0.005)
    step = ctypes.CFUNCTYPE(ctypes.c_int64, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t,
                            ctypes.c_void_p)(nat.step_address())
    buf = np.zeros(rt.STATE_DTYPE.itemsize, dtype=np.uint8)
    out = np.zeros(rt.COMMAND_DTYPE.itemsize, dtype=np.uint8)
    flags = []
    for k in range(200):
        seq = 1000 + k
        sec, nanosec = divmod(seq * 909091, 10**9)
        t = sec + 1e-9 * nanosec
        z = (0.02 * math.sin(0.05 * k), 0.0, 0.46)
        y, yd = y_at(z), np.array([0.1, -0.2, 0.05])
        f = (0.5 + 0.001 * k, 0.2)
        estop = k == 150
        rt.STATE_STRUCT.pack_into(buf, 0, rt.CDR_LE, seq, sec, nanosec, *y, *yd, 0.0, 0.0, 0.0,
                                  0.035, 0.0, *f, 2 if estop else 0, 0)
        if k == 10:
            ref.arm()
            nat.arm()
        expected = ref.on_sample(seq, t, y, yd, f[0], f[1], 0.035, estop)
        n = step(nat.table_address(), buf.ctypes.data, buf.size, out.ctypes.data)
        assert n == rt.COMMAND_DTYPE.itemsize
        got = rt.COMMAND_STRUCT.unpack_from(out)
        assert got[:4] == (rt.CDR_LE, seq, sec, nanosec)
        np.testing.assert_allclose(got[4:7], expected.torque, rtol=0, atol=TORQUE_TOL)
        assert got[7] == expected.finger_velocity
        assert got[8] == (1 if expected.safe else 0)
        assert_same(expected, nat.output(nat.record), f'C entry, sample {k}')
        flags.append(int(nat.record[native_loop.R_FLAGS]))
    state = [k for k, f in enumerate(flags) if f & native_loop.FLAG_STATE]
    assert state == list(range(3, 200, 4))        # every 4th sample answered
    joints = [k for k, f in enumerate(flags) if f & native_loop.FLAG_JOINTS]
    assert 30 <= len(joints) <= 40                # 5 ms of 0.909 ms samples
    latched = [k for k, f in enumerate(flags) if f & native_loop.FLAG_LATCHED]
    assert latched == [150] and nat.state == LoopState.ESTOP

    before = nat.s.copy()
    assert step(nat.table_address(), buf.ctypes.data, buf.size - 1, out.ctypes.data) == -1
    assert np.array_equal(before, nat.s), 'a refused message changed the state'
