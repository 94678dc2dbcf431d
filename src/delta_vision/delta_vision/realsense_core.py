"""The RealSense camera without ROS: load the SDK, find the device, stream aligned frames.

`open_stream(config)` returns a started `RealSenseStream` or raises `CameraUnavailableError`
naming what is missing: the pyrealsense2 package, a system library it loads (libusb on a
bare Debian), the device, or a device with the serial asked for. `read()` gives the colour
image (RGB), the depth aligned to it in millimetres and the colour intrinsics, as the
realsense-ros driver publishes them.
"""

from __future__ import annotations

import dataclasses
import importlib
import re
from types import ModuleType
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

PYREALSENSE2_VERSION = '2.56.5.9235'
"""The pinned SDK wheel (ros2_ws/requirements.txt)."""


class CameraUnavailableError(RuntimeError):
    """No camera can be streamed; the message names what is missing."""


@dataclasses.dataclass(frozen=True)
class StreamConfig:
    """What to stream."""

    width: int = 640
    """Colour (and aligned depth) width, px."""
    height: int = 480
    fps: int = 30
    depth_width: int = 640
    """Depth sensor resolution before alignment, px."""
    depth_height: int = 480
    serial: str = ''
    """Serial number of the device to open; '' for the only (first) one."""
    timeout_ms: int = 2000
    """Longest wait for a frame pair."""


@dataclasses.dataclass(frozen=True)
class Intrinsics:
    """Colour stream intrinsics, as the device reports them."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    coeffs: tuple[float, ...]
    """Five distortion coefficients (the D435's colour stream reports (inverse)
    Brown-Conrady, published as plumb_bob as realsense-ros does)."""
    model: str


def load_sdk(importer: Callable[[str], ModuleType] = importlib.import_module) -> ModuleType:
    """Import pyrealsense2; CameraUnavailableError naming the missing package or library."""
    try:
        return importer('pyrealsense2')
    except ModuleNotFoundError:
        raise CameraUnavailableError(
            'the pyrealsense2 package is not installed (pip install '
            f'pyrealsense2=={PYREALSENSE2_VERSION}, pinned in ros2_ws/requirements.txt)'
        ) from None
    except ImportError as exc:
        lib = re.search(r'(lib[\w.+-]+\.so[\w.]*)', str(exc))
        if lib is not None:
            hint = ' (Debian/Ubuntu: apt install libusb-1.0-0)' if 'libusb' in lib.group(1) \
                else ''
            raise CameraUnavailableError(
                f'pyrealsense2 cannot load the system library {lib.group(1)}{hint}') from None
        raise CameraUnavailableError(f'pyrealsense2 cannot be loaded: {exc}') from None


def find_device(rs: Any, serial: str = '') -> Any:
    """Return the device to open; CameraUnavailableError if there is none (or not that one)."""
    devices = list(rs.context().query_devices())
    if not devices:
        raise CameraUnavailableError(
            'no RealSense device found (none on USB: is a D400 camera plugged into a USB 3 '
            'port, and may this user open it? librealsense needs its udev rules)')
    if not serial:
        return devices[0]
    found = [d.get_info(rs.camera_info.serial_number) for d in devices]
    for d, s in zip(devices, found):
        if s == serial:
            return d
    raise CameraUnavailableError(f'no RealSense device with serial {serial!r} (found: '
                            f'{", ".join(found)})')


class RealSenseStream:
    """A started colour + depth pipeline with depth aligned to colour."""

    def __init__(self, rs: Any, config: StreamConfig) -> None:
        """Start the pipeline on the device `config` asks for; CameraUnavailableError if not."""
        self._rs = rs
        self.config = config
        device = find_device(rs, config.serial)
        self.name = str(device.get_info(rs.camera_info.name))
        self.serial = str(device.get_info(rs.camera_info.serial_number))
        cfg = rs.config()
        cfg.enable_device(self.serial)
        cfg.enable_stream(rs.stream.color, config.width, config.height, rs.format.rgb8,
                          config.fps)
        cfg.enable_stream(rs.stream.depth, config.depth_width, config.depth_height,
                          rs.format.z16, config.fps)
        self._pipeline = rs.pipeline()
        try:
            profile = self._pipeline.start(cfg)
        except RuntimeError as exc:
            raise CameraUnavailableError(
                f'{self.name} {self.serial} cannot stream colour {config.width}x'
                f'{config.height} and depth {config.depth_width}x{config.depth_height} at '
                f'{config.fps} fps: {exc}') from None
        depth_sensor = profile.get_device().first_depth_sensor()
        self.depth_scale = float(depth_sensor.get_depth_scale())
        """Metres per raw depth unit (0.001 on the D400 by default)."""
        color = profile.get_stream(rs.stream.color).as_video_stream_profile()
        i = color.get_intrinsics()
        self.intrinsics = Intrinsics(int(i.width), int(i.height), float(i.fx), float(i.fy),
                                     float(i.ppx), float(i.ppy),
                                     tuple(float(c) for c in i.coeffs), str(i.model))
        self._align = rs.align(rs.stream.color)

    def read(self) -> tuple[NDArray[np.uint8], NDArray[np.uint16], float]:
        """Wait for a frame pair; return colour, depth and the device timestamp.

        Colour (H, W, 3) RGB, depth (H, W) in mm aligned to colour (0 = no data), the
        timestamp in ms.
        """
        frames = self._pipeline.wait_for_frames(self.config.timeout_ms)
        aligned = self._align.process(frames)
        color = aligned.get_color_frame()
        depth = aligned.get_depth_frame()
        if not color or not depth:
            raise CameraUnavailableError('the camera sent a frame set without colour or depth')
        rgb = np.asanyarray(color.get_data()).copy()
        return rgb, depth_to_mm(np.asanyarray(depth.get_data()), self.depth_scale), \
            float(frames.get_timestamp())

    def stop(self) -> None:
        """Stop the pipeline."""
        try:
            self._pipeline.stop()
        except RuntimeError:
            pass


def depth_to_mm(raw: NDArray[np.uint16], depth_scale: float) -> NDArray[np.uint16]:
    """Return raw depth units as millimetres (uint16, 0 stays 0, saturates at 65535)."""
    if abs(depth_scale - 0.001) < 1e-9:
        return np.ascontiguousarray(raw, dtype=np.uint16)
    mm = np.rint(raw.astype(np.float64) * (depth_scale * 1000.0))
    return np.clip(mm, 0, 65535).astype(np.uint16)


def open_stream(config: StreamConfig,
                importer: Callable[[str], ModuleType] = importlib.import_module,
                ) -> RealSenseStream:
    """Load the SDK, find the device and start streaming; CameraUnavailableError if not."""
    return RealSenseStream(load_sdk(importer), config)
