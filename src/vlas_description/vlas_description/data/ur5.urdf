<?xml version="1.0"?>
<!-- UR5 written for the VLAS cell from the published UR5 kinematics (ur_description
     default_kinematics: d1=0.089159, a2=-0.425, a3=-0.39225, d4=0.10915, d5=0.09465,
     d6=0.0823) and limits (180 deg/s; +-360 deg, elbow +-180 deg), with a parallel-jaw
     gripper on tool0. Frames and joint names match ur_description; geometry is primitive. -->
<robot name="ur5">
  <material name="ur_grey"><color rgba="0.72 0.74 0.76 1"/></material>
  <material name="ur_blue"><color rgba="0.33 0.52 0.70 1"/></material>
  <material name="ur_dark"><color rgba="0.15 0.15 0.17 1"/></material>

  <link name="world"/>
  <joint name="world_joint" type="fixed">
    <parent link="world"/><child link="base_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="base_link"/>
  <joint name="base_link-base_link_inertia" type="fixed">
    <parent link="base_link"/><child link="base_link_inertia"/>
    <origin xyz="0 0 0" rpy="0 0 3.141592653589793"/>
  </joint>
  <link name="base_link_inertia">
    <visual><origin xyz="0 0 0.04"/><geometry><cylinder radius="0.075" length="0.08"/></geometry><material name="ur_grey"/></visual>
    <collision><origin xyz="0 0 0.04"/><geometry><cylinder radius="0.075" length="0.08"/></geometry></collision>
    <inertial><mass value="4.0"/><origin xyz="0 0 0.03"/><inertia ixx="0.00443" ixy="0" ixz="0" iyy="0.00443" iyz="0" izz="0.0072"/></inertial>
  </link>

  <joint name="shoulder_pan_joint" type="revolute">
    <parent link="base_link_inertia"/><child link="shoulder_link"/>
    <origin xyz="0 0 0.089159" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150" velocity="3.141592653589793"/>
    <dynamics damping="0.5" friction="0"/>
  </joint>
  <link name="shoulder_link">
    <visual><origin xyz="0 0 0"/><geometry><cylinder radius="0.06" length="0.135"/></geometry><material name="ur_blue"/></visual>
    <collision><origin xyz="0 0 0"/><geometry><cylinder radius="0.06" length="0.135"/></geometry></collision>
    <inertial><mass value="3.7"/><origin xyz="0 0 0"/><inertia ixx="0.0103" ixy="0" ixz="0" iyy="0.0103" iyz="0" izz="0.00666"/></inertial>
  </link>

  <joint name="shoulder_lift_joint" type="revolute">
    <parent link="shoulder_link"/><child link="upper_arm_link"/>
    <origin xyz="0 0 0" rpy="1.570796326794897 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="150" velocity="3.141592653589793"/>
    <dynamics damping="0.5" friction="0"/>
  </joint>
  <link name="upper_arm_link">
    <visual><origin xyz="0 0 0.13585"/><geometry><cylinder radius="0.06" length="0.135"/></geometry><material name="ur_blue"/></visual>
    <visual><origin xyz="-0.2125 0 0.13585" rpy="0 1.570796326794897 0"/><geometry><cylinder radius="0.045" length="0.425"/></geometry><material name="ur_grey"/></visual>
    <collision><origin xyz="-0.2125 0 0.13585" rpy="0 1.570796326794897 0"/><geometry><cylinder radius="0.045" length="0.33"/></geometry></collision>
    <inertial><mass value="8.393"/><origin xyz="-0.2125 0 0.136"/><inertia ixx="0.0151" ixy="0" ixz="0" iyy="0.1338" iyz="0" izz="0.1338"/></inertial>
  </link>

  <joint name="elbow_joint" type="revolute">
    <parent link="upper_arm_link"/><child link="forearm_link"/>
    <origin xyz="-0.425 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" effort="150" velocity="3.141592653589793"/>
    <dynamics damping="0.5" friction="0"/>
  </joint>
  <link name="forearm_link">
    <visual><origin xyz="0 0 0.0165"/><geometry><cylinder radius="0.05" length="0.12"/></geometry><material name="ur_blue"/></visual>
    <visual><origin xyz="-0.196125 0 0.0165" rpy="0 1.570796326794897 0"/><geometry><cylinder radius="0.038" length="0.39225"/></geometry><material name="ur_grey"/></visual>
    <collision><origin xyz="-0.196125 0 0.0165" rpy="0 1.570796326794897 0"/><geometry><cylinder radius="0.038" length="0.30"/></geometry></collision>
    <inertial><mass value="2.275"/><origin xyz="-0.196 0 0.0165"/><inertia ixx="0.0041" ixy="0" ixz="0" iyy="0.0312" iyz="0" izz="0.0312"/></inertial>
  </link>

  <joint name="wrist_1_joint" type="revolute">
    <parent link="forearm_link"/><child link="wrist_1_link"/>
    <origin xyz="-0.39225 0 0.10915" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28" velocity="3.141592653589793"/>
    <dynamics damping="0.2" friction="0"/>
  </joint>
  <link name="wrist_1_link">
    <visual><origin xyz="0 0 -0.01"/><geometry><cylinder radius="0.04" length="0.11"/></geometry><material name="ur_blue"/></visual>
    <collision><origin xyz="0 0 -0.01"/><geometry><cylinder radius="0.04" length="0.11"/></geometry></collision>
    <inertial><mass value="1.219"/><origin xyz="0 0 0"/><inertia ixx="0.0026" ixy="0" ixz="0" iyy="0.0026" iyz="0" izz="0.0022"/></inertial>
  </link>

  <joint name="wrist_2_joint" type="revolute">
    <parent link="wrist_1_link"/><child link="wrist_2_link"/>
    <origin xyz="0 -0.09465 -1.941303950897609e-11" rpy="1.570796326794897 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28" velocity="3.141592653589793"/>
    <dynamics damping="0.2" friction="0"/>
  </joint>
  <link name="wrist_2_link">
    <visual><origin xyz="0 0 -0.01"/><geometry><cylinder radius="0.04" length="0.10"/></geometry><material name="ur_blue"/></visual>
    <collision><origin xyz="0 0 -0.01"/><geometry><cylinder radius="0.04" length="0.10"/></geometry></collision>
    <inertial><mass value="1.219"/><origin xyz="0 0 0"/><inertia ixx="0.0026" ixy="0" ixz="0" iyy="0.0026" iyz="0" izz="0.0022"/></inertial>
  </link>

  <joint name="wrist_3_joint" type="revolute">
    <parent link="wrist_2_link"/><child link="wrist_3_link"/>
    <origin xyz="0 0.0823 -1.688001216681175e-11" rpy="1.570796326794897 3.141592653589793 3.141592653589793"/><axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" effort="28" velocity="3.141592653589793"/>
    <dynamics damping="0.2" friction="0"/>
  </joint>
  <link name="wrist_3_link">
    <visual><origin xyz="0 0 -0.02"/><geometry><cylinder radius="0.0375" length="0.04"/></geometry><material name="ur_dark"/></visual>
    <collision><origin xyz="0 0 -0.02"/><geometry><cylinder radius="0.0375" length="0.04"/></geometry></collision>
    <inertial><mass value="0.1879"/><origin xyz="0 0 -0.02"/><inertia ixx="0.0001" ixy="0" ixz="0" iyy="0.0001" iyz="0" izz="0.00013"/></inertial>
  </link>

  <joint name="wrist_3-flange" type="fixed">
    <parent link="wrist_3_link"/><child link="flange"/>
    <origin xyz="0 0 0" rpy="0 -1.570796326794897 -1.570796326794897"/>
  </joint>
  <link name="flange"/>
  <joint name="flange-tool0" type="fixed">
    <parent link="flange"/><child link="tool0"/>
    <origin xyz="0 0 0" rpy="1.570796326794897 0 1.570796326794897"/>
  </joint>
  <link name="tool0"/>

  <!-- Parallel-jaw gripper: fingers slide along tool0 y; 0 = closed, 0.04 m = open per finger. -->
  <joint name="tool0-gripper_base" type="fixed">
    <parent link="tool0"/><child link="gripper_base_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="gripper_base_link">
    <visual><origin xyz="0 0 0.025"/><geometry><box size="0.05 0.11 0.05"/></geometry><material name="ur_dark"/></visual>
    <collision><origin xyz="0 0 0.025"/><geometry><box size="0.05 0.11 0.05"/></geometry></collision>
    <inertial><mass value="0.4"/><origin xyz="0 0 0.025"/><inertia ixx="0.0005" ixy="0" ixz="0" iyy="0.0002" iyz="0" izz="0.0005"/></inertial>
  </link>
  <joint name="gripper_finger_joint" type="prismatic">
    <parent link="gripper_base_link"/><child link="gripper_left_finger_link"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="0" upper="0.04" effort="40" velocity="0.1"/>
  </joint>
  <link name="gripper_left_finger_link">
    <visual><origin xyz="0 0.006 0.03"/><geometry><box size="0.022 0.012 0.06"/></geometry><material name="ur_grey"/></visual>
    <collision><origin xyz="0 0.006 0.03"/><geometry><box size="0.022 0.012 0.06"/></geometry></collision>
    <inertial><mass value="0.05"/><origin xyz="0 0.006 0.03"/><inertia ixx="0.00002" ixy="0" ixz="0" iyy="0.00002" iyz="0" izz="0.000005"/></inertial>
  </link>
  <joint name="gripper_right_finger_joint" type="prismatic">
    <parent link="gripper_base_link"/><child link="gripper_right_finger_link"/>
    <origin xyz="0 0 0.05" rpy="0 0 0"/><axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.04" effort="40" velocity="0.1"/>
    <mimic joint="gripper_finger_joint" multiplier="1" offset="0"/>
  </joint>
  <link name="gripper_right_finger_link">
    <visual><origin xyz="0 -0.006 0.03"/><geometry><box size="0.022 0.012 0.06"/></geometry><material name="ur_grey"/></visual>
    <collision><origin xyz="0 -0.006 0.03"/><geometry><box size="0.022 0.012 0.06"/></geometry></collision>
    <inertial><mass value="0.05"/><origin xyz="0 -0.006 0.03"/><inertia ixx="0.00002" ixy="0" ixz="0" iyy="0.00002" iyz="0" izz="0.000005"/></inertial>
  </link>
  <!-- Tool centre point between the fingertips: the frame the policy's actions move. -->
  <joint name="tool0-tcp" type="fixed">
    <parent link="tool0"/><child link="tool_center_point"/>
    <origin xyz="0 0 0.095" rpy="0 0 0"/>
  </joint>
  <link name="tool_center_point"/>
  <!-- Wrist camera mount, looking along the tool axis. -->
  <joint name="tool0-camera" type="fixed">
    <parent link="tool0"/><child link="gripper_camera_link"/>
    <origin xyz="0.06 0 0.01" rpy="0 0 0"/>
  </joint>
  <link name="gripper_camera_link"/>
</robot>
