"""Render the synthetic benchmark and write its ground truth (the formats the ``files`` back-ends read).

The G1's motion is physically real: the walking policy run in lockstep MuJoCo by the project's runtime,
sampled at the video's frame rate. Writes into ``out``:
  video.mp4; intrinsics.npz K (T,3,3); cameras.npz T_world_cam (T,4,4) (world metric, z up);
  geometry.npz points (T,H,W,3) float32 camera frame, OpenCV axes, valid (T,H,W) bool; masks.npz masks
  (T,H,W) bool (the robot); scene.ply (the props and the floor patch); robot.npz qpos (T,36) MuJoCo order
  (root xyz, quat wxyz, 29 joints), joint_names; synth.json (the parameters).
Pixel convention: K maps a camera-frame point to pixel coordinates whose integer values are pixel centres.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np


POLICY = Path(__file__).resolve().parents[2] / "policies" / "unitree_rl_gym_g1.onnx"


@dataclass(frozen=True, slots=True)
class SynthOptions:
    scene: str = "blocks"
    frames: int = 144
    fps: float = 24.0
    width: int = 1280
    height: int = 720
    seed: int = 0
    command: tuple[float, float, float] | None = None  # (vx, vy, wz) of the walk; None: the scene's own
    # a failure mode: from this frame on the first prop stands 0.5 m further along x (the scene changes)
    move_prop_at: int | None = None


def record_walk(frames: int, fps: float, command: tuple[float, float, float]) -> np.ndarray:
    """(frames, 36) qpos of the G1 walking under the shipped policy at command (vx, vy, wz), sampled at fps
    after a 1.5 s stand."""
    from gvhc.deploy.wiring import RunOptions, build_run

    opts = RunOptions(policy=POLICY, command=tuple(command), schedule="stand@0,run@0.5")
    dt = opts.tick_dt
    t0 = 1.5
    # frame i shows the tick nearest to t0 + i / fps (at most 1 ms off; the stored pose is the rendered one)
    wanted = {int(round((t0 + i / fps) / dt)): i for i in range(frames)}

    class Sampler:
        def __init__(self, sim) -> None:
            self.sim = sim
            self.qpos = np.zeros((frames, sim.model.nq))

        def append(self, state, cmd, mode, **kw):
            i = wanted.get(int(round(state.t / dt)))
            if i is not None:
                self.qpos[i] = self.sim.data.qpos

        def event(self, *a):
            pass

    samples: list[Sampler] = []

    def sampler(parts):
        samples.append(Sampler(parts.bridge))
        return samples[0]

    run = build_run(opts, log=sampler)
    qpos = samples[0].qpos
    try:
        run.runtime.run(t0 + frames / fps + 0.1)
    finally:
        run.close()
    return qpos


def intrinsics(width: int, height: int, fovy_deg: float) -> np.ndarray:
    fy = 0.5 * height / np.tan(np.radians(fovy_deg) / 2)
    return np.array([[fy, 0.0, width / 2 - 0.5], [0.0, fy, height / 2 - 0.5], [0.0, 0.0, 1.0]])


def backproject(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W) depth along the optical axis [m] -> (H, W, 3) points in the OpenCV camera frame."""
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    x = (u - K[0, 2]) / K[0, 0] * depth
    y = (v - K[1, 2]) / K[1, 1] * depth
    return np.stack([x, y, depth], axis=-1)


def write_scene_ply(path: Path, props, floor_half: float = 6.0) -> None:
    import trimesh

    meshes = [trimesh.creation.box(extents=[2 * floor_half, 2 * floor_half, 0.001])]
    meshes[0].apply_translation([floor_half - 2.0, 0.0, -0.0005])
    for p in props:
        m = trimesh.creation.box(extents=2 * np.array(p.half))
        T = np.eye(4)
        import mujoco

        R = np.empty(9)
        mujoco.mju_quat2Mat(R, p.quat_wxyz())
        T[:3, :3] = R.reshape(3, 3)
        T[:3, 3] = p.center
        m.apply_transform(T)
        meshes.append(m)
    trimesh.util.concatenate(meshes).export(path)


def synthesize(opts: SynthOptions, out: Path, progress=print) -> Path:
    """Render the benchmark into ``out`` (created). Returns ``out``."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    import imageio.v2 as imageio
    import mujoco

    from gvhc.robot.config import load_robot_config
    from gvhc.offline.synthetic.camera import CV_FROM_MJ, camera_path, follow_path
    from gvhc.offline.synthetic.scene import build_scene, light_factor, scene_spec

    out.mkdir(parents=True, exist_ok=True)
    cfg = load_robot_config("g1_29dof")
    command = opts.command if opts.command is not None else scene_spec(opts.scene, opts.seed).command
    progress(f"synth: simulating {opts.frames / opts.fps:.1f} s of walking")
    qpos = record_walk(opts.frames, opts.fps, command)
    scene = scene_spec(opts.scene, opts.seed, qpos[:, :2])
    props = list(scene.props)
    model = build_scene(cfg, scene, opts.width, opts.height)
    data = mujoco.MjData(model)
    if scene.camera == "follow":
        w, x, y, z = qpos[:, 3:7].T
        cams = follow_path(qpos[:, :3], np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)), opts.fps, opts.seed)
    else:
        cams = camera_path(qpos[:, :3], opts.fps, opts.seed)
    sun = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_LIGHT, "sun")
    sun_diffuse = model.light_diffuse[sun].copy()
    cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "synth")
    K = intrinsics(opts.width, opts.height, float(model.cam_fovy[cam_id]))
    robot_bodies = set(range(1, model.nbody))  # the world body (0) holds the floor and the props
    robot_geoms = np.array([model.geom_bodyid[g] in robot_bodies for g in range(model.ngeom)])
    renderer = mujoco.Renderer(model, opts.height, opts.width)
    T, H, W = opts.frames, opts.height, opts.width
    points = np.zeros((T, H, W, 3), np.float32)
    valid = np.zeros((T, H, W), bool)
    masks = np.zeros((T, H, W), bool)
    # macro_block_size 2: the video keeps the point maps' size (8 or 16 would pad 180 rows to 184 or 192)
    writer = imageio.get_writer(out / "video.mp4", fps=opts.fps, codec="libx264", quality=8, macro_block_size=2)
    moved = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"prop_{props[0].name}") if props else -1
    try:
        for i in range(T):
            if opts.move_prop_at is not None and i == opts.move_prop_at and moved >= 0:
                model.geom_pos[moved, 0] += 0.5
            model.light_diffuse[sun] = sun_diffuse * light_factor(scene, i, T)
            data.qpos[:] = qpos[i]
            mujoco.mj_forward(model, data)
            R_mj = cams[i, :3, :3] @ CV_FROM_MJ
            quat = np.empty(4)
            mujoco.mju_mat2Quat(quat, R_mj.ravel())
            model.cam_pos[cam_id] = cams[i, :3, 3]
            model.cam_quat[cam_id] = quat
            mujoco.mj_forward(model, data)
            renderer.disable_depth_rendering()
            renderer.disable_segmentation_rendering()
            renderer.update_scene(data, camera=cam_id)
            writer.append_data(renderer.render())
            renderer.enable_depth_rendering()
            renderer.update_scene(data, camera=cam_id)
            depth = renderer.render().astype(np.float64)
            renderer.disable_depth_rendering()
            renderer.enable_segmentation_rendering()
            renderer.update_scene(data, camera=cam_id)
            seg = renderer.render()
            geom_id = seg[..., 0]
            hit = (geom_id >= 0) & (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM))
            masks[i] = hit & robot_geoms[np.clip(geom_id, 0, model.ngeom - 1)]
            valid[i] = hit & (depth < 50.0)
            points[i] = backproject(depth, K).astype(np.float32)
            if (i + 1) % max(1, T // 6) == 0:
                progress(f"synth: rendered {i + 1}/{T} frames")
    finally:
        writer.close()
        renderer.close()
    np.savez_compressed(out / "intrinsics.npz", K=np.repeat(K[None], T, axis=0))
    np.savez_compressed(out / "cameras.npz", T_world_cam=cams)
    np.savez(out / "geometry.npz", points=points, valid=valid)  # uncompressed: 1.6 GB at 720p loads in seconds, not 30 s
    np.savez_compressed(out / "masks.npz", masks=masks)
    np.savez_compressed(out / "robot.npz", qpos=qpos, joint_names=np.array(cfg.joint_names))
    write_scene_ply(out / "scene.ply", props)
    (out / "synth.json").write_text(json.dumps({**asdict(opts), "command": list(command), "camera": scene.camera,
                                                "floor": scene.floor, "light_dip": scene.light_dip,
                                                "props": [asdict(p) for p in props]}, indent=2))
    return out
