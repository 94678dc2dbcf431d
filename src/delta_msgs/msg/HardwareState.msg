# One servo-board sample: the control loop's only clock (1.1 kHz, one per 0.88 ms interrupt).
# Published by sim_hardware and hardware_bridge alike on /delta/hardware/state.
# Joint angles follow the paper: y = (q11, q21, q31), the three servo (proximal) angles.

# status bit flags
uint32 STATUS_ARMED = 1        # drive torque enabled
uint32 STATUS_ESTOP = 2        # e-stop latched (needs reset)
uint32 STATUS_SAFE_STATE = 4   # no command applied: the drives stop and hold (servo lock),
                               # then the holding brakes once disarmed or e-stopped
uint32 STATUS_FAULT = 8        # plant fault (e.g. workspace/singularity stop); see the log
uint32 STATUS_CLAMPED = 16     # the applied command was clamped to the servo peak torque
uint32 STATUS_STALE = 32       # no fresh command: the watchdog fired
uint32 STATUS_BAD_COMMAND = 64 # the newest command had a non-finite value
uint32 STATUS_SIMULATED = 128  # produced by the simulator, not by the robot
uint32 STATUS_BRAKED = 256     # the servos' holding brakes hold (after a stop, or disarmed)

uint64 seq                        # sample number k, +1 per interrupt
builtin_interfaces/Time stamp     # hardware time of the sample (simulated time in simulation)
float64[3] servo_angle            # y, rad (servo 1 drives arm 1 along +y of delta_base)
float64[3] servo_velocity         # dy/dt, rad/s
float64[3] servo_torque           # torque applied by the servos during the last sample, N m
float64 finger_position           # finger separation (gripper opening), m
float64 finger_velocity           # d(finger_position)/dt, m/s, positive opening
float64[2] tactile_force          # sensed contact force on finger 1 (at -x) and finger 2 (at +x), N, >= 0 pressing
uint32 status                     # STATUS_* bit flags
uint32 missed_commands            # commands that had not arrived by the next sample, since start
