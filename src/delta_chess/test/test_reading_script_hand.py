"""delta_chess.reading, .script, .hand: moves read from pieces, scripts, the opponent's hand."""

from __future__ import annotations

import math
from pathlib import Path
import random

import chess
import pytest

from delta_chess.board import BoardGeometry
from delta_chess.hand import hand_ops, HandError, put_down_offset, WorldOp
from delta_chess.reading import check_world, infer_move, read_placement, SeenPiece
from delta_chess.script import Script, ScriptError

G = BoardGeometry()
GAME = ('e2e4 a7a6 e4e5 d7d5 e5d6 g8f6 g1f3 g7g6 f1e2 f8g7 e1g1 e8g8 d6c7 d8d7 c7b8q a8b8 '
        'd2d4 b7b5 c2c3 c8b7 b1d2 f8c8 f1e1 e7e6 h2h3 h7h6 a2a3 g8h7 e2d3 h7g8 d1e2 g8h7')
"""The graph test's script: the robot (White) makes an en passant, castles, captures and
promotes with a capture."""


def world_of(board: chess.Board, shift: tuple[float, float] = (0.0, 0.0)) -> list[SeenPiece]:
    """Pieces standing on their squares as the world names them."""
    out = []
    for sq, p in board.piece_map().items():
        x, y = G.square_xy(sq)
        name = f'{"white" if p.color else "black"}_{chess.piece_name(p.piece_type)}_' \
               f'{chess.square_name(sq)}'
        out.append(SeenPiece(name, p, x + shift[0], y + shift[1]))
    return out


def apply_ops(pieces: list[SeenPiece], ops: list[WorldOp]) -> list[SeenPiece]:
    by_name = {p.name: p for p in pieces}
    for op in ops:
        if op.op == 'remove':
            del by_name[op.name]
        elif op.op == 'move':
            old = by_name[op.name]
            by_name[op.name] = SeenPiece(op.name, old.piece, *op.xy)
        else:
            assert op.name not in by_name and op.piece is not None
            by_name[op.name] = SeenPiece(op.name, op.piece, *op.xy)
    return list(by_name.values())


# --- reading ----------------------------------------------------------------------------------

def test_every_move_of_the_script_is_read_back_from_the_pieces() -> None:
    board = chess.Board()
    rng = random.Random(3)
    pieces = world_of(board)
    for uci in GAME.split():
        move = chess.Move.from_uci(uci)
        ops = hand_ops(board, move, pieces, G, rng, 0.003, 0.008, 0.3)
        pieces = apply_ops(pieces, ops)
        # A slot beside the board holds a piece too: ignored by the reading.
        reading = read_placement(pieces + [SeenPiece('aside', chess.Piece(chess.PAWN, 0),
                                                     *G.graveyard()[0].xy)], G)
        got = infer_move(board, reading)
        assert (got.status, got.move) == ('ok', move), (uci, got.reason)
        board.push(move)
        assert infer_move(board, read_placement(pieces, G)).status == 'no_change'


def test_a_board_that_no_legal_move_explains_disagrees_naming_the_squares() -> None:
    board = chess.Board()
    pieces = [p for p in world_of(board) if p.name != 'white_pawn_e2']
    got = infer_move(board, read_placement(pieces, G))
    assert got.status == 'board_disagrees' and got.move is None
    assert 'e2: empty, not white pawn' in got.reason


def test_lying_held_and_doubled_pieces_make_the_board_unreadable() -> None:
    board = chess.Board()
    pieces = world_of(board)
    e2 = next(p for p in pieces if p.name == 'white_pawn_e2')
    lying = [p if p is not e2 else SeenPiece(e2.name, e2.piece, e2.x, e2.y, lying=True)
             for p in pieces]
    got = infer_move(board, read_placement(lying, G))
    assert got.status == 'unreadable' and 'white_pawn_e2 lies on e2' in got.reason
    held = [p if p is not e2 else SeenPiece(e2.name, e2.piece, e2.x, e2.y, held=True)
            for p in pieces]
    assert 'in the gripper' in infer_move(board, read_placement(held, G)).reason
    two = pieces + [SeenPiece('extra', chess.Piece(chess.PAWN, True), e2.x + 0.005, e2.y)]
    assert 'two pieces stand on e2' in infer_move(board, read_placement(two, G)).reason


def test_pieces_off_centre_within_the_square_are_read_on_it() -> None:
    board = chess.Board()
    got = read_placement(world_of(board, (0.0125, -0.0125)), G)
    assert dict(got.placement) == board.piece_map()


# --- scripts ---------------------------------------------------------------------------------

def test_a_script_from_uci_words_or_pgn_is_followed_while_the_game_follows_it(
        tmp_path: Path) -> None:
    s = Script.parse(GAME)
    assert len(s) == 32
    board = chess.Board()
    assert s.next_move(board) == chess.Move.from_uci('e2e4')
    board.push_uci('e2e4')
    assert s.next_move(board) == chess.Move.from_uci('a7a6')
    board.push_uci('h7h6')                                  # the game leaves the script
    assert s.next_move(board) is None
    pgn = tmp_path / 'g.pgn'
    pgn.write_text('[Event "x"]\n\n1. e4 a6 2. e5 d5 3. exd6 *\n')
    p = Script.load(str(pgn))
    assert p.uci() == 'e2e4 a7a6 e4e5 d7d5 e5d6'
    set_up = Script.parse('[FEN "8/P6k/8/8/8/8/7K/8 w - - 0 1"]\n\n1. a8=Q *')
    assert set_up.next_move(chess.Board('8/P6k/8/8/8/8/7K/8 w - - 0 1')) == \
        chess.Move.from_uci('a7a8q')
    assert set_up.next_move(chess.Board()) is None          # another starting position


def test_a_bad_script_names_the_move() -> None:
    with pytest.raises(ScriptError, match=r'script move 2 \(e2e4\) is illegal'):
        Script.parse('e2e4 e2e4')
    with pytest.raises(ScriptError, match="script move 1 \\('xyz'\\) is not a UCI move"):
        Script.parse('xyz')
    with pytest.raises(ScriptError, match='cannot read the script'):
        Script.load('/nonexistent/script.txt')


# --- the hand --------------------------------------------------------------------------------

def test_the_hand_removes_captures_castles_and_places_promoted_pieces() -> None:
    rng = random.Random(0)
    ep = chess.Board('rnbqkbnr/pppp1ppp/8/8/3Pp3/8/PPP1PPPP/RNBQKBNR b KQkq d3 0 2')
    ops = hand_ops(ep, chess.Move.from_uci('e4d3'), world_of(ep), G, rng)
    assert [(o.op, o.name) for o in ops] == [('remove', 'white_pawn_d4'),
                                            ('move', 'black_pawn_e4')]
    castle = chess.Board('r3k2r/pppppppp/8/8/8/8/PPPPPPPP/R3K2R b KQkq - 0 1')
    ops = hand_ops(castle, chess.Move.from_uci('e8c8'), world_of(castle), G, rng)
    assert [(o.op, o.name, G.square_at(*o.xy)) for o in ops] == [
        ('move', 'black_king_e8', chess.C8), ('move', 'black_rook_a8', chess.D8)]
    promo = chess.Board('1r5k/P7/8/8/8/8/7K/8 w - - 0 1')
    ops = hand_ops(promo, chess.Move.from_uci('a7b8n'), world_of(promo), G, rng,
                   new_name='promoted1')
    assert [(o.op, o.name) for o in ops] == [('remove', 'black_rook_b8'),
                                            ('remove', 'white_pawn_a7'),
                                            ('place', 'white_knight_promoted1_b8')]
    assert ops[-1].piece == chess.Piece(chess.KNIGHT, chess.WHITE)
    assert G.square_at(*ops[-1].xy) == chess.B8
    with pytest.raises(HandError, match='no white pawn stands on e2'):
        hand_ops(chess.Board(), chess.Move.from_uci('e2e4'),
                 [p for p in world_of(chess.Board()) if p.name != 'white_pawn_e2'], G, rng)
    with pytest.raises(HandError, match='illegal'):
        hand_ops(chess.Board(), chess.Move.from_uci('e2e5'), world_of(chess.Board()), G, rng)


def test_put_down_offsets_stay_within_their_discs() -> None:
    rng = random.Random(1)
    small = [math.hypot(*put_down_offset(rng, 0.003, 0.008, 0.0)) for _ in range(2000)]
    assert max(small) <= 0.003 and sum(r > 0.0021 for r in small) > 500   # uniform on the disc
    mixed = [math.hypot(*put_down_offset(rng, 0.003, 0.008, 0.25)) for _ in range(4000)]
    large = [r for r in mixed if r > 0.003]
    assert max(mixed) <= 0.008 and 800 < len(large) < 1200


# --- the world against a position -----------------------------------------------------------

def slot_pieces(ledger: list[tuple[str, str]]) -> list[SeenPiece]:
    xy = {s.name: s.xy for s in G.slots()}
    return [SeenPiece(f'slot_{name}', chess.Piece.from_symbol(sym), *xy[name])
            for name, sym in ledger]


def test_check_world_holds_every_square_and_slot_to_the_position() -> None:
    board = chess.Board()
    for uci in 'e2e4 d7d5 e4d5'.split():
        board.push_uci(uci)
    ledger = [('rQ', 'Q'), ('rq', 'q'), ('rN', 'N'), ('rn', 'n'), ('g0', 'p')]
    pieces = world_of(board, (0.003, -0.002)) + slot_pieces(ledger)
    check = check_world(board, pieces, G, ledger)
    assert check.ok, check.problems
    assert len(check.errors) == 31 + 5
    assert check.worst == pytest.approx(math.hypot(0.003, 0.002))
    # Each way of disagreeing is named.
    cases = {
        'd5: empty, not the white pawn': [p for p in pieces if p.name != 'white_pawn_d5'],
        'e1: the white king stands 6.3 mm from the centre': [
            SeenPiece(p.name, p.piece, p.x + 0.003, p.y) if p.name == 'white_king_e1' else p
            for p in pieces],
        'lies at': [SeenPiece(p.name, p.piece, p.x, p.y, lying=True)
                    if p.name == 'black_rook_a8' else p for p in pieces],
        'slot g0: nothing, not the black pawn': [p for p in pieces if p.name != 'slot_g0'],
        'in no slot of the ledger': pieces + [SeenPiece('x', chess.Piece.from_symbol('b'),
                                                        0.0, 0.2)],
        'e4: the white queen x, not empty': pieces + [
            SeenPiece('x', chess.Piece.from_symbol('Q'), *G.square_xy('e4'))],
    }
    for words, seen in cases.items():
        check = check_world(board, seen, G, ledger)
        assert not check.ok and any(words in p for p in check.problems), (words,
                                                                          check.problems)
