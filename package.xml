<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rocket_ads</name>
  <version>0.1.0</version>
  <description>
    Attitude reconstruction and in-flight sensor calibration for spinning sounding rockets:
    a 29-state multiplicative EKF with RTS smoother over rate gyros, a three-axis magnetometer
    and a one-axis sun sensor; simulator, bag player, estimator and smoother nodes.
  </description>
  <maintainer email="rocket-ads@example.org">rocket_ads developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <!-- Not packaged by Ubuntu: install with pip (see README). -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-ppigrf-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-astropy</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
