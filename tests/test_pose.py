"""Pose estimation maths: the G1 model and its Jacobians, visibility, the bounded fit, interpolation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.spatial.transform import Rotation

from gvhc.offline.pose.fit import FitConfig, FrameFitter, solve_box, thin
from gvhc.offline.pose.interp import bridge, bridge_quat, continuous_quat, slerp, spline
from gvhc.offline.pose.visibility import Camera, visible


@pytest.fixture(scope="module")
def pose_model(g1_cfg):
    from gvhc.offline.pose.model import PoseModel

    return PoseModel(g1_cfg)


def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """T_world_cam (4, 4), OpenCV axes, world z up."""
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    T[:3, 3] = eye
    return T


def _camera(eye=(0.3, -3.2, 1.4), target=(0.0, 0.0, 0.6), w=320, h=240) -> Camera:
    K = np.array([[208.0, 0, w / 2 - 0.5], [0, 208.0, h / 2 - 0.5], [0, 0, 1]])
    return Camera(K, _look_at(np.array(eye), np.array(target)), w, h)


def _observe(model, q, cam, rng, noise=0.003):
    """The visible surface samples of pose q, as a camera would see them (with depth noise)."""
    R, t = model.placements(q)
    s, n = model.surface_world(R, t)
    p = s[visible(s, n, cam)]
    return p + rng.normal(0.0, noise, p.shape)


def test_surface_samples_cover_every_link(pose_model, g1_cfg):
    s = pose_model.surface
    assert len(s.p_local) >= 4000 and np.allclose(np.linalg.norm(s.n_local, axis=1), 1.0, atol=1e-6)
    assert set(s.link_names) >= {"pelvis", "torso_link", *g1_cfg.foot_bodies}
    assert np.bincount(s.link).min() >= 20  # every link with a mesh has samples
    # samples of a standing G1 span its size: about 1.3 m tall, feet on z = 0
    R, t = pose_model.placements(pose_model.default_q())
    p, _ = pose_model.surface_world(R, t)
    assert -0.01 < p[:, 2].min() < 0.02 and 1.2 < np.ptp(p[:, 2]) < 1.4


def test_point_jacobians_match_finite_differences(pose_model):
    rng = np.random.default_rng(1)
    m = pose_model
    q = m.q_from(np.array([0.2, -0.1, 0.8]), Rotation.random(random_state=3).as_quat(scalar_first=True),
                 np.clip(rng.normal(0, 0.3, m.cfg.n), m.lower, m.upper))
    R, t = m.placements(q, jacobians=True)
    s, _ = m.surface_world(R, t)
    idx = rng.choice(len(s), 60, replace=False)
    J = m.point_jacobian_rows(s[idx], m.surface.joint[idx])
    eps = 1e-6
    Jn = np.empty_like(J)
    for k in range(m.nv):
        dv = np.zeros(m.nv)
        dv[k] = eps
        R2, t2 = m.placements(m.integrate(q, dv))
        Jn[:, :, k] = (m.surface_world(R2, t2)[0][idx] - s[idx]) / eps
    assert np.abs(J - Jn).max() < 1e-5
    d = rng.normal(size=(len(idx), 3))
    assert np.allclose(m.point_jacobian_rows(s[idx], m.surface.joint[idx], d), np.einsum("ki,kin->kn", d, J))


def test_split_inverts_q_from(pose_model):
    rng = np.random.default_rng(2)
    pos, quat = rng.normal(size=3), Rotation.random(random_state=4).as_quat(scalar_first=True)
    qm = rng.normal(0, 0.2, pose_model.cfg.n)
    p2, q2, m2 = pose_model.split(pose_model.q_from(pos, quat, qm))
    assert np.allclose(p2, pos) and np.allclose(m2, qm) and abs(abs(q2 @ quat) - 1) < 1e-12


def test_solve_box_matches_a_bounded_qp_solver():
    rng = np.random.default_rng(0)
    for trial in range(20):
        A = rng.normal(size=(12, 8))
        H = A.T @ A + 0.1 * np.eye(8)
        g = rng.normal(size=8) * 3
        idx = np.array([0, 2, 3, 5, 7])
        lo, hi = -rng.uniform(0.05, 0.5, 5), rng.uniform(0.05, 0.5, 5)
        x = solve_box(H, g, idx, lo, hi)
        assert np.all(x[idx] >= lo - 1e-12) and np.all(x[idx] <= hi + 1e-12)
        bounds = [(None, None)] * 8
        for i, (a, b) in zip(idx, zip(lo, hi)):
            bounds[i] = (a, b)
        ref = minimize(lambda v: 0.5 * v @ H @ v + g @ v, np.zeros(8), jac=lambda v: H @ v + g, bounds=bounds,
                       method="L-BFGS-B", options={"ftol": 1e-15, "gtol": 1e-12})
        f = lambda v: 0.5 * v @ H @ v + g @ v  # noqa: E731
        assert f(x) <= f(ref.x) + 1e-9, trial  # exact: at least as good as the general solver


def test_visibility_drops_back_faces_and_hidden_points():
    cam = _camera(eye=(0.0, -3.0, 0.0), target=(0.0, 0.0, 0.0))
    # a unit sphere of samples in front of the camera: the far half faces away
    rng = np.random.default_rng(0)
    n = rng.normal(size=(4000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    p = 0.3 * n
    vis = visible(p, n, cam)
    towards = n @ (cam.centre_w / 3.0)  # cosine between the normal and the direction to the camera
    assert np.all(towards[vis] > -0.05)
    assert np.all(vis[towards > 0.6])  # the facing cap is seen; grazing samples may fall to the z-buffer
    assert 0.25 < vis.mean() <= 0.5
    # a point straight behind the sphere's front, facing the camera, is hidden
    p2 = np.vstack([p, [[0.0, 0.5, 0.0]]])
    n2 = np.vstack([n, [[0.0, -1.0, 0.0]]])
    assert not visible(p2, n2, cam)[-1]
    # ... and seen without the sphere
    assert visible(p2[-1:], n2[-1:], cam)[0]


def test_visibility_uses_the_observed_depth_for_props_in_front():
    cam = _camera(eye=(0.0, -3.0, 0.0), target=(0.0, 0.0, 0.0))
    p = np.array([[0.0, 0.0, 0.0]])
    n = np.array([[0.0, -1.0, 0.0]])
    depth = np.full((cam.height, cam.width), np.inf)
    mask = np.zeros((cam.height, cam.width), dtype=bool)
    assert visible(p, n, Camera(cam.K, cam.T_world_cam, cam.width, cam.height, depth, mask))[0]
    depth[:] = 1.5  # something seen 1.5 m from the camera, not the robot: hides the point at 3 m
    assert not visible(p, n, Camera(cam.K, cam.T_world_cam, cam.width, cam.height, depth, mask))[0]
    mask[:] = True  # ... unless it is the robot itself
    assert visible(p, n, Camera(cam.K, cam.T_world_cam, cam.width, cam.height, depth, mask))[0]


def test_fit_recovers_a_perturbed_pose(pose_model):
    m = pose_model
    rng = np.random.default_rng(5)
    cam = _camera()
    true = m.q_from(np.array([0.05, 0.02, 0.78]), np.array([np.cos(0.1), 0, 0, np.sin(0.1)]),
                    np.asarray(m.cfg.q_default) + np.clip(rng.normal(0, 0.15, m.cfg.n), -0.3, 0.3))
    true = m.clamp(true)
    pts = thin(_observe(m, true, cam, rng), 0.015)
    start = m.integrate(true, np.concatenate([[0.03, -0.02, 0.02, 0.03, -0.02, 0.04], rng.normal(0, 0.08, 29)]))
    fitter = FrameFitter(m, FitConfig())
    r = fitter.fit(pts, cam, m.clamp(start), iters=25)
    _, _, qm = m.split(r.q)
    _, _, qt = m.split(true)
    legs_torso = m.group_of_slot <= 2  # the legs and the waist are well seen from this side
    assert np.linalg.norm(r.q[:3] - true[:3]) < 0.01
    assert np.degrees(np.abs(qm - qt)[legs_torso]).mean() < 2.0
    assert r.inlier_frac > 0.9 and r.coverage > 0.85
    # the confidence of the fit falls where the pose is wrong
    bad = m.integrate(true, np.concatenate([[0.1, 0, 0, 0, 0, 0.3], np.zeros(29)]))
    e = fitter.evaluate(pts, cam, bad, 1.0)
    assert e.inlier_frac < 0.5 and e.coverage < 0.5


def test_fit_keeps_joints_inside_their_limits(pose_model):
    m = pose_model
    rng = np.random.default_rng(6)
    cam = _camera()
    qm = np.asarray(m.cfg.q_default).copy()
    k = m.cfg.joint_names.index("waist_roll_joint")
    beyond = qm.copy()
    beyond[k] = m.upper[k] + 0.25  # the data shows the torso rolled past the waist's limit
    q_data = m.q_from(np.array([0, 0, 0.78]), np.array([1.0, 0, 0, 0]), beyond)
    pts = thin(_observe(m, q_data, cam, rng), 0.015)
    start = m.q_from(np.array([0, 0, 0.78]), np.array([1.0, 0, 0, 0]), qm)
    r = FrameFitter(m).fit(pts, cam, start, iters=30, prior_scale=0.01)
    _, _, qf = m.split(r.q)
    assert np.all(qf >= m.lower - 1e-9) and np.all(qf <= m.upper + 1e-9)
    assert qf[k] > m.upper[k] - 0.1  # pushed towards the bound, not beyond


def test_depth_scale_is_recovered_with_fit_scale(pose_model):
    m = pose_model
    rng = np.random.default_rng(7)
    cam = _camera()
    true = m.default_q()
    pts = _observe(m, true, cam, rng, noise=0.002)
    pts = cam.centre_w + 1.04 * (pts - cam.centre_w)  # a depth map 4 % too deep
    r = FrameFitter(m, FitConfig(fit_scale=True, w_scale=1e-4)).fit(thin(pts, 0.015), cam, true, iters=20)
    assert r.sigma == pytest.approx(1 / 1.04, abs=0.01)
    assert np.linalg.norm(r.q[:3] - true[:3]) < 0.02


def test_thin_keeps_one_point_per_voxel():
    p = np.array([[0.001, 0, 0], [0.002, 0, 0], [0.02, 0, 0], [0.021, 0, 0], [0.5, 0.5, 0.5]])
    assert len(thin(p, 0.015)) == 3
    assert thin(np.zeros((0, 3)), 0.01).shape == (0, 3)
    # the packed voxel key keeps the same points as unique rows, negative coordinates and far points included
    rng = np.random.default_rng(0)
    for scale in (2.0, 3e4):  # 3e4 m / 0.015 m is past the packed key's range: the unique-rows path
        q = rng.uniform(-scale, scale, (20000, 3))
        q = np.concatenate([q, q[:5000] + 1e-4])
        key = np.floor(q / 0.015).astype(np.int64)
        _, first = np.unique(key, axis=0, return_index=True)
        np.testing.assert_array_equal(thin(q, 0.015), q[np.sort(first)])


# ---------------------------------------------------------------- interpolation


def test_slerp_halfway_and_sign_continuity():
    t = np.array([0.0, 1.0])
    q0 = np.array([1.0, 0, 0, 0])
    q1 = np.array([np.cos(0.5), 0, 0, np.sin(0.5)])  # 1 rad about z
    mid = slerp(t, np.stack([q0, -q1]), np.array([0.5]))[0]  # -q1 is the same rotation
    assert abs(abs(mid @ np.array([np.cos(0.25), 0, 0, np.sin(0.25)])) - 1) < 1e-12
    flips = np.array([[1.0, 0, 0, 0], [-0.99, 0, 0, -0.141], [0.98, 0, 0, 0.199]])
    c = continuous_quat(flips)
    assert np.all(np.sum(c[1:] * c[:-1], axis=1) > 0)


def test_spline_is_exact_for_cubics_and_holds_the_ends():
    t = np.linspace(0, 2, 9)
    y = np.stack([t ** 3 - 2 * t, 0.5 * t ** 2], axis=1)
    td = np.linspace(0, 2, 51)
    assert np.allclose(spline(t, y, td), np.stack([td ** 3 - 2 * td, 0.5 * td ** 2], axis=1), atol=1e-12)
    assert np.allclose(spline(t, y, np.array([-1.0, 3.0])), y[[0, -1]])
    assert np.allclose(spline(t[:1], y[:1], td), y[0])


def test_bridge_replaces_only_untrusted_frames():
    t = np.arange(10) / 10.0
    v = np.stack([t * 2.0, np.sin(t)], axis=1)
    bad = v.copy()
    bad[[3, 4, 7]] = 99.0
    trusted = np.ones(10, dtype=bool)
    trusted[[3, 4, 7]] = False
    out = bridge(t, trusted, bad)
    assert np.allclose(out[trusted], v[trusted])
    assert np.allclose(out[:, 0], v[:, 0], atol=1e-9)  # a line is bridged exactly
    assert np.abs(out[~trusted, 1] - v[~trusted, 1]).max() < 1e-3
    quats = Rotation.from_rotvec(np.outer(t, [0, 0, 1.0])).as_quat(scalar_first=True)
    qbad = quats.copy()
    qbad[[3, 4, 7]] = [0.0, 1.0, 0.0, 0.0]
    qb = bridge_quat(t, trusted, qbad)
    assert np.allclose(np.abs(np.sum(qb * quats, axis=1)), 1.0, atol=1e-9)
