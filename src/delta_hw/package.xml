<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>delta_hw</name>
  <version>0.1.0</version>
  <description>Hardware side of the delta robot: the servo-board bridge (UDP), the simulated robot world and the servo-board server emulator.</description>
  <maintainer email="maintainers@soft-touch-delta.org">Soft-touch delta maintainers</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>delta_msgs</depend>
  <depend>delta_control</depend>
  <depend>delta_runtime</depend>
  <depend>builtin_interfaces</depend>
  <depend>std_srvs</depend>
  <depend>diagnostic_msgs</depend>
  <exec_depend>delta_chess</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
