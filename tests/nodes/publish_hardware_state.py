"""Publish a HardwareState with known field values at 200 Hz (for the cross-process test)."""

import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from delta_msgs.msg import HardwareState
from delta_runtime import topics


def reference_state(seq: int) -> HardwareState:
    """Return the message for sequence number seq: every field set, from seq."""
    m = HardwareState()
    m.seq = seq
    m.stamp.sec = 1000 + seq // 1100
    m.stamp.nanosec = (seq % 1100) * 909091
    m.servo_angle = [0.49175 + 1e-6 * seq, -0.25, 1.0 / 3.0]
    m.servo_velocity = [1.5, -2.5e-9, 5.0]
    m.servo_torque = [-1.1001, 7.2, -7.2]
    m.finger_position = 0.0314
    m.finger_velocity = -0.002
    m.tactile_force = [0.125, 3.75]
    m.status = HardwareState.STATUS_ARMED | HardwareState.STATUS_SIMULATED
    m.missed_commands = 7 + seq
    return m


def main() -> None:
    rclpy.init(args=sys.argv)
    node = Node('hardware_state_publisher', namespace=topics.NAMESPACE)
    pub = node.create_publisher(HardwareState, topics.HARDWARE_STATE, topics.LOOP_QOS)
    count = [0]

    def tick() -> None:
        pub.publish(reference_state(count[0]))
        count[0] += 1

    node.create_timer(0.005, tick)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
