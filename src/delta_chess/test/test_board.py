"""delta_chess.board: squares and frames, slots, reach refusals, the fingers' room (no ROS)."""

import dataclasses
import math

import chess
import pytest

from delta_chess import board as board_mod
from delta_chess.board import BoardGeometry, GeometryError, PIECE_NAMES


@pytest.fixture(scope='module')
def geometry() -> BoardGeometry:
    return BoardGeometry()


# --- squares and frames -----------------------------------------------------------------

@pytest.mark.parametrize('yaw', [0.0, 0.3, math.pi / 2, -2.0, math.pi])
@pytest.mark.parametrize('center', [(0.0, 0.0), (0.012, -0.007)])
def test_square_xy_and_square_at_round_trip(yaw: float, center: tuple[float, float]) -> None:
    g = BoardGeometry(center=center, yaw=yaw)
    c, s = math.cos(yaw), math.sin(yaw)
    for sq in chess.SQUARES:
        x, y = g.square_xy(sq)
        assert g.square_at(x, y) == sq
        assert g.square_xy(chess.square_name(sq)) == (x, y)
        # Anywhere inside the square (just short of its edges) is still that square.
        for fx, fy in ((0.49, 0.49), (-0.49, 0.49), (0.49, -0.49), (-0.49, -0.49)):
            dx, dy = fx * g.square, fy * g.square
            assert g.square_at(x + c * dx + s * dy, y + s * dx - c * dy) == sq
    # Neighbouring squares' centres are one square apart, along the board's own axes: the
    # files along (cos yaw, sin yaw), the ranks along (sin yaw, -cos yaw) of delta_base
    # (the board's normal points up, against delta_base's z).
    x1, y1 = g.square_xy('e4')
    x2, y2 = g.square_xy('f4')
    x3, y3 = g.square_xy('e5')
    assert math.isclose(x2 - x1, c * g.square, abs_tol=1e-12)
    assert math.isclose(y2 - y1, s * g.square, abs_tol=1e-12)
    assert math.isclose(x3 - x1, s * g.square, abs_tol=1e-12)
    assert math.isclose(y3 - y1, -c * g.square, abs_tol=1e-12)


def test_square_at_off_the_board_is_none(geometry: BoardGeometry) -> None:
    h = geometry.half
    for x, y in ((h + 1e-4, 0.0), (0.0, -h - 1e-4), (0.2, 0.2), (-h - 0.01, h + 0.01)):
        assert geometry.square_at(x, y) is None
    for slot in geometry.slots():
        assert geometry.square_at(*slot.xy) is None, slot.name


def test_yaw_zero_puts_a1_at_minus_x_plus_y(geometry: BoardGeometry) -> None:
    x, y = geometry.square_xy('a1')
    assert math.isclose(x, -3.5 * 0.028) and math.isclose(y, 3.5 * 0.028)
    assert geometry.square_xy('h8') == pytest.approx((3.5 * 0.028, -3.5 * 0.028))


@pytest.mark.parametrize('yaw', [0.0, 1.0, -2.5])
def test_seen_from_above_the_board_is_a_real_one_not_its_mirror(yaw: float) -> None:
    # A real board seen from above has a1, h1, h8 counter-clockwise. Seen from above
    # means looking along delta_base's +z (down): a counter-clockwise turn there is a
    # negative one about +z, so the cross product of a1->h1 and h1->h8 is negative.
    c = BoardGeometry(yaw=yaw).corners()
    ax, ay = c['h1'][0] - c['a1'][0], c['h1'][1] - c['a1'][1]
    bx, by = c['h8'][0] - c['h1'][0], c['h8'][1] - c['h1'][1]
    assert ax * by - ay * bx < 0.0


@pytest.mark.parametrize('yaw', [0.0, math.pi / 2, 0.4])
def test_corners_and_markers(yaw: float) -> None:
    g = BoardGeometry(center=(0.01, 0.02), yaw=yaw)
    corners = g.corners()
    side = 8 * g.square
    order = ['a1', 'h1', 'h8', 'a8']
    for i, name in enumerate(order):
        nxt = corners[order[(i + 1) % 4]]
        assert math.dist(corners[name], nxt) == pytest.approx(side)
        # Each corner is half a square diagonally out from its corner square's centre.
        assert math.dist(corners[name], g.square_xy(name)) == pytest.approx(
            math.sqrt(2) * 0.5 * g.square)
    assert math.dist(corners['a1'], corners['h8']) == pytest.approx(side * math.sqrt(2))
    if yaw == math.pi / 2:  # files run along +y, ranks along +x: a1's corner at (-x, -y)
        assert corners['a1'] == pytest.approx((0.01 - g.half, 0.02 - g.half))
    markers = g.marker_centers()
    d = g.half + g.border + 0.5 * g.marker_side
    for name in order:
        assert math.dist(markers[name], g.center) == pytest.approx(d * math.sqrt(2))
        assert g.square_at(*markers[name]) is None


# --- heights ------------------------------------------------------------------------------

def test_travel_height_clears_the_tallest_piece_with_a_carried_one(geometry: BoardGeometry
                                                                   ) -> None:
    tallest = max(p.height for p in geometry.pieces.values())
    for t, spec in geometry.pieces.items():
        carried_bottom = geometry.travel_z + spec.grasp_height   # z down
        top_of_tallest = geometry.surface_z - tallest
        assert top_of_tallest - carried_bottom >= geometry.travel_clearance - 1e-12, \
            PIECE_NAMES[t]
        # The fingertips at a grasp are tip_clearance above the board.
        tips = geometry.grasp_z(t) + board_mod.FINGER_LENGTH
        assert geometry.surface_z - tips == pytest.approx(geometry.tip_clearance)


# --- slots -------------------------------------------------------------------------------

def test_slots_reserve_first_then_graveyard_in_order(geometry: BoardGeometry) -> None:
    slots = geometry.slots()
    assert [s.name for s in slots[:4]] == ['rQ', 'rq', 'rN', 'rn']
    grave = geometry.graveyard()
    assert [s.name for s in grave] == [f'g{i}' for i in range(len(slots) - 4)]
    assert len(grave) == 22 and len(geometry.reserve_slots()) == 4
    # Filled nearest the middle of a side first: the number of slot pitches from the middle
    # of its side never falls; the second row's slots (beyond the y sides) come last.
    steps, row = [], []
    for s in grave:
        xb, yb = geometry.to_board(*s.xy)
        pitch = geometry.slot_pitch if abs(xb) > abs(yb) else geometry.slot_pitch_y_side
        steps.append(round(min(abs(xb), abs(yb)) / pitch, 9))
        row.append(round(max(abs(xb), abs(yb)) - geometry.half - geometry.slot_offset, 9))
    first = [k for k, r in zip(steps, row) if r == 0.0]
    assert first == sorted(first) and len(first) == 20 and set(first) == {1.0, 2.0, 3.0}
    assert [s.name for s, r in zip(grave, row) if r > 0.0] == ['g20', 'g21']


def test_slot_spacing_leaves_room_for_the_fingers_when_every_place_holds_a_king() -> None:
    g = BoardGeometry()
    places = [s.xy for s in g.slots()]
    squares = [g.square_xy(sq) for sq in chess.SQUARES]
    for i, xy in enumerate(places):
        others = [(p, chess.KING) for j, p in enumerate(places) if j != i]
        others += [(p, chess.KING) for p in squares]
        w = g.grasp_window(xy, chess.KING, others)
        assert min(w.clearance) >= board_mod.MIN_GRASP_CLEARANCE
        assert g.release_opening(xy, chess.KING, others) > g.piece(chess.KING).diameter
    # Pieces in neighbouring slots keep clear of each other by more than one tolerance.
    widest = max(p.diameter for p in g.pieces.values())
    for i, a in enumerate(places):
        for b in places[i + 1:]:
            assert math.dist(a, b) > widest + g.offset_tolerance


def test_slot_pitch_too_small_is_refused_naming_it() -> None:
    with pytest.raises(GeometryError, match='slot_pitch 0.02 m'):
        BoardGeometry(slot_pitch=0.02).validate()


# --- reach --------------------------------------------------------------------------------

def test_default_geometry_is_reachable(geometry: BoardGeometry) -> None:
    assert geometry.validate() is geometry


@pytest.mark.parametrize('kwargs, named', [
    ({'center': (0.05, 0.0)}, 'h1 (grasp descent)'),        # board moved towards +x
    ({'center': (0.0, -0.06)}, 'a8 (grasp descent)'),        # board moved towards -y
    ({'square': 0.035, 'slot_pitch': 0.03, 'slot_pitch_y_side': 0.045},
     'a1 (grasp descent)'),                                    # squares enlarged
    ({'surface_z': 0.53}, 'slot g18'),                         # board lower
    ({'slot_offset': 0.04}, 'slot g18'),                       # slots further out
])
def test_unreachable_geometry_is_refused_naming_the_square_or_slot(kwargs: dict,
                                                                   named: str) -> None:
    with pytest.raises(GeometryError) as info:
        BoardGeometry(**kwargs).validate()
    text = str(info.value)
    assert text.startswith(named), text
    assert 'out of reach' in text and 'rad outside' in text


def test_unreachable_home_is_refused_naming_home() -> None:
    with pytest.raises(GeometryError, match=r'^home at .* out of reach.*; move home'):
        BoardGeometry(home=(0.0, 0.15, 0.30)).validate()


@pytest.mark.parametrize('kwargs, field', [
    ({'square': 0.0}, 'square'), ({'surface_z': float('nan')}, 'surface_z'),
    ({'yaw': float('inf')}, 'yaw'), ({'home': (0.0, 0.1)}, 'home'),
    ({'slots_per_side': -1}, 'slots_per_side'), ({'reserve': ('Q', 'x')}, 'reserve'),
])
def test_bad_numbers_are_refused_naming_the_field(kwargs: dict, field: str) -> None:
    with pytest.raises(GeometryError, match=field):
        BoardGeometry(**kwargs)


# --- the fingers --------------------------------------------------------------------------

def test_grasp_window_without_neighbours_takes_the_whole_reach(geometry: BoardGeometry
                                                               ) -> None:
    # With room, the pads take a piece up to grasp_reach (5 mm) off its centre: wider
    # than the opening every grasp is guaranteed (offset_tolerance, 3 mm).
    for t in PIECE_NAMES:
        w = geometry.grasp_window((0.0, 0.0), t, [])
        assert w.center_dx == 0.0
        d = geometry.piece(t).diameter
        assert w.opening == pytest.approx(d + 2 * (0.005 + board_mod.GRASP_MARGIN))
        assert w.opening > geometry.opening_needed(t)
        expect = geometry.grasp_reach + board_mod.GRASP_MARGIN
        assert w.clearance == pytest.approx((expect, expect))
    with pytest.raises(GeometryError, match='grasp_reach 0.002 m must be at least'):
        BoardGeometry(grasp_reach=0.002)


def wide_set() -> BoardGeometry:
    """Return the default board with a tournament set's wider king, queen and bishops."""
    pieces = dict(board_mod.default_pieces(0.028))
    for t, d in ((chess.KING, 0.01904), (chess.QUEEN, 0.01792), (chess.BISHOP, 0.01624)):
        pieces[t] = dataclasses.replace(pieces[t], diameter=d)
    return BoardGeometry(pieces=pieces)


def test_grasp_window_moves_away_from_a_close_neighbour() -> None:
    # The default set leaves every neighbour its whole tolerance; a wider one does not.
    geometry = wide_set()
    e1, d1, f1 = (geometry.square_xy(s) for s in ('e1', 'd1', 'f1'))
    king, queen = geometry.piece(chess.KING), geometry.piece(chess.QUEEN)
    a, rq, t = 0.5 * king.diameter, 0.5 * queen.diameter, board_mod.FINGER_THICKNESS
    w = geometry.grasp_window(e1, chess.KING, [(d1, chess.QUEEN)])
    # King and queen one square apart leave 28 - 9.52 - 8.96 - 5 = 4.52 mm for both their
    # offsets towards each other: too little for 3 mm each, so they share it evenly.
    gap = geometry.square - a - rq - t
    assert gap == pytest.approx(0.00452)
    pad = w.center_dx - 0.5 * w.opening                    # the -x pad's inner face
    assert -pad - a == pytest.approx(0.5 * gap)            # the king's margin
    assert (geometry.square - rq - t) + pad == pytest.approx(0.5 * gap)   # the queen's
    assert w.clearance[0] == pytest.approx(0.5 * gap)
    assert w.center_dx > 0.0                               # away from the queen
    assert w.center_dx + 0.5 * w.opening == pytest.approx(
        a + geometry.grasp_reach + board_mod.GRASP_MARGIN)   # the free side: all its reach
    # A neighbour with room for its whole tolerance keeps it: the pad stays clear of it.
    lo, _ = geometry.finger_limits(e1, [(geometry.square_xy('c1'), chess.QUEEN)], a)
    assert lo == pytest.approx(-(2 * geometry.square - rq - geometry.offset_tolerance - t))
    # Both sides held in: narrower still, and still clear of the king by the minimum.
    w2 = geometry.grasp_window(e1, chess.KING, [(d1, chess.QUEEN), (f1, chess.BISHOP)])
    assert w2.opening < w.opening
    assert min(w2.clearance) >= board_mod.MIN_GRASP_CLEARANCE
    # A diagonal neighbour (one rank away) is beside the fingers, not in their way.
    assert geometry.grasp_window(e1, chess.KING, [(geometry.square_xy('d2'), chess.KING)]) \
        == geometry.grasp_window(e1, chess.KING, [])


def test_grasp_window_refuses_when_neighbours_leave_no_room() -> None:
    geometry = wide_set()
    xy = (0.0, 0.0)
    close = 0.026   # neighbours 26 mm away on both sides
    with pytest.raises(GeometryError, match='no room for the fingers around the king'):
        geometry.grasp_window(xy, chess.KING, [((-close, 0.0), chess.KING),
                                               ((close, 0.0), chess.KING)])
    with pytest.raises(GeometryError, match='on the line of the fingers'):
        geometry.grasp_window(xy, chess.PAWN, [((0.0, 0.015), chess.PAWN)])


def test_every_piece_of_the_start_position_can_be_grasped_and_put_back(
        geometry: BoardGeometry) -> None:
    board = chess.Board()
    pieces = {sq: p for sq, p in board.piece_map().items()}
    for sq, piece in pieces.items():
        xy = geometry.square_xy(sq)
        others = [(geometry.square_xy(o), p.piece_type) for o, p in pieces.items() if o != sq]
        w = geometry.grasp_window(xy, piece.piece_type, others)
        assert min(w.clearance) >= board_mod.MIN_GRASP_CLEARANCE, chess.square_name(sq)
        release = geometry.release_opening(xy, piece.piece_type, others)
        assert release - geometry.piece(piece.piece_type).diameter >= \
            2 * board_mod.MIN_RELEASE_CLEARANCE


def test_finger_room_is_the_symmetric_reading_of_the_limits(geometry: BoardGeometry) -> None:
    xy = geometry.square_xy('e1')
    nb = [(geometry.square_xy('d1'), chess.QUEEN), (geometry.square_xy('f1'), chess.BISHOP)]
    lo, hi = geometry.finger_limits(xy, nb)
    assert geometry.finger_room(xy, nb) == pytest.approx(2 * min(-lo, hi))
    assert geometry.finger_room(xy, []) == board_mod.MAX_OPENING
