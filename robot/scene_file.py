"""A GVHC scene file: MuJoCo terrain plus where the G1 starts, the form `gvhc reconstruct` writes.

    <mujoco model="gvhc_scene">
      <asset><mesh name="terrain0" file="scene.stl"/><hfield name="terrain_collision" file="scene.hfield" .../>
             <model name="g1" file=".../g1.xml"/></asset>
      <worldbody>
        <geom name="terrain0" type="mesh" mesh="terrain0" contype="0" conaffinity="0"/>   (drawn)
        <geom name="terrain_collision" type="hfield" .../>                               (collides)
        <frame name="g1_start" pos="x y z" quat="w x y z"><attach model="g1" body="pelvis" prefix=""/></frame>
      </worldbody>
    </mujoco>

Loaded on its own (MuJoCo's viewer, a training environment) it shows the G1 standing at its start pose.
The runtime builds the robot from its own config instead, so it reads only the terrain (everything but the
``g1_start`` frame and the robot model) and the start frame: the G1's ground point (z at the feet) and
heading. Any hand-written MJCF terrain in this form works too; the start frame is optional.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gvhc.runtime.errors import ConfigError

START_FRAME = "g1_start"


@dataclass(frozen=True, slots=True)
class SceneFile:
    path: Path
    terrain_xml: str  # an MJCF with the terrain only, asset paths made absolute
    start_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))  # (3,) ground point under the pelvis, world
    start_quat: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))  # (4,) wxyz heading


def _floats(el: ET.Element, key: str, n: int, default: list[float], where: str) -> np.ndarray:
    raw = el.get(key)
    if raw is None:
        return np.array(default, dtype=float)
    try:
        v = np.array([float(x) for x in raw.split()])
    except ValueError:
        raise ConfigError(f"{where}: {key}={raw!r}: expected {n} numbers") from None
    if v.shape != (n,) or not np.isfinite(v).all():
        raise ConfigError(f"{where}: {key}={raw!r}: expected {n} finite numbers")
    return v


def mesh_heightfield(stl: Path, res_m: float = 0.02) -> tuple[np.ndarray, float, float]:
    """(heights (nrow, ncol) [m], x0, y0): the mesh's top surface under vertical rays every res_m; row i at
    y0 + i res_m, column j at x0 + j res_m; 0 where no triangle is hit (the floor)."""
    import mujoco

    m = mujoco.MjModel.from_xml_string(f'<mujoco><asset><mesh name="t" file="{Path(stl).resolve()}"/></asset>'
                                       '<worldbody><geom type="mesh" mesh="t"/></worldbody></mujoco>')
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    import trimesh

    lo, hi = trimesh.load(stl).bounds  # not m.mesh_vert: MuJoCo re-centres a mesh on its inertial frame
    return grid_heights(m, d, lo, hi, res_m, str(stl))


MAX_GRID_CELLS = 4_000_000


def grid_heights(m, d, lo: np.ndarray, hi: np.ndarray, res_m: float, where: str
                 ) -> tuple[np.ndarray, float, float]:
    """(heights (nrow, ncol) [m] >= 0, x0, y0): the surfaces of a compiled MuJoCo scene under vertical rays
    every ``res_m`` over the box lo..hi (3,) [m], row i at y0 + i res_m, column j at x0 + j res_m; 0 where no
    geometry is hit (the floor). The one way a height field is sampled from a scene (the scene file's, gvhc
    check's terrain)."""
    xs = np.arange(lo[0], hi[0] + 0.5 * res_m, res_m)
    ys = np.arange(lo[1], hi[1] + 0.5 * res_m, res_m)
    if len(xs) * len(ys) > MAX_GRID_CELLS:
        raise ConfigError(f"{where}: {hi[0] - lo[0]:.1f} x {hi[1] - lo[1]:.1f} m is too large for a {res_m} m grid")
    return np.clip(ray_heights(m, d, xs, ys, float(hi[2]) + 0.1), 0.0, None), float(xs[0]), float(ys[0])


def ray_heights(m, d, xs: np.ndarray, ys: np.ndarray, top: float) -> np.ndarray:
    """(len(ys), len(xs)) height of the first surface a vertical ray from z = top meets (mj_ray: the real
    triangles, not the collision hull); 0 where it meets none."""
    import mujoco

    down = np.array([0.0, 0.0, -1.0])
    gid = np.zeros(1, dtype=np.int32)
    H = np.zeros((len(ys), len(xs)))
    p = np.array([0.0, 0.0, top])
    for i, y in enumerate(ys):
        p[1] = y
        for j, x in enumerate(xs):
            p[0] = x
            dist = mujoco.mj_ray(m, d, p, down, None, True, -1, gid)
            if dist >= 0:
                H[i, j] = top - dist
    return H


def write_hfield(path: Path, heights: np.ndarray) -> Path:
    """MuJoCo's binary height-field file: int32 nrow, int32 ncol, float32 data (row-major)."""
    nr, nc = heights.shape
    with open(path, "wb") as f:
        f.write(np.array([nr, nc], dtype=np.int32).tobytes())
        f.write(heights.astype(np.float32).tobytes())
    return path


def scene_xml(terrain_files: list[Path], g1_mjcf: Path, start_pos: np.ndarray, start_quat: np.ndarray,
              hfield: tuple[Path, np.ndarray, float, float, float] | None = None, base_body: str = "pelvis") -> str:
    """The scene file text: each mesh file as a static terrain geom, the G1 attached at its start frame by
    its base body (the robot config's ``base_body``).

    MuJoCo collides a mesh by its convex hull: a floor with blocks is one solid blob to it. With ``hfield``
    (file, heights (nrow, ncol), x0, y0, res_m) the meshes are drawn only and the height field collides."""
    visual_only = ' contype="0" conaffinity="0" group="1"' if hfield is not None else ""
    meshes = "".join(f'\n    <mesh name="terrain{i}" file="{f.name}"/>' for i, f in enumerate(terrain_files))
    geoms = "".join(f'\n    <geom name="terrain{i}" type="mesh" mesh="terrain{i}" rgba="0.6 0.6 0.6 1"{visual_only}/>'
                    for i in range(len(terrain_files)))
    if hfield is not None:
        f, H, x0, y0, res = hfield
        nr, nc = H.shape
        zmax = max(float(H.max()), 1e-3)
        hx, hy = 0.5 * (nc - 1) * res, 0.5 * (nr - 1) * res
        meshes += f'\n    <hfield name="terrain_collision" file="{f.name}" size="{hx:.6f} {hy:.6f} {zmax:.6f} 0.05"/>'
        geoms += (f'\n    <geom name="terrain_collision" type="hfield" hfield="terrain_collision" '
                  f'pos="{x0 + hx:.6f} {y0 + hy:.6f} 0" rgba="0.5 0.5 0.5 0" priority="1"/>')
    p = " ".join(f"{x:.6f}" for x in start_pos)
    q = " ".join(f"{x:.9f}" for x in start_quat)
    return (f'<mujoco model="gvhc_scene">\n  <asset>{meshes}\n    <model name="g1" file="{g1_mjcf}"/>\n  </asset>\n'
            f'  <worldbody>{geoms}\n    <frame name="{START_FRAME}" pos="{p}" quat="{q}">\n'
            f'      <attach model="g1" body="{base_body}" prefix=""/>\n    </frame>\n  </worldbody>\n</mujoco>\n')


def load_scene(path: Path) -> SceneFile:
    """Parse a scene file; errors name the file and what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"--scene {path}: no such file")
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise ConfigError(f"--scene {path}: not valid XML ({e})") from None
    if root.tag != "mujoco":
        raise ConfigError(f"--scene {path}: the root element is <{root.tag}>, expected <mujoco>")
    world = root.find("worldbody")
    if world is None:
        raise ConfigError(f"--scene {path}: no <worldbody>")
    start_pos, start_quat = np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])
    for fr in world.findall("frame"):
        if fr.get("name") == START_FRAME:
            start_pos = _floats(fr, "pos", 3, [0, 0, 0], f"{path}: <frame name={START_FRAME!r}>")
            start_quat = _floats(fr, "quat", 4, [1, 0, 0, 0], f"{path}: <frame name={START_FRAME!r}>")
            start_quat = start_quat / np.linalg.norm(start_quat)
            world.remove(fr)
    asset = root.find("asset")
    if asset is not None:
        for m in asset.findall("model"):
            asset.remove(m)
        for el in asset:
            f = el.get("file")
            if f is not None:
                full = (path.parent / f).resolve()
                if not full.is_file():
                    raise ConfigError(f"--scene {path}: <{el.tag} name={el.get('name')!r}> file {f!r} not found")
                el.set("file", str(full))
    compiler = root.find("compiler")
    if compiler is not None:  # asset paths are absolute now; relative dirs would misplace them
        for key in ("meshdir", "texturedir", "assetdir"):
            compiler.attrib.pop(key, None)
    return SceneFile(path, ET.tostring(root, encoding="unicode"), start_pos, start_quat)


def attach_terrain(spec, scene: SceneFile) -> None:
    """Add the scene's terrain to a robot MjSpec (names prefixed ``scene/``)."""
    import mujoco

    try:
        child = mujoco.MjSpec.from_string(scene.terrain_xml)
    except ValueError as e:
        raise ConfigError(f"--scene {scene.path}: MuJoCo cannot load its terrain: {e}") from None
    spec.attach(child, prefix="scene/", frame=spec.worldbody.add_frame())
