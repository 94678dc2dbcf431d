"""delta_control.rules: the per-sample rules, as Python and as the kernels compile them."""

from __future__ import annotations

import bisect
import math

import numpy as np
import pytest

from delta_control import fast, rules


def test_bisect_right_is_the_standard_librarys() -> None:
    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 7, 64):
        a = np.sort(rng.uniform(-1.0, 1.0, n))
        probes = np.concatenate([a, rng.uniform(-1.5, 1.5, 50)])
        for x in probes:
            assert rules.bisect_right(a.tolist(), float(x)) == bisect.bisect_right(a.tolist(), x)


def test_the_schedule_holds_its_end_rows_and_smooths_between() -> None:
    h = [0.01, 0.03, 0.05]
    assert rules.schedule_segment(h, 0.0, False) == (0, 0.0)
    assert rules.schedule_segment(h, 0.06, False) == (2, 0.0)
    assert rules.schedule_segment(h, 0.02, False) == (0, pytest.approx(0.5))
    i, s = rules.schedule_segment(h, 0.035, True)
    assert i == 1 and s == pytest.approx(0.25 ** 2 * (3.0 - 0.5))
    assert rules.schedule_segment([0.02], 0.5, True) == (0, 0.0)


def test_a_track_is_located_before_between_and_after_its_points() -> None:
    t = [0.0, 0.1, 0.3]
    assert rules.track_segment(t, 0.0) == (-1, 0, 0.0)
    assert rules.track_segment(t, 0.3) == (1, 2, 0.0)
    where, i, s = rules.track_segment(t, 0.2)
    assert (where, i) == (0, 1) and s == pytest.approx(0.5)
    assert rules.profile_point(3, 1, 0.5) == (2, 0.5)
    assert rules.profile_point(3, 2, 0.5) == (2, 0.0)
    assert rules.profile_point(3, 1, 0.0) == (1, 0.0)


def test_the_ramp_reaches_its_target_and_stays() -> None:
    assert rules.ramp_weight(1.0, 1.0, 0.0) == 1.0
    assert rules.ramp_weight(1.25, 1.0, 0.5) == pytest.approx(0.5)
    assert rules.ramp_weight(0.5, 1.0, 0.5) == 0.0
    assert rules.ramp_gain(100.0, 400.0, 0.5) == pytest.approx(250.0)
    assert rules.ramp_gain(100.0, 400.0, 1.0) == 400.0


def test_the_tactile_filter_step_is_the_exact_first_order_hold() -> None:
    w = 1.0 - math.exp(-0.1)          # ks dt = 100 rad/s * 1 ms
    f1, f2, dv1 = rules.tactile_step(1.0, 0.0, 3.0, 0.0, 100.0, 2.0, 1e-3)
    assert f1 == pytest.approx(1.0 + 2.0 * w) and f2 == 0.0 and dv1 == pytest.approx(-2.0 * f1)
    assert rules.tactile_step(1.0, 0.5, 3.0, 0.0, 100.0, 2.0, -1.0) == (1.0, 0.5, -1.0)
    # Held long enough, the filtered forces reach the inputs: v1 = -k_star (f1 - f2).
    assert rules.tactile_step(0.0, 0.0, 3.0, 1.0, 100.0, 2.0, 10.0) == (3.0, 1.0, -4.0)


def test_the_gripper_opens_to_its_target_closes_to_a_narrower_one_and_latches_stop() -> None:
    v = rules.gripper_velocity
    assert v(rules.GRIP_OPEN, 0.04, 0.01, 0.02) == (0.01, rules.GRIP_OPEN)
    assert v(rules.GRIP_OPEN, 0.04, 0.01, 0.04) == (0.0, rules.GRIP_STOP)
    assert v(rules.GRIP_OPEN, 0.04, 0.01, 0.05) == (-0.01, rules.GRIP_NARROW)
    assert v(rules.GRIP_NARROW, 0.04, 0.01, 0.045) == (-0.01, rules.GRIP_NARROW)
    assert v(rules.GRIP_NARROW, 0.04, 0.01, 0.04) == (0.0, rules.GRIP_STOP)
    assert v(rules.GRIP_CLOSE, 0.04, 0.01, 0.0) == (-0.01, rules.GRIP_CLOSE)
    assert v(rules.GRIP_STOP, 0.04, 0.01, 0.0) == (0.0, rules.GRIP_STOP)


def test_a_fault_latches_an_error_but_never_clears_an_estop() -> None:
    assert rules.latched_state(rules.ARMED) == rules.ERROR
    assert rules.latched_state(rules.DISARMED) == rules.ERROR
    assert rules.latched_state(rules.ESTOP) == rules.ESTOP
    assert rules.latched_state(rules.ERROR) == rules.ERROR


def test_the_sequence_check_names_a_restart_a_gap_and_a_stamp_jump() -> None:
    period = 1.0 / 1100.0
    check = rules.sequence_check
    assert check(10, 11, period, True, 10, period) == (False, 0, False, False)
    assert check(10, 10, 0.0, True, 10, period) == (False, 0, False, False)
    assert check(10, 3, period, True, 10, period) == (True, 0, False, False)
    assert check(10, 22, 12 * period, True, 10, period) == (False, 11, True, False)
    assert check(10, 22, 12 * period, False, 10, period) == (False, 11, False, False)
    assert check(10, 11, 12 * period, False, 10, period) == (False, 0, False, True)
    assert check(10, 11, math.nan, False, 10, period)[3]


def test_the_task_space_law_is_eq_21() -> None:
    assert rules.task_space_acceleration(400.0, 0.1, 0.09, 40.0, 0.0, 0.5, 2.0) == \
        pytest.approx(400.0 * 0.01 - 40.0 * 0.5 + 2.0)


@pytest.mark.skipif(not fast.AVAILABLE, reason='numba is not importable')
def test_the_compiled_rules_give_the_python_rules_numbers_bit_for_bit() -> None:
    import numba

    @numba.njit
    def compiled(h, t, x, a, b, w, mode, target, speed, sep, state):
        return (rules.schedule_segment(h, x, True), rules.track_segment(t, x),
                rules.profile_point(len(t), 1, w), rules.lerp(a, b, w),
                rules.tactile_step(a, b, x, w, 100.0, a, w),
                rules.ramp_weight(x, a, b), rules.ramp_gain(a, b, w),
                rules.gripper_velocity(mode, target, speed, sep), rules.latched_state(state),
                rules.task_space_acceleration(a, b, w, x, sep, a, b),
                rules.sequence_check(10.0, 10.0 + float(state) - 1.0, w * 0.01, mode > 1,
                                     2.0, 1e-3))

    rng = np.random.default_rng(5)
    h = np.array([0.01, 0.02, 0.05, 0.08])
    t = np.cumsum(rng.uniform(0.001, 0.02, 40))
    for _ in range(300):
        x, a, b = rng.uniform(0.0, 0.9), rng.uniform(-1, 1), rng.uniform(0, 1)
        w, sep = rng.uniform(0, 1.2), rng.uniform(0.0, 0.06)
        mode, state = int(rng.integers(0, 4)), int(rng.integers(0, 4))
        args = (x, a, b, w, mode, 0.03, 0.01, sep, state)
        got = compiled(h, t, *args)
        want = (rules.schedule_segment(h.tolist(), x, True),
                rules.track_segment(t.tolist(), x), rules.profile_point(len(t), 1, w),
                rules.lerp(a, b, w), rules.tactile_step(a, b, x, w, 100.0, a, w),
                rules.ramp_weight(x, a, b),
                rules.ramp_gain(a, b, w), rules.gripper_velocity(mode, 0.03, 0.01, sep),
                rules.latched_state(state), rules.task_space_acceleration(a, b, w, x, sep, a, b),
                rules.sequence_check(10.0, 10.0 + float(state) - 1.0, w * 0.01, mode > 1,
                                     2.0, 1e-3))
        assert got == want


@pytest.mark.skipif(not fast.AVAILABLE, reason='numba is not importable')
def test_a_change_to_a_kernel_source_empties_the_cached_kernels_of_the_folder(tmp_path) -> None:
    stale = [tmp_path / 'native_loop._sample-223.py311.nbi', tmp_path / 'fast._fk-1.py311.1.nbc']
    other = tmp_path / 'collision.boxes-9.py311.nbi'
    for f in [*stale, other]:
        f.write_bytes(b'x')
    (tmp_path / 'delta_control_sources.sha256').write_text('another version of the sources')
    assert fast.drop_stale_kernels(tmp_path)
    assert not any(f.exists() for f in stale) and other.exists()
    stale[0].write_bytes(b'x')      # compiled from the sources as they are now: kept
    assert not fast.drop_stale_kernels(tmp_path)
    assert stale[0].exists()


def test_the_cached_kernels_depend_on_the_loop_messages_layout_too() -> None:
    names = [p.name for p in fast._source_files()]
    assert 'rules.py' in names and 'native_loop.py' in names
    assert 'rt.py' in names           # delta_runtime.rt: the CDR layout the kernels index
