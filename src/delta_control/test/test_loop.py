"""The controller's per-sample loop: reference sampling, gain validation, modes and safety."""

import math

import numpy as np
import pytest

from delta_control import kinematics as kin
from delta_control.control import ControllerCore, gravity_compensation
from delta_control.loop import (
    GainError,
    GripperLogic,
    GripperMode,
    ImpedanceLoop,
    LoopConfig,
    LoopState,
    OPEN_DEADBAND,
    quintic_hermite,
    ReferenceTrack,
)
from delta_control.model import DeltaParams

P = DeltaParams()
DT = 1.0 / 1100.0


def test_quintic_hermite_is_exact_for_a_quintic_and_its_derivatives() -> None:
    c = np.array([[0.1, -0.2, 0.3], [1.0, 0.5, -0.7], [-2.0, 3.0, 1.5], [4.0, -1.0, 2.0],
                  [-3.0, 2.5, 0.25], [1.5, -0.5, -1.0]])

    def poly(t: float, k: int) -> np.ndarray:
        out = np.zeros(3)
        for n in range(k, 6):
            out += c[n] * math.factorial(n) / math.factorial(n - k) * t ** (n - k)
        return out

    t0, h = 0.3, 0.02
    ends = [[poly(t, k) for k in range(3)] for t in (t0, t0 + h)]
    for s in np.linspace(0.0, 1.0, 11):
        r, rd, rdd = quintic_hermite(*ends[0], *ends[1], h, float(s))
        t = t0 + s * h
        assert np.allclose(r, poly(t, 0), atol=1e-13)
        assert np.allclose(rd, poly(t, 1), atol=1e-10)
        assert np.allclose(rdd, poly(t, 2), atol=1e-7)


def straight_track(p0, p1, duration: float, n: int, track_id: str = 'a') -> ReferenceTrack:
    """Return a smooth rest-to-rest move (quintic smoothstep) sampled at n points."""
    t = np.linspace(0.0, duration, n)
    s = t / duration
    p0, p1 = np.asarray(p0), np.asarray(p1)
    d = p1 - p0
    pos = 10 * s**3 - 15 * s**4 + 6 * s**5
    vel = (30 * s**2 - 60 * s**3 + 30 * s**4) / duration
    acc = (60 * s - 180 * s**2 + 120 * s**3) / duration**2
    return ReferenceTrack(t, p0 + np.outer(pos, d), np.outer(vel, d), np.outer(acc, d),
                          track_id=track_id)


def test_reference_track_holds_before_and_after_and_interpolates_between() -> None:
    track = straight_track([0, 0, 0.45], [0.05, 0, 0.45], 0.5, 6)
    r, rd, _, done, _, _ = track.sample(0.0)
    assert np.allclose(r, [0, 0, 0.45]) and not done
    for before in (-1.0, -1e-9, float('nan')):   # no first point given silently
        with pytest.raises(ValueError, match='before its start'):
            track.sample(before)
    r, rd, rdd, done, _, _ = track.sample(2.0)
    assert np.allclose(r, [0.05, 0, 0.45]) and np.all(rd == 0) and np.all(rdd == 0) and done
    # The smoothstep is a quintic: the interpolant between coarse points is exact.
    r, rd, _, _, _, _ = track.sample(0.25)
    assert np.allclose(r, [0.025, 0, 0.45], atol=1e-12)
    assert rd[0] == pytest.approx(30 * 0.5**2 * (1 - 0.5)**2 * 0.05 / 0.5 / 1.0, rel=1e-9)


def test_reference_track_rejects_bad_points() -> None:
    good = straight_track([0, 0, 0.45], [0.05, 0, 0.45], 0.5, 4)
    with pytest.raises(ValueError, match='non-finite'):
        ReferenceTrack(good.t, good.r * np.nan, good.rd, good.rdd)
    with pytest.raises(ValueError, match='increasing'):
        ReferenceTrack(good.t[::-1].copy(), good.r, good.rd, good.rdd)


def test_reference_track_sample_is_the_quintic_hermite_of_its_interval() -> None:
    """sample() uses precomputed interval stacks: it must equal quintic_hermite itself."""
    rng = np.random.default_rng(7)
    n = 9
    t = np.cumsum(rng.uniform(0.005, 0.03, n)) - 0.005
    r, rd, rdd = (rng.normal(size=(n, 3)) for _ in range(3))
    track = ReferenceTrack(t, r, rd, rdd)
    for t_rel in rng.uniform(t[0], t[-1], 200):
        i = int(np.searchsorted(t, t_rel, side='right')) - 1
        h = t[i + 1] - t[i]
        want = quintic_hermite(r[i], rd[i], rdd[i], r[i + 1], rd[i + 1], rdd[i + 1], h,
                               (t_rel - t[i]) / h)
        got = track.sample(float(t_rel))
        assert got[4] == i
        for g, w in zip(got[:3], want):
            assert np.allclose(g, w, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(w).max()))


def test_reference_track_rejects_negative_gain_profiles() -> None:
    good = straight_track([0, 0, 0.45], [0.05, 0, 0.45], 0.5, 4)
    kp = np.full((4, 3), 400.0)
    kv = np.full((4, 3), 40.0)
    kp[2, 1] = -1.0
    with pytest.raises(ValueError, match='kp profile'):
        ReferenceTrack(good.t, good.r, good.rd, good.rdd, kp, kv)
    with pytest.raises(ValueError, match='k_star profile'):
        ReferenceTrack(good.t, good.r, good.rd, good.rdd, kv, kv, -np.ones(4))


def test_trajectory_gain_profile_outside_the_bounds_is_rejected_and_changes_nothing() -> None:
    loop = make_loop()
    sample_at(loop, 0)
    loop.arm()
    first = straight_track([0, 0, 0.45], [0.02, 0, 0.45], 0.1, 5, 'first')
    loop.set_trajectory(first)
    bad = straight_track([0, 0, 0.45], [0.02, 0, 0.45], 0.1, 5, 'bad')
    kp = np.full((5, 3), 400.0)
    kp[3] = (400.0, 2e4, 400.0)
    bad_track = ReferenceTrack(bad.t, bad.r, bad.rd, bad.rdd, kp, np.full((5, 3), 40.0),
                               np.zeros(5), 'bad')
    with pytest.raises(GainError, match=r'kp profile at point 3 .*outside \[0, 10000\]'):
        loop.set_trajectory(bad_track)
    assert loop.track is first


def test_hold_gains_gives_the_gains_set_gains_without_a_ramp_gives() -> None:
    a = ControllerCore(P, backend='reference')
    b = ControllerCore(P, backend='reference')
    kp, kv = np.array([300.0, 310.0, 320.0]), np.array([30.0, 31.0, 32.0])
    a.set_gains(kp, kv, 0.5, 0.0)
    b.hold_gains(kp, kv)
    for t in (0.5, 0.6, 3.0):
        for x, y in zip(a.ramp.evaluate(t), b.ramp.evaluate(t)):
            assert np.array_equal(x, y)
    assert a.schedule is None and b.schedule is None


def make_loop(**kw) -> ImpedanceLoop:
    return ImpedanceLoop(ControllerCore(P, backend='reference', **kw), LoopConfig())


def sample_at(loop: ImpedanceLoop, seq: int, z=(0.0, 0.0, 0.45), ydot=(0.0, 0.0, 0.0)):
    y = kin.inverse_kinematics(np.asarray(z), P)[[0, 3, 6]]
    return loop.on_sample(seq, seq * DT, y, ydot, 0.0, 0.0, 0.04)


def test_nothing_drives_until_armed_then_arming_is_bumpless() -> None:
    loop = make_loop()
    z = (0.03, -0.02, 0.47)
    out = sample_at(loop, 0, z)
    assert out.safe and np.all(out.torque == 0) and out.state == LoopState.DISARMED
    ok, text = loop.arm()
    assert ok, text
    out = sample_at(loop, 1, z)
    # Holding the pose it was armed at: the torque is the gravity compensation alone.
    q = kin.inverse_kinematics(np.asarray(z), P)
    assert not out.safe
    assert np.allclose(out.torque, gravity_compensation(q, P), atol=1e-6)
    assert np.allclose(out.r, z, atol=1e-9)


def test_arm_is_refused_before_any_sample() -> None:
    ok, text = make_loop().arm()
    assert not ok and 'no hardware sample' in text


@pytest.mark.parametrize('kp, kv, k_star, ramp, needle', [
    ([float('nan'), 1, 1], [1, 1, 1], 0.0, 0.0, 'kp[x] = nan is not finite'),
    ([1, 1, 1], [1, -2, 1], 0.0, 0.0, 'kv[y] = -2 is outside'),
    ([1, 1, 1e9], [1, 1, 1], 0.0, 0.0, 'kp[z] = 1e+09 is outside'),
    ([1, 1, 1], [1, 1, 1], -1.0, 0.0, 'k_star = -1 is outside'),
    ([1, 1, 1], [1, 1, 1], 0.0, float('inf'), 'ramp_time = inf'),
    ([1, 1], [1, 1, 1], 0.0, 0.0, 'kp must have 3 entries'),
])
def test_bad_gains_are_rejected_naming_the_field_and_change_nothing(kp, kv, k_star, ramp,
                                                                     needle) -> None:
    loop = make_loop(kp=100.0, kv=20.0)
    sample_at(loop, 0)
    loop.arm()
    before = sample_at(loop, 1, (0.0, 0.0, 0.451)).torque
    with pytest.raises(GainError, match=needle.replace('[', r'\[').replace(']', r'\]')
                       .replace('+', r'\+')):
        loop.set_gains(kp, kv, k_star, ramp)
    after = sample_at(loop, 2, (0.0, 0.0, 0.451)).torque
    assert np.allclose(before, after, atol=1e-9)
    assert loop.core.k_star == 0.0


def test_gain_ramp_is_bumpless_and_reaches_the_target() -> None:
    loop = make_loop(kp=100.0, kv=20.0)
    sample_at(loop, 0)
    loop.arm()
    sample_at(loop, 1)
    loop.set_gains([400.0] * 3, [40.0] * 3, 0.0, ramp_time=0.1)
    kp_seen = []
    for k in range(2, 2 + int(0.12 / DT)):
        kp_seen.append(sample_at(loop, k, (0.0, 0.0, 0.451)).result.kp[0])
    steps = np.diff(kp_seen)
    assert kp_seen[0] < 110.0 and kp_seen[-1] == pytest.approx(400.0)
    assert np.max(steps) < 300.0 * DT / 0.1 * 1.01   # linear ramp, no jump


def test_forward_kinematics_failure_latches_an_error_until_reset() -> None:
    loop = make_loop()
    sample_at(loop, 0)
    loop.arm()
    # Servo angles with no assembly: the Newton solver must fail, not guess.
    out = loop.on_sample(1, DT, [2.5, -1.4, 2.9], [0, 0, 0], 0.0, 0.0, 0.04)
    assert out.safe and out.state == LoopState.ERROR and 'forward kinematics' in out.message
    out = sample_at(loop, 2)
    assert out.safe and out.state == LoopState.ERROR
    assert not loop.arm()[0]
    loop.reset()
    assert loop.arm()[0]
    assert not sample_at(loop, 3).safe


def test_non_finite_sample_and_sequence_gap_latch_errors() -> None:
    loop = make_loop()
    sample_at(loop, 0)
    loop.arm()
    out = loop.on_sample(1, DT, [float('nan'), 0.5, 0.5], [0, 0, 0], 0.0, 0.0, 0.04)
    assert out.safe and out.state == LoopState.ERROR and 'non-finite' in out.message
    loop.reset()
    sample_at(loop, 2)
    loop.arm()
    assert not sample_at(loop, 3).safe
    out = sample_at(loop, 3 + 12)   # 11 samples lost > max_gap_samples = 10
    assert out.safe and out.state == LoopState.ERROR and '11 samples lost' in out.message


def test_hardware_estop_latches_estop() -> None:
    loop = make_loop()
    sample_at(loop, 0)
    loop.arm()
    y = kin.inverse_kinematics(np.array([0.0, 0.0, 0.45]), P)[[0, 3, 6]]
    out = loop.on_sample(1, DT, y, [0, 0, 0], 0.0, 0.0, 0.04, hardware_estop=True)
    assert out.safe and out.state == LoopState.ESTOP


def test_trajectory_is_followed_at_the_hardware_stamp() -> None:
    loop = make_loop()
    sample_at(loop, 0)
    loop.arm()
    loop.set_trajectory(straight_track([0, 0, 0.45], [0.02, 0, 0.45], 0.1, 11, 'move'))
    out1 = sample_at(loop, 1)          # start = stamp of this sample
    assert out1.trajectory_time == 0.0
    for k in range(2, 1 + 55):
        sample_at(loop, k)
    out = sample_at(loop, 1 + 55)      # 55 samples later = 0.05 s of hardware time
    assert out.trajectory_time == pytest.approx(55 * DT)
    s = 55 * DT / 0.1
    assert out.r[0] == pytest.approx(0.02 * (10 * s**3 - 15 * s**4 + 6 * s**5), abs=1e-12)
    for k in range(57, 1 + 200):
        out = sample_at(loop, k)
    assert out.trajectory_done and np.allclose(out.r, [0.02, 0, 0.45])


def test_gripper_logic_open_to_a_narrower_target_closes_to_it_once() -> None:
    g = GripperLogic()
    g.command(1, 0.02, 0.01)
    assert g.velocity(0.05) == -0.01                 # wider than the target: closes
    assert g.velocity(0.03) == -0.01
    assert g.velocity(0.0199) == 0.0                 # reached: stopped
    assert g.velocity(0.05) == 0.0                   # and stays stopped (no hunting)
    g.command(1, 0.02, 0.01)
    assert g.velocity(0.02 + OPEN_DEADBAND) == 0.0   # within the dead band: already there
    g.command(1, 0.02, 0.01)
    assert g.velocity(0.019) == 0.01 and g.velocity(0.0201) == 0.0   # opening, as before
    with pytest.raises(ValueError, match='mode 3'):
        g.command(int(GripperMode.NARROW), 0.02, 0.01)   # internal, never commanded


def test_gripper_logic_open_to_target_and_close_keeps_pressing() -> None:
    g = GripperLogic()
    g.command(1, 0.05, 0.01)
    assert g.velocity(0.03) == 0.01
    assert g.velocity(0.05) == 0.0 and g.velocity(0.03) == 0.0   # reached: stopped
    g.command(2, 0.0, 0.02)
    assert g.velocity(0.03) == -0.02 and g.velocity(0.0) == -0.02
    with pytest.raises(ValueError, match='speed'):
        g.command(2, 0.0, float('nan'))
    with pytest.raises(ValueError, match='mode 7'):
        g.command(7, 0.0, 0.01)
