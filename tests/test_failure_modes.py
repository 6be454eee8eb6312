"""The failure modes the paper names (§6), each provoked on the synthetic benchmark:
a mask that misses limbs, frames too texture-poor to match, a scene that changes mid-video."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from gvhc.offline.reconstruct import ReconstructOptions, reconstruct
from gvhc.offline.registration import RegistrationConfig

GAPS = (1, 2, 4, 8, 16)


def _variant(src: Path, dst: Path, **arrays: dict[str, np.ndarray]) -> Path:
    """A copy of the benchmark folder (links) with some files rewritten."""
    dst.mkdir(parents=True)
    for f in src.iterdir():
        if f.name not in arrays:
            os.symlink(f, dst / f.name)
    for name, content in arrays.items():
        if name.endswith(".mp4"):
            import imageio.v2 as iio

            iio.mimwrite(dst / name, content, fps=24, codec="libx264", quality=9, macro_block_size=8)
        else:
            np.savez(dst / name, **content)
    return dst


def _frames(bench: Path) -> np.ndarray:
    import imageio.v2 as iio

    return np.stack([f for f in iio.get_reader(bench / "video.mp4")])


def _mesh_in_truth(run: Path, bench: Path) -> np.ndarray:
    """(V, 3) mesh vertices in the benchmark's true world, by a similarity fitted to the camera poses (so
    what is measured is the mesh's shape, not the automatic scale)."""
    import trimesh

    from gvhc.offline.eval_reconstruction import aligned_to_truth
    from gvhc.offline.run_dir import RunDir

    rd = RunDir(run)
    cams = np.load(bench / "cameras.npz")["T_world_cam"]
    R, _ = aligned_to_truth(rd.T_cam_Y, rd.alignment, cams)
    ok = rd.registered
    C_est = rd.T_world_cam()[ok, :3, 3] @ R.T
    C_gt = cams[ok, :3, 3]
    a, b = C_est - C_est.mean(axis=0), C_gt - C_gt.mean(axis=0)
    s = float((a * b).sum() / (a * a).sum())
    t = C_gt.mean(axis=0) - s * C_est.mean(axis=0)
    return s * np.asarray(trimesh.load(run / "scene.stl").vertices) @ R.T + t


def test_dilation_keeps_ghost_limbs_out_of_the_mesh(small_bench, tmp_path):
    """Masks that miss the thin limbs (arms, shins) leave moving robot points among the 'static' ones:
    registered, they smear into ghost geometry. The dilated static mask (eq. 3) keeps more of it out."""
    import cv2

    from gvhc.offline.eval_reconstruction import distance_to_boxes

    masks = np.load(small_bench / "masks.npz")["masks"]
    # an under-segmenting mask: 2 px short all round, so at this size the arms and shins vanish from it
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))
    missed = np.stack([cv2.erode(m.astype(np.uint8), kernel).astype(bool) for m in masks])
    assert 0.2 < 1 - missed.sum() / masks.sum() < 0.9  # a real miss, not all of the robot
    bad = _variant(small_bench, tmp_path / "bad", **{"masks.npz": {"masks": missed}})
    props = json.loads((small_bench / "synth.json").read_text())["props"]
    ghosts = {}
    for dil in (0, 5):
        run = reconstruct(bad, tmp_path / f"run{dil}", ReconstructOptions(
            RegistrationConfig(gaps=GAPS, dilation_px=dil), videos=False), say=lambda m: None)
        v = _mesh_in_truth(run, small_bench)
        # ghost: mesh above the floor and away from every true surface
        ghosts[dil] = int(((distance_to_boxes(v, props) > 0.04) & (v[:, 2] > 0.1)).sum())
    assert ghosts[5] < 0.8 * ghosts[0], ghosts


def test_texture_poor_frames_are_reported_not_invented(small_bench, tmp_path):
    """Frames with nothing to track (blank: a washed-out or occluded generation) yield no correspondences;
    the pose graph names them instead of bridging them with a guess."""
    frames = _frames(small_bench)
    frames[10:14] = 128
    bad = _variant(small_bench, tmp_path / "bad", **{"video.mp4": frames})
    run = reconstruct(bad, tmp_path / "run", ReconstructOptions(RegistrationConfig(gaps=GAPS), videos=False),
                      say=lambda m: None)
    reg = np.load(run / "registration.npz")
    assert reg["unregistered"].tolist() == [10, 11, 12, 13]
    assert np.isnan(reg["T_cam_world"][10:14]).all()
    assert np.isfinite(reg["T_cam_world"][:10]).all() and np.isfinite(reg["T_cam_world"][14:]).all()
    # frames after the gap are still placed right: long edges jump it
    cams = np.load(small_bench / "cameras.npz")["T_world_cam"]
    est = np.linalg.inv(reg["T_cam_world"][20])[:3, 3]
    true = (np.linalg.inv(cams[0]) @ cams[20])[:3, 3]
    assert np.linalg.norm(est - true) < 0.05


def test_a_scene_that_changes_mid_video_is_detected(tmp_path):
    """A prop that moves half-way leaves static geometry that before and after cannot both be: the
    consistency stage says between which frames, and finds nothing on the unchanged scene."""
    from gvhc.offline.synthetic.render import SynthOptions, synthesize

    moved = synthesize(SynthOptions(frames=24, width=320, height=240, seed=2, move_prop_at=12), tmp_path / "gt",
                       progress=lambda m: None)
    run = reconstruct(moved, tmp_path / "run", ReconstructOptions(RegistrationConfig(gaps=GAPS), videos=False),
                      say=lambda m: None)
    res = json.loads((run / "consistency.json").read_text())["result"]
    assert len(res["scene_changes_between"]) == 1
    a, b = res["scene_changes_between"][0]
    assert a < 12 <= b and b - a <= 2, res

