# The unitree_rl_gym G1 walking policy with its real-robot hold gains (TorchScript LSTM, BSD-3-Clause, unitreerobotics/unitree_rl_gym
# deploy/pre_train/g1/motion.pt), converted by `gvhc policy import-torchscript`.
# Observation, 47 floats: gyro x0.25, projected gravity, command x(2, 2, 0.25), (q - default) x1,
# dq x0.05, last action (12), sin/cos of the gait phase (period 0.8 s). Target = default + 0.25 action.
name: unitree_rl_gym_g1_real
joint_names: [left_hip_pitch_joint, left_hip_roll_joint, left_hip_yaw_joint, left_knee_joint,
              left_ankle_pitch_joint, left_ankle_roll_joint,
              right_hip_pitch_joint, right_hip_roll_joint, right_hip_yaw_joint, right_knee_joint,
              right_ankle_pitch_joint, right_ankle_roll_joint]
default_joint_pos: [-0.1, 0.0, 0.0, 0.3, -0.2, 0.0,  -0.1, 0.0, 0.0, 0.3, -0.2, 0.0]
kp: [100, 100, 100, 150, 40, 40,  100, 100, 100, 150, 40, 40]
kd: [2, 2, 2, 4, 2, 2,  2, 2, 2, 4, 2, 2]
policy_dt: 0.02
observations:
  - {name: base_ang_vel, scale: 0.25}
  - {name: projected_gravity}
  - {name: velocity_command, scale: [2.0, 2.0, 0.25]}
  - {name: joint_pos_rel, scale: 1.0}
  - {name: joint_vel, scale: 0.05}
  - {name: last_action}
  - {name: gait_phase, period: 0.8}
action:
  scale: 0.25
onnx:
  obs_input: obs
  action_output: actions
  recurrent:
    - {input: h_in, output: h_out, shape: [1, 1, 64]}
    - {input: c_in, output: c_out, shape: [1, 1, 64]}
hold:
  # unitree_rl_gym's real-robot hold gains (deploy_real g1.yaml: arm_waist_kps / arm_waist_kds).
  joint_names: [waist_yaw_joint, waist_roll_joint, waist_pitch_joint,
                left_shoulder_pitch_joint, left_shoulder_roll_joint, left_shoulder_yaw_joint, left_elbow_joint,
                left_wrist_roll_joint, left_wrist_pitch_joint, left_wrist_yaw_joint,
                right_shoulder_pitch_joint, right_shoulder_roll_joint, right_shoulder_yaw_joint, right_elbow_joint,
                right_wrist_roll_joint, right_wrist_pitch_joint, right_wrist_yaw_joint]
  q: [0, 0, 0,  0, 0, 0, 0, 0, 0, 0,  0, 0, 0, 0, 0, 0, 0]
  kp: [300, 300, 300,  100, 100, 50, 50, 20, 20, 20,  100, 100, 50, 50, 20, 20, 20]
  kd: [3, 3, 3,  2, 2, 2, 2, 1, 1, 1,  2, 2, 2, 2, 1, 1, 1]
command:
  max: [0.8, 0.5, 1.57]
  default: [0.0, 0.0, 0.0]
