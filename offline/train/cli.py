"""`gvhc train`, `gvhc export`, `gvhc reference-from-run`: argparse only; heavy imports wait for the command."""

from __future__ import annotations

import argparse
from pathlib import Path


def cmd_train(a: argparse.Namespace) -> int:
    if a.engine == "mjlab":
        return _train_mjlab(a)
    from dataclasses import replace

    from gvhc.offline.train.config import TrainConfig
    from gvhc.offline.train.train import train

    cfg = TrainConfig.load(a.config) if a.config else TrainConfig()
    over = {k: v for k, v in (("num_envs", a.num_envs), ("threads", a.threads), ("seed", a.seed)) if v is not None}
    cfg = replace(cfg, **over)
    scene = None if a.flat else (a.scene if a.scene else "auto")
    ck = train(a.run_dir, a.iterations, cfg, reference=a.reference, scene=scene, out=a.out, resume=a.resume,
               max_seconds=a.max_minutes * 60.0 if a.max_minutes else None)
    print(f"final checkpoint: {ck}")
    return 0


def _train_mjlab(a: argparse.Namespace) -> int:
    import sys

    from gvhc.offline.train.mjlab_engine import evaluate_in_run_scene, train_mjlab
    from gvhc.runtime.errors import ConfigError

    unsupported = [f for f, v in (("--threads", a.threads), ("--config", a.config), ("--reference", a.reference))
                   if v is not None]
    if unsupported:
        raise ConfigError(f"--engine mjlab: {', '.join(unsupported)} not taken (mjlab's task trains RUN_DIR/"
                          f"reference.npz with its own G1 actuators and settings, the CPU environment's "
                          f"randomisation and the scene's height field)")
    if a.flat and a.scene:
        raise ConfigError("--flat and --scene: give one (--flat trains on mjlab's plane)")
    scene = None if a.flat else (a.scene if a.scene else "auto")
    out = a.out or a.run_dir / "train_mjlab"
    onnx = train_mjlab(a.run_dir, out, iterations=a.iterations, num_envs=a.num_envs,
                       seed=a.seed if a.seed is not None else 1, gpus=a.gpus, max_minutes=a.max_minutes,
                       resume=a.resume, scene=scene, say=lambda m: print(m, file=sys.stderr, flush=True))
    print(f"wrote {onnx}: gvhc run --policy {onnx}")
    r = evaluate_in_run_scene(onnx, a.run_dir, out, scene)
    where = f"in {r['scene']}" if r["scene"] else f"on flat ground ({'--flat' if a.flat else 'the run has no scene'})"
    print(f"evaluated {where}: {'kept the G1 up' if r['kept_up'] else 'did not keep the G1 up'} over "
          f"{r['policy_steps_tracked']}/{r['frames']} frames; joint error {r['joint_error_deg_mean']:.1f} deg mean, "
          f"pelvis {100 * r['pelvis_position_error_m_mean']:.1f} cm mean ({out / 'eval' / 'eval.json'})")
    return 0


def cmd_train_gpu(a: argparse.Namespace) -> int:
    import shlex
    import sys

    from gvhc.offline.train.gpu_run import POLICIES, train_gpu

    train_gpu(a.run_dir, gpus=a.gpus, num_envs=a.num_envs, iterations=a.iterations, max_minutes=a.max_minutes,
              resume=a.resume, seed=a.seed, out=a.out, policies=a.policies or POLICIES,
              command=a.command or shlex.join(["gvhc", *sys.argv[1:]]),
              say=lambda m: print(m, flush=True))
    return 0


def cmd_export(a: argparse.Namespace) -> int:
    from gvhc.offline.train.export import export_policy

    out = export_policy(a.checkpoint, a.out)
    print(f"wrote {out} ({out.stat().st_size} bytes): gvhc run --policy {out}")
    return 0


def cmd_reference_from_run(a: argparse.Namespace) -> int:
    from gvhc.offline.train.easy_reference import reference_from_log, stepping_in_place

    if a.log:
        a.out.mkdir(parents=True, exist_ok=True)
        ref = reference_from_log(a.log, a.start, a.end)
        path = a.out / "reference.npz"
        ref.save(path)
    else:
        path = stepping_in_place(a.out, a.stand, a.step, a.vx)
    print(f"wrote {path}")
    return 0


def cmd_export_mjlab(a: argparse.Namespace) -> int:
    from gvhc.offline.train.mjlab_export import export_mjlab

    out = export_mjlab(a.run_dir, a.out, a.name)
    print(f"wrote {out}/ (motion.csv, motion.npz, README.md with the mjlab commands)")
    return 0


def add_train_parsers(sub) -> None:
    t = sub.add_parser("train", help="train a tracking policy on RUN_DIR/reference.npz (rsl-rl PPO in MuJoCo)")
    t.add_argument("run_dir", type=Path)
    t.add_argument("--engine", choices=["gvhc", "mjlab"], default="gvhc",
                   help="gvhc: the project's CPU trainer; mjlab: mjlab 1.6.0 itself, in its venv (make setup-mjlab)")
    t.add_argument("--gpus", help="--engine mjlab: a GPU index (default: the CPU)")
    t.add_argument("--iterations", type=int, default=1000)
    t.add_argument("--max-minutes", type=float, help="stop after this long (at an iteration boundary)")
    t.add_argument("--num-envs", type=int)
    t.add_argument("--threads", type=int, help="MuJoCo worker threads (default 2)")
    t.add_argument("--seed", type=int)
    t.add_argument("--config", type=Path, help="a train_config.json to start from")
    t.add_argument("--reference", type=Path, help="default RUN_DIR/reference.npz")
    t.add_argument("--scene", type=Path, help="terrain (default RUN_DIR/scene_reference.xml, else scene_motion.xml, when present)")
    t.add_argument("--flat", action="store_true", help="flat ground, no scene")
    t.add_argument("--out", type=Path, help="default RUN_DIR/train")
    t.add_argument("--resume", type=Path, help="a checkpoint of this run to continue from")
    t.set_defaults(func=cmd_train)

    g = sub.add_parser("train-gpu", help="make train-gpu: train RUN_DIR's reference with mjlab on the GPUs, evaluate "
                       "it on scene_reference.xml, and ship it to policies/ only when accepted")
    g.add_argument("run_dir", type=Path)
    g.add_argument("--gpus", help="0, 0,1 or all (default: none, the CPU path, said plainly)")
    g.add_argument("--num-envs", type=int, help="default 4096 on a GPU, 8 on the CPU")
    g.add_argument("--iterations", type=int, default=30000, help="mjlab's own default for the G1 tracking task")
    g.add_argument("--max-minutes", type=float, help="stop training after this long (at an iteration boundary)")
    g.add_argument("--resume", type=Path, help="a checkpoint (model_*.pt) to continue from")
    g.add_argument("--seed", type=int, default=1)
    g.add_argument("--out", type=Path, help="default RUN_DIR/train_mjlab")
    g.add_argument("--policies", type=Path, help="where an accepted policy goes (default the project's policies/)")
    g.add_argument("--command", help="how it was invoked, for the sidecar (make train-gpu passes its own line)")
    g.set_defaults(func=cmd_train_gpu)

    e = sub.add_parser("export", help="a training checkpoint -> a single-file ONNX `gvhc run` reads alone")
    e.add_argument("checkpoint", type=Path)
    e.add_argument("--out", type=Path, required=True)
    e.set_defaults(func=cmd_export)

    mj = sub.add_parser("export-mjlab", help="the run's reference and terrain in mjlab's forms, for GPU training")
    mj.add_argument("run_dir", type=Path)
    mj.add_argument("--out", type=Path, required=True)
    mj.add_argument("--name", help="motion name in the registry (default: the run directory's name)")
    mj.set_defaults(func=cmd_export_mjlab)

    r = sub.add_parser("reference-from-run", help="a reference from a logged run (default: simulate the walking "
                       "policy standing, then stepping in place)")
    r.add_argument("out", type=Path, help="directory for reference.npz")
    r.add_argument("--log", type=Path, help="an MCAP log with the base pose (simulator ground truth)")
    r.add_argument("--start", type=float, default=0.0, help="--log: first second")
    r.add_argument("--end", type=float, default=None, help="--log: last second")
    r.add_argument("--stand", type=float, default=1.0, help="seconds of standing")
    r.add_argument("--step", type=float, default=3.0, help="seconds of stepping in place")
    r.add_argument("--vx", type=float, default=0.3, help="the walking policy's command that keeps it in place")
    r.set_defaults(func=cmd_reference_from_run)
