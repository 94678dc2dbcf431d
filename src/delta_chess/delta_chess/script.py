"""A scripted game: moves given as UCI words or as PGN, followed while the game follows them."""

from __future__ import annotations

import io
from pathlib import Path
import re
from typing import Optional

import chess
import chess.pgn

__all__ = ['SPECIAL_MOVES_GAME', 'Script', 'ScriptError']

SPECIAL_MOVES_GAME = (
    'e2e4 a7a6 e4e5 d7d5 e5d6 g8f6 g1f3 g7g6 f1e2 f8g7 e1g1 e8g8 d6c7 d8d7 c7b8q a8b8 '
    'd2d4 b7b5 c2c3 c8b7 b1d2 f8c8 f1e1 e7e6 h2h3 h7h6 a2a3 g8h7 e2d3 h7g8 d1e2 g8h7 b2b4')
"""A game of 33 plies in which White takes en passant (3. exd6), castles (6. O-O),
captures (7. dxc7) and promotes with a capture (8. cxb8=Q, which Black takes back); it
ends on White's move. The chess graph test and `delta bench --only chess` play it with the
robot as White."""


class ScriptError(ValueError):
    """A script that is not a legal sequence of moves; says which move and why."""


_PGN_HINT = re.compile(r'^\s*\[|\d+\.')


class Script:
    """A legal sequence of moves from a starting position."""

    def __init__(self, moves: list[chess.Move], start_fen: str = chess.STARTING_FEN) -> None:
        """Keep the moves (checked legal from start_fen: ScriptError naming the first bad one)."""
        board = chess.Board(start_fen)
        for i, move in enumerate(moves):
            if move not in board.legal_moves:
                raise ScriptError(f'script move {i + 1} ({move.uci()}) is illegal in '
                                  f'{board.fen()}')
            board.push(move)
        self.moves = list(moves)
        self.start_fen = board.root().fen()

    @classmethod
    def parse(cls, text: str, start_fen: Optional[str] = None) -> Script:
        """Parse UCI words ('e2e4 e7e5 ...') or a PGN game (its FEN header, if any, starts it)."""
        if _PGN_HINT.search(text):
            game = chess.pgn.read_game(io.StringIO(text))
            if game is None:
                raise ScriptError('the script is neither UCI moves nor a PGN game')
            if game.errors:
                raise ScriptError(f'the PGN script has errors: {game.errors[0]}')
            fen = game.headers.get('FEN', start_fen or chess.STARTING_FEN)
            return cls(list(game.mainline_moves()), fen)
        moves = []
        for i, word in enumerate(text.split()):
            try:
                moves.append(chess.Move.from_uci(word))
            except ValueError:
                raise ScriptError(f'script move {i + 1} ({word!r}) is not a UCI move') from None
        return cls(moves, start_fen or chess.STARTING_FEN)

    @classmethod
    def load(cls, path: str, start_fen: Optional[str] = None) -> Script:
        """Read a script file (UCI words or PGN)."""
        try:
            text = Path(path).read_text()
        except OSError as exc:
            raise ScriptError(f'cannot read the script {path}: {exc}') from None
        return cls.parse(text, start_fen)

    def next_move(self, board: chess.Board) -> Optional[chess.Move]:
        """Return the script's next move if the game so far is the script's beginning."""
        if board.root().fen() != self.start_fen:
            return None
        played = board.move_stack
        n = len(played)
        if n >= len(self.moves) or played != self.moves[:n]:
            return None
        return self.moves[n]

    def move_for_fen(self, fen: str, start: int = 0) -> Optional[tuple[int, chess.Move]]:
        """Return (index, move) of the first script move from `start` on played from `fen`.

        For a game known only by its position (the FEN on /chess/board); None when no
        script move is played from it.
        """
        board = chess.Board(self.start_fen)
        for i, move in enumerate(self.moves):
            if i >= start and board.fen() == fen:
                return i, move
            board.push(move)
        return None

    def __len__(self) -> int:
        return len(self.moves)

    def uci(self) -> str:
        """Return the moves as UCI words."""
        return ' '.join(m.uci() for m in self.moves)
