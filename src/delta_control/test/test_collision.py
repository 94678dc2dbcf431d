"""Tests of the collision supervisor's observer and rules (delta_control.collision)."""

import numpy as np
import pytest

from delta_control import fast
from delta_control import kinematics as kin
from delta_control.collision import CollisionSupervisor, external_force, SupervisorConfig
from delta_control.control import gravity_compensation
from delta_control.errors import ParameterError
from delta_control.model import DeltaParams

PARAMS = DeltaParams()
T = 1.0 / 1100.0


def start_state(p: tuple[float, float, float] = (0.01, -0.02, 0.5)) -> tuple[np.ndarray, ...]:
    """Return q (9,) and v (9,) at gripper position p moving at some speed."""
    q = kin.inverse_kinematics(np.array(p), PARAMS)
    g = kin.implicit_jacobian(q, PARAMS)
    v = kin.velocity_map(q, PARAMS, g) @ np.array([0.8, -0.5, 0.3])
    return q, v


def one_sample(q: np.ndarray, v: np.ndarray, tau: np.ndarray,
               f_ext: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Integrate the model over one sample with torque tau and a force f_ext on the gripper."""
    _, _, jv = fast.gripper_terms(q, v, PARAMS)
    return fast.rk4_step(q, v, T / 4, tau, jv.T @ f_ext, PARAMS, n_steps=4)


@pytest.mark.parametrize('f_ext', [(0.0, 0.0, 0.0), (20.0, 0.0, 0.0), (0.0, -15.0, 0.0),
                                   (5.0, 5.0, -30.0)])
def test_observer_recovers_the_force_on_the_gripper(f_ext: tuple[float, ...]) -> None:
    q, v = start_state()
    tau = gravity_compensation(q, PARAMS) + np.array([0.3, -0.2, 0.1])
    f = np.array(f_ext)
    q1, v1 = one_sample(q, v, tau, f)
    est = external_force(q1, v1[kin.Y_INDEX], v[kin.Y_INDEX], tau, T, PARAMS)
    # One sample's finite difference: within 0.3 N of 20-30 N, and ~0 without a force.
    assert np.allclose(est, f, atol=0.3), est


def feed(sup: CollisionSupervisor, forces: list[np.ndarray],
         z_height: float = 0.45, every: int = 1) -> list[int]:
    """Drive the supervisor with samples of the model under a force per sample; return trips.

    every: it sees only every n-th sample (a subscriber that loses samples).
    """
    q, v = start_state((0.0, 0.0, z_height))
    tau = gravity_compensation(q, PARAMS)
    trips = []
    for k, f in enumerate(forces):
        z = kin.end_effector_position(q, PARAMS)
        if k % every == 0:
            ev = sup.update(k, k * T, q, z, v[kin.Y_INDEX], tau, (0.0, 0.0), 0.03)
            if ev is not None:
                trips.append(k)
        tau = gravity_compensation(q, PARAMS)
        q, v = one_sample(q, v, tau, f)
    return trips


def test_detection_latency_is_bounded_in_samples() -> None:
    cfg = SupervisorConfig()
    # A hit whose force ramps to 60 N over 4 samples (a finger's spring against the arm).
    ramp = [np.zeros(3)] * 20 + [np.array([0.0, -15.0 * (i + 1), 0.0]) for i in range(4)]
    ramp += [np.array([0.0, -60.0, 0.0])] * 10
    sup = CollisionSupervisor(cfg, PARAMS)
    trips = feed(sup, ramp)
    # The force of the interval before sample k shows at sample k + 1: 20 is the first
    # contact interval, 21 the first sample that sees it; the filter adds at most one more.
    assert trips and trips[0] <= 21 + 1, trips
    assert len(trips) == 1                        # latched: one event
    ev = sup.event
    assert ev is not None and ev.source == 'force'
    assert ev.retract[1] < -0.9                   # retreat along the push (away from it)
    assert 'away from the board' in ev.reason


def test_lost_samples_still_show_a_lasting_force() -> None:
    cfg = SupervisorConfig(bandwidth=5000.0)          # no filter lag: compare the estimate
    sup = CollisionSupervisor(cfg, PARAMS)
    assert feed(sup, [np.array([0.0, 6.0, 0.0])] * 30, every=3) == []
    assert sup.gaps == 9 and sup.force[1] == pytest.approx(6.0, abs=0.3)
    sup = CollisionSupervisor(cfg, PARAMS)
    feed(sup, [np.zeros(3)] * 44, every=21)            # 21 apart: too far, no estimate
    assert np.all(sup.force == 0.0)


def test_a_force_under_the_threshold_never_trips() -> None:
    sup = CollisionSupervisor(SupervisorConfig(), PARAMS)
    assert feed(sup, [np.array([3.0, -4.0, 2.0])] * 40) == []
    assert 4.0 < sup.peak < 8.0


def test_pads_on_the_wrong_width_trip_and_the_release_is_not_a_contact() -> None:
    sup = CollisionSupervisor(SupervisorConfig(), PARAMS)
    q, v = start_state((0.0, 0.0, 0.45))
    tau = gravity_compensation(q, PARAMS)
    z = kin.end_effector_position(q, PARAMS)
    yd = v[kin.Y_INDEX]
    sup.update(0, 0.0, q, z, yd, tau, (0.0, 0.0), 0.03)
    sup.expect_grasp(0.019)
    assert sup.update(1, T, q, z, yd, tau, (2.0, 2.0), 0.0195) is None      # the pawn
    sup.expect_grasp(None)                                                  # release
    assert sup.update(2, 2 * T, q, z, yd, tau, (1.8, 1.7), 0.021) is None   # letting go
    assert sup.update(3, 3 * T, q, z, yd, tau, (0.1, 0.0), 0.03) is None    # let go
    ev = sup.update(4, 4 * T, q, z, yd, tau, (1.5, 0.0), 0.03)              # a bump
    assert ev is not None and ev.source == 'tactile' and 'no grasp' in ev.reason
    sup.reset()
    sup.expect_grasp(0.019)
    ev = sup.update(5, 5 * T, q, z, yd, tau, (2.0, 2.0), 0.014)
    assert ev is not None and '14 mm' in ev.reason and '19 mm' in ev.reason


def test_retract_track_is_rest_to_rest_along_the_event() -> None:
    sup = CollisionSupervisor(SupervisorConfig(retract_distance=0.02), PARAMS)
    with pytest.raises(ValueError, match='no collision'):
        sup.retract_track((0.0, 0.0, 0.45))
    feed(sup, [np.zeros(3)] * 3 + [np.array([30.0, 0.0, 0.0])] * 5)
    t, r, rd, rdd = sup.retract_track((0.0, 0.0, 0.45))
    assert np.allclose(r[0], (0.0, 0.0, 0.45)) and np.allclose(rd[[0, -1]], 0.0)
    assert r[-1][0] == pytest.approx(0.02, rel=1e-3)   # pushed toward +x: retreat to +x
    # 20 mm in 60 ms would peak at 32 m/s^2: stretched to the acceleration bound, which the
    # controller's raw-track check (20 m/s^2) accepts.
    peak = float(np.max(np.linalg.norm(rdd, axis=1)))
    assert peak <= sup.config.retract_max_acceleration * 1.001
    assert peak == pytest.approx(sup.config.retract_max_acceleration, rel=0.01)
    assert t[-1] > sup.config.retract_time
    quick = CollisionSupervisor(SupervisorConfig(retract_distance=0.002), PARAMS)
    feed(quick, [np.zeros(3)] * 3 + [np.array([30.0, 0.0, 0.0])] * 5)
    assert quick.retract_track((0.0, 0.0, 0.45))[0][-1] == pytest.approx(
        quick.config.retract_time)


def test_bad_config_and_width_are_refused() -> None:
    with pytest.raises(ParameterError, match='travel_threshold'):
        SupervisorConfig(travel_threshold=0.0)
    with pytest.raises(ParameterError, match='width'):
        CollisionSupervisor().expect_grasp(-0.01)
