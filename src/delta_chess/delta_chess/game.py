"""The game: the position, whose turn, the chess clock, the ends of a game and the PGN (no ROS).

Time. Every time here is one number in seconds on one time base, handed in by the caller
(`now`): the chess_planner node hands in hardware time, the stamp of the robot's newest
sample, so that a lockstep simulation or a replay charges the clocks the same way every
time. Nothing here reads a clock of its own.

The clock (`ChessClock`) is a speed-chess clock with a Fischer increment: one side's time
runs at a time; a press stops it, adds the increment to it and starts the other's. The
game starts White's clock. The robot's clock runs from the opponent's press until the
robot's piece is placed and it is home, when the planner presses it; the opponent's runs
from that press until the opponent presses.

The ends: checkmate, stalemate, insufficient material, the 75-move rule and fivefold
repetition (python-chess's outcome), threefold repetition and the 50-move rule (as claimed
once the position arises: nobody at a robot's board is there to claim them), a flag fall
(the side whose clock reaches zero loses, unless the other side cannot mate by any series
of legal moves: a draw, FIDE Laws of Chess article 6.9; python-chess's
has_insufficient_material decides that), and resignation.
"""

from __future__ import annotations

import dataclasses
import datetime
import io
import math
from typing import Final, Optional

import chess
import chess.pgn

from delta_chess.board import BoardGeometry
from delta_chess.motions import Ledger, move_kind

__all__ = ['ChessClock', 'Game', 'GameError', 'MoveRecord', 'ThinkSettings', 'color_name',
           'parse_color', 'think_limit']

TERMINATION_NAMES = {
    chess.Termination.CHECKMATE: 'checkmate',
    chess.Termination.STALEMATE: 'stalemate',
    chess.Termination.INSUFFICIENT_MATERIAL: 'insufficient_material',
    chess.Termination.SEVENTYFIVE_MOVES: 'seventy_five_moves',
    chess.Termination.FIVEFOLD_REPETITION: 'fivefold_repetition',
    chess.Termination.FIFTY_MOVES: 'fifty_moves',
    chess.Termination.THREEFOLD_REPETITION: 'threefold_repetition',
}
"""python-chess's terminations by the names of ChessStatus.termination."""


def _ending(board: chess.Board) -> Optional[tuple[str, str]]:
    """Return (result, termination) if the position ends the game, else None.

    python-chess's outcome without claims, then threefold repetition and the 50-move rule
    as if claimed when they arise (nobody at a robot's board is there to claim them; a
    claim by announcing the next move is not made for anyone).
    """
    outcome = board.outcome(claim_draw=False)
    if outcome is not None:
        return outcome.result(), TERMINATION_NAMES.get(outcome.termination,
                                                       outcome.termination.name.lower())
    if board.is_repetition(3):
        return '1/2-1/2', 'threefold_repetition'
    if board.is_fifty_moves():
        return '1/2-1/2', 'fifty_moves'
    return None


class GameError(ValueError):
    """A request the game refuses (illegal move, wrong turn, game over); says why."""


BOTH: Final = None
"""The robot's side when it plays both (self-play, as in the paper's Fig. 9)."""


def color_name(color: Optional[chess.Color]) -> str:
    """Return 'white', 'black', or 'both' for BOTH (the robot's side in self-play)."""
    if color is BOTH:
        return 'both'
    return 'white' if color == chess.WHITE else 'black'


def parse_color(text: str, both: bool = False) -> Optional[chess.Color]:
    """Return the colour named 'white' or 'black' (or 'both' if allowed: BOTH).

    GameError otherwise.
    """
    value = text.strip().lower()
    if both and value == 'both':
        return BOTH
    if value not in ('white', 'black'):
        allowed = "'white', 'black' or 'both'" if both else "'white' or 'black'"
        raise GameError(f'colour must be {allowed}, got {text!r}')
    return chess.WHITE if value == 'white' else chess.BLACK


def _finite(name: str, value: float, low: float = 0.0) -> float:
    v = float(value)
    if not (math.isfinite(v) and v >= low):
        raise GameError(f'{name} must be a finite number >= {low}, got {value!r}')
    return v


class ChessClock:
    """Two countdown clocks (s) on the caller's time base; at most one runs."""

    def __init__(self, base: float, increment: float) -> None:
        """Give both sides `base` s; `increment` s are added to a side at each of its presses."""
        self.base = _finite('base time', base)
        if self.base <= 0.0:
            raise GameError(f'base time must be > 0 s, got {base!r}')
        self.increment = _finite('increment', increment)
        self._left = {chess.WHITE: self.base, chess.BLACK: self.base}
        self.running: Optional[chess.Color] = None
        """The side whose time runs, None while stopped."""
        self._since = 0.0

    def start(self, color: chess.Color, now: float) -> None:
        """Start `color`'s clock at `now` (the other's stops, without increment)."""
        self.stop(now)
        self.running = color
        self._since = float(now)

    def stop(self, now: float) -> float:
        """Stop the running clock (no increment); return how long it ran since it started."""
        if self.running is None:
            return 0.0
        used = max(0.0, float(now) - self._since)
        self._left[self.running] -= used
        self.running = None
        return used

    def press(self, now: float) -> float:
        """Press for the running side: its clock stops and gains the increment, the other's starts.

        Returns how long the pressing side's clock ran for this move.
        """
        side = self.running
        if side is None:
            raise GameError('the clock is not running')
        used = self.stop(now)
        self._left[side] += self.increment
        self.start(not side, now)
        return used

    def left(self, color: chess.Color, now: float) -> float:
        """Return the time left on `color`'s clock at `now` (s, may be < 0 past a flag fall)."""
        left = self._left[color]
        if self.running == color:
            left -= max(0.0, float(now) - self._since)
        return left

    def flag(self, now: float) -> Optional[chess.Color]:
        """Return the side whose clock has run out at `now`, or None."""
        if self.running is not None and self.left(self.running, now) <= 0.0:
            return self.running
        return None

    def time_of_flag(self) -> Optional[float]:
        """Return when the running side's time runs out (the caller's time base), or None."""
        if self.running is None:
            return None
        return self._since + self._left[self.running]

    def time_control(self) -> str:
        """Return 'base+increment' in seconds, as PGN's TimeControl writes it."""
        return f'{self.base:g}+{self.increment:g}'


@dataclasses.dataclass(frozen=True)
class MoveRecord:
    """One move as it was made (what /chess/move carries)."""

    ply: int
    """1 for White's first move of the game."""
    san: str
    """On the position before it."""
    uci: str
    """UCI."""
    color: chess.Color
    """Who moved."""
    by_robot: bool
    """The robot made it."""
    kind: str
    """motions.MOVE_KINDS."""
    think_time: float
    """The engine's search (s; 0 for a scripted move or the opponent's)."""
    execution_time: float
    """From the chosen move until the robot was home (s; 0 for the opponent's)."""
    clock_time: float
    """How long the mover's clock ran for this move (s)."""
    white_clock: float
    """Left on White's clock after the move, increment added (s)."""
    black_clock: float
    """Left on Black's clock after the move (s)."""
    fen_after: str
    """The position after it."""
    stamp: float
    """When the move's clock press was (the caller's time base, s)."""
    grasp_retries: int = 0
    """Grasps the robot tried again from above to make it (0 for the opponent's)."""


@dataclasses.dataclass(frozen=True)
class ThinkSettings:
    """How much of its clock the robot gives the engine for a move."""

    moves_to_go: float = 30.0
    """The remaining time is shared over this many moves."""
    increment_share: float = 0.8
    """This part of the increment is spent on thinking."""
    execution_reserve: float = 4.0
    """The robot's time to make a move once chosen (s): not given to the engine."""
    min_think: float = 0.1
    """Never less (s)."""
    max_think: float = 10.0
    """Never more (s)."""


def think_limit(left: float, increment: float, settings: ThinkSettings = ThinkSettings()
                ) -> float:
    """Return the engine's time for a move (s): its share of the clock, within the bounds.

    left / moves_to_go + increment_share * increment - execution_reserve, clamped to
    [min_think, max_think] and never past the time left after the execution reserve
    (min_think at the least: the engine always gets a time limit).
    """
    t = left / settings.moves_to_go + settings.increment_share * increment \
        - settings.execution_reserve
    t = min(t, left - settings.execution_reserve, settings.max_think)
    return max(settings.min_think, t)


class Game:
    """One game between the robot and its opponent: position, clock, slots, result, PGN."""

    def __init__(self, geometry: BoardGeometry,
                 robot_color: Optional[chess.Color] = chess.WHITE,
                 base: float = 180.0, increment: float = 2.0, fen: Optional[str] = None,
                 now: Optional[float] = None, ledger: Optional[Ledger] = None,
                 names: tuple[str, str] = ('delta robot', 'opponent'),
                 date: Optional[datetime.date] = None) -> None:
        """Set up the position (the standard start or `fen`) and the clocks.

        White's clock starts at `now` (None: at the first `start_clock`). `robot_color`
        BOTH: the robot plays both sides (self-play; there is no opponent to move or press).
        GameError for an invalid FEN, a position that is over already, or bad times.
        """
        try:
            self.board = chess.Board(fen) if fen else chess.Board()
        except ValueError as exc:
            raise GameError(f'invalid FEN {fen!r}: {exc}') from None
        status = self.board.status()
        if status != chess.STATUS_VALID:
            raise GameError(f'FEN {fen!r} is not a legal position ({status!r})')
        self.start_fen = self.board.fen()
        self.geometry = geometry
        self.robot_color = robot_color
        self.clock = ChessClock(base, increment)
        self.ledger = Ledger.initial(geometry) if ledger is None else ledger
        self.records: list[MoveRecord] = []
        self.result = '*'
        self.termination = ''
        self.names = names
        self.date = date
        self.pending_press: Optional[float] = None
        """When the opponent pressed for a move not yet applied (time base), or None."""
        self._opponent_used = 0.0
        if _ending(self.board) is not None:
            raise GameError(f'the game in {self.board.fen()} is over already')
        if now is not None:
            self.start_clock(now)

    # --- state ---------------------------------------------------------------------------
    @property
    def over(self) -> bool:
        """Whether the game has ended."""
        return self.result != '*'

    @property
    def turn(self) -> chess.Color:
        """Who is to move."""
        return self.board.turn

    @property
    def robot_to_move(self) -> bool:
        """Whether it is the robot's move (and the game goes on)."""
        return not self.over and self._robots(self.board.turn)

    def _robots(self, color: Optional[chess.Color]) -> bool:
        """Whether that side is the robot's."""
        return self.robot_color is BOTH or color == self.robot_color

    def start_clock(self, now: float) -> None:
        """Start the clock of the side to move (the game's start)."""
        if self.clock.running is None and not self.over:
            self.clock.start(self.board.turn, now)

    # --- moves -----------------------------------------------------------------------------
    def parse(self, text: str) -> chess.Move:
        """Return the legal move written as UCI or SAN; GameError saying why it is not one."""
        t = text.strip()
        if not t:
            raise GameError('no move given')
        try:
            move = chess.Move.from_uci(t.lower() if len(t) in (4, 5) else t)
        except ValueError:
            move = None
        if move is not None and move in self.board.legal_moves:
            return move
        try:
            return self.board.parse_san(t)
        except chess.IllegalMoveError:
            raise GameError(f'{t} is illegal in {self.board.fen()}') from None
        except chess.AmbiguousMoveError:
            raise GameError(f'{t} is ambiguous in {self.board.fen()} (say which piece)') \
                from None
        except chess.InvalidMoveError:
            if move is not None:
                raise GameError(f'{t} is illegal in {self.board.fen()}') from None
            raise GameError(f'{t} is neither UCI (e2e4, e7e8q) nor SAN (e4, Nf3, O-O)') \
                from None

    def check_opponent_move(self, text: str) -> chess.Move:
        """Return the opponent's move parsed, or GameError (game over, robot's turn, illegal)."""
        if self.over:
            raise GameError(f'the game is over ({self.result}, {self.termination})')
        if self._robots(self.board.turn):
            raise GameError(f"it is the robot's move ({color_name(self.board.turn)})")
        return self.parse(text)

    def opponent_press(self, now: float) -> float:
        """Press the opponent's clock: the robot's starts; return the time the opponent used.

        GameError when it is not the opponent's turn or the clock is not the opponent's.
        """
        if self.over:
            raise GameError(f'the game is over ({self.result}, {self.termination})')
        if self._robots(self.board.turn) or (self.clock.running is not None
                                             and self._robots(self.clock.running)):
            raise GameError("it is the robot's clock that runs: the press belongs to the robot")
        if self.clock.running is None:
            raise GameError('the clock is not running')
        used = self.clock.press(now)
        self.pending_press = now
        self._opponent_used = used
        return used

    def apply_opponent_move(self, move: chess.Move) -> MoveRecord:
        """Apply the opponent's move after its press (`opponent_press` first)."""
        if self.pending_press is None:
            raise GameError('the opponent has not pressed the clock for this move')
        now = self.pending_press
        record = self._push(move, False, 0.0, 0.0, self._opponent_used, now, None)
        self.pending_press = None
        return record

    def apply_robot_move(self, move: chess.Move, now: float, think_time: float,
                         execution_time: float, ledger_after: Optional[Ledger],
                         grasp_retries: int = 0) -> MoveRecord:
        """Apply the robot's move at `now` (its piece placed, home) and press its clock."""
        if not self.robot_to_move:
            raise GameError("it is not the robot's move")
        used = self.clock.press(now)
        return self._push(move, True, think_time, execution_time, used, now, ledger_after,
                          grasp_retries)

    def _push(self, move: chess.Move, by_robot: bool, think: float, execution: float,
              used: float, now: float, ledger_after: Optional[Ledger],
              grasp_retries: int = 0) -> MoveRecord:
        if move not in self.board.legal_moves:
            raise GameError(f'{move.uci()} is illegal in {self.board.fen()}')
        color = self.board.turn
        san = self.board.san(move)
        kind = move_kind(self.board, move)
        self.board.push(move)
        if ledger_after is not None:
            self.ledger = ledger_after
        record = MoveRecord(len(self.board.move_stack), san, move.uci(), color, by_robot, kind,
                            think, execution, used, self.clock.left(chess.WHITE, now),
                            self.clock.left(chess.BLACK, now), self.board.fen(), now,
                            grasp_retries)
        self.records.append(record)
        ending = _ending(self.board)
        if ending is not None:
            self._end(*ending, now)
        return record

    # --- the other ends --------------------------------------------------------------------
    def check_flag(self, now: float) -> bool:
        """End the game if a clock has run out by `now`; return whether it did."""
        if self.over:
            return False
        side = self.clock.flag(now)
        if side is None:
            return False
        other = not side
        if self.board.has_insufficient_material(other):
            self._end('1/2-1/2', 'time_forfeit', now)
        else:
            self._end('1-0' if other == chess.WHITE else '0-1', 'time_forfeit', now)
        return True

    def resign(self, color: chess.Color, now: float) -> None:
        """`color` resigns."""
        if self.over:
            raise GameError(f'the game is over ({self.result}, {self.termination})')
        self._end('0-1' if color == chess.WHITE else '1-0', 'resignation', now)

    def _end(self, result: str, termination: str, now: float) -> None:
        self.result = result
        self.termination = termination
        self.clock.stop(now)
        self.pending_press = None

    def describe_end(self) -> str:
        """Return how the game ended, in words ('' while it goes on)."""
        if not self.over:
            return ''
        words = self.termination.replace('_', ' ')
        if self.termination == 'time_forfeit':
            loser = 'White' if self.result == '0-1' else 'Black' if self.result == '1-0' else ''
            words = f'{loser} lost on time' if loser else 'flag fell against a lone king: draw'
        elif self.termination == 'resignation':
            words = f'{"White" if self.result == "0-1" else "Black"} resigned'
        return f'{self.result}: {words}'

    # --- PGN -------------------------------------------------------------------------------
    def pgn(self) -> str:
        """Return the game as PGN: headers, each move's [%clk h:mm:ss], the result."""
        game = chess.pgn.Game()
        h = game.headers
        h['Event'] = 'delta robot speed chess'
        h['Site'] = 'delta robot'
        if self.date is not None:
            h['Date'] = self.date.strftime('%Y.%m.%d')
        robot, other = self.names
        h['White'] = robot if self._robots(chess.WHITE) else other
        h['Black'] = robot if self._robots(chess.BLACK) else other
        h['Result'] = self.result
        h['TimeControl'] = self.clock.time_control()
        if self.start_fen != chess.STARTING_FEN:
            h['SetUp'] = '1'
            h['FEN'] = self.start_fen
            game.setup(chess.Board(self.start_fen))
        if self.over:
            h['Termination'] = 'time forfeit' if self.termination == 'time_forfeit' else 'normal'
        else:
            h['Termination'] = 'unterminated'
        node: chess.pgn.GameNode = game
        for rec in self.records:
            node = node.add_variation(chess.Move.from_uci(rec.uci))
            left = rec.white_clock if rec.color == chess.WHITE else rec.black_clock
            node.set_clock(max(0.0, math.floor(left)))
        if self.over and node is not game:
            node.comments.append(self.describe_end())
        out = io.StringIO()
        print(game, file=out, end='\n')
        return out.getvalue()
