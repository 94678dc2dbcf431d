"""The soft grasp (paper 3.1) through the node graph in lockstep equals the in-process run.

sim_hardware (lockstep, world:=jenga, the block at the delta offset) and
impedance_controller run as processes; the test process arms them (controller first, as
`delta arm` does), publishes the grasp gains and the close command, and reads the block
from /delta/world/state. The in-process run (delta_bringup.experiments.grasp, the same
order of events) must give the same block displacement within 0.1 mm.
"""

import dataclasses
import time
from typing import Any

from harness import spin_until
import pytest

pytestmark = pytest.mark.ros

CASES = [(0.0, 0.1), (2.0, 0.2)]
"""(k*, tolerance in mm). With k* = 0 a run is bit-identical whatever the timing of the
commands; with k* = 2 the tactile noise (5 mN, seeded per world step) drives the nearly
free robot, and the phase of the noise sequence at the close command (which depends on
how many samples ran before it) moves the result by about 0.1 mm in-process too (final
-0.06 to +0.06 mm)."""


def _block(msg: Any) -> Any:
    return next(o for o in msg.objects if o.name == 'jenga')


def _stamp(msg: Any) -> float:
    return msg.stamp.sec + 1e-9 * msg.stamp.nanosec


@pytest.fixture
def delta_node(rclpy_context: None) -> Any:
    """Return a test-process node in /delta (OperatorNode uses relative service names)."""
    import rclpy.node

    node = rclpy.node.Node('test_grasp_graph', namespace='delta')
    yield node
    node.destroy_node()


@pytest.mark.parametrize('k_star, tolerance_mm', CASES)
def test_grasp_through_the_graph_moves_the_block_as_in_process(launcher, delta_node, k_star,
                                                               tolerance_mm) -> None:
    from delta_bringup.experiments import grasp
    from delta_bringup.ops import OperatorNode
    from delta_msgs.msg import GripperCommand, ImpedanceGains, WorldState
    from delta_runtime import topics

    settings = dataclasses.replace(grasp.GraspSettings(), k_star=k_star)
    start = settings.start_position
    sim = launcher.run('delta_hw', 'sim_hardware', ros_args=[
        '-p', 'mode:=lockstep', '-p', 'world:=jenga', '-p', 'lockstep_timeout:=2.0',
        '-p', f'block_position:=[{settings.delta_m!r},0.0]',
        '-p', f'surface_z:={settings.surface_z!r}', '-p', 'world_rate:=100.0',
        '-p', f'start_position:=[{start[0]!r},{start[1]!r},{start[2]!r}]'])
    ctl = launcher.run('delta_control', 'impedance_controller')
    worlds: list[Any] = []
    delta_node.create_subscription(WorldState, topics.WORLD_STATE, worlds.append,
                                 topics.STATUS_QOS)
    gains_pub = delta_node.create_publisher(ImpedanceGains, topics.GAINS,
                                          topics.COMMAND_QOS)
    grip_pub = delta_node.create_publisher(GripperCommand, topics.GRIPPER_COMMAND,
                                         topics.COMMAND_QOS)
    launcher.wait_for_graph(delta_node, 60.0, 'world/state and the controller', [sim, ctl],
                            received=[worlds], publishers=[gains_pub, grip_pub])
    # The brakes hold the arms while disarmed; let them settle as the in-process run does.
    assert spin_until(delta_node, lambda: _stamp(worlds[-1]) >= settings.brake_settle_s, 60.0)
    block_start = _block(worlds[-1]).position
    ops = OperatorNode(node=delta_node)
    for target in ('controller', 'hardware'):
        ok, message = ops.set_mode(target, 1, 10.0)
        assert ok, f'arm {target}: {message}'
    gains_pub.publish(ImpedanceGains(kp=list(settings.kp), kv=list(settings.kv),
                                     k_star=k_star, ramp_time=0.0))
    spin_until(delta_node, lambda: False, 0.3)
    t_close = _stamp(worlds[-1])
    grip_pub.publish(GripperCommand(mode=GripperCommand.CLOSE, target=0.0,
                                    speed=settings.closing_speed))
    t_end = t_close + settings.close_duration_s
    deadline = time.monotonic() + 120.0
    while time.monotonic() < deadline and _stamp(worlds[-1]) < t_end:
        spin_until(delta_node, lambda: False, 0.1)
        assert sim.alive() and ctl.alive(), sim.output()[-2000:] + ctl.output()[-2000:]
    assert _stamp(worlds[-1]) >= t_end, 'the lockstep simulation did not get there in time'
    block_end = _block(worlds[-1]).position
    graph_mm = 1e3 * (block_end.x - block_start.x)
    assert _block(worlds[-1]).held        # squeezed by both pads (still on the table)

    local = grasp.simulate_grasp(settings).summary()
    assert abs(graph_mm - local['block_shift_x_mm']) <= tolerance_mm, (
        f'graph {graph_mm:.3f} mm, in-process {local["block_shift_x_mm"]:.3f} mm')
    assert 1e3 * abs(block_end.y - block_start.y) < tolerance_mm
