"""Where the board is in the image: a homography from four corners or four ArUco markers.

Board coordinates ``(u, v)`` are in squares: ``u`` along the files (0 at the a-file's outer
edge, 8 at the h-file's), ``v`` along the ranks (0 at rank 1's outer edge, 8 at rank 8's);
``w`` is the height above the board, in squares too. Image pixels are ``(x, y)``, x right, y
down. The four corners are the OUTER corners of the 8x8 playing area beside a1, h1, h8 and
a8, in that order, so they fix the board's orientation as well: a1 may be at any corner of
the image, and a mirrored image (some webcams mirror) is read as well.

The camera's position over the board (where tall pieces lean from, see `lean`) comes from
the homography with the principal point at the image centre and a focal length either given,
recovered from the homography when the view is oblique enough to tell it, or assumed
(`DEFAULT_FOCAL_RATIO`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Mapping, Sequence

import cv2
import numpy as np

from delta_vision.errors import BoardNotFoundError

__all__ = [
    'BOARD_CORNERS_UV', 'CORNER_NAMES', 'DEFAULT_FOCAL_RATIO', 'BoardCalibration',
    'MarkerLayout', 'detect_markers', 'refine_corners',
]

CORNER_NAMES = ('a1', 'h1', 'h8', 'a8')
BOARD_CORNERS_UV = np.array([[0.0, 0.0], [8.0, 0.0], [8.0, 8.0], [0.0, 8.0]])
"""The playing area's outer corners beside a1, h1, h8, a8 in board coordinates (squares)."""

DEFAULT_FOCAL_RATIO = 0.9
"""Focal length over the image's longer side when nothing better is known: a D435's colour
camera at 640x480 has fx near 615 px (0.96), a 60-78 degree webcam 0.6-0.9."""

MIN_SQUARE_PX = 4.0
"""Smallest square side (pixels) a reading is attempted at."""

MIN_CORNER_ANGLE_DEG = 15.0
"""A corner angle of the quadrilateral below this (or above 180 minus it) is degenerate."""


@dataclasses.dataclass(frozen=True)
class MarkerLayout:
    """Where the four ArUco markers (DICT_4X4_50, ids 0..3 at a1, h1, h8, a8) lie.

    Each marker is a square of side `marker_side` (m), axis-aligned with the board, centred
    diagonally out from its corner of the playing area, `border` (m) beyond it plus half
    its side (delta_chess.board.BoardGeometry.marker_centers).
    """

    square: float = 0.028
    """Side of a square (m)."""
    border: float = 0.012
    """Frame between the playing area and the markers (m)."""
    marker_side: float = 0.024
    """Side of a marker's black square (m)."""
    ids: tuple[int, int, int, int] = (0, 1, 2, 3)
    """Marker ids at the a1, h1, h8 and a8 corners."""

    def __post_init__(self) -> None:
        """Check the sizes."""
        for name in ('square', 'border', 'marker_side'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0) or (name != 'border' and v == 0.0):
                raise ValueError(f'marker layout: {name} must be a finite number > 0, got {v}')
        if len(set(self.ids)) != 4 or any(not 0 <= i < 50 for i in self.ids):
            raise ValueError(f'marker layout: ids must be 4 distinct ids of DICT_4X4_50, '
                             f'got {self.ids}')

    def centers_uv(self) -> np.ndarray:
        """Return the four markers' centres in board coordinates (4, 2), a1 h1 h8 a8."""
        d = (self.border + 0.5 * self.marker_side) / self.square
        return np.array([[-d, -d], [8 + d, -d], [8 + d, 8 + d], [-d, 8 + d]])

    def corners_uv(self, index: int) -> np.ndarray:
        """Return the four corners of marker `index` (0..3) in board coordinates (4, 2)."""
        c = self.centers_uv()[index]
        h = 0.5 * self.marker_side / self.square
        return c + np.array([[-h, -h], [h, -h], [h, h], [-h, h]])


def detect_markers(image: np.ndarray) -> dict[int, np.ndarray]:
    """Return the DICT_4X4_50 markers found in a BGR or grey image: id -> corners (4, 2) px."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(
        cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), params)
    corners, ids, _ = detector.detectMarkers(gray)
    found: dict[int, np.ndarray] = {}
    if ids is None:
        return found
    for c, i in zip(corners, ids.ravel()):
        found.setdefault(int(i), np.asarray(c, dtype=np.float64).reshape(4, 2))
    return found


def _diagonal_center(quad: np.ndarray) -> np.ndarray:
    """Return the intersection of a quadrilateral's diagonals (its centre under perspective)."""
    p0, p1, p2, p3 = quad
    d1, d2 = p2 - p0, p3 - p1
    den = d1[0] * d2[1] - d1[1] * d2[0]
    if abs(den) < 1e-12:
        return quad.mean(axis=0)
    t = ((p1[0] - p0[0]) * d2[1] - (p1[1] - p0[1]) * d2[0]) / den
    return p0 + t * d1


def _camera_center(h_uv: np.ndarray, image_size: tuple[int, int],
                   focal_px: float | None) -> tuple[np.ndarray, float]:
    """Return the camera centre (u, v, w) in squares and the focal length used (px).

    The homography maps board (u, v, 1) to pixels; with K = [[f, 0, cx], [0, f, cy], [0, 0,
    1]] (cx, cy the image centre), K^-1 H = s [r1 r2 t]. Without a given f, f is solved
    from r1 . r2 = 0 and |r1| = |r2| when the view is oblique enough to tell it (both
    estimates agree within 25 %), else assumed.
    """
    w, h = image_size
    cx, cy = 0.5 * (w - 1), 0.5 * (h - 1)
    T = np.array([[1.0, 0.0, -cx], [0.0, 1.0, -cy], [0.0, 0.0, 1.0]])
    G = T @ h_uv
    G = G / np.linalg.norm(G[:, 0])
    f = focal_px
    if f is None:
        f = DEFAULT_FOCAL_RATIO * max(w, h)
        g = G
        est = []
        den1 = g[2, 0] * g[2, 1]
        if abs(den1) > 1e-12:
            f2 = -(g[0, 0] * g[0, 1] + g[1, 0] * g[1, 1]) / den1
            if f2 > 0:
                est.append(math.sqrt(f2))
        den2 = g[2, 1] ** 2 - g[2, 0] ** 2
        if abs(den2) > 1e-12:
            f2 = (g[0, 0] ** 2 + g[1, 0] ** 2 - g[0, 1] ** 2 - g[1, 1] ** 2) / den2
            if f2 > 0:
                est.append(math.sqrt(f2))
        if (len(est) == 2 and abs(est[0] - est[1]) < 0.25 * max(est)
                and 0.3 * max(w, h) < np.mean(est) < 4.0 * max(w, h)):
            f = float(np.mean(est))
    Kinv = np.array([[1.0 / f, 0.0, 0.0], [0.0, 1.0 / f, 0.0], [0.0, 0.0, 1.0]])
    M = Kinv @ G
    scale = 2.0 / (np.linalg.norm(M[:, 0]) + np.linalg.norm(M[:, 1]))
    r1, r2, t = M[:, 0] * scale, M[:, 1] * scale, M[:, 2] * scale
    if t[2] < 0:  # the board must lie in front of the camera
        r1, r2, t = -r1, -r2, -t
    r3 = np.cross(r1, r2)
    R = np.column_stack([r1, r2, r3])
    U, _, Vt = np.linalg.svd(R)
    R = U @ Vt
    center = -R.T @ t
    if center[2] < 0:  # w is measured towards the camera's side of the board
        center[2] = -center[2]
    return center, float(f)


@dataclasses.dataclass(frozen=True)
class BoardCalibration:
    """The board in one camera's image: homography, corners, the camera's position."""

    corners_px: np.ndarray
    """Outer corners beside a1, h1, h8, a8 (4, 2), pixels."""
    image_size: tuple[int, int]
    """(width, height) of the images it applies to, pixels."""
    homography: np.ndarray
    """Board (u, v, 1) in squares -> image pixels (x, y, 1), up to scale."""
    camera_uvw: np.ndarray
    """Camera centre over the board (u, v, w), squares."""
    focal_px: float
    """Focal length used for `camera_uvw` (px)."""
    source: str = 'corners'
    """'corners' or 'markers'."""

    @classmethod
    def from_corners(cls, corners: Sequence[Sequence[float]] | np.ndarray,
                     image_size: tuple[int, int], focal_px: float | None = None,
                     source: str = 'corners') -> BoardCalibration:
        """Build from the four outer corners (a1, h1, h8, a8) in pixels; check them.

        Raises BoardNotFoundError naming the problem: not 4 finite points, a corner
        outside the image, a degenerate (non-convex, collinear, tiny) quadrilateral.
        """
        w, h = int(image_size[0]), int(image_size[1])
        if w <= 0 or h <= 0:
            raise BoardNotFoundError(f'image size must be positive, got {image_size}')
        try:
            pts = np.asarray(corners, dtype=np.float64).reshape(4, 2)
        except (TypeError, ValueError):
            raise BoardNotFoundError(
                f'corners must be 4 (x, y) pixel pairs (a1, h1, h8, a8), got {corners!r}'
            ) from None
        if not np.all(np.isfinite(pts)):
            raise BoardNotFoundError(f'corners must be finite, got {pts.tolist()}')
        margin = max(2.0, 0.01 * math.hypot(w, h))
        for name, (x, y) in zip(CORNER_NAMES, pts):
            if not (-margin <= x <= w - 1 + margin and -margin <= y <= h - 1 + margin):
                raise BoardNotFoundError(
                    f'corner {name} ({x:.1f}, {y:.1f}) lies outside the {w}x{h} image')
        crosses = []
        for i in range(4):
            a, b, c = pts[i - 1], pts[i], pts[(i + 1) % 4]
            e1, e2 = b - a, c - b
            n1, n2 = np.linalg.norm(e1), np.linalg.norm(e2)
            if n1 < 8 * MIN_SQUARE_PX or n2 < 8 * MIN_SQUARE_PX:
                raise BoardNotFoundError(
                    f'the board is too small: a side of {min(n1, n2):.1f} px (at least '
                    f'{8 * MIN_SQUARE_PX:.0f} px, {MIN_SQUARE_PX:.0f} px a square)')
            crosses.append(float(e1[0] * e2[1] - e1[1] * e2[0]) / (n1 * n2))
        sines = np.array(crosses)
        min_sin = math.sin(math.radians(MIN_CORNER_ANGLE_DEG))
        if not (np.all(sines > min_sin) or np.all(sines < -min_sin)):
            raise BoardNotFoundError(
                'the corners do not form a convex quadrilateral in the order a1, h1, h8, a8 '
                f'(corner angles too sharp, crossed or collinear): {pts.round(1).tolist()}')
        H = cv2.getPerspectiveTransform(BOARD_CORNERS_UV.astype(np.float32),
                                        pts.astype(np.float32)).astype(np.float64)
        center, f = _camera_center(H, (w, h), focal_px)
        return cls(pts, (w, h), H, center, f, source)

    @classmethod
    def from_markers(cls, image: np.ndarray, layout: MarkerLayout | None = None,
                     focal_px: float | None = None,
                     found: Mapping[int, np.ndarray] | None = None) -> BoardCalibration:
        """Find the four markers in a BGR image and calibrate from them.

        Raises BoardNotFoundError naming the markers that are missing.
        """
        layout = MarkerLayout() if layout is None else layout
        markers = detect_markers(image) if found is None else dict(found)
        missing = [(i, n) for i, n in zip(layout.ids, CORNER_NAMES) if i not in markers]
        if missing:
            names = ', '.join(f'{i} ({n})' for i, n in missing)
            seen = sorted(markers)
            raise BoardNotFoundError(
                f'board markers not found: id {names} of DICT_4X4_50 missing '
                f'(seen: {seen if seen else "none"}); hidden, out of view or too small?')
        quads = [markers[i] for i in layout.ids]
        centers = np.array([_diagonal_center(q) for q in quads])
        H0 = cv2.getPerspectiveTransform(layout.centers_uv().astype(np.float32),
                                         centers.astype(np.float32)).astype(np.float64)
        # Refine with the markers' corners: each detected corner to the nearest corner of
        # its marker's square (no convention on the markers' rotation is needed).
        Hinv = np.linalg.inv(H0)
        src, dst = [], []
        for k, q in enumerate(quads):
            expected = layout.corners_uv(k)
            uv = cv2.perspectiveTransform(q.reshape(-1, 1, 2), Hinv).reshape(-1, 2)
            tol = 0.3 * layout.marker_side / layout.square
            for p_img, p_uv in zip(q, uv):
                d = np.linalg.norm(expected - p_uv, axis=1)
                j = int(np.argmin(d))
                if d[j] < tol:
                    src.append(expected[j])
                    dst.append(p_img)
        H = H0
        if len(src) >= 12:
            Hr, _ = cv2.findHomography(np.array(src), np.array(dst), 0)
            if Hr is not None:
                H = np.asarray(Hr, dtype=np.float64)
        corners = cv2.perspectiveTransform(BOARD_CORNERS_UV.reshape(-1, 1, 2), H).reshape(4, 2)
        h_img, w_img = image.shape[:2]
        return cls.from_corners(corners, (w_img, h_img), focal_px, source='markers')

    # --- mapping ------------------------------------------------------------------------
    def to_image(self, uv: np.ndarray) -> np.ndarray:
        """Map board points (n, 2) in squares to pixels (n, 2)."""
        pts = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        return cv2.perspectiveTransform(pts, self.homography).reshape(-1, 2)

    def to_board(self, xy: np.ndarray) -> np.ndarray:
        """Map pixels (n, 2) to board points (n, 2) in squares."""
        pts = np.asarray(xy, dtype=np.float64).reshape(-1, 1, 2)
        return cv2.perspectiveTransform(pts, np.linalg.inv(self.homography)).reshape(-1, 2)

    @property
    def px_per_square(self) -> float:
        """Mean side of a square in the image (pixels)."""
        p = self.corners_px
        sides = [np.linalg.norm(p[(i + 1) % 4] - p[i]) for i in range(4)]
        return float(np.mean(sides) / 8.0)

    @property
    def nadir_uv(self) -> np.ndarray:
        """Board point straight below the camera (u, v), squares (may lie off the board)."""
        return self.camera_uvw[:2].copy()

    def lean(self, uv: np.ndarray, height: float) -> np.ndarray:
        """Return where a point `height` squares above board points uv (n, 2) appears (n, 2).

        The camera sees the point along its ray; projected onto the board it lies further
        from the nadir by the factor w / (w - height), w the camera's height.
        """
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        cw = float(self.camera_uvw[2])
        k = cw / max(cw - height, 1e-6)
        return self.nadir_uv + (uv - self.nadir_uv) * k

    def scaled(self, factor: float) -> BoardCalibration:
        """Return the calibration for the image resized by `factor`."""
        S = np.diag([factor, factor, 1.0])
        size = (max(1, round(self.image_size[0] * factor)),
                max(1, round(self.image_size[1] * factor)))
        return dataclasses.replace(self, corners_px=self.corners_px * factor, image_size=size,
                                   homography=S @ self.homography,
                                   focal_px=self.focal_px * factor)


def _grey(image: np.ndarray) -> np.ndarray:
    """Return a float32 grey image 0..1 of a BGR (uint8 or float32 0..1) or grey image."""
    g = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    g = g.astype(np.float32)
    return g * np.float32(1.0 / 255.0) if image.dtype == np.uint8 else g


def _project(corners: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Map board points uv (n, 2) to pixels through the homography of 8 corner coordinates."""
    H = cv2.getPerspectiveTransform(BOARD_CORNERS_UV.astype(np.float32),
                                    corners.reshape(4, 2).astype(np.float32))
    return cv2.perspectiveTransform(uv.reshape(-1, 1, 2), H).reshape(-1, 2)


def refine_corners(image: np.ndarray, calib: BoardCalibration,
                   max_shift: float = 0.6) -> tuple[BoardCalibration, dict[str, float]]:
    """Return the calibration moved onto the board's own grid, and what the fit found.

    The 49 inner crossings of the grid lines each show a 2 x 2 checker (light squares at
    the crossing's known parity); the four corners (eight numbers) are moved by Gauss-Newton
    so that the image around every crossing fits a checker there (each crossing with its
    own contrast and level, weighted by how clearly it shows one: a piece or a shadow over a
    crossing counts little), first on a blurred image with wide windows (a click a few
    pixels off, up to a third of a square), then finer. Corners a person clicks, or
    markers, are a few pixels off; the reading samples each square's middle third, so a
    tenth of a square matters on small images.

    The refined calibration is returned only when the fit is clear (most crossings show a
    checker of the expected parity) and moved every corner by less than `max_shift` squares;
    otherwise the calibration given, unchanged. The dict says: 'moved' (largest corner
    move, px), 'crossings' (clear crossings of 49), 'accepted' (1 or 0).
    """
    grey = _grey(image)
    h_img, w_img = grey.shape
    px = calib.px_per_square
    ij = np.array([(i, j) for j in range(1, 8) for i in range(1, 8)], dtype=np.float64)
    parity = np.where((ij[:, 0] + ij[:, 1]) % 2 == 1, 1.0, -1.0)   # light square up-right
    theta0 = np.asarray(calib.corners_px, dtype=np.float64).reshape(8).copy()
    theta = theta0.copy()
    info = {'moved': 0.0, 'crossings': 0.0, 'accepted': 0.0}
    clear = np.zeros(len(ij), dtype=bool)
    for sigma_sq, win in ((0.22, 0.45), (0.12, 0.32), (0.05, 0.2)):
        sig = max(0.7, sigma_sq * px)
        g = cv2.GaussianBlur(grey, (0, 0), sig)
        gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3) * np.float32(0.125)
        gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3) * np.float32(0.125)
        off = (np.arange(6) - 2.5) / 3.0 * win
        du, dv = np.meshgrid(off, off)
        du, dv = du.ravel(), dv.ravel()
        uv = (ij[:, None, :] + np.stack([du, dv], axis=-1)[None]).reshape(-1, 2)
        tmpl = (np.sign(du) * np.sign(dv))[None, :] * parity[:, None]     # (49, 36)
        n_pts = len(ij)

        for _ in range(8):
            p = _project(theta, uv)
            if not (np.all(np.isfinite(p)) and p[:, 0].min() > -1 and p[:, 1].min() > -1
                    and p[:, 0].max() < w_img and p[:, 1].max() < h_img):
                return calib, info
            mx = p[:, 0].astype(np.float32).reshape(1, -1)
            my = p[:, 1].astype(np.float32).reshape(1, -1)
            val = cv2.remap(g, mx, my, cv2.INTER_LINEAR).reshape(n_pts, -1).astype(np.float64)
            vx = cv2.remap(gx, mx, my, cv2.INTER_LINEAR).reshape(-1).astype(np.float64)
            vy = cv2.remap(gy, mx, my, cv2.INTER_LINEAR).reshape(-1).astype(np.float64)
            a = (val * tmpl).mean(axis=1)
            b = val.mean(axis=1)
            res = val - a[:, None] * tmpl - b[:, None]
            noise = np.sqrt((res ** 2).mean(axis=1)) + 1e-4
            snr = a / noise
            clear = snr > 1.0
            w = np.clip(snr, 0.0, 4.0) / noise            # per crossing
            if not np.any(w > 0):
                return calib, info
            eps = 0.05
            dp = np.empty((len(p), 8))
            for k in range(8):
                t = theta.copy()
                t[k] += eps
                q = _project(t, uv)
                dp[:, k] = ((q - p) / eps * np.column_stack([vx, vy])).sum(axis=1)
            wk = np.repeat(w, tmpl.shape[1])
            JtJ = (dp * wk[:, None]).T @ dp
            Jtr = (dp * wk[:, None]).T @ res.reshape(-1)
            JtJ += np.eye(8) * (1e-3 * np.trace(JtJ) / 8.0 + 1e-12)
            step = -np.linalg.solve(JtJ, Jtr)
            limit = 0.1 * px
            if np.abs(step).max() > limit:
                step *= limit / np.abs(step).max()
            theta = theta + step
            if np.abs(step).max() < 0.02:
                break
    moved = float(np.abs(theta - theta0).reshape(4, 2).max())
    info = {'moved': moved, 'crossings': float(clear.sum()), 'accepted': 0.0}
    if moved > max_shift * px or clear.sum() < 25:
        return calib, info
    try:
        out = BoardCalibration.from_corners(theta.reshape(4, 2), calib.image_size,
                                            calib.focal_px, calib.source)
    except BoardNotFoundError:
        return calib, info
    info['accepted'] = 1.0
    return out, info
