"""`gvhc synth` -> `gvhc reconstruct` -> `gvhc eval reconstruction`, through the command line."""

from __future__ import annotations

import json
import subprocess
import sys

from tests.conftest import ROOT


def _gvhc(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gvhc_runtime.cli", *args], capture_output=True, text=True,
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

    from offline.reconstruct import ReconstructError, ReconstructOptions, with_overrides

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
