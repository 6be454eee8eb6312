"""Benchmark scenes: the G1 MJCF plus static props on a textured floor, seeded.

Props are boxes: their exact surfaces are the ground truth the reconstruction is measured against. Each scene
says how the robot walks (its velocity command), how the camera moves and how the light changes, so that
together they cover what the offline side meets in real clips:
  * ``blocks``: blocks beside a straight walk, a non-periodic floor, a camera arcing beside the robot;
  * ``steps``: the same with a step and a ramp;
  * ``tiles``: a tiled floor and a brick wall (periodic textures: optical flow aliases them by whole tiles);
  * ``stairs``: stairs up and down, a ramp, pillars that pass in front of the robot, a brick wall close to the
    camera, on a tiled floor;
  * ``clutter``: many small objects, large textureless mats and a plain wall, the robot turning, a hand-held
    camera walking behind it and panning, and the light dimming mid-clip.
The robot walks on the flat floor in every scene (the shipped policy is a flat-ground walker): the props stand
beside its path, never on it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from gvhc.offline.synthetic.textures import texture
from gvhc.robot.config import RobotConfig
from gvhc.robot.mujoco_model import SimOptions, build_spec
from gvhc.runtime.errors import ConfigError

SCENES = ("blocks", "steps", "tiles", "stairs", "clutter")
CAMERAS = ("orbit", "follow")


@dataclass(frozen=True, slots=True)
class Box:
    """A static box prop: centre (3,) [m], half sizes (3,) [m], yaw and pitch [rad], rgba, and optionally a
    texture (``textures.TEXTURES``) drawn once on each face."""

    name: str
    center: tuple[float, float, float]
    half: tuple[float, float, float]
    yaw: float = 0.0
    pitch: float = 0.0
    rgba: tuple[float, float, float, float] = (0.6, 0.5, 0.4, 1.0)
    texture: str | None = None

    def quat_wxyz(self) -> np.ndarray:
        q_yaw = np.array([np.cos(self.yaw / 2), 0.0, 0.0, np.sin(self.yaw / 2)])
        q_pitch = np.array([np.cos(self.pitch / 2), 0.0, np.sin(self.pitch / 2), 0.0])
        out = np.empty(4)
        mujoco.mju_mulQuat(out, q_yaw, q_pitch)
        return out


@dataclass(frozen=True, slots=True)
class SceneSpec:
    """One benchmark scene. floor_tile_m: the floor texture's period [m] (None: the original floor's mapping,
    four repeats over the plane, which the blocks benchmark's figures were measured with); command: the walk's (vx [m/s],
    vy [m/s], wz [rad/s]); camera: ``orbit`` (arcs beside the robot) or ``follow`` (walks behind it, panning);
    light_dip: how much the sun dims mid-clip (0: steady, 0.4: to 60 % and back)."""

    name: str
    props: tuple[Box, ...]
    floor: str = "blotches"
    floor_tile_m: float | None = None
    command: tuple[float, float, float] = (0.5, 0.0, 0.0)
    camera: str = "orbit"
    light_dip: float = 0.0
    notes: tuple[str, ...] = field(default=())


def _blocks(rng: np.random.Generator) -> list[Box]:
    props = []
    for i in range(5):  # blocks on both sides of the path
        x = 0.5 + 0.7 * i + rng.uniform(-0.15, 0.15)
        y = (1.0 if i % 2 else -1.0) * rng.uniform(0.8, 1.3)
        h = rng.uniform(0.15, 0.5)
        props.append(Box(f"block{i}", (x, y, h), (rng.uniform(0.12, 0.25), rng.uniform(0.12, 0.25), h),
                         yaw=rng.uniform(-0.6, 0.6), rgba=(*rng.uniform(0.3, 0.9, 3), 1.0)))
    return props


def _staircase(x0: float, y: float, rise: float, tread: float, n: int, landing: float) -> list[Box]:
    """n steps up along +x from x0, a landing, n steps down: each step a box from the floor to its top."""
    out, x = [], x0
    heights = [rise * (k + 1) for k in range(n)] + [rise * n] + [rise * (n - k) for k in range(n)]
    lengths = [tread] * n + [landing] + [tread] * n
    for k, (h, l) in enumerate(zip(heights, lengths)):
        out.append(Box(f"stair{k}", (x + l / 2, y, h / 2), (l / 2, 0.5, h / 2), rgba=(0.62, 0.6, 0.56, 1.0)))
        x += l
    return out


def _distance_to_path(xy: np.ndarray, path_xy: np.ndarray) -> float:
    return float(np.min(np.linalg.norm(path_xy - xy[None], axis=1)))


def _clutter(rng: np.random.Generator, path_xy: np.ndarray, n: int) -> list[Box]:
    """n small objects scattered around the path, none within 0.7 m of it."""
    lo, hi = path_xy.min(0) - 2.0, path_xy.max(0) + 2.0
    out: list[Box] = []
    while len(out) < n:
        xy = rng.uniform(lo, hi)
        if _distance_to_path(xy, path_xy) < 0.7:
            continue
        half = rng.uniform(0.04, 0.2, 3)
        out.append(Box(f"item{len(out)}", (float(xy[0]), float(xy[1]), float(half[2])), tuple(half.tolist()),
                       yaw=float(rng.uniform(-np.pi, np.pi)), rgba=(*rng.uniform(0.2, 0.95, 3), 1.0)))
    return out


def scene_spec(name: str, seed: int, path_xy: np.ndarray | None = None) -> SceneSpec:
    """The scene ``name``; path_xy (N, 2): the robot's path on the floor [m], which the scenes that scatter
    props keep clear (default: a straight 4 m walk along +x)."""
    if name not in SCENES:
        raise ConfigError(f"--scene {name!r}: known scenes: {', '.join(SCENES)}")
    rng = np.random.default_rng(seed)
    if path_xy is None:
        path_xy = np.stack([np.linspace(0.0, 4.0, 41), np.zeros(41)], 1)
    if name == "blocks":
        return SceneSpec(name, tuple(_blocks(rng)))
    if name == "steps":
        return SceneSpec(name, (*_blocks(rng),
                                Box("step", (4.2, 0.0, 0.05), (0.4, 0.8, 0.05), rgba=(0.5, 0.55, 0.6, 1.0)),
                                Box("ramp", (2.0, -2.2, 0.15), (0.8, 0.5, 0.05), pitch=0.2,
                                    rgba=(0.45, 0.5, 0.4, 1.0))))
    if name == "tiles":
        wall = tuple(Box(f"wall{k}", (-1.0 + 2.0 * k, 2.6, 1.0), (1.0, 0.05, 1.0), texture="bricks")
                     for k in range(4))  # 2 m segments: the bricks keep their proportions on each face
        blocks = [Box(b.name, b.center, b.half, b.yaw, b.pitch, b.rgba, "grid" if i % 2 else None)
                  for i, b in enumerate(_blocks(rng))]
        return SceneSpec(name, (*wall, *blocks), floor="tiles", floor_tile_m=2.0)  # 0.5 m tiles
    if name == "stairs":
        return SceneSpec(name, (*_staircase(0.4, 1.7, 0.15, 0.3, 4, 0.6),
                                Box("ramp", (1.6, -1.6, 0.1), (0.9, 0.4, 0.04), pitch=0.15,
                                    rgba=(0.45, 0.5, 0.4, 1.0)),
                                Box("pillar0", (0.9, 0.9, 1.1), (0.12, 0.12, 1.1), rgba=(0.8, 0.78, 0.75, 1.0)),
                                Box("pillar1", (2.7, -1.1, 1.1), (0.12, 0.12, 1.1), rgba=(0.8, 0.78, 0.75, 1.0)),
                                Box("pillar2", (4.2, 1.0, 1.1), (0.12, 0.12, 1.1), rgba=(0.8, 0.78, 0.75, 1.0)),
                                Box("near_wall", (-1.8, -2.3, 0.9), (0.05, 0.7, 0.9), texture="bricks")),
                         floor="tiles", floor_tile_m=2.4)  # 0.6 m tiles: a period other than the tiles scene's
    mats = [Box(f"mat{k}", (float(c[0]), float(c[1]), 0.0025), (0.75, 0.75, 0.0025), texture="plain")
            for k, c in enumerate(_clear_spots(rng, path_xy, 2, 1.3))]
    plain_wall = Box("plain_wall", (float(path_xy[:, 0].mean()), float(path_xy[:, 1].max()) + 2.8, 1.2),
                     (3.0, 0.05, 1.2), texture="plain")
    return SceneSpec(name, (*_clutter(rng, path_xy, 24), *mats, plain_wall), command=(0.5, 0.0, 0.3),
                     camera="follow", light_dip=0.4)


def _clear_spots(rng: np.random.Generator, path_xy: np.ndarray, n: int, clearance: float) -> list[np.ndarray]:
    lo, hi = path_xy.min(0) - 2.5, path_xy.max(0) + 2.5
    out: list[np.ndarray] = []
    while len(out) < n:
        xy = rng.uniform(lo, hi)
        if _distance_to_path(xy, path_xy) > clearance and all(np.linalg.norm(xy - o) > 1.6 for o in out):
            out.append(xy)
    return out


def _textured_material(spec: mujoco.MjSpec, name: str, rgb: np.ndarray, kind: mujoco.mjtTexture) -> str:
    tex = spec.add_texture()
    tex.name, tex.type = name, kind
    tex.width, tex.height = rgb.shape[1], rgb.shape[0]
    tex.nchannel = 3
    tex.data = rgb.tobytes()
    mat = spec.add_material()
    mat.name = f"{name}_mat"
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = name
    return mat.name


def build_scene(cfg: RobotConfig, scene: SceneSpec, width: int, height: int) -> mujoco.MjModel:
    """The G1 (with its visual meshes) on the scene's floor with its props, a sun and a free camera ``synth``."""
    spec = build_spec(cfg, SimOptions(visual=True))
    floor_mat = _textured_material(spec, "floor_tex", texture(scene.floor, 512, 1234), mujoco.mjtTexture.mjTEXTURE_2D)
    if scene.floor_tile_m is None:
        spec.material(floor_mat).texrepeat = [4, 4]
    else:
        spec.material(floor_mat).texuniform = True  # texrepeat is then per metre
        spec.material(floor_mat).texrepeat = [1.0 / scene.floor_tile_m] * 2
    spec.geom("floor").material = floor_mat
    materials: dict[str, str] = {}
    for i, p in enumerate(scene.props):
        g = spec.worldbody.add_geom()
        g.name, g.type = f"prop_{p.name}", mujoco.mjtGeom.mjGEOM_BOX
        g.size, g.pos, g.quat, g.rgba = list(p.half), list(p.center), p.quat_wxyz().tolist(), list(p.rgba)
        if p.texture is not None:
            if p.texture not in materials:
                materials[p.texture] = _textured_material(spec, f"prop_{p.texture}", texture(p.texture, 512, 99 + i),
                                                          mujoco.mjtTexture.mjTEXTURE_CUBE)
            g.material, g.rgba = materials[p.texture], [1.0, 1.0, 1.0, 1.0]
    sun = spec.worldbody.add_light()
    sun.name = "sun"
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


def light_factor(scene: SceneSpec, i: int, frames: int) -> float:
    """The sun's brightness at frame i relative to its start: a smooth dip to 1 - light_dip mid-clip."""
    return 1.0 - scene.light_dip * 0.5 * (1.0 - np.cos(2 * np.pi * i / max(frames - 1, 1)))
