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
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mjlab_train import TASK, VELOCITY_TASK, make_env, train  # noqa: E402  (the one home of the training run)

from mjlab.rl import RslRlVecEnvWrapper  # noqa: E402


def record(motion: Path | None, policy, steps: int, task: str) -> dict[str, np.ndarray]:
    env = make_env(motion, 1, play=True, device="cpu", task=task)
    wrapped = RslRlVecEnvWrapper(env)
    obs = wrapped.get_observations()
    robot = env.scene["robot"]
    gyro, vel = env.scene["robot/imu_ang_vel"], env.scene["robot/imu_lin_vel"]  # what base_ang/lin_vel read
    keys = ("joint_pos_biased", "joint_pos", "joint_vel", "pelvis_quat_w", "gyro", "lin_vel", "obs", "action",
            "time_step" if motion is not None else "command")
    rows: dict[str, list] = {k: [] for k in keys}
    pelvis = robot.body_names.index("pelvis")
    for _ in range(steps):
        with torch.no_grad():
            action = policy(obs)
        rows["joint_pos_biased"].append(robot.data.joint_pos_biased[0].numpy().copy())
        rows["joint_pos"].append(robot.data.joint_pos[0].numpy().copy())
        rows["joint_vel"].append(robot.data.joint_vel[0].numpy().copy())
        rows["pelvis_quat_w"].append(robot.data.body_link_quat_w[0, pelvis].numpy().copy())
        rows["gyro"].append(gyro.data[0].numpy().copy())
        rows["lin_vel"].append(vel.data[0].numpy().copy())
        if motion is not None:
            rows["time_step"].append(int(env.command_manager.get_term("motion").time_steps[0]))
        else:
            rows["command"].append(env.command_manager.get_command("twist")[0].numpy().copy())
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
    for name, task, motion in (("", TASK, a.motion), ("velocity_", VELOCITY_TASK, None)):
        out = a.out / f"{name}policy.onnx"
        a.out.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix="mjlab_fixture_") as tmp:
            onnx, policy = train(motion, Path(tmp), a.iterations, a.num_envs, a.seed, task=task)
            shutil.copy(onnx, out)
        np.savez_compressed(a.out / f"{name}observations.npz", **record(motion, policy, a.steps, task))
        print(f"wrote {out} and {a.out / f'{name}observations.npz'}")


if __name__ == "__main__":
    main()
