"""The robot's torso orientation from the pelvis IMU and the waist joints equals what MuJoCo computes."""

import mujoco
import numpy as np
import pytest

from gvhc.robot.anchor_chain import AnchorChain
from gvhc.robot.assets import mjcf_path
from gvhc.robot.config import load_robot_config
from gvhc.runtime.errors import ConfigError
from gvhc.runtime.spatial import quat_to_matrix

CFG = load_robot_config("g1_29dof")


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(mjcf_path(CFG.mjcf)))


def test_torso_orientation_from_pelvis_and_waist_matches_mujoco_forward_kinematics(model):
    chain = AnchorChain.from_model(model, CFG.base_body, "torso_link", CFG.joint_names)
    assert [CFG.joint_names[s] for s in chain.slot if s >= 0] == ["waist_yaw_joint", "waist_roll_joint",
                                                                  "waist_pitch_joint"]
    data = mujoco.MjData(model)
    torso = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "torso_link")
    pelvis = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, CFG.base_body)
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = rng.uniform(CFG.q_lower, CFG.q_upper)
        base = rng.normal(size=4)
        base /= np.linalg.norm(base)
        data.qpos[3:7] = base
        for i, name in enumerate(CFG.joint_names):
            data.qpos[model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)]] = q[i]
        mujoco.mj_kinematics(model, data)
        got = chain.anchor_quat_w(data.xquat[pelvis], q)
        np.testing.assert_allclose(quat_to_matrix(got), quat_to_matrix(data.xquat[torso]), atol=1e-12)


def test_a_body_not_above_the_anchor_is_refused_with_both_names(model):
    with pytest.raises(ConfigError, match="'left_ankle_roll_link' is not below 'torso_link'"):
        AnchorChain.from_model(model, "torso_link", "left_ankle_roll_link", CFG.joint_names)
    with pytest.raises(ConfigError, match="no body 'chest'"):
        AnchorChain.from_model(model, CFG.base_body, "chest", CFG.joint_names)
