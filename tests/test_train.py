"""Offline III (offline/train): the tracking environment, PPO training, export, and the exported policy in
`gvhc run` — the chain from a reference to a deployed policy, on real MuJoCo, rsl-rl and onnxruntime."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from gvhc.robot.scene_file import scene_xml, write_hfield
from gvhc.robot.assets import mjcf_path
from gvhc.runtime.log_reader import read_log
from gvhc.runtime.observations import ObsContext, ObservationBuilder
from gvhc.runtime.onnx_policy import OnnxPolicy
from gvhc.runtime.records import RobotState
from gvhc.robot.config import load_robot_config
from gvhc.offline.train.config import PpoConfig, TrainConfig
from gvhc.offline.train.easy_reference import stepping_in_place
from gvhc.offline.train.env import TrackingEnv
from gvhc.offline.train.export import ExportError, export_policy
from gvhc.offline.train.gains import tracking_drive
from gvhc.offline.train.tracking import Frame, reference_on_robot, rewards, terminated
from gvhc.offline.train.train import TrainError, train
from tests.replay_helpers import gvhc

TINY = TrainConfig(num_envs=8, threads=2, ppo=PpoConfig(num_steps_per_env=8, actor_hidden=(32, 32),
                                                        critic_hidden=(32, 32), save_interval=1))


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run directory: a short reference (standing, then stepping in place, simulated) and a scene whose
    height field collides (flat where the robot is, a 10 cm block 1 m ahead)."""
    d = tmp_path_factory.mktemp("train_run")
    stepping_in_place(d, stand_s=0.5, step_s=0.5)
    H = np.zeros((101, 101))
    H[45:56, 70:80] = 0.1
    write_hfield(d / "scene_motion.hfield", H)
    g1 = mjcf_path(load_robot_config("g1_29dof").mjcf)
    (d / "scene_motion.xml").write_text(scene_xml([], g1, np.zeros(3), np.array([1.0, 0, 0, 0]),
                                                  hfield=(d / "scene_motion.hfield", H, -2.0, -2.0, 0.04)))
    return d


def _frame(pos: np.ndarray, quat: np.ndarray) -> Frame:
    z = np.zeros_like(pos)
    return Frame(pos, quat, z, z)


def test_perfect_tracking_earns_every_weight_and_a_drifted_robot_still_tracks_its_posture() -> None:
    rng = np.random.default_rng(0)
    pos = rng.normal(size=(3, 5, 3))
    quat = np.tile([1.0, 0, 0, 0], (3, 5, 1))
    cfg = TrainConfig().rewards
    q = np.zeros((3, 29))
    r = rewards(_frame(pos, quat), _frame(pos, quat), 0, q, q, q, q - 1, q + 1, cfg)
    for k in ("anchor_pos", "anchor_ori", "body_pos", "body_ori", "body_lin_vel", "body_ang_vel"):
        np.testing.assert_allclose(r[k], getattr(cfg, f"{k}_weight"))
    # the robot 1 m off and turned 90 degrees, in the same posture: body terms still perfect, anchor not
    yaw = np.pi / 2
    Rz = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    moved = (pos - pos[:, :1]) @ Rz.T + pos[:, :1] + np.array([1.0, 0.0, 0.0])
    qz = np.tile([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)], (3, 5, 1))
    on_robot, quat_on_robot = reference_on_robot(_frame(pos, quat), _frame(moved, qz), 0)
    np.testing.assert_allclose(on_robot, moved, atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(quat_on_robot * qz, -1)), 1.0, atol=1e-12)
    r = rewards(_frame(pos, quat), _frame(moved, qz), 0, q, q, q, q - 1, q + 1, cfg)
    np.testing.assert_allclose(r["body_pos"], cfg.body_pos_weight)
    assert (r["anchor_pos"] < 0.5 * cfg.anchor_pos_weight).all()
    # a fallen robot (anchor 0.5 m lower) terminates; the perfect one does not
    ee = np.array([1, 2])
    fallen = pos.copy()
    fallen[:, 0, 2] -= 0.5
    assert not terminated(_frame(pos, quat), _frame(pos, quat), 0, ee, TrainConfig().terminations).any()
    assert terminated(_frame(pos, quat), _frame(fallen, quat), 0, ee, TrainConfig().terminations).all()


def test_the_environment_observes_exactly_what_the_runtime_will_feed(run_dir: Path) -> None:
    """One definition of the observation: the env's actor vector for a robot equals the runtime builder's
    for the same state, frame and last action (noise off)."""
    env = TrackingEnv(run_dir / "reference.npz", replace(TINY, num_envs=3))
    try:
        env.step(torch.full((3, 29), 0.1))
        p, m = env.pool, env.motion
        obs = env._layout(env.actor_terms(noise=False))
        ids = np.arange(29)
        builder = ObservationBuilder(env.policy_config, ids, env.default_q)
        for i in range(3):
            f = env.frame[i]
            state = RobotState(t=0.0, tick=0, q=p.qpos[i, p.qpos_adr], dq=p.qvel[i, p.dof_adr], tau_est=np.zeros(29),
                               quat_wxyz=p.qpos[i, 3:7], gyro=p.qvel[i, 3:6], acc=np.zeros(3))
            ctx = ObsContext(np.zeros(3), env.action[i].copy(), motion_joint_pos=m.joint_pos[f],
                             motion_joint_vel=m.joint_vel[f], motion_anchor_quat_wxyz=m.body_quat_w[f, env.anchor])
            np.testing.assert_allclose(builder.build(state, ctx), obs[i], rtol=1e-6, atol=1e-6)
    finally:
        env.close()


def test_train_export_run_the_chain_is_unbroken(run_dir: Path, tmp_path: Path) -> None:
    ck = train(run_dir, 2, TINY, out=tmp_path / "train")  # on the scene's height field (scene_motion.xml)
    info = json.loads((tmp_path / "train" / "train.json").read_text())
    assert info["scene"].endswith("scene_motion.xml") and info["iterations"] == [0, 1]
    assert list((tmp_path / "train").glob("events.out.tfevents.*")), "TensorBoard scalars"
    # resume continues the iteration count; a checkpoint of another reference is refused
    ck2 = train(run_dir, 1, TINY, out=tmp_path / "train", resume=ck)
    assert ck2.name == "model_2.pt"
    other = tmp_path / "other"
    other.mkdir()
    stepping_in_place(other, stand_s=0.3, step_s=0.3)
    with pytest.raises(TrainError, match="another reference"):
        train(other, 1, TINY, out=tmp_path / "other_train", resume=ck2)

    onnx_path = export_policy(ck2, tmp_path / "policy.onnx")
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("policy")) == ["policy.onnx"]
    model = onnx.load(str(onnx_path))
    assert not any(init.data_location == onnx.TensorProto.EXTERNAL for init in model.graph.initializer)
    meta = {p.key: p.value for p in model.metadata_props}
    kp, kd, scale = tracking_drive(load_robot_config("g1_29dof"), 10.0, 2.0, 0.25, TINY.gains)
    assert [float(x) for x in meta["joint_stiffness"].split(",")] == kp.tolist()  # full precision, not rounded
    assert [float(x) for x in meta["action_scale"].split(",")] == scale.tolist()
    assert meta["observation_names"] == "command,motion_anchor_ori_b,base_ang_vel,joint_pos,joint_vel,actions"
    assert meta["anchor_body_name"] == "pelvis" and meta["decimation"] == "4"

    # the runtime reads it alone (no YAML); the reference inside it is the one trained on
    pol = OnnxPolicy(onnx_path)
    ref = np.load(run_dir / "reference.npz")
    np.testing.assert_allclose(pol.motion_table.joint_pos, ref["joint_pos"], atol=1e-6)
    log = tmp_path / "run.mcap"
    proc = gvhc("run", "--policy", onnx_path, "--lockstep", "--duration", "2.5", "--schedule", "stand@0,run@1",
                "--scene", run_dir / "scene_motion.xml", "--log", log, "--no-status")
    assert proc.returncode == 0, proc.stderr
    data = read_log(log)
    assert json.loads(data.metadata["run_options"])["pd_model"] == "implicit"  # the drive it trained with
    # a 3-iteration policy may well fall (safety then damps); what matters is that the runtime fed it the
    # reference frame by frame, in the slots training used
    k = len(data.policy["tick"])
    assert k >= 10
    frames = np.minimum(np.arange(k), len(ref["joint_pos"]) - 1)
    np.testing.assert_allclose(data.policy["obs"][:, :29], ref["joint_pos"][frames], atol=1e-5)


def test_export_refuses_what_is_not_a_tracking_checkpoint(tmp_path: Path) -> None:
    bad = tmp_path / "model.pt"
    torch.save({"actor_state_dict": {}}, bad)
    with pytest.raises(ExportError, match="not a gvhc tracking checkpoint"):
        export_policy(bad, tmp_path / "p.onnx")
    (tmp_path / "junk.pt").write_text("no")
    with pytest.raises(ExportError, match="not a torch checkpoint"):
        export_policy(tmp_path / "junk.pt", tmp_path / "p.onnx")


def test_export_mjlab_writes_what_its_converter_and_loader_read(run_dir: Path, tmp_path: Path) -> None:
    import mujoco

    from gvhc.offline.train.mjlab_export import export_mjlab

    out = export_mjlab(run_dir, tmp_path / "mjlab", name="easy")
    ref = np.load(run_dir / "reference.npz")
    rows = np.loadtxt(out / "motion.csv", delimiter=",")
    assert rows.shape == (len(ref["joint_pos"]), 3 + 4 + 29)
    np.testing.assert_allclose(rows[:, 3:7], ref["body_quat_w"][:, 0][:, [1, 2, 3, 0]], atol=1e-8)  # xyzw
    np.testing.assert_allclose(rows[:, 7:], ref["joint_pos"], atol=1e-8)
    npz = np.load(out / "motion.npz")
    assert {"fps", "joint_pos", "joint_vel", "body_pos_w", "body_quat_w", "body_lin_vel_w", "body_ang_vel_w"} <= set(npz.files)
    m = mujoco.MjModel.from_xml_path(str(out / "terrain.xml"))  # stands alone, next to its height field
    assert m.nhfield == 1
    assert "--registry-name" in (out / "README.md").read_text()


def test_stand_goes_to_the_references_first_frame_inside_the_soft_limits() -> None:
    from gvhc.controllers.policy import stand_pose
    from gvhc.offline.reference import Reference
    from gvhc.offline.train.policy_spec import policy_config_for

    robot = load_robot_config("g1_29dof")
    T = 3
    first = robot.q_default.copy()
    first[3] = 0.9  # left knee bent further
    first[18] = 99.0  # left elbow far past its limit
    motion = Reference(50.0, robot.joint_names, ("pelvis",), (), np.tile(first, (T, 1)), np.zeros((T, 29)),
                       np.zeros((T, 1, 3)), np.tile([1.0, 0, 0, 0], (T, 1, 1)), np.zeros((T, 1, 3)),
                       np.zeros((T, 1, 3)), np.zeros((T, 0), bool), np.zeros((T, 0)))
    kp, kd, scale = tracking_drive(robot, 10.0, 2.0, 0.25, "stand")
    cfg = policy_config_for(robot, TrainConfig(), motion, kp, kd, scale)
    q = stand_pose(robot, cfg, first)
    assert q[3] == 0.9
    assert q[18] == robot.q_upper[18] - robot.safety.soft_limit_margin_rad
    np.testing.assert_array_equal(stand_pose(robot, cfg), np.clip(robot.q_default, robot.q_lower + 0.01,
                                                                   robot.q_upper - 0.01))
