<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>delta_bringup</name>
  <version>0.1.0</version>
  <description>The delta command (start nodes, send gains, record/replay/inspect MCAP bags), parameter files and launch files of the soft-touch delta robot.</description>
  <maintainer email="maintainers@soft-touch-delta.org">Soft-touch delta maintainers</maintainer>
  <license>Apache-2.0</license>

  <depend>rclpy</depend>
  <depend>delta_msgs</depend>
  <depend>delta_control</depend>
  <depend>delta_runtime</depend>
  <exec_depend>delta_chess</exec_depend>
  <depend>delta_hw</depend>
  <exec_depend>delta_vision</exec_depend>
  <depend>ament_index_python</depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
