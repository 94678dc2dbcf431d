"""The servo-board server's drive supervisor and the command rules of the protocol.

ROS-free. The decision itself is delta_hw.safety; this module turns request bits into
mode changes and decisions into state bits, and holds the client-side watchdog and clamp
rules. Re-exported by `delta_hw.protocol`.
"""

import dataclasses
from typing import Final

from delta_hw.packets import (
    CommandFlag,
    CommandPacket,
    DEFAULT_FINGER_SPEED_LIMIT,
    DEFAULT_MAX_COMMAND_AGE,
    DEFAULT_TAU_PEAK,
    NO_COMMAND,
    StateFlag,
    Vector3,
)
from delta_hw.safety import (
    check_limits,
    Decision,
    is_stale,
    limit_command,
    LOST_SAMPLES,
    Mode,
    ServoSafety,
    STATUS_BAD_COMMAND,
    STATUS_CLAMPED,
    STATUS_SAFE_STATE,
    STATUS_STALE,
)

__all__ = [
    'CommandWatchdog', 'decision_flags', 'DriveDecision', 'DriveSupervisor',
    'sanitize_command', 'SanitizedCommand',
]

# --------------------------------------------------------------------------- safety
# The decision itself is delta_hw.safety (shared with the simulated servo board); this
# section is the protocol's side of it: the watchdog and clamp rules for clients, and the
# server's supervisor that turns request bits into mode changes and decisions into bits.


@dataclasses.dataclass(slots=True, frozen=True)
class CommandWatchdog:
    """Stale-command rule (`delta_hw.safety.is_stale`): a command echoing e is k - e old.

    Nominally the command answering k - 1 is applied at k (age 1). It is stale when its
    age exceeds `max_age_samples`, when there is none, or when it claims a sample the
    server has not produced yet (negative age).
    """

    max_age_samples: int = DEFAULT_MAX_COMMAND_AGE
    """N: the largest accepted age in samples (>= 1)."""

    def __post_init__(self) -> None:
        """Reject N < 1 (no command could ever be fresh)."""
        if self.max_age_samples < 1:
            raise ValueError(f'max_age_samples must be >= 1, got {self.max_age_samples}')

    def age(self, sample: int, echo_seq: int | None) -> int | None:
        """Age in samples of the command echoing `echo_seq` at `sample`, None without one."""
        return None if echo_seq is None else sample - echo_seq

    def is_stale(self, sample: int, echo_seq: int | None) -> bool:
        """Return True if the command must not be applied at `sample` (safe state)."""
        return echo_seq is None or is_stale(sample, echo_seq, self.max_age_samples)


@dataclasses.dataclass(slots=True, frozen=True)
class SanitizedCommand:
    """The values to apply after `sanitize_command`, with what was changed."""

    torques: Vector3
    """Drive torques in N m, each within [-tau_peak, tau_peak] (zero if safe_state)."""
    finger_velocity: float
    """Finger velocity in m/s within the limit (zero if safe_state)."""
    torque_clamped: bool
    """At least one torque was saturated."""
    finger_clamped: bool
    """The finger velocity was saturated."""
    safe_state: bool
    """A value was NaN or infinite: the command gives the safe state."""


def sanitize_command(torques: Vector3, finger_velocity: float, tau_peak: float,
                     finger_speed_limit: float) -> SanitizedCommand:
    """Saturate each torque at +-tau_peak and the finger velocity at +-finger_speed_limit.

    The server's own rule (`delta_hw.safety.limit_command`), for a client that checks its
    commands before sending (hardware_bridge does). Any non-finite value makes the whole
    command unusable: the result is zero torque and zero finger velocity with
    `safe_state` set (the server gives the safe state for such a command).
    """
    check_limits(tau_peak, finger_speed_limit)
    limited = limit_command(torques, finger_velocity, tau_peak, finger_speed_limit)
    if limited is None:
        return SanitizedCommand((0.0, 0.0, 0.0), 0.0, False, False, True)
    out, fv, torque_clamped, finger_clamped = limited
    return SanitizedCommand(out, fv, torque_clamped, finger_clamped, False)


@dataclasses.dataclass(slots=True, frozen=True)
class DriveDecision:
    """What the server does at one interrupt."""

    torques: Vector3
    """Drive torques to write to the amplifiers, N m (zero in the safe state)."""
    finger_velocity: float
    """Finger velocity to write to the gripper D/A, m/s (zero in the safe state)."""
    flags: int
    """`StateFlag` bits to report in this sample's state packet."""
    applied_seq: int
    """Echo seq of the command applied, or `NO_COMMAND`."""
    commands_missed: int
    """Cumulative missed-command count to report."""
    safety: Decision
    """The shared decision it was made from (a simulated board integrates with it)."""

    @property
    def safe_state(self) -> bool:
        """True when the command is not applied (the drives stop and hold)."""
        return bool(self.flags & StateFlag.SAFE_STATE)


# Plain ints: an IntFlag operation costs about a microsecond, and these run per interrupt.
_REQ_ARM: Final = int(CommandFlag.ARM)
_REQ_SAFE: Final = int(CommandFlag.REQUEST_SAFE_STATE)
_REQ_ESTOP: Final = int(CommandFlag.ESTOP)
_REQ_RESET: Final = int(CommandFlag.RESET)
_F_ARMED: Final = int(StateFlag.ARMED)
_F_ESTOP: Final = int(StateFlag.ESTOP)
_F_SAFE: Final = int(StateFlag.SAFE_STATE)
_F_FAULT: Final = int(StateFlag.FAULT)
_F_TORQUE_CLAMPED: Final = int(StateFlag.TORQUE_CLAMPED)
_F_FINGER_CLAMPED: Final = int(StateFlag.FINGER_CLAMPED)
_F_MISSED: Final = int(StateFlag.COMMAND_MISSED)
_F_STALE: Final = int(StateFlag.COMMAND_STALE)
_F_INVALID: Final = int(StateFlag.COMMAND_INVALID)
_MODE_FLAGS: Final = {Mode.DISARMED: 0, Mode.ARMED: _F_ARMED, Mode.ESTOP: _F_ESTOP,
                      Mode.FAULT: _F_FAULT}


def decision_flags(decision: Decision, mode: Mode) -> int:
    """Return the `StateFlag` bits of a shared decision, with the board's mode now."""
    status = decision.status
    flags = _MODE_FLAGS[mode]
    if status & STATUS_SAFE_STATE:
        flags |= _F_SAFE
    if status & STATUS_STALE:
        flags |= _F_STALE
    if status & STATUS_BAD_COMMAND:
        flags |= _F_INVALID
    if status & STATUS_CLAMPED:
        flags |= _F_TORQUE_CLAMPED
    if decision.finger_clamped:
        flags |= _F_FINGER_CLAMPED
    if decision.missed:
        flags |= _F_MISSED
    return flags


class DriveSupervisor:
    """The server side of the safety semantic of PROTOCOL.md, ROS-free and clock-free.

    The decision is `delta_hw.safety.ServoSafety`, the very class the simulated servo
    board decides with (`over` wraps a board's own); this class adds what the wire needs.
    Call `submit` with every command the sequence filter accepts and `step` once per
    interrupt k, before writing the amplifiers. `step` first acts on the request bits of
    the newest command, once per command and only if it is fresh (the bits of a stale
    command never act): ESTOP latches the e-stop; otherwise RESET clears it and disarms;
    then a rising edge of the ARM level arms (refused while an e-stop or a fault is
    latched) and ARM cleared while armed disarms. REQUEST_SAFE_STATE stays with its
    command: the safe state while that command is the newest. The e-stop input latches the
    e-stop and the fault input a fault. Then `ServoSafety.decide(k)`: stale, non-finite and
    safe-request commands give the safe state only while they are the newest; nothing but
    the e-stop and faults latches.
    """

    __slots__ = ('safety', 'newest', '_acted', '_arm_prev')

    def __init__(self, tau_peak: float = DEFAULT_TAU_PEAK,
                 finger_speed_limit: float = DEFAULT_FINGER_SPEED_LIMIT,
                 max_command_age: int = DEFAULT_MAX_COMMAND_AGE,
                 lost_samples: int = LOST_SAMPLES) -> None:
        """Create a disarmed supervisor with the server's limits."""
        self._bind(ServoSafety(tau_peak, max_command_age, finger_speed_limit, lost_samples))

    @classmethod
    def over(cls, shared: ServoSafety) -> 'DriveSupervisor':
        """Return a supervisor that decides with `shared` (e.g. a simulated board's)."""
        supervisor = cls.__new__(cls)
        supervisor._bind(shared)
        return supervisor

    def _bind(self, shared: ServoSafety) -> None:
        self.safety = shared
        """The shared safety decision (mode, newest command, missed count)."""
        self.newest: CommandPacket | None = None
        """The newest command submitted in this session."""
        self._acted: int | None = None
        self._arm_prev = True       # as after new_session: ARM must be seen cleared first

    @property
    def tau_peak(self) -> float:
        """Torque limit, N m."""
        return self.safety.tau_peak

    @property
    def finger_speed_limit(self) -> float:
        """Finger velocity limit, m/s."""
        return self.safety.finger_speed_limit

    @property
    def max_command_age(self) -> int:
        """Watchdog limit N in samples."""
        return self.safety.max_age

    @property
    def mode(self) -> Mode:
        """The drives' mode."""
        return self.safety.mode

    @property
    def commands_missed(self) -> int:
        """Missed commands counted in this session."""
        return self.safety.missed_commands

    def submit(self, command: CommandPacket) -> None:
        """Make `command` the newest (it must have passed the sequence filter)."""
        if self.safety.submit(command.seq, command.servo_torques, command.finger_velocity,
                              bool(command.flags & _REQ_SAFE)):
            self.newest = command

    def new_session(self) -> None:
        """Disarm and forget the command stream (a new client said hello).

        The ARM level counts as set: a client whose first commands carry ARM (one that
        kept its level across a reconnect or a server restart) does not arm; it must clear
        ARM and set it again, as after a RESET.
        """
        self.newest = None
        self._acted = None
        self._arm_prev = True
        self.safety.forget()
        self.safety.disarm()

    def _act(self, req: int) -> None:
        shared = self.safety
        if req & _REQ_ESTOP:
            shared.estop()
        elif req & _REQ_RESET:
            shared.reset()
        arm = bool(req & _REQ_ARM)
        if arm and not self._arm_prev:
            shared.arm()
        elif not arm and shared.mode is Mode.ARMED:
            shared.disarm()
        self._arm_prev = arm

    def step(self, sample: int, *, estop: bool = False, fault: bool = False) -> DriveDecision:
        """Decide the drive outputs for interrupt `sample` (k)."""
        shared = self.safety
        cmd = self.newest
        if cmd is not None and cmd.seq != self._acted:
            self._acted = cmd.seq
            if not is_stale(sample, cmd.seq, shared.max_age):
                self._act(cmd.flags)
        if estop:
            shared.estop()
        if fault:
            shared.fault('fault input of the servo board')
        d = shared.decide(sample)
        return DriveDecision(d.torque, d.finger_velocity, decision_flags(d, shared.mode),
                             NO_COMMAND if d.applied_seq is None else d.applied_seq,
                             d.missed_commands, d)
