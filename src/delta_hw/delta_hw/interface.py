"""The ROS interface every hardware node offers (sim_hardware and hardware_bridge alike).

Both nodes build their endpoints here, so their topic names, types and QoS are the same
by construction; a graph test checks it from outside too.

The two loop messages also have fixed CDR layouts (delta_runtime.rt.STATE_DTYPE and
COMMAND_DTYPE): :func:`pack_state` and :func:`command_from_cdr` convert a board sample and
a command to and from those bytes directly, for a node whose loop goes through rcl in C
(sim_hardware), with the same values as :func:`fill_state` and :func:`to_command`.
"""

import struct
from typing import Any, Callable, Optional

from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.subscription import Subscription

from delta_hw import plant
from delta_msgs.msg import HardwareCommand, HardwareState
from delta_msgs.srv import SetMode
from delta_runtime import rt, topics
from delta_runtime.hot_path import OutsideExecutor


def create_hardware_endpoints(
        node: Node, on_set_mode: Callable[[int], tuple[bool, str]]
) -> tuple[Publisher, Subscription]:
    """Create hardware/state, hardware/command and hardware/set_mode.

    Return the state publisher and the command subscription. Nobody in Python serves the
    subscription: it is created in a callback group the executor never runs, and the
    caller takes its messages through delta_runtime.rt.Channel. The endpoints (names,
    types, QoS) are those of any rclpy node's.
    """
    state_pub = node.create_publisher(HardwareState, topics.HARDWARE_STATE, topics.LOOP_QOS)
    command_sub = node.create_subscription(
        HardwareCommand, topics.HARDWARE_COMMAND, _never_called, topics.LOOP_QOS,
        callback_group=OutsideExecutor())

    def serve(request: SetMode.Request, response: SetMode.Response) -> SetMode.Response:
        response.success, response.message = on_set_mode(int(request.command))
        # rclpy pins a severity to each logging call site: one call per level.
        if response.success:
            node.get_logger().info(f'set_mode {request.command}: {response.message}')
        else:
            node.get_logger().warning(f'set_mode {request.command}: {response.message}')
        return response

    node.create_service(SetMode, topics.HARDWARE_MODE, serve)
    return state_pub, command_sub


def _never_called(msg: HardwareCommand) -> None:
    """Stand in for the callback of a subscription whose messages C takes."""


def apply_mode(board: 'plant.SimulatedServoBoard', command: int) -> tuple[bool, str]:
    """Carry out a SetMode command on a servo board (simulated or emulated)."""
    actions = {SetMode.Request.ARM: board.arm, SetMode.Request.DISARM: board.disarm,
               SetMode.Request.ESTOP: board.estop, SetMode.Request.RESET: board.reset}
    if command not in actions:
        return False, f'unknown set_mode command {command} (1 arm, 2 disarm, 3 estop, 4 reset)'
    return actions[command]()


def fill_state(msg: HardwareState, sample: 'plant.Sample') -> HardwareState:
    """Copy a board sample into a (reused) HardwareState message."""
    msg.seq = sample.seq
    ns = round(sample.t * 1e9)
    msg.stamp.sec, msg.stamp.nanosec = divmod(ns, 1_000_000_000)
    msg.servo_angle = sample.y
    msg.servo_velocity = sample.y_dot
    msg.servo_torque = sample.torque
    msg.finger_position = float(sample.finger_position)
    msg.finger_velocity = float(sample.finger_velocity)
    msg.tactile_force = sample.tactile_force
    msg.status = int(sample.status)
    msg.missed_commands = int(sample.missed_commands)
    return msg


def to_command(msg: HardwareCommand) -> 'plant.Command':
    """Convert a HardwareCommand message to the board's command value."""
    return plant.Command(int(msg.seq), (float(msg.servo_torque[0]), float(msg.servo_torque[1]),
                                        float(msg.servo_torque[2])),
                         float(msg.finger_velocity), int(msg.flags))


#: delta_msgs/HardwareState as CDR (delta_runtime.rt.STATE_DTYPE): header, seq, stamp,
#: angle[3], velocity[3], torque[3], finger position and velocity, tactile[2], status,
#: missed commands.
STATE_CDR = rt.STATE_STRUCT

#: delta_msgs/HardwareCommand as CDR (delta_runtime.rt.COMMAND_DTYPE): the first two
#: bytes of the encapsulation header (0x00 0x01: little-endian plain CDR), seq, (stamp
#: skipped), torque[3], finger velocity, flags.
COMMAND_CDR = struct.Struct('<H2xQ8x3ddI')

_CDR_LE_ID = 0x0100
"""The header's representation identifier 0x00 0x01 read as a little-endian uint16."""

assert STATE_CDR.size == rt.STATE_DTYPE.itemsize
assert COMMAND_CDR.size == rt.COMMAND_DTYPE.itemsize


def pack_state(buffer: Any, sample: 'plant.Sample') -> None:
    """Write a board sample as HardwareState CDR into `buffer` (the bytes of fill_state)."""
    ns = round(sample.t * 1e9)
    sec, nanosec = divmod(ns, 1_000_000_000)
    y0, y1, y2 = sample.y.tolist()
    v0, v1, v2 = sample.y_dot.tolist()
    t0, t1, t2 = sample.torque.tolist()
    f0, f1 = sample.tactile_force.tolist()
    STATE_CDR.pack_into(buffer, 0, rt.CDR_LE, sample.seq, sec, nanosec, y0, y1, y2, v0, v1,
                        v2, t0, t1, t2, float(sample.finger_position),
                        float(sample.finger_velocity), f0, f1, int(sample.status),
                        int(sample.missed_commands))


def command_from_cdr(buffer: Any) -> Optional['plant.Command']:
    """Decode HardwareCommand CDR into the value to_command gives for the same message.

    Every value passes unchanged (NaN, infinities, any seq or flags: the board's safety
    decides on them); None only when the bytes are not little-endian plain CDR.
    """
    ident, seq, t0, t1, t2, finger, flags = COMMAND_CDR.unpack_from(buffer)
    if ident != _CDR_LE_ID:
        return None
    return plant.Command(seq, (t0, t1, t2), finger, flags)
