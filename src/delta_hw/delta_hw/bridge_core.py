"""ROS-free logic of hardware_bridge: STATE packets to HardwareState, HardwareCommand to COMMAND.

Two pieces, both used from the bridge's hot paths and tested without ROS:

* :class:`StateMapper` fills a (reused) ``delta_msgs/HardwareState`` from each accepted
  STATE packet. The protocol reports at interrupt k what the server *decided* at k (the
  torque written for [t_k, t_k+1], its status bits, the miss count); HardwareState k, as
  sim_hardware publishes it, reports the measurement at t_k with the torque and the
  decision flags of the interval that *ended* at t_k. The mapper therefore takes the
  measurement, the drive mode (ARMED, ESTOP, FAULT, SIMULATED) and the time stamp from
  STATE k, and the applied torque, the decision bits (SAFE_STATE, CLAMPED, STALE,
  BAD_COMMAND) and ``missed_commands`` from the previously accepted STATE (k - 1 unless a
  packet was lost). With that rule the bridge and sim_hardware publish the same numbers
  for the same robot (a graph test checks it to 1e-9).
* :class:`CommandGate` checks each controller command before it goes on the wire: it must
  answer a state the bridge received (never a made-up seq), be newer than the last one
  sent and not be stale at the next interrupt (the server's watchdog limit); torques are
  clamped to the servo peak and the finger velocity to the server's limit; a non-finite
  value becomes a zero command with REQUEST_SAFE_STATE (the server's safe state for that
  command only, as sim_hardware's for a non-finite one). It also holds the operator's mode
  requests (the ARM level, a latched ESTOP, a RESET for a few commands) and builds the
  zero-torque command that carries an e-stop or reset when no controller is answering.
  No unexpected start: every new session (a reconnect, a server restart) clears the ARM
  level, and ARM goes out only after a command without it in the same session, so the
  server always sees a rising edge that an operator's arm request made.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Final

from delta_hw import plant
from delta_hw.protocol import (
    CommandFlag,
    CommandPacket,
    DEFAULT_FINGER_SPEED_LIMIT,
    DEFAULT_MAX_COMMAND_AGE,
    DEFAULT_TAU_PEAK,
    HelloAckPacket,
    NO_COMMAND,
    sanitize_command,
    StateFlag,
    StatePacket,
    TactileCalibration,
)

# SetMode.Request commands (delta_msgs/srv/SetMode; the values are checked by a graph test).
MODE_ARM = 1
MODE_DISARM = 2
MODE_ESTOP = 3
MODE_RESET = 4

#: HardwareCommand.FLAG_REQUEST_SAFE_STATE (the same value as plant.FLAG_REQUEST_SAFE_STATE).
FLAG_REQUEST_SAFE_STATE = plant.FLAG_REQUEST_SAFE_STATE

RESET_COMMANDS = 3
"""A RESET goes out on this many commands, to ride through a lost packet."""

UINT32_MAX = 2**32 - 1

# Plain ints: an IntFlag operation costs about a microsecond (the enum machinery), a
# bitwise and of ints a few tens of nanoseconds, and these run once per packet.
_ARMED = int(StateFlag.ARMED)
_ESTOP = int(StateFlag.ESTOP)
_FAULT = int(StateFlag.FAULT)
_SIMULATED = int(StateFlag.SIMULATED)
_BRAKES = int(StateFlag.BRAKES_ENGAGED)
_SAFE_STATE = int(StateFlag.SAFE_STATE)
_TORQUE_CLAMPED = int(StateFlag.TORQUE_CLAMPED)
_COMMAND_STALE = int(StateFlag.COMMAND_STALE)
_COMMAND_INVALID = int(StateFlag.COMMAND_INVALID)
_LATCHED = int(StateFlag.ESTOP | StateFlag.FAULT)
_ARM = int(CommandFlag.ARM)
_REQ_ESTOP = int(CommandFlag.ESTOP)
_RESET = int(CommandFlag.RESET)
_REQUEST_SAFE_STATE = int(CommandFlag.REQUEST_SAFE_STATE)

_NOW_STATUS: Final = ((_ARMED, plant.STATUS_ARMED), (_ESTOP, plant.STATUS_ESTOP),
                      (_FAULT, plant.STATUS_FAULT), (_SIMULATED, plant.STATUS_SIMULATED),
                      (_BRAKES, plant.STATUS_BRAKED))
"""StateFlag bits of the newest STATE and the HardwareState.STATUS_* bit each sets."""
_INTERVAL_STATUS: Final = ((_SAFE_STATE, plant.STATUS_SAFE_STATE),
                           (_TORQUE_CLAMPED, plant.STATUS_CLAMPED),
                           (_COMMAND_STALE, plant.STATUS_STALE),
                           (_COMMAND_INVALID, plant.STATUS_BAD_COMMAND))
"""StateFlag bits of the decision governing the interval and the STATUS_* bit each sets."""


def status_bits(now_flags: int, interval_flags: int) -> int:
    """Return HardwareState.STATUS_* bits from the StateFlag bits of two STATE packets.

    `now_flags` are those of STATE k (the drive mode from k on, the brakes at t_k),
    `interval_flags` those of
    the STATE whose decision governed the interval ending at t_k (normally k - 1).
    FINGER_CLAMPED and COMMAND_MISSED have no STATUS bit (missed_commands carries the
    misses).
    """
    now_flags = int(now_flags)
    interval_flags = int(interval_flags)
    bits = 0
    for flag, status in _NOW_STATUS:
        if now_flags & flag:
            bits |= status
    for flag, status in _INTERVAL_STATUS:
        if interval_flags & flag:
            bits |= status
    return bits


def describe_flags(flags: int) -> str:
    """Name the StateFlag bits of a STATE packet, e.g. 'ARMED|SIMULATED'."""
    names = [f.name for f in StateFlag if flags & f and f.name]
    return '|'.join(names) if names else 'none'


class CommandGate:
    """Bridge-side checks and the operator's mode requests (module docstring).

    Not thread-safe by itself: the bridge calls `prepare` and `injection` under one lock
    (they share the last sent seq); `observe` is a single reference assignment.
    """

    RING = 64
    """Commands remembered for the status bits (a power of two)."""

    def __init__(self, tau_peak: float = DEFAULT_TAU_PEAK) -> None:
        """Create a gate whose torque limit is at most `tau_peak` (N m)."""
        if not (math.isfinite(tau_peak) and tau_peak > 0.0):
            raise ValueError(f'tau_peak must be finite and positive, got {tau_peak}')
        self.tau_peak_param = tau_peak
        self.tau_peak = tau_peak
        """Effective clamp, N m: min(the bridge's tau_peak, the server's)."""
        self.finger_speed_limit = DEFAULT_FINGER_SPEED_LIMIT
        self.max_command_age = DEFAULT_MAX_COMMAND_AGE
        self.stats = GateStats()
        self.arm = False
        """Level of the ARM bit sent with every command."""
        self.estop = False
        """Latched e-stop request: ESTOP goes out with every command until a reset."""
        self.reset_left = 0
        """Commands that still carry RESET."""
        self.inject_pending = False
        """An ESTOP/RESET waits for a zero-torque command of its own (see `injection`)."""
        self.sessions = 0
        """Sessions bound so far (`bind`)."""
        self._unarmed_sent = False
        self._newest: tuple[int, int, int] | None = None
        self._last_sent: int | None = None
        self._ring_seq = [-1] * self.RING
        self._ring_bits = [0] * self.RING

    # --- session and states (receive thread) -------------------------------------------
    def bind(self, ack: HelloAckPacket) -> None:
        """Start a new session with the limits of the server's hello-ack.

        From the second session on (a reconnect or a server restart) the ARM level is
        cleared: only a new arm request drives again (the first keeps `arm`, which a node
        may set from its arm_on_start parameter before connecting).
        """
        if self.sessions > 0:
            self.arm = False
        self.sessions += 1
        self._unarmed_sent = False
        self.tau_peak = min(self.tau_peak_param, ack.tau_peak)
        self.finger_speed_limit = ack.finger_speed_limit
        self.max_command_age = ack.max_command_age
        self._newest = None
        self._last_sent = None
        self._ring_seq = [-1] * self.RING

    def observe(self, state: StatePacket) -> None:
        """Note the newest accepted state (call before publishing it)."""
        self._newest = (state.session, state.seq, state.flags)

    @property
    def newest_seq(self) -> int | None:
        """Seq of the newest accepted state, None before the first of the session."""
        newest = self._newest
        return None if newest is None else newest[1]

    @property
    def newest_flags(self) -> int | None:
        """StateFlag bits of the newest accepted state."""
        newest = self._newest
        return None if newest is None else newest[2]

    def bits_for(self, seq: int) -> int:
        """STATUS bits (CLAMPED, BAD_COMMAND) the bridge set on the command echoing `seq`."""
        i = seq & (self.RING - 1)
        return self._ring_bits[i] if self._ring_seq[i] == seq else 0

    # --- commands (executor thread) ----------------------------------------------------
    def request_flags(self) -> int:
        """CommandFlag bits of the operator's requests, for the next command sent."""
        flags = 0
        if self.arm and self._unarmed_sent:     # the server arms on a rising edge only
            flags |= _ARM
        if self.estop:
            flags |= _REQ_ESTOP
        elif self.reset_left > 0:
            flags |= _RESET
        return flags

    def _sent(self, seq: int, flags: int) -> int:
        if flags & _RESET:
            self.reset_left -= 1
        if not flags & _ARM:
            self._unarmed_sent = True
        self._last_sent = seq
        self.stats.forwarded += 1
        return flags

    def prepare(self, seq: int, torques: tuple[float, float, float], finger_velocity: float,
                flags: int = 0) -> CommandPacket | None:
        """Return the COMMAND packet for a controller command, or None if it is dropped."""
        newest = self._newest
        stats = self.stats
        if newest is None:
            stats.no_state += 1
            return None
        session, n, _ = newest
        if seq > n:
            stats.unknown_seq += 1
            return None
        last = self._last_sent
        if last is not None and seq <= last:
            stats.duplicate += 1
            return None
        if n + 1 - seq > self.max_command_age:
            stats.stale += 1
            return None
        san = sanitize_command(torques, finger_velocity, self.tau_peak, self.finger_speed_limit)
        req = self.request_flags()
        bits = 0
        if flags & FLAG_REQUEST_SAFE_STATE:
            req |= _REQUEST_SAFE_STATE
        if san.safe_state:
            req |= _REQUEST_SAFE_STATE
            stats.non_finite += 1
            bits |= plant.STATUS_BAD_COMMAND
        if san.torque_clamped:
            stats.torque_clamped += 1
            bits |= plant.STATUS_CLAMPED
        if san.finger_clamped:
            stats.finger_clamped += 1
        i = seq & (self.RING - 1)
        self._ring_bits[i] = bits
        self._ring_seq[i] = seq
        self.inject_pending = False  # this command carries the requests itself
        return CommandPacket(seq, session, self._sent(seq, req), san.torques,
                             san.finger_velocity)

    def injection(self) -> CommandPacket | None:
        """Return the zero-torque command carrying a pending ESTOP/RESET, when one can go.

        It answers the newest state if no command has answered it yet; otherwise it waits
        for the next state (call again then).
        """
        if not self.inject_pending:
            return None
        newest = self._newest
        if newest is None:
            return None
        session, n, _ = newest
        if self._last_sent is not None and n <= self._last_sent:
            return None
        self.inject_pending = False
        self.stats.injected += 1
        return CommandPacket(n, session, self._sent(n, self.request_flags()), (0.0, 0.0, 0.0),
                             0.0)

    def request_mode(self, command: int) -> tuple[bool, str]:
        """Take an operator's SetMode command; return (accepted, message)."""
        flags = self.newest_flags
        if command == MODE_ARM:
            if self.estop:
                return False, 'refused: estop is latched; reset first'
            if flags is not None and flags & _LATCHED:
                return False, (f'refused: the server has a latched '
                               f'{describe_flags(flags & _LATCHED).lower()}; reset first')
            if self.arm and flags is not None and not flags & _ARMED:
                # The server is not armed (it may have disarmed itself after a lost command
                # stream while ARM stayed set here): send ARM cleared first, so it sees an edge.
                self._unarmed_sent = False
            self.arm = True
            return True, ('arm requested: ARM goes out with the next controller command; '
                          'hardware/state shows armed once the server armed'
                          + ('' if flags is not None else ' (no state received yet)'))
        if command == MODE_DISARM:
            self.arm = False
            return True, 'disarm requested: ARM is cleared from the next command on'
        if command == MODE_ESTOP:
            self.arm = False
            self.estop = True
            self.reset_left = 0
            self.inject_pending = True
            return True, 'estop requested: ESTOP goes out now and with every command until reset'
        if command == MODE_RESET:
            self.arm = False
            self.estop = False
            self.reset_left = RESET_COMMANDS
            self.inject_pending = True
            return True, 'reset requested: the server returns to disarmed'
        return False, f'unknown set_mode command {command} (1 arm, 2 disarm, 3 estop, 4 reset)'


@dataclasses.dataclass(slots=True)
class GateStats:
    """Counters of the command path."""

    forwarded: int = 0
    """Commands sent to the server (including injected ones)."""
    injected: int = 0
    """Zero-torque commands the bridge sent itself to carry an ESTOP or RESET."""
    no_state: int = 0
    """Dropped: no state of this session received yet."""
    unknown_seq: int = 0
    """Dropped: the command echoes a seq the bridge never received."""
    duplicate: int = 0
    """Dropped: not newer than the last command sent."""
    stale: int = 0
    """Dropped: it would be older than the server's watchdog limit at the next interrupt."""
    non_finite: int = 0
    """Sent as zero torque with REQUEST_SAFE_STATE: the command held a NaN or infinity."""
    torque_clamped: int = 0
    """Sent with at least one torque saturated at tau_peak."""
    finger_clamped: int = 0
    """Sent with the finger velocity saturated."""

    @property
    def dropped(self) -> int:
        """Commands not sent."""
        return self.no_state + self.unknown_seq + self.duplicate + self.stale


class StateMapper:
    """Fills a reused HardwareState message from STATE packets (module docstring).

    `msg` is duck-typed (any object with the HardwareState fields), so this module needs no
    ROS import; the bridge passes a real message and writes its arrays in place.
    """

    def __init__(self, gate: CommandGate,
                 calibration: tuple[TactileCalibration, TactileCalibration] = (
                     TactileCalibration(), TactileCalibration())) -> None:
        """Map states; `gate` supplies the bridge's own clamp/non-finite bits per command."""
        self.gate = gate
        self.calibration = calibration
        self.previous: StatePacket | None = None
        """The previously accepted state (its decision governed the last interval)."""

    def reset(self) -> None:
        """Forget the previous state (new session)."""
        self.previous = None

    def fill(self, msg: Any, state: StatePacket) -> Any:
        """Write `state` into `msg` (HardwareState fields) and return it."""
        prev = self.previous
        msg.seq = state.seq
        sec, nanosec = divmod(state.server_time_ns, 1_000_000_000)
        stamp = msg.stamp
        stamp.sec = sec
        stamp.nanosec = nanosec
        a = msg.servo_angle
        a[0], a[1], a[2] = state.servo_angles
        v = msg.servo_velocity
        v[0], v[1], v[2] = state.servo_velocities
        t = msg.servo_torque
        if prev is None:
            t[0] = t[1] = t[2] = 0.0
            status = status_bits(state.flags, 0)
            missed = state.commands_missed
        else:
            t[0], t[1], t[2] = prev.applied_torques
            missed = prev.commands_missed
            key = prev.applied_seq if prev.applied_seq != NO_COMMAND else prev.seq - 1
            status = status_bits(state.flags, prev.flags) | self.gate.bits_for(key)
        msg.finger_position = state.finger_separation
        msg.finger_velocity = state.finger_velocity
        f = msg.tactile_force
        raw = state.tactile_raw
        f[0] = self.calibration[0].to_newtons(raw[0])
        f[1] = self.calibration[1].to_newtons(raw[1])
        msg.status = status
        msg.missed_commands = missed if missed < UINT32_MAX else UINT32_MAX
        self.previous = state
        return msg
