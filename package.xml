<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>modelerr_ros</name>
  <version>0.1.0</version>
  <description>Experimental estimation of modeling errors of linear models (Horak's method) and
    reachable measurement intervals for failure detection.</description>
  <maintainer email="modelerr-ros@example.com">modelerr_ros developers</maintainer>
  <license>Apache-2.0</license>

  <!-- the compiled sensitivity kernel (plain C; without a compiler the package runs the
       same recursions in NumPy) -->
  <build_depend>python3-dev</build_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- optional, no rosdep key: the JSBSim testbed (modelerr linearize jsbsim, modelerr
       simulate jsbsim) needs PyPI's jsbsim >= 1.3.3, pip install 'modelerr_ros[jsbsim]';
       everything else runs without it -->

  <test_depend>ament_copyright</test_depend>
  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
