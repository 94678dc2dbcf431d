"""delta_chess.motions: every special move as motions, the slots, reach, random games (no ROS)."""

from __future__ import annotations

import dataclasses
import math
import random
import statistics
from typing import Optional

import chess
import numpy as np
import pytest

from delta_chess import board as board_mod
from delta_chess import motions as motions_mod
from delta_chess.board import BoardGeometry
from delta_chess.motions import (
    check_clearance,
    check_reach,
    CHESS_BLEND_RADIUS,
    Ledger,
    MotionLimits,
    move_waypoints,
    MovePlan,
    plan_move,
    PlanError,
    ReachCache,
    retry_waypoints,
    validate_waypoints,
)
from delta_chess.motions import (
    CHESS_APPROACH_LIMITS as APPROACH_LIMITS,
)
from delta_chess.motions import (
    CHESS_TRAVEL_LIMITS as TRAVEL_LIMITS,
)
from delta_control.generator_core import (
    GoalLimits,
    GRIPPER_CLOSE_UNTIL_CONTACT,
    GRIPPER_NONE,
    GRIPPER_OPEN,
    GRIPPER_OPEN_PASSING,
    PassingOpen,
)

G = BoardGeometry()
LIMITS = GoalLimits(1.0, 10.0, 200.0, 2.0, 20.0, 500.0, 0.08)
"""trajectory_generator's default goal limits."""


@pytest.fixture(scope='module')
def cache() -> ReachCache:
    return ReachCache()


def plan(fen: str, uci: str, ledger: Optional[Ledger] = None,
         geometry: BoardGeometry = G) -> MovePlan:
    board = chess.Board(fen)
    return plan_move(board, chess.Move.from_uci(uci), geometry,
                     ledger or Ledger.initial(geometry))


def replay(fen: str, p: MovePlan) -> None:
    """Carry the pieces as the motions say; the squares must end as the move leaves them."""
    board = chess.Board(fen)
    where: dict[str, chess.Piece] = {chess.square_name(s): pc
                                     for s, pc in board.piece_map().items()}
    for name, sym in p.ledger_before.occupied():
        where[f'slot {name}'] = chess.Piece.from_symbol(sym)
    for m in p.motions:
        assert where.pop(m.source) == m.piece, m.describe()
        assert m.target not in where, m.describe()
        where[m.target] = m.piece
    board.push(chess.Move.from_uci(p.uci))
    squares = {k: v for k, v in where.items() if not k.startswith('slot ')}
    assert squares == {chess.square_name(s): pc for s, pc in board.piece_map().items()}
    slots = {k[5:]: v.symbol() for k, v in where.items() if k.startswith('slot ')}
    assert slots == dict(p.ledger_after.occupied())


def route(p: MovePlan) -> list[tuple[str, str, str]]:
    return [(m.piece.symbol(), m.source, m.target) for m in p.motions]


# --- the special moves -------------------------------------------------------------------------

REST = MotionLimits(blend_radius=0.0)
"""Rest to rest at every waypoint, the pads opening above the piece (before blends)."""


def test_a_quiet_move_is_one_pick_and_place_then_home(cache: ReachCache) -> None:
    p = plan(chess.STARTING_FEN, 'g1f3')
    assert p.kind == 'quiet' and p.san == 'Nf3'
    assert route(p) == [('N', 'g1', 'f3')]
    replay(chess.STARTING_FEN, p)
    path = move_waypoints(p, G, REST)
    assert [w.role for w in path] == ['above_pick', 'grasp', 'lift', 'carry', 'release',
                                      'retreat', 'home']
    m = p.motions[0]
    g1, f3 = G.square_xy('g1'), G.square_xy('f3')
    tz, gz = G.travel_z, G.grasp_z(chess.KNIGHT)
    pos = [w.request.position for w in path]
    assert pos[0] == pytest.approx((m.pick[0], g1[1], tz))
    assert pos[1] == pytest.approx((m.pick[0], g1[1], gz)) and abs(m.pick[0] - g1[0]) < 0.002
    assert pos[3] == pytest.approx((*f3, tz)) and pos[4] == pytest.approx((*f3, gz))
    assert pos[6] == G.home
    acts = [(w.request.gripper_action, w.request.gripper_target) for w in path]
    assert acts[0] == (GRIPPER_OPEN, m.opening) and acts[1][0] == GRIPPER_CLOSE_UNTIL_CONTACT
    assert acts[4] == (GRIPPER_OPEN, m.release)
    assert {a for i, (a, _) in enumerate(acts) if i not in (0, 1, 4)} == {GRIPPER_NONE}
    assert all(w.request.blend_radius == 0.0 for w in path)
    # Slow near the board, fast across it.
    for w in path:
        fast = w.role in ('above_pick', 'carry', 'home')
        lim = TRAVEL_LIMITS if fast else APPROACH_LIMITS
        assert (w.request.max_velocity, w.request.max_acceleration, w.request.max_jerk) == (
            lim.v_max, lim.a_max, lim.j_max), w.role
    check_reach(G.home, path, cache, LIMITS)

    # With blends (the default): the pads open as the robot leaves home, then no stop but
    # the grasp and the set-down; the same points and limits otherwise.
    blended = move_waypoints(p, G)
    assert [w.role for w in blended] == ['ready', *[w.role for w in path]]
    assert blended[0].request.position == G.home and blended[0].motion == 0
    assert (blended[0].request.gripper_action, blended[0].request.gripper_target) == (
        GRIPPER_OPEN_PASSING, m.opening)
    assert blended[1].request.gripper_action == GRIPPER_NONE
    for a, b in zip(blended[1:], path):
        assert a.request.position == b.request.position
        assert a.request.max_velocity == b.request.max_velocity
        if b.role != 'above_pick':
            assert a.request.gripper_action == b.request.gripper_action
    radii = {w.role: w.request.blend_radius for w in blended}
    assert radii['ready'] == radii['grasp'] == radii['release'] == radii['home'] == 0.0
    assert all(0.005 < radii[k] <= CHESS_BLEND_RADIUS for k in ('above_pick', 'lift', 'carry',
                                                                 'retreat')), radii
    check_reach(G.home, blended, cache, LIMITS)


def test_blends_cut_a_quiet_move_by_a_fifth_and_stop_only_for_the_gripper() -> None:
    p = plan(chess.STARTING_FEN, 'e2e4')
    rest = validate_waypoints(G.home, move_waypoints(p, G, REST), LIMITS).plan
    path = move_waypoints(p, G)
    blended = validate_waypoints(G.home, path, LIMITS).plan
    motion = [q.duration - sum(s.action.duration_s for s in q.segments) for q in (rest, blended)]
    assert motion[1] < 0.8 * motion[0], motion
    stops = [w.role for w, s in zip(path, blended.segments) if s.stops]
    assert stops == ['ready', 'grasp', 'release', 'home']
    # Every waypoint is still passed within its radius, the gripper at travel height or
    # on the straight lines elsewhere (trajectory.check_path did it at the loop period).
    assert check_clearance(blended, path, p.motions, G) >= board_mod.FINGER_LENGTH * 0.0


@pytest.mark.parametrize('fen, uci', [(chess.STARTING_FEN, 'e2e4'),
                                      ('1r5k/P7/8/8/8/8/7K/8 w - - 0 1', 'a7b8q'),
                                      ('r3k2r/8/8/8/8/8/8/R3K2R w KQkq - 0 1', 'e1g1')])
def test_the_pads_open_on_the_way_and_are_open_before_the_descent(fen: str, uci: str) -> None:
    p = plan(fen, uci)
    path = move_waypoints(p, G)
    goal = validate_waypoints(G.home, path, LIMITS)
    grasps = [i for i, w in enumerate(path) if w.role == 'grasp']
    retreats = [i for i, w in enumerate(path) if w.role == 'retreat']
    timeout = MotionLimits().open_timeout
    # One open while moving per motion: at home for the first, at the corner of the
    # retreat before for the others; each done before the approach to its grasp starts
    # (the generator waits, splits the run or stops for it otherwise) ...
    expect = [PassingOpen(0, p.motions[0].opening, timeout, grasps[0])]
    expect += [PassingOpen(retreats[k - 1], p.motions[k].opening, timeout, grasps[k])
               for k in range(1, len(p.motions))]
    assert goal.passing == tuple(expect)
    deadline = goal.plan.segments[grasps[0]].start_s
    r = goal.plan.sample_many(np.arange(0.0, deadline, 1e-3))[0]
    # ... the first from home at the travel height or above it (z down), where the
    # fingertips clear every piece whatever the pads' width; the descent starts there.
    assert np.max(r[:, 2]) <= G.travel_z + 1e-9
    assert goal.plan.sample_many([deadline + 0.02])[0][0, 2] > G.travel_z
    # Grasps and set-downs still stop, with their stopping actions; no open while moving
    # comes while the pads hold a piece (between a grasp and its set-down).
    holding = False
    for i, w in enumerate(path):
        if w.role in ('grasp', 'release'):
            assert goal.plan.segments[i].stops and w.request.gripper_action in (
                GRIPPER_CLOSE_UNTIL_CONTACT, GRIPPER_OPEN)
        holding = w.role == 'grasp' or (holding and w.role != 'release')
        if w.request.gripper_action == GRIPPER_OPEN_PASSING:
            assert not holding and w.role in ('ready', 'retreat'), w.role
    # Only the grasps, the set-downs, home and 'ready' (nothing to move) stop.
    stops = {w.role for w, seg in zip(path, goal.plan.segments) if seg.stops}
    assert stops == {'ready', 'grasp', 'release', 'home'}
    # The pads' width while they open on the way (the wider of the two) clears the pieces.
    assert check_clearance(goal.plan, path, p.motions, G) > 0.0
    # A later grasp that felt nothing is tried again from above, opening as wide again.
    again = retry_waypoints(path, grasps[-1], G, MotionLimits())
    assert (again[0].request.gripper_action, again[0].request.gripper_target) == (
        GRIPPER_OPEN, p.motions[-1].opening)
    # Without it: the pads open at rest, at home and above each later piece.
    home_first = move_waypoints(p, G, MotionLimits(open_on_the_way=False))
    assert home_first[0].request.gripper_action == GRIPPER_OPEN
    assert not any(w.request.gripper_action == GRIPPER_OPEN_PASSING for w in home_first)
    at_rest = validate_waypoints(G.home, home_first, LIMITS)
    assert at_rest.passing == () and at_rest.plan.duration >= (
        goal.plan.duration + 0.25 * len(p.motions) - 1e-9)


def test_a_corner_beside_a_tall_piece_gets_a_small_radius_and_one_beside_pawns_a_large() -> None:
    # The e2 pawn goes up and toward e4: the king behind it (e1) is never passed over, the
    # pawns beside it (d2, f2) leave room; d1's queen and e1's king are met by the open
    # pads above e2 from home (rank 8's side), so that corner keeps the tallest's room.
    p = plan(chess.STARTING_FEN, 'e2e4')
    radii = {w.role: w.request.blend_radius for w in move_waypoints(p, G)}
    tallest = max(s.height for s in G.pieces.values())
    room = G.travel_clearance + G.tip_clearance
    assert radii['lift'] == CHESS_BLEND_RADIUS and radii['carry'] == CHESS_BLEND_RADIUS
    assert radii['above_pick'] == pytest.approx(room - motions_mod.BLEND_MARGIN)
    # A queen standing just beyond e3 on the way: the lift may sink only her room below.
    board = chess.Board('rnbqkbnr/pppppppp/8/8/8/4Q3/PPPPPPPP/RNB1KBNR w KQkq - 0 1')
    p = plan_move(board, chess.Move.from_uci('g1h3'), G, Ledger.initial(G))
    m = p.motions[0]
    q = dict((n, (x, y, k)) for n, x, y, k in m.standing)
    assert q['e3'][2] == chess.QUEEN
    carried = motions_mod._footprint(None, chess.KNIGHT, G)
    alone = motions_mod.blend_radius_at(m.pick, (1.0, 0.0), [], carried, G, 1.0)
    assert alone == 1.0
    near = motions_mod.blend_radius_at(m.pick, None, [('x', m.pick[0] + 0.02, m.pick[1],
                                                       chess.KING)], carried, G, 1.0)
    assert near == pytest.approx(G.travel_clearance - motions_mod.BLEND_MARGIN)
    short = motions_mod.blend_radius_at(m.pick, None, [('x', m.pick[0] + 0.02, m.pick[1],
                                                        chess.PAWN)], carried, G, 1.0)
    pawn = G.piece(chess.PAWN).height
    assert short == pytest.approx(G.travel_clearance + tallest - pawn -
                                  motions_mod.BLEND_MARGIN)
    # One ahead on the way out is met only after b: the radius grows by b.
    ahead = motions_mod.blend_radius_at(m.pick, (1.0, 0.0), [('x', m.pick[0] + 0.05,
                                                              m.pick[1], chess.KING)],
                                        carried, G, 1.0)
    reach = carried[0] + 0.5 * G.piece(chess.KING).diameter + G.offset_tolerance
    assert ahead == pytest.approx(0.05 - reach + G.travel_clearance - motions_mod.BLEND_MARGIN)
    behind = motions_mod.blend_radius_at(m.pick, (-1.0, 0.0), [('x', m.pick[0] + 0.05,
                                                                m.pick[1], chess.KING)],
                                         carried, G, 1.0)
    assert behind == 1.0


def test_check_clearance_finds_a_blend_that_cuts_over_a_tall_piece() -> None:
    # The rook's corner after castling, forced to a radius the king beside it does not
    # allow: the planned path passes below the king's top and is refused, naming it.
    fen = 'r3k2r/pppppppp/8/8/8/8/PPPPPPPP/R3K2R w KQkq - 0 1'
    p = plan(fen, 'e1g1')
    path = move_waypoints(p, G)
    k = next(i for i, w in enumerate(path) if w.role == 'retreat' and w.motion == 1)
    assert path[k].request.blend_radius < 0.012
    forced = [*path[:k], dataclasses.replace(path[k], request=dataclasses.replace(
        path[k].request, blend_radius=0.03)), *path[k + 1:]]
    goal = validate_waypoints(G.home, forced, LIMITS)
    with pytest.raises(PlanError, match=r'the blend at waypoint 12 \(up from f1\).*the '
                                        r'fingertips pass .* mm below the top of the king on '
                                        r'g1') as info:
        check_clearance(goal.plan, forced, p.motions, G)
    assert info.value.index == k == 12
    assert check_clearance(validate_waypoints(G.home, path, LIMITS).plan, path, p.motions,
                           G) > 0.0


def test_a_capture_takes_the_captured_piece_to_the_first_graveyard_slot_first() -> None:
    fen = 'rnbqkbnr/ppp1pppp/8/3p4/4P3/8/PPPP1PPP/RNBQKBNR w KQkq - 0 2'
    p = plan(fen, 'e4d5')
    assert p.kind == 'capture' and p.san == 'exd5'
    assert route(p) == [('p', 'd5', 'slot g0'), ('P', 'e4', 'd5')]
    assert p.motions[0].role == 'capture' and p.motions[0].place[:2] == G.graveyard()[0].xy
    assert dict(p.ledger_after.occupied())['g0'] == 'p'
    replay(fen, p)


@pytest.mark.parametrize('fen, uci, king, rook', [
    ('r3k2r/pppppppp/8/8/8/8/PPPPPPPP/R3K2R w KQkq - 0 1', 'e1g1', ('K', 'e1', 'g1'),
     ('R', 'h1', 'f1')),
    ('r3k2r/pppppppp/8/8/8/8/PPPPPPPP/R3K2R w KQkq - 0 1', 'e1c1', ('K', 'e1', 'c1'),
     ('R', 'a1', 'd1')),
    ('r3k2r/pppppppp/8/8/8/8/PPPPPPPP/R3K2R b KQkq - 0 1', 'e8g8', ('k', 'e8', 'g8'),
     ('r', 'h8', 'f8')),
    ('r3k2r/pppppppp/8/8/8/8/PPPPPPPP/R3K2R b KQkq - 0 1', 'e8c8', ('k', 'e8', 'c8'),
     ('r', 'a8', 'd8')),
])
def test_castling_moves_the_king_then_the_rook(fen: str, uci: str, king: tuple, rook: tuple,
                                               cache: ReachCache) -> None:
    p = plan(fen, uci)
    assert p.kind == 'castling' and p.san in ('O-O', 'O-O-O')
    assert route(p) == [king, rook]
    assert [m.role for m in p.motions] == ['move', 'rook']
    assert p.ledger_after == p.ledger_before
    replay(fen, p)
    check_reach(G.home, move_waypoints(p, G), cache, LIMITS)


def test_kingside_castling_grasps_the_king_away_from_the_queen_beside_it() -> None:
    fen = 'rnbqk2r/pppppppp/8/8/8/8/PPPPPPPP/RNBQK2R w KQkq - 0 1'
    # The default set leaves the king at least the opening every grasp is owed beside the
    # queen (its offset_tolerance), but not its whole reach: the pads shift away from d1 ...
    king = plan(fen, 'e1g1').motions[0]
    assert king.pick[0] > G.square_xy('e1')[0]
    assert king.opening >= G.opening_needed(chess.KING) - 1e-12
    # ... a set with a tournament's wider king and queen leaves less than that.
    pieces = dict(board_mod.default_pieces(0.028))
    for t, d in ((chess.KING, 0.01904), (chess.QUEEN, 0.01792)):
        pieces[t] = dataclasses.replace(pieces[t], diameter=d)
    wide = BoardGeometry(pieces=pieces)
    p = plan(fen, 'e1g1', geometry=wide)
    king = p.motions[0]
    e1 = wide.square_xy('e1')
    assert king.pick[0] > e1[0]              # the queen stands on d1 (at -x)
    # the -x pad comes down nearer the king than its offset_tolerance (the queen's room)
    owed = 0.5 * wide.piece(chess.KING).diameter + wide.offset_tolerance + board_mod.GRASP_MARGIN
    assert king.pick[0] - 0.5 * king.opening > e1[0] - owed
    # The rook then goes down beside the king just set down on g1.
    rook = p.motions[1]
    assert rook.release < wide.piece(chess.ROOK).diameter + 2 * board_mod.RELEASE_MARGIN + 1e-12


@pytest.mark.parametrize('fen, uci, taken', [
    ('rnbqkbnr/ppp1p1pp/8/3pPp2/8/8/PPPP1PPP/RNBQKBNR w KQkq d6 0 3', 'e5d6', 'd5'),
    ('rnbqkbnr/pppp1ppp/8/8/3Pp3/8/PPP1PPPP/RNBQKBNR b KQkq d3 0 2', 'e4d3', 'd4'),
])
def test_en_passant_removes_the_pawn_beside_first(fen: str, uci: str, taken: str,
                                                  cache: ReachCache) -> None:
    p = plan(fen, uci)
    assert p.kind == 'en_passant'
    frm, to = uci[:2], uci[2:]
    color_taken = 'p' if fen.split()[1] == 'w' else 'P'
    assert route(p) == [(color_taken, taken, 'slot g0'), (color_taken.swapcase(), frm, to)]
    assert p.motions[0].role == 'en_passant'
    replay(fen, p)
    check_reach(G.home, move_waypoints(p, G), cache, LIMITS)


@pytest.mark.parametrize('fen, uci, expect', [
    # to a queen and to a knight, both colours, each from its reserve slot
    ('8/P6k/8/8/8/8/7K/8 w - - 0 1', 'a7a8q', [('P', 'a7', 'slot g0'), ('Q', 'slot rQ', 'a8')]),
    ('8/P6k/8/8/8/8/7K/8 w - - 0 1', 'a7a8n', [('P', 'a7', 'slot g0'), ('N', 'slot rN', 'a8')]),
    ('8/7k/8/8/8/8/p6K/8 b - - 0 1', 'a2a1q', [('p', 'a2', 'slot g0'), ('q', 'slot rq', 'a1')]),
    ('8/7k/8/8/8/8/p6K/8 b - - 0 1', 'a2a1n', [('p', 'a2', 'slot g0'), ('n', 'slot rn', 'a1')]),
    # a capturing promotion: the captured rook first, then the pawn, then the queen
    ('1r5k/P7/8/8/8/8/7K/8 w - - 0 1', 'a7b8q',
     [('r', 'b8', 'slot g0'), ('P', 'a7', 'slot g1'), ('Q', 'slot rQ', 'b8')]),
])
def test_promotion_pawn_out_then_the_promoted_piece_in(fen: str, uci: str, expect: list,
                                                       cache: ReachCache) -> None:
    p = plan(fen, uci)
    assert p.kind == 'promotion'
    assert route(p) == expect
    assert [m.role for m in p.motions][-2:] == ['pawn_out', 'promoted_in']
    replay(fen, p)
    reserve_slot = expect[-1][1][5:]
    assert dict(p.ledger_after.slots)[reserve_slot] is None        # the reserve emptied
    check_reach(G.home, move_waypoints(p, G), cache, LIMITS)


def test_a_second_promotion_takes_a_captured_piece_from_the_graveyard_or_refuses() -> None:
    fen = '8/P6k/8/8/8/8/7K/8 w - - 0 1'
    empty = Ledger.initial(G).taken('rQ')          # the reserve's white queen already used
    with pytest.raises(PlanError, match='promotion to a queen on a8: no white queen in the '
                                        'reserve or the graveyard'):
        plan(fen, 'a7a8q', empty)
    assert empty == Ledger.initial(G).taken('rQ')   # nothing changed
    with pytest.raises(PlanError, match='no white rook'):
        plan(fen, 'a7a8r')                         # the reserve has no rooks
    with_queen = empty.placed('g0', 'p').placed('g1', 'Q')
    p = plan(fen, 'a7a8q', with_queen)
    assert route(p) == [('P', 'a7', 'slot g2'), ('Q', 'slot g1', 'a8')]
    replay(fen, p)
    # The freed slot is the next capture's: the graveyard fills in order, gaps first.
    assert p.ledger_after.next_free() == 'g1'


def test_the_graveyard_fills_in_order_and_the_reserve_empties(cache: ReachCache) -> None:
    board = chess.Board('8/PPP5/7k/8/8/7K/pp6/8 w - - 0 1')
    ledger = Ledger.initial(G)
    filled: list[str] = []
    for uci in ('a7a8q', 'a2a1q', 'b7b8n', 'b2b1n'):
        p = plan_move(board, chess.Move.from_uci(uci), G, ledger)
        filled += [m.target[5:] for m in p.motions if m.target.startswith('slot ')]
        check_reach(G.home, move_waypoints(p, G), cache, LIMITS)
        ledger = p.ledger_after
        board.push(chess.Move.from_uci(uci))
    assert filled == ['g0', 'g1', 'g2', 'g3']
    assert [s for n, s in ledger.occupied() if n.startswith('r')] == []
    assert ledger.graveyard_pieces() == ['P', 'p', 'P', 'p']
    with pytest.raises(PlanError, match='no white queen'):
        plan_move(board, chess.Move.from_uci('c7c8q'), G, ledger)


def test_a_full_graveyard_spills_into_emptied_reserve_slots_then_refuses() -> None:
    ledger = Ledger.initial(G)
    for s in G.graveyard():
        ledger = ledger.placed(s.name, 'p')
    fen = 'rnbqkbnr/ppp1pppp/8/3p4/4P3/8/PPPP1PPP/RNBQKBNR w KQkq - 0 2'
    with pytest.raises(PlanError, match='no free slot for the black pawn from d5'):
        plan(fen, 'e4d5', ledger)
    p = plan(fen, 'e4d5', ledger.taken('rN'))
    assert route(p)[0] == ('p', 'd5', 'slot rN')


def test_illegal_moves_and_chess960_are_refused() -> None:
    with pytest.raises(PlanError, match='e2e5 is not a legal move'):
        plan(chess.STARTING_FEN, 'e2e5')
    board = chess.Board(chess.STARTING_FEN, chess960=True)
    with pytest.raises(PlanError, match='Chess960'):
        plan_move(board, chess.Move.from_uci('e2e4'), G, Ledger.initial(G))


# --- reach ----------------------------------------------------------------------------------

def test_an_unreachable_board_is_refused_naming_the_square() -> None:
    moved = BoardGeometry(center=(0.05, 0.0))        # not validated: check_reach finds it
    board = chess.Board()
    p = plan_move(board, chess.Move.from_uci('h2h4'), moved, Ledger.initial(moved))
    with pytest.raises(PlanError) as info:
        check_reach(moved.home, move_waypoints(p, moved), ReachCache(), LIMITS)
    text = str(info.value)
    assert 'down to h2 and grasp the white pawn' in text and 'out of reach' in text, text
    assert info.value.index is not None
    # The trajectory generator's own validation names the same waypoint.
    with pytest.raises(PlanError) as full:
        validate_waypoints(moved.home, move_waypoints(p, moved), LIMITS)
    assert full.value.index == info.value.index and 'h2' in str(full.value)


def test_the_whole_path_of_a_capturing_promotion_passes_the_generator_validation() -> None:
    p = plan('1r5k/P7/8/8/8/8/7K/8 w - - 0 1', 'a7b8q')
    path = move_waypoints(p, G)
    goal = validate_waypoints(G.home, path, LIMITS)
    assert len(goal.waypoints) == 1 + 3 * 6 + 1       # ready, three motions, home
    assert goal.plan.end == G.home
    assert check_clearance(goal.plan, path, p.motions, G) > 0.0


@pytest.mark.parametrize('limits', [REST, MotionLimits()], ids=['rest', 'blended'])
def test_a_failed_grasp_is_tried_again_from_above(limits: MotionLimits) -> None:
    p = plan(chess.STARTING_FEN, 'g1f3')
    path = move_waypoints(p, G, limits)
    grasp = next(i for i, w in enumerate(path) if w.role == 'grasp')
    again = retry_waypoints(path, grasp, G, limits)
    assert [w.role for w in again] == ['above_pick', *[w.role for w in path[grasp:]]]
    assert again[0].request.position == path[grasp - 1].request.position
    # It opens again as wide as the grasp wanted (at home when blended, above else) ...
    assert (again[0].request.gripper_action, again[0].request.gripper_target) == (
        GRIPPER_OPEN, p.motions[0].opening)
    assert again[0].request.max_velocity == APPROACH_LIMITS.v_max      # straight up, slowly
    assert again[0].what.startswith('up again above g1') and 'opening to' in again[0].what
    assert again[1:] == path[grasp:]
    with pytest.raises(ValueError, match='not a grasp'):
        retry_waypoints(path, grasp + 1, G, limits)


def test_the_ledger_round_trips_as_text() -> None:
    ledger = Ledger.initial(G).taken('rQ').placed('g0', 'p').placed('g1', 'Q')
    assert ledger.to_text() == 'rq:q rN:N rn:n g0:p g1:Q'
    assert Ledger.from_text(ledger.to_text(), G) == ledger
    with pytest.raises(ValueError, match="unknown slot 'g99'"):
        Ledger.from_text('g99:p', G)
    with pytest.raises(ValueError, match="'x' in slot g0"):
        Ledger.from_text('g0:x', G)


# --- random games -----------------------------------------------------------------------------

def play_random_games(games: int, plies: int, seed: int) -> dict[str, int]:
    """Plan every move of random legal games; check each plan as the robot would run it."""
    rng = random.Random(seed)
    cache = ReachCache()
    kinds: dict[str, int] = {}
    for _ in range(games):
        board = chess.Board()
        ledger = Ledger.initial(G)
        for _ in range(plies):
            moves = list(board.legal_moves)
            if not moves:
                break
            rng.shuffle(moves)
            p = None
            for move in moves:
                try:
                    p = plan_move(board, move, G, ledger)
                    break
                except PlanError as exc:
                    # Only a promotion with no such piece anywhere may be refused.
                    assert move.promotion, f'{board.fen()} {move.uci()}: {exc}'
                    sym = chess.Piece(move.promotion, board.turn).symbol()
                    assert sym not in dict(ledger.occupied()).values(), str(exc)
            if p is None:
                break
            for m in p.motions:
                d = G.piece(m.piece.piece_type).diameter
                assert d + 2 * board_mod.MIN_GRASP_CLEARANCE <= m.opening + 1e-12
                assert m.opening <= board_mod.MAX_OPENING
                assert m.release >= d + 2 * board_mod.MIN_RELEASE_CLEARANCE - 1e-12
            check_reach(G.home, move_waypoints(p, G), cache, LIMITS)
            kinds[p.kind] = kinds.get(p.kind, 0) + 1
            ledger = p.ledger_after
            board.push(move)
            # Nothing is lost or made: 32 pieces and the reserve's 4, on squares or slots.
            assert len(board.piece_map()) + len(list(ledger.occupied())) == 36
    return kinds


def test_every_blended_move_of_random_games_clears_the_pieces_and_is_faster() -> None:
    # The radii chosen from the pieces standing at each corner always pass the sampled
    # clearance check; and the blended path is shorter than rest to rest, every move.
    rng = random.Random(21)
    worst, ratios = math.inf, []
    for _ in range(2):
        board = chess.Board()
        ledger = Ledger.initial(G)
        for _ in range(60):
            moves = sorted(board.legal_moves, key=lambda m: m.uci())
            if not moves:
                break
            move = rng.choice(moves)
            try:
                p = plan_move(board, move, G, ledger)
            except PlanError:
                continue
            path = move_waypoints(p, G)
            blended = validate_waypoints(G.home, path, LIMITS).plan
            worst = min(worst, check_clearance(blended, path, p.motions, G))
            rest = validate_waypoints(G.home, move_waypoints(p, G, REST), LIMITS).plan
            ratios.append(blended.duration / rest.duration)
            ledger = p.ledger_after
            board.push(move)
    assert 0.0 <= worst < 0.01 and len(ratios) > 100
    assert max(ratios) < 1.0 and statistics.median(ratios) < 0.9, statistics.median(ratios)


def test_twelve_random_games_of_eighty_plies_plan_and_reach() -> None:
    kinds = play_random_games(12, 80, seed=7)
    assert sum(kinds.values()) > 900 and kinds['capture'] > 90


@pytest.mark.slow
def test_five_hundred_random_games_of_eighty_plies_plan_and_reach() -> None:
    kinds = play_random_games(500, 80, seed=15)
    assert sum(kinds.values()) > 38000
    assert all(kinds.get(k, 0) > 0 for k in ('capture', 'castling', 'en_passant', 'promotion'))
