"""collision_supervisor in the graph: quiet while the robot holds, a finger hit is caught.

sim_hardware (realtime, world:=table, armed on start), impedance_controller and
collision_supervisor as processes. The controller is armed and holds; a finger is held
free (world/set_human_finger) 40 mm beside the gripper at its height; a trajectory moves
the gripper through it. The supervisor's collision/status must stay OK while it holds and
report the contact with its reason, the controller then following its 'retract'.
"""

import math
import shutil
from typing import Any

from harness import spin_until
import pytest

pytestmark = pytest.mark.ros

START = (0.0, 0.0, 0.45)
SURFACE = 0.55


def push_trajectory(distance: float, duration: float) -> Any:
    """Return a quintic rest-to-rest move of the gripper along +y from START."""
    from delta_msgs.msg import TaskTrajectory, TrajectoryPoint

    msg = TaskTrajectory(id='push')
    n = 101
    for i in range(n):
        t = duration * i / (n - 1)
        s = t / duration
        pos = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
        vel = (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / duration
        acc = (60 * s - 180 * s ** 2 + 120 * s ** 3) / duration ** 2
        pt = TrajectoryPoint()
        pt.time_from_start.sec, pt.time_from_start.nanosec = divmod(round(t * 1e9),
                                                                    1_000_000_000)
        pt.position.x, pt.position.y, pt.position.z = START[0], distance * pos, START[2]
        pt.velocity.y, pt.acceleration.y = distance * vel, distance * acc
        msg.points.append(pt)
    return msg


def test_supervisor_stays_quiet_holding_and_catches_a_finger(launcher: Any,
                                                              ros_node: Any) -> None:
    from diagnostic_msgs.msg import DiagnosticStatus

    from delta_bringup.ops import OperatorNode
    from delta_msgs.msg import ControllerState, TaskTrajectory
    from delta_msgs.srv import SetHumanFinger
    from delta_runtime import topics

    delta = shutil.which('delta')
    sim = launcher.spawn([delta, 'run', 'delta_hw', 'sim_hardware', '--ros-args', '-p',
                          'world:=table', '-p', 'arm_on_start:=true'], 'sim_hardware')
    ctl = launcher.spawn([delta, 'run', 'delta_control', 'impedance_controller'],
                         'impedance_controller')
    sup = launcher.spawn([delta, 'run', 'delta_control', 'collision_supervisor',
                          '--ros-args', '-p', f'board_z:={SURFACE}'], 'collision_supervisor')
    states: list[Any] = []
    status: list[Any] = []
    ros_node.create_subscription(ControllerState, '/delta/' + topics.CONTROLLER_STATE,
                                 states.append, topics.DIAGNOSTIC_QOS)
    ros_node.create_subscription(DiagnosticStatus, '/delta/collision/status', status.append,
                                 topics.LATCHED_QOS)
    verdicts: list[Any] = []   # the controller's word on each trajectory and gains message
    ros_node.create_subscription(DiagnosticStatus, '/delta/' + topics.GAINS_STATUS,
                                 verdicts.append, topics.STATUS_QOS)
    traj_pub = ros_node.create_publisher(TaskTrajectory, '/delta/' + topics.TRAJECTORY,
                                         topics.COMMAND_QOS)
    finger = ros_node.create_client(SetHumanFinger, '/delta/world/set_human_finger')
    launcher.wait_for_graph(ros_node, 90.0,
                            'controller/state, collision/status, trajectory, set_human_finger',
                            [sim, ctl, sup], received=[states, status], publishers=[traj_pub],
                            clients=[finger])
    ok, message = OperatorNode('/delta', node=ros_node).set_mode('controller', 1, 10.0)
    assert ok, message
    assert spin_until(ros_node, lambda: states[-1].state == ControllerState.STATE_ARMED, 10.0)
    # Holding for 2 s of samples: no alarm.
    spin_until(ros_node, lambda: False, 2.0)
    assert status[-1].level == DiagnosticStatus.OK, status[-1].message
    seen = {kv.key: kv.value for kv in status[-1].values}
    print(f'holding: {seen}')
    # A finger held free across the path, at the gripper's height, 40 mm ahead.
    req = SetHumanFinger.Request(operation=SetHumanFinger.Request.PLACE, x=0.0, y=0.04,
                                 axis='x', height=SURFACE - START[2] - 0.007)
    future = finger.call_async(req)
    assert spin_until(ros_node, future.done, 10.0)
    assert future.result().success, future.result().message
    traj_pub.publish(push_trajectory(0.08, 0.4))
    assert spin_until(ros_node, lambda: status[-1].level == DiagnosticStatus.ERROR, 20.0), (
        'no collision reported')
    assert 'unexpected contact away from the board' in status[-1].message
    values = {kv.key: kv.value for kv in status[-1].values}
    fy = float(values['force_n'].split()[1])
    assert fy < -8.0                                # the finger pushes the gripper back (-y)
    assert spin_until(ros_node, lambda: states[-1].trajectory_id == 'retract', 5.0), [
        v.message for v in verdicts[-4:]]
    future = finger.call_async(SetHumanFinger.Request(operation=SetHumanFinger.Request.QUERY))
    assert spin_until(ros_node, future.done, 10.0)
    peak = future.result().peak_force
    assert peak > 8.0 and math.isfinite(peak)
    print(f'collision: {status[-1].message}; finger peak {peak:.1f} N')
    assert sim.alive() and ctl.alive() and sup.alive()
