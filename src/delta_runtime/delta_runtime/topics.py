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

#: The 1.1 kHz loop (hardware/state, hardware/command): newest sample only, never queue.
#: A late sample is worthless to a controller; best effort avoids retransmission stalls.
LOOP_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)

#: Diagnostics at the loop rate (controller/state): lossy is fine, a few may queue.
DIAGNOSTIC_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=5,
    reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE)

#: Commands that must not be lost (gains, trajectories): reliable but volatile, so a
#: controller that starts later never executes an old motion.
COMMAND_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=5,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)

#: Configuration that a late joiner needs (gain_schedule): reliable and latched.
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: Status and slow state (world/state, gains/status, joint_states): reliable, a short queue.
STATUS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
