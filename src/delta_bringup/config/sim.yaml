# Parameters of the simulated graph (namespace /delta); `delta launch` passes the same.
/delta/sim_hardware:
  ros__parameters:
    arm_on_start: false
    surface_z: 0.55
    block_position: [0.05, 0.03]
/delta/impedance_controller:
  ros__parameters:
    # controller/state at 100 Hz: the generator's feedback and tracking statistics need no
    # more, and each Python subscriber costs about 0.2 core per 275 Hz on a 2-core machine.
    mode: projected
    kp: [400.0, 400.0, 400.0]
    kv: [40.0, 40.0, 40.0]
    board_z: 0.55
    state_decimation: 11
/delta/trajectory_generator:
  ros__parameters:
    # Points 5 ms apart: the controller interpolates them (quintic Hermite, C2), and the
    # messages stay small enough to convert without disturbing the 1.1 kHz loop.
    point_period: 0.005
    board_z: 0.55
