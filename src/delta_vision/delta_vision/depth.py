"""Piece heights from a depth image aligned to colour: what a promoted pawn became.

The board's plane is fitted (robustly) to the depth of squares believed empty; a square's
piece height is a high percentile of the heights above that plane of the points whose foot
on the plane lies within the piece's footprint around the square's centre (a tall piece's
top stands straight above its base, wherever the camera sees it). Heights come out in
squares (the square's side measured on the same plane), so a set's proportions apply at
any scale; the pieces of known type on the board calibrate the percentile's bias.
"""

from __future__ import annotations

from typing import Iterable, Mapping, Sequence

import numpy as np

from delta_vision.calibration import BoardCalibration

__all__ = ['BoardPlane', 'fit_plane', 'promotion_type', 'square_heights']

FOOTPRINT_R = 0.3
"""Radius around a square's centre whose points count for its piece (squares)."""
TOP_PERCENTILE = 97.0
"""The piece's height: this percentile of its points' heights."""


class BoardPlane:
    """The board's plane in the camera frame and its board coordinates."""

    def __init__(self, normal: np.ndarray, offset: float, origin: np.ndarray, eu: np.ndarray,
                 ev: np.ndarray) -> None:
        """Plane n.x = offset (unit n towards the camera), the a1 corner, a square along u, v."""
        self.normal = normal
        self.offset = offset
        self.origin = origin
        self.eu = eu
        self.ev = ev
        self.square_m = 0.5 * (float(np.linalg.norm(eu)) + float(np.linalg.norm(ev)))

    def height(self, pts: np.ndarray) -> np.ndarray:
        """Return heights above the plane (m) of camera-frame points (n, 3)."""
        return pts @ self.normal - self.offset

    def board_uv(self, pts: np.ndarray) -> np.ndarray:
        """Return board coordinates (n, 2) of the feet of points (n, 3) on the plane."""
        feet = pts - np.outer(self.height(pts), self.normal)
        A = np.column_stack([self.eu, self.ev])
        uv, *_ = np.linalg.lstsq(A, (feet - self.origin).T, rcond=None)
        return uv.T


def _points(depth_m: np.ndarray, K: np.ndarray, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Return camera-frame points (n, 3) of pixels (xs, ys), NaN rows where no depth."""
    h, w = depth_m.shape
    xi = np.clip(np.round(xs).astype(int), 0, w - 1)
    yi = np.clip(np.round(ys).astype(int), 0, h - 1)
    z = depth_m[yi, xi].astype(np.float64)
    x = (xi - K[0, 2]) / K[0, 0] * z
    y = (yi - K[1, 2]) / K[1, 1] * z
    return np.column_stack([x, y, z])


def _ray_plane(K: np.ndarray, px: np.ndarray, n: np.ndarray, d: float) -> np.ndarray:
    rays = np.column_stack([(px[:, 0] - K[0, 2]) / K[0, 0], (px[:, 1] - K[1, 2]) / K[1, 1],
                            np.ones(len(px))])
    t = d / (rays @ n)
    return rays * t[:, None]


def fit_plane(depth_m: np.ndarray, K: np.ndarray, calib: BoardCalibration,
              empty: np.ndarray) -> BoardPlane | None:
    """Fit the board's plane to the depth of the empty squares' middles; None if too few."""
    g = np.linspace(-0.3, 0.3, 5)
    gu, gv = np.meshgrid(g, g)
    uv = []
    for sq in np.flatnonzero(empty):
        uv.append(np.column_stack([(sq % 8) + 0.5 + gu.ravel(), (sq // 8) + 0.5 + gv.ravel()]))
    if len(uv) < 4:
        return None
    px = calib.to_image(np.vstack(uv))
    pts = _points(depth_m, K, px[:, 0], px[:, 1])
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) < 30:
        return None
    keep = np.ones(len(pts), dtype=bool)
    n, d = np.array([0.0, 0.0, 1.0]), 0.0
    for _ in range(3):
        c = pts[keep].mean(axis=0)
        _, _, vt = np.linalg.svd(pts[keep] - c, full_matrices=False)
        n = vt[2] if vt[2][2] > 0 else -vt[2]    # normal pointing away from the camera
        d = float(n @ c)
        res = np.abs(pts @ n - d)
        keep = res <= max(3.0 * 1.4826 * float(np.median(res[keep])), 1e-4)
    n_cam = -n                                   # towards the camera
    corners = _ray_plane(K, calib.to_image(np.array([[0.0, 0.0], [8.0, 0.0], [0.0, 8.0]])),
                         n, d)
    return BoardPlane(n_cam, -d, corners[0], (corners[1] - corners[0]) / 8.0,
                      (corners[2] - corners[0]) / 8.0)


def square_heights(depth_m: np.ndarray, K: np.ndarray, calib: BoardCalibration,
                   plane: BoardPlane, squares: Iterable[int]) -> dict[int, float]:
    """Return the piece height (squares) on each square that shows one (>= 12 points)."""
    out: dict[int, float] = {}
    for sq in squares:
        cu, cv = (sq % 8) + 0.5, (sq // 8) + 0.5
        # every pixel of a window that covers the square and where its piece's top can be
        box = calib.to_image(np.array([[cu + a, cv + b] for a in (-1.6, 1.6)
                                       for b in (-1.6, 1.6)]))
        x0, y0 = np.floor(box.min(axis=0)).astype(int)
        x1, y1 = np.ceil(box.max(axis=0)).astype(int)
        h, w = depth_m.shape
        x0, x1 = max(x0, 0), min(x1, w - 1)
        y0, y1 = max(y0, 0), min(y1, h - 1)
        if x1 <= x0 or y1 <= y0:
            continue
        ys, xs = np.mgrid[y0:y1 + 1, x0:x1 + 1]
        pts = _points(depth_m, K, xs.ravel().astype(float), ys.ravel().astype(float))
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if len(pts) == 0:
            continue
        uv = plane.board_uv(pts)
        near = np.hypot(uv[:, 0] - cu, uv[:, 1] - cv) < FOOTPRINT_R
        hts = plane.height(pts[near]) / plane.square_m
        hts = hts[hts > 0.15]
        if len(hts) >= 12:
            out[int(sq)] = float(np.percentile(hts, TOP_PERCENTILE))
    return out


def promotion_type(measured: float, known: Mapping[int, Sequence[float]],
                   nominal: Mapping[int, float], candidates: Iterable[int]) -> int | None:
    """Return the candidate piece type whose height fits the measured one clearly, or None.

    `nominal` gives each type's height (squares); `known` the measured heights of pieces of
    each type on the board (either side). A type seen on the board is expected at its own
    measured height; the others at their nominal height times the set's scale. The scale is
    the mean of each seen type's median measured/nominal ratio and of 1 (the nominal set),
    which counts as one more type: a type's ratio is off by a few per cent by the shape of
    its top alone (a king's cross reads low, a rook's flat top high), so kings alone tell the
    scale only half way. The nearest candidate wins when the measured height lies nearer to
    it than a third of the gap to the next candidate on the same side (a height above a
    knight's is farther still from a rook's); beyond the highest or lowest candidate, the
    gap to its neighbour on the other side sets the tolerance.
    """
    per_type = []
    for t, ms in known.items():
        r = [m / nominal[t] for m in ms if m > 0] if nominal.get(t, 0.0) > 0 else []
        if r:
            per_type.append(float(np.median(r)))
    scale = (1.0 + sum(per_type)) / (1.0 + len(per_type))
    expect = {t: (float(np.median(known[t])) if known.get(t) else nominal[t] * scale)
              for t in candidates}
    if not expect:
        return None
    best = min(expect, key=lambda t: abs(measured - expect[t]))
    side = measured - expect[best]
    gaps = [abs(expect[t] - expect[best]) for t in expect
            if t != best and (expect[t] - expect[best]) * side > 0]
    if not gaps:
        gaps = [abs(expect[t] - expect[best]) for t in expect if t != best]
    if not gaps or abs(side) < min(gaps) / 3.0:
        return best
    return None
