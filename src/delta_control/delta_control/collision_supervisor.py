"""collision_supervisor node: the collision supervisor on hardware/state (docs/finger_safety.md).

Thin: every hardware/state sample (the servo board's rate) goes, with its forward
kinematics, to delta_control.collision.CollisionSupervisor's force observer. On a
collision it reacts once through the controller's existing inputs: soft gains (gains,
ramp 0), a retreat along the observed force that replaces the trajectory (trajectory,
id 'retract'), the fingers opened (gripper/command), and the reason on collision/status
(latched, level ERROR) for whoever pauses the game (chess_planner does). It stays
latched until restarted; until then it publishes OK each second with the samples seen,
the gaps, and the largest observed force away from and near the board.
The pads' width rule needs the expected piece, which the graph does not publish: the node
uses the force observer only. It is outside the controller's per-sample path.
"""

from __future__ import annotations

import sys
from typing import Any, Optional

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
import numpy as np
from rclpy.node import Node

from delta_control import fast
from delta_control import kinematics as kin
from delta_control.collision import CollisionSupervisor, SupervisorConfig
from delta_control.errors import DeltaControlError
from delta_control.model import DeltaParams
from delta_msgs.msg import (
    GripperCommand,
    HardwareState,
    ImpedanceGains,
    TaskTrajectory,
    TrajectoryPoint,
)
from delta_runtime import topics
from delta_runtime.node_main import run_node
from delta_runtime.ros_params import declare, ParamSpec

_D = SupervisorConfig()

PARAMS = [
    ParamSpec('travel_threshold', _D.travel_threshold, 'observed force on the gripper that '
              'is a collision away from the board, N', 0.5, 200.0, read_only=True),
    ParamSpec('contact_threshold', _D.contact_threshold, 'the same in the contact zone near '
              'the board, where a carried piece meets it, N', 0.5, 500.0, read_only=True),
    ParamSpec('contact_zone', _D.contact_zone, 'fingertip height above the board below which '
              'a contact is expected, m', 0.0001, 0.1, read_only=True),
    ParamSpec('board_z', _D.board_z, 'board surface in delta_base, m (z down)', 0.2, 0.8,
              read_only=True),
    ParamSpec('bandwidth', _D.bandwidth, 'force observer low-pass bandwidth, rad/s', 10.0,
              5000.0, read_only=True),
    ParamSpec('sample_period', _D.sample_period, 'hardware sample period, s', 1e-4, 0.1,
              read_only=True),
    ParamSpec('retract_distance', _D.retract_distance, 'retreat along the observed force, m',
              0.001, 0.05, read_only=True),
    ParamSpec('retract_time', _D.retract_time, 'time of the retreat, s', 0.01, 1.0,
              read_only=True),
    ParamSpec('soft_kp', _D.soft_kp, 'position gain after a collision, 1/s^2', 1.0, 10000.0,
              read_only=True),
    ParamSpec('soft_kv', _D.soft_kv, 'velocity gain after a collision, 1/s', 1.0, 400.0,
              read_only=True),
    ParamSpec('open_width', 0.03, 'finger opening commanded after a collision, m', 0.0,
              0.05, read_only=True),
]


class CollisionSupervisorNode(Node):
    """Observer on hardware/state, one reaction through gains, trajectory and gripper."""

    def __init__(self) -> None:
        super().__init__('collision_supervisor', namespace='delta')
        p = declare(self, PARAMS)
        self.params = DeltaParams()
        cfg = SupervisorConfig(
            sample_period=p['sample_period'], bandwidth=p['bandwidth'],
            travel_threshold=p['travel_threshold'], contact_threshold=p['contact_threshold'],
            contact_zone=p['contact_zone'], board_z=p['board_z'],
            retract_distance=p['retract_distance'], retract_time=p['retract_time'],
            soft_kp=p['soft_kp'], soft_kv=p['soft_kv'])
        self.supervisor = CollisionSupervisor(cfg, self.params)
        self.open_width = float(p['open_width'])
        self._x: Optional[np.ndarray] = None
        self._gains = self.create_publisher(ImpedanceGains, topics.GAINS, topics.COMMAND_QOS)
        self._traj = self.create_publisher(TaskTrajectory, topics.TRAJECTORY,
                                           topics.COMMAND_QOS)
        self._gripper = self.create_publisher(GripperCommand, topics.GRIPPER_COMMAND,
                                              topics.COMMAND_QOS)
        self._status = self.create_publisher(DiagnosticStatus, topics.COLLISION_STATUS,
                                             topics.LATCHED_QOS)
        self.create_subscription(HardwareState, topics.HARDWARE_STATE, self._on_state,
                                 topics.LOOP_QOS)
        self.samples = 0
        self._publish_status(DiagnosticStatus.OK, 'watching: no collision', {})
        self.create_timer(1.0, self._report)
        self.get_logger().info(
            f'watching hardware/state: a collision is a force over {cfg.travel_threshold:g} N '
            f'away from the board, {cfg.contact_threshold:g} N within '
            f'{cfg.contact_zone * 1e3:g} mm of it (board_z {cfg.board_z:g} m)')

    def _on_state(self, msg: HardwareState) -> None:
        if self.supervisor.event is not None:
            return
        y = np.asarray(msg.servo_angle, dtype=np.float64)
        try:
            q, _ = fast.forward_kinematics(y, self.params, self._x)
        except (DeltaControlError, ValueError, np.linalg.LinAlgError):
            self._x = None
            return
        self._x = kin.split_xy(q)[0]             # the next sample's starting guess
        z = kin.end_effector_position(q, self.params)
        t = msg.stamp.sec + 1e-9 * msg.stamp.nanosec
        self.samples += 1
        ev = self.supervisor.update(int(msg.seq), t, q, z, msg.servo_velocity,
                                    msg.servo_torque, (0.0, 0.0), float(msg.finger_position))
        if ev is None:
            return
        self._react(z)

    def _report(self) -> None:
        """Publish OK with what it has seen so far (until a collision latches ERROR)."""
        sv = self.supervisor
        if sv.event is None:
            self._publish_status(DiagnosticStatus.OK, 'watching: no collision', {
                'samples': str(self.samples), 'gaps': str(sv.gaps),
                'peak_away_n': f'{sv.peak:.3f}', 'peak_zone_n': f'{sv.peak_zone:.3f}'})

    def _react(self, z: np.ndarray) -> None:
        ev = self.supervisor.event
        assert ev is not None
        cfg = self.supervisor.config
        self._gains.publish(ImpedanceGains(kp=[cfg.soft_kp] * 3, kv=[cfg.soft_kv] * 3,
                                           k_star=0.0, ramp_time=0.0))
        t, r, rd, rdd = self.supervisor.retract_track(z)
        msg = TaskTrajectory(id='retract')
        for i in range(len(t)):
            pt = TrajectoryPoint()
            ns = int(round(t[i] * 1e9))
            pt.time_from_start.sec, pt.time_from_start.nanosec = divmod(ns, 1_000_000_000)
            pt.position.x, pt.position.y, pt.position.z = (float(v) for v in r[i])
            pt.velocity.x, pt.velocity.y, pt.velocity.z = (float(v) for v in rd[i])
            pt.acceleration.x, pt.acceleration.y, pt.acceleration.z = (float(v) for v in rdd[i])
            msg.points.append(pt)
        self._traj.publish(msg)
        self._gripper.publish(GripperCommand(mode=GripperCommand.OPEN, target=self.open_width,
                                             speed=0.05))
        self._publish_status(DiagnosticStatus.ERROR, ev.reason,
                             {'seq': str(ev.seq), 'source': ev.source,
                              'force_n': ' '.join(f'{v:.2f}' for v in ev.force)})
        self.get_logger().error(f'collision at sample {ev.seq}: {ev.reason}; retracting')

    def _publish_status(self, level: Any, message: str, values: dict[str, str]) -> None:
        self._status.publish(DiagnosticStatus(
            level=level, name=f'{self.get_fully_qualified_name()}/collision', message=message,
            hardware_id='delta', values=[KeyValue(key=k, value=v) for k, v in values.items()]))


def main(args: Optional[list[str]] = None) -> None:
    """Run the supervisor until SIGINT/SIGTERM."""
    sys.exit(run_node(CollisionSupervisorNode, args))


if __name__ == '__main__':
    main(sys.argv)
