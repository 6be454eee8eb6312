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
from mjlab_train import make_env, train  # noqa: E402  (the one home of the training run)

from mjlab.rl import RslRlVecEnvWrapper  # noqa: E402


def record(motion: Path, policy, steps: int) -> dict[str, np.ndarray]:
    env = make_env(motion, 1, play=True, device="cpu")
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
    a.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="mjlab_fixture_") as tmp:
        onnx, policy = train(a.motion, Path(tmp), a.iterations, a.num_envs, a.seed)
        shutil.copy(onnx, a.out / "policy.onnx")
    onnx = a.out / "policy.onnx"
    np.savez_compressed(a.out / "observations.npz", **record(a.motion, policy, a.steps))
    print(f"wrote {onnx} and {a.out / 'observations.npz'}")


if __name__ == "__main__":
    main()
