"""delta_chess.engine: the watchdog with a stand-in engine and with Stockfish (no ROS)."""

from __future__ import annotations

import os
from pathlib import Path
import signal
import sys
import threading
import time

import chess
import chess.engine
import pytest

from delta_chess.engine import EngineMissingError, EngineSettings, EngineSupervisor

FAKE = Path(__file__).parent / 'fake_uci.py'
STOCKFISH = '/usr/games/stockfish'
needs_stockfish = pytest.mark.skipif(not os.access(STOCKFISH, os.X_OK),
                                     reason='Stockfish not installed at /usr/games/stockfish')


def fake(mode: str, state: Path, failures: int = 1, margin: float = 0.5) -> EngineSupervisor:
    return EngineSupervisor(EngineSettings(command=(sys.executable, str(FAKE), mode,
                                                    str(state), str(failures)),
                                           margin=margin))


def test_a_missing_binary_is_one_clear_error_naming_the_path(tmp_path: Path) -> None:
    sup = EngineSupervisor(EngineSettings(command=(str(tmp_path / 'no-stockfish'),)))
    with pytest.raises(EngineMissingError, match=f'chess engine {tmp_path}/no-stockfish: not '
                                                 f'found'):
        sup.start()
    plain = tmp_path / 'plain.txt'
    plain.write_text('not a program')
    with pytest.raises(EngineMissingError, match='not an executable file'):
        EngineSupervisor(EngineSettings(command=(str(plain),))).start()


def test_a_hung_search_is_killed_and_the_same_position_asked_again(tmp_path: Path) -> None:
    sup = fake('hang', tmp_path / 'state')
    board = chess.Board()
    board.push_uci('e2e4')
    before = board.fen()
    problems: list[str] = []
    t0 = time.monotonic()
    result = sup.choose(board, chess.engine.Limit(time=0.2), on_problem=problems.append)
    took = time.monotonic() - t0
    try:
        assert result is not None and result.move in board.legal_moves
        assert result.move == chess.Move.from_uci(sorted(m.uci() for m in board.legal_moves)[0])
        assert result.restarts == 1 and len(problems) == 1 and 'hung' in problems[0]
        assert took >= 0.2 + 0.5                   # waited the limit and the margin first
        assert board.fen() == before               # the game's board untouched
        assert (tmp_path / 'state').read_text() == '2'
    finally:
        sup.close()


def test_an_engine_that_dies_during_a_search_is_restarted(tmp_path: Path) -> None:
    sup = fake('die', tmp_path / 'state', failures=2)
    problems: list[str] = []
    try:
        result = sup.choose(chess.Board(), chess.engine.Limit(time=0.1),
                            on_problem=problems.append)
        assert result is not None and result.restarts == 2
        assert all('died during the search' in p for p in problems)
    finally:
        sup.close()


def test_choose_gives_up_when_told_to_stop_and_always_wants_a_time(tmp_path: Path) -> None:
    sup = EngineSupervisor(EngineSettings(command=(str(tmp_path / 'gone'),)))
    calls = {'n': 0}

    def stop() -> bool:
        calls['n'] += 1
        return calls['n'] > 3

    problems: list[str] = []
    assert sup.choose(chess.Board(), chess.engine.Limit(time=0.1), stop,
                      problems.append) is None
    assert problems and 'gone: not found' in problems[0] and problems[0].endswith('trying again')
    with pytest.raises(ValueError, match='time limit'):
        sup.choose(chess.Board(), chess.engine.Limit(depth=3))


@needs_stockfish
def test_stockfish_killed_by_its_pid_during_a_search_still_gives_the_move() -> None:
    sup = EngineSupervisor(EngineSettings(skill_level=5, margin=1.0))
    sup.start()
    first = sup.pid
    assert first is not None
    board = chess.Board()

    def kill_soon() -> None:
        time.sleep(0.3)
        os.kill(first, signal.SIGKILL)

    killer = threading.Thread(target=kill_soon)
    killer.start()
    try:
        result = sup.choose(board, chess.engine.Limit(time=1.5))
        killer.join()
        assert result is not None and result.move in board.legal_moves
        assert result.restarts == 1 and sup.pid not in (None, first)
        assert sup.name.startswith('Stockfish')
    finally:
        sup.close()
    assert sup.pid is None
