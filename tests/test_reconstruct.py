"""`gvhc synth` -> `gvhc reconstruct` -> `gvhc eval reconstruction`, through the command line."""

from __future__ import annotations

import json
import subprocess
import sys

from tests.conftest import ROOT


def _gvhc(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gvhc.app.cli", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=600)


def test_reconstruct_and_evaluate_the_benchmark(tmp_path):
    gt, run, out = tmp_path / "gt", tmp_path / "run", tmp_path / "eval.json"
    p = _gvhc("synth", "--scene", "blocks", "--out", str(gt), "--frames", "24", "--width", "320", "--height", "240",
              "--seed", "2")
    assert p.returncode == 0, p.stderr
    # the video through the files back-ends (what an outside estimator or SAM/MoGe would have written)
    p = _gvhc("reconstruct", str(run), "--video", str(gt / "video.mp4"), "--files-dir", str(gt), "--gaps", "1,2,4,8,16")
    assert p.returncode == 0, p.stderr
    for name in ("registration.npz", "alignment.npz", "scene.stl", "scene.xml", "scene.hfield", "registration.json", "mesh.json",
                 "consistency.json", "summary.html", "videos/masks.mp4", "videos/depth.mp4", "videos/points.mp4",
                 "videos/mesh.mp4"):
        assert (run / name).is_file(), name
    # each stage says what it cost; an unchanged scene shows no change and no odd frames
    for stage in ("registration", "consistency", "alignment", "mesh", "scene", "videos"):
        meta = json.loads((run / f"{stage}.json").read_text())
        assert meta["seconds"] >= 0 and meta["peak_memory_mb"] > 0, stage
    cons = json.loads((run / "consistency.json").read_text())["result"]
    assert cons["scene_changes_between"] == [] and cons["outlier_frames"] == [], cons
    assert "peak memory" in p.stderr
    # the scene file is ready for the runtime: the G1 stands up at its start pose and walks on the recovered
    # terrain (a height field collides; the mesh alone would collide as its convex hull)
    assert (run / "scene.hfield").is_file()
    p = _gvhc("run", "--scene", str(run / "scene.xml"), "--lockstep", "--duration", "4", "--policy",
              str(ROOT / "policies" / "unitree_rl_gym_g1.onnx"), "--command", "vx=0.3", "--schedule", "stand@0,run@1.5",
              "--summary-json", str(tmp_path / "s.json"))
    assert p.returncode == 0, p.stderr
    s = json.loads((tmp_path / "s.json").read_text())
    assert not s["fell"] and s["min_base_height_m"] > 0.6, s
    p = _gvhc("eval", "reconstruction", str(run), "--gt", str(gt), "--json", str(out))
    assert p.returncode == 0, p.stderr
    r = json.loads(out.read_text())
    for key in ("ate_m", "rpe_trans_m", "rpe_rot_deg", "gravity_err_deg", "scale_err_rel", "chamfer_m", "fscore_5cm"):
        assert key in r
    # exact geometry at 320x240 (the tighter figures are for the 720p benchmark)
    assert r["ate_m"] < 0.05 and r["gravity_err_deg"] < 2.0 and r["scale_err_rel"] < 0.05
    assert r["chamfer_m"] < 0.08 and r["fscore_5cm"] > 0.6
    # a rerun with unchanged inputs and parameters skips every stage
    p = _gvhc("reconstruct", str(run), "--video", str(gt / "video.mp4"), "--files-dir", str(gt), "--gaps", "1,2,4,8,16")
    assert p.returncode == 0 and p.stderr.count("up to date") == 7, p.stderr


def test_reconstruct_names_a_missing_input(tmp_path):
    p = _gvhc("reconstruct", str(tmp_path / "run"), "--inputs", str(tmp_path))
    assert p.returncode == 2 and "video.mp4" in p.stderr and "Traceback" not in p.stderr


def test_every_parameter_is_settable_and_a_bad_setting_is_named():
    import pytest

    from gvhc.offline.reconstruct import ReconstructError, ReconstructOptions, with_overrides

    o = with_overrides(ReconstructOptions(), ["mesh.poisson_depth=8", "registration.scale=false",
                                              "registration.gaps=1,2,4", "consistency.tol_m=0.1"])
    assert o.mesh.poisson_depth == 8 and o.registration.scale is False
    assert o.registration.gaps == (1, 2, 4) and o.consistency.tol_m == 0.1
    assert ReconstructOptions().mesh.poisson_depth == 7  # the paper's value stays the default
    for bad, word in (("mesh.depth=8", "no field 'depth'"), ("meshing.voxel_m=0.01", "SECTION"),
                      ("mesh.poisson_depth=eight", "not a int"), ("registration.scale=maybe", "true or false")):
        with pytest.raises(ReconstructError, match=word):
            with_overrides(ReconstructOptions(), [bad])


def test_reconstruct_refuses_an_unknown_setting_by_name(tmp_path):
    p = _gvhc("reconstruct", str(tmp_path / "run"), "--inputs", str(tmp_path), "--set", "mesh.bogus=1")
    assert p.returncode == 2 and "mesh has no field 'bogus'" in p.stderr and "Traceback" not in p.stderr


def _keypoint_pixels(gt) -> tuple[list[list[int]], float]:
    """§4.4's clicks, made from the truth of frame 0: p3 the top of the G1's head, p1 and p2 floor pixels
    whose midpoint lies under it, and the true distance from that midpoint to p3."""
    import numpy as np
    from scipy.spatial import cKDTree

    geo, cam = np.load(gt / "geometry.npz"), np.load(gt / "cameras.npz")
    T_world_cam = cam["T_world_cam"][0]
    X_w = geo["points"][0] @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]  # (H, W, 3)
    valid, robot = geo["valid"][0], np.load(gt / "masks.npz")["masks"][0]
    r3, c3 = np.unravel_index(np.argmax(np.where(valid & robot, X_w[..., 2], -np.inf)), valid.shape)
    p3 = X_w[r3, c3]
    fr, fc = np.nonzero(valid & ~robot & (np.abs(X_w[..., 2]) < 0.003))
    floor_xy = X_w[fr, fc, :2]
    d = np.linalg.norm(floor_xy - p3[:2], axis=1)
    cand = np.nonzero((d > 0.4) & (d < 1.2))[0]
    miss, j = cKDTree(floor_xy).query(2 * p3[:2] - floor_xy[cand])
    k = int(np.argmin(miss))
    i1, i2 = cand[k], j[k]
    o = 0.5 * (X_w[fr[i1], fc[i1]] + X_w[fr[i2], fc[i2]])
    pixels = [[int(fc[i1]), int(fr[i1])], [int(fc[i2]), int(fr[i2])], [int(c3), int(r3)]]
    return pixels, float(np.linalg.norm(p3 - o))


def test_manual_keypoint_alignment_from_a_file_or_the_command_line(small_bench, tmp_path):
    pixels, dist = _keypoint_pixels(small_bench)
    kp = tmp_path / "keypoints.json"
    kp.write_text(json.dumps({"frame": 0, "pixels": pixels, "distance_m": dist}))
    run = tmp_path / "run"
    common = ("reconstruct", str(run), "--inputs", str(small_bench), "--gaps", "1,2,4,8,16", "--no-videos")
    p = _gvhc(*common, "--keypoints-file", str(kp))
    assert p.returncode == 0, p.stderr
    assert json.loads((run / "alignment.json").read_text())["result"]["mode"] == "keypoints"
    p = _gvhc("eval", "reconstruction", str(run), "--gt", str(small_bench), "--json", str(tmp_path / "e.json"))
    assert p.returncode == 0, p.stderr
    r = json.loads((tmp_path / "e.json").read_text())
    # the clicks are exact to a pixel here, so gravity and scale come out near-exact (automatic: < 2 deg, 5 %)
    assert r["gravity_err_deg"] < 0.5 and r["scale_err_rel"] < 0.01, r
    # the same clicks typed on the command line are the same parameters: nothing is redone
    inline = " ".join(f"{u},{v}" for u, v in pixels)
    p = _gvhc(*common, "--keypoints", inline, "--keypoint-distance", repr(dist))
    assert p.returncode == 0 and "alignment: up to date" in p.stderr and p.stderr.count("up to date") == 5, p.stderr
    # bad clicks are named, not a traceback
    import numpy as np

    floor = " ".join(f"{u},{v}" for u, v in pixels[:2])
    r, c = np.argwhere(~np.load(small_bench / "geometry.npz")["valid"][0])[0]  # the sky: no depth there
    for args, words in (
        (("--keypoints", inline, "--keypoint-distance", "1.0", "--keypoint-frame", "99"),
         "frame 99 is not a registered frame"),
        (("--keypoints", f"{floor} 9999,30", "--keypoint-distance", "1.0"), "p3 = (9999.0, 30.0) is outside"),
        (("--keypoints", f"{floor} {c},{r}", "--keypoint-distance", "1.0"), "p3 = (%.1f, %.1f) has no valid point"
         % (c, r)),
        (("--keypoints", floor, "--keypoint-distance", "1.0"), "expected three pixels"),
        (("--keypoints", inline), "needs --keypoint-distance"),
        (("--keypoints", inline, "--keypoint-distance", "-1"), "must be > 0 m"),
    ):
        p = _gvhc(*common, *args)
        assert p.returncode == 2 and words in p.stderr and "Traceback" not in p.stderr, (args, p.stderr[-800:])
    kp.write_text('{"pixels": [[1, 2]]}')
    p = _gvhc(*common, "--keypoints-file", str(kp))
    assert p.returncode == 2 and str(kp) in p.stderr and "Traceback" not in p.stderr, p.stderr[-800:]
