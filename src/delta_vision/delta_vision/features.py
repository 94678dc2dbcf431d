"""Per-square features of a board image: colour, contrast and structure, lighting removed.

An image is resampled square by square through the calibration's homography into 64
patches of `size` x `size` pixels (one per square, a1 first, python-chess order). Two sets:
the square itself (`frame`), and a sampling patch moved away from the camera's nadir by a
fraction of the lean of a tall piece on that square (`lean_shift`): a tall piece's top falls
into the next square outward, so a square is read where its own piece stands and its inner
neighbour's piece does not reach.

Lighting is removed by a smooth gain field (a quadric over the board) fitted to the centres
of the squares that a labelling says are empty, each parity to its own mean: what remains is
the surface's colour, the same from one side of the board to the other.

The features (`FEATURE_NAMES`) are chosen so that none needs the board's or the pieces'
colours in advance: the model (delta_vision.model) learns what empty squares and the two
sides' pieces look like from the image itself.
"""

from __future__ import annotations

import dataclasses
from typing import Final

import cv2
import numpy as np

from delta_vision.calibration import BoardCalibration

__all__ = ['FEATURE_FLOOR', 'FEATURE_NAMES', 'RELATIVE_L', 'SquareFeatures', 'PatchSampler',
           'extract', 'light_squares']

FEATURE_NAMES: Final = (
    'L', 'a', 'b',          # centre disc, CIE Lab after the lighting gain
    'dL_local',             # centre disc L minus the square's own corners' L
    'ring_dL',              # ring around the centre minus the corners (a piece's base edge)
    'edge',                 # log mean gradient magnitude of log luminance (disc and ring)
    'iso',                  # log mean smaller eigenvalue of the structure tensor (outlines)
    'spread',               # log std of L inside the disc (shading of a round piece)
)
FEATURE_FLOOR: Final = np.array([1.5, 0.8, 0.8, 1.5, 1.5, 0.06, 0.15, 0.06])
"""Smallest standard deviation of each feature (its measurement floor)."""
COLOUR: Final = (0, 1, 2)
"""The features that describe a piece's own colour (the same on either parity)."""
RELATIVE_L: Final = (3, 4)
"""The features that are an L relative to the square's own (they shift with the square)."""

DISC_R: Final = 0.24
"""Radius of the centre disc (squares)."""
RING_R: Final = 0.40
"""Outer radius of the ring around it (squares)."""
CORNER_IN: Final = 0.33
"""Corner patches: beyond this from the centre along both axes (squares) ..."""
CORNER_OUT: Final = 0.46
"""... and within this (the grid line and the neighbours stay out)."""
PRE_BLUR: Final = 0.8
"""Gaussian blur of the source image before resampling (px)."""
LIGHT_LEVEL: Final = 0.7
"""Luminance (0..1) the empty light squares are scaled to: exposure drops out."""


def light_squares() -> np.ndarray:
    """Return a (64,) bool array: True where the square is a light one (a1 is dark)."""
    sq = np.arange(64)
    return ((sq % 8) + (sq // 8)) % 2 == 1


@dataclasses.dataclass
class SquareFeatures:
    """The features of one image's 64 squares and what they were computed from."""

    x: np.ndarray
    """(64, len(FEATURE_NAMES)) features, python-chess square order (a1, b1, ..., h8)."""
    patches: np.ndarray
    """(64, size, size, 3) float32 BGR sampling patches after the lighting gain, 0..1."""
    frame: np.ndarray
    """(64, size, size, 3) float32 BGR patches of the squares themselves (no shift, no
    lighting gain), 0..1."""
    gain: np.ndarray
    """(64,) lighting gain applied to each square."""
    parity_contrast: float
    """Light minus dark squares' L among the empty ones, in units of their spread."""
    parity_pairs: tuple[int, int, int, int] = (0, 0, 0, 0)
    """Pairs of neighbouring empty squares (one light, one dark) where the light one is the
    lighter, where it is the darker, where it is clearly lighter, and all such pairs."""


class PatchSampler:
    """Resampling maps from one calibration into 64 square patches (cached per calibration)."""

    def __init__(self, calib: BoardCalibration, size: int = 32, lean_shift: float = 0.15,
                 lean_height: float = 1.0) -> None:
        """Precompute the maps: `size` px a square, sampling moved by lean_shift of the lean.

        The sampling patch of a square moves away from the nadir by `lean_shift` times the
        image shift of a point `lean_height` squares above the square's centre, at most 0.2
        of a square.
        """
        self.calib = calib
        self.size = int(size)
        s = self.size
        # Only the board's surroundings are prepared: a crop around the playing area. It is
        # shrunk first when a square spans far more pixels than a patch, and blurred a
        # little: resampled noise then has the same level at any sub-pixel phase (bilinear
        # interpolation between pixels averages noise, at pixels not).
        w, h = calib.image_size
        ring = calib.to_image(np.array([[-1.0, -1.0], [9.0, -1.0], [9.0, 9.0], [-1.0, 9.0],
                                        [4.0, -1.0], [9.0, 4.0], [4.0, 9.0], [-1.0, 4.0]]))
        x0 = int(np.clip(np.floor(ring[:, 0].min()), 0, w - 1))
        y0 = int(np.clip(np.floor(ring[:, 1].min()), 0, h - 1))
        x1 = int(np.clip(np.ceil(ring[:, 0].max()) + 1, x0 + 1, w))
        y1 = int(np.clip(np.ceil(ring[:, 1].max()) + 1, y0 + 1, h))
        self.crop = (x0, y0, x1, y1)
        self.prescale = min(1.0, 1.5 * s / max(calib.px_per_square, 1e-6))
        T = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
        cw, ch = x1 - x0, y1 - y0
        if self.prescale < 1.0:
            k = self.prescale
            self.src_size = (max(1, round(cw * k)), max(1, round(ch * k)))
            S = np.diag([self.src_size[0] / cw, self.src_size[1] / ch, 1.0])
        else:
            self.src_size = (cw, ch)
            S = np.eye(3)
        to_src = S @ T @ calib.homography
        g = (np.arange(s) + 0.5) / s - 0.5
        gu, gv = np.meshgrid(g, -g)       # patch rows from the square's far (higher v) edge
        centers = np.array([[(sq % 8) + 0.5, (sq // 8) + 0.5] for sq in range(64)])
        top = calib.lean(centers, lean_height)
        shift = lean_shift * (top - centers)
        n = np.linalg.norm(shift, axis=1, keepdims=True)
        shift = np.where(n > 0.2, shift * 0.2 / np.maximum(n, 1e-9), shift)
        self.shift = shift

        def maps(offsets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            u = (centers[:, 0] + offsets[:, 0])[:, None, None] + gu[None]
            v = (centers[:, 1] + offsets[:, 1])[:, None, None] + gv[None]
            uv = np.stack([u, v], axis=-1).reshape(-1, 1, 2)
            xy = cv2.perspectiveTransform(uv, to_src).reshape(64 * s, s, 2)
            return xy[..., 0].astype(np.float32), xy[..., 1].astype(np.float32)

        self._sample_maps = maps(shift)
        self._frame_maps = maps(np.zeros_like(shift))
        r = np.hypot(*np.meshgrid(g, g))
        ax, ay = np.abs(np.meshgrid(g, g))
        self.disc = r < DISC_R
        self.ring = (r >= DISC_R) & (r < RING_R)
        self.inner = r < RING_R
        self.corners = (ax > CORNER_IN) & (ay > CORNER_IN) & (ax < CORNER_OUT) & (ay < CORNER_OUT)
        q = np.zeros((s, s), dtype=np.uint8)
        h = s // 2
        q[:h, :h], q[:h, h:], q[h:, :h], q[h:, h:] = 0, 1, 2, 3
        self.corner_quadrant = q

    def prepare(self, image: np.ndarray) -> np.ndarray:
        """Return the image as the maps expect it: the crop, shrunk when large, blurred."""
        x0, y0, x1, y1 = self.crop
        image = image[y0:y1, x0:x1]
        if self.prescale < 1.0:
            image = cv2.resize(image, self.src_size, interpolation=cv2.INTER_AREA)
        return cv2.GaussianBlur(image, (0, 0), PRE_BLUR)

    def sample(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return the (64, s, s, 3) float32 sampling patches and square patches of a BGR image."""
        img = self.prepare(image)
        s = self.size
        out = []
        for mx, my in (self._sample_maps, self._frame_maps):
            p = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            f = p.reshape(64, s, s, 3).astype(np.float32)
            if image.dtype == np.uint8:
                f *= np.float32(1.0 / 255.0)
            out.append(f)
        return out[0], out[1]


def _fit_gain(centers: np.ndarray, lum: np.ndarray, empty: np.ndarray,
              light: np.ndarray) -> np.ndarray:
    """Return a smooth (quadric) lighting gain per square fitted on the empty squares.

    Each parity's empty centres are divided by their own median, so the two surfaces share
    one field; a robust (Tukey-weighted) least-squares quadric in (u, v); a constant when
    too few empty squares are known.
    """
    rel = np.full(64, np.nan)
    for par in (True, False):
        m = empty & (light == par)
        if m.sum() >= 2:
            rel[m] = lum[m] / max(np.median(lum[m]), 1e-6)
    ok = np.isfinite(rel)
    if ok.sum() < 10:
        return np.ones(64)
    u, v = (centers[:, 0] - 4.0) / 4.0, (centers[:, 1] - 4.0) / 4.0
    A = np.column_stack([np.ones(64), u, v, u * u, u * v, v * v])
    w = np.ones(int(ok.sum()))
    coef = np.zeros(6)
    for _ in range(5):
        Aw = A[ok] * w[:, None]
        coef, *_ = np.linalg.lstsq(Aw, rel[ok] * w, rcond=None)
        res = rel[ok] - A[ok] @ coef
        scale = 1.4826 * np.median(np.abs(res)) + 1e-3
        t = np.clip(res / (4.685 * scale), -1.0, 1.0)
        w = (1.0 - t * t) ** 2
    gain = A @ coef
    return np.clip(gain, 0.2, 5.0)


def _log_lum(p: np.ndarray) -> np.ndarray:
    """Return log luminance of BGR patches (..., 3) in 0..1."""
    y = 0.114 * p[..., 0] + 0.587 * p[..., 1] + 0.299 * p[..., 2]
    return np.log(y + 0.03)


def extract(sampler: PatchSampler, image: np.ndarray | tuple[np.ndarray, np.ndarray],
            empty: np.ndarray | None) -> SquareFeatures:
    """Compute the features of an image; `empty` (64,) bool marks squares believed empty.

    The believed-empty squares (from the position before the move: at most a few are
    wrong, the fit is robust to them) set the lighting gain; None: no gain. `image` may
    be the pair sampler.sample(image) returned, to sample once for several labellings.
    """
    patches, frame = image if isinstance(image, tuple) else sampler.sample(image)
    s = sampler.size
    light = light_squares()
    centers = np.array([[(sq % 8) + 0.5, (sq // 8) + 0.5] for sq in range(64)])
    lum_disc = np.exp(_log_lum(patches)[:, sampler.disc]).mean(axis=1)
    if empty is None:
        gain = np.ones(64)
    else:
        e = np.asarray(empty, dtype=bool)
        gain = _fit_gain(centers, lum_disc, e, light)
        # Exposure: the empty light squares' luminance to LIGHT_LEVEL.
        m = e & light
        if m.sum() >= 2:
            gain = gain * float(np.median(lum_disc[m] / gain[m])) / LIGHT_LEVEL
    patches = patches / gain[:, None, None, None].astype(np.float32)
    np.clip(patches, 0.0, 1.5, out=patches)

    inner = np.clip(patches[:, sampler.inner], 0, 1)        # (64, n, 3)
    n_i = inner.shape[1]
    lab = cv2.cvtColor(inner.reshape(64 * n_i, 1, 3), cv2.COLOR_BGR2LAB).reshape(64, n_i, 3)
    in_disc = sampler.disc[sampler.inner]
    disc_lab = lab[:, in_disc].mean(axis=1)
    ring_l = lab[:, ~in_disc, 0].mean(axis=1)
    # The corners of the square itself: the median of the four corner patches' L.
    g32 = gain.astype(np.float32)[:, None, None]
    cpx = np.clip(frame[:, sampler.corners] / g32, 0, 1)    # (64, n, 3)
    n_c = cpx.shape[1]
    cl = cv2.cvtColor(cpx.reshape(64 * n_c, 1, 3), cv2.COLOR_BGR2LAB).reshape(64, n_c, 3)[..., 0]
    quad = sampler.corner_quadrant[sampler.corners]
    corner_l = np.median(np.column_stack([cl[:, quad == q].mean(axis=1) for q in range(4)]),
                         axis=1)

    ll = _log_lum(patches).reshape(64 * s, s)
    sigma = max(0.6, 0.02 * s)
    ll = cv2.GaussianBlur(ll, (0, 0), sigma)
    gx = cv2.Sobel(ll, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(ll, cv2.CV_32F, 0, 1, ksize=3)
    mag = np.sqrt(gx * gx + gy * gy).reshape(64, s, s)
    ts = 1.5 * sigma
    jxx = cv2.GaussianBlur(gx * gx, (0, 0), ts)
    jyy = cv2.GaussianBlur(gy * gy, (0, 0), ts)
    jxy = cv2.GaussianBlur(gx * gy, (0, 0), ts)
    lmin = 0.5 * (jxx + jyy) - np.sqrt(0.25 * (jxx - jyy) ** 2 + jxy * jxy)
    lmin = np.maximum(lmin, 0.0).reshape(64, s, s)
    edge = np.log(mag[:, sampler.inner].mean(axis=1) + 1e-3)
    iso = np.log(lmin[:, sampler.inner].mean(axis=1) + 1e-5)
    spread = np.log(lab[:, in_disc, 0].std(axis=1) + 0.5)

    x = np.column_stack([disc_lab[:, 0], disc_lab[:, 1], disc_lab[:, 2],
                         disc_lab[:, 0] - corner_l, ring_l - corner_l, edge, iso, spread])
    contrast = 0.0
    pairs = (0, 0, 0, 0)
    if empty is not None:
        e = np.asarray(empty, dtype=bool)
        lo, hi = disc_lab[e & ~light, 0], disc_lab[e & light, 0]
        if lo.size >= 2 and hi.size >= 2:
            spread_l = max(0.5, 1.4826 * np.median(np.abs(np.concatenate(
                [lo - np.median(lo), hi - np.median(hi)]))))
            contrast = float((np.median(hi) - np.median(lo)) / spread_l)
            # Neighbouring empty squares, one light and one dark: which is lighter?
            lighter = darker = clear = total = 0
            for sq in range(64):
                for nb in ((sq + 1) if sq % 8 < 7 else -1, (sq + 8) if sq < 56 else -1):
                    if nb < 0 or not (e[sq] and e[nb]):
                        continue
                    lit, dim = (sq, nb) if light[sq] else (nb, sq)
                    d = (disc_lab[lit, 0] - disc_lab[dim, 0]) / spread_l
                    total += 1
                    lighter += int(d > 0.0)
                    darker += int(d < 0.0)
                    clear += int(d > 2.0)
            pairs = (lighter, darker, clear, total)
    return SquareFeatures(x=x.astype(np.float64), patches=patches, frame=frame, gain=gain,
                          parity_contrast=contrast, parity_pairs=pairs)
