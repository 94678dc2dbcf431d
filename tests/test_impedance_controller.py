"""impedance_controller as a process: bad commands over ROS, parameters, each hot path.

sim_hardware (lockstep, no world, armed on start) and impedance_controller run as
processes; the test process arms the controller and sends what a user would: gain
commands (NaN, negative, above the bound, then a good one), a trajectory whose gain
profile leaves the bounds, a parameter outside its range. Each bad one is answered on
gains/status with the reason, and the controller keeps answering every sample with the
gains it had. Run once per hot path (listener, rt, rclpy): all three must behave alike.
"""

import math
from typing import Any

from harness import spin_until
import pytest

pytestmark = pytest.mark.ros

DEFAULT_KP = 400.0


@pytest.fixture
def delta_node(rclpy_context: None) -> Any:
    """Return a test-process node in /delta (OperatorNode uses relative service names)."""
    import rclpy.node

    node = rclpy.node.Node('test_impedance_controller', namespace='delta')
    yield node
    node.destroy_node()


def _trajectory(points: int, kp_row3: float) -> Any:
    from delta_msgs.msg import ImpedanceGains, TaskTrajectory, TrajectoryPoint

    msg = TaskTrajectory(id='bad-profile')
    for i in range(points):
        pt = TrajectoryPoint()
        pt.time_from_start.nanosec = 10_000_000 * i
        pt.position.z = 0.45
        msg.points.append(pt)
        kp = kp_row3 if i == 3 else DEFAULT_KP
        msg.gains.append(ImpedanceGains(kp=[kp, kp, kp], kv=[40.0] * 3))
    return msg


@pytest.mark.parametrize('hot_path', ['native', 'listener', 'rt', 'rclpy'])
def test_bad_commands_are_refused_with_the_reason_and_the_loop_runs_on(
        launcher, delta_node, hot_path: str) -> None:
    from diagnostic_msgs.msg import DiagnosticStatus
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    from delta_bringup.ops import OperatorNode
    from delta_control import topics
    from delta_msgs.msg import ControllerState, ImpedanceGains, TaskTrajectory

    sim = launcher.run('delta_hw', 'sim_hardware', ros_args=[
        '-p', 'mode:=lockstep', '-p', 'world:=none', '-p', 'arm_on_start:=true',
        '-p', 'lockstep_timeout:=0.5'])
    ctl = launcher.run('delta_control', 'impedance_controller', ros_args=[
        '-p', f'hot_path:={hot_path}', '-p', 'state_decimation:=11'])
    states: list[Any] = []
    status: list[Any] = []
    delta_node.create_subscription(ControllerState, topics.CONTROLLER_STATE, states.append,
                                   topics.DIAGNOSTIC_QOS)
    delta_node.create_subscription(DiagnosticStatus, topics.GAINS_STATUS, status.append,
                                   topics.STATUS_QOS)
    gains_pub = delta_node.create_publisher(ImpedanceGains, topics.GAINS, topics.COMMAND_QOS)
    traj_pub = delta_node.create_publisher(TaskTrajectory, topics.TRAJECTORY,
                                           topics.COMMAND_QOS)
    launcher.wait_for(lambda: spin_until(delta_node, lambda: bool(states), 0.2)
                      and gains_pub.get_subscription_count() > 0
                      and traj_pub.get_subscription_count() > 0, 90.0,
                      'controller/state and the command subscriptions', [sim, ctl])
    ok, message = OperatorNode(node=delta_node).set_mode('controller', 1, 10.0)
    assert ok, message
    assert spin_until(delta_node,
                      lambda: states[-1].state == ControllerState.STATE_ARMED, 10.0)

    def answer_to(publish: Any, what: str) -> Any:
        before = len(status)
        publish()
        assert spin_until(delta_node, lambda: len(status) > before, 10.0), (
            f'no gains/status for {what}\n{ctl.output()[-2000:]}')
        return status[-1]

    bad = [
        ([math.nan, DEFAULT_KP, DEFAULT_KP], [40.0] * 3, 'kp[x] = nan is not finite'),
        ([DEFAULT_KP] * 3, [40.0, -1.0, 40.0], 'kv[y] = -1 is outside [0, 400]'),
        ([DEFAULT_KP, DEFAULT_KP, 2e4], [40.0] * 3, 'kp[z] = 20000 is outside [0, 10000]'),
    ]
    for kp, kv, reason in bad:
        msg = ImpedanceGains(kp=kp, kv=kv)
        st = answer_to(lambda m=msg: gains_pub.publish(m), reason)
        assert st.level == DiagnosticStatus.ERROR and reason in st.message, st.message
        assert 'unchanged' in st.message
    st = answer_to(lambda: traj_pub.publish(_trajectory(6, 3e4)), 'the trajectory')
    assert st.level == DiagnosticStatus.ERROR, st.message
    assert 'trajectory kp profile at point 3' in st.message, st.message

    # Nothing changed: still armed, still the default gains, still answering.
    seq = states[-1].seq
    assert spin_until(delta_node, lambda: states[-1].seq > seq + 200, 30.0)
    last = states[-1]
    assert last.state == ControllerState.STATE_ARMED, last.message
    assert list(last.gains.kp) == [DEFAULT_KP] * 3

    # A good command ramps to its gains.
    st = answer_to(lambda: gains_pub.publish(ImpedanceGains(kp=[300.0] * 3, kv=[30.0] * 3,
                                                            ramp_time=0.05)), 'good gains')
    assert st.level == DiagnosticStatus.OK, st.message
    assert spin_until(delta_node, lambda: list(states[-1].gains.kp) == [300.0] * 3, 30.0)

    # A parameter outside its declared range is refused with the reason.
    client = delta_node.create_client(SetParameters, 'impedance_controller/set_parameters')
    assert client.wait_for_service(timeout_sec=10.0)
    request = SetParameters.Request(parameters=[Parameter(
        name='state_decimation',
        value=ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=0))])
    future = client.call_async(request)
    assert spin_until(delta_node, future.done, 10.0)
    result = future.result().results[0]
    assert not result.successful and result.reason, result

    # A parameter in range takes effect at once: controller/state every 3rd sample.
    request = SetParameters.Request(parameters=[Parameter(
        name='state_decimation',
        value=ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=3))])
    future = client.call_async(request)
    assert spin_until(delta_node, future.done, 10.0)
    assert future.result().results[0].successful, future.result()
    count = len(states)
    assert spin_until(delta_node, lambda: len(states) > count + 40, 30.0)
    steps = {b.seq - a.seq for a, b in zip(states[count + 5:], states[count + 6:])}
    # best effort: a state the test's subscription dropped shows as a step of 6, 9, ...
    assert 3 in steps and all(d % 3 == 0 for d in steps), (
        f'controller/state seq steps after state_decimation:=3: {steps}')

    assert sim.alive() and ctl.alive()
    assert ctl.stop() == 0 and ctl.stopped_by == 'SIGINT', ctl.output()[-2000:]
    assert 'Traceback' not in ctl.output(), ctl.output()[-3000:]
