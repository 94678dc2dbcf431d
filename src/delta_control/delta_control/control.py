"""Task-space feedback-linearizing impedance control of the delta robot (paper sections 2-3).

Pure math: every function takes plain floats and arrays (SI units, frame delta_base with z
pointing DOWN) and time in seconds as an argument; nothing reads a clock or imports ROS.

Tactile sign convention (section 3): the gripper axis is x of delta_base. Finger 1 is the
left finger, on the -x side of the gripper centre, its pad facing +x; finger 2 is the right
finger, on the +x side, its pad facing -x. f1, f2 >= 0 are the compressive pad forces (N).
An object pressing finger 1 pushes the robot towards -x, one pressing finger 2 towards +x,
so the net contact force along x is f2 - f1. The outer loop subtracts
k_star * (f1 - f2) (filtered) from v1, i.e. adds k_star * (f2 - f1): the robot yields in the
direction of the contact force, which lowers its x impedance inside the sensor bandwidth.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from typing import Literal, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from delta_control import dynamics as dyn
from delta_control import kinematics as kin
from delta_control import rules
from delta_control.errors import ParameterError
from delta_control.kinematics import as_vector as _vec
from delta_control.model import DeltaParams

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
InertiaMode = Literal['projected', 'paper']
LawMode = Literal['approximate', 'exact']
Backend = Literal['fast', 'reference']

INERTIA_MODES = ('projected', 'paper')
LAW_MODES = ('approximate', 'exact')
BACKENDS = ('fast', 'reference')

KS_DEFAULT = 100.0
"""Tactile sensor low-pass bandwidth ks (rad/s), paper section 3."""
CONTROL_RATE_HZ = 1100.0
"""Nominal control sample rate (Hz)."""
CONTROL_FK_TOL = 1e-13
"""Newton tolerance on |h|_inf used by the controller (m), close to double precision: the
pose then no longer depends on the warm-start history (at 1e-10 a predictor accepted
without a Newton step differed by ~1e-10 rad from a cold solution, ~1e-8 N m in torque),
so a replay of recorded samples reproduces the torques to 1e-9 N m. Costs about one
Newton step per sample more: 1-2 iterations at 1.1 kHz with the tangent predictor."""
CONTROL_FK_MAX_ITER = 10
"""Newton iteration cap used by the controller."""

_LOG = logging.getLogger(__name__)


def as_gains(value: ArrayLike, name: str) -> FloatArray:
    """Return per-axis gains (3,) from a scalar or a 3-vector; raise ParameterError if < 0."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape == ():
        arr = np.full(3, float(arr))
    if arr.shape != (3,):
        raise ParameterError(name, value, 'must be a scalar or have 3 entries (x, y, z)')
    if not np.all(np.isfinite(arr)) or np.any(arr < 0.0):
        raise ParameterError(name, arr.tolist(), 'every entry must be finite and >= 0')
    return arr.copy()


def check_mode(value: str, allowed: Sequence[str], name: str) -> None:
    """Raise ParameterError unless value is one of allowed."""
    if value not in allowed:
        raise ParameterError(name, value, f'must be one of {", ".join(allowed)}')


def gravity_compensation(q: ArrayLike, params: DeltaParams) -> FloatArray:
    """Return tau_u (3,) cancelling gravity by solving [B H^T] (tau_u; lambda) = G (eq. 15)."""
    qa = _vec(q, 9, 'q')
    a = np.hstack([dyn.input_matrix(), kin.constraint_jacobian(qa, params).T])
    sol = np.linalg.solve(a, dyn.gravity(qa, params))
    return np.asarray(sol[:3], dtype=np.float64)


def reduced_inertia(q: ArrayLike, params: DeltaParams, mode: InertiaMode = 'projected',
                    dgdy: FloatArray | None = None) -> FloatArray:
    """Return the 3x3 servo-space inertia M_y (paper eq. 19).

    mode 'projected': T^T M T, the exact inertia on the constraint manifold (H T = 0).
    mode 'paper': the literal eq. 19, M11 + M12 dg/dy (first block row only).
    """
    check_mode(mode, INERTIA_MODES, 'inertia_mode')
    qa = _vec(q, 9, 'q')
    t = kin.velocity_map(qa, params, dgdy)
    m = dyn.mass_matrix(qa, params)
    if mode == 'projected':
        out = t.T @ m @ t
    else:
        out = m[kin.Y_INDEX, :] @ t
    return np.asarray(out, dtype=np.float64)


def task_space_inertia(q: ArrayLike, params: DeltaParams,
                       mode: InertiaMode = 'projected') -> FloatArray:
    """Return Jc^-T M_y Jc^-1 (3, 3), the inertia seen at the gripper (kg)."""
    qa = _vec(q, 9, 'q')
    g = kin.implicit_jacobian(qa, params)
    jc_inv = np.linalg.inv(kin.control_jacobian(qa, params, g))
    return np.asarray(jc_inv.T @ reduced_inertia(qa, params, mode, g) @ jc_inv,
                      dtype=np.float64)


def higher_order_terms(q: ArrayLike, ydot: ArrayLike, params: DeltaParams,
                       mode: InertiaMode = 'projected',
                       dgdy: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
    """Return (a (3,), Jc_dot y_dot (3,)), the terms eq. 23 neglects (eqs. 17-18).

    With v = T y_dot and w the velocity-product part of v_dot (w_x = -(dh/dx)^-1 H_dot v,
    w_y = 0), a = P (M w + C + D) with P = T^T ('projected') or the servo rows ('paper'),
    and Jc_dot y_dot = J_psi(q1) w_1 + b(q1, v1).
    """
    check_mode(mode, INERTIA_MODES, 'inertia_mode')
    qa = _vec(q, 9, 'q')
    g = kin.implicit_jacobian(qa, params) if dgdy is None else dgdy
    t = kin.velocity_map(qa, params, g)
    v = t @ _vec(ydot, 3, 'ydot')
    hx = kin.constraint_jacobian(qa, params)[:, kin.X_INDEX]
    w = np.zeros(9)
    w[kin.X_INDEX] = -np.linalg.solve(hx, kin.hdot_v(qa, v, params))
    total = (dyn.mass_matrix(qa, params) @ w + dyn.coriolis(qa, v, params)
             + dyn.damping(v, params))
    a = t.T @ total if mode == 'projected' else total[kin.Y_INDEX]
    jcdot_ydot = kin.psi_jacobian(qa[0:3], params) @ w[0:3] + kin.psi_bias(qa[0:3], v[0:3],
                                                                           params)
    return np.asarray(a, dtype=np.float64), np.asarray(jcdot_ydot, dtype=np.float64)


def task_space_law(z: ArrayLike, zdot: ArrayLike, r: ArrayLike, rdot: ArrayLike,
                   rddot: ArrayLike, kp: ArrayLike, kv: ArrayLike) -> FloatArray:
    """Return v = kp (r - z) + kv (r_dot - z_dot) + r_ddot (3,), m/s^2 (eq. 21, task space)."""
    return np.asarray(rules.task_space_acceleration(
        np.asarray(kp), np.asarray(r), np.asarray(z), np.asarray(kv), np.asarray(rdot),
        np.asarray(zdot), np.asarray(rddot)), dtype=np.float64)


def feedback_linearizing_torque(q: ArrayLike, ydot: ArrayLike, v_cmd: ArrayLike,
                                params: DeltaParams, inertia_mode: InertiaMode = 'projected',
                                law: LawMode = 'approximate',
                                dgdy: FloatArray | None = None) -> FloatArray:
    """Return u (3,) N m: u = M_y Jc^-1 v + D1 (eq. 23), or the exact law with a, Jc_dot y_dot.

    The gravity compensation tau_u of eq. 15 is not included.
    """
    check_mode(law, LAW_MODES, 'law')
    qa = _vec(q, 9, 'q')
    yd = _vec(ydot, 3, 'ydot')
    g = kin.implicit_jacobian(qa, params) if dgdy is None else dgdy
    jc = kin.control_jacobian(qa, params, g)
    m_y = reduced_inertia(qa, params, inertia_mode, g)
    v = _vec(v_cmd, 3, 'v_cmd')
    if law == 'approximate':
        return np.asarray(m_y @ np.linalg.solve(jc, v) + params.d1 * yd, dtype=np.float64)
    a, jcdot_ydot = higher_order_terms(qa, yd, params, inertia_mode, g)
    return np.asarray(m_y @ np.linalg.solve(jc, v - jcdot_ydot) + a, dtype=np.float64)


def saturate(tau: ArrayLike, limit: float) -> tuple[FloatArray, BoolArray]:
    """Clamp each servo torque to [-limit, limit] (N m); return (clamped, which clamped)."""
    t = _vec(tau, 3, 'tau')
    clamped = np.clip(t, -limit, limit)
    return clamped, np.abs(t) > limit


class TactileFilter:
    """First-order low-pass of the finger forces and the k_star outer loop (section 3).

    See the module docstring for the finger sign convention.
    """

    def __init__(self, k_star: float = 0.0, ks: float = KS_DEFAULT) -> None:
        """Use gain k_star (m s^-2 per N, i.e. 1/kg) and bandwidth ks (rad/s)."""
        self.k_star = check_nonneg(k_star, 'k_star')
        if not (math.isfinite(ks) and ks > 0.0):
            raise ParameterError('ks', ks, 'must be finite and > 0')
        self.ks = float(ks)
        self.f1 = 0.0
        """Filtered force of finger 1, the -x finger (N)."""
        self.f2 = 0.0
        """Filtered force of finger 2, the +x finger (N)."""

    def reset(self) -> None:
        """Zero the filter state."""
        self.f1 = self.f2 = 0.0

    def update(self, f1: float, f2: float, dt: float) -> float:
        """Filter one sample held for dt (s); return the correction added to v1 (m/s^2).

        The correction is -k_star (f1_filtered - f2_filtered) (exact discretisation of
        ks / (s + ks) for inputs held constant over dt).
        """
        self.f1, self.f2, dv1 = rules.tactile_step(self.f1, self.f2, float(f1), float(f2),
                                                   self.ks, self.k_star, dt)
        return dv1


def check_nonneg(value: float, name: str) -> float:
    """Return value as float, or raise ParameterError if it is not finite and >= 0."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(name, value, 'must be a real number')
    if not (math.isfinite(value) and value >= 0.0):
        raise ParameterError(name, value, 'must be finite and >= 0')
    return float(value)


class GainRamp:
    """Bumpless gain change: kp, kv move linearly from their values at t0 to the target."""

    def __init__(self, kp: ArrayLike, kv: ArrayLike) -> None:
        """Start at constant gains kp (1/s^2) and kv (1/s), per axis or scalar."""
        self.kp_from = as_gains(kp, 'kp')
        self.kv_from = as_gains(kv, 'kv')
        self.kp_to = self.kp_from.copy()
        self.kv_to = self.kv_from.copy()
        self.t0 = 0.0
        self.duration = 0.0

    def weight(self, t: float) -> float:
        """Return the ramp progress in [0, 1] at time t (s)."""
        return rules.ramp_weight(t, self.t0, self.duration)

    def evaluate(self, t: float) -> tuple[FloatArray, FloatArray]:
        """Return (kp, kv) at time t (s)."""
        w = self.weight(t)
        if w >= 1.0:        # rules.ramp_gain, without copying the targets
            return self.kp_to, self.kv_to
        return (rules.lerp(self.kp_from, self.kp_to, w),
                rules.lerp(self.kv_from, self.kv_to, w))

    def set_target(self, kp: ArrayLike, kv: ArrayLike, t: float, ramp_time: float = 0.0,
                   start: tuple[FloatArray, FloatArray] | None = None) -> None:
        """Ramp from the gains in force at t (or from start) to (kp, kv) over ramp_time (s)."""
        kp_new, kv_new = as_gains(kp, 'kp'), as_gains(kv, 'kv')
        duration = check_nonneg(ramp_time, 'ramp_time')
        kp_now, kv_now = self.evaluate(t) if start is None else start
        self.kp_from, self.kv_from = kp_now.copy(), kv_now.copy()
        self.kp_to, self.kv_to = kp_new, kv_new
        self.t0 = float(t)
        self.duration = duration


class GainSchedule:
    """Gains as a function of the height above the board, d = board_z - z3 (m, z down).

    A table of heights (ascending) with per-axis kp, kv rows; between rows the gains
    interpolate linearly, or with a C1 smoothstep when smooth is True; outside the table
    they are held at the end rows. Paper section 4: gains are reduced near the board.
    """

    def __init__(self, board_z: float, heights: Sequence[float], kp: ArrayLike, kv: ArrayLike,
                 smooth: bool = False) -> None:
        """Build from board_z (m), heights (n,) (m), kp (n, 3) and kv (n, 3)."""
        if not math.isfinite(board_z):
            raise ParameterError('board_z', board_z, 'must be finite')
        h = np.asarray(heights, dtype=np.float64)
        if h.ndim != 1 or h.size < 1 or not np.all(np.isfinite(h)):
            raise ParameterError('heights', heights, 'must be a non-empty finite 1-D sequence')
        if np.any(np.diff(h) <= 0.0):
            raise ParameterError('heights', h.tolist(), 'must be strictly increasing')
        kp_tab = np.asarray(kp, dtype=np.float64).reshape(h.size, -1)
        kv_tab = np.asarray(kv, dtype=np.float64).reshape(h.size, -1)
        self.kp = np.stack([as_gains(row, 'kp') for row in kp_tab])
        self.kv = np.stack([as_gains(row, 'kv') for row in kv_tab])
        self.board_z = float(board_z)
        self.heights = h
        self.smooth = bool(smooth)
        self._hlist = h.tolist()

    @classmethod
    def near_far(cls, board_z: float, near_kp: ArrayLike, near_kv: ArrayLike,
                 far_kp: ArrayLike, far_kv: ArrayLike, near_height: float,
                 far_height: float) -> GainSchedule:
        """Blend smoothly from 'near' gains (at or below near_height) to 'far' gains."""
        return cls(board_z, [near_height, far_height],
                   np.stack([as_gains(near_kp, 'near_kp'), as_gains(far_kp, 'far_kp')]),
                   np.stack([as_gains(near_kv, 'near_kv'), as_gains(far_kv, 'far_kv')]),
                   smooth=True)

    def height(self, z3: float) -> float:
        """Return the height of the gripper above the board (m) for z3 (delta_base, z down)."""
        return self.board_z - float(z3)

    def evaluate_height(self, height: float) -> tuple[FloatArray, FloatArray]:
        """Return (kp, kv) (3,) at a height above the board (m)."""
        i, s = rules.schedule_segment(self._hlist, height, self.smooth)
        if s == 0.0:
            return self.kp[i].copy(), self.kv[i].copy()
        return (rules.lerp(self.kp[i], self.kp[i + 1], s),
                rules.lerp(self.kv[i], self.kv[i + 1], s))

    def evaluate(self, z3: float) -> tuple[FloatArray, FloatArray]:
        """Return (kp, kv) (3,) for the gripper height z3 (m, delta_base, z down)."""
        return self.evaluate_height(self.height(z3))


@dataclasses.dataclass
class ControlStepResult:
    """Outputs and diagnostics of one control sample (SI units, delta_base, z down)."""

    tau: FloatArray
    """Servo torque command after saturation (3,), N m."""
    tau_unsat: FloatArray
    """Servo torque before saturation, u + tau_u (3,), N m."""
    u: FloatArray
    """Feedback-linearizing part u (3,), N m (eq. 23)."""
    tau_u: FloatArray
    """Gravity compensation tau_u (3,), N m (eq. 15)."""
    saturated: BoolArray
    """Per-servo flag: the torque was clamped (3,)."""
    q: FloatArray
    """Full configuration from forward kinematics (9,), rad."""
    dgdy: FloatArray
    """dg/dy at q (6, 3) (eq. 14); the tangent predictor of the next sample."""
    z: FloatArray
    """Gripper position (3,), m."""
    zdot: FloatArray
    """Gripper velocity Jc y_dot (3,), m/s."""
    error: FloatArray
    """Tracking error r - z (3,), m."""
    v_cmd: FloatArray
    """Commanded task acceleration v (3,), m/s^2 (eq. 21, tactile term included)."""
    kp: FloatArray
    """Position gains used (3,), 1/s^2."""
    kv: FloatArray
    """Velocity gains used (3,), 1/s."""
    iterations: int
    """Newton iterations of the forward kinematics."""


def control_step(y: ArrayLike, ydot: ArrayLike, q_prev: ArrayLike, r: ArrayLike,
                 rdot: ArrayLike, rddot: ArrayLike, kp: ArrayLike, kv: ArrayLike,
                 params: DeltaParams, *, dgdy_prev: FloatArray | None = None,
                 v_tactile: ArrayLike | None = None, inertia_mode: InertiaMode = 'projected',
                 law: LawMode = 'approximate', tau_limit: float | None = None,
                 fk_tol: float = CONTROL_FK_TOL, fk_max_iter: int = CONTROL_FK_MAX_ITER,
                 rcond_min: float = kin.FK_RCOND_MIN, schedule: GainSchedule | None = None,
                 ramp_weight: float = 1.0) -> ControlStepResult:
    """Compute one sample of the task-space impedance controller (Fig. 3, eqs. 7-23).

    Args:
        y: measured servo angles (3,), rad.
        ydot: measured servo velocities (3,), rad/s.
        q_prev: configuration of the previous sample (9,): the Newton warm start.
        r, rdot, rddot: task-space reference and its derivatives (3,), m, m/s, m/s^2.
        kp, kv: per-axis gains (3,), 1/s^2 and 1/s; with a schedule, the gains the
            ramp starts from.
        params: robot parameters.
        dgdy_prev: dg/dy of the previous sample: enables the tangent predictor.
        v_tactile: term added to v (3,), m/s^2 (the tactile outer loop).
        inertia_mode: 'projected' (T^T M T) or 'paper' (eq. 19 literal).
        law: 'approximate' (eq. 23) or 'exact' (with a and Jc_dot y_dot).
        tau_limit: per-servo torque clamp (N m), default params.tau_peak.
        fk_tol, fk_max_iter, rcond_min: forward kinematics settings.
        schedule: gain schedule evaluated at this sample's z3; the gains used are
            kp + ramp_weight (kp_schedule - kp) (and likewise kv).
        ramp_weight: progress in [0, 1] of the ramp onto the schedule.

    Raises:
        ForwardKinematicsError: the pose could not be trusted (no torque is computed).

    """
    check_mode(inertia_mode, INERTIA_MODES, 'inertia_mode')
    check_mode(law, LAW_MODES, 'law')
    ya = _vec(y, 3, 'y')
    yd = _vec(ydot, 3, 'ydot')
    qp = _vec(q_prev, 9, 'q_prev')
    x0 = qp[kin.X_INDEX] if dgdy_prev is None else kin.tangent_predictor(qp, ya, params,
                                                                           dgdy_prev)
    q, iterations = kin.forward_kinematics(ya, params, x0, fk_tol, fk_max_iter,
                                           rcond_min=rcond_min)
    g = kin.implicit_jacobian(q, params, rcond_min)
    jc = kin.control_jacobian(q, params, g)
    z = kin.end_effector_position(q, params)
    zdot = jc @ yd
    kp_a, kv_a = np.asarray(kp, dtype=np.float64), np.asarray(kv, dtype=np.float64)
    if schedule is not None:
        kp_s, kv_s = schedule.evaluate(float(z[2]))
        kp_a = rules.lerp(kp_a, kp_s, ramp_weight)
        kv_a = rules.lerp(kv_a, kv_s, ramp_weight)
    v_cmd = task_space_law(z, zdot, r, rdot, rddot, kp_a, kv_a)
    if v_tactile is not None:
        v_cmd = v_cmd + _vec(v_tactile, 3, 'v_tactile')
    tau_u = gravity_compensation(q, params)
    u = feedback_linearizing_torque(q, yd, v_cmd, params, inertia_mode, law, g)
    limit = params.tau_peak if tau_limit is None else float(tau_limit)
    tau_unsat = u + tau_u
    tau, saturated = saturate(tau_unsat, limit)
    return ControlStepResult(
        tau=tau, tau_unsat=tau_unsat, u=u, tau_u=tau_u, saturated=saturated, q=q, dgdy=g,
        z=z, zdot=zdot, error=np.asarray(r, dtype=np.float64) - z, v_cmd=v_cmd,
        kp=np.array(kp_a, dtype=np.float64), kv=np.array(kv_a, dtype=np.float64),
        iterations=iterations)


class ControllerCore:
    """Stateful controller: one call of step() per sample (warm starts, filter, gain ramp).

    Time is an argument (s), never read from a clock. Select the numba path with
    backend='fast' (falls back to 'reference' with a warning when numba is missing); call
    delta_control.fast.warm_up() at start-up so that the first sample does not pay the
    numba compilation (about 10-15 s cold, under 0.5 s from the NUMBA_CACHE_DIR cache).
    If forward kinematics fails, step() raises ForwardKinematicsError and keeps the state
    of the last good sample.
    """

    def __init__(self, params: DeltaParams | None = None, *, backend: Backend = 'fast',
                 inertia_mode: InertiaMode = 'projected', law: LawMode = 'approximate',
                 kp: ArrayLike = 400.0, kv: ArrayLike = 40.0, k_star: float = 0.0,
                 ks: float = KS_DEFAULT, tau_limit: float | None = None,
                 fk_tol: float = CONTROL_FK_TOL, fk_max_iter: int = CONTROL_FK_MAX_ITER,
                 tangent_predictor: bool = True, rcond_min: float = kin.FK_RCOND_MIN,
                 dt_nominal: float = 1.0 / CONTROL_RATE_HZ) -> None:
        """Configure the controller; call reset() with the initial pose before step()."""
        self.params = DeltaParams() if params is None else params
        check_mode(backend, BACKENDS, 'backend')
        check_mode(inertia_mode, INERTIA_MODES, 'inertia_mode')
        check_mode(law, LAW_MODES, 'law')
        self.inertia_mode: InertiaMode = inertia_mode
        self.law: LawMode = law
        self.tau_limit = self.params.tau_peak if tau_limit is None else check_nonneg(
            tau_limit, 'tau_limit')
        if not (fk_tol > 0.0 and math.isfinite(fk_tol)):
            raise ParameterError('fk_tol', fk_tol, 'must be finite and > 0')
        if fk_max_iter < 1:
            raise ParameterError('fk_max_iter', fk_max_iter, 'must be >= 1')
        self.fk_tol = float(fk_tol)
        self.fk_max_iter = int(fk_max_iter)
        self.rcond_min = float(rcond_min)
        self.tangent_predictor = bool(tangent_predictor)
        self.dt_nominal = check_nonneg(dt_nominal, 'dt_nominal')
        self.tactile = TactileFilter(k_star, ks)
        self.ramp = GainRamp(kp, kv)
        self.schedule: GainSchedule | None = None
        self.backend: Backend = backend
        self._fast = None
        if backend == 'fast':
            from delta_control import fast
            if fast.AVAILABLE:
                self._fast = fast.FastController(self)
            else:
                _LOG.warning('numba is not importable: ControllerCore uses the reference '
                             'backend (about 20x slower)')
                self.backend = 'reference'
        self._q_prev = kin.inverse_kinematics(kin.HOME_POSITION, self.params)
        self._dgdy_prev: FloatArray | None = None
        self._t_prev: float | None = None
        self.last: ControlStepResult | None = None
        """Result of the latest sample."""

    def reset(self, q: ArrayLike | None = None, z: ArrayLike | None = None) -> None:
        """Restart from a known configuration q (9,) or gripper position z (3,)."""
        if q is not None:
            self._q_prev = _vec(q, 9, 'q').copy()
        elif z is not None:
            self._q_prev = kin.inverse_kinematics(z, self.params)
        else:
            self._q_prev = kin.inverse_kinematics(kin.HOME_POSITION, self.params)
        self._dgdy_prev = None
        self._t_prev = None
        self.tactile.reset()
        self.last = None

    @property
    def k_star(self) -> float:
        """Tactile outer-loop gain k_star (1/kg)."""
        return self.tactile.k_star

    def set_k_star(self, k_star: float) -> None:
        """Change the tactile gain k_star (1/kg)."""
        self.tactile.k_star = check_nonneg(k_star, 'k_star')

    def gains_in_force(self, t: float) -> tuple[FloatArray, FloatArray]:
        """Return the gains of the latest sample, or the ramp's value at t before any."""
        if self.last is not None:
            return self.last.kp.copy(), self.last.kv.copy()
        return self.ramp.evaluate(t)

    def set_gains(self, kp: ArrayLike, kv: ArrayLike, t: float, ramp_time: float = 0.0) -> None:
        """Ramp to fixed gains over ramp_time (s) starting at t; this ends any schedule."""
        start = self.gains_in_force(t)
        self.schedule = None
        self.ramp.set_target(kp, kv, t, ramp_time, start)

    def hold_gains(self, kp: FloatArray, kv: FloatArray) -> None:
        """Use these gains from now on, without a ramp; this ends any schedule.

        For values checked once beforehand (a trajectory's gain profile, finite and >= 0):
        the per-sample twin of set_gains(kp, kv, t, 0.0), without its validation.
        """
        self.schedule = None
        ramp = self.ramp
        ramp.kp_from = ramp.kp_to = kp
        ramp.kv_from = ramp.kv_to = kv
        ramp.duration = 0.0

    def set_schedule(self, schedule: GainSchedule | None, t: float,
                     ramp_time: float = 0.0) -> None:
        """Follow a height schedule, blending onto it over ramp_time (s) from t."""
        start = self.gains_in_force(t)
        if schedule is None:
            self.schedule = None
            self.ramp.set_target(start[0], start[1], t, 0.0, start)
            return
        self.schedule = schedule
        self.ramp.set_target(start[0], start[1], t, ramp_time, start)

    def step(self, t: float, y: ArrayLike, ydot: ArrayLike, r: ArrayLike, rdot: ArrayLike,
             rddot: ArrayLike, f1: float = 0.0, f2: float = 0.0) -> ControlStepResult:
        """Compute the torque for the sample taken at time t (s); see control_step."""
        dt = self.dt_nominal if self._t_prev is None else t - self._t_prev
        dv1 = self.tactile.update(f1, f2, dt)
        if self.schedule is None:
            kp, kv = self.ramp.evaluate(t)
            w = 1.0
        else:
            kp, kv = self.ramp.kp_from, self.ramp.kv_from
            w = self.ramp.weight(t)
        if self._fast is not None:
            res = self._fast.step(y, ydot, r, rdot, rddot, kp, kv, dv1, w)
        else:
            res = control_step(
                y, ydot, self._q_prev, r, rdot, rddot, kp, kv, self.params,
                dgdy_prev=self._dgdy_prev if self.tangent_predictor else None,
                v_tactile=(dv1, 0.0, 0.0), inertia_mode=self.inertia_mode, law=self.law,
                tau_limit=self.tau_limit, fk_tol=self.fk_tol, fk_max_iter=self.fk_max_iter,
                rcond_min=self.rcond_min, schedule=self.schedule, ramp_weight=w)
        self._q_prev = res.q
        self._dgdy_prev = res.dgdy
        self._t_prev = t
        self.last = res
        return res

    @property
    def q_prev(self) -> FloatArray:
        """Configuration of the latest sample (the next warm start), rad."""
        return self._q_prev

    @property
    def dgdy_prev(self) -> FloatArray | None:
        """dg/dy of the latest sample (the next tangent predictor)."""
        return self._dgdy_prev

    @property
    def t_prev(self) -> float | None:
        """Time of the latest sample (s); None before the first since reset()."""
        return self._t_prev

    def restore(self, q_prev: FloatArray, dgdy_prev: FloatArray | None,
                t_prev: float | None) -> None:
        """Continue from a saved sample: its configuration, dg/dy and time (loop.LoopRecord)."""
        self._q_prev = q_prev
        self._dgdy_prev = dgdy_prev
        self._t_prev = t_prev
