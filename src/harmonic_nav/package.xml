<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>harmonic_nav</name>
  <version>0.1.0</version>
  <description>Runner (no launch files), the hnav command line and the headless trainer.</description>
  <maintainer email="dev@harmonic-nav.invalid">harmonic_nav developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>hnav_ros</exec_depend>
  <exec_depend>harmonic_field</exec_depend>
  <exec_depend>robot_sim</exec_depend>
  <exec_depend>mixing_policy</exec_depend>
  <test_depend>python3-pytest</test_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
