"""Numba-compiled twins of the reference kinematics, dynamics and control step (same math).

The readable modules kinematics, dynamics and control are the specification; this module
re-implements their hot paths with @njit(cache=True) kernels (own LU solvers with partial
pivoting, block-diagonal M exploited through a Schur complement in the DAE) and is tested
equal to them to 1e-12. The numba cache folder is numba's NUMBA_CACHE_DIR environment
variable. If numba cannot be imported, every public function here falls back to the
reference implementation with a logged warning (AVAILABLE is False).

One module though over 800 lines: the kernels call one another (the control step calls the
kinematics and dynamics kernels) and share one fallback switch (AVAILABLE), so the twins
stay together.
"""

from __future__ import annotations

import bisect
import dataclasses
import hashlib
import logging
import math
from pathlib import Path
from typing import Any, Callable, TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from delta_control import control as ctl
from delta_control import dynamics as dyn
from delta_control import kinematics as kin
from delta_control import rules
from delta_control.errors import (
    ForwardKinematicsError,
    ForwardKinematicsSingularityError,
    SingularityError,
)
from delta_control.model import DeltaParams

if TYPE_CHECKING:
    from delta_control.control import ControllerCore

FloatArray = NDArray[np.float64]

_LOG = logging.getLogger(__name__)

try:
    import numba
    import numba.extending
except ImportError:  # pragma: no cover - exercised only without numba
    AVAILABLE = False
    NUMBA_VERSION: str | None = None
else:
    AVAILABLE = True
    NUMBA_VERSION = str(numba.__version__)

# Status codes returned by the kernels.
OK = 0
FK_NO_CONVERGENCE = 1
FK_NON_FINITE = 2
FK_ZERO_PIVOT = 3
FK_ILL_CONDITIONED = 4
FK_CHART_Q2 = 5
FK_CHART_Q3 = 6
FK_MIRRORED = 7
DAE_SINGULAR = 8

# Layout of the packed control-step output (see ControlStepResult).
O_TAU, O_TAU_UNSAT, O_U, O_TAU_U, O_SAT = 0, 3, 6, 9, 12
O_Z, O_ZDOT, O_ERR, O_VCMD, O_KP, O_KV = 15, 18, 21, 24, 27, 30
O_SIZE = 33

# Layout of the packed command (r, r_dot, r_ddot, kp, kv, v_tactile).
C_R, C_RDOT, C_RDDOT, C_KP, C_KV, C_VTAC = 0, 3, 6, 9, 12, 15
C_SIZE = 18

# Layout of the packed configuration.
G_USE_PRED, G_USE_SCHED, G_WEIGHT, G_BOARD_Z, G_SMOOTH = 0, 1, 2, 3, 4
G_INERTIA, G_LAW, G_TAU_LIMIT, G_TOL, G_MAX_ITER, G_RCOND_MIN = 5, 6, 7, 8, 9, 10
G_SIZE = 11

_warned = False


def _warn_fallback() -> None:
    """Log once that the reference implementation is used."""
    global _warned
    if not _warned:
        _LOG.warning('numba is not importable: delta_control.fast falls back to the '
                     'reference implementation (about 20x slower)')
        _warned = True


def _njit(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Compile with numba (cached, IEEE-exact: no fastmath) when available."""
    if not AVAILABLE:
        return fn
    return numba.njit(cache=True, fastmath=False, error_model='numpy')(fn)


KERNEL_SOURCES = ('fast.py', 'native_loop.py', 'rules.py', 'loop.py', 'kinematics.py',
                  'model.py')
"""The modules whose code or constants the cached kernels of this folder compile in."""
OTHER_KERNEL_SOURCES = ('delta_runtime.rt',)
"""Modules of other packages whose constants the kernels compile in (the loop messages'
CDR layout that native_loop's kernels index)."""


def _source_files() -> list[Path]:
    """Return the files of KERNEL_SOURCES and OTHER_KERNEL_SOURCES."""
    import importlib.util

    here = Path(__file__).resolve().parent
    files = [here / name for name in KERNEL_SOURCES]
    for module in OTHER_KERNEL_SOURCES:
        spec = importlib.util.find_spec(module)
        if spec is not None and spec.origin:
            files.append(Path(spec.origin))
    return files


def drop_stale_kernels(folder: Path | None = None) -> bool:
    """Empty this folder's numba cache if a kernel source changed since it was filled.

    folder: the cache folder (default: numba's for this module). Returns True if it did.

    numba keys a cached kernel on its own file only: a kernel calling a rule of
    delta_control.rules (or a kernel of fast.py, or freezing a constant of kinematics)
    would otherwise load its old machine code after that other file changed.
    """
    here = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in _source_files():
        digest.update(path.read_bytes())
    try:
        if folder is None:
            from numba.core.caching import FunctionCache
            folder = Path(FunctionCache(drop_stale_kernels)._cache_path)
        stamp = folder / 'delta_control_sources.sha256'
        if stamp.exists() and stamp.read_text() == digest.hexdigest():
            return False
        stems = tuple(name[:-3] + '.' for name in KERNEL_SOURCES)
        for old in folder.glob('*.nb[ic]'):
            if old.name.startswith(stems):
                old.unlink(missing_ok=True)
        folder.mkdir(parents=True, exist_ok=True)
        stamp.write_text(digest.hexdigest())
    except (OSError, RuntimeError) as exc:     # no writable cache: numba compiles anew
        _LOG.warning('numba cache of %s not checked: %s', here, exc)
    return True


if AVAILABLE:
    drop_stale_kernels()
    # The per-sample rules (delta_control.rules) are written once, as plain Python: the
    # reference calls them so, and a kernel that calls one gets it compiled from that source.
    for _rule in rules.RULES:
        numba.extending.register_jitable(_rule)
    # The rules call the standard library's bisect (fast in Python); kernels get its twin.
    numba.extending.register_jitable(rules.bisect_right)

    @numba.extending.overload(bisect.bisect_right)
    def _bisect_right(a: Any, x: Any) -> Callable[..., int]:
        def impl(a: Any, x: Any) -> int:
            return int(rules.bisect_right(a, x))
        return impl

_ROT = np.ascontiguousarray(kin.ARM_ROTATIONS)
_XI = np.array([1, 2, 4, 5, 7, 8], dtype=np.int64)
_YI = np.array([0, 3, 6], dtype=np.int64)
_ASSEMBLY_SIGN = kin.ASSEMBLY_SIGN

# Packed-parameter indices (delta_control.model layout), as plain ints for numba.
_L0, _L1, _L2, _L3, _L4 = 0, 1, 2, 3, 4
_D1, _D2, _D3, _G, _A1, _A0 = 13, 14, 15, 18, 19, 20
_ALPHA, _BETA, _GAMMA, _K1, _K2 = 21, 22, 23, 24, 25


# ---------------------------------------------------------------- linear algebra kernels
@_njit
def _lu(a: FloatArray, n: int, piv: NDArray[np.int64]) -> bool:
    """LU-factorise a[:n, :n] in place with partial pivoting; False on a zero pivot."""
    for k in range(n):
        p = k
        amax = abs(a[k, k])
        for i in range(k + 1, n):
            v = abs(a[i, k])
            if v > amax:
                amax = v
                p = i
        piv[k] = p
        if amax == 0.0:
            return False
        if p != k:
            for j in range(n):
                t = a[k, j]
                a[k, j] = a[p, j]
                a[p, j] = t
        d = a[k, k]
        for i in range(k + 1, n):
            m = a[i, k] / d
            a[i, k] = m
            if m != 0.0:
                for j in range(k + 1, n):
                    a[i, j] -= m * a[k, j]
    return True


@_njit
def _lu_solve(a: FloatArray, n: int, piv: NDArray[np.int64], b: FloatArray) -> None:
    """Solve with the factors of _lu, overwriting the vector b[:n]."""
    for k in range(n):
        p = piv[k]
        if p != k:
            t = b[k]
            b[k] = b[p]
            b[p] = t
    for i in range(n):
        s = b[i]
        for j in range(i):
            s -= a[i, j] * b[j]
        b[i] = s
    for i in range(n - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, n):
            s -= a[i, j] * b[j]
        b[i] = s / a[i, i]


@_njit
def _norm1(a: FloatArray, n: int) -> float:
    """Return the 1-norm (largest absolute column sum) of a[:n, :n]."""
    best = 0.0
    for j in range(n):
        s = 0.0
        for i in range(n):
            s += abs(a[i, j])
        if s > best:
            best = s
    return best


@_njit
def _inverse_rcond(a: FloatArray, n: int, inv: FloatArray) -> float:
    """Write inv(a) into inv; return 1/(|a|_1 |inv|_1), or 0 if a is singular."""
    lu = a.copy()
    piv = np.empty(n, dtype=np.int64)
    norm_a = _norm1(a, n)
    if not _lu(lu, n, piv):
        return 0.0
    col = np.empty(n)
    for j in range(n):
        for i in range(n):
            col[i] = 0.0
        col[j] = 1.0
        _lu_solve(lu, n, piv, col)
        for i in range(n):
            inv[i, j] = col[i]
    value = 1.0 / (norm_a * _norm1(inv, n))
    if not math.isfinite(value):
        return 0.0
    return value


# ---------------------------------------------------------------- kinematics kernels
@_njit
def _trig(q: FloatArray, s: FloatArray, c: FloatArray) -> None:
    """Fill s, c with sin and cos of the nine joint angles."""
    for k in range(9):
        s[k] = math.sin(q[k])
        c[k] = math.cos(q[k])


@_njit
def _arm_psi(p: FloatArray, s: FloatArray, c: FloatArray, i: int, out: FloatArray) -> None:
    """Write R_i psi(q_i) (delta_base) into out (3,)."""
    k = 3 * i
    a0 = p[_L2] * s[k + 1] * s[k + 2]
    a1 = p[_L0] - p[_L3] + p[_L1] * c[k] + p[_L2] * c[k + 1]
    a2 = p[_L4] + p[_L1] * s[k] + p[_L2] * s[k + 1] * c[k + 2]
    for r in range(3):
        out[r] = _ROT[i, r, 0] * a0 + _ROT[i, r, 1] * a1 + _ROT[i, r, 2] * a2


@_njit
def _arm_jac_local(p: FloatArray, s: FloatArray, c: FloatArray, i: int,
                   j: FloatArray) -> None:
    """Write J_psi(q_i) (arm frame) into j (3, 3)."""
    k = 3 * i
    l1 = p[_L1]
    l2 = p[_L2]
    j[0, 0] = 0.0
    j[0, 1] = l2 * c[k + 1] * s[k + 2]
    j[0, 2] = l2 * s[k + 1] * c[k + 2]
    j[1, 0] = -l1 * s[k]
    j[1, 1] = -l2 * s[k + 1]
    j[1, 2] = 0.0
    j[2, 0] = l1 * c[k]
    j[2, 1] = l2 * c[k + 1] * c[k + 2]
    j[2, 2] = -l2 * s[k + 1] * s[k + 2]


@_njit
def _arm_jac(p: FloatArray, s: FloatArray, c: FloatArray, i: int, out: FloatArray) -> None:
    """Write R_i J_psi(q_i) (delta_base) into out (3, 3)."""
    j = np.empty((3, 3))
    _arm_jac_local(p, s, c, i, j)
    for r in range(3):
        for col in range(3):
            out[r, col] = (_ROT[i, r, 0] * j[0, col] + _ROT[i, r, 1] * j[1, col]
                           + _ROT[i, r, 2] * j[2, col])


@_njit
def _arm_bias_local(p: FloatArray, s: FloatArray, c: FloatArray, v: FloatArray, i: int,
                    out: FloatArray) -> None:
    """Write b(q_i, v_i) (arm frame), psi_ddot at zero joint acceleration, into out."""
    k = 3 * i
    l1 = p[_L1]
    l2 = p[_L2]
    w1 = v[k]
    w2 = v[k + 1]
    w3 = v[k + 2]
    w23 = w2 * w2 + w3 * w3
    s1, c1, s2, c2, s3, c3 = s[k], c[k], s[k + 1], c[k + 1], s[k + 2], c[k + 2]
    out[0] = l2 * (-s2 * s3 * w23 + 2.0 * c2 * c3 * w2 * w3)
    out[1] = -l1 * c1 * w1 * w1 - l2 * c2 * w2 * w2
    out[2] = -l1 * s1 * w1 * w1 - l2 * (s2 * c3 * w23 + 2.0 * c2 * s3 * w2 * w3)


@_njit
def _constraint(p: FloatArray, s: FloatArray, c: FloatArray, h: FloatArray) -> float:
    """Write h(q) (6,) into h; return |h|_inf."""
    p1 = np.empty(3)
    p2 = np.empty(3)
    p3 = np.empty(3)
    _arm_psi(p, s, c, 0, p1)
    _arm_psi(p, s, c, 1, p2)
    _arm_psi(p, s, c, 2, p3)
    res = 0.0
    for r in range(3):
        h[r] = p1[r] - p2[r]
        h[r + 3] = p1[r] - p3[r]
    for r in range(6):
        a = abs(h[r])
        if a > res or a != a:
            res = a
    return res


@_njit
def _constraint_jacobian(p: FloatArray, s: FloatArray, c: FloatArray, hm: FloatArray) -> None:
    """Write H(q) (6, 9) into hm."""
    a = np.empty((3, 3))
    for r in range(6):
        for col in range(9):
            hm[r, col] = 0.0
    _arm_jac(p, s, c, 0, a)
    for r in range(3):
        for col in range(3):
            hm[r, col] = a[r, col]
            hm[r + 3, col] = a[r, col]
    _arm_jac(p, s, c, 1, a)
    for r in range(3):
        for col in range(3):
            hm[r, 3 + col] = -a[r, col]
    _arm_jac(p, s, c, 2, a)
    for r in range(3):
        for col in range(3):
            hm[r + 3, 6 + col] = -a[r, col]


@_njit
def _hdot_v(p: FloatArray, s: FloatArray, c: FloatArray, v: FloatArray,
            out: FloatArray) -> None:
    """Write H_dot v (6,) into out."""
    b = np.empty((3, 3))
    loc = np.empty(3)
    for i in range(3):
        _arm_bias_local(p, s, c, v, i, loc)
        for r in range(3):
            b[i, r] = _ROT[i, r, 0] * loc[0] + _ROT[i, r, 1] * loc[1] + _ROT[i, r, 2] * loc[2]
    for r in range(3):
        out[r] = b[0, r] - b[1, r]
        out[r + 3] = b[0, r] - b[2, r]


@_njit
def _split_jacobian(hm: FloatArray, jx: FloatArray, jy: FloatArray) -> None:
    """Copy the x columns (6, 6) and y columns (6, 3) of H."""
    for r in range(6):
        for k in range(6):
            jx[r, k] = hm[r, _XI[k]]
        for k in range(3):
            jy[r, k] = hm[r, _YI[k]]


@_njit
def _fk(p: FloatArray, y: FloatArray, x0: FloatArray, tol: float, max_iter: int,
        rcond_min: float, q: FloatArray, dgdy: FloatArray, jx_inv: FloatArray,
        s: FloatArray, c: FloatArray, diag: FloatArray) -> int:
    """Newton forward kinematics (eq. 7) plus dg/dy (eq. 14) and (dh/dx)^-1 at the solution.

    On return q (9,), dgdy (6, 3), jx_inv (6, 6), s, c (trig of q) are filled, and diag
    holds (iterations, residual, rcond, failing arm). Returns a status code.
    """
    for k in range(3):
        q[_YI[k]] = y[k]
    for k in range(6):
        q[_XI[k]] = x0[k]
    h = np.empty(6)
    hm = np.empty((6, 9))
    jx = np.empty((6, 6))
    jy = np.empty((6, 3))
    piv = np.empty(6, dtype=np.int64)
    _trig(q, s, c)
    res = _constraint(p, s, c, h)
    it = 0
    diag[3] = -1.0
    while not res <= tol:
        if not math.isfinite(res):
            diag[0] = it
            diag[1] = res
            return FK_NON_FINITE
        if it >= max_iter:
            diag[0] = it
            diag[1] = res
            return FK_NO_CONVERGENCE
        _constraint_jacobian(p, s, c, hm)
        _split_jacobian(hm, jx, jy)
        if not _lu(jx, 6, piv):
            diag[0] = it
            diag[1] = res
            return FK_ZERO_PIVOT
        for k in range(6):
            h[k] = -h[k]
        _lu_solve(jx, 6, piv, h)
        for k in range(6):
            q[_XI[k]] += h[k]
        it += 1
        _trig(q, s, c)
        res = _constraint(p, s, c, h)
    diag[0] = it
    diag[1] = res
    _constraint_jacobian(p, s, c, hm)
    _split_jacobian(hm, jx, jy)
    rc = _inverse_rcond(jx, 6, jx_inv)
    diag[2] = rc
    if rc < rcond_min:
        return FK_ILL_CONDITIONED
    for i in range(3):
        if not (0.0 < q[3 * i + 1] < math.pi):
            diag[3] = i
            return FK_CHART_Q2
        if not abs(q[3 * i + 2]) < 0.5 * math.pi:
            diag[3] = i
            return FK_CHART_Q3
    d = np.empty((3, 3))
    for i in range(3):
        k = 3 * i
        l0 = s[k + 1] * s[k + 2]
        l1 = c[k + 1]
        l2 = s[k + 1] * c[k + 2]
        for r in range(3):
            d[r, i] = _ROT[i, r, 0] * l0 + _ROT[i, r, 1] * l1 + _ROT[i, r, 2] * l2
    det = (d[0, 0] * (d[1, 1] * d[2, 2] - d[1, 2] * d[2, 1])
           - d[0, 1] * (d[1, 0] * d[2, 2] - d[1, 2] * d[2, 0])
           + d[0, 2] * (d[1, 0] * d[2, 1] - d[1, 1] * d[2, 0]))
    if det * _ASSEMBLY_SIGN <= 0.0:
        return FK_MIRRORED
    for r in range(6):
        for k in range(3):
            acc = 0.0
            for m in range(6):
                acc += jx_inv[r, m] * jy[m, k]
            dgdy[r, k] = -acc
    return OK


@_njit
def _dgdy_at(p: FloatArray, q: FloatArray, dgdy: FloatArray) -> float:
    """Write dg/dy at q into dgdy; return rcond(dh/dx)."""
    s = np.empty(9)
    c = np.empty(9)
    _trig(q, s, c)
    hm = np.empty((6, 9))
    jx = np.empty((6, 6))
    jy = np.empty((6, 3))
    inv = np.empty((6, 6))
    _constraint_jacobian(p, s, c, hm)
    _split_jacobian(hm, jx, jy)
    rc = _inverse_rcond(jx, 6, inv)
    for r in range(6):
        for k in range(3):
            acc = 0.0
            for m in range(6):
                acc += inv[r, m] * jy[m, k]
            dgdy[r, k] = -acc
    return rc


@_njit
def _control_jacobian(p: FloatArray, s: FloatArray, c: FloatArray, dgdy: FloatArray,
                      jc: FloatArray) -> None:
    """Write J_c = J_psi(q1) T_1 (3, 3) into jc (eqs. 13-14)."""
    j = np.empty((3, 3))
    _arm_jac_local(p, s, c, 0, j)
    for r in range(3):
        for k in range(3):
            v = j[r, 1] * dgdy[0, k] + j[r, 2] * dgdy[1, k]
            if k == 0:
                v += j[r, 0]
            jc[r, k] = v


# ---------------------------------------------------------------- dynamics kernels
@_njit
def _mass_blocks(p: FloatArray, s: FloatArray, c: FloatArray, mb: FloatArray) -> None:
    """Write the three 3x3 arm inertia blocks into mb (3, 3, 3)."""
    a = p[_ALPHA]
    b = p[_BETA]
    g = p[_GAMMA]
    for i in range(3):
        k = 3 * i
        s1, c1, s2, c2, s3, c3 = s[k], c[k], s[k + 1], c[k + 1], s[k + 2], c[k + 2]
        f = s1 * s2 + c1 * c2 * c3
        e = -c1 * s2 * s3
        mb[i, 0, 0] = a
        mb[i, 0, 1] = b * f
        mb[i, 0, 2] = b * e
        mb[i, 1, 0] = b * f
        mb[i, 1, 1] = g
        mb[i, 1, 2] = 0.0
        mb[i, 2, 0] = b * e
        mb[i, 2, 1] = 0.0
        mb[i, 2, 2] = g * s2 * s2


@_njit
def _coriolis(p: FloatArray, s: FloatArray, c: FloatArray, v: FloatArray,
              out: FloatArray) -> None:
    """Write C(q, v) (9,) into out."""
    b = p[_BETA]
    g = p[_GAMMA]
    for i in range(3):
        k = 3 * i
        s1, c1, s2, c2, s3, c3 = s[k], c[k], s[k + 1], c[k + 1], s[k + 2], c[k + 2]
        w1, w2, w3 = v[k], v[k + 1], v[k + 2]
        out[k] = b * ((s1 * c2 - c1 * s2 * c3) * w2 * w2 - 2.0 * c1 * c2 * s3 * w2 * w3
                      - c1 * s2 * c3 * w3 * w3)
        out[k + 1] = b * (c1 * s2 - s1 * c2 * c3) * w1 * w1 - g * s2 * c2 * w3 * w3
        out[k + 2] = b * s1 * s2 * s3 * w1 * w1 + 2.0 * g * s2 * c2 * w2 * w3


@_njit
def _gravity(p: FloatArray, s: FloatArray, c: FloatArray, out: FloatArray) -> None:
    """Write G(q) (9,) into out."""
    k1 = p[_K1]
    k2 = p[_K2]
    for i in range(3):
        k = 3 * i
        out[k] = -k1 * c[k]
        out[k + 1] = -k2 * c[k + 1] * c[k + 2]
        out[k + 2] = k2 * s[k + 1] * s[k + 2]


@_njit
def _dae(p: FloatArray, q: FloatArray, v: FloatArray, servo: FloatArray, tau_v: FloatArray,
         rcond_min: float, vdot: FloatArray, lam: FloatArray, diag: FloatArray) -> int:
    """Solve the Baumgarte DAE (eq. 2) for v_dot (9,) and lambda (6,) (Schur complement)."""
    s = np.empty(9)
    c = np.empty(9)
    _trig(q, s, c)
    hm = np.empty((6, 9))
    _constraint_jacobian(p, s, c, hm)
    hht = np.empty((6, 6))
    for r in range(6):
        for k in range(6):
            acc = 0.0
            for m in range(9):
                acc += hm[r, m] * hm[k, m]
            hht[r, k] = acc
    inv6 = np.empty((6, 6))
    rc = _inverse_rcond(hht, 6, inv6)
    diag[0] = rc
    if not rc >= rcond_min:
        return DAE_SINGULAR
    mb = np.empty((3, 3, 3))
    _mass_blocks(p, s, c, mb)
    force = np.empty(9)
    cor = np.empty(9)
    grav = np.empty(9)
    _coriolis(p, s, c, v, cor)
    _gravity(p, s, c, grav)
    d = (p[_D1], p[_D2], p[_D3])
    for k in range(9):
        force[k] = tau_v[k] - cor[k] - d[k % 3] * v[k] - grav[k]
    for i in range(3):
        force[3 * i] += servo[i]
    # Y = M^-1 H^T (9 x 6) and M^-1 F, block by block.
    ymat = np.empty((9, 6))
    minv_f = np.empty(9)
    blk = np.empty((3, 3))
    piv = np.empty(3, dtype=np.int64)
    col = np.empty(3)
    for i in range(3):
        for r in range(3):
            for k in range(3):
                blk[r, k] = mb[i, r, k]
        _lu(blk, 3, piv)
        for k in range(6):
            for r in range(3):
                col[r] = hm[k, 3 * i + r]
            _lu_solve(blk, 3, piv, col)
            for r in range(3):
                ymat[3 * i + r, k] = col[r]
        for r in range(3):
            col[r] = force[3 * i + r]
        _lu_solve(blk, 3, piv, col)
        for r in range(3):
            minv_f[3 * i + r] = col[r]
    hdv = np.empty(6)
    _hdot_v(p, s, c, v, hdv)
    h = np.empty(6)
    _constraint(p, s, c, h)
    schur = np.empty((6, 6))
    rhs = np.empty(6)
    for r in range(6):
        hv = 0.0
        hmf = 0.0
        for m in range(9):
            hv += hm[r, m] * v[m]
            hmf += hm[r, m] * minv_f[m]
        rhs[r] = -(hdv[r] + p[_A1] * hv + p[_A0] * h[r]) - hmf
        for k in range(6):
            acc = 0.0
            for m in range(9):
                acc += hm[r, m] * ymat[m, k]
            schur[r, k] = acc
    piv6 = np.empty(6, dtype=np.int64)
    if not _lu(schur, 6, piv6):
        return DAE_SINGULAR
    _lu_solve(schur, 6, piv6, rhs)
    for r in range(6):
        lam[r] = rhs[r]
    for m in range(9):
        acc = minv_f[m]
        for k in range(6):
            acc += ymat[m, k] * rhs[k]
        vdot[m] = acc
    return OK


@_njit
def _rk4(p: FloatArray, q: FloatArray, v: FloatArray, dt: float, n_steps: int,
         servo: FloatArray, tau_v: FloatArray, rcond_min: float, diag: FloatArray) -> int:
    """Advance q, v (in place) by n_steps classical RK4 steps of dt with inputs held."""
    lam = np.empty(6)
    k1 = np.empty(9)
    k2 = np.empty(9)
    k3 = np.empty(9)
    k4 = np.empty(9)
    qs = np.empty(9)
    v2 = np.empty(9)
    v3 = np.empty(9)
    v4 = np.empty(9)
    half = 0.5 * dt
    for _ in range(n_steps):
        st = _dae(p, q, v, servo, tau_v, rcond_min, k1, lam, diag)
        if st != OK:
            return st
        for m in range(9):
            v2[m] = v[m] + half * k1[m]
            qs[m] = q[m] + half * v[m]
        st = _dae(p, qs, v2, servo, tau_v, rcond_min, k2, lam, diag)
        if st != OK:
            return st
        for m in range(9):
            v3[m] = v[m] + half * k2[m]
            qs[m] = q[m] + half * v2[m]
        st = _dae(p, qs, v3, servo, tau_v, rcond_min, k3, lam, diag)
        if st != OK:
            return st
        for m in range(9):
            v4[m] = v[m] + dt * k3[m]
            qs[m] = q[m] + dt * v3[m]
        st = _dae(p, qs, v4, servo, tau_v, rcond_min, k4, lam, diag)
        if st != OK:
            return st
        for m in range(9):
            q[m] = q[m] + dt / 6.0 * (v[m] + 2.0 * v2[m] + 2.0 * v3[m] + v4[m])
            v[m] = v[m] + dt / 6.0 * (k1[m] + 2.0 * k2[m] + 2.0 * k3[m] + k4[m])
    return OK


# ---------------------------------------------------------------- control kernels
@_njit
def _reduced_inertia(p: FloatArray, s: FloatArray, c: FloatArray, dgdy: FloatArray,
                     mode: int, my: FloatArray) -> None:
    """Write M_y (3, 3): T^T M T (mode 0, projected) or M11 + M12 dg/dy (mode 1, paper)."""
    mb = np.empty((3, 3, 3))
    _mass_blocks(p, s, c, mb)
    t = np.zeros((3, 3))
    mt = np.empty((3, 3))
    for r in range(3):
        for k in range(3):
            my[r, k] = 0.0
    for i in range(3):
        for k in range(3):
            t[0, k] = 1.0 if k == i else 0.0
            t[1, k] = dgdy[2 * i, k]
            t[2, k] = dgdy[2 * i + 1, k]
        for r in range(3):
            for k in range(3):
                mt[r, k] = mb[i, r, 0] * t[0, k] + mb[i, r, 1] * t[1, k] + mb[i, r, 2] * t[2, k]
        if mode == 0:
            for r in range(3):
                for k in range(3):
                    my[r, k] += t[0, r] * mt[0, k] + t[1, r] * mt[1, k] + t[2, r] * mt[2, k]
        else:
            for k in range(3):
                my[i, k] = mt[0, k]


@_njit
def _tau_u(p: FloatArray, s: FloatArray, c: FloatArray, dgdy: FloatArray,
           out: FloatArray) -> None:
    """Write the gravity compensation tau_u = T^T G (3,) (eq. 15) into out."""
    grav = np.empty(9)
    _gravity(p, s, c, grav)
    for k in range(3):
        acc = grav[_YI[k]]
        for m in range(6):
            acc += dgdy[m, k] * grav[_XI[m]]
        out[k] = acc


@_njit
def _solve3(a: FloatArray, b: FloatArray, out: FloatArray) -> bool:
    """Solve the 3x3 system a out = b (partial pivoting)."""
    lu = a.copy()
    piv = np.empty(3, dtype=np.int64)
    for k in range(3):
        out[k] = b[k]
    if not _lu(lu, 3, piv):
        return False
    _lu_solve(lu, 3, piv, out)
    return True


@_njit
def _control_step(p: FloatArray, y: FloatArray, ydot: FloatArray, q_state: FloatArray,
                  dgdy_state: FloatArray, cmd: FloatArray, cfg: FloatArray,
                  sched_h: FloatArray, sched_kp: FloatArray, sched_kv: FloatArray,
                  out: FloatArray, diag: FloatArray) -> int:
    """One control sample (Fig. 3): FK, J_c, tau_u, M_y, the law, saturation.

    q_state (9,) and dgdy_state (6, 3) hold the previous sample on entry and this
    sample's values on a successful return.
    """
    x0 = np.empty(6)
    if cfg[G_USE_PRED] != 0.0:
        for k in range(6):
            acc = q_state[_XI[k]]
            for m in range(3):
                acc += dgdy_state[k, m] * (y[m] - q_state[_YI[m]])
            x0[k] = acc
    else:
        for k in range(6):
            x0[k] = q_state[_XI[k]]
    q = np.empty(9)
    dgdy = np.empty((6, 3))
    jx_inv = np.empty((6, 6))
    s = np.empty(9)
    c = np.empty(9)
    st = _fk(p, y, x0, cfg[G_TOL], int(cfg[G_MAX_ITER]), cfg[G_RCOND_MIN], q, dgdy, jx_inv,
             s, c, diag)
    if st != OK:
        return st
    jc = np.empty((3, 3))
    _control_jacobian(p, s, c, dgdy, jc)
    z = np.empty(3)
    _arm_psi(p, s, c, 0, z)
    zdot = np.empty(3)
    for r in range(3):
        zdot[r] = jc[r, 0] * ydot[0] + jc[r, 1] * ydot[1] + jc[r, 2] * ydot[2]
    kp = np.empty(3)
    kv = np.empty(3)
    for r in range(3):
        kp[r] = cmd[C_KP + r]
        kv[r] = cmd[C_KV + r]
    if cfg[G_USE_SCHED] != 0.0:
        i, f = rules.schedule_segment(sched_h, cfg[G_BOARD_Z] - z[2], cfg[G_SMOOTH] != 0.0)
        w = cfg[G_WEIGHT]
        for r in range(3):       # GainSchedule.evaluate_height, then the ramp onto it
            if f == 0.0:
                kps, kvs = sched_kp[i, r], sched_kv[i, r]
            else:
                kps = rules.lerp(sched_kp[i, r], sched_kp[i + 1, r], f)
                kvs = rules.lerp(sched_kv[i, r], sched_kv[i + 1, r], f)
            kp[r] = rules.lerp(kp[r], kps, w)
            kv[r] = rules.lerp(kv[r], kvs, w)
    vcmd = np.empty(3)
    for r in range(3):
        vcmd[r] = rules.task_space_acceleration(kp[r], cmd[C_R + r], z[r], kv[r],
                                                cmd[C_RDOT + r], zdot[r], cmd[C_RDDOT + r])
        vcmd[r] += cmd[C_VTAC + r]
    tau_u = np.empty(3)
    _tau_u(p, s, c, dgdy, tau_u)
    mode = int(cfg[G_INERTIA])
    my = np.empty((3, 3))
    _reduced_inertia(p, s, c, dgdy, mode, my)
    u = np.empty(3)
    xi = np.empty(3)
    if cfg[G_LAW] == 0.0:
        if not _solve3(jc, vcmd, xi):
            diag[2] = 0.0
            return FK_ILL_CONDITIONED
        for r in range(3):
            u[r] = my[r, 0] * xi[0] + my[r, 1] * xi[1] + my[r, 2] * xi[2] + p[_D1] * ydot[r]
    else:
        v = np.zeros(9)
        for k in range(3):
            v[_YI[k]] = ydot[k]
        for k in range(6):
            v[_XI[k]] = dgdy[k, 0] * ydot[0] + dgdy[k, 1] * ydot[1] + dgdy[k, 2] * ydot[2]
        hdv = np.empty(6)
        _hdot_v(p, s, c, v, hdv)
        wv = np.zeros(9)
        for k in range(6):
            acc = 0.0
            for m in range(6):
                acc += jx_inv[k, m] * hdv[m]
            wv[_XI[k]] = -acc
        mb = np.empty((3, 3, 3))
        _mass_blocks(p, s, c, mb)
        cor = np.empty(9)
        _coriolis(p, s, c, v, cor)
        total = np.empty(9)
        d = (p[_D1], p[_D2], p[_D3])
        for i in range(3):
            for r in range(3):
                acc = cor[3 * i + r] + d[r] * v[3 * i + r]
                for m in range(3):
                    acc += mb[i, r, m] * wv[3 * i + m]
                total[3 * i + r] = acc
        a = np.empty(3)
        for k in range(3):
            if mode == 0:
                acc = total[_YI[k]]
                for m in range(6):
                    acc += dgdy[m, k] * total[_XI[m]]
                a[k] = acc
            else:
                a[k] = total[_YI[k]]
        j1 = np.empty((3, 3))
        _arm_jac_local(p, s, c, 0, j1)
        b1 = np.empty(3)
        _arm_bias_local(p, s, c, v, 0, b1)
        rhs = np.empty(3)
        for r in range(3):
            jd = j1[r, 0] * wv[0] + j1[r, 1] * wv[1] + j1[r, 2] * wv[2] + b1[r]
            rhs[r] = vcmd[r] - jd
        if not _solve3(jc, rhs, xi):
            diag[2] = 0.0
            return FK_ILL_CONDITIONED
        for r in range(3):
            u[r] = my[r, 0] * xi[0] + my[r, 1] * xi[1] + my[r, 2] * xi[2] + a[r]
    limit = cfg[G_TAU_LIMIT]
    for r in range(3):
        t = u[r] + tau_u[r]
        out[O_TAU_UNSAT + r] = t
        if t > limit:
            out[O_TAU + r] = limit
            out[O_SAT + r] = 1.0
        elif t < -limit:
            out[O_TAU + r] = -limit
            out[O_SAT + r] = 1.0
        else:
            out[O_TAU + r] = t
            out[O_SAT + r] = 0.0
        out[O_U + r] = u[r]
        out[O_TAU_U + r] = tau_u[r]
        out[O_Z + r] = z[r]
        out[O_ZDOT + r] = zdot[r]
        out[O_ERR + r] = cmd[C_R + r] - z[r]
        out[O_VCMD + r] = vcmd[r]
        out[O_KP + r] = kp[r]
        out[O_KV + r] = kv[r]
    for k in range(9):
        q_state[k] = q[k]
    for k in range(6):
        for m in range(3):
            dgdy_state[k, m] = dgdy[k, m]
    return OK


@_njit
def _kin_terms(p: FloatArray, q: FloatArray, dgdy: FloatArray, jc: FloatArray,
               my: FloatArray, my_paper: FloatArray, tau_u: FloatArray) -> float:
    """Fill dg/dy, J_c, both M_y and tau_u at q; return rcond(dh/dx)."""
    s = np.empty(9)
    c = np.empty(9)
    _trig(q, s, c)
    rc = _dgdy_at(p, q, dgdy)
    _control_jacobian(p, s, c, dgdy, jc)
    _reduced_inertia(p, s, c, dgdy, 0, my)
    _reduced_inertia(p, s, c, dgdy, 1, my_paper)
    _tau_u(p, s, c, dgdy, tau_u)
    return rc


# ---------------------------------------------------------------- Python API
def _fk_error(status: int, y: FloatArray, q: FloatArray, diag: FloatArray,
              max_iter: int, rcond_min: float) -> Exception:
    """Build the exception the reference raises for a kernel status."""
    it = int(diag[0])
    res = float(diag[1])
    if status == FK_NON_FINITE:
        return ForwardKinematicsError(y, res, 'non-finite iterate (diverged)', it)
    if status == FK_NO_CONVERGENCE:
        return ForwardKinematicsError(y, res, f'no convergence in {max_iter} iterations', it)
    if status == FK_ZERO_PIVOT:
        return ForwardKinematicsSingularityError(
            y, res, 'dh/dx exactly singular during the iteration', it, 0.0)
    if status == FK_ILL_CONDITIONED:
        rc = float(diag[2])
        return ForwardKinematicsSingularityError(
            y, res, f'dh/dx ill-conditioned at the solution, rcond={rc:.3e} < '
            f'{rcond_min:.1e} (type-2 singularity)', it, rc)
    arm = int(diag[3])
    if status == FK_CHART_Q2:
        return ForwardKinematicsError(
            y, res, f'q{arm + 1}2={q[3 * arm + 1]:.6g} rad outside the chart (0, pi)', it)
    if status == FK_CHART_Q3:
        return ForwardKinematicsError(
            y, res, f'q{arm + 1}3={q[3 * arm + 2]:.6g} rad outside the chart (-pi/2, pi/2)',
            it)
    return ForwardKinematicsError(y, res, 'converged to the mirrored assembly mode', it)


def _f64(value: ArrayLike, size: int, name: str) -> FloatArray:
    """Return a contiguous float64 vector of the given size."""
    arr = np.ascontiguousarray(value, dtype=np.float64)
    if arr.shape != (size,):
        raise ValueError(f'{name} must have shape ({size},), got {arr.shape}')
    return arr


def forward_kinematics(y: ArrayLike, params: DeltaParams, x0: ArrayLike | None = None,
                       tol: float = kin.FK_TOL, max_iter: int = kin.FK_MAX_ITER, *,
                       tangent: bool = False,
                       rcond_min: float = kin.FK_RCOND_MIN) -> tuple[FloatArray, int]:
    """Compiled twin of kinematics.forward_kinematics (eq. 7): same arguments and errors."""
    if not AVAILABLE:
        _warn_fallback()
        return kin.forward_kinematics(y, params, x0, tol, max_iter, tangent=tangent,
                                      rcond_min=rcond_min)
    ya = _f64(y, 3, 'y')
    p = params.packed
    if x0 is None:
        x = kin.split_xy(kin.inverse_kinematics(kin.HOME_POSITION, params))[0]
    else:
        x0a = np.ascontiguousarray(x0, dtype=np.float64)
        if x0a.shape == (9,):
            if tangent:
                g = np.empty((6, 3))
                _dgdy_at(p, x0a, g)
                x = x0a[kin.X_INDEX] + g @ (ya - x0a[kin.Y_INDEX])
            else:
                x = x0a[kin.X_INDEX].copy()
        elif x0a.shape == (6,):
            x = x0a.copy()
        else:
            raise ValueError(f'x0 must have shape (6,) or (9,), got {x0a.shape}')
    q = np.empty(9)
    dgdy = np.empty((6, 3))
    inv = np.empty((6, 6))
    s = np.empty(9)
    c = np.empty(9)
    diag = np.zeros(4)
    st = _fk(p, ya, x, float(tol), int(max_iter), float(rcond_min), q, dgdy, inv, s, c, diag)
    if st != OK:
        raise _fk_error(st, ya, q, diag, max_iter, rcond_min)
    return q, int(diag[0])


def kinematic_terms(q: ArrayLike, params: DeltaParams) -> dict[str, Any]:
    """Return dg/dy, J_c, M_y (projected and paper), tau_u and rcond(dh/dx) at q."""
    qa = _f64(q, 9, 'q')
    if not AVAILABLE:
        _warn_fallback()
        g = kin.implicit_jacobian(qa, params, 0.0)
        return {'dgdy': g, 'jc': kin.control_jacobian(qa, params, g),
                'my_projected': ctl.reduced_inertia(qa, params, 'projected', g),
                'my_paper': ctl.reduced_inertia(qa, params, 'paper', g),
                'tau_u': ctl.gravity_compensation(qa, params),
                'rcond': kin.rcond_1(kin.constraint_jacobian(qa, params)[:, kin.X_INDEX])}
    dgdy = np.empty((6, 3))
    jc = np.empty((3, 3))
    my = np.empty((3, 3))
    myp = np.empty((3, 3))
    tau = np.empty(3)
    rc = _kin_terms(params.packed, qa, dgdy, jc, my, myp, tau)
    return {'dgdy': dgdy, 'jc': jc, 'my_projected': my, 'my_paper': myp, 'tau_u': tau,
            'rcond': rc}


def _checked_terms(q: ArrayLike, params: DeltaParams) -> dict[str, Any]:
    """kinematic_terms, raising SingularityError as the reference does."""
    terms = kinematic_terms(q, params)
    if terms['rcond'] < kin.FK_RCOND_MIN:
        raise SingularityError(
            f'dh/dx is ill-conditioned at q={np.round(np.asarray(q), 6).tolist()} rad: '
            f'rcond={terms["rcond"]:.3e} < {kin.FK_RCOND_MIN:.1e} (type-2 singularity)',
            terms['rcond'])
    return terms


def implicit_jacobian(q: ArrayLike, params: DeltaParams) -> FloatArray:
    """Compiled twin of kinematics.implicit_jacobian: dg/dy (6, 3) (eq. 14)."""
    result: FloatArray = _checked_terms(q, params)['dgdy']
    return result


def control_jacobian(q: ArrayLike, params: DeltaParams) -> FloatArray:
    """Compiled twin of kinematics.control_jacobian: J_c (3, 3) (eqs. 13-14)."""
    result: FloatArray = _checked_terms(q, params)['jc']
    return result


def gravity_compensation(q: ArrayLike, params: DeltaParams) -> FloatArray:
    """Compiled twin of control.gravity_compensation: tau_u = T^T G (3,) (eq. 15)."""
    result: FloatArray = _checked_terms(q, params)['tau_u']
    return result


def reduced_inertia(q: ArrayLike, params: DeltaParams,
                    mode: ctl.InertiaMode = 'projected') -> FloatArray:
    """Compiled twin of control.reduced_inertia: M_y (3, 3) (eq. 19)."""
    ctl.check_mode(mode, ctl.INERTIA_MODES, 'inertia_mode')
    result: FloatArray = _checked_terms(q, params)[
        'my_projected' if mode == 'projected' else 'my_paper']
    return result


def _dae_error(q: FloatArray, rc: float) -> SingularityError:
    """Build the reference's SingularityError for a singular constraint Jacobian."""
    return SingularityError(
        f'constraint Jacobian H lost rank at q={np.round(q, 6).tolist()} rad: '
        f'rcond(H H^T)={rc:.3e} < {dyn.DAE_RCOND_MIN:.1e} (workspace edge)', rc)


def _servo(u: ArrayLike, tau_u: ArrayLike | None) -> FloatArray:
    """Return u + tau_u as a float vector (3,)."""
    servo = _f64(u, 3, 'u')
    if tau_u is not None:
        servo = servo + _f64(tau_u, 3, 'tau_u')
    return servo


_ZERO9 = np.zeros(9)


def dae_acceleration(q: ArrayLike, v: ArrayLike, u: ArrayLike, params: DeltaParams,
                     tau_u: ArrayLike | None = None, tau_v: ArrayLike | None = None
                     ) -> tuple[FloatArray, FloatArray]:
    """Compiled twin of dynamics.dae_acceleration: (v_dot (9,), lambda (6,)) (eq. 2)."""
    if not AVAILABLE:
        _warn_fallback()
        return dyn.dae_acceleration(q, v, u, params, tau_u, tau_v)
    qa = _f64(q, 9, 'q')
    tv = _ZERO9 if tau_v is None else _f64(tau_v, 9, 'tau_v')
    vdot = np.empty(9)
    lam = np.empty(6)
    diag = np.zeros(1)
    st = _dae(params.packed, qa, _f64(v, 9, 'v'), _servo(u, tau_u), tv, dyn.DAE_RCOND_MIN,
              vdot, lam, diag)
    if st != OK:
        raise _dae_error(qa, float(diag[0]))
    return vdot, lam


def rk4_step(q: ArrayLike, v: ArrayLike, dt: float, u: ArrayLike, tau_v: ArrayLike | None,
             params: DeltaParams, tau_u: ArrayLike | None = None,
             n_steps: int = 1) -> tuple[FloatArray, FloatArray]:
    """Compiled twin of dynamics.rk4_step; n_steps > 1 chains steps with inputs held."""
    if not AVAILABLE:
        _warn_fallback()
        return _reference_rk4(q, v, dt, u, tau_v, params, tau_u, n_steps)
    qa = _f64(q, 9, 'q').copy()
    va = _f64(v, 9, 'v').copy()
    tv = _ZERO9 if tau_v is None else _f64(tau_v, 9, 'tau_v')
    diag = np.zeros(1)
    st = _rk4(params.packed, qa, va, float(dt), int(n_steps), _servo(u, tau_u), tv,
              dyn.DAE_RCOND_MIN, diag)
    if st != OK:
        raise _dae_error(qa, float(diag[0]))
    return qa, va


@_njit
def _gripper_terms(p: FloatArray, q: FloatArray, v: FloatArray, pos: FloatArray,
                   vel: FloatArray, jv: FloatArray) -> None:
    """Write z = psi(q1) (3,), z_dot = Jv v (3,) and Jv (3, 9) (eq. 9)."""
    s = np.empty(9)
    c = np.empty(9)
    _trig(q, s, c)
    _arm_psi(p, s, c, 0, pos)
    a = np.empty((3, 3))
    for i in range(3):
        _arm_jac(p, s, c, i, a)
        for r in range(3):
            for col in range(3):
                jv[r, 3 * i + col] = a[r, col] / 3.0
    for r in range(3):
        acc = 0.0
        for k in range(9):
            acc += jv[r, k] * v[k]
        vel[r] = acc


@_njit
def _plant_check(p: FloatArray, q: FloatArray, out: FloatArray) -> None:
    """Write (|h(q)|_inf, rcond_1(dh/dx)) into out (2,): the simulator's health check."""
    s = np.empty(9)
    c = np.empty(9)
    _trig(q, s, c)
    h = np.empty(6)
    out[0] = _constraint(p, s, c, h)
    hm = np.empty((6, 9))
    _constraint_jacobian(p, s, c, hm)
    jx = np.empty((6, 6))
    jy = np.empty((6, 3))
    _split_jacobian(hm, jx, jy)
    inv = np.empty((6, 6))
    out[1] = _inverse_rcond(jx, 6, inv)


def gripper_terms(q: ArrayLike, v: ArrayLike,
                  params: DeltaParams) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Return (z (3,), z_dot = Jv v (3,), Jv (3, 9)) for the simulator's world coupling."""
    qa = _f64(q, 9, 'q')
    va = _f64(v, 9, 'v')
    if not AVAILABLE:
        jv = kin.virtual_jacobian(qa, params)
        return kin.end_effector_position(qa, params), jv @ va, jv
    pos, vel, jv = np.empty(3), np.empty(3), np.empty((3, 9))
    _gripper_terms(params.packed, qa, va, pos, vel, jv)
    return pos, vel, jv


def plant_check(q: ArrayLike, params: DeltaParams) -> tuple[float, float]:
    """Return (|h(q)|_inf in m, rcond_1 of dh/dx): closure and distance to singularity."""
    qa = _f64(q, 9, 'q')
    if not AVAILABLE:
        h = float(np.max(np.abs(kin.constraint(qa, params))))
        return h, kin.rcond_1(kin.constraint_jacobian(qa, params)[:, kin.X_INDEX])
    out = np.empty(2)
    _plant_check(params.packed, qa, out)
    return float(out[0]), float(out[1])


_MODE_CODE = {'projected': 0.0, 'paper': 1.0}
_LAW_CODE = {'approximate': 0.0, 'exact': 1.0}


class _Step:
    """Preallocated buffers of one compiled control step."""

    def __init__(self, params: DeltaParams, inertia_mode: str, law: str, tau_limit: float,
                 fk_tol: float, fk_max_iter: int, rcond_min: float) -> None:
        self.p = params.packed
        self.cmd = np.zeros(C_SIZE)
        self.cfg = np.zeros(G_SIZE)
        self.cfg[G_INERTIA] = _MODE_CODE[inertia_mode]
        self.cfg[G_LAW] = _LAW_CODE[law]
        self.cfg[G_TAU_LIMIT] = tau_limit
        self.cfg[G_TOL] = fk_tol
        self.cfg[G_MAX_ITER] = fk_max_iter
        self.cfg[G_RCOND_MIN] = rcond_min
        self.y = np.zeros(3)
        self.ydot = np.zeros(3)
        self.out = np.zeros(O_SIZE)
        self.diag = np.zeros(4)
        self.sched_h = np.zeros(1)
        self.sched_kp = np.zeros((1, 3))
        self.sched_kv = np.zeros((1, 3))
        self.max_iter = fk_max_iter
        self.rcond_min = rcond_min

    def set_schedule(self, schedule: ctl.GainSchedule | None) -> None:
        """Load a gain schedule into the buffers (None: no schedule)."""
        if schedule is None:
            self.cfg[G_USE_SCHED] = 0.0
            return
        self.sched_h = np.ascontiguousarray(schedule.heights, dtype=np.float64)
        self.sched_kp = np.ascontiguousarray(schedule.kp, dtype=np.float64)
        self.sched_kv = np.ascontiguousarray(schedule.kv, dtype=np.float64)
        self.cfg[G_USE_SCHED] = 1.0
        self.cfg[G_BOARD_Z] = schedule.board_z
        self.cfg[G_SMOOTH] = 1.0 if schedule.smooth else 0.0

    def run(self, q_state: FloatArray, dgdy_state: FloatArray, use_pred: bool, y: ArrayLike,
            ydot: ArrayLike, r: ArrayLike, rdot: ArrayLike, rddot: ArrayLike, kp: ArrayLike,
            kv: ArrayLike, v_tactile: ArrayLike, weight: float) -> ctl.ControlStepResult:
        """Run the kernel, updating q_state and dgdy_state in place; build the result."""
        cmd = self.cmd
        cmd[0:3] = r
        cmd[3:6] = rdot
        cmd[6:9] = rddot
        cmd[9:12] = kp
        cmd[12:15] = kv
        cmd[15:18] = v_tactile
        self.y[:] = y
        self.ydot[:] = ydot
        cfg = self.cfg
        cfg[G_USE_PRED] = 1.0 if use_pred else 0.0
        cfg[G_WEIGHT] = weight
        st = _control_step(self.p, self.y, self.ydot, q_state, dgdy_state, cmd, cfg,
                           self.sched_h, self.sched_kp, self.sched_kv, self.out, self.diag)
        if st != OK:
            raise _fk_error(st, self.y.copy(), q_state, self.diag, self.max_iter,
                            self.rcond_min)
        o = self.out.copy()
        return ctl.ControlStepResult(
            tau=o[0:3], tau_unsat=o[3:6], u=o[6:9], tau_u=o[9:12], saturated=o[12:15] > 0.5,
            q=q_state.copy(), dgdy=dgdy_state.copy(), z=o[15:18], zdot=o[18:21],
            error=o[21:24], v_cmd=o[24:27], kp=o[27:30], kv=o[30:33],
            iterations=int(self.diag[0]))


def control_step(y: ArrayLike, ydot: ArrayLike, q_prev: ArrayLike, r: ArrayLike,
                 rdot: ArrayLike, rddot: ArrayLike, kp: ArrayLike, kv: ArrayLike,
                 params: DeltaParams, *, dgdy_prev: FloatArray | None = None,
                 v_tactile: ArrayLike | None = None,
                 inertia_mode: ctl.InertiaMode = 'projected', law: ctl.LawMode = 'approximate',
                 tau_limit: float | None = None, fk_tol: float = ctl.CONTROL_FK_TOL,
                 fk_max_iter: int = ctl.CONTROL_FK_MAX_ITER,
                 rcond_min: float = kin.FK_RCOND_MIN,
                 schedule: ctl.GainSchedule | None = None,
                 ramp_weight: float = 1.0) -> ctl.ControlStepResult:
    """Compiled twin of control.control_step (Fig. 3): same arguments, result and errors."""
    if not AVAILABLE:
        _warn_fallback()
        return ctl.control_step(
            y, ydot, q_prev, r, rdot, rddot, kp, kv, params, dgdy_prev=dgdy_prev,
            v_tactile=v_tactile, inertia_mode=inertia_mode, law=law, tau_limit=tau_limit,
            fk_tol=fk_tol, fk_max_iter=fk_max_iter, rcond_min=rcond_min, schedule=schedule,
            ramp_weight=ramp_weight)
    ctl.check_mode(inertia_mode, ctl.INERTIA_MODES, 'inertia_mode')
    ctl.check_mode(law, ctl.LAW_MODES, 'law')
    limit = params.tau_peak if tau_limit is None else float(tau_limit)
    step = _Step(params, inertia_mode, law, limit, fk_tol, fk_max_iter, rcond_min)
    step.set_schedule(schedule)
    q_state = _f64(q_prev, 9, 'q_prev').copy()
    dgdy_state = np.zeros((6, 3)) if dgdy_prev is None else np.array(dgdy_prev, dtype=float)
    return step.run(q_state, dgdy_state, dgdy_prev is not None, y, ydot, r, rdot, rddot,
                    kp, kv, np.zeros(3) if v_tactile is None else v_tactile, ramp_weight)


class FastController:
    """Compiled backend of ControllerCore (holds its preallocated buffers)."""

    def __init__(self, core: ControllerCore) -> None:
        """Bind to a ControllerCore; it keeps owning the state and the settings."""
        self.core = core
        self._step = _Step(core.params, core.inertia_mode, core.law, core.tau_limit,
                           core.fk_tol, core.fk_max_iter, core.rcond_min)
        self._schedule: ctl.GainSchedule | None = None
        self._vtac = np.zeros(3)

    def step(self, y: ArrayLike, ydot: ArrayLike, r: ArrayLike, rdot: ArrayLike,
             rddot: ArrayLike, kp: ArrayLike, kv: ArrayLike, dv1: float,
             weight: float) -> ctl.ControlStepResult:
        """Run one sample from the core's previous state."""
        core = self.core
        if core.schedule is not self._schedule:
            self._step.set_schedule(core.schedule)
            self._schedule = core.schedule
        q_state = core.q_prev.copy()
        dgdy_prev = core.dgdy_prev
        use_pred = core.tangent_predictor and dgdy_prev is not None
        dgdy_state = dgdy_prev.copy() if dgdy_prev is not None else np.zeros((6, 3))
        self._vtac[0] = dv1
        return self._step.run(q_state, dgdy_state, use_pred, y, ydot, r, rdot, rddot, kp, kv,
                              self._vtac, weight)


def _reference_rk4(q: ArrayLike, v: ArrayLike, dt: float, u: ArrayLike,
                   tau_v: ArrayLike | None, params: DeltaParams, tau_u: ArrayLike | None = None,
                   n_steps: int = 1) -> tuple[FloatArray, FloatArray]:
    """dynamics.rk4_step chained n_steps times (the reference twin of rk4_step)."""
    qa, va = np.asarray(q, dtype=np.float64), np.asarray(v, dtype=np.float64)
    for _ in range(n_steps):
        qa, va = dyn.rk4_step(qa, va, dt, u, tau_v, params, tau_u)
    return qa, va


def _reference_gripper_terms(q: FloatArray, v: FloatArray, params: DeltaParams
                             ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Return gripper_terms by the reference kinematics: (z, z_dot = Jv v, Jv)."""
    jv = kin.virtual_jacobian(q, params)
    return kin.end_effector_position(q, params), jv @ v, jv


def _reference_plant_check(q: FloatArray, params: DeltaParams) -> tuple[float, float]:
    """Return plant_check by the reference kinematics: (|h(q)|_inf, rcond_1(dh/dx))."""
    h = float(np.max(np.abs(kin.constraint(q, params))))
    return h, kin.rcond_1(kin.constraint_jacobian(q, params)[:, kin.X_INDEX])


@dataclasses.dataclass(frozen=True)
class BackendFunctions:
    """The functions a simulator or controller needs, from one backend."""

    name: str
    """'fast' or 'reference' (the one actually in use)."""
    forward_kinematics: Callable[..., tuple[FloatArray, int]]
    """forward_kinematics(y, params, x0=None, tol, max_iter, tangent=, rcond_min=)."""
    control_jacobian: Callable[..., FloatArray]
    """control_jacobian(q, params)."""
    gravity_compensation: Callable[..., FloatArray]
    """gravity_compensation(q, params)."""
    reduced_inertia: Callable[..., FloatArray]
    """reduced_inertia(q, params, mode='projected')."""
    dae_acceleration: Callable[..., tuple[FloatArray, FloatArray]]
    """dae_acceleration(q, v, u, params, tau_u=None, tau_v=None)."""
    rk4_step: Callable[..., tuple[FloatArray, FloatArray]]
    """rk4_step(q, v, dt, u, tau_v, params, tau_u=None, n_steps=1)."""
    control_step: Callable[..., ctl.ControlStepResult]
    """control_step(y, ydot, q_prev, r, rdot, rddot, kp, kv, params, **options)."""
    gripper_terms: Callable[..., tuple[FloatArray, FloatArray, FloatArray]]
    """gripper_terms(q, v, params): (z, z_dot, Jv), the simulator's world coupling."""
    plant_check: Callable[..., tuple[float, float]]
    """plant_check(q, params): (|h|_inf, rcond_1(dh/dx)), the simulator's health check."""


def select(backend: str = 'fast') -> BackendFunctions:
    """Return the functions of backend 'fast' (numba; reference if unavailable) or 'reference'."""
    ctl.check_mode(backend, ctl.BACKENDS, 'backend')
    if backend == 'fast' and AVAILABLE:
        return BackendFunctions('fast', forward_kinematics, control_jacobian,
                                gravity_compensation, reduced_inertia, dae_acceleration,
                                rk4_step, control_step, gripper_terms, plant_check)
    if backend == 'fast':
        _warn_fallback()
    return BackendFunctions('reference', kin.forward_kinematics, kin.control_jacobian,
                            ctl.gravity_compensation, ctl.reduced_inertia,
                            dyn.dae_acceleration, _reference_rk4, ctl.control_step,
                            _reference_gripper_terms, _reference_plant_check)


def warm_up(params: DeltaParams | None = None) -> float:
    """Compile (or load from the cache) every kernel; return the seconds it took."""
    import time
    t0 = time.perf_counter()
    if not AVAILABLE:
        return 0.0
    p = DeltaParams() if params is None else params
    q = kin.inverse_kinematics(kin.HOME_POSITION, p)
    y = q[kin.Y_INDEX]
    forward_kinematics(y, p, q, tangent=True)
    kinematic_terms(q, p)
    dae_acceleration(q, np.zeros(9), np.zeros(3), p)
    rk4_step(q, np.zeros(9), 1e-4, np.zeros(3), None, p)
    gripper_terms(q, np.zeros(9), p)
    plant_check(q, p)
    sched = ctl.GainSchedule(0.5, [0.0, 0.1], [[1.0] * 3, [2.0] * 3], [[1.0] * 3, [2.0] * 3])
    for law in ('approximate', 'exact'):
        control_step(y, np.zeros(3), q, kin.HOME_POSITION, np.zeros(3), np.zeros(3),
                     np.ones(3), np.ones(3), p, law=law, schedule=sched)
    return time.perf_counter() - t0
