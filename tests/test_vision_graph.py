"""sim_camera and realsense_camera as processes: topics, messages, parameters, the chess world."""

import dataclasses
import shutil
import time
from typing import Any

import chess
from harness import spin_until
import numpy as np
import pytest

from delta_chess.board import BoardGeometry

pytestmark = pytest.mark.ros

NS = '/delta/camera'
COLOR = f'{NS}/color/image_raw'
INFO = f'{NS}/color/camera_info'
DEPTH = f'{NS}/aligned_depth_to_color/image_raw'
DEPTH_INFO = f'{NS}/aligned_depth_to_color/camera_info'
QUIET = ['-p', 'noise_sigma:=0.0', '-p', 'blur_sigma:=0.0', '-p', 'depth_rms_at_1m:=0.0']
"""No pixel noise, no blur, no depth noise: frames the test can render again exactly."""


class Frames:
    """The camera messages the test node received."""

    def __init__(self, node: Any) -> None:
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import CameraInfo, Image

        self.color: list[Any] = []
        self.depth: list[Any] = []
        self.info: list[Any] = []
        self.depth_info: list[Any] = []
        q = qos_profile_sensor_data
        node.create_subscription(Image, COLOR, self.color.append, q)
        node.create_subscription(Image, DEPTH, self.depth.append, q)
        node.create_subscription(CameraInfo, INFO, self.info.append, q)
        node.create_subscription(CameraInfo, DEPTH_INFO, self.depth_info.append, q)

    def ready(self) -> bool:
        return bool(self.color and self.depth and self.info and self.depth_info)


def stamp_ns(stamp: Any) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def rgb(msg: Any) -> np.ndarray:
    assert msg.encoding == 'rgb8' and msg.step == 3 * msg.width
    return np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.width, 3)


def depth_mm(msg: Any) -> np.ndarray:
    assert msg.encoding == '16UC1' and msg.step == 2 * msg.width and msg.is_bigendian == 0
    return np.frombuffer(bytes(msg.data), '<u2').reshape(msg.height, msg.width)


def world_msg(sec: int, pieces: list[tuple[str, int, tuple[float, float, float], bool]],
              surface_z: float) -> Any:
    from delta_msgs.msg import WorldObject, WorldState

    msg = WorldState()
    msg.stamp.sec = sec
    msg.surface_z = surface_z
    for k, (ptype, color, (x, y, z), lying) in enumerate(pieces):
        o = WorldObject(name=f'p{k}', kind=WorldObject.KIND_CYLINDER, piece_type=ptype,
                        color=color, lying=lying)
        o.position.x, o.position.y, o.position.z = x, y, z
        o.axis.x, o.axis.y, o.axis.z = (1.0, 0.0, 0.0) if lying else (0.0, 0.0, -1.0)
        msg.objects.append(o)
    return msg


def set_parameter(node: Any, name: str, value: Any) -> Any:
    """Set one parameter of sim_camera; return the SetParametersResult."""
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    client = node.create_client(SetParameters, '/delta/sim_camera/set_parameters')
    assert client.wait_for_service(timeout_sec=10.0), 'no sim_camera/set_parameters'
    request = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
    future = client.call_async(request)
    assert spin_until(node, future.done, 10.0)
    node.destroy_client(client)
    return future.result().results[0]


def test_sim_camera_renders_the_published_world_and_takes_its_parameters(
        launcher: Any, ros_node: Any) -> None:
    from sensor_msgs.msg import JointState

    from delta_control.kinematics import inverse_kinematics
    from delta_control.model import DeltaParams
    from delta_msgs.msg import WorldObject, WorldState
    from delta_runtime import topics
    from delta_vision import render as vr
    from delta_vision import sim_camera_core as core

    g = BoardGeometry()
    king = g.piece(chess.KING)
    pawn = g.piece(chess.PAWN)
    e4 = g.square_xy('e4')
    pieces = [('king', WorldObject.COLOR_WHITE, (*e4, g.surface_z - king.height / 2), False),
              ('pawn', WorldObject.COLOR_BLACK,
               (*g.square_xy('c6'), g.surface_z - pawn.diameter / 2), True)]
    world_pub = ros_node.create_publisher(WorldState, '/delta/world/state', topics.STATUS_QOS)
    joint_pub = ros_node.create_publisher(JointState, '/delta/joint_states', topics.STATUS_QOS)
    q = inverse_kinematics(np.asarray(g.home), DeltaParams())
    joints = JointState(name=[f'q{a}{j}' for a in (1, 2, 3) for j in (1, 2, 3)],
                        position=[float(v) for v in q])
    frames = Frames(ros_node)
    cam = launcher.run('delta_vision', 'sim_camera', ros_args=['-p', 'rate:=10.0', *QUIET])
    sent: dict[int, Any] = {}
    sec = [100]

    def publish() -> None:
        joint_pub.publish(joints)
        msg = world_msg(sec[0], pieces, g.surface_z)
        sent[stamp_ns(msg.stamp)] = msg
        world_pub.publish(msg)
        sec[0] += 1

    ros_node.create_timer(0.1, publish)
    launcher.wait_for(lambda: spin_until(ros_node, frames.ready, 0.2), 60.0,
                      'the camera topics', [cam])
    # frames of a world state that came after the joints: the robot is drawn
    assert spin_until(ros_node, lambda: len(frames.color) >= 3, 20.0)
    color, depth, info = frames.color[-1], frames.depth[-1], frames.info[-1]
    assert color.header.frame_id == depth.header.frame_id == 'camera_color_optical_frame'
    assert (color.width, color.height) == (640, 480) == (info.width, info.height)
    assert stamp_ns(color.header.stamp) in sent, 'stamped with a world state it was given'
    stamps = [stamp_ns(m.header.stamp) for m in frames.color]
    assert stamps == sorted(set(stamps)), 'one frame per world state, in order'
    assert info.distortion_model == 'plumb_bob' and list(info.d) == [0.0] * 5
    assert list(info.k) == [615.0, 0.0, 320.0, 0.0, 615.0, 240.0, 0.0, 0.0, 1.0]
    assert list(info.p) == [615.0, 0.0, 320.0, 0.0, 0.0, 615.0, 240.0, 0.0, 0.0, 0.0, 1.0,
                            0.0]
    assert list(frames.depth_info[-1].k) == list(info.k)
    depth_of = {stamp_ns(m.header.stamp): m for m in frames.depth}
    depth = depth_of.get(stamp_ns(color.header.stamp), depth)

    # the image is the renderer's picture of that world (no noise: pixel for pixel)
    world = sent[stamp_ns(color.header.stamp)]
    scene = vr.Scene(geometry=g, joints=tuple(float(v) for v in q), pieces=core.pieces_from_world(
        core.WorldPiece(o.piece_type, o.color, (o.position.x, o.position.y, o.position.z),
                        o.lying, (o.axis.x, o.axis.y, o.axis.z)) for o in world.objects))
    quiet = dataclasses.replace(vr.SensorModel(), noise_sigma=0.0, blur_sigma=0.0,
                                depth_rms_at_1m=0.0)
    local = vr.render(scene, sensor=quiet)
    got = rgb(color)
    assert np.abs(got.astype(int) - local.color).max() <= 1
    assert local.robot_pixels > 1000                # the joints reached the camera
    d = depth_mm(depth)
    top = vr.DEFAULT_MOUNT.to_camera([(*e4, g.surface_z - king.height)])[0, 2]
    u, v = vr.DEFAULT_MOUNT.project([(*e4, g.surface_z - king.height)])[0]
    patch = d[int(v) - 2:int(v) + 3, int(u) - 2:int(u) + 3].astype(float)
    patch[patch == 0] = np.inf            # the top's edges may have lost their depth
    assert abs(patch.min() - 1000 * top) <= 3, 'the king on e4'
    u, v = local.squares_px['a3']
    board = vr.DEFAULT_MOUNT.to_camera([(*g.square_xy('a3'), g.surface_z)])[0, 2]
    assert abs(int(d[int(round(v)), int(round(u))]) - 1000 * board) <= 1, 'the empty a3'

    # compressed frames at a reduced rate of world time (off by default)
    import cv2
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CompressedImage

    jpegs: list[Any] = []
    ros_node.create_subscription(CompressedImage, f'{COLOR}/compressed', jpegs.append,
                                 qos_profile_sensor_data)
    spin_until(ros_node, lambda: False, 0.5)
    assert not jpegs
    result = set_parameter(ros_node, 'compressed_rate', 0.5)    # every 2 s of world time
    assert result.successful, result.reason
    assert spin_until(ros_node, lambda: len(jpegs) >= 3, 20.0), 'no compressed frames'
    js = [stamp_ns(m.header.stamp) for m in jpegs]
    assert all(b - a >= 2_000_000_000 for a, b in zip(js, js[1:])), js
    colors = {stamp_ns(m.header.stamp): m for m in frames.color}
    same = [m for m in jpegs if stamp_ns(m.header.stamp) in colors]
    assert same and same[0].format == 'rgb8; jpeg compressed bgr8'
    decoded = cv2.imdecode(np.frombuffer(bytes(same[0].data), np.uint8), cv2.IMREAD_COLOR)
    raw = rgb(colors[stamp_ns(same[0].header.stamp)])[:, :, ::-1]
    assert decoded.shape == raw.shape
    assert np.abs(decoded.astype(float) - raw).mean() < 3.0
    assert set_parameter(ros_node, 'compressed_rate', 0.0).successful

    # parameters: outside a range or an impossible mount is refused with the reason ...
    result = set_parameter(ros_node, 'light_level', 9.0)
    assert not result.successful and result.reason
    result = set_parameter(ros_node, 'mount_image_up', list(np.subtract(
        vr.MOUNT_TARGET, vr.MOUNT_POSITION)))
    assert not result.successful and 'parallel' in result.reason
    result = set_parameter(ros_node, 'texture', 'marble')
    assert not result.successful and 'texture' in result.reason
    # ... one that is accepted shows in the next frames
    before = got[local.labels == vr.BACKGROUND].mean()
    result = set_parameter(ros_node, 'light_level', 0.5)
    assert result.successful, result.reason
    n = len(frames.color)
    assert spin_until(ros_node, lambda: len(frames.color) >= n + 3, 20.0)
    after = rgb(frames.color[-1])[local.labels == vr.BACKGROUND].mean()
    assert 0.45 < after / before < 0.55, (before, after)
    result = set_parameter(ros_node, 'rate', 2.0)
    assert result.successful, result.reason
    n = len(frames.color)
    t0 = time.monotonic()
    spin_until(ros_node, lambda: False, 3.0)
    rate = (len(frames.color) - n) / (time.monotonic() - t0)
    assert rate < 3.5, f'{rate:.1f} frames/s after rate:=2'
    assert cam.alive()
    assert cam.stop() == 0 and cam.stopped_by == 'SIGINT', cam.output()[-2000:]
    assert 'Traceback' not in cam.output(), cam.output()[-3000:]


def test_sim_camera_sees_the_chess_world(launcher: Any, ros_node: Any) -> None:
    from delta_vision import render as vr

    g = BoardGeometry()
    frames = Frames(ros_node)
    sim = launcher.spawn([shutil.which('delta'), 'run', 'delta_hw', 'sim_hardware',
                          '--ros-args', '-p', 'world:=chess'], 'sim_hardware')
    cam = launcher.run('delta_vision', 'sim_camera', ros_args=['-p', 'rate:=5.0', *QUIET])
    launcher.wait_for(lambda: spin_until(ros_node, frames.ready, 0.2), 90.0,
                      'the camera topics', [sim, cam])
    assert spin_until(ros_node, lambda: len(frames.depth) >= 2, 30.0)
    d = depth_mm(frames.depth[-1])
    board = {name: vr.DEFAULT_MOUNT.to_camera([(*g.square_xy(name), g.surface_z)])[0, 2]
             for name in (chess.square_name(s) for s in chess.SQUARES)}
    px = {name: vr.DEFAULT_MOUNT.project([(*g.square_xy(name), g.surface_z)])[0]
          for name in board}
    occupied = chess.BaseBoard().piece_map()
    for sq in chess.SQUARES:
        name = chess.square_name(sq)
        u, v = px[name]
        # the nearest depth within a few pixels of the square's centre
        patch = d[int(v) - 3:int(v) + 4, int(u) - 3:int(u) + 4].astype(float)
        patch[patch == 0] = np.inf
        rise = 1000 * board[name] - patch.min()
        if sq in occupied:
            # the ray to the square's centre, up to 19 degrees from vertical, meets a slim
            # pawn's stem a few millimetres up (8.7 mm at f7)
            assert rise > 5.0, f'{name}: a piece stands there, depth only {rise:.1f} mm up'
        else:
            assert abs(rise) <= 2.0, f'{name} is empty, depth {rise:.1f} mm off the board'
    # no joint_states in this graph: the robot is not drawn, and the node says so once
    assert cam.output().count('the robot is not drawn') == 1
    assert sim.alive() and cam.alive()


def test_realsense_camera_without_a_camera_exits_with_the_reason(launcher: Any) -> None:
    proc = launcher.run('delta_vision', 'realsense_camera')
    deadline = time.monotonic() + 60.0
    while proc.alive() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not proc.alive(), 'realsense_camera kept running without a camera'
    out = proc.output()
    assert proc.popen.returncode == 1, out
    errors = [line for line in out.splitlines() if 'no camera:' in line]
    assert len(errors) == 1, out
    # no test machine has a camera; the ones without libusb cannot even load the SDK
    assert ('no RealSense device found' in errors[0]
            or 'cannot load the system library libusb' in errors[0]), errors[0]
    assert 'Traceback' not in out, out
