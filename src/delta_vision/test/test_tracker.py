"""Temporal agreement: frames to accept, unstable frames, the board-disagrees latch."""

import pytest

from delta_vision.reader import MoveReading
from delta_vision.tracker import MoveTracker, TrackerConfig


def reading(status: str, move: str | None = None) -> MoveReading:
    return MoveReading(move, status, 0.99, [], '.' * 64, status)


def test_a_move_is_accepted_after_n_agreeing_frames() -> None:
    t = MoveTracker(TrackerConfig(frames_to_accept=3))
    t.reset('fen1')
    out = [t.update(reading('ok', 'e2e4'), 0.5) for _ in range(4)]
    assert [o.accepted for o in out] == [False, False, True, True]
    assert [o.frames_agreeing for o in out] == [1, 2, 3, 4]
    assert out[0].move == 'e2e4' and '1 of 3' in out[0].reason


def test_a_different_reading_or_an_unstable_frame_restarts_the_count() -> None:
    t = MoveTracker(TrackerConfig(frames_to_accept=2))
    t.reset('fen1')
    assert not t.update(reading('ok', 'e2e4'), 0.1).accepted
    assert not t.update(reading('ok', 'e2e3'), 0.1).accepted
    assert t.update(reading('ok', 'e2e3'), 0.1).accepted
    o = t.update(reading('ok', 'e2e3'), 50.0)
    assert (o.status, o.accepted, o.frames_agreeing) == ('unstable', False, 0)
    assert not t.update(reading('ok', 'e2e3'), 0.1).accepted
    assert t.update(reading('ok', 'e2e3'), 0.1).accepted


def test_ambiguous_frames_never_accept() -> None:
    t = MoveTracker(TrackerConfig(frames_to_accept=1))
    t.reset('fen1')
    assert not any(t.update(reading('ambiguous'), 0.1).accepted for _ in range(5))


def test_a_board_matching_no_move_pauses_until_it_matches_again() -> None:
    t = MoveTracker(TrackerConfig(frames_to_accept=2))
    t.reset('fen1')
    assert t.update(reading('illegal'), 0.1).status == 'illegal'
    assert t.update(reading('illegal'), 0.1).status == 'board_disagrees'
    # still paused while the view is occluded or ambiguous
    assert t.update(reading('occluded'), 0.1).status == 'board_disagrees'
    assert t.update(reading('ambiguous'), 0.1).status == 'board_disagrees'
    o = t.update(reading('no_change'), 0.1)
    assert o.status == 'no_change' and not t.disagrees


def test_a_new_position_starts_over() -> None:
    t = MoveTracker(TrackerConfig(frames_to_accept=2))
    t.reset('fen1')
    t.update(reading('ok', 'e2e4'), 0.1)
    t.reset('fen2')
    assert not t.update(reading('ok', 'e2e4'), 0.1).accepted


def test_bad_config_is_refused() -> None:
    with pytest.raises(ValueError, match='frames_to_accept'):
        TrackerConfig(frames_to_accept=0)


def test_a_move_read_from_a_single_image_needs_more_frames() -> None:
    t = MoveTracker(TrackerConfig(frames_to_accept=2, single_image_frames=5))
    t.reset('fen1')
    out = [t.update(reading('ok', 'e2e4'), 0.1, single_image=True) for _ in range(6)]
    assert [o.accepted for o in out] == [False] * 4 + [True, True]
    assert '2 of 5 frames, read from a single image' in out[1].reason
    # with the before image the usual count applies
    t.reset('fen2')
    assert [t.update(reading('ok', 'e2e4'), 0.1).accepted for _ in range(2)] == [False, True]
    # fewer single-image frames than frames_to_accept: frames_to_accept still holds
    t = MoveTracker(TrackerConfig(frames_to_accept=3, single_image_frames=1))
    t.reset('fen1')
    assert [t.update(reading('ok', 'e2e4'), 0.1, True).accepted for _ in range(3)] == [
        False, False, True]
    with pytest.raises(ValueError, match='single_image_frames'):
        TrackerConfig(single_image_frames=0)


def test_the_before_image_is_kept_only_from_still_frames_that_read_the_position() -> None:
    t = MoveTracker(TrackerConfig(frames_to_accept=3, before_frames=1))
    t.reset('fen1')
    # the first frame after a calibration: its stillness was not measured
    assert not t.update(reading('no_change'), None).keep_before
    assert t.update(reading('no_change'), 0.5).keep_before
    # the arm passing, a move read, a hidden marker: none is a reference
    assert not t.update(reading('no_change'), 9.0).keep_before
    for status, move in (('ok', 'e2e4'), ('occluded', None), ('ambiguous', None),
                         ('illegal', None)):
        assert not t.update(reading(status, move), 0.5).keep_before, status
    # two frames asked: the second stable unchanged frame in a row, not the first
    t = MoveTracker(TrackerConfig(before_frames=2))
    t.reset('fen1')
    out = [t.update(reading('no_change'), c).keep_before for c in (0.5, 0.5, 9.0, 0.5, 0.5)]
    assert out == [False, True, False, False, True]
    with pytest.raises(ValueError, match='before_frames'):
        TrackerConfig(before_frames=0)
