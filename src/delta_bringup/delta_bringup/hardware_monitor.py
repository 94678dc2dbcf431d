"""hardware_monitor: rate, sequence gaps and status of /delta/hardware/state, once a second.

The stand-in for `ros2 topic hz` + `ros2 topic echo` on machines without ros2cli: it
reports samples per second of hardware time and of wall time, gaps in the sequence
numbers, the missed-command count and every change of the status flags.
"""

import sys
import time
from typing import Optional

from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor
from rclpy.node import Node

from delta_msgs.msg import HardwareState
from delta_runtime import topics
from delta_runtime.node_main import run_node

_FLAGS = [(HardwareState.STATUS_ARMED, 'armed'), (HardwareState.STATUS_ESTOP, 'estop'),
          (HardwareState.STATUS_SAFE_STATE, 'safe'), (HardwareState.STATUS_FAULT, 'fault'),
          (HardwareState.STATUS_CLAMPED, 'clamped'), (HardwareState.STATUS_STALE, 'stale'),
          (HardwareState.STATUS_BAD_COMMAND, 'bad_command'),
          (HardwareState.STATUS_SIMULATED, 'simulated')]


def status_text(status: int) -> str:
    """Name the set STATUS_* flags of a HardwareState, e.g. 'armed|simulated'."""
    names = [name for bit, name in _FLAGS if status & bit]
    return '|'.join(names) if names else 'none'


class HardwareMonitor(Node):
    """Subscribes to the hardware sample and logs a one-line report per period."""

    def __init__(self) -> None:
        super().__init__('hardware_monitor', namespace=topics.NAMESPACE)
        self.declare_parameter(
            'period', 1.0, ParameterDescriptor(
                description='wall-clock report period, s',
                floating_point_range=[FloatingPointRange(from_value=0.1, to_value=60.0)],
                read_only=True))
        period = float(self.get_parameter('period').value)
        self._count = 0
        self._gaps = 0
        self._last_seq: Optional[int] = None
        self._last_status: Optional[int] = None
        self._first_stamp: Optional[float] = None
        self._last_stamp = 0.0
        self._t_wall = time.monotonic()
        self._last_msg: Optional[HardwareState] = None
        self.create_subscription(HardwareState, topics.HARDWARE_STATE, self._on_state,
                                 topics.LOOP_QOS)
        self.create_timer(period, self._report)

    def _on_state(self, msg: HardwareState) -> None:
        if self._last_seq is not None and msg.seq > self._last_seq + 1:
            self._gaps += msg.seq - self._last_seq - 1
        self._last_seq = msg.seq
        stamp = msg.stamp.sec + 1e-9 * msg.stamp.nanosec
        if self._first_stamp is None:
            self._first_stamp = stamp
        self._last_stamp = stamp
        self._count += 1
        if msg.status != self._last_status:
            self.get_logger().info(f'status {status_text(msg.status)} at seq {msg.seq}')
            self._last_status = msg.status
        self._last_msg = msg

    def _report(self) -> None:
        now = time.monotonic()
        wall = now - self._t_wall
        if self._count == 0 or self._last_msg is None:
            name = self.resolve_topic_name(topics.HARDWARE_STATE)
            self.get_logger().info(f'no samples on {name}')
        else:
            m = self._last_msg
            self.get_logger().info(
                f'{self._count / wall:7.1f} samples/s wall, seq {m.seq}, gaps {self._gaps}, '
                f'missed commands {m.missed_commands}, y = '
                f'({m.servo_angle[0]:+.5f}, {m.servo_angle[1]:+.5f}, {m.servo_angle[2]:+.5f}) rad')
        self._count = 0
        self._t_wall = now


def main(args: Optional[list[str]] = None) -> None:
    """Run the monitor until SIGINT/SIGTERM."""
    sys.exit(run_node(HardwareMonitor, args))


if __name__ == '__main__':
    main(sys.argv)
