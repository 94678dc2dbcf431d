"""A per-image model of what empty squares and each side's pieces look like.

Fitted on one image's own squares labelled by a position (the position before the move
labels at least 60 of the 64 correctly), so no colour scheme is assumed: six classes (empty,
white, black, each on light and on dark squares), each a multivariate Student-t with a
robust location and a covariance shrunk towards the pooled within-class one. A class with
too few examples (a lone king on a light square) borrows from the same side on the other
parity: its colour is the same, its contrast with the square is not, so the contrast
features get a wide spread.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Final

import numpy as np

from delta_vision.features import COLOUR, FEATURE_FLOOR, FEATURE_NAMES, RELATIVE_L

__all__ = ['EMPTY', 'WHITE', 'BLACK', 'LABEL_CHARS', 'SquareModel']

EMPTY: Final = 0
WHITE: Final = 1
BLACK: Final = 2
LABEL_CHARS: Final = '.wb'
"""One character per label, as in BoardObservation.squares."""

_D: Final = len(FEATURE_NAMES)
_FLOOR: Final = FEATURE_FLOOR
_CONTRAST: Final = np.array([i for i in range(_D) if i not in COLOUR])
NU: Final = 4.0
"""Degrees of freedom of the Student-t class densities (heavy tails: outliers stay finite)."""
OUTLIER: Final = 0.02
"""Weight of the wide background density mixed into each class."""
SHRINK: Final = 8.0
"""Pseudo-count of the pooled covariance in each class's covariance."""


def _robust_location(x: np.ndarray) -> np.ndarray:
    """Coordinate-wise median, then the mean of the half nearest it (n, d) -> (d,)."""
    med = np.median(x, axis=0)
    if len(x) < 4:
        return med
    scale = 1.4826 * np.median(np.abs(x - med), axis=0) + _FLOOR
    d = np.sum(((x - med) / scale) ** 2, axis=1)
    keep = d <= np.quantile(d, 0.6)
    return x[keep].mean(axis=0)


def _trimmed_cov(res: np.ndarray, keep: float = 0.85) -> np.ndarray:
    """Covariance of residuals (n, d), the largest (1 - keep) Mahalanobis ones left out.

    With fewer residuals than dimensions the covariance is singular: the floor keeps it
    invertible (callers shrink it towards a pooled one).
    """
    if len(res) < 2:
        return np.diag(_FLOOR ** 2 * 4.0)
    cov = np.cov(res, rowvar=False) + np.diag(_FLOOR ** 2)
    if len(res) < _D + 2:
        return cov
    for _ in range(2):
        inv = np.linalg.inv(cov)
        d = np.einsum('ij,jk,ik->i', res, inv, res)
        sel = d <= np.quantile(d, keep)
        if sel.sum() < _D + 2:
            break
        # consistency factor of trimming a chi-square at `keep` (approximate)
        cov = np.cov(res[sel], rowvar=False) / keep + np.diag(_FLOOR ** 2)
    return cov


@dataclasses.dataclass
class _ClassDensity:
    mean: np.ndarray
    cov: np.ndarray
    n: int

    def __post_init__(self) -> None:
        sign, logdet = np.linalg.slogdet(self.cov)
        if sign <= 0:
            self.cov = self.cov + np.diag(_FLOOR ** 2)
            sign, logdet = np.linalg.slogdet(self.cov)
        self._inv = np.linalg.inv(self.cov)
        self._const = (math.lgamma((NU + _D) / 2) - math.lgamma(NU / 2)
                       - 0.5 * _D * math.log(NU * math.pi) - 0.5 * logdet)

    def logpdf(self, x: np.ndarray) -> np.ndarray:
        r = x - self.mean
        d2 = np.einsum('ij,jk,ik->i', r, self._inv, r)
        return self._const - 0.5 * (NU + _D) * np.log1p(d2 / NU)

    def mahalanobis2(self, x: np.ndarray) -> np.ndarray:
        r = x - self.mean
        return np.einsum('ij,jk,ik->i', r, self._inv, r)


class SquareModel:
    """Class densities of empty / white / black squares on each parity, fit on one image."""

    def __init__(self, x: np.ndarray, labels: np.ndarray, light: np.ndarray,
                 keep: float = 0.85, outlier: float = OUTLIER,
                 fallback: SquareModel | None = None) -> None:
        """Fit on features x (n, d), labels (n,) in {EMPTY, WHITE, BLACK}, parity (n,) bool.

        n may exceed 64 (the squares of two images of the same scene). `keep` is the share
        of each class's examples its covariance is estimated from (the rest, farthest, may
        be mislabelled); `outlier` the weight of a wide background density in each class
        (a square that fits no class then tells little about which one it is). A side with
        no example on either parity takes its classes from `fallback`.
        """
        self.keep = keep
        self.outlier = outlier
        x = np.asarray(x, dtype=np.float64)
        labels = np.asarray(labels)
        light = np.asarray(light, dtype=bool)
        groups = {(lab, par): np.flatnonzero((labels == lab) & (light == par))
                  for lab in (EMPTY, WHITE, BLACK) for par in (True, False)}
        locs = {k: _robust_location(x[i]) for k, i in groups.items() if len(i) >= 1}

        def pooled_of(labs: tuple[int, ...]) -> np.ndarray:
            res = [x[i] - locs[k] for k, i in groups.items() if k[0] in labs and len(i) >= 2]
            return (_trimmed_cov(np.concatenate(res), keep) if res
                    else np.diag(_FLOOR ** 2 * 4.0))

        # Empty squares vary little; pieces (six types, off centre, leaning) much more:
        # each kind pools its own residuals.
        self.pooled = pooled_of((EMPTY,))
        self.pooled_pieces = pooled_of((WHITE, BLACK))
        self.classes: dict[tuple[int, bool], _ClassDensity] = {}
        for k, idx in groups.items():
            if len(idx) >= 2:
                base = self.pooled if k[0] == EMPTY else self.pooled_pieces
                own = _trimmed_cov(x[idx] - locs[k], keep) if len(idx) >= 3 else base
                w = len(idx) / (len(idx) + SHRINK)
                self.classes[k] = _ClassDensity(locs[k], w * own + (1 - w) * base, len(idx))
        for lab in (EMPTY, WHITE, BLACK):
            few = len(groups[(lab, True)]) + len(groups[(lab, False)]) == 0
            for par in (True, False):
                if (lab, par) not in self.classes:
                    if few and fallback is not None:
                        self.classes[(lab, par)] = fallback.classes[(lab, par)]
                    else:
                        self.classes[(lab, par)] = self._borrow(lab, par, x, groups, locs)
        spread = np.cov(x, rowvar=False) if len(x) > _D else np.diag(_FLOOR ** 2 * 100.0)
        self.background = _ClassDensity(np.median(x, axis=0),
                                        4.0 * spread + np.diag(_FLOOR ** 2), len(x))

    def _borrow(self, lab: int, par: bool, x: np.ndarray,
                groups: dict[tuple[int, bool], np.ndarray],
                locs: dict[tuple[int, bool], np.ndarray]) -> _ClassDensity:
        """Build a class with fewer than 2 examples from the same side's other parity."""
        other = self.classes.get((lab, not par))
        wide = self.pooled_pieces * 2.0
        wide[_CONTRAST, :] *= 2.0
        wide[:, _CONTRAST] *= 2.0
        if other is None:   # a single example or none on either parity
            idx = np.concatenate([groups[(lab, True)], groups[(lab, False)]])
            if len(idx) == 0:
                mean = np.median(x, axis=0)
                return _ClassDensity(mean, self.pooled_pieces * 25.0, 0)
            mean = np.median(x[idx], axis=0)
            return _ClassDensity(mean, wide * 2.0, len(idx))
        mean = other.mean.copy()
        empty_here = self.classes.get((EMPTY, par)) if lab != EMPTY else None
        empty_there = self.classes.get((EMPTY, not par)) if lab != EMPTY else None
        if empty_here is not None and empty_there is not None:
            # the piece's colour stays; its contrast with the square changes with the square
            dl = empty_there.mean[0] - empty_here.mean[0]
            mean[list(RELATIVE_L)] += dl
        idx = groups[(lab, par)]
        if len(idx) == 1:
            mean = 0.5 * (mean + x[idx[0]])
        return _ClassDensity(mean, other.cov + wide, len(idx))

    def loglik(self, x: np.ndarray, light: np.ndarray) -> np.ndarray:
        """Return (n, 3) log-likelihoods of EMPTY, WHITE, BLACK for features x (n, d)."""
        x = np.asarray(x, dtype=np.float64)
        light = np.asarray(light, dtype=bool)
        out = np.empty((len(x), 3))
        for lab in (EMPTY, WHITE, BLACK):
            for par in (True, False):
                m = light == par
                if m.any():
                    out[m, lab] = self.classes[(lab, par)].logpdf(x[m])
        if self.outlier > 0.0:
            bg = self.background.logpdf(x)[:, None] + math.log(self.outlier)
            out = np.logaddexp(out + math.log1p(-self.outlier), bg)
        return out

    def fit_distance(self, x: np.ndarray, light: np.ndarray) -> np.ndarray:
        """Return (n,) the smallest squared Mahalanobis distance to any of the three classes."""
        x = np.asarray(x, dtype=np.float64)
        light = np.asarray(light, dtype=bool)
        out = np.full(len(x), np.inf)
        for lab in (EMPTY, WHITE, BLACK):
            for par in (True, False):
                m = light == par
                if m.any():
                    out[m] = np.minimum(out[m], self.classes[(lab, par)].mahalanobis2(x[m]))
        return out
