<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>delfly_bringup</name>
  <version>0.1.0</version>
  <description>Bringup of delfly-ssl: the graphs and their launcher, the delfly command, the live view, the closed-loop simulated flight (the main job) and the experiments that compare and tune learners on recorded flights.</description>
  <maintainer email="dev@delfly-ssl.invalid">delfly-ssl developers</maintainer>
  <license>MIT</license>

  <exec_depend>delfly_ssl_msgs</exec_depend>
  <exec_depend>delfly_runtime</exec_depend>
  <exec_depend>delfly_ssl_learner</exec_depend>
  <exec_depend>delfly_sim_bridge</exec_depend>
  <exec_depend>delfly_hw_bridge</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>python3-argcomplete</exec_depend>
  <exec_depend>python3-dask</exec_depend>
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-sklearn</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-zstandard</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
