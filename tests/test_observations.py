"""The observation the runtime builds equals the third-party README's layout, computed here independently."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gvhc.controllers.policy import PolicyController
from gvhc.runtime.spatial import projected_gravity
from gvhc.runtime.onnx_policy import OnnxPolicy
from gvhc.runtime.records import JointCommand, RobotState


def _random_state(rng: np.random.Generator, n: int) -> RobotState:
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    return RobotState(t=1.0, tick=5, q=rng.uniform(-0.5, 0.5, n), dq=rng.normal(0, 2, n), tau_est=np.zeros(n),
                      quat_wxyz=quat, gyro=rng.normal(0, 1, 3), acc=np.array([0, 0, 9.81]))


def _rotation_world_from_body(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def test_projected_gravity_is_world_down_in_body_frame():
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        expected = _rotation_world_from_body(q).T @ np.array([0.0, 0.0, -1.0])
        np.testing.assert_allclose(projected_gravity(q), expected, atol=1e-12)


def test_observation_matches_readme_layout(g1_onnx, g1_cfg):
    ctl = PolicyController(g1_cfg, OnnxPolicy(g1_onnx), tick_dt=0.002, command=np.array([0.5, -0.2, 0.3]))
    rng = np.random.default_rng(3)
    state = _random_state(rng, g1_cfg.n)
    ctl.reset(state)
    out = JointCommand.zero_torque(g1_cfg.n)
    default = np.array([-0.1, 0.0, 0.0, 0.3, -0.2, 0.0] * 2)
    last_action = np.zeros(12)
    for step in range(1, 4):  # three policy steps: phase and last action advance
        state = _random_state(rng, g1_cfg.n)
        ctl.step(state, out)
        for _ in range(9):  # the 9 ticks between policy steps do not run the policy
            ctl.step(state, out)
        got = ctl.last_obs.astype(np.float64)
        w, x, y, z = state.quat_wxyz
        gravity = np.array([2 * (-z * x + w * y), -2 * (z * y + w * x), 1 - 2 * (w * w + z * z)])
        phase = (step * 0.02) % 0.8 / 0.8
        expected = np.concatenate([
            state.gyro * 0.25,
            gravity,
            np.array([0.5, -0.2, 0.3]) * np.array([2.0, 2.0, 0.25]),
            (state.q[:12] - default) * 1.0,
            state.dq[:12] * 0.05,
            last_action,
            [math.sin(2 * math.pi * phase), math.cos(2 * math.pi * phase)],
        ])
        assert got.shape == (47,)
        np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-6)
        last_action = ctl.last_action.copy()


def test_targets_are_default_plus_scaled_action_and_upper_body_held(g1_onnx, g1_cfg):
    ctl = PolicyController(g1_cfg, OnnxPolicy(g1_onnx), tick_dt=0.002, engage_s=0.002)
    state = _random_state(np.random.default_rng(4), g1_cfg.n)
    ctl.reset(state)
    cmd = JointCommand.zero_torque(g1_cfg.n)
    ctl.step(state, cmd)
    ctl.step(state, cmd)  # engage blend (one tick) finished
    default = np.array([-0.1, 0.0, 0.0, 0.3, -0.2, 0.0] * 2)
    np.testing.assert_allclose(cmd.q[:12], default + 0.25 * ctl.last_action, atol=1e-12)
    np.testing.assert_allclose(cmd.q[12:], 0.0, atol=1e-12)
    np.testing.assert_allclose(cmd.kp[:12], [100, 100, 100, 150, 40, 40] * 2)
    np.testing.assert_allclose(cmd.kp[12:15], [300, 300, 300])


def test_the_spatial_helpers_agree_with_scipy():
    """gvhc.runtime.spatial writes its expressions out (bitwise stable runs); scipy's Rotation is the reference."""
    from scipy.spatial.transform import Rotation

    from gvhc.runtime import spatial

    rng = np.random.default_rng(4)
    a, b = Rotation.random(64, random_state=1), Rotation.random(64, random_state=2)
    qa, qb = a.as_quat(scalar_first=True), b.as_quat(scalar_first=True)
    np.testing.assert_allclose(spatial.quat_to_matrix(qa), a.as_matrix(), atol=1e-12)
    prod = spatial.quat_mul(qa, qb)
    np.testing.assert_allclose(np.abs(np.sum(prod * (a * b).as_quat(scalar_first=True), axis=1)), 1.0, atol=1e-12)
    np.testing.assert_allclose(spatial.quat_mul(qa[0], qb[0]), prod[0], rtol=0, atol=0)  # the float path: same bits
    np.testing.assert_allclose(spatial.quat_angle(qa, qb), (a.inv() * b).magnitude(), atol=1e-6)
    v = rng.normal(size=(64, 3))
    np.testing.assert_allclose(spatial.rotate(qa, v), a.apply(v), atol=1e-12)
    np.testing.assert_allclose(spatial.projected_gravity(qa), a.inv().apply([0.0, 0.0, -1.0]), atol=1e-12)
    body_z = a.apply([0.0, 0.0, 1.0])
    np.testing.assert_allclose(spatial.tilt(qa), np.arccos(np.clip(body_z[:, 2], -1, 1)), atol=1e-7)
    assert spatial.tilt_angle(2.0 * qa[3]) == pytest.approx(float(spatial.tilt(qa[3])), abs=1e-9)  # not unit
    yaw = a.as_euler("ZYX")[:, 0]
    np.testing.assert_allclose(spatial.quat_yaw(qa), yaw, atol=1e-9)
    turned = spatial.yaw_rotate(qa, 0.3)
    np.testing.assert_allclose(Rotation.from_quat(turned, scalar_first=True).as_matrix(),
                               (Rotation.from_euler("z", 0.3) * a).as_matrix(), atol=1e-12)
    r = rng.normal(size=3) * 0.2
    np.testing.assert_allclose(spatial.quat_from_rotvec(r), Rotation.from_rotvec(r).as_quat(scalar_first=True))
    rpy = spatial.quat_to_rpy(*qa[5].tolist())
    np.testing.assert_allclose(rpy, a[5].as_euler("ZYX")[::-1], atol=1e-9)
