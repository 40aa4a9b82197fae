<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>axbycz_calib</name>
  <version>0.1.0</version>
  <description>Simultaneous hand-eye, tool-flange and robot-robot calibration (AXB = YCZ, Wu et al. 2016) for two-robot comanipulation: live node, service trigger and offline MCAP replay.</description>
  <maintainer email="maintainers@axbycz-calib.invalid">axbycz_calib maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <!-- ~/samples_markers -->
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- The launch files (launch/*.launch.py) -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ros2launch</exec_depend>
  <!-- rosbags: the bag reader and writer, within the minor release tested -->
  <exec_depend version_gte="0.11.9" version_lt="0.12">python3-rosbags-pip</exec_depend>
  <!-- The packages below have no rosdep key: pip installs them from setup.py's
       install_requires (docs/ROS.md: on Ubuntu 24.04 into a venv, PEP 668), exactly these:
       pip (no rosdep key): apsw mcap lz4 backports.zstd;python_version<"3.14"
  -->

  <!-- What `colcon test` runs (pytest on test/) imports -->
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-opencv</test_depend>
  <test_depend>python3-matplotlib</test_depend>
  <!-- test, pip (no rosdep key): mcap-ros2-support -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
