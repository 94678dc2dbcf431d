"""sensor_msgs/Image fields <-> numpy arrays, without cv_bridge (ROS-free: fields only)."""

from __future__ import annotations

from typing import Any

import numpy as np

from delta_vision.errors import ImageError

__all__ = ['COLOR_ENCODINGS', 'to_bgr', 'from_bgr', 'to_depth_m']

COLOR_ENCODINGS = ('rgb8', 'bgr8', 'rgba8', 'bgra8', 'mono8')
"""Colour encodings the reader takes."""


def _rows(msg: Any, channels: int, itemsize: int) -> np.ndarray:
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h <= 0 or w <= 0:
        raise ImageError(f'image of {w}x{h} px is empty')
    row = w * channels * itemsize
    if step < row:
        raise ImageError(f'image step {step} is smaller than a row of {row} bytes '
                         f'({w} px x {channels} channels x {itemsize} bytes)')
    data = np.frombuffer(msg.data, dtype=np.uint8)
    if data.size < step * h:
        raise ImageError(f'image data has {data.size} bytes, {h} rows of {step} need '
                         f'{step * h}')
    return data[:step * h].reshape(h, step)[:, :row]


def to_bgr(msg: Any) -> np.ndarray:
    """Return an (H, W, 3) uint8 BGR array from a sensor_msgs/Image's fields."""
    enc = str(msg.encoding).lower()
    channels = {'rgb8': 3, 'bgr8': 3, 'rgba8': 4, 'bgra8': 4, 'mono8': 1}.get(enc)
    if channels is None:
        raise ImageError(f'image encoding {msg.encoding!r} is not supported (one of '
                         f'{", ".join(COLOR_ENCODINGS)})')
    rows = _rows(msg, channels, 1)
    img = rows.reshape(int(msg.height), int(msg.width), channels)
    if enc == 'mono8':
        return np.repeat(img, 3, axis=2)
    if enc in ('rgb8', 'rgba8'):
        return np.ascontiguousarray(img[:, :, 2::-1])
    return np.ascontiguousarray(img[:, :, :3])


def from_bgr(img: np.ndarray) -> dict[str, Any]:
    """Return sensor_msgs/Image fields (height, width, encoding bgr8, step, data) of an image."""
    img = np.ascontiguousarray(img, dtype=np.uint8)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ImageError(f'expected an (H, W, 3) image, got shape {img.shape}')
    h, w = img.shape[:2]
    return {'height': h, 'width': w, 'encoding': 'bgr8', 'is_bigendian': 0, 'step': 3 * w,
            'data': img.tobytes()}


def to_depth_m(msg: Any) -> np.ndarray:
    """Return an (H, W) float32 depth in metres (NaN where invalid) from 16UC1 or 32FC1."""
    enc = str(msg.encoding).upper()
    if enc in ('16UC1', 'MONO16'):
        rows = _rows(msg, 1, 2)
        du = np.dtype('>u2') if msg.is_bigendian else np.dtype('<u2')
        d = rows.copy().view(du).reshape(int(msg.height), int(msg.width)).astype(np.float32)
        d *= 0.001
    elif enc == '32FC1':
        rows = _rows(msg, 1, 4)
        dt = np.dtype('>f4') if msg.is_bigendian else np.dtype('<f4')
        d = rows.copy().view(dt).reshape(int(msg.height), int(msg.width)).astype(np.float32)
    else:
        raise ImageError(f'depth encoding {msg.encoding!r} is not supported (16UC1 mm or '
                         '32FC1 m)')
    d[~np.isfinite(d) | (d <= 0.0)] = np.nan
    return d
