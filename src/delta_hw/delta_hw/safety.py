"""The servo safety decision, implemented once for the simulator and the servo-board server.

ROS-free and numpy-free (standard library only). :class:`ServoSafety` is the one place that
decides, at every interrupt k, what the drives do over [t_k, t_k+1]. Both hardware paths
use it: ``delta_hw.plant.SimulatedServoBoard`` (so sim_hardware, the in-process closed
loop and the experiments) and ``delta_hw.protocol.DriveSupervisor`` (the servo-board
server side of the UDP protocol, so servo_board_emulator behind hardware_bridge). For the
same commands and mode requests the two paths therefore give the same torques and the
same status bits, bit for bit.

The semantic (the project's requirement):

* the output for [t_k, t_k+1] comes from the **newest command held** (normally the one
  answering sample k - 1: one sample of delay);
* **DISARMED** (the initial mode): the safe state, with the servos' holding brakes;
  **ESTOP** and **FAULT**: the safe state (no command applied: the drives stop). The
  e-stop is latched until :meth:`ServoSafety.reset`; a fault is latched for good (the
  robot, or the simulation, cannot recover); arming is refused while either is latched;
* **ARMED**: the newest command is checked, in this order, and the first match gives the
  safe state: there is none, or it is *stale* (its age k - seq is negative or more than
  ``max_age`` samples; the age is 1 in normal operation) -> ``STATUS_STALE``; a torque or
  the finger velocity is NaN or infinite -> ``STATUS_BAD_COMMAND``; it requests the safe
  state (``FLAG_REQUEST_SAFE_STATE``). Otherwise each torque is clamped to +-``tau_peak``
  (``STATUS_CLAMPED`` when one was) and the finger velocity to +-``finger_speed_limit``;
* such a safe state lasts exactly as long as the newest command is like that: nothing is
  latched, the mode stays ARMED, and the next fresh, finite command without the request
  drives again; but after ``lost_samples`` consecutive stale decisions (100 ms by
  default) once commands have come, the command stream is lost: the drives disarm
  (``lost_streams`` counts it),
  their stop ends on the holding brakes and only a new arm drives again (a controller
  that answers with safe-state requests is no lost stream: the drives hold);
* what the drives do in a safe state (the simulated board, ``delta_hw.plant``): a
  category 1 stop, the amplifiers holding the servos where the stop began, then, once
  disarmed or e-stopped and at rest, the holding brakes (engage delay from the servo's
  data); ``STATUS_BRAKED`` while they hold;
* **missed commands**: once a command has been held, every decision at which the newest
  command does not answer k - 1 (its seq < k - 1) counts one miss;
* **only echoes of recent samples are taken**: a command is held only if it echoes a sample
  the board has decided (published) and would not be stale at the next decision, i.e. its
  seq lies in [k - max_age, k] for the next decision k. Anything else (a seq from the
  future such as 2**64 - 1, or an old one) is counted in ``ignored`` and changes nothing,
  so no value of seq can block the command path.

The status bits of a decision are those of ``delta_msgs/HardwareState`` (the values are
checked by a test); the protocol maps them onto its own ``StateFlag`` bits.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from typing import Optional

# Status bits and the command flag: delta_msgs/HardwareState.STATUS_* and
# HardwareCommand.FLAG_REQUEST_SAFE_STATE (checked by a test), defined once for the
# compiled loop and the boards in delta_control.hardware_bits.
from delta_control.hardware_bits import (  # noqa: F401 - re-exported
    FLAG_REQUEST_SAFE_STATE,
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

LOST_SAMPLES = 110
"""Armed and stale for this many decisions in a row: the stream is lost (100 ms)."""

Vector3 = tuple[float, float, float]
_ZERO: Vector3 = (0.0, 0.0, 0.0)


class Mode(enum.Enum):
    """What the board does with the servos."""

    DISARMED = 'disarmed'
    ARMED = 'armed'
    ESTOP = 'estop'
    FAULT = 'fault'


def is_stale(sample: int, echo_seq: int, max_age: int) -> bool:
    """Return True if a command echoing `echo_seq` must not be applied at `sample`.

    Its age is sample - echo_seq (1 in normal operation); it is stale when the age is
    more than `max_age` or negative (it claims a sample not produced yet).
    """
    age = sample - echo_seq
    return age < 0 or age > max_age


def _clamp(value: float, limit: float) -> float:
    return limit if value > limit else -limit if value < -limit else value


def limit_command(torque: Vector3, finger_velocity: float, tau_peak: float,
                  finger_speed_limit: float) -> Optional[tuple[Vector3, float, bool, bool]]:
    """Clamp a command: (torques, finger velocity, torque clamped, finger clamped).

    Each torque is saturated separately at +-tau_peak, the finger velocity at
    +-finger_speed_limit. None when any value is NaN or infinite (the command is unusable:
    the safe state).
    """
    t0, t1, t2 = torque
    if not (math.isfinite(t0) and math.isfinite(t1) and math.isfinite(t2)
            and math.isfinite(finger_velocity)):
        return None
    c0, c1, c2 = _clamp(t0, tau_peak), _clamp(t1, tau_peak), _clamp(t2, tau_peak)
    fv = _clamp(finger_velocity, finger_speed_limit)
    return (c0, c1, c2), fv, c0 != t0 or c1 != t1 or c2 != t2, fv != finger_velocity


def check_limits(tau_peak: float, finger_speed_limit: float) -> None:
    """Raise ValueError unless both limits are finite and positive."""
    if not (math.isfinite(tau_peak) and tau_peak > 0.0):
        raise ValueError(f'tau_peak must be finite and positive, got {tau_peak}')
    if not (math.isfinite(finger_speed_limit) and finger_speed_limit > 0.0):
        raise ValueError(
            f'finger_speed_limit must be finite and positive, got {finger_speed_limit}')


@dataclasses.dataclass(frozen=True, slots=True)
class Decision:
    """What the drives do over [t_k, t_k+1], decided at interrupt k."""

    seq: int
    """The sample k it was decided at."""
    torque: Vector3
    """Drive torques, N m (clamped; zero in the safe state)."""
    finger_velocity: float
    """Finger velocity command, m/s (clamped; zero in the safe state)."""
    status: int
    """STATUS_SAFE_STATE, STATUS_STALE, STATUS_BAD_COMMAND, STATUS_CLAMPED bits."""
    mode: Mode
    """The mode it was decided in (DISARMED: the holding brakes act)."""
    applied_seq: Optional[int]
    """Seq of the command applied; None in the safe state."""
    missed: bool
    """The command answering k - 1 had not arrived (counted in missed_commands)."""
    missed_commands: int
    """Cumulative missed-command count after this decision."""
    finger_clamped: bool
    """The finger velocity was saturated."""

    @property
    def safe(self) -> bool:
        """True in the safe state (no command applied: the stop, or the holding brakes)."""
        return bool(self.status & STATUS_SAFE_STATE)


class ServoSafety:
    """Mode, newest command and missed-command count of one servo board (module docstring).

    Mode changes (:meth:`arm`, :meth:`disarm`, :meth:`estop`, :meth:`reset`,
    :meth:`fault`) act from the next :meth:`decide` on; :meth:`submit` keeps the newest
    command. Not thread-safe: the owner serialises the calls (sim_hardware under its lock,
    the emulator in its single loop).
    """

    __slots__ = ('tau_peak', 'max_age', 'finger_speed_limit', 'lost_samples', 'mode',
                 'fault_message', 'missed_commands', 'holds', 'newest_seq', 'next_sample',
                 'ignored', 'lost_streams', '_safe_run', '_torque', '_finger', '_request_safe')

    def __init__(self, tau_peak: float, max_age: int, finger_speed_limit: float,
                 lost_samples: int = LOST_SAMPLES) -> None:
        """Create a disarmed board: torque limit (N m), command age limit (samples), m/s.

        `lost_samples`: armed stale decisions in a row that make the stream lost (disarm).
        """
        check_limits(tau_peak, finger_speed_limit)
        if not (isinstance(max_age, int) and max_age >= 1):
            raise ValueError(f'the command age limit must be an int >= 1, got {max_age!r}')
        if not (isinstance(lost_samples, int) and lost_samples > max_age):
            raise ValueError(f'lost_samples must be an int above the command age limit '
                             f'{max_age}, got {lost_samples!r}')
        self.lost_samples = lost_samples
        self.lost_streams = 0
        """Times the drives disarmed because the command stream was lost."""
        self._safe_run = 0
        self.tau_peak = tau_peak
        self.max_age = max_age
        self.finger_speed_limit = finger_speed_limit
        self.mode = Mode.DISARMED
        self.fault_message = ''
        self.missed_commands = 0
        self.holds = 0
        """Times the drives went to the holding brakes (a plant re-takes its hold pose)."""
        self.newest_seq: Optional[int] = None
        """Seq of the newest command held, None before the first (of the stream)."""
        self.next_sample = 0
        """The sample k of the next decision (the last decided one + 1)."""
        self.ignored = 0
        """Commands not taken because they echo no recent sample (see :meth:`submit`)."""
        self._torque: Vector3 = _ZERO
        self._finger = 0.0
        self._request_safe = False

    # --- modes ------------------------------------------------------------------------
    def arm(self) -> tuple[bool, str]:
        """Enable drive torque; refused while an e-stop or a fault is latched."""
        if self.mode in (Mode.ESTOP, Mode.FAULT):
            return False, f'refused: {self.mode.value} is latched; reset first'
        if self.mode is not Mode.ARMED:
            self._safe_run = 0
        self.mode = Mode.ARMED
        return True, 'armed'

    def disarm(self) -> tuple[bool, str]:
        """Armed: go to the holding brakes. A latched e-stop or fault stays."""
        if self.mode is Mode.ARMED:
            self.mode = Mode.DISARMED
            self.holds += 1
        return True, self.mode.value

    def estop(self) -> tuple[bool, str]:
        """Latch the e-stop: the safe state from the next decision until reset."""
        if self.mode is not Mode.FAULT:
            self.mode = Mode.ESTOP
        return True, self.mode.value

    def reset(self) -> tuple[bool, str]:
        """Clear a latched e-stop (or disarm); a fault stays latched."""
        if self.mode is Mode.FAULT:
            return False, f'refused: fault is latched ({self.fault_message})'
        if self.mode is not Mode.DISARMED:
            self.mode = Mode.DISARMED
            self.holds += 1
        return True, 'disarmed'

    def fault(self, message: str) -> None:
        """Latch a fault for good (the first message is kept)."""
        if self.mode is not Mode.FAULT:
            self.mode = Mode.FAULT
            self.fault_message = message

    # --- commands -----------------------------------------------------------------------
    def submit(self, seq: int, torque: Vector3, finger_velocity: float,
               request_safe: bool = False) -> bool:
        """Hold a command if it is newer than the one held; return whether it was taken.

        It must echo a recent sample: seq in [k - max_age, k] for the next decision k (it
        would be fresh then). Otherwise it is counted in ``ignored`` and nothing changes.
        """
        k = self.next_sample
        if not k - self.max_age <= seq <= k:
            self.ignored += 1
            return False
        if self.newest_seq is not None and seq <= self.newest_seq:
            return False
        t0, t1, t2 = torque
        self.newest_seq = seq
        self._torque = (t0, t1, t2)
        self._finger = finger_velocity
        self._request_safe = request_safe
        return True

    def forget(self) -> None:
        """Start a new command stream: no command held, miss count zero (mode unchanged)."""
        self.newest_seq = None
        self.missed_commands = 0

    # --- one interrupt ----------------------------------------------------------------
    def decide(self, k: int) -> Decision:
        """Count a miss if any, and decide the drive output for [t_k, t_k+1]."""
        self.next_sample = k + 1
        seq = self.newest_seq
        missed = seq is not None and seq < k - 1
        if missed:
            self.missed_commands += 1
        mode = self.mode
        if mode is not Mode.ARMED:
            return Decision(k, _ZERO, 0.0, STATUS_SAFE_STATE, mode, None, missed,
                            self.missed_commands, False)
        if seq is None or is_stale(k, seq, self.max_age):
            return self._stale(k, missed)
        self._safe_run = 0
        limited = limit_command(self._torque, self._finger, self.tau_peak,
                                self.finger_speed_limit)
        if limited is None:
            return Decision(k, _ZERO, 0.0, STATUS_SAFE_STATE | STATUS_BAD_COMMAND, mode, None,
                            missed, self.missed_commands, False)
        if self._request_safe:
            return Decision(k, _ZERO, 0.0, STATUS_SAFE_STATE, mode, None, missed,
                            self.missed_commands, False)
        torque, finger, torque_clamped, finger_clamped = limited
        return Decision(k, torque, finger, STATUS_CLAMPED if torque_clamped else 0, mode, seq,
                        missed, self.missed_commands, finger_clamped)

    def _stale(self, k: int, missed: bool) -> Decision:
        """Decide an armed stale sample; the lost_samples-th in a row disarms (stream lost).

        Before the first command of a stream there is no stream to lose: the drives hold.
        """
        if self.newest_seq is not None:
            self._safe_run += 1
        if self._safe_run >= self.lost_samples:
            self._safe_run = 0
            self.lost_streams += 1
            self.mode = Mode.DISARMED
            self.holds += 1
            return Decision(k, _ZERO, 0.0, STATUS_SAFE_STATE, Mode.DISARMED, None, missed,
                            self.missed_commands, False)
        return Decision(k, _ZERO, 0.0, STATUS_SAFE_STATE | STATUS_STALE, Mode.ARMED, None,
                        missed, self.missed_commands, False)
