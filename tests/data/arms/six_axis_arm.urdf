<?xml version="1.0"?>
<!-- A six-axis industrial arm with UR5-like geometry (shoulder offset, two long links, three
     wrist joints), written for pinnbot's tests: no code names it. Its meshes are referenced but
     not shipped, so the simulator draws every link from primitives. Two leaves (ee_link, tool0):
     the tip must be named. -->
<robot name="six_axis_arm">
  <link name="world"/>
  <joint name="world_joint" type="fixed">
    <parent link="world"/>
    <child link="base_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="base_link">
    <visual><geometry><mesh filename="package://six_axis_description/meshes/base.dae"/></geometry></visual>
    <collision><geometry><mesh filename="package://six_axis_description/meshes/base.stl"/></geometry></collision>
    <inertial><mass value="4.0"/><origin xyz="0 0 0"/><inertia ixx="0.00443" ixy="0" ixz="0" iyy="0.00443" iyz="0" izz="0.0072"/></inertial>
  </link>
  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link"/>
    <child link="shoulder_link"/>
    <origin xyz="0 0 0.089159" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="150" velocity="3.15"/>
  </joint>
  <link name="shoulder_link">
    <visual><geometry><mesh filename="package://six_axis_description/meshes/shoulder.dae"/></geometry></visual>
    <collision><geometry><mesh filename="package://six_axis_description/meshes/shoulder.stl"/></geometry></collision>
    <inertial><mass value="3.7"/><origin xyz="0 0 0"/><inertia ixx="0.0103" ixy="0" ixz="0" iyy="0.0103" iyz="0" izz="0.00666"/></inertial>
  </link>
  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <origin xyz="0 0.13585 0" rpy="0 1.570796325 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.2832" upper="6.2832" effort="150" velocity="3.15"/>
  </joint>
  <link name="upper_arm_link">
    <visual><geometry><mesh filename="package://six_axis_description/meshes/upperarm.dae"/></geometry></visual>
    <collision><geometry><mesh filename="package://six_axis_description/meshes/upperarm.stl"/></geometry></collision>
    <inertial><mass value="8.393"/><origin xyz="0 0 0.28"/><inertia ixx="0.2269" ixy="0" ixz="0" iyy="0.2269" iyz="0" izz="0.0151"/></inertial>
  </link>
  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <origin xyz="0 -0.1197 0.425" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.1416" upper="3.1416" effort="150" velocity="3.15"/>
  </joint>
  <link name="forearm_link">
    <visual><geometry><mesh filename="package://six_axis_description/meshes/forearm.dae"/></geometry></visual>
    <collision><geometry><mesh filename="package://six_axis_description/meshes/forearm.stl"/></geometry></collision>
    <inertial><mass value="2.275"/><origin xyz="0 0 0.25"/><inertia ixx="0.0494" ixy="0" ixz="0" iyy="0.0494" iyz="0" izz="0.004095"/></inertial>
  </link>
  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <origin xyz="0 0 0.39225" rpy="0 1.570796325 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.2832" upper="6.2832" effort="28" velocity="3.2"/>
  </joint>
  <link name="wrist_1_link">
    <visual><geometry><mesh filename="package://six_axis_description/meshes/wrist1.dae"/></geometry></visual>
    <collision><geometry><mesh filename="package://six_axis_description/meshes/wrist1.stl"/></geometry></collision>
    <inertial><mass value="1.219"/><origin xyz="0 0 0"/><inertia ixx="0.00256" ixy="0" ixz="0" iyy="0.00256" iyz="0" izz="0.00219"/></inertial>
  </link>
  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <origin xyz="0 0.093 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.2832" upper="6.2832" effort="28" velocity="3.2"/>
  </joint>
  <link name="wrist_2_link">
    <visual><geometry><mesh filename="package://six_axis_description/meshes/wrist2.dae"/></geometry></visual>
    <collision><geometry><mesh filename="package://six_axis_description/meshes/wrist2.stl"/></geometry></collision>
    <inertial><mass value="1.219"/><origin xyz="0 0 0"/><inertia ixx="0.00256" ixy="0" ixz="0" iyy="0.00256" iyz="0" izz="0.00219"/></inertial>
  </link>
  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <origin xyz="0 0 0.09465" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-6.2832" upper="6.2832" effort="28" velocity="3.2"/>
  </joint>
  <link name="wrist_3_link">
    <visual><geometry><mesh filename="package://six_axis_description/meshes/wrist3.dae"/></geometry></visual>
    <collision><geometry><mesh filename="package://six_axis_description/meshes/wrist3.stl"/></geometry></collision>
    <inertial><mass value="0.1879"/><origin xyz="0 0 0"/><inertia ixx="0.0000845" ixy="0" ixz="0" iyy="0.0000845" iyz="0" izz="0.000132"/></inertial>
  </link>
  <joint name="ee_fixed_joint" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="ee_link"/>
    <origin xyz="0 0.0823 0" rpy="0 0 1.570796325"/>
  </joint>
  <link name="ee_link"/>
  <joint name="wrist_3_link-tool0_fixed_joint" type="fixed">
    <parent link="wrist_3_link"/>
    <child link="tool0"/>
    <origin xyz="0 0.0823 0" rpy="-1.570796325 0 0"/>
  </joint>
  <link name="tool0"/>
</robot>
