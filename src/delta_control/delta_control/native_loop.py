"""The per-sample loop of ImpedanceLoop compiled (numba), callable from C without Python.

:class:`delta_control.loop.ImpedanceLoop` stays the specification: readable, and the
authority for every command (arm, gains, schedule, trajectory, gripper, e-stop). This
module is its per-sample half, :meth:`ImpedanceLoop.on_sample`, with
:meth:`ControllerCore.step` and the node's publishing decisions, ported whole to one
numba kernel (``_sample``) over the loop's state held in numpy arrays:

* :class:`NativeLoop` wraps an ImpedanceLoop. A command copies the state from the arrays
  into the ImpedanceLoop (``_pull``: a :class:`delta_control.loop.LoopRecord` given to
  ImpedanceLoop.restore), runs the ImpedanceLoop's own method (so validation, messages and
  semantics are that code's) and copies the state back (``_push``, from
  ImpedanceLoop.record), all under the lock the sample shares. ``NativeLoop.on_sample``
  runs the kernel and returns the same LoopOutput as ImpedanceLoop.on_sample
  (tests/test_native_loop.py checks them equal over scenarios: moving reference, gain
  profile, ramps, schedule, tactile loop, gripper, gaps, non-finite input,
  forward-kinematics failure, e-stop).
* ``step_address()`` is a C function (a numba ``cfunc``) that decodes a
  delta_msgs/HardwareState CDR message, runs the kernel and encodes the
  delta_msgs/HardwareCommand CDR that answers it, touching no Python object: the C
  listener of delta_rt.c (``rt_native``) calls it in the middleware's receive thread and
  publishes the command from there. The node then only reads the kernel's records
  (``record`` below) to publish controller/state and joint_states at their own rates.

Messages are not built in the kernel: it stores a code and its numbers; Python formats the
same text as ImpedanceLoop when it reads them (``message_text``).

One module though over 800 lines: numba compiles the kernels with this module's layout
constants (S_*, R_*, T_*) frozen in as globals, and the copy of the state in and out of the
ImpedanceLoop must change with that layout, in the same file.
"""

from __future__ import annotations

import contextlib
import math
import threading
from typing import Any, ContextManager, Iterator, Optional

import numpy as np
from numpy.typing import NDArray

from delta_control import fast, rules
from delta_control import loop as loop_module
from delta_control.control import ControlStepResult
from delta_control.hardware_bits import FLAG_REQUEST_SAFE_STATE, STATUS_ESTOP
from delta_control.loop import (
    GripperMode,
    ImpedanceLoop,
    LoopOutput,
    LoopRecord,
    LoopState,
    ReferenceTrack,
)
from delta_control.model import DeltaParams
from delta_runtime.rt import (
    body_index,
    CDR_HEADER,
    CDR_LE,
    COMMAND_DTYPE,
    ECHO_LEN,
    STATE_DTYPE,
)

FloatArray = NDArray[np.float64]

AVAILABLE = fast.AVAILABLE
"""The compiled loop needs numba (delta_control.fast)."""


class _Layout:
    """Named slots of a float64 vector, allocated in order."""

    def __init__(self) -> None:
        self.size = 0

    def add(self, n: int = 1) -> int:
        at = self.size
        self.size += n
        return at


# --- the state vector S -----------------------------------------------------------------
_S = _Layout()
S_STATE = _S.add()          # LoopState
S_HAVE_SEQ = _S.add()       # last_seq is not None
S_LAST_SEQ = _S.add()
S_GAP_SAMPLES = _S.add()
S_LAST_T = _S.add()
S_MAX_GAP = _S.add()        # LoopConfig.max_gap_samples
S_PERIOD = _S.add()         # LoopConfig.sample_period
S_HOLD = _S.add(3)
S_FILT = _S.add(2)          # LoopRecord.filtered
S_OVERRIDE = _S.add()       # LoopRecord.override_profile
S_TRACK = _S.add()          # a track is active
S_TRACK_START_SET = _S.add()
S_TRACK_START = _S.add()
S_TRACK_PROFILE = _S.add()  # kp and kv profiles present
S_TRACK_KSTAR = _S.add()    # k_star profile present
S_TRACK_SERIAL = _S.add()   # which ReferenceTrack (NativeLoop keeps the mapping)
S_GRIP_MODE = _S.add()
S_GRIP_TARGET = _S.add()
S_GRIP_SPEED = _S.add()
S_HAVE_DGDY = _S.add()      # ControllerCore._dgdy_prev is not None
S_TANGENT = _S.add()        # ControllerCore.tangent_predictor
S_HAVE_T_PREV = _S.add()
S_T_PREV = _S.add()
S_DT_NOMINAL = _S.add()
S_TAC_F = _S.add(2)         # TactileFilter f1, f2
S_KSTAR = _S.add()
S_KS = _S.add()
S_KP_FROM = _S.add(3)       # GainRamp
S_KV_FROM = _S.add(3)
S_KP_TO = _S.add(3)
S_KV_TO = _S.add(3)
S_RAMP_T0 = _S.add()
S_RAMP_DUR = _S.add()
S_SCHED = _S.add()          # ControllerCore.schedule is not None
S_HAVE_LAST = _S.add()      # ControllerCore.last is not None
S_LAST_OUT = _S.add(fast.O_SIZE)
S_LAST_ITER = _S.add()
S_MSG_SERIAL = _S.add()     # +1 whenever the kernel sets a message
# The message block: code, seq, gap, kernel status, diag[4], y[3], q[9].
M_CODE, M_SEQ, M_GAP, M_STATUS, M_DIAG, M_Y, M_QV = 0, 1, 2, 3, 4, 8, 11
M_SIZE = 20
S_MSG = _S.add(M_SIZE)      # the message block, copied into each record
S_COUNT = _S.add()          # node: samples answered (controller/state decimation)
S_DECIMATION = _S.add()
S_NEXT_JOINT_T = _S.add()
S_JOINT_PERIOD = _S.add()
S_SIZE = _S.size

MSG_GAP, MSG_HW_ESTOP, MSG_NONFINITE, MSG_FK, MSG_TORQUE = 1, 2, 3, 4, 5
MSG_SEQ_BACK, MSG_STAMP_JUMP = 6, 7

# --- a record: what one sample produced (the node's controller/state, joint_states) ----
_R = _Layout()
R_FLAGS = _R.add()          # FLAG_* below; 0: nothing for the node (the C side skips it)
R_COMPUTE_NS = _R.add()     # filled by the C listener: receipt to command published
R_SEQ = _R.add()
R_SEC = _R.add()
R_NANOSEC = _R.add()
R_T = _R.add()
R_TORQUE = _R.add(3)
R_FINGER_VEL = _R.add()
R_SAFE = _R.add()
R_STATE = _R.add()
R_HAS_RES = _R.add()
R_OUT = _R.add(fast.O_SIZE)
R_ITER = _R.add()
R_QV = _R.add(9)
R_DGDY = _R.add(18)
R_REF = _R.add(3)
R_REF_DOT = _R.add(3)
R_TACTILE = _R.add(2)
R_TRAJ_TIME = _R.add()
R_TRAJ_DONE = _R.add()
R_GAP_SAMPLES = _R.add()
R_KSTAR = _R.add()
R_FINGER_POS = _R.add()
R_SERVO_VEL = _R.add(3)
R_TRACK_SERIAL = _R.add()
R_TRACK = _R.add()
R_MSG_SERIAL = _R.add()
R_MSG = _R.add(M_SIZE)
R_SIZE = _R.size

FLAG_STATE, FLAG_JOINTS, FLAG_LATCHED = 1, 2, 4
"""R_FLAGS bits: publish controller/state, publish joint_states, log the latched error."""

# --- the table the C function gets: addresses of the arrays, then sizes ------------------
(T_S, T_QPREV, T_DGDY, T_P, T_CFG, T_SCHED_H, T_SCHED_KP, T_SCHED_KV, T_TT, T_TSTACK, T_TR,
 T_TRD, T_TRDD, T_TKP, T_TKV, T_TKS, T_R) = range(17)
T_M, T_N = 17, 18           # schedule rows, trajectory points
T_SIZE = 19

_P_SIZE = int(DeltaParams().packed.size)
_STATE_LEN = STATE_DTYPE.itemsize
_COMMAND_LEN = COMMAND_DTYPE.itemsize
# Where the C entry reads and writes the messages' fields: indices into views of the CDR
# body (the bytes after the header) as uint64, int32, uint32 or float64, from rt's one
# layout table.
_IN_SEQ = body_index(STATE_DTYPE, 'seq', 8)
_IN_SEC = body_index(STATE_DTYPE, 'sec', 4)
_IN_NANOSEC = body_index(STATE_DTYPE, 'nanosec', 4)
_IN_ANGLE = body_index(STATE_DTYPE, 'servo_angle', 8)
_IN_VELOCITY = body_index(STATE_DTYPE, 'servo_velocity', 8)
_IN_FINGER = body_index(STATE_DTYPE, 'finger_position', 8)
_IN_TACTILE = body_index(STATE_DTYPE, 'tactile_force', 8)
_IN_STATUS = body_index(STATE_DTYPE, 'status', 4)
_OUT_TORQUE = body_index(COMMAND_DTYPE, 'servo_torque', 8)
_OUT_FINGER = body_index(COMMAND_DTYPE, 'finger_velocity', 8)
_OUT_FLAGS = body_index(COMMAND_DTYPE, 'flags', 4)
_ECHO = ECHO_LEN                            # seq and stamp, copied from sample to command
_HEADER = tuple(CDR_LE.to_bytes(CDR_HEADER, 'little'))


_kernel = fast._njit


@_kernel
def _latch(s: FloatArray, code: int, seq: float, gap: float) -> None:
    """ImpedanceLoop._latch with the message as a code (and its numbers)."""
    s[S_STATE] = rules.latched_state(int(s[S_STATE]))
    s[S_MSG_SERIAL] += 1.0
    s[S_MSG + M_CODE] = code
    s[S_MSG + M_SEQ] = seq
    s[S_MSG + M_GAP] = gap
    s[S_TRACK] = 0.0


@_kernel
def _finish(s: FloatArray, rec: FloatArray, seq: float, t: float, safe: bool, has_res: bool,
            prev_state: int) -> None:
    """Fill the record's common fields and the node's publishing flags."""
    rec[R_SEQ] = seq
    rec[R_T] = t
    rec[R_SAFE] = 1.0 if safe else 0.0
    st = int(s[S_STATE])
    rec[R_STATE] = st
    rec[R_HAS_RES] = 1.0 if has_res else 0.0
    rec[R_GAP_SAMPLES] = s[S_GAP_SAMPLES]
    rec[R_KSTAR] = s[S_KSTAR]
    rec[R_TRACK_SERIAL] = s[S_TRACK_SERIAL]
    rec[R_TRACK] = s[S_TRACK]
    rec[R_MSG_SERIAL] = s[S_MSG_SERIAL]
    for k in range(M_SIZE):
        rec[R_MSG + k] = s[S_MSG + k]
    flags = 0
    if st != prev_state and (st == rules.ERROR or st == rules.ESTOP):
        flags |= FLAG_LATCHED
    s[S_COUNT] += 1.0
    if s[S_COUNT] % s[S_DECIMATION] == 0.0:
        flags |= FLAG_STATE
    if has_res and t >= s[S_NEXT_JOINT_T]:
        s[S_NEXT_JOINT_T] = t + s[S_JOINT_PERIOD]
        flags |= FLAG_JOINTS
    rec[R_FLAGS] = flags


@_kernel
def _safe(s: FloatArray, rec: FloatArray) -> None:
    """ImpedanceLoop._safe: zero torque, the hold pose, the last filtered forces."""
    for k in range(3):
        rec[R_TORQUE + k] = 0.0
        rec[R_REF + k] = s[S_HOLD + k]
        rec[R_REF_DOT + k] = 0.0
    rec[R_FINGER_VEL] = 0.0
    rec[R_TACTILE] = s[S_FILT]
    rec[R_TACTILE + 1] = s[S_FILT + 1]
    rec[R_TRAJ_TIME] = 0.0
    rec[R_TRAJ_DONE] = 1.0


@_kernel
def _sample(s: FloatArray, qprev: FloatArray, dgdy: FloatArray, p: FloatArray, cfg: FloatArray,
            sched_h: FloatArray, sched_kp: FloatArray, sched_kv: FloatArray, tt: FloatArray,
            tstack: FloatArray, tr: FloatArray, trd: FloatArray, trdd: FloatArray,
            tkp: FloatArray, tkv: FloatArray, tks: FloatArray, rec: FloatArray, seq: float,
            t: float, y: FloatArray, yd: FloatArray, f1: float, f2: float, finger: float,
            estop: bool) -> None:
    """ImpedanceLoop.on_sample (with ControllerCore.step): the command for one sample."""
    prev_state = int(s[S_STATE])
    if s[S_HAVE_SEQ] != 0.0:                     # ImpedanceLoop.on_sample's checks
        last = s[S_LAST_SEQ]
        dt, period = t - s[S_LAST_T], s[S_PERIOD]
        back, lost, gap_latches, jumped = rules.sequence_check(
            last, seq, dt, int(s[S_STATE]) == rules.ARMED, s[S_MAX_GAP], period)
        if back:
            _latch(s, MSG_SEQ_BACK, seq, last)
        s[S_GAP_SAMPLES] += lost
        if gap_latches:
            _latch(s, MSG_GAP, seq, lost)
        if jumped:
            _latch(s, MSG_STAMP_JUMP, seq, seq - last)
            s[S_MSG + M_DIAG] = dt
            s[S_MSG + M_DIAG + 1] = period
    s[S_HAVE_SEQ] = 1.0
    s[S_LAST_SEQ] = seq
    s[S_LAST_T] = t
    if estop and int(s[S_STATE]) != rules.ESTOP:
        s[S_STATE] = rules.ESTOP
        s[S_MSG_SERIAL] += 1.0
        s[S_MSG + M_CODE] = MSG_HW_ESTOP
        s[S_TRACK] = 0.0
    finite = math.isfinite(f1) and math.isfinite(f2) and math.isfinite(finger)
    for k in range(3):
        finite = finite and math.isfinite(y[k]) and math.isfinite(yd[k])
    if not finite:
        _latch(s, MSG_NONFINITE, seq, 0.0)
        _safe(s, rec)
        _finish(s, rec, seq, t, True, False, prev_state)
        return

    r = np.empty(3)
    rd = np.zeros(3)
    rdd = np.zeros(3)
    for k in range(3):
        r[k] = s[S_HOLD + k]
    t_rel = 0.0
    done = True
    if s[S_TRACK] != 0.0 and int(s[S_STATE]) == rules.ARMED:
        if s[S_TRACK_START_SET] == 0.0:
            s[S_TRACK_START] = t
            s[S_TRACK_START_SET] = 1.0
        t_rel = t - s[S_TRACK_START]
        n = tt.shape[0]
        i = 0
        w = 0.0
        where = 0
        if t_rel >= 0.0:                            # ReferenceTrack.sample
            where, i, w = rules.track_segment(tt, t_rel)
        if t_rel < 0.0:                             # it starts later: hold the pose
            done = False
        elif where < 0:
            for k in range(3):
                r[k] = tr[0, k]
                rd[k] = trd[0, k]
                rdd[k] = trdd[0, k]
            done = n == 1
        elif where > 0:
            for k in range(3):
                r[k] = tr[n - 1, k]
        else:
            rows = _hermite_rows(w, tt[i + 1] - tt[i])
            for k in range(3):
                a = 0.0
                b = 0.0
                c = 0.0
                for m in range(6):
                    v = tstack[i, m, k]
                    a += rows[0, m] * v
                    b += rows[1, m] * v
                    c += rows[2, m] * v
                r[k], rd[k], rdd[k] = a, b, c
            done = False
        if s[S_OVERRIDE] == 0.0 and s[S_TRACK_PROFILE] != 0.0 and t_rel >= 0.0:  # hold_gains
            s[S_SCHED] = 0.0
            j, wj = rules.profile_point(n, i, w)     # loop._lerp_row
            for k in range(3):
                gp = rules.lerp(tkp[i, k], tkp[j, k], wj)
                gv = rules.lerp(tkv[i, k], tkv[j, k], wj)
                s[S_KP_FROM + k] = gp
                s[S_KP_TO + k] = gp
                s[S_KV_FROM + k] = gv
                s[S_KV_TO + k] = gv
            s[S_RAMP_DUR] = 0.0
            if s[S_TRACK_KSTAR] != 0.0:
                s[S_KSTAR] = tks[i]
        if done and t_rel >= 0.0:
            for k in range(3):
                s[S_HOLD + k] = tr[n - 1, k]

    # ControllerCore.step
    dt = s[S_DT_NOMINAL] if s[S_HAVE_T_PREV] == 0.0 else t - s[S_T_PREV]
    s[S_TAC_F], s[S_TAC_F + 1], dv1 = rules.tactile_step(     # TactileFilter.update
        s[S_TAC_F], s[S_TAC_F + 1], f1, f2, s[S_KS], s[S_KSTAR], dt)
    weight = rules.ramp_weight(t, s[S_RAMP_T0], s[S_RAMP_DUR])     # GainRamp.weight
    cmd = np.empty(fast.C_SIZE)
    for k in range(3):
        cmd[fast.C_R + k] = r[k]
        cmd[fast.C_RDOT + k] = rd[k]
        cmd[fast.C_RDDOT + k] = rdd[k]
        cmd[fast.C_VTAC + k] = 0.0
        kf, kt = s[S_KP_FROM + k], s[S_KP_TO + k]
        vf, vt = s[S_KV_FROM + k], s[S_KV_TO + k]
        if s[S_SCHED] != 0.0:                       # from-gains; the kernel blends
            cmd[fast.C_KP + k] = kf
            cmd[fast.C_KV + k] = vf
        else:                                       # GainRamp.evaluate
            cmd[fast.C_KP + k] = rules.ramp_gain(kf, kt, weight)
            cmd[fast.C_KV + k] = rules.ramp_gain(vf, vt, weight)
    cmd[fast.C_VTAC] = dv1
    cfg[fast.G_USE_SCHED] = s[S_SCHED]
    cfg[fast.G_WEIGHT] = weight if s[S_SCHED] != 0.0 else 1.0
    cfg[fast.G_USE_PRED] = 1.0 if (s[S_TANGENT] != 0.0 and s[S_HAVE_DGDY] != 0.0) else 0.0
    out = np.empty(fast.O_SIZE)
    diag = np.zeros(4)
    # qprev and dgdy (ControllerCore's q_prev, dgdy_prev, also ImpedanceLoop._q and the
    # last result's q, dgdy) are updated in place on success only.
    status = fast._control_step(p, y, yd, qprev, dgdy, cmd, cfg, sched_h, sched_kp, sched_kv,
                                out, diag)
    if status != fast.OK:
        _latch(s, MSG_FK, seq, 0.0)
        s[S_MSG + M_STATUS] = status
        for k in range(4):
            s[S_MSG + M_DIAG + k] = diag[k]
        for k in range(3):
            s[S_MSG + M_Y + k] = y[k]
        for k in range(9):
            s[S_MSG + M_QV + k] = qprev[k]
        _safe(s, rec)
        _finish(s, rec, seq, t, True, False, prev_state)
        return
    for k in range(9):
        rec[R_QV + k] = qprev[k]
    for a in range(6):
        for b in range(3):
            rec[R_DGDY + 3 * a + b] = dgdy[a, b]
    s[S_HAVE_DGDY] = 1.0
    s[S_T_PREV] = t
    s[S_HAVE_T_PREV] = 1.0
    s[S_HAVE_LAST] = 1.0
    for k in range(fast.O_SIZE):
        s[S_LAST_OUT + k] = out[k]
        rec[R_OUT + k] = out[k]
    s[S_LAST_ITER] = diag[0]
    rec[R_ITER] = diag[0]
    s[S_FILT] = s[S_TAC_F]
    s[S_FILT + 1] = s[S_TAC_F + 1]
    tau_ok = True
    for k in range(3):
        tau_ok = tau_ok and math.isfinite(out[fast.O_TAU + k])
    if not tau_ok:
        _latch(s, MSG_TORQUE, seq, 0.0)
        _safe(s, rec)
        _finish(s, rec, seq, t, True, True, prev_state)
        return
    if int(s[S_STATE]) != rules.ARMED:
        _safe(s, rec)
        _finish(s, rec, seq, t, True, True, prev_state)
        return
    vel, mode = rules.gripper_velocity(int(s[S_GRIP_MODE]), s[S_GRIP_TARGET],  # GripperLogic
                                       s[S_GRIP_SPEED], finger)
    s[S_GRIP_MODE] = mode
    for k in range(3):
        rec[R_TORQUE + k] = out[fast.O_TAU + k]
        rec[R_REF + k] = r[k]
        rec[R_REF_DOT + k] = rd[k]
    rec[R_FINGER_VEL] = vel
    rec[R_TACTILE] = s[S_FILT]
    rec[R_TACTILE + 1] = s[S_FILT + 1]
    rec[R_TRAJ_TIME] = t_rel
    rec[R_TRAJ_DONE] = 1.0 if done else 0.0
    _finish(s, rec, seq, t, False, True, prev_state)


# The quintic Hermite basis of the reference (loop._hermite_rows), compiled as it is.
_hermite_rows = _kernel(loop_module._hermite_rows)


if AVAILABLE:
    import numba
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def _as_f64_pointer(typingctx: Any, addr: Any) -> Any:
        """Cast an int64 address to a float64 pointer (for numba.carray)."""
        sig = types.CPointer(types.float64)(types.int64)

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return builder.inttoptr(args[0], context.get_value_type(signature.return_type))

        return sig, codegen

    _CFUNC_SIG = types.int64(types.voidptr, types.CPointer(types.uint8), types.uintp,
                             types.CPointer(types.uint8))

    @numba.cfunc(_CFUNC_SIG, cache=True, error_model='numpy')
    def _step_c(table: Any, buf: Any, length: int, out: Any) -> int:  # pragma: no cover
        """C entry (int64 (*)(void *table, const uint8_t *in, size_t len, uint8_t *out)).

        Decodes a HardwareState (CDR), runs the loop, writes the HardwareCommand CDR
        (56 bytes) into out and returns its length; -1 for a message of the wrong size
        (nothing changes then). Covered through the node and tests/test_native_loop.py.
        """
        if length != _STATE_LEN:
            return -1
        tab = numba.carray(table, (T_SIZE,), np.int64)
        m = tab[T_M]
        n = tab[T_N]
        nm1 = max(n - 1, 0)
        s = numba.carray(_as_f64_pointer(tab[T_S]), (S_SIZE,))  # type: ignore[call-arg]
        qprev = numba.carray(_as_f64_pointer(tab[T_QPREV]), (9,))
        dgdy = numba.carray(_as_f64_pointer(tab[T_DGDY]), (6, 3))
        p = numba.carray(_as_f64_pointer(tab[T_P]), (_P_SIZE,))
        cfg = numba.carray(_as_f64_pointer(tab[T_CFG]), (fast.G_SIZE,))
        sched_h = numba.carray(_as_f64_pointer(tab[T_SCHED_H]), (m,))
        sched_kp = numba.carray(_as_f64_pointer(tab[T_SCHED_KP]), (m, 3))
        sched_kv = numba.carray(_as_f64_pointer(tab[T_SCHED_KV]), (m, 3))
        tt = numba.carray(_as_f64_pointer(tab[T_TT]), (n,))
        tstack = numba.carray(_as_f64_pointer(tab[T_TSTACK]), (nm1, 6, 3))
        tr = numba.carray(_as_f64_pointer(tab[T_TR]), (n, 3))
        trd = numba.carray(_as_f64_pointer(tab[T_TRD]), (n, 3))
        trdd = numba.carray(_as_f64_pointer(tab[T_TRDD]), (n, 3))
        tkp = numba.carray(_as_f64_pointer(tab[T_TKP]), (n, 3))
        tkv = numba.carray(_as_f64_pointer(tab[T_TKV]), (n, 3))
        tks = numba.carray(_as_f64_pointer(tab[T_TKS]), (n,))
        rec = numba.carray(_as_f64_pointer(tab[T_R]), (R_SIZE,))
        src = numba.carray(buf, (_STATE_LEN,))
        body = np.empty(_STATE_LEN - CDR_HEADER, np.uint8)   # 8-aligned copy of the body
        for k in range(_STATE_LEN - CDR_HEADER):
            body[k] = src[CDR_HEADER + k]
        u64 = body.view(np.uint64)
        i32 = body.view(np.int32)
        u32 = body.view(np.uint32)
        f64 = body.view(np.float64)
        sec = i32[_IN_SEC]
        nanosec = u32[_IN_NANOSEC]
        y = f64[_IN_ANGLE:_IN_ANGLE + 3].copy()
        yd = f64[_IN_VELOCITY:_IN_VELOCITY + 3].copy()
        seq = float(u64[_IN_SEQ])
        t = float(sec) + 1e-9 * float(nanosec)
        finger = f64[_IN_FINGER]
        rec[R_SEC] = sec
        rec[R_NANOSEC] = nanosec
        rec[R_FINGER_POS] = finger
        for k in range(3):
            rec[R_SERVO_VEL + k] = yd[k]
        _sample(s, qprev, dgdy, p, cfg, sched_h, sched_kp, sched_kv, tt, tstack, tr, trd, trdd,
                tkp, tkv, tks, rec, seq, t, y, yd, f64[_IN_TACTILE], f64[_IN_TACTILE + 1],
                finger, (u32[_IN_STATUS] & STATUS_ESTOP) != 0)
        cmd = np.zeros(_COMMAND_LEN, np.uint8)   # HardwareCommand body, 8-aligned
        for k in range(_ECHO):                        # seq, stamp: echoed
            cmd[k] = body[k]
        cf = cmd.view(np.float64)
        for k in range(3):
            cf[_OUT_TORQUE + k] = rec[R_TORQUE + k]
        cf[_OUT_FINGER] = rec[R_FINGER_VEL]
        cu = cmd.view(np.uint32)
        cu[_OUT_FLAGS] = FLAG_REQUEST_SAFE_STATE if rec[R_SAFE] != 0.0 else 0
        dst = numba.carray(out, (_COMMAND_LEN,))
        for k in range(CDR_HEADER):
            dst[k] = _HEADER[k]
        for k in range(_COMMAND_LEN - CDR_HEADER):
            dst[CDR_HEADER + k] = cmd[k]
        return _COMMAND_LEN


def message_text(msg: FloatArray, max_iter: int, rcond_min: float) -> str:
    """Return the text ImpedanceLoop gives for a message block the kernel set."""
    code = int(msg[M_CODE])
    seq = int(msg[M_SEQ])
    if code == MSG_GAP:
        return f'{int(msg[M_GAP])} samples lost before seq {seq}'
    if code == MSG_HW_ESTOP:
        return 'e-stop reported by the hardware'
    if code == MSG_NONFINITE:
        return f'non-finite hardware sample at seq {seq}'
    if code == MSG_FK:
        exc = fast._fk_error(int(msg[M_STATUS]), msg[M_Y:M_Y + 3].copy(),
                             msg[M_QV:M_QV + 9].copy(), msg[M_DIAG:M_DIAG + 4], max_iter,
                             rcond_min)
        return f'forward kinematics failed at seq {seq}: {exc}'
    if code == MSG_TORQUE:
        return f'non-finite torque at seq {seq}'
    if code == MSG_SEQ_BACK:
        return (f'hardware sequence went back from {int(msg[M_GAP])} to {seq} (restarted, '
                'or samples replayed)')
    if code == MSG_STAMP_JUMP:
        n = int(msg[M_GAP])
        dt, period = float(msg[M_DIAG]), float(msg[M_DIAG + 1])
        return (f'hardware stamp jumped by {dt * 1e3:.3f} ms over {n} samples at seq {seq} '
                f'(expected {n * period * 1e3:.3f} ms)')
    return ''


class _NoLock:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        return None


class NativeLoop:
    """An ImpedanceLoop whose per-sample half runs compiled (module docstring).

    Commands have ImpedanceLoop's signatures, results and errors. `lock` is held around
    every command (and the C side holds it around every sample): a threading.Lock by
    default, or the C listener's (delta_runtime.rt.NativeListener).
    """

    def __init__(self, loop: ImpedanceLoop, state_decimation: int = 1,
                 joint_period: float = 0.01) -> None:
        if not AVAILABLE:
            raise RuntimeError('NativeLoop needs numba (delta_control.fast.AVAILABLE)')
        core = loop.core
        if core.backend != 'fast':
            raise ValueError('NativeLoop runs the fast control step: the ControllerCore '
                             f'uses backend {core.backend!r}')
        self.loop = loop
        self.lock: ContextManager[Any] = threading.Lock()
        step = fast._Step(core.params, core.inertia_mode, core.law, core.tau_limit,
                          core.fk_tol, core.fk_max_iter, core.rcond_min)
        self._cfg = step.cfg
        self._p = np.ascontiguousarray(core.params.packed, dtype=np.float64)
        self.s = np.zeros(S_SIZE)
        """The state vector (S_* slots)."""
        self.record = np.zeros(R_SIZE)
        """The latest sample's record (R_* slots)."""
        self._qprev = np.zeros(9)
        self._dgdy = np.zeros((6, 3))
        self._sched: tuple[Any, ...] = ()
        self._sched_obj: Any = object()
        self._track_arrays: tuple[FloatArray, ...] = ()
        self._track_obj: Optional[ReferenceTrack] = None
        self._tracks: dict[int, ReferenceTrack] = {}
        self._track_serial = 0
        self._seen_serial = 0.0
        self._text = loop.message
        self.table = np.zeros(T_SIZE, dtype=np.int64)
        """Addresses and sizes the C entry reads (T_* slots)."""
        s = self.s
        s[S_DECIMATION] = max(1, int(state_decimation))
        s[S_JOINT_PERIOD] = float(joint_period)
        s[S_MAX_GAP] = loop.config.max_gap_samples
        s[S_PERIOD] = loop.config.sample_period
        s[S_TANGENT] = 1.0 if core.tangent_predictor else 0.0
        s[S_DT_NOMINAL] = core.dt_nominal
        s[S_KS] = core.tactile.ks
        self._set_schedule_arrays(None)
        self._set_track_arrays(None)
        for slot, arr in ((T_S, s), (T_QPREV, self._qprev), (T_DGDY, self._dgdy),
                          (T_P, self._p), (T_CFG, self._cfg), (T_R, self.record)):
            self.table[slot] = arr.ctypes.data
        self._push()

    # --- the C entry --------------------------------------------------------------------
    @staticmethod
    def step_address() -> int:
        """Return the address of the C function (_step_c) that answers one CDR sample."""
        return int(_step_c.address)  # type: ignore[arg-type]

    def table_address(self) -> int:
        """Return the `table` argument of the C function (valid while this object lives)."""
        return int(self.table.ctypes.data)

    # --- state copies between the arrays and the ImpedanceLoop ----------------------------
    def _set_schedule_arrays(self, schedule: Any) -> None:
        if schedule is None:
            h, kp, kv = np.zeros(1), np.zeros((1, 3)), np.zeros((1, 3))
            self._cfg[fast.G_USE_SCHED] = 0.0
        else:
            h = np.ascontiguousarray(schedule.heights, dtype=np.float64)
            kp = np.ascontiguousarray(schedule.kp, dtype=np.float64)
            kv = np.ascontiguousarray(schedule.kv, dtype=np.float64)
            self._cfg[fast.G_BOARD_Z] = schedule.board_z
            self._cfg[fast.G_SMOOTH] = 1.0 if schedule.smooth else 0.0
        self._sched = (h, kp, kv)
        self._sched_obj = schedule
        self.table[T_SCHED_H] = h.ctypes.data
        self.table[T_SCHED_KP] = kp.ctypes.data
        self.table[T_SCHED_KV] = kv.ctypes.data
        self.table[T_M] = h.shape[0]

    def _set_track_arrays(self, track: Optional[ReferenceTrack]) -> None:
        s = self.s
        if track is None:
            n = 1
            z3 = np.zeros((1, 3))
            arrays = (np.zeros(1), np.zeros((0, 6, 3)), z3, z3, z3, z3, z3, np.zeros(1))
            s[S_TRACK_PROFILE] = s[S_TRACK_KSTAR] = 0.0
        else:
            n = track.t.shape[0]

            def f64(a: Any, shape: tuple[int, ...]) -> FloatArray:
                return (np.zeros(shape) if a is None
                        else np.ascontiguousarray(a, dtype=np.float64).reshape(shape))

            arrays = (f64(track.t, (n,)), f64(track._stack, (n - 1, 6, 3)),
                      f64(track.r, (n, 3)), f64(track.rd, (n, 3)), f64(track.rdd, (n, 3)),
                      f64(track.kp, (n, 3)), f64(track.kv, (n, 3)), f64(track.k_star, (n,)))
            s[S_TRACK_PROFILE] = 1.0 if (track.kp is not None and track.kv is not None) else 0.0
            s[S_TRACK_KSTAR] = 1.0 if track.k_star is not None else 0.0
            self._track_serial += 1
            self._tracks = {self._track_serial: track}
            s[S_TRACK_SERIAL] = self._track_serial
        self._track_arrays = arrays
        self._track_obj = track
        for slot, arr in zip((T_TT, T_TSTACK, T_TR, T_TRD, T_TRDD, T_TKP, T_TKV, T_TKS), arrays):
            self.table[slot] = arr.ctypes.data
        self.table[T_N] = n

    def _push(self) -> None:
        """Copy the ImpedanceLoop's state (its LoopRecord) into the arrays."""
        rec, s = self.loop.record(), self.s
        s[S_STATE] = int(rec.state)
        s[S_HAVE_SEQ] = 0.0 if rec.last_seq is None else 1.0
        s[S_LAST_SEQ] = 0.0 if rec.last_seq is None else float(rec.last_seq)
        s[S_GAP_SAMPLES] = rec.gap_samples
        s[S_LAST_T] = rec.last_t
        s[S_HOLD:S_HOLD + 3] = rec.hold
        s[S_FILT:S_FILT + 2] = rec.filtered
        s[S_OVERRIDE] = 1.0 if rec.override_profile else 0.0
        if rec.track is not self._track_obj:
            self._set_track_arrays(rec.track)
        s[S_TRACK] = 0.0 if rec.track is None else 1.0
        s[S_TRACK_START_SET] = 0.0 if rec.track_start is None else 1.0
        s[S_TRACK_START] = 0.0 if rec.track_start is None else float(rec.track_start)
        s[S_GRIP_MODE] = int(rec.gripper_mode)
        s[S_GRIP_TARGET], s[S_GRIP_SPEED] = rec.gripper_target, rec.gripper_speed
        # One copy of the configuration: ImpedanceLoop's pose and core.last.q equal q_prev.
        self._qprev[:] = rec.q_prev
        s[S_HAVE_DGDY] = 0.0 if rec.dgdy_prev is None else 1.0
        if rec.dgdy_prev is not None:
            self._dgdy[:] = rec.dgdy_prev
        s[S_HAVE_T_PREV] = 0.0 if rec.t_prev is None else 1.0
        s[S_T_PREV] = 0.0 if rec.t_prev is None else float(rec.t_prev)
        s[S_TAC_F:S_TAC_F + 2] = rec.tactile
        s[S_KSTAR] = rec.k_star
        s[S_KP_FROM:S_KP_FROM + 3] = rec.kp_from
        s[S_KV_FROM:S_KV_FROM + 3] = rec.kv_from
        s[S_KP_TO:S_KP_TO + 3] = rec.kp_to
        s[S_KV_TO:S_KV_TO + 3] = rec.kv_to
        s[S_RAMP_T0], s[S_RAMP_DUR] = rec.ramp_t0, rec.ramp_duration
        if rec.schedule is not self._sched_obj:
            self._set_schedule_arrays(rec.schedule)
        s[S_SCHED] = 0.0 if rec.schedule is None else 1.0
        last = rec.last
        s[S_HAVE_LAST] = 0.0 if last is None else 1.0
        if last is not None:
            o = s[S_LAST_OUT:S_LAST_OUT + fast.O_SIZE]
            for at, v in ((fast.O_TAU, last.tau), (fast.O_TAU_UNSAT, last.tau_unsat),
                          (fast.O_U, last.u), (fast.O_TAU_U, last.tau_u),
                          (fast.O_SAT, last.saturated), (fast.O_Z, last.z),
                          (fast.O_ZDOT, last.zdot), (fast.O_ERR, last.error),
                          (fast.O_VCMD, last.v_cmd), (fast.O_KP, last.kp),
                          (fast.O_KV, last.kv)):
                o[at:at + 3] = v
            s[S_LAST_ITER] = last.iterations
        self._text = rec.message
        self._seen_serial = s[S_MSG_SERIAL]

    def _pull(self) -> None:
        """Bring the ImpedanceLoop up to date from the arrays (a LoopRecord) before a command."""
        s, track = self.s, self._track_obj if self.s[S_TRACK] != 0.0 else None
        if s[S_TRACK_START_SET]:
            start: Optional[float] = float(s[S_TRACK_START])
        else:
            start = None if track is None else track.start
        self.loop.restore(LoopRecord(
            state=LoopState(int(s[S_STATE])), message=self.message,
            last_seq=int(s[S_LAST_SEQ]) if s[S_HAVE_SEQ] else None,
            gap_samples=int(s[S_GAP_SAMPLES]), last_t=float(s[S_LAST_T]),
            hold=s[S_HOLD:S_HOLD + 3].copy(), filtered=(float(s[S_FILT]), float(s[S_FILT + 1])),
            override_profile=bool(s[S_OVERRIDE]), track=track, track_start=start,
            gripper_mode=GripperMode(int(s[S_GRIP_MODE])),
            gripper_target=float(s[S_GRIP_TARGET]), gripper_speed=float(s[S_GRIP_SPEED]),
            q_prev=self._qprev.copy(),
            dgdy_prev=self._dgdy.copy() if s[S_HAVE_DGDY] else None,
            t_prev=float(s[S_T_PREV]) if s[S_HAVE_T_PREV] else None,
            tactile=(float(s[S_TAC_F]), float(s[S_TAC_F + 1])), k_star=float(s[S_KSTAR]),
            kp_from=s[S_KP_FROM:S_KP_FROM + 3].copy(), kv_from=s[S_KV_FROM:S_KV_FROM + 3].copy(),
            kp_to=s[S_KP_TO:S_KP_TO + 3].copy(), kv_to=s[S_KV_TO:S_KV_TO + 3].copy(),
            ramp_t0=float(s[S_RAMP_T0]), ramp_duration=float(s[S_RAMP_DUR]),
            schedule=self._sched_obj if s[S_SCHED] != 0.0 else None,
            last=self._last_result() if s[S_HAVE_LAST] else None))

    def _last_result(self) -> ControlStepResult:
        s = self.s
        return _result(s[S_LAST_OUT:S_LAST_OUT + fast.O_SIZE], self._qprev, self._dgdy,
                       int(s[S_LAST_ITER]))

    @property
    def message(self) -> str:
        """The latched message (ImpedanceLoop.message)."""
        s = self.s
        if s[S_MSG_SERIAL] != self._seen_serial:
            self._seen_serial = s[S_MSG_SERIAL]
            self._text = self.text_of(s[S_MSG:S_MSG + M_SIZE])
        return self._text

    def text_of(self, msg: FloatArray) -> str:
        """Format a message block (of the state or of a record)."""
        core = self.loop.core
        return message_text(msg, core.fk_max_iter, core.rcond_min)

    @property
    def state(self) -> LoopState:
        """The loop's state."""
        return LoopState(int(self.s[S_STATE]))

    @contextlib.contextmanager
    def editing(self) -> Iterator[ImpedanceLoop]:
        """Change the ImpedanceLoop directly, under the lock: brought up to date, copied back."""
        with self.lock:
            self._pull()
            try:
                yield self.loop
            finally:
                self._push()

    def _command(self, name: str, *args: Any, **kwargs: Any) -> Any:
        with self.editing() as loop:
            return getattr(loop, name)(*args, **kwargs)

    # --- ImpedanceLoop's commands ---------------------------------------------------------
    def arm(self) -> tuple[bool, str]:
        """ImpedanceLoop.arm."""
        return self._command('arm')

    def disarm(self) -> tuple[bool, str]:
        """ImpedanceLoop.disarm."""
        return self._command('disarm')

    def estop(self) -> tuple[bool, str]:
        """ImpedanceLoop.estop."""
        return self._command('estop')

    def reset(self) -> tuple[bool, str]:
        """ImpedanceLoop.reset."""
        return self._command('reset')

    def set_gains(self, *args: Any) -> None:
        """ImpedanceLoop.set_gains (GainError if bad, nothing changed)."""
        self._command('set_gains', *args)

    def set_schedule(self, *args: Any, **kwargs: Any) -> None:
        """ImpedanceLoop.set_schedule (GainError if bad, nothing changed)."""
        self._command('set_schedule', *args, **kwargs)

    def set_trajectory(self, track: ReferenceTrack) -> None:
        """ImpedanceLoop.set_trajectory (GainError if bad, nothing changed)."""
        self._command('set_trajectory', track)

    def set_gripper(self, mode: int, target: float, speed: float) -> None:
        """ImpedanceLoop.set_gripper (ValueError naming a bad field)."""
        self._command('set_gripper', mode, target, speed)

    def set_decimation(self, state_decimation: int) -> None:
        """Flag every state_decimation-th sample's record for controller/state."""
        with self.lock:
            self.s[S_DECIMATION] = max(1, int(state_decimation))

    def snapshot(self) -> ImpedanceLoop:
        """Return the ImpedanceLoop brought up to date (read it, do not command it)."""
        with self.lock:
            self._pull()
        return self.loop

    def track_of(self, serial: float) -> Optional[ReferenceTrack]:
        """Return the ReferenceTrack a record's R_TRACK_SERIAL names (None if replaced)."""
        return self._tracks.get(int(serial))

    # --- the sample, from Python (tests, replay) ------------------------------------------
    def on_sample(self, seq: int, t: float, y: Any, ydot: Any, f1: float, f2: float,
                  finger_position: float, hardware_estop: bool = False) -> LoopOutput:
        """ImpedanceLoop.on_sample, by the compiled kernel; the same LoopOutput."""
        a = self._track_arrays
        h, kp, kv = self._sched
        rec = self.record
        with self.lock:
            _sample(self.s, self._qprev, self._dgdy, self._p, self._cfg, h, kp, kv, a[0], a[1],
                    a[2], a[3], a[4], a[5], a[6], a[7], rec, float(seq), float(t),
                    np.ascontiguousarray(y, dtype=np.float64),
                    np.ascontiguousarray(ydot, dtype=np.float64), float(f1), float(f2),
                    float(finger_position), bool(hardware_estop))
        return self.output(rec, seq)

    def output(self, rec: FloatArray, seq: Optional[int] = None) -> LoopOutput:
        """Return the LoopOutput a record stands for."""
        res = (_result(rec[R_OUT:R_OUT + fast.O_SIZE], rec[R_QV:R_QV + 9],
                       rec[R_DGDY:R_DGDY + 18], int(rec[R_ITER]))
               if rec[R_HAS_RES] else None)
        if rec[R_MSG_SERIAL] == self.s[S_MSG_SERIAL]:
            message = self.message
        else:
            message = self.text_of(rec[R_MSG:R_MSG + M_SIZE]) if rec[R_MSG_SERIAL] else ''
        return LoopOutput(int(rec[R_SEQ]) if seq is None else seq,
                          rec[R_TORQUE:R_TORQUE + 3].copy(), float(rec[R_FINGER_VEL]),
                          bool(rec[R_SAFE]), LoopState(int(rec[R_STATE])), res,
                          rec[R_REF:R_REF + 3].copy(), rec[R_REF_DOT:R_REF_DOT + 3].copy(),
                          (float(rec[R_TACTILE]), float(rec[R_TACTILE + 1])),
                          float(rec[R_TRAJ_TIME]), bool(rec[R_TRAJ_DONE]), message)


def _result(o: FloatArray, q: FloatArray, dgdy: FloatArray, iterations: int) -> ControlStepResult:
    o = np.array(o)
    return ControlStepResult(
        tau=o[0:3], tau_unsat=o[3:6], u=o[6:9], tau_u=o[9:12], saturated=o[12:15] > 0.5,
        q=np.array(q), dgdy=np.array(dgdy).reshape(6, 3), z=o[15:18], zdot=o[18:21],
        error=o[21:24], v_cmd=o[24:27], kp=o[27:30], kv=o[30:33], iterations=iterations)

