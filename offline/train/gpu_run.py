"""`gvhc train-gpu RUN` (`make train-gpu`): the whole GPU run of issue 19 item 4 in one command.

  1. train RUN_DIR/reference.npz with `gvhc train --engine mjlab`'s path (offline/train/mjlab_engine.py) on the
     run's scene, on the GPUs given (none: the CPU, said plainly, with how slow);
  2. evaluate mjlab's ONNX with the project's evaluation in `gvhc run` on the run's scene_reference.xml;
  3. judge it (offline/train/acceptance.py: kept up over the whole reference, pelvis error mean < 10 cm, joint
     error mean < 5 deg) and print the training steps/s and the wall times;
  4. only when accepted: copy the ONNX to POLICIES/g1_tracking_<sha12>.onnx with its sidecar JSON (the
     reference's sha256, the figures, how it was made; offline/train/policy_sidecar.py), which `make demo`
     deploys when the reference it recovers has that sha256.
OUT/train_gpu.json holds the same record, accepted or not.
"""

from __future__ import annotations

import json
import re
import subprocess
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

from gvhc.offline.train.acceptance import DEPLOY_SCENE, Verdict, criteria_record, judge
from gvhc.offline.train.evaluate import PolicyNeverRan
from gvhc.offline.train.mjlab_engine import CPU_ENVS, evaluate_in_run_scene, train_mjlab
from gvhc.offline.train.mjlab_task import run_scene
from gvhc.offline.train.policy_sidecar import publish, sha256_file
from gvhc.runtime.errors import GvhcError

ROOT = Path(__file__).resolve().parents[2]
POLICIES = ROOT / "policies"
ITERATION = re.compile(r"^iteration (\d+)/(\d+)\s+steps/s (\d+)")
WALK_STEPS = (1e8, 1e9)  # environment steps a walking reference needs (issue 19's estimate)
EVAL_KEYS = ("kept_up", "policy_steps_tracked", "frames", "min_pelvis_height_m", "joint_error_deg_mean",
             "joint_error_deg_legs_mean", "joint_error_deg_p95", "pelvis_position_error_m_mean",
             "pelvis_position_error_m_max", "pelvis_height_error_m_mean", "safety_events_during_tracking",
             "run_exit_reason", "scene")
TASK = ("Mjlab-Tracking-Flat-Unitree-G1-No-State-Estimation as the GVHC task (the run's height field, the CPU "
        "environment's randomisation)")
LOCK_PACKAGES = ("mjlab", "mujoco", "mujoco-warp", "rsl-rl-lib", "warp-lang")


@dataclass
class Progress:
    """The training's progress lines, passed on; the iterations' steps/s kept."""

    say: Callable[[str], None]
    rates: list[float] = field(default_factory=list)

    def __call__(self, line: str) -> None:
        m = ITERATION.match(line)
        if m:
            self.rates.append(float(m.group(3)))
        self.say(line)

    def steps_per_s(self) -> float | None:
        """The mean over the iterations after the first (which holds the warm-up), or the one there is."""
        rates = self.rates[1:] or self.rates
        return sum(rates) / len(rates) if rates else None


def device_name(gpus: str | None) -> str:
    if not gpus:
        return "cpu"
    try:
        out = subprocess.run(["nvidia-smi", "--query-gpu=index,name", "--format=csv,noheader"], capture_output=True,
                             text=True, timeout=30).stdout
    except (OSError, subprocess.TimeoutExpired):
        return f"cuda (GPUs {gpus})"
    names = dict(line.split(", ", 1) for line in out.strip().splitlines() if ", " in line)
    chosen = list(names) if gpus == "all" else gpus.split(",")
    return "; ".join(f"GPU {i}: {names.get(i, '?')}" for i in chosen)


def _versions() -> dict:
    pins = {}
    for line in (ROOT / "requirements-mjlab.lock").read_text().splitlines():
        name, _, ver = line.partition("==")
        if name.strip().lower() in LOCK_PACKAGES:
            pins[name.strip().lower()] = ver.strip()
    return pins


def _git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return out.stdout.strip() or None


def _duration(seconds: float) -> str:
    hours = seconds / 3600.0
    return f"{hours:.1f} h" if hours < 48 else f"{hours / 24:.0f} days"


def _never_ran(e: PolicyNeverRan, scene: Path | None, out: Path) -> dict:
    summary = json.loads((out / "eval" / "eval_run.json").read_text())
    result = {k: None for k in EVAL_KEYS}
    result.update(kept_up=False, policy_steps_tracked=0, frames=e.frames, run_exit_reason=e.exit_reason,
                  min_pelvis_height_m=summary.get("min_base_height_m"), scene=str(scene) if scene else None)
    return result


def _record(sha: str, reference: Path, scene: Path | None, result: dict, verdict: Verdict, training: dict) -> dict:
    """OUT/train_gpu.json, and the sidecar's body when accepted."""
    return {
        "reference_sha256": sha,
        "reference": {"file": str(reference), "frames": result["frames"]},
        "scene": {"file": str(scene) if scene else None, "sha256": sha256_file(scene) if scene else None},
        "evaluation": {k: result.get(k) for k in EVAL_KEYS},
        "acceptance": {**criteria_record(), "accepted": verdict.accepted, "failures": list(verdict.failures)},
        "training": {"engine": "mjlab", "versions": _versions(), "task": TASK, **training, "git_commit": _git_commit(),
                     "date_utc": datetime.now(timezone.utc).isoformat(timespec="seconds")},
    }


def train_gpu(run_dir: Path, *, gpus: str | None, num_envs: int | None, iterations: int,
              max_minutes: float | None = None, resume: Path | None = None, seed: int = 1, out: Path | None = None,
              policies: Path = POLICIES, command: str = "", say: Callable[[str], None] = print) -> Verdict:
    """Train, evaluate, judge, and publish when accepted; returns the verdict (see the module's text)."""
    t0 = time.perf_counter()
    run_dir = Path(run_dir)
    reference = run_dir / "reference.npz"
    if not reference.is_file():
        raise GvhcError(f"{reference} is missing: `make demo` writes out/demo/run/reference.npz (or give RUN= a run "
                        f"directory with a reference.npz)")
    sha = sha256_file(reference)
    out = Path(out) if out else run_dir / "train_mjlab"
    scene = run_scene(run_dir)
    say(f"train-gpu: {reference} (sha256 {sha[:12]}...), scene {scene or 'none: flat ground'}")
    if scene is None or scene.name != DEPLOY_SCENE:
        say(f"train-gpu: {run_dir} has no {DEPLOY_SCENE}: what this trains cannot be accepted (the acceptance is "
            f"judged in the deployment scene)")
    if not gpus:
        say("train-gpu: NO GPU (GPUS is empty): this is the CPU path, far too slow to train a walk (below): it "
            "trains, evaluates and reports, and publishes only an accepted policy")
    device = device_name(gpus)
    progress = Progress(say)
    t_train = time.perf_counter()
    onnx = train_mjlab(run_dir, out, iterations=iterations, num_envs=num_envs, seed=seed, gpus=gpus,
                       max_minutes=max_minutes, resume=resume, scene="auto", say=progress)
    train_s = time.perf_counter() - t_train
    say(f"train-gpu: evaluating {onnx} in gvhc run ({scene or 'flat ground'})")
    try:
        result = evaluate_in_run_scene(onnx, run_dir, out, "auto")
    except PolicyNeverRan as e:  # the G1 fell in STAND: a result (not accepted), not an error
        result = _never_ran(e, scene, out)
    verdict = judge(result)
    total_s = time.perf_counter() - t0
    rate = progress.steps_per_s()
    envs = num_envs or (CPU_ENVS if not gpus else 4096)
    say(f"train-gpu: {len(progress.rates)} iterations x {envs} envs on {device}: "
        f"{'n/a' if rate is None else f'{rate:.0f}'} env steps/s (iterations after the first), training wall time "
        f"{train_s:.0f} s, total {total_s:.0f} s")
    if rate:
        say(f"train-gpu: at {rate:.0f} steps/s, the 10^8-10^9 steps a walking reference needs take "
            f"{_duration(WALK_STEPS[0] / rate)} to {_duration(WALK_STEPS[1] / rate)}")
    record = _record(sha, reference, scene, result, verdict, {
        "device": device, "gpus": gpus or None, "num_envs": envs, "iterations": len(progress.rates),
        "iterations_asked": iterations, "max_minutes": max_minutes, "seed": seed,
        "resume": str(resume) if resume else None, "steps_per_s": rate, "train_wall_s": round(train_s, 1),
        "total_wall_s": round(total_s, 1), "command": command, "out": str(out)})
    (out / "train_gpu.json").write_text(json.dumps(record, indent=2, default=str) + "\n")
    say(f"train-gpu: {verdict.line()}")
    if verdict.accepted:
        dst, side = publish(onnx, policies, f"g1_tracking_{sha[:12]}", record)
        say(f"train-gpu: published {dst} and {side}: `make demo` deploys it for this reference")
    else:
        say(f"train-gpu: nothing copied to {policies} ({out / 'train_gpu.json'} has the figures)")
    return verdict
