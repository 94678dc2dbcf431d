"""The simulated servo board: robot DAE, servo safety, hard stops and the world, per sample.

ROS-free: the sim_hardware node and the servo_board_emulator both drive this class, so the
two are the same robot by construction. One call of :meth:`SimulatedServoBoard.step`
advances one sample period, exactly as one interrupt of the real motion-control board:

* what the drives do over the interval [t_k, t_k+1] is decided by the board's
  :class:`delta_hw.safety.ServoSafety` (the one safety decision of the project, which the
  servo-board server of the UDP protocol uses too) from the newest command the board
  holds (ideally the one that answered sample k-1: one sample of delay, as in the paper,
  section 4): a command that is stale (older than ``stale_samples``), non-finite or asks
  for it, and any command while disarmed, e-stopped or faulted, gives the *safe state*
  (the command is not applied: the stop below) for as long as the newest command is like
  that (only the e-stop, faults and a lost command stream latch); otherwise each
  torque is clamped to the servo peak (``STATUS_CLAMPED``) and the finger velocity to
  ``finger_speed_limit``;
* stops hold (a category 1 stop, IEC 60204-1): in every safe state the amplifiers stop
  the servos under power and hold them where the stop began (a servo lock: a stiff
  spring-damper about that pose, ``lock_stiffness``, ``lock_damping``, with the torque
  the drives applied last as feed-forward, so a resting arm does not move), instead of
  letting them sink; once the drives are disarmed or e-stopped (a lost command stream
  disarms them, delta_hw.safety) and at rest (every servo slower than ``zero_speed``, or
  after ``max_stop_time``), the servos' electromagnetic holding brakes (the paper's
  HG-KR73B has one) are commanded, hold after ``brake_engage_delay`` (the brake's
  datasheet figure) and the drive power goes off. A holding brake is a stiff
  spring-damper about the pose it engaged at (``hold_stiffness``, ``hold_damping``) that
  slips beyond its static friction torque (``brake_torque``). Only an arm releases them
  (at once: the 40 ms release delay of the datasheet is not modelled);
* the full constrained dynamics of delta_control (paper eq. 2, not the controller's model
  inverted) are integrated with RK4 in ``substeps`` steps; servo hard stops act as stiff
  spring-dampers; the world's contact force f on the gripper enters as tau_v = Jv^T f
  (eq. 10);
* a configuration that nears a singularity, leaves the closure constraint, or turns
  non-finite stops the simulation in a latched fault, keeping the last good state, so that
  nothing downstream ever sees NaN.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Any, Optional, Protocol

import numpy as np
from numpy.typing import NDArray

from delta_control import kinematics
from delta_control.errors import DeltaControlError
from delta_control.model import DeltaParams
from delta_hw.safety import (
    Decision,
    FLAG_REQUEST_SAFE_STATE,
    Mode,
    ServoSafety,
    STATUS_ARMED,
    STATUS_BAD_COMMAND,
    STATUS_BRAKED,
    STATUS_CLAMPED,
    STATUS_ESTOP,
    STATUS_FAULT,
    STATUS_SAFE_STATE,
    STATUS_SIMULATED,
    STATUS_STALE,
)

FloatArray = NDArray[np.float64]

# The status bits, the command flag and Mode belong to the safety decision (delta_hw.safety);
# they are re-exported here, where the rest of the project looks for them.
__all__ = ['Command', 'Decision', 'FLAG_REQUEST_SAFE_STATE', 'Mode', 'Sample', 'SimConfig',
           'SimulatedServoBoard', 'STATUS_ARMED', 'STATUS_BAD_COMMAND', 'STATUS_BRAKED',
           'STATUS_CLAMPED',
           'STATUS_ESTOP', 'STATUS_FAULT', 'STATUS_SAFE_STATE', 'STATUS_SIMULATED',
           'STATUS_STALE', 'WorldModel', 'WorldOutput']


@dataclass(frozen=True)
class SimConfig:
    """Settings of the simulated servo board (defaults: the paper's robot, section 4)."""

    sample_period: float = 1.0 / 1100.0
    """Interrupt period, s (1.1 kHz; the paper also quotes 0.88 ms, i.e. 1.136 kHz)."""
    substeps: int = 2
    """RK4 steps per sample (>= 2)."""
    stale_samples: int = 5
    """A command older than this many samples gives the safe state (age 1 is normal)."""
    finger_speed_limit: float = 0.05
    """Finger velocity commands are clamped to +-this, m/s (the gripper's limit, which the
    finger controller never exceeds and the world applies too; the protocol's default)."""
    hold_stiffness: float = 3000.0
    """Holding-brake stiffness, N m/rad (an assumption: a friction brake is rigid below its
    slip torque; sag under gravity about 0.4 mrad)."""
    hold_damping: float = 10.0
    """Holding-brake damping, N m s/rad (an assumption)."""
    brake_torque: float = 2.4
    """Static friction torque of the holding brake, N m (HG-KR73B: 2.4 N m); beyond it the
    brake slips."""
    brake_engage_delay: float = 0.02
    """Time from the brake command to the brake holding, s (HG-KR73B braking delay, DC off:
    0.02 s)."""
    lock_stiffness: float = 300.0
    """Servo-lock stiffness of a stop, N m/rad (an assumption)."""
    lock_damping: float = 3.0
    """Servo-lock damping of a stop, N m s/rad (an assumption)."""
    zero_speed: float = 0.05
    """A stop is at rest when every servo is slower than this, rad/s (an assumption)."""
    max_stop_time: float = 0.5
    """The brakes are commanded at the latest this long after a stop began, s."""
    lost_samples: int = 110
    """Armed stale decisions in a row after which the command stream is lost (disarm)."""
    servo_min: float = -0.35
    """Lower hard stop of each servo angle, rad (arm raised)."""
    servo_max: float = 1.25
    """Upper hard stop of each servo angle, rad (arm lowered)."""
    stop_stiffness: float = 300.0
    """Hard-stop stiffness, N m/rad."""
    stop_damping: float = 3.0
    """Hard-stop damping while in contact, N m s/rad."""
    rcond_min: float = 1e-6
    """Stop with a fault when rcond of the forward-kinematics Jacobian dh/dx drops below."""
    constraint_limit: float = 1e-6
    """Stop with a fault when |h|_inf exceeds this, m."""
    start_position: tuple[float, float, float] = (0.0, 0.0, 0.45)
    """Gripper position at start, m in delta_base (z down)."""

    def __post_init__(self) -> None:
        checks = {
            'sample_period': 1e-5 <= self.sample_period <= 0.1,
            'substeps': isinstance(self.substeps, int) and 2 <= self.substeps <= 100,
            'stale_samples': isinstance(self.stale_samples, int) and self.stale_samples >= 1,
            'hold_stiffness': self.hold_stiffness > 0.0 and math.isfinite(self.hold_stiffness),
            'hold_damping': self.hold_damping >= 0.0 and math.isfinite(self.hold_damping),
            'brake_torque': self.brake_torque > 0.0 and math.isfinite(self.brake_torque),
            'brake_engage_delay': 0.0 <= self.brake_engage_delay <= 1.0,
            'lock_stiffness': self.lock_stiffness > 0.0 and math.isfinite(self.lock_stiffness),
            'lock_damping': self.lock_damping >= 0.0 and math.isfinite(self.lock_damping),
            'zero_speed': self.zero_speed > 0.0 and math.isfinite(self.zero_speed),
            'max_stop_time': 0.0 <= self.max_stop_time <= 10.0,
            'lost_samples': isinstance(self.lost_samples, int)
            and self.lost_samples > self.stale_samples,
            'finger_speed_limit': self.finger_speed_limit > 0.0
            and math.isfinite(self.finger_speed_limit),
            'servo_max': self.servo_min < self.servo_max,
            'stop_stiffness': self.stop_stiffness > 0.0,
            'stop_damping': self.stop_damping >= 0.0,
            'rcond_min': 0.0 < self.rcond_min < 1.0,
            'constraint_limit': self.constraint_limit > 0.0,
            'start_position': len(self.start_position) == 3
            and all(math.isfinite(c) for c in self.start_position),
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f'SimConfig.{name} is out of range: {getattr(self, name)!r}')


@dataclass
class Command:
    """A servo command as the board receives it."""

    seq: int
    """Sequence number of the sample it answers."""
    torque: tuple[float, float, float]
    """Servo torques, N m."""
    finger_velocity: float = 0.0
    """Commanded finger separation speed, m/s, positive opening."""
    flags: int = 0
    """FLAG_* bits (FLAG_REQUEST_SAFE_STATE: the safe state while this is the newest)."""


@dataclass
class Sample:
    """One measurement, as the board reports it at an interrupt."""

    seq: int
    t: float
    y: FloatArray
    y_dot: FloatArray
    torque: FloatArray
    finger_position: float
    finger_velocity: float
    tactile_force: FloatArray
    status: int
    missed_commands: int


class WorldOutput(Protocol):
    """What a world model returns for one step (see delta_hw.world)."""

    force_on_gripper: Any
    finger_separation: float
    finger_velocity: float
    tactile_force: Any


class WorldModel(Protocol):
    """A world that the gripper touches: one step of dt at gripper position/velocity."""

    def step(self, dt: float, p: FloatArray, pd: FloatArray,
             finger_velocity_command: float) -> WorldOutput:
        """Advance dt (s) with the gripper at p (m), moving at pd (m/s)."""
        ...


@dataclass
class _GripperIdle:
    """Finger state when no world is attached: the gripper just integrates its command."""

    separation: float = 0.04
    velocity: float = 0.0


@dataclass
class SimulatedServoBoard:
    """Robot + servos + world, advanced one sample per :meth:`step` (module docstring).

    The mode, the newest command and the missed-command count live in ``safety`` (a
    :class:`delta_hw.safety.ServoSafety` with the servo peak, ``stale_samples`` and
    ``finger_speed_limit``); the servo-board emulator drives that same object through the
    protocol's ``DriveSupervisor``.
    """

    params: DeltaParams = field(default_factory=DeltaParams)
    config: SimConfig = field(default_factory=SimConfig)
    world: Optional[WorldModel] = None
    backend: str = 'fast'

    def __post_init__(self) -> None:
        from delta_control import fast  # imported (with numba) once a board is built

        functions = fast.select(self.backend)
        self._rk4 = functions.rk4_step
        self._gripper_terms = functions.gripper_terms
        self._plant_check = functions.plant_check
        self.safety = ServoSafety(self.params.tau_peak, self.config.stale_samples,
                                  self.config.finger_speed_limit, self.config.lost_samples)
        self.q = kinematics.inverse_kinematics(np.asarray(self.config.start_position),
                                               self.params)
        self.v = np.zeros(9)
        self.seq = 0
        self.t = 0.0
        self.decision: Optional[Decision] = None
        """The decision that governed the last interval (None before the first step)."""
        self._applied = np.zeros(3)
        self._flags = 0
        self._gripper = _GripperIdle()
        self._tactile = np.zeros(2)
        self._hold_y = self.y.copy()
        self.braked = True
        """The holding brakes hold the servos (at start: disarmed, braked)."""
        self.brake_engagements = 0
        """Times the brakes engaged after a stop."""
        self._lock: Optional[tuple[FloatArray, FloatArray]] = None
        self._stop_t = 0.0
        self._brake_at: Optional[float] = None
        self._last_drive = np.zeros(3)
        self.world_output: Optional[WorldOutput] = None
        """The world's output of the latest substep (contact forces, fingers, tactile)."""
        self._no_stop = np.zeros(3)
        self._no_stop.setflags(write=False)

    # --- modes (delta_hw.safety.ServoSafety; the hold pose is taken at the next step) ----
    @property
    def mode(self) -> Mode:
        """The board's mode."""
        return self.safety.mode

    @property
    def fault_message(self) -> str:
        """Why the simulation stopped ('' without a fault)."""
        return self.safety.fault_message

    @property
    def missed_commands(self) -> int:
        """Decisions at which the command answering the previous sample had not arrived."""
        return self.safety.missed_commands

    def arm(self) -> tuple[bool, str]:
        """Enable drive torque; refused after an e-stop or fault until reset."""
        return self.safety.arm()

    def disarm(self) -> tuple[bool, str]:
        """Go to the holding brakes (from armed; a latched e-stop/fault stays)."""
        return self.safety.disarm()

    def estop(self) -> tuple[bool, str]:
        """Latch the e-stop: the safe state from the next sample until reset."""
        return self.safety.estop()

    def reset(self) -> tuple[bool, str]:
        """Clear a latched e-stop; a fault stays (the simulated robot cannot recover)."""
        return self.safety.reset()

    # --- commands -----------------------------------------------------------------------
    def submit(self, command: Command) -> bool:
        """Take a command if it is newer than the one held; return whether it was taken."""
        return self.safety.submit(command.seq, command.torque, command.finger_velocity,
                                  bool(command.flags & FLAG_REQUEST_SAFE_STATE))

    # --- measurement --------------------------------------------------------------------
    @property
    def y(self) -> FloatArray:
        """Servo angles (q11, q21, q31), rad."""
        return self.q[[0, 3, 6]]

    @property
    def y_dot(self) -> FloatArray:
        """Servo velocities, rad/s."""
        return self.v[[0, 3, 6]]

    def status(self) -> int:
        """STATUS_* bits of the board now."""
        bits = STATUS_SIMULATED | self._flags
        if self.braked:
            bits |= STATUS_BRAKED
        mode = self.safety.mode
        if mode is Mode.ARMED:
            bits |= STATUS_ARMED
        elif mode is Mode.ESTOP:
            bits |= STATUS_ESTOP
        elif mode is Mode.FAULT:
            bits |= STATUS_FAULT
        return bits

    def measure(self) -> Sample:
        """Return the sample of the current interrupt (state at time t, sequence seq)."""
        return Sample(self.seq, self.t, self.y.copy(), self.y_dot.copy(), self._applied.copy(),
                      self._gripper.separation, self._gripper.velocity, self._tactile.copy(),
                      self.status(), self.missed_commands)

    def gripper_position(self) -> FloatArray:
        """Gripper centre z (3,) in delta_base, m."""
        return kinematics.end_effector_position(self.q, self.params)

    # --- one interrupt --------------------------------------------------------------------
    def decide(self) -> Decision:
        """Decide the drive output for the interval after sample seq (counts a miss)."""
        return self.safety.decide(self.seq)

    def _stop_torque(self, q: FloatArray, v: FloatArray) -> FloatArray:
        """Hard-stop torques on the three servos (spring-damper beyond the limits)."""
        cfg = self.config
        if cfg.servo_min <= q[0] <= cfg.servo_max and cfg.servo_min <= q[3] <= cfg.servo_max \
                and cfg.servo_min <= q[6] <= cfg.servo_max:
            return self._no_stop
        out = np.zeros(3)
        for i, j in enumerate((0, 3, 6)):
            if q[j] > cfg.servo_max:
                out[i] = -cfg.stop_stiffness * (q[j] - cfg.servo_max) - cfg.stop_damping * v[j]
            elif q[j] < cfg.servo_min:
                out[i] = -cfg.stop_stiffness * (q[j] - cfg.servo_min) - cfg.stop_damping * v[j]
        return out

    def step(self, decision: Optional[Decision] = None) -> Sample:
        """Advance one sample period; return the new sample (seq + 1).

        The interval is driven by `decision`, which must have been decided at this
        sample by this board's ``safety`` (the emulator's supervisor does that before it
        sends the state), or by :meth:`decide` when None (sim_hardware).
        """
        if decision is None:
            decision = self.safety.decide(self.seq)
        elif decision.seq != self.seq:
            raise ValueError(f'decision for sample {decision.seq} given at sample {self.seq}')
        self.decision = decision
        if self.safety.mode is Mode.FAULT:
            return self._stopped()
        cfg = self.config
        driving = decision.mode is Mode.ARMED and not decision.safe
        self._stop_sequence(driving, decision.mode is not Mode.ARMED)
        tau = np.array(decision.torque, dtype=np.float64)
        finger_cmd = float(decision.finger_velocity)
        self._flags = decision.status
        dt = cfg.sample_period / cfg.substeps
        q, v = self.q, self.v
        applied = np.zeros(3)
        peak = self.params.tau_peak
        try:
            lock = self._lock
            for _ in range(cfg.substeps):
                if self.braked:
                    drive = np.clip(-cfg.hold_stiffness * (q[[0, 3, 6]] - self._hold_y)
                                    - cfg.hold_damping * v[[0, 3, 6]],
                                    -cfg.brake_torque, cfg.brake_torque)
                elif lock is not None:
                    want = (lock[1] - cfg.lock_stiffness * (q[[0, 3, 6]] - lock[0])
                            - cfg.lock_damping * v[[0, 3, 6]])
                    drive = np.clip(want, -peak, peak)
                else:
                    drive = tau
                tau_v = self._world_torque(dt, q, v, finger_cmd)
                q, v = self._rk4(q, v, dt, drive, tau_v, self.params, self._stop_torque(q, v))
                applied += drive / cfg.substeps
            self._check(q, v)
        except (DeltaControlError, FloatingPointError, ValueError, np.linalg.LinAlgError) as exc:
            self._fault(f'simulation stopped at t={self.t:.4f} s, seq {self.seq}: {exc}')
            return self._stopped()
        self.q, self.v = q, v
        self._applied = applied
        if driving:
            self._last_drive = applied
        self.seq += 1
        self.t = self.seq * self.config.sample_period
        return self.measure()

    def _stop_sequence(self, driving: bool, disarmed: bool) -> None:
        """Advance the stop: servo lock, brake command when at rest, brakes after the delay.

        `driving`: the interval applies a command (brakes released, no stop); `disarmed`:
        the drives are disarmed or e-stopped (the stop ends on the brakes).
        """
        cfg = self.config
        if driving:
            if self.braked:
                self.braked = False         # an arm releases the brakes
            self._lock = None
            self._brake_at = None
            return
        if self.braked:
            return
        if self._lock is None:              # a stop begins: hold where the servos are
            self._lock = (self.y.copy(), self._last_drive.copy())
            self._stop_t = self.t
        if disarmed and self._brake_at is None:
            at_rest = float(np.max(np.abs(self.y_dot))) < cfg.zero_speed
            if at_rest or self.t - self._stop_t >= cfg.max_stop_time:
                self._brake_at = self.t + cfg.brake_engage_delay
        if self._brake_at is not None and self.t >= self._brake_at - 1e-12:
            self.braked = True
            self.brake_engagements += 1
            self._hold_y = self.y.copy()
            self._lock = None
            self._brake_at = None
            self._last_drive = np.zeros(3)

    def _stopped(self) -> Sample:
        """One sample of the stopped simulation (latched fault): nothing moves."""
        self.seq += 1
        self.t = self.seq * self.config.sample_period
        self._applied = np.zeros(3)
        self.v = np.zeros(9)
        return self.measure()

    def _world_torque(self, dt: float, q: FloatArray, v: FloatArray,
                      finger_cmd: float) -> Optional[FloatArray]:
        """Step the world at the gripper's state; return Jv^T f (or None without a world)."""
        if self.world is None:
            g = self._gripper
            g.velocity = finger_cmd
            g.separation += finger_cmd * dt
            return None
        p, pd, jv = self._gripper_terms(q, v, self.params)
        out = self.world.step(dt, p, pd, finger_cmd)
        self.world_output = out
        self._gripper.separation = float(out.finger_separation)
        self._gripper.velocity = float(out.finger_velocity)
        self._tactile = np.asarray(out.tactile_force, dtype=np.float64)
        f = np.asarray(out.force_on_gripper, dtype=np.float64)
        return jv.T @ f

    def _check(self, q: FloatArray, v: FloatArray) -> None:
        """Raise when the new state is non-finite, off the constraint or near singular."""
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            raise FloatingPointError('the state became non-finite')
        h, rc = self._plant_check(q, self.params)
        if not h <= self.config.constraint_limit:
            raise FloatingPointError(
                f'closure constraint violated: |h| = {h:.3e} m > {self.config.constraint_limit}')
        if not rc >= self.config.rcond_min:
            raise FloatingPointError(
                f'near a singularity: rcond(dh/dx) = {rc:.2e} < {self.config.rcond_min:.0e} '
                f'at y = {np.round(q[[0, 3, 6]], 5).tolist()} rad')

    def _fault(self, message: str) -> None:
        self.safety.fault(message)
        self._flags = STATUS_SAFE_STATE
