"""The deployment contract of a trained tracking policy: the PolicyConfig the ONNX carries.

Written once here and used twice: the environment lays out the actor's observation from it, the
exporter puts it in the ONNX metadata, so what trains is exactly what `gvhc run` feeds.
"""

from __future__ import annotations

import numpy as np

from gvhc.runtime.policy_config import ActionConfig, MotionConfig, ObsTerm, PolicyConfig
from gvhc.robot.config import RobotConfig
from gvhc.offline.train.config import TrainConfig
from gvhc.offline.reference import Reference

# BeyondMimic's actor without state estimation: reference joints, anchor orientation, IMU rate, joints,
# last action. Nothing needs the robot's world position, which the real G1 does not measure.
ACTOR_TERMS = ("motion_joint_pos", "motion_joint_vel", "motion_anchor_ori_b", "base_ang_vel", "joint_pos_rel",
               "joint_vel", "last_action")


def policy_config_for(robot: RobotConfig, cfg: TrainConfig, motion: Reference, kp: np.ndarray, kd: np.ndarray,
                      action_scale: np.ndarray, name: str = "gvhc_tracking") -> PolicyConfig:
    return PolicyConfig(
        name=name,
        joint_names=list(robot.joint_names),
        default_joint_pos=[float(x) for x in robot.q_default],
        kp=[float(x) for x in kp],
        kd=[float(x) for x in kd],
        policy_dt=cfg.policy_dt,
        observations=[ObsTerm(name=t) for t in ACTOR_TERMS],
        action=ActionConfig(scale=[float(x) for x in action_scale]),
        motion=MotionConfig(anchor_body=cfg.anchor_body, anchor_body_index=motion.body_names.index(cfg.anchor_body),
                            n_frames=motion.n_frames),
    )
