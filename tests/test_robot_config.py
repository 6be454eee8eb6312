"""Robot constants come from one place, and the compiled model agrees with them."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from bridges.mujoco_model import SimOptions, build_model
from gvhc_runtime.errors import ConfigError
from gvhc_runtime.robot_config import load_robot_config


@pytest.mark.parametrize("name", ["g1_29dof", "g1_23dof"])
def test_compiled_model_matches_config(name):
    cfg = load_robot_config(name)
    model, idx = build_model(cfg, SimOptions())
    assert cfg.n == 29  # the SDK's 29-slot layout, also on 23-DoF robots
    for i, j in enumerate(cfg.joints):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j.name)
        if j.name in cfg.locked_joints:
            assert jid < 0 and not idx.active[i]
            continue
        np.testing.assert_allclose(model.jnt_range[jid], [j.lower, j.upper], atol=1e-5)
        assert model.dof_armature[model.jnt_dofadr[jid]] == pytest.approx(j.armature)
        aid = idx.act_id[i]
        np.testing.assert_allclose(model.actuator_forcerange[aid], [-j.effort_limit, j.effort_limit])
    assert model.nu == 29 - len(cfg.locked_joints)


def test_joint_order_is_sdk_motor_order(g1_cfg):
    names = g1_cfg.joint_names
    assert names[0] == "left_hip_pitch_joint" and names[3] == "left_knee_joint"
    assert names[6] == "right_hip_pitch_joint" and names[12] == "waist_yaw_joint"
    assert names[15] == "left_shoulder_pitch_joint" and names[22] == "right_shoulder_pitch_joint"
    assert names[28] == "right_wrist_yaw_joint"


def test_default_pose_inside_limits_and_unknown_robot():
    cfg = load_robot_config("g1_29dof")
    assert np.all(cfg.q_default >= cfg.q_lower) and np.all(cfg.q_default <= cfg.q_upper)
    with pytest.raises(ConfigError, match="unknown robot 'g2'"):
        load_robot_config("g2")
