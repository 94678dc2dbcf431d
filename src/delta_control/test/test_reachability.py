"""Tests of the batched reachability check against a per-point reference written here."""

from __future__ import annotations

import collections
import math
from typing import Optional

import numpy as np
from numpy.typing import NDArray
import pytest

from delta_control import kinematics as kin
from delta_control.errors import SingularityError, UnreachableError
from delta_control.model import DeltaParams

Array = NDArray[np.float64]

FREE_SERVO = dict(servo_min=-3.0, servo_max=3.0)
FREE_CHART = dict(FREE_SERVO, s2_min=-1.0, c3_min=-1.0)
MARGIN_SETS = {
    'default': kin.WorkspaceMargins(),
    'free_servo': kin.WorkspaceMargins(**FREE_SERVO),
    'free_chart': kin.WorkspaceMargins(**FREE_CHART),
    'strict_rc': kin.WorkspaceMargins(**FREE_CHART, rcond_min=0.05),
    'strict_jc': kin.WorkspaceMargins(**FREE_CHART, rcond_min=1e-3, jc_rcond_min=0.08),
}
"""Margins that make each condition the first to fail somewhere (the default margins
hide the chart and rcond conditions behind the servo hard-stop margin)."""


# --- the reference: one point at a time, straight from the formulas --------------------

def _rot_z(angle: float) -> Array:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


ROTATIONS = [np.eye(3), _rot_z(-2.0 * math.pi / 3.0), _rot_z(2.0 * math.pi / 3.0)]
"""Arm i's frame is delta_base turned by R_i about z: R_1 = I, R_2 = Rz(-2pi/3), R_3."""


def _j_psi(qa: Array, p: DeltaParams) -> Array:
    """Return d psi / d q_i of psi = (l2 s2 s3, l0 - l3 + l1 c1 + l2 c2, l4 + l1 s1 + l2 s2 c3)."""
    s1, s2, s3 = (math.sin(v) for v in qa)
    c1, c2, c3 = (math.cos(v) for v in qa)
    return np.array([[0.0, p.l2 * c2 * s3, p.l2 * s2 * c3],
                     [-p.l1 * s1, -p.l2 * s2, 0.0],
                     [p.l1 * c1, p.l2 * c2 * c3, -p.l2 * s2 * s3]])


def _rcond(a: Array) -> float:
    """Return 1 / (|A|_1 |A^-1|_1), 0 when A cannot be inverted or the value is not finite."""
    try:
        inv = np.linalg.inv(a)
    except np.linalg.LinAlgError:
        return 0.0
    value = 1.0 / (np.abs(a).sum(axis=0).max() * np.abs(inv).sum(axis=0).max())
    return float(value) if math.isfinite(value) else 0.0


class RefusedError(Exception):
    """The reference's refusal: which condition (a REACH_CHECKS name) and its message."""

    def __init__(self, kind: str, message: str, singular: bool = False) -> None:
        super().__init__(message)
        self.kind = kind
        self.message = message
        self.singular = singular


def _reference_ik_arm(pa: Array, p: DeltaParams, arm: int, k_max: float) -> Array:
    """Solve arm `arm`'s IK (outward elbow) in its own frame; raise RefusedError."""
    x, y, z = (float(v) for v in pa)
    if not abs(x) < p.l2:
        raise RefusedError(f'arm {arm} |x|', f'arm {arm}: |x|={abs(x):.6g} m >= l2={p.l2} m')
    yy, zz = y - (p.l0 - p.l3), z - p.l4
    r = math.hypot(yy, zz)
    if r == 0.0:
        raise RefusedError(f'arm {arm} r', f'arm {arm}: gripper on the servo axis (r = 0)')
    # Elbow circle (radius l1 about the servo axis) meets the sphere of radius
    # sqrt(l2^2 - x^2) about the wrist: cos(atan2(zz, yy) - q1) = K.
    k = (yy * yy + zz * zz + p.l1 ** 2 - (p.l2 ** 2 - x * x)) / (2.0 * p.l1 * r)
    if not abs(k) <= k_max:
        raise RefusedError(f'arm {arm} |K|', f'arm {arm}: |K|={abs(k):.6g} > {k_max:.6g} '
                           '(arm stretched or folded)')
    q1 = math.atan2(zz, yy) - math.acos(k)
    q2 = math.acos(min(1.0, max(-1.0, (yy - p.l1 * math.cos(q1)) / p.l2)))
    dz = zz - p.l1 * math.sin(q1)
    if not dz > 0.0:
        raise RefusedError(f'arm {arm} dz',
                           f'arm {arm}: distal rod would point up (z - elbow = {dz:.6g} m)')
    return np.array([q1, q2, math.atan2(x, dz)])


def reference_check(point: Array, p: DeltaParams, m: kin.WorkspaceMargins) -> Array:
    """Return q (9,) of a reachable point; raise RefusedError with today's message otherwise."""
    if not all(math.isfinite(v) for v in point):
        raise RefusedError('non-finite', 'non-finite coordinates')
    q = np.concatenate([_reference_ik_arm(ROTATIONS[i].T @ point, p, i + 1, m.k_max)
                        for i in range(3)])
    for i in range(3):
        servo, s2, c3 = q[3 * i], math.sin(q[3 * i + 1]), math.cos(q[3 * i + 2])
        if not m.servo_min <= servo <= m.servo_max:
            raise RefusedError(f'arm {i + 1} servo',
                               f'servo {i + 1} angle {servo:.4f} rad outside '
                               f'[{m.servo_min}, {m.servo_max}] (hard-stop margin)')
        if s2 < m.s2_min:
            raise RefusedError(f'arm {i + 1} s2', f'arm {i + 1}: sin(q{i + 1}2)={s2:.4g} < '
                               f'{m.s2_min} (chart margin)')
        if c3 < m.c3_min:
            raise RefusedError(f'arm {i + 1} c3', f'arm {i + 1}: cos(q{i + 1}3)={c3:.4g} < '
                               f'{m.c3_min} (chart margin)')
    # h = [psi_1 - R2 psi(q2); psi_1 - R3 psi(q3)]: H = dh/dq (6, 9).
    j = [ROTATIONS[i] @ _j_psi(q[3 * i:3 * i + 3], p) for i in range(3)]
    h = np.zeros((6, 9))
    h[0:3, 0:3] = h[3:6, 0:3] = j[0]
    h[0:3, 3:6] = -j[1]
    h[3:6, 6:9] = -j[2]
    x_cols, y_cols = [1, 2, 4, 5, 7, 8], [0, 3, 6]
    hx = h[:, x_cols]
    rc = _rcond(hx)
    if rc < m.rcond_min:
        raise RefusedError('rcond dh/dx', f'rcond(dh/dx)={rc:.3e} < {m.rcond_min:.1e} '
                           '(near type-2 singularity)')
    if rc < kin.FK_RCOND_MIN:
        raise RefusedError('dg/dy',
                           f'dh/dx is ill-conditioned at q={np.round(q, 6).tolist()} rad: '
                           f'rcond={rc:.3e} < {kin.FK_RCOND_MIN:.1e} (type-2 singularity)', True)
    dgdy = -np.linalg.solve(hx, h[:, y_cols])  # x_dot = dg/dy y_dot on h = 0
    jc = j[0] @ np.vstack([[1.0, 0.0, 0.0], dgdy[0:2]])  # z = psi(q1): dz/dy
    rcj = _rcond(jc)
    if rcj < m.jc_rcond_min:
        raise RefusedError('rcond Jc', f'rcond(Jc)={rcj:.3e} < {m.jc_rcond_min:.1e} '
                           '(near type-1 singularity)')
    return q


def _reference(point: Array, p: DeltaParams,
               m: kin.WorkspaceMargins) -> tuple[Optional[Array], Optional[RefusedError]]:
    try:
        return reference_check(point, p, m), None
    except RefusedError as refused:
        return None, refused


def _points(seed: int, n: int) -> Array:
    """Return n points around the workspace boundary, some past it, and 8 non-finite ones.

    Three quarters on spheres about home of radius 0.12-0.40 m (where the margins bite),
    the rest in a box reaching past the stretched and folded arms and above the servos.
    """
    rng = np.random.default_rng(seed)
    home = np.array([0.0, 0.0, 0.45])
    m = 3 * n // 4
    d = rng.normal(size=(m, 3))
    shell = home + d / np.linalg.norm(d, axis=1)[:, None] * rng.uniform(0.12, 0.40, (m, 1))
    box = rng.uniform([-0.45, -0.45, 0.0], [0.45, 0.45, 0.75], (n - m - 8, 3))
    bad = rng.uniform(-0.1, 0.5, (8, 3))
    bad[np.arange(8), np.arange(8) % 3] = [np.nan, np.inf, -np.inf, np.nan] * 2
    pts = np.concatenate([shell, box, bad])
    return pts[rng.permutation(n)]


# --- points -------------------------------------------------------------------------------

def test_batch_and_single_point_checks_match_the_reference(params: DeltaParams) -> None:
    pts = _points(seed=4, n=1500)
    seen: collections.Counter[str] = collections.Counter()
    rc_col = kin.REACH_CHECKS.index('rcond dh/dx')
    for name, margins in MARGIN_SETS.items():
        result = kin.reachability(pts, params, margins)
        assert result.q.shape == (pts.shape[0], 9)
        for i, point in enumerate(pts):
            q_ref, refused = _reference(point, params, margins)
            if refused is None:
                assert q_ref is not None
                assert result.reachable[i] and result.failure[i] == -1, (name, point)
                assert result.condition(i) is None
                np.testing.assert_allclose(result.q[i], q_ref, rtol=0.0, atol=1e-12)
                np.testing.assert_allclose(kin.check_reachable(point, params, margins), q_ref,
                                           rtol=0.0, atol=1e-12)
                assert kin.is_reachable(point, params, margins)
                seen['reachable'] += 1
                continue
            assert kin.REACH_CHECKS[result.failure[i]] == refused.kind, (name, point)
            assert result.condition(i) == refused.message, (name, point)
            if refused.kind in ('rcond dh/dx', 'rcond Jc'):
                assert math.isfinite(result.values[i, rc_col])
            with pytest.raises(UnreachableError) as info:
                kin.check_reachable(point, params, margins)
            assert info.value.condition == refused.message
            assert info.value.point == tuple(float(v) for v in point) or refused.kind == \
                'non-finite'
            assert not kin.is_reachable(point, params, margins)
            seen[refused.kind.split()[-1] if refused.kind.startswith('arm') else refused.kind] \
                += 1
    # Every kind of failure was the first one somewhere, not only the easy ones.
    for kind in ('non-finite', '|x|', '|K|', 'dz', 'servo', 's2', 'c3', 'rcond dh/dx',
                 'rcond Jc', 'reachable'):
        assert seen[kind] >= 5, (kind, seen)


def test_the_rcond_values_match_the_reference(params: DeltaParams) -> None:
    """The batch's rcond of dh/dx and of J_c agree with one-at-a-time ones."""
    margins = kin.WorkspaceMargins(**FREE_CHART, rcond_min=0.0, jc_rcond_min=0.0)
    pts = _points(seed=9, n=600)
    result = kin.reachability(pts, params, margins)
    rc_col, rcj_col = kin.REACH_CHECKS.index('rcond dh/dx'), kin.REACH_CHECKS.index('rcond Jc')
    checked = 0
    for i in np.flatnonzero(result.reachable):
        q = result.q[i]
        j = [ROTATIONS[a] @ _j_psi(q[3 * a:3 * a + 3], params) for a in range(3)]
        hx = np.zeros((6, 6))
        hx[0:3, 0:2] = hx[3:6, 0:2] = j[0][:, 1:]
        hx[0:3, 2:4] = -j[1][:, 1:]
        hx[3:6, 4:6] = -j[2][:, 1:]
        assert result.values[i, rc_col] == pytest.approx(_rcond(hx), rel=1e-12)
        # J_c from the inverse of dh/dx (the batch) or from a solve (control_jacobian)
        assert result.values[i, rcj_col] == pytest.approx(
            _rcond(kin.control_jacobian(q, params)), rel=1e-10)
        checked += 1
    assert checked > 200


def test_a_point_gets_the_same_numbers_alone_as_in_a_batch(params: DeltaParams) -> None:
    """Bit for bit: check_reachable(p) and a segment's sample at p cannot disagree."""
    margins = MARGIN_SETS['free_chart']
    pts = _points(seed=2, n=400)
    batch = kin.reachability(pts, params, margins)
    for i, point in enumerate(pts):
        alone = kin.reachability(point[None, :], params, margins)
        assert alone.failure[0] == batch.failure[i]
        np.testing.assert_array_equal(alone.values[0], batch.values[i])
        if batch.reachable[i]:
            np.testing.assert_array_equal(alone.q[0], batch.q[i])


def test_a_point_on_the_servo_axis_and_empty_or_misshapen_input(params: DeltaParams) -> None:
    on_axis = np.array([0.0, params.l0 - params.l3, params.l4])
    with pytest.raises(UnreachableError, match=r'arm 1: gripper on the servo axis \(r = 0\)'):
        kin.check_reachable(on_axis, params)
    assert kin.REACH_CHECKS[kin.reachability([on_axis], params).failure[0]] == 'arm 1 r'
    empty = kin.reachability(np.zeros((0, 3)), params)
    assert empty.first_failure() is None and empty.q.shape == (0, 9)
    with pytest.raises(ValueError, match=r'points must have shape \(N, 3\), got \(3,\)'):
        kin.reachability([0.0, 0.0, 0.45], params)
    with pytest.raises(ValueError, match=r'p must have shape \(3,\)'):
        kin.check_reachable([[0.0, 0.0, 0.45]], params)
    with pytest.raises(ValueError, match='point 0 is reachable'):
        kin.reachability([[0.0, 0.0, 0.45]], params).error(0)


def test_below_fk_rcond_min_the_check_raises_singularity_error_as_before(
        params: DeltaParams) -> None:
    """With rcond_min below FK_RCOND_MIN, dg/dy is undefined first: SingularityError."""
    margins = kin.WorkspaceMargins(servo_min=-9.0, servo_max=9.0, s2_min=-2.0, c3_min=-2.0,
                                   rcond_min=0.0)
    near = kin.psi([1.2, math.pi - 1e-5, 0.0], params)  # arm 1's distal rod ~ horizontal
    # Message of the per-point implementation this replaced, captured as a literal.
    before = ('dh/dx is ill-conditioned at q=[1.2, 3.141583, 0.0, -0.72663, 1.95228, '
              '0.535465, -0.72663, 1.95228, -0.535465] rad: rcond=7.005e-06 < 1.0e-04 '
              '(type-2 singularity)')
    _, refused = _reference(near, params, margins)
    assert refused is not None and refused.singular and refused.message == before
    with pytest.raises(SingularityError) as info:
        kin.check_reachable(near, params, margins)
    assert str(info.value) == before and not isinstance(info.value, UnreachableError)
    assert info.value.rcond == pytest.approx(7.005e-6, rel=1e-3)
    with pytest.raises(SingularityError, match='ill-conditioned'):
        kin.is_reachable(near, params, margins)
    with pytest.raises(SingularityError) as info:
        kin.check_segment_reachable(near, [0.0, 0.0, 0.45], params, margins)
    assert str(info.value) == before


# --- segments -----------------------------------------------------------------------------

# (margins, start, end, condition, failing sample) as the per-point implementation this
# replaced reported them (captured before the change).
SEGMENTS_BEFORE = [
    ('default', [0.0, 0.0, 0.45], [0.0, 0.0, 0.75],
     'segment [0.0, 0.0, 0.45] -> [0.0, 0.0, 0.75] fails at fraction 0.560: servo 1 angle '
     '1.2001 rad outside [-0.3, 1.2] (hard-stop margin)', (0.0, 0.0, 0.618)),
    ('default', [0.0, 0.0, 0.45], [0.0, 0.0, 0.1],
     'segment [0.0, 0.0, 0.45] -> [0.0, 0.0, 0.1] fails at fraction 0.486: servo 1 angle '
     '-0.3050 rad outside [-0.3, 1.2] (hard-stop margin)', (0.0, 0.0, 0.28)),
    ('default', [0.0, 0.0, 0.45], [0.35, 0.0, 0.45],
     'segment [0.0, 0.0, 0.45] -> [0.35, 0.0, 0.45] fails at fraction 0.526: servo 3 angle '
     '1.2003 rad outside [-0.3, 1.2] (hard-stop margin)', (0.18399999999999997, 0.0, 0.45)),
    ('default', [0.05, 0.02, 0.5], [0.3, 0.25, 0.3],
     'segment [0.05, 0.02, 0.5] -> [0.3, 0.25, 0.3] fails at fraction 0.399: servo 3 angle '
     '1.2017 rad outside [-0.3, 1.2] (hard-stop margin)',
     (0.14974747474747474, 0.11176767676767678, 0.4202020202020202)),
    ('default', [0.0, 0.05, 0.62], [0.0, 0.25, 0.62],
     'segment [0.0, 0.05, 0.62] -> [0.0, 0.25, 0.62] fails at fraction 0.000: servo 2 angle '
     '1.3098 rad outside [-0.3, 1.2] (hard-stop margin)', (0.0, 0.05, 0.62)),
    ('free_servo', [0.0, 0.0, 0.45], [0.0, 0.0, 0.75],
     'segment [0.0, 0.0, 0.45] -> [0.0, 0.0, 0.75] fails at fraction 0.700: arm 1: '
     '|K|=0.983404 > 0.98 (arm stretched or folded)', (0.0, 0.0, 0.66)),
    ('free_servo', [0.0, 0.0, 0.45], [-0.2, -0.3, 0.6],
     'segment [0.0, 0.0, 0.45] -> [-0.2, -0.3, 0.6] fails at fraction 0.684: arm 1: '
     '|K|=0.985537 > 0.98 (arm stretched or folded)',
     (-0.13673469387755102, -0.20510204081632652, 0.5525510204081633)),
    ('free_servo', [0.0, 0.0, 0.45], [0.072, -0.325, 0.285],
     'segment [0.0, 0.0, 0.45] -> [0.072, -0.325, 0.285] fails at fraction 0.731: arm 1: '
     'sin(q12)=0.1988 < 0.2 (chart margin)',
     (0.05264516129032258, -0.23763440860215054, 0.3293548387096774)),
    ('free_servo', [0.0, 0.0, 0.45], [-0.347, 0.241, 0.271],
     'segment [0.0, 0.0, 0.45] -> [-0.347, 0.241, 0.271] fails at fraction 0.574: arm 2: '
     'sin(q22)=0.1982 < 0.2 (chart margin)',
     (-0.19914782608695653, 0.13831304347826087, 0.34726956521739133)),
    ('free_servo', [0.0, 0.0, 0.45], [0.314, -0.132, 0.281],
     'segment [0.0, 0.0, 0.45] -> [0.314, -0.132, 0.281] fails at fraction 0.817: arm 3: '
     'cos(q33)=0.1953 < 0.2 (chart margin)',
     (0.25646073298429317, -0.10781151832460734, 0.3119685863874346)),
    ('free_servo', [0.0, 0.0, 0.45], [0.289, -0.306, 0.265],
     'segment [0.0, 0.0, 0.45] -> [0.289, -0.306, 0.265] fails at fraction 0.722: arm 1: '
     'cos(q13)=0.196 < 0.2 (chart margin)',
     (0.20858260869565218, -0.2208521739130435, 0.3164782608695652)),
    ('strict_rc', [0.0, 0.0, 0.45], [0.0, 0.0, 0.75],
     'segment [0.0, 0.0, 0.45] -> [0.0, 0.0, 0.75] fails at fraction 0.680: '
     'rcond(dh/dx)=5.000e-02 < 5.0e-02 (near type-2 singularity)', (0.0, 0.0, 0.654)),
    ('strict_rc', [0.0, 0.0, 0.45], [0.35, 0.0, 0.45],
     'segment [0.0, 0.0, 0.45] -> [0.35, 0.0, 0.45] fails at fraction 0.823: '
     'rcond(dh/dx)=4.952e-02 < 5.0e-02 (near type-2 singularity)', (0.288, 0.0, 0.45)),
    ('strict_rc', [0.0, 0.0, 0.45], [0.0, 0.0, 0.1],
     'segment [0.0, 0.0, 0.45] -> [0.0, 0.0, 0.1] fails at fraction 0.589: arm 1: '
     '|K|=0.990101 > 0.98 (arm stretched or folded)', (0.0, 0.0, 0.24400000000000005)),
    ('strict_jc', [0.0, 0.0, 0.45], [0.35, 0.0, 0.45],
     'segment [0.0, 0.0, 0.45] -> [0.35, 0.0, 0.45] fails at fraction 0.954: '
     'rcond(Jc)=7.920e-02 < 8.0e-02 (near type-1 singularity)', (0.33399999999999996, 0.0, 0.45)),
    ('strict_jc', [0.0, 0.0, 0.45], [0.0, 0.35, 0.45],
     'segment [0.0, 0.0, 0.45] -> [0.0, 0.35, 0.45] fails at fraction 0.954: '
     'rcond(Jc)=7.605e-02 < 8.0e-02 (near type-1 singularity)', (0.0, 0.33399999999999996, 0.45)),
]


@pytest.mark.parametrize('margins,start,end,condition,point', SEGMENTS_BEFORE)
def test_segments_fail_at_the_same_sample_as_before(params: DeltaParams, margins: str,
                                                    start: list[float], end: list[float],
                                                    condition: str,
                                                    point: tuple[float, ...]) -> None:
    with pytest.raises(UnreachableError) as info:
        kin.check_segment_reachable(start, end, params, MARGIN_SETS[margins])
    assert info.value.condition == condition
    assert info.value.point == point  # the very same sample, bit for bit


def test_segments_pass_where_they_passed_before(params: DeltaParams) -> None:
    kin.check_segment_reachable([0.05, 0.02, 0.5], [0.3, 0.25, 0.3], params,
                                MARGIN_SETS['free_servo'])
    kin.check_segment_reachable([0.0, 0.0, 0.45], [0.1, -0.05, 0.52], params)
    kin.check_segment_reachable([0.02, 0.03, 0.46], [0.02, 0.03, 0.46], params)  # one point


def _reference_segment(a: Array, b: Array, p: DeltaParams, m: kin.WorkspaceMargins,
                       max_step: float = 0.002) -> Optional[tuple[str, tuple[float, ...]]]:
    """Return (condition, sample) of the first failing sample, every max_step or closer."""
    n = max(1, math.ceil(float(np.linalg.norm(b - a)) / max_step))
    for k in range(n + 1):
        s = k / n
        sample = a + s * (b - a)
        _, refused = _reference(sample, p, m)
        if refused is not None:
            return (f'segment {np.round(a, 6).tolist()} -> {np.round(b, 6).tolist()} fails at '
                    f'fraction {s:.3f}: {refused.message}', tuple(float(v) for v in sample))
    return None


def test_segments_match_the_per_sample_reference(params: DeltaParams) -> None:
    rng = np.random.default_rng(21)
    outcomes: collections.Counter[str] = collections.Counter()
    for name in ('default', 'free_servo', 'strict_jc'):
        margins = MARGIN_SETS[name]
        for _ in range(40):
            a = rng.uniform([-0.1, -0.1, 0.42], [0.1, 0.1, 0.52])
            b = a + rng.normal(size=3) * rng.uniform(0.02, 0.25)
            expected = _reference_segment(a, b, params, margins)
            if expected is None:
                kin.check_segment_reachable(a, b, params, margins)
                outcomes['pass'] += 1
                continue
            with pytest.raises(UnreachableError) as info:
                kin.check_segment_reachable(a, b, params, margins)
            assert (info.value.condition, info.value.point) == expected
            outcomes['fail'] += 1
    assert outcomes['pass'] >= 10 and outcomes['fail'] >= 10, outcomes


# --- rcond --------------------------------------------------------------------------------

def test_rcond_1_many_matches_one_at_a_time_even_with_a_singular_matrix() -> None:
    rng = np.random.default_rng(5)
    stack = rng.normal(size=(4, 5, 6, 6))
    stack[1, 2, 3] = stack[1, 2, 0]  # two equal rows: exactly singular
    stack[2, 4] = 0.0
    stack[3, 1] = np.diag([1e200, 1.0, 1.0, 1.0, 1.0, 1e-200])  # |A| |A^-1| overflows: 0
    many = kin.rcond_1_many(stack)
    assert many.shape == (4, 5)
    for idx in np.ndindex(4, 5):
        with np.errstate(over='ignore'):
            expected = _rcond(stack[idx])
        assert many[idx] == pytest.approx(expected, rel=1e-12, abs=0.0), idx
        assert kin.rcond_1(stack[idx]) == many[idx]
    assert many[1, 2] == 0.0 and many[2, 4] == 0.0 and many[3, 1] == 0.0
    assert many[0, 0] > 0.0
    healthy = kin.rcond_1_many(stack[0])  # no singular matrix: the batched path
    np.testing.assert_array_equal(healthy, many[0])


def test_a_segment_with_a_non_finite_end_is_refused_naming_it(params: DeltaParams) -> None:
    with pytest.raises(UnreachableError, match='segment end p1 has non-finite coordinates'):
        kin.check_segment_reachable((0.0, 0.0, 0.45), (0.0, math.nan, 0.45), params)
    with pytest.raises(UnreachableError, match='segment end p0 has non-finite coordinates'):
        kin.check_segment_reachable((math.inf, 0.0, 0.45), (0.0, 0.0, 0.45), params)
