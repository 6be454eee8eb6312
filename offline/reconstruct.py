"""`gvhc reconstruct`: the scene side of the pipeline over one run directory, stage by stage.

Inputs through the ``files`` back-ends (the benchmark's formats: video.mp4, geometry.npz, masks.npz), so
any outside estimator plugs in by writing them. Each stage writes its artifact and a small JSON of its
parameters into RUN_DIR; a rerun skips a stage whose inputs and parameters did not change.

  registration.npz  T_cam_world (T,4,4), unregistered     (§4.3)
  alignment.npz     E, b, s, c                            (§4.4, automatic)
  scene.stl         the scene mesh                        (§4.4)
  scene.xml         a MuJoCo scene holding that mesh as terrain
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path
from typing import Callable

import numpy as np

from gvhc_runtime.errors import GvhcError
from offline.alignment import Alignment, automatic_alignment
from offline.meshing import MeshConfig, aggregate, mesh_points, write_stl
from offline.registration import Registration, RegistrationConfig, register, static_masks

INPUTS = ("video.mp4", "geometry.npz", "masks.npz")


class ReconstructError(GvhcError, FileNotFoundError):
    """A required input file is missing."""


def _fingerprint(files: list[Path], params: dict) -> str:
    h = hashlib.sha256(json.dumps(params, sort_keys=True, default=str).encode())
    for f in files:
        st = f.stat()
        h.update(f"{f.name}:{st.st_size}:{st.st_mtime_ns}".encode())
    return h.hexdigest()


def _stage(run: Path, name: str, files: list[Path], params: dict, compute: Callable[[], None],
           progress: Callable[[str], None]) -> bool:
    """Run compute() unless RUN_DIR/<name>.json records the same fingerprint; True when it ran."""
    meta = run / f"{name}.json"
    fp = _fingerprint(files, params)
    if meta.is_file() and json.loads(meta.read_text()).get("fingerprint") == fp:
        progress(f"reconstruct: {name}: up to date")
        return False
    progress(f"reconstruct: {name}")
    compute()
    meta.write_text(json.dumps({"stage": name, "params": params, "fingerprint": fp}, indent=2, default=str))
    return True


def _frames(video: Path) -> np.ndarray:
    import imageio.v2 as iio

    return np.stack([f for f in iio.get_reader(video)])  # list() would ask the reader's len(): inf


def scene_xml(stl: Path) -> str:
    """A MuJoCo scene with the mesh as static terrain (the robot is added by whoever loads it)."""
    return (f'<mujoco model="gvhc_scene">\n  <asset>\n    <mesh name="terrain" file="{stl.name}"/>\n  </asset>\n'
            '  <worldbody>\n    <geom name="terrain" type="mesh" mesh="terrain" rgba="0.6 0.6 0.6 1"/>\n'
            '  </worldbody>\n</mujoco>\n')


def reconstruct(inputs: Path, run: Path, reg_cfg: RegistrationConfig = RegistrationConfig(),
                mesh_cfg: MeshConfig = MeshConfig(), progress: Callable[[str], None] = print) -> Path:
    for name in INPUTS:
        if not (inputs / name).is_file():
            raise ReconstructError(f"{inputs / name}: missing (the files back-ends need {', '.join(INPUTS)})")
    run.mkdir(parents=True, exist_ok=True)
    files = [inputs / n for n in INPUTS]
    geo = np.load(inputs / "geometry.npz")
    masks = np.load(inputs / "masks.npz")["masks"]
    points, valid = geo["points"], geo["valid"]

    def do_registration() -> None:
        reg = register(_frames(inputs / "video.mp4"), points, valid, masks, reg_cfg)
        np.savez(run / "registration.npz", T_cam_world=reg.T_cam_world, unregistered=np.array(reg.unregistered))
        if reg.unregistered:
            progress(f"reconstruct: frames that could not be registered: {reg.unregistered}")

    _stage(run, "registration", files, asdict(reg_cfg), do_registration, progress)
    reg_npz = np.load(run / "registration.npz")
    reg = Registration(reg_npz["T_cam_world"], [], [int(i) for i in reg_npz["unregistered"]])
    ok = np.isfinite(reg.T_cam_world[:, 0, 0])
    static = static_masks(masks, reg_cfg.dilation_px) & valid & ok[:, None, None]

    def world() -> np.ndarray:
        Y = np.full(points.shape, np.nan)
        Y[ok] = reg.world_points(points[ok].astype(np.float64), list(np.flatnonzero(ok)))
        return Y

    def do_alignment() -> None:
        Y = world()
        pts = np.concatenate([Y[i][static[i]][::7] for i in np.flatnonzero(ok)])
        first = int(np.flatnonzero(ok)[0])
        al = automatic_alignment(pts, Y[first][valid[first] & masks[first]])
        np.savez(run / "alignment.npz", E=al.E, b=al.b, s=al.s, c=al.c)

    _stage(run, "alignment", files + [run / "registration.npz"], {"mode": "automatic"}, do_alignment, progress)
    a = np.load(run / "alignment.npz")
    al = Alignment(a["E"], a["b"], float(a["s"]), a["c"])

    def do_mesh() -> None:
        Z = al.apply(world())
        mesh = mesh_points(aggregate(Z, static, masks & valid, mesh_cfg.radius_m), mesh_cfg)
        write_stl(mesh, run / "scene.stl")
        (run / "scene.xml").write_text(scene_xml(run / "scene.stl"))

    _stage(run, "mesh", files + [run / "alignment.npz"], asdict(mesh_cfg), do_mesh, progress)
    return run
