# One waypoint of an ExecutePath goal, with the limits of the segment that ends here.
# Positions in delta_base (z down), m. A limit of 0 means "use the generator's default".
# blend_radius > 0: the path passes within that distance of the waypoint without stopping
# (leaving the straight lines to and from it only there); 0: come to rest here. A waypoint
# with a gripper action, the last one, and one before a waypoint with use_gains stop;
# GRIPPER_OPEN_PASSING is the one action that does not stop the path (see below).

uint8 GRIPPER_NONE = 0
uint8 GRIPPER_OPEN = 1                 # open (or close) to the width gripper_target, m
uint8 GRIPPER_CLOSE_UNTIL_CONTACT = 2  # close until both tactile sensors see contact
uint8 GRIPPER_WAIT = 3                 # hold the reference for gripper_duration
# Open (or close) to gripper_target as the reference passes this waypoint, without
# stopping or waiting: it must be done before the approach to the next waypoint with a
# gripper action starts (the generator waits at rest for it, or stops the path, if not).
# Refused at the last waypoint and while the pads hold what a close_until_contact
# grasped (letting go stops: GRIPPER_OPEN); never commanded while the pads feel contact.
uint8 GRIPPER_OPEN_PASSING = 4

geometry_msgs/Point position
float64 max_velocity      # m/s, 0: default
float64 max_acceleration  # m/s^2, 0: default
float64 max_jerk          # m/s^3, 0: default
uint8 gripper_action      # GRIPPER_*, done on arrival
float64 gripper_target    # finger separation for GRIPPER_OPEN, m
float64 gripper_duration  # s, for GRIPPER_WAIT (and the time-out of the other actions)
bool use_gains            # apply gains from this waypoint on
ImpedanceGains gains
float64 blend_radius      # m, 0: come to rest here
