"""The reference motion: resampling, forward kinematics and body order, contacts, repair; and the whole stage
through the command line on a small synthetic benchmark (synth -> reconstruct -> estimate-motion -> eval)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gvhc.offline.contacts import ContactConfig, clean_runs, detect_contacts, foot_clearance, sole_points
from gvhc.offline.reference import Reference, angular_velocity, body_trajectories, mujoco_body_names, resample
from gvhc.offline.repair import RepairConfig, repair
from gvhc.offline.terrain import HeightMap, height_map
from tests.conftest import ROOT


@pytest.fixture(scope="module")
def pin_model(g1_cfg):
    from gvhc.robot.pin_model import PinModel

    return PinModel(g1_cfg)


def _flat(z: float = 0.0) -> HeightMap:
    return HeightMap(np.full((400, 400), z), -2.0, -2.0, 0.01)


# ---------------------------------------------------------------- resampling and finite differences


def test_resample_to_50hz_is_exact_for_uniform_motion():
    t = np.arange(25) / 24.0  # one second of video
    pos = np.outer(t, [0.5, 0.0, 0.0]) + [0, 0, 0.78]
    yaw = 0.8 * t
    quat = Rotation.from_rotvec(np.outer(yaw, [0, 0, 1.0])).as_quat(scalar_first=True)
    joints = np.outer(t, np.linspace(-1, 1, 29))
    t50, p50, q50, j50 = resample(t, pos, quat, joints, 50.0)
    assert len(t50) == 51 and np.allclose(np.diff(t50), 0.02)
    assert np.allclose(p50, np.outer(t50, [0.5, 0, 0]) + [0, 0, 0.78])
    assert np.allclose(j50, np.outer(t50, np.linspace(-1, 1, 29)))
    yaw50 = Rotation.from_quat(q50, scalar_first=True).as_rotvec()[:, 2]
    assert np.allclose(yaw50, 0.8 * t50, atol=1e-9)


def test_angular_velocity_of_a_constant_rotation_rate():
    fps = 50.0
    t = np.arange(40) / fps
    w = np.array([0.3, -0.2, 1.1])
    R0 = Rotation.from_rotvec([0.2, 0.1, -0.4])
    quats = np.stack([(Rotation.from_rotvec(w * ti) * R0).as_quat(scalar_first=True) for ti in t])
    omega = angular_velocity(quats[:, None, :], fps)  # (T, 1, 3), world frame
    assert np.allclose(omega[:, 0], w, atol=1e-9)


def test_body_order_is_mujocos_and_fk_matches_mujoco(g1_cfg, pin_model):
    import mujoco

    from gvhc.robot.assets import mjcf_path

    names = mujoco_body_names(g1_cfg)
    assert names[0] == "pelvis" and len(names) == 30
    assert set(names) == set(pin_model.body_names)
    m = mujoco.MjModel.from_xml_path(str(mjcf_path(g1_cfg.mjcf)))
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    qm = np.clip(rng.normal(0, 0.4, g1_cfg.n), g1_cfg.q_lower, g1_cfg.q_upper)
    root_q = Rotation.random(random_state=1).as_quat(scalar_first=True)
    d.qpos[:3], d.qpos[3:7] = [0.3, -0.2, 0.9], root_q
    for i, n in enumerate(g1_cfg.joint_names):
        d.qpos[m.joint(n).qposadr[0]] = qm[i]
    mujoco.mj_kinematics(m, d)
    q = pin_model.q_pin(qm, np.array([0.3, -0.2, 0.9]), root_q)
    pos, quat = body_trajectories(pin_model, q[None], names)
    for b, n in enumerate(names):
        assert np.allclose(pos[0, b], d.xpos[m.body(n).id], atol=1e-9), n
        assert abs(abs(quat[0, b] @ d.xquat[m.body(n).id]) - 1.0) < 1e-9, n


# ---------------------------------------------------------------- terrain and contacts


def test_height_map_of_a_box_on_a_floor():
    import trimesh

    floor = trimesh.creation.box(extents=[4, 4, 0.001])
    floor.apply_translation([0, 0, -0.0005])
    box = trimesh.creation.box(extents=[0.4, 0.4, 0.3])
    box.apply_translation([1.0, 0.0, 0.15])
    mesh = trimesh.util.concatenate([floor, box])
    hm = height_map(np.asarray(mesh.vertices), np.asarray(mesh.faces), 0.01)
    h = hm.height(np.array([[0.0, 0.0], [1.0, 0.0], [1.15, 0.1], [-1.5, 1.5], [1.5, 0.0]]))
    assert np.allclose(h, [0.0, 0.3, 0.3, 0.0, 0.0], atol=2e-3)
    assert hm.clearance(np.array([[1.0, 0.0, 0.35]]))[0] == pytest.approx(0.05, abs=2e-3)


def test_clean_runs_fills_short_gaps_and_drops_short_contacts():
    x = np.array([1, 1, 1, 0, 1, 1, 0, 0, 0, 0, 1, 0, 0, 0, 1, 1, 1, 1], dtype=bool)
    y = clean_runs(x, min_on=2, min_off=2)
    assert y.tolist() == [1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1]


def test_detect_contacts_needs_low_and_slow():
    fps = 50.0
    clearance = np.array([[0.0, 0.05]] * 10 + [[0.0, 0.0]] * 10 + [[0.06, 0.0]] * 10)
    speed = np.array([[0.0, 1.0]] * 10 + [[1.0, 0.0]] * 10 + [[0.0, 0.0]] * 10)
    c = detect_contacts(clearance, speed, fps, ContactConfig())
    assert c[:10, 0].all() and not c[:10, 1].any()  # right foot high and fast
    assert not c[10:20, 0].any() and c[10:20, 1].all()  # left foot fast: sliding is not contact
    assert not c[20:, 0].any() and c[20:, 1].all()


# ---------------------------------------------------------------- repair


def _standing(pin_model, g1_cfg, T: int, dz: float) -> np.ndarray:
    """T frames of the default pose, shifted up by dz (negative: sunk into the floor)."""
    q = pin_model.q_pin(np.asarray(g1_cfg.q_default), np.zeros(3), np.array([1.0, 0, 0, 0]))
    low = min(f[:, 2].min() for f in pin_model.foot_points(q).values())
    q[2] = -low + dz
    return np.repeat(q[None], T, axis=0)


@pytest.mark.parametrize("dz", [-0.025, 0.02])
def test_repair_puts_feet_in_contact_on_the_floor(pin_model, g1_cfg, dz):
    fps = 50.0
    T = 20
    q = _standing(pin_model, g1_cfg, T, dz)
    q[:, 7:] += np.random.default_rng(0).normal(0, 0.01, (T, q.shape[1] - 7))  # jitter: feet slide a little
    contacts = np.ones((T, 2), dtype=bool)
    terrain = _flat()
    out, rep = repair(pin_model, q, contacts, terrain, fps)
    clear = foot_clearance(sole_points(pin_model, out), terrain)
    assert np.abs(clear).max() < 1e-3  # neither sunk nor hovering
    assert rep.penetration_after_m < 1e-3 and rep.hover_in_contact_after_m < 1e-3
    lo, hi = np.asarray(g1_cfg.q_lower), np.asarray(g1_cfg.q_upper)
    qm = out[:, pin_model.q_idx]
    assert np.all(qm >= lo - 1e-9) and np.all(qm <= hi + 1e-9)
    # pinned: each foot's sole centre moves less than 2 mm over the contact run
    soles = sole_points(pin_model, out).mean(axis=2)
    assert np.ptp(soles[..., :2], axis=0).max() < 2e-3


def test_repair_lifts_a_swing_foot_out_of_the_floor_and_keeps_it_smooth(pin_model, g1_cfg):
    fps = 50.0
    T = 30
    q = _standing(pin_model, g1_cfg, T, -0.01)  # everything 1 cm too low
    contacts = np.zeros((T, 2), dtype=bool)
    contacts[:, 1] = True  # right foot stands; the left foot is "in the air" but below the floor
    out, rep = repair(pin_model, q, contacts, _flat(), fps)
    clear = foot_clearance(sole_points(pin_model, out), _flat())
    assert clear.min() > -1e-3
    assert rep.penetration_before_m > 0.009 and rep.penetration_after_m < 1e-3
    assert np.abs(np.diff(out[:, 7:], axis=0)).max() < 0.02  # no jumps between frames


def test_repair_separates_self_colliding_links(pin_model, g1_cfg):
    qm = np.asarray(g1_cfg.q_default).copy()
    i = g1_cfg.joint_names.index
    qm[i("left_shoulder_roll_joint")] = -1.2  # the left arm swung through the torso
    qm[i("left_elbow_joint")] = 0.2
    assert not pin_model.self_collision(qm, 0.0).ok
    q = pin_model.q_pin(qm, np.array([0, 0, 0.78]), np.array([1.0, 0, 0, 0]))
    out, rep = repair(pin_model, q[None], np.zeros((1, 2), dtype=bool), _flat(-5.0), 50.0,
                      RepairConfig(self_collision_iters=20))
    assert rep.frames_self_collision_before == 1 and rep.frames_self_collision_after == 0
    assert pin_model.self_collision(out[0, pin_model.q_idx], 0.0).ok


# ---------------------------------------------------------------- the stage end to end


def _gvhc(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gvhc.app.cli", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=timeout, env={**__import__("os").environ, "MUJOCO_GL": "egl"})


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    """A 24-frame 320x240 benchmark, reconstructed, its motion estimated: (gt, run, estimate-motion stdout)."""
    base = tmp_path_factory.mktemp("motion")
    gt, run = base / "gt", base / "run"
    p = _gvhc("synth", "--scene", "blocks", "--out", str(gt), "--frames", "24", "--width", "320", "--height", "240",
              "--seed", "2")
    assert p.returncode == 0, p.stderr
    p = _gvhc("reconstruct", str(run), "--inputs", str(gt), "--gaps", "1,2,4,8,16", "--no-videos")
    assert p.returncode == 0, p.stderr
    p = _gvhc("estimate-motion", str(run))
    assert p.returncode == 0, p.stderr
    return gt, run, p


def test_estimate_motion_writes_the_motion_and_a_reference(small_run, g1_cfg):
    gt, run, p = small_run
    assert "ms/frame" in p.stdout and "estimate-motion: frame 24/24" in p.stderr
    meta = json.loads((run / "estimate_motion.json").read_text())
    assert meta["frames"] == 24 and meta["fps"] == 24.0 and len(meta["per_frame"]) == 24
    # the G1's size measures the world's scale, with its uncertainty (exact inputs: within a percent)
    assert abs(meta["world_scale"] - 1.0) < 0.01 and 0 <= meta["world_scale_uncertainty"] < 0.01, meta
    assert "world scale" in p.stderr and "+-" in p.stderr
    ref = Reference.load(run / "reference.npz")
    T = len(ref.joint_pos)
    assert ref.fps == 50.0 and T == int(23 / 24 * 50) + 1
    B = len(ref.body_names)
    assert ref.joint_names == g1_cfg.joint_names and ref.body_names == mujoco_body_names(g1_cfg)
    for key, shape in (("joint_pos", (T, 29)), ("joint_vel", (T, 29)), ("body_pos_w", (T, B, 3)),
                       ("body_quat_w", (T, B, 4)), ("body_lin_vel_w", (T, B, 3)), ("body_ang_vel_w", (T, B, 3)),
                       ("contacts", (T, 2))):
        assert getattr(ref, key).shape == shape, key
    assert np.allclose(np.linalg.norm(ref.body_quat_w, axis=-1), 1.0)
    # the first frame is the start pose: the G1 standing upright, near its default pose
    assert np.degrees(np.abs(ref.joint_pos[0] - np.asarray(g1_cfg.q_default))[:12]).mean() < 10
    up = Rotation.from_quat(ref.body_quat_w[0, 0], scalar_first=True).apply([0, 0, 1.0])
    assert up[2] > 0.98
    # velocities are the finite differences of the positions
    assert np.allclose(ref.joint_vel[1:-1], (ref.joint_pos[2:] - ref.joint_pos[:-2]) * 25.0)
    z = np.load(run / "reference.npz")
    assert z["body_names"].dtype.kind == "U" and float(z["fps"]) == 50.0


def test_eval_motion_on_the_small_benchmark(small_run, tmp_path):
    gt, run, _ = small_run
    out = tmp_path / "eval.json"
    p = _gvhc("eval", "motion", str(run), "--gt", str(gt), "--json", str(out))
    assert p.returncode == 0, p.stderr
    r = json.loads(out.read_text())
    # exact geometry at 320x240 (the tighter figures are for the 720p benchmark, bench/bench_motion.py)
    assert r["joint_mae_deg"] < 8.0, r
    assert r["root_pos_err_m"] < 0.10 and r["root_rot_err_deg"] < 8.0, r
    assert r["contact_f1"] > 0.7, r
    assert r["foot_penetration_mesh_max_m"] < 0.01 and r["foot_hover_contact_mesh_max_m"] < 0.01, r
    assert r["foot_penetration_max_m"] < 0.01, r  # into the TRUE scene: the repair only saw the mesh
    assert r["frames_trusted"] >= 20, r


def test_a_small_benchmark_under_the_default_corruption(tmp_path):
    """Issues 5 and 6 end to end on corrupted inputs: depth scale and shift drift, a per-frame warp, noise,
    holes at depth edges, a limb missed on some masks and whole masks missed; scored against the truth."""
    from gvhc.offline.synthetic.corrupt import write_corrupted

    gt = tmp_path / "gt"  # 640x360: at 320x240 the corrupted robot is too few points for the joint figures
    p = _gvhc("synth", "--scene", "blocks", "--out", str(gt), "--frames", "24", "--width", "640", "--height", "360",
              "--seed", "2")
    assert p.returncode == 0, p.stderr
    bad = write_corrupted(gt, tmp_path / "gt-corrupt")
    run = tmp_path / "run"
    for args in (("reconstruct", str(run), "--inputs", str(bad), "--gaps", "1,2,4,8,16", "--no-videos"),
                 ("eval", "reconstruction", str(run), "--gt", str(gt), "--json", str(tmp_path / "scene.json")),
                 ("estimate-motion", str(run)),
                 ("eval", "motion", str(run), "--gt", str(gt), "--json", str(tmp_path / "motion.json"))):
        p = _gvhc(*args)
        assert p.returncode == 0, (args[0], p.stderr[-2000:])
    scene = json.loads((tmp_path / "scene.json").read_text())
    motion = json.loads((tmp_path / "motion.json").read_text())
    # the scene: issue 5's bounds for the corrupted benchmark hold here too (measured: ATE 1.9 cm, gravity
    # 0.2 deg, scale 0.9 %, Chamfer 1.5 cm, F 0.99)
    assert scene["ate_m"] < 0.05 and scene["gravity_err_deg"] < 2.0 and scene["scale_err_rel"] < 0.05, scene
    assert scene["chamfer_m"] < 0.04 and scene["fscore_5cm"] > 0.8, scene
    # the motion: 24 frames from one side are a harder case than the 144-frame benchmark (5.2 deg there;
    # here 14 deg, most of it an arm the corrupted depth leaves ambiguous, and 5.5 deg with exact inputs),
    # so these guard against regressions rather than restate issue 6's figures
    assert motion["joint_mae_deg"] < 20.0 and motion["root_pos_err_m"] < 0.08, motion
    assert motion["foot_penetration_max_m"] < 0.01 and motion["foot_penetration_mesh_max_m"] < 0.01, motion
    assert motion["frames_trusted"] >= 18, motion


def test_reference_render_writes_a_side_by_side_video(small_run, tmp_path):
    import imageio.v2 as iio

    gt, run, _ = small_run
    out = tmp_path / "ref.mp4"
    p = _gvhc("reference", "render", str(run), "--out", str(out))
    assert p.returncode == 0, p.stderr
    frames = [f for f in iio.get_reader(out)]
    assert len(frames) == 24 and frames[0].shape[1] == 2 * frames[0].shape[0] * 320 // 240
    right = frames[0][:, frames[0].shape[1] // 2:]
    assert right.std() > 5  # something was rendered


def test_reference_build_reruns_from_motion(small_run):
    _, run, _ = small_run
    before = (run / "reference.npz").stat().st_mtime_ns
    p = _gvhc("reference", "build", str(run))
    assert p.returncode == 0, p.stderr
    assert (run / "reference.npz").stat().st_mtime_ns > before and "50 Hz" in p.stdout


def test_bad_inputs_are_one_line_errors(tmp_path):
    p = _gvhc("estimate-motion", str(tmp_path / "nope"))
    assert p.returncode == 2 and "inputs.json" in p.stderr and "Traceback" not in p.stderr
    p = _gvhc("reference", "build", str(tmp_path))
    assert p.returncode == 2 and "motion.npz" in p.stderr and "Traceback" not in p.stderr
    p = _gvhc("eval", "motion", str(tmp_path), "--gt", str(tmp_path), "--json", str(tmp_path / "e.json"))
    assert p.returncode == 2 and "robot.npz" in p.stderr and "Traceback" not in p.stderr


def test_a_standing_lead_in_starts_the_reference_on_both_feet(small_run, g1_cfg, pin_model, tmp_path):
    """--lead-in S: S seconds from the robot's default stance (both feet down, statically stable: what a tracking
    policy's STAND can hold) to the motion's first frame, which follows as before."""
    import shutil

    from gvhc.safety.support import support_margin

    _, run, _ = small_run
    for name in ("motion.npz", "scene_motion.stl"):
        shutil.copy(run / name, tmp_path / name)
    p = _gvhc("reference", "build", str(tmp_path), "--lead-in", "1")
    assert p.returncode == 0, p.stderr
    plain, led = Reference.load(run / "reference.npz"), Reference.load(tmp_path / "reference.npz")
    assert len(led.joint_pos) == len(plain.joint_pos) + 50
    assert json.loads((tmp_path / "reference.json").read_text())["lead_in_frames"] == 50
    assert led.contacts[0].all(), "both feet on the ground at the first frame"
    q0 = pin_model.q_pin(led.joint_pos[0], led.body_pos_w[0, 0], led.body_quat_w[0, 0])
    feet = pin_model.foot_points(q0)
    ground = min(float(f[:, 2].min()) for f in feet.values())
    assert support_margin(pin_model.com(q0), feet, 0.02, ground) > 0.03  # the CoM well inside both feet
    np.testing.assert_allclose(led.joint_pos[0, 12:], np.asarray(g1_cfg.q_default)[12:], atol=1e-9)  # the stance
    steps = np.abs(np.diff(led.joint_pos[:51], axis=0)).max()
    assert steps < 0.1, f"the blend is smooth (largest step {steps:.3f} rad per frame)"
    # the motion itself follows: the frames after the lead-in are the plain reference's, up to the repair
    assert np.degrees(np.abs(led.joint_pos[50:] - plain.joint_pos).mean()) < 2.0


def test_add_lead_in_blends_from_the_stance_to_the_first_frame():
    from gvhc.offline.lead_in import add_lead_in, heading_only

    yaw = 0.7
    q_first = Rotation.from_euler("zyx", [yaw, 0.1, -0.05]).as_quat(scalar_first=True)
    root_pos = np.array([[1.0, 2.0, 0.70], [1.01, 2.0, 0.70]])
    root_quat = np.stack([q_first, q_first])
    joints = np.array([[0.5] * 3, [0.6] * 3])
    stand = np.zeros(3)
    pos, quat, j = add_lead_in(root_pos, root_quat, joints, stand, 0.78, 0.5, 50.0)
    assert len(pos) == len(quat) == len(j) == 27
    np.testing.assert_allclose(pos[0], [1.0, 2.0, 0.78])
    np.testing.assert_allclose(j[0], stand)
    np.testing.assert_allclose(quat[0], heading_only(q_first), atol=1e-12)
    assert abs(quat[0][1]) < 1e-12 and abs(quat[0][2]) < 1e-12  # upright, the first frame's heading
    np.testing.assert_array_equal(pos[25:], root_pos)  # the frames themselves are unchanged
    np.testing.assert_array_equal(j[25:], joints)
    assert np.all(np.diff(j[:26, 0]) >= 0)  # monotone towards the first frame
    assert add_lead_in(root_pos, root_quat, joints, stand, 0.78, 0.0, 50.0)[0] is root_pos
