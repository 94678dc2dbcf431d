"""Physics check of the chess set's geometry: pick and place between neighbours, closed loop.

ROS-free and in-process, in lockstep (delta_hw.closed_loop, the pattern of
delta_bringup.experiments.trajectories): the controller loop (ImpedanceLoop, the height
gain schedule, soft near the board) against the simulated board and the chess world of
delta_hw.chess_set, each move planned with delta_control.trajectory.pick_and_place_path at
delta_chess's grasp and travel heights, the fingers opened to min(opening_needed,
finger_room) before each grasp and each release, closed until contact.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Optional, Sequence

import chess
import pytest

from delta_chess.board import BoardGeometry, PIECE_NAMES
from delta_control import kinematics as kin
from delta_control import trajectory as tr
from delta_control.control import ControllerCore, gravity_compensation
from delta_control.loop import GripperMode, ImpedanceLoop, LoopConfig, LoopOutput, ReferenceTrack
from delta_control.model import DeltaParams
from delta_hw import chess_set, closed_loop, plant
from delta_hw import world as world_mod

pytestmark = pytest.mark.slow

PARAMS = DeltaParams()
SAMPLE_PERIOD = 1.0 / 1100.0
CLOSE_SPEED = 0.02
"""Closing separation rate (m/s): grip force kv4 * CLOSE_SPEED / 2 = 2 N."""
OPEN_SPEED = 0.05
"""Opening (and narrowing) separation rate (m/s)."""
SET_SPEED = 0.005
"""Separation rate of the last millimetre to an opening (m/s): the drive's 10 ms lag then
overshoots it by 0.05 mm (0.5 mm at OPEN_SPEED)."""
SCHEDULE = ((0.035, 0.08), ((100.0,) * 3, (2500.0,) * 3), ((20.0,) * 3, (100.0,) * 3))
"""Height above the board (m) -> kp, kv: experiments.trajectories.GainTable's schedule."""


@dataclasses.dataclass
class Move:
    """One pick and place: the piece's square, its target, the openings used."""

    src: str
    dst: str
    piece_type: int
    pick_opening: float
    place_opening: float


def plan(geometry: BoardGeometry, board: chess.BaseBoard, moves: Sequence[tuple[str, str]],
         pick_opening: Optional[float] = None, place_opening: Optional[float] = None,
         release_s: float = 0.4) -> tuple[tr.PlannedPath, list[Move]]:
    """Plan the moves from home on a board (updated as they go); return path and moves.

    Each opening is min(opening_needed, finger_room) among the pieces standing on their
    squares' centres (the planner's knowledge); pick_opening and place_opening override
    the first move's. release_s: how long the gripper stays down to open at a place.
    """
    board = board.copy()
    waypoints: list[tr.Waypoint] = []
    done: list[Move] = []
    up = geometry.grasp_z(chess.PAWN) - geometry.travel_z

    def room(square: int, piece_type: int) -> float:
        xy = geometry.square_xy(square)
        neighbours = [(geometry.square_xy(s), p.piece_type) for s, p in board.piece_map().items()
                      if s != square]
        return min(geometry.opening_needed(piece_type), geometry.finger_room(xy, neighbours))

    for i, (src, dst) in enumerate(moves):
        s, d = chess.parse_square(src), chess.parse_square(dst)
        piece = board.piece_at(s)
        assert piece is not None and board.piece_at(d) is None
        assert geometry.grasp_z(piece.piece_type) - geometry.travel_z == pytest.approx(up)
        w_pick = room(s, piece.piece_type)
        if pick_opening is not None and i == 0:
            w_pick = pick_opening
        board.remove_piece_at(s)
        w_place = room(d, piece.piece_type)
        if place_opening is not None and i == 0:
            w_place = place_opening
        board.set_piece_at(d, piece)
        z = geometry.grasp_z(piece.piece_type)
        path = tr.pick_and_place_path(
            (*geometry.square_xy(s), z), (*geometry.square_xy(d), z), up,
            close=tr.GripperAction.close_until_contact(0.9),
            release=tr.GripperAction.open(release_s, w_place))
        # Set the opening in the air, above the piece, before going down (from fully
        # open, 50 mm, to 21 mm: 0.8 s, see run).
        path[0] = dataclasses.replace(path[0], action=tr.GripperAction.open(1.0, w_pick))
        waypoints += path
        done.append(Move(src, dst, piece.piece_type, w_pick, w_place))
    waypoints.append(tr.Waypoint(geometry.home, tr.TRAVEL_LIMITS))
    planned = tr.plan_path(geometry.home, waypoints, tr.TRAVEL_LIMITS,
                           lambda p: kin.check_reachable(p, PARAMS))
    return planned, done


def run(world: world_mod.World, geometry: BoardGeometry, planned: tr.PlannedPath,
        ) -> dict[str, Any]:
    """Run a plan in closed loop against the world; return the pieces before and after."""
    before = {o.name: o for o in world.state().objects}
    board = plant.SimulatedServoBoard(PARAMS, plant.SimConfig(start_position=geometry.home),
                                      world=world)
    heights, kp, kv = SCHEDULE
    loop = ImpedanceLoop(ControllerCore(PARAMS, kp=kp[-1], kv=kv[-1]), LoopConfig())
    board.arm()
    sample = board.measure()
    loop.on_sample(sample.seq, sample.t, sample.y, sample.y_dot, 0.0, 0.0,
                   sample.finger_position)
    ok, message = loop.arm()
    assert ok, message
    board.submit(plant.Command(-1, tuple(gravity_compensation(board.q, PARAMS))))
    loop.set_schedule(list(heights), [list(r) for r in kp], [list(r) for r in kv],
                      geometry.surface_z, ramp_time=0.0)
    start = board.t
    loop.set_trajectory(ReferenceTrack.from_planned(planned, 0.01, start, 'chess'))
    events = [e for e in planned.events
              if e.command in (tr.GripperCommand.OPEN, tr.GripperCommand.CLOSE_UNTIL_CONTACT)]
    fired = [False] * len(events)
    # An opening w is set in two phases (the loop's OPEN only opens, and stops at its
    # target): to w - 1 mm at OPEN_SPEED (closing or opening), then opening to w at
    # SET_SPEED. coarse: (w, closing) of the first phase while it lasts.
    coarse: list[tuple[float, bool]] = []
    lying_seen: set[str] = set()

    def hook(k: int, s: plant.Sample, out: LoopOutput) -> None:
        t_rel = s.t - start
        for i, ev in enumerate(events):
            if not fired[i] and t_rel >= ev.start_s:
                fired[i] = True
                coarse.clear()
                if ev.command is tr.GripperCommand.CLOSE_UNTIL_CONTACT:
                    loop.set_gripper(int(GripperMode.CLOSE), 0.0, CLOSE_SPEED)
                    continue
                closing = s.finger_position > ev.target - 0.001
                coarse.append((ev.target, closing))
                if closing:
                    loop.set_gripper(int(GripperMode.CLOSE), 0.0, OPEN_SPEED)
                else:
                    loop.set_gripper(int(GripperMode.OPEN), ev.target - 0.001, OPEN_SPEED)
        if coarse:
            w, closing = coarse[0]
            if (s.finger_position <= w - 0.001 if closing
                    else loop.gripper.mode == GripperMode.STOP):
                coarse.clear()
                loop.set_gripper(int(GripperMode.OPEN), w, SET_SPEED)
        if k % 50 == 0:
            lying_seen.update(o.name for o in world.state().objects if o.lying)

    n = round((planned.duration + 0.3) / SAMPLE_PERIOD)
    closed_loop.run(board, loop, n, hook)
    assert board.mode == plant.Mode.ARMED, board.fault_message
    after = {o.name: o for o in world.state().objects}
    return {'before': before, 'after': after, 'lying_seen': lying_seen}


def check_neighbours(result: dict[str, Any], moved: set[str]) -> None:
    """Assert every piece but the moved ones stands within 0.5 mm of where it stood."""
    before, after = result['before'], result['after']
    for name, o in after.items():
        if name in moved:
            continue
        shift = math.hypot(o.position[0] - before[name].position[0],
                           o.position[1] - before[name].position[1])
        assert not o.lying and shift < 0.0005, f'{name}: lying {o.lying}, moved {shift} m'
    assert not result['lying_seen'] - moved


def check_moves(geometry: BoardGeometry, result: dict[str, Any], moves: Sequence[Move],
                ) -> dict[str, float]:
    """Assert every moved piece is on its target, upright, and nothing else moved."""
    before, after = result['before'], result['after']
    errors = {}
    moved = set()
    for m in moves:
        (name,) = [n for n in before if n.endswith(f'_{m.src}')
                   and before[n].piece_type == PIECE_NAMES[m.piece_type]]
        moved.add(name)
        o = after[name]
        tx, ty = geometry.square_xy(m.dst)
        errors[name] = math.hypot(o.position[0] - tx, o.position[1] - ty)
        assert not o.lying and not o.held, f'{name}: lying {o.lying}, held {o.held}'
        assert errors[name] < 0.001, f'{name} ends {errors[name] * 1e3:.2f} mm off {m.dst}'
    check_neighbours(result, moved)
    assert not result['lying_seen']
    return errors


MOVES = (('e2', 'e4'), ('g1', 'f3'), ('e1', 'e3'))
"""A pawn, a knight and the king (between d1 and f1) to empty squares."""


def test_pawn_knight_and_king_picked_between_neighbours_and_placed_within_1_mm() -> None:
    geometry = BoardGeometry()
    world = chess_set.make_chess_world(geometry, offset=0.0)
    planned, moves = plan(geometry, chess.BaseBoard(), MOVES)
    # Openings: min(opening_needed, finger_room): the pawn's own 21 mm, the knight's
    # 23.2 mm (h1's rook) and the king's 22.08 mm (d1's queen) between their neighbours.
    assert [round(m.pick_opening * 1e3, 2) for m in moves] == [21.0, 23.2, 22.08]
    result = run(world, geometry, planned)
    errors = check_moves(geometry, result, moves)
    assert len(errors) == 3 and max(errors.values()) < 0.0001


def test_with_offsets_the_grasp_centres_a_piece_along_the_fingers_only() -> None:
    # The start position with the default 3 mm offsets (seed 1: the king 0.9 mm off
    # along x, inside its 1.52 mm margin, see below). Grasped at the squares' centres, a
    # piece is centred between the pads (x) but keeps its offset along y: it is placed
    # that far off the target's centre along y.
    geometry = BoardGeometry()
    world = chess_set.make_chess_world(geometry, offset=0.003, seed=1)
    planned, moves = plan(geometry, chess.BaseBoard(), MOVES)
    result = run(world, geometry, planned)
    before, after = result['before'], result['after']
    for m, name in zip(moves, ('white_pawn_e2', 'white_knight_g1', 'white_king_e1')):
        (_, y0), (x1, y1) = geometry.square_xy(m.src), geometry.square_xy(m.dst)
        o = after[name]
        assert not o.lying and not o.held
        assert abs(o.position[0] - x1) < 0.001
        assert abs((o.position[1] - y1) - (before[name].position[1] - y0)) < 0.0003
    check_neighbours(result, {'white_pawn_e2', 'white_knight_g1', 'white_king_e1'})


def test_the_king_between_queen_and_bishop_tolerates_1_5_mm_along_the_fingers() -> None:
    # finger_room keeps the outer finger faces clear of the neighbours wherever they stand
    # within offset_tolerance (3 mm): the king's 22.08 mm opening leaves its 19.04 mm
    # base 1.52 mm a side. Off its centre by 0.25 mm less along x, either way, it is
    # picked and placed. Further off it is not guaranteed: 0.3 mm more toward d1, a
    # fingertip comes down on its rim, presses it (the gripper stalls on it, 70-80 N at
    # the stiff gains 80 mm above the board), slides off as the fingers close and knocks
    # it over.
    geometry = BoardGeometry()
    (move,) = plan(geometry, chess.BaseBoard(), [('e1', 'e3')])[1]
    margin = move.pick_opening / 2 - geometry.piece(chess.KING).diameter / 2
    assert margin == pytest.approx(0.00152, abs=1e-9)
    x, y = geometry.square_xy('e1')
    tx, ty = geometry.square_xy('e3')
    for dx in (margin - 0.00025, -(margin - 0.00025), -(margin + 0.0003)):
        world = chess_set.make_chess_world(geometry, offset=0.0)
        world.move_object('white_king_e1', (x + dx, y))
        planned, moves = plan(geometry, chess.BaseBoard(), [('e1', 'e3')])
        result = run(world, geometry, planned)
        king = result['after']['white_king_e1']
        if abs(dx) < margin:
            assert math.hypot(king.position[0] - tx, king.position[1] - ty) < 0.001, dx
            assert not king.lying
            check_neighbours(result, {'white_king_e1'})
        else:
            assert king.lying and 'white_king_e1' in result['lying_seen']
            assert math.hypot(king.position[0] - tx, king.position[1] - ty) > 0.02


def test_too_wide_fingers_land_on_the_neighbours_or_push_them_aside() -> None:
    geometry = BoardGeometry()
    # Picking e2 opened to 45 mm (room: 26 mm): the fingertips come down on d2's and f2's
    # tops and stay there (the gripper stalls on them): nothing is picked, nothing moves.
    world = chess_set.make_chess_world(geometry, offset=0.0)
    planned, _ = plan(geometry, chess.BaseBoard(), [('e2', 'e4')], pick_opening=0.045)
    result = run(world, geometry, planned)
    check_neighbours(result, set())
    # Released on e3 between pawns on d3 and f3 opened to 45 mm: the outer faces (22.5 +
    # 5 mm out) push the pawns (edges 21 mm out) aside by 6.5 mm at the fingertips'
    # height (2 mm): they slide, and stand.
    board = chess.BaseBoard('8/8/8/8/8/3P1P2/4P3/8')
    world = chess_set.make_chess_world(geometry, board.board_fen(), offset=0.0)
    planned, moves = plan(geometry, board, [('e2', 'e3')], place_opening=0.045,
                          release_s=1.0)
    result = run(world, geometry, planned)
    before, after = result['before'], result['after']
    for name, side in (('white_pawn_d3', -1.0), ('white_pawn_f3', 1.0)):
        dx = after[name].position[0] - before[name].position[0]
        assert 0.006 < side * dx < 0.0075, (name, dx)
        assert abs(after[name].position[1] - before[name].position[1]) < 1e-4
        assert not after[name].lying
    e3 = geometry.square_xy('e3')
    assert math.dist(after['white_pawn_e2'].position[:2], e3) < 0.001
