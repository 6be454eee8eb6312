"""The Pinocchio safety model against MuJoCo (same MJCF), the official URDF, and finite differences."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gvhc.robot.mujoco_model import SimOptions, build_model, standing_height
from gvhc.robot.config import load_robot_config
from gvhc.robot.pin_model import PinModel
from gvhc.safety.support import feet_in_contact, point_in_polygon_margin, support_margin, support_polygon

N_RANDOM = 20


@pytest.fixture(scope="module")
def cfg(g1_cfg):
    return g1_cfg


@pytest.fixture(scope="module")
def pm(cfg) -> PinModel:
    return PinModel(cfg)


@pytest.fixture(scope="module")
def mj(cfg):
    return build_model(cfg, SimOptions())


def _random_poses(cfg, seed: int, n: int = N_RANDOM):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = rng.uniform(cfg.q_lower, cfg.q_upper)
        pos = rng.uniform(-2.0, 2.0, 3)
        quat = rng.standard_normal(4)
        yield q, pos, quat / np.linalg.norm(quat)


def _mj_kinematics(model, idx, q, pos, quat):
    data = mujoco.MjData(model)
    data.qpos[0:3] = pos
    data.qpos[3:7] = quat
    act = idx.active
    data.qpos[idx.qpos_adr[act]] = q[act]
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    return data


# ------------------------------------------------------------------ configuration mapping


def test_slots_mapped_by_name_and_quaternion_is_converted(cfg, pm):
    for i, name in enumerate(cfg.joint_names):
        assert pm.model.names[int(pm._joint_of_slot[i])] == name
    q_motor = np.arange(cfg.n, dtype=float) / 100.0
    w, x, y, z = 0.5, -0.5, 0.5, 0.5
    q = pm.q_pin(q_motor, np.array([1.0, 2.0, 3.0]), np.array([w, x, y, z]) * 2.0)  # not unit: normalised
    np.testing.assert_allclose(q[:7], [1, 2, 3, x, y, z, w])
    for i, name in enumerate(cfg.joint_names):
        assert q[pm.model.idx_qs[pm.model.getJointId(name)]] == q_motor[i]
    with pytest.raises(ValueError, match="q_motor"):
        pm.q_pin(np.zeros(cfg.n - 1))


# ------------------------------------------------------------------ kinematics vs MuJoCo


def test_fk_com_and_feet_match_mujoco(cfg, pm, mj):
    model, idx = mj
    names = [model.body(b).name for b in range(1, model.nbody)]
    assert sorted(names) == sorted(pm.body_names)
    foot_geoms = {
        f: [g for g in range(model.ngeom) if model.geom_bodyid[g] == model.body(f).id and model.geom_contype[g]]
        for f in cfg.foot_bodies
    }
    pos_err = rot_err = com_err = foot_err = 0.0
    for q, pos, quat in _random_poses(cfg, seed=0):
        data = _mj_kinematics(model, idx, q, pos, quat)
        qp = pm.q_pin(q, pos, quat)
        placements = pm.body_placements(qp)
        for b, name in enumerate(names, start=1):
            T = placements[name]
            pos_err = max(pos_err, np.abs(T[:3, 3] - data.xpos[b]).max())
            rot_err = max(rot_err, np.abs(T[:3, :3] - data.xmat[b].reshape(3, 3)).max())
        com_err = max(com_err, np.abs(pm.com(qp) - data.subtree_com[idx.base_body]).max())
        feet = pm.foot_points(qp, bottom=False)
        for foot, geoms in foot_geoms.items():
            ends = []
            for g in geoms:
                axis = data.geom_xmat[g].reshape(3, 3)[:, 2] * model.geom_size[g, 1]
                ends += [data.geom_xpos[g] - axis, data.geom_xpos[g] + axis]
            ends = np.array(ends)
            # Same set of points (the order within a capsule may differ).
            dmat = np.linalg.norm(feet[foot][:, None, :] - ends[None, :, :], axis=2)
            foot_err = max(foot_err, dmat.min(axis=1).max(), dmat.min(axis=0).max())
    assert pos_err < 1e-6, pos_err
    assert rot_err < 1e-6, rot_err
    assert com_err < 1e-6, com_err
    assert foot_err < 1e-6, foot_err
    assert pm.mass == pytest.approx(model.body_subtreemass[idx.base_body], rel=1e-9)


def test_body_poses_array_matches_dict(cfg, pm):
    qp = pm.q_pin(cfg.q_default, np.array([0.1, -0.2, 0.8]), np.array([0.9, 0.1, 0.0, 0.2]))
    arr = pm.body_poses(qp)
    d = pm.body_placements(qp)
    assert arr.shape == (len(pm.body_names), 4, 4)
    for i, name in enumerate(pm.body_names):
        np.testing.assert_array_equal(arr[i], d[name])


def test_locked_joints_held_at_zero_like_the_simulator():
    cfg23 = load_robot_config("g1_23dof")
    pm23 = PinModel(cfg23)
    model, idx = build_model(cfg23, SimOptions())  # the locked joints are deleted there
    assert (pm23.q_idx[cfg23.locked_mask] == -1).all()
    err = 0.0
    for q, pos, quat in _random_poses(cfg23, seed=3, n=5):
        data = _mj_kinematics(model, idx, q, pos, quat)  # ignores the locked slots' values
        placements = pm23.body_placements(pm23.q_pin(q, pos, quat))
        for b in range(1, model.nbody):
            err = max(err, np.abs(placements[model.body(b).name][:3, 3] - data.xpos[b]).max())
        dj = pm23.distance_jacobians(q, pm23.active_pairs[:20])
        assert (dj.gradient[:, cfg23.locked_mask] == 0).all()
    assert err < 1e-6, err


# ------------------------------------------------------------------ kinematics vs the official URDF


def test_urdf_gives_the_same_kinematics(cfg, pm):
    from gvhc.robot.urdf_reference import fetch_g1_urdf

    path = fetch_g1_urdf()
    assert (path.parent / "ORIGIN.txt").is_file() and (path.parent / "LICENSE").is_file()
    um = pin.buildModelFromUrdf(str(path), pin.JointModelFreeFlyer())
    ud = um.createData()
    assert um.nq == pm.nq and um.nv == pm.nv
    # MJCF bodies are URDF links (BODY frames); the MJCF's IMU sites are URDF links too.
    mj_frames = {pm.model.frames[f].name: f for f in range(pm.model.nframes)
                 if pm.model.frames[f].type in (pin.FrameType.BODY, pin.FrameType.OP_FRAME)}  # fmt: skip
    common = [n for n in mj_frames if um.existFrame(n, pin.FrameType.BODY)]
    assert set(pm.body_names) <= set(common)
    assert {"imu_in_pelvis", "imu_in_torso"} <= set(common)
    u_ids = [um.getFrameId(n, pin.FrameType.BODY) for n in common]
    u_q = [um.idx_qs[um.getJointId(n)] for n in cfg.joint_names]
    pos_err = rot_err = 0.0
    for q, pos, quat in _random_poses(cfg, seed=1):
        qp = pm.q_pin(q, pos, quat)
        qu = np.zeros(um.nq)
        qu[:7] = qp[:7]  # same free-flyer convention: both are Pinocchio models
        qu[u_q] = q
        pin.framesForwardKinematics(pm.model, pm.data, qp)
        pin.framesForwardKinematics(um, ud, qu)
        for name, uf in zip(common, u_ids):
            a, b = pm.data.oMf[mj_frames[name]], ud.oMf[uf]
            pos_err = max(pos_err, np.abs(a.translation - b.translation).max())
            rot_err = max(rot_err, np.abs(a.rotation - b.rotation).max())
    # The two files round the same numbers differently (e.g. quat 0.0873386 vs rpy 0.1749): sub-micrometre.
    print(f"URDF vs MJCF over {len(common)} frames: max position diff {pos_err:.2e} m, rotation {rot_err:.2e}")
    assert pos_err < 1e-5, pos_err
    assert rot_err < 1e-5, rot_err
    assert sum(i.mass for i in um.inertias) == pytest.approx(pm.mass, abs=1e-6)


# ------------------------------------------------------------------ self-collision


def _neutral_contacts(pm: PinModel) -> set[frozenset[str]]:
    """Every geom pair on different rigid bodies whose distance at the neutral pose is <= 0."""
    return {frozenset((f.geom_a, f.geom_b)) for f in pm.filtered_pairs if f.reason != "same body" and f.distance <= 0}


def test_collision_pairs_filtered_from_geometry(cfg, pm, mj):
    model, _ = mj
    ng = len(pm.geom_names)
    n_all = ng * (ng - 1) // 2
    assert len(pm.active_pairs) + len(pm.filtered_pairs) == n_all
    reasons = [f.reason for f in pm.filtered_pairs]
    body = dict(zip(pm.geom_names, pm.geom_bodies))
    # Every same-body pair is filtered, and no active pair shares a body.
    assert all(body[a] != body[b] for a, b in pm.active_pairs)
    assert reasons.count("same body") == sum(
        body[a] == body[b] for i, a in enumerate(pm.geom_names) for b in pm.geom_names[i + 1:]
    )
    # About a dozen pairs touch at the neutral pose; all of them are filtered.
    touching = _neutral_contacts(pm)
    assert 8 <= len(touching) <= 16, touching
    active = {frozenset(p) for p in pm.active_pairs}
    assert not touching & active
    # The non-adjacent touching pairs found geometrically are exactly the MJCF's own <exclude> body pairs.
    excludes = {frozenset((model.body(s >> 16).name, model.body(s & 0xFFFF).name)) for s in model.exclude_signature}
    by_contact = {
        frozenset((body[f.geom_a], body[f.geom_b])) for f in pm.filtered_pairs if f.reason.startswith("touching")
    }
    assert by_contact == excludes
    # The remaining pairs are clear at the neutral and the default pose.
    for q in (np.zeros(cfg.n), cfg.q_default):
        rep = pm.self_collision(q)
        assert rep.ok and rep.min_distance > 0, rep
        assert rep.min_distance == pytest.approx(pm.pair_distances(q).min(), abs=1e-12)


def test_arm_through_torso_is_a_collision(cfg, pm):
    q = cfg.q_default.copy()
    q[cfg.index_of("left_shoulder_pitch_joint")] = -1.0
    q[cfg.index_of("left_shoulder_roll_joint")] = -1.5  # strongly inward: the upper arm enters the torso
    rep = pm.self_collision(q)
    assert not rep.ok
    assert rep.min_distance < -0.05
    hit = {frozenset((a, b)) for a, b, _ in rep.below}
    assert frozenset(("torso_collision", "left_shoulder_yaw_collision")) in hit
    assert set(rep.closest) == {"torso_collision", "left_shoulder_yaw_collision"}
    assert [d for _, _, d in rep.below] == sorted(d for _, _, d in rep.below)
    # A positive clearance lists near pairs too, closest first, and never fewer.
    near = pm.self_collision(q, min_clearance=0.05)
    assert len(near.below) >= len(rep.below)
    assert all(d < 0.05 for _, _, d in near.below)


def _fd_check(pm: PinModel, q: np.ndarray, pairs, eps: float = 1e-6) -> float:
    dj = pm.distance_jacobians(q, pairs)
    fd = np.zeros_like(dj.gradient)
    for i in range(q.size):
        e = np.zeros(q.size)
        e[i] = eps
        d_plus = pm.distance_jacobians(q + e, pairs).distance
        d_minus = pm.distance_jacobians(q - e, pairs).distance
        fd[:, i] = (d_plus - d_minus) / (2 * eps)
    return float(np.abs(fd - dj.gradient).max())


def test_distance_jacobians_match_finite_differences(cfg, pm):
    rng = np.random.default_rng(7)
    q_arm = cfg.q_default.copy()
    q_arm[cfg.index_of("left_shoulder_pitch_joint")] = -1.0
    q_arm[cfg.index_of("left_shoulder_roll_joint")] = -1.5
    poses = [cfg.q_default, q_arm] + [rng.uniform(cfg.q_lower, cfg.q_upper) * 0.5 for _ in range(2)]
    for q in poses:
        near = pm.self_collision(q, min_clearance=0.08).below
        pairs = [(a, b) for a, b, _ in near] + [pm.active_pairs[k] for k in rng.choice(len(pm.active_pairs), 5)]
        dj = pm.distance_jacobians(q, pairs)
        assert dj.gradient.shape == (len(pairs), cfg.n)
        assert np.abs(dj.gradient).max() > 0
        # Distances agree with self_collision; witness points and normal are consistent.
        np.testing.assert_allclose(np.linalg.norm(dj.normal, axis=1), 1.0, atol=1e-9)
        sep = dj.distance > 1e-6
        along = np.einsum("ij,ij->i", dj.point_b - dj.point_a, dj.normal)
        np.testing.assert_allclose(along[sep], dj.distance[sep], atol=1e-9)
        err = _fd_check(pm, q, pairs)
        assert err < 1e-6, err
    # Pair order: same distance and gradient, swapped witness points, flipped normal.
    a, b = pm.active_pairs[0]
    d1 = pm.distance_jacobians(cfg.q_default, [(a, b)])
    d2 = pm.distance_jacobians(cfg.q_default, [(b, a)])
    np.testing.assert_array_equal(d1.distance, d2.distance)
    np.testing.assert_allclose(d1.gradient, d2.gradient)
    np.testing.assert_array_equal(d1.point_a, d2.point_b)
    np.testing.assert_array_equal(d1.normal, -d2.normal)
    with pytest.raises(ValueError, match="not an active collision pair"):
        pm.distance_jacobians(cfg.q_default, [("left_foot1_collision", "left_foot2_collision")])


# ------------------------------------------------------------------ support polygon


def test_support_polygon_known_shapes():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    pts = np.concatenate([square[::-1], [[0.5, 0.5], [0.5, 0.0], [1.0, 0.25], [0.2, 0.7]]])  # interior + on-edge
    hull = support_polygon(pts)
    assert len(hull) == 4
    assert {tuple(p) for p in hull} == {tuple(p) for p in square}
    x, y = hull[:, 0], hull[:, 1]
    assert 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) == pytest.approx(1.0)  # CCW: positive area
    assert point_in_polygon_margin(np.array([0.5, 0.5]), hull) == pytest.approx(0.5)
    assert point_in_polygon_margin(np.array([0.9, 0.5]), hull) == pytest.approx(0.1)
    assert point_in_polygon_margin(np.array([1.0, 0.3]), hull) == pytest.approx(0.0)
    assert point_in_polygon_margin(np.array([2.0, 0.5]), hull) == pytest.approx(-1.0)
    assert point_in_polygon_margin(np.array([2.0, 2.0]), hull) == pytest.approx(-np.sqrt(2))
    tri = support_polygon(np.array([[0, 0], [4, 0], [0, 3]], dtype=float))
    assert point_in_polygon_margin(np.array([1.0, 1.0]), tri) == pytest.approx(min(1.0, 1.0, (12 - 3 - 4) / 5))
    seg = support_polygon(np.array([[0, 0], [1, 0], [2, 0]], dtype=float))
    np.testing.assert_array_equal(seg, [[0, 0], [2, 0]])
    assert point_in_polygon_margin(np.array([1.0, 0.0]), seg) == 0.0
    assert point_in_polygon_margin(np.array([1.0, 0.5]), seg) == pytest.approx(-0.5)
    assert point_in_polygon_margin(np.array([0.0, 1.0]), support_polygon(np.zeros((3, 2)))) == pytest.approx(-1.0)
    with pytest.raises(ValueError):
        support_polygon(np.zeros((0, 2)))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-1, 1), st.floats(-1, 1)), min_size=3, max_size=30))
def test_support_polygon_contains_its_points(points):
    pts = np.array(points)
    hull = support_polygon(pts)
    if len(hull) >= 3:  # counter-clockwise: positive signed area, taken about a vertex (no cancellation)
        x, y = (hull - hull[0]).T
        assert np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y) > 0
    for p in pts:
        assert point_in_polygon_margin(p, hull) >= -1e-9


def test_a_sliver_is_a_segment_not_a_support_polygon():
    """Three points off a line by 1e-125 m (found by hypothesis): the hull is the segment, not a triangle
    whose signed area rounds to zero."""
    hull = support_polygon(np.array([(0.0, -1.0), (1.0, 0.0), (4.1984356409227254e-125, -1.0)]))
    assert hull.shape == (2, 2)
    assert point_in_polygon_margin(np.array([0.5, -0.5]), hull) == pytest.approx(0.0, abs=1e-12)
    # nearly vertical: sorted by x, the points are not in order along the line; the ends still are its ends
    pts = np.array([(0.0, 0.0), (0.0, 1.0), (7.1049623098409e-91, 0.0)])
    hull = support_polygon(pts)
    assert hull.shape == (2, 2) and sorted(hull[:, 1].tolist()) == [0.0, 1.0]
    assert all(point_in_polygon_margin(p, hull) >= -1e-12 for p in pts)


def test_standing_at_default_pose_is_supported(cfg, pm, mj):
    model, idx = mj
    h = standing_height(model, idx, cfg.q_default, cfg.foot_bodies)
    qp = pm.q_pin(cfg.q_default, np.array([0.0, 0.0, h]))
    feet = pm.foot_points(qp)
    # standing_height puts the lowest foot capsule 1 mm above the floor: the capsule bottoms say the same.
    assert min(p[:, 2].min() for p in feet.values()) == pytest.approx(0.001, abs=1e-9)
    assert feet_in_contact(feet) == {f: True for f in cfg.foot_bodies}
    margin = support_margin(pm.com(qp), feet)
    assert margin > 0.02, margin
    # Both feet in the air: no support polygon.
    lifted = pm.foot_points(pm.q_pin(cfg.q_default, np.array([0.0, 0.0, h + 0.1])))
    assert feet_in_contact(lifted) == {f: False for f in cfg.foot_bodies}
    assert support_margin(pm.com(qp), lifted) == -np.inf
    # CoM pushed outside the feet (same feet, CoM shifted 30 cm forward).
    assert support_margin(pm.com(qp) + np.array([0.3, 0.0, 0.0]), feet) < 0
    # Left foot lifted (hip and knee bent): only the right foot supports, the CoM is then outside it.
    q1 = cfg.q_default.copy()
    q1[cfg.index_of("left_hip_pitch_joint")] = -0.8
    q1[cfg.index_of("left_knee_joint")] = 1.2
    qp1 = pm.q_pin(q1, np.array([0.0, 0.0, h]))
    contact = feet_in_contact(pm.foot_points(qp1))
    assert contact == {"left_ankle_roll_link": False, "right_ankle_roll_link": True}
    assert support_margin(pm.com(qp1), pm.foot_points(qp1)) < 0
