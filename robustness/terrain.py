"""A reconstructed scene (a scene file as ``gvhc reconstruct`` writes, robot/scene_file.py) as terrain.

MuJoCo collides a mesh geom by its convex hull, so a scene mesh of floor, walls and blocks is one solid
blob to it (a G1 standing on the reconstructed floor starts deep inside that hull). The scene's terrain is
therefore sampled once, by casting vertical rays at its real triangles, into a heightfield, which MuJoCo
collides as the surface it is. The robot starts at the scene's start frame (its ground point and heading;
the origin when the file has none).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from gvhc.runtime.errors import GvhcError

TERRAIN = "terrain"
BASE_DEPTH_M = 0.05  # the heightfield's solid below z = 0


class TerrainError(GvhcError):
    """The --scene file cannot be loaded or holds no terrain."""


@dataclass(frozen=True, slots=True)
class Heightfield:
    """heights_m: (nrow, ncol) terrain height [m], row i at y = y0 + i * res, column j at x = x0 + j * res.

    start_pos: (3,) the ground point under the robot's pelvis at the start [m]; start_quat: (4,) wxyz heading."""

    heights_m: np.ndarray
    x0: float
    y0: float
    res_m: float
    source: str
    start_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    start_quat: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))

    @property
    def extent(self) -> tuple[float, float, float, float]:
        nr, nc = self.heights_m.shape
        return self.x0, self.x0 + (nc - 1) * self.res_m, self.y0, self.y0 + (nr - 1) * self.res_m

    def height_at(self, x: float, y: float, radius: float = 0.0) -> float:
        """Highest terrain point within ``radius`` of (x, y); 0 off the field."""
        nr, nc = self.heights_m.shape
        j0, j1 = (int(np.floor((x - radius - self.x0) / self.res_m)), int(np.ceil((x + radius - self.x0) / self.res_m)))
        i0, i1 = (int(np.floor((y - radius - self.y0) / self.res_m)), int(np.ceil((y + radius - self.y0) / self.res_m)))
        j0, j1, i0, i1 = max(j0, 0), min(j1, nc - 1), max(i0, 0), min(i1, nr - 1)
        if j0 > j1 or i0 > i1:
            return 0.0
        return float(self.heights_m[i0:i1 + 1, j0:j1 + 1].max())


def sample_scene(scene_xml: Path, res_m: float = 0.02) -> Heightfield:
    """Cast a vertical ray every ``res_m`` over the scene's footprint; a miss (no geometry) is floor."""
    from gvhc.robot.scene_file import load_scene

    scene = load_scene(scene_xml)  # the terrain alone (robot model and start frame taken out), and the start
    try:
        m = mujoco.MjModel.from_xml_string(scene.terrain_xml)
    except Exception as e:  # MuJoCo's own message says which element and file
        raise TerrainError(f"--scene {scene_xml}: MuJoCo cannot load it: {str(e).splitlines()[0][:300]}") from None
    if m.ngeom == 0:
        raise TerrainError(f"--scene {scene_xml}: no geometry in it")
    if m.nbody > 1 or m.njnt > 0:
        raise TerrainError(f"--scene {scene_xml}: expected static terrain (geoms in the worldbody), "
                           f"found {m.nbody - 1} bodies and {m.njnt} joints")
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    for g in range(m.ngeom):
        centre, half = m.geom_aabb[g, :3], m.geom_aabb[g, 3:]
        corners = (centre + signs * half) @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g]
        lo, hi = np.minimum(lo, corners.min(0)), np.maximum(hi, corners.max(0))
    if not np.all(np.isfinite(lo)) or hi[2] <= 0.0:
        raise TerrainError(f"--scene {scene_xml}: its geometry lies entirely below the floor (z <= 0)")
    from gvhc.robot.scene_file import grid_heights

    H, x0, y0 = grid_heights(m, d, lo, hi, res_m, f"--scene {scene_xml}")
    return Heightfield(H, x0, y0, res_m, str(scene_xml), scene.start_pos.copy(), scene.start_quat.copy())


def add_to_spec(spec: mujoco.MjSpec, hf: Heightfield, friction: float = 1.0) -> None:
    """The heightfield as a static geom named ``terrain`` in the worldbody (floor-like friction priority)."""
    nr, nc = hf.heights_m.shape
    zmax = max(float(hf.heights_m.max()), 1e-3)
    x0, x1, y0, y1 = hf.extent
    field = spec.add_hfield()
    field.name = TERRAIN
    field.nrow, field.ncol = nr, nc
    field.size = [0.5 * (x1 - x0), 0.5 * (y1 - y0), zmax, BASE_DEPTH_M]
    field.userdata = (hf.heights_m / zmax).astype(np.float32).ravel().tolist()
    geom = spec.worldbody.add_geom()
    geom.name = TERRAIN
    geom.type = mujoco.mjtGeom.mjGEOM_HFIELD
    geom.hfieldname = TERRAIN
    geom.pos = [0.5 * (x0 + x1), 0.5 * (y0 + y1), 0.0]
    geom.friction = [friction, 0.005, 0.0001]
    geom.priority = 1
    geom.rgba = [0.6, 0.6, 0.6, 1]


def install(bridge, hf: Heightfield) -> None:
    """Rebuild a MujocoBridge's model from its own spec plus the terrain (reset the bridge afterwards, then
    ``stand_on``). A static worldbody geom changes no joint, actuator, sensor or body address the bridge
    holds; that is checked, not assumed."""
    from dataclasses import replace

    from gvhc.robot.mujoco_model import build_spec

    # the bridge's own physics settings, without a mesh scene of its own (that would collide as its hull)
    spec = build_spec(bridge.cfg, replace(bridge.opts, scene=None))
    add_to_spec(spec, hf)
    new = spec.compile()
    old = bridge.model
    same = (new.nq, new.nv, new.nu, new.nbody, new.nsensordata) == (old.nq, old.nv, old.nu, old.nbody, old.nsensordata)
    if not same:
        raise TerrainError(f"terrain from {hf.source}: the model's layout changed when it was added")
    bridge.model = new
    bridge.data = mujoco.MjData(new)


def stand_on(bridge, hf: Heightfield) -> None:
    """Move the freshly reset robot (standing at the origin) to the scene's start frame, its feet on the
    sampled surface there rather than in it."""
    d = bridge.data
    h = float(d.qpos[2])  # the reset put the lowest foot just above z = 0: pelvis height over the ground
    x, y = float(hf.start_pos[0]), float(hf.start_pos[1])
    ground = max(float(hf.start_pos[2]), hf.height_at(x, y, radius=0.15))
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, hf.start_quat)
    d.qpos[0:3] = np.array([x, y, ground]) + R.reshape(3, 3)[:, 2] * h
    d.qpos[3:7] = hf.start_quat
    mujoco.mj_forward(bridge.model, d)
