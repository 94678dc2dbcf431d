"""The bits of delta_msgs/HardwareState.status and HardwareCommand.flags, ROS-free.

One source for every module that reads or writes these words without the generated
message classes: the compiled loop (native_loop), the servo boards' safety decision
(delta_hw.safety, re-exported by plant and the protocol). The values are those of the
.msg files (delta_hw's test_safety checks them against delta_msgs).
"""

# HardwareState.status
STATUS_ARMED = 1
STATUS_ESTOP = 2
STATUS_SAFE_STATE = 4
STATUS_FAULT = 8
STATUS_CLAMPED = 16
STATUS_STALE = 32
STATUS_BAD_COMMAND = 64
STATUS_SIMULATED = 128
STATUS_BRAKED = 256

# HardwareCommand.flags
FLAG_REQUEST_SAFE_STATE = 1
