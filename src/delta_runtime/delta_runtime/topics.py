"""Topic, service and action names of the graph and the QoS profiles that go with them."""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: Default namespace of every node of the graph (override with --ros-args -r __ns:=/other).
NAMESPACE = 'delta'

# Names relative to the node's namespace.
HARDWARE_STATE = 'hardware/state'
HARDWARE_COMMAND = 'hardware/command'
HARDWARE_MODE = 'hardware/set_mode'
WORLD_STATE = 'world/state'
WORLD_SET_OBJECT = 'world/set_object'
WORLD_SET_HUMAN_FINGER = 'world/set_human_finger'
COLLISION_STATUS = 'collision/status'
GAINS = 'gains'
GAIN_SCHEDULE = 'gain_schedule'
GAINS_STATUS = 'gains/status'
TRAJECTORY = 'trajectory'
GRIPPER_COMMAND = 'gripper/command'
CONTROLLER_STATE = 'controller/state'
CONTROLLER_MODE = 'controller/set_mode'
JOINT_STATES = 'joint_states'
EXECUTE_PATH = 'execute_path'
HOME = 'home'


def qos(depth: int, reliable: bool, latched: bool = False) -> QoSProfile:
    """Return a KEEP_LAST profile of depth: reliable or best effort, latched or volatile."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


#: The 1.1 kHz loop (hardware/state, hardware/command): newest sample only, never queue.
#: A late sample is worthless to a controller; best effort avoids retransmission stalls.
LOOP_QOS = qos(1, reliable=False)

#: Diagnostics at the loop rate (controller/state): lossy is fine, a few may queue.
DIAGNOSTIC_QOS = qos(5, reliable=False)

#: Commands that must not be lost (gains, trajectories): reliable but volatile, so a
#: controller that starts later never executes an old motion.
COMMAND_QOS = qos(5, reliable=True)

#: Configuration that a late joiner needs (gain_schedule): reliable and latched.
LATCHED_QOS = qos(1, reliable=True, latched=True)

#: Status and slow state (world/state, gains/status, joint_states): reliable, a short queue.
STATUS_QOS = qos(10, reliable=True)
