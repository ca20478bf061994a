<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>valve_emulators</name>
  <version>0.1.0</version>
  <description>Real-time hardware-in-the-loop emulators of fluid-power valves (foot brake valve, electro-hydraulic poppet valve, nozzle-flapper servo valve, electropneumatic engine-valve actuator) as ROS 2 nodes and over CAN.</description>
  <maintainer email="dev@valve-emulators.invalid">valve_emulators developers</maintainer>
  <license>Apache-2.0</license>

  <!-- one key per import of the package (test/test_dependencies.py checks them); docs/dependencies.md -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-can</exec_depend>
  <exec_depend>python3-cantools</exec_depend>
  <exec_depend>python3-crccheck-pip</exec_depend>
  <exec_depend>python3-orjson</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>can-utils</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
