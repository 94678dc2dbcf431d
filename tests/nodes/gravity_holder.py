"""Answer every hardware sample with gravity compensation only (issue: the hold test node).

Usage: gravity_holder.py [nan_phase] [overlimit_phase] [silent_phase]
Each argument is a phase in 0..PERIOD-1 (or -1 for never): every sample whose seq modulo
PERIOD (1000) equals the phase is answered with a NaN torque, or with 20 N m, and from the
silent phase on, SILENT (100) samples go unanswered. Periodic faults let a test check the
first one after its own subscription has matched, however long discovery took. Prints
'ready' once its subscription exists.
"""

import sys

import numpy as np
from rclpy.node import Node

from delta_control import kinematics as kin
from delta_control.control import gravity_compensation
from delta_control.model import DeltaParams
from delta_msgs.msg import HardwareCommand, HardwareState
from delta_runtime import topics
from delta_runtime.node_main import run_node

PERIOD = 1000
SILENT = 100


def holder(nan_at: int, over_at: int, silent_from: int) -> Node:
    """Return the node answering each hardware sample (phases as in the usage above)."""
    node = Node('gravity_holder', namespace=topics.NAMESPACE)
    params = DeltaParams()
    q_prev = [kin.inverse_kinematics(kin.HOME_POSITION, params)]
    pub = node.create_publisher(HardwareCommand, topics.HARDWARE_COMMAND, topics.LOOP_QOS)
    cmd = HardwareCommand()

    def on_state(msg: HardwareState) -> None:
        phase = msg.seq % PERIOD
        if silent_from >= 0 and silent_from <= phase < silent_from + SILENT:
            return
        q, _ = kin.forward_kinematics(np.asarray(msg.servo_angle), params,
                                      q_prev[0][kin.X_INDEX])
        q_prev[0] = q
        tau = gravity_compensation(q, params)
        if phase == nan_at:
            tau = np.array([float('nan'), 0.0, 0.0])
        elif phase == over_at:
            tau = np.array([20.0, -20.0, 0.0])
        cmd.seq = msg.seq
        cmd.stamp = msg.stamp
        cmd.servo_torque = tau
        pub.publish(cmd)

    node.create_subscription(HardwareState, topics.HARDWARE_STATE, on_state, topics.LOOP_QOS)
    return node


def main() -> int:
    nan_at, over_at, silent_from = (int(a) for a in (sys.argv[1:4] + ['-1'] * 3)[:3])
    return run_node(lambda: holder(nan_at, over_at, silent_from),
                    start=lambda node: print('ready', flush=True))


if __name__ == '__main__':
    sys.exit(main())
