"""Static scene registration (§4.3) on the synthetic benchmark: camera poses against ground truth."""

from __future__ import annotations

from pathlib import Path

import imageio.v2 as iio
import numpy as np
import pytest

from gvhc.offline.registration import Registration, RegistrationConfig, register
from gvhc.offline.similarity import kabsch

CFG = RegistrationConfig(gaps=(1, 2, 4, 8, 16))


@pytest.fixture(scope="module")
def bench(small_bench) -> Path:
    return small_bench


def _load(bench: Path):
    frames = np.stack([f for f in iio.get_reader(bench / "video.mp4")])  # list() asks len(): inf
    g = np.load(bench / "geometry.npz")
    masks = np.load(bench / "masks.npz")["masks"]
    cams = np.load(bench / "cameras.npz")["T_world_cam"]
    return frames, g["points"], g["valid"], masks, cams


def _ate(reg: Registration, cams: np.ndarray) -> np.ndarray:
    gt = np.linalg.inv(cams[0]) @ cams  # camera t in camera 0's frame
    est = np.linalg.inv(reg.T_cam_world)
    return np.linalg.norm(gt[:, :3, 3] - est[:, :3, 3], axis=1)


def test_kabsch_recovers_a_known_transform():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 3))
    a = 0.7
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    t = np.array([0.3, -0.2, 1.0])
    Rk, tk, sk = kabsch(x, x @ R.T + t)
    np.testing.assert_allclose(Rk, R, atol=1e-12)
    np.testing.assert_allclose(tk, t, atol=1e-12)
    assert sk == 1.0
    Rk, tk, sk = kabsch(x, 1.07 * x @ R.T + t, scale=True)  # Umeyama: the similarity, scale included
    np.testing.assert_allclose(Rk, R, atol=1e-12)
    np.testing.assert_allclose(tk, t, atol=1e-12)
    assert abs(sk - 1.07) < 1e-12


def test_pose_graph_solves_per_frame_scale_and_keeps_frame_0_at_one():
    from gvhc.offline.registration import Edge, solve_pose_graph
    from gvhc.offline.similarity import sim_matrix, sim_parts

    rng = np.random.default_rng(1)
    n = 6
    s_true = np.array([1.0, 1.02, 0.97, 1.05, 1.01, 0.99])
    T_true = np.stack([sim_matrix(np.asarray(s_true[i]), np.eye(3), np.array([0.1 * i, 0.0, 0.0])) for i in range(n)])
    edges = []
    for a in range(n):
        for b in range(a + 1, min(n, a + 3)):
            M = T_true[b] @ np.linalg.inv(T_true[a])
            M[:3, 3] += rng.normal(0, 1e-4, 3)
            edges.append(Edge(a, b, M, 500, 0.005))
    T, missing, _ = solve_pose_graph(n, edges, scale=True)
    assert missing == []
    s, _, t = sim_parts(T)
    np.testing.assert_allclose(s, s_true, atol=1e-3)
    np.testing.assert_allclose(t, T_true[:, :3, 3], atol=1e-3)
    T_rigid, _, _ = solve_pose_graph(n, edges, scale=False)  # the paper's rigid variant: no scale at all
    np.testing.assert_allclose(sim_parts(T_rigid)[0], 1.0, atol=1e-9)


def _walk(n: int) -> np.ndarray:
    """(n, 4, 4) world -> camera similarities of a camera that turns and rescales as it goes, so edge
    compositions do not commute and a composition in the wrong order is caught."""
    from scipy.spatial.transform import Rotation

    T = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        T[i, :3, :3] = (1.0 + 0.01 * i) * Rotation.from_euler("zx", [4.0 * i, 1.5 * i], degrees=True).as_matrix()
        T[i, :3, 3] = [-0.1 * i, 0.02 * i, 0.01 * i * i]
    return T


def _edge(T: np.ndarray, a: int, b: int, off_m: float = 0.0, inliers: int = 500):
    from gvhc.offline.registration import Edge

    T_ab = T[b] @ np.linalg.inv(T[a])
    T_ab[0, 3] += off_m
    return Edge(a, b, T_ab, inliers, 0.01)


def test_a_wrong_long_edge_is_judged_by_the_fewest_hop_chain_of_short_ones():
    """Wrong wide-gap edges agree with each other (a floor fits any in-plane shift); the short edges decide.
    Here the gap-4 edge's two gap-2 halves are missing, so only a chain of gap-1 edges can expose it."""
    from gvhc.offline.registration import verify_edges

    T = _walk(13)
    edges = [_edge(T, a, a + 1) for a in range(8)] + [_edge(T, a, a + 2) for a in range(3, 7)]
    wrong = _edge(T, 0, 4, off_m=0.8, inliers=900)  # 0.8 m off, more inliers than any honest edge
    right = _edge(T, 4, 8, off_m=0.01)
    kept = verify_edges(edges + [wrong, right], 0.05, 3.0)
    assert wrong not in kept and right in kept and all(e in kept for e in edges)
    lone = _edge(T, 8, 12)  # no chain of shorter edges: may be the only bridge, kept
    assert lone in verify_edges(edges + [lone], 0.05, 3.0)


def test_a_frame_whose_short_edge_failed_is_checked_through_its_incoming_edges():
    """Frame 4's gap-1 edge failed. Its gap-2 edge is checked backwards through frame 3 (3 -> 4 reversed,
    then 3 -> 5 -> 6), so a wrong one neither survives nor vouches for the frame's longer edges."""
    from gvhc.offline.registration import verify_edges

    T = _walk(13)
    edges = [_edge(T, a, a + 1) for a in range(12) if a != 4]
    edges += [_edge(T, a, a + 2) for a in range(11) if a != 4]
    wrong = _edge(T, 4, 6, off_m=0.6, inliers=900)
    right = _edge(T, 4, 8, off_m=0.01)
    kept = verify_edges(edges + [wrong, right], 0.05, 3.0)
    assert wrong not in kept and right in kept
    assert [e for e in edges if e not in kept] == []


def test_registration_undoes_per_frame_depth_scale_drift(bench):
    """A monocular estimator's depth scale wanders: with scale the trajectory is recovered in frame 0's
    units; the paper's rigid fit turns each frame's scale into translation error."""
    frames, points, valid, masks, cams = _load(bench)
    drift = 1.0 + 0.03 * np.sin(np.linspace(0.0, np.pi, len(frames)))  # up to 3 %, frame 0 exact
    drifted = points * drift[:, None, None, None].astype(np.float32)
    errs = {}
    for scale in (True, False):
        reg = register(frames, drifted, valid, masks, RegistrationConfig(gaps=CFG.gaps, scale=scale))
        errs[scale] = float(_ate(reg, cams).mean())
        if scale:
            from gvhc.offline.similarity import sim_parts

            s = sim_parts(reg.T_cam_world)[0]  # x_t = s_t R_t y + t_t: s_t is frame t's depth scale
            assert np.abs(s / drift - 1.0).max() < 0.01, (s, drift)
    assert errs[True] < 0.05 and errs[True] < errs[False], errs


def test_registration_with_exact_geometry_tracks_the_camera(bench):
    frames, points, valid, masks, cams = _load(bench)
    reg = register(frames, points, valid, masks, CFG)
    assert reg.unregistered == []
    err = _ate(reg, cams)
    path = np.linalg.norm(np.diff(cams[:, :3, 3], axis=0), axis=1).sum()
    assert path > 1.0  # the camera really moves
    assert err.mean() < 0.05, err  # 320x240 here; the full 720p benchmark is the 1 cm figure
    # world points (eq. 9): the static scene seen in the first and the last frame lands in one place
    Y = reg.world_points(points[[0, -1]].astype(np.float64), [0, len(frames) - 1])
    floor = [Y[k][valid[i] & ~masks[i]] for k, i in enumerate((0, len(frames) - 1))]
    gt_up = np.linalg.inv(cams[0])[:3, :3] @ np.array([0.0, 0.0, 1.0])  # world z in camera 0's frame
    heights = [np.median(f @ gt_up) for f in floor]
    assert abs(heights[0] - heights[1]) < 0.03


def test_frames_without_usable_geometry_are_reported_not_invented(bench):
    frames, points, valid, masks, cams = _load(bench)
    valid = valid.copy()
    valid[16:] = False  # texture-poor / failed geometry: nothing to match in the last frames
    reg = register(frames, points, valid, masks, CFG)
    assert reg.unregistered == list(range(16, 24))
    assert np.isnan(reg.T_cam_world[16:]).all()
    assert np.isfinite(reg.T_cam_world[:16]).all()


def test_automatic_alignment_on_the_registered_benchmark(bench):
    from gvhc.offline.alignment import automatic_alignment

    frames, points, valid, masks, cams = _load(bench)
    reg = register(frames, points, valid, masks, CFG)
    Y = reg.world_points(points.astype(np.float64))
    static = np.concatenate([Y[i][valid[i] & ~masks[i]][::7] for i in range(len(frames))])
    robot0 = Y[0][valid[0] & masks[0]]
    al = automatic_alignment(static, robot0)
    true_up = cams[0][:3, :3].T @ np.array([0.0, 0.0, 1.0])  # world z seen from camera 0
    err_deg = np.degrees(np.arccos(np.clip(al.up_in_Y @ true_up, -1.0, 1.0)))
    assert err_deg < 2.0
    assert abs(al.s - 1.0) < 0.05  # the benchmark's geometry is metric: the scale found must be ~1


def test_scene_chain_registration_alignment_mesh_matches_the_true_scene(bench):
    """Video + exact geometry -> registered -> automatically aligned -> meshed; the mesh, mapped back into
    the benchmark's world, lies on its props and floor."""
    import json

    from gvhc.offline.alignment import automatic_alignment
    from gvhc.offline.meshing import aggregate, mesh_points
    from gvhc.offline.registration import static_masks
    from tests.test_synthetic import _distance_to_scene

    frames, points, valid, masks, cams = _load(bench)
    reg = register(frames, points, valid, masks, CFG)
    Y = reg.world_points(points.astype(np.float64))
    static = static_masks(masks, CFG.dilation_px) & valid
    al = automatic_alignment(np.concatenate([Y[i][static[i]][::7] for i in range(len(frames))]), Y[0][valid[0] & masks[0]])
    Z = al.apply(Y)
    mesh = mesh_points(aggregate(Z, static, masks & valid, radius_m=1.5))
    v = np.asarray(mesh.vertices)
    v_Y = ((v - al.c) / al.s - al.b) @ al.E  # back into camera 0's frame (E is a rotation)
    v_world = v_Y @ cams[0][:3, :3].T + cams[0][:3, 3]
    props = json.loads((bench / "synth.json").read_text())["props"]
    d = _distance_to_scene(v_world, props)
    assert np.percentile(d, 90) < 0.05, np.percentile(d, [50, 90, 99])


def test_registration_undoes_a_smooth_per_frame_depth_warp(bench):
    """The default corruption's warp (2 %, random phase per frame) bends each frame's geometry; a similarity per
    frame leaves the bend as camera error, the (opt-in) per-frame depth-bend refinement removes most of it."""
    from gvhc.offline.synthetic.corrupt import Corruption, corrupt_depth

    frames, points, valid, masks, cams = _load(bench)
    warped, ok = corrupt_depth(points, valid, Corruption(0.0, 0.0, 0.02, 0.0, 10.0, 0.0, 0.0), np.random.default_rng(0))
    errs = {}
    for degree in (3, 0):
        reg = register(frames, warped, ok, masks, RegistrationConfig(gaps=CFG.gaps, warp_degree=degree))
        errs[degree] = float(np.sqrt(np.mean(_ate(reg, cams) ** 2)))
        assert (reg.depth_warp is None) == (degree == 0)
    assert errs[3] < 0.7 * errs[0], errs


def test_repeated_frames_are_found_and_take_their_originals_pose():
    """A clip converted from 24 to 30 fps repeats every fourth frame: the smoothing runs over the distinct
    frames (over the index it bent the path, 2.4 cm ATE against 0.8), and a repeat keeps its original's pose."""
    from gvhc.offline.registration import repeated_frames, smooth_poses
    from gvhc.offline.synthetic.image_corrupt import frame_map

    m = frame_map(24, 24.0, 30.0)
    rng = np.random.default_rng(0)
    base = [rng.integers(0, 255, (12, 16), dtype=np.uint8) for _ in range(24)]
    gray = [base[i] for i in m]
    rep = repeated_frames(gray, 0.5)
    np.testing.assert_array_equal(rep, np.r_[False, np.diff(m) == 0])
    # the true camera moves uniformly in source time: 5 cm a source frame along x
    T_world_cam = np.repeat(np.eye(4)[None], len(m), 0)
    T_world_cam[:, 0, 3] = 0.05 * m
    T = np.linalg.inv(T_world_cam)
    out = smooth_poses(T, RegistrationConfig(), rep)
    c = np.linalg.inv(out)[:, 0, 3]
    np.testing.assert_allclose(c, 0.05 * m, atol=1e-9)  # a uniform motion survives the smoothing exactly
    flat = np.linalg.inv(smooth_poses(T, RegistrationConfig()))[:, 0, 3]
    assert np.abs(flat - 0.05 * m).max() > 0.005  # over the index, the repeats bend it


def test_free_space_tells_a_wrong_edge_from_a_right_one(small_bench):
    """The opt-in edge check (registration.max_violation): the true relative pose of two frames leaves (almost)
    no static point of one in front of the other's surface; the same pose 40 cm off leaves many, even along
    the floor, where only the props can tell."""
    from gvhc.offline.free_space import FreeSpace, intrinsics_from_points
    from gvhc.offline.registration import static_masks

    g = np.load(small_bench / "geometry.npz")
    points, valid = g["points"], g["valid"]
    masks = np.load(small_bench / "masks.npz")["masks"]
    K = np.load(small_bench / "intrinsics.npz")["K"]
    assert np.allclose(intrinsics_from_points(points[0], valid[0]), K[0], atol=1e-3)
    assert intrinsics_from_points(points[0], np.zeros_like(valid[0])) is None
    cams = np.load(small_bench / "cameras.npz")["T_world_cam"]
    free = FreeSpace(points, static_masks(masks, 5) & valid)
    rng = np.random.default_rng(0)
    a, b = 2, 10
    T_ab = np.linalg.inv(cams[b]) @ cams[a]
    right = free.violation(a, b, T_ab, rng)
    off = []
    for shift in ([0.4, 0.0, 0.0], [0.0, 0.0, 0.4]):  # sideways (along the floor), and along the view
        wrong = T_ab.copy()
        wrong[:3, 3] += T_ab[:3, :3] @ np.array(shift)
        off.append(free.violation(a, b, wrong, rng))
    assert right < 0.02 and off[0] > 0.05 and off[1] > 0.3, (right, off)
