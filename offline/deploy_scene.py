"""The scene a recovered motion is deployed in: the terrain of the reference's world with the G1 standing
where the reference starts.

``gvhc reconstruct`` writes RUN_DIR/scene.xml in the aligned world, its start pose from the robot's masked
points (biased a few cm towards the camera); ``gvhc estimate-motion`` writes RUN_DIR/scene_motion.xml in
the motion's world (scene.stl scaled by world_scale), its start from the first frame's fit before the
contact repair (feet a few cm inside the floor are common there). The reference (RUN_DIR/reference.npz)
is what the robot follows, in the motion's world and repaired, so its first pelvis pose is the start:
RUN_DIR/scene_reference.xml is the scene file (robot/scene_file.py: the mesh drawn, its height field
colliding, since MuJoCo collides a mesh as its convex hull) with ``g1_start`` there, on the ground below
the pelvis, at the reference's heading. Its height field is RUN_DIR/scene_reference.hfield.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gvhc.runtime.errors import GvhcError

SCENE_NAME = "scene_reference.xml"


class DeploySceneError(GvhcError, ValueError):
    """The run directory cannot give a deployment scene (no reference, no mesh)."""


def reference_start(reference: Path, body: str = "pelvis") -> tuple[np.ndarray, float]:
    """((3,) pelvis position [m], heading [rad]) at the reference's first frame."""
    from gvhc.runtime.spatial import quat_yaw

    if not reference.is_file():
        raise DeploySceneError(f"{reference}: missing (run gvhc estimate-motion)")
    z = np.load(reference)
    names = [str(b) for b in z["body_names"]]
    if body not in names:
        raise DeploySceneError(f"{reference}: no body {body!r} in body_names")
    b = names.index(body)
    return np.asarray(z["body_pos_w"][0, b], dtype=np.float64), float(quat_yaw(z["body_quat_w"][0, b]))


def write_deploy_scene(run_dir: Path, robot: str = "g1_29dof", res_m: float = 0.02) -> Path:
    """RUN_DIR/scene_reference.xml (returned) and its height field."""
    from gvhc.robot.scene_file import mesh_heightfield, scene_xml, write_hfield
    from gvhc.robot.assets import mjcf_path
    from gvhc.robot.config import load_robot_config

    mesh = run_dir / "scene_motion.stl"
    if not mesh.is_file():
        mesh = run_dir / "scene.stl"  # estimate-motion kept the aligned world's scale
    if not mesh.is_file():
        raise DeploySceneError(f"{run_dir}: no scene_motion.stl or scene.stl (run gvhc reconstruct)")
    cfg = load_robot_config(robot)
    pelvis, yaw = reference_start(run_dir / "reference.npz", cfg.base_body)
    H, x0, y0 = mesh_heightfield(mesh, res_m)
    # the ground under the pelvis: the highest terrain cell below it (the bilinear surface MuJoCo collides with)
    j = int(np.clip(round((pelvis[0] - x0) / res_m), 0, H.shape[1] - 1))
    i = int(np.clip(round((pelvis[1] - y0) / res_m), 0, H.shape[0] - 1))
    window = H[max(i - 1, 0):i + 2, max(j - 1, 0):j + 2]
    below = window[window < pelvis[2] - 0.3]
    ground = float(below.max()) if below.size else 0.0
    hfield = write_hfield(run_dir / "scene_reference.hfield", H)
    quat = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    out = run_dir / SCENE_NAME
    out.write_text(scene_xml([mesh], mjcf_path(cfg.mjcf), np.array([pelvis[0], pelvis[1], ground]),
                             quat, (hfield, H, x0, y0, res_m), base_body=cfg.base_body))
    return out
