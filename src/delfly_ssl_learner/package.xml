<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>delfly_ssl_learner</name>
  <version>0.1.0</version>
  <description>Self-supervised monocular distance learning: texton histograms, retrograde labels, k-NN and Widrow-Hoff learners (a ROS-free core) and the histogram, proximity, learner and avoidance nodes.</description>
  <maintainer email="dev@delfly-ssl.invalid">delfly-ssl developers</maintainer>
  <license>MIT</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>delfly_ssl_msgs</exec_depend>
  <exec_depend>delfly_runtime</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
