# A rigid object of the simulated world (pose in delta_base, z down).

uint8 KIND_BOX = 0       # e.g. a wooden Jenga block; size = (x, y, z) edge lengths
uint8 KIND_CYLINDER = 1  # e.g. a chess piece; size = (diameter, diameter, height)

uint8 COLOR_NONE = 0
uint8 COLOR_WHITE = 1
uint8 COLOR_BLACK = 2

string name
uint8 kind
geometry_msgs/Point position   # centre of the object, m
geometry_msgs/Vector3 size     # m (a lying cylinder keeps its standing size)
float64 mass                   # kg
bool held                      # gripped by both pads (resting on the surface or carried)
string piece_type              # 'pawn' ... 'king' for a chess piece, '' otherwise
uint8 color                    # COLOR_*: a chess piece's side, COLOR_NONE otherwise
bool lying                     # knocked over: lies on its side on the surface
geometry_msgs/Vector3 axis     # unit vector along the piece's axis, base to top ((0,0,-1) standing: z is down)
