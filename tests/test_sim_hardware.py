"""sim_hardware through DDS: gravity hold in lockstep, safe state, bad and stale commands."""

from typing import Any, Sequence

from conftest import NODES_DIR
from harness import Launcher, NodeProcess, spin_until
import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy

from delta_control import kinematics as kin
from delta_control.model import DeltaParams
from delta_msgs.msg import HardwareState
from delta_msgs.srv import SetMode

pytestmark = pytest.mark.ros
P = DeltaParams()


class Samples:
    """Collects hardware samples in the test process (seq -> message)."""

    def __init__(self, node) -> None:
        self.by_seq: dict[int, HardwareState] = {}
        qos = QoSProfile(depth=2000, reliability=ReliabilityPolicy.BEST_EFFORT)
        node.create_subscription(HardwareState, '/delta/hardware/state', self._on, qos)

    def _on(self, msg: HardwareState) -> None:
        self.by_seq[int(msg.seq)] = msg

    @property
    def last(self) -> int:
        return max(self.by_seq) if self.by_seq else -1


def set_mode(node, command: int) -> str:
    client = node.create_client(SetMode, '/delta/hardware/set_mode')
    assert client.wait_for_service(timeout_sec=20.0), 'no hardware/set_mode service'
    future = client.call_async(SetMode.Request(command=command))
    assert spin_until(node, future.done, 10.0), 'set_mode did not answer'
    assert future.result().success, future.result().message
    return future.result().message


def start_sim(launcher, **params):
    args = []
    for key, value in params.items():
        text = str(value).lower() if isinstance(value, bool) else str(value)
        args += ['-p', f'{key}:={text}']
    return launcher.run('delta_hw', 'sim_hardware', ros_args=args)


def start_held(launcher: Launcher, node: Any, holder_args: Sequence[str] = (),
               **sim_params: Any) -> tuple[NodeProcess, NodeProcess, Samples]:
    """Start gravity_holder (its fault phases: holder_args), then sim_hardware in lockstep.

    sim_params: sim_hardware's parameters besides mode:=lockstep and world:=none. Returns
    the holder, the simulator and the samples `node` receives, once hardware/state is up.
    """
    holder = launcher.script(NODES_DIR / 'gravity_holder.py', *holder_args)
    launcher.wait_for(lambda: 'ready' in holder.output(), 20.0, 'gravity_holder', [holder])
    sim = start_sim(launcher, mode='lockstep', world='none', **sim_params)
    samples = Samples(node)
    launcher.wait_for_topics(node, ['/delta/hardware/state'], watch=[sim, holder])
    return holder, sim, samples


def arm(node: Any, samples: Samples, timeout: float) -> None:
    """Arm the hardware (set_mode) and wait until its newest sample says armed."""
    set_mode(node, SetMode.Request.ARM)
    assert spin_until(node, lambda: samples.by_seq[samples.last].status
                      & HardwareState.STATUS_ARMED, timeout)


def gripper_z(msg: HardwareState, x0=None) -> np.ndarray:
    q, _ = kin.forward_kinematics(np.asarray(msg.servo_angle), P, x0)
    return kin.end_effector_position(q, P)


def test_gravity_compensation_alone_holds_within_0_1_mm_for_10_s_in_lockstep(
        launcher, ros_node) -> None:
    holder, sim, samples = start_held(launcher, ros_node, lockstep_timeout=1.0)
    # In lockstep the clock runs at speed only while the holder answers every sample (it
    # would wait lockstep_timeout = 1 s per sample otherwise): 300 samples in time say so.
    assert spin_until(ros_node, lambda: samples.last > 300, 60.0), (
        f'the holder is not answering; sim said:\n{sim.output()}\nholder:\n{holder.output()}')
    set_mode(ros_node, SetMode.Request.ARM)
    spin_until(ros_node, lambda: any(m.status & HardwareState.STATUS_ARMED
                                     for m in samples.by_seq.values()), 10.0)
    k_arm = min(k for k, m in samples.by_seq.items() if m.status & HardwareState.STATUS_ARMED)
    n = 11000                                        # 10 s of hardware time
    assert spin_until(ros_node, lambda: samples.last >= k_arm + n, 240.0), (
        f'reached seq {samples.last}; sim said:\n{sim.output()[-2000:]}')
    z_arm = gripper_z(samples.by_seq[k_arm])
    worst = 0.0
    for k in range(k_arm, k_arm + n + 1, 250):
        if k in samples.by_seq:
            worst = max(worst, float(np.linalg.norm(gripper_z(samples.by_seq[k]) - z_arm)))
    assert worst < 1e-4, f'drifted {worst * 1e3:.4f} mm from the pose at arming'
    last = samples.by_seq[samples.last]
    assert last.status & HardwareState.STATUS_ARMED
    assert not last.status & HardwareState.STATUS_SAFE_STATE


def test_armed_without_commands_stays_on_its_brakes(launcher, ros_node) -> None:
    sim = start_sim(launcher, mode='lockstep', world='none', lockstep_timeout=0.001,
                    arm_on_start=True)
    samples = Samples(ros_node)
    launcher.wait_for_topics(ros_node, ['/delta/hardware/state'], watch=[sim])
    assert spin_until(ros_node, lambda: samples.last > 3000, 120.0), sim.output()
    first, last = samples.by_seq[min(samples.by_seq)], samples.by_seq[samples.last]
    # No command ever came (no stream to lose): armed and stale, and the brakes held all
    # along (only a command that drives releases them).
    assert last.status & HardwareState.STATUS_SAFE_STATE
    assert last.status & HardwareState.STATUS_BRAKED
    assert last.status & HardwareState.STATUS_ARMED and last.status & HardwareState.STATUS_STALE
    assert np.all(np.isfinite(last.servo_angle)) and np.all(np.isfinite(last.servo_velocity))
    assert np.max(np.abs(last.servo_velocity)) < 1e-3, 'not settled'
    moved = float(np.linalg.norm(gripper_z(last) - gripper_z(first)))
    assert moved < 1e-3, f'sank {moved * 1e3:.3f} mm'
    sim.stop()
    assert 'command streams lost 0, brake engagements 0' in sim.output(), sim.output()[-600:]


def first_after(samples: Samples, phase: int, margin: int = 20) -> int:
    """Return the first seq with seq % 1000 == phase after the test began receiving."""
    k = min(samples.by_seq) + margin
    return k + (phase - k) % 1000


def test_nan_and_over_limit_commands_give_safe_state_or_clamp_at_the_next_sample(
        launcher, ros_node) -> None:
    nan_phase, over_phase = 500, 800         # the holder faults every 1000 samples
    _, sim, samples = start_held(launcher, ros_node, (str(nan_phase), str(over_phase)),
                                 lockstep_timeout=1.0, arm_on_start=True)
    assert spin_until(ros_node, lambda: len(samples.by_seq) > 10, 60.0), sim.output()
    nan_at, over_at = first_after(samples, nan_phase), first_after(samples, over_phase)
    assert spin_until(ros_node, lambda: samples.last > max(nan_at, over_at) + 10, 120.0), (
        sim.output())
    # The command answering sample k drives the interval after sample k+1; a sample
    # reports the interval that just ended, so its verdict shows on sample k+2.
    bad = samples.by_seq[nan_at + 2]
    assert bad.status & HardwareState.STATUS_BAD_COMMAND
    assert bad.status & HardwareState.STATUS_SAFE_STATE
    assert not samples.by_seq[nan_at + 3].status & HardwareState.STATUS_SAFE_STATE
    clamped = samples.by_seq[over_at + 2]
    assert clamped.status & HardwareState.STATUS_CLAMPED
    np.testing.assert_allclose(clamped.servo_torque[:2], [7.2, -7.2])
    assert np.all(np.isfinite(samples.by_seq[samples.last].servo_angle))


def test_a_silent_controller_gives_the_stale_safe_state(launcher, ros_node) -> None:
    silent_phase = 300                       # 100 unanswered samples every 1000
    _, sim, samples = start_held(launcher, ros_node, ('-1', '-1', str(silent_phase)),
                                 lockstep_timeout=0.02, stale_samples=5)
    assert spin_until(ros_node, lambda: len(samples.by_seq) > 10, 60.0), sim.output()
    # Armed once the holder answers (armed before, the silence until it is discovered
    # would be a lost command stream: the drives would disarm).
    arm(ros_node, samples, 20.0)
    silent_from = first_after(samples, silent_phase, margin=samples.last - min(samples.by_seq))
    assert spin_until(ros_node, lambda: samples.last > silent_from + 50, 120.0), sim.output()
    stale = [k for k in range(silent_from, silent_from + 50)
             if k in samples.by_seq and samples.by_seq[k].status & HardwareState.STATUS_STALE]
    assert stale, 'no sample reported the stale command'
    # Fresh until the command answering silent_from - 1 is older than 5 samples.
    assert stale[0] == silent_from - 1 + 5 + 2, stale[:5]


def test_a_forged_command_with_the_largest_seq_is_ignored_and_the_arm_keeps_holding(
        launcher, ros_node) -> None:
    """HardwareCommand seq 2**64 - 1 echoes no sample: counted, and the path stays open."""
    from delta_msgs.msg import HardwareCommand
    from delta_runtime import topics

    # 5 s: a loaded machine once stalled the holder past 1 s, a miss no forgery caused.
    _, sim, samples = start_held(launcher, ros_node, lockstep_timeout=5.0)
    assert spin_until(ros_node, lambda: samples.last > 300, 60.0), sim.output()
    arm(ros_node, samples, 10.0)
    forger = ros_node.create_publisher(HardwareCommand, '/delta/hardware/command',
                                       topics.LOOP_QOS)
    assert spin_until(ros_node, lambda: forger.get_subscription_count() > 0, 10.0)
    k_forged = samples.last
    z0 = gripper_z(samples.by_seq[k_forged])
    forged = HardwareCommand(seq=2**64 - 1, servo_torque=[7.2, 7.2, 7.2])
    for _ in range(5):
        forger.publish(forged)
        spin_until(ros_node, lambda: False, 0.02)
    assert spin_until(ros_node, lambda: samples.last > k_forged + 1100, 120.0), sim.output()
    after = [samples.by_seq[k] for k in range(k_forged + 5, k_forged + 1100)
             if k in samples.by_seq]
    assert len(after) > 1000
    bad = [int(m.seq) for m in after if m.status & (HardwareState.STATUS_STALE
                                                    | HardwareState.STATUS_SAFE_STATE)]
    assert not bad, f'the commands stopped driving at {bad[:5]}'
    assert max(float(np.max(np.abs(m.servo_torque))) for m in after) < 1.2  # gravity only
    drift = max(float(np.linalg.norm(gripper_z(m) - z0)) for m in after)
    assert drift < 1e-4, f'moved {drift * 1e3:.3f} mm after the forged command'
    # A reset and a new arm: the holder's commands drive again (nothing was left blocked).
    set_mode(ros_node, SetMode.Request.RESET)
    set_mode(ros_node, SetMode.Request.ARM)
    k_rearm = samples.last
    assert spin_until(ros_node, lambda: samples.last > k_rearm + 200, 60.0)
    last = samples.by_seq[samples.last]
    assert last.status & HardwareState.STATUS_ARMED
    assert not last.status & (HardwareState.STATUS_STALE | HardwareState.STATUS_SAFE_STATE)
    sim.stop()
    # A lockstep tick goes out only on the exact echo of the last sample, and a command
    # echoing a sample not yet published is dropped as it arrives: the forged seq neither
    # ticked the clock ahead nor stood in for the holder's answer at a tick (each of which
    # counts a miss: seen in 2 of 8 runs before the drop), and each forged command that
    # arrived was counted (the board's own rule is tested in test_safety).
    import re
    found = re.search(r'missed commands (\d+), commands ignored \(echoing no recent sample\) '
                      r'(\d+)', sim.output())
    assert found, sim.output()[-800:]
    assert int(found.group(1)) == 0 and 1 <= int(found.group(2)) <= 5, sim.output()[-800:]
