"""The servo-board emulator: the protocol's server in front of the simulated robot (no ROS)."""

import math
import os
from pathlib import Path
import re
import signal
import socket
import subprocess
import sys
import time
from typing import Any, ContextManager, Optional

from emulator_rig import ARM_EDGE, drive, handshake_and_arm, KEY, next_state, serving, TAU_G
import pytest

from delta_hw import link_security, plant
from delta_hw.protocol import (
    ClientEndpoint,
    command_for,
    CommandFlag,
    encode_hello,
    HelloPacket,
    NO_COMMAND,
    StateFlag,
    StatePacket,
)
from delta_hw.servo_board_emulator import (
    EmulatorConfig,
    ServoBoardEmulator,
    sim_config,
)


def torque(k: int) -> tuple[float, float, float]:
    """Return torque k of a fixed sequence: about gravity compensation, a sinusoid, a kick."""
    s = 0.4 * math.sin(2 * math.pi * k / 60)
    t = [TAU_G[0] + s, TAU_G[1] - 0.5 * s, TAU_G[2] + 0.25 * s]
    if 20 <= k < 23:
        t[0] += 10.0  # above the 7.2 N m peak: clamped
    return (t[0], t[1], t[2])


def emulator(sim: Optional[plant.SimConfig] = None, **config: Any
             ) -> ContextManager[tuple[ServoBoardEmulator, tuple[str, int]]]:
    """Run an emulator (reference dynamics) in a thread on a free loopback port.

    Its board has the protocol's limits (`sim_config`: watchdog N = 3, 0.05 m/s), as the
    emulator process by default, unless `sim` says otherwise.
    """
    return serving(EmulatorConfig(**config), session=0x5EED, sim=sim)


def test_lockstep_emulator_is_the_simulated_board_with_one_sample_of_delay() -> None:
    """Answering each state gives exactly the numbers of the plant driven as sim_hardware."""
    n = 40
    with emulator(mode='lockstep', lockstep_timeout=2.0) as (emu, addr), \
            ClientEndpoint(*addr, key=KEY, client_name='test') as client:
        ack = client.handshake(timeout=2.0)
        assert ack.tau_peak == 7.2 and ack.sample_period_ns == round(1e9 / 1100)
        assert ack.flags & StateFlag.SIMULATED
        states = []
        for _ in range(n + 2):
            state = next_state(client)
            states.append(state)
            # A session's first command carries ARM cleared: the server arms on an edge.
            flags = CommandFlag.ARM if state.seq > 0 else 0
            client.send_command(command_for(state, torque(state.seq), 0.0, flags))
    # sim_hardware armed through set_mode after its second tick: the intervals before the
    # first ARM are disarmed (holding brakes), as the emulator's before its ARM edge.
    ref_board = plant.SimulatedServoBoard(config=sim_config(), backend='reference')
    ref = [ref_board.measure()]
    for k in range(n + 2):
        ref.append(ref_board.step())
        if k == 1:
            ref_board.arm()
        ref_board.submit(plant.Command(k, torque(k)))
    assert [s.seq for s in states] == list(range(n + 2))
    for s in states:
        r = ref[s.seq]
        assert s.servo_angles == tuple(r.y) and s.servo_velocities == tuple(r.y_dot), s.seq
        assert s.server_time_ns == round(r.t * 1e9)
    # STATE k reports the torque written for [t_k, t_k+1]; the plant's sample k+1 the same.
    for s in states[2:n + 1]:
        assert s.applied_torques == tuple(ref[s.seq + 1].torque), s.seq
        assert s.applied_seq == s.seq - 1
        assert s.flags & StateFlag.ARMED
    for s in states[:2]:
        assert s.flags & StateFlag.SAFE_STATE and s.applied_seq == NO_COMMAND
        assert not s.flags & StateFlag.ARMED
    assert states[21].applied_torques[0] == 7.2 and states[21].flags & StateFlag.TORQUE_CLAMPED
    assert emu.supervisor.commands_missed == 0 and emu.lockstep_timeouts == 0


def test_arm_estop_reset_travel_in_the_command_flags() -> None:
    with emulator(mode='lockstep', lockstep_timeout=2.0) as (emu, addr), \
            ClientEndpoint(*addr, key=KEY) as client:
        client.handshake(timeout=2.0)

        def answer(flags: int) -> StatePacket:
            client.send_command(command_for(state, TAU_G, 0.0, flags))
            return next_state(client)

        state = next_state(client)
        state = answer(0)
        assert not state.flags & StateFlag.ARMED and state.flags & StateFlag.SAFE_STATE
        state = answer(CommandFlag.ARM)
        assert state.flags & StateFlag.ARMED and state.applied_torques == TAU_G
        state = answer(CommandFlag.ARM | CommandFlag.ESTOP)
        assert state.flags == StateFlag.ESTOP | StateFlag.SAFE_STATE | StateFlag.SIMULATED
        assert state.applied_torques == (0.0, 0.0, 0.0)
        # The board decides with the supervisor's safety: the mode is set before the state
        # goes out (e-stopped: the dynamic-brake safe state).
        assert emu.board.mode is plant.Mode.ESTOP
        state = answer(CommandFlag.ARM)  # the e-stop stays latched
        assert state.flags & StateFlag.ESTOP and not state.flags & StateFlag.ARMED
        state = answer(CommandFlag.ARM | CommandFlag.RESET)
        assert not state.flags & (StateFlag.ESTOP | StateFlag.ARMED)
        assert emu.board.mode is plant.Mode.DISARMED  # the holding brakes
        state = answer(CommandFlag.ARM)  # ARM held through the reset: no rising edge
        assert not state.flags & StateFlag.ARMED
        state = answer(0)
        state = answer(CommandFlag.ARM)
        assert state.flags & StateFlag.ARMED
        # A safe-state request holds for its own command only: still armed, and the next
        # command drives again without a reset.
        state = answer(CommandFlag.ARM | CommandFlag.REQUEST_SAFE_STATE)
        assert state.flags == StateFlag.ARMED | StateFlag.SAFE_STATE | StateFlag.SIMULATED
        assert state.applied_torques == (0.0, 0.0, 0.0) and emu.board.mode is plant.Mode.ARMED
        state = answer(CommandFlag.ARM)
        assert state.flags == StateFlag.ARMED | StateFlag.SIMULATED
        assert state.applied_torques == TAU_G
        state = answer(0)
        assert not state.flags & StateFlag.ARMED and emu.board.mode is plant.Mode.DISARMED


def test_lockstep_timeout_counts_a_miss_and_three_give_the_safe_state() -> None:
    # Answers must come within the timeout, unanswered states cost one timeout each.
    with emulator(mode='lockstep', lockstep_timeout=0.25) as (emu, addr), \
            ClientEndpoint(*addr, key=KEY) as client:
        state = handshake_and_arm(client)
        assert state.seq == 3 and state.flags & StateFlag.ARMED
        # No answer to 3: interrupt 4 comes after the timeout, with a miss, still armed.
        state = next_state(client)
        assert state.seq == 4 and state.flags & StateFlag.COMMAND_MISSED
        assert state.commands_missed == 1 and state.flags & StateFlag.ARMED
        assert state.applied_seq == 2
        # Two more unanswered: the command of 2 is 3 samples old at 5, stale at 6.
        states = [next_state(client) for _ in range(2)]
        assert states[-1].seq == 6 and states[-1].flags & StateFlag.COMMAND_STALE
        assert states[-1].flags & StateFlag.SAFE_STATE and states[-1].applied_seq == NO_COMMAND
        assert states[-1].flags & StateFlag.ARMED  # still armed: nothing latched
        assert emu.lockstep_timeouts >= 3
        # A fresh answer drives again at the next interrupt, with no reset.
        client.send_command(command_for(states[-1], TAU_G, 0.0, CommandFlag.ARM))
        state = next_state(client)
        assert state.seq == 7 and state.flags & StateFlag.ARMED
        assert not state.flags & (StateFlag.SAFE_STATE | StateFlag.COMMAND_STALE)
        assert state.applied_seq == 6 and state.applied_torques == TAU_G


def test_realtime_emulator_interrupts_on_the_wall_clock() -> None:
    """Without answers the states keep coming, disarmed; answering arms (period 5 ms)."""
    sim = sim_config(sample_period=0.005)
    with emulator(mode='realtime', sim=sim) as (emu, addr), \
            ClientEndpoint(*addr, key=KEY) as client:
        client.handshake(timeout=2.0)
        first = [next_state(client) for _ in range(5)]
        assert [s.seq for s in first] == list(range(5))
        assert all(s.flags == StateFlag.SAFE_STATE | StateFlag.SIMULATED
                   | StateFlag.BRAKES_ENGAGED for s in first)     # disarmed from the start
        armed = None
        deadline = time.monotonic() + 10.0
        answered = 0
        while armed is None and time.monotonic() < deadline:
            state = next_state(client)
            state = client.receive_latest_state() or state  # answer the newest
            if state.flags & StateFlag.ARMED:
                armed = state
            else:
                flags = CommandFlag.ARM if answered else 0   # an edge: cleared, then set
                client.send_command(command_for(state, TAU_G, 0.0, flags))
                answered += 1
        assert armed is not None, 'the realtime emulator never armed'
        assert emu.interrupts >= armed.seq
        assert armed.server_time_ns == round(armed.seq * 0.005 * 1e9)


def test_a_new_hello_starts_a_new_session_but_a_repeated_one_does_not() -> None:
    with emulator(mode='lockstep', lockstep_timeout=0.05) as (emu, addr):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
            raw.settimeout(2.0)
            hello = bytes(encode_hello(HelloPacket(1234, 'raw')))
            hello += link_security.tag(KEY, hello)
            raw.sendto(hello, addr)
            raw.recvfrom(2048)
            deadline = time.monotonic() + 2.0
            while emu.sessions < 1 and time.monotonic() < deadline:
                time.sleep(0.01)
            raw.sendto(hello, addr)  # a retry of the same handshake
            time.sleep(0.1)
            assert emu.sessions == 1
        with ClientEndpoint(*addr, key=KEY) as client:
            client.handshake(timeout=2.0)
            next_state(client)
            assert emu.sessions == 2


def test_a_new_session_ends_disarmed_and_a_kept_arm_level_does_not_rearm() -> None:
    """No unexpected start: a client reconnecting with ARM still set stays disarmed."""
    with emulator(mode='lockstep', lockstep_timeout=0.05) as (emu, addr), \
            ClientEndpoint(*addr, key=KEY) as client:
        state = handshake_and_arm(client)
        assert state.flags & StateFlag.ARMED and state.applied_torques == TAU_G
        # A new handshake (a reconnect, or this client after a server restart) keeping ARM.
        client.handshake(timeout=2.0)
        deadline = time.monotonic() + 2.0
        while emu.sessions < 2 and time.monotonic() < deadline:
            time.sleep(0.005)           # the ack goes out just before the session starts
        assert emu.sessions == 2
        kept = []
        for _ in range(20):
            state = next_state(client)
            kept.append(state)
            client.send_command(command_for(state, TAU_G, 0.0, CommandFlag.ARM))
        assert not any(s.flags & StateFlag.ARMED for s in kept)
        assert all(s.applied_torques == (0.0, 0.0, 0.0) for s in kept)
        assert emu.board.mode is plant.Mode.DISARMED
        # Only an arm request (ARM cleared, then set) drives again.
        state = drive(client, next_state(client), ARM_EDGE)
        assert state.flags & StateFlag.ARMED and state.applied_torques == TAU_G


def _src_env() -> dict[str, str]:
    """Environment whose PYTHONPATH finds delta_hw and delta_control from the sources."""
    import delta_control
    import delta_hw

    paths = [str(Path(str(m.__file__)).resolve().parents[1]) for m in (delta_hw, delta_control)]
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(paths + [env.get('PYTHONPATH', '')])
    return env


@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGINT])
def test_the_process_serves_and_stops_cleanly_on_a_signal(sig: int, tmp_path) -> None:
    key_file = tmp_path / 'link.key'
    key = link_security.create_key(key_file)
    proc = subprocess.Popen(
        [sys.executable, '-m', 'delta_hw.servo_board_emulator', '--port', '0', '--mode',
         'lockstep', '--backend', 'reference', '--max-command-age', '4', '--key-file',
         str(key_file)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, env=_src_env())
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        match = re.search(r'listening on ([\d.]+):(\d+)', line)
        assert match, line
        with ClientEndpoint(match.group(1), int(match.group(2)), key=key) as client:
            ack = client.handshake(timeout=5.0)
            assert ack.max_command_age == 4 and ack.finger_speed_limit == 0.05
            assert next_state(client, 5.0).seq == 0
        t0 = time.monotonic()
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=5.0)
        assert proc.returncode == 0, out
        assert time.monotonic() - t0 < 2.0
        assert 'interrupts' in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=5.0)


@pytest.mark.parametrize('args,name', [(['--lockstep-timeout', '0'], 'lockstep_timeout'),
                                       (['--finger-speed-limit', '0'], 'finger_speed_limit')])
def test_bad_arguments_exit_with_status_2(args: list[str], name: str) -> None:
    result = subprocess.run(
        [sys.executable, '-m', 'delta_hw.servo_board_emulator', *args],
        capture_output=True, text=True, env=_src_env(), timeout=60)
    assert result.returncode == 2
    assert name in result.stderr
