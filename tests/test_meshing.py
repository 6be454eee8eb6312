"""Aggregation and meshing (§4.4) on ground-truth geometry: the mesh lies on the true scene surface."""

from __future__ import annotations

import numpy as np

from gvhc.offline.meshing import MeshConfig, aggregate, mesh_points, write_stl


def test_mesh_of_a_floor_with_a_block_lies_on_the_surface(tmp_path):
    rng = np.random.default_rng(0)
    # two "frames" of points in a z-up metric frame: a floor, a 0.3 m block, and a robot at the origin
    floor = np.c_[rng.uniform(-1.5, 1.5, (30000, 2)), np.zeros(30000)]
    top = np.c_[rng.uniform(0.3, 0.7, (3000, 2)), np.full(3000, 0.3)]
    sides = np.c_[np.full(2000, 0.3), rng.uniform(0.3, 0.7, 2000), rng.uniform(0, 0.3, 2000)]
    scene = np.r_[floor, top, sides]
    robot = np.c_[rng.normal(0, 0.05, (500, 2)), rng.uniform(0, 1.3, 500)]
    pts = np.r_[scene, robot]
    Z = np.stack([pts, pts])[:, :, None, :]  # (T, N, 1, 3): one "image column" per point
    is_robot = np.zeros((2, len(pts), 1), bool)
    is_robot[:, len(scene):] = True
    agg = aggregate(Z, ~is_robot, is_robot, radius_m=1.0)
    m = np.median(robot[:, :2], axis=0)
    assert np.all(np.linalg.norm(agg[:, :2] - m, axis=1) < 1.0)  # eq. 16: only within r of the robot
    mesh = mesh_points(agg, MeshConfig())
    v = np.asarray(mesh.vertices)
    assert len(mesh.triangles) > 500
    # every vertex is near the true surface: the floor or the block
    d_floor = np.abs(v[:, 2])
    inside_block = (np.abs(v[:, 0] - 0.5) < 0.22) & (np.abs(v[:, 1] - 0.5) < 0.22)
    d_top = np.where(inside_block, np.abs(v[:, 2] - 0.3), np.inf)
    d_side = np.where((np.abs(v[:, 1] - 0.5) < 0.22) & (v[:, 2] < 0.32), np.abs(v[:, 0] - 0.3), np.inf)
    dist = np.minimum(d_floor, np.minimum(d_top, d_side))
    assert np.percentile(dist, 90) < 0.03
    stl = write_stl(mesh, tmp_path / "scene.stl")
    assert stl.stat().st_size > 10000
