"""Collision detection without extra sensors: a model-based force observer and the pads.

ROS-free; fed once per hardware sample (the servo board's rate, 1.1 kHz) from what the
hardware state carries: servo angles and velocities, the torque the servos applied over the
last sample, the tactile pads and the finger opening. It runs beside the control loop, not
inside its compiled per-sample step (delta_control.native_loop stays the reference loop's
twin), and reacts through the loop's existing commands (docs/finger_safety.md).

External force observer. The robot's constrained dynamics (paper eqs. 2, 17-19) give the
servo acceleration y_ddot_model(q, y_dot, tau) the applied torque alone would cause
(gravity, velocity terms and joint damping included: fast.dae_acceleration); an external
force f_ext on the gripper adds M_y^-1 Jc^T f_ext. So with the velocity change of one
sample, y_ddot ~ (y_dot_k - y_dot_k-1) / T, and the torque applied over it, tau_k (the
hardware state's servo_torque),

    f_hat_k = Jc^-T M_y ((y_dot_k - y_dot_k-1) / T - y_ddot_model(q_k, y_dot_k, tau_k)),

the force of the world on the gripper (N, delta_base). Filtered at `bandwidth` (a first
order low pass: the momentum observer's dynamics, r_dot = K (f_ext - r), in its discrete
form) it is compared with a threshold: `travel_threshold` away from the board,
`contact_threshold` in the last `contact_zone` above the board, where a carried piece is
expected to meet it. The model is the controller's own; on the real robot model error and
encoder noise set the thresholds (a simulation cannot measure them).

Tactile. When the fingers close for a grasp and both pads press, the opening must match
the expected piece (its diameter within `width_tolerance`): a closed grip on something of
another width (a finger is 10-16 mm, a pawn 19 mm) is a collision. Away from a grasp, a
pad force above `pad_threshold` is one too.

Reaction (Reaction): stop the trajectory and retract `retract_distance` along the observed
force (away from what was hit) in `retract_time`, with soft gains, open the fingers, and
give the reason the game pauses for.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np
from numpy.typing import ArrayLike, NDArray

from delta_control import fast
from delta_control import kinematics as kin
from delta_control.errors import ParameterError
from delta_control.model import DeltaParams

FloatArray = NDArray[np.float64]

MAX_GAP_SAMPLES = 20
"""Up to this many samples apart (18 ms), two updates still give a velocity change: its
mean acceleration against the newest torque. The torque of a jerk-limited move changes
little in that time (200 m/s^3 over 18 ms: 3.6 m/s^2, under 2 N on the arm's ~0.9 kg
for the estimate's mean), and a hit within the gap still shows as its impulse over the
gap (a subscriber in the lockstep graph sees about half the samples)."""

__all__ = ['CollisionEvent', 'CollisionSupervisor', 'external_force', 'MAX_GAP_SAMPLES',
           'SupervisorConfig']


@dataclasses.dataclass(frozen=True)
class SupervisorConfig:
    """Thresholds, filter and reaction of the collision supervisor (SI units)."""

    sample_period: float = 1.0 / 1100.0
    """Hardware sample period T (s)."""
    bandwidth: float = 600.0
    """Observer low-pass bandwidth (rad/s): time constant 1.5 samples."""
    travel_threshold: float = 8.0
    """Force (N) that is a collision away from the board."""
    contact_threshold: float = 25.0
    """Force (N) that is a collision in the contact zone (a piece is set down there)."""
    contact_zone: float = 0.006
    """Height of the fingertips above the board (m) below which a contact is expected."""
    board_z: float = 0.55
    """Board surface in delta_base (m, z down)."""
    finger_length: float = 0.03
    """Fingertips below the gripper centre (m)."""
    pad_threshold: float = 1.0
    """Pad force (N) that is a collision when no grasp is expected."""
    width_tolerance: float = 0.003
    """A grip this much narrower or wider than the expected piece (m) is a collision."""
    retract_distance: float = 0.015
    """Retreat along the observed force (m)."""
    retract_time: float = 0.06
    """Shortest time of the retreat (s); longer if retract_max_acceleration asks it."""
    retract_max_acceleration: float = 18.0
    """Peak acceleration of the retreat (m/s^2): under the controller's limit on raw tracks
    (trajectory_max_acceleration, 20), which would refuse a faster retreat."""
    soft_kp: float = 100.0
    """Position gain after a collision (1/s^2)."""
    soft_kv: float = 20.0
    """Velocity gain after a collision (1/s)."""

    def __post_init__(self) -> None:
        """Check that every number is finite and positive."""
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not (math.isfinite(value) and value > 0.0):
                raise ParameterError(f.name, value, 'must be finite and > 0')


@dataclasses.dataclass(frozen=True)
class CollisionEvent:
    """One detected collision: when, what and which way."""

    seq: int
    """Hardware sample of the detection."""
    t: float
    """Its hardware time (s)."""
    source: str
    """'force' (the observer) or 'tactile' (the pads)."""
    force: tuple[float, float, float]
    """Observed force of the world on the gripper at the detection (N)."""
    retract: tuple[float, float, float]
    """Unit direction to retreat along (delta_base)."""
    reason: str
    """In words, for the game's pause."""


def external_force(q: ArrayLike, ydot: ArrayLike, ydot_prev: ArrayLike, tau: ArrayLike,
                   period: float, params: DeltaParams) -> FloatArray:
    """Return f_hat (3,), the world's force on the gripper over one sample (module doc).

    The model's servo acceleration under tau alone (the constrained dynamics,
    fast.dae_acceleration: gravity, velocity terms and joint damping included) against
    the measured one; the difference times M_y is Jc^T f_ext.
    """
    qa = np.asarray(q, dtype=np.float64)
    yd = np.asarray(ydot, dtype=np.float64)
    terms = fast.kinematic_terms(qa, params)
    v = kin.velocity_map(qa, params, terms['dgdy']) @ yd
    vdot, _ = fast.dae_acceleration(qa, v, np.asarray(tau, dtype=np.float64), params)
    measured = (yd - np.asarray(ydot_prev, dtype=np.float64)) / period
    tau_ext = terms['my_projected'] @ (measured - vdot[kin.Y_INDEX])
    return np.asarray(np.linalg.solve(terms['jc'].T, tau_ext), dtype=np.float64)


class CollisionSupervisor:
    """Per-sample detector (module docstring); update() returns an event once, then latches."""

    def __init__(self, config: Optional[SupervisorConfig] = None,
                 params: Optional[DeltaParams] = None) -> None:
        self.config = config if config is not None else SupervisorConfig()
        self.params = params if params is not None else DeltaParams()
        self.force = np.zeros(3)
        """Filtered observed force (N)."""
        self.peak = 0.0
        """Largest |filtered force| seen outside the contact zone so far (N)."""
        self.peak_zone = 0.0
        """Largest |filtered force| seen inside the contact zone so far (N)."""
        self.event: Optional[CollisionEvent] = None
        self._ydot_prev: Optional[FloatArray] = None
        self._alpha = 1.0 - math.exp(-self.config.bandwidth * self.config.sample_period)
        self.grasp_width: Optional[float] = None
        """Expected width of the piece being grasped (m); None: no grasp expected."""
        self._releasing = False
        self._seq_prev: Optional[int] = None
        self.gaps = 0
        """Samples missed between updates (the observer restarts after each)."""

    def expect_grasp(self, width: Optional[float]) -> None:
        """Tell it a grasp of a piece this wide starts (m), or None when it is over."""
        if width is not None and not (math.isfinite(width) and width > 0.0):
            raise ParameterError('width', width, 'must be finite and > 0, or None')
        if width is None and self.grasp_width is not None:
            self._releasing = True          # the pads let go: not a contact until they did
        self.grasp_width = width

    def reset(self) -> None:
        """Clear a latched event and the filter (after the pause is resolved)."""
        self.event = None
        self.force = np.zeros(3)
        self._ydot_prev = None
        self._releasing = False
        self._seq_prev = None

    def in_contact_zone(self, z: ArrayLike) -> bool:
        """Return whether the fingertips at gripper position z are in the contact zone."""
        c = self.config
        return c.board_z - (float(np.asarray(z)[2]) + c.finger_length) < c.contact_zone

    def update(self, seq: int, t: float, q: ArrayLike, z: ArrayLike, ydot: ArrayLike,
               tau_applied: ArrayLike, tactile: ArrayLike,
               finger_position: float) -> Optional[CollisionEvent]:
        """Take one hardware sample; return a new CollisionEvent, else None.

        q: the full configuration (9,) of forward kinematics at this sample; z the gripper
        position (m); ydot the servo velocities (rad/s); tau_applied the torque applied
        over the interval that ended at this sample (N m); tactile (f1, f2) in N.
        """
        c = self.config
        yd = np.asarray(ydot, dtype=np.float64)
        step = 1 if self._seq_prev is None else int(seq) - self._seq_prev
        if step != 1:
            self.gaps += 1
            if not 1 < step <= MAX_GAP_SAMPLES:
                self._ydot_prev = None        # too many lost: no velocity change to use
        self._seq_prev = int(seq)
        if self._ydot_prev is not None:
            # Over lost samples, the velocity change of all of them against this sample's
            # torque (a subscriber that cannot keep up still sees a lasting force).
            raw = external_force(q, yd, self._ydot_prev, tau_applied, step * c.sample_period,
                                 self.params)
            self.force = self.force + self._alpha * (raw - self.force)
        self._ydot_prev = yd.copy()
        if self.event is not None:
            return None
        magnitude = float(np.linalg.norm(self.force))
        zone = self.in_contact_zone(z)
        if zone:
            self.peak_zone = max(self.peak_zone, magnitude)
        else:
            self.peak = max(self.peak, magnitude)
        limit = c.contact_threshold if zone else c.travel_threshold
        reason = ''
        source = 'force'
        if magnitude > limit:
            where = 'near the board' if zone else 'away from the board'
            reason = (f'unexpected contact {where}: {magnitude:.1f} N on the gripper '
                      f'(threshold {limit:g} N)')
        pads = np.asarray(tactile, dtype=np.float64)
        f1, f2 = float(pads[0]), float(pads[1])
        if not reason:
            if self.grasp_width is not None:
                if (f1 > c.pad_threshold and f2 > c.pad_threshold
                        and abs(finger_position - self.grasp_width) > c.width_tolerance):
                    source = 'tactile'
                    reason = (f'the pads closed on something {finger_position * 1e3:.0f} mm '
                              f'wide where a {self.grasp_width * 1e3:.0f} mm piece was '
                              'expected')
            elif self._releasing:
                self._releasing = max(f1, f2) > 0.5 * c.pad_threshold
            elif max(f1, f2) > c.pad_threshold:
                source = 'tactile'
                reason = f'a pad felt {max(f1, f2):.1f} N with no grasp expected'
        if not reason:
            return None
        if magnitude > 1e-9 and source == 'force':
            direction = self.force / magnitude
        else:
            direction = np.array([0.0, 0.0, -1.0])          # up, away from the board
        self.event = CollisionEvent(int(seq), float(t), source,
                                    tuple(float(v) for v in self.force),  # type: ignore
                                    tuple(float(v) for v in direction),  # type: ignore
                                    reason)
        return self.event

    def retract_track(self, z: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray,
                                                   FloatArray]:
        """Return (t, r, rd, rdd) of the retreat from z along the event's direction.

        A quintic rest-to-rest profile over retract_time, sampled every sample period;
        ValueError without an event.
        """
        if self.event is None:
            raise ValueError('no collision event to retract from')
        c = self.config
        # The quintic's peak acceleration is (10 / sqrt(3)) d / T^2.
        duration = max(c.retract_time, math.sqrt(10.0 / math.sqrt(3.0) * c.retract_distance
                                                 / c.retract_max_acceleration))
        n = max(2, int(math.ceil(duration / c.sample_period)) + 1)
        t = np.linspace(0.0, duration, n)
        s = t / duration
        pos = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
        vel = (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / duration
        acc = (60 * s - 180 * s ** 2 + 120 * s ** 3) / duration ** 2
        u = np.asarray(self.event.retract) * c.retract_distance
        z0 = np.asarray(z, dtype=np.float64)
        return (t, z0 + np.outer(pos, u), np.outer(vel, u), np.outer(acc, u))
