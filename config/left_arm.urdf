<?xml version="1.0"?>
<!-- The master device's left arm (config/master_arm.yaml) as written by lagrange-urdf: one chain, world to left_tool, a URDF model to try the demo, replay and the nodes with. -->
<robot name="master_arm_left">
  <link name="world"/>
  <material name="lagrange_link"><color rgba="0.62 0.64 0.70 1"/></material>
  <material name="lagrange_joint"><color rgba="0.25 0.45 0.80 1"/></material>
  <material name="lagrange_handle"><color rgba="0.95 0.55 0.15 1"/></material>
  <link name="left_base"/>
  <joint name="left_base_joint" type="fixed">
    <origin xyz="0.0 0.3 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="world"/>
    <child link="left_base"/>
  </joint>
  <link name="left_link_1">
    <inertial>
      <origin xyz="-0.0 -0.0 -0.15" rpy="0 0 0"/>
      <mass value="10.0"/>
      <inertia ixx="0.02" ixy="0.0" ixz="0.0" iyy="0.01" iyz="0.0" izz="0.02"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.018000000000000002"/></geometry>
      <material name="lagrange_joint"/>
    </visual>
    <visual>
      <origin xyz="0.0 0.0 -0.009999999999999995" rpy="3.141592653589793 -0.0 0.0"/>
      <geometry><cylinder radius="0.012" length="0.01999999999999999"/></geometry>
      <material name="lagrange_link"/>
    </visual>
  </link>
  <joint name="left_joint_1" type="revolute">
    <origin xyz="0.0 0.0 0.0" rpy="0.0 -0.0 0.0"/>
    <parent link="left_base"/>
    <child link="left_link_1"/>
    <axis xyz="1.0 0.0 0.0"/>
    <limit effort="80.0" lower="-3.14159" upper="3.14159" velocity="10.0"/>
  </joint>
  <link name="left_link_2">
    <inertial>
      <origin xyz="-0.0 -0.0 -0.1" rpy="0 0 0"/>
      <mass value="5.0"/>
      <inertia ixx="0.05" ixy="0.0" ixz="0.0" iyy="0.07" iyz="0.0" izz="0.02"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.018000000000000002"/></geometry>
      <material name="lagrange_joint"/>
    </visual>
    <visual>
      <origin xyz="0.0 0.0 -0.05" rpy="3.141592653589793 -0.0 0.0"/>
      <geometry><cylinder radius="0.012" length="0.1"/></geometry>
      <material name="lagrange_link"/>
    </visual>
  </link>
  <joint name="left_joint_2" type="revolute">
    <origin xyz="0.0 0.0 -0.01999999999999999" rpy="0.0 -0.0 0.0"/>
    <parent link="left_link_1"/>
    <child link="left_link_2"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit effort="60.0" lower="-3.14159" upper="3.14159" velocity="10.0"/>
  </joint>
  <link name="left_link_3">
    <inertial>
      <origin xyz="-0.12 -0.1 -0.0" rpy="0 0 0"/>
      <mass value="5.4"/>
      <inertia ixx="0.4" ixy="0.0" ixz="0.0" iyy="0.4" iyz="0.0" izz="0.011"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.018000000000000002"/></geometry>
      <material name="lagrange_joint"/>
    </visual>
    <visual>
      <origin xyz="-0.06 -0.045000000000000005 0.15" rpy="0.2914567944778671 -0.365879669450817 -0.05429357778404131"/>
      <geometry><cylinder radius="0.012" length="0.33541019662496846"/></geometry>
      <material name="lagrange_link"/>
    </visual>
  </link>
  <joint name="left_joint_3" type="prismatic">
    <origin xyz="0.0 0.0 -0.1" rpy="0.0 -0.0 0.0"/>
    <parent link="left_link_2"/>
    <child link="left_link_3"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit effort="200.0" lower="-0.5" upper="0.5" velocity="2.0"/>
  </joint>
  <link name="left_link_4">
    <inertial>
      <origin xyz="-0.0 -0.0 -0.0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.002" ixy="0.0" ixz="0.0" iyy="0.003" iyz="0.0" izz="0.001"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.018000000000000002"/></geometry>
      <material name="lagrange_joint"/>
    </visual>
  </link>
  <joint name="left_joint_4" type="revolute">
    <origin xyz="-0.12 -0.09000000000000001 0.3" rpy="0.0 -0.0 0.0"/>
    <parent link="left_link_3"/>
    <child link="left_link_4"/>
    <axis xyz="0.0 1.0 0.0"/>
    <limit effort="5.0" lower="-3.14159" upper="3.14159" velocity="10.0"/>
  </joint>
  <link name="left_link_5">
    <inertial>
      <origin xyz="-0.0 -0.0 -0.0" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.0006" ixy="0.0" ixz="0.0" iyy="0.0006" iyz="0.0" izz="0.0002"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.018000000000000002"/></geometry>
      <material name="lagrange_joint"/>
    </visual>
  </link>
  <joint name="left_joint_5" type="revolute">
    <origin xyz="0.0 0.0 0.0" rpy="0.0 -0.0 0.0"/>
    <parent link="left_link_4"/>
    <child link="left_link_5"/>
    <axis xyz="1.0 0.0 0.0"/>
    <limit effort="5.0" lower="-3.14159" upper="3.14159" velocity="10.0"/>
  </joint>
  <link name="left_link_6">
    <inertial>
      <origin xyz="-0.0 -0.0 -0.0" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.004" ixy="0.0" ixz="0.0" iyy="0.003" iyz="0.0" izz="0.0025"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.018000000000000002"/></geometry>
      <material name="lagrange_joint"/>
    </visual>
  </link>
  <joint name="left_joint_6" type="revolute">
    <origin xyz="0.0 0.0 0.0" rpy="0.0 -0.0 0.0"/>
    <parent link="left_link_5"/>
    <child link="left_link_6"/>
    <axis xyz="0.0 0.0 1.0"/>
    <limit effort="5.0" lower="-3.14159" upper="3.14159" velocity="10.0"/>
  </joint>
  <link name="left_tool">
    <visual>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><sphere radius="0.024"/></geometry>
      <material name="lagrange_handle"/>
    </visual>
  </link>
  <joint name="left_tool_joint" type="fixed">
    <origin xyz="0.0 0.0 0.0" rpy="0.0 0.0 0.0"/>
    <parent link="left_link_6"/>
    <child link="left_tool"/>
  </joint>
</robot>
