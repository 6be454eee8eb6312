"""Make the test fixtures of an mjlab-trained tracking policy with mjlab 1.6.0 itself (CPU). Runs in the
mjlab venv (`make setup-mjlab`), never in the project's: `make mjlab-fixtures` calls it.

1. Trains mjlab's own `Mjlab-Tracking-Flat-Unitree-G1-No-State-Estimation` task on a local motion file
   (mjlab's npz layout, written by `gvhc export-mjlab`) for a few iterations with mjlab's own runner, whose
   save() exports the ONNX and attaches mjlab's metadata: the file `gvhc run` must read as it is.
2. Plays that policy in mjlab's play configuration of the same task (no observation noise, the robot
   starting on the reference's first frame) and records, for each policy step, what the robot measures
   (joint encoders, joint velocities, the pelvis orientation, the IMU's angular velocity), the time step
   fed to the graph, the observation vector mjlab's own observation manager computed and the action of
   mjlab's own (torch) policy.

Writes OUT/policy.onnx and OUT/observations.npz.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

import mjlab.tasks  # noqa: F401  (registers the tasks)
from mjlab.envs import ManagerBasedRlEnv
from mjlab.rl import MjlabOnPolicyRunner, RslRlVecEnvWrapper
from mjlab.tasks.registry import load_env_cfg, load_rl_cfg, load_runner_cls

TASK = "Mjlab-Tracking-Flat-Unitree-G1-No-State-Estimation"


def _env(motion: Path, num_envs: int, play: bool) -> ManagerBasedRlEnv:
    cfg = load_env_cfg(TASK, play=play)
    if play:
        # mjlab's anchor term reads the true torso pose and its joint_pos term the encoders, with a startup
        # bias of up to 0.01 rad: a robot has only its encoders, so the recording runs without that bias
        cfg.events.pop("encoder_bias", None)
    cfg.commands["motion"].motion_file = str(motion)
    cfg.scene.num_envs = num_envs
    return ManagerBasedRlEnv(cfg=cfg, device="cpu")


def train(motion: Path, out: Path, iterations: int, num_envs: int, seed: int) -> tuple[Path, object]:
    torch.manual_seed(seed)
    env = _env(motion, num_envs, play=False)
    rl = load_rl_cfg(TASK)
    rl.max_iterations = iterations
    rl.seed = seed
    rl.logger = "tensorboard"
    wrapped = RslRlVecEnvWrapper(env, clip_actions=rl.clip_actions)
    log_dir = Path(tempfile.mkdtemp(prefix="mjlab_fixture_"))
    runner_cls = load_runner_cls(TASK) or MjlabOnPolicyRunner
    runner = runner_cls(wrapped, asdict(rl), str(log_dir), "cpu", registry_name=None)
    runner.learn(num_learning_iterations=iterations, init_at_random_ep_len=True)
    runner.save(str(log_dir / "model_final.pt"))
    onnx = sorted(log_dir.rglob("*.onnx"))
    if not onnx:
        raise SystemExit(f"mjlab's runner wrote no ONNX under {log_dir}")
    out.mkdir(parents=True, exist_ok=True)
    shutil.copy(onnx[-1], out / "policy.onnx")
    policy = runner.get_inference_policy(device="cpu")
    env.close()
    return out / "policy.onnx", policy


def record(motion: Path, policy, steps: int) -> dict[str, np.ndarray]:
    env = _env(motion, 1, play=True)
    wrapped = RslRlVecEnvWrapper(env)
    obs = wrapped.get_observations()
    robot = env.scene["robot"]
    cmd = env.command_manager.get_term("motion")
    imu = env.scene["robot/imu_ang_vel"]  # the gyro sensor mjlab's base_ang_vel term reads
    rows: dict[str, list] = {k: [] for k in ("joint_pos_biased", "joint_pos", "joint_vel", "pelvis_quat_w", "gyro", "time_step",
                                              "obs", "action")}
    pelvis = robot.body_names.index("pelvis")
    for _ in range(steps):
        with torch.no_grad():
            action = policy(obs)
        rows["joint_pos_biased"].append(robot.data.joint_pos_biased[0].numpy().copy())
        rows["joint_pos"].append(robot.data.joint_pos[0].numpy().copy())
        rows["joint_vel"].append(robot.data.joint_vel[0].numpy().copy())
        rows["pelvis_quat_w"].append(robot.data.body_link_quat_w[0, pelvis].numpy().copy())
        rows["gyro"].append(imu.data[0].numpy().copy())
        rows["time_step"].append(int(cmd.time_steps[0]))
        rows["obs"].append(obs["actor"][0].numpy().copy())
        rows["action"].append(action[0].numpy().copy())
        obs, *_ = wrapped.step(action)
    env.close()
    out = {k: np.asarray(v) for k, v in rows.items()}
    out["joint_names"] = np.asarray(robot.joint_names)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--motion", type=Path, required=True, help="motion.npz in mjlab's layout (gvhc export-mjlab)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--iterations", type=int, default=2)
    ap.add_argument("--num-envs", type=int, default=8)
    ap.add_argument("--steps", type=int, default=20, help="policy steps of the recorded play")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    onnx, policy = train(a.motion, a.out, a.iterations, a.num_envs, a.seed)
    np.savez_compressed(a.out / "observations.npz", **record(a.motion, policy, a.steps))
    print(f"wrote {onnx} and {a.out / 'observations.npz'}")


if __name__ == "__main__":
    main()
