"""`gvhc eval reconstruction`: the reconstruction against the benchmark's ground truth.

Camera ATE/RPE after a rigid (not scaled: the pipeline's own scale is being judged) alignment of the
estimated camera poses in the aligned frame to the true ones; gravity error between the aligned up axis
and the true one; scale error of the alignment against the true metres per registration unit (frame 0's
true over input depth), and, with registration error in them, from a similarity fitted to the camera
centres and from camera-path lengths; mesh accuracy (mesh surface to the true surface), completeness (the
true surface the pipeline meant to cover - seen by a frame within the meshing radius of the robot in that
frame, eq. 16 - to the mesh), their mean as Chamfer distance, and the F-score at 5 cm; the mesh figures once more
with the true scale (its shape alone). All of it in the alignment's world and, once estimate-motion has run, the
headline figures again in the motion's world (``motion_world``: the scale every later stage uses).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from gvhc.runtime.errors import GvhcError
from gvhc.offline.alignment import Alignment
from gvhc.offline.registration import load_registration
from gvhc.offline.similarity import sim_parts


def aligned_to_truth(T_cam_Y: np.ndarray, al: Alignment, T_world_cam_gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rigid (R (3,3), t (3,)) taking the pipeline's aligned frame to the true world, from the registered frames.

    From the full camera poses, not the centres alone: a short, nearly straight camera path leaves a
    centres-only fit free to spin about it. Rotation: chordal mean of the per-frame rotations. Not scaled,
    so the pipeline's own scale is what gets judged.
    """
    ok = np.isfinite(T_cam_Y[:, 0, 0])
    _, R_Y_cam, C_Y = sim_parts(np.linalg.inv(T_cam_Y[ok]))  # camera poses in Y (per-frame scale dropped)
    C_est = al.apply(C_Y)
    R_est = np.einsum("ij,njk->nik", al.E, R_Y_cam)  # camera axes, aligned frame
    U, _, Vt = np.linalg.svd(np.einsum("nij,nkj->ik", T_world_cam_gt[ok, :3, :3], R_est))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return R, (T_world_cam_gt[ok, :3, 3] - C_est @ R.T).mean(axis=0)


def distance_to_boxes(points_w: np.ndarray, props: list[dict]) -> np.ndarray:
    """Distance [m] of (N, 3) world points to the benchmark's surfaces: the floor z = 0 and its box props
    (synth.json: center, half, yaw, pitch - yaw about z, then pitch about the new y)."""
    from scipy.spatial.transform import Rotation

    best = np.abs(points_w[:, 2])
    for p in props:
        R = Rotation.from_euler("ZY", [p["yaw"], p["pitch"]]).as_matrix()
        q = np.abs((points_w - np.array(p["center"])) @ R) - np.array(p["half"])
        best = np.minimum(best, np.abs(np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)))
    return best


def _seen_surface(gt: Path, cams_gt: np.ndarray, robot_xy: np.ndarray, radius_m: float, per_frame: int = 20000
                  ) -> tuple[np.ndarray, np.ndarray]:
    """True world points of the static scene the ground-truth point maps show, a sample per frame:
    (all (N, 3), those within radius_m horizontally of the robot in their frame (M, 3)) - the second is what
    eq. 15-16 pool, so the region the pipeline means to cover."""
    g = np.load(gt / "geometry.npz")
    points, valid = g["points"], g["valid"]  # an NpzFile reads the whole array on every g[key]
    masks = np.load(gt / "masks.npz")["masks"]
    rng = np.random.default_rng(0)
    every, near = [], []
    for t in range(len(cams_gt)):
        pts = points[t][valid[t] & ~masks[t]].astype(np.float64)
        if len(pts) > per_frame:
            pts = pts[rng.choice(len(pts), per_frame, replace=False)]
        w = pts @ cams_gt[t, :3, :3].T + cams_gt[t, :3, 3]
        every.append(w)
        near.append(w[np.linalg.norm(w[:, :2] - robot_xy[t], axis=1) < radius_m])
    return np.concatenate(every), np.concatenate(near)


def _frame0_scale(run: Path, gt: Path) -> float:
    """Metres per registration unit, the scale a perfect alignment would find: true over input depth,
    median over frame 0's valid static pixels (the registration's world is camera 0 in its input units)."""
    src = Path(json.loads((run / "inputs.json").read_text())["inputs"])
    est = np.load(src / "geometry.npz")
    ok = est["valid"][0] & ~np.load(gt / "masks.npz")["masks"][0]
    # the registration's units are frame 0's depth with its bend undone
    p_est = load_registration(run / "registration.npz").unbent(0, est["points"][0][ok])
    z_gt = np.load(gt / "geometry.npz")["points"][0][ok][:, 2]
    good = p_est[:, 2] > 1e-6
    return float(np.median(z_gt[good] / p_est[good, 2]))


class EvalError(GvhcError, FileNotFoundError):
    """A ground-truth or run folder lacks a file the evaluation needs (for the scene or the motion)."""


GT_FILES = ("cameras.npz", "geometry.npz", "masks.npz", "scene.ply", "robot.npz", "synth.json")
RUN_FILES = ("registration.npz", "alignment.npz")


def check_inputs(run: Path, gt: Path) -> None:
    """Every file the evaluation reads, before any work: a missing one is named, with what makes it."""
    for name in GT_FILES:
        if not (gt / name).is_file():
            raise EvalError(f"{gt / name}: missing (--gt must be a gvhc synth folder: it writes {', '.join(GT_FILES)})")
    for name in RUN_FILES:
        if not (run / name).is_file():
            raise EvalError(f"{run / name}: missing (run gvhc reconstruct on {run} first)")


def _world_scale(run: Path) -> float | None:
    """estimate-motion's world_scale (the motion's world: the aligned world scaled about its origin), or None
    where the run has no motion yet."""
    if not (run / "motion.npz").is_file():
        return None
    with np.load(run / "motion.npz") as m:
        return float(m["world_scale"]) if "world_scale" in m.files else None


def evaluate(run: Path, gt: Path, radius_m: float = 1.0) -> dict:
    """The figures of the scene in the alignment's world (the keys at the top level) and, where the run has a
    motion, in the motion's world as well (``motion_world``: the one scale the reference, the training scene
    and the deployment share: the alignment's scale refined by the whole fitted G1)."""
    import trimesh

    check_inputs(run, gt)

    cams_gt = np.load(gt / "cameras.npz")["T_world_cam"]
    T = np.load(run / "registration.npz")["T_cam_world"]
    a = np.load(run / "alignment.npz")
    al = Alignment(a["E"], a["b"], float(a["s"]), a["c"])
    mesh = trimesh.load(run / "scene.stl")
    v, _ = trimesh.sample.sample_surface(mesh, 200000, seed=0)
    dense, _ = trimesh.sample.sample_surface(mesh, 1000000, seed=1)
    scene = trimesh.load(gt / "scene.ply")
    samples, _ = trimesh.sample.sample_surface(scene, 400000, seed=0)
    path = np.load(gt / "robot.npz")["qpos"][:, :2]
    seen, seen_near = _seen_surface(gt, cams_gt, path, radius_m)
    # the region the pipeline meant to cover: true surface seen by a frame within the radius of the robot
    # in that frame (eq. 16). The looser region - seen by any frame, within the radius of the robot's path
    # anywhere - also asks for floor a frame showed while the robot was elsewhere; reported beside it
    # bounded queries: an unbounded nearest neighbour of a sample far from every seen point costs a search of
    # much of the tree (100 s for 400k samples against 1M points); only "within 2 cm" is asked
    near = lambda pts: cKDTree(pts).query(samples, distance_upper_bound=0.02)[0] < 0.02  # noqa: E731
    truth = samples[near(seen_near)]
    truth_path = samples[(cKDTree(path).query(samples[:, :2])[0] < radius_m) & near(seen)]
    props = json.loads((gt / "synth.json").read_text())["props"]
    # the pipeline's metric scale against the truth: registration units are frame 0's depth units, so
    # the true factor to metres is the ratio of true to input depth in frame 0 (1 for exact geometry)
    s_true = _frame0_scale(run, gt) if (run / "inputs.json").is_file() else float("nan")
    scene_truth = _SceneTruth(cams_gt, T, v, dense, truth, truth_path, props, s_true)
    res = scene_truth.scores(al)
    k = _world_scale(run)
    if k is not None:
        # the motion's world: the aligned world and its mesh scaled by k about the aligned origin
        m = scene_truth.scores(Alignment(al.E, al.b, k * al.s, k * al.c), mesh_scale=k)
        res["motion_world"] = {"world_scale": k, **{key: m[key] for key in MOTION_WORLD_KEYS}}
    return res


MOTION_WORLD_KEYS = ("ate_m", "scale_err_rel", "scale_err_centres_rel", "chamfer_m", "fscore_5cm",
                     "chamfer_path_region_m", "fscore_5cm_path_region")


@dataclass(frozen=True, slots=True)
class _SceneTruth:
    """What one evaluation compares against, computed once: the true cameras (T, 4, 4), the registration's
    T_cam_world (T, 4, 4), the mesh's surface samples in its own world (accuracy: v (N, 3); completeness:
    dense (M, 3)), the true surface the pipeline meant to cover (truth, truth_path (K, 3)), the props and the
    true metres per registration unit."""

    cams_gt: np.ndarray
    T: np.ndarray
    v: np.ndarray
    dense: np.ndarray
    truth: np.ndarray
    truth_path: np.ndarray
    props: list[dict]
    s_true: float

    def _mesh(self, s: float, R_: np.ndarray, t_: np.ndarray, truth: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, float]:
        d_acc = distance_to_boxes(s * self.v @ R_.T + t_, self.props)  # exact: true-surface samples would add their spacing
        d_comp = cKDTree(s * self.dense @ R_.T + t_).query(truth)[0]
        prec, rec = float((d_acc < 0.05).mean()), float((d_comp < 0.05).mean())
        return d_acc, d_comp, 0.0 if prec + rec == 0 else 2 * prec * rec / (prec + rec)

    def scores(self, al: Alignment, mesh_scale: float = 1.0) -> dict:
        """The figures for the cameras through ``al`` and the mesh scaled by mesh_scale about the origin."""
        cams_gt, T, s_true = self.cams_gt, self.T, self.s_true
        ok = np.isfinite(T[:, 0, 0])
        _, R_Y_cam, C_Y = sim_parts(np.linalg.inv(T[ok]))  # camera poses in Y; per-frame depth scales dropped
        C_est = al.apply(C_Y)  # camera centres, aligned frame
        C_gt = cams_gt[ok, :3, 3]
        seg_est = np.linalg.norm(np.diff(C_est, axis=0), axis=1).sum()
        seg_gt = np.linalg.norm(np.diff(C_gt, axis=0), axis=1).sum()
        R, t = aligned_to_truth(T, al, cams_gt)
        err = np.linalg.norm(C_est @ R.T + t - C_gt, axis=1)
        # RPE on consecutive registered frames: the relative motion in the earlier camera's axes, metric
        R_gt = cams_gt[ok, :3, :3]
        rel_t_e = np.einsum("nji,nj->ni", R_Y_cam[:-1], C_Y[1:] - C_Y[:-1]) * al.s
        rel_t_g = np.einsum("nji,nj->ni", R_gt[:-1], C_gt[1:] - C_gt[:-1])
        rpe_t = np.linalg.norm(rel_t_e - rel_t_g, axis=1)
        rel_e = np.einsum("nji,njk->nik", R_Y_cam[:-1], R_Y_cam[1:])
        rel_g = np.einsum("nji,njk->nik", R_gt[:-1], R_gt[1:])
        cos = (np.einsum("nij,nij->n", rel_e, rel_g) - 1) / 2
        rpe_r = np.degrees(np.arccos(np.clip(cos, -1, 1)))
        true_up = cams_gt[0][:3, :3].T @ np.array([0.0, 0.0, 1.0])
        gravity = float(np.degrees(np.arccos(np.clip(al.up_in_Y @ true_up, -1.0, 1.0))))
        # mesh vs the true scene, in the true world via the camera alignment. Accuracy: samples of the mesh
        # surface against the whole true surface; completeness: the true surface the pipeline meant to cover,
        # i.e. seen (within 2 cm of a true static point of some frame) and within the meshing radius of the
        # robot's path; what no frame showed cannot be asked of it
        d_acc, d_comp, f5 = self._mesh(mesh_scale, R, t, self.truth)
        _, d_comp_p, f5_p = self._mesh(mesh_scale, R, t, self.truth_path)
        # the mesh once more with the true scale: its shape alone, apart from the automatic scale
        if np.isfinite(s_true):
            fixed = Alignment(al.E, al.b, s_true, al.c)
            R_s, t_s = aligned_to_truth(T, fixed, cams_gt)
            k = s_true / al.s  # this world -> the corrected one: a scaling about the aligned origin
            d_acc_s, d_comp_s, f5_s = self._mesh(k * mesh_scale, R_s, t_s - k * al.c @ R_s.T + fixed.c @ R_s.T,
                                                 self.truth)
        else:
            d_acc_s, d_comp_s, f5_s = d_acc, d_comp, f5
        # the scale a similarity fitted to the camera centres asks for: registration error included (the
        # path of a hand-held camera is short, so a few cm of ATE move it by percent)
        A, B = C_est @ R.T, C_gt
        s_fit = float(((A - A.mean(0)) * (B - B.mean(0))).sum() / ((A - A.mean(0)) ** 2).sum())
        return {
            "ate_m": float(np.sqrt(np.mean(err ** 2))),
            "ate_scale_fitted": False,
            "rpe_trans_m": float(np.mean(rpe_t)),
            "rpe_rot_deg": float(np.mean(rpe_r)),
            "gravity_err_deg": gravity,
            "scale_err_rel": float(abs(al.s / s_true - 1.0)),
            "scale_err_centres_rel": float(abs(1.0 / s_fit - 1.0)),  # true = s_fit x estimated
            "scale_err_path_rel": float(abs(seg_est / seg_gt - 1.0)),
            "chamfer_m": float(0.5 * (d_acc.mean() + d_comp.mean())),
            "accuracy_m": float(np.median(d_acc)),
            "completeness_m": float(np.median(d_comp)),
            "fscore_5cm": f5,
            "precision_5cm": float((d_acc < 0.05).mean()),
            "recall_5cm": float((d_comp < 0.05).mean()),
            "chamfer_path_region_m": float(0.5 * (d_acc.mean() + d_comp_p.mean())),
            "fscore_5cm_path_region": f5_p,
            "chamfer_scale_fitted_m": float(0.5 * (d_acc_s.mean() + d_comp_s.mean())),
            "fscore_5cm_scale_fitted": f5_s,
            "frames_registered": int(ok.sum()),
            "frames": int(len(ok)),
        }


def write_eval(run: Path, gt: Path, out: Path) -> dict:
    res = evaluate(run, gt)
    out.write_text(json.dumps(res, indent=2) + "\n")
    return res
