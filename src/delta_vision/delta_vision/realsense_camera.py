"""realsense_camera: a RealSense D400's colour and aligned depth, named as realsense-ros does.

Publishes, relative to the node's namespace (/delta by default), with sensor-data QoS:

- camera/color/image_raw (sensor_msgs/Image, rgb8)
- camera/color/camera_info (sensor_msgs/CameraInfo from the device's colour intrinsics)
- camera/aligned_depth_to_color/image_raw (sensor_msgs/Image, 16UC1, mm, 0 = no data)
- camera/aligned_depth_to_color/camera_info (the colour intrinsics)

frame_id camera_color_optical_frame, stamps of the ROS clock when the frame set arrived.
Without a camera (no pyrealsense2, a missing system library, no device, not the serial
asked for) it logs one error naming what is missing and exits with code 1.
"""

from __future__ import annotations

import sys
import threading
from typing import Optional

from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image

from delta_runtime import topics
from delta_runtime.node_main import run_node
from delta_runtime.ros_params import declare, ParamSpec
from delta_vision import realsense_core as rsc
from delta_vision.sim_camera import COLOR_IMAGE, COLOR_INFO, DEPTH_IMAGE, DEPTH_INFO

EXIT_NO_CAMERA = 1
"""Exit code when no camera can be streamed."""

PARAMS = [
    ParamSpec('width', 640, 'colour width, px (D435: 640, 848, 960, 1280, 1920)', 320, 1920,
              read_only=True),
    ParamSpec('height', 480, 'colour height, px (D435: 480, 540, 720, 1080)', 180, 1080,
              read_only=True),
    ParamSpec('fps', 30, 'frames per second (D435 colour: 6, 15, 30, 60)', 6, 90,
              read_only=True),
    ParamSpec('depth_width', 640, 'depth sensor width before alignment, px', 256, 1280,
              read_only=True),
    ParamSpec('depth_height', 480, 'depth sensor height before alignment, px', 144, 800,
              read_only=True),
    ParamSpec('serial', '', 'serial number of the camera to open; empty: the first one',
              read_only=True),
    ParamSpec('frame_id', 'camera_color_optical_frame', 'frame_id of every message',
              read_only=True),
]


class RealSenseCamera(Node):
    """Streams one RealSense camera's colour and aligned depth."""

    def __init__(self) -> None:
        super().__init__('realsense_camera', namespace=topics.NAMESPACE)
        p = declare(self, PARAMS)
        self._frame_id = str(p['frame_id'])
        config = rsc.StreamConfig(int(p['width']), int(p['height']), int(p['fps']),
                                  int(p['depth_width']), int(p['depth_height']),
                                  str(p['serial']))
        try:
            self._stream = rsc.open_stream(config)
        except rsc.CameraUnavailableError as exc:
            self.get_logger().error(f'no camera: {exc}')
            raise SystemExit(EXIT_NO_CAMERA) from None
        qos = qos_profile_sensor_data
        self._color_pub = self.create_publisher(Image, COLOR_IMAGE, qos)
        self._info_pub = self.create_publisher(CameraInfo, COLOR_INFO, qos)
        self._depth_pub = self.create_publisher(Image, DEPTH_IMAGE, qos)
        self._depth_info_pub = self.create_publisher(CameraInfo, DEPTH_INFO, qos)
        self._info = self._camera_info()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='realsense', daemon=True)
        self._thread.start()
        self.get_logger().info(
            f'{self._stream.name} {self._stream.serial}: colour {config.width}x'
            f'{config.height} at {config.fps} fps, depth aligned to it, on '
            f'{self.resolve_topic_name(COLOR_IMAGE)}')

    def _camera_info(self) -> CameraInfo:
        i = self._stream.intrinsics
        info = CameraInfo()
        info.width, info.height = i.width, i.height
        info.distortion_model = 'plumb_bob'
        info.d = list((tuple(i.coeffs) + (0.0,) * 5)[:5])
        info.k = [i.fx, 0.0, i.cx, 0.0, i.fy, i.cy, 0.0, 0.0, 1.0]
        info.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        info.p = [i.fx, 0.0, i.cx, 0.0, 0.0, i.fy, i.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
        info.header.frame_id = self._frame_id
        return info

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                rgb, depth_mm, _ = self._stream.read()
            except (RuntimeError, rsc.CameraUnavailableError) as exc:
                if not self._stop.is_set():
                    self.get_logger().error(f'camera stopped delivering frames: {exc}')
                return
            stamp = self.get_clock().now().to_msg()
            h, w = depth_mm.shape
            color = Image()
            color.header.stamp = stamp
            color.header.frame_id = self._frame_id
            color.height, color.width = rgb.shape[0], rgb.shape[1]
            color.encoding = 'rgb8'
            color.step = 3 * rgb.shape[1]
            color.data = rgb.tobytes()
            depth = Image()
            depth.header = color.header
            depth.height, depth.width = h, w
            depth.encoding = '16UC1'
            depth.is_bigendian = int(sys.byteorder == 'big')
            depth.step = 2 * w
            depth.data = depth_mm.tobytes()
            self._info.header.stamp = stamp
            self._color_pub.publish(color)
            self._info_pub.publish(self._info)
            self._depth_pub.publish(depth)
            self._depth_info_pub.publish(self._info)

    def destroy_node(self) -> None:
        """Stop the frame thread and the pipeline, then the node."""
        stop: Optional[threading.Event] = getattr(self, '_stop', None)
        if stop is not None:
            stop.set()
            self._thread.join(timeout=3.0)
            self._stream.stop()
        super().destroy_node()


def main(args: Optional[list[str]] = None) -> None:
    """Run the camera node until SIGINT/SIGTERM; exit 1 without a camera."""
    sys.exit(run_node(RealSenseCamera, args))


if __name__ == '__main__':
    main(sys.argv)
