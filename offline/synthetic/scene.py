"""Benchmark scenes: the G1 MJCF plus static props (blocks, a step, a ramp) on a floor, seeded.

Props are boxes: their exact surfaces are the ground truth the reconstruction is measured against.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from gvhc.robot.mujoco_model import SimOptions, build_spec
from gvhc.runtime.errors import ConfigError
from gvhc.robot.config import RobotConfig

SCENES = ("blocks", "steps")


@dataclass(frozen=True, slots=True)
class Box:
    """A static box prop: centre (3,) [m], half sizes (3,) [m], yaw and pitch [rad], rgba."""

    name: str
    center: tuple[float, float, float]
    half: tuple[float, float, float]
    yaw: float = 0.0
    pitch: float = 0.0
    rgba: tuple[float, float, float, float] = (0.6, 0.5, 0.4, 1.0)

    def quat_wxyz(self) -> np.ndarray:
        q_yaw = np.array([np.cos(self.yaw / 2), 0.0, 0.0, np.sin(self.yaw / 2)])
        q_pitch = np.array([np.cos(self.pitch / 2), 0.0, np.sin(self.pitch / 2), 0.0])
        out = np.empty(4)
        mujoco.mju_mulQuat(out, q_yaw, q_pitch)
        return out


def scene_props(name: str, seed: int) -> list[Box]:
    """Props beside and ahead of the walking path (the robot walks along +x from the origin)."""
    if name not in SCENES:
        raise ConfigError(f"--scene {name!r}: known scenes: {', '.join(SCENES)}")
    rng = np.random.default_rng(seed)
    props: list[Box] = []
    for i in range(5):  # blocks on both sides of the path
        x = 0.5 + 0.7 * i + rng.uniform(-0.15, 0.15)
        y = (1.0 if i % 2 else -1.0) * rng.uniform(0.8, 1.3)
        h = rng.uniform(0.15, 0.5)
        props.append(Box(f"block{i}", (x, y, h), (rng.uniform(0.12, 0.25), rng.uniform(0.12, 0.25), h),
                         yaw=rng.uniform(-0.6, 0.6), rgba=(*rng.uniform(0.3, 0.9, 3), 1.0)))
    if name == "steps":
        props.append(Box("step", (4.2, 0.0, 0.05), (0.4, 0.8, 0.05), rgba=(0.5, 0.55, 0.6, 1.0)))
        props.append(Box("ramp", (2.0, -2.2, 0.15), (0.8, 0.5, 0.05), pitch=0.2, rgba=(0.45, 0.5, 0.4, 1.0)))
    return props


def build_scene(cfg: RobotConfig, props: list[Box], width: int, height: int) -> mujoco.MjModel:
    """The G1 (with its visual meshes) on a textured floor with the props and a free camera ``synth``."""
    spec = build_spec(cfg, SimOptions(visual=True))
    # A non-periodic floor texture: a checkerboard makes optical flow alias by whole squares at large frame
    # gaps (a consistent, wrong match that passes the cycle check), which real floors do not do.
    rng = np.random.default_rng(1234)
    size = 512
    noise = rng.random((size // 8, size // 8))
    noise = np.kron(noise, np.ones((8, 8)))  # blotches of 8 px
    fine = rng.random((size, size))
    lum = 0.35 + 0.35 * noise + 0.15 * fine
    rgb = np.clip(np.stack([lum * 0.9, lum, lum * 1.05], axis=-1) * 255, 0, 255).astype(np.uint8)
    tex = spec.add_texture()
    tex.name, tex.type = "grid", mujoco.mjtTexture.mjTEXTURE_2D
    tex.width = tex.height = size
    tex.nchannel = 3
    tex.data = rgb.tobytes()
    mat = spec.add_material()
    mat.name = "floor_mat"
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "grid"
    mat.texrepeat = [4, 4]
    spec.geom("floor").material = "floor_mat"
    for p in props:
        g = spec.worldbody.add_geom()
        g.name, g.type = f"prop_{p.name}", mujoco.mjtGeom.mjGEOM_BOX
        g.size, g.pos, g.quat, g.rgba = list(p.half), list(p.center), p.quat_wxyz().tolist(), list(p.rgba)
    sun = spec.worldbody.add_light()
    sun.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    sun.dir = [0.3, 0.2, -1.0]
    sun.diffuse = [0.7, 0.7, 0.7]
    sun.castshadow = False
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.4, 0.4, 0.4]
    cam = spec.worldbody.add_camera()
    cam.name = "synth"
    cam.fovy = 60.0
    spec.visual.global_.offwidth = max(width, 640)
    spec.visual.global_.offheight = max(height, 480)
    model = spec.compile()
    model.vis.quality.shadowsize = 0  # shadows and MSAA dominate the rendering cost on the CPU
    model.vis.quality.offsamples = 0
    return model
