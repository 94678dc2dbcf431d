"""Stockfish self-play games for the board reader's accuracy benchmark (run once, PGN committed).

The games are Stockfish playing itself at a skill level drawn per side and per game, with a
few random opening plies and an occasional random pick among the engine's best lines, so
that no two games are alike and the positions span openings, middle games and endgames
(castling, en passant and promotions included). The committed file was made with

    python -m delta_vision.selfplay --games 120 --seed 16 \
        --out src/delta_vision/delta_vision/data/selfplay.pgn

(Stockfish 15.1 of Debian 12, python-chess 2.0.0). The seed fixes this script's random
choices; Stockfish's weakened play below skill 20 draws its own random numbers, so a rerun
gives other games: the committed file is the record.
"""

from __future__ import annotations

import argparse
import datetime
import random
import sys
from typing import Sequence

import chess
import chess.engine
import chess.pgn

STOCKFISH = '/usr/games/stockfish'


def play_game(engine: chess.engine.SimpleEngine, rng: random.Random, index: int,
              max_plies: int = 260) -> chess.pgn.Game:
    """Play one game of the engine against itself; return it as a PGN game."""
    skills = (rng.randint(0, 20), rng.randint(0, 20))
    random_opening = rng.randint(0, 6)
    wander = rng.choice((0.0, 0.05, 0.15))
    board = chess.Board()
    game = chess.pgn.Game()
    game.headers['Event'] = 'Stockfish self-play for the delta_vision board-reader benchmark'
    game.headers['Site'] = 'local'
    game.headers['Date'] = datetime.date(2024, 1, 1).strftime('%Y.%m.%d')
    game.headers['Round'] = str(index + 1)
    game.headers['White'] = f'Stockfish 15.1 skill {skills[0]}'
    game.headers['Black'] = f'Stockfish 15.1 skill {skills[1]}'
    game.headers['Annotator'] = (f'random opening plies {random_opening}, random pick among '
                                 f'the best 3 with p={wander}')
    node: chess.pgn.GameNode = game
    while not board.is_game_over(claim_draw=True) and board.ply() < max_plies:
        legal = list(board.legal_moves)
        if board.ply() < random_opening:
            move = rng.choice(legal)
        else:
            engine.configure({'Skill Level': skills[0 if board.turn else 1]})
            infos = engine.analyse(board, chess.engine.Limit(nodes=20000), multipv=3)
            lines = [i['pv'][0] for i in infos if i.get('pv')]
            if not lines:
                move = rng.choice(legal)
            elif rng.random() < wander:
                move = rng.choice(lines)
            else:
                move = lines[0]
        board.push(move)
        node = node.add_variation(move)
    game.headers['Result'] = board.result(claim_draw=True)
    return game


def main(argv: Sequence[str] | None = None) -> int:
    """Write --games self-play games to --out; return the exit code."""
    parser = argparse.ArgumentParser(prog='python -m delta_vision.selfplay', description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--games', type=int, default=120)
    parser.add_argument('--seed', type=int, default=16)
    parser.add_argument('--out', required=True)
    parser.add_argument('--engine', default=STOCKFISH)
    args = parser.parse_args(argv)
    rng = random.Random(args.seed)
    engine = chess.engine.SimpleEngine.popen_uci(args.engine, timeout=10.0)
    try:
        engine.configure({'Threads': 1, 'Hash': 16})
        with open(args.out, 'w', encoding='utf-8') as out:
            for i in range(args.games):
                game = play_game(engine, rng, i)
                print(game, file=out, end='\n\n')
                print(f'game {i + 1}/{args.games}: {game.headers["Result"]}, '
                      f'{game.end().ply()} plies', file=sys.stderr, flush=True)
    finally:
        engine.quit()
    return 0


if __name__ == '__main__':
    sys.exit(main())
