"""The reference motion a tracking policy follows: 50 Hz, joint and body trajectories, foot contacts (§4.5).

From RUN_DIR/motion.npz (per video frame) and RUN_DIR/scene_motion.stl (the scene mesh in the motion's
world, written by estimate-motion):
  1. resample to 50 Hz (trackers step one frame per 0.02 s whatever the file says): root position by cubic
     spline, root orientation by slerp, joints by cubic spline; optionally a standing lead-in before the
     first frame (``lead_in_s``, :mod:`offline.lead_in`), for a motion that starts mid-stride;
  2. foot contacts from foot height above the scene mesh and foot speed (:mod:`offline.contacts`);
  3. contact-aware repair (:mod:`offline.repair`): joints in limits, no self-collision, feet on the mesh;
  4. forward kinematics of every body; velocities by finite differences.

RUN_DIR/reference.npz, the tracking format mjlab and BeyondMimic read (wxyz quaternions, world = the
motion's world: the run's aligned world scaled by motion.npz's world_scale, the frame of
scene_motion.stl / scene_motion.xml):
  fps () 50; joint_pos, joint_vel (T, 29) [rad, rad/s] in ``joint_names`` order (the MJCF's = SDK order);
  body_pos_w (T, B, 3) [m], body_quat_w (T, B, 4) wxyz, body_lin_vel_w (T, B, 3) [m/s],
  body_ang_vel_w (T, B, 3) [rad/s, world axes], in ``body_names`` order (the MJCF's / MuJoCo's body
  order, world excluded; body 0 is the root, pelvis); contacts (T, 2) bool for ``contact_bodies``;
  foot_clearance_m (T, 2) after repair.
RUN_DIR/reference.json: the parameters and the repair report.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from gvhc.runtime.errors import GvhcError
from gvhc.robot.config import RobotConfig, load_robot_config
from gvhc.offline.contacts import ContactConfig, detect_contacts, foot_clearance, foot_speed, sole_points
from gvhc.offline.lead_in import add_lead_in, heading_only, stance_root_z
from gvhc.offline.pose.estimate import Motion
from gvhc.offline.pose.interp import continuous_quat, slerp, spline
from gvhc.offline.repair import RepairConfig, repair
from gvhc.offline.terrain import load_height_map
from gvhc.robot.pin_model import PinModel

REFERENCE_FPS = 50.0


class ReferenceError(GvhcError, ValueError):
    """A motion or reference file is unusable (too short, wrong layout)."""


@dataclass(frozen=True)
class ReferenceConfig:
    fps: float = REFERENCE_FPS
    contacts: ContactConfig = field(default_factory=ContactConfig)
    repair: RepairConfig = field(default_factory=RepairConfig)
    do_repair: bool = True
    terrain_cell_m: float = 0.01
    lead_in_s: float = 0.0  # > 0: that long a standing lead-in before the first frame (offline/lead_in.py)


@dataclass(frozen=True)
class Reference:
    fps: float
    joint_names: tuple[str, ...]
    body_names: tuple[str, ...]
    contact_bodies: tuple[str, ...]
    joint_pos: np.ndarray
    joint_vel: np.ndarray
    body_pos_w: np.ndarray
    body_quat_w: np.ndarray
    body_lin_vel_w: np.ndarray
    body_ang_vel_w: np.ndarray
    contacts: np.ndarray
    foot_clearance_m: np.ndarray

    @property
    def n_frames(self) -> int:
        return len(self.joint_pos)

    def select_bodies(self, bodies: tuple[str, ...]) -> Reference:
        """The same motion with only ``bodies``' trajectories, in that order (names must be in body_names),
        arrays float64: what the training environment tracks."""
        idx = [self.body_names.index(b) for b in bodies]
        f64 = lambda a: np.asarray(a, dtype=np.float64)  # noqa: E731
        return replace(self, body_names=tuple(bodies), joint_pos=f64(self.joint_pos), joint_vel=f64(self.joint_vel),
                       body_pos_w=f64(self.body_pos_w[:, idx]), body_quat_w=f64(self.body_quat_w[:, idx]),
                       body_lin_vel_w=f64(self.body_lin_vel_w[:, idx]), body_ang_vel_w=f64(self.body_ang_vel_w[:, idx]))

    def save(self, path: Path) -> None:
        d = asdict(self)
        for k in ("joint_names", "body_names", "contact_bodies"):
            d[k] = np.array(d[k])
        d["fps"] = np.array(self.fps)
        np.savez(path, **d)

    @staticmethod
    def load(path: Path) -> Reference:
        if not path.is_file():
            raise ReferenceError(f"{path}: missing (run gvhc estimate-motion or gvhc reference build)")
        z = np.load(path)
        missing = [k for k in Reference.__dataclass_fields__ if k not in z.files]
        if missing:
            raise ReferenceError(f"{path}: not a gvhc reference (missing {', '.join(missing)})")
        kw = {k: z[k] for k in Reference.__dataclass_fields__}
        kw["fps"] = float(kw["fps"])
        for k in ("joint_names", "body_names", "contact_bodies"):
            kw[k] = tuple(str(n) for n in kw[k])
        return Reference(**kw)


def mujoco_body_names(cfg: RobotConfig) -> tuple[str, ...]:
    """The MJCF's bodies in MuJoCo's order, world excluded (the order the tracking environments use)."""
    import mujoco

    from gvhc.robot.assets import mjcf_path

    spec = mujoco.MjSpec.from_file(str(mjcf_path(cfg.mjcf)))
    spec.compiler.discardvisual = True
    m = spec.compile()
    return tuple(m.body(i).name for i in range(1, m.nbody))


def resample(t_src: np.ndarray, root_pos: np.ndarray, root_quat_wxyz: np.ndarray, joints: np.ndarray,
             fps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(t (N,), root_pos (N, 3), root_quat_wxyz (N, 4), joints (N, n)) at fps over [t_src[0], t_src[-1]]."""
    n = int(np.floor((t_src[-1] - t_src[0]) * fps + 1e-9)) + 1
    t = t_src[0] + np.arange(n) / fps
    return t, spline(t_src, root_pos, t), slerp(t_src, root_quat_wxyz, t), spline(t_src, joints, t)


def angular_velocity(quat_wxyz: np.ndarray, fps: float) -> np.ndarray:
    """(T, ..., 3) world-frame angular velocity [rad/s] of orientations (T, ..., 4) wxyz, by finite differences.

    Central differences inside (rotation vector of q[t+1] q[t-1]^-1 over 2 dt), one-sided at the ends.
    """
    shape = quat_wxyz.shape[:-1]
    T = shape[0]
    if T < 2:
        return np.zeros((*shape, 3))
    a = np.maximum(np.arange(T) - 1, 0)
    b = np.minimum(np.arange(T) + 1, T - 1)
    ra = Rotation.from_quat(quat_wxyz[a].reshape(-1, 4), scalar_first=True)
    rb = Rotation.from_quat(quat_wxyz[b].reshape(-1, 4), scalar_first=True)
    w = (rb * ra.inv()).as_rotvec().reshape(*shape, 3)
    return w * (fps / (b - a)).reshape(-1, *([1] * len(shape)))


def body_trajectories(pm: PinModel, q_pin: np.ndarray, body_names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(body_pos_w (T, B, 3), body_quat_w (T, B, 4) wxyz) by forward kinematics, bodies in body_names order."""
    order = [pm.body_names.index(b) for b in body_names]
    pos = np.empty((len(q_pin), len(order), 3))
    quat = np.empty((len(q_pin), len(order), 4))
    buf = np.empty((len(pm.body_names), 4, 4))
    for t, q in enumerate(q_pin):
        poses = pm.body_poses(q, out=buf)[order]
        pos[t] = poses[:, :3, 3]
        quat[t] = Rotation.from_matrix(poses[:, :3, :3]).as_quat(scalar_first=True)
    for b in range(len(order)):
        quat[:, b] = continuous_quat(quat[:, b])
    return pos, quat


def build_reference(motion: Motion, scene_mesh: Path, cfg: ReferenceConfig = ReferenceConfig(),
                    robot: str = "g1_29dof", progress: Callable[[str], None] = print) -> tuple[Reference, dict]:
    """The reference from a per-frame motion and the scene mesh (both in the motion's world)."""
    if len(motion.t) < 2:
        raise ReferenceError(f"motion has {len(motion.t)} frame(s): a reference needs at least 2")
    rc = load_robot_config(robot)
    if tuple(motion.joint_names) != rc.joint_names:
        raise ReferenceError(f"motion joint_names do not match robot {robot}'s joint order")
    pm = PinModel(rc)
    terrain = load_height_map(scene_mesh, cfg.terrain_cell_m)
    t, pos, quat, joints = resample(motion.t, motion.root_pos_w, motion.root_quat_wxyz, motion.joint_pos, cfg.fps)
    if cfg.lead_in_s > 0:
        z = stance_root_z(pm, rc.q_default, pos[0, :2], heading_only(quat[0]), terrain)
        pos, quat, joints = add_lead_in(pos, quat, joints, rc.q_default, z, cfg.lead_in_s, cfg.fps)
        t = t[0] + (np.arange(len(pos)) - (len(pos) - len(t))) / cfg.fps
    q = np.stack([pm.q_pin(joints[i], pos[i], quat[i]) for i in range(len(t))])
    soles = sole_points(pm, q)
    contacts = detect_contacts(foot_clearance(soles, terrain), foot_speed(soles, cfg.fps, cfg.contacts.smooth_s),
                               cfg.fps, cfg.contacts)
    report = None
    if cfg.do_repair:
        q, report = repair(pm, q, contacts, terrain, cfg.fps, cfg.repair)
        progress(f"reference: repaired {report.frames_ik} frames; penetration {100 * report.penetration_before_m:.1f}"
                 f" -> {100 * report.penetration_after_m:.1f} cm, hover in contact "
                 f"{100 * report.hover_in_contact_before_m:.1f} -> {100 * report.hover_in_contact_after_m:.1f} cm")
    joint_pos = np.where(pm.q_idx >= 0, q[:, np.maximum(pm.q_idx, 0)], 0.0)
    body_names = mujoco_body_names(rc)
    body_pos, body_quat = body_trajectories(pm, q, body_names)
    dt = 1.0 / cfg.fps
    ref = Reference(
        fps=cfg.fps, joint_names=rc.joint_names, body_names=body_names, contact_bodies=tuple(rc.foot_bodies),
        joint_pos=joint_pos, joint_vel=np.gradient(joint_pos, dt, axis=0), body_pos_w=body_pos,
        body_quat_w=body_quat, body_lin_vel_w=np.gradient(body_pos, dt, axis=0),
        body_ang_vel_w=angular_velocity(body_quat, cfg.fps), contacts=contacts,
        foot_clearance_m=foot_clearance(sole_points(pm, q), terrain))
    info = {"params": asdict(cfg), "frames": int(len(t)), "duration_s": float(t[-1] - t[0]),
            "lead_in_frames": int(round(cfg.lead_in_s * cfg.fps)),
            "contact_fraction": [float(c) for c in contacts.mean(axis=0)],
            "repair": asdict(report) if report is not None else None}
    return ref, info


def build_run_reference(run_dir: Path, cfg: ReferenceConfig = ReferenceConfig(),
                        progress: Callable[[str], None] = print) -> Reference:
    """RUN_DIR/motion.npz + scene_motion.stl -> RUN_DIR/reference.npz and reference.json."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1, "blas"):
        return _build_run_reference(run_dir, cfg, progress)


def _build_run_reference(run_dir: Path, cfg: ReferenceConfig, progress: Callable[[str], None]) -> Reference:
    motion = Motion.load(run_dir / "motion.npz")
    ref, info = build_reference(motion, run_dir / "scene_motion.stl", cfg, progress=progress)
    ref.save(run_dir / "reference.npz")
    (run_dir / "reference.json").write_text(json.dumps({"stage": "reference", **info}, indent=2, default=str) + "\n")
    return ref
