"""sim_camera: the simulated D435 above the board, rendered from world/state and joint_states.

Publishes what realsense-ros publishes for an aligned colour + depth stream, relative to the
node's namespace (/delta by default):

- camera/color/image_raw (sensor_msgs/Image, rgb8)
- camera/color/camera_info (sensor_msgs/CameraInfo, plumb_bob D, K, R = I, P = [K | 0])
- camera/aligned_depth_to_color/image_raw (sensor_msgs/Image, 16UC1, mm, 0 = no data)
- camera/aligned_depth_to_color/camera_info (the colour intrinsics: depth is aligned to them)
- camera/color/image_raw/compressed (sensor_msgs/CompressedImage, JPEG, as image_transport's
  compressed plugin names it), at `compressed_rate` Hz of simulated time (0: off): frames
  at a reduced rate for a recording

with sensor-data QoS, frame_id camera_color_optical_frame and stamps of the world's
simulated time (the world/state the frame shows). Frames are rendered at `rate` Hz of wall
time (the renderer's CPU cost is wall time, whatever the simulation's speed), and only when
a world/state newer than the last frame's has arrived, so stamps always grow. The robot is
drawn from the newest joint_states (not drawn until one arrives).
"""

from __future__ import annotations

import dataclasses
import statistics
import sys
import time
from typing import Any, Optional

import cv2
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, JointState

from delta_chess.board import BoardGeometry
from delta_msgs.msg import WorldState
from delta_runtime import topics
from delta_runtime.node_main import run_node
from delta_runtime.ros_params import declare, ParamSpec
from delta_vision import render as vr
from delta_vision import sim_camera_core as core

COLOR_IMAGE = 'camera/color/image_raw'
COLOR_INFO = 'camera/color/camera_info'
DEPTH_IMAGE = 'camera/aligned_depth_to_color/image_raw'
DEPTH_INFO = 'camera/aligned_depth_to_color/camera_info'
COMPRESSED_IMAGE = COLOR_IMAGE + '/compressed'

_M = vr.DEFAULT_MOUNT
_L = vr.Lighting()
_A = vr.Appearance()
_S = vr.SensorModel()

PARAMS = [
    ParamSpec('rate', 15.0, 'frames per second of wall time (only when the world moved on)',
              0.5, 60.0),
    ParamSpec('width', _M.width, 'image width, px', 16, 1920),
    ParamSpec('height', _M.height, 'image height, px', 16, 1080),
    ParamSpec('fx', _M.fx, 'focal length x, px (D435 colour at 640x480: about 615)', 10.0,
              5000.0),
    ParamSpec('fy', _M.fy, 'focal length y, px', 10.0, 5000.0),
    ParamSpec('cx', _M.cx, 'principal point x, px', -2000.0, 4000.0),
    ParamSpec('cy', _M.cy, 'principal point y, px', -2000.0, 4000.0),
    ParamSpec('distortion', list(_M.distortion), 'plumb_bob k1 k2 p1 p2 k3', -2.0, 2.0),
    ParamSpec('mount_position', list(vr.MOUNT_POSITION),
              'optical centre in delta_base, m (z down)', -2.0, 2.0),
    ParamSpec('mount_look_at', list(vr.MOUNT_TARGET),
              'point the optical axis passes through, delta_base, m', -2.0, 2.0),
    ParamSpec('mount_image_up', list(vr.MOUNT_IMAGE_UP),
              'delta_base direction that is up in the image', -1.0, 1.0),
    ParamSpec('light_level', _L.level, 'exposure, 1 nominal', 0.05, 4.0),
    ParamSpec('light_direction', list(_L.direction),
              'toward the light, delta_base (z < 0 is up)', -1.0, 1.0),
    ParamSpec('ambient', _L.ambient, 'share of ambient light', 0.0, 1.0),
    ParamSpec('shadow', _L.shadow, 'share of the direct light a shadow removes', 0.0, 1.0),
    ParamSpec('falloff', _L.falloff, 'brightness drop 0.25 m from the brightest point', 0.0,
              0.9),
    ParamSpec('noise_sigma', _S.noise_sigma, 'pixel noise at level 1, grey levels', 0.0, 64.0),
    ParamSpec('blur_sigma', _S.blur_sigma, 'optical blur, px', 0.0, 10.0),
    ParamSpec('jpeg_quality', 0, 'JPEG round trip of each colour frame (0: none)', 0, 100),
    ParamSpec('depth_rms_at_1m', _S.depth_rms_at_1m, 'depth noise RMS at 1 m, m (grows as z^2)',
              0.0, 0.1),
    ParamSpec('light_square', list(_A.light_square), 'RGB', 0, 255),
    ParamSpec('dark_square', list(_A.dark_square), 'RGB', 0, 255),
    ParamSpec('white_pieces', list(_A.white_pieces), 'RGB', 0, 255),
    ParamSpec('black_pieces', list(_A.black_pieces), 'RGB', 0, 255),
    ParamSpec('texture', _A.texture, 'board and table surface', choices=vr.TEXTURES),
    ParamSpec('board_center', [0.0, 0.0], 'centre of the playing area (x, y) in delta_base, m '
              "(as sim_hardware's board_center)", -1.0, 1.0),
    ParamSpec('board_yaw', 0.0, "rotation of the board about the base z axis, rad (as "
              "sim_hardware's board_yaw)", -3.1416, 3.1416),
    ParamSpec('gripper_opening', 0.03, 'pad separation drawn, m (world/state has no fingers)',
              0.0, 0.1),
    ParamSpec('seed', 0, 'noise seed of the first frame (each frame adds one); 0: random', 0,
              2 ** 31 - 1, read_only=True),
    ParamSpec('frame_id', 'camera_color_optical_frame', 'frame_id of every message',
              read_only=True),
    ParamSpec('compressed_rate', 0.0, 'JPEG frames on camera/color/image_raw/compressed, Hz of '
              'simulated time (0: none)', 0.0, 60.0),
    ParamSpec('compressed_quality', 80, 'JPEG quality of the compressed frames', 1, 100),
    ParamSpec('opencv_threads', 1, 'OpenCV worker threads (1 leaves the other core to the '
              'control loop)', 0, 16, read_only=True),
]


class SimCamera(Node):
    """Renders the world as the fixed camera sees it and publishes colour, depth and info."""

    def __init__(self) -> None:
        super().__init__('sim_camera', namespace=topics.NAMESPACE)
        values = declare(self, PARAMS)
        cv2.setNumThreads(int(values['opencv_threads']))
        self._values: dict[str, Any] = dict(values)
        try:
            self._config = core.render_config(self._values)
        except vr.RenderError as exc:
            raise ValueError(f'invalid parameters: {exc}') from None
        self.add_on_set_parameters_callback(self._check)
        self.add_post_set_parameters_callback(self._apply)
        self._renderer = vr.Renderer()
        self._geometry = self._board(None)
        self._seed = int(values['seed']) or int(np.random.SeedSequence().entropy % 2 ** 31)
        self._frame_id = str(values['frame_id'])
        self._world: Optional[WorldState] = None
        self._world_new = False
        self._joints: Optional[tuple[float, ...]] = None
        self._warned_joints = False
        self._times: list[float] = []
        self._t_report = time.monotonic()
        qos = qos_profile_sensor_data
        self._color_pub = self.create_publisher(Image, COLOR_IMAGE, qos)
        self._info_pub = self.create_publisher(CameraInfo, COLOR_INFO, qos)
        self._depth_pub = self.create_publisher(Image, DEPTH_IMAGE, qos)
        self._depth_info_pub = self.create_publisher(CameraInfo, DEPTH_INFO, qos)
        self._compressed_pub = self.create_publisher(CompressedImage, COMPRESSED_IMAGE, qos)
        self._compressed_at: Optional[float] = None
        """World time (s) of the last compressed frame."""
        self.create_subscription(WorldState, topics.WORLD_STATE, self._on_world,
                                 topics.STATUS_QOS)
        self.create_subscription(JointState, topics.JOINT_STATES, self._on_joints,
                                 topics.STATUS_QOS)
        self._timer = self.create_timer(1.0 / float(values['rate']), self._tick)
        self.get_logger().info(
            f'rendering {self._config.camera.width}x{self._config.camera.height} at '
            f'{values["rate"]} Hz (wall) from {self.resolve_topic_name(topics.WORLD_STATE)} '
            f'to {self.resolve_topic_name(COLOR_IMAGE)}')

    def _board(self, surface_z: Optional[float]) -> BoardGeometry:
        """Return the board at board_center, board_yaw and the world's surface height."""
        c = self._values['board_center']
        g = BoardGeometry(center=(float(c[0]), float(c[1])),
                          yaw=float(self._values['board_yaw']))
        return g if surface_z is None else dataclasses.replace(g, surface_z=surface_z)

    # --- parameters: check, then apply ---
    def _merged(self, params: list[Parameter]) -> dict[str, Any]:
        merged = dict(self._values)
        for p in params:
            merged[p.name] = p.value
        return merged

    def _check(self, params: list[Parameter]) -> SetParametersResult:
        try:
            core.render_config(self._merged(params))
        except (vr.RenderError, ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _apply(self, params: list[Parameter]) -> None:
        self._values = self._merged(params)
        self._config = core.render_config(self._values)
        if any(p.name in ('board_center', 'board_yaw') for p in params):
            z = self._geometry.surface_z
            self._geometry = self._board(z)
        if any(p.name == 'rate' for p in params):
            self._timer.cancel()
            self.destroy_timer(self._timer)
            self._timer = self.create_timer(1.0 / float(self._values['rate']), self._tick)

    # --- inputs ---
    def _on_world(self, msg: WorldState) -> None:
        self._world = msg
        self._world_new = True

    def _on_joints(self, msg: JointState) -> None:
        q = core.joints_by_name(list(msg.name), list(msg.position))
        if q is not None:
            self._joints = q

    # --- a frame ---
    def _tick(self) -> None:
        world = self._world
        if world is None or not self._world_new:
            return
        self._world_new = False
        if self._joints is None and not self._warned_joints:
            self.get_logger().warning(
                f'no {self.resolve_topic_name(topics.JOINT_STATES)} yet: the robot is not drawn')
            self._warned_joints = True
        g = self._geometry
        if world.surface_z > 0.0 and abs(world.surface_z - g.surface_z) > 1e-9:
            self._geometry = g = self._board(float(world.surface_z))
        pieces = core.pieces_from_world(
            core.WorldPiece(o.piece_type, int(o.color),
                            (o.position.x, o.position.y, o.position.z), bool(o.lying),
                            (o.axis.x, o.axis.y, o.axis.z), (o.size.x, o.size.y, o.size.z))
            for o in world.objects)
        cfg = self._config
        scene = vr.Scene(geometry=g, pieces=pieces, joints=self._joints,
                         gripper_opening=cfg.gripper_opening)
        t0 = time.perf_counter()
        self._seed = (self._seed + 1) % 2 ** 31
        frame = self._renderer.render(scene, cfg.camera, cfg.lighting, cfg.appearance,
                                      cfg.sensor, seed=self._seed)
        self._times.append(time.perf_counter() - t0)
        self._publish(frame, world)
        now = time.monotonic()
        if now - self._t_report >= 30.0:
            self.get_logger().info(
                f'{len(self._times)} frames in {now - self._t_report:.0f} s, render median '
                f'{1e3 * statistics.median(self._times):.1f} ms, max '
                f'{1e3 * max(self._times):.1f} ms')
            self._times.clear()
            self._t_report = now

    def _publish(self, frame: vr.Frame, world: WorldState) -> None:
        cam = frame.camera
        color = Image()
        color.header.stamp = world.stamp
        color.header.frame_id = self._frame_id
        color.height, color.width = cam.height, cam.width
        color.encoding = 'rgb8'
        color.is_bigendian = 0
        color.step = 3 * cam.width
        color.data = frame.color.tobytes()
        depth = Image()
        depth.header = color.header
        depth.height, depth.width = cam.height, cam.width
        depth.encoding = '16UC1'
        depth.is_bigendian = int(sys.byteorder == 'big')
        depth.step = 2 * cam.width
        depth.data = frame.depth.tobytes()
        info = camera_info(cam)
        info.header = color.header
        self._color_pub.publish(color)
        self._info_pub.publish(info)
        self._depth_pub.publish(depth)
        self._depth_info_pub.publish(info)
        rate = float(self._values['compressed_rate'])
        t = world.stamp.sec + 1e-9 * world.stamp.nanosec
        if rate > 0.0 and (self._compressed_at is None or t - self._compressed_at >= 1.0 / rate
                           or t < self._compressed_at):
            self._compressed_at = t
            ok, jpeg = cv2.imencode('.jpg', frame.bgr(), [
                cv2.IMWRITE_JPEG_QUALITY, int(self._values['compressed_quality'])])
            if ok:
                self._compressed_pub.publish(CompressedImage(
                    header=color.header, format='rgb8; jpeg compressed bgr8',
                    data=jpeg.tobytes()))


def camera_info(cam: vr.CameraModel) -> CameraInfo:
    """Return the CameraInfo of a camera model (plumb_bob)."""
    info = CameraInfo()
    info.width, info.height = cam.width, cam.height
    info.distortion_model = 'plumb_bob'
    info.d = [float(v) for v in cam.distortion]
    info.k = [float(v) for v in cam.K.ravel()]
    info.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    p = np.zeros((3, 4))
    p[:, :3] = cam.K
    info.p = [float(v) for v in p.ravel()]
    return info


def main(args: Optional[list[str]] = None) -> None:
    """Run sim_camera until SIGINT/SIGTERM."""
    sys.exit(run_node(SimCamera, args))


if __name__ == '__main__':
    main(sys.argv)
