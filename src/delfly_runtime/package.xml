<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>delfly_runtime</name>
  <version>0.1.0</version>
  <description>The node runtime every delfly-ssl node uses: the process entry point, the fault-isolating executor, parameter tables, diagnostics, named QoS profiles and counted rejections.</description>
  <maintainer email="dev@delfly-ssl.invalid">delfly-ssl developers</maintainer>
  <license>MIT</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
