cmake_minimum_required(VERSION 3.8)
project(delta_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(action_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/HardwareState.msg"
  "msg/HardwareCommand.msg"
  "msg/ImpedanceGains.msg"
  "msg/GainSchedule.msg"
  "msg/GripperCommand.msg"
  "msg/TrajectoryPoint.msg"
  "msg/TaskTrajectory.msg"
  "msg/ControllerState.msg"
  "msg/PathWaypoint.msg"
  "msg/WorldObject.msg"
  "msg/WorldState.msg"
  "msg/BoardObservation.msg"
  "msg/ChessMove.msg"
  "msg/ChessStatus.msg"
  "srv/SetMode.srv"
  "srv/SetObject.srv"
  "srv/SetHumanFinger.srv"
  "srv/ChessNewGame.srv"
  "srv/ChessTypedMove.srv"
  "action/ExecutePath.action"
  DEPENDENCIES builtin_interfaces geometry_msgs action_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
