"""The planner's game loop, ROS-free: turns, learning the opponent's move, the robot's turn.

`Session` holds the game and everything around it; the chess_planner node feeds it
(requests from its services, world states, board observations) and calls `step` from a
worker thread. The robot is behind the small `Robot` interface (time, reference,
execute a path), so this runs without ROS in the tests with a stand-in robot.

The opponent's move is learnt after the opponent's clock press, from `move_source`:
``typed`` (a move typed before or after the press), ``world`` (the pieces' squares in a
world state stamped at or after the press: the simulator's ground truth) or ``vision``
(a board observation that is accepted, made against the current position and legal; a
``board_disagrees`` observation pauses the game until one agrees again). A typed move is
taken in any mode (a person may correct the reader).

The robot's turn: its move from the script when the game follows the script, else from
the engine (only among the moves the robot can make: a promotion with no piece for it is
excluded), with a time limit from its clock; the motions planned and the whole path
validated as the trajectory generator will (and its blends checked clear of the pieces:
motions.check_clearance); executed; a grasp that feels nothing is tried
once more from above; any other failure, or a second failed grasp, takes the gripper
straight up and home and pauses the game with the reason, the position unchanged (the
slots record the motions that were done). `resume` goes on with the rest of the move.
Once the robot is home its clock is pressed.
"""

from __future__ import annotations

import dataclasses
import datetime
import re
import threading
from typing import Callable, Optional, Protocol, Sequence

import chess
import chess.engine

from delta_chess.board import BoardGeometry
from delta_chess.engine import EngineSupervisor
from delta_chess.game import (
    BOTH,
    color_name,
    Game,
    GameError,
    MoveRecord,
    parse_color,
    think_limit,
    ThinkSettings,
)
from delta_chess.motions import (
    check_clearance,
    home_waypoint,
    Ledger,
    MotionLimits,
    move_waypoints,
    MovePlan,
    piece_words,
    plan_move,
    PlanError,
    PlannedWaypoint,
    recovery_waypoints,
    retry_waypoints,
    validate_waypoints,
)
from delta_chess.reading import infer_move, read_placement, SeenPiece
from delta_chess.script import Script
from delta_control.generator_core import GoalLimits, GRIPPER_OPEN

__all__ = ['ExecutionResult', 'Robot', 'Session', 'SessionConfig', 'StatusView',
           'failed_waypoint']

MOVE_SOURCES = ('vision', 'typed', 'world')

_WAYPOINT_RE = re.compile(r'^waypoint (\d+): ')


def failed_waypoint(message: str) -> Optional[int]:
    """Return the waypoint index of an execute_path failure message ('waypoint 7: ...')."""
    m = _WAYPOINT_RE.match(message)
    return int(m.group(1)) if m else None


@dataclasses.dataclass(frozen=True)
class ExecutionResult:
    """How a path went."""

    success: bool
    """Every waypoint reached and every gripper action done."""
    message: str
    """The trajectory generator's words (or why it was not sent)."""
    failed_index: Optional[int] = None
    """The waypoint that failed (None: none, or the goal was refused as a whole)."""
    refused: bool = False
    """The path was refused before anything moved (its validation, the robot not ready)."""


class Robot(Protocol):
    """What the session needs of the robot."""

    def now(self) -> Optional[float]:
        """Return the time (s, the game's time base), None while there is none yet."""

    def reference(self) -> Optional[Sequence[float]]:
        """Return the controller's reference position (delta_base, m), None if unknown."""

    def execute(self, path: Sequence[PlannedWaypoint]) -> ExecutionResult:
        """Run a path (execute_path) and wait for its end."""


@dataclasses.dataclass(frozen=True)
class SessionConfig:
    """Everything the session is set up with."""

    geometry: BoardGeometry = dataclasses.field(default_factory=BoardGeometry)
    robot_color: Optional[chess.Color] = chess.WHITE
    """The robot's side; game.BOTH: it plays both (self-play)."""
    base_time: float = 180.0
    increment: float = 2.0
    start_fen: str = ''
    move_source: str = 'typed'
    execute_moves: bool = True
    limits: MotionLimits = MotionLimits()
    goal_limits: GoalLimits = GoalLimits(1.0, 10.0, 200.0, 2.0, 20.0, 500.0, 0.08)
    think: ThinkSettings = ThinkSettings()
    grasp_retries: int = 1
    ready_opening: float = 0.0
    """Before a game's clock starts, the robot goes home with the pads at this opening (m;
    0: no such step). From the 50 mm the gripper may start at, narrowing to a grasp
    takes 0.6 s, which would otherwise fall into the first move."""
    check_paths: bool = False
    """Validate each path here too (the trajectory generator's validation, with ruckig)
    before sending it; the generator validates every path it is sent anyway."""
    robot_script: Optional[Script] = None
    names: tuple[str, str] = ('delta robot', 'opponent')
    max_plies: int = 0
    """Stop the game (state 'stopped': nobody moves, the clocks stop) once it has this many
    plies; 0: play to its end. The game is not over: its PGN says unterminated."""

    def __post_init__(self) -> None:
        """Check the move source."""
        if self.move_source not in MOVE_SOURCES:
            raise ValueError(f'move_source must be one of {MOVE_SOURCES}, got '
                             f'{self.move_source!r}')


@dataclasses.dataclass(frozen=True)
class StatusView:
    """The game now, as ChessStatus carries it."""

    stamp: float
    state: str
    reason: str
    fen: str
    turn: str
    robot_color: str
    move_source: str
    white_clock: float
    black_clock: float
    clock_running: str
    time_control: str
    ply: int
    last_move_san: str
    last_move_uci: str
    result: str
    termination: str
    ledger: str
    engine_pid: int


@dataclasses.dataclass
class _Paused:
    reason: str
    plan: Optional[MovePlan] = None
    next_motion: int = 0
    think_time: float = 0.0
    chosen_at: float = 0.0


class Session:
    """The game as the planner runs it (module doc)."""

    def __init__(self, config: SessionConfig, engine: Optional[EngineSupervisor] = None,
                 log: Optional[Callable[[str], None]] = None) -> None:
        self.config = config
        self.engine = engine
        self._log = log or (lambda text: None)
        self.lock = threading.RLock()
        self.game: Optional[Game] = None
        self.generation = 0
        """Counts games: an answer for an older game is dropped."""
        self.activity = ''
        """'thinking', 'planning', 'executing' while the robot's turn runs."""
        self.activity_reason = ''
        self.paused: Optional[_Paused] = None
        self.reading_reason = ''
        """Why the opponent's move has not been learnt yet (after the press)."""
        self.board_mismatch = ''
        """vision: why the board disagrees ('' when it agrees)."""
        self.pending_typed: Optional[chess.Move] = None
        self._observation: Optional[tuple[str, str, bool, str]] = None
        self.records: list[MoveRecord] = []
        """Moves made, for the node to publish (it drains them)."""
        self.changed = threading.Event()
        """Set on every change worth a status."""
        self.stopping = False
        self._resume_plan: Optional[_Paused] = None
        self._ready_pending = False
        self._grasp_retries = 0
        """Grasps tried again from above for the robot's move under way."""

    # --- requests ---------------------------------------------------------------------------
    def new_game(self, now: Optional[float], fen: str = '', robot_color: Optional[str] = None,
                 base: float = 0.0, increment: float = -1.0,
                 date: Optional[datetime.date] = None) -> str:
        """Start a new game (GameError saying why not); return what was started.

        `date` is the PGN's Date header (metadata only).
        """
        c = self.config
        color = c.robot_color if not robot_color else parse_color(robot_color, both=True)
        base = c.base_time if base <= 0.0 else base
        increment = c.increment if increment < 0.0 else increment
        ready = c.execute_moves and c.ready_opening > 0.0
        game = Game(c.geometry, color, base, increment, fen or c.start_fen or None,
                    None if ready else now, names=c.names, date=date)
        with self.lock:
            self.game = game
            self.generation += 1
            self.paused = None
            self.reading_reason = ''
            self.board_mismatch = ''
            self.pending_typed = None
            self._observation = None
            self.activity = ''
            self._ready_pending = ready
        self._changed()
        text = (f'new game: robot {color_name(color)}, {game.clock.time_control()}, '
                f'{game.board.fen()}')
        self._log(text)
        return text

    def typed_move(self, text: str, press: bool, now: Optional[float]
                   ) -> tuple[bool, str, str, str]:
        """Take a typed opponent's move: (accepted, message, uci, san); nothing changes if not."""
        with self.lock:
            game = self._game()
            try:
                move = game.check_opponent_move(text)
            except GameError as exc:
                return False, f'refused: {exc}', '', ''
            san = game.board.san(move)
            if game.pending_press is not None:
                self._apply_opponent(move, 'typed')
                return True, f'{san} played (the clock was pressed already)', move.uci(), san
            if press:
                if now is None:
                    return False, 'refused: no time yet (no hardware stamps)', '', ''
                try:
                    game.opponent_press(now)
                except GameError as exc:
                    return False, f'refused: {exc}', '', ''
                self._apply_opponent(move, 'typed')
                return True, f'{san} played and the clock pressed', move.uci(), san
            self.pending_typed = move
            self._changed()
            return True, f'{san} noted: it is played at the clock press', move.uci(), san

    def press(self, now: Optional[float]) -> tuple[bool, str]:
        """Press the opponent's clock (its move is learnt after it)."""
        if now is None:
            return False, 'no time yet (no hardware stamps)'
        with self.lock:
            game = self._game()
            try:
                used = game.opponent_press(now)
            except GameError as exc:
                return False, str(exc)
            self.reading_reason = 'pressed: reading the move'
            if self.pending_typed is not None:
                move, self.pending_typed = self.pending_typed, None
                self._apply_opponent(move, 'typed')
                return True, f'pressed after {used:.1f} s; the typed move is played'
            self._learn_from_stored_observation()
            self._changed()
            return True, f'pressed after {used:.1f} s'

    def resign(self, now: Optional[float]) -> tuple[bool, str]:
        """Resign for the opponent (in self-play: for the side to move)."""
        with self.lock:
            game = self._game()
            side = game.board.turn if game.robot_color is BOTH else not game.robot_color
            try:
                game.resign(side, now if now is not None else 0.0)
            except GameError as exc:
                return False, str(exc)
            self.activity = ''
            self._changed()
            return True, game.describe_end()

    def pause(self, reason: str) -> tuple[bool, str]:
        """Pause the game from outside with the reason (a collision supervisor's).

        Nothing more is started until resume(); a move under way is not stopped here (the
        robot's own reaction stops it, and its failure joins this reason). False when
        there is no game or it is paused already.
        """
        with self.lock:
            if self.game is None:
                return False, 'no game: nothing to pause'
            if self.paused is not None:
                return False, f'already paused: {self.paused.reason}'
            gen = self.generation
        self._pause(gen, reason)
        return True, f'paused: {reason}'

    def resume(self) -> tuple[bool, str]:
        """Go on after a pause (the rest of the robot's move, if one was under way)."""
        with self.lock:
            if self.paused is None:
                return False, 'the game is not paused'
            p, self.paused = self.paused, None
            self._resume_plan = p if p.plan is not None else None
            self._changed()
            if p.plan is None:
                return True, 'resumed'
            left = len(p.plan.motions) - p.next_motion
            return True, f'resuming {p.plan.san}: {left} motion(s) left'

    def tick(self, now: Optional[float]) -> None:
        """See a flag fall (called often, whatever else runs)."""
        if now is None:
            return
        with self.lock:
            game = self.game
            if game is not None and game.check_flag(now):
                self._log(f'game over: {game.describe_end()}')
                self.activity = ''
                self._changed()

    # --- inputs -------------------------------------------------------------------------------
    def on_world(self, pieces: Sequence[SeenPiece], stamp: float) -> None:
        """Take a world state (move_source world): learn the opponent's move after a press."""
        if self.config.move_source != 'world':
            return
        with self.lock:
            game = self.game
            if game is None or game.over or game.pending_press is None or \
                    stamp < game.pending_press:
                return
            got = infer_move(game.board, read_placement(pieces, self.config.geometry))
            if got.status == 'ok' and got.move is not None:
                self._apply_opponent(got.move, 'world')
            elif got.reason != self.reading_reason:
                self.reading_reason = f'{got.status}: {got.reason}'
                self._changed()

    def on_observation(self, fen_before: str, status: str, accepted: bool, move_uci: str,
                       reason: str) -> None:
        """Take a board observation (move_source vision)."""
        if self.config.move_source != 'vision':
            return
        with self.lock:
            game = self.game
            if game is None or game.over or fen_before != game.board.fen():
                return
            if status == 'board_disagrees':
                if self.board_mismatch != reason:
                    self.board_mismatch = reason or 'the board disagrees with the game'
                    self._changed()
                return
            if status in ('ok', 'no_change') and self.board_mismatch:
                self.board_mismatch = ''
                self._changed()
            if status == 'ok' and accepted:
                self._observation = (fen_before, status, accepted, move_uci)
                self._learn_from_stored_observation()
            elif game.pending_press is not None and reason != self.reading_reason:
                self.reading_reason = f'{status}: {reason}'
                self._changed()

    def _learn_from_stored_observation(self) -> None:
        game = self.game
        obs = self._observation
        if game is None or obs is None or game.pending_press is None:
            return
        if self.board_mismatch or obs[0] != game.board.fen():
            return
        try:
            move = chess.Move.from_uci(obs[3])
        except ValueError:
            return
        if move not in game.board.legal_moves:
            self.reading_reason = f'the reader saw {obs[3]}, not a legal move here'
            return
        self._observation = None
        self._apply_opponent(move, 'vision')

    def _apply_opponent(self, move: chess.Move, how: str) -> None:
        game = self._game()
        record = game.apply_opponent_move(move)
        self.records.append(record)
        self.reading_reason = ''
        self.pending_typed = None
        self._log(f'opponent: {record.san} ({how}), clock {record.clock_time:.2f} s')
        self._changed()

    # --- the loop ------------------------------------------------------------------------
    def step(self, robot: Robot) -> None:
        """Do what is due now: get ready, start the clock, see a flag fall, move the robot."""
        now = robot.now()
        with self.lock:
            game = self.game
            if game is None or now is None:
                return
            ready = self._ready_pending and self.paused is None
            gen = self.generation
        if ready and not self._get_ready(robot, gen):
            return
        with self.lock:
            if game is not self.game or self._ready_pending:
                return
            now = robot.now() or now
            if game.clock.running is None and not game.over and not game.records:
                game.start_clock(now)
                self._changed()
            if game.check_flag(now):
                self._log(f'game over: {game.describe_end()}')
                self._changed()
                return
            if self._at_ply_limit(game):
                if game.clock.running is not None:
                    game.clock.stop(now)
                    self._log(f'stopped: ply limit {self.config.max_plies} reached')
                    self._changed()
                return
            if game.over or not game.robot_to_move or self.paused is not None or \
                    self.board_mismatch:
                return
            resume, self._resume_plan = self._resume_plan, None
        if resume is not None and resume.plan is not None:
            self._finish_move(robot, gen, resume.plan, resume.next_motion, resume.think_time,
                              resume.chosen_at)
            return
        self._robot_move(robot, gen)

    def _get_ready(self, robot: Robot, gen: int) -> bool:
        """Take the robot home with the pads at `ready_opening` before the clock starts."""
        cfg = self.config
        here = robot.reference()
        if here is None:
            return False            # no controller state yet: wait
        self._set_activity(gen, 'executing', 'getting ready: home, the pads at '
                           f'{cfg.ready_opening * 1e3:.1f} mm')
        path = [PlannedWaypoint(dataclasses.replace(
            home_waypoint(cfg.geometry, cfg.limits).request, gripper_action=GRIPPER_OPEN,
            gripper_target=cfg.ready_opening, gripper_duration=cfg.limits.open_timeout),
            -1, 'home', f'home, opening to {cfg.ready_opening * 1e3:.1f} mm')]
        result = robot.execute(path)
        with self.lock:
            if self.generation != gen:
                return False
            if not result.success:
                self.activity = ''
                self._pause(gen, f'the robot could not get ready: {result.message} (resume '
                            f'once it can)')
                return False
            self._ready_pending = False
            self.activity = ''
            self._changed()
        return True

    def _at_ply_limit(self, game: Game) -> bool:
        n = self.config.max_plies
        return n > 0 and not game.over and len(game.board.move_stack) >= n

    def _current(self, gen: int) -> bool:
        return not self.stopping and self.generation == gen and self.game is not None and \
            not self.game.over

    def _robot_move(self, robot: Robot, gen: int) -> None:
        with self.lock:
            game = self._game()
            board = game.board.copy()
            ledger = game.ledger
        self._set_activity(gen, 'thinking', '')
        t0 = robot.now()
        move = self._choose(board, ledger, robot, gen)
        t1 = robot.now()
        if move is None or not self._current(gen):
            return
        think = (t1 - t0) if t0 is not None and t1 is not None else 0.0
        try:
            plan = plan_move(board, move, self.config.geometry, ledger)
        except PlanError as exc:
            self._pause(gen, f'cannot make {board.san(move)}: {exc}')
            return
        self._finish_move(robot, gen, plan, 0, think, t1 if t1 is not None else 0.0)

    def _choose(self, board: chess.Board, ledger: Ledger, robot: Robot,
                gen: int) -> Optional[chess.Move]:
        script = self.config.robot_script
        if script is not None:
            move = script.next_move(board)
            if move is not None:
                self._log(f'robot: {board.san(move)} from the script')
                return move
        makeable = []
        for m in board.legal_moves:
            try:
                plan_move(board, m, self.config.geometry, ledger)
                makeable.append(m)
            except PlanError:
                pass
        if not makeable:
            self._pause(gen, 'the robot can make none of the legal moves')
            return None
        if self.engine is None:
            self._pause(gen, 'no engine, and the script has no move for this position')
            return None
        with self.lock:
            game = self._game()
            now = robot.now() or 0.0
            left = game.clock.left(game.board.turn, now)      # the robot's side to move
            inc = game.clock.increment
            wc, bc = game.clock.left(chess.WHITE, now), game.clock.left(chess.BLACK, now)
        limit = chess.engine.Limit(time=think_limit(left, inc, self.config.think),
                                   white_clock=max(wc, 0.01), black_clock=max(bc, 0.01),
                                   white_inc=inc, black_inc=inc)
        n_legal = board.legal_moves.count()

        def problem(text: str) -> None:
            self._set_activity(gen, 'thinking', f'engine: {text}')

        result = self.engine.choose(board, limit, lambda: not self._current(gen), problem,
                                    makeable if len(makeable) < n_legal else None)
        if result is None:
            return None
        self._log(f'robot: {board.san(result.move)} from the engine in '
                  f'{result.wall_time:.2f} s (limit {limit.time:.2f} s'
                  + (f', {result.restarts} restart(s)' if result.restarts else '') + ')')
        return result.move

    def _finish_move(self, robot: Robot, gen: int, plan: MovePlan, first: int, think: float,
                     chosen_at: float) -> None:
        cfg = self.config
        if cfg.execute_moves:
            ok = self._execute(robot, gen, plan, first, think, chosen_at)
            if not ok:
                return
        now = robot.now()
        with self.lock:
            if not self._current(gen) or now is None:
                return
            game = self._game()
            if game.check_flag(now):        # the flag fell while the robot moved
                self._log(f'game over: {game.describe_end()}')
                self.activity = ''
                self._changed()
                return
            move = chess.Move.from_uci(plan.uci)
            try:
                record = game.apply_robot_move(move, now, think, max(0.0, now - chosen_at),
                                               plan.ledger_after, self._grasp_retries)
            except GameError as exc:
                self._log(f'robot move {plan.san} not applied: {exc}')
                return
            self.records.append(record)
            self.activity = ''
            self.activity_reason = ''
            self._log(f'robot: {record.san} made; clock {record.clock_time:.2f} s '
                      f'(think {think:.2f} s, execution {record.execution_time:.2f} s)')
            self._changed()

    def _execute(self, robot: Robot, gen: int, plan: MovePlan, first: int, think: float,
                 chosen_at: float) -> bool:
        cfg = self.config
        geometry = cfg.geometry
        path = move_waypoints(plan, geometry, cfg.limits, first)
        start = robot.reference()
        if start is None:
            self._pause(gen, 'no controller reference yet (is the impedance_controller '
                        'running?)', plan, first, think, chosen_at)
            return False
        if cfg.check_paths:
            try:
                goal = validate_waypoints(start, path, cfg.goal_limits)
                check_clearance(goal.plan, path, plan.motions, geometry)
            except PlanError as exc:
                self._pause(gen, f'{plan.san} cannot be executed: {exc}', plan, first, think,
                            chosen_at)
                return False
        self._set_activity(gen, 'executing', f'{plan.san}: {len(plan.motions) - first} '
                           f'motion(s)')
        retries = cfg.grasp_retries
        self._grasp_retries = 0
        done = first
        while True:
            result = robot.execute(path)
            if result.success:
                return True
            i = result.failed_index
            if result.refused:
                what = f' ({path[i].what})' if i is not None and i < len(path) else ''
                self._pause(gen, f'{plan.san} cannot be executed{what}: {result.message}',
                            plan, done, think, chosen_at)
                return False
            # Motions whose last waypoint (the retreat) came before the failure are done.
            if i is not None:
                for wp in path[:i]:
                    if wp.role == 'retreat':
                        done = max(done, wp.motion + 1)
            with self.lock:
                if self.game is not None and self.generation == gen and done > 0:
                    self.game.ledger = plan.motions[done - 1].ledger_after
            failed = path[i] if i is not None and i < len(path) else None
            grasp = failed is not None and failed.role == 'grasp' and \
                'close_until_contact' in result.message
            if grasp and retries > 0 and self._current(gen):
                assert failed is not None and i is not None
                retries -= 1
                self._grasp_retries += 1
                self._log(f'{failed.what}: nothing felt ({result.message}); trying again '
                          f'from above')
                self._set_activity(gen, 'executing', f'{plan.san}: grasp failed, trying '
                                   f'again from above')
                path = retry_waypoints(path, i, geometry, cfg.limits)
                continue
            what = failed.what if failed is not None else 'the path'
            if grasp:
                reason = (f'{plan.san}: the grasp failed twice ({what}): {result.message}. '
                          f'Put the piece back on its square and resume')
            else:
                reason = f'{plan.san}: {what} failed: {result.message}'
                if failed is not None and failed.motion >= 0 and failed.role != 'ready':
                    m = plan.motions[failed.motion]
                    reason += (f'. Put the {piece_words(m.piece)} back on {m.source} and '
                               f'resume')
            here = robot.reference()
            if here is not None:
                opening = plan.motions[min(done, len(plan.motions) - 1)].opening
                away = recovery_waypoints(here, geometry, cfg.limits, opening)
                back = robot.execute(away)
                if not back.success:
                    reason += f'; and the way home failed too: {back.message}'
            self._pause(gen, reason, plan, done, think, chosen_at)
            return False

    # --- helpers -------------------------------------------------------------------------
    def _game(self) -> Game:
        if self.game is None:
            raise GameError('no game: start one (delta chess new)')
        return self.game

    def _pause(self, gen: int, reason: str, plan: Optional[MovePlan] = None, next_motion: int = 0,
               think: float = 0.0, chosen_at: float = 0.0) -> None:
        with self.lock:
            if self.generation != gen:
                return
            if self.paused is not None and self.paused.plan is None:
                reason = f'{self.paused.reason}; then {reason}'   # an outside pause first
            self.paused = _Paused(reason, plan, next_motion, think, chosen_at)
            self.activity = ''
            self._log(f'paused: {reason}')
            self._changed()

    def _set_activity(self, gen: int, activity: str, reason: str) -> None:
        with self.lock:
            if self.generation == gen:
                self.activity, self.activity_reason = activity, reason
                self._changed()

    def _changed(self) -> None:
        self.changed.set()

    def status(self, now: Optional[float]) -> StatusView:
        """Return the game now."""
        with self.lock:
            game = self.game
            t = now if now is not None else 0.0
            pid = self.engine.pid if self.engine is not None else None
            if game is None:
                return StatusView(t, 'idle', 'no game: start one (delta chess new)', '', '',
                                  color_name(self.config.robot_color), self.config.move_source,
                                  0.0, 0.0, '', '', 0, '', '', '*', '', '', pid or 0)
            if game.over:
                state, reason = 'over', game.describe_end()
            elif self._at_ply_limit(game):
                state, reason = 'stopped', f'ply limit {self.config.max_plies} reached'
            elif self.paused is not None:
                state, reason = 'paused', self.paused.reason
            elif self._ready_pending:
                state = 'starting'
                reason = self.activity_reason or 'the robot gets ready; the clock starts then'

            elif self.board_mismatch:
                state, reason = 'paused', f'the board disagrees: {self.board_mismatch}'
            elif game.robot_to_move:
                state = self.activity or 'thinking'
                reason = self.activity_reason
                if now is None:
                    reason = 'waiting for hardware time'
            elif game.pending_press is not None:
                state, reason = 'reading', self.reading_reason
            else:
                state = 'opponent_to_move'
                reason = (f'{self.pending_typed.uci()} typed: waiting for the clock press'
                          if self.pending_typed is not None else
                          "waiting for the opponent's move and clock press")
            last = game.records[-1] if game.records else None
            running = game.clock.running
            return StatusView(
                t, state, reason, game.board.fen(), color_name(game.board.turn),
                color_name(game.robot_color), self.config.move_source,
                game.clock.left(chess.WHITE, t), game.clock.left(chess.BLACK, t),
                color_name(running) if running is not None else '', game.clock.time_control(),
                len(game.board.move_stack), last.san if last else '', last.uci if last else '',
                game.result, game.termination, game.ledger.to_text(), pid or 0)

    def drain_records(self) -> list[MoveRecord]:
        """Return the moves made since the last call."""
        with self.lock:
            out, self.records = self.records, []
            return out
