"""Kinematics of the delta robot: closure constraint, IK, Newton FK and Jacobians (paper 2)."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from delta_control.errors import (
    ForwardKinematicsError,
    ForwardKinematicsSingularityError,
    SingularityError,
    UnreachableError,
)
from delta_control.model import DeltaParams

FloatArray = NDArray[np.float64]

Y_INDEX = np.array([0, 3, 6])
"""Positions of the measured servo angles y = (q11, q21, q31) in q (paper eq. 4)."""
X_INDEX = np.array([1, 2, 4, 5, 7, 8])
"""Positions of the unmeasured joint angles x = (q12, q13, q22, q23, q32, q33) (eq. 5)."""

HOME_POSITION = np.array([0.0, 0.0, 0.45])
"""Home position of the gripper centre (m, delta_base, z down)."""


def rot_z(angle: float) -> FloatArray:
    """Return the rotation matrix about the z axis of delta_base."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


R2 = rot_z(-2.0 * math.pi / 3.0)
"""Rotation of arm 2, Rz(-2 pi / 3)."""
R3 = rot_z(2.0 * math.pi / 3.0)
"""Rotation of arm 3, Rz(2 pi / 3)."""
ARM_ROTATIONS = np.stack([np.eye(3), R2, R3])
"""(3, 3, 3) stack of R1 = I, R2, R3."""

FK_TOL = 1e-12
"""Default forward-kinematics tolerance on |h|_inf (m)."""
FK_MAX_ITER = 20
"""Default forward-kinematics iteration cap."""
FK_RCOND_MIN = 1e-4
"""Smallest accepted reciprocal 1-norm condition number of dh/dx."""
ASSEMBLY_SIGN = -1.0
"""Sign of det[R1 d1, R2 d2, R3 d3] (distal rod directions) in the working assembly mode."""


def as_vector(value: ArrayLike, size: int, name: str) -> FloatArray:
    """Convert to a float vector of the given size, or raise ValueError naming it.

    The one argument check of the math modules (kinematics, dynamics, control).
    """
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (size,):
        raise ValueError(f'{name} must have shape ({size},), got {arr.shape}')
    return arr


def split_xy(q: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Split q (9,) into x (6,) unmeasured and y (3,) servo angles (paper eqs. 4-5)."""
    qa = np.asarray(q, dtype=np.float64)
    return qa[X_INDEX].copy(), qa[Y_INDEX].copy()


def join_xy(x: ArrayLike, y: ArrayLike) -> FloatArray:
    """Assemble q (9,) from x (6,) and y (3,)."""
    q = np.empty(9)
    q[X_INDEX] = x
    q[Y_INDEX] = y
    return q


def psi(q_arm: ArrayLike, params: DeltaParams) -> FloatArray:
    """Return psi of q_i (3,), the gripper centre in arm i's own frame (paper eq. 1)."""
    q1, q2, q3 = (float(a) for a in np.asarray(q_arm, dtype=np.float64))
    s1, c1, s2, c2, s3, c3 = (math.sin(q1), math.cos(q1), math.sin(q2), math.cos(q2),
                              math.sin(q3), math.cos(q3))
    p = params
    return np.array([p.l2 * s2 * s3,
                     p.l0 - p.l3 + p.l1 * c1 + p.l2 * c2,
                     p.l4 + p.l1 * s1 + p.l2 * s2 * c3])


def psi_jacobian(q_arm: ArrayLike, params: DeltaParams) -> FloatArray:
    """Return J_psi = d psi / d q_i (3, 3) in arm i's frame."""
    q1, q2, q3 = (float(a) for a in np.asarray(q_arm, dtype=np.float64))
    s1, c1, s2, c2, s3, c3 = (math.sin(q1), math.cos(q1), math.sin(q2), math.cos(q2),
                              math.sin(q3), math.cos(q3))
    l1, l2 = params.l1, params.l2
    return np.array([[0.0, l2 * c2 * s3, l2 * s2 * c3],
                     [-l1 * s1, -l2 * s2, 0.0],
                     [l1 * c1, l2 * c2 * c3, -l2 * s2 * s3]])


def psi_bias(q_arm: ArrayLike, v_arm: ArrayLike, params: DeltaParams) -> FloatArray:
    """Return b = d^2 psi/dt^2 at zero joint acceleration (3,), arm i's frame."""
    q1, q2, q3 = (float(a) for a in np.asarray(q_arm, dtype=np.float64))
    w1, w2, w3 = (float(a) for a in np.asarray(v_arm, dtype=np.float64))
    s1, c1, s2, c2, s3, c3 = (math.sin(q1), math.cos(q1), math.sin(q2), math.cos(q2),
                              math.sin(q3), math.cos(q3))
    l1, l2 = params.l1, params.l2
    w23 = w2 * w2 + w3 * w3
    return np.array([l2 * (-s2 * s3 * w23 + 2.0 * c2 * c3 * w2 * w3),
                     -l1 * c1 * w1 * w1 - l2 * c2 * w2 * w2,
                     -l1 * s1 * w1 * w1 - l2 * (s2 * c3 * w23 + 2.0 * c2 * s3 * w2 * w3)])


def arm_positions(q: ArrayLike, params: DeltaParams) -> FloatArray:
    """Return (3, 3) rows psi_1, psi_2 = R2 psi(q2), psi_3 = R3 psi(q3) in delta_base."""
    qa = as_vector(q, 9, 'q')
    return np.stack([ARM_ROTATIONS[i] @ psi(qa[3 * i:3 * i + 3], params) for i in range(3)])


def end_effector_position(q: ArrayLike, params: DeltaParams) -> FloatArray:
    """Return z = psi(q1) (3,), gripper centre in delta_base, z down (paper eq. 1)."""
    qa = as_vector(q, 9, 'q')
    return psi(qa[0:3], params)


def constraint(q: ArrayLike, params: DeltaParams) -> FloatArray:
    """Return the closure constraint h(q) = [psi1 - psi2; psi1 - psi3] (6,) (paper eq. 3)."""
    pos = arm_positions(q, params)
    return np.concatenate([pos[0] - pos[1], pos[0] - pos[2]])


def constraint_jacobian(q: ArrayLike, params: DeltaParams) -> FloatArray:
    """Return H(q) = dh/dq (6, 9), the Jacobian of paper eq. 3."""
    qa = as_vector(q, 9, 'q')
    j1 = psi_jacobian(qa[0:3], params)
    j2 = R2 @ psi_jacobian(qa[3:6], params)
    j3 = R3 @ psi_jacobian(qa[6:9], params)
    h = np.zeros((6, 9))
    h[0:3, 0:3] = j1
    h[3:6, 0:3] = j1
    h[0:3, 3:6] = -j2
    h[3:6, 6:9] = -j3
    return h


def hdot_v(q: ArrayLike, v: ArrayLike, params: DeltaParams) -> FloatArray:
    """Return dH/dt v (6,), the velocity-product term of the constraint acceleration."""
    qa = as_vector(q, 9, 'q')
    va = as_vector(v, 9, 'v')
    b1 = psi_bias(qa[0:3], va[0:3], params)
    b2 = R2 @ psi_bias(qa[3:6], va[3:6], params)
    b3 = R3 @ psi_bias(qa[6:9], va[6:9], params)
    return np.concatenate([b1 - b2, b1 - b3])


def virtual_jacobian(q: ArrayLike, params: DeltaParams) -> FloatArray:
    """Return the 3x9 virtual Jacobian J_v (paper eq. 9); tau_v = J_v^T f (eq. 10)."""
    qa = as_vector(q, 9, 'q')
    return np.hstack([ARM_ROTATIONS[i] @ psi_jacobian(qa[3 * i:3 * i + 3], params)
                      for i in range(3)]) / 3.0


def _rcond_from_inverse(a: FloatArray, inv: NDArray[np.floating[Any]]) -> FloatArray:
    """Return 1 / (|A|_1 |A^-1|_1) over a stack (..., n, n), 0 where it is not finite."""
    with np.errstate(all='ignore'):
        value = 1.0 / (np.abs(a).sum(axis=-2).max(axis=-1)
                       * np.abs(inv).sum(axis=-2).max(axis=-1))
    result: FloatArray = np.where(np.isfinite(value), value, 0.0)
    return result


def _inverse_and_rcond(a: FloatArray) -> tuple[NDArray[np.floating[Any]], FloatArray]:
    """Return the inverses (NaN where singular) and rcond_1 of a stack (..., n, n).

    One batched inverse for the whole stack; only when some matrix of it is exactly
    singular (LAPACK refuses the stack) are the matrices inverted one by one.
    """
    try:
        inv = np.linalg.inv(a)
        return inv, _rcond_from_inverse(a, inv)
    except np.linalg.LinAlgError:
        pass
    flat = a.reshape((-1,) + a.shape[-2:])
    inv = np.full(flat.shape, np.nan)
    rc = np.zeros(flat.shape[0])
    for i, m in enumerate(flat):
        try:
            inv[i] = np.linalg.inv(m)
        except np.linalg.LinAlgError:
            continue
        rc[i] = _rcond_from_inverse(m, inv[i])
    return inv.reshape(a.shape), rc.reshape(a.shape[:-2])


def rcond_1_many(a: ArrayLike) -> FloatArray:
    """Return the reciprocal 1-norm condition numbers of a stack (..., n, n), 0 if singular."""
    return _inverse_and_rcond(np.asarray(a, dtype=np.float64))[1]


def rcond_1(a: FloatArray) -> float:
    """Return the reciprocal 1-norm condition number 1 / (|A|_1 |A^-1|_1), 0 if singular."""
    return float(rcond_1_many(a))


def implicit_jacobian(q: ArrayLike, params: DeltaParams,
                      rcond_min: float = FK_RCOND_MIN) -> FloatArray:
    """Return dg/dy = -(dh/dx)^-1 dh/dy (6, 3) (paper eq. 14).

    Raises SingularityError if dh/dx is ill-conditioned (rcond below rcond_min).
    """
    h = constraint_jacobian(q, params)
    hx = h[:, X_INDEX]
    rc = rcond_1(hx)
    if rc < rcond_min:
        raise SingularityError(
            f'dh/dx is ill-conditioned at q={np.round(np.asarray(q), 6).tolist()} rad: '
            f'rcond={rc:.3e} < {rcond_min:.1e} (type-2 singularity)', rc)
    result = np.asarray(-np.linalg.solve(hx, h[:, Y_INDEX]), dtype=np.float64)
    return result


def velocity_map(q: ArrayLike, params: DeltaParams, dgdy: FloatArray | None = None) -> FloatArray:
    """Return T (9, 3) with q_dot = T y_dot on the constraint manifold (H T = 0)."""
    g = implicit_jacobian(q, params) if dgdy is None else dgdy
    t = np.zeros((9, 3))
    t[Y_INDEX, [0, 1, 2]] = 1.0
    t[X_INDEX, :] = g
    return t


def control_jacobian(q: ArrayLike, params: DeltaParams,
                     dgdy: FloatArray | None = None) -> FloatArray:
    """Return the 3x3 control Jacobian J_c = dz/dy (paper eqs. 13-14).

    Computed as J_c = J_psi(q1) T_1, with T_1 the arm-1 rows of the velocity map: the
    derivative of z = psi(q1) along the constraint manifold.
    """
    qa = as_vector(q, 9, 'q')
    t = velocity_map(qa, params, dgdy)
    result: FloatArray = psi_jacobian(qa[0:3], params) @ t[0:3, :]
    return result


def tangent_predictor(q_prev: ArrayLike, y: ArrayLike, params: DeltaParams,
                      dgdy: FloatArray | None = None) -> FloatArray:
    """Return the predicted x (6,) for new servo angles y: x_prev + dg/dy (y - y_prev)."""
    qa = as_vector(q_prev, 9, 'q_prev')
    g = implicit_jacobian(qa, params) if dgdy is None else dgdy
    x_prev, y_prev = split_xy(qa)
    result = np.asarray(x_prev + g @ (as_vector(y, 3, 'y') - y_prev), dtype=np.float64)
    return result


def assembly_determinant(q: ArrayLike) -> float:
    """Return det[R1 d1, R2 d2, R3 d3] of the unit distal rod directions d_i."""
    qa = as_vector(q, 9, 'q')
    cols = []
    for i in range(3):
        s2, c2 = math.sin(qa[3 * i + 1]), math.cos(qa[3 * i + 1])
        s3, c3 = math.sin(qa[3 * i + 2]), math.cos(qa[3 * i + 2])
        cols.append(ARM_ROTATIONS[i] @ np.array([s2 * s3, c2, s2 * c3]))
    return float(np.linalg.det(np.column_stack(cols)))


def _home_x(params: DeltaParams) -> FloatArray:
    """Return x at the home position, the cold-start guess of forward kinematics."""
    return split_xy(inverse_kinematics(HOME_POSITION, params))[0]


def forward_kinematics(y: ArrayLike, params: DeltaParams, x0: ArrayLike | None = None,
                       tol: float = FK_TOL, max_iter: int = FK_MAX_ITER, *,
                       tangent: bool = False,
                       rcond_min: float = FK_RCOND_MIN) -> tuple[FloatArray, int]:
    """Solve h(x, y) = 0 for x by Newton's method (paper eq. 7); return (q (9,), iterations).

    Args:
        y: servo angles (q11, q21, q31) in rad.
        params: robot parameters.
        x0: warm start: None (home pose), x (6,) or a full q (9,) of the previous sample.
        tol: convergence threshold on |h|_inf (m).
        max_iter: maximum number of Newton updates.
        tangent: with a full q as x0, first apply the tangent predictor
            x0 + dg/dy (y - y0) (costs one extra linear solve here).
        rcond_min: smallest accepted reciprocal condition of dh/dx at the solution.

    Raises:
        ForwardKinematicsError: no convergence within max_iter, a non-finite iterate, or a
            solution outside the joint chart 0 < q_i2 < pi, |q_i3| < pi/2 or in the other
            assembly mode.
        ForwardKinematicsSingularityError: dh/dx ill-conditioned (type-2 singularity).

    """
    ya = as_vector(y, 3, 'y')
    if x0 is None:
        x = _home_x(params)
    else:
        x0a = np.asarray(x0, dtype=np.float64)
        if x0a.shape == (9,):
            x = tangent_predictor(x0a, ya, params) if tangent else x0a[X_INDEX].copy()
        elif x0a.shape == (6,):
            x = x0a.copy()
        else:
            raise ValueError(f'x0 must have shape (6,) or (9,), got {x0a.shape}')
    q = join_xy(x, ya)
    hv = constraint(q, params)
    res = float(np.max(np.abs(hv)))
    iterations = 0
    while not res <= tol:
        if not math.isfinite(res):
            raise ForwardKinematicsError(ya, res, 'non-finite iterate (diverged)', iterations)
        if iterations >= max_iter:
            raise ForwardKinematicsError(ya, res, f'no convergence in {max_iter} iterations',
                                         iterations)
        hx = constraint_jacobian(q, params)[:, X_INDEX]
        try:
            dx = np.linalg.solve(hx, -hv)
        except np.linalg.LinAlgError:
            raise ForwardKinematicsSingularityError(
                ya, res, 'dh/dx exactly singular during the iteration', iterations, 0.0
            ) from None
        x = x + dx
        iterations += 1
        q = join_xy(x, ya)
        hv = constraint(q, params)
        res = float(np.max(np.abs(hv)))
    rc = rcond_1(constraint_jacobian(q, params)[:, X_INDEX])
    if rc < rcond_min:
        raise ForwardKinematicsSingularityError(
            ya, res, f'dh/dx ill-conditioned at the solution, rcond={rc:.3e} < {rcond_min:.1e}'
            ' (type-2 singularity)', iterations, rc)
    for i in range(3):
        if not 0.0 < q[3 * i + 1] < math.pi:
            raise ForwardKinematicsError(
                ya, res, f'q{i + 1}2={q[3 * i + 1]:.6g} rad outside the chart (0, pi)',
                iterations)
        if not abs(q[3 * i + 2]) < 0.5 * math.pi:
            raise ForwardKinematicsError(
                ya, res, f'q{i + 1}3={q[3 * i + 2]:.6g} rad outside the chart (-pi/2, pi/2)',
                iterations)
    if assembly_determinant(q) * ASSEMBLY_SIGN <= 0.0:
        raise ForwardKinematicsError(ya, res, 'converged to the mirrored assembly mode',
                                     iterations)
    return q, iterations


@dataclasses.dataclass(frozen=True)
class WorkspaceMargins:
    """Margins to the workspace boundary used by the reachability checks."""

    k_max: float = 0.98
    """Largest |K| = |cos| of the elbow triangle angle (1 is a stretched/folded arm)."""
    s2_min: float = 0.2
    """Smallest sin(q_i2) (0 is the universal-joint chart singularity)."""
    c3_min: float = 0.2
    """Smallest cos(q_i3) (0 puts a distal rod horizontal)."""
    rcond_min: float = 1e-2
    """Smallest reciprocal 1-norm condition of dh/dx (type-2 singularity margin)."""
    jc_rcond_min: float = 1e-2
    """Smallest reciprocal 1-norm condition of J_c (type-1 singularity margin)."""
    servo_min: float = -0.30
    """Smallest servo angle a plan may use, rad: 0.05 rad inside the robot's upper hard
    stop (delta_hw.plant.SimConfig.servo_min = -0.35 rad, arm raised)."""
    servo_max: float = 1.20
    """Largest servo angle a plan may use, rad: 0.05 rad inside the lower hard stop
    (SimConfig.servo_max = 1.25 rad, arm lowered)."""


REACH_CHECKS: tuple[str, ...] = (
    ('non-finite',)
    + tuple(f'arm {i} {c}' for i in (1, 2, 3) for c in ('|x|', 'r', '|K|', 'dz'))
    + tuple(f'arm {i} {c}' for i in (1, 2, 3) for c in ('servo', 's2', 'c3'))
    + ('rcond dh/dx', 'dg/dy', 'rcond Jc'))
"""The conditions of the reachability check, in the order they are checked.

Finite coordinates; per arm the inverse kinematics (|x| < l2 in the arm's frame, the
gripper off the servo axis r > 0, |K| <= k_max, the distal rod pointing down z - elbow >
0); per arm the margins (servo angle within [servo_min, servo_max], sin(q_i2) >= s2_min,
cos(q_i3) >= c3_min); rcond(dh/dx) >= rcond_min; dg/dy defined (rcond(dh/dx) >=
FK_RCOND_MIN, else SingularityError); rcond(J_c) >= jc_rcond_min.
"""
_IK_END = 13
"""REACH_CHECKS[:_IK_END] are the inverse kinematics' own conditions."""
_MARGINS_END = 22
"""REACH_CHECKS[_IK_END:_MARGINS_END] are the servo and chart margins of the three arms."""
_RC, _DGDY, _RCJ = 22, 23, 24
"""Indices of rcond(dh/dx), dg/dy defined and rcond(J_c) in REACH_CHECKS."""


def _condition_text(check: int, value: float, params: DeltaParams, k_max: float,
                    margins: WorkspaceMargins) -> str:
    """Return the message of a failed REACH_CHECKS[check] whose tested value is `value`."""
    if check == 0:
        return 'non-finite coordinates'
    if check < _IK_END:
        arm, kind = divmod(check - 1, 4)
        arm += 1
        if kind == 0:
            return f'arm {arm}: |x|={value:.6g} m >= l2={params.l2} m'
        if kind == 1:
            return f'arm {arm}: gripper on the servo axis (r = 0)'
        if kind == 2:
            return f'arm {arm}: |K|={value:.6g} > {k_max:.6g} (arm stretched or folded)'
        return f'arm {arm}: distal rod would point up (z - elbow = {value:.6g} m)'
    if check < _MARGINS_END:
        arm, kind = divmod(check - _IK_END, 3)
        arm += 1
        if kind == 0:
            return (f'servo {arm} angle {value:.4f} rad outside [{margins.servo_min}, '
                    f'{margins.servo_max}] (hard-stop margin)')
        if kind == 1:
            return f'arm {arm}: sin(q{arm}2)={value:.4g} < {margins.s2_min} (chart margin)'
        return f'arm {arm}: cos(q{arm}3)={value:.4g} < {margins.c3_min} (chart margin)'
    if check == _RC:
        return (f'rcond(dh/dx)={value:.3e} < {margins.rcond_min:.1e} '
                '(near type-2 singularity)')
    if check == _DGDY:
        return f'rcond={value:.3e} < {FK_RCOND_MIN:.1e} (type-2 singularity)'
    return f'rcond(Jc)={value:.3e} < {margins.jc_rcond_min:.1e} (near type-1 singularity)'


def _ik_many(pts: FloatArray, params: DeltaParams, k_max: float, fails: NDArray[np.bool_],
             values: FloatArray) -> FloatArray:
    """Solve the three arms' inverse kinematics (outward elbow) for N points (N, 3) at once.

    Returns q (N, 9). Writes, for the first _IK_END conditions of REACH_CHECKS, which
    failed into fails[:, :_IK_END] and the value each one tests into values[:, :_IK_END]
    (column 0, finiteness, is left as it is). Past a failed condition the numbers of that
    point are meaningless (often NaN). Call it inside np.errstate(all='ignore').
    """
    n = pts.shape[0]
    l1, l2 = params.l1, params.l2
    q = np.empty((n, 3, 3))  # (N, arm, joint)
    ax, r, ak, dz = (values[:, c:_IK_END:4] for c in (1, 2, 3, 4))  # (N, arm) views
    arm = np.matmul(pts, ARM_ROTATIONS)  # (arm, N, 3): R_i^T p
    x, y, z = arm[..., 0].T, arm[..., 1].T, arm[..., 2].T  # (N, arm)
    yy = y - (params.l0 - params.l3)
    zz = z - params.l4
    ll2 = l2 * l2 - x * x
    np.hypot(yy, zz, out=r)
    k = (yy * yy + zz * zz + l1 * l1 - ll2) / (2.0 * l1 * r)
    q1 = np.subtract(np.arctan2(zz, yy), np.arccos(k), out=q[..., 0])
    c2 = (yy - l1 * np.cos(q1)) / l2
    np.arccos(np.minimum(np.maximum(c2, -1.0), 1.0), out=q[..., 1])
    np.subtract(zz, l1 * np.sin(q1), out=dz)
    np.arctan2(x, dz, out=q[..., 2])
    np.abs(x, out=ax)
    np.abs(k, out=ak)
    fails[:, 0] = ~np.isfinite(pts).all(axis=1)
    np.logical_not(ax < l2, out=fails[:, 1:_IK_END:4])
    np.equal(r, 0.0, out=fails[:, 2:_IK_END:4])
    np.logical_not(ak <= k_max, out=fails[:, 3:_IK_END:4])
    np.logical_not(dz > 0.0, out=fails[:, 4:_IK_END:4])
    return q.reshape(n, 9)


def _closure_jacobians(q: FloatArray,
                       params: DeltaParams) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Return dh/dx (M, 6, 6), dh/dy (M, 6, 3) and J_psi(q_1) (M, 3, 3) for q (M, 9).

    The columns of H(q) (constraint_jacobian) at X_INDEX and Y_INDEX, built for all M
    configurations at once from J_psi of each arm (psi_jacobian) rotated into delta_base.
    """
    m = q.shape[0]
    l1, l2 = params.l1, params.l2
    sq = np.sin(q).reshape(m, 3, 3)  # (M, arm, joint)
    cq = np.cos(q).reshape(m, 3, 3)
    s1, s2, s3 = sq[..., 0], sq[..., 1], sq[..., 2]
    c1, c2, c3 = cq[..., 0], cq[..., 1], cq[..., 2]
    l2c2, l2s2 = l2 * c2, l2 * s2
    jp = np.zeros((m, 3, 3, 3))  # (M, arm, 3, 3) J_psi(q_i), arm i's frame
    np.multiply(l2c2, s3, out=jp[..., 0, 1])
    np.multiply(l2s2, c3, out=jp[..., 0, 2])
    np.multiply(-l1, s1, out=jp[..., 1, 0])
    np.negative(l2s2, out=jp[..., 1, 1])
    np.multiply(l1, c1, out=jp[..., 2, 0])
    np.multiply(l2c2, c3, out=jp[..., 2, 1])
    np.negative(np.multiply(l2s2, s3, out=jp[..., 2, 2]), out=jp[..., 2, 2])
    j1 = jp[:, 0]  # R_1 = I
    nj = -np.matmul(ARM_ROTATIONS[1:], jp[:, 1:])  # -R_i J_psi(q_i), i = 2, 3
    hx = np.zeros((m, 6, 6))
    hx.reshape(m, 2, 3, 6)[..., 0:2] = j1[:, None, :, 1:]
    hx[:, 0:3, 2:4] = nj[:, 0, :, 1:]
    hx[:, 3:6, 4:6] = nj[:, 1, :, 1:]
    hy = np.zeros((m, 6, 3))
    hy.reshape(m, 2, 3, 3)[..., 0] = j1[:, None, :, 0]
    hy[:, 0:3, 1] = nj[:, 0, :, 0]
    hy[:, 3:6, 2] = nj[:, 1, :, 0]
    return hx, hy, jp[:, 0]


@dataclasses.dataclass(frozen=True, eq=False)
class Reachability:
    """The reachability check of N points at once (see reachability); row k is point k."""

    points: FloatArray
    """(N, 3) the points checked (m, delta_base, z down)."""
    q: FloatArray
    """(N, 9) the outward-elbow inverse kinematics; meaningful only where reachable."""
    failure: NDArray[np.intp]
    """(N,) index in REACH_CHECKS of each point's first failed condition, -1 if none."""
    values: FloatArray
    """(N, len(REACH_CHECKS)) the quantity each condition tested, NaN where not tested
    (the dg/dy condition tests rcond(dh/dx), in its own column)."""
    params: DeltaParams
    """Robot parameters of the check."""
    margins: WorkspaceMargins
    """Margins of the check."""

    @property
    def reachable(self) -> NDArray[np.bool_]:
        """Return (N,) True where the point passes every condition."""
        result: NDArray[np.bool_] = self.failure < 0
        return result

    def first_failure(self) -> int | None:
        """Return the index of the first point that fails a condition, None if none does."""
        bad = np.flatnonzero(self.failure >= 0)
        return int(bad[0]) if bad.size else None

    def condition(self, index: int) -> str | None:
        """Return the message of point `index`'s first failed condition, None if reachable."""
        check = int(self.failure[index])
        if check < 0:
            return None
        value = self.values[index, _RC if check == _DGDY else check]
        text = _condition_text(check, float(value), self.params, self.margins.k_max,
                               self.margins)
        if check == _DGDY:
            text = (f'dh/dx is ill-conditioned at q={np.round(self.q[index], 6).tolist()} '
                    f'rad: {text}')
        return text

    def error(self, index: int) -> UnreachableError | SingularityError:
        """Return the exception check_reachable raises for point `index` (which must fail).

        UnreachableError naming the point and condition; SingularityError (as
        implicit_jacobian raises it) when dh/dx passes rcond_min but is too ill-conditioned
        for dg/dy (possible only with rcond_min < FK_RCOND_MIN).
        """
        text = self.condition(index)
        if text is None:
            raise ValueError(f'point {index} is reachable')
        if int(self.failure[index]) == _DGDY:
            return SingularityError(text, float(self.values[index, _RC]))
        return UnreachableError(self.points[index], text)


def reachability(points: ArrayLike, params: DeltaParams,
                 margins: WorkspaceMargins = WorkspaceMargins()) -> Reachability:
    """Check N points (N, 3) (m, delta_base, z down) against the workspace margins at once.

    The one implementation of the reachability rule (check_reachable and
    check_segment_reachable call it). Every point gets the conditions of REACH_CHECKS in
    order: the three arms' inverse kinematics with |K| <= k_max, the servo hard-stop
    margins, the sin(q_i2) and cos(q_i3) chart margins, then, for the points that pass
    those, rcond(dh/dx) and rcond(J_c) (paper eqs. 13-14), from batched inverses.
    Returns a Reachability; raises nothing for an unreachable point.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f'points must have shape (N, 3), got {pts.shape}')
    n = pts.shape[0]
    fails = np.zeros((n, len(REACH_CHECKS)), dtype=bool)
    values = np.full((n, len(REACH_CHECKS)), np.nan)
    with np.errstate(all='ignore'):
        q = _ik_many(pts, params, margins.k_max, fails, values)
        servo = q[:, 0::3]
        s2 = np.sin(q[:, 1::3], out=values[:, _IK_END + 1:_MARGINS_END:3])
        c3 = np.cos(q[:, 2::3], out=values[:, _IK_END + 2:_MARGINS_END:3])
        np.logical_not((margins.servo_min <= servo) & (servo <= margins.servo_max),
                       out=fails[:, _IK_END:_MARGINS_END:3])
        np.less(s2, margins.s2_min, out=fails[:, _IK_END + 1:_MARGINS_END:3])
        np.less(c3, margins.c3_min, out=fails[:, _IK_END + 2:_MARGINS_END:3])
    values[:, _IK_END:_MARGINS_END:3] = servo
    rows = np.flatnonzero(~fails[:, :_MARGINS_END].any(axis=1))
    if rows.size:
        at: slice | NDArray[np.intp] = slice(None) if rows.size == n else rows
        hx, hy, jpsi1 = _closure_jacobians(q[at], params)
        hx_inv, rc = _inverse_and_rcond(hx)
        values[at, _RC] = rc
        fail_rc = rc < margins.rcond_min
        fail_dgdy = rc < FK_RCOND_MIN
        fails[at, _RC] = fail_rc
        fails[at, _DGDY] = fail_dgdy
        keep = ~(fail_rc | fail_dgdy)
        if not keep.all():
            at, hx_inv, hy, jpsi1 = rows[keep], hx_inv[keep], hy[keep], jpsi1[keep]
        if hy.shape[0]:
            dgdy = -np.matmul(hx_inv, hy)  # (M, 6, 3), paper eq. 14
            t1 = np.zeros((hy.shape[0], 3, 3))  # arm-1 rows of the velocity map
            t1[:, 0, 0] = 1.0
            t1[:, 1:3, :] = dgdy[:, 0:2, :]
            rcj = rcond_1_many(np.matmul(jpsi1, t1))  # J_c = J_psi(q_1) T_1
            values[at, _RCJ] = rcj
            fails[at, _RCJ] = rcj < margins.jc_rcond_min
    failure = np.where(fails.any(axis=1), fails.argmax(axis=1), -1)
    return Reachability(pts, q, failure, values, params, margins)


def inverse_kinematics(p: ArrayLike, params: DeltaParams) -> FloatArray:
    """Return q (9,) for the gripper position p (m, delta_base, z down), outward elbow.

    Raises UnreachableError naming the point and the failed condition.
    """
    pa = as_vector(p, 3, 'p')
    fails = np.zeros((1, _IK_END), dtype=bool)
    values = np.full((1, _IK_END), np.nan)
    with np.errstate(all='ignore'):
        q = _ik_many(pa[None, :], params, 1.0, fails, values)
    if fails[0].any():
        check = int(fails[0].argmax())
        raise UnreachableError(pa, _condition_text(check, float(values[0, check]), params,
                                                   1.0, WorkspaceMargins()))
    return q[0]


def check_reachable(p: ArrayLike, params: DeltaParams,
                    margins: WorkspaceMargins = WorkspaceMargins()) -> FloatArray:
    """Return q (9,) if p is reachable with margins; else raise UnreachableError.

    One point through reachability; SingularityError only in its rcond_min <
    FK_RCOND_MIN corner (Reachability.error).
    """
    pa = as_vector(p, 3, 'p')
    result = reachability(pa[None, :], params, margins)
    if result.failure[0] >= 0:
        raise result.error(0)
    return result.q[0]


def is_reachable(p: ArrayLike, params: DeltaParams,
                 margins: WorkspaceMargins = WorkspaceMargins()) -> bool:
    """Return True if check_reachable accepts p."""
    try:
        check_reachable(p, params, margins)
    except UnreachableError:
        return False
    return True


SEGMENT_STEP_M = 0.002
"""Largest spacing of the samples check_segment_reachable checks along a segment, m."""


def check_segment_reachable(p0: ArrayLike, p1: ArrayLike, params: DeltaParams,
                            margins: WorkspaceMargins = WorkspaceMargins(),
                            max_step: float = SEGMENT_STEP_M) -> None:
    """Raise UnreachableError unless every sample of the straight segment p0-p1 is reachable.

    Samples are at most max_step (m) apart, end points included, and are checked in one
    call of reachability; the error names the first failing sample and its fraction
    along the segment.
    """
    a = as_vector(p0, 3, 'p0')
    b = as_vector(p1, 3, 'p1')
    if not max_step > 0.0:
        raise ValueError(f'max_step must be > 0, got {max_step}')
    for name, end in (('p0', a), ('p1', b)):
        if not np.all(np.isfinite(end)):
            raise UnreachableError(end, f'segment end {name} has non-finite coordinates')
    n = max(1, int(math.ceil(float(np.linalg.norm(b - a)) / max_step)))
    s = np.arange(n + 1) / n
    samples = a + s[:, None] * (b - a)
    result = reachability(samples, params, margins)
    k = result.first_failure()
    if k is None:
        return
    exc = result.error(k)
    if not isinstance(exc, UnreachableError):
        raise exc
    raise UnreachableError(
        samples[k], f'segment {np.round(a, 6).tolist()} -> {np.round(b, 6).tolist()} fails '
        f'at fraction {s[k]:.3f}: {exc.condition}') from None
