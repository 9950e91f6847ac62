<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>delfly_hw_bridge</name>
  <version>0.1.0</version>
  <description>MAVLink 2 bridge between the learning graph and the DelFly autopilot and camera board (pymavlink), with the vehicle side of the link for an emulator.</description>
  <maintainer email="dev@delfly-ssl.invalid">delfly-ssl developers</maintainer>
  <license>MIT</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>delfly_ssl_msgs</exec_depend>
  <exec_depend>delfly_runtime</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-pymavlink</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>delfly_ssl_learner</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
