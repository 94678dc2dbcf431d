"""Read the board: per-square occupancy and colour, and the move that was made.

`infer_move` scores every legal move of the position before the move (and 'no move') by how
well its resulting occupancy and colours explain the image after it, with a model of the
squares fitted on that image itself (delta_vision.model; the position labels all but the
two to four squares a move changes) and, when there is one, the image before the move
(exactly labelled by the position, and the strongest cue: what changed). The answer is a
move only when it clearly beats every other hypothesis and leaves no square contradicting
it; otherwise a status says why not (`STATUSES`). A wrong move is never the answer by
design: an ambiguous or contradicted reading is reported, never guessed.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Final, Sequence

import chess
import cv2
import numpy as np

from delta_chess.motions import move_kind
from delta_vision.calibration import BoardCalibration
from delta_vision.errors import ImageError, PositionError
from delta_vision.features import extract, light_squares, PatchSampler, SquareFeatures
from delta_vision.model import BLACK, EMPTY, LABEL_CHARS, SquareModel, WHITE

__all__ = [
    'NO_MOVE', 'STATUSES', 'ReaderConfig', 'MoveReading', 'BoardReading', 'BoardReader',
    'labels_of', 'move_kind',
]

NO_MOVE: Final = '0000'
"""The no-move hypothesis in alternatives (UCI's null move)."""
STATUSES: Final = ('ok', 'ambiguous', 'no_change', 'illegal', 'no_board', 'occluded')
"""What a single reading can say (the node adds board_disagrees and unstable)."""


@dataclasses.dataclass(frozen=True)
class ReaderConfig:
    """Thresholds of the reader (calibrated on the accuracy benchmark, docs/board_reader.md)."""

    patch_px: int = 32
    """Side of a square's sampling patch (px)."""
    lean_shift: float = 0.15
    """Sampling moved outward by this fraction of a tall piece's lean (see PatchSampler)."""
    square_clip: float = 12.0
    """Most a single square can count against a hypothesis (nats)."""
    refit_hypotheses: int = 8
    """The model is fitted again without the squares the best this many hypotheses change."""
    first_keep: float = 0.85
    """Share of each class's examples its spread is estimated from in the first fit (the
    rest, farthest, may be mislabelled or covered)."""
    refit_keep: float = 1.0
    """Share of each class's examples its spread is estimated from in that second fit
    (the squares left are settled: their odd looks, shadows and leaning neighbours, belong
    to the class)."""
    outlier: float = 0.0
    """Weight of a wide background density in each square class (SquareModel)."""
    temperature: float = 2.0
    """Hypothesis scores (nats) are divided by this before the softmax."""
    min_confidence: float = 0.9
    """A move (or no move) is reported as ok / no_change at or above this confidence."""
    contradiction: float = 8.0
    """A square whose reading is this much (nats) more likely under another label than the
    best hypothesis's contradicts it."""
    self_train: bool = True
    """Without a before image, a side with no settled piece learns its look from the squares
    that look least like anything else (BoardReader._self_train)."""
    min_support: float = 0.0
    """Each square a move changes must favour its new label over its old one by this much
    (nats, the change since the before image included)."""
    weak_contradiction: float = 4.0
    """With a before image: a square that changed and is this much (nats) more likely
    another label than the best hypothesis's contradicts it."""
    outlier_d2: float = 400.0
    """A square farther than this (squared Mahalanobis) from every class fits nothing."""
    clear_d2: float = 50.0
    """When a square the move changes fits nothing, another of its squares must fit its class
    within this (squared Mahalanobis): a piece lying across two squares fits neither."""
    occluded_squares: int = 5
    """This many contradicting or unexplained squares make the view occluded."""
    occluded_changes: int = 10
    """This many squares changed and not explained make the view occluded."""
    change_z0: float = 4.0
    """Before/after difference (robust z) at which a square is as likely changed as not."""
    change_weight: float = 1.5
    """Nats per unit of z of the change cue."""
    change_clip: float = 8.0
    """Most the change cue of one square counts (nats)."""
    change_unexplained_z: float = 14.0
    """A square that changed this much (robust z) but the best hypothesis leaves alone is
    unexplained."""
    disturbed_z: float = 28.0
    """With a before image: a piece the best hypothesis leaves in place whose square changed
    this much (robust z) was knocked over or swapped (the benchmark's legal moves leave
    their other pieces below 25)."""
    min_parity_contrast: float = 1.5
    """Empty light squares must be this much (in their spread) lighter than empty dark ones."""
    single_look: float = 8.0
    """Without a before image: each square the move puts a piece on must look this much (nats)
    more like that piece's side than like what stood there (the evidence that makes a
    square contradict a reading, `contradiction`): a shadow, a neighbour's leaning top or a
    glare makes an empty square look a little like a piece, and a piece taken off the board
    then reads as its move to that square."""
    single_margin: float = 0.0
    """Without a before image: that least evidence must also exceed, by this much (nats), the
    strongest evidence against the position on a square the move leaves alone (the image's
    own level of misreading)."""


def labels_of(board: chess.Board) -> np.ndarray:
    """Return the (64,) labels EMPTY / WHITE / BLACK of a position, a1 first."""
    out = np.zeros(64, dtype=np.int8)
    for sq, piece in board.piece_map().items():
        out[sq] = WHITE if piece.color == chess.WHITE else BLACK
    return out


@dataclasses.dataclass
class BoardReading:
    """Per-square reading of one image."""

    squares: str
    """64 characters a1, b1, ..., h8: '.' empty, 'w' white, 'b' black, '?' fits nothing."""
    probabilities: np.ndarray
    """(64, 3) probability of empty, white, black for each square."""
    status: str = 'ok'
    reason: str = ''

    def to_json(self) -> dict:
        """Return a JSON-able dict: status, squares and per-square scores by name."""
        per = {}
        for sq in range(64):
            p = self.probabilities[sq]
            per[chess.square_name(sq)] = {
                'reading': {'.': 'empty', 'w': 'white', 'b': 'black', '?': 'unknown'}[
                    self.squares[sq]],
                'empty': round(float(p[EMPTY]), 4), 'white': round(float(p[WHITE]), 4),
                'black': round(float(p[BLACK]), 4)}
        ranks = [self.squares[8 * r: 8 * r + 8] for r in range(7, -1, -1)]
        return {'status': self.status, 'reason': self.reason, 'squares': self.squares,
                'diagram': ranks, 'per_square': per}


@dataclasses.dataclass
class MoveReading:
    """What the reader concluded from an image after a move."""

    move: str | None
    """UCI of the move read, None unless status is 'ok'."""
    status: str
    """One of STATUSES."""
    confidence: float
    """0..1: the best hypothesis's probability minus the next best's."""
    alternatives: list[tuple[str, float]]
    """Next-best hypotheses (UCI, NO_MOVE for no move) with their probabilities."""
    squares: str
    """Per-square reading, 64 characters a1..h8 ('.', 'w', 'b', '?')."""
    reason: str
    """Why, in words."""
    best: str | None = None
    """The best hypothesis whatever the status (UCI, NO_MOVE for no move, None if unread)."""
    kind: str = ''
    """Kind of the best move (move_kind) or '' ."""
    change_z: np.ndarray | None = None
    """(64,) robust z of each square's change since the before image (None without one)."""
    fit_d2: np.ndarray | None = None
    """(64,) squared Mahalanobis distance of each square to the nearest class."""
    support: float = math.nan
    """Least evidence (nats) a square the best move changes gives for its change."""
    rival: float = math.nan
    """Strongest evidence (nats) a square the best move leaves alone gives against it."""
    appearance: float = math.nan
    """Least evidence (nats) a square the best move changes gives by its look alone."""
    arrival: float = math.nan
    """Least evidence (nats) by its look alone of a square the best move puts a piece on
    (empty before, or a captured piece's), against what stood there."""

    def to_json(self) -> dict:
        """Return the CLI's JSON object."""
        return {'move': self.move, 'status': self.status,
                'confidence': round(float(self.confidence), 4),
                'alternatives': [[m, round(float(p), 4)] for m, p in self.alternatives],
                'squares': self.squares, 'reason': self.reason}


@dataclasses.dataclass
class _Hypothesis:
    move: chess.Move | None
    labels: np.ndarray
    changed: np.ndarray
    kind: str
    fen_before: str = ''

    @property
    def board_after(self) -> chess.Board:
        b = chess.Board(self.fen_before)
        if self.move is not None:
            b.push(self.move)
        return b

    @property
    def name(self) -> str:
        return NO_MOVE if self.move is None else self.move.uci()


def _hypotheses(board: chess.Board) -> list[_Hypothesis]:
    """Return 'no move' and every legal move with its labels and changed squares."""
    before = labels_of(board)
    pieces = board.piece_map()
    fen = board.fen()
    out = [_Hypothesis(None, before, np.zeros(64, dtype=bool), 'none', fen)]
    for move in board.legal_moves:
        kind = move_kind(board, move)
        board.push(move)
        after = labels_of(board)
        now = board.piece_map()
        board.pop()
        changed = np.array([pieces.get(s) != now.get(s) for s in range(64)])
        out.append(_Hypothesis(move, after, changed, kind, fen))
    return out


def _next_to(mask: np.ndarray) -> np.ndarray:
    """Return (64,) bool: the squares next to (the eight neighbours of) any square in mask."""
    m = np.asarray(mask, dtype=bool).reshape(8, 8)
    p = np.pad(m, 1)
    out = np.zeros((8, 8), dtype=bool)
    for dr in (-1, 0, 1):
        for df in (-1, 0, 1):
            if dr or df:
                out |= p[1 + dr:9 + dr, 1 + df:9 + df]
    return (out & ~m).reshape(64)


def _softmax(x: np.ndarray) -> np.ndarray:
    e = np.exp(x - np.max(x))
    return e / e.sum()


def _check_image(image: np.ndarray, name: str) -> np.ndarray:
    """Return a 3-channel BGR image, or raise ImageError naming what is wrong."""
    if not isinstance(image, np.ndarray):
        raise ImageError(f'{name}: expected a numpy image, got {type(image).__name__}')
    if image.ndim == 2:
        image = np.repeat(image[:, :, None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise ImageError(f'{name}: expected an HxWx3 BGR image, got shape {image.shape}')
    if image.shape[2] == 4:
        image = image[:, :, :3]
    if image.dtype not in (np.uint8, np.float32):
        raise ImageError(f'{name}: expected uint8 or float32 pixels, got {image.dtype}')
    if image.shape[0] < 16 or image.shape[1] < 16:
        raise ImageError(f'{name}: image of {image.shape[1]}x{image.shape[0]} px is too small')
    return np.ascontiguousarray(image)


class BoardReader:
    """The reader for one calibration: resampling maps cached, a reading per image."""

    def __init__(self, calib: BoardCalibration, config: ReaderConfig | None = None) -> None:
        """Prepare the per-calibration resampling."""
        self.calib = calib
        self.config = ReaderConfig() if config is None else config
        self.sampler = PatchSampler(calib, self.config.patch_px, self.config.lean_shift)
        self.light = light_squares()

    # --- helpers ----------------------------------------------------------------------
    def _image(self, image: np.ndarray, name: str) -> np.ndarray:
        image = _check_image(image, name)
        w, h = self.calib.image_size
        if image.shape[1] != w or image.shape[0] != h:
            raise ImageError(f'{name}: image is {image.shape[1]}x{image.shape[0]} px, the '
                             f'calibration is for {w}x{h}')
        return image

    def features(self, image: np.ndarray, empty: np.ndarray | None) -> SquareFeatures:
        """Return the per-square features of an image (see delta_vision.features)."""
        return extract(self.sampler, self._image(image, 'image'), empty)

    def _parity_problem(self, feats: SquareFeatures) -> tuple[str, str]:
        """Return ('', '') for a board, else the status (no_board, occluded) and why.

        Neighbouring empty squares must mostly show the light one lighter; where only part
        of them do, the rest of the board is covered (occluded); where few or none do, the
        corners are not on a board (or not in the order a1, h1, h8, a8).
        """
        c = feats.parity_contrast
        lighter, darker, clear, total = feats.parity_pairs
        need = self.config.min_parity_contrast
        if total == 0:
            if c >= need:
                return '', ''
            return 'no_board', (f'no board between the corners: light and dark squares do not '
                                f'differ (contrast {c:.1f}, needed {need})')
        if lighter >= 0.8 * total and c >= need:
            return '', ''
        if darker >= 0.8 * total:
            return 'no_board', ('the squares a1 should be dark on look lighter than the others: '
                                'are the corners in the order a1, h1, h8, a8?')
        if clear >= max(6, 0.25 * total):
            return 'occluded', (f'only {lighter} of {total} pairs of neighbouring empty squares '
                                'look like a board: something covers the rest')
        return 'no_board', (f'no board between the corners: the empty squares do not alternate '
                            f'light and dark ({lighter} of {total} neighbouring pairs do)')

    def _change(self, raw_a: np.ndarray, raw_b: np.ndarray, gain_b: np.ndarray) -> np.ndarray:
        """Return (64,) robust z of how much each square changed between two images.

        `raw_a`, `raw_b` are the two images' sampling patches before any lighting gain,
        `gain_b` the before image's (its labels are exact; the after image's gain is fitted
        on squares a hand or an arm may cover). Both are seen through that gain, the after
        image scaled by the median ratio of the squares' brightness (an exposure change).
        The z's location and scale come from the quieter squares: the median and MAD again
        over those below 3 (twice), so that an occluder over many squares does not widen
        the scale that should measure noise.
        """
        disc = self.sampler.disc
        a, b = raw_a[:, disc], raw_b[:, disc]
        la, lb = a.mean(axis=(1, 2)), b.mean(axis=(1, 2))
        k = float(np.median(la / np.maximum(lb, 1e-3)))
        k = k if math.isfinite(k) and k > 0.0 else 1.0
        d = (np.abs(a / np.float32(k) - b).mean(axis=(1, 2)) / gain_b) * 255.0
        use = np.ones(64, dtype=bool)
        for _ in range(3):
            med = float(np.median(d[use]))
            mad = max(1.4826 * float(np.median(np.abs(d[use] - med))), 1.0)
            z = (d - med) / mad
            use = z < 3.0
            if use.sum() < 16:
                break
        return z

    def _self_train(self, first: SquareModel, fa: SquareFeatures, top_labels: np.ndarray,
                    labels0: np.ndarray, best: np.ndarray, settled: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Return the labels and squares to fit on, a side without a settled piece seeded.

        A side with a single piece (a lone king) that may have moved has no square that shows
        it for sure: its look is learned from the square the leading hypotheses put it on
        that looks least like an empty square and least like the other side, not from where
        it stood (now empty, if it moved).
        """
        labels = best.copy()
        fit = settled.copy()
        ll = first.loglik(fa.x, self.light)
        for side, other in ((WHITE, BLACK), (BLACK, WHITE)):
            if np.any(settled & (best == side)):
                continue
            cand = np.flatnonzero(np.any(top_labels == side, axis=0))
            n = int(np.sum(labels0 == side))
            if not 1 <= n <= 2 or len(cand) == 0:
                continue
            unlike = -np.maximum(ll[cand, EMPTY], ll[cand, other])
            pick = cand[np.argsort(-unlike)[:n]]
            labels[pick] = side
            fit[pick] = True
        return labels, fit

    def thumbnail(self, image: np.ndarray, side: int = 64) -> np.ndarray:
        """Return the board as a small grey image (side x side, float32 0..255).

        Two frames' thumbnails tell whether the board is still (see MoveTracker).
        """
        image = self._image(image, 'image')
        gray: np.ndarray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32)
        if image.dtype != np.uint8:
            gray = gray * np.float32(255.0)
        cal = self.calib
        k = min(1.0, side / (8.0 * cal.px_per_square))
        if k < 1.0:   # average the pixels first: a thumbnail of single pixels is all noise
            cal = cal.scaled(k)
            gray = cv2.resize(gray, cal.image_size, interpolation=cv2.INTER_AREA)
        A = np.array([[8.0 / side, 0.0, 0.0], [0.0, -8.0 / side, 8.0], [0.0, 0.0, 1.0]])
        return cv2.warpPerspective(gray, cal.homography @ A, (side, side),
                                   flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)

    # --- the reading ------------------------------------------------------------------
    def read_board(self, image: np.ndarray, fen: str | None = None) -> BoardReading:
        """Read each square of one image: occupied or not, and which side's piece.

        With a FEN, the squares are modelled on that position's labels (all but a few
        right); without, on labels bootstrapped from the image (contrast, then the two
        colours of the occupied squares), refined three times.
        """
        image = self._image(image, 'image')
        if fen is not None:
            labels = labels_of(_board(fen))
            sampled = self.sampler.sample(image)
        else:
            sampled = self.sampler.sample(image)
            f0 = extract(self.sampler, sampled, None)
            labels = _bootstrap_labels(f0.x, self.light)
        feats = extract(self.sampler, sampled, labels == EMPTY)
        status, problem = self._parity_problem(feats)
        if problem and fen is not None:
            return BoardReading('?' * 64, np.full((64, 3), 1.0 / 3.0), status, problem)
        for _ in range(3 if fen is None else 1):
            model = SquareModel(feats.x, labels, self.light)
            ll = model.loglik(feats.x, self.light)
            new = np.argmax(ll, axis=1).astype(np.int8)
            if np.array_equal(new, labels):
                break
            labels = new
            feats = extract(self.sampler, sampled, labels == EMPTY)
        model = SquareModel(feats.x, labels, self.light)
        ll = model.loglik(feats.x, self.light)
        p = np.exp(ll - ll.max(axis=1, keepdims=True))
        p /= p.sum(axis=1, keepdims=True)
        out = model.fit_distance(feats.x, self.light) > self.config.outlier_d2
        chars = ''.join('?' if out[s] else LABEL_CHARS[int(np.argmax(p[s]))] for s in range(64))
        status, problem = self._parity_problem(feats)
        return BoardReading(chars, p, status or 'ok', problem)

    def _promotion(self, hb: _Hypothesis, group: list[_Hypothesis],
                   depth: np.ndarray | None, intrinsics: np.ndarray | None
                   ) -> tuple[_Hypothesis | None, str]:
        """Return the promotion hypothesis whose piece height the depth shows, and why."""
        if depth is None or intrinsics is None:
            return None, 'no depth to tell the piece by its height'
        from delta_vision import depth as dp

        dm = np.asarray(depth, dtype=np.float32)
        if dm.shape != (self.calib.image_size[1], self.calib.image_size[0]):
            return None, f"depth image {dm.shape[1]}x{dm.shape[0]} is not the colour image's"
        K = np.asarray(intrinsics, dtype=np.float64).reshape(3, 3)
        plane = dp.fit_plane(dm, K, self.calib, hb.labels == EMPTY)
        if plane is None:
            return None, 'too little depth on the empty squares for the board plane'
        assert hb.move is not None
        dest = hb.move.to_square
        after = hb.board_after
        occupied = list(after.piece_map())
        heights = dp.square_heights(dm, K, self.calib, plane, occupied)
        if dest not in heights:
            return None, f'no depth on {chess.square_name(dest)}'
        known: dict[int, list[float]] = {}
        for sq, h in heights.items():
            pc = after.piece_at(sq)
            if sq != dest and pc is not None:
                known.setdefault(pc.piece_type, []).append(h)
        types = {int(h.move.promotion): h for h in group if h.move and h.move.promotion}
        t = dp.promotion_type(heights[dest], known, _nominal_heights(), types)
        measured = f'{heights[dest]:.2f} squares high'
        if t is None:
            return None, f'the piece is {measured}, between the candidates'
        return types[t], f'the piece is {measured}: a {chess.piece_name(t)}'

    def infer_move(self, after: np.ndarray, fen: str, before: np.ndarray | None = None,
                   depth: np.ndarray | None = None,
                   intrinsics: np.ndarray | None = None) -> MoveReading:
        """Read the move made from position `fen` in image `after` (and `before`).

        `depth` (H, W metres, NaN where none) aligned to `after`, with the colour camera's
        3x3 `intrinsics`, tells what a pawn was promoted to (by the piece's height).
        """
        board = _board(fen)
        after = self._image(after, 'after image')
        if before is not None:
            before = self._image(before, 'before image')
        cfg = self.config
        hyps = _hypotheses(board)
        labels0 = hyps[0].labels
        sampled = self.sampler.sample(after)
        fa = extract(self.sampler, sampled, labels0 == EMPTY)
        status, problem = self._parity_problem(fa)
        sampled_b = self.sampler.sample(before) if before is not None else None
        fb = extract(self.sampler, sampled_b, labels0 == EMPTY) if sampled_b is not None else None
        if problem and fb is not None and status == 'no_board' and not self._parity_problem(fb)[0]:
            status, problem = 'occluded', (f'the board was seen in the before image but not '
                                           f'now: {problem}')
        if problem:
            return MoveReading(None, status, 0.0, [], '?' * 64, problem)
        zc = (self._change(sampled[0], sampled_b[0], fb.gain)
              if fb is not None and sampled_b is not None else None)

        L = np.array([h.labels for h in hyps])             # (H, 64)
        C = np.array([h.changed for h in hyps])            # (H, 64)
        change_score = np.zeros(len(hyps))
        llr = np.zeros(64)
        if zc is not None:
            llr = np.clip(cfg.change_weight * (zc - cfg.change_z0),
                          -cfg.change_clip, cfg.change_clip)
            change_score = C.astype(np.float64) @ llr

        def score(fa: SquareFeatures, labels: np.ndarray, fit: np.ndarray,
                  first: SquareModel | None = None
                  ) -> tuple[SquareModel, np.ndarray, np.ndarray]:
            """Fit on the squares `fit` of the after image (and all of the before image)."""
            keep = cfg.first_keep if fit.all() else cfg.refit_keep
            # A side left with no settled piece (an endgame's few pieces may all be able to
            # move) keeps the look the first fit gave it.
            if fb is not None:
                model = SquareModel(np.vstack([fb.x, fa.x[fit]]),
                                    np.concatenate([labels0, labels[fit]]),
                                    np.concatenate([self.light, self.light[fit]]), keep,
                                    cfg.outlier, first)
            else:
                model = SquareModel(fa.x[fit], labels[fit], self.light[fit], keep, cfg.outlier,
                                    first)
            ll = model.loglik(fa.x, self.light)
            rel = np.maximum(ll - ll.max(axis=1, keepdims=True), -cfg.square_clip)
            sq_score = rel[np.arange(64)[None, :], L].sum(axis=1)
            return model, rel, sq_score + change_score

        # Fit on the position before the move; then again leaving out the squares that the
        # leading hypotheses disagree on (a moved piece's squares must not teach the model
        # their old look), labelled by the best one.
        everywhere = np.ones(64, dtype=bool)
        model, rel, scores = score(fa, labels0, everywhere)
        rel_first, first_model = rel, model
        for _ in range(2):
            top = np.argsort(-scores)[:cfg.refit_hypotheses]
            best_labels = hyps[int(top[0])].labels
            settled = ~np.any(L[top] != best_labels[None, :], axis=0)
            settled &= ~np.any(C[top], axis=0)
            if zc is not None:     # and whatever changed since the before image
                settled &= zc < 2.0 * cfg.change_z0
            fa = extract(self.sampler, sampled, best_labels == EMPTY)
            fit_labels = best_labels
            if fb is None and cfg.self_train:
                fit_labels, settled = self._self_train(first_model, fa, L[top], labels0,
                                                       best_labels, settled)
            model, rel, new_scores = score(fa, fit_labels, settled, first_model)
            same_best = int(np.argmax(new_scores)) == int(top[0])
            scores = new_scores
            if same_best:
                break
        probs = _softmax(scores / cfg.temperature)
        order = np.argsort(-probs)
        ib = int(order[0])
        hb = hyps[ib]
        # Hypotheses that predict exactly the same image (the promotion types) are one.
        same = [int(i) for i in order if np.array_equal(L[i], L[ib])
                and np.array_equal(C[i], C[ib])]
        others = [int(i) for i in order if int(i) not in same]
        p_group = float(probs[same].sum())
        p_next = float(probs[others[0]]) if others else 0.0
        confidence = p_group - p_next
        alternatives = [(hyps[i].name, float(probs[i])) for i in order[1:6]]

        fit = model.fit_distance(fa.x, self.light)
        unexplained = fit > cfg.outlier_d2
        idx = np.arange(64)
        mine, mine_first = rel[idx, hb.labels], rel_first[idx, hb.labels]
        replaced = np.zeros(64, dtype=bool)
        if zc is not None:
            # A capture's square that changed clearly no longer holds the piece it held:
            # what the capturing side's piece is measured against is the best reading other
            # than the captured side (a piece of the same colour as before cannot be there).
            replaced = (hb.changed & (labels0 != EMPTY) & (hb.labels != EMPTY)
                        & (hb.labels != labels0) & (zc > cfg.change_unexplained_z))
            if replaced.any():
                for r, m in ((rel, mine), (rel_first, mine_first)):
                    alt = r.copy()
                    alt[idx, labels0] = -np.inf
                    m[replaced] = (r[idx, hb.labels] - alt.max(axis=1))[replaced]
        contra = mine < -cfg.contradiction
        # The refit learns from the settled squares, a knocked piece's or a stray object's
        # too: the first fit (trimmed) still sees what does not belong.
        contra |= (mine_first < -cfg.contradiction) & (mine < -cfg.weak_contradiction)
        # Every square the move changes must itself look like what the move puts there.
        contra |= hb.changed & (mine < -cfg.weak_contradiction)
        chg_bad = np.zeros(64, dtype=bool)
        if zc is not None:
            chg_bad = (zc > cfg.change_unexplained_z) & ~hb.changed
        read = np.argmax(rel, axis=1)
        if zc is not None:
            # A square that looks as it did in the before image (labelled exactly by the
            # position) still holds what the position says, whatever the model thinks.
            # And a square the best hypothesis changes must have changed.
            # With the before image to compare, what changed is known: each square that
            # changed must look like what the best hypothesis puts there.
            steady = zc < cfg.change_z0
            weak = mine < -cfg.weak_contradiction
            strong_change = zc > cfg.change_unexplained_z
            # A piece that stays by the hypothesis but looks very different from before
            # was knocked over or swapped.
            disturbed = (zc > cfg.disturbed_z) & ~hb.changed & (labels0 != EMPTY)
            # An empty square next to one the move changes that changed a little (less than
            # a piece arriving or leaving) shows the moved piece's shadow or its lean, not a
            # piece: it counts towards occlusion only.
            shade = (~hb.changed & (labels0 == EMPTY) & ~strong_change
                     & _next_to(hb.changed))
            contra = ((contra & ~steady & ~shade) | (hb.changed & steady)
                      | (weak & (hb.changed | strong_change)) | disturbed)
            chg_bad |= shade & (mine < -cfg.weak_contradiction) & ~steady
            read = np.where(steady, labels0, read)
        chars = ''.join('?' if unexplained[s] else LABEL_CHARS[int(read[s])] for s in range(64))
        contra &= ~unexplained
        # A square that changed but the best hypothesis leaves alone may be a moved piece's
        # shadow or lean: it counts only towards occlusion, with the squares fitting nothing.
        bad = contra
        odd = contra | unexplained | chg_bad
        names = ', '.join(chess.square_name(int(s)) for s in np.flatnonzero(bad))
        odd_names = ', '.join(chess.square_name(int(s)) for s in np.flatnonzero(odd))
        best_name = hb.name

        least = math.nan
        rival = math.nan
        seen = math.nan
        arrived = math.nan

        def result(status: str, reason: str, move: str | None = None) -> MoveReading:
            return MoveReading(move, status, max(0.0, min(1.0, confidence)), alternatives,
                               chars, reason, best_name, hb.kind if hb.move else '', zc,
                               fit, least, rival, seen, arrived)

        if (contra | unexplained).sum() >= cfg.occluded_squares or \
                chg_bad.sum() >= cfg.occluded_changes:
            return result('occluded', f'{int(odd.sum())} squares fit no legal move, look like '
                          f'nothing on a board or changed unexpectedly ({odd_names}): '
                          'something is over the board?')
        if bad.any():
            return result('illegal', f'the board matches no legal move: {names} '
                          f'contradict the best one ({best_name})')
        # A move shows a piece leaving one square and arriving on another: when one of its
        # squares looks like nothing on a board (a shadow, a lean, glare may do that to one),
        # another must look clearly like what the move puts there. Neither does for a piece
        # knocked over and lying across its square and the next.
        if hb.move is not None and (hb.changed & unexplained).any():
            rest = fit[hb.changed & ~unexplained]
            if rest.size == 0 or float(rest.min()) > cfg.clear_d2:
                lost = ', '.join(chess.square_name(int(q))
                                 for q in np.flatnonzero(hb.changed & unexplained))
                unclear = ', '.join(chess.square_name(int(q))
                                    for q in np.flatnonzero(hb.changed & ~unexplained))
                return result('illegal', f'the board matches no legal move: {best_name} is the '
                              f'best reading but {lost} looks like nothing on a board and '
                              f'{unclear or "no other square"} not clearly like what the move '
                              'puts there (a piece knocked over?)')
        # Each square the move changes must show the change itself: its new label more
        # likely than its old one (with the change since the before image, if any). Kept for
        # the record: the strongest evidence against the move on a square it leaves alone
        # (the image's own level of misreadings) and the least the looks alone show.
        if hb.move is not None:
            idx = np.arange(64)
            support = rel[idx, hb.labels] - rel[idx, labels0] + llr
            moved = hb.changed & (hb.labels != labels0)
            least = float(support[moved].min()) if moved.any() else math.nan
            look = (rel[idx, hb.labels] - rel[idx, labels0])[moved]
            seen = float(look.min()) if look.size else math.nan
            other = rel.copy()
            other[idx, hb.labels] = -np.inf
            contrary = other.max(axis=1) - rel[idx, hb.labels] + np.maximum(llr, 0.0)
            contrary[hb.changed] = -np.inf
            rival = float(contrary.max())
            weak_sq = np.flatnonzero(moved & (support < cfg.min_support))
            if len(weak_sq):
                where = ', '.join(chess.square_name(int(q)) for q in weak_sq)
                return result('ambiguous', f'{best_name} is the best reading but {where} '
                              'does not clearly show the change')
            arriving = moved & (hb.labels != EMPTY)
            looks = rel[idx, hb.labels] - rel[idx, labels0]
            arrived = float(looks[arriving].min()) if arriving.any() else math.nan
            if zc is None and arriving.any():
                # From one image the only evidence of a move is how its squares look, and a
                # piece taken off the board leaves the same empty square as a move does: a
                # square the piece went to (or took a piece on) must show it as clearly as a
                # square must look wrong to contradict a reading, and more clearly than any
                # square the move leaves alone looks wrong (a shadow or a leaning top that
                # fools one square may fool another).
                need = max(cfg.single_look, rival + cfg.single_margin)
                faint = np.flatnonzero(arriving & (looks < need))
                if len(faint):
                    where = ', '.join(chess.square_name(int(q)) for q in faint)
                    return result('ambiguous', f'{best_name} is the best reading but from this '
                                  f'one image {where} shows a piece by only {arrived:.1f} nats '
                                  f'(needed {need:.1f} without a before image): a shadow or '
                                  "a neighbour's leaning top?")
        if len(same) > 1:
            pick, why = self._promotion(hb, [hyps[i] for i in same], depth, intrinsics)
            if pick is None:
                return result('ambiguous', 'the promotion is seen but not the piece it made '
                              f'({why}): one of ' + ', '.join(hyps[i].name for i in same))
            if confidence >= cfg.min_confidence:
                best_name = pick.name
                alternatives = [(m, p) for m, p in alternatives if m != pick.name]
                return result('ok', f'promotion {pick.name} ({why})', pick.name)
        if confidence < cfg.min_confidence:
            nxt = hyps[others[0]].name if others else '-'
            return result('ambiguous', f'{best_name} is not clearly better than {nxt} '
                          f'(confidence {confidence:.2f} < {cfg.min_confidence})')
        if hb.move is None:
            return result('no_change', 'the board still shows the position before the move')
        return result('ok', f'{hb.kind} move {best_name}', best_name)


def _nominal_heights() -> dict[int, float]:
    """Return each piece type's height in squares (delta_chess.board's set)."""
    from delta_chess.board import default_pieces

    return {t: p.height for t, p in default_pieces(1.0).items()}


def _board(fen: str) -> chess.Board:
    """Parse a FEN, raising PositionError naming what is wrong."""
    try:
        board = chess.Board(fen)
    except ValueError as exc:
        raise PositionError(f'invalid FEN {fen!r}: {exc}') from None
    status = board.status()
    if status != chess.STATUS_VALID:
        raise PositionError(f'FEN {fen!r} is not a legal position ({status!r})')
    return board


def _bootstrap_labels(x: np.ndarray, light: np.ndarray) -> np.ndarray:
    """Return rough labels of an image without a position: contrast, then colour.

    Per parity, a square whose contrast features (local L difference, edges, outlines) are
    far above the parity's quietest half is occupied; the occupied squares split into two
    colour groups by L, the lighter being white.
    """
    labels = np.zeros(64, dtype=np.int8)
    occ = np.zeros(64, dtype=bool)
    for par in (True, False):
        m = light == par
        c = np.column_stack([np.abs(x[m, 3]), x[m, 5], x[m, 6]])
        low = c <= np.quantile(c, 0.5, axis=0)
        med = np.array([np.median(c[low[:, j], j]) for j in range(3)])
        mad = np.array([1.4826 * np.median(np.abs(c[low[:, j], j] - med[j])) for j in range(3)])
        z = (c - med) / np.maximum(mad, [1.0, 0.05, 0.1])
        occ[m] = np.max(z, axis=1) > 6.0
    if occ.sum() >= 2:
        lum = x[occ, 0]
        thr = _otsu(lum)
        labels[occ] = np.where(lum > thr, WHITE, BLACK)
    return labels


def _otsu(v: np.ndarray) -> float:
    """Return the threshold splitting values into two groups of least within-group spread."""
    s = np.sort(v)
    best, thr = math.inf, float(s[0])
    for i in range(1, len(s)):
        a, b = s[:i], s[i:]
        cost = a.var() * len(a) + b.var() * len(b)
        if cost < best:
            best, thr = cost, float(0.5 * (s[i - 1] + s[i]))
    return thr


def infer_move(after: np.ndarray, fen: str, corners: Sequence[float] | np.ndarray,
               before: np.ndarray | None = None,
               config: ReaderConfig | None = None) -> MoveReading:
    """Read the move from images and four corner pixels (a1, h1, h8, a8): one-shot helper.

    The corners are moved onto the board's grid when the image shows it clearly
    (calibration.refine_corners). A bad calibration gives status no_board (with the reason)
    rather than an error.
    """
    from delta_vision.calibration import refine_corners
    from delta_vision.errors import BoardNotFoundError

    after = _check_image(after, 'after image')
    try:
        calib = BoardCalibration.from_corners(np.asarray(corners, dtype=np.float64).reshape(4, 2),
                                              (after.shape[1], after.shape[0]))
    except BoardNotFoundError as exc:
        return MoveReading(None, 'no_board', 0.0, [], '?' * 64, str(exc))
    calib, _ = refine_corners(after, calib)
    return BoardReader(calib, config).infer_move(after, fen, before)
