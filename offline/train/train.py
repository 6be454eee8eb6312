"""`gvhc train RUN_DIR`: PPO (rsl-rl) on the tracking environment; checkpoints, resume, TensorBoard.

RUN_DIR/train/ holds model_<iteration>.pt (each carries what export needs: the configs and the
reference itself), train_config.json, policy_config.json, TensorBoard event files, and train.json
(iterations, seconds, environment steps per second, the last logged rewards).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
from rsl_rl.runners import OnPolicyRunner

from gvhc.runtime.errors import GvhcError
from gvhc.offline.train.config import TrainConfig
from gvhc.offline.train.env import TrackingEnv


class TrainError(GvhcError, ValueError):
    """A training run cannot start (missing inputs, a checkpoint from another run)."""


def rsl_rl_config(cfg: TrainConfig) -> dict:
    p = cfg.ppo
    mlp = {"class_name": "MLPModel", "activation": "elu", "obs_normalization": True}
    return {
        "num_steps_per_env": p.num_steps_per_env,
        "save_interval": p.save_interval,
        "obs_groups": {"actor": ["actor"], "critic": ["critic"]},
        "algorithm": {"class_name": "PPO", "learning_rate": p.learning_rate, "num_learning_epochs": p.num_learning_epochs,
                      "num_mini_batches": p.num_mini_batches, "entropy_coef": p.entropy_coef, "gamma": p.gamma,
                      "lam": p.lam, "desired_kl": p.desired_kl, "clip_param": p.clip_param,
                      "max_grad_norm": p.max_grad_norm, "schedule": "adaptive", "value_loss_coef": 1.0,
                      "use_clipped_value_loss": True},
        "actor": {**mlp, "hidden_dims": list(p.actor_hidden),
                  "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": p.init_noise_std}},
        "critic": {**mlp, "hidden_dims": list(p.critic_hidden)},
        "logger": "tensorboard",
        "check_for_nan": True,
    }


class _Runner(OnPolicyRunner):
    """Every checkpoint, periodic ones included, carries ``infos``: what the exporter needs."""

    infos: dict | None = None

    def save(self, path: str, infos: dict | None = None) -> None:
        super().save(path, infos if infos is not None else self.infos)


def checkpoint_infos(env: TrackingEnv, rsl_cfg: dict) -> dict:
    m = env.motion
    return {
        "format": "gvhc-tracking-checkpoint/1",
        "train_config": asdict(env.train_cfg),
        "policy_config": env.policy_config.to_json(),
        "rsl_rl": rsl_cfg,
        "obs_dims": {"actor": int(env.get_observations()["actor"].shape[1]),
                     "critic": int(env.get_observations()["critic"].shape[1])},
        "reference": {"path": str(env.reference_path), "sha256": env.motion_sha256, "fps": m.fps,
                      "body_names": list(m.body_names), "joint_names": list(m.joint_names), "anchor": env.anchor,
                      **{k: getattr(m, k).astype(np.float32) for k in
                         ("joint_pos", "joint_vel", "body_pos_w", "body_quat_w", "body_lin_vel_w", "body_ang_vel_w")}},
        "scene": str(env.scene_path) if env.scene_path else None,
    }


def latest_checkpoint(train_dir: Path) -> Path:
    cks = sorted(Path(train_dir).glob("model_*.pt"), key=lambda p: int(p.stem.split("_")[1]))
    if not cks:
        raise TrainError(f"{train_dir}: no checkpoints (model_<iteration>.pt)")
    return cks[-1]


def train(run_dir: Path, iterations: int, cfg: TrainConfig = TrainConfig(), *, reference: Path | None = None,
          scene: Path | None | str = "auto", out: Path | None = None, resume: Path | None = None,
          max_seconds: float | None = None, device: str = "cpu") -> Path:
    """Train; returns the final checkpoint. scene: a scene file, None for flat ground, "auto" for
    RUN_DIR/scene_reference.xml or scene_motion.xml when there (the terrain in the reference's world)."""
    run_dir = Path(run_dir)
    reference = Path(reference) if reference else run_dir / "reference.npz"
    if not reference.is_file():
        raise TrainError(f"{reference}: no reference (gvhc estimate-motion RUN_DIR writes it)")
    if scene == "auto":  # the reference's own world: the deployment scene, else the motion's
        found = [run_dir / n for n in ("scene_reference.xml", "scene_motion.xml") if (run_dir / n).is_file()]
        scene = found[0] if found else None
    out = Path(out) if out else run_dir / "train"
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(max(1, cfg.threads))
    env = TrackingEnv(reference, cfg, scene=Path(scene) if scene else None, device=device)
    rsl_cfg = rsl_rl_config(cfg)
    (out / "train_config.json").write_text(cfg.to_json() + "\n")
    (out / "policy_config.json").write_text(json.dumps(json.loads(env.policy_config.to_json()), indent=2) + "\n")
    runner = _Runner(env, json.loads(json.dumps(rsl_cfg)), log_dir=str(out), device=device)
    runner.infos = checkpoint_infos(env, rsl_cfg)
    if resume is not None:
        ck = torch.load(resume, weights_only=False, map_location=device)
        if ck.get("infos", {}).get("reference", {}).get("sha256") != env.motion_sha256:
            raise TrainError(f"--resume {resume}: trained on another reference than {reference}")
        runner.load(str(resume))
        runner.current_learning_iteration += 1
    t0 = time.perf_counter()
    start_it = runner.current_learning_iteration
    done = 0
    # in chunks, so a time budget can end the run between iterations with a checkpoint
    chunk = iterations if max_seconds is None else max(1, min(cfg.ppo.save_interval, iterations))
    while done < iterations:
        n = min(chunk, iterations - done)
        runner.learn(n, init_at_random_ep_len=False)
        done += n
        runner.current_learning_iteration += 1
        if max_seconds is not None and time.perf_counter() - t0 >= max_seconds:
            break
    iterations = done
    seconds = time.perf_counter() - t0
    env.close()
    final = latest_checkpoint(out)
    steps = iterations * cfg.ppo.num_steps_per_env * cfg.num_envs
    (out / "train.json").write_text(json.dumps({
        "stage": "train", "iterations": [start_it, runner.current_learning_iteration - 1], "seconds": seconds,
        "env_steps": steps, "env_steps_per_s_with_learning": steps / seconds, "checkpoint": str(final),
        "reference": str(reference), "scene": str(scene) if scene else None, "num_envs": cfg.num_envs}, indent=2) + "\n")
    return final
