<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>soft_arm</name>
  <version>0.1.0</version>
  <description>The soft-arm command line: the in-process closed loop, metrics and figures, the launcher of the distributed system, reports from recorded bags and the wire-contract conformance check.</description>
  <maintainer email="soft-arm@example.org">soft-arm developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>arm_interface</exec_depend>
  <exec_depend>cosserat_sim</exec_depend>
  <exec_depend>segment_controller</exec_depend>
  <exec_depend>reference_gen</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
