"""Motion-tracking policies in mjlab's/BeyondMimic's ONNX convention: the reference read from the graph,
the motion observation terms, yaw alignment at engage, the frame counter, and a whole `gvhc run`."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from gvhc.controllers.policy import PolicyController
from gvhc.runtime.errors import ConfigError, PolicyError
from gvhc.runtime.spatial import quat_yaw, yaw_rotate
from gvhc.runtime.onnx_policy import OnnxPolicy
from gvhc.runtime.policy_config import METADATA_KEY, load_policy_config, policy_config_from_metadata
from gvhc.runtime.records import JointCommand, RobotState
from tests.conftest import ROOT
from tests.onnx_helpers import constant_policy, motion_policy

N = 29  # the test policies drive every G1 joint, in motor order


def _unit(q: np.ndarray) -> np.ndarray:
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _tilted(yaw: float, roll: float, pitch: float) -> np.ndarray:
    """wxyz of Rz(yaw) Ry(pitch) Rx(roll), composed here by hand."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.array([cy * cp * cr + sy * sp * sr, cy * cp * sr - sy * sp * cr,
                     cy * sp * cr + sy * cp * sr, sy * cp * cr - cy * sp * sr])


def _rot(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def _reference(t_n: int, n_bodies: int = 3, seed: int = 0):
    rng = np.random.default_rng(seed)
    jp = rng.uniform(-0.5, 0.5, (t_n, N))
    jv = rng.normal(0.0, 2.0, (t_n, N))
    quat = _unit(rng.normal(size=(t_n, n_bodies, 4)))
    return jp, jv, quat


def _state(rng: np.random.Generator, quat: np.ndarray) -> RobotState:
    return RobotState(t=1.0, tick=5, q=rng.uniform(-0.5, 0.5, N), dq=rng.normal(0, 2, N), tau_est=np.zeros(N),
                      quat_wxyz=np.asarray(quat, dtype=np.float64), gyro=rng.normal(0, 1, 3),
                      acc=np.array([0, 0, 9.81]))


def _policy_step(ctl: PolicyController, state: RobotState) -> np.ndarray:
    """Run ticks until the policy has run once; its observation (float64)."""
    out = JointCommand.zero_torque(state.n)
    for _ in range(ctl.decimation):
        ctl.step(state, out)
        if ctl.ran:
            obs = ctl.last_obs.astype(np.float64)
    return obs


def test_reference_table_is_what_the_graph_holds(tmp_path):
    jp, jv, quat = _reference(37)
    policy = OnnxPolicy(motion_policy(tmp_path, jp, jv, quat, anchor_body_index=2))
    table = policy.motion_table
    assert table is not None and table.n_frames == 37
    assert table.joint_pos.shape == (37, N) and table.joint_pos.dtype == np.float64
    np.testing.assert_allclose(table.joint_pos, jp, atol=1e-6)
    np.testing.assert_allclose(table.joint_vel, jv, atol=1e-6)
    np.testing.assert_allclose(table.anchor_quat_wxyz, quat[:, 2], atol=1e-6)
    # actions depend on obs only; the frame index only feeds the reference outputs
    obs = np.random.default_rng(1).normal(size=policy.n_obs).astype(np.float32)
    np.testing.assert_array_equal(policy.act(obs, 0), policy.act(obs, 30))


def test_other_policies_have_no_table(tmp_path):
    path, cfg_path = constant_policy(tmp_path, np.zeros(12))
    policy = OnnxPolicy(path, load_policy_config(cfg_path))
    assert policy.motion_table is None
    assert policy.act(np.zeros(47, np.float32), 5).shape == (12,)


@pytest.mark.parametrize("key, name, kind", [
    ("time_step_input", "frame_index", "input"),
    ("joint_pos_output", "ref_joint_pos", "output"),
    ("joint_vel_output", "jv", "output"),
    ("body_quat_output", "body_quat", "output"),
])
def test_missing_tensor_names_the_file_and_tensor(tmp_path, key, name, kind):
    jp, jv, quat = _reference(5)
    path = motion_policy(tmp_path, jp, jv, quat, motion={key: name})
    with pytest.raises(PolicyError, match=rf"{path.name}.*config names {kind} '{name}'"):
        OnnxPolicy(path)


def test_time_step_input_without_motion_config_is_named(tmp_path):
    jp, jv, quat = _reference(5)
    policy = OnnxPolicy(motion_policy(tmp_path, jp, jv, quat))
    with pytest.raises(PolicyError, match=r"inputs \['time_step'\] are not described"):
        OnnxPolicy(policy.path, policy.cfg.model_copy(update={"motion": None}))


def test_wrong_table_sizes_are_named(tmp_path):
    jp, jv, quat = _reference(5)
    path = motion_policy(tmp_path, jp, jv, quat, motion={"anchor_body_index": 3})  # 3 bodies: 0..2
    with pytest.raises(PolicyError, match="anchor_body_index 3"):
        OnnxPolicy(path)
    path = motion_policy(tmp_path, jp, jv, quat, motion={"n_frames": 4}, name="short")
    with pytest.raises(PolicyError, match="n_frames is 4 but the reference still changes"):
        OnnxPolicy(path)


def test_motion_terms_need_a_motion_config(tmp_path):
    jp, jv, quat = _reference(5)
    cfg = json.loads(OnnxPolicy(motion_policy(tmp_path, jp, jv, quat)).cfg.to_json())
    recurrent = dict(cfg, onnx=dict(cfg["onnx"], recurrent=[{"input": "h", "output": "h_out", "shape": [1, 8]}]))
    with pytest.raises(ConfigError, match="motion-tracking policy must be feed-forward"):
        policy_config_from_metadata("x.onnx", {METADATA_KEY: json.dumps(recurrent)})
    cfg["motion"] = None
    with pytest.raises(ConfigError, match="motion_joint_pos: needs a reference motion"):
        policy_config_from_metadata("x.onnx", {METADATA_KEY: json.dumps(cfg)})
    cfg["observations"] = [{"name": "motion_anchor_ori_b"}]
    with pytest.raises(ConfigError, match="motion_anchor_ori_b: needs a reference motion"):
        policy_config_from_metadata("x.onnx", {METADATA_KEY: json.dumps(cfg)})


def test_a_torso_anchor_is_seen_through_the_pelvis_imu_and_the_waist_joints(tmp_path, g1_cfg):
    """mjlab's G1 tracking anchor is torso_link: the robot's is the IMU's orientation carried up the waist,
    checked here against MuJoCo's own forward kinematics of the robot's MJCF."""
    import mujoco

    from gvhc.robot.assets import mjcf_path

    jp, jv, quat = _reference(5)
    policy = OnnxPolicy(motion_policy(tmp_path, jp, jv, quat, anchor_body="torso_link"))
    ctl = PolicyController(g1_cfg, policy, tick_dt=0.002)
    rng = np.random.default_rng(4)
    state = _state(rng, _tilted(0.3, 0.1, -0.2))
    for name, v in (("waist_yaw_joint", 0.6), ("waist_roll_joint", -0.3), ("waist_pitch_joint", 0.4)):
        state.q[g1_cfg.index_of(name)] = v
    model = mujoco.MjModel.from_xml_path(str(mjcf_path(g1_cfg.mjcf)))
    data = mujoco.MjData(model)
    data.qpos[3:7] = state.quat_wxyz
    for i, name in enumerate(g1_cfg.joint_names):
        data.qpos[model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)]] = state.q[i]
    mujoco.mj_kinematics(model, data)
    torso_w = data.xquat[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "torso_link")].copy()
    ctl.reset(state)
    obs = _policy_step(ctl, state)
    ref = yaw_rotate(quat[0, 0], quat_yaw(torso_w) - quat_yaw(quat[0, 0]))  # aligned to the torso's heading
    np.testing.assert_allclose(ctl._anchor_quat[0], ref, atol=1e-6)  # the graph holds float32
    expected = (_rot(torso_w).T @ _rot(ref))[:, :2].ravel()
    np.testing.assert_allclose(obs[2 * N:2 * N + 6], expected, atol=1e-6)


def test_an_anchor_that_is_not_above_the_base_is_refused_with_the_reason(tmp_path, g1_cfg):
    jp, jv, quat = _reference(5)
    policy = OnnxPolicy(motion_policy(tmp_path, jp, jv, quat, anchor_body="no_such_link"))
    with pytest.raises(ConfigError, match="motion.anchor_body 'no_such_link': anchor chain: no body 'no_such_link'"):
        PolicyController(g1_cfg, policy, tick_dt=0.002)


@pytest.mark.parametrize("robot_yaw", [0.7, 2.9, -2.0])  # 0.7: the reference's own heading
def test_observation_slots_and_yaw_aligned_anchor(tmp_path, g1_cfg, robot_yaw):
    t_n = 6
    jp, jv, _ = _reference(t_n)
    # the reference anchor turns and tilts a little; frame 0 faces yaw 0.7
    anchor = np.stack([_tilted(0.7 + 0.1 * k, 0.05 * k, -0.03 * k) for k in range(t_n)])
    quat = np.stack([anchor, _unit(np.ones((t_n, 4)))], axis=1)
    policy = OnnxPolicy(motion_policy(tmp_path, jp, jv, quat))
    ctl = PolicyController(g1_cfg, policy, tick_dt=0.002)
    assert ctl.obs_builder.layout == [("motion_joint_pos", N, 1), ("motion_joint_vel", N, 1),
                                      ("motion_anchor_ori_b", 6, 1), ("base_ang_vel", 3, 1),
                                      ("joint_pos_rel", N, 1), ("joint_vel", N, 1), ("last_action", N, 1)]
    rng = np.random.default_rng(2)
    offset = robot_yaw - 0.7
    ctl.reset(_state(rng, yaw_rotate(anchor[0], offset)))
    default = np.asarray(policy.cfg.default_joint_pos)
    for k in range(t_n):
        # the robot exactly where the yaw-aligned reference is: the anchor term is the identity
        state = _state(rng, yaw_rotate(anchor[k], offset))
        obs = _policy_step(ctl, state)
        assert ctl.motion_frame == k
        np.testing.assert_allclose(obs[0:N], jp[k], atol=1e-6)
        np.testing.assert_allclose(obs[N:2 * N], jv[k], atol=1e-5)
        np.testing.assert_allclose(obs[2 * N:2 * N + 6], [1, 0, 0, 1, 0, 0], atol=1e-6)
        rest = obs[2 * N + 6:]
        np.testing.assert_allclose(rest[:3], state.gyro, atol=1e-6)
        np.testing.assert_allclose(rest[3:3 + N], state.q - default, atol=1e-6)
        np.testing.assert_allclose(rest[3 + N:3 + 2 * N], state.dq, atol=1e-5)
        np.testing.assert_allclose(rest[3 + 2 * N:], 0.0)  # zero policy: last action 0
    # the robot turned 0.4 rad further and leans: the term is R_robot^T R_ref, first two columns
    robot = _tilted(robot_yaw + 0.1 * (t_n - 1) + 0.4, -0.1, 0.2)
    obs = _policy_step(ctl, _state(rng, robot))
    ref = yaw_rotate(anchor[-1], offset)
    expected = (_rot(robot).T @ _rot(ref))[:, :2].ravel()
    np.testing.assert_allclose(obs[2 * N:2 * N + 6], expected, atol=1e-6)
    assert quat_yaw(ref) == pytest.approx(np.angle(np.exp(1j * (robot_yaw + 0.1 * (t_n - 1)))), abs=1e-9)


def test_frame_counter_clamps_at_the_end_and_restarts_at_engage(tmp_path, g1_cfg):
    t_n = 4
    jp, jv, quat = _reference(t_n)
    policy = OnnxPolicy(motion_policy(tmp_path, jp, jv, quat))
    ctl = PolicyController(g1_cfg, policy, tick_dt=0.002)
    rng = np.random.default_rng(3)
    for _engage in range(2):
        ctl.reset(_state(rng, quat[0, 0]))
        assert (ctl.motion_frame, ctl.motion_done) == (-1, False)
        frames, done, ended, fed = [], [], [], []
        for _ in range(7):
            obs = _policy_step(ctl, _state(rng, quat[0, 0]))
            frames.append(ctl.motion_frame)
            done.append(ctl.motion_done)
            ended.append(ctl.motion_ended)
            fed.append(float(policy._time_step[0, 0]))
            np.testing.assert_allclose(obs[:N], jp[ctl.motion_frame], atol=1e-6)
        assert frames == [0, 1, 2, 3, 3, 3, 3]
        assert done == [False, False, False, True, True, True, True]
        assert ended == [False, False, False, True, False, False, False]
        assert fed == [0, 1, 2, 3, 4, 5, 6]  # the ONNX gets k; its graph clamps


def test_gvhc_run_plays_a_motion_policy(tmp_path):
    from gvhc.runtime.log_reader import read_log
    from gvhc.robot.config import load_robot_config

    t_n = 40  # 0.8 s at 50 Hz: the reference ends inside the 1.5 s of RUN
    q0 = load_robot_config("g1_29dof").q_default
    jp = q0 + 0.05 * np.sin(np.linspace(0, 3, t_n))[:, None]
    jv = np.gradient(jp, 0.02, axis=0)
    quat = np.tile(_tilted(0.3, 0.0, 0.0), (t_n, 2, 1))
    path = motion_policy(tmp_path, jp, jv, quat)
    log = tmp_path / "run.mcap"
    p = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "run", "--policy", str(path), "--lockstep",
                        "--duration", "2", "--schedule", "stand@0,run@0.5", "--log", str(log), "--no-status"],
                       capture_output=True, text=True, cwd=ROOT, timeout=180)
    assert p.returncode == 0, p.stderr
    data = read_log(log)
    obs = data.policy["obs"]
    assert obs.shape[0] >= 70  # 1.5 s of RUN at 50 Hz
    k = np.minimum(np.arange(obs.shape[0]), t_n - 1)
    np.testing.assert_allclose(obs[:, :N], jp[k], atol=1e-6)
    # the robot stands facing where it started; the reference's heading is aligned to it
    ori = obs[:, 2 * N:2 * N + 6]
    np.testing.assert_allclose(ori, np.tile([1, 0, 0, 1, 0, 0], (len(ori), 1)), atol=0.1)
    ends = [e for e in data.events if e["kind"] == "motion"]
    assert len(ends) == 1 and ends[0]["data"]["frame"] == t_n - 1
