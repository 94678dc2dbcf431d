<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>delta_runtime</name>
  <version>0.1.0</version>
  <description>The ROS plumbing shared by the delta robot nodes: QoS profiles and topic names, parameter declarations, the one main() of a node, shutdown on signals, the hot-path listener, and the loop's DDS path in C with the CDR layouts of its messages.</description>
  <maintainer email="maintainers@soft-touch-delta.org">Soft-touch delta maintainers</maintainer>
  <license>Apache-2.0</license>

  <build_depend>rcl</build_depend>
  <depend>rclpy</depend>
  <depend>rcl_interfaces</depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
