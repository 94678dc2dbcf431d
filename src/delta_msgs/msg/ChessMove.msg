# One move of the game as it was made (published on /chess/move, reliable).
# Times are hardware time (the robot's stamps), s.

uint32 ply                      # 1 for White's first move of the game
string san                      # on the position before the move (Nf3, O-O, exd8=Q+)
string uci                      # e2e4, e7e8q, e1g1
string side                     # white | black: who moved
bool by_robot                   # the robot made it (false: its opponent)
string kind                     # quiet | capture | castling | en_passant | promotion
float64 think_time              # the robot's engine search (0: a scripted move, or the opponent's)
float64 execution_time          # from the chosen move until the robot was home (0: the opponent's)
float64 clock_time              # how long the mover's clock ran for this move
float64 white_clock             # left on White's clock after the move, increment added
float64 black_clock             # left on Black's clock after the move
string fen_after                # the position after the move
builtin_interfaces/Time stamp   # hardware time of the clock press that ended the move
uint32 grasp_retries            # grasps the robot tried again from above to make it
