"""impedance_controller as a process: bad commands over ROS, parameters, each hot path.

sim_hardware (lockstep, no world, armed on start) and impedance_controller run as
processes; the test process arms the controller and sends what a user would: gain
commands (NaN, negative, above the bound, then a good one), a trajectory whose gain
profile leaves the bounds, a parameter outside its range. Each bad one is answered on
gains/status with the reason, and the controller keeps answering every sample with the
gains it had. Run once per hot path (listener, rt, rclpy): all three must behave alike.
"""

import math
from typing import Any, NamedTuple

from harness import Launcher, NodeProcess, spin_until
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


def _raw(points: list[Any], times: list[float], name: str) -> Any:
    """Return a TaskTrajectory through `points` (at rest) at `times` s, starting now."""
    from delta_msgs.msg import TaskTrajectory, TrajectoryPoint

    msg = TaskTrajectory(id=name)
    for p, t in zip(points, times):
        pt = TrajectoryPoint()
        pt.time_from_start.sec, pt.time_from_start.nanosec = int(t), round((t % 1.0) * 1e9)
        pt.position.x, pt.position.y, pt.position.z = (float(v) for v in p)
        msg.points.append(pt)
    return msg


class Loop(NamedTuple):
    """The processes of a test and what the test process sees of them."""

    sim: NodeProcess
    ctl: NodeProcess
    states: list[Any]
    """controller/state, as received."""
    status: list[Any]
    """gains/status, as received."""
    gains_pub: Any
    """A publisher on the gains topic."""


def _received(node: Any, msg_type: Any, topic: str, qos: Any) -> list[Any]:
    """Return a list that a new subscription of `node` to `topic` fills as messages come."""
    messages: list[Any] = []
    node.create_subscription(msg_type, topic, messages.append, qos)
    return messages


def _start_loop(launcher: Launcher, node: Any, *ctl_params: str) -> Loop:
    """Start sim_hardware (lockstep, no world, armed on start) and impedance_controller.

    ctl_params: the controller's parameters (`name:=value`) besides state_decimation:=11.
    """
    from diagnostic_msgs.msg import DiagnosticStatus

    from delta_msgs.msg import ControllerState, ImpedanceGains
    from delta_runtime import topics

    sim = launcher.run('delta_hw', 'sim_hardware', ros_args=[
        '-p', 'mode:=lockstep', '-p', 'world:=none', '-p', 'arm_on_start:=true',
        '-p', 'lockstep_timeout:=0.5'])
    ros_args = ['-p', 'state_decimation:=11']
    for param in ctl_params:
        ros_args += ['-p', param]
    ctl = launcher.run('delta_control', 'impedance_controller', ros_args=ros_args)
    states = _received(node, ControllerState, topics.CONTROLLER_STATE, topics.DIAGNOSTIC_QOS)
    status = _received(node, DiagnosticStatus, topics.GAINS_STATUS, topics.STATUS_QOS)
    gains_pub = node.create_publisher(ImpedanceGains, topics.GAINS, topics.COMMAND_QOS)
    return Loop(sim, ctl, states, status, gains_pub)


def _arm_controller(node: Any, states: list[Any]) -> None:
    """Arm the controller (its set_mode service) and wait until controller/state says so."""
    from delta_bringup.ops import OperatorNode
    from delta_msgs.msg import ControllerState

    ok, message = OperatorNode(node=node).set_mode('controller', 1, 10.0)
    assert ok, message
    assert spin_until(node, lambda: states[-1].state == ControllerState.STATE_ARMED, 10.0)


@pytest.mark.parametrize('hot_path', ['native', 'reference'])
def test_bad_commands_are_refused_with_the_reason_and_the_loop_runs_on(
        launcher, delta_node, hot_path: str) -> None:
    from diagnostic_msgs.msg import DiagnosticStatus
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters

    from delta_msgs.msg import ControllerState, ImpedanceGains, TaskTrajectory
    from delta_runtime import topics

    sim, ctl, states, status, gains_pub = _start_loop(launcher, delta_node,
                                                      f'hot_path:={hot_path}')
    traj_pub = delta_node.create_publisher(TaskTrajectory, topics.TRAJECTORY,
                                           topics.COMMAND_QOS)
    launcher.wait_for_graph(delta_node, 90.0, 'controller/state and the command subscriptions',
                            [sim, ctl], received=[states], publishers=[gains_pub, traj_pub])
    _arm_controller(delta_node, states)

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
    # Raw trajectories held to the goals' rules (delta_control.track_check).
    r0 = list(states[-1].r)
    z0 = list(states[-1].z)
    up = [r0[0], r0[1], r0[2] + 0.45]
    aside = [r0[0] + 0.015, r0[1], r0[2]]
    fast = [r0[0], r0[1] + 0.05, r0[2]]
    for msg, reason in ((_raw([r0, up], [0.0, 10.0], 'out'), 'outside the workspace'),
                        (_raw([aside, aside], [0.0, 1.0], 'aside'),
                         '15.00 mm from the current reference'),
                        (_raw([r0, fast, fast], [0.0, 0.005, 1.0], 'fast'),
                         'imply a velocity')):
        st = answer_to(lambda m=msg: traj_pub.publish(m), reason)
        assert st.level == DiagnosticStatus.ERROR and reason in st.message, st.message
        assert 'reference unchanged' in st.message, st.message

    # Nothing changed: still armed, still the default gains, still answering, holding.
    seq = states[-1].seq
    assert spin_until(delta_node, lambda: states[-1].seq > seq + 200, 30.0)
    last = states[-1]
    assert last.state == ControllerState.STATE_ARMED, last.message
    assert list(last.gains.kp) == [DEFAULT_KP] * 3
    assert last.trajectory_id == '' and list(last.r) == r0
    assert max(abs(a - b) for a, b in zip(last.z, z0)) < 1e-4, (list(last.z), z0)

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


def test_gain_parameters_take_effect_through_the_gains_checks_and_ramp(launcher,
                                                                       delta_node) -> None:
    """`ros2 param set .../impedance_controller kp ...` as the parameter service delivers it.

    An accepted kp ramps in (gain_ramp_time) and shows in controller/state, with the
    verdict on gains/status; a kp the gains topic would refuse, or of the wrong size, is
    refused with the reason and changes nothing; gains sent on the topic show in the
    parameters; board_z applies the schedule in force again.
    """
    from diagnostic_msgs.msg import DiagnosticStatus
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import GetParameters, SetParameters

    from delta_msgs.msg import GainSchedule, ImpedanceGains
    from delta_runtime import topics

    sim, ctl, states, status, gains_pub = _start_loop(launcher, delta_node,
                                                      'gain_ramp_time:=0.5')
    schedule_pub = delta_node.create_publisher(GainSchedule, topics.GAIN_SCHEDULE,
                                               topics.LATCHED_QOS)
    setter = delta_node.create_client(SetParameters, 'impedance_controller/set_parameters')
    getter = delta_node.create_client(GetParameters, 'impedance_controller/get_parameters')
    launcher.wait_for_graph(delta_node, 90.0, 'controller/state, gains and the parameter services',
                            [sim, ctl], received=[states], publishers=[gains_pub],
                            clients=[setter, getter])
    _arm_controller(delta_node, states)

    def call(client: Any, request: Any) -> Any:
        future = client.call_async(request)
        assert spin_until(delta_node, future.done, 10.0), f'{client.srv_name} did not answer'
        return future.result()

    def set_array(name: str, values: list[float]) -> Any:
        value = ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY,
                               double_array_value=values)
        return call(setter, SetParameters.Request(
            parameters=[Parameter(name=name, value=value)])).results[0]

    def get(name: str) -> Any:
        value = call(getter, GetParameters.Request(names=[name])).values[0]
        return (list(value.double_array_value)
                if value.type == ParameterType.PARAMETER_DOUBLE_ARRAY else value.double_value)

    def kp_seen() -> list[float]:
        return list(states[-1].gains.kp)

    # Accepted: the verdict on gains/status, then a ramp (in between values) to 250.
    before = len(status)
    ramp_start = len(states)
    result = set_array('kp', [250.0, 250.0, 250.0])
    assert result.successful, result.reason
    assert spin_until(delta_node, lambda: len(status) > before, 10.0), 'no gains/status'
    verdict = status[-1]
    assert verdict.level == DiagnosticStatus.OK, verdict.message
    assert 'kp [250, 250, 250] kv [40, 40, 40] k* 0 over 0.5 s (parameters)' in verdict.message
    assert spin_until(delta_node, lambda: kp_seen() == [250.0] * 3, 30.0), kp_seen()
    ramp = [s.gains.kp[0] for s in states[ramp_start:]]
    assert any(250.0 < k < 400.0 for k in ramp), f'no ramp, kp jumped: {sorted(set(ramp))}'
    assert get('kp') == [250.0] * 3

    # Refused, with the reason, and nothing changes.
    refused = [
        ('kp', [1.0], 'kp needs exactly 3 values, got 1: [1.0]'),
        ('kp', [2e4, 250.0, 250.0], 'kp[x] = 20000 is outside [0, 10000] (as a gains message '
         'would be)'),
        ('kv', [40.0, 40.0, 500.0], 'kv[z] = 500 is outside [0, 400]'),
    ]
    for name, values, reason in refused:
        result = set_array(name, values)
        assert not result.successful and reason in result.reason, (name, values, result)
    ramp_time = call(setter, SetParameters.Request(parameters=[Parameter(
        name='gain_ramp_time', value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                                    double_value=20.0))])).results[0]
    assert not ramp_time.successful
    assert 'ramp_time = 20 s is outside [0, 10]' in ramp_time.reason, ramp_time.reason
    seq = states[-1].seq
    assert spin_until(delta_node, lambda: states[-1].seq > seq + 200, 30.0)
    assert kp_seen() == [250.0] * 3 and get('kp') == [250.0] * 3 and get('kv') == [40.0] * 3

    # Gains sent on the topic: the parameters follow (and nothing ramps twice).
    before = len(status)
    gains_pub.publish(ImpedanceGains(kp=[300.0] * 3, kv=[30.0] * 3, ramp_time=0.05))
    assert spin_until(delta_node, lambda: kp_seen() == [300.0] * 3, 30.0), kp_seen()
    assert get('kp') == [300.0] * 3 and get('kv') == [30.0] * 3
    spin_until(delta_node, lambda: False, 0.5)
    assert [s.message for s in status[before:]] == [
        'kp [300, 300, 300] kv [30, 30, 30] k* 0 over 0.05 s'], status[before:]

    # board_z: the schedule in force is applied again with the new height.
    schedule = GainSchedule(height=[0.0, 0.1], gains=[
        ImpedanceGains(kp=[100.0] * 3, kv=[20.0] * 3), ImpedanceGains(kp=[300.0] * 3,
                                                                      kv=[30.0] * 3)])
    before = len(status)
    schedule_pub.publish(schedule)
    assert spin_until(delta_node, lambda: len(status) > before, 10.0), 'no schedule verdict'
    assert status[-1].level == DiagnosticStatus.OK, status[-1].message
    before = len(status)
    result = call(setter, SetParameters.Request(parameters=[Parameter(
        name='board_z', value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE,
                                             double_value=0.6))])).results[0]
    assert result.successful, result.reason
    assert spin_until(delta_node, lambda: len(status) > before, 10.0), 'no verdict for board_z'
    assert status[-1].message.endswith('2 breakpoints, board_z 0.6 m (board_z parameter)'), (
        status[-1].message)

    assert sim.alive() and ctl.alive()
    assert ctl.stop() == 0, ctl.output()[-2000:]
    assert 'Traceback' not in ctl.output(), ctl.output()[-3000:]


def test_a_restarted_hardware_latches_the_controller_and_nothing_drives_again(
        launcher, delta_node) -> None:
    """No unexpected start: the hardware's seq going back latches the armed controller."""
    from delta_bringup.ops import OperatorNode
    from delta_msgs.msg import ControllerState, HardwareState
    from delta_runtime import topics

    def sim() -> Any:
        return launcher.run('delta_hw', 'sim_hardware', ros_args=[
            '-p', 'mode:=lockstep', '-p', 'world:=none', '-p', 'lockstep_timeout:=0.5'])

    hw = sim()
    ctl = launcher.run('delta_control', 'impedance_controller', ros_args=[
        '-p', 'state_decimation:=11'])
    states = _received(delta_node, ControllerState, topics.CONTROLLER_STATE,
                       topics.DIAGNOSTIC_QOS)
    samples = _received(delta_node, HardwareState, topics.HARDWARE_STATE, topics.LOOP_QOS)
    launcher.wait_for_graph(delta_node, 90.0, 'controller/state', [hw, ctl], received=[states])
    ops = OperatorNode(node=delta_node)
    for target in ('controller', 'hardware'):               # `delta arm`'s order
        ok, message = ops.set_mode(target, 1, 10.0)
        assert ok, message
    assert spin_until(delta_node, lambda: states[-1].state == ControllerState.STATE_ARMED
                      and samples and samples[-1].status & HardwareState.STATUS_ARMED, 20.0)
    # The new one must not count past the old one's last seq before this node hears it: a
    # loaded machine can take seconds to match the new publisher (seen: 58 samples old).
    assert spin_until(delta_node, lambda: samples[-1].seq > 8000, 60.0), samples[-1].seq
    assert hw.stop() == 0
    hw = sim()                                              # counts from 0 again
    n = len(samples)
    assert spin_until(delta_node, lambda: len(samples) > n + 400, 60.0), hw.output()
    assert spin_until(delta_node, lambda: states[-1].state == ControllerState.STATE_ERROR,
                      10.0), ctl.output()[-2000:]
    assert 'hardware sequence went back' in states[-1].message, states[-1].message
    after = samples[n - 1:]                                 # the old one's last may follow
    first = next((i for i in range(1, len(after)) if after[i].seq < after[i - 1].seq), None)
    assert first is not None, [m.seq for m in samples[max(0, n - 5):n + 5]]
    assert len(after) - first > 300
    assert not any(m.status & HardwareState.STATUS_ARMED for m in after[first:])
    ok, message = ops.set_mode('controller', 1, 10.0)
    assert not ok and 'error is latched' in message, message
    # reset, then arm: both drive again only on the operator's request.
    for target in ('hardware', 'controller'):
        assert ops.set_mode(target, 4, 10.0)[0]
    for target in ('controller', 'hardware'):
        ok, message = ops.set_mode(target, 1, 10.0)
        assert ok, message
    assert spin_until(delta_node, lambda: states[-1].state == ControllerState.STATE_ARMED
                      and samples[-1].status & HardwareState.STATUS_ARMED, 20.0)
    assert not samples[-1].status & HardwareState.STATUS_SAFE_STATE
