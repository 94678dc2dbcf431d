"""The RealSense wrapper against fake SDKs: what is missing is named, frames come aligned."""

from types import SimpleNamespace

import numpy as np
import pytest

from delta_vision import realsense_core as rsc


def failing_import(exc: Exception):
    def importer(name: str):
        raise exc
    return importer


def test_no_package_names_the_pinned_wheel():
    with pytest.raises(rsc.CameraUnavailableError, match='pyrealsense2==2.56.5.9235'):
        rsc.load_sdk(failing_import(ModuleNotFoundError("No module named 'pyrealsense2'")))


def test_a_missing_system_library_is_named():
    exc = ImportError('libusb-1.0.so.0: cannot open shared object file: No such file')
    with pytest.raises(rsc.CameraUnavailableError,
                       match=r'system library libusb-1\.0\.so\.0 .*libusb-1\.0-0'):
        rsc.load_sdk(failing_import(exc))


class FakeDevice:
    def __init__(self, serial: str) -> None:
        self.serial = serial

    def get_info(self, what: str) -> str:
        return self.serial if what == 'serial' else 'Intel RealSense D435'

    def first_depth_sensor(self):
        return SimpleNamespace(get_depth_scale=lambda: 0.0001)     # 0.1 mm units


class FakeFrame:
    def __init__(self, data) -> None:
        self.data = data

    def __bool__(self) -> bool:
        return self.data is not None

    def get_data(self):
        return self.data


class FakeSdk:
    """The parts of pyrealsense2 the wrapper uses, with frames made up in numpy."""

    camera_info = SimpleNamespace(serial_number='serial', name='name')
    stream = SimpleNamespace(color='color', depth='depth')
    format = SimpleNamespace(rgb8='rgb8', z16='z16')

    def __init__(self, serials=('123',), fail_start=None) -> None:
        self.devices = [FakeDevice(s) for s in serials]
        self.enabled: list = []
        self.fail_start = fail_start
        sdk = self

        class Pipeline:
            def start(self, cfg):
                if sdk.fail_start:
                    raise RuntimeError(sdk.fail_start)
                sdk.enabled = cfg.streams
                intr = SimpleNamespace(width=640, height=480, fx=615.5, fy=616.0, ppx=321.0,
                                       ppy=239.5, coeffs=[0.0] * 5,
                                       model='distortion.inverse_brown_conrady')
                stream = SimpleNamespace(get_intrinsics=lambda: intr)
                return SimpleNamespace(
                    get_device=lambda: sdk.devices[0],
                    get_stream=lambda s: SimpleNamespace(as_video_stream_profile=lambda: stream))

            def wait_for_frames(self, timeout_ms):
                rgb = np.full((480, 640, 3), 7, np.uint8)
                raw = np.full((480, 640), 4500, np.uint16)       # 0.45 m in 0.1 mm units
                raw[0, 0] = 0
                return SimpleNamespace(
                    color=FakeFrame(rgb), depth=FakeFrame(raw), get_timestamp=lambda: 12.5)

            def stop(self):
                pass

        class Config:
            def __init__(self):
                self.streams = []

            def enable_device(self, serial):
                self.serial = serial

            def enable_stream(self, *args):
                self.streams.append(args)

        class Align:
            def __init__(self, to):
                assert to == 'color'

            def process(self, frames):
                return SimpleNamespace(get_color_frame=lambda: frames.color,
                                       get_depth_frame=lambda: frames.depth)

        self.pipeline, self.config, self.align = Pipeline, Config, Align

    def context(self):
        return SimpleNamespace(query_devices=lambda: self.devices)


def test_no_device_is_named():
    with pytest.raises(rsc.CameraUnavailableError, match='no RealSense device found'):
        rsc.open_stream(rsc.StreamConfig(), importer=lambda name: FakeSdk(serials=()))


def test_a_serial_that_is_not_there_lists_the_ones_that_are():
    sdk = FakeSdk(serials=('111', '222'))
    with pytest.raises(rsc.CameraUnavailableError, match=r"'333' \(found: 111, 222\)"):
        rsc.open_stream(rsc.StreamConfig(serial='333'), importer=lambda name: sdk)


def test_a_mode_the_camera_refuses_is_named():
    sdk = FakeSdk(fail_start="Couldn't resolve requests")
    with pytest.raises(rsc.CameraUnavailableError, match=r'colour 640x480 .* 30 fps'):
        rsc.open_stream(rsc.StreamConfig(), importer=lambda name: sdk)


def test_frames_are_rgb_and_depth_in_millimetres_aligned_to_colour():
    sdk = FakeSdk(serials=('111', '222'))
    stream = rsc.open_stream(rsc.StreamConfig(serial='222', fps=15), importer=lambda n: sdk)
    assert stream.serial == '222'
    assert ('color', 640, 480, 'rgb8', 15) in sdk.enabled
    assert ('depth', 640, 480, 'z16', 15) in sdk.enabled
    assert stream.intrinsics.fx == 615.5 and stream.intrinsics.cy == 239.5
    rgb, depth, t = stream.read()
    assert rgb.shape == (480, 640, 3) and rgb.dtype == np.uint8
    assert depth.dtype == np.uint16 and depth[1, 1] == 450 and depth[0, 0] == 0
    assert t == 12.5


def test_depth_units_convert_to_millimetres():
    raw = np.array([0, 1, 4500, 65535], dtype=np.uint16)
    assert rsc.depth_to_mm(raw, 0.001).tolist() == [0, 1, 4500, 65535]
    assert rsc.depth_to_mm(raw, 0.0001).tolist() == [0, 0, 450, 6554]
    assert rsc.depth_to_mm(raw, 0.01).tolist() == [0, 10, 45000, 65535]
