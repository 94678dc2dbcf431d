"""The ROS plumbing every node of the project shares, and nothing of the robot's math.

What belongs here: topic names and QoS profiles (topics), parameter declarations with
descriptors and ranges (ros_params), the one main() of a node (node_main) and its stop on
signals (shutdown), the hot-path subscription listener (hot_path), and the loop's DDS path
in C with the CDR layouts of its two messages (rt, csrc/delta_rt.c). Kinematics, dynamics,
the control law and the controller node stay in delta_control.
"""
