"""`gvhc reconstruct`: the scene side of the pipeline over one run directory, stage by stage.

Inputs through the ``files`` back-ends (the benchmark's formats: video.mp4, geometry.npz, masks.npz,
intrinsics.npz), so any outside estimator plugs in by writing them. Each stage writes its artifact and
``<stage>.json`` (parameters, fingerprint, seconds, peak memory) into RUN_DIR; a rerun skips a stage whose
inputs and parameters did not change.

  inputs.json       where the inputs are (later stages take RUN_DIR alone)
  registration.npz  T_cam_world (T,4,4) camera 0 -> camera t, unregistered     (§4.3)
  consistency.json  where the scene changes, frames at odds with the rest       (offline/consistency.py)
  alignment.npz     E, b, s, c: Z = s (E Y + b) + c                             (§4.4, automatic or keypoints)
  scene.stl         the scene mesh, aligned metric world, z up                  (§4.4)
  scene.xml         the mesh (drawn) and its height field scene.hfield (collides), the G1 at its start pose
                                                                                (robot/scene_file.py)
  videos/*.mp4, summary.html   masks, depth, registered points, mesh; the run at a glance
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from gvhc.runtime.errors import GvhcError
from gvhc.offline.consistency import ConsistencyConfig
from gvhc.offline.alignment import Alignment, AlignmentError, automatic_alignment, keypoint_alignment
from gvhc.offline.meshing import MeshConfig, MeshingError, aggregate_frame, mesh_points, write_stl
from gvhc.offline.progress import Progress, Say
from gvhc.offline.registration import (Registration, RegistrationConfig, load_registration, register, save_registration,
                                  static_masks)

INPUTS = ("video.mp4", "geometry.npz", "masks.npz", "intrinsics.npz")


class ReconstructError(GvhcError, FileNotFoundError):
    """A required input file is missing or malformed."""


@dataclass(frozen=True, slots=True)
class KeypointSpec:
    """§4.4's manual alignment: p1, p2 on the floor, p3 above their midpoint, at distance_m from it."""

    frame: int
    pixels: tuple[tuple[float, float], tuple[float, float], tuple[float, float]]  # (u, v) each
    distance_m: float


def parse_keypoints(pixels: str, distance_m: float, frame: int = 0, where: str = "--keypoints") -> KeypointSpec:
    """'u1,v1 u2,v2 u3,v3' -> KeypointSpec."""
    try:
        uv = tuple(tuple(float(c) for c in p.split(",")) for p in pixels.split())
    except ValueError:
        uv = ()
    if len(uv) != 3 or any(len(p) != 2 for p in uv):
        raise ReconstructError(f"{where} {pixels!r}: expected three pixels 'u1,v1 u2,v2 u3,v3'")
    if not distance_m > 0:
        raise ReconstructError(f"{where}: the known distance must be > 0 m (got {distance_m})")
    return KeypointSpec(frame, uv, float(distance_m))  # type: ignore[arg-type]


def load_keypoints(path: Path) -> KeypointSpec:
    """A JSON file {"frame": 0, "pixels": [[u, v], [u, v], [u, v]], "distance_m": d}."""
    try:
        d = json.loads(Path(path).read_text())
        return parse_keypoints(" ".join(f"{u},{v}" for u, v in d["pixels"]), float(d["distance_m"]),
                               int(d.get("frame", 0)), where=str(path))
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ReconstructError(f"{path}: expected {{'frame', 'pixels': [[u,v]x3], 'distance_m'}} ({e})") from None


@dataclass(frozen=True)
class ReconstructOptions:
    registration: RegistrationConfig = field(default_factory=RegistrationConfig)
    mesh: MeshConfig = field(default_factory=MeshConfig)
    keypoints: KeypointSpec | None = None  # None: automatic alignment
    consistency: ConsistencyConfig = field(default_factory=ConsistencyConfig)
    robot: str = "g1_29dof"
    videos: bool = True


def with_overrides(opts: ReconstructOptions, sets: list[str]) -> ReconstructOptions:
    """Options with 'section.field=value' overrides (sections: registration, mesh, consistency), each value
    parsed as its field's type - every parameter of §4.3-4.4 reachable from the command line."""
    import dataclasses

    sections = {f.name: getattr(opts, f.name) for f in dataclasses.fields(opts)
                if dataclasses.is_dataclass(getattr(opts, f.name)) and f.name != "keypoints"}
    changes: dict[str, dict] = {}
    for item in sets:
        key, sep, raw = item.partition("=")
        sec, dot, name = key.strip().partition(".")
        if not sep or not dot or sec not in sections:
            raise ReconstructError(f"--set {item!r}: expected SECTION.FIELD=VALUE with SECTION one of "
                                   f"{', '.join(sorted(sections))}")
        fields = {f.name: f for f in dataclasses.fields(sections[sec])}
        if name not in fields:
            raise ReconstructError(f"--set {item!r}: {sec} has no field {name!r} (fields: {', '.join(fields)})")
        current = getattr(sections[sec], name)
        try:
            if isinstance(current, bool):
                if raw.lower() not in ("true", "false", "1", "0"):
                    raise ValueError("expected true or false")
                value: object = raw.lower() in ("true", "1")
            elif isinstance(current, tuple):
                value = tuple(type(current[0])(v) for v in raw.split(",")) if current else tuple(raw.split(","))
            else:
                value = type(current)(raw)
        except ValueError as e:
            raise ReconstructError(f"--set {item!r}: {raw!r} is not a {type(current).__name__} ({e})") from None
        changes.setdefault(sec, {})[name] = value
    return dataclasses.replace(opts, **{sec: dataclasses.replace(sections[sec], **c) for sec, c in changes.items()})


def _fingerprint(files: list[Path], params: dict) -> str:
    h = hashlib.sha256(json.dumps(params, sort_keys=True, default=str).encode())
    for f in files:
        st = f.stat()
        h.update(f"{f.name}:{st.st_size}:{st.st_mtime_ns}".encode())
    return h.hexdigest()


def _reset_peak_memory() -> None:
    try:  # Linux: "5" resets the peak resident set size (VmHWM)
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass


def _peak_memory_mb() -> float:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _stage(run: Path, name: str, files: list[Path], params: dict, compute: Callable[[], dict | None],
           say: Say) -> dict:
    """Run compute() unless RUN_DIR/<name>.json records the same fingerprint; returns the stage record."""
    meta = run / f"{name}.json"
    fp = _fingerprint(files, params)
    if meta.is_file():
        old = json.loads(meta.read_text())
        if old.get("fingerprint") == fp:
            say(f"reconstruct: {name}: up to date")
            return old
    say(f"reconstruct: {name}")
    _reset_peak_memory()
    t0 = time.perf_counter()
    result = compute() or {}
    rec = {"stage": name, "params": params, "fingerprint": fp, "seconds": round(time.perf_counter() - t0, 3),
           "peak_memory_mb": round(_peak_memory_mb(), 1), "result": result}
    meta.write_text(json.dumps(rec, indent=2, default=str) + "\n")
    say(f"reconstruct: {name}: {rec['seconds']:.1f} s, peak memory {rec['peak_memory_mb'] / 1024:.2f} GB")
    return rec


def frames_rgb(video: Path) -> np.ndarray:
    """(T, H, W, 3) uint8 frames of a video file."""
    import imageio.v2 as iio

    try:
        return np.stack([f for f in iio.get_reader(video)])  # list() would ask the reader's len(): inf
    except (OSError, ValueError, RuntimeError, IndexError) as e:
        # ffmpeg's own report is many lines; its last one says what is wrong
        lines = [ln.strip() for ln in str(e).splitlines() if ln.strip()]
        why = lines[-1][:200] if lines else type(e).__name__
        raise ReconstructError(f"{video}: cannot decode the video ({why})") from None


def _npz_arrays(path: Path, keys: tuple[str, ...]) -> list[np.ndarray]:
    from gvhc.offline.backends.files import load_npz

    arrays = load_npz(path, keys)
    return [arrays[k] for k in keys]


class _Inputs:
    def __init__(self, inputs: Path) -> None:
        for name in INPUTS:
            if not (inputs / name).is_file():
                raise ReconstructError(f"{inputs / name}: missing (the files back-ends need {', '.join(INPUTS)})")
        self.dir = inputs
        self.files = [inputs / n for n in INPUTS]
        self.points, self.valid = _npz_arrays(inputs / "geometry.npz", ("points", "valid"))
        (self.masks,) = _npz_arrays(inputs / "masks.npz", ("masks",))
        T, H, W = self.valid.shape
        if self.points.shape != (T, H, W, 3) or self.masks.shape != (T, H, W):
            raise ReconstructError(f"{inputs}: points {self.points.shape}, valid {self.valid.shape} and masks "
                                   f"{self.masks.shape} disagree (expected (T,H,W,3), (T,H,W), (T,H,W))")
        self.fps = 24.0
        for meta in (inputs / "synth.json", inputs / "prepare.json"):  # gvhc synth's, or the back-ends'
            if meta.is_file():
                self.fps = float(json.loads(meta.read_text()).get("fps", 24.0))


def _sample(pick: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(H, W) bool with at most n of pick's True pixels kept, at random (a plane fit needs no millions)."""
    idx = np.flatnonzero(pick)
    if len(idx) <= n:
        return pick
    out = np.zeros(pick.size, bool)
    out[rng.choice(idx, n, replace=False)] = True
    return out.reshape(pick.shape)


def _world(reg: Registration, points: np.ndarray, t: int, pick: np.ndarray) -> np.ndarray:
    """(N, 3) registration-frame points of frame t's pixels where pick (H, W) is True (eq. 9)."""
    return reg.frame_to_world(t, points[t][pick])


def reconstruct(inputs: Path, run: Path, opts: ReconstructOptions = ReconstructOptions(), say: Say = print) -> Path:
    inp = _Inputs(inputs)
    run.mkdir(parents=True, exist_ok=True)
    (run / "inputs.json").write_text(json.dumps({"inputs": str(inputs.resolve())}, indent=2) + "\n")
    reg_cfg, mesh_cfg = opts.registration, opts.mesh
    points, valid, masks = inp.points, inp.valid, inp.masks

    def do_registration() -> dict:
        n_pairs = sum(max(0, len(masks) - g) for g in reg_cfg.gaps)
        with Progress("registration: frame pairs", n_pairs, say) as step:
            reg = register(frames_rgb(inputs / "video.mp4"), points, valid, masks, reg_cfg,
                           on_pair=lambda k, n: step(k))
        save_registration(reg, run / "registration.npz")
        if reg.unregistered:
            say(f"reconstruct: frames that could not be registered (no poses invented): {reg.unregistered}")
        return {"edges": len(reg.edges), "unregistered": reg.unregistered}

    _stage(run, "registration", inp.files, asdict(reg_cfg), do_registration, say)
    reg = load_registration(run / "registration.npz")
    ok = np.isfinite(reg.T_cam_world[:, 0, 0])
    registered = np.flatnonzero(ok)
    static = static_masks(masks, reg_cfg.dilation_px) & valid
    robot = masks & valid

    def do_consistency() -> dict:
        from gvhc.offline.consistency import check_consistency

        (K,) = _npz_arrays(inputs / "intrinsics.npz", ("K",))
        c = check_consistency(points, static, reg, K, opts.consistency)
        prev = {f: c.frames[i - 1] for i, f in enumerate(c.frames) if i > 0}
        changes = [[prev[f], f] for f in c.changes]
        for a, b in changes:
            say(f"reconstruct: WARNING: the scene changes between frames {a} and {b} (static geometry before and "
                f"after disagrees); the mesh pools both - consider a shorter clip")
        if c.outliers:
            say(f"reconstruct: WARNING: frames at odds with the rest of the video (missed mask? bad depth?): "
                f"{c.outliers}")
        level = c.level
        holds = not level > opts.consistency.broken_level
        if not holds:
            say(f"reconstruct: WARNING: the registered views do not hold together (median free-space violation "
                f"{level:.2f} > {opts.consistency.broken_level}): the camera poses or the depth are wrong, "
                f"whatever the registration reports; do not trust the scene or the motion from this run")
        return {"scene_changes_between": changes, "outlier_frames": c.outliers, "median_violation": level,
                "views_hold_together": holds, "frames_compared": len(c.frames),
                "frame_confidence": {str(f): round(v, 4) for f, v in c.frame_confidence().items()}}

    _stage(run, "consistency", inp.files + [run / "registration.npz"], asdict(opts.consistency), do_consistency, say)

    def do_alignment() -> dict:
        if opts.keypoints is not None:
            al = _keypoint_alignment(opts.keypoints, reg, points, valid)
        else:
            rng = np.random.default_rng(0)
            pts = np.concatenate([_world(reg, points, t, _sample(static[t], 3000, rng)) for t in registered])
            first = int(registered[0])
            al = automatic_alignment(pts, _world(reg, points, first, robot[first]))
        np.savez(run / "alignment.npz", E=al.E, b=al.b, s=al.s, c=al.c)
        return {"mode": "keypoints" if opts.keypoints else "automatic", "scale": al.s, "up_in_camera0": al.up_in_Y}

    al_params = {"mode": "keypoints", **asdict(opts.keypoints)} if opts.keypoints else {"mode": "automatic"}
    _stage(run, "alignment", inp.files + [run / "registration.npz"], al_params, do_alignment, say)
    a = np.load(run / "alignment.npz")
    al = Alignment(a["E"], a["b"], float(a["s"]), a["c"])

    def do_mesh() -> dict:
        parts = []
        # every pixel of a 720p frame is ~10x finer than the 2 cm voxel the cloud is reduced to: a sparser
        # grid of pixels loses nothing and saves most of the stage's time
        stride = max(1, valid.shape[2] // 640)
        grid = np.zeros(valid.shape[1:], bool)
        grid[::stride, ::stride] = True
        with Progress("mesh: aggregating frames", len(registered), say) as step:
            for k, t in enumerate(registered):
                parts.append(aggregate_frame(al.apply(_world(reg, points, t, static[t] & grid)),
                                             al.apply(_world(reg, points, t, robot[t])), mesh_cfg.radius_m))
                step(k + 1)
        pooled = np.concatenate(parts) if parts else np.zeros((0, 3))
        if len(pooled) == 0:
            raise MeshingError("no registered frame shows the robot: nothing to aggregate around")
        cams = al.apply(np.linalg.inv(reg.T_cam_world[registered])[:, :3, 3])  # camera centres, aligned
        mesh = mesh_points(pooled, mesh_cfg, viewpoints=cams)
        write_stl(mesh, run / "scene.stl")
        return {"points_pooled": int(len(pooled)), "vertices": len(mesh.vertices), "triangles": len(mesh.triangles)}

    _stage(run, "mesh", inp.files + [run / "alignment.npz"], asdict(mesh_cfg), do_mesh, say)

    def do_scene() -> dict:
        from gvhc.robot.scene_file import scene_xml
        from gvhc.robot.assets import mjcf_path
        from gvhc.robot.config import load_robot_config
        from gvhc.offline.start_pose import estimate_start_pose

        xy = np.full((len(masks), 2), np.nan)
        for t in registered:
            r = al.apply(_world(reg, points, t, robot[t]))
            if len(r):
                xy[t] = np.median(r[:, :2], axis=0)
        sp = estimate_start_pose(xy, inp.fps)
        g1 = mjcf_path(load_robot_config(opts.robot).mjcf)
        from gvhc.robot.scene_file import mesh_heightfield, write_hfield

        H, x0, y0 = mesh_heightfield(run / "scene.stl", 0.02)
        hf = write_hfield(run / "scene.hfield", H)
        (run / "scene.xml").write_text(scene_xml([run / "scene.stl"], g1, sp.ground_xyz, sp.quat_wxyz,
                                                 (hf, H, x0, y0, 0.02)))
        return {"start_ground_xyz": sp.ground_xyz.tolist(), "start_yaw_rad": sp.yaw_rad,
                "heading_from": sp.heading_from}

    _stage(run, "scene", inp.files + [run / "alignment.npz", run / "scene.stl"], {"robot": opts.robot},
           do_scene, say)
    if opts.videos:
        from gvhc.offline.summary_page import write_stage_videos, write_summary

        _stage(run, "videos", inp.files + [run / "scene.xml"], {"fps": inp.fps},
               lambda: write_stage_videos(run, inputs, reg, al, static, robot, points, valid, mesh_cfg.radius_m,
                                          inp.fps, say), say)
        write_summary(run)
    return run


def _keypoint_alignment(kp: KeypointSpec, reg: Registration, points: np.ndarray, valid: np.ndarray) -> Alignment:
    T, H, W = valid.shape
    if not 0 <= kp.frame < T or not np.isfinite(reg.T_cam_world[kp.frame, 0, 0]):
        raise ReconstructError(f"keypoints: frame {kp.frame} is not a registered frame of 0..{T - 1}")
    lifted = []
    for i, (u, v) in enumerate(kp.pixels):
        c, r = int(round(u)), int(round(v))
        if not (0 <= c < W and 0 <= r < H):
            raise ReconstructError(f"keypoints: p{i + 1} = ({u}, {v}) is outside the {W}x{H} frame")
        if not valid[kp.frame, r, c]:
            raise ReconstructError(f"keypoints: p{i + 1} = ({u}, {v}) has no valid point in frame {kp.frame}")
        pick = np.zeros((H, W), bool)
        pick[r, c] = True
        lifted.append(_world(reg, points, kp.frame, pick)[0])
    try:
        return keypoint_alignment(lifted[0], lifted[1], lifted[2], kp.distance_m)
    except AlignmentError as e:
        raise ReconstructError(str(e)) from None
