# Franka Panda limits from the Franka documentation (libfranka): velocity, acceleration,
# jerk per joint; positions as in pybullet_data's franka_panda/panda.urdf.
name: panda
urdf: pybullet_data:franka_panda/panda.urdf
base_link: panda_link0
ee_link: panda_grasptarget
camera_link: panda_hand
control_rate_hz: 125.0
arm_joints:
  - {name: panda_joint1, lower: -2.8973, upper: 2.8973, velocity: 2.175, acceleration: 15.0, jerk: 7500.0}
  - {name: panda_joint2, lower: -1.7628, upper: 1.7628, velocity: 2.175, acceleration: 7.5,  jerk: 3750.0}
  - {name: panda_joint3, lower: -2.8973, upper: 2.8973, velocity: 2.175, acceleration: 10.0, jerk: 5000.0}
  - {name: panda_joint4, lower: -3.0718, upper: -0.0698, velocity: 2.175, acceleration: 12.5, jerk: 6250.0}
  - {name: panda_joint5, lower: -2.8973, upper: 2.8973, velocity: 2.61,  acceleration: 15.0, jerk: 7500.0}
  - {name: panda_joint6, lower: -0.0175, upper: 3.7525, velocity: 2.61,  acceleration: 20.0, jerk: 10000.0}
  - {name: panda_joint7, lower: -2.8973, upper: 2.8973, velocity: 2.61,  acceleration: 20.0, jerk: 10000.0}
gripper:
  name: panda_finger_joint1
  urdf_joints: [panda_finger_joint1, panda_finger_joint2]
  lower: 0.0
  upper: 0.04
  velocity: 0.2
  acceleration: 2.0
  jerk: 40.0
home: [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785398]
workspace: {lower: [0.25, -0.35, 0.015], upper: [0.75, 0.35, 0.45]}
