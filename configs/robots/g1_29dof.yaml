# Unitree G1, 29 DoF (rev 1.0). Joints in SDK motor order (slot = list index).
# Position limits: from the MJCF (a test checks they match the compiled model).
# Effort/velocity limits and armature (reflected rotor inertia): Unitree motor specs
#   7520-14: 88 N m, 32 rad/s, 0.01018 kg m^2; 7520-22: 139 N m, 20 rad/s, 0.02510;
#   5020: 25 N m, 37 rad/s, 0.00361; 4010: 5 N m, 22 rad/s, 0.00425;
#   ankles and waist roll/pitch are two 5020 through a linkage: ~50 N m, armature 2 x 5020.
# Default pose: legs as the unitree_rl_gym walking policy expects, arms relaxed and bent.
name: g1_29dof
mode_machine: 5
mjcf:
  package: mjlab
  version: "1.6.0"
  wheel_sha256: 03d003854e2f44c48330c6dcf4c2253ff7641bb569747846825a21b9efa8540b
  member_dir: mjlab/asset_zoo/robots/unitree_g1/xmls
  mjcf: g1.xml
  license: Apache-2.0
  origin: "PyPI wheel mjlab==1.6.0 (mujocolab/mjlab), files under mjlab/asset_zoo/robots/unitree_g1/xmls/"
base_body: pelvis
imu_site: imu_in_pelvis
foot_bodies: [left_ankle_roll_link, right_ankle_roll_link]
joints:
  - {name: left_hip_pitch_joint, motor: "7520-14", lower: -2.5307, upper: 2.8798, velocity_limit: 32, effort_limit: 88, armature: 0.01018, default: -0.1}  # 0
  - {name: left_hip_roll_joint, motor: "7520-22", lower: -0.5236, upper: 2.9671, velocity_limit: 20, effort_limit: 139, armature: 0.0251, default: 0.0}  # 1
  - {name: left_hip_yaw_joint, motor: "7520-14", lower: -2.7576, upper: 2.7576, velocity_limit: 32, effort_limit: 88, armature: 0.01018, default: 0.0}  # 2
  - {name: left_knee_joint, motor: "7520-22", lower: -0.087267, upper: 2.8798, velocity_limit: 20, effort_limit: 139, armature: 0.0251, default: 0.3}  # 3
  - {name: left_ankle_pitch_joint, motor: "5020x2", lower: -0.87267, upper: 0.5236, velocity_limit: 37, effort_limit: 50, armature: 0.00722, default: -0.2}  # 4
  - {name: left_ankle_roll_joint, motor: "5020x2", lower: -0.2618, upper: 0.2618, velocity_limit: 37, effort_limit: 50, armature: 0.00722, default: 0.0}  # 5
  - {name: right_hip_pitch_joint, motor: "7520-14", lower: -2.5307, upper: 2.8798, velocity_limit: 32, effort_limit: 88, armature: 0.01018, default: -0.1}  # 6
  - {name: right_hip_roll_joint, motor: "7520-22", lower: -2.9671, upper: 0.5236, velocity_limit: 20, effort_limit: 139, armature: 0.0251, default: 0.0}  # 7
  - {name: right_hip_yaw_joint, motor: "7520-14", lower: -2.7576, upper: 2.7576, velocity_limit: 32, effort_limit: 88, armature: 0.01018, default: 0.0}  # 8
  - {name: right_knee_joint, motor: "7520-22", lower: -0.087267, upper: 2.8798, velocity_limit: 20, effort_limit: 139, armature: 0.0251, default: 0.3}  # 9
  - {name: right_ankle_pitch_joint, motor: "5020x2", lower: -0.87267, upper: 0.5236, velocity_limit: 37, effort_limit: 50, armature: 0.00722, default: -0.2}  # 10
  - {name: right_ankle_roll_joint, motor: "5020x2", lower: -0.2618, upper: 0.2618, velocity_limit: 37, effort_limit: 50, armature: 0.00722, default: 0.0}  # 11
  - {name: waist_yaw_joint, motor: "7520-14", lower: -2.618, upper: 2.618, velocity_limit: 32, effort_limit: 88, armature: 0.01018, default: 0.0}  # 12
  - {name: waist_roll_joint, motor: "5020x2", lower: -0.52, upper: 0.52, velocity_limit: 37, effort_limit: 50, armature: 0.00722, default: 0.0}  # 13
  - {name: waist_pitch_joint, motor: "5020x2", lower: -0.52, upper: 0.52, velocity_limit: 37, effort_limit: 50, armature: 0.00722, default: 0.0}  # 14
  - {name: left_shoulder_pitch_joint, motor: "5020", lower: -3.0892, upper: 2.6704, velocity_limit: 37, effort_limit: 25, armature: 0.00361, default: 0.2}  # 15
  - {name: left_shoulder_roll_joint, motor: "5020", lower: -1.5882, upper: 2.2515, velocity_limit: 37, effort_limit: 25, armature: 0.00361, default: 0.2}  # 16
  - {name: left_shoulder_yaw_joint, motor: "5020", lower: -2.618, upper: 2.618, velocity_limit: 37, effort_limit: 25, armature: 0.00361, default: 0.0}  # 17
  - {name: left_elbow_joint, motor: "5020", lower: -1.0472, upper: 2.0944, velocity_limit: 37, effort_limit: 25, armature: 0.00361, default: 1.28}  # 18
  - {name: left_wrist_roll_joint, motor: "5020", lower: -1.97222, upper: 1.97222, velocity_limit: 37, effort_limit: 25, armature: 0.00361, default: 0.0}  # 19
  - {name: left_wrist_pitch_joint, motor: "4010", lower: -1.61443, upper: 1.61443, velocity_limit: 22, effort_limit: 5, armature: 0.00425, default: 0.0}  # 20
  - {name: left_wrist_yaw_joint, motor: "4010", lower: -1.61443, upper: 1.61443, velocity_limit: 22, effort_limit: 5, armature: 0.00425, default: 0.0}  # 21
  - {name: right_shoulder_pitch_joint, motor: "5020", lower: -3.0892, upper: 2.6704, velocity_limit: 37, effort_limit: 25, armature: 0.00361, default: 0.2}  # 22
  - {name: right_shoulder_roll_joint, motor: "5020", lower: -2.2515, upper: 1.5882, velocity_limit: 37, effort_limit: 25, armature: 0.00361, default: -0.2}  # 23
  - {name: right_shoulder_yaw_joint, motor: "5020", lower: -2.618, upper: 2.618, velocity_limit: 37, effort_limit: 25, armature: 0.00361, default: 0.0}  # 24
  - {name: right_elbow_joint, motor: "5020", lower: -1.0472, upper: 2.0944, velocity_limit: 37, effort_limit: 25, armature: 0.00361, default: 1.28}  # 25
  - {name: right_wrist_roll_joint, motor: "5020", lower: -1.97222, upper: 1.97222, velocity_limit: 37, effort_limit: 25, armature: 0.00361, default: 0.0}  # 26
  - {name: right_wrist_pitch_joint, motor: "4010", lower: -1.61443, upper: 1.61443, velocity_limit: 22, effort_limit: 5, armature: 0.00425, default: 0.0}  # 27
  - {name: right_wrist_yaw_joint, motor: "4010", lower: -1.61443, upper: 1.61443, velocity_limit: 22, effort_limit: 5, armature: 0.00425, default: 0.0}  # 28
gains:
  # Standing by PD alone: the ankles must be stiffer than the inverted pendulum m g h (about 110 N m/rad
  # per ankle for the G1), or the robot tips over slowly; the walking gains (ankle kp 40) balance only
  # with a policy. Waist and arms: unitree_rl_gym's real-robot hold gains.
  stand:
    kp: [150, 150, 150, 200, 300, 150,  150, 150, 150, 200, 300, 150,  300, 300, 300,
         100, 100, 50, 50, 20, 20, 20,  100, 100, 50, 50, 20, 20, 20]
    kd: [3, 3, 3, 5, 6, 4,  3, 3, 3, 5, 6, 4,  3, 3, 3,
         2, 2, 2, 2, 1, 1, 1,  2, 2, 2, 2, 1, 1, 1]
# DAMP mode: kp 0 and this kd [N m s/rad]. Small enough for the lightest links at 500 Hz.
damping_kd: [5, 5, 5, 5, 2, 2,  5, 5, 5, 5, 2, 2,  5, 2, 2,
             2, 2, 2, 2, 1, 0.5, 0.5,  2, 2, 2, 2, 1, 0.5, 0.5]
safety:
  soft_limit_margin_rad: 0.01
  hard_limit_margin_rad: 0.1
  velocity_limit_factor: 1.5
  max_target_step_rad: 0.5
  max_tilt_rad: 1.0
  min_base_height_m: 0.35
  fall_height_m: 0.4
  max_base_rate_rad_s: 8.0
  quat_norm_tol: 0.05
  max_motor_temp_c: 90.0
  watchdog_ticks: 3
  overrun_streak: 10
  # Capsules over-approximate the links. A walking policy's targets overlap hand/thigh and shin/shin
  # capsules by 4-7 cm for a frame now and then (the robot never gets there: PD lags its target); an arm
  # through the torso is 8.5-10 cm deep. So: deeper than hard_m -> damp at once, never sent; deeper than
  # clearance_m for `persist` consecutive new targets -> damp; a single shallower frame is only logged.
  self_collision_clearance_m: -0.06
  self_collision_persist: 3
  self_collision_hard_m: -0.08
  support_margin_m: 0.0
