"""Robot constants come from one place, and the compiled model agrees with them."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from gvhc.robot.mujoco_model import SimOptions, build_model
from gvhc.runtime.errors import ConfigError
from gvhc.robot.config import load_robot_config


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


def test_the_23dof_config_is_the_29dof_one_with_six_joints_locked():
    full, locked = load_robot_config("g1_29dof"), load_robot_config("g1_23dof")
    a, b = full.model_dump(mode="json"), locked.model_dump(mode="json")
    differ = {k for k in a if a[k] != b[k]}
    assert differ == {"name", "mode_machine", "locked_joints"}
    assert len(locked.locked_joints) == 6 and locked.mode_machine == 4


def test_extends_merges_mappings_and_names_bad_input(tmp_path):
    child = tmp_path / "g1_soft.yaml"
    child.write_text("extends: g1_29dof\nname: g1_soft\nsafety:\n  max_tilt_rad: 0.8\n")
    cfg = load_robot_config(child)
    base = load_robot_config("g1_29dof")
    assert cfg.safety.max_tilt_rad == 0.8  # one key of a mapping replaced ...
    assert cfg.safety.watchdog_ticks == base.safety.watchdog_ticks  # ... the rest of it kept
    assert cfg.joint_names == base.joint_names and cfg.source == child
    (tmp_path / "a.yaml").write_text("extends: b.yaml\nname: a\n")
    (tmp_path / "b.yaml").write_text("extends: a.yaml\nname: b\n")
    with pytest.raises(ConfigError, match="a cycle"):
        load_robot_config(tmp_path / "a.yaml")
    (tmp_path / "c.yaml").write_text("extends: g7\n")
    with pytest.raises(ConfigError, match="unknown robot 'g7'"):
        load_robot_config(tmp_path / "c.yaml")
    (tmp_path / "d.yaml").write_text("extends: g1_29dof\nsafety:\n  max_tilt: 0.8\n")
    with pytest.raises(ConfigError, match=r"d\.yaml: safety\.max_tilt: unknown key"):
        load_robot_config(tmp_path / "d.yaml")
