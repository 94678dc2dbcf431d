"""Constrained dynamics of the delta robot: M, C, D, G, B and the Baumgarte DAE (paper eq. 2).

State conventions: the configuration is q (9,) ordered (q11, q12, q13, q21, ..., q33) and
the velocity v = q_dot (9,) in the same order (rad, rad/s). A consistent state satisfies
h(q) = 0 and H(q) v = 0; build one with ``q = inverse_kinematics(z)`` and
``v = velocity_map(q) @ y_dot``. The DAE has the 18 differential variables (q, v) and the 6
algebraic multipliers lambda (N, the constraint forces at the platform). Torques are in
N m, forces in N, positions in m in frame delta_base with z pointing DOWN.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from delta_control.errors import ConstraintViolationError, SingularityError
from delta_control.kinematics import as_vector as _vec
from delta_control.kinematics import constraint, constraint_jacobian, hdot_v, rcond_1
from delta_control.model import DeltaParams

FloatArray = NDArray[np.float64]

DAE_RCOND_MIN = 1e-8
"""Smallest accepted reciprocal 1-norm condition of H H^T (H loses rank at the edge)."""

_B = np.zeros((9, 3))
_B[0, 0] = _B[3, 1] = _B[6, 2] = 1.0
_B.setflags(write=False)


def mass_matrix_arm(q_arm: ArrayLike, params: DeltaParams) -> FloatArray:
    """Return the 3x3 inertia matrix M_arm of one unconstrained arm (docs/model.md)."""
    q1, q2, q3 = (float(a) for a in _vec(q_arm, 3, 'q_arm'))
    s1, c1, s2, c2, s3, c3 = (math.sin(q1), math.cos(q1), math.sin(q2), math.cos(q2),
                              math.sin(q3), math.cos(q3))
    a, b, g = params.alpha, params.beta, params.gamma
    f = s1 * s2 + c1 * c2 * c3
    e = -c1 * s2 * s3
    return np.array([[a, b * f, b * e], [b * f, g, 0.0], [b * e, 0.0, g * s2 * s2]])


def mass_matrix(q: ArrayLike, params: DeltaParams) -> FloatArray:
    """Return M(q) (9, 9), block diagonal in the three arms (paper eq. 2b)."""
    qa = _vec(q, 9, 'q')
    m = np.zeros((9, 9))
    for i in range(3):
        m[3 * i:3 * i + 3, 3 * i:3 * i + 3] = mass_matrix_arm(qa[3 * i:3 * i + 3], params)
    return m


def coriolis_arm(q_arm: ArrayLike, v_arm: ArrayLike, params: DeltaParams) -> FloatArray:
    """Return the Coriolis and centripetal torque C_arm(q, v) (3,) of one arm."""
    q1, q2, q3 = (float(a) for a in _vec(q_arm, 3, 'q_arm'))
    w1, w2, w3 = (float(a) for a in _vec(v_arm, 3, 'v_arm'))
    s1, c1, s2, c2, s3, c3 = (math.sin(q1), math.cos(q1), math.sin(q2), math.cos(q2),
                              math.sin(q3), math.cos(q3))
    b, g = params.beta, params.gamma
    return np.array([
        b * ((s1 * c2 - c1 * s2 * c3) * w2 * w2 - 2.0 * c1 * c2 * s3 * w2 * w3
             - c1 * s2 * c3 * w3 * w3),
        b * (c1 * s2 - s1 * c2 * c3) * w1 * w1 - g * s2 * c2 * w3 * w3,
        b * s1 * s2 * s3 * w1 * w1 + 2.0 * g * s2 * c2 * w2 * w3,
    ])


def coriolis(q: ArrayLike, v: ArrayLike, params: DeltaParams) -> FloatArray:
    """Return C(q, v) (9,), the stacked Coriolis and centripetal torques (paper eq. 2b)."""
    qa, va = _vec(q, 9, 'q'), _vec(v, 9, 'v')
    return np.concatenate([coriolis_arm(qa[3 * i:3 * i + 3], va[3 * i:3 * i + 3], params)
                           for i in range(3)])


def gravity(q: ArrayLike, params: DeltaParams) -> FloatArray:
    """Return G(q) = dV/dq (9,), the stacked gravity torques (z down) (paper eq. 2b)."""
    qa = _vec(q, 9, 'q')
    out = np.empty(9)
    k1, k2 = params.kappa1, params.kappa2
    for i in range(3):
        q1, q2, q3 = qa[3 * i:3 * i + 3]
        out[3 * i] = -k1 * math.cos(q1)
        out[3 * i + 1] = -k2 * math.cos(q2) * math.cos(q3)
        out[3 * i + 2] = k2 * math.sin(q2) * math.sin(q3)
    return out


def damping(v: ArrayLike, params: DeltaParams) -> FloatArray:
    """Return the viscous damping torque D(v) = diag(d1, d2, d3, ...) v (9,)."""
    va = _vec(v, 9, 'v')
    return va * np.tile([params.d1, params.d2, params.d3], 3)


def input_matrix() -> FloatArray:
    """Return B (9, 3): servo i drives q_i1 (paper eq. 2b)."""
    return _B.copy()


def kinetic_energy(q: ArrayLike, v: ArrayLike, params: DeltaParams) -> float:
    """Return the kinetic energy 1/2 v^T M(q) v (J)."""
    va = _vec(v, 9, 'v')
    return 0.5 * float(va @ mass_matrix(q, params) @ va)


def potential_energy(q: ArrayLike, params: DeltaParams) -> float:
    """Return the gravity potential (J), zero with every mass in the plane z = 0.

    Per arm V = -kappa1 s1 - kappa2 s2 c3 - g m3 l4 (z down, so V = -g sum m z).
    """
    qa = _vec(q, 9, 'q')
    total = 0.0
    for i in range(3):
        q1, q2, q3 = qa[3 * i:3 * i + 3]
        total += (-params.kappa1 * math.sin(q1) - params.kappa2 * math.sin(q2) * math.cos(q3)
                  - params.g * params.m3 * params.l4)
    return total


def total_energy(q: ArrayLike, v: ArrayLike, params: DeltaParams) -> float:
    """Return kinetic plus potential energy (J)."""
    return kinetic_energy(q, v, params) + potential_energy(q, params)


def constraint_rcond(q: ArrayLike, params: DeltaParams) -> float:
    """Return the reciprocal 1-norm condition number of H H^T (0 when H loses rank)."""
    h = constraint_jacobian(q, params)
    return rcond_1(h @ h.T)


def dae_acceleration(q: ArrayLike, v: ArrayLike, u: ArrayLike, params: DeltaParams,
                     tau_u: ArrayLike | None = None, tau_v: ArrayLike | None = None, *,
                     rcond_min: float = DAE_RCOND_MIN) -> tuple[FloatArray, FloatArray]:
    """Solve the Baumgarte-stabilised index-1 DAE (paper eq. 2) for (v_dot (9,), lambda (6,)).

    Solves the KKT system [M, -H^T; H, 0] [v_dot; lambda] =
    [F; -(H_dot v + a1 H v + a0 h)] with F = B (u + tau_u) + tau_v - C - D - G.

    Args:
        q: configuration (9,), rad.
        v: joint velocity (9,), rad/s.
        u: servo control torques (3,), N m.
        params: robot parameters.
        tau_u: matched disturbance torques on the servos (3,), N m (default 0).
        tau_v: virtual disturbance torques (9,), N m, e.g. J_v^T f (default 0).
        rcond_min: smallest accepted rcond(H H^T); below it SingularityError is raised.

    """
    qa, va = _vec(q, 9, 'q'), _vec(v, 9, 'v')
    ua = _vec(u, 3, 'u')
    rc = constraint_rcond(qa, params)
    if not rc >= rcond_min:
        raise SingularityError(
            f'constraint Jacobian H lost rank at q={np.round(qa, 6).tolist()} rad: '
            f'rcond(H H^T)={rc:.3e} < {rcond_min:.1e} (workspace edge)', rc)
    servo = ua if tau_u is None else ua + _vec(tau_u, 3, 'tau_u')
    force = _B @ servo - coriolis(qa, va, params) - damping(va, params) - gravity(qa, params)
    if tau_v is not None:
        force = force + _vec(tau_v, 9, 'tau_v')
    h = constraint_jacobian(qa, params)
    kkt = np.zeros((15, 15))
    kkt[:9, :9] = mass_matrix(qa, params)
    kkt[:9, 9:] = -h.T
    kkt[9:, :9] = h
    rhs = np.concatenate([force, -(hdot_v(qa, va, params) + params.a1 * (h @ va)
                                   + params.a0 * constraint(qa, params))])
    sol = np.linalg.solve(kkt, rhs)
    return sol[:9].copy(), sol[9:].copy()


def rk4_step(q: ArrayLike, v: ArrayLike, dt: float, u: ArrayLike, tau_v: ArrayLike | None,
             params: DeltaParams, tau_u: ArrayLike | None = None) -> tuple[FloatArray, FloatArray]:
    """Advance (q, v) by one classical Runge-Kutta step of dt (s) of the DAE (paper eq. 2).

    u (3,), tau_u (3,) and tau_v (9,) are held constant over the step (zero-order hold).
    """
    qa, va = _vec(q, 9, 'q'), _vec(v, 9, 'v')
    k1q = va
    k1v = dae_acceleration(qa, va, u, params, tau_u, tau_v)[0]
    k2q = va + 0.5 * dt * k1v
    k2v = dae_acceleration(qa + 0.5 * dt * k1q, k2q, u, params, tau_u, tau_v)[0]
    k3q = va + 0.5 * dt * k2v
    k3v = dae_acceleration(qa + 0.5 * dt * k2q, k3q, u, params, tau_u, tau_v)[0]
    k4q = va + dt * k3v
    k4v = dae_acceleration(qa + dt * k3q, k4q, u, params, tau_u, tau_v)[0]
    q_new = qa + dt / 6.0 * (k1q + 2.0 * k2q + 2.0 * k3q + k4q)
    v_new = va + dt / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
    return q_new, v_new


def constraint_violation(q: ArrayLike, v: ArrayLike, params: DeltaParams) -> tuple[float, float]:
    """Return (|h(q)|_inf in m, |H(q) v|_inf in m/s)."""
    qa, va = _vec(q, 9, 'q'), _vec(v, 9, 'v')
    return (float(np.max(np.abs(constraint(qa, params)))),
            float(np.max(np.abs(constraint_jacobian(qa, params) @ va))))


class ConstraintMonitor:
    """Track the closure-constraint drift of a simulation and stop it past a limit."""

    def __init__(self, params: DeltaParams, limit: float = 1e-6) -> None:
        """Watch |h|_inf against limit (m)."""
        if not limit > 0.0:
            raise ValueError(f'limit must be > 0, got {limit}')
        self.params = params
        self.limit = float(limit)
        self.max_h = 0.0
        """Largest |h|_inf seen (m)."""
        self.max_hdot = 0.0
        """Largest |H v|_inf seen (m/s)."""
        self.samples = 0
        """Number of states checked."""

    def check(self, q: ArrayLike, v: ArrayLike) -> float:
        """Record the state's drift; return |h|_inf or raise ConstraintViolationError."""
        h_norm, hdot_norm = constraint_violation(q, v, self.params)
        self.samples += 1
        self.max_h = max(self.max_h, h_norm)
        self.max_hdot = max(self.max_hdot, hdot_norm)
        if not h_norm <= self.limit:
            raise ConstraintViolationError(h_norm, hdot_norm, self.limit)
        return h_norm
