"""`gvhc reference render`: the reference G1 in the reconstructed scene, side by side with the input video.

MuJoCo offscreen (set ``MUJOCO_GL=egl`` or ``osmesa`` on a headless machine). The right half is seen
from each frame's reconstructed camera (the run's T_world_cam, its fovy from K), so the rendered robot
lies over the filmed one when the motion is right. The reference (50 Hz) is sampled at the video's frame
times; foot contacts are drawn as red/green squares in the corner (left foot, right foot).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable

import numpy as np

from gvhc.runtime.errors import GvhcError
from gvhc.robot.config import load_robot_config
from gvhc.offline.pose.estimate import Motion
from gvhc.offline.reference import Reference
from gvhc.offline.run_dir import RunDir


class RenderError(GvhcError, ValueError):
    """Rendering inputs are missing or inconsistent."""


def scene_model(stl: Path, width: int, height: int, robot: str = "g1_29dof"):
    """(MjModel, qpos addresses (n,) of the joints in motor order): the G1 with its visual meshes on the mesh."""
    import mujoco

    from gvhc.robot.mujoco_model import SimOptions, build_spec

    cfg = load_robot_config(robot)
    spec = build_spec(cfg, SimOptions(visual=True, floor=False))
    mesh = spec.add_mesh()
    mesh.name, mesh.file = "gvhc_terrain", str(stl.resolve())
    g = spec.worldbody.add_geom()
    g.name, g.type, g.meshname = "terrain", mujoco.mjtGeom.mjGEOM_MESH, "gvhc_terrain"
    g.rgba = [0.62, 0.6, 0.55, 1.0]
    g.contype = g.conaffinity = 0
    cam = spec.worldbody.add_camera()
    cam.name = "ref"
    spec.visual.global_.offwidth = max(width, 640)
    spec.visual.global_.offheight = max(height, 480)
    spec.visual.headlight.ambient = [0.4, 0.4, 0.4]
    model = spec.compile()
    model.vis.quality.shadowsize = 0  # shadows and MSAA dominate the CPU rendering cost
    model.vis.quality.offsamples = 0
    adr = np.array([model.joint(n).qposadr[0] for n in cfg.joint_names], dtype=np.int64)
    return model, adr


def render(run_dir: Path, out: Path, max_height: int = 480, progress: Callable[[str], None] = print,
           robot: str = "g1_29dof") -> Path:
    os.environ.setdefault("MUJOCO_GL", "egl")
    import imageio.v2 as iio
    import mujoco

    rd = RunDir(run_dir)
    ref = Reference.load(run_dir / "reference.npz")
    motion = Motion.load(run_dir / "motion.npz")
    video = rd.inputs / "video.mp4"
    if not video.is_file():
        raise RenderError(f"{video}: missing (the input video)")
    frames = [f for f in iio.get_reader(video)]
    H0, W0 = frames[0].shape[:2]
    scale = min(1.0, max_height / H0)
    H, W = int(round(H0 * scale)) // 2 * 2, int(round(W0 * scale)) // 2 * 2
    model, adr = scene_model(run_dir / "scene_motion.stl", W, H, robot)
    data = mujoco.MjData(model)
    cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "ref")
    Tw = rd.T_world_cam()
    Tw[:, :3, :] *= motion.world_scale  # cameras in the motion's world
    K = rd.K
    root = ref.body_names.index(load_robot_config(robot).base_body)
    renderer = mujoco.Renderer(model, H, W)
    writer = iio.get_writer(out, fps=motion.fps, codec="libx264", quality=7, macro_block_size=2)
    cv_from_mj = np.diag([1.0, -1.0, -1.0])
    last_ok = int(np.flatnonzero(np.isfinite(Tw[:, 0, 0]))[0])
    try:
        for i, img in enumerate(frames[: len(motion.t)]):
            k = min(int(round(motion.t[i] * ref.fps)), len(ref.joint_pos) - 1)
            data.qpos[0:3] = ref.body_pos_w[k, root]
            data.qpos[3:7] = ref.body_quat_w[k, root]
            data.qpos[adr] = ref.joint_pos[k]
            if np.isfinite(Tw[i, 0, 0]):
                last_ok = i
            A = Tw[last_ok, :3, :3]
            R_cv = A / np.linalg.norm(A[:, 0])
            quat = np.empty(4)
            mujoco.mju_mat2Quat(quat, (R_cv @ cv_from_mj).ravel())
            model.cam_pos[cam_id] = Tw[last_ok, :3, 3]
            model.cam_quat[cam_id] = quat
            model.cam_fovy[cam_id] = float(np.degrees(2 * np.arctan(0.5 * H0 / K[last_ok][1, 1])))
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=cam_id)
            right = renderer.render()
            left = _resize(img[..., :3], H, W)
            for f, on in enumerate(ref.contacts[k]):
                s = max(6, H // 30)
                right[4: 4 + s, 4 + f * (s + 4): 4 + f * (s + 4) + s] = (40, 200, 40) if on else (200, 40, 40)
            writer.append_data(np.concatenate([left, right], axis=1))
            if (i + 1) % max(1, len(motion.t) // 4) == 0:
                progress(f"reference render: {i + 1}/{len(motion.t)} frames")
    finally:
        writer.close()
        renderer.close()
    return out


def _resize(img: np.ndarray, H: int, W: int) -> np.ndarray:
    if img.shape[:2] == (H, W):
        return np.ascontiguousarray(img)
    import cv2

    return cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA)
