"""The bridge's ROS-free logic: STATE -> HardwareState fields, HardwareCommand -> COMMAND."""

import math
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from delta_hw import bridge_core, plant
from delta_hw.bridge_core import CommandGate, StateMapper, status_bits
from delta_hw.protocol import (
    CommandFlag,
    HelloAckPacket,
    NO_COMMAND,
    StateFlag,
    StatePacket,
    TactileCalibration,
)

SESSION = 0xC0FFEE


def ack(tau_peak: float = 7.2, max_age: int = 3) -> HelloAckPacket:
    return HelloAckPacket(1, SESSION, 0, 909091, 0, tau_peak, 0.05, max_age, 'emu')


def state(seq: int, flags: int = int(StateFlag.ARMED), torques: Any = (0.5, -0.5, 1.0),
          applied_seq: int | None = None, missed: int = 0, raw: Any = (0, 0)) -> StatePacket:
    return StatePacket(seq, SESSION, flags, seq * 909091, (0.1 * seq, 0.2, 0.3),
                       (1.0, -2.0, 3.0), torques, 0.04, -0.01, raw, 0, missed,
                       seq - 1 if applied_seq is None else applied_seq)


def message() -> SimpleNamespace:
    """Return a stand-in for delta_msgs/HardwareState (same fields, numpy arrays)."""
    return SimpleNamespace(seq=0, stamp=SimpleNamespace(sec=0, nanosec=0),
                           servo_angle=np.zeros(3), servo_velocity=np.zeros(3),
                           servo_torque=np.zeros(3), finger_position=0.0, finger_velocity=0.0,
                           tactile_force=np.zeros(2), status=0, missed_commands=0)


def bound_gate(newest: int | None = 10, **kw: Any) -> CommandGate:
    gate = CommandGate(**kw)
    gate.bind(ack())
    if newest is not None:
        gate.observe(state(newest))
    return gate


# --- status bits and the state mapping -------------------------------------------------


def test_status_bits_take_the_mode_now_and_the_decision_of_the_last_interval() -> None:
    now = StateFlag.ARMED | StateFlag.ESTOP | StateFlag.FAULT | StateFlag.SIMULATED
    assert status_bits(now, 0) == (plant.STATUS_ARMED | plant.STATUS_ESTOP
                                   | plant.STATUS_FAULT | plant.STATUS_SIMULATED)
    interval = (StateFlag.SAFE_STATE | StateFlag.TORQUE_CLAMPED | StateFlag.COMMAND_STALE
                | StateFlag.COMMAND_INVALID)
    assert status_bits(0, interval) == (plant.STATUS_SAFE_STATE | plant.STATUS_CLAMPED
                                        | plant.STATUS_STALE | plant.STATUS_BAD_COMMAND)
    # The other way round nothing carries over; bits without a STATUS bit are dropped.
    assert status_bits(interval | StateFlag.FINGER_CLAMPED | StateFlag.COMMAND_MISSED,
                       now) == 0


def test_mapper_fills_every_field_with_the_torque_of_the_previous_state() -> None:
    mapper = StateMapper(CommandGate(), (TactileCalibration(0.002, 10), TactileCalibration()))
    msg = message()
    first = state(7, flags=int(StateFlag.SAFE_STATE | StateFlag.SIMULATED | StateFlag.ARMED),
                  torques=(1.0, 2.0, 3.0), missed=4, raw=(110, -32768))
    mapper.fill(msg, first)
    assert msg.seq == 7 and (msg.stamp.sec, msg.stamp.nanosec) == (0, 7 * 909091)
    assert msg.servo_angle.tolist() == list(first.servo_angles)
    assert msg.servo_velocity.tolist() == [1.0, -2.0, 3.0]
    assert msg.servo_torque.tolist() == [0.0, 0.0, 0.0]  # nothing known of the interval before
    assert msg.finger_position == 0.04 and msg.finger_velocity == -0.01
    assert msg.tactile_force.tolist() == [0.2, -32.768]
    assert msg.status == plant.STATUS_ARMED | plant.STATUS_SIMULATED
    assert msg.missed_commands == 4
    second = state(8, torques=(4.0, 5.0, 6.0), missed=5)
    mapper.fill(msg, second)
    assert msg.servo_torque.tolist() == [1.0, 2.0, 3.0]  # written at 7, for [t_7, t_8]
    assert msg.status == plant.STATUS_ARMED | plant.STATUS_SAFE_STATE
    assert msg.missed_commands == 4
    mapper.fill(msg, state(1_000_000_000 // 909091 + 3))
    assert msg.stamp.sec == 1 and 0 <= msg.stamp.nanosec < 1_000_000_000
    assert msg.servo_torque.tolist() == [4.0, 5.0, 6.0]  # after a gap: the newest known
    mapper.reset()
    mapper.fill(msg, state(9))
    assert msg.servo_torque.tolist() == [0.0, 0.0, 0.0]


def test_mapper_reports_the_bridges_own_clamp_on_the_interval_it_governed() -> None:
    gate = bound_gate(10)
    mapper = StateMapper(gate)
    msg = message()
    assert gate.prepare(10, (9.0, 0.0, 0.0), 0.0) is not None  # clamped by the bridge
    mapper.fill(msg, state(10))
    gate.observe(state(11))
    mapper.fill(msg, state(11, applied_seq=10))  # STATE 11 applied the command of 10
    assert not msg.status & plant.STATUS_CLAMPED
    mapper.fill(msg, state(12))  # HardwareState 12 reports the interval [t_11, t_12]
    assert msg.status & plant.STATUS_CLAMPED
    mapper.fill(msg, state(13))
    assert not msg.status & plant.STATUS_CLAMPED
    # A non-finite command goes out as a safe-state request; the server applies no
    # command at that sample, so the bridge's bit is found by seq - 1.
    gate.observe(state(13))
    assert gate.prepare(13, (math.nan, 0.0, 0.0), 0.0) is not None
    mapper.fill(msg, state(14, flags=int(StateFlag.ARMED | StateFlag.SAFE_STATE),
                           applied_seq=NO_COMMAND))
    mapper.fill(msg, state(15, flags=int(StateFlag.SAFE_STATE), applied_seq=NO_COMMAND))
    assert msg.status & plant.STATUS_BAD_COMMAND and msg.status & plant.STATUS_SAFE_STATE


def test_missed_commands_saturate_at_uint32() -> None:
    mapper = StateMapper(CommandGate())
    msg = message()
    mapper.fill(msg, state(1, missed=2**40))
    assert msg.missed_commands == 2**32 - 1


# --- the command gate ------------------------------------------------------------------


def test_gate_forwards_a_command_answering_the_newest_state() -> None:
    gate = bound_gate(10)
    cmd = gate.prepare(10, (1.0, -2.0, 3.0), 0.01)
    assert cmd is not None
    assert (cmd.seq, cmd.session, cmd.flags) == (10, SESSION, 0)
    assert cmd.servo_torques == (1.0, -2.0, 3.0) and cmd.finger_velocity == 0.01
    assert gate.stats.forwarded == 1


@pytest.mark.parametrize('seq, counter', [(11, 'unknown_seq'), (7, 'stale'), (9, 'duplicate')])
def test_gate_drops_commands_it_must_not_send(seq: int, counter: str) -> None:
    gate = bound_gate(10)
    if counter == 'duplicate':
        assert gate.prepare(9, (0.0, 0.0, 0.0), 0.0) is not None
    before = gate.stats.forwarded
    assert gate.prepare(seq, (0.0, 0.0, 0.0), 0.0) is None
    assert getattr(gate.stats, counter) == 1 and gate.stats.forwarded == before


def test_gate_drops_everything_before_the_first_state_of_a_session() -> None:
    gate = bound_gate(None)
    assert gate.prepare(0, (0.0, 0.0, 0.0), 0.0) is None and gate.stats.no_state == 1
    gate.observe(state(0))
    assert gate.prepare(0, (0.0, 0.0, 0.0), 0.0) is not None
    gate.bind(ack())  # a new session forgets the states and the last seq sent
    assert gate.prepare(0, (0.0, 0.0, 0.0), 0.0) is None and gate.stats.no_state == 2


def test_gate_stale_limit_is_the_servers_watchdog() -> None:
    gate = CommandGate()
    gate.bind(ack(max_age=5))
    gate.observe(state(10))
    assert gate.prepare(5, (0.0, 0.0, 0.0), 0.0) is None  # 6 samples old at 11
    assert gate.prepare(6, (0.0, 0.0, 0.0), 0.0) is not None  # 5 samples old at 11


def test_gate_clamps_torque_to_the_smaller_peak_and_finger_to_the_server_limit() -> None:
    gate = CommandGate(tau_peak=5.0)
    gate.bind(ack(tau_peak=7.2))
    gate.observe(state(3))
    cmd = gate.prepare(3, (6.0, -9.0, 4.0), -0.2)
    assert cmd is not None and cmd.servo_torques == (5.0, -5.0, 4.0)
    assert cmd.finger_velocity == -0.05
    assert gate.stats.torque_clamped == 1 and gate.stats.finger_clamped == 1
    assert gate.bits_for(3) == plant.STATUS_CLAMPED and gate.bits_for(3 + CommandGate.RING) == 0
    gate.bind(ack(tau_peak=2.0))
    assert gate.tau_peak == 2.0


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_gate_turns_a_non_finite_command_into_a_safe_state_request(bad: float) -> None:
    gate = bound_gate(4)
    gate.arm = True
    cmd = gate.prepare(4, (0.1, bad, 0.2), 0.0)
    assert cmd is not None
    assert cmd.servo_torques == (0.0, 0.0, 0.0) and cmd.finger_velocity == 0.0
    assert cmd.flags & CommandFlag.REQUEST_SAFE_STATE and gate.stats.non_finite == 1
    assert gate.bits_for(4) == plant.STATUS_BAD_COMMAND


def test_controller_safe_state_flag_becomes_the_request_bit() -> None:
    gate = bound_gate(4)
    cmd = gate.prepare(4, (1.0, 1.0, 1.0), 0.0, bridge_core.FLAG_REQUEST_SAFE_STATE)
    assert cmd is not None and cmd.flags == CommandFlag.REQUEST_SAFE_STATE
    assert cmd.servo_torques == (1.0, 1.0, 1.0)


# --- mode requests ---------------------------------------------------------------------


def test_arm_is_a_level_carried_by_the_controllers_commands() -> None:
    gate = bound_gate(1)
    ok, text = gate.request_mode(bridge_core.MODE_ARM)
    assert ok and 'arm requested' in text and gate.injection() is None
    # The session's first command goes without ARM (the server arms on a rising edge).
    cmd = gate.prepare(1, (0.0, 0.0, 0.0), 0.0)
    assert cmd is not None and cmd.flags == 0
    gate.observe(state(2))
    cmd = gate.prepare(2, (0.0, 0.0, 0.0), 0.0)
    assert cmd is not None and cmd.flags == CommandFlag.ARM
    ok, _ = gate.request_mode(bridge_core.MODE_DISARM)
    gate.observe(state(3))
    cmd = gate.prepare(3, (0.0, 0.0, 0.0), 0.0)
    assert ok and cmd is not None and cmd.flags == 0


def test_a_new_session_clears_the_arm_level() -> None:
    """A reconnect or a server restart ends disarmed: ARM goes out again only on request."""
    gate = bound_gate(1)
    gate.arm = True                     # arm_on_start: the first session only
    flags = []
    for k in (1, 2, 3):
        gate.observe(state(k))
        cmd = gate.prepare(k, (0.0, 0.0, 0.0), 0.0)
        assert cmd is not None
        flags.append(cmd.flags)
    assert flags == [0, CommandFlag.ARM, CommandFlag.ARM]
    gate.bind(ack())                    # the second session
    assert not gate.arm and gate.sessions == 2
    sent = []
    for k in range(0, 5):
        gate.observe(state(k, flags=0))
        cmd = gate.prepare(k, (0.0, 0.0, 0.0), 0.0)
        assert cmd is not None
        sent.append(cmd.flags)
    assert sent == [0] * 5
    gate.request_mode(bridge_core.MODE_ARM)
    gate.observe(state(5, flags=0))
    cmd = gate.prepare(5, (0.0, 0.0, 0.0), 0.0)
    assert cmd is not None and cmd.flags == CommandFlag.ARM


def test_an_arm_request_while_the_server_disarmed_itself_sends_an_edge() -> None:
    """ARM still set here, the server disarmed (a lost stream): ARM cleared once, then set."""
    gate = bound_gate(1)
    gate.request_mode(bridge_core.MODE_ARM)
    sent = []
    for k in range(1, 4):
        gate.observe(state(k))
        cmd = gate.prepare(k, (0.0, 0.0, 0.0), 0.0)
        assert cmd is not None
        sent.append(cmd.flags)
    assert sent == [0, CommandFlag.ARM, CommandFlag.ARM]
    gate.observe(state(4, flags=int(StateFlag.SAFE_STATE)))   # the server disarmed itself
    assert gate.request_mode(bridge_core.MODE_ARM)[0]
    sent = []
    for k in range(5, 8):
        gate.observe(state(k, flags=int(StateFlag.SAFE_STATE)))
        cmd = gate.prepare(k, (0.0, 0.0, 0.0), 0.0)
        assert cmd is not None
        sent.append(cmd.flags)
    assert sent == [0, CommandFlag.ARM, CommandFlag.ARM]


def test_arm_is_refused_with_a_latched_estop_or_fault_but_not_before_the_first_state() -> None:
    gate = bound_gate(None)
    ok, text = gate.request_mode(bridge_core.MODE_ARM)
    assert ok and 'no state received yet' in text and gate.arm
    gate.arm = False
    gate.observe(state(3, flags=int(StateFlag.ESTOP | StateFlag.SAFE_STATE)))
    ok, text = gate.request_mode(bridge_core.MODE_ARM)
    assert not ok and 'estop' in text and 'reset first' in text and not gate.arm
    gate.observe(state(4, flags=int(StateFlag.FAULT | StateFlag.SAFE_STATE)))
    ok, text = gate.request_mode(bridge_core.MODE_ARM)
    assert not ok and 'fault' in text and not gate.arm
    # A safe state that latches nothing (a stale command while armed) does not refuse.
    gate.observe(state(5, flags=int(StateFlag.ARMED | StateFlag.SAFE_STATE
                                    | StateFlag.COMMAND_STALE)))
    ok, _ = gate.request_mode(bridge_core.MODE_ARM)
    assert ok and gate.arm
    ok, text = gate.request_mode(0)
    assert not ok and 'unknown set_mode command 0' in text


def test_estop_goes_out_at_once_and_with_every_command_until_reset() -> None:
    gate = bound_gate(5)
    gate.arm = True
    ok, _ = gate.request_mode(bridge_core.MODE_ESTOP)
    inject = gate.injection()
    assert ok and inject is not None and inject.seq == 5
    assert inject.flags == CommandFlag.ESTOP and inject.servo_torques == (0.0, 0.0, 0.0)
    assert gate.prepare(5, (1.0, 1.0, 1.0), 0.0) is None  # the controller's answer to 5
    gate.observe(state(6))
    cmd = gate.prepare(6, (1.0, 1.0, 1.0), 0.0)
    assert cmd is not None and cmd.flags == CommandFlag.ESTOP
    assert not gate.request_mode(bridge_core.MODE_ARM)[0]
    gate.request_mode(bridge_core.MODE_RESET)
    flags = []
    for k in range(7, 7 + bridge_core.RESET_COMMANDS + 2):
        gate.observe(state(k, flags=0))
        pkt = gate.injection() or gate.prepare(k, (0.0, 0.0, 0.0), 0.0)
        assert pkt is not None
        flags.append(pkt.flags)
    assert flags == [CommandFlag.RESET] * bridge_core.RESET_COMMANDS + [0, 0]
    assert gate.stats.injected == 2


def test_an_injection_waits_for_a_state_no_command_has_answered() -> None:
    gate = bound_gate(5)
    assert gate.prepare(5, (0.0, 0.0, 0.0), 0.0) is not None
    gate.request_mode(bridge_core.MODE_ESTOP)
    assert gate.injection() is None and gate.inject_pending
    gate.observe(state(6))
    inject = gate.injection()
    assert inject is not None and inject.seq == 6 and not gate.inject_pending


def test_set_mode_values_match_the_service_definition() -> None:
    srv = pytest.importorskip('delta_msgs.srv')
    req = srv.SetMode.Request
    assert (req.ARM, req.DISARM, req.ESTOP, req.RESET) == (
        bridge_core.MODE_ARM, bridge_core.MODE_DISARM, bridge_core.MODE_ESTOP,
        bridge_core.MODE_RESET)
    msg = pytest.importorskip('delta_msgs.msg')
    assert msg.HardwareCommand.FLAG_REQUEST_SAFE_STATE == bridge_core.FLAG_REQUEST_SAFE_STATE
