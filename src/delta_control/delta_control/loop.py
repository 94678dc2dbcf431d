"""The impedance controller's per-sample loop, ROS-free: modes, safety, reference, gripper.

One :class:`ImpedanceLoop` answers each hardware sample with a command, exactly as the
impedance_controller node does (the node only converts messages), so replay tests and
experiments run the very same code in-process:

* a reference track (r, r_dot, r_ddot against time, optional gain profile) sampled at the
  hardware stamp, held before its start and after its end; the hold pose otherwise;
* gain commands validated against declared bounds and applied as a bumpless ramp; a
  rejected command changes nothing and says why (:class:`GainError`);
* the tactile outer loop and the law of delta_control.control (eqs. 15, 21, 23);
* the finger velocity from the gripper command (open to a target, close and keep
  pressing: the final contact force is then kv4 * speed, paper section 3.1);
* safety: nothing drives until armed; a forward-kinematics failure, a non-finite input or
  output, or a gap of more than ``max_gap_samples`` in the sequence numbers gives the safe
  command and a latched error that needs a reset; an e-stop is latched likewise;
* no unexpected start: the hardware's sequence number going back and a
  stamp that does not advance by the samples' worth of periods (within
  ``max_gap_samples`` periods) latch an error in every state, armed or not: the hardware
  restarted, its session changed or its samples are replayed, and only a reset and a new
  arm drive again. A trajectory whose start lies ahead holds the pose it was given in
  (no first point, no feed-forward) until its start.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import enum
import math
from typing import Any, Optional, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from delta_control import kinematics as kin
from delta_control import rules
from delta_control.control import ControllerCore, ControlStepResult, GainSchedule
from delta_control.errors import DeltaControlError, ParameterError
from delta_control.model import DeltaParams

FloatArray = NDArray[np.float64]


class LoopState(enum.IntEnum):
    """Controller states; the values are delta_msgs/ControllerState.STATE_*."""

    DISARMED = rules.DISARMED
    ARMED = rules.ARMED
    ERROR = rules.ERROR
    ESTOP = rules.ESTOP


class GainError(ValueError):
    """A gain command outside its bounds; the message names the field and the bound."""


@dataclass(frozen=True)
class GainBounds:
    """Accepted ranges of gain commands (inclusive)."""

    kp_max: float = 10000.0
    """Largest position gain, 1/s^2."""
    kv_max: float = 400.0
    """Largest velocity gain, 1/s."""
    k_star_max: float = 10.0
    """Largest tactile gain, (m/s^2)/N."""
    ramp_time_max: float = 10.0
    """Longest ramp, s."""


def validate_gains(kp: Sequence[float], kv: Sequence[float], k_star: float, ramp_time: float,
                   bounds: GainBounds) -> tuple[FloatArray, FloatArray, float, float]:
    """Check a gain command; return it as arrays or raise GainError naming what is wrong."""
    kp_a = np.asarray(kp, dtype=np.float64)
    kv_a = np.asarray(kv, dtype=np.float64)
    for name, arr, high in (('kp', kp_a, bounds.kp_max), ('kv', kv_a, bounds.kv_max)):
        if arr.shape != (3,):
            raise GainError(f'{name} must have 3 entries (x, y, z), got {arr.shape}')
        for axis, value in zip('xyz', arr):
            if not math.isfinite(value):
                raise GainError(f'{name}[{axis}] = {value} is not finite')
            if not 0.0 <= value <= high:
                raise GainError(f'{name}[{axis}] = {value:g} is outside [0, {high:g}]')
    if not math.isfinite(k_star) or not 0.0 <= k_star <= bounds.k_star_max:
        raise GainError(f'k_star = {k_star:g} is outside [0, {bounds.k_star_max:g}]')
    if not math.isfinite(ramp_time) or not 0.0 <= ramp_time <= bounds.ramp_time_max:
        raise GainError(f'ramp_time = {ramp_time:g} s is outside [0, {bounds.ramp_time_max:g}]')
    return kp_a, kv_a, float(k_star), float(ramp_time)


@dataclass
class ReferenceTrack:
    """A task-space reference: points of r, r_dot, r_ddot against time from its start."""

    t: FloatArray
    """Times from start (n,), s, strictly increasing."""
    r: FloatArray
    """Positions (n, 3), m (delta_base, z down)."""
    rd: FloatArray
    """Velocities (n, 3), m/s."""
    rdd: FloatArray
    """Accelerations (n, 3), m/s^2."""
    kp: Optional[FloatArray] = None
    """Optional gain profile (n, 3), 1/s^2."""
    kv: Optional[FloatArray] = None
    """Optional gain profile (n, 3), 1/s."""
    k_star: Optional[FloatArray] = None
    """Optional tactile gain profile (n,)."""
    track_id: str = ''
    """Label echoed in the controller state."""
    start: Optional[float] = None
    """Hardware time of t = 0, s; None: the first sample after it is set."""

    def __post_init__(self) -> None:
        n = self.t.shape[0]
        if n < 1 or self.t.shape != (n,):
            raise ValueError('a trajectory needs at least one point')
        for name in ('r', 'rd', 'rdd'):
            if getattr(self, name).shape != (n, 3):
                raise ValueError(f'trajectory {name} must be ({n}, 3)')
        arrays = [self.t, self.r, self.rd, self.rdd]
        arrays += [a for a in (self.kp, self.kv, self.k_star) if a is not None]
        if not all(np.all(np.isfinite(a)) for a in arrays):
            raise ValueError('trajectory has a non-finite value')
        if n > 1 and np.any(np.diff(self.t) <= 0.0):
            raise ValueError('trajectory times must be strictly increasing')
        for name in ('kp', 'kv'):
            a = getattr(self, name)
            if a is not None and (a.shape != (n, 3) or np.any(a < 0.0)):
                raise ValueError(f'trajectory {name} profile must be ({n}, 3) and >= 0')
        if self.k_star is not None and (self.k_star.shape != (n,) or np.any(self.k_star < 0.0)):
            raise ValueError(f'trajectory k_star profile must be ({n},) and >= 0')
        self._t = self.t.tolist()
        # Per interval i, the six vectors the quintic Hermite basis weighs (quintic_hermite):
        # r_i, h v_i, h^2 a_i, h^2 a_i+1, h v_i+1, r_i+1, so that sample() is one product.
        h = np.diff(self.t)[:, None]
        self._h = h[:, 0].tolist()
        self._stack = np.stack([self.r[:-1], h * self.rd[:-1], h * h * self.rdd[:-1],
                                h * h * self.rdd[1:], h * self.rd[1:], self.r[1:]], axis=1)

    @classmethod
    def from_planned(cls, planned: Any, spacing: float = 0.01, start: Optional[float] = None,
                     track_id: str = '') -> ReferenceTrack:
        """Sample a trajectory.PlannedPath every `spacing` s (its end point included).

        The loop interpolates between the points (quintic Hermite), so a spacing wider than
        the sample period loses nothing for ruckig's piecewise-cubic profiles.
        """
        if not spacing > 0.0:
            raise ValueError(f'spacing must be > 0, got {spacing}')
        n = int(np.ceil(planned.duration / spacing)) + 1
        times = np.minimum(np.arange(n) * spacing, planned.duration)
        times[-1] = planned.duration
        r, rd, rdd = planned.sample_many(times)[:3]
        return cls(times, np.asarray(r), np.asarray(rd), np.asarray(rdd), track_id=track_id,
                   start=start)

    @property
    def duration(self) -> float:
        """Time of the last point, s."""
        return float(self.t[-1])

    def sample(self, t_rel: float) -> tuple[FloatArray, FloatArray, FloatArray, bool, int, float]:
        """Return (r, rd, rdd, done, index, weight) at t_rel s from the start.

        ValueError for a negative (or NaN) t_rel: before its start a trajectory has no
        reference to give (the loop holds its pose instead). Between two points the
        reference is the quintic Hermite interpolant of (r, rd, rdd) at both ends: C2, exact
        for polynomials up to degree 5, so the points may be spaced wider than the sample
        period.
        """
        if not t_rel >= 0.0:
            raise ValueError(f'trajectory sampled at {t_rel} s, before its start (or NaN)')
        where, i, s = rules.track_segment(self._t, t_rel)
        if where < 0:
            return self.r[0], self.rd[0], self.rdd[0], len(self._t) == 1, 0, 0.0
        if where > 0:
            zero = np.zeros(3)
            return self.r[-1], zero, zero, True, i, 0.0
        prv = _hermite_rows(s, self._h[i]) @ self._stack[i]
        return prv[0], prv[1], prv[2], False, i, s


def _hermite_rows(s: float, h: float) -> FloatArray:
    """Return the quintic Hermite basis at s as a (3, 6) matrix: rows give r, r_dot, r_ddot.

    Columns weigh (p0, h v0, h^2 a0, h^2 a1, h v1, p1), as in quintic_hermite.
    """
    s2 = s * s
    s3 = s2 * s
    s4 = s3 * s
    s5 = s4 * s
    ih = 1.0 / h
    ih2 = ih * ih
    return np.array((
        (1.0 - 10.0 * s3 + 15.0 * s4 - 6.0 * s5, s - 6.0 * s3 + 8.0 * s4 - 3.0 * s5,
         0.5 * (s2 - 3.0 * s3 + 3.0 * s4 - s5), 0.5 * (s3 - 2.0 * s4 + s5),
         -4.0 * s3 + 7.0 * s4 - 3.0 * s5, 10.0 * s3 - 15.0 * s4 + 6.0 * s5),
        (ih * (-30.0 * s2 + 60.0 * s3 - 30.0 * s4), ih * (1.0 - 18.0 * s2 + 32.0 * s3 - 15.0 * s4),
         ih * 0.5 * (2.0 * s - 9.0 * s2 + 12.0 * s3 - 5.0 * s4),
         ih * 0.5 * (3.0 * s2 - 8.0 * s3 + 5.0 * s4), ih * (-12.0 * s2 + 28.0 * s3 - 15.0 * s4),
         ih * (30.0 * s2 - 60.0 * s3 + 30.0 * s4)),
        (ih2 * (-60.0 * s + 180.0 * s2 - 120.0 * s3), ih2 * (-36.0 * s + 96.0 * s2 - 60.0 * s3),
         ih2 * 0.5 * (2.0 - 18.0 * s + 36.0 * s2 - 20.0 * s3),
         ih2 * 0.5 * (6.0 * s - 24.0 * s2 + 20.0 * s3), ih2 * (-24.0 * s + 84.0 * s2 - 60.0 * s3),
         ih2 * (60.0 * s - 180.0 * s2 + 120.0 * s3))))


def quintic_hermite(p0: FloatArray, v0: FloatArray, a0: FloatArray, p1: FloatArray,
                    v1: FloatArray, a1: FloatArray, h: float,
                    s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Evaluate the quintic Hermite interpolant at s in [0, 1] of an interval of h s.

    Returns position, velocity and acceleration matching (p, v, a) at both ends.
    """
    stack = np.stack([p0, h * np.asarray(v0), h * h * np.asarray(a0), h * h * np.asarray(a1),
                      h * np.asarray(v1), p1])
    pva = _hermite_rows(s, h) @ stack
    return pva[0], pva[1], pva[2]


OPEN_DEADBAND = rules.OPEN_DEADBAND
"""An OPEN finds the fingers wider than its target by more than this (m): it closes to it."""


class GripperMode(enum.IntEnum):
    """Finger commands; STOP, OPEN, CLOSE are delta_msgs/GripperCommand modes."""

    STOP = rules.GRIP_STOP
    OPEN = rules.GRIP_OPEN
    CLOSE = rules.GRIP_CLOSE
    NARROW = rules.GRIP_NARROW
    """Internal, never commanded: an OPEN to a target narrower than the fingers, closing
    to it (then STOP)."""


@dataclass
class GripperLogic:
    """Finger velocity from the latest gripper command and the measured separation."""

    mode: GripperMode = GripperMode.STOP
    target: float = 0.0
    speed: float = 0.0
    max_speed: float = 0.05
    """Largest finger speed accepted, m/s."""

    def command(self, mode: int, target: float, speed: float) -> None:
        """Take a new command; raise ValueError naming a bad field."""
        if mode not in (GripperMode.STOP, GripperMode.OPEN, GripperMode.CLOSE):
            raise ValueError(f'gripper mode {mode} is not STOP (0), OPEN (1) or CLOSE (2)')
        if mode != GripperMode.STOP and not (math.isfinite(speed)
                                             and 0.0 < speed <= self.max_speed):
            raise ValueError(f'gripper speed {speed} m/s is outside (0, {self.max_speed}]')
        if mode == GripperMode.OPEN and not (math.isfinite(target) and 0.0 <= target <= 0.2):
            raise ValueError(f'gripper target {target} m is outside [0, 0.2]')
        self.mode, self.target, self.speed = GripperMode(mode), float(target), float(speed)

    def velocity(self, separation: float) -> float:
        """Return the finger velocity command, m/s (positive opening).

        The rule is rules.gripper_velocity (open to the target, close to it from wider
        than OPEN_DEADBAND, stop there; close and keep pressing).
        """
        velocity, mode = rules.gripper_velocity(int(self.mode), self.target, self.speed,
                                                separation)
        if mode != self.mode:
            self.mode = GripperMode(mode)
        return velocity


@dataclass
class LoopConfig:
    """Settings of the loop (the node exposes them as parameters)."""

    max_gap_samples: int = 10
    """A jump of the sequence number by more than this latches an error (armed); a stamp
    off by more than this many periods from the samples' worth latches one in any state."""
    sample_period: float = 1.0 / 1100.0
    """Nominal hardware sample period, s."""
    bounds: GainBounds = field(default_factory=GainBounds)


@dataclass
class LoopOutput:
    """The command for one sample and what it was computed from."""

    seq: int
    torque: FloatArray
    finger_velocity: float
    safe: bool
    """True: the command asks the hardware for the safe state (torque zero)."""
    state: LoopState
    result: Optional[ControlStepResult]
    r: FloatArray
    rd: FloatArray
    tactile: tuple[float, float]
    trajectory_time: float
    trajectory_done: bool
    message: str


@dataclass
class LoopRecord:
    """Everything one sample of ImpedanceLoop.on_sample reads and may change.

    The state of the loop and of its ControllerCore between two samples, as plain values:
    ImpedanceLoop.record() takes it and ImpedanceLoop.restore() puts it back. The compiled
    loop (native_loop.NativeLoop) keeps the same state in arrays between commands and
    converts through this record, so a field added here fails there until it is handled.
    """

    state: LoopState
    message: str
    last_seq: Optional[int]
    gap_samples: int
    last_t: float
    hold: FloatArray
    """The pose held without a reference, m."""
    filtered: tuple[float, float]
    """The filtered finger forces of the latest sample that computed a torque, N."""
    override_profile: bool
    """A gain command since the trajectory was set: its gain profile is not followed."""
    track: Optional[ReferenceTrack]
    track_start: Optional[float]
    """The track's hardware start time, s (set by its first sample if it had none)."""
    gripper_mode: GripperMode
    gripper_target: float
    gripper_speed: float
    q_prev: FloatArray
    """Configuration of the latest good sample (9,), rad: the warm start and the pose."""
    dgdy_prev: Optional[FloatArray]
    t_prev: Optional[float]
    tactile: tuple[float, float]
    """TactileFilter state f1, f2, N."""
    k_star: float
    kp_from: FloatArray
    kv_from: FloatArray
    kp_to: FloatArray
    kv_to: FloatArray
    ramp_t0: float
    ramp_duration: float
    schedule: Optional[GainSchedule]
    last: Optional[ControlStepResult]


class ImpedanceLoop:
    """One command per hardware sample (module docstring); time comes from the stamps."""

    def __init__(self, core: Optional[ControllerCore] = None,
                 config: Optional[LoopConfig] = None,
                 params: Optional[DeltaParams] = None) -> None:
        self.core = core if core is not None else ControllerCore(params)
        self.params = self.core.params
        self.config = config if config is not None else LoopConfig()
        self.state = LoopState.DISARMED
        self.message = ''
        self.gripper = GripperLogic()
        self.track: Optional[ReferenceTrack] = None
        self.hold = kin.end_effector_position(self.core.q_prev, self.params)
        self.last_seq: Optional[int] = None
        self.gap_samples = 0
        self.last_t = 0.0
        self._q = self.core.q_prev.copy()
        self._override_profile = False
        self._filtered = (0.0, 0.0)

    def position(self) -> FloatArray:
        """Return the gripper's position z of the last sample (forward kinematics), m."""
        return kin.end_effector_position(self._q, self.params)

    # --- the state between samples (LoopRecord) ------------------------------------------
    def record(self) -> LoopRecord:
        """Return the state the next sample starts from (arrays shared, not copied)."""
        core, g, ramp = self.core, self.gripper, self.core.ramp
        return LoopRecord(
            state=self.state, message=self.message, last_seq=self.last_seq,
            gap_samples=self.gap_samples, last_t=self.last_t, hold=self.hold,
            filtered=self._filtered, override_profile=self._override_profile,
            track=self.track, track_start=None if self.track is None else self.track.start,
            gripper_mode=g.mode, gripper_target=g.target, gripper_speed=g.speed,
            q_prev=core.q_prev, dgdy_prev=core.dgdy_prev, t_prev=core.t_prev,
            tactile=(core.tactile.f1, core.tactile.f2), k_star=core.tactile.k_star,
            kp_from=ramp.kp_from, kv_from=ramp.kv_from, kp_to=ramp.kp_to, kv_to=ramp.kv_to,
            ramp_t0=ramp.t0, ramp_duration=ramp.duration, schedule=core.schedule,
            last=core.last)

    def restore(self, rec: LoopRecord) -> None:
        """Continue from a LoopRecord (the arrays are taken, not copied)."""
        core, g, ramp = self.core, self.gripper, self.core.ramp
        self.state, self.message = LoopState(rec.state), rec.message
        self.last_seq, self.gap_samples, self.last_t = rec.last_seq, rec.gap_samples, rec.last_t
        self.hold, self._filtered = rec.hold, rec.filtered
        self._override_profile = rec.override_profile
        self.track = rec.track
        if rec.track is not None:
            rec.track.start = rec.track_start
        g.mode, g.target, g.speed = GripperMode(rec.gripper_mode), rec.gripper_target, \
            rec.gripper_speed
        self._q = rec.q_prev.copy()
        core.restore(rec.q_prev, rec.dgdy_prev, rec.t_prev)
        core.tactile.f1, core.tactile.f2 = rec.tactile
        core.tactile.k_star = rec.k_star
        ramp.kp_from, ramp.kv_from, ramp.kp_to, ramp.kv_to = (rec.kp_from, rec.kv_from,
                                                              rec.kp_to, rec.kv_to)
        ramp.t0, ramp.duration = rec.ramp_t0, rec.ramp_duration
        core.schedule = rec.schedule
        core.last = rec.last

    # --- operator -------------------------------------------------------------------------
    def arm(self) -> tuple[bool, str]:
        """Start driving, holding the current pose (bumpless)."""
        if self.state in (LoopState.ERROR, LoopState.ESTOP):
            return False, f'refused: {self.state.name.lower()} is latched ({self.message}); reset'
        if self.last_seq is None:
            return False, 'refused: no hardware sample received yet'
        if self.state != LoopState.ARMED:
            self.core.reset(q=self._q)
            self.hold = kin.end_effector_position(self._q, self.params)
            self.track = None
            self.state = LoopState.ARMED
        return True, 'armed: holding z = ' + _fmt(self.hold)

    def disarm(self) -> tuple[bool, str]:
        """Stop driving (safe command); a latched error or e-stop stays latched."""
        if self.state == LoopState.ARMED:
            self.state = LoopState.DISARMED
            self.track = None
        return True, self.state.name.lower()

    def estop(self) -> tuple[bool, str]:
        """Latch the e-stop: safe command until reset."""
        self.state = LoopState.ESTOP
        self.message = 'e-stop'
        self.track = None
        return True, 'estop latched'

    def reset(self) -> tuple[bool, str]:
        """Clear a latched error or e-stop; the loop is then disarmed."""
        self.state = LoopState.DISARMED
        self.message = ''
        self.track = None
        return True, 'disarmed'

    # --- commands -------------------------------------------------------------------------
    def set_gains(self, kp: Sequence[float], kv: Sequence[float], k_star: float,
                  ramp_time: float) -> None:
        """Validate and ramp to new gains from the last sample's time; GainError if bad."""
        kp_a, kv_a, ks, ramp = validate_gains(kp, kv, k_star, ramp_time, self.config.bounds)
        self.core.set_gains(kp_a, kv_a, self.last_t, ramp)
        self.core.set_k_star(ks)
        self._override_profile = True

    def set_schedule(self, heights: Sequence[float], kp: Sequence[Sequence[float]],
                     kv: Sequence[Sequence[float]], board_z: float,
                     ramp_time: float = 0.5) -> None:
        """Follow a height schedule (empty heights: stop scheduling); GainError if bad."""
        if len(heights) == 0:
            self.core.set_schedule(None, self.last_t)
            return
        if len(kp) != len(heights) or len(kv) != len(heights):
            raise GainError(f'schedule has {len(heights)} heights but {len(kp)} kp and '
                            f'{len(kv)} kv rows')
        for i in range(len(heights)):
            try:
                validate_gains(kp[i], kv[i], 0.0, ramp_time, self.config.bounds)
            except GainError as exc:
                raise GainError(f'schedule row {i}: {exc}') from None
        try:
            schedule = GainSchedule(board_z, heights, np.asarray(kp), np.asarray(kv))
        except ParameterError as exc:
            raise GainError(f'schedule: {exc}') from None
        self.core.set_schedule(schedule, self.last_t, ramp_time)
        self._override_profile = True

    def set_trajectory(self, track: ReferenceTrack) -> None:
        """Follow a new reference from now on (replacing any other).

        GainError if its gain profile leaves the bounds (nothing changes then).
        """
        b = self.config.bounds
        for name, prof, high in (('kp', track.kp, b.kp_max), ('kv', track.kv, b.kv_max),
                                 ('k_star', track.k_star, b.k_star_max)):
            if prof is not None and prof.size and float(prof.max()) > high:
                row = int(np.argmax(prof.max(axis=1) if prof.ndim == 2 else prof))
                raise GainError(f'trajectory {name} profile at point {row} = '
                                f'{_fmt_gain(prof[row])} is outside [0, {high:g}]')
        self.track = track
        self._override_profile = False

    def set_gripper(self, mode: int, target: float, speed: float) -> None:
        """Take a gripper command (ValueError naming a bad field)."""
        self.gripper.command(mode, target, speed)

    # --- the sample -----------------------------------------------------------------------
    def _latch(self, message: str) -> None:
        self.state = LoopState(rules.latched_state(self.state))
        self.message = message
        self.track = None

    def on_sample(self, seq: int, t: float, y: ArrayLike, ydot: ArrayLike, f1: float,
                  f2: float, finger_position: float,
                  hardware_estop: bool = False) -> LoopOutput:
        """Compute the command answering sample seq taken at hardware time t (s)."""
        last = self.last_seq
        if last is not None:
            dt, period = t - self.last_t, self.config.sample_period
            back, lost, gap_latches, jumped = rules.sequence_check(
                last, seq, dt, self.state == LoopState.ARMED, self.config.max_gap_samples,
                period)
            if back:
                self._latch(f'hardware sequence went back from {last} to {seq} (restarted, '
                            'or samples replayed)')
            self.gap_samples += lost
            if gap_latches:
                self._latch(f'{lost} samples lost before seq {seq}')
            if jumped:
                n = seq - last
                self._latch(f'hardware stamp jumped by {dt * 1e3:.3f} ms over {n} '
                            f'samples at seq {seq} (expected {n * period * 1e3:.3f} ms)')
        self.last_seq = seq
        self.last_t = t
        if hardware_estop and self.state != LoopState.ESTOP:
            self.state = LoopState.ESTOP
            self.message = 'e-stop reported by the hardware'
            self.track = None
        ya = np.asarray(y, dtype=np.float64)
        yd = np.asarray(ydot, dtype=np.float64)
        if not (np.isfinite(ya).all() and np.isfinite(yd).all() and math.isfinite(f1)
                and math.isfinite(f2) and math.isfinite(finger_position)):
            self._latch(f'non-finite hardware sample at seq {seq}')
            return self._safe(seq, None)

        r, rd, rdd = self.hold, _ZERO, _ZERO
        t_rel, done = 0.0, True
        track = self.track
        if track is not None and self.state == LoopState.ARMED:
            if track.start is None:
                track.start = t
            t_rel = t - track.start
            if t_rel < 0.0:
                done = False        # it starts later: hold the pose, no feed-forward
            else:
                r, rd, rdd, done, i, w = track.sample(t_rel)
                if not self._override_profile and track.kp is not None and \
                        track.kv is not None:
                    self.core.hold_gains(_lerp_row(track.kp, i, w), _lerp_row(track.kv, i, w))
                    if track.k_star is not None:
                        self.core.set_k_star(float(track.k_star[i]))
                if done:
                    self.hold = np.array(track.r[-1])
        try:
            res = self.core.step(t, ya, yd, r, rd, rdd, f1, f2)
        except (DeltaControlError, np.linalg.LinAlgError, ValueError) as exc:
            self._latch(f'forward kinematics failed at seq {seq}: {exc}')
            return self._safe(seq, None)
        self._q = res.q
        self._filtered = (self.core.tactile.f1, self.core.tactile.f2)
        if not np.isfinite(res.tau).all():
            self._latch(f'non-finite torque at seq {seq}')
            return self._safe(seq, res)
        if self.state != LoopState.ARMED:
            return self._safe(seq, res)
        finger = self.gripper.velocity(finger_position)
        return LoopOutput(seq, res.tau, finger, False, self.state, res, np.asarray(r),
                          np.asarray(rd), self._filtered, t_rel, done, self.message)

    def _safe(self, seq: int, res: Optional[ControlStepResult]) -> LoopOutput:
        return LoopOutput(seq, np.zeros(3), 0.0, True, self.state, res, self.hold, _ZERO,
                          self._filtered, 0.0, True, self.message)


_ZERO = np.zeros(3)
_ZERO.setflags(write=False)


def _lerp_row(a: FloatArray, i: int, w: float) -> FloatArray:
    j, wj = rules.profile_point(a.shape[0], i, w)
    return np.asarray(rules.lerp(a[i], a[j], wj))


def _fmt_gain(v: ArrayLike) -> str:
    a = np.atleast_1d(np.asarray(v, dtype=float))
    return ', '.join(f'{x:g}' for x in a)


def _fmt(v: ArrayLike) -> str:
    return '(' + ', '.join(f'{x:+.4f}' for x in np.asarray(v, dtype=float)) + ') m'

