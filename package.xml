<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>lagrange_dynamics</name>
  <version>0.1.0</version>
  <description>
    Lagrangian inverse-dynamics feedforward for a dual-arm 6-DOF master device: a numpy
    dynamics library, an rclpy node publishing torque commands, MCAP torque logs and offline replay.
  </description>
  <maintainer email="dev@lagrange-dynamics.invalid">lagrange_dynamics developers</maintainer>
  <license>Apache-2.0</license>

  <!-- the compiled dynamics kernel (dynamics/_rnea.c), built by setup.py where a C compiler is -->
  <build_depend>python3-dev</build_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>urdfdom_py</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-foxglove-sdk-pip</exec_depend>
  <!-- The Python mcap library has no rosdep key (rosdistro's python.yaml, checked 2026-12):
       pip install mcap, as setup.py's install_requires does. Only recording and replay need it. -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>pinocchio</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
