"""Scene files (robot/scene_file.py): the reconstructed terrain and start pose, in MuJoCo and the runtime."""

from __future__ import annotations

import subprocess
import sys

import mujoco
import numpy as np
import pytest

from gvhc.bridges.mujoco_bridge import MujocoBridge
from gvhc.robot.mujoco_model import SimOptions
from gvhc.robot.scene_file import load_scene, scene_xml
from gvhc.robot.assets import mjcf_path
from gvhc.runtime.errors import ConfigError
from tests.conftest import ROOT

YAW = np.pi / 2


@pytest.fixture()
def scene(tmp_path, g1_cfg):
    import trimesh

    trimesh.creation.box(extents=[0.4, 0.4, 0.2], transform=trimesh.transformations.translation_matrix(
        [2.0, 2.0, 0.1])).export(tmp_path / "scene.stl")
    quat = np.array([np.cos(YAW / 2), 0, 0, np.sin(YAW / 2)])
    path = tmp_path / "scene.xml"
    path.write_text(scene_xml([tmp_path / "scene.stl"], mjcf_path(g1_cfg.mjcf), np.array([1.0, 2.0, 0.0]), quat))
    return path


def test_the_scene_file_alone_shows_the_g1_at_its_start_pose(scene):
    model = mujoco.MjModel.from_xml_path(str(scene))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    pelvis = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "pelvis")
    np.testing.assert_allclose(data.xpos[pelvis][:2], [1.0, 2.0], atol=1e-9)
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "terrain0") >= 0


def test_the_runtime_simulator_starts_the_g1_there_on_the_terrain(scene, g1_cfg):
    b = MujocoBridge(g1_cfg, SimOptions(scene=scene))
    q = b.data.qpos
    np.testing.assert_allclose(q[:2], [1.0, 2.0], atol=1e-9)
    np.testing.assert_allclose(q[3:7], [np.cos(YAW / 2), 0, 0, np.sin(YAW / 2)], atol=1e-9)
    assert 0.7 < q[2] < 0.85  # standing height above the start frame's ground point
    assert mujoco.mj_name2id(b.model, mujoco.mjtObj.mjOBJ_GEOM, "scene/terrain0") >= 0
    b.close()


def test_gvhc_run_takes_a_scene(scene):
    p = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "run", "--scene", str(scene), "--lockstep",
                        "--duration", "1.5", "--schedule", "stand@0"], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert p.returncode == 0, p.stderr


@pytest.mark.parametrize("text, needle", [
    ("<mujoco><worldbody>", "not valid XML"),
    ("<robot/>", "expected <mujoco>"),
    ('<mujoco><worldbody><frame name="g1_start" pos="1 2"/></worldbody></mujoco>', "pos="),
    ('<mujoco><asset><mesh name="m" file="nope.stl"/></asset><worldbody/></mujoco>', "nope.stl"),
])
def test_bad_scene_files_say_what_is_wrong(tmp_path, text, needle):
    p = tmp_path / "bad.xml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=needle):
        load_scene(p)
    with pytest.raises(ConfigError, match="no such file"):
        load_scene(tmp_path / "missing.xml")
