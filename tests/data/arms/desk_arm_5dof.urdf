<?xml version="1.0"?>
<!-- A small five-joint desk arm, written for pinnbot's tests: no code names it. The kind of
     hobby arm whose camera sits at the fingertips: a base pan, shoulder, elbow and wrist pitch,
     a wrist roll about the gripper's axis, then a 7 cm gripper; `fingertip` (its z along the
     gripper) is the only leaf. Stretched it reaches 0.04 + 0.03 + 0.11 + 0.13 + 0.06 + 0.07 m from
     the base's axis; with its pitch limits it points the gripper straight down only a few
     centimetres above the table, so the loop views objects obliquely.
     The pan turns about a vertical axis 4 cm in front of the base's origin, its frame written
     upside down (rpy 3.14159, axis −z: a CAD export's rounding of π) and turned back by a fixed
     joint. Primitive visuals and collisions only; every link has an <inertial>. -->
<robot name="desk_arm_5dof">
  <link name="base_link">
    <inertial><origin xyz="0 0 0.03"/><mass value="0.5"/><inertia ixx="0.0004" ixy="0" ixz="0" iyy="0.0004" iyz="0" izz="0.0004"/></inertial>
    <visual><origin xyz="0.02 0 0.03"/><geometry><box size="0.1 0.08 0.06"/></geometry></visual>
    <collision><origin xyz="0.02 0 0.03"/><geometry><box size="0.1 0.08 0.06"/></geometry></collision>
  </link>
  <joint name="pan" type="revolute">
    <parent link="base_link"/>
    <child link="pan_flipped"/>
    <origin xyz="0.04 0 0.06" rpy="3.14159 0 0"/>
    <axis xyz="0 0 -1"/>
    <limit lower="-1.9" upper="1.9" effort="3" velocity="4.0"/>
  </joint>
  <link name="pan_flipped">
    <inertial><origin xyz="0 0 0"/><mass value="0.01"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial>
  </link>
  <joint name="pan_upright" type="fixed">
    <parent link="pan_flipped"/>
    <child link="shoulder"/>
    <origin xyz="0 0 0" rpy="3.14159 0 0"/>
  </joint>
  <link name="shoulder">
    <inertial><origin xyz="0.015 0 0.025"/><mass value="0.1"/><inertia ixx="0.00003" ixy="0" ixz="0" iyy="0.00003" iyz="0" izz="0.00003"/></inertial>
    <visual><origin xyz="0.015 0 0.025"/><geometry><box size="0.05 0.04 0.05"/></geometry></visual>
    <collision><origin xyz="0.015 0 0.025"/><geometry><box size="0.05 0.04 0.05"/></geometry></collision>
  </link>
  <joint name="lift" type="revolute">
    <parent link="shoulder"/>
    <child link="upper_arm"/>
    <origin xyz="0.03 0 0.05" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.7" upper="1.7" effort="3" velocity="4.0"/>
  </joint>
  <link name="upper_arm">
    <inertial><origin xyz="0 0 0.055"/><mass value="0.1"/><inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.00001"/></inertial>
    <visual><origin xyz="0 0 0.055"/><geometry><box size="0.03 0.03 0.11"/></geometry></visual>
    <collision><origin xyz="0 0 0.055"/><geometry><box size="0.03 0.03 0.11"/></geometry></collision>
  </link>
  <joint name="elbow" type="revolute">
    <parent link="upper_arm"/>
    <child link="forearm"/>
    <origin xyz="0 0 0.11" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.7" upper="1.7" effort="3" velocity="4.0"/>
  </joint>
  <link name="forearm">
    <inertial><origin xyz="0.065 0 0"/><mass value="0.08"/><inertia ixx="0.00001" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.0001"/></inertial>
    <visual><origin xyz="0.065 0 0"/><geometry><box size="0.13 0.025 0.025"/></geometry></visual>
    <collision><origin xyz="0.065 0 0"/><geometry><box size="0.13 0.025 0.025"/></geometry></collision>
  </link>
  <joint name="wrist_flex" type="revolute">
    <parent link="forearm"/>
    <child link="wrist"/>
    <origin xyz="0.13 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.65" upper="1.65" effort="2" velocity="4.0"/>
  </joint>
  <link name="wrist">
    <inertial><origin xyz="0.03 0 0"/><mass value="0.05"/><inertia ixx="0.00001" ixy="0" ixz="0" iyy="0.00001" iyz="0" izz="0.00001"/></inertial>
    <visual><origin xyz="0.03 0 0"/><geometry><box size="0.06 0.03 0.03"/></geometry></visual>
    <collision><origin xyz="0.03 0 0"/><geometry><box size="0.06 0.03 0.03"/></geometry></collision>
  </link>
  <joint name="wrist_roll" type="revolute">
    <parent link="wrist"/>
    <child link="gripper"/>
    <origin xyz="0.06 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2.8" upper="2.8" effort="2" velocity="4.0"/>
  </joint>
  <link name="gripper">
    <inertial><origin xyz="0.035 0 0"/><mass value="0.05"/><inertia ixx="0.00001" ixy="0" ixz="0" iyy="0.00001" iyz="0" izz="0.00001"/></inertial>
    <visual><origin xyz="0.035 0 0"/><geometry><box size="0.07 0.04 0.02"/></geometry></visual>
    <collision><origin xyz="0.035 0 0"/><geometry><box size="0.07 0.04 0.02"/></geometry></collision>
  </link>
  <joint name="fingertip_joint" type="fixed">
    <parent link="gripper"/>
    <child link="fingertip"/>
    <origin xyz="0.07 0 0" rpy="0 1.5707963 0"/>
  </joint>
  <link name="fingertip">
    <inertial><origin xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1e-8" ixy="0" ixz="0" iyy="1e-8" iyz="0" izz="1e-8"/></inertial>
  </link>
</robot>
