<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>reference_gen</name>
  <version>0.1.0</version>
  <description>Reference strain scenarios of the soft-arm paper (bending, torsion, shear, extension) as pure functions of time and arc length, and the ROS 2 node that publishes them ahead of time.</description>
  <maintainer email="soft-arm@example.org">soft-arm developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>arm_interface</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
