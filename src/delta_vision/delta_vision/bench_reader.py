"""The board reader's accuracy benchmark: positions of real games, rendered with perturbations.

Positions come from the committed Stockfish self-play games (data/selfplay.pgn, made by
delta_vision.selfplay), each with the move played from it. Each is rendered before and after
its move by delta_vision.render with a random perturbation (its `perturb`: light level and
direction, shadows, fall-off, tint, noise, blur, JPEG, vignetting, pieces off centre up to
6 mm, the camera off by millimetres and a degree, piece and board colour schemes, wood or
paper textures, gloss) in one of four camera settings:

- ``d435``: the simulated robot's camera (render.DEFAULT_MOUNT), 640x480;
- ``webcam``: a wide-angle webcam 0.27-0.40 m almost straight above the board (up to 6
  degrees off), turned to any angle about its axis (a1 in any corner of the image), with
  lens distortion the reader is not told about, 640x480: tall pieces lean up to a square
  into their neighbours;
- ``webcam_hd`` and ``webcam_small``: the same at 1280x720 and 320x240;
- ``webcam_hard`` (drawn apart, `choose_cases(hard=...)`): harder than a user's photograph
  where it can be: a wider lens 0.20-0.32 m above the board (tall pieces lean further into
  the next square), a taller set (heights x1.0-1.16, bases x1.0-1.2), JPEG 60-75 always,
  uneven light (the strongest fall-off, low light, glare half the time, strong vignetting), mostly
  strong wood grain, and colour schemes of the pieces and the board used nowhere else.

The reader is given the rendered image's true corners plus a person's click error (2 px
standard deviation per coordinate), refined on the board's grid (calibration.refine_corners,
as the CLI does) and reads each position twice, with the image before the move and without
it. Reported:
right moves, wrong moves applied (status ok with another move: must be 0), abstentions by
status, the same per kind of move and per setting, and the reader's latency per 640x480
frame (median, p99). `delta bench --only board_reader` runs it.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import importlib.resources
import json
import math
from pathlib import Path
import sys
import time
from typing import Any, Iterator, Sequence

import chess
import chess.pgn
import numpy as np

from delta_chess.board import BoardGeometry
from delta_vision import render
from delta_vision.calibration import BoardCalibration, refine_corners
from delta_vision.reader import BoardReader, move_kind, ReaderConfig

__all__ = ['Case', 'load_positions', 'choose_cases', 'render_case', 'run', 'main']

SETTINGS = ('d435', 'webcam', 'webcam_hd', 'webcam_small')
SETTING_WEIGHTS = (0.4, 0.4, 0.1, 0.1)
LENS_DISTORTION = 1.0
"""Scale of the webcams' lens distortion (1: k1 in [-0.08, 0.02], mostly barrel), which the
reader is not told about (a homography of four corners)."""
CLICK_ERROR_PX = 2.0
"""Standard deviation of each corner coordinate's error (px): a person clicking corners."""
TAMPERS = ('removed', 'illegal', 'knocked')
HARD_SETTING = 'webcam_hard'
HARD_VARIATION = render.Variation(
    light_level=(0.3, 1.3), light_elevation_deg=(25.0, 75.0), shadow=(0.5, 0.9),
    falloff=(0.2, 0.45), noise_sigma=(1.5, 7.0), jpeg_quality=(60, 75), jpeg_probability=1.0,
    vignetting=(0.15, 0.45), glare_probability=0.5)
"""The perturbation of the hard setting (the colours and textures are drawn apart)."""
HARD_PIECE_PALETTES = (
    ((226, 190, 140), (112, 48, 38)),     # boxwood and rosewood
    ((214, 214, 200), (86, 92, 70)),      # cream and olive plastic
    ((240, 240, 236), (150, 40, 40)),     # white and red
    ((200, 170, 120), (58, 44, 40)),      # natural and stained wood
)
"""(white side, black side) piece colours of the hard setting, RGB, none in render's."""
HARD_BOARD_PALETTES = (
    ((214, 180, 128), (122, 78, 48), (72, 46, 30)),       # walnut and maple, darker
    ((236, 232, 214), (96, 120, 150), (60, 70, 90)),      # cream and slate blue vinyl
    ((226, 214, 190), (168, 132, 96), (110, 80, 56)),     # light woods, low contrast
    ((244, 244, 240), (92, 92, 92), (30, 30, 30)),        # printed grey
)
"""(light square, dark square, border) colours of the hard setting, RGB."""
HARD_PIECE_SCALES = ((1.0, 1.0), (1.1, 1.08), (1.2, 1.16))
"""(base, height) scales of the hard setting's taller sets (a club set on 50 mm squares:
a 95 mm king is 1.9 squares high)."""
KINDS = ('quiet', 'capture', 'castling', 'en_passant', 'promotion')


@dataclasses.dataclass(frozen=True)
class Case:
    """One benchmark position and how it is rendered."""

    index: int
    fen: str
    """The position before the move."""
    move: str
    """The move played from it in the game (UCI)."""
    kind: str
    """move_kind of the move."""
    game: int
    ply: int
    setting: str
    seed: int
    extra: bool = False
    """Drawn on top of the uniform sample (a rare kind of move)."""
    tamper: str = ''
    """'' for the move as played; 'removed' (a piece taken off the board), 'illegal' (a
    piece moved where it cannot go) or 'knocked' (a piece lying on its side) for a board
    that matches no legal move: the reader must not read a move there."""


def pgn_path() -> Path:
    """Return the committed games' file."""
    return Path(str(importlib.resources.files('delta_vision') / 'data' / 'selfplay.pgn'))


def load_positions(path: Path | None = None) -> list[tuple[str, str, str, int, int]]:
    """Return every (fen, uci, kind, game, ply) of the games in a PGN file."""
    out = []
    with open(path or pgn_path(), encoding='utf-8') as f:
        game_no = 0
        while True:
            game = chess.pgn.read_game(f)
            if game is None:
                break
            board = game.board()
            for ply, move in enumerate(game.mainline_moves()):
                out.append((board.fen(), move.uci(), move_kind(board, move), game_no, ply))
                board.push(move)
            game_no += 1
    return out


def choose_cases(n: int, seed: int = 16, special: int = 40, tampered: int = 0,
                 positions: Sequence[tuple[str, str, str, int, int]] | None = None,
                 hard: int = 0, hard_tampered: int = 0) -> list[Case]:
    """Return n positions drawn uniformly and extra ones.

    Up to `special` more of each rare kind of move, and `tampered` positions whose board is
    changed in a way no legal move explains; then `hard` positions drawn uniformly and
    `hard_tampered` tampered ones in the hard setting (`HARD_SETTING`), from a generator of
    their own (the other cases stay those of the same seed without them).

    The rare kinds (castling, en passant, promotion) are a few per cent of a game's moves;
    drawing extra ones of each makes their per-kind numbers mean something.
    """
    pos = list(load_positions() if positions is None else positions)
    rng = np.random.default_rng(seed)
    picked = [(int(i), False) for i in rng.choice(len(pos), size=min(n, len(pos)),
                                                  replace=False)]
    chosen = {i for i, _ in picked}
    for kind in ('castling', 'en_passant', 'promotion'):
        have = sum(1 for i in chosen if pos[i][2] == kind)
        more = [i for i in range(len(pos)) if pos[i][2] == kind and i not in chosen]
        rng.shuffle(more)
        for i in more[:max(0, special - have)]:
            chosen.add(int(i))
            picked.append((int(i), True))
    tampers = [(int(i), True) for i in rng.choice(len(pos), size=tampered, replace=False)]
    cases = []
    for k, (i, extra) in enumerate(picked + tampers):
        fen, uci, kind, game, ply = pos[i]
        setting = SETTINGS[int(rng.choice(len(SETTINGS), p=SETTING_WEIGHTS))]
        tamper = str(rng.choice(TAMPERS)) if k >= len(picked) else ''
        cases.append(Case(k, fen, uci, kind, game, ply, setting, int(rng.integers(2**31)),
                          extra, tamper))
    hrng = np.random.default_rng([seed, 1])
    for j, i in enumerate(hrng.choice(len(pos), size=hard + hard_tampered, replace=False)):
        fen, uci, kind, game, ply = pos[int(i)]
        tamper = str(hrng.choice(TAMPERS)) if j >= hard else ''
        cases.append(Case(len(cases), fen, uci, kind, game, ply, HARD_SETTING,
                          int(hrng.integers(2**31)), False, tamper))
    return cases


def _webcam(rng: np.random.Generator, g: Any, width: int, height: int,
            hard: bool = False) -> render.CameraModel:
    """Return a webcam almost straight above the board, at any turn about its axis.

    Drawn again until the playing area lies inside the image with a margin. `hard`: a wider
    lens (vertical field of view 59-80 degrees) nearer the board, up to 8 degrees off.
    """
    cx, cy = g.center
    corners = [(x, y, g.surface_z) for x, y in g.corners().values()]
    cam = None
    for attempt in range(50):
        # (hard: a little higher at each attempt, so that a wide lens fits the board at last)
        h = float(rng.uniform(0.20, 0.32) + 0.004 * attempt if hard
                  else rng.uniform(0.27, 0.40))
        # vertical field of view 47-59 deg (hard: 59-80 deg)
        f = float(rng.uniform(0.6, 0.88) if hard else rng.uniform(0.88, 1.13)) * height
        off = rng.uniform(-0.03, 0.03, 2)
        tilt = math.radians(float(rng.uniform(0.0, 8.0 if hard else 6.0)))
        az = float(rng.uniform(0, 2 * math.pi))
        pos = (cx + off[0], cy + off[1], g.surface_z - h)
        target = (pos[0] + h * math.tan(tilt) * math.cos(az),
                  pos[1] + h * math.tan(tilt) * math.sin(az), g.surface_z)
        turn = float(rng.uniform(0, 2 * math.pi))
        k1 = float(rng.uniform(-0.08, 0.02)) * LENS_DISTORTION
        cam = render.CameraModel.looking_at(pos, target, (math.cos(turn), math.sin(turn), 0.0),
                                       width=width, height=height, fx=f, fy=f,
                                       cx=width / 2 - 0.5, cy=height / 2 - 0.5,
                                       distortion=(k1, 0.0, 0.0, 0.0, 0.0))
        px = cam.project(corners)
        m = 0.04 * height
        if (np.all(np.isfinite(px)) and px[:, 0].min() > m and px[:, 1].min() > m
                and px[:, 0].max() < width - m and px[:, 1].max() < height - m):
            return cam
    assert cam is not None
    return cam


def camera_for(setting: str, rng: np.random.Generator, g: Any) -> render.CameraModel:
    """Return the nominal camera of a setting (perturb moves it further)."""
    if setting == 'd435':
        return render.DEFAULT_MOUNT
    if setting == HARD_SETTING:
        return _webcam(rng, g, 640, 480, hard=True)
    size = {'webcam': (640, 480), 'webcam_hd': (1280, 720), 'webcam_small': (320, 240)}[setting]
    return _webcam(rng, g, *size)


def _after_scene(scene: render.Scene, board: chess.Board, move: chess.Move,
                 rng: np.random.Generator, offset: float) -> render.Scene:
    """Return the scene after the move: the moved piece(s) off centre anew, the rest stay."""
    g = scene.geometry
    by_square: dict[int, render.Piece] = {}
    for p in scene.pieces:
        sq = g.square_at(p.x, p.y)
        if sq is not None:
            by_square[sq] = p
    after = board.copy()
    after.push(move)
    pieces = []
    for sq, pc in after.piece_map().items():
        before_pc = board.piece_at(sq)
        old = by_square.get(sq)
        if before_pc == pc and old is not None:
            pieces.append(old)
            continue
        pieces.append(_piece_at(g, sq, pc, rng, offset))
    return dataclasses.replace(scene, pieces=tuple(pieces))


def _piece_at(g: Any, sq: int, pc: chess.Piece, rng: np.random.Generator,
              offset: float) -> render.Piece:
    x, y = g.square_xy(sq)
    rad = offset * math.sqrt(float(rng.uniform()))
    ang = float(rng.uniform(0, 2 * math.pi))
    return render.Piece(render.PIECE_TYPES[pc.piece_type - 1],
                   'white' if pc.color == chess.WHITE else 'black',
                   x + rad * math.cos(ang), y + rad * math.sin(ang),
                   yaw=float(rng.uniform(0, 2 * math.pi)))


def tampered_scene(scene: render.Scene, board: chess.Board, tamper: str,
                   rng: np.random.Generator) -> render.Scene:
    """Return the scene of `board` changed so that no legal move explains it.

    'removed': a piece other than a king taken away; 'illegal': a piece moved to an empty
    square it cannot reach by a legal move (nor by a pawn's promotion); 'knocked': a piece
    tipped over in a random direction, lying across its square and the next.
    """
    g = scene.geometry
    pieces = list(scene.pieces)
    movable = [k for k, p in enumerate(pieces) if p.piece_type != 'king'] or \
        list(range(len(pieces)))
    k = int(rng.choice(movable))
    p = pieces[k]
    sq = g.square_at(p.x, p.y)
    if tamper == 'removed' or sq is None:
        del pieces[k]
    elif tamper == 'knocked':
        # tipped over about its base's edge: its middle half its height from its base
        ang = float(rng.uniform(0, 2 * math.pi))
        ux, uy = math.cos(ang), math.sin(ang)
        half = 0.5 * g.piece(chess.PIECE_NAMES.index(p.piece_type)).height
        pieces[k] = dataclasses.replace(p, lying=True, axis=(ux, uy, 0.0), x=p.x + half * ux,
                                        y=p.y + half * uy)
    else:
        reach = {m.to_square for m in board.legal_moves if m.from_square == sq}
        empty = [s for s in chess.SQUARES if board.piece_at(s) is None and s not in reach]
        dest = int(rng.choice(empty))
        pc = board.piece_at(sq)
        assert pc is not None
        pieces[k] = _piece_at(g, dest, pc, rng, 0.003)
    return dataclasses.replace(scene, pieces=tuple(pieces))


def _hard_geometry(rng: np.random.Generator) -> Any:
    """Return the board geometry with one of the taller sets (HARD_PIECE_SCALES)."""
    g = BoardGeometry()
    kd, kh = HARD_PIECE_SCALES[int(rng.integers(len(HARD_PIECE_SCALES)))]
    assert g.pieces is not None
    pieces = {t: dataclasses.replace(p, diameter=p.diameter * kd, height=p.height * kh)
              for t, p in g.pieces.items()}
    return dataclasses.replace(g, pieces=pieces)


def _hard_look(look: render.Appearance, rng: np.random.Generator) -> render.Appearance:
    """Return the look with the hard setting's colours and mostly strong wood grain."""
    def jitter(c: tuple[int, int, int]) -> tuple[int, int, int]:
        d = rng.uniform(-12.0, 12.0, 3)
        v = [int(x) for x in np.clip(np.asarray(c) + d, 0, 255)]
        return (v[0], v[1], v[2])

    wp, bp = HARD_PIECE_PALETTES[int(rng.integers(len(HARD_PIECE_PALETTES)))]
    ls, ds, bd = HARD_BOARD_PALETTES[int(rng.integers(len(HARD_BOARD_PALETTES)))]
    wood = bool(rng.uniform() < 0.75)
    return dataclasses.replace(
        look, light_square=jitter(ls), dark_square=jitter(ds), border=jitter(bd),
        white_pieces=jitter(wp), black_pieces=jitter(bp),
        texture='wood' if wood else 'paper',
        texture_strength=float(rng.uniform(0.6, 1.0)))


def render_case(case: Case, variation: render.Variation | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, Any],
                           tuple[np.ndarray, np.ndarray]]:
    """Render a case: images, corners as a user would click them, info, depth.

    Returns the before and after images (BGR), the corners (4, 2), a description of the
    look, and the after frame's depth (metres, NaN where none) with the camera's K.
    """
    rng = np.random.default_rng(case.seed)
    hard = case.setting == HARD_SETTING
    var = (HARD_VARIATION if hard else render.Variation()) if variation is None else variation
    board = chess.Board(case.fen)
    move = chess.Move.from_uci(case.move)
    geometry = _hard_geometry(rng) if hard else None
    base = render.Scene.from_board(board, geometry)
    cam0 = camera_for(case.setting, rng, base.geometry)
    scene, cam, light, look, sensor = render.perturb(base, cam0, rng, var)
    if hard:
        look = _hard_look(look, rng)
    if case.tamper:
        after_scene = tampered_scene(scene, board, case.tamper, rng)
    else:
        after_scene = _after_scene(scene, board, move, rng, var.piece_offset)
    light_after = dataclasses.replace(light, level=float(np.clip(
        light.level * rng.uniform(0.93, 1.07), 0.05, 4.0)))
    fb = render.render(scene, cam, light, look, sensor, seed=int(rng.integers(2**31)))
    fa = render.render(after_scene, cam, light_after, look, sensor, seed=int(rng.integers(2**31)))
    corners = np.array([fa.corners_px[n] for n in ('a1', 'h1', 'h8', 'a8')])
    corners = corners + rng.normal(0.0, CLICK_ERROR_PX, corners.shape)
    info = {'pieces': look.white_pieces, 'board': look.light_square, 'texture': look.texture,
            'jpeg': sensor.jpeg_quality, 'noise': round(sensor.noise_sigma, 2),
            'level': round(light.level, 2)}
    depth = fa.depth.astype(np.float32) * np.float32(0.001)
    depth[fa.depth == 0] = np.nan
    return fb.bgr(), fa.bgr(), corners, info, (depth, fa.camera.K)


def _pct(a: int, b: int) -> float:
    return round(100.0 * a / b, 3) if b else float('nan')


def evaluate(cases: Sequence[Case], config: ReaderConfig | None = None,
             progress: bool = True, images: Iterator[tuple] | None = None
             ) -> list[dict[str, Any]]:
    """Render and read every case (with and without the before image); return the records."""
    cfg = ReaderConfig() if config is None else config
    records = []
    t_start = time.monotonic()
    source = images if images is not None else (render_case(c) for c in cases)
    for k, (case, rendered) in enumerate(zip(cases, source)):
        before, after, corners, info = rendered[:4]
        depth, K = rendered[4] if len(rendered) > 4 else (None, None)
        calib = BoardCalibration.from_corners(corners, (after.shape[1], after.shape[0]))
        t0 = time.perf_counter()
        calib, fit = refine_corners(after, calib)
        refine_ms = 1e3 * (time.perf_counter() - t0)
        reader = BoardReader(calib, cfg)
        modes: list[tuple[str, np.ndarray | None, np.ndarray | None]] = [
            ('before', before, None), ('after_only', None, None)]
        if case.kind == 'promotion' and depth is not None:
            modes.append(('before_depth', before, depth))
        for mode, prev, dep in modes:
            t0 = time.perf_counter()
            r = reader.infer_move(after, case.fen, prev, dep, K if dep is not None else None)
            dt = time.perf_counter() - t0
            records.append({
                'case': case.index, 'mode': mode, 'kind': case.kind,
                'setting': case.setting, 'truth': case.move, 'extra': case.extra,
                'tamper': case.tamper, 'status': r.status, 'move': r.move, 'best': r.best,
                'confidence': r.confidence, 'ms': 1e3 * dt, 'reason': r.reason,
                'support': r.support, 'rival': r.rival, 'appearance': r.appearance,
                'change_z': None if r.change_z is None else [round(float(v), 1)
                                                            for v in r.change_z],
                'fit_d2': None if r.fit_d2 is None else [round(float(v), 1)
                                                        for v in r.fit_d2],
                'width': after.shape[1], 'height': after.shape[0], 'fen': case.fen,
                'refine_ms': refine_ms, 'refined': bool(fit['accepted']),
                **info})
        if progress and (k + 1) % 50 == 0:
            recs = records
            right = sum(1 for r in recs if r['status'] == 'ok' and r['move'] == r['truth'])
            wrong = sum(1 for r in recs if r['status'] == 'ok' and r['move'] != r['truth'])
            print(f'  {k + 1}/{len(cases)} positions, {time.monotonic() - t_start:.0f} s: '
                  f'right {_pct(right, len(recs)):.2f} %, wrong {wrong}', flush=True)
    return records


def summarize(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Return the benchmark's numbers from the per-reading records."""
    def block(recs: Sequence[dict[str, Any]]) -> dict[str, Any]:
        """Count right moves, wrong ones applied and abstentions of some readings."""
        n = len(recs)
        right = sum(1 for r in recs if r['status'] == 'ok' and r['move'] == r['truth'])
        wrong = [r for r in recs if r['status'] == 'ok' and r['move'] != r['truth']]
        abst = collections.Counter(r['status'] for r in recs if r['status'] != 'ok')
        return {'n': n, 'right': right, 'right_pct': _pct(right, n), 'wrong_applied':
                len(wrong), 'abstained': dict(sorted(abst.items())),
                'abstained_pct': _pct(sum(abst.values()), n),
                'wrong_cases': [(r['case'], r['truth'], r['move']) for r in wrong][:20]}

    def tampered_block(tampered: Sequence[dict[str, Any]]) -> dict[str, Any]:
        """Count the tampered boards read as a move, and their statuses."""
        moved = [r for r in tampered if r['status'] == 'ok']
        return {
            'n': len(tampered),
            'move_applied': len(moved),
            'moves_applied': [(r['case'], r['tamper'], r['move']) for r in moved][:20],
            'statuses': dict(sorted(collections.Counter(
                r['status'] for r in tampered).items())),
            'by_tamper': {t: dict(sorted(collections.Counter(
                r['status'] for r in tampered if r['tamper'] == t).items()))
                for t in TAMPERS}}

    out: dict[str, Any] = {}
    for mode in ('before', 'after_only', 'before_depth'):
        every = [r for r in records if r['mode'] == mode]
        recs = [r for r in every if r['setting'] != HARD_SETTING]
        hard = [r for r in every if r['setting'] == HARD_SETTING]
        played = [r for r in recs if not r['tamper']]
        if not every:
            continue
        m = block(played)
        m['uniform_sample'] = block([r for r in played if not r['extra']])
        m['uniform_sample'].pop('wrong_cases')
        m['by_kind'] = {k: block([r for r in played if r['kind'] == k]) for k in KINDS}
        m['by_setting'] = {s: block([r for r in played if r['setting'] == s])
                           for s in SETTINGS}
        for b in list(m['by_kind'].values()) + list(m['by_setting'].values()):
            b.pop('wrong_cases')
        tampered = [r for r in recs if r['tamper']]
        if tampered:
            m['tampered'] = tampered_block(tampered)
        if hard:
            h = block([r for r in hard if not r['tamper']])
            h['by_kind'] = {k: block([r for r in hard if not r['tamper'] and r['kind'] == k])
                            for k in KINDS}
            for b in h['by_kind'].values():
                b.pop('wrong_cases')
            if any(r['tamper'] for r in hard):
                h['tampered'] = tampered_block([r for r in hard if r['tamper']])
            m['hard'] = h
        vga = [r['ms'] for r in recs if (r['width'], r['height']) == (640, 480)]
        if vga:
            m['latency_ms_640x480'] = {'median': round(float(np.median(vga)), 2),
                                       'p99': round(float(np.percentile(vga, 99)), 2),
                                       'n': len(vga)}
            ref = [r['refine_ms'] for r in recs if (r['width'], r['height']) == (640, 480)
                   and 'refine_ms' in r]
            if ref:
                m['corner_refinement_ms_640x480'] = {
                    'median': round(float(np.median(ref)), 2),
                    'p99': round(float(np.percentile(ref, 99)), 2)}
        if recs and 'refined' in recs[0]:
            m['corners_refined_pct'] = _pct(sum(1 for r in recs if r['refined']), len(recs))
        out[mode] = m
    return out


def run(n: int = 1000, seed: int = 16, out: Path | None = None, progress: bool = True,
        special: int = 40, tampered: int = 60, hard: int = 300,
        hard_tampered: int = 100) -> dict[str, Any]:
    """Run the benchmark on n (+ rare-kind, + tampered, + hard) positions; return it."""
    cases = choose_cases(n, seed, special, tampered, hard=hard, hard_tampered=hard_tampered)
    if progress:
        kinds = collections.Counter(c.kind for c in cases)
        print(f'  {len(cases)} positions from {pgn_path().name} (Stockfish self-play): '
              f'{dict(kinds)}', flush=True)
    t0 = time.monotonic()
    records = evaluate(cases, progress=progress)
    summary = summarize(records)
    summary['positions'] = len(cases)
    summary['seconds'] = round(time.monotonic() - t0, 1)
    if progress:
        for mode, m in summary.items():
            if not isinstance(m, dict):
                continue
            u = m['uniform_sample']
            print(f'  {mode}: right {m["right_pct"]} % ({m["right"]}/{m["n"]}; uniform sample '
                  f'{u["right_pct"]} % of {u["n"]}), wrong applied {m["wrong_applied"]}, '
                  f'abstained {m["abstained"]}, latency 640x480 '
                  f'{m.get("latency_ms_640x480")}')
            if 'tampered' in m:
                t = m['tampered']
                print(f'    tampered boards: {t["n"]}, a move applied {t["move_applied"]}, '
                      f'{t["by_tamper"]}')
            if 'hard' in m:
                h = m['hard']
                print(f'    {HARD_SETTING}: right {h["right_pct"]} % of {h["n"]}, wrong '
                      f'{h["wrong_applied"]}, abstained {h["abstained"]}, tampered read as a '
                      f'move {h.get("tampered", {}).get("move_applied")}')
            for kind, b in m['by_kind'].items():
                print(f'    {kind:11s} right {b["right_pct"]} % of {b["n"]}, wrong '
                      f'{b["wrong_applied"]}, abstained {b["abstained"]}')
            for s, b in m['by_setting'].items():
                print(f'    {s:12s} right {b["right_pct"]} % of {b["n"]}, wrong '
                      f'{b["wrong_applied"]}, abstained {b["abstained"]}')
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / 'board_reader.json').write_text(json.dumps(summary, indent=2))
        (out / 'board_reader_records.json').write_text(json.dumps(records))
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark from the shell."""
    parser = argparse.ArgumentParser(prog='python -m delta_vision.bench_reader',
                                     description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('-n', type=int, default=1000, help='positions drawn uniformly')
    parser.add_argument('--seed', type=int, default=16)
    parser.add_argument('--special', type=int, default=40,
                        help='extra positions of each rare kind of move')
    parser.add_argument('--tampered', type=int, default=60,
                        help='boards changed so that no legal move explains them')
    parser.add_argument('--hard', type=int, default=300,
                        help=f'positions in the hard setting ({HARD_SETTING})')
    parser.add_argument('--hard-tampered', type=int, default=100,
                        help='tampered boards in the hard setting')
    parser.add_argument('--out', type=Path, default=None)
    args = parser.parse_args(argv)
    run(args.n, args.seed, args.out, special=args.special, tampered=args.tampered,
        hard=args.hard, hard_tampered=args.hard_tampered)
    return 0


if __name__ == '__main__':
    sys.exit(main())
