<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>delta_vision</name>
  <version>0.1.0</version>
  <description>Board reading for the delta robot: RealSense and simulated cameras, OpenCV board reader.</description>
  <maintainer email="maintainers@soft-touch-delta.org">Soft-touch delta maintainers</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>delta_msgs</depend>
  <depend>sensor_msgs</depend>
  <depend>std_msgs</depend>
  <exec_depend>delta_chess</exec_depend>
  <exec_depend>delta_control</exec_depend>
  <exec_depend>delta_runtime</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-chess-pip</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
