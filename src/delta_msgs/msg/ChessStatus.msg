# The game now (published on /chess/status on every change and once a second; transient
# local, so a late subscriber gets the latest). Clocks in s of hardware time.

builtin_interfaces/Time stamp   # hardware time of this status
string state         # idle | starting (the robot gets ready; no clock yet) | opponent_to_move |
                     # reading | thinking | executing | paused | stopped (the ply limit: nobody
                     # moves, the clocks stopped; the game is not over) | over
string reason        # what it waits for (opponent_to_move, reading), what went wrong (paused),
                     # how it ended (over)
string fen           # the position
string turn          # white | black: who is to move
string robot_color   # white | black | both (self-play)
string move_source   # vision | typed | world: how the opponent's moves are learnt
float64 white_clock  # left on White's clock now (counting down while it runs)
float64 black_clock
string clock_running # white | black, '' while stopped
string time_control  # base+increment in s, e.g. 180+2
uint32 ply           # moves made so far
string last_move_san
string last_move_uci
string result        # * (going on) | 1-0 | 0-1 | 1/2-1/2
string termination   # '' | checkmate | stalemate | threefold_repetition | fivefold_repetition |
                     # fifty_moves | seventy_five_moves | insufficient_material | time_forfeit |
                     # resignation
string ledger        # the graveyard and reserve slots that hold a piece: 'rQ:Q rq:q g0:p ...'
int32 engine_pid     # the engine's process id (0: none running)
string pgn_file      # where the game's PGN is written
