"""The debug image: the calibrated grid and the per-square reading drawn on the camera image."""

from __future__ import annotations

import chess
import cv2
import numpy as np

from delta_vision.calibration import BoardCalibration

__all__ = ['draw_reading']

_STATUS_COLOURS = {'ok': (60, 200, 60), 'no_change': (200, 200, 60)}


def draw_reading(image: np.ndarray, calib: BoardCalibration, squares: str, status: str,
                 move: str = '', text: str = '') -> np.ndarray:
    """Return a copy of a BGR image with the grid, each square's reading and the status.

    Empty squares get nothing, white and black readings a filled white or black dot with
    the other colour's rim, unreadable squares a red cross; the move's squares are framed
    green; the status and `text` are written at the top.
    """
    out = image.copy()
    lines = []
    for i in range(9):
        lines.append(calib.to_image(np.array([[i, 0.0], [i, 8.0]])))
        lines.append(calib.to_image(np.array([[0.0, i], [8.0, i]])))
    for a, b in lines:
        cv2.line(out, tuple(int(round(c)) for c in a), tuple(int(round(c)) for c in b),
                 (0, 200, 255), 1, cv2.LINE_AA)
    a1 = calib.to_image(np.array([[0.5, 0.5]]))[0]
    cv2.putText(out, 'a1', (int(a1[0]) - 8, int(a1[1]) + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                (0, 200, 255), 1, cv2.LINE_AA)
    r = max(2, int(0.18 * calib.px_per_square))
    centres = calib.to_image(np.array([[(s % 8) + 0.5, (s // 8) + 0.5] for s in range(64)]))
    for sq, ch in enumerate(squares[:64]):
        x, y = (int(round(c)) for c in centres[sq])
        if ch == 'w':
            cv2.circle(out, (x, y), r, (255, 255, 255), -1, cv2.LINE_AA)
            cv2.circle(out, (x, y), r, (0, 0, 0), 1, cv2.LINE_AA)
        elif ch == 'b':
            cv2.circle(out, (x, y), r, (0, 0, 0), -1, cv2.LINE_AA)
            cv2.circle(out, (x, y), r, (255, 255, 255), 1, cv2.LINE_AA)
        elif ch == '?':
            cv2.line(out, (x - r, y - r), (x + r, y + r), (0, 0, 255), 2)
            cv2.line(out, (x - r, y + r), (x + r, y - r), (0, 0, 255), 2)
    if move and len(move) >= 4 and move != '0000':
        for name in (move[0:2], move[2:4]):
            sq = chess.parse_square(name)
            f, k = sq % 8, sq // 8
            quad = calib.to_image(np.array([[f, k], [f + 1, k], [f + 1, k + 1], [f, k + 1]]))
            cv2.polylines(out, [np.round(quad).astype(np.int32)], True, (0, 255, 0), 2,
                          cv2.LINE_AA)
    colour = _STATUS_COLOURS.get(status, (0, 0, 255))
    label = f'{status} {move}'.strip()
    cv2.rectangle(out, (0, 0), (out.shape[1], 18), (0, 0, 0), -1)
    cv2.putText(out, f'{label}  {text}'[:110], (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour,
                1, cv2.LINE_AA)
    return out
