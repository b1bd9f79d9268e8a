<?xml version="1.0"?>
<!-- A five-axis arm with a two-finger gripper, written for pinnbot's tests: no code names it.
     A vertical base joint, shoulder, elbow and wrist pitch, wrist roll, then the hand; tool0 is a
     fixed frame 0.1 m out along the hand's z. The fingers slide off the chain (the second a
     <mimic> of the first): the tree has three leaves (tool0, finger_left, finger_right), so the tip
     must be named. The left finger stops 5 mm open (its lower limit), the right one has no such stop:
     held as it mimics, it stays 5 mm open too. Primitive visuals and collisions only; every link has an <inertial>. Reach
     from the shoulder to tool0, stretched: 0.28 + 0.22 + 0.05 + 0.1 = 0.65 m. -->
<robot name="five_axis_gripper_arm">
  <link name="base_link">
    <inertial><origin xyz="0 0 0.04"/><mass value="3.0"/><inertia ixx="0.0043" ixy="0" ixz="0" iyy="0.0043" iyz="0" izz="0.0054"/></inertial>
    <visual><origin xyz="0 0 0.04"/><geometry><cylinder radius="0.06" length="0.08"/></geometry></visual>
    <collision><origin xyz="0 0 0.04"/><geometry><cylinder radius="0.06" length="0.08"/></geometry></collision>
  </link>
  <joint name="base_yaw" type="revolute">
    <parent link="base_link"/>
    <child link="turret"/>
    <origin xyz="0 0 0.08" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.1416" upper="3.1416" effort="80" velocity="2.0"/>
  </joint>
  <link name="turret">
    <inertial><origin xyz="0 0 0.04"/><mass value="2.0"/><inertia ixx="0.0023" ixy="0" ixz="0" iyy="0.0023" iyz="0" izz="0.0025"/></inertial>
    <visual><origin xyz="0 0 0.04"/><geometry><cylinder radius="0.05" length="0.08"/></geometry></visual>
    <collision><origin xyz="0 0 0.04"/><geometry><cylinder radius="0.05" length="0.08"/></geometry></collision>
  </link>
  <joint name="shoulder_pitch" type="revolute">
    <parent link="turret"/>
    <child link="upper_arm"/>
    <origin xyz="0 0 0.08" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.0" upper="2.0" effort="80" velocity="2.0"/>
  </joint>
  <link name="upper_arm">
    <inertial><origin xyz="0 0 0.14"/><mass value="1.5"/><inertia ixx="0.0105" ixy="0" ixz="0" iyy="0.0105" iyz="0" izz="0.0012"/></inertial>
    <visual><origin xyz="0 0 0.14"/><geometry><box size="0.05 0.05 0.28"/></geometry></visual>
    <collision><origin xyz="0 0 0.14"/><geometry><box size="0.05 0.05 0.28"/></geometry></collision>
  </link>
  <joint name="elbow_pitch" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0 0 0.28" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.6" upper="2.6" effort="40" velocity="2.5"/>
  </joint>
  <link name="forearm">
    <inertial><origin xyz="0 0 0.11"/><mass value="1.0"/><inertia ixx="0.0042" ixy="0" ixz="0" iyy="0.0042" iyz="0" izz="0.0004"/></inertial>
    <visual><origin xyz="0 0 0.11"/><geometry><cylinder radius="0.025" length="0.22"/></geometry></visual>
    <collision><origin xyz="0 0 0.11"/><geometry><cylinder radius="0.025" length="0.22"/></geometry></collision>
  </link>
  <joint name="wrist_pitch" type="revolute">
    <parent link="forearm"/>
    <child link="wrist"/>
    <origin xyz="0 0 0.22" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.2" upper="2.2" effort="15" velocity="3.0"/>
  </joint>
  <link name="wrist">
    <inertial><origin xyz="0 0 0.025"/><mass value="0.4"/><inertia ixx="0.00015" ixy="0" ixz="0" iyy="0.00015" iyz="0" izz="0.0001"/></inertial>
    <visual><origin xyz="0 0 0.025"/><geometry><cylinder radius="0.022" length="0.05"/></geometry></visual>
    <collision><origin xyz="0 0 0.025"/><geometry><cylinder radius="0.022" length="0.05"/></geometry></collision>
  </link>
  <joint name="wrist_roll" type="revolute">
    <parent link="wrist"/>
    <child link="hand"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.1416" upper="3.1416" effort="10" velocity="3.0"/>
  </joint>
  <link name="hand">
    <inertial><origin xyz="0 0 0.015"/><mass value="0.3"/><inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.00004" iyz="0" izz="0.0001"/></inertial>
    <visual><origin xyz="0 0 0.015"/><geometry><box size="0.03 0.1 0.03"/></geometry></visual>
    <collision><origin xyz="0 0 0.015"/><geometry><box size="0.03 0.1 0.03"/></geometry></collision>
  </link>
  <joint name="tool0_joint" type="fixed">
    <parent link="hand"/>
    <child link="tool0"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
  </joint>
  <link name="tool0">
    <inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1e-7" ixy="0" ixz="0" iyy="1e-7" iyz="0" izz="1e-7"/></inertial>
  </link>
  <joint name="finger_left_joint" type="prismatic">
    <parent link="hand"/>
    <child link="finger_left"/>
    <origin xyz="0 0.01 0.03" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.005" upper="0.035" effort="20" velocity="0.2"/>
  </joint>
  <link name="finger_left">
    <inertial><origin xyz="0 0.005 0.025"/><mass value="0.05"/><inertia ixx="0.00001" ixy="0" ixz="0" iyy="0.00001" iyz="0" izz="0.000002"/></inertial>
    <visual><origin xyz="0 0.005 0.025"/><geometry><box size="0.02 0.01 0.05"/></geometry></visual>
    <collision><origin xyz="0 0.005 0.025"/><geometry><box size="0.02 0.01 0.05"/></geometry></collision>
  </link>
  <joint name="finger_right_joint" type="prismatic">
    <parent link="hand"/>
    <child link="finger_right"/>
    <origin xyz="0 -0.01 0.03" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0.0" upper="0.035" effort="20" velocity="0.2"/>
    <mimic joint="finger_left_joint" multiplier="1" offset="0"/>
  </joint>
  <link name="finger_right">
    <inertial><origin xyz="0 -0.005 0.025"/><mass value="0.05"/><inertia ixx="0.00001" ixy="0" ixz="0" iyy="0.00001" iyz="0" izz="0.000002"/></inertial>
    <visual><origin xyz="0 -0.005 0.025"/><geometry><box size="0.02 0.01 0.05"/></geometry></visual>
    <collision><origin xyz="0 -0.005 0.025"/><geometry><box size="0.02 0.01 0.05"/></geometry></collision>
  </link>
</robot>
