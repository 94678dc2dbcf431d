"""sensor_msgs/Image fields to numpy and back, without cv_bridge."""

from types import SimpleNamespace

import numpy as np
import pytest

from delta_vision import image_codec
from delta_vision.errors import ImageError


def msg(img: np.ndarray, encoding: str, pad: int = 0, bigendian: int = 0) -> SimpleNamespace:
    h, w = img.shape[:2]
    row = img.reshape(h, -1).view(np.uint8)
    data = np.zeros((h, row.shape[1] + pad), np.uint8)
    data[:, :row.shape[1]] = row
    return SimpleNamespace(height=h, width=w, encoding=encoding, step=data.shape[1],
                           data=data.tobytes(), is_bigendian=bigendian)


def test_colour_encodings_give_bgr() -> None:
    rng = np.random.default_rng(0)
    bgr = rng.integers(0, 256, (5, 7, 3)).astype(np.uint8)
    np.testing.assert_array_equal(image_codec.to_bgr(msg(bgr, 'bgr8', pad=3)), bgr)
    np.testing.assert_array_equal(image_codec.to_bgr(msg(bgr[:, :, ::-1].copy(), 'rgb8')), bgr)
    rgba = np.concatenate([bgr[:, :, ::-1], np.full((5, 7, 1), 255, np.uint8)], axis=2)
    np.testing.assert_array_equal(image_codec.to_bgr(msg(rgba, 'rgba8')), bgr)
    mono = bgr[:, :, 0].copy()
    np.testing.assert_array_equal(image_codec.to_bgr(msg(mono, 'mono8'))[:, :, 2], mono)


def test_round_trip_through_fields() -> None:
    bgr = np.arange(4 * 6 * 3, dtype=np.uint8).reshape(4, 6, 3)
    f = image_codec.from_bgr(bgr)
    assert (f['encoding'], f['step']) == ('bgr8', 18)
    np.testing.assert_array_equal(image_codec.to_bgr(SimpleNamespace(**f)), bgr)


def test_depth_in_metres() -> None:
    mm = np.array([[0, 500], [1234, 65535]], dtype='<u2')
    d = image_codec.to_depth_m(msg(mm, '16UC1'))
    assert np.isnan(d[0, 0]) and d[0, 1] == pytest.approx(0.5) and d[1, 0] == pytest.approx(1.234)
    m = np.array([[0.25, np.nan]], dtype='<f4')
    d = image_codec.to_depth_m(msg(m, '32FC1'))
    assert d[0, 0] == pytest.approx(0.25) and np.isnan(d[0, 1])


@pytest.mark.parametrize('change, words', [
    ({'encoding': 'yuv422'}, 'not supported'),
    ({'step': 2}, 'smaller than a row'),
    ({'data': b'\x00' * 10}, 'bytes'),
])
def test_bad_images_are_named(change: dict, words: str) -> None:
    m = msg(np.zeros((4, 4, 3), np.uint8), 'bgr8')
    for k, v in change.items():
        setattr(m, k, v)
    with pytest.raises(ImageError, match=words):
        image_codec.to_bgr(m)
