"""The one safety decision (delta_hw.safety) and its two users, which must agree bit for bit.

The same scripted command sequence (fresh commands, a stale gap, NaN and infinity, over
the limits, safe-state requests, e-stop, a refused arm, reset, re-arm, disarm) is fed to

* the simulated servo board as sim_hardware drives it (``board.submit`` and set_mode's
  ``arm``/``disarm``/``estop``/``reset``, then ``board.step()``);
* the protocol's server side, ``DriveSupervisor``, with the request bits that
  hardware_bridge sends for the same set_mode calls (the ARM level, ESTOP, RESET);
* the servo-board emulator over loopback UDP in lockstep (the full server: supervisor
  over the board's own safety), against the simulated board, robot state included.
"""

import dataclasses
import math
from typing import Optional

from emulator_rig import KEY, serving, TAU_G
import numpy as np
import pytest

from delta_hw import plant, safety
from delta_hw.bridge_core import status_bits
from delta_hw.protocol import (
    ClientEndpoint,
    CommandFlag,
    CommandPacket,
    DriveDecision,
    DriveSupervisor,
    NO_COMMAND,
    StateFlag,
    StatePacket,
)
from delta_hw.safety import Mode, ServoSafety
from delta_hw.servo_board_emulator import EmulatorConfig, sim_config

AGE = 3
NAN = math.nan


@dataclasses.dataclass(frozen=True)
class Answer:
    """The command answering one sample, and the operator's set_mode calls after it."""

    torque: tuple[float, float, float] = TAU_G
    finger: float = 0.0
    safe: bool = False
    """HardwareCommand.FLAG_REQUEST_SAFE_STATE (the bridge: REQUEST_SAFE_STATE)."""
    events: tuple[str, ...] = ()
    """set_mode calls: 'arm', 'disarm', 'estop', 'reset'."""


def _script() -> list[Optional[Answer]]:
    """Return the answer to each sample s (None: sample s is not answered)."""
    ok = Answer()
    s: list[Optional[Answer]] = [ok, Answer(events=('arm',)), ok, ok, ok]  # 0..4
    s += [Answer((10.0, -10.0, 0.5)), Answer(finger=0.2), ok]           # 5..7: over the limits
    s += [None] * 6                                                     # 8..13: a stale gap
    s += [ok, Answer((0.0, NAN, 0.0)), ok, Answer(finger=math.inf)]     # 14..17: NaN, inf
    s += [ok, Answer(safe=True), None, ok]                              # 18..21: safe request
    s += [ok, Answer(events=('estop',)), Answer((9.0, 0.0, 0.0), events=('arm',))]  # 22..24
    s += [ok, Answer(events=('reset',)), ok, Answer(events=('reset',))]  # 25..28
    s += [Answer(events=('arm',)), ok, Answer(events=('disarm',)), ok]  # 29..32
    s += [Answer(events=('arm',)), ok, ok, ok]                          # 33..36
    return s


SCRIPT = _script()
N = len(SCRIPT)


class Operator:
    """Turns set_mode calls into request bits as hardware_bridge's CommandGate does."""

    def __init__(self) -> None:
        self.arm = False
        self.unarmed_sent = False

    def flags(self, answer: Answer) -> int:
        flags = 0
        for event in answer.events:
            if event == 'arm':
                self.arm = True
            elif event == 'disarm':
                self.arm = False
            elif event == 'estop':
                self.arm, flags = False, flags | CommandFlag.ESTOP
            elif event == 'reset':
                self.arm, flags = False, flags | CommandFlag.RESET
        if self.arm and self.unarmed_sent:   # the gate's rule: the server needs an edge
            flags |= CommandFlag.ARM
        else:
            self.unarmed_sent = True
        if answer.safe:
            flags |= CommandFlag.REQUEST_SAFE_STATE
        return int(flags)


def apply_events(board: plant.SimulatedServoBoard, answer: Answer) -> None:
    """sim_hardware's set_mode (interface.apply_mode) on the board."""
    actions = {'arm': board.arm, 'disarm': board.disarm, 'estop': board.estop,
               'reset': board.reset}
    for event in answer.events:
        actions[event]()


def run_board(board: plant.SimulatedServoBoard
              ) -> tuple[list[plant.Sample], list[safety.Decision]]:
    """Drive the board as sim_hardware in lockstep does; return its samples and decisions."""
    samples = [board.measure()]
    decisions = []
    for s, answer in enumerate(SCRIPT):
        samples.append(board.step())  # decides at s with the newest command (answers s-1)
        assert board.decision is not None
        decisions.append(board.decision)
        if answer is not None:
            board.submit(plant.Command(s, answer.torque, answer.finger,
                                       plant.FLAG_REQUEST_SAFE_STATE if answer.safe else 0))
            apply_events(board, answer)
    return samples, decisions


def run_supervisor(supervisor: DriveSupervisor) -> list[DriveDecision]:
    """Feed the same answers to the protocol's server side as command packets."""
    operator = Operator()
    out = []
    for s, answer in enumerate(SCRIPT):
        out.append(supervisor.step(s))
        if answer is not None:
            supervisor.submit(CommandPacket(s, 1, operator.flags(answer), answer.torque,
                                            answer.finger))
    return out


def sim_board() -> plant.SimulatedServoBoard:
    return plant.SimulatedServoBoard(config=sim_config(AGE), backend='reference')


# --------------------------------------------------------------------------- parity


def test_the_board_and_the_protocol_server_decide_the_same_bit_for_bit() -> None:
    samples, ours = run_board(sim_board())
    theirs = run_supervisor(DriveSupervisor(7.2, 0.05, max_command_age=AGE))
    assert len(ours) == len(theirs) == N
    for k, (a, b) in enumerate(zip(ours, theirs)):
        assert b.safety == a, k  # the same decision object, field by field
        assert b.torques == a.torque and b.finger_velocity == a.finger_velocity, k
        assert b.applied_seq == (NO_COMMAND if a.applied_seq is None else a.applied_seq), k
        assert b.commands_missed == a.missed_commands, k
        # What the bridge makes of the state's bits is what sim_hardware reports for the
        # interval decided at k (its sample k + 1): mode bits and decision bits.
        # (The brakes are the board's: the supervisor alone does not know them.)
        assert status_bits(b.flags | StateFlag.SIMULATED, b.flags) == (
            samples[k + 1].status & ~safety.STATUS_BRAKED), k
        assert bool(b.flags & StateFlag.COMMAND_MISSED) == a.missed, k
        assert bool(b.flags & StateFlag.FINGER_CLAMPED) == a.finger_clamped, k

    # The script covers what it claims to (k: the decision at sample k, of answer k - 1).
    status = [d.status for d in ours]
    S, STALE, BAD, CLAMPED = (safety.STATUS_SAFE_STATE, safety.STATUS_STALE,
                              safety.STATUS_BAD_COMMAND, safety.STATUS_CLAMPED)
    assert [d.mode for d in ours[:3]] == [Mode.DISARMED, Mode.DISARMED, Mode.ARMED]
    assert status[2:6] == [0, 0, 0, 0] and ours[5].torque == TAU_G
    assert status[6] == CLAMPED and ours[6].torque == (7.2, -7.2, 0.5)
    assert ours[7].finger_clamped and ours[7].finger_velocity == 0.05
    assert [d.missed for d in ours[9:15]] == [True] * 6  # the gap: 8..13 unanswered
    assert status[9:15] == [0, 0, S | STALE, S | STALE, S | STALE, S | STALE]
    assert status[15] == 0 and ours[15].mode is Mode.ARMED  # resumed: no reset, no re-arm
    assert status[16:19] == [S | BAD, 0, S | BAD]
    assert status[19:23] == [0, S, S, 0] and ours[21].missed  # the request held through 20
    assert [d.mode for d in ours[23:30]] == [Mode.ARMED] + [Mode.ESTOP] * 3 + [
        Mode.DISARMED] * 3  # e-stop latched, arm refused, reset, a second reset
    assert all(d.safe for d in ours[24:30])
    assert [d.mode for d in ours[30:]] == [Mode.ARMED, Mode.ARMED, Mode.DISARMED,
                                           Mode.DISARMED, Mode.ARMED, Mode.ARMED, Mode.ARMED]
    assert ours[-1].missed_commands == 7


# --------------------------------------------------------------------------- over UDP


def test_the_emulator_over_udp_is_the_simulated_board_for_the_script() -> None:
    """Same robot state and bits, sample by sample, including the safe and held phases."""
    config = EmulatorConfig(mode='lockstep', lockstep_timeout=0.25)
    with serving(config, session=0x5AFE, sim=sim_config(AGE)) as (emu, addr), \
            ClientEndpoint(*addr, key=KEY, client_name='script') as client:
        ack = client.handshake(timeout=2.0)
        assert ack.max_command_age == AGE and ack.finger_speed_limit == 0.05
        operator = Operator()
        states: list[StatePacket] = []
        while len(states) < N + 1:
            state = client.receive_state(5.0)
            assert state is not None, f'no state after {len(states)}'
            states.append(state)
            answer = SCRIPT[state.seq] if state.seq < N else None
            if answer is not None:
                client.send_command(CommandPacket(state.seq, state.session,
                                                  operator.flags(answer), answer.torque,
                                                  answer.finger))
        assert emu.lockstep_timeouts >= SCRIPT.count(None)  # (and the last state's)
    samples, decisions = run_board(sim_board())
    assert [s.seq for s in states] == list(range(N + 1))
    for s in states:
        r = samples[s.seq]
        assert s.servo_angles == tuple(r.y) and s.servo_velocities == tuple(r.y_dot), s.seq
        assert s.finger_separation == r.finger_position, s.seq
        assert s.finger_velocity == r.finger_velocity, s.seq
        assert s.server_time_ns == round(r.t * 1e9)
    for s in states[:N]:
        d = decisions[s.seq]
        assert s.applied_torques == d.torque and s.commands_missed == d.missed_commands, s.seq
        assert s.applied_seq == (NO_COMMAND if d.applied_seq is None else d.applied_seq)
        # STATE k reports the brakes at t_k (sample k); the rest is the decision at k.
        assert status_bits(s.flags & ~StateFlag.BRAKES_ENGAGED, s.flags) == (
            samples[s.seq + 1].status & ~safety.STATUS_BRAKED), s.seq
        assert bool(s.flags & StateFlag.BRAKES_ENGAGED) == bool(
            samples[s.seq].status & safety.STATUS_BRAKED), s.seq


# --------------------------------------------------------------------------- the class


def test_limits_and_the_stale_rule() -> None:
    assert safety.limit_command((7.2, -7.3, 1.0), 0.06, 7.2, 0.05) == (
        (7.2, -7.2, 1.0), 0.05, True, True)
    assert safety.limit_command((0.0, 0.0, 0.0), NAN, 7.2, 0.05) is None
    assert not safety.is_stale(10, 7, 3) and safety.is_stale(10, 6, 3)
    assert safety.is_stale(10, 11, 3) and not safety.is_stale(10, 10, 3)
    for bad in ((0.0, 0.05, 3), (math.inf, 0.05, 3), (7.2, -1.0, 3), (7.2, 0.05, 0)):
        with pytest.raises(ValueError):
            ServoSafety(bad[0], int(bad[2]), bad[1])


def test_modes_latch_only_the_estop_and_faults() -> None:
    s = ServoSafety(7.2, 3, 0.05)
    assert s.reset() == (True, 'disarmed') and s.holds == 0  # already disarmed: no change
    assert s.arm() == (True, 'armed') and s.disarm() == (True, 'disarmed') and s.holds == 1
    assert s.disarm() == (True, 'disarmed') and s.holds == 1
    s.arm()
    s.estop()
    assert s.arm() == (False, 'refused: estop is latched; reset first')
    assert s.disarm() == (True, 'estop') and s.reset() == (True, 'disarmed') and s.holds == 2
    s.fault('boom')
    s.fault('second')
    assert s.estop() == (True, 'fault') and s.fault_message == 'boom'
    assert s.reset() == (False, 'refused: fault is latched (boom)') and s.mode is Mode.FAULT


def test_submit_keeps_the_newest_and_forget_starts_a_new_stream() -> None:
    s = ServoSafety(7.2, 3, 0.05)
    for k in range(5):
        s.decide(k)                 # samples 0..4 decided (published); the next is 5
    assert s.submit(4, (1.0, 2.0, 3.0), 0.0) and not s.submit(4, (0.0, 0.0, 0.0), 0.0)
    assert not s.submit(2, (0.0, 0.0, 0.0), 0.0) and s.newest_seq == 4
    assert s.ignored == 0           # older than the newest: not taken, but not ignored
    s.arm()
    s.decide(5)
    s.decide(6)
    d = s.decide(7)  # age 3: applied, and a miss
    assert d.torque == (1.0, 2.0, 3.0) and d.applied_seq == 4 and d.missed_commands == 2
    s.forget()
    assert s.newest_seq is None and s.missed_commands == 0
    d = s.decide(8)
    assert d.status == safety.STATUS_SAFE_STATE | safety.STATUS_STALE and not d.missed
    assert s.submit(6, (0.0, 0.0, 0.0), 0.0)  # a new stream may go back (within the window)


@pytest.mark.parametrize('forged', [2**64 - 1, 2**63, 10, 9, 5, 0])
def test_a_command_echoing_no_recent_sample_is_ignored_and_blocks_nothing(forged: int) -> None:
    """2**64 - 1 (or any seq from the future, or too old) is counted and changes nothing."""
    s = ServoSafety(7.2, 3, 0.05)
    s.arm()
    for k in range(9):
        s.decide(k)                                  # samples 0..8 published; next is 9
    assert s.submit(8, (0.5, 0.5, 0.5), 0.0)         # a real echo of sample 8
    taken = s.submit(forged, (7.0, -7.0, 7.0), 0.0, request_safe=True)
    # Only 9 (no sample after 8 exists yet, but it would be 0 old at decision 9: fresh by
    # the stale rule) would be taken; everything else is counted and dropped.
    assert taken == (forged == 9) and s.ignored == (0 if forged == 9 else 1)
    if forged == 9:
        return
    assert s.newest_seq == 8
    d = s.decide(9)
    assert d.torque == (0.5, 0.5, 0.5) and not d.safe    # the real command drives
    # The path stays open: every following echo is taken, after a reset and arm too.
    for k in range(10, 20):
        assert s.submit(k - 1, (0.1 * k, 0.0, 0.0), 0.0)
        assert s.decide(k).torque == (0.1 * k, 0.0, 0.0)
    s.estop()
    s.reset()
    s.arm()
    assert s.submit(19, (1.25, 0.0, 0.0), 0.0)
    assert s.decide(20).torque == (1.25, 0.0, 0.0)


def test_the_board_ignores_a_forged_command_and_keeps_holding() -> None:
    """The simulated board (sim_hardware's) behind the rule: the 2**64 - 1 command."""
    from delta_control import kinematics as kin
    from delta_control.control import gravity_compensation
    board = sim_board()
    z0 = board.gripper_position().copy()
    for k in range(700):
        if k == 300:
            board.arm()             # the brakes have settled; the commands drive from here
            z0 = board.gripper_position().copy()
        sample = board.measure()    # published, then the interval after it is decided
        board.step()
        q, _ = kin.forward_kinematics(sample.y, board.params)
        tau = tuple(float(x) for x in gravity_compensation(q, board.params))
        if k == 400:
            assert not board.submit(plant.Command(2**64 - 1, (7.2, 7.2, 7.2), 0.0))
        assert board.submit(plant.Command(sample.seq, tau, 0.0))
    assert board.safety.ignored == 1
    assert board.decision is not None and not board.decision.safe
    assert board.decision.applied_seq == board.seq - 2
    assert float(np.linalg.norm(board.gripper_position() - z0)) < 1e-4


def test_a_step_takes_only_a_decision_of_its_own_sample() -> None:
    board = sim_board()
    with pytest.raises(ValueError, match='decision for sample 3 given at sample 0'):
        board.step(board.safety.decide(3))


def test_status_bits_and_flag_match_the_message_definitions() -> None:
    msg = pytest.importorskip('delta_msgs.msg')
    state = msg.HardwareState
    assert [safety.STATUS_ARMED, safety.STATUS_ESTOP, safety.STATUS_SAFE_STATE,
            safety.STATUS_FAULT, safety.STATUS_CLAMPED, safety.STATUS_STALE,
            safety.STATUS_BAD_COMMAND, safety.STATUS_SIMULATED, safety.STATUS_BRAKED] == [
        state.STATUS_ARMED, state.STATUS_ESTOP, state.STATUS_SAFE_STATE, state.STATUS_FAULT,
        state.STATUS_CLAMPED, state.STATUS_STALE, state.STATUS_BAD_COMMAND,
        state.STATUS_SIMULATED, state.STATUS_BRAKED]
    assert safety.FLAG_REQUEST_SAFE_STATE == msg.HardwareCommand.FLAG_REQUEST_SAFE_STATE
    assert plant.STATUS_STALE is safety.STATUS_STALE and plant.Mode is safety.Mode


def test_safety_module_is_standard_library_only() -> None:
    """The standard library and the bit values (an import-free module), no numpy, no ROS."""
    import ast
    from pathlib import Path
    import subprocess
    import sys

    from delta_control import hardware_bits

    tree = ast.parse(Path(safety.__file__).read_text())
    names = {a.name.split('.')[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
             for a in n.names}
    names |= {(n.module or '') if (n.module or '').startswith('delta_control') else
              (n.module or '').split('.')[0]
              for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert names <= {'__future__', 'dataclasses', 'enum', 'math', 'typing',
                     'delta_control.hardware_bits'}
    bits = ast.parse(Path(hardware_bits.__file__).read_text())
    assert not [n for n in ast.walk(bits) if isinstance(n, (ast.Import, ast.ImportFrom))]
    loaded = subprocess.run(
        [sys.executable, '-c', 'import sys, delta_hw.safety; print(sorted({m.split(".")[0] '
         'for m in sys.modules} & {"numpy", "rclpy", "delta_msgs", "rosidl_runtime_py"}))'],
        capture_output=True, text=True, timeout=60, check=True)
    assert loaded.stdout.strip() == '[]', loaded.stdout


def test_a_lost_command_stream_disarms_but_safe_state_requests_do_not() -> None:
    """Stale lost_samples times in a row disarms; safe-state requests keep the drives armed.

    A controller asking for the safe state still answers: the drives hold. Only a new arm
    drives again after the stream was lost.
    """
    s = ServoSafety(7.2, 3, 0.05, lost_samples=20)
    s.arm()
    for k in range(200):                            # answered, asking for the safe state
        assert s.submit(k - 1, (1.0, 1.0, 1.0), 0.0, request_safe=True) or k == 0
        d = s.decide(k)
        assert d.safe and d.mode is Mode.ARMED
    modes = [s.decide(k).mode for k in range(200, 240)]      # silent from here
    # The last command (echoing 198) is fresh up to 201; stale from 202 on: the 20th stale
    # decision, at 221, disarms.
    assert modes[:21] == [Mode.ARMED] * 21 and modes[21:] == [Mode.DISARMED] * 19
    assert s.lost_streams == 1 and s.holds == 1
    assert not s.submit(239, (1.0, 1.0, 1.0), 0.0) or s.decide(240).mode is Mode.DISARMED
    assert s.arm()[0] and s.submit(240, (1.0, 1.0, 1.0), 0.0)
    assert s.decide(241).torque == (1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match='lost_samples'):
        ServoSafety(7.2, 3, 0.05, lost_samples=3)
