"""`gvhc eval motion`: the estimated motion and the reference against the synthetic benchmark's ground truth.

The run's aligned world differs from the true one by a rigid motion that no automatic alignment can know
(heading and origin): it is recovered from the camera poses
(:func:`offline.eval_reconstruction.aligned_to_truth`, with the alignment's scale times the motion's
world_scale), so the root errors include the reconstruction's own camera errors. Figures are taken at the ground truth's frame times (its fps from
synth.json); the 50 Hz reference is interpolated there (root slerp, joint splines).

  joint_mae_deg, root_pos_err_m, root_rot_err_deg   the reference (after repair), mean over frames
  motion_*                                          the same for motion.npz (per video frame, before repair)
  contact_f1                                        reference contacts vs the ground truth's, both feet;
                                                    the truth's from its own foot heights above the true
                                                    scene and foot speeds, with the same detector
  foot_penetration_max_m                            deepest reference sole point below the TRUE scene
  foot_penetration_mesh_max_m, foot_hover_contact_mesh_max_m   the same against the reconstructed mesh
                                                    (scene_motion.stl: what the repair sees)
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from gvhc.robot.config import load_robot_config
from gvhc.offline.alignment import Alignment
from gvhc.offline.contacts import ContactConfig, detect_contacts, foot_clearance, foot_speed, sole_points
from gvhc.offline.eval_reconstruction import EvalError, aligned_to_truth
from gvhc.offline.pose.estimate import Motion
from gvhc.offline.pose.interp import slerp, spline
from gvhc.offline.reference import Reference
from gvhc.offline.run_dir import RunDir
from gvhc.offline.terrain import load_height_map
from gvhc.robot.pin_model import PinModel


def _pose_errors(R: np.ndarray, t: np.ndarray, pos: np.ndarray, quat: np.ndarray, joints: np.ndarray,
                 qpos_gt: np.ndarray) -> dict:
    p_true = pos @ R.T + t
    r_true = Rotation.from_matrix(R) * Rotation.from_quat(quat, scalar_first=True)
    rot_err = (r_true.inv() * Rotation.from_quat(qpos_gt[:, 3:7], scalar_first=True)).magnitude()
    jerr = np.degrees(np.abs(joints - qpos_gt[:, 7:]))
    return {"joint_mae_deg": float(jerr.mean()), "root_pos_err_m": float(np.linalg.norm(p_true - qpos_gt[:, :3],
                                                                                         axis=1).mean()),
            "root_rot_err_deg": float(np.degrees(rot_err).mean()), "joint_mae_per_joint_deg": jerr.mean(axis=0)}


def f1(pred: np.ndarray, truth: np.ndarray) -> float:
    tp = float(np.sum(pred & truth))
    fp = float(np.sum(pred & ~truth))
    fn = float(np.sum(~pred & truth))
    return 1.0 if tp + fp + fn == 0 else 2 * tp / (2 * tp + fp + fn)


def evaluate(run: Path, gt: Path, contact_cfg: ContactConfig = ContactConfig()) -> dict:
    for name in ("robot.npz", "cameras.npz", "synth.json", "scene.ply"):
        if not (gt / name).is_file():
            raise EvalError(f"{gt / name}: missing (--gt must be a gvhc synth folder)")
    rd = RunDir(run)
    ref = Reference.load(run / "reference.npz")
    motion = Motion.load(run / "motion.npz")
    qpos_gt = np.load(gt / "robot.npz")["qpos"]
    fps_gt = float(json.loads((gt / "synth.json").read_text())["fps"])
    cams = np.load(gt / "cameras.npz")["T_world_cam"]
    if len(qpos_gt) != len(motion.t):
        raise EvalError(f"{gt}: {len(qpos_gt)} ground-truth frames, the run has {len(motion.t)}")
    al = rd.alignment  # the motion's world is the aligned world scaled by world_scale about its origin
    k = motion.world_scale
    R, t = aligned_to_truth(rd.T_cam_Y, Alignment(al.E, al.b, al.s * k, al.c * k), cams)
    cfg = load_robot_config("g1_29dof")
    if tuple(ref.joint_names) != cfg.joint_names:
        raise EvalError(f"{run / 'reference.npz'}: joint order differs from the robot config's")
    pm = PinModel(cfg)
    root = ref.body_names.index(cfg.base_body)
    t_gt = np.arange(len(qpos_gt)) / fps_gt
    t_ref = motion.t[0] + np.arange(len(ref.joint_pos)) / ref.fps
    inside = t_gt <= t_ref[-1] + 1e-9
    tg = t_gt[inside]
    ref_pos = spline(t_ref, ref.body_pos_w[:, root], tg)
    ref_quat = slerp(t_ref, ref.body_quat_w[:, root], tg)
    ref_joints = spline(t_ref, ref.joint_pos, tg)
    res = _pose_errors(R, t, ref_pos, ref_quat, ref_joints, qpos_gt[inside])
    mot = _pose_errors(R, t, motion.root_pos_w, motion.root_quat_wxyz, motion.joint_pos, qpos_gt)
    # contacts: the truth's from its own feet over the true scene
    path = qpos_gt[:, :2]
    window = (path.min(axis=0) - 1.0, path.max(axis=0) + 1.0)
    terrain_gt = load_height_map(gt / "scene.ply", 0.01, window)
    q_gt = np.stack([pm.q_pin(q[7:], q[:3], q[3:7]) for q in qpos_gt])
    soles_gt = sole_points(pm, q_gt)
    c_gt = detect_contacts(foot_clearance(soles_gt, terrain_gt), foot_speed(soles_gt, fps_gt, contact_cfg.smooth_s),
                           fps_gt, contact_cfg)
    idx = np.clip(np.rint((tg - t_ref[0]) * ref.fps).astype(np.int64), 0, len(t_ref) - 1)
    c_ref = ref.contacts[idx]
    # penetration of the reference's soles into the true scene
    q_ref = np.stack([pm.q_pin(ref.joint_pos[i], ref.body_pos_w[i, root], ref.body_quat_w[i, root])
                      for i in range(len(ref.joint_pos))])
    soles = sole_points(pm, q_ref) @ R.T + t
    clear_true = terrain_gt.clearance(soles)
    out = {
        "joint_mae_deg": res["joint_mae_deg"], "root_pos_err_m": res["root_pos_err_m"],
        "root_rot_err_deg": res["root_rot_err_deg"], "contact_f1": f1(c_ref, c_gt[inside]),
        "foot_penetration_max_m": float(max(0.0, -clear_true.min())),
        "foot_penetration_mesh_max_m": float(max(0.0, -ref.foot_clearance_m.min())),
        "foot_hover_contact_mesh_max_m": float(np.max(np.where(ref.contacts, ref.foot_clearance_m, -np.inf),
                                                      initial=0.0)),
        "motion_joint_mae_deg": mot["joint_mae_deg"], "motion_root_pos_err_m": mot["root_pos_err_m"],
        "motion_root_rot_err_deg": mot["root_rot_err_deg"],
        "frames_trusted": int(motion.trusted.sum()), "frames": int(len(motion.t)), "world_scale": k,
        "fit_ms_median": float(np.median(motion.fit_ms[1:])) if len(motion.t) > 1 else float(motion.fit_ms[0]),
        "joint_mae_per_joint_deg": {n: round(float(v), 3) for n, v in zip(cfg.joint_names,
                                                                            res["joint_mae_per_joint_deg"])},
        "contact_fraction_gt": [float(c) for c in c_gt.mean(axis=0)],
        "contact_fraction_ref": [float(c) for c in ref.contacts.mean(axis=0)],
    }
    return out


def write_eval(run: Path, gt: Path, out: Path) -> dict:
    res = evaluate(run, gt)
    out.write_text(json.dumps(res, indent=2) + "\n")
    return res
