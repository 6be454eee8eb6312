"""`gvhc estimate-motion`: the G1's root pose and joint angles in every frame of a run directory.

Frame 0 shows the G1 standing in its default pose (the input image of the pipeline): it is fitted from
that pose under several headings, the best kept. Every later frame starts from the previous trusted
pose extrapolated at a damped constant velocity, and the same pose is its temporal prior. Per frame:
a confidence (inlier fraction and surface coverage), and per limb group the coverage of its links;
frames below threshold (or with no camera pose or no mask) and limbs that the data contradicts are
bridged by interpolation between trusted frames.

Writes into RUN_DIR:
  motion.npz            fps, t (T,) [s], root_pos_w (T,3) [m], root_quat_wxyz (T,4), joint_pos (T,29) [rad]
                        (SDK motor order), joint_names, trusted (T,), group_trusted (T,G), group_names,
                        confidence (T,), inlier_frac, coverage, depth_scale, n_points (T,), fit_ms (T,),
                        world_scale; poses in the motion's world: the run's aligned world (z up) scaled
                        about its origin by world_scale (the G1's known size, measured by the fit, refines
                        the alignment's metric scale; 1 with refine_scale off)
  scene_motion.stl/.hfield/.xml  the scene in that world (scene.stl scaled by world_scale), a scene file
                        as `gvhc reconstruct` writes one, the G1 at the motion's first pose
  estimate_motion.json  the parameters, the timing and the per-frame summary
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from gvhc.runtime.errors import GvhcError
from gvhc.robot.config import load_robot_config
from gvhc.offline.pose.fit import FitConfig, FrameFit, FrameFitter, thin
from gvhc.offline.pose.interp import bridge, bridge_quat
from gvhc.offline.pose.model import PoseModel
from gvhc.offline.pose.visibility import Camera
from gvhc.offline.run_dir import RunDir


class MotionError(GvhcError, ValueError):
    """The run directory cannot give a motion (no usable frame, bad fps)."""


@dataclass(frozen=True)
class EstimateConfig:
    fit: FitConfig = field(default_factory=FitConfig)
    robot: str = "g1_29dof"
    n_surface_points: int = 5000
    init_headings: int = 8  # frame 0: headings tried from the default pose
    init_iters: int = 12  # per heading, coarse
    init_keep: int = 3  # headings refined
    refine_iters: int = 40  # the best heading, annealed to the fine robust scale
    init_model_to_data: float = 0.5  # weight of the model -> data term in frame 0's fit and in recoveries
    recover_iters: int = 6  # per stage of a recovery
    anchor: str = "previous"  # what weakly seen joints are held to (FitConfig.w_anchor): "previous" (the
    # prediction: slows their random walk) or "start" (frame 0's fit: stops it, keeps frame 0's errors)
    min_points: int = 60  # fewer observed points: the frame is not fitted
    min_inlier_frac: float = 0.7  # frame confidence thresholds
    min_coverage: float = 0.6
    min_group_coverage: float = 0.5  # a limb group the data contradicts is bridged
    track_inlier_frac: float = 0.5  # a fit below this does not seed the next frame
    retry_inlier_frac: float = 0.7  # a fit below this is retried from the last pose moved onto the points
    velocity_damping: float = 0.7  # fraction of the last velocity extrapolated into the next frame
    # a track lost this many frames (no trusted fit: an occluder passed, the robot left the view) is sought
    # afresh, as frame 0 is (headings, arm search), every reacquire_every frames until a fit is trusted again.
    # Without it a pillar passing in front of the robot for 10 frames lost the rest of the clip (stairs, 720p:
    # 37 of 144 frames bridged, root error 9 cm)
    reacquire_after: int = 5
    reacquire_every: int = 3
    fps: float | None = None  # default: the input video's
    refine_scale: bool = True  # measure the world's scale on the G1's known size (see world_scale)
    scale_frames: int = 24  # trusted frames sampled for it
    scale_iters: int = 15
    smooth_frames: float = 1.0  # std [frames] of the Gaussian smoothing of the bridged motion (0: none)


@dataclass(frozen=True)
class Motion:
    """Per-frame motion in the aligned world (see the module docstring for the fields)."""

    fps: float
    t: np.ndarray
    root_pos_w: np.ndarray
    root_quat_wxyz: np.ndarray
    joint_pos: np.ndarray
    joint_names: tuple[str, ...]
    trusted: np.ndarray
    group_trusted: np.ndarray
    group_names: tuple[str, ...]
    confidence: np.ndarray
    inlier_frac: np.ndarray
    coverage: np.ndarray
    depth_scale: np.ndarray
    n_points: np.ndarray
    fit_ms: np.ndarray
    world_scale: float = 1.0

    def save(self, path: Path) -> None:
        d = asdict(self)
        d["joint_names"] = np.array(self.joint_names)
        d["group_names"] = np.array(self.group_names)
        d["fps"] = np.array(self.fps)
        d["world_scale"] = np.array(self.world_scale)
        np.savez(path, **d)

    @staticmethod
    def load(path: Path) -> Motion:
        if not path.is_file():
            raise MotionError(f"{path}: missing (run gvhc estimate-motion first)")
        z = np.load(path)
        kw = {k: z[k] for k in z.files}
        kw["fps"] = float(kw["fps"])
        kw["world_scale"] = float(kw.get("world_scale", 1.0))
        kw["joint_names"] = tuple(str(n) for n in kw["joint_names"])
        kw["group_names"] = tuple(str(n) for n in kw["group_names"])
        return Motion(**kw)


def video_fps(inputs: Path) -> float:
    """The frame rate of inputs/video.mp4 (its container metadata)."""
    import imageio.v2 as iio

    path = inputs / "video.mp4"
    if not path.is_file():
        raise MotionError(f"{path}: missing (needed for the frame rate; or pass --fps)")
    reader = iio.get_reader(path)
    try:
        fps = float(reader.get_meta_data().get("fps", 0.0))
    finally:
        reader.close()
    if not fps > 0:
        raise MotionError(f"{path}: no frame rate in its metadata; pass --fps")
    return fps


class FrameSource:
    """Each frame's observed robot points in the aligned world, and its camera (one load of the point maps)."""

    def __init__(self, run: RunDir) -> None:
        self.points_cam = run.points_cam  # (T, H, W, 3): one decompression, reused
        self.valid = run.valid
        self.masks = run.masks
        self.K = run.K
        self.registration = run.registration
        self.T_world_cam = run.T_world_cam()
        self.alignment = run.alignment
        self.registered = run.registered
        T, H, W = self.masks.shape
        if self.points_cam.shape[:3] != (T, H, W) or len(self.registration.T_cam_world) != T:
            raise MotionError(f"{run.run}: point maps {self.points_cam.shape[:3]}, masks {self.masks.shape} and "
                              f"registration ({len(self.registration.T_cam_world)} frames) disagree")
        self.n_frames, self.height, self.width = T, H, W

    def camera(self, f: int) -> Camera:
        depth = np.where(self.valid[f], self.points_cam[f][..., 2], np.inf)
        return Camera(self.K[f], self.T_world_cam[f], self.width, self.height, depth, self.masks[f])

    def points(self, f: int) -> np.ndarray:
        """(N, 3) robot points of frame f in the aligned world [m] (empty when unregistered)."""
        if not self.registered[f]:
            return np.zeros((0, 3))
        sel = self.masks[f] & self.valid[f]
        return self.alignment.apply(self.registration.frame_to_world(f, self.points_cam[f][sel]))


def initial_fit(fitter: FrameFitter, model: PoseModel, pts: np.ndarray, cam: Camera, cfg: EstimateConfig,
                joints: np.ndarray | None = None) -> FrameFit:
    """Frame 0: the default pose placed over the points under ``init_headings`` headings, coarsely fitted;
    the ``init_keep`` best each get an arm search and an annealed refinement, and the lowest final cost wins
    (a side view leaves front and back close after the coarse stage only). joints: start from these joint
    angles instead of the default pose's (a lost track: the last trusted ones; from the default stance a
    walking robot's legs can settle twisted, 140 deg of hip yaw, and still fit the points)."""
    centre = np.median(pts, axis=0)
    coarse = []
    for k in range(cfg.init_headings):
        q0 = model.default_q(yaw=2 * np.pi * k / cfg.init_headings)
        if joints is not None:
            pos, quat, _ = model.split(q0)
            q0 = model.q_from(pos, quat, joints)
        q0[0:2] = centre[0:2]  # the pelvis is over the middle of the standing robot
        coarse.append(fitter.fit(pts, cam, q0, iters=cfg.init_iters, robust_m=0.08, prior_scale=0.01))
    best: FrameFit | None = None
    for r in sorted(coarse, key=lambda r: r.cost)[: cfg.init_keep]:
        q = r.q
        for group in ("left_arm", "right_arm"):  # the arms may be anywhere: a coarse search before refining
            q = search_arm(fitter, model, pts, cam, q, group)
        for rho in (0.05, 0.03, cfg.fit.robust_m):
            r = fitter.fit(pts, cam, q, iters=cfg.refine_iters // 3, robust_m=rho, prior_scale=0.01)
            q = r.q
        if best is None or r.cost < best.cost:
            best = r
    assert best is not None
    return best


# Coarse arm candidates: shoulder pitch, shoulder roll (outward, sign per side) and elbow [rad].
_ARM_GRID = (( -0.8, 0.0, 0.6), (0.0, 0.4), (0.0, 0.7, 1.4))


def search_arm(fitter: FrameFitter, model: PoseModel, pts: np.ndarray, cam: Camera, q: np.ndarray, group: str
               ) -> np.ndarray:
    """q with one arm's joints set to the best of a coarse grid (the rest held), by the robust data cost.

    The data -> model cost judges a candidate: an arm placed where the data has none hides (or leaves
    unexplained) the points it should explain, so the wrong candidates cost more.
    """
    names = model.cfg.joint_names
    side = "left" if group.startswith("left") else "right"
    slot = {k: names.index(f"{side}_{k}_joint") for k in ("shoulder_pitch", "shoulder_roll", "shoulder_yaw",
                                                           "elbow")}
    out_sign = 1.0 if side == "left" else -1.0
    best_q, best_cost = q, fitter.evaluate(pts, cam, q, 1.0).cost
    pos, quat, qm = model.split(q)
    for sp in _ARM_GRID[0]:
        for sr in _ARM_GRID[1]:
            for el in _ARM_GRID[2]:
                cand = qm.copy()
                cand[slot["shoulder_pitch"]], cand[slot["shoulder_roll"]] = sp, out_sign * sr
                cand[slot["shoulder_yaw"]], cand[slot["elbow"]] = 0.0, el
                qc = model.clamp(model.q_from(pos, quat, cand))
                c = fitter.evaluate(pts, cam, qc, 1.0).cost
                if c < best_cost:
                    best_q, best_cost = qc, c
    return best_q


def recover(fitter: FrameFitter, model: PoseModel, pts: np.ndarray, cam: Camera, last: np.ndarray, sigma: float,
            cfg: EstimateConfig) -> FrameFit:
    """Re-acquire a lost track: the last pose, its root moved so that its visible surface's median lands on
    the points' median, fitted coarse to fine (the caller keeps whichever fit costs less)."""
    from gvhc.offline.pose.visibility import visible

    R, t = model.placements(last)
    s, n = model.surface_world(R, t)
    vis = visible(s, n, cam)
    q = last.copy()
    if vis.sum() >= 10:
        q[0:3] += np.median(cam.centre_w + sigma * (pts - cam.centre_w), axis=0) - np.median(s[vis], axis=0)
    r = fitter.fit(pts, cam, q, q_prior=last, sigma0=sigma, sigma_prior=sigma, iters=cfg.recover_iters,
                   robust_m=0.05, prior_scale=0.1)
    return fitter.fit(pts, cam, r.q, q_prior=last, sigma0=r.sigma, sigma_prior=sigma, iters=cfg.recover_iters,
                      prior_scale=0.1)


def measure_scale(model: PoseModel, src: FrameSource, q_all: np.ndarray, ok: np.ndarray, cfg: EstimateConfig
                  ) -> tuple[float, list[float]]:
    """(kappa, per-frame samples): how much the aligned world must shrink for the G1 to have its true size.

    On up to ``scale_frames`` trusted frames the fit is rerun with a free depth scale sigma about the
    camera and no temporal prior; kappa is the median sigma (clipped to +-10 %; ``reconcile_scale`` then
    weighs it against the alignment's own). Scaling the whole world
    by kappa about its origin then gives the right camera-to-robot distances (the automatic alignment's
    scale comes from a percentile of the first frame's robot heights; the full model measures it better).
    """
    frames = np.flatnonzero(ok)
    if frames.size == 0:
        return 1.0, []
    frames = frames[np.unique(np.linspace(0, frames.size - 1, min(cfg.scale_frames, frames.size)).astype(int))]
    fitter = FrameFitter(model, replace(cfg.fit, fit_scale=True, w_scale=1e-5))
    sig = []
    for f in frames:
        pts = thin(src.points(f), cfg.fit.voxel_m)
        r = fitter.fit(pts, src.camera(f), q_all[f], iters=cfg.scale_iters, prior_scale=0.0)
        if _trusted(r, cfg):
            sig.append(r.sigma)
    if not sig:
        return 1.0, []
    return float(np.clip(np.median(sig), 0.9, 1.1)), sig


# The automatic alignment's scale rests on the G1's standing head height in the first frame. Over the shipped
# walk the head top varies by 0.74 % (std; 1.287-1.317 m against 1.32 standing), and the head's sphere fit on
# one frame's exact depth was 0.15-1.2 % off on the benchmark scenes: 1.5 % is that estimate's uncertainty.
ALIGNMENT_SCALE_SIGMA = 0.015


def reconcile_scale(samples: list[float], sigma_alignment: float = ALIGNMENT_SCALE_SIGMA) -> tuple[float, float]:
    """(world_scale, its standard uncertainty): the whole fitted G1's estimate (the samples' median, relative
    to the alignment's scale) and the alignment's own (1), weighted by their inverse variances. Fewer than
    three samples give no spread: their median then counts as uncertain as the alignment. Clipped to +-10 %."""
    if not samples:
        return 1.0, sigma_alignment
    fit = float(np.median(samples))
    se = scale_uncertainty(samples)
    se = sigma_alignment if se is None else max(se, 1e-4)  # a zero spread (identical samples) is not certainty
    w_fit, w_al = 1.0 / se ** 2, 1.0 / sigma_alignment ** 2
    k = (w_fit * fit + w_al * 1.0) / (w_fit + w_al)
    return float(np.clip(k, 0.9, 1.1)), float(1.0 / np.sqrt(w_fit + w_al))


def scale_uncertainty(samples: list[float]) -> float | None:
    """Standard error of the median of the per-frame scale samples, from their spread (1.4826 MAD, robust
    to a bad frame; the median's error is about 1.25 sigma / sqrt(n)); None below three samples."""
    if len(samples) < 3:
        return None
    x = np.asarray(samples, dtype=np.float64)
    return float(1.25 * 1.4826 * np.median(np.abs(x - np.median(x))) / np.sqrt(len(x)))


def smooth(pos: np.ndarray, quat: np.ndarray, joints: np.ndarray, std_frames: float
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gaussian smoothing in time (std in frames) of root positions, root quaternions (sign-continuous,
    renormalised) and joints: the per-frame fits jitter by a fraction of a degree."""
    from scipy.ndimage import gaussian_filter1d

    from gvhc.offline.pose.interp import continuous_quat

    f = lambda x: gaussian_filter1d(x, std_frames, axis=0, mode="nearest")  # noqa: E731
    q = f(continuous_quat(quat))
    return f(pos), q / np.linalg.norm(q, axis=1, keepdims=True), f(joints)


def write_scene(run_dir: Path, kappa: float, model: PoseModel, q0: np.ndarray) -> None:
    """RUN_DIR/scene_motion.stl, .hfield, .xml: the scene in the motion's world (scene.stl scaled by kappa),
    in the scene-file form `gvhc reconstruct` writes (:mod:`bridges.scene_file`), the G1 attached at the
    motion's first pose (its ground point under the pelvis and its heading); q0 (nq,) in that world."""
    import trimesh

    from gvhc.robot.scene_file import mesh_heightfield, scene_xml, write_hfield
    from gvhc.robot.assets import mjcf_path

    src = run_dir / "scene.stl"
    if not src.is_file():
        raise MotionError(f"{src}: missing (run gvhc reconstruct)")
    mesh = trimesh.load(src, force="mesh")
    mesh.apply_scale(kappa)
    stl = run_dir / "scene_motion.stl"
    mesh.export(stl)
    feet = model.pin_model.foot_points(q0)
    ground = np.array([q0[0], q0[1], min(float(f[:, 2].min()) for f in feet.values())])
    _, quat, _ = model.split(q0)
    w, x, y, z = quat
    yaw = float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
    heading = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    H, x0, y0 = mesh_heightfield(stl, 0.02)
    hf = write_hfield(run_dir / "scene_motion.hfield", H)
    (run_dir / "scene_motion.xml").write_text(
        scene_xml([stl], mjcf_path(model.cfg.mjcf), ground, heading, (hf, H, x0, y0, 0.02), base_body=model.cfg.base_body))


def _trusted(r: FrameFit, cfg: EstimateConfig) -> bool:
    return r.inlier_frac >= cfg.min_inlier_frac and r.coverage >= cfg.min_coverage


def _group_coverage(model: PoseModel, link_cov: np.ndarray) -> np.ndarray:
    """(G,) mean coverage of each group's seen links; NaN where none was seen."""
    out = np.full(len(model.group_names), np.nan)
    for g in range(len(model.group_names)):
        v = link_cov[(model.link_group == g) & np.isfinite(link_cov)]
        if v.size:
            out[g] = v.mean()
    return out


def estimate_motion(run_dir: Path, cfg: EstimateConfig = EstimateConfig(),
                    progress: Callable[[str], None] = print) -> Motion:
    from threadpoolctl import threadpool_limits

    run = RunDir(run_dir)
    fps = cfg.fps if cfg.fps is not None else video_fps(run.inputs)
    if not fps > 0:
        raise MotionError(f"fps {fps}: expected > 0")
    t_load = time.perf_counter()
    src = FrameSource(run)
    progress(f"estimate-motion: {src.n_frames} frames loaded in {time.perf_counter() - t_load:.1f} s")
    t_work = time.perf_counter()  # everything after reading the inputs: the model, every frame, the scale
    model = PoseModel(load_robot_config(cfg.robot), n_points=cfg.n_surface_points)
    fitter = FrameFitter(model, cfg.fit)
    # frame 0 starts far from the answer (the default arms): the model -> data term pulls limbs to the data
    init_fitter = FrameFitter(model, replace(cfg.fit, w_model_to_data=max(cfg.fit.w_model_to_data,
                                                                          cfg.init_model_to_data)))
    T, G = src.n_frames, len(model.group_names)
    q_all = np.zeros((T, model.nq))
    sigma = np.ones(T)
    ok = np.zeros(T, dtype=bool)
    group_cov = np.full((T, G), np.nan)
    inl, cov, npts, ms = np.zeros(T), np.zeros(T), np.zeros(T, dtype=np.int64), np.zeros(T)
    cpu_ms = np.zeros(T)  # process CPU time: the machine is shared, wall time includes waiting for a core
    last: np.ndarray | None = None  # last pose that seeds tracking
    last_sigma = 1.0
    anchor: np.ndarray | None = None
    vel = np.zeros(model.nv)  # per-frame tangent velocity at the last trusted pose
    gap = 1
    last_trusted = -1
    reacquired_frames: list[int] = []
    with threadpool_limits(1, "blas"):  # tiny matrices: BLAS threads only contend (100x slower here)
        for f in range(T):
            reacquired = False
            pts = thin(src.points(f), cfg.fit.voxel_m)
            npts[f] = len(pts)
            t0, c0 = time.perf_counter(), time.process_time()
            if len(pts) < cfg.min_points:
                r = None
            elif last is None:
                r = initial_fit(init_fitter, model, pts, src.camera(f), cfg)
            else:
                cam = src.camera(f)
                pred = model.integrate(last, cfg.velocity_damping * min(gap, 3) * vel)
                r = fitter.fit(pts, cam, pred, q_prior=pred, sigma0=last_sigma, sigma_prior=last_sigma,
                               q_anchor=anchor if cfg.anchor == "start" else pred)
                if r.inlier_frac < cfg.retry_inlier_frac:  # a poor fit: try again from a re-centred pose
                    r2 = recover(init_fitter, model, pts, cam, last, last_sigma, cfg)
                    if r2.cost < r.cost:
                        r = r2
                lost = f - last_trusted - 1
                if not _trusted(r, cfg) and cfg.reacquire_after > 0 and lost >= cfg.reacquire_after and \
                        (lost - cfg.reacquire_after) % max(1, cfg.reacquire_every) == 0:
                    r3 = initial_fit(init_fitter, model, pts, cam, cfg, joints=model.split(q_all[last_trusted])[2]
                                     if last_trusted >= 0 else None)
                    if _trusted(r3, cfg):  # the track starts again here: no velocity from the lost pose
                        r, reacquired = r3, True
                        reacquired_frames.append(f)
            ms[f] = 1000.0 * (time.perf_counter() - t0)
            cpu_ms[f] = 1000.0 * (time.process_time() - c0)
            if r is None:
                q_all[f] = last if last is not None else model.default_q()
                gap += 1
            else:
                q_all[f], sigma[f], inl[f], cov[f] = r.q, r.sigma, r.inlier_frac, r.coverage
                group_cov[f] = _group_coverage(model, r.link_coverage)
                ok[f] = _trusted(r, cfg)
                # track on from any fit that still explains most of the points (trust decides bridging)
                if ok[f]:
                    last_trusted = f
                if r.inlier_frac >= cfg.track_inlier_frac or last is None:
                    if last is None:
                        anchor = r.q  # frame 0's fit: the standing start pose
                    elif reacquired:
                        vel = np.zeros(model.nv)
                    else:
                        vel = model.difference(last, r.q) / gap
                    last, gap, last_sigma = r.q, 1, r.sigma
                else:
                    gap += 1
            if (f + 1) % max(1, T // 10) == 0 or f == T - 1:
                progress(f"estimate-motion: frame {f + 1}/{T}  {ms[f]:.0f} ms  points {npts[f]}  "
                         f"inliers {inl[f]:.2f}  coverage {cov[f]:.2f}  {'trusted' if ok[f] else 'bridged'}")
    if not ok.any():
        raise MotionError(f"{run_dir}: no frame could be fitted with confidence (inliers >= "
                          f"{cfg.min_inlier_frac}, coverage >= {cfg.min_coverage})")
    kappa, kappa_err, fit_scale, sigmas = 1.0, None, None, []
    if cfg.refine_scale:
        with threadpool_limits(1, "blas"):
            fit_scale, sigmas = measure_scale(model, src, q_all, ok, cfg)
        kappa, kappa_err = reconcile_scale(sigmas)
        err = scale_uncertainty(sigmas)
        progress(f"estimate-motion: world scale {kappa:.4f} +- {kappa_err:.4f}: the G1's size on {len(sigmas)} "
                 f"frames gives {fit_scale:.4f}" + ("" if err is None else f" +- {err:.4f}") +
                 f", the first frame's head height 1 +- {ALIGNMENT_SCALE_SIGMA}")
    t = np.arange(T) / fps
    pos, quat, joints = (np.array(a) for a in zip(*(model.split(q) for q in q_all)))
    group_ok = ok[:, None] & ~(group_cov < cfg.min_group_coverage)  # NaN (unseen) keeps the fitted value
    pos = bridge(t, ok, pos)
    quat = bridge_quat(t, ok, quat)
    for g in range(G):
        cols = model.group_of_slot == g
        joints[:, cols] = bridge(t, group_ok[:, g], joints[:, cols])
    if cfg.smooth_frames > 0:
        pos, quat, joints = smooth(pos, quat, joints, cfg.smooth_frames)
    joints = np.clip(joints, model.lower, model.upper)
    motion = Motion(fps, t, kappa * pos, quat, joints, model.cfg.joint_names, ok, group_ok, model.group_names,
                    np.minimum(inl, cov), inl, cov, np.where(ok, sigma, np.nan), npts, ms, kappa)
    work_s = time.perf_counter() - t_work
    motion.save(run_dir / "motion.npz")
    write_scene(run_dir, kappa, model, model.q_from(motion.root_pos_w[0], quat[0], joints[0]))
    fitted = ms[npts >= cfg.min_points]
    summary = {
        "stage": "estimate-motion", "params": asdict(cfg), "fps": fps, "frames": T,
        "frames_trusted": int(ok.sum()), "frames_bridged": [int(i) for i in np.flatnonzero(~ok)],
        "frames_reacquired": reacquired_frames,
        "group_frames_bridged": {n: int((~group_ok[:, g] & ok).sum()) for g, n in enumerate(model.group_names)},
        # the alignment's scale (the first frame's head height) is off by world_scale - 1: the whole fitted G1's
        # estimate reconciled with the alignment's, each weighted by its uncertainty (reconcile_scale)
        "world_scale": kappa, "world_scale_uncertainty": kappa_err,
        "world_scale_fit": fit_scale, "world_scale_fit_uncertainty": scale_uncertainty(sigmas),
        "world_scale_alignment_uncertainty": ALIGNMENT_SCALE_SIGMA,
        "world_scale_samples": [round(float(x), 5) for x in sigmas],
        "fit_ms_median": float(np.median(fitted)) if fitted.size else None,
        "fit_cpu_ms_median": float(np.median(cpu_ms[npts >= cfg.min_points])) if fitted.size else None,
        "fit_ms_first": float(ms[0]), "fit_ms_max": float(fitted.max()) if fitted.size else None,
        # the whole estimate after loading, per frame: point extraction, fits, retries, scale, bridging
        "work_s": round(work_s, 3), "work_ms_per_frame": round(1000.0 * work_s / T, 2),
        "per_frame": [{"frame": f, "points": int(npts[f]), "inlier_frac": round(float(inl[f]), 4),
                       "coverage": round(float(cov[f]), 4), "depth_scale": round(float(sigma[f]), 4),
                       "trusted": bool(ok[f]), "fit_ms": round(float(ms[f]), 2),
                       "fit_cpu_ms": round(float(cpu_ms[f]), 2)} for f in range(T)],
    }
    (run_dir / "estimate_motion.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    return motion
