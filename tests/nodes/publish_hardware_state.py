"""Publish a HardwareState with known field values at 200 Hz (for the cross-process test)."""

import sys

from rclpy.node import Node

from delta_msgs.msg import HardwareState
from delta_runtime import topics
from delta_runtime.node_main import run_node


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


def publisher() -> Node:
    """Return the node publishing reference_state(0), (1), ... every 5 ms."""
    node = Node('hardware_state_publisher', namespace=topics.NAMESPACE)
    pub = node.create_publisher(HardwareState, topics.HARDWARE_STATE, topics.LOOP_QOS)
    count = [0]

    def tick() -> None:
        pub.publish(reference_state(count[0]))
        count[0] += 1

    node.create_timer(0.005, tick)
    return node


if __name__ == '__main__':
    sys.exit(run_node(publisher, sys.argv))
