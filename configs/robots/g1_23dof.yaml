# Unitree G1, 23 DoF: the 29-DoF config (same SDK motor order, limits, motor constants, gains, safety) with
# waist roll/pitch and wrist pitch/yaw locked. The SDK keeps the 29-slot layout; the locked slots are unused
# on a 23-DoF robot (their joints are rigid in the model).
extends: g1_29dof
name: g1_23dof
mode_machine: 4
locked_joints: [waist_roll_joint, waist_pitch_joint, left_wrist_pitch_joint, left_wrist_yaw_joint,
                right_wrist_pitch_joint, right_wrist_yaw_joint]
