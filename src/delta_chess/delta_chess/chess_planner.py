"""chess_planner: the robot's side of a speed-chess game, as an rclpy node (namespace /chess).

The game loop is delta_chess.session (ROS-free); here: parameters, topics, services, the
robot behind execute_path, and the threads.

Time base: hardware time, the stamp of the newest /delta/controller/state (the robot's
samples; ``clock_source: hardware``), so a lockstep simulation charges the clocks the same
way every time; ``clock_source: system`` uses the node's clock instead (for a game with
no robot: ``execute_moves: false``). The engine's search is bounded in wall time (a
UCI limit); on the simulator in lockstep the hardware clock runs at the simulation's speed
meanwhile (about 2x real time on two cores), so the robot's clock is charged that much
for thinking.

Threads: a SingleThreadedExecutor runs every callback (services, subscriptions, the
action client's futures); a worker thread runs the game (session.step: the engine, the
motions, the clock presses) and waits on the action's futures, so services are answered
while the robot moves.
"""

from __future__ import annotations

import datetime
import os
from pathlib import Path
import threading
import time
from typing import Any, Callable, Optional, Sequence

from rclpy.action import ActionClient
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from std_srvs.srv import Trigger

from delta_chess.board import BoardGeometry, GeometryError
from delta_chess.engine import EngineError, EngineSettings, EngineSupervisor
from delta_chess.game import GameError, MoveRecord, parse_color, ThinkSettings
from delta_chess.motions import human_present_limits, MotionLimits, PlannedWaypoint
from delta_chess.reading import pieces_from_world
from delta_chess.script import Script, ScriptError
from delta_chess.session import (
    ExecutionResult,
    failed_waypoint,
    MOVE_SOURCES,
    Session,
    SessionConfig,
    StatusView,
)
from delta_control.generator_core import goal_key_of, GoalLimits
from delta_control.trajectory import SegmentLimits
from delta_control.trajectory_generator import PARAMS as GENERATOR_PARAMS
from delta_msgs.action import ExecutePath
from delta_msgs.msg import (
    BoardObservation,
    ChessMove,
    ChessStatus,
    ControllerState,
    PathWaypoint,
    WorldState,
)
from delta_msgs.srv import ChessNewGame, ChessTypedMove
from delta_runtime import topics
from delta_runtime.node_main import run_node
from delta_runtime.ros_params import declare, ParamSpec

PARAMS = [
    ParamSpec('autostart', True, 'set up a game at start (otherwise wait for new_game)',
              read_only=True),
    ParamSpec('robot_color', 'white', "the robot's side (both: it plays itself, as in the "
              "paper's Fig. 9; no opponent moves or presses)", read_only=True,
              choices=('white', 'black', 'both')),
    ParamSpec('base_time', 180.0, 'time on each clock at the start, s', 1.0, 36000.0,
              read_only=True),
    ParamSpec('increment', 2.0, 'added to a clock at each of its presses, s', 0.0, 600.0,
              read_only=True),
    ParamSpec('start_fen', '', 'starting position (empty: the standard one)', read_only=True),
    ParamSpec('move_source', 'typed', "how the opponent's move is learnt: vision (the board "
              'reader on /chess/observed), typed (chess/move), world (the simulated pieces on '
              'world/state, ground truth)', read_only=True, choices=MOVE_SOURCES),
    ParamSpec('max_plies', 0, 'stop the game after this many plies (status stopped: nobody '
              'moves, the clocks stop); 0: play it to its end', 0, 10000, read_only=True),
    ParamSpec('robot_script', '', "the robot's moves while the game follows them: UCI words "
              'or a path to a UCI or PGN file (empty: the engine alone)', read_only=True),
    ParamSpec('execute_moves', True, "make the robot's moves with the robot (false: only "
              'announce them)', read_only=True),
    ParamSpec('clock_source', 'hardware', 'time base: hardware (controller/state stamps) or '
              "system (the node's clock)", read_only=True, choices=('hardware', 'system')),
    ParamSpec('robot_namespace', '/delta', "namespace of the robot's nodes", read_only=True),
    ParamSpec('pgn_file', '', 'where the PGN is written (empty: '
              '$ROS_HOME/delta_chess/game-<date>-<time>.pgn, a new file per game)',
              read_only=True),
    ParamSpec('engine_path', '/usr/games/stockfish', 'the UCI engine (Stockfish)',
              read_only=True),
    ParamSpec('skill_level', 20, "Stockfish's Skill Level", 0, 20, read_only=True),
    ParamSpec('limit_strength', False, 'UCI_LimitStrength: play at elo', read_only=True),
    ParamSpec('elo', 1350, 'UCI_Elo when limit_strength', 1350, 2850, read_only=True),
    ParamSpec('move_overhead_ms', 1000, 'Move Overhead: time the engine keeps back from its '
              "clock per move, for the robot's execution, ms", 0, 5000, read_only=True),
    ParamSpec('engine_threads', 1, 'Threads', 1, 8, read_only=True),
    ParamSpec('engine_hash_mb', 16, 'Hash, MB', 1, 1024, read_only=True),
    ParamSpec('engine_margin', 2.0, 'a search unanswered this long after its time limit is '
              'hung: the engine is killed, restarted and asked again, s', 0.1, 60.0,
              read_only=True),
    ParamSpec('moves_to_go', 30.0, "the engine's time: the clock shared over this many moves",
              1.0, 200.0, read_only=True),
    ParamSpec('increment_share', 0.8, 'part of the increment given to the engine', 0.0, 1.0,
              read_only=True),
    ParamSpec('execution_reserve', 4.0, "the robot's time to make a move, kept from the "
              'engine, s', 0.0, 60.0, read_only=True),
    ParamSpec('min_think', 0.1, "the engine's least time per move, s", 0.01, 60.0,
              read_only=True),
    ParamSpec('max_think', 10.0, "the engine's most time per move, s", 0.01, 600.0,
              read_only=True),
    ParamSpec('travel_velocity', 1.0, 'across the board at the travel height, m/s', 0.01,
              2.0, read_only=True),
    ParamSpec('travel_acceleration', 10.0, 'm/s^2', 0.1, 20.0, read_only=True),
    ParamSpec('travel_jerk', 200.0, 'm/s^3', 1.0, 500.0, read_only=True),
    ParamSpec('approach_velocity', 0.5, 'down to a grasp or set-down and up again, m/s',
              0.01, 2.0, read_only=True),
    ParamSpec('approach_acceleration', 10.0, 'm/s^2', 0.1, 20.0, read_only=True),
    ParamSpec('approach_jerk', 300.0, 'm/s^3', 1.0, 500.0, read_only=True),
    ParamSpec('human_present', True, 'a person may reach into the workspace (the default: '
              'someone plays at the board): travel and approach speeds capped so that a hit '
              'on a finger stays within 70 N transient and 35 N clamped (ISO/TS 15066 hand '
              'model, docs/finger_safety.md); false only where no one can reach the board '
              '(a simulated opponent, a guarded cell)', read_only=True),
    ParamSpec('blend_radius', 0.03, 'largest blend radius at a corner of a move where no '
              'gripper action stops it (each corner gets less where the pieces need it), m; '
              '0: stop at every waypoint', 0.0, 0.1, read_only=True),
    ParamSpec('open_on_the_way', True, 'with blends, the pads open for each piece on the way '
              "to it (from home, or the previous set-down's retreat: an open that does not stop "
              'the path, done before the descent); false: at rest, at home or above the piece',
              read_only=True),
    ParamSpec('close_timeout', 1.0, 'a grasp not felt by both pads within this fails, s of '
              'hardware time', 0.05, 60.0, read_only=True),
    ParamSpec('open_timeout', 1.0, 'an open not done within this fails, s', 0.05, 60.0,
              read_only=True),
    ParamSpec('grasp_retries', 1, 'a grasp that felt nothing is tried again from above this '
              'often before the game pauses', 0, 5, read_only=True),
    ParamSpec('ready_opening', 0.021, 'before the clock starts the robot goes home with the '
              "pads at this opening, m (0: it does not; a pawn's grasp opens 21 mm)", 0.0,
              0.05, read_only=True),
    ParamSpec('check_paths', False, "validate each path here (the trajectory generator's "
              'goal validation) before sending it; the generator validates it anyway',
              read_only=True),
    ParamSpec('status_period', 1.0, 'status is published on every change and this often, s '
              '(wall clock)', 0.05, 60.0, read_only=True),
    ParamSpec('goal_timeout_margin', 30.0, 'a path not finished this long (wall clock) after '
              'its planned duration times 4 is given up, s', 1.0, 3600.0, read_only=True),
]

BOARD_PARAMS = [
    ParamSpec('board_center', [0.0, 0.0], "centre of the board's playing area in delta_base, "
              'm', -0.3, 0.3, read_only=True),
    ParamSpec('board_yaw', 0.0, 'rotation of the board about z, rad', -3.2, 3.2,
              read_only=True),
    ParamSpec('board_surface_z', 0.499, "height of the board's surface in delta_base (z "
              'down), m', 0.3, 0.7, read_only=True),
    ParamSpec('square', 0.028, 'side of a square, m', 0.01, 0.1, read_only=True),
]
"""The board's pose and size (delta_chess.board.BoardGeometry; the rest are its defaults)."""

PARAMS += BOARD_PARAMS


def geometry_from(p: dict[str, Any]) -> BoardGeometry:
    """Return the validated board geometry of BOARD_PARAMS (ValueError naming the square)."""
    try:
        geometry = BoardGeometry(center=tuple(p['board_center']), yaw=p['board_yaw'],
                                 surface_z=p['board_surface_z'], square=p['square'])
        geometry.validate()
    except GeometryError as exc:
        raise ValueError(f'board geometry refused: {exc}') from None
    return geometry


NOT_READY = ('no controller/state received', 'controller/state silent', 'is not ARMED',
             'is still following', 'reference is moving', 'nobody subscribes')
"""The trajectory generator's refusals that only mean: the robot is not ready yet."""
READY_WAIT_S = 10.0
"""How long a path refused for one of those reasons is sent again (wall clock), s."""

OBSERVED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.BEST_EFFORT)
"""/chess/observed: best effort, so that a reliable or best-effort reader both match."""


def _generator_limits() -> GoalLimits:
    d = {s.name: s.default for s in GENERATOR_PARAMS}
    return GoalLimits(d['default_max_velocity'], d['default_max_acceleration'],
                      d['default_max_jerk'], d['max_velocity'], d['max_acceleration'],
                      d['max_jerk'], d['max_finger_opening'], d['max_blend_radius'])


def _stamp(t: float) -> Any:
    from builtin_interfaces.msg import Time

    ns = max(0, int(round(t * 1e9)))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _seconds(stamp: Any) -> float:
    return int(stamp.sec) + 1e-9 * int(stamp.nanosec)


def _waypoint_msg(wp: PlannedWaypoint) -> PathWaypoint:
    r = wp.request
    msg = PathWaypoint(max_velocity=r.max_velocity, max_acceleration=r.max_acceleration,
                       max_jerk=r.max_jerk, gripper_action=r.gripper_action,
                       gripper_target=r.gripper_target, gripper_duration=r.gripper_duration,
                       blend_radius=r.blend_radius)
    msg.position.x, msg.position.y, msg.position.z = (float(v) for v in r.position)
    return msg


def default_pgn_path(now: datetime.datetime) -> Path:
    """Return $ROS_HOME/delta_chess/game-<date>-<time>.pgn (ROS_HOME: ~/.ros)."""
    home = Path(os.environ.get('ROS_HOME', Path.home() / '.ros'))
    return home / 'delta_chess' / f'game-{now:%Y%m%d-%H%M%S}.pgn'


class ChessPlanner(Node):
    """The robot's side of the game (module doc)."""

    def __init__(self) -> None:
        super().__init__('chess_planner', namespace='chess')
        p = declare(self, PARAMS)
        self.p = p
        geometry = geometry_from(p)
        script = None
        text = str(p['robot_script']).strip()
        if text:
            try:
                script = Script.load(text) if os.path.isfile(text) else Script.parse(text)
            except ScriptError as exc:
                raise ValueError(f'robot_script: {exc}') from None
        limits = MotionLimits(
            SegmentLimits(p['travel_velocity'], p['travel_acceleration'], p['travel_jerk']),
            SegmentLimits(p['approach_velocity'], p['approach_acceleration'],
                          p['approach_jerk']),
            p['close_timeout'], p['open_timeout'], p['blend_radius'], p['open_on_the_way'])
        if p['human_present']:
            limits = human_present_limits(limits, geometry)
            self.get_logger().info(
                f'human_present: travel {limits.travel.v_max:.3f} m/s, approach '
                f'{limits.approach.v_max:.3f} m/s (ISO/TS 15066 hand model)')
        color = parse_color(p['robot_color'], both=True)
        self.config = SessionConfig(
            geometry=geometry, robot_color=color, base_time=p['base_time'],
            increment=p['increment'], start_fen=p['start_fen'], move_source=p['move_source'],
            execute_moves=p['execute_moves'], limits=limits, goal_limits=_generator_limits(),
            think=ThinkSettings(p['moves_to_go'], p['increment_share'],
                                p['execution_reserve'], p['min_think'], p['max_think']),
            grasp_retries=p['grasp_retries'], check_paths=p['check_paths'],
            max_plies=p['max_plies'],
            ready_opening=p['ready_opening'],
            robot_script=script)
        self.engine = EngineSupervisor(
            EngineSettings(command=(p['engine_path'],), skill_level=p['skill_level'],
                           limit_strength=p['limit_strength'], elo=p['elo'],
                           move_overhead_ms=p['move_overhead_ms'],
                           threads=p['engine_threads'], hash_mb=p['engine_hash_mb'],
                           margin=p['engine_margin']),
            log=lambda text: self.get_logger().info(text))
        try:
            self.engine.start()
        except EngineError as exc:
            raise ValueError(str(exc)) from None
        self.session = Session(self.config, self.engine,
                               log=lambda text: self.get_logger().info(text))
        self._pgn_path: Optional[Path] = None
        self._clock_system = p['clock_source'] == 'system'
        self._latest: Optional[ControllerState] = None
        self._status_keys: dict[str, tuple[str, Optional[int]]] = {}
        self._stop = threading.Event()
        self._wake = threading.Event()

        ns = str(p['robot_namespace']).rstrip('/')
        self._board_pub = self.create_publisher(String, 'board', topics.LATCHED_QOS)
        self._move_pub = self.create_publisher(ChessMove, 'move', topics.STATUS_QOS)
        self._status_pub = self.create_publisher(ChessStatus, 'status', topics.LATCHED_QOS)
        self.create_subscription(ControllerState, f'{ns}/{topics.CONTROLLER_STATE}',
                                 self._on_state, topics.DIAGNOSTIC_QOS)
        self.create_subscription(WorldState, f'{ns}/{topics.WORLD_STATE}', self._on_world,
                                 topics.STATUS_QOS)
        self.create_subscription(BoardObservation, 'observed', self._on_observed,
                                 OBSERVED_QOS)
        from diagnostic_msgs.msg import DiagnosticStatus

        self.create_subscription(DiagnosticStatus, f'{ns}/{topics.EXECUTE_PATH}/status',
                                 self._on_path_status, topics.STATUS_QOS)
        self.create_subscription(DiagnosticStatus, f'{ns}/{topics.COLLISION_STATUS}',
                                 self._on_collision, topics.LATCHED_QOS)
        self._action_name = f'{ns}/{topics.EXECUTE_PATH}'
        self._action = ActionClient(self, ExecutePath, self._action_name)
        self._last_fen = ''
        self.create_service(ChessNewGame, 'new_game', self._srv_new_game)
        self.create_service(ChessTypedMove, 'move', self._srv_move)
        self.create_service(Trigger, 'press', self._srv_press)
        self.create_service(Trigger, 'resign', self._srv_resign)
        self.create_service(Trigger, 'resume', self._srv_resume)
        self.create_timer(float(p['status_period']), self._publish_status)
        self.create_timer(0.05, self._tick)
        if p['autostart']:
            self._new_game_file()
            self.session.new_game(self.now(), date=datetime.date.today())
        self._worker = threading.Thread(target=self._run, name='game', daemon=True)
        self._worker.start()
        self.get_logger().info(
            f'chess_planner: robot {p["robot_color"]}, {p["base_time"]:g}+{p["increment"]:g}, '
            f'moves from {p["move_source"]}, engine {self.engine.name} (pid {self.engine.pid})'
            + (f', robot script of {len(script)} moves' if script else ''))

    # --- time and the robot ------------------------------------------------------------------
    def now(self) -> Optional[float]:
        """Return the game's time: the newest hardware stamp (or the node's clock)."""
        if self._clock_system:
            return self.get_clock().now().nanoseconds * 1e-9
        st = self._latest
        return _seconds(st.stamp) if st is not None else None

    def reference(self) -> Optional[Sequence[float]]:
        """Return the controller's reference position, None before the first state."""
        st = self._latest
        return tuple(float(v) for v in st.r) if st is not None else None

    def execute(self, path: Sequence[PlannedWaypoint]) -> ExecutionResult:
        """Send the path to execute_path; wait for the result (worker thread)."""
        goal = ExecutePath.Goal(waypoints=[_waypoint_msg(w) for w in path],
                                use_gain_schedule=True)
        key = goal_key_of(goal)
        if not self._action.wait_for_server(timeout_sec=10.0):
            return ExecutionResult(False, f'no execute_path action server '
                                   f'({self._action_name}): is the trajectory_generator '
                                   f'running?', refused=True)
        ready_until = time.monotonic() + READY_WAIT_S
        while True:
            self._status_keys.pop(key, None)
            handle = self._wait_future(self._action.send_goal_async(goal), 30.0)
            if handle is None:
                return ExecutionResult(False, 'execute_path did not answer the goal',
                                       refused=True)
            if handle.accepted:
                break
            deadline = time.monotonic() + 2.0
            while key not in self._status_keys and time.monotonic() < deadline:
                time.sleep(0.01)
            reason, index = self._status_keys.get(
                key, ('rejected (see the trajectory_generator log)', None))
            if any(t in reason for t in NOT_READY) and time.monotonic() < ready_until \
                    and not self._stop.is_set():
                time.sleep(0.2)
                continue
            return ExecutionResult(False, f'execute_path refused the path: {reason}', index,
                                   refused=True)
        timeout = float(self.p['goal_timeout_margin']) + 5.0 * len(path)
        result = self._wait_future(handle.get_result_async(), timeout)
        if result is None:
            handle.cancel_goal_async()
            return ExecutionResult(False, f'execute_path gave no result within {timeout:.0f} s')
        r = result.result
        return ExecutionResult(bool(r.success), str(r.message),
                               None if r.success else failed_waypoint(str(r.message)))

    def _wait_future(self, future: Any, timeout: float) -> Any:
        done = threading.Event()
        future.add_done_callback(lambda f: done.set())
        end = time.monotonic() + timeout
        while not done.is_set():
            if self._stop.is_set() or time.monotonic() > end:
                return None
            done.wait(0.05)
        return future.result()

    # --- the worker ----------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.session.step(self)
            except Exception as exc:  # noqa: BLE001 - one bad step must not end the game
                self.get_logger().error(f'game step failed: {type(exc).__name__}: {exc}')
                time.sleep(0.5)
            self._flush()
            self._wake.wait(0.05)
            self._wake.clear()

    def _tick(self) -> None:
        self.session.tick(self.now())
        self._flush()

    def _flush(self) -> None:
        records = self.session.drain_records()
        for rec in records:
            self._publish_move(rec)
        if records or self.session.changed.is_set():
            self.session.changed.clear()
            self._publish_status()
            self._write_pgn()

    # --- subscriptions ---------------------------------------------------------------------
    def _on_state(self, msg: ControllerState) -> None:
        self._latest = msg

    def _on_collision(self, msg: Any) -> None:
        """Pause the game when collision_supervisor reports a hit (its latched ERROR)."""
        from diagnostic_msgs.msg import DiagnosticStatus

        if msg.level != DiagnosticStatus.ERROR:
            return
        ok, text = self.session.pause(f'collision: {msg.message}')
        if ok:
            self.get_logger().warning(text)
            self._wake.set()

    def _on_world(self, msg: WorldState) -> None:
        if self.config.move_source != 'world':
            return
        self.session.on_world(pieces_from_world(msg.objects), _seconds(msg.stamp))
        self._wake.set()

    def _on_observed(self, msg: BoardObservation) -> None:
        self.session.on_observation(msg.fen_before, msg.status, bool(msg.accepted),
                                    msg.move_uci, msg.reason)
        self._wake.set()

    def _on_path_status(self, msg: Any) -> None:
        values = {kv.key: kv.value for kv in msg.values}
        if values.get('event') == 'rejected':
            index = values.get('waypoint', '')
            self._status_keys[values.get('goal_key', '')] = (
                msg.message, int(index) if index.isdigit() else None)

    # --- services ------------------------------------------------------------------------
    def _srv_new_game(self, req: ChessNewGame.Request, res: ChessNewGame.Response) -> Any:
        try:
            self._new_game_file()
            res.message = self.session.new_game(self.now(), req.fen, req.robot_color,
                                                req.base_time, req.increment,
                                                date=datetime.date.today())
            res.success = True
        except (GameError, ValueError) as exc:
            res.success, res.message = False, f'refused: {exc}'
        res.fen = self.session.status(self.now()).fen
        self._after_request(res.message)
        return res

    def _srv_move(self, req: ChessTypedMove.Request, res: ChessTypedMove.Response) -> Any:
        try:
            res.success, res.message, res.uci, res.san = self.session.typed_move(
                req.move, bool(req.press), self.now())
        except GameError as exc:
            res.success, res.message = False, f'refused: {exc}'
        res.fen = self.session.status(self.now()).fen
        self._after_request(res.message)
        return res

    def _srv_press(self, req: Trigger.Request, res: Trigger.Response) -> Any:
        return self._trigger(res, lambda: self.session.press(self.now()))

    def _srv_resign(self, req: Trigger.Request, res: Trigger.Response) -> Any:
        return self._trigger(res, lambda: self.session.resign(self.now()))

    def _srv_resume(self, req: Trigger.Request, res: Trigger.Response) -> Any:
        return self._trigger(res, self.session.resume)

    def _trigger(self, res: Trigger.Response, action: Callable[[], tuple[bool, str]]) -> Any:
        """Answer a Trigger with the session's (success, message); a refusal is its error."""
        try:
            res.success, res.message = action()
        except GameError as exc:
            res.success, res.message = False, str(exc)
        self._after_request(res.message)
        return res

    def _after_request(self, message: str) -> None:
        self.get_logger().info(message)
        self._flush()
        self._wake.set()

    # --- output ----------------------------------------------------------------------------
    def _publish_move(self, rec: MoveRecord) -> None:
        self._move_pub.publish(ChessMove(
            ply=rec.ply, san=rec.san, uci=rec.uci, side='white' if rec.color else 'black',
            by_robot=rec.by_robot, kind=rec.kind, think_time=rec.think_time,
            execution_time=rec.execution_time, clock_time=rec.clock_time,
            white_clock=rec.white_clock, black_clock=rec.black_clock, fen_after=rec.fen_after,
            stamp=_stamp(rec.stamp), grasp_retries=rec.grasp_retries))

    def _publish_status(self) -> None:
        v: StatusView = self.session.status(self.now())
        self._status_pub.publish(ChessStatus(
            stamp=_stamp(v.stamp), state=v.state, reason=v.reason, fen=v.fen, turn=v.turn,
            robot_color=v.robot_color, move_source=v.move_source, white_clock=v.white_clock,
            black_clock=v.black_clock, clock_running=v.clock_running,
            time_control=v.time_control, ply=v.ply, last_move_san=v.last_move_san,
            last_move_uci=v.last_move_uci, result=v.result, termination=v.termination,
            ledger=v.ledger, engine_pid=v.engine_pid,
            pgn_file=str(self._pgn_path) if self._pgn_path else ''))
        if v.fen and v.fen != self._last_fen:
            self._board_pub.publish(String(data=v.fen))
            self._last_fen = v.fen

    def _new_game_file(self) -> None:
        given = str(self.p['pgn_file']).strip()
        self._pgn_path = Path(given) if given else default_pgn_path(datetime.datetime.now())

    def _write_pgn(self) -> None:
        game = self.session.game
        if game is None or self._pgn_path is None:
            return
        try:
            self._pgn_path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self._pgn_path.with_suffix('.pgn.tmp')
            tmp.write_text(game.pgn())
            tmp.replace(self._pgn_path)
        except OSError as exc:
            self.get_logger().warning(f'cannot write the PGN to {self._pgn_path}: {exc}')

    def destroy_node(self) -> None:
        """Stop the game thread and the engine; write the PGN as it stands."""
        self._stop.set()
        self.session.stopping = True
        self._wake.set()
        if self._worker.is_alive():
            self._worker.join(2.0)
        self._write_pgn()
        self.engine.close()
        super().destroy_node()


def main(args: Optional[list[str]] = None) -> None:
    """Run the chess_planner until SIGINT/SIGTERM."""
    raise SystemExit(run_node(ChessPlanner, args))


if __name__ == '__main__':
    main()
