# UR5 limits as the Universal Robots driver and ur_description state them. UR publishes no
# acceleration or jerk limits: acceleration 5 rad/s^2 is what MoveIt configs use; jerk
# 200 rad/s^3 is this cell's choice (smooth at 125 Hz, reaches 5 rad/s^2 in 25 ms).
name: ur5
urdf: ur5.urdf                 # in this package's data folder
base_link: base_link
ee_link: tool_center_point
camera_link: gripper_camera_link
control_rate_hz: 125.0         # the UR control loop
arm_joints:
  - {name: shoulder_pan_joint,  lower: -6.283185307, upper: 6.283185307, velocity: 3.141592654, acceleration: 5.0, jerk: 200.0}
  - {name: shoulder_lift_joint, lower: -6.283185307, upper: 6.283185307, velocity: 3.141592654, acceleration: 5.0, jerk: 200.0}
  - {name: elbow_joint,         lower: -3.141592654, upper: 3.141592654, velocity: 3.141592654, acceleration: 5.0, jerk: 200.0}
  - {name: wrist_1_joint,       lower: -6.283185307, upper: 6.283185307, velocity: 3.141592654, acceleration: 5.0, jerk: 200.0}
  - {name: wrist_2_joint,       lower: -6.283185307, upper: 6.283185307, velocity: 3.141592654, acceleration: 5.0, jerk: 200.0}
  - {name: wrist_3_joint,       lower: -6.283185307, upper: 6.283185307, velocity: 3.141592654, acceleration: 5.0, jerk: 200.0}
# One logical gripper joint: per-finger opening in metres (0 closed, 0.04 open).
gripper:
  name: gripper_finger_joint
  urdf_joints: [gripper_finger_joint, gripper_right_finger_joint]
  lower: 0.0
  upper: 0.04
  velocity: 0.1
  acceleration: 1.0
  jerk: 20.0
# Elbow up, tool pointing down over the table in front of the base.
home: [0.0, -1.7, 1.9, -1.771, -1.5708, 0.0]
# Box the TCP target is kept in (base_link, m): over the table in front of the arm.
workspace: {lower: [0.25, -0.35, 0.015], upper: [0.75, 0.35, 0.45]}
