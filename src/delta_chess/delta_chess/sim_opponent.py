"""sim_opponent: the robot's opponent in simulation, moving pieces in the world as a hand would.

When /chess/status says it is its side's turn (the opponent's clock running), it picks a
move (its script while the game follows it, Stockfish at a low skill otherwise), waits
`move_delay` s of simulated time, makes the move in the simulated world through
world/set_object (delta_chess.hand: a captured piece is taken out of the world, castling
moves king and rook, en passant takes the pawn beside, a promotion takes the pawn out and
places a new piece; each piece put down within `piece_offset` of its square's centre, or
with probability `large_offset_probability` up to `large_offset`), then presses the clock
(/chess/press). It never tells the planner its move: the planner reads it off the board.
With `wait_for_reader` it first waits until the board reader (/chess/observed) has read the
position of its turn unchanged, so that its move is read against the image before it
however far the camera lags the world (a lockstep run's pace depends on the machine).

A person can play through it: with no script and no engine (``engine_path:=''``) it waits
for moves on its service /chess/hand (delta_msgs/srv/ChessTypedMove: UCI or SAN, checked
against the position on /chess/status), makes each in the world as it would its own, and
presses the clock when asked (`delta chess play e7e5`).
"""

from __future__ import annotations

import os
import random
import threading
import time
from typing import Any, Optional

import chess
import chess.engine
from rclpy.node import Node
from std_srvs.srv import Trigger

from delta_chess.board import PIECE_NAMES
from delta_chess.chess_planner import BOARD_PARAMS, geometry_from
from delta_chess.engine import EngineError, EngineSettings, EngineSupervisor
from delta_chess.hand import hand_ops, HandError, WorldOp
from delta_chess.reading import COLOR_BLACK, COLOR_WHITE, pieces_from_world
from delta_chess.script import Script, ScriptError
from delta_msgs.msg import BoardObservation, ChessStatus, WorldObject, WorldState
from delta_msgs.srv import ChessTypedMove, SetObject
from delta_runtime import topics
from delta_runtime.node_main import run_node
from delta_runtime.ros_params import declare, ParamSpec

PARAMS = [
    ParamSpec('color', 'black', 'the side it plays', read_only=True,
              choices=('white', 'black')),
    ParamSpec('script', '', 'its moves while the game follows them: UCI words or a path to a '
              'UCI or PGN file (empty: the engine alone)', read_only=True),
    ParamSpec('engine_path', '/usr/games/stockfish', 'the UCI engine for moves off the script',
              read_only=True),
    ParamSpec('skill_level', 1, "Stockfish's Skill Level (low: a weak opponent)", 0, 20,
              read_only=True),
    ParamSpec('think_time', 0.2, "the engine's time per move, s (wall clock)", 0.01, 60.0,
              read_only=True),
    ParamSpec('move_delay', 1.5, 'from its turn (the robot home, its clock pressed) to its '
              'move, s of simulated time: a quick person. The camera needs about 0.5 s to show '
              "the position after the robot's move, which the board reader compares against",
              0.0, 600.0, read_only=True),
    ParamSpec('wait_for_reader', False, 'before move_delay, wait until the board reader has '
              'read the position of its turn unchanged (/chess/observed no_change), as a '
              'person waits for the arm to leave the board: a graph whose camera lags the '
              'world by more than move_delay then still reads every move against the image '
              'before it', read_only=True),
    ParamSpec('reader_wait_limit', 10.0, 'with wait_for_reader, the longest wait for that '
              'reading, s of simulated time (then it moves anyway, with a warning)', 0.0, 600.0,
              read_only=True),
    ParamSpec('piece_offset', 0.003, 'a piece is put down within this of its square centre, m',
              0.0, 0.013, read_only=True),
    ParamSpec('large_offset', 0.008, 'a careless put-down: up to this far, m', 0.0, 0.013,
              read_only=True),
    ParamSpec('large_offset_probability', 0.1, 'how often a put-down is careless', 0.0, 1.0,
              read_only=True),
    ParamSpec('seed', 0, 'random seed of the offsets', 0, 2**31 - 1, read_only=True),
    ParamSpec('robot_namespace', '/delta', "namespace of the simulator's world services",
              read_only=True),
    ParamSpec('chess_namespace', '/chess', 'namespace of the chess_planner', read_only=True),
] + BOARD_PARAMS


class SimOpponent(Node):
    """The simulated opponent (module doc)."""

    def __init__(self) -> None:
        super().__init__('sim_opponent', namespace='chess')
        p = declare(self, PARAMS)
        self.p = p
        self.geometry = geometry_from(p)
        self.color = chess.WHITE if p['color'] == 'white' else chess.BLACK
        text = str(p['script']).strip()
        self.script: Optional[Script] = None
        if text:
            try:
                self.script = Script.load(text) if os.path.isfile(text) else Script.parse(text)
            except ScriptError as exc:
                raise ValueError(f'script: {exc}') from None
        self.engine: Optional[EngineSupervisor] = None
        if p['engine_path']:
            self.engine = EngineSupervisor(EngineSettings(command=(p['engine_path'],),
                                                          skill_level=p['skill_level']),
                                           log=lambda t: self.get_logger().info(t))
            try:
                self.engine.start()
            except EngineError as exc:
                if self.script is None:
                    raise ValueError(str(exc)) from None
                self.get_logger().warning(f'{exc}: playing the script only')
                self.engine = None
        self.rng = random.Random(int(p['seed']))
        self._status: Optional[ChessStatus] = None
        self._world: Optional[WorldState] = None
        self._acted_fen = ''
        self._read_unchanged = ''
        """The newest position the board reader read unchanged (wait_for_reader)."""
        self._script_index = 0
        self._placed = 0
        self._stop = threading.Event()
        self._wake = threading.Event()
        ns, cns = str(p['robot_namespace']).rstrip('/'), str(p['chess_namespace']).rstrip('/')
        self.create_subscription(ChessStatus, f'{cns}/status', self._on_status,
                                 topics.LATCHED_QOS)
        self.create_subscription(WorldState, f'{ns}/{topics.WORLD_STATE}', self._on_world,
                                 topics.STATUS_QOS)
        self.create_subscription(BoardObservation, f'{cns}/observed', self._on_observed,
                                 topics.STATUS_QOS)
        self._set_object = self.create_client(SetObject, f'{ns}/{topics.WORLD_SET_OBJECT}')
        self._press = self.create_client(Trigger, f'{cns}/press')
        self._hand: Optional[tuple[chess.Move, bool, str]] = None
        self.create_service(ChessTypedMove, 'hand', self._srv_hand)
        self._worker = threading.Thread(target=self._run, name='opponent', daemon=True)
        self._worker.start()
        self.get_logger().info(f'sim_opponent: plays {p["color"]}'
                               + (f', script of {len(self.script)} moves' if self.script else '')
                               + (f', engine skill {p["skill_level"]}' if self.engine else ''))

    def _on_status(self, msg: ChessStatus) -> None:
        self._status = msg
        self._wake.set()

    def _on_world(self, msg: WorldState) -> None:
        self._world = msg

    def _on_observed(self, msg: BoardObservation) -> None:
        if msg.status == 'no_change':
            self._read_unchanged = msg.fen_before

    def _srv_hand(self, req: ChessTypedMove.Request, res: ChessTypedMove.Response) -> Any:
        st = self._status
        res.fen = st.fen if st is not None else ''
        me = 'white' if self.color == chess.WHITE else 'black'
        if st is None or not st.fen:
            res.message = 'refused: no game on /chess/status'
            return res
        if st.turn != me or st.result != '*':
            res.message = f"refused: it is not {me}'s move ({st.state})"
            return res
        board = chess.Board(st.fen)
        try:
            move = board.parse_uci(req.move.strip().lower())
        except ValueError:
            try:
                move = board.parse_san(req.move.strip())
            except ValueError as exc:
                res.message = f'refused: {req.move} is not legal in {st.fen} ({exc})'
                return res
        self._hand = (move, bool(req.press), st.fen)
        res.success, res.uci, res.san = True, move.uci(), board.san(move)
        res.message = (f'{res.san}: the hand makes it in the world'
                       + (' and presses the clock' if req.press else ''))
        self._wake.set()
        return res

    # --- the worker ------------------------------------------------------------------------
    def _my_turn(self) -> Optional[ChessStatus]:
        st = self._status
        me = 'white' if self.color == chess.WHITE else 'black'
        if st is None or st.state != 'opponent_to_move' or st.turn != me or \
                st.clock_running != me or st.fen == self._acted_fen:
            return None
        return st

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait(0.1)
            self._wake.clear()
            hand, self._hand = self._hand, None
            if hand is not None:
                try:
                    self._make(chess.Board(hand[2]), hand[0], hand[1])
                except Exception as exc:  # noqa: BLE001 - report, the person tries again
                    self.get_logger().error(f'could not make {hand[0].uci()}: {exc}')
                continue
            st = self._my_turn()
            if st is None or self._world is None:
                continue
            try:
                self._play(st)
            except Exception as exc:  # noqa: BLE001 - report and wait for the next turn
                self.get_logger().error(f'could not move: {type(exc).__name__}: {exc}')
                self._acted_fen = st.fen

    def _play(self, st: ChessStatus) -> None:
        board = chess.Board(st.fen)
        move = self._choose(board)
        if move is None:
            self._acted_fen = st.fen
            return
        if self.p['wait_for_reader'] and not self._wait_reader(st.fen):
            return
        world = self._wait_world_after(self._seconds(self._world.stamp) + self.p['move_delay'])
        if world is None:
            return
        self._make(board, move, True)
        self._acted_fen = st.fen

    def _make(self, board: chess.Board, move: chess.Move, press: bool) -> None:
        """Make the move in the world as a hand would, then press the clock if asked."""
        world = self._world
        assert world is not None
        ops = hand_ops(board, move, pieces_from_world(world.objects), self.geometry,
                       self.rng, self.p['piece_offset'], self.p['large_offset'],
                       self.p['large_offset_probability'], f'promoted{self._placed}')
        for op in ops:
            self._do(op)
        said = 'not pressed'
        if press:
            res = self._call(self._press, Trigger.Request())
            said = 'press: ' + (res.message if res is not None else 'no answer')
        self.get_logger().info(f'{board.san(move)} made in the world; {said}')

    def _choose(self, board: chess.Board) -> Optional[chess.Move]:
        if self.script is not None:
            found = self.script.move_for_fen(board.fen(), self._script_index)
            if found is not None:
                self._script_index = found[0] + 1
                return found[1]
        if self.engine is None:
            self.get_logger().info(f'no script move for {board.fen()} and no engine: '
                                   f'waiting for a move on {self.get_namespace()}/hand')
            return None
        result = self.engine.choose(board, chess.engine.Limit(time=self.p['think_time']),
                                    self._stop.is_set)
        return result.move if result is not None else None

    @staticmethod
    def _seconds(stamp: Any) -> float:
        return int(stamp.sec) + 1e-9 * int(stamp.nanosec)

    def _wait_reader(self, fen: str) -> bool:
        """Wait until the reader has read `fen` unchanged; False if asked to stop first."""
        assert self._world is not None
        limit = self._seconds(self._world.stamp) + self.p['reader_wait_limit']
        while not self._stop.is_set():
            if self._read_unchanged == fen:
                return True
            w = self._world
            if self._seconds(w.stamp) >= limit:
                self.get_logger().warning(
                    f"the board reader has not read the position unchanged in "
                    f"{self.p['reader_wait_limit']:g} s: moving anyway ({fen})")
                return True
            time.sleep(0.02)
        return False

    def _wait_world_after(self, t: float) -> Optional[WorldState]:
        while not self._stop.is_set():
            w = self._world
            if w is not None and self._seconds(w.stamp) >= t:
                return w
            time.sleep(0.02)
        return None

    def _do(self, op: WorldOp) -> None:
        obj = WorldObject(name=op.name)
        obj.position.x, obj.position.y = op.xy
        if op.op == 'remove':
            req = SetObject.Request(operation=SetObject.Request.REMOVE, object=obj)
        elif op.op == 'move':
            req = SetObject.Request(operation=SetObject.Request.MOVE, object=obj)
        else:
            assert op.piece is not None
            spec = self.geometry.piece(op.piece.piece_type)
            obj.kind = WorldObject.KIND_CYLINDER
            obj.size.x = obj.size.y = spec.diameter
            obj.size.z = spec.height
            obj.position.z = self.geometry.surface_z - 0.5 * spec.height
            obj.mass = spec.mass
            obj.piece_type = PIECE_NAMES[op.piece.piece_type]
            obj.color = COLOR_WHITE if op.piece.color else COLOR_BLACK
            req = SetObject.Request(operation=SetObject.Request.PLACE, object=obj)
            self._placed += 1
        res = self._call(self._set_object, req)
        if res is None or not res.success:
            raise HandError(f'world/set_object {op.op} {op.name}: '
                            f'{res.message if res is not None else "no answer"}')

    def _call(self, client: Any, request: Any, timeout: float = 10.0) -> Any:
        if not client.wait_for_service(timeout_sec=timeout):
            return None
        done = threading.Event()
        future = client.call_async(request)
        future.add_done_callback(lambda f: done.set())
        if not done.wait(timeout):
            client.remove_pending_request(future)
            return None
        return future.result()

    def destroy_node(self) -> None:
        """Stop the worker and the engine."""
        self._stop.set()
        self._wake.set()
        if self._worker.is_alive():
            self._worker.join(2.0)
        if self.engine is not None:
            self.engine.close()
        super().destroy_node()


def main(args: Optional[list[str]] = None) -> None:
    """Run the sim_opponent until SIGINT/SIGTERM."""
    raise SystemExit(run_node(SimOpponent, args))


if __name__ == '__main__':
    main()
