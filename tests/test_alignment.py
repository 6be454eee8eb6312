"""Gravity alignment and scale (§4.4): keypoints and automatic, against a known world."""

from __future__ import annotations

import numpy as np
import pytest

from gvhc.offline.alignment import AlignmentError, automatic_alignment, keypoint_alignment


def _random_similarity(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    return R, rng.normal(size=3), float(rng.uniform(0.3, 3.0))


def test_keypoints_recover_up_and_scale():
    rng = np.random.default_rng(0)
    R, t, s_true = _random_similarity(rng)
    to_Y = lambda P: (P @ R.T + t) / s_true  # noqa: E731  the unknown world -> registration frame
    p1, p2, p3 = np.array([1.0, 0.5, 0.0]), np.array([-0.5, -0.3, 0.0]), np.array([0.25, 0.1, 0.8])
    al = keypoint_alignment(*(to_Y(p) for p in (p1, p2, p3)), d=0.8)
    up = al.E.T @ np.array([0, 0, 1.0])  # aligned z in Y coordinates
    true_up = R @ np.array([0, 0, 1.0])
    assert np.degrees(np.arccos(np.clip(up @ true_up, -1, 1))) < 1e-6
    assert al.s == pytest.approx(s_true, rel=1e-9)
    np.testing.assert_allclose(al.apply(to_Y(p3))[2], 0.8, atol=1e-9)


def test_keypoints_reject_degenerate_input():
    p = np.zeros(3)
    with pytest.raises(AlignmentError):
        keypoint_alignment(p, p, p, 1.0)


def test_automatic_alignment_finds_floor_and_scale():
    rng = np.random.default_rng(1)
    R, t, s_true = _random_similarity(rng)
    floor = np.c_[rng.uniform(-3, 3, (4000, 2)), rng.normal(0, 0.002, 4000)]
    box = np.c_[rng.uniform(1.0, 1.4, (500, 2)), rng.uniform(0, 0.5, 500)]  # a prop on the floor
    robot = np.c_[rng.normal(0, 0.1, (800, 2)), rng.uniform(0.0, 1.32, 800)]  # a standing G1-sized column
    to_Y = lambda P: (P @ R.T + t) / s_true  # noqa: E731
    al = automatic_alignment(to_Y(np.r_[floor, box]), to_Y(robot))
    up = al.E.T @ np.array([0, 0, 1.0])
    assert np.degrees(np.arccos(np.clip(up @ (R @ [0, 0, 1.0]), -1, 1))) < 0.5
    assert abs(al.s / s_true - 1) < 0.05
    Z = al.apply(to_Y(floor))
    assert np.percentile(np.abs(Z[:, 2]), 95) < 0.01


def test_g1_standing_height_constant_matches_the_model():
    import mujoco

    from gvhc.robot.mujoco_model import SimOptions, build_model, standing_height
    from gvhc.robot.config import load_robot_config
    from gvhc.offline.alignment import G1_STANDING_HEIGHT_M

    cfg = load_robot_config("g1_29dof")
    model, idx = build_model(cfg, SimOptions())
    data = mujoco.MjData(model)
    data.qpos[3] = 1.0
    data.qpos[idx.qpos_adr] = cfg.q_default
    data.qpos[2] = standing_height(model, idx, cfg.q_default, cfg.foot_bodies)
    mujoco.mj_kinematics(model, data)
    head = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "head_collision")
    top = data.geom_xpos[head, 2] + model.geom_size[head, 0]
    assert abs(top - G1_STANDING_HEIGHT_M) < 0.01
