"""Train a G1 tracking policy with mjlab 1.6.0 itself, on a local motion file. Runs in the mjlab venv
(`make setup-mjlab`); `gvhc train RUN --engine mjlab` calls it, and so does scripts/mjlab_fixtures.py.

The task is mjlab's own `Mjlab-Tracking-Flat-Unitree-G1-No-State-Estimation` (observations a G1 measures:
no base linear velocity, no anchor position) with mjlab's G1 actuators. With --task (OUT/mjlab/task.json,
written by `gvhc train --engine mjlab`) it becomes the GVHC task (scripts/mjlab_gvhc_task.py): the run's
height field as the terrain (else mjlab's plane) and the CPU environment's domain randomisation; what mjlab
compiled and registered is written to OUT/mjlab_env.json. Without --task: mjlab's plane and randomisation.
mjlab's runner writes its checkpoints and TensorBoard logs under OUT/logs and, at each save, an ONNX with its
metadata: OUT/policy.onnx is the last one, the file `gvhc run` reads as it is.
One line per iteration on stdout: `iteration I/N  steps/s S  reward R  eta E s`.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from dataclasses import asdict
from pathlib import Path

import torch

import mjlab.tasks  # noqa: F401  (registers the tasks)
from mjlab.envs import ManagerBasedRlEnv
from mjlab.rl import MjlabOnPolicyRunner, RslRlVecEnvWrapper
from mjlab.tasks.registry import load_env_cfg, load_rl_cfg, load_runner_cls

TASK = "Mjlab-Tracking-Flat-Unitree-G1-No-State-Estimation"
VELOCITY_TASK = "Mjlab-Velocity-Flat-Unitree-G1"  # its actor observes base_lin_vel: a simulation-only policy


def make_env(motion: Path | None, num_envs: int, play: bool, device: str, task: str = TASK,
             task_file: Path | None = None) -> ManagerBasedRlEnv:
    """mjlab's env of ``task``; motion: the tracking task's motion file (None for the velocity task);
    task_file: the GVHC task's terrain and randomisation (scripts/mjlab_gvhc_task.py), None for mjlab's own."""
    cfg = load_env_cfg(task, play=play)
    if task_file is not None:
        from mjlab_gvhc_task import apply_task

        print(f"terrain in mjlab: {apply_task(cfg, task_file)}", flush=True)
    if play:
        # mjlab's anchor term reads the true torso pose and its joint_pos term the encoders, with a startup
        # bias of up to 0.01 rad: a robot has only its encoders, so a recorded play runs without that bias
        cfg.events.pop("encoder_bias", None)
    if motion is not None:
        cfg.commands["motion"].motion_file = str(motion)
    cfg.scene.num_envs = num_envs
    return ManagerBasedRlEnv(cfg=cfg, device=device)


def train(motion: Path | None, out: Path, iterations: int, num_envs: int, seed: int, *, device: str = "cpu",
          resume: Path | None = None, max_minutes: float | None = None, task: str = TASK,
          task_file: Path | None = None):
    """Train, save, and copy the last exported ONNX to OUT/policy.onnx; returns (that path, the inference
    policy)."""
    torch.manual_seed(seed)
    env = make_env(motion, num_envs, play=False, device=device, task=task, task_file=task_file)
    if task_file is not None:
        from mjlab_gvhc_task import describe_env

        out.mkdir(parents=True, exist_ok=True)
        info = describe_env(env)
        (out / "mjlab_env.json").write_text(json.dumps(info, indent=2, default=str) + "\n")
        t = info["terrain"]
        shapes = ", ".join(f"{h['nrow']}x{h['ncol']} z {h['z_min']:.3f}..{h['z_max']:.3f} m" for h in t["hfields"])
        print(f"terrain compiled: {len(t['hfields'])} height field geom(s) ({shapes or 'none'}), planes "
              f"{t['planes']}, env origins {t['env_origins'] if len(t['env_origins']) <= 2 else len(t['env_origins'])}"
              f"; randomisation terms {sorted(info['events'])}", flush=True)
    rl = load_rl_cfg(task)
    rl.max_iterations = iterations
    rl.seed = seed
    rl.logger = "tensorboard"
    wrapped = RslRlVecEnvWrapper(env, clip_actions=rl.clip_actions)
    log_dir = out / "logs"
    log_dir.mkdir(parents=True, exist_ok=True)
    runner_cls = load_runner_cls(task) or MjlabOnPolicyRunner
    kwargs = {"registry_name": None} if task == TASK else {}
    runner = runner_cls(wrapped, asdict(rl), str(log_dir), device, **kwargs)
    if resume is not None:
        runner.load(str(resume))
    t0 = time.perf_counter()
    steps_per_it = num_envs * rl.num_steps_per_env
    for it in range(iterations):  # one learn() call per iteration: a progress line and a time limit
        t = time.perf_counter()
        runner.learn(num_learning_iterations=1, init_at_random_ep_len=(it == 0 and resume is None))
        dt = time.perf_counter() - t
        # rsl-rl's learn() leaves the counter on the iteration it ran, and opens a new log writer per call
        runner.current_learning_iteration += 1
        runner.logger.init_logging_writer = lambda: None
        rewards = list(getattr(runner.logger, "rewbuffer", []))
        reward = sum(rewards) / len(rewards) if rewards else float("nan")  # mean episode return, last 100
        eta = dt * (iterations - it - 1)
        print(f"iteration {it + 1}/{iterations}  steps/s {steps_per_it / dt:.0f}  reward {reward:.3f}  "
              f"eta {eta:.0f} s", flush=True)
        if max_minutes is not None and time.perf_counter() - t0 > 60.0 * max_minutes:
            print(f"stopping at the time limit ({max_minutes:g} min)", flush=True)
            break
    runner.save(str(log_dir / "model_final.pt"))
    onnx = sorted(log_dir.rglob("*.onnx"), key=os.path.getmtime)
    if not onnx:
        raise SystemExit(f"mjlab's runner wrote no ONNX under {log_dir}")
    shutil.copy(onnx[-1], out / "policy.onnx")
    policy = runner.get_inference_policy(device=device)
    env.close()
    return out / "policy.onnx", policy


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--motion", type=Path, required=True, help="motion.npz in mjlab's layout (gvhc export-mjlab)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--iterations", type=int, default=1000)
    ap.add_argument("--num-envs", type=int, default=4096)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--resume", type=Path, help="a checkpoint (model_*.pt) to continue from")
    ap.add_argument("--max-minutes", type=float)
    ap.add_argument("--task", type=Path, help="the GVHC task file (task.json: terrain, randomisation)")
    a = ap.parse_args()
    onnx, _ = train(a.motion, a.out, a.iterations, a.num_envs, a.seed, device=a.device, resume=a.resume,
                    max_minutes=a.max_minutes, task_file=a.task)
    print(f"wrote {onnx}", flush=True)


if __name__ == "__main__":
    main()
