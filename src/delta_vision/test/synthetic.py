"""Quick top-down test boards for the reader's unit tests (not a renderer: discs on squares)."""

from __future__ import annotations

import chess
import cv2
import numpy as np

from delta_vision.calibration import BOARD_CORNERS_UV


def draw(fen: str, corners: np.ndarray | None = None, size: tuple[int, int] = (640, 480),
         light: tuple[int, int, int] = (190, 215, 225), dark: tuple[int, int, int] = (70, 110,
                                                                                     140),
         white: tuple[int, int, int] = (240, 240, 235), black: tuple[int, int, int] = (35, 30,
                                                                                     30),
         noise: float = 3.0, seed: int = 0, px: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """Return a BGR image of the position and its corners (a1, h1, h8, a8) in pixels."""
    rng = np.random.default_rng(seed)
    board = chess.Board(fen)
    n = 8 * px
    top = np.zeros((n + 2 * px, n + 2 * px, 3), np.uint8)
    top[:] = (60, 60, 60)
    for sq in range(64):
        f, r = sq % 8, sq // 8
        col = light if (f + r) % 2 else dark
        x0, y0 = px + f * px, px + (7 - r) * px
        top[y0:y0 + px, x0:x0 + px] = col
    for sq, piece in board.piece_map().items():
        f, r = sq % 8, sq // 8
        cx, cy = px + f * px + px // 2, px + (7 - r) * px + px // 2
        body = white if piece.color else black
        rad = int(px * (0.26 + 0.02 * piece.piece_type))
        cv2.circle(top, (cx + 2, cy + 2), rad, (20, 20, 20), -1, cv2.LINE_AA)
        cv2.circle(top, (cx, cy), rad, tuple(int(c * 0.7) for c in body), -1, cv2.LINE_AA)
        cv2.circle(top, (cx, cy), int(rad * 0.8), body, -1, cv2.LINE_AA)
        cv2.circle(top, (cx - rad // 4, cy - rad // 4), max(1, rad // 5),
                   tuple(min(255, c + 40) for c in body), -1, cv2.LINE_AA)
    if corners is None:
        w, h = size
        side = 0.8 * min(w, h)
        x0, y0 = (w - side) / 2, (h - side) / 2
        corners = np.array([[x0, y0 + side], [x0 + side, y0 + side], [x0 + side, y0],
                            [x0, y0]])
    corners = np.asarray(corners, dtype=np.float64)
    src = np.array([[px + u * px, px + (8 - v) * px] for u, v in BOARD_CORNERS_UV],
                   dtype=np.float32)
    H = cv2.getPerspectiveTransform(src, corners.astype(np.float32))
    img = cv2.warpPerspective(top, H, size, flags=cv2.INTER_AREA,
                              borderValue=(50, 50, 50))
    img = img.astype(np.float32) + rng.normal(0.0, noise, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8), corners
