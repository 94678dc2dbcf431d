"""Stockfish behind a watchdog: every search bounded in time, a dead or hung engine restarted.

`EngineSupervisor.choose(board, limit)` asks the engine for a move with python-chess's
`SimpleEngine` (`chess.engine.SimpleEngine.popen_uci`). The limit always carries a time
(`Limit(time=...)`; python-chess applies no timeout to clock-only limits), and the engine
is started with `timeout = margin`, so a search that has not answered `margin` s after its
time limit raises TimeoutError inside python-chess. Then, or when the engine process dies
(EngineTerminatedError: killed, crashed) or cannot be started (the binary missing), the
engine is killed by its PID if it still runs, started again and asked the same position
again, until it answers or the caller says stop. The board is never touched: the engine
gets a copy, and the answer is checked to be a legal move of that position.

Options: `Skill Level`, `UCI_LimitStrength` / `UCI_Elo`, `Move Overhead`, `Threads`,
`Hash` (Stockfish 15.1's names); an option the engine does not have is refused at start
with its name.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import threading
import time
from typing import Callable, Optional, Sequence

import chess
import chess.engine

__all__ = ['EngineError', 'EngineMissingError', 'EngineSettings', 'EngineSupervisor',
           'SearchResult']


class EngineError(RuntimeError):
    """The engine cannot be used as configured (an option refused, a bad answer)."""


class EngineMissingError(EngineError, FileNotFoundError):
    """The engine's binary is not there (or not executable)."""


@dataclasses.dataclass(frozen=True)
class EngineSettings:
    """How to start the engine and what to set in it."""

    command: Sequence[str] = ('/usr/games/stockfish',)
    """The engine's command line (Debian's Stockfish by default)."""
    skill_level: int = 20
    """Stockfish's Skill Level, 0-20 (20: full strength)."""
    limit_strength: bool = False
    """UCI_LimitStrength: play at `elo`."""
    elo: int = 1350
    """UCI_Elo when limit_strength (Stockfish 15.1: 1350-2850)."""
    move_overhead_ms: int = 100
    """Move Overhead (ms, 0-5000): time the engine keeps back per move for the robot."""
    threads: int = 1
    """Threads."""
    hash_mb: int = 16
    """Hash (MB)."""
    margin: float = 2.0
    """A search still unanswered this long after its time limit counts as hung (s)."""
    start_timeout: float = 10.0
    """The engine must answer the UCI handshake within this (s)."""

    def options(self) -> dict[str, str | int | bool | None]:
        """Return the UCI options to configure."""
        opts: dict[str, str | int | bool | None] = {'Threads': self.threads, 'Hash': self.hash_mb,
                                   'Skill Level': self.skill_level,
                                   'Move Overhead': self.move_overhead_ms}
        if self.limit_strength:
            opts['UCI_LimitStrength'] = True
            opts['UCI_Elo'] = self.elo
        return opts


@dataclasses.dataclass(frozen=True)
class SearchResult:
    """The engine's answer."""

    move: chess.Move
    """A legal move of the position asked."""
    wall_time: float
    """Wall time of the search that answered (s)."""
    restarts: int
    """How often the engine was restarted for this answer."""
    problems: tuple[str, ...]
    """What went wrong on the way (one line each)."""


class EngineSupervisor:
    """One engine process, started on demand, restarted when it fails (module doc)."""

    def __init__(self, settings: EngineSettings = EngineSettings(),
                 log: Optional[Callable[[str], None]] = None) -> None:
        self.settings = settings
        self._log = log or (lambda text: None)
        self._engine: Optional[chess.engine.SimpleEngine] = None
        self._lock = threading.Lock()
        self.name = ''
        """The engine's name as it gives it (id name)."""
        self.restarts = 0
        """Restarts since this supervisor was made."""

    @property
    def path(self) -> str:
        """The engine's binary."""
        return str(self.settings.command[0])

    @property
    def pid(self) -> Optional[int]:
        """The running engine's process id, or None."""
        engine = self._engine
        if engine is None:
            return None
        try:
            return int(engine.transport.get_pid())
        except (AttributeError, TypeError, ValueError):
            return None

    # --- start and stop ----------------------------------------------------------------------
    def start(self) -> None:
        """Start the engine and set its options.

        Raises EngineMissingError naming the path when the binary is missing or not
        executable, EngineError when the engine refuses an option or does not answer.
        """
        with self._lock:
            self._start_locked()

    def _start_locked(self) -> None:
        if self._engine is not None:
            return
        s = self.settings
        path = self.path
        if not os.path.isfile(path) or not os.access(path, os.X_OK):
            why = 'not found' if not os.path.exists(path) else 'not an executable file'
            raise EngineMissingError(f'chess engine {path}: {why} (set the engine_path '
                                     f'parameter; Debian: apt install stockfish)')
        try:
            engine = chess.engine.SimpleEngine.popen_uci(list(s.command),
                                                         timeout=s.start_timeout)
        except FileNotFoundError as exc:
            raise EngineMissingError(f'chess engine {path}: {exc}') from None
        except (chess.engine.EngineError, TimeoutError, OSError) as exc:
            raise EngineError(f'chess engine {path} did not start: '
                              f'{type(exc).__name__}: {exc}') from None
        try:
            options = s.options()
            unknown = [n for n in options if n not in engine.options]
            if unknown:
                raise EngineError(f'chess engine {path} has no option {", ".join(unknown)}')
            try:
                engine.configure(options)
            except (chess.engine.EngineError, ValueError) as exc:
                raise EngineError(f'chess engine {path} refused the options {options}: {exc}') \
                    from None
        except BaseException:
            self._kill(engine)
            raise
        engine.timeout = s.margin
        self._engine = engine
        self.name = str(engine.id.get('name', path))
        self._log(f'engine {self.name} (pid {self.pid}) started: {options}')

    def close(self) -> None:
        """Stop the engine (quit, then kill it by its PID if it lingers)."""
        with self._lock:
            engine, self._engine = self._engine, None
        if engine is not None:
            self._kill(engine, polite=True)

    def _kill(self, engine: chess.engine.SimpleEngine, polite: bool = False) -> None:
        pid = None
        try:
            pid = int(engine.transport.get_pid())
        except (AttributeError, TypeError, ValueError):
            pass
        if polite:
            try:
                engine.quit()
            except (chess.engine.EngineError, TimeoutError, RuntimeError, OSError):
                pass
        if pid is not None:
            try:
                os.kill(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        try:
            engine.close()
        except (RuntimeError, OSError):
            pass

    # --- search ----------------------------------------------------------------------------
    def choose(self, board: chess.Board, limit: chess.engine.Limit,
               stop: Callable[[], bool] = lambda: False,
               on_problem: Optional[Callable[[str], None]] = None,
               root_moves: Optional[Sequence[chess.Move]] = None) -> Optional[SearchResult]:
        """Return the engine's move for the position, restarting the engine as needed.

        `limit.time` must be set; `root_moves` (if given) are the only moves the engine may
        choose among. Tries until an answer comes or `stop()` is true (then
        None). Each failure (engine missing, died, hung past limit.time + margin, refused)
        is reported to `on_problem` and the log, the engine restarted (after a pause that
        grows from 0.2 to 5 s while it keeps failing) and the same position asked again.
        """
        if limit.time is None or not limit.time > 0.0:
            raise ValueError('the engine is always given a time limit (Limit(time=...))')
        position = board.copy()
        problems: list[str] = []
        restarts = 0
        pause = 0.2
        while not stop():
            try:
                with self._lock:
                    self._start_locked()
                    engine = self._engine
                assert engine is not None
                t0 = time.monotonic()
                result = engine.play(position, limit,
                                     root_moves=list(root_moves) if root_moves else None)
                wall = time.monotonic() - t0
                if result.move is None or result.move not in position.legal_moves or (
                        root_moves and result.move not in root_moves):
                    raise EngineError(f'the engine answered {result.move} in '
                                      f'{position.fen()}: not a legal move')
                return SearchResult(result.move, wall, restarts, tuple(problems))
            except (EngineError, chess.engine.EngineError, TimeoutError, OSError) as exc:
                if isinstance(exc, TimeoutError):
                    what = (f'the engine gave no move within {limit.time:.2f} + '
                            f'{self.settings.margin:.2f} s (hung): killed, restarting')
                elif isinstance(exc, chess.engine.EngineTerminatedError):
                    what = f'the engine died during the search ({exc}): restarting'
                elif isinstance(exc, EngineMissingError):
                    what = f'{exc}; trying again'
                else:
                    what = f'engine failure: {type(exc).__name__}: {exc}; restarting'
                problems.append(what)
                self._log(what)
                if on_problem is not None:
                    on_problem(what)
                with self._lock:
                    engine_to_kill, self._engine = self._engine, None
                if engine_to_kill is not None:
                    self._kill(engine_to_kill)
                restarts += 1
                self.restarts += 1
                deadline = time.monotonic() + pause
                while time.monotonic() < deadline and not stop():
                    time.sleep(0.02)
                pause = min(5.0, 2.0 * pause)
        return None
