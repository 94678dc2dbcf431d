"""A stand-in UCI engine for the watchdog tests: it hangs or dies on its first searches.

Usage: fake_uci.py MODE STATE_FILE [FAILURES]. MODE hang: the first FAILURES (default 1)
`go` commands (counted across restarts in STATE_FILE) are never answered; die: the process
exits on them; ok: every search is answered. An answer is the first legal move (sorted
UCI, among `go searchmoves ...` if given) of the position set with `position`.
"""

import sys

import chess


def main() -> None:
    mode, state = sys.argv[1], sys.argv[2]
    failures = int(sys.argv[3]) if len(sys.argv) > 3 else 1
    board = chess.Board()
    for line in sys.stdin:
        words = line.split()
        if not words:
            continue
        cmd = words[0]
        if cmd == 'uci':
            print('id name fake-uci')
            for opt in ('Threads type spin default 1 min 1 max 512',
                        'Hash type spin default 16 min 1 max 33554432',
                        'Skill Level type spin default 20 min 0 max 20',
                        'Move Overhead type spin default 10 min 0 max 5000',
                        'UCI_LimitStrength type check default false',
                        'UCI_Elo type spin default 1350 min 1350 max 2850'):
                print(f'option name {opt}')
            print('uciok', flush=True)
        elif cmd == 'isready':
            print('readyok', flush=True)
        elif cmd == 'position':
            if words[1] == 'startpos':
                board = chess.Board()
                rest = words[2:]
            else:
                board = chess.Board(' '.join(words[2:8]))
                rest = words[8:]
            if rest and rest[0] == 'moves':
                for uci in rest[1:]:
                    board.push_uci(uci)
        elif cmd == 'go':
            try:
                with open(state) as fh:
                    seen = int(fh.read() or 0)
            except FileNotFoundError:
                seen = 0
            with open(state, 'w') as fh:
                fh.write(str(seen + 1))
            if mode != 'ok' and seen < failures:
                if mode == 'die':
                    sys.exit(3)
                continue          # hang: never answer this search
            allowed = words[words.index('searchmoves') + 1:] if 'searchmoves' in words else []
            move = sorted(m.uci() for m in board.legal_moves
                          if not allowed or m.uci() in allowed)[0]
            print(f'bestmove {move}', flush=True)
        elif cmd == 'quit':
            return


if __name__ == '__main__':
    main()
