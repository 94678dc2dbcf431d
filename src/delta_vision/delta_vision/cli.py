r"""`delta vision`: read the board from saved images (check a camera and a calibration).

    delta vision infer-move --image AFTER [--before BEFORE] --fen FEN \
        --corners A1X A1Y H1X H1Y H8X H8Y A8X A8Y [--depth DEPTH --intrinsics FX FY CX CY]
    delta vision read-board --image IMG --corners ... [--fen FEN]

The corners are the pixel coordinates (x right, y down) of the outer corners of the 8x8
playing area beside a1, h1, h8 and a8 (so a1 may be at any corner of the image); --markers
instead finds the board's four ArUco markers. infer-move prints one JSON object: move (UCI
or null), status (ok, ambiguous, no_change, illegal, no_board, occluded), confidence (0..1),
alternatives ([uci, probability], '0000' for no move), reason and the per-square reading.
Bad arguments: one error line on stderr, exit code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import NoReturn, Sequence

import cv2
import numpy as np

from delta_vision.calibration import BoardCalibration, MarkerLayout, refine_corners
from delta_vision.errors import BoardNotFoundError, VisionError
from delta_vision.reader import BoardReader, MoveReading, ReaderConfig

__all__ = ['main']


class UsageError(Exception):
    """A bad argument: reported in one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise UsageError(f'{self.prog}: {message} (see --help)')


def _read_image(path: str, what: str) -> np.ndarray:
    img = cv2.imread(path, cv2.IMREAD_COLOR)
    if img is None:
        raise UsageError(f'cannot read the {what} image {path!r} (missing, or not a PNG/JPEG '
                         'image)')
    return img


def _calibration(args: argparse.Namespace, image: np.ndarray,
                 focal: float | None = None) -> BoardCalibration:
    """Return the calibration from --corners or --markers (BoardNotFoundError if none)."""
    size = (image.shape[1], image.shape[0])
    if args.markers:
        layout = MarkerLayout(square=args.square_m, border=args.border_m,
                              marker_side=args.marker_m)
        return BoardCalibration.from_markers(image, layout, focal)
    calib = BoardCalibration.from_corners(np.array(args.corners).reshape(4, 2), size, focal)
    if not args.no_refine:
        calib, _ = refine_corners(image, calib)
    return calib


def _add_common(p: argparse.ArgumentParser) -> None:
    cal = p.add_mutually_exclusive_group(required=True)
    cal.add_argument('--corners', type=float, nargs=8,
                     metavar=('A1X', 'A1Y', 'H1X', 'H1Y', 'H8X', 'H8Y', 'A8X', 'A8Y'),
                     help='outer corners of the playing area beside a1, h1, h8, a8 (pixels)')
    cal.add_argument('--markers', action='store_true',
                     help='find the four ArUco markers (DICT_4X4_50 ids 0..3 at a1, h1, h8, '
                     'a8) instead of giving corners')
    p.add_argument('--no-refine', action='store_true',
                   help="use the corners exactly as given (by default they are moved onto the "
                   "board's grid lines when the image shows them clearly)")
    p.add_argument('--square-m', type=float, default=0.028,
                   help='with --markers: square side (m, default %(default)s)')
    p.add_argument('--border-m', type=float, default=0.012,
                   help='with --markers: playing area to marker gap (m, default %(default)s)')
    p.add_argument('--marker-m', type=float, default=0.024,
                   help='with --markers: marker side (m, default %(default)s)')


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog='delta vision', description=__doc__,
                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest='command', required=True, parser_class=_Parser)
    im = sub.add_parser('infer-move', help='read the move made from a position',
                        description='Read the move made from position FEN in image AFTER '
                        '(and BEFORE, when given); print one JSON object.')
    im.add_argument('--image', required=True, help='image after the move (PNG or JPEG)')
    im.add_argument('--before', help='image before the move, same camera (optional)')
    im.add_argument('--fen', required=True, help='the position before the move (full FEN)')
    im.add_argument('--depth', help='depth aligned to AFTER, 16-bit PNG in millimetres (0: '
                    'none), to tell a promoted piece by its height (needs --intrinsics)')
    im.add_argument('--intrinsics', type=float, nargs=4, metavar=('FX', 'FY', 'CX', 'CY'),
                    help="the colour camera's focal lengths and principal point (pixels)")
    _add_common(im)
    rb = sub.add_parser('read-board', help='print the per-square reading of an image',
                        description='Print each square of IMG as empty, white or black with '
                        'scores (JSON).')
    rb.add_argument('--image', required=True, help='image (PNG or JPEG)')
    rb.add_argument('--fen', help='a position the board is close to: squares are modelled on '
                    'it (optional)')
    _add_common(rb)
    return parser


def _infer(args: argparse.Namespace) -> dict:
    after = _read_image(args.image, 'after')
    before = _read_image(args.before, 'before') if args.before else None
    if before is not None and before.shape != after.shape:
        raise UsageError(f'the before image is {before.shape[1]}x{before.shape[0]} px and the '
                         f'after image {after.shape[1]}x{after.shape[0]}: they must come from '
                         'the same camera at the same resolution')
    try:
        import chess

        chess.Board(args.fen)
    except ValueError as exc:
        raise UsageError(f'invalid --fen {args.fen!r}: {exc}') from None
    depth, K = _depth(args, after)
    try:
        calib = _calibration(args, after, None if K is None else float(K[0, 0]))
    except BoardNotFoundError as exc:
        return MoveReading(None, 'no_board', 0.0, [], '?' * 64, str(exc)).to_json()
    reading = BoardReader(calib, ReaderConfig()).infer_move(after, args.fen, before, depth, K)
    return reading.to_json()


def _depth(args: argparse.Namespace, after: np.ndarray
           ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Return the depth (metres, NaN where none) and K from --depth and --intrinsics."""
    K = None
    if args.intrinsics is not None:
        fx, fy, cx, cy = args.intrinsics
        if not (fx > 0 and fy > 0):
            raise UsageError(f'--intrinsics: focal lengths must be > 0, got {fx}, {fy}')
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    if args.depth is None:
        return None, K
    if K is None:
        raise UsageError("--depth needs --intrinsics FX FY CX CY (the colour camera's)")
    raw = cv2.imread(args.depth, cv2.IMREAD_ANYDEPTH)
    if raw is None or raw.ndim != 2:
        raise UsageError(f'cannot read the depth image {args.depth!r} (a one-channel 16-bit '
                         'PNG in millimetres)')
    if raw.shape != after.shape[:2]:
        raise UsageError(f'the depth image is {raw.shape[1]}x{raw.shape[0]} px and the after '
                         f'image {after.shape[1]}x{after.shape[0]}: it must be aligned to it')
    depth = raw.astype(np.float32) * np.float32(0.001)
    depth[raw == 0] = np.nan
    return depth, K


def _read(args: argparse.Namespace) -> dict:
    image = _read_image(args.image, 'board')
    try:
        calib = _calibration(args, image)
    except BoardNotFoundError as exc:
        return {'status': 'no_board', 'reason': str(exc), 'squares': '?' * 64}
    return BoardReader(calib, ReaderConfig()).read_board(image, args.fen).to_json()


def main(argv: Sequence[str] | None = None) -> int:
    """Run `delta vision ...`; return the exit code (2 for bad arguments)."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    try:
        if args_list and args_list[0] in ('-h', '--help'):
            _parser().print_help()
            return 0
        args = _parser().parse_args(args_list)
        if args.command == 'infer-move':
            out = _infer(args)
        else:
            out = _read(args)
    except UsageError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    except VisionError as exc:   # an invalid position, an unusable image
        print(f'delta vision {args_list[0]}: {exc}', file=sys.stderr)
        return 2
    except ValueError as exc:    # e.g. a marker layout that makes no sense
        print(f'delta vision: {exc}', file=sys.stderr)
        return 2
    print(json.dumps(out))
    return 0


if __name__ == '__main__':
    sys.exit(main())
