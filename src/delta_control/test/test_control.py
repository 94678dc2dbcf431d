"""Tests of the control layer: eq. 15/19/23 values, outer loops, gains and the closed loop."""

from __future__ import annotations

import logging
import math

import numpy as np
from numpy.typing import NDArray
import pytest

from delta_control import control as ctl
from delta_control import dynamics as dyn
from delta_control import fast
from delta_control import kinematics as kin
from delta_control.errors import ParameterError
from delta_control.model import DeltaParams

Array = NDArray[np.float64]
DT = 1.0 / 1100.0
OMEGA = 15.0
"""Closed-loop natural frequency (rad/s): kp = OMEGA^2, kv = OMEGA gives zeta = 0.5."""


@pytest.fixture(scope='module')
def compiled() -> float:
    """Compile (or load) the numba kernels once for this module."""
    if not fast.AVAILABLE:
        pytest.skip('numba not importable')
    return fast.warm_up()


def test_gravity_compensation_reference_values(params: DeltaParams) -> None:
    q = kin.inverse_kinematics([0.0, 0.0, 0.45], params)
    np.testing.assert_allclose(ctl.gravity_compensation(q, params), [-1.1001] * 3, atol=5e-5)
    q = kin.inverse_kinematics([0.05, -0.03, 0.42], params)
    np.testing.assert_allclose(ctl.gravity_compensation(q, params),
                               [-0.9656, -1.3129, -0.9730], atol=5e-5)


def test_gravity_compensation_equals_projected_gravity(params: DeltaParams) -> None:
    # Eq. 15 and tau_u = T^T G (virtual work on the constraint manifold) agree.
    for z in ([0.0, 0.0, 0.45], [0.1, 0.05, 0.5], [-0.08, 0.1, 0.38]):
        q = kin.inverse_kinematics(z, params)
        t = kin.velocity_map(q, params)
        np.testing.assert_allclose(ctl.gravity_compensation(q, params),
                                   t.T @ dyn.gravity(q, params), atol=1e-12)


def test_task_space_inertia_reference_values(params: DeltaParams) -> None:
    q = kin.inverse_kinematics([0.0, 0.0, 0.45], params)
    np.testing.assert_allclose(ctl.task_space_inertia(q, params),
                               np.diag([0.860, 0.860, 1.040]), atol=1e-3)


def test_paper_and_projected_inertia_reference_values(params: DeltaParams) -> None:
    q = kin.inverse_kinematics([0.0, 0.0, 0.45], params)
    np.testing.assert_allclose(np.diag(ctl.reduced_inertia(q, params, 'paper')), 0.0157,
                               atol=5e-5)
    m_red = ctl.reduced_inertia(q, params, 'projected')
    np.testing.assert_allclose(np.diag(m_red), 0.0360, atol=5e-5)
    np.testing.assert_allclose(m_red, m_red.T, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(m_red) > 0.0)


def test_projected_inertia_is_kinetic_energy_on_manifold(params: DeltaParams) -> None:
    # 1/2 ydot^T M_red ydot equals the kinetic energy of the consistent motion v = T ydot.
    rng = np.random.default_rng(31)
    q = kin.inverse_kinematics([0.04, -0.06, 0.5], params)
    for _ in range(5):
        ydot = rng.uniform(-3.0, 3.0, 3)
        v = kin.velocity_map(q, params) @ ydot
        assert 0.5 * ydot @ ctl.reduced_inertia(q, params) @ ydot == pytest.approx(
            dyn.kinetic_energy(q, v, params), rel=1e-12)


def test_exact_law_linearises_the_dae(params: DeltaParams) -> None:
    # Exact mode: with u + tau_u applied, the DAE's z_ddot equals the commanded v.
    rng = np.random.default_rng(32)
    for z in ([0.0, 0.0, 0.45], [0.07, -0.04, 0.52]):
        q = kin.inverse_kinematics(z, params)
        ydot = rng.uniform(-4.0, 4.0, 3)
        v = kin.velocity_map(q, params) @ ydot
        v_cmd = np.array([2.0, -1.0, 3.0])
        u = ctl.feedback_linearizing_torque(q, ydot, v_cmd, params, 'projected', 'exact')
        vdot, _ = dyn.dae_acceleration(q, v, u + ctl.gravity_compensation(q, params), params)
        zddot = (kin.psi_jacobian(q[0:3], params) @ vdot[0:3]
                 + kin.psi_bias(q[0:3], v[0:3], params))
        np.testing.assert_allclose(zddot, v_cmd, atol=1e-9)
        # The approximate law neglects a and Jc_dot ydot: close, not exact, at 4 rad/s.
        u_a = ctl.feedback_linearizing_torque(q, ydot, v_cmd, params)
        vdot_a, _ = dyn.dae_acceleration(q, v, u_a + ctl.gravity_compensation(q, params),
                                         params)
        zddot_a = (kin.psi_jacobian(q[0:3], params) @ vdot_a[0:3]
                   + kin.psi_bias(q[0:3], v[0:3], params))
        assert 1e-6 < np.max(np.abs(zddot_a - v_cmd)) < 10.0


def test_task_space_law_eq21() -> None:
    v = ctl.task_space_law([0.0, 0.0, 0.45], [0.1, 0.0, 0.0], [0.01, 0.0, 0.46],
                           [0.0, 0.2, 0.0], [1.0, 2.0, 3.0], [100.0, 200.0, 300.0],
                           [10.0, 20.0, 30.0])
    np.testing.assert_allclose(v, [100 * 0.01 - 10 * 0.1 + 1.0, 20 * 0.2 + 2.0,
                                   300 * 0.01 + 3.0])


def test_saturation_reports_clamped_servos() -> None:
    tau, flags = ctl.saturate([8.0, -1.0, -9.5], 7.2)
    np.testing.assert_allclose(tau, [7.2, -1.0, -7.2])
    assert flags.tolist() == [True, False, True]


def test_control_step_saturates_at_peak(params: DeltaParams) -> None:
    q = kin.inverse_kinematics([0.0, 0.0, 0.45], params)
    res = ctl.control_step(q[kin.Y_INDEX], np.zeros(3), q, [0.1, 0.0, 0.45], np.zeros(3),
                           np.zeros(3), [1e4, 1e4, 1e4], [0.0] * 3, params)
    assert np.any(res.saturated)
    assert np.all(np.abs(res.tau) <= params.tau_peak + 1e-15)
    np.testing.assert_allclose(res.tau_unsat, res.u + res.tau_u)
    small = ctl.control_step(q[kin.Y_INDEX], np.zeros(3), q, [0.0, 0.0, 0.45], np.zeros(3),
                             np.zeros(3), [400.0] * 3, [40.0] * 3, params, tau_limit=0.5)
    assert small.saturated.all()
    np.testing.assert_allclose(small.tau, [-0.5] * 3)


def test_tactile_filter_sign_and_bandwidth() -> None:
    filt = ctl.TactileFilter(k_star=2.0, ks=100.0)
    # Finger 1 (-x side) pressed: the correction pushes the robot towards -x.
    dv1 = filt.update(1.0, 0.0, 0.01)
    assert dv1 < 0.0
    assert dv1 == pytest.approx(-2.0 * (1.0 - math.exp(-1.0)))
    for _ in range(200):
        dv1 = filt.update(1.0, 0.0, 1e-3)
    assert dv1 == pytest.approx(-2.0, rel=1e-6)
    filt.reset()
    assert filt.update(0.0, 3.0, 1.0) == pytest.approx(6.0, rel=1e-6)
    with pytest.raises(ParameterError, match='k_star'):
        ctl.TactileFilter(k_star=-1.0)
    with pytest.raises(ParameterError, match='ks'):
        ctl.TactileFilter(ks=0.0)


def test_gain_ramp_is_linear_and_bumpless() -> None:
    ramp = ctl.GainRamp(100.0, 10.0)
    ramp.set_target([400.0, 100.0, 100.0], 20.0, t=1.0, ramp_time=0.5)
    np.testing.assert_allclose(ramp.evaluate(1.0)[0], [100.0] * 3)
    np.testing.assert_allclose(ramp.evaluate(1.25)[0], [250.0, 100.0, 100.0])
    np.testing.assert_allclose(ramp.evaluate(1.25)[1], [15.0] * 3)
    np.testing.assert_allclose(ramp.evaluate(2.0)[0], [400.0, 100.0, 100.0])
    # Re-target mid-ramp: no jump, the new ramp starts from the value in force.
    before = ramp.evaluate(1.4)[0].copy()
    ramp.set_target(0.0, 0.0, t=1.4, ramp_time=1.0)
    np.testing.assert_allclose(ramp.evaluate(1.4)[0], before)
    np.testing.assert_allclose(ramp.evaluate(1.9)[0], before / 2.0)
    with pytest.raises(ParameterError, match='kp'):
        ramp.set_target([-1.0, 0.0, 0.0], 0.0, t=2.0)
    with pytest.raises(ParameterError, match='kv'):
        ramp.set_target(1.0, [1.0, 2.0], t=2.0)


def test_gain_schedule_piecewise_linear_and_smooth() -> None:
    sched = ctl.GainSchedule(0.55, [0.01, 0.05, 0.10], [[25.0] * 3, [100.0] * 3, [400.0] * 3],
                             [[5.0] * 3, [10.0] * 3, [20.0] * 3])
    assert sched.height(0.50) == pytest.approx(0.05)
    np.testing.assert_allclose(sched.evaluate(0.50)[0], [100.0] * 3)  # 5 cm above the board
    np.testing.assert_allclose(sched.evaluate_height(0.075)[0], [250.0] * 3)
    np.testing.assert_allclose(sched.evaluate_height(0.0)[1], [5.0] * 3)  # held below
    np.testing.assert_allclose(sched.evaluate_height(1.0)[1], [20.0] * 3)  # held above
    blend = ctl.GainSchedule.near_far(0.55, [25.0] * 3, [5.0] * 3, [400.0] * 3, [20.0] * 3,
                                      near_height=0.01, far_height=0.05)
    np.testing.assert_allclose(blend.evaluate_height(0.03)[0], [212.5] * 3)
    eps = 1e-6
    slope = (blend.evaluate_height(0.05 - eps)[0] - blend.evaluate_height(0.05)[0]) / eps
    assert np.all(np.abs(slope) < 1e-3 * (400.0 - 25.0) / 0.04)  # C1 at the ends: flat
    with pytest.raises(ParameterError, match='heights'):
        ctl.GainSchedule(0.55, [0.05, 0.01], [[1.0] * 3] * 2, [[1.0] * 3] * 2)


@pytest.mark.parametrize('backend', ['reference', 'fast'])
def test_controller_core_ramp_and_schedule(params: DeltaParams, backend: str,
                                           compiled: float) -> None:
    core = ctl.ControllerCore(params, backend=backend, kp=100.0, kv=10.0)  # type: ignore[arg-type]
    q = kin.inverse_kinematics([0.0, 0.0, 0.45], params)
    core.reset(q)
    y = q[kin.Y_INDEX]
    r = np.array([0.0, 0.0, 0.45])
    zero = np.zeros(3)
    res = core.step(0.0, y, zero, r, zero, zero)
    np.testing.assert_allclose(res.kp, [100.0] * 3)
    core.set_gains(300.0, 30.0, t=0.0, ramp_time=0.1)
    res = core.step(0.05, y, zero, r, zero, zero)
    np.testing.assert_allclose(res.kp, [200.0] * 3)
    np.testing.assert_allclose(res.kv, [20.0] * 3)
    res = core.step(0.2, y, zero, r, zero, zero)
    np.testing.assert_allclose(res.kp, [300.0] * 3)
    # Board 5 cm below the gripper: the schedule asks for the 'near' gains at 0.05 m.
    sched = ctl.GainSchedule(0.50, [0.05, 0.2], [[36.0] * 3, [300.0] * 3],
                             [[6.0] * 3, [30.0] * 3])
    core.set_schedule(sched, t=0.2, ramp_time=0.1)
    res = core.step(0.25, y, zero, r, zero, zero)
    np.testing.assert_allclose(res.kp, [168.0] * 3, atol=1e-9)  # half way 300 -> 36
    res = core.step(0.4, y, zero, r, zero, zero)
    np.testing.assert_allclose(res.kp, [36.0] * 3, atol=1e-9)
    np.testing.assert_allclose(res.kv, [6.0] * 3, atol=1e-9)
    core.set_gains(300.0, 30.0, t=0.4, ramp_time=0.2)
    res = core.step(0.5, y, zero, r, zero, zero)
    np.testing.assert_allclose(res.kp, [168.0] * 3, atol=1e-9)


def test_controller_core_rejects_bad_settings(params: DeltaParams) -> None:
    with pytest.raises(ParameterError, match='inertia_mode'):
        ctl.ControllerCore(params, backend='reference', inertia_mode='bogus')  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match='backend'):
        ctl.ControllerCore(params, backend='gpu')  # type: ignore[arg-type]
    with pytest.raises(ParameterError, match='kp'):
        ctl.ControllerCore(params, backend='reference', kp=[1.0, -2.0, 3.0])


def test_backends_agree_along_a_trajectory(params: DeltaParams, compiled: float) -> None:
    cores = [ctl.ControllerCore(params, backend=b, kp=[300.0, 250.0, 400.0],
                                kv=[25.0, 20.0, 30.0], k_star=2.0)
             for b in ('reference', 'fast')]
    sched = ctl.GainSchedule.near_far(0.5, [50.0] * 3, [8.0] * 3, [300.0] * 3, [25.0] * 3,
                                      0.02, 0.08)
    q0 = kin.inverse_kinematics([0.0, 0.0, 0.45], params)
    for core in cores:
        core.reset(q0)
        core.set_schedule(sched, t=0.0, ramp_time=0.02)
    y0 = q0[kin.Y_INDEX]
    for n in range(60):
        t = n * DT
        y = y0 + np.array([4.0, -3.0, 2.0]) * t
        ydot = np.array([4.0, -3.0, 2.0])
        r = np.array([0.01 * t, 0.0, 0.45 + 0.02 * t])
        out = [c.step(t, y, ydot, r, [0.01, 0.0, 0.02], np.zeros(3), f1=0.3 * n % 1.0,
                      f2=0.1) for c in cores]
        assert out[0].iterations == out[1].iterations
        np.testing.assert_allclose(out[1].tau, out[0].tau, rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(out[1].q, out[0].q, rtol=0.0, atol=1e-12)
        np.testing.assert_allclose(out[1].kp, out[0].kp, rtol=1e-13)
    # At the controller's 1e-13 m tolerance, 2 Newton steps after the tangent predictor.
    assert cores[1].last is not None and cores[1].last.iterations <= 2


def test_fast_backend_falls_back_without_numba(params: DeltaParams,
                                               monkeypatch: pytest.MonkeyPatch,
                                               caplog: pytest.LogCaptureFixture) -> None:
    monkeypatch.setattr(fast, 'AVAILABLE', False)
    monkeypatch.setattr(fast, '_warned', False)
    with caplog.at_level(logging.WARNING):
        core = ctl.ControllerCore(params, backend='fast')
        q = kin.inverse_kinematics([0.0, 0.0, 0.45], params)
        qf, _ = fast.forward_kinematics(q[kin.Y_INDEX], params, q)
    assert core.backend == 'reference'
    assert 'numba is not importable' in caplog.text
    np.testing.assert_allclose(qf, q, atol=1e-12)


# ------------------------------------------------------------------ closed loop
def _analytic_step(omega: float, zeta: float = 0.5) -> tuple[float, float]:
    """Return (overshoot, 2 % settling time) of e'' + 2 zeta omega e' + omega^2 e = 0."""
    t = np.arange(0.0, 12.0 / (zeta * omega), 1e-5)
    wd = omega * math.sqrt(1.0 - zeta ** 2)
    e = np.exp(-zeta * omega * t) * (np.cos(wd * t) + zeta / math.sqrt(1.0 - zeta ** 2)
                                     * np.sin(wd * t))
    overshoot = math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta ** 2))
    return overshoot, float(t[np.nonzero(np.abs(e) > 0.02)[0][-1] + 1])


def closed_loop_step(params: DeltaParams, axis: int, inertia_mode: ctl.InertiaMode,
                     omega: float = OMEGA, seconds: float = 0.9, step: float = 0.005,
                     z0: tuple[float, float, float] = (0.0, 0.0, 0.45),
                     law: ctl.LawMode = 'approximate') -> tuple[float, float, float]:
    """Simulate a step of the reference in one axis; return (overshoot, t_settle, coupling).

    Plant: the Baumgarte DAE, RK4 with 2 substeps per 1.1 kHz sample. The controller sees
    the exact sampled servo angles and velocities; the torque it computes from sample k is
    applied during the interval after sample k + 1 (one sample of delay).
    """
    core = ctl.ControllerCore(params, backend='fast', inertia_mode=inertia_mode, law=law,
                              kp=omega ** 2, kv=omega)
    q = kin.inverse_kinematics(z0, params)
    v = np.zeros(9)
    core.reset(q)
    tau = fast.gravity_compensation(q, params)  # in force before the step
    start = np.array(z0)
    r = start + step * np.eye(3)[axis]
    zero = np.zeros(3)
    n = int(round(seconds / DT))
    zs = np.empty((n, 3))
    for k in range(n):
        zs[k] = kin.end_effector_position(q, params)
        res = core.step(k * DT, q[kin.Y_INDEX], v[kin.Y_INDEX], r, zero, zero)
        q, v = fast.rk4_step(q, v, DT / 2.0, tau, None, params, n_steps=2)
        tau = res.tau
    t = np.arange(n) * DT
    overshoot = float(np.max((zs[:, axis] - start[axis]) / step) - 1.0)
    outside = np.nonzero(np.abs(zs[:, axis] - r[axis]) > 0.02 * step)[0]
    t_settle = float(t[outside[-1] + 1]) if outside[-1] + 1 < n else math.inf
    others = [i for i in range(3) if i != axis]
    coupling = float(np.max(np.abs(zs[:, others] - start[others])) / step)
    return overshoot, t_settle, coupling


@pytest.mark.parametrize('z0', [(0.0, 0.0, 0.45), (0.05, -0.03, 0.42)])
@pytest.mark.parametrize('axis', [0, 1, 2])
def test_closed_loop_projected_matches_design(params: DeltaParams, compiled: float,
                                              axis: int, z0: tuple[float, float, float]
                                              ) -> None:
    overshoot_ref, settle_ref = _analytic_step(OMEGA)
    overshoot, settle, coupling = closed_loop_step(params, axis, 'projected', z0=z0)
    assert overshoot == pytest.approx(overshoot_ref, rel=0.05)
    assert settle == pytest.approx(settle_ref, rel=0.05)
    assert coupling < 0.01


@pytest.mark.parametrize('axis', [0, 1, 2])
def test_closed_loop_projected_at_20_rad_s(params: DeltaParams, compiled: float,
                                           axis: int) -> None:
    # At 20 rad/s the one-sample delay costs about 3 % more overshoot (15 rad/s: about 2 %).
    overshoot_ref, settle_ref = _analytic_step(20.0)
    overshoot, settle, coupling = closed_loop_step(params, axis, 'projected', omega=20.0,
                                                   seconds=0.7)
    assert overshoot == pytest.approx(overshoot_ref, rel=0.05)
    assert settle == pytest.approx(settle_ref, rel=0.05)
    assert coupling < 0.01


def test_closed_loop_paper_mode_misses_design(params: DeltaParams, compiled: float) -> None:
    # Eq. 19 taken literally underestimates the inertia (0.0157 vs 0.0360 on the diagonal):
    # the effective gains drop and the step overshoots far more than designed.
    overshoot_ref, settle_ref = _analytic_step(OMEGA)
    overshoot, settle, _ = closed_loop_step(params, 0, 'paper', seconds=1.2)
    assert overshoot > 1.5 * overshoot_ref
    assert settle > 1.5 * settle_ref


def test_tactile_loop_yields_towards_the_contact_force(params: DeltaParams,
                                                       compiled: float) -> None:
    # A constant push of 0.2 N on finger 1 (the -x finger) acts on the robot along -x.
    # Static x admittance from docs/model.md: x_ss = -F (1/m_x + k_star) / kp.
    q0 = kin.inverse_kinematics([0.0, 0.0, 0.45], params)
    m_x = ctl.task_space_inertia(q0, params)[0, 0]
    force = 0.2
    kp, kv = 100.0, 20.0
    results = {}
    for k_star in (0.0, 2.0):
        core = ctl.ControllerCore(params, backend='fast', kp=kp, kv=kv, k_star=k_star)
        q, v = q0.copy(), np.zeros(9)
        core.reset(q)
        tau = fast.gravity_compensation(q, params)
        r = np.array([0.0, 0.0, 0.45])
        zero = np.zeros(3)
        for k in range(int(1.5 / DT)):
            tau_v = kin.virtual_jacobian(q, params).T @ np.array([-force, 0.0, 0.0])
            res = core.step(k * DT, q[kin.Y_INDEX], v[kin.Y_INDEX], r, zero, zero,
                            f1=force, f2=0.0)
            q, v = fast.rk4_step(q, v, DT / 2.0, tau, tau_v, params, n_steps=2)
            tau = res.tau
        results[k_star] = kin.end_effector_position(q, params)[0]
    assert results[0.0] == pytest.approx(-force / (m_x * kp), rel=0.03)
    assert results[2.0] == pytest.approx(-force * (1.0 / m_x + 2.0) / kp, rel=0.03)
    assert results[2.0] < results[0.0] < 0.0  # yields more, in the force direction
