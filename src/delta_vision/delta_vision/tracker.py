"""Temporal agreement of readings: a move is accepted only when several stable frames agree.

One `update` per processed frame (the board_reader node's frame rate); ROS-free. A frame
whose board changed much from the previous one is `unstable` (a hand moving, the arm
passing) and breaks the agreement. A reading that matches no legal move (`illegal`) for as
many frames as a move needs to be accepted latches `board_disagrees`: the game pauses until
the board matches the position (no change) or a legal move again. A move read from a single
image (no before image kept yet: after a restart, or a move made before the position was
seen still) needs more agreeing frames (`single_image_frames`).
"""

from __future__ import annotations

import dataclasses

from delta_vision.reader import MoveReading

__all__ = ['Observation', 'MoveTracker', 'TrackerConfig']


@dataclasses.dataclass(frozen=True)
class TrackerConfig:
    """How many frames must agree and how still the board must be."""

    frames_to_accept: int = 3
    """Consecutive frames reading the same move before it is accepted."""
    max_frame_change: float = 4.0
    """Mean absolute change of the board's grey levels (0..255) between two consecutive
    frames above which the frame is unstable."""
    single_image_frames: int = 6
    """Consecutive frames reading the same move before it is accepted when each was read
    from a single image (no before image)."""
    before_frames: int = 1
    """Consecutive stable frames reading the position unchanged after which the newest is
    kept as the before image of the next move. A person may move within a second of the
    robot's withdrawal (the simulated opponent after 0.5 s): at 5 frames/s that leaves one
    to three frames."""

    def __post_init__(self) -> None:
        """Check the values."""
        if self.frames_to_accept < 1:
            raise ValueError(f'frames_to_accept must be >= 1, got {self.frames_to_accept}')
        if self.single_image_frames < 1:
            raise ValueError(f'single_image_frames must be >= 1, got '
                             f'{self.single_image_frames}')
        if self.before_frames < 1:
            raise ValueError(f'before_frames must be >= 1, got {self.before_frames}')
        if not self.max_frame_change > 0.0:
            raise ValueError(f'max_frame_change must be > 0, got {self.max_frame_change}')


@dataclasses.dataclass(frozen=True)
class Observation:
    """What one frame says after temporal agreement."""

    status: str
    """The reading's status, or 'unstable', or 'board_disagrees'."""
    accepted: bool
    """The move may be applied: frames_to_accept stable frames read it."""
    move: str
    """UCI of the move read ('' unless status is ok)."""
    frames_agreeing: int
    """Consecutive stable frames that read the same thing as this one."""
    reason: str
    """Why, in words."""
    keep_before: bool = False
    """This frame may be kept as the before image of the next move: it read the position
    unchanged, stable since the previous frame, for before_frames frames."""


class MoveTracker:
    """Counts consecutive agreeing frames for one position."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        """Start with no position."""
        self.config = TrackerConfig() if config is None else config
        self.fen = ''
        self._last = ''
        self._count = 0
        self._illegal = 0
        self.disagrees = False

    def reset(self, fen: str) -> None:
        """Start over for a new position (the game moved on)."""
        if fen != self.fen:
            self.fen = fen
            self._last = ''
            self._count = 0
            self._illegal = 0
            self.disagrees = False

    def update(self, reading: MoveReading, frame_change: float | None,
               single_image: bool = False) -> Observation:
        """Take one frame's reading and the board's change since the previous frame.

        `single_image`: the reading had no before image (a move then needs
        single_image_frames agreeing frames, and frames_to_accept at least).
        """
        cfg = self.config
        need = max(cfg.frames_to_accept, cfg.single_image_frames) if single_image \
            else cfg.frames_to_accept
        if frame_change is not None and frame_change > cfg.max_frame_change:
            self._last, self._count = '', 0
            status = 'board_disagrees' if self.disagrees else 'unstable'
            return Observation(status, False, '', 0,
                               f'the board changed by {frame_change:.1f} grey levels since the '
                               f'last frame (at most {cfg.max_frame_change}): moving hand or arm?')
        key = reading.status + ':' + (reading.move or '')
        if key == self._last:
            self._count += 1
        else:
            self._last, self._count = key, 1
        if reading.status == 'illegal':
            self._illegal += 1
            if self._illegal >= cfg.frames_to_accept:
                self.disagrees = True
        else:
            self._illegal = 0
        if reading.status in ('ok', 'no_change'):
            self.disagrees = False
        if self.disagrees:
            return Observation('board_disagrees', False, '', self._count,
                               'the board matches no legal move from the position (game '
                               f'paused until it does): {reading.reason}')
        # Only a frame whose stillness was measured (not the first after a calibration) and
        # that reads the position itself may be the reference the next move is read against.
        keep = (reading.status == 'no_change' and frame_change is not None
                and self._count >= cfg.before_frames)
        accepted = reading.status == 'ok' and self._count >= need
        reason = reading.reason
        if reading.status == 'ok' and not accepted:
            reason += (f' ({self._count} of {need} frames'
                       + (', read from a single image)' if single_image else ')'))
        return Observation(reading.status, accepted, reading.move or '', self._count, reason,
                           keep)
