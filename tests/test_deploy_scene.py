"""The deployment scene (offline/deploy_scene.py): the recovered terrain, collided with as a height field (not
the mesh's convex hull), the G1 at the reference's first pose on it."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from gvhc.bridges.mujoco_bridge import MujocoBridge
from gvhc.robot.mujoco_model import SimOptions
from gvhc.robot.scene_file import load_scene
from gvhc.runtime.records import JointCommand
from gvhc.offline.deploy_scene import DeploySceneError, write_deploy_scene
from tests.test_path_follow import write_reference

YAW = 0.6


@pytest.fixture()
def run_dir(tmp_path):
    """A floor with a 0.4 m block beside the start and a pelvis path from (0.5, 0.2) at heading YAW."""
    import trimesh

    floor = trimesh.creation.box(extents=[3.0, 3.0, 0.02], transform=trimesh.transformations.translation_matrix(
        [0.5, 0.0, -0.01]))
    block = trimesh.creation.box(extents=[0.4, 0.4, 0.4], transform=trimesh.transformations.translation_matrix(
        [1.5, -0.8, 0.2]))
    trimesh.util.concatenate([floor, block]).export(tmp_path / "scene_motion.stl")
    t = np.arange(50) / 50.0
    xy = np.stack([0.5 + 0.4 * t * np.cos(YAW), 0.2 + 0.4 * t * np.sin(YAW)], axis=1)
    write_reference(tmp_path / "reference.npz", xy, np.full(50, YAW))
    return tmp_path


def _ray_z(model, data, x: float, y: float) -> float:
    gid = np.array([-1], dtype=np.int32)
    dist = mujoco.mj_ray(model, data, np.array([x, y, 3.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, gid)
    return 3.0 - dist


def test_the_scene_collides_with_the_terrain_as_it_is_and_starts_at_the_reference(run_dir, g1_cfg):
    path = write_deploy_scene(run_dir)
    sc = load_scene(path)
    assert sc.start_pos == pytest.approx([0.5, 0.2, 0.0], abs=0.015)
    assert sc.start_quat == pytest.approx([np.cos(YAW / 2), 0, 0, np.sin(YAW / 2)], abs=1e-6)
    b = MujocoBridge(g1_cfg, SimOptions(scene=path), lockstep=True)
    m, d = b.model, b.data
    terrain = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "scene/terrain_collision")
    assert m.geom_type[terrain] == mujoco.mjtGeom.mjGEOM_HFIELD
    # rays hit the height field at the block's top and on the floor right next to it (a convex hull of the
    # mesh would report the block's height everywhere between); mj_ray skips transparent geoms, and only the
    # collision geom should answer
    m.geom_rgba[:, 3] = 0.0
    m.geom_rgba[terrain, 3] = 1.0
    assert _ray_z(m, d, 1.5, -0.8) == pytest.approx(0.4, abs=0.02)
    assert _ray_z(m, d, 1.0, -0.3) == pytest.approx(0.0, abs=0.02)
    # limp and hanging in its start pose, as the virtual G1 holds it: nothing explodes, joints stay near limits
    hold = d.qpos[:7].copy()
    b.write(JointCommand.zero_torque(g1_cfg.n))
    for k in range(1, 251):
        b.step_until(k * 0.002)
        d.qpos[:7], d.qvel[:6] = hold, 0.0
    s = b.read()
    assert np.isfinite(s.q).all()
    touching = {m.geom(c.geom1 + c.geom2 - terrain).name for c in d.contact[:d.ncon] if terrain in (c.geom1, c.geom2)}
    assert all("foot" in g for g in touching), touching  # only the soles, nothing inside a hull
    assert np.all(s.q > g1_cfg.q_lower - 0.05) and np.all(s.q < g1_cfg.q_upper + 0.05)
    b.close()


def test_a_run_without_reference_or_mesh_is_a_clear_error(tmp_path, run_dir):
    with pytest.raises(DeploySceneError, match="no scene_motion.stl or scene.stl"):
        write_deploy_scene(tmp_path / "nothing")
    (run_dir / "reference.npz").unlink()
    with pytest.raises(DeploySceneError, match="reference.npz: missing"):
        write_deploy_scene(run_dir)
