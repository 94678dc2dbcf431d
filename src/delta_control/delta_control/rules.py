"""The per-sample rules of the controller and its loop, each written once (plain floats).

Every rule that runs once per hardware sample and is needed by both the readable reference
(delta_control.control, delta_control.loop) and the compiled loop (delta_control.fast,
delta_control.native_loop) is a small function here, of plain floats, ints and sequences:
the reference classes call them as Python, and the compiled kernels call the same source,
which numba compiles inline (``@rule``; delta_control.fast registers them). A change made here
reaches both; the equality tests (tests/test_native_loop.py, test/test_fast.py) hold them
to the same numbers, sample for sample. docs/control_law.md says where each part of the
law lives.

No state: a function returns what it changes.
"""

from __future__ import annotations

import bisect
import math
from typing import Any, Callable, Protocol, TypeVar

_F = TypeVar('_F', bound=Callable[..., Any])

RULES: list[Callable[..., Any]] = []
"""Every function marked @rule: delta_control.fast registers each with numba."""


def rule(fn: _F) -> _F:
    """Mark a per-sample rule: plain Python here, compiled inline where a kernel calls it."""
    RULES.append(fn)
    return fn


class Sorted(Protocol):
    """An ascending sequence of floats: a list (the reference) or a numpy array (kernels)."""

    def __len__(self) -> int: ...

    def __getitem__(self, i: int) -> float: ...


# Loop states: the values of delta_msgs/ControllerState.STATE_* (loop.LoopState).
DISARMED = 0
ARMED = 1
ERROR = 2
ESTOP = 3

# Finger modes (loop.GripperMode): STOP, OPEN, CLOSE are delta_msgs/GripperCommand modes;
# NARROW is internal, an OPEN to a target narrower than the fingers, closing to it.
GRIP_STOP = 0
GRIP_OPEN = 1
GRIP_CLOSE = 2
GRIP_NARROW = 3

OPEN_DEADBAND = 2e-4
"""An OPEN finds the fingers wider than its target by more than this (m): it closes to it."""


def bisect_right(a: Sorted, x: float) -> int:
    """Return the insertion point of x after any equal entries of the sorted a.

    The compiled twin of the standard library's bisect.bisect_right, which the rules call:
    delta_control.fast makes numba compile this one where a kernel calls bisect_right.
    """
    lo, hi = 0, len(a)
    while lo < hi:
        mid = (lo + hi) // 2
        if x < a[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@rule
def lerp(a: Any, b: Any, w: float) -> Any:
    """Return a + w (b - a): the blend of every ramp, schedule row and profile.

    Floats (the compiled loop, one axis at a time) or numpy arrays (the reference, a row).
    """
    return a + w * (b - a)


@rule
def task_space_acceleration(kp: Any, r: Any, z: Any, kv: Any, rdot: Any, zdot: Any,
                            rddot: Any) -> Any:
    """Return v = kp (r - z) + kv (r_dot - z_dot) + r_ddot, m/s^2 (eq. 21, task space).

    Floats (one axis, the kernels) or numpy arrays (the three axes, the reference).
    """
    return kp * (r - z) + kv * (rdot - zdot) + rddot


@rule
def tactile_step(f1: float, f2: float, f1_new: float, f2_new: float, ks: float,
                 k_star: float, dt: float) -> tuple[float, float, float]:
    """Filter one sample of the finger forces held for dt s; return (f1, f2, v1 term).

    f1, f2: the filtered forces so far (N); f1_new, f2_new: this sample's. The filter is
    the exact discretisation of ks / (s + ks) for inputs held over dt (dt < 0 counts as
    0); the v1 term (section 3) is -k_star (f1 - f2) of the new filtered forces, m/s^2.
    Written out rather than composed of lerp: one call per sample on the Python path.
    """
    w = 1.0 - math.exp(-ks * max(dt, 0.0))
    f1 = f1 + w * (f1_new - f1)
    f2 = f2 + w * (f2_new - f2)
    return f1, f2, -k_star * (f1 - f2)


@rule
def ramp_weight(t: float, t0: float, duration: float) -> float:
    """Return the progress in [0, 1] at t (s) of a ramp started at t0 lasting duration s."""
    if duration <= 0.0 or t >= t0 + duration:
        return 1.0
    return min(1.0, max(0.0, (t - t0) / duration))


@rule
def ramp_gain(start: float, target: float, w: float) -> float:
    """Return a gain ramped from start to target at progress w (the target once w >= 1)."""
    if w >= 1.0:
        return target
    return lerp(start, target, w)


@rule
def schedule_segment(heights: Sorted, height: float,
                     smooth: bool) -> tuple[int, float]:
    """Return (row i, blend s) of a gain schedule at a height above the board (m).

    The gains are row i + s (row i+1 - row i); s = 0 at and beyond the table's ends (the
    end rows held). Between rows s is linear in the height, or a C1 smoothstep.
    """
    n = len(heights)
    if height <= heights[0] or n == 1:
        return 0, 0.0
    if height >= heights[n - 1]:
        return n - 1, 0.0
    i = bisect.bisect_right(heights, height) - 1
    s = (height - heights[i]) / (heights[i + 1] - heights[i])
    if smooth:
        s = s * s * (3.0 - 2.0 * s)
    return i, s


@rule
def track_segment(times: Sorted, t_rel: float) -> tuple[int, int, float]:
    """Locate t_rel (s from the start, >= 0) among a reference track's point times.

    Returns (where, i, s): where -1 at or before the first point (i = 0), +1 at or after
    the last (i = n - 1), 0 between points i and i + 1 at the fraction s of the interval.
    """
    n = len(times)
    if t_rel <= times[0]:
        return -1, 0, 0.0
    if t_rel >= times[n - 1]:
        return 1, n - 1, 0.0
    i = bisect.bisect_right(times, t_rel) - 1
    return 0, i, (t_rel - times[i]) / (times[i + 1] - times[i])


@rule
def profile_point(n: int, i: int, w: float) -> tuple[int, float]:
    """Return (j, weight): a gain profile of n points at point i, fraction w, is lerp(i, j).

    j = i + 1 between points; j = i with weight 0 at the last point or exactly on a point.
    """
    if i + 1 >= n or w == 0.0:
        return i, 0.0
    return i + 1, w


@rule
def gripper_velocity(mode: int, target: float, speed: float,
                     separation: float) -> tuple[float, int]:
    """Return (finger velocity m/s, positive opening; the mode after this sample).

    CLOSE closes at speed and keeps pressing. OPEN moves the fingers to the target width:
    opening until the separation reaches it; found wider than the target by more than
    OPEN_DEADBAND, closing to it (NARROW). Either way it stops there (STOP latches, so it
    never hunts about the target).
    """
    if mode == GRIP_CLOSE:
        return -speed, mode
    if mode == GRIP_OPEN:
        if separation > target + OPEN_DEADBAND:
            return -speed, GRIP_NARROW
        if separation >= target:
            return 0.0, GRIP_STOP
        return speed, mode
    if mode == GRIP_NARROW:
        if separation <= target:
            return 0.0, GRIP_STOP
        return -speed, mode
    return 0.0, mode


@rule
def sequence_check(last: Any, seq: Any, dt: float, armed: bool, max_gap: Any,
                   period: float) -> tuple[bool, Any, bool, bool]:
    """Check a sample's sequence number and stamp against the previous sample's.

    last, seq: the previous and this sample's sequence numbers; dt: their stamps' difference
    (s); armed: the loop drives; max_gap: LoopConfig.max_gap_samples; period: the nominal
    sample period (s). Returns (went_back, lost, gap_latches, stamp_jumped): the sequence
    went back (the hardware restarted, or samples are replayed); the samples lost between
    the two; more than max_gap of them lost while armed; the stamps differ from the
    samples' worth of periods by more than max_gap periods. The same sample offered again
    checks nothing.
    """
    if seq < last:
        return True, 0 * seq, False, False
    if seq == last:
        return False, 0 * seq, False, False
    lost = seq - last - 1
    n = seq - last
    jumped = not abs(dt - n * period) <= max_gap * period
    return False, lost, armed and lost > max_gap, jumped


@rule
def latched_state(state: int) -> int:
    """Return the state after a fault latches: ERROR from ARMED or DISARMED, else kept.

    An e-stop stays an e-stop; an error stays an error.
    """
    if state == ARMED or state == DISARMED:
        return ERROR
    return state
