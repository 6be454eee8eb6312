"""`gvhc eval reconstruction`: the reconstruction against the benchmark's ground truth.

Camera ATE/RPE after a rigid (not scaled: the pipeline's own scale is being judged) alignment of the
estimated camera centres in the aligned frame to the true ones; gravity error between the aligned up axis
and the true one; scale error |s_true / s_est - 1| from camera-path lengths; mesh Chamfer distance and
F-score at 5 cm against the true scene surface, inside the region the pipeline meant to cover (within
the meshing radius of the robot's path).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from offline.alignment import Alignment


def evaluate(run: Path, gt: Path, radius_m: float = 1.0) -> dict:
    import trimesh

    cams_gt = np.load(gt / "cameras.npz")["T_world_cam"]
    T = np.load(run / "registration.npz")["T_cam_world"]
    a = np.load(run / "alignment.npz")
    al = Alignment(a["E"], a["b"], float(a["s"]), a["c"])
    ok = np.isfinite(T[:, 0, 0])
    C_est = al.apply(np.linalg.inv(T[ok])[:, :3, 3])  # camera centres, aligned frame
    C_gt = cams_gt[ok, :3, 3]
    seg_est = np.linalg.norm(np.diff(C_est, axis=0), axis=1).sum()
    seg_gt = np.linalg.norm(np.diff(C_gt, axis=0), axis=1).sum()
    # rigid alignment aligned-frame -> true world from the full camera poses (a short, nearly straight camera
    # path leaves a centres-only fit free to spin about it): chordal mean of the per-frame rotations
    R_est = np.einsum("ij,njk->nik", al.E, np.linalg.inv(T[ok])[:, :3, :3])  # camera axes in the aligned frame
    U, _, Vt = np.linalg.svd(np.einsum("nij,nkj->ik", cams_gt[ok, :3, :3], R_est))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    t = (C_gt - C_est @ R.T).mean(axis=0)
    err = np.linalg.norm(C_est @ R.T + t - C_gt, axis=1)
    # RPE on consecutive registered frames: relative motion in the true vs estimated camera frames
    Tw_est = np.linalg.inv(T[ok])
    Tw_gt = np.linalg.inv(cams_gt[0]) @ cams_gt[ok]
    rel_e = np.linalg.inv(Tw_est[:-1]) @ Tw_est[1:]
    rel_g = np.linalg.inv(Tw_gt[:-1]) @ Tw_gt[1:]
    rpe_t = np.linalg.norm(rel_e[:, :3, 3] * al.s - rel_g[:, :3, 3], axis=1)
    cos = (np.einsum("nij,nij->n", rel_e[:, :3, :3], rel_g[:, :3, :3]) - 1) / 2
    rpe_r = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    true_up = cams_gt[0][:3, :3].T @ np.array([0.0, 0.0, 1.0])
    gravity = float(np.degrees(np.arccos(np.clip(al.up_in_Y @ true_up, -1.0, 1.0))))
    # mesh vs the true scene, in the true world via the camera alignment
    mesh = trimesh.load(run / "scene.stl")
    v = np.asarray(mesh.vertices) @ R.T + t
    scene = trimesh.load(gt / "scene.ply")
    samples, _ = trimesh.sample.sample_surface(scene, 200000, seed=0)
    path = np.load(gt / "robot.npz")["qpos"][:, :2]
    near = cKDTree(path).query(samples[:, :2])[0] < radius_m
    truth = samples[near]
    d_acc = cKDTree(truth).query(v)[0]
    d_comp = cKDTree(v).query(truth)[0]
    prec, rec = float((d_acc < 0.05).mean()), float((d_comp < 0.05).mean())
    return {
        "ate_m": float(np.sqrt(np.mean(err ** 2))),
        "ate_scale_fitted": False,
        "rpe_trans_m": float(np.mean(rpe_t)),
        "rpe_rot_deg": float(np.mean(rpe_r)),
        "gravity_err_deg": gravity,
        "scale_err_rel": float(abs(seg_est / seg_gt - 1.0)),
        "chamfer_m": float(0.5 * (d_acc.mean() + d_comp.mean())),
        "accuracy_m": float(np.median(d_acc)),
        "completeness_m": float(np.median(d_comp)),
        "fscore_5cm": 0.0 if prec + rec == 0 else 2 * prec * rec / (prec + rec),
        "frames_registered": int(ok.sum()),
        "frames": int(len(ok)),
    }


def write_eval(run: Path, gt: Path, out: Path) -> dict:
    res = evaluate(run, gt)
    out.write_text(json.dumps(res, indent=2) + "\n")
    return res
