"""`make bench-train`: tracking-environment speed, and a CPU training run that must end in a policy that
keeps the G1 up for its reference's length in `gvhc run`.

    .venv/bin/python bench/bench_train.py                       # speed, then train (50 min) + export + run
    .venv/bin/python bench/bench_train.py --speed-only          # environment steps per second only
    .venv/bin/python bench/bench_train.py --checkpoint CK.pt    # export + evaluate an earlier run

Speed: TrackingEnv.step (physics, rewards, resets, observations; no learning) with 256 environments and
2 MuJoCo threads, on flat ground and on a reconstructed scene (RUN_DIR/scene_reference.xml and its reference;
`make demo` writes out/demo/run; --run-dir picks another), median over repeats. The training run: a short,
easy reference made in simulation (1 s standing, 3 s of the walking policy stepping in place), PPO for at
most --minutes on this machine, export, then the exported ONNX in `gvhc run` (lockstep MuJoCo).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gvhc.offline.train.config import TrainConfig  # noqa: E402
from gvhc.offline.train.easy_reference import stepping_in_place  # noqa: E402
from gvhc.offline.train.env import TrackingEnv  # noqa: E402


def env_speed(reference: Path, scene: Path | None, num_envs: int = 256, steps: int = 20, repeats: int = 3) -> float:
    """Median environment steps per second of TrackingEnv.step with random actions (std 0.5)."""
    torch.set_num_threads(1)
    env = TrackingEnv(reference, replace(TrainConfig(), num_envs=num_envs), scene=scene)
    rates = []
    try:
        for _ in range(repeats):
            t = time.perf_counter()
            for _ in range(steps):
                env.step(0.5 * torch.randn(num_envs, env.num_actions))
            rates.append(num_envs * steps / (time.perf_counter() - t))
    finally:
        env.close()
    return statistics.median(rates)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "bench_train")
    ap.add_argument("--run-dir", type=Path, default=ROOT / "out" / "demo" / "run", help="a run with a scene")
    ap.add_argument("--minutes", type=float, default=50.0)
    ap.add_argument("--num-envs", type=int, default=256)
    ap.add_argument("--speed-only", action="store_true")
    ap.add_argument("--checkpoint", type=Path, help="skip training: export and evaluate this checkpoint")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    easy = a.out / "easy"
    if not (easy / "reference.npz").is_file():
        stepping_in_place(easy, stand_s=1.0, step_s=3.0)
    result: dict = {}
    if a.checkpoint is None:
        flat = env_speed(easy / "reference.npz", None, a.num_envs)
        print(f"environment steps/s, flat ground, {a.num_envs} envs: {flat:,.0f} (median of 3)")
        result["env_steps_per_s_flat"] = flat
        scene = next((a.run_dir / n for n in ("scene_reference.xml", "scene_motion.xml") if (a.run_dir / n).is_file()),
                     a.run_dir / "scene_reference.xml")
        if scene.is_file() and (a.run_dir / "reference.npz").is_file():
            mesh = env_speed(a.run_dir / "reference.npz", scene, a.num_envs)
            print(f"environment steps/s, reconstructed scene ({scene}), {a.num_envs} envs: {mesh:,.0f} "
                  f"(median of 3; {flat / mesh:.1f}x slower than flat)")
            result["env_steps_per_s_scene"] = mesh
        else:
            print(f"no reconstructed scene at {scene}: run `make demo` first for the scene figure")
        if a.speed_only:
            return 0
        from gvhc.offline.train.train import train

        t = time.perf_counter()
        ck = train(easy, 1_000_000, replace(TrainConfig(), num_envs=a.num_envs), scene=None, out=easy / "train",
                   max_seconds=a.minutes * 60.0)
        info = json.loads((easy / "train" / "train.json").read_text())
        print(f"trained {info['iterations'][1] + 1} iterations, {info['env_steps']:,} environment steps in "
              f"{(time.perf_counter() - t) / 60:.1f} min ({info['env_steps_per_s_with_learning']:,.0f} steps/s "
              f"with learning)")
        result["train"] = info
    else:
        ck = a.checkpoint
    from gvhc.offline.train.evaluate import evaluate_policy
    from gvhc.offline.train.export import export_policy

    onnx_path = export_policy(ck, a.out / "policy.onnx")
    ev = evaluate_policy(onnx_path, a.out / "eval")
    result["eval"] = ev
    print(f"exported {onnx_path}; in gvhc run (lockstep MuJoCo, implicit PD): kept up for the reference's "
          f"{ev['frames']} frames: {ev['kept_up']} (lowest pelvis {ev['min_pelvis_height_m']:.2f} m); joint error "
          f"{ev['joint_error_deg_mean']:.1f} deg mean (legs {ev['joint_error_deg_legs_mean']:.1f}, p95 "
          f"{ev['joint_error_deg_p95']:.1f}); pelvis position error {100 * ev['pelvis_position_error_m_mean']:.1f} cm "
          f"mean, {100 * ev['pelvis_position_error_m_max']:.1f} cm max")
    (a.out / "bench_train.json").write_text(json.dumps(result, indent=2, default=str) + "\n")
    return 0 if ev["kept_up"] else 1


if __name__ == "__main__":
    sys.exit(main())
