<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>ipin_loc_nodes</name>
  <version>0.1.0</version>
  <description>ipin-loc: smartphone indoor localization as a ROS 2 node graph (deep PDR, WiFi VAE, Kalman fusion, map-free projection).</description>
  <maintainer email="dev@ipin-loc.invalid">ipin-loc developers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS packages the nodes import at run time -->
  <exec_depend>ipin_loc_msgs_py</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <!-- optional: /tf is published live only where tf2_msgs is importable (no PyPI wheel) -->
  <exec_depend>tf2_msgs</exec_depend>
  <!-- Python libraries (rosdep keys; requirements.txt pins the versions pip installs) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-filterpy</exec_depend>
  <exec_depend>python3-mcap</exec_depend>
  <exec_depend>python3-rosbags</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-requests</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
