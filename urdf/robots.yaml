# Robot models twinpick knows. Paths are relative to pybullet_data unless absolute.
# tcp_offset: the tool centre point (between the fingertips) in the ee_link frame, metres.
# gripper.joints: joint name -> multiplier of the drive value (PyBullet ignores <mimic>, so the
#   driver sets every coupled joint itself); gripper.open / closed: drive values (rad or m).
# gripper.pads: the finger links that touch what is grasped (config robot.pad_friction applies to them).
# home: arm joint values (rad) out of the camera's view; mount_height: base above the table top (m).
xarm6:
  urdf: xarm/xarm6_with_gripper.urdf
  arm_joints: [joint1, joint2, joint3, joint4, joint5, joint6]
  ee_link: xarm_gripper_base_link
  tcp_offset: [0.0, 0.0, 0.155]
  home: [1.5708, -0.8, -0.7, 0.0, 1.5, 0.0]   # TCP at (0, 0.26, 1.06): in front of the bin, 30 cm over its floor
  max_velocity: [3.14, 3.14, 3.14, 3.14, 3.14, 3.14]   # rad/s
  max_acceleration: [5.0, 5.0, 5.0, 5.0, 5.0, 5.0]   # rad/s^2
  gripper:
    joints: {drive_joint: 1, left_finger_joint: 1, left_inner_knuckle_joint: 1,
             right_outer_knuckle_joint: 1, right_finger_joint: 1, right_inner_knuckle_joint: 1}
    open: 0.0
    closed: 0.85
    force: 2.5       # N m on the drive joint; the others follow by gear constraints
    coupling: gear
    pads: [left_finger, right_finger]
  mount_height: 0.0
panda:
  urdf: franka_panda/panda.urdf
  arm_joints: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5, panda_joint6, panda_joint7]
  ee_link: panda_hand
  tcp_offset: [0.0, 0.0, 0.1034]
  home: [1.5708, -0.6, 0.0, -2.2, 0.0, 1.6, 0.785]
  max_velocity: [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]
  max_acceleration: [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0]
  gripper:
    joints: {panda_finger_joint1: 1, panda_finger_joint2: 1}
    open: 0.04
    closed: 0.0
    force: 40.0
    pads: [panda_leftfinger, panda_rightfinger]
  mount_height: 0.0
