"""A reference from a logged run: what a simulated (or real, with a base pose) G1 did, as a tracking target.

The short, easy reference the CPU training benchmark uses is made this way: the shipped walking policy
run in MuJoCo with a zero velocity command stands, then steps in place — physically real by construction.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from gvhc.runtime.errors import GvhcError
from gvhc.runtime.log_reader import read_log
from gvhc.robot.config import load_robot_config
from gvhc.offline.contacts import ContactConfig, detect_contacts, foot_clearance, foot_speed, sole_points
from gvhc.offline.reference import REFERENCE_FPS, Reference, angular_velocity, body_trajectories, mujoco_body_names, resample
from gvhc.offline.terrain import HeightMap
from gvhc.robot.pin_model import PinModel

ROOT = Path(__file__).resolve().parents[2]
WALKING_POLICY = ROOT / "policies" / "unitree_rl_gym_g1.onnx"
WALKING_CONFIG = ROOT / "configs" / "policies" / "unitree_rl_gym_g1.yaml"


def reference_from_log(log: Path, start_s: float = 0.0, end_s: float | None = None, robot: str = "g1_29dof",
                       fps: float = REFERENCE_FPS) -> Reference:
    """The logged joints and base pose (the simulator's ground truth) over [start_s, end_s] of run time, at
    fps, on flat ground at z = 0, with the run's own start as the origin of time."""
    data = read_log(log)
    gt = data.ground_truth
    if len(gt.get("tick", [])) < 2:
        raise GvhcError(f"{log}: no base pose in the log (ground truth): a reference needs the robot's world pose")
    rc = load_robot_config(robot)
    tick_of = {int(k): i for i, k in enumerate(data.state["tick"])}
    rows = [(i, tick_of[int(k)]) for i, k in enumerate(gt["tick"]) if int(k) in tick_of]
    g_idx, s_idx = (np.array(x) for x in zip(*rows))
    t = data.state["t"][s_idx] - data.state["t"][0]
    end = t[-1] if end_s is None else min(end_s, t[-1])
    keep = (t >= start_s - 1e-9) & (t <= end + 1e-9)
    if keep.sum() < 3:
        raise GvhcError(f"{log}: fewer than 3 logged ticks in [{start_s}, {end}] s")
    t, g_idx, s_idx = t[keep], g_idx[keep], s_idx[keep]
    tt, pos, quat, joints = resample(t - t[0], gt["pos_w"][g_idx], gt["quat_wxyz"][g_idx], data.state["q"][s_idx], fps)
    pm = PinModel(rc)
    q = np.stack([pm.q_pin(joints[i], pos[i], quat[i]) for i in range(len(tt))])
    body_names = mujoco_body_names(rc)
    body_pos, body_quat = body_trajectories(pm, q, body_names)
    flat = HeightMap(z=np.zeros((2, 2)), x0=-1e3, y0=-1e3, cell=2e3)
    soles = sole_points(pm, q)
    clearance = foot_clearance(soles, flat)
    cc = ContactConfig()
    contacts = detect_contacts(clearance, foot_speed(soles, fps, cc.smooth_s), fps, cc)
    dt = 1.0 / fps
    return Reference(fps=fps, joint_names=rc.joint_names, body_names=body_names, contact_bodies=tuple(rc.foot_bodies),
                     joint_pos=joints, joint_vel=np.gradient(joints, dt, axis=0), body_pos_w=body_pos,
                     body_quat_w=body_quat, body_lin_vel_w=np.gradient(body_pos, dt, axis=0),
                     body_ang_vel_w=angular_velocity(body_quat, fps), contacts=contacts, foot_clearance_m=clearance)


def stepping_in_place(out_dir: Path, stand_s: float = 1.0, step_s: float = 3.0, vx: float = 0.3) -> Path:
    """OUT_DIR/reference.npz: stand_s of standing, then step_s of the walking policy stepping in place
    (MuJoCo, lockstep, its upper body held at the default pose). vx: the velocity command that keeps it
    in place (with the arms bent it drifts backwards at about 0.3 m/s under a zero command). Returns the
    reference path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    log = out_dir / "source_run.mcap"
    # the walking policy holds the upper body still; held where STAND leaves it (the robot's default pose)
    # rather than at its config's zeros, so the reference has no arm swing for the tracker to chase
    import yaml

    rc = load_robot_config("g1_29dof")
    pcfg = yaml.safe_load(WALKING_CONFIG.read_text())
    pcfg["hold"]["q"] = [float(rc.q_default[rc.index_of(n)]) for n in pcfg["hold"]["joint_names"]]
    source_cfg = out_dir / "source_policy.yaml"
    source_cfg.write_text(yaml.safe_dump(pcfg, sort_keys=False))
    engage = 2.0  # STAND settles for 2 s before the walking policy engages
    cmd = [sys.executable, "-m", "gvhc.app.cli", "run", "--lockstep", "--policy", str(WALKING_POLICY),
           "--policy-config", str(source_cfg), "--command", f"vx={vx}", "--schedule", f"stand@0,run@{engage}",
           "--duration", str(engage + step_s + 0.1), "--log", str(log), "--no-status"]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if proc.returncode != 0:
        raise GvhcError(f"the source run failed: {proc.stderr[-2000:]}")
    ref = reference_from_log(log, engage - stand_s, engage + step_s)
    path = out_dir / "reference.npz"
    ref.save(path)
    return path
