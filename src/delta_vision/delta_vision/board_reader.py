"""board_reader: the opponent's move from the camera, published when several frames agree.

Subscribes to camera/color/image_raw (sensor_msgs/Image rgb8/bgr8/rgba8/bgra8/mono8, sensor
data QoS), camera/color/camera_info (the focal length and the lens distortion: images are
undistorted when it has any), camera/aligned_depth_to_color/image_raw when there is one
(16UC1 mm or 32FC1 m: what a pawn was promoted to, by the piece's height) and /chess/board
(std_msgs/String FEN of the position, latched, from chess_planner). Publishes
/chess/observed (delta_msgs/BoardObservation, one per processed frame) and
board_reader/debug_image (the grid and the reading drawn).

The board is calibrated from its four ArUco markers (calibration:=markers, the default; the
calibration is kept while the arm hides a marker, and a marker that goes missing marks the
frame occluded) or from four corner pixels (calibration:=corners, corners:=[a1x, a1y, h1x,
h1y, h8x, h8y, a8x, a8y]). The reading itself is delta_vision.reader; the agreement over
frames delta_vision.tracker. The newest image of the position, once before_frames stable frames
(no change since the previous frame) read it as unchanged, is kept as the 'before' image of
the next reading; until there is one, a move is read from the one image and needs
single_image_frames_to_accept agreeing frames.
"""

from __future__ import annotations

import sys
import time
from typing import Any, Optional

import numpy as np
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import String

from delta_msgs.msg import BoardObservation
from delta_runtime import topics
from delta_runtime.node_main import run_node
from delta_runtime.ros_params import declare, ParamSpec
from delta_vision import image_codec
from delta_vision.calibration import BoardCalibration, detect_markers, MarkerLayout, refine_corners
from delta_vision.errors import BoardNotFoundError, VisionError
from delta_vision.overlay import draw_reading
from delta_vision.reader import BoardReader, MoveReading, ReaderConfig
from delta_vision.tracker import MoveTracker, Observation, TrackerConfig

BOARD_TOPIC = '/chess/board'
OBSERVED_TOPIC = '/chess/observed'
IMAGE_TOPIC = 'camera/color/image_raw'
INFO_TOPIC = 'camera/color/camera_info'
DEPTH_TOPIC = 'camera/aligned_depth_to_color/image_raw'
DEBUG_TOPIC = 'board_reader/debug_image'

PARAMS = [
    ParamSpec('calibration', 'markers', 'how the board is found: markers (four ArUco markers, '
              'DICT_4X4_50 ids 0..3 beside a1, h1, h8, a8) or corners (the corners parameter)',
              choices=('markers', 'corners'), read_only=True),
    ParamSpec('corners', [0.0] * 8, 'outer corners of the playing area beside a1, h1, h8, a8 '
              'in the camera image, pixels: a1x a1y h1x h1y h8x h8y a8x a8y',
              -1e5, 1e5, read_only=True),
    ParamSpec('refine_corners', True, 'with calibration:=corners, move the corners onto the '
              "board's grid in the first image (a click a few pixels off)", read_only=True),
    ParamSpec('square_m', 0.028, 'side of a square (m), for the markers', 0.005, 0.2,
              read_only=True),
    ParamSpec('border_m', 0.012, 'playing area to marker gap (m)', 0.0, 0.2, read_only=True),
    ParamSpec('marker_side_m', 0.024, 'marker side (m)', 0.002, 0.2, read_only=True),
    ParamSpec('frames_to_accept', 3, 'consecutive stable frames that must read the same move '
              'before it is accepted', 1, 30, read_only=True),
    ParamSpec('before_frames', TrackerConfig().before_frames, 'consecutive stable frames read '
              'as the position unchanged after which the newest is kept as the before image of '
              'the next move (a person may move within a second of the robot)', 1, 30,
              read_only=True),
    ParamSpec('single_image_frames_to_accept', TrackerConfig().single_image_frames,
              'consecutive stable frames that must read the same move when there is no '
              'before image yet (after a restart, or a move made before the position was kept): '
              'the move is then read from one image', 1, 60, read_only=True),
    ParamSpec('single_image_look', ReaderConfig().single_look, 'without a before image, how '
              'much more (nats) each square a move puts a piece on must look like that '
              "piece's side than what stood there for the move to be ok", 0.0, 12.0,
              read_only=True),
    ParamSpec('max_frame_change', 4.0, 'mean grey-level change of the board between two '
              'processed frames above which the view is unstable', 0.1, 255.0, read_only=True),
    ParamSpec('rate', 5.0, 'frames read per second at most (the newest image is taken), Hz',
              0.1, 60.0, read_only=True),
    ParamSpec('min_confidence', ReaderConfig().min_confidence, 'confidence (0..1) a reading '
              'needs to be ok', 0.0, 1.0, read_only=True),
    ParamSpec('debug_image', True, 'publish board_reader/debug_image', read_only=True),
]


def _obs_msg(stamp: Any, fen: str, reading: MoveReading, obs: Observation) -> BoardObservation:
    msg = BoardObservation()
    msg.stamp = stamp
    msg.fen_before = fen
    msg.status = obs.status
    msg.accepted = bool(obs.accepted)
    msg.move_uci = obs.move if obs.status == 'ok' else ''
    msg.confidence = float(reading.confidence)
    msg.alternatives = [m for m, _ in reading.alternatives]
    msg.alternative_scores = [float(p) for _, p in reading.alternatives]
    msg.frames_agreeing = int(obs.frames_agreeing)
    msg.squares = reading.squares
    msg.reason = obs.reason
    return msg


class BoardReaderNode(Node):
    """Reads each (rate-limited) camera frame against the current position."""

    def __init__(self) -> None:
        super().__init__('board_reader', namespace=topics.NAMESPACE)
        p = declare(self, PARAMS)
        self.mode = str(p['calibration'])
        self.corners = [float(v) for v in p['corners']]
        if self.mode == 'corners' and (len(self.corners) != 8 or not any(self.corners)):
            raise ValueError('calibration:=corners needs corners:=[a1x, a1y, h1x, h1y, h8x, '
                             'h8y, a8x, a8y] (8 pixel coordinates)')
        self.layout = MarkerLayout(float(p['square_m']), float(p['border_m']),
                                   float(p['marker_side_m']))
        self.config = ReaderConfig(min_confidence=float(p['min_confidence']),
                                   single_look=float(p['single_image_look']))
        self.tracker = MoveTracker(TrackerConfig(int(p['frames_to_accept']),
                                                 float(p['max_frame_change']),
                                                 int(p['single_image_frames_to_accept']),
                                                 int(p['before_frames'])))
        self.debug = bool(p['debug_image'])
        self.refine = bool(p['refine_corners'])
        self.fen = ''
        self.reader: Optional[BoardReader] = None
        self.calib_error = 'no image yet'
        self.before: Optional[np.ndarray] = None
        self.prev_thumb: Optional[np.ndarray] = None
        self.focal: Optional[float] = None
        self.undistort: Optional[tuple[np.ndarray, np.ndarray]] = None
        self.info_key: Optional[tuple] = None
        self.cam_k: Optional[np.ndarray] = None
        self.cam_d: Optional[np.ndarray] = None
        self._latest: Optional[Image] = None
        self._depth: Optional[Image] = None
        self.frames = 0
        self.read_ms: list[float] = []
        self.obs_pub = self.create_publisher(BoardObservation, OBSERVED_TOPIC, topics.STATUS_QOS)
        self.debug_pub = (self.create_publisher(Image, DEBUG_TOPIC, qos_profile_sensor_data)
                          if self.debug else None)
        self.create_subscription(Image, IMAGE_TOPIC, self._on_image, qos_profile_sensor_data)
        self.create_subscription(CameraInfo, INFO_TOPIC, self._on_info, qos_profile_sensor_data)
        self.create_subscription(Image, DEPTH_TOPIC, self._on_depth, qos_profile_sensor_data)
        self.create_subscription(String, BOARD_TOPIC, self._on_board, topics.LATCHED_QOS)
        self.create_timer(1.0 / float(p['rate']), self._process)
        self.get_logger().info(f'board_reader: calibration {self.mode}, '
                               f'{p["frames_to_accept"]} frames to accept, {p["rate"]} Hz')

    # --- inputs -------------------------------------------------------------------------
    def _on_board(self, msg: String) -> None:
        fen = msg.data.strip()
        if fen and fen != self.fen:
            self.fen = fen
            self.tracker.reset(fen)
            self.before = None
            self.get_logger().info(f'position: {fen}')

    def _on_info(self, msg: CameraInfo) -> None:
        k = np.array(msg.k, dtype=np.float64).reshape(3, 3)
        d = np.array(msg.d, dtype=np.float64)
        key = (int(msg.width), int(msg.height), tuple(k.ravel()), tuple(d))
        if key == self.info_key or k[0, 0] <= 0:
            return
        self.info_key = key
        self.focal = float(k[0, 0])
        self.cam_k, self.cam_d = k, d
        self.undistort = None
        if d.size and np.any(d != 0.0):
            import cv2

            self.undistort = cv2.initUndistortRectifyMap(
                k, d, None, k, (int(msg.width), int(msg.height)), cv2.CV_32FC1)
        self.reader = None     # rebuilt with the focal length (and undistorted corners)

    def _on_image(self, msg: Image) -> None:
        self._latest = msg

    def _on_depth(self, msg: Image) -> None:
        self._depth = msg

    def _depth_for(self, msg: Image, shape: tuple[int, ...]) -> Optional[np.ndarray]:
        """Return the depth (m) taken with colour image msg (within 0.1 s), aligned, or None."""
        d = self._depth
        if d is None or self.cam_k is None:
            return None
        dt = abs((d.header.stamp.sec - msg.header.stamp.sec)
                 + 1e-9 * (d.header.stamp.nanosec - msg.header.stamp.nanosec))
        if dt > 0.1:
            return None
        try:
            depth = image_codec.to_depth_m(d)
        except VisionError:
            return None
        if depth.shape != shape[:2]:
            return None
        if self.undistort is not None:
            import cv2

            depth = cv2.remap(depth, self.undistort[0], self.undistort[1], cv2.INTER_NEAREST)
        return depth

    # --- processing ---------------------------------------------------------------------
    def _calibrate(self, image: np.ndarray,
                   markers: Optional[dict[int, np.ndarray]]) -> Optional[BoardReader]:
        h, w = image.shape[:2]
        try:
            if self.mode == 'markers':
                cal = BoardCalibration.from_markers(image, self.layout, self.focal, markers)
            else:
                pts = np.array(self.corners, dtype=np.float64).reshape(4, 2)
                if self.undistort is not None and self.cam_k is not None:
                    import cv2

                    pts = cv2.undistortPoints(pts.reshape(-1, 1, 2), self.cam_k, self.cam_d,
                                              P=self.cam_k).reshape(4, 2)
                cal = BoardCalibration.from_corners(pts, (w, h), self.focal)
                if self.refine:
                    cal, fit = refine_corners(image, cal)
                    self.get_logger().info(
                        'corners refined on the grid' if fit['accepted'] else
                        f'corners kept as given (the grid fit was not clear: '
                        f"{fit['crossings']:.0f} of 49 crossings, moved {fit['moved']:.1f} px)")
        except BoardNotFoundError as exc:
            self.calib_error = str(exc)
            return None
        self.get_logger().info(f'board calibrated from {cal.source}: corners '
                               f'{np.round(cal.corners_px, 1).tolist()}, '
                               f'{cal.px_per_square:.1f} px a square')
        return BoardReader(cal, self.config)

    def _process(self) -> None:
        msg, self._latest = self._latest, None
        if msg is None:
            return
        try:
            image = image_codec.to_bgr(msg)
        except VisionError as exc:
            self.get_logger().warning(f'image skipped: {exc}', throttle_duration_sec=5.0)
            return
        if self.undistort is not None and self.undistort[0].shape == image.shape[:2]:
            import cv2

            image = cv2.remap(image, self.undistort[0], self.undistort[1], cv2.INTER_LINEAR)
        markers = detect_markers(image) if self.mode == 'markers' else None
        if self.reader is not None and self.reader.calib.image_size != (image.shape[1],
                                                                         image.shape[0]):
            self.reader = None
        if self.reader is None:
            self.reader = self._calibrate(image, markers)
            self.prev_thumb = None
        if not self.fen:
            self.get_logger().info('waiting for the position on /chess/board',
                                   throttle_duration_sec=10.0)
            return
        if self.reader is None:
            reading = MoveReading(None, 'no_board', 0.0, [], '?' * 64, self.calib_error)
            obs = self.tracker.update(reading, None)
            self.obs_pub.publish(_obs_msg(msg.header.stamp, self.fen, reading, obs))
            return
        t0 = time.perf_counter()
        thumb = self.reader.thumbnail(image)
        change = (None if self.prev_thumb is None
                  else float(np.mean(np.abs(thumb - self.prev_thumb))))
        self.prev_thumb = thumb
        try:
            reading = self.reader.infer_move(image, self.fen, self.before,
                                             self._depth_for(msg, image.shape), self.cam_k)
        except VisionError as exc:
            self.get_logger().error(f'cannot read against {self.fen!r}: {exc}',
                                    throttle_duration_sec=5.0)
            return
        hidden = ([i for i in self.layout.ids if i not in markers]
                  if markers is not None else [])
        if hidden and reading.status != 'no_board':
            reading = MoveReading(None, 'occluded', reading.confidence, reading.alternatives,
                                  reading.squares, f'board marker(s) {hidden} hidden: '
                                  'something is over the board', reading.best, reading.kind)
        self.read_ms.append(1e3 * (time.perf_counter() - t0))
        obs = self.tracker.update(reading, change, single_image=self.before is None)
        if obs.keep_before:
            if self.before is None:
                self.get_logger().debug(f'before image kept ({obs.frames_agreeing} frames)')
            self.before = image     # the position as the camera sees it: the next 'before'
        self.obs_pub.publish(_obs_msg(msg.header.stamp, self.fen, reading, obs))
        if obs.accepted:
            self.get_logger().info(f'accepted {obs.move} (confidence {reading.confidence:.3f},'
                                   f' {obs.frames_agreeing} frames)',
                                   throttle_duration_sec=2.0)
        self.frames += 1
        if self.debug_pub is not None:
            dbg = draw_reading(image, self.reader.calib, reading.squares, obs.status,
                               obs.move, obs.reason)
            out = Image()
            out.header = msg.header
            for name, value in image_codec.from_bgr(dbg).items():
                setattr(out, name, value)
            self.debug_pub.publish(out)


def main(args: Optional[list[str]] = None) -> None:
    """Run board_reader until SIGINT/SIGTERM (exit 2 on a bad parameter)."""
    sys.exit(run_node(BoardReaderNode, args))


if __name__ == '__main__':
    main(sys.argv)
