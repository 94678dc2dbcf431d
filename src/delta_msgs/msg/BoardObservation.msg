# What the board reader sees after a move (one per processed frame).
builtin_interfaces/Time stamp   # the image's stamp
string fen_before               # the position the reading was made against
string status                   # ok | ambiguous | no_change | illegal | board_disagrees | no_board | occluded | unstable
bool accepted                   # enough consecutive frames agreed: the move may be applied
string move_uci                 # the move read ('' unless status is ok)
float64 confidence              # 0..1, the best move's margin over the next
string[] alternatives           # next-best moves (UCI), best first
float64[] alternative_scores
uint32 frames_agreeing
string squares                  # 64 chars a1,b1..h8: '.' empty, 'w' white, 'b' black, '?' unreadable
string reason                   # why, in words
