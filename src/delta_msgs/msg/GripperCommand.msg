# Finger command for the impedance controller, which drives the gripper's velocity input
# (the gripper is velocity-controlled through a high-ratio drive, paper section 3).
# Published on /delta/gripper/command.

uint8 STOP = 0    # finger velocity 0
uint8 OPEN = 1    # move to the width `target` at `speed`, then stop: opening, or closing when
                  # the fingers are wider than it (by more than 0.2 mm)
uint8 CLOSE = 2   # close at `speed` and keep commanding it: on contact the fingers press with
                  # the drive's force kv4 * speed (the paper's final contact force)

uint8 mode
float64 target    # finger separation for OPEN, m
float64 speed     # finger separation speed, m/s, > 0
