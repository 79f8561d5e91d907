<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>canfield_ros</name>
  <version>0.1.0</version>
  <description>
    Pointing control for the Canfield joint (3-DOF parallel orientation mechanism):
    closed-form kinematics core, controller node, CANopen CiA 402 drive bridge,
    fault monitor with reduced-workspace republishing, and a CAN drive simulator.
  </description>
  <maintainer email="maintainers@canfield-ros.invalid">canfield_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_python</buildtool_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <!-- the CAN bridge is a lifecycle node; the launch file uses launch_ros's LifecycleNode -->
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-can</exec_depend>
  <!-- EDS/DCF import and the SDO client: PyPI canopen (python3-canopen where packaged) -->
  <exec_depend>python3-canopen</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
