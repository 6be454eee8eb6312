"""What the GVHC tracking task on mjlab is made of beyond mjlab's own G1 task, written by the project's venv
for scripts/mjlab_gvhc_task.py (the mjlab venv cannot import gvhc):

  OUT/task.json        {"terrain": {"scene", "hfields": [...]} or null, "randomization": {...}}
  OUT/hfield_<i>.npy   each height field's elevation (nrow, ncol) as MuJoCo compiled it, in [0, 1]

The terrain is the run's scene file, the one `gvhc run --scene` and the CPU trainer load
(RUN_DIR/scene_reference.xml, else scene_motion.xml): every colliding height field with its world pose, as
MuJoCo compiles that file, so mjlab collides with the same surface. It is in the reference's world, which
is why mjlab's envs all get their origin at the world origin there (scripts/mjlab_gvhc_task.py).
The randomisation is the CPU environment's (offline/train/config.py RandomizationConfig).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from gvhc.offline.train.config import RandomizationConfig
from gvhc.runtime.errors import GvhcError

SCENE_NAMES = ("scene_reference.xml", "scene_motion.xml")  # the reference's world: deployment scene, then the motion's
GROUND_TOL_M = 1e-6


class MjlabTaskError(GvhcError, ValueError):
    """The run's scene cannot be carried into mjlab as it is."""


@dataclass(frozen=True)
class HeightField:
    """One colliding height field: elevation (nrow, ncol) in [0, 1], MuJoCo's size (x half, y half, z top,
    base), its geom's world position and orientation (wxyz)."""

    name: str
    elevation: np.ndarray
    size: tuple[float, float, float, float]
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float]

    def heights(self) -> np.ndarray:
        """(nrow, ncol) world z of the surface [m] (for an upright geom)."""
        return self.pos[2] + self.elevation * self.size[2]


@dataclass(frozen=True)
class MjlabTask:
    path: Path  # task.json
    scene: Path | None
    hfields: tuple[HeightField, ...]

    def terrain_line(self) -> str:
        """The progress line saying which terrain mjlab trains on."""
        if not self.hfields:
            why = "the run has no scene file" if self.scene is None else f"{self.scene.name} has no height field"
            return f"terrain: plane ({why}; mjlab's default flat ground)"
        parts = [f"{h.elevation.shape[0]}x{h.elevation.shape[1]} cells, {2 * h.size[0]:.2f} x {2 * h.size[1]:.2f} m, "
                 f"z {h.heights().min():.3f}..{h.heights().max():.3f} m" for h in self.hfields]
        return (f"terrain: the run's height field from {self.scene} ({'; '.join(parts)}) over a plane at z 0, in the "
                f"reference's world (every env's origin there)")


def run_scene(run_dir: Path) -> Path | None:
    """The scene file the CPU trainer and the evaluation use by default, or None."""
    return next((run_dir / n for n in SCENE_NAMES if (run_dir / n).is_file()), None)


def scene_height_fields(scene: Path) -> tuple[HeightField, ...]:
    """Every colliding height field of a scene file (robot/scene_file.py form), as MuJoCo compiles it.
    A ground plane at z = 0 is mjlab's own plane; any other colliding geom is refused, by name."""
    import mujoco

    from gvhc.robot.scene_file import load_scene

    sf = load_scene(scene)
    try:
        m = mujoco.MjModel.from_xml_string(sf.terrain_xml)
    except ValueError as e:
        raise MjlabTaskError(f"{scene}: MuJoCo cannot load its terrain: {e}") from None
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    out: list[HeightField] = []
    refused: list[str] = []
    for g in range(m.ngeom):
        if m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0:
            continue  # drawn only (the mesh)
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom {g}"
        kind = m.geom_type[g]
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, d.geom_xmat[g])
        if kind == mujoco.mjtGeom.mjGEOM_HFIELD:
            h = m.geom_dataid[g]
            nr, nc, adr = int(m.hfield_nrow[h]), int(m.hfield_ncol[h]), int(m.hfield_adr[h])
            elev = np.asarray(m.hfield_data[adr:adr + nr * nc], dtype=np.float32).reshape(nr, nc).copy()
            out.append(HeightField(name, elev, tuple(float(x) for x in m.hfield_size[h]),
                                   tuple(float(x) for x in d.geom_xpos[g]), tuple(float(x) for x in quat)))
        elif kind == mujoco.mjtGeom.mjGEOM_PLANE and abs(d.geom_xpos[g][2]) < GROUND_TOL_M \
                and abs(d.geom_xmat[g][8] - 1.0) < GROUND_TOL_M:
            continue  # the ground plane mjlab's terrain has too
        else:
            refused.append(f"{name} ({mujoco.mjtGeom(kind).name.removeprefix('mjGEOM_').lower()})")
    if refused:
        raise MjlabTaskError(f"{scene}: colliding geoms other than height fields are not carried into mjlab's terrain: "
                             f"{', '.join(refused)}; make them visual (contype/conaffinity 0) with a height field that "
                             f"collides, as `gvhc reconstruct` writes, or train with --flat")
    return tuple(out)


def write_task(out: Path, scene: Path | None, randomization: RandomizationConfig = RandomizationConfig()) -> MjlabTask:
    """Write OUT/task.json (and the height fields) for scripts/mjlab_train.py --task."""
    out.mkdir(parents=True, exist_ok=True)
    hfields = scene_height_fields(scene) if scene is not None else ()
    terrain = None
    if hfields:
        entries = []
        for i, h in enumerate(hfields):
            np.save(out / f"hfield_{i}.npy", h.elevation)
            entries.append({"name": h.name, "data_file": f"hfield_{i}.npy", "nrow": int(h.elevation.shape[0]),
                            "ncol": int(h.elevation.shape[1]), "size": list(h.size), "pos": list(h.pos),
                            "quat": list(h.quat)})
        terrain = {"scene": str(scene), "hfields": entries}
    path = out / "task.json"
    path.write_text(json.dumps({"terrain": terrain, "randomization": asdict(randomization)}, indent=2) + "\n")
    return MjlabTask(path, scene, hfields)
