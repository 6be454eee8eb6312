"""The offline side's commands: synth, reconstruct, estimate-motion, reference, eval, policy import, generate-video."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gvhc.runtime.errors import GvhcError

def cmd_reconstruct(a: argparse.Namespace) -> int:
    from gvhc.offline.reconstruct import ReconstructOptions, load_keypoints, parse_keypoints, reconstruct, with_overrides
    from gvhc.offline.registration import RegistrationConfig

    try:
        gaps = tuple(int(g) for g in a.gaps.split(","))
    except ValueError:
        raise GvhcError(f"--gaps {a.gaps!r}: expected comma-separated integers, e.g. 1,2,4,8") from None
    if a.keypoints_file and a.keypoints:
        raise GvhcError("--keypoints and --keypoints-file: give one of them")
    kp = None
    if a.keypoints_file:
        kp = load_keypoints(a.keypoints_file)
    elif a.keypoints:
        if a.keypoint_distance is None:
            raise GvhcError("--keypoints needs --keypoint-distance (metres from the p1-p2 midpoint to p3)")
        kp = parse_keypoints(a.keypoints, a.keypoint_distance, a.keypoint_frame)
    opts = ReconstructOptions(RegistrationConfig(gaps=gaps, flow_preset=a.flow_preset, flow_width=a.flow_width),
                              keypoints=kp, videos=not a.no_videos)
    opts = with_overrides(opts, a.set or [])
    say = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    if (a.inputs is None) == (a.video is None):
        raise GvhcError("gvhc reconstruct: give --inputs DIR (files back-ends) or --video FILE (with --masks/--points)")
    inputs = a.inputs if a.video is None else _prepared_inputs(a, say)
    run = reconstruct(inputs, a.run_dir, opts, say=say)
    print(f"scene: {run / 'scene.stl'}  {run / 'scene.xml'}"
          + ("" if a.no_videos else f"  summary: {run / 'summary.html'}"))
    return 0


def _prepared_inputs(a: argparse.Namespace, say) -> Path:
    """RUN_DIR/inputs from --video through the chosen back-ends; skipped when nothing it depends on changed."""
    import json

    from gvhc.offline.backends import BackendOptions, parse_floats, parse_weights, prepare_inputs

    if not a.video.is_file():
        raise GvhcError(f"--video {a.video}: no such file")
    bopts = BackendOptions(weights=parse_weights(a.weights), box_xyxy=parse_floats(a.box, 4, "--box"),  # type: ignore[arg-type]
                           point_xy=parse_floats(a.point, 2, "--point"), device=a.device)  # type: ignore[arg-type]
    st = a.video.stat()
    key = json.dumps({"video": str(a.video.resolve()), "size": st.st_size, "mtime": st.st_mtime_ns,
                      "masks": a.masks, "points": a.points, "files_dir": str(a.files_dir), "prompt": a.prompt,
                      "options": repr(bopts)}, sort_keys=True)
    out = a.run_dir / "inputs"
    stamp = out / "prepare.key"
    if stamp.is_file() and stamp.read_text() == key:
        say(f"reconstruct: inputs ({a.masks} masks, {a.points} point maps): up to date")
        return out
    prepare_inputs(a.video, out, a.masks, a.points, a.files_dir, a.prompt, say, bopts)
    stamp.write_text(key)
    return out


def cmd_eval_reconstruction(a: argparse.Namespace) -> int:
    from gvhc.offline.eval_reconstruction import write_eval

    res = write_eval(a.run_dir, a.gt, a.json)  # every input file checked before any work
    fmt = lambda d: " ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"  # noqa: E731
                             for k, v in d.items() if not isinstance(v, dict))
    print(fmt(res))
    if "motion_world" in res:
        print("in the motion's world (the scale every later stage uses): " + fmt(res["motion_world"]))
    return 0


def _say(m: str) -> None:
    print(m, file=sys.stderr, flush=True)


def cmd_estimate_motion(a: argparse.Namespace) -> int:
    from dataclasses import replace

    import numpy as np

    from gvhc.offline.pose.estimate import EstimateConfig, estimate_motion

    cfg = EstimateConfig(fps=a.fps)
    if a.fit_scale:
        cfg = replace(cfg, fit=replace(cfg.fit, fit_scale=True))
    m = estimate_motion(a.run_dir, cfg, progress=_say)
    fitted = m.fit_ms[m.n_points > 0]
    print(f"motion: {a.run_dir / 'motion.npz'}  frames {len(m.t)}  trusted {int(m.trusted.sum())}  "
          f"fit {float(np.median(fitted[1:] if len(fitted) > 1 else fitted)):.0f} ms/frame (median)")
    if not a.no_reference:
        return cmd_reference_build(a)
    return 0


LEAD_IN_HELP = ("seconds of a standing lead-in before the reference's first frame (default 0): for a motion that "
                "starts mid-stride, which a tracking policy's STAND could not hold")


def cmd_reference_build(a: argparse.Namespace) -> int:
    import math

    from gvhc.offline.reference import ReferenceConfig, build_run_reference

    lead = getattr(a, "lead_in", 0.0) or 0.0
    if not (math.isfinite(lead) and 0 <= lead <= 10):
        raise GvhcError(f"--lead-in {lead}: expected seconds between 0 and 10")
    ref = build_run_reference(a.run_dir, ReferenceConfig(lead_in_s=lead), progress=_say)
    print(f"reference: {a.run_dir / 'reference.npz'}  {len(ref.joint_pos)} frames at {ref.fps:g} Hz, "
          f"{len(ref.body_names)} bodies")
    return 0


def cmd_reference_render(a: argparse.Namespace) -> int:
    from gvhc.offline.render_reference import render

    out = render(a.run_dir, a.out, max_height=a.height, progress=_say)
    print(f"wrote {out}")
    return 0


def cmd_eval_motion(a: argparse.Namespace) -> int:
    from gvhc.offline.eval_motion import write_eval

    res = write_eval(a.run_dir, a.gt, a.json)
    print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in res.items()
                   if not isinstance(v, (dict, list))))
    return 0


def cmd_synth(a: argparse.Namespace) -> int:
    from gvhc.offline.synthetic.corruption_spec import write_corruption
    from gvhc.offline.synthetic.render import SynthOptions, synthesize

    if a.frames < 1 or a.width < 16 or a.height < 16 or a.fps <= 0:
        raise GvhcError("gvhc synth: --frames >= 1, --width and --height >= 16 and --fps > 0 are required")
    if a.width % 2 or a.height % 2:  # H.264 in 4:2:0 has no odd sizes; padding would break the point maps' match
        raise GvhcError(f"gvhc synth: --width {a.width} --height {a.height}: both must be even (H.264 video)")
    out = synthesize(SynthOptions(a.scene, a.frames, a.fps, a.width, a.height, a.seed), a.out,
                     progress=lambda m: print(m, file=sys.stderr, flush=True))
    print(f"wrote the benchmark to {out}")
    for spec in a.corrupt or ():
        bad = write_corruption(out, spec, a.seed)
        if bad is not None:
            print(f"wrote the corrupted copy ({spec}) to {bad}")
    return 0


def cmd_generate_video(a: argparse.Namespace) -> int:
    from gvhc.offline.video_source import PollPolicy, VeoOptions, generate_video

    if a.timeout <= 0:
        raise GvhcError(f"--timeout {a.timeout}: expected seconds > 0")
    out = generate_video(a.image, a.prompt, a.out, VeoOptions(model=a.model, aspect_ratio=a.aspect_ratio,
                                                              resolution=a.resolution, duration_s=a.duration),
                         PollPolicy(timeout_s=a.timeout), base_url=a.base_url,
                         progress=lambda m: print(m, file=sys.stderr, flush=True))
    print(f"wrote {out}")
    return 0


def cmd_import_torchscript(a: argparse.Namespace) -> int:
    from gvhc.runtime.policy_config import load_policy_config
    from gvhc.offline.torchscript_import import import_torchscript

    cfg = load_policy_config(a.config)
    out = import_torchscript(a.torchscript, a.out, cfg)
    print(f"wrote {out} ({out.stat().st_size} bytes) with the policy config in its metadata")
    return 0


def _contract(path: Path, config: Path | None, robot: str):
    from gvhc.deploy.wiring import load_policy, policy_files
    from gvhc.robot.config import load_robot_config
    from gvhc.runtime.onnx_policy import read_metadata
    from gvhc.runtime.policy_contract import contract, origins_of

    onnx, config = policy_files(path, config)
    policy = load_policy(load_robot_config(robot), onnx, config)
    meta = read_metadata(onnx)
    return contract(policy.cfg, policy.n_obs, meta, origins_of(policy.cfg, config, meta))


def cmd_policy_inspect(a: argparse.Namespace) -> int:
    lines = _contract(a.policy, a.policy_config, a.robot)
    width = max(len(x.key) for x in lines)
    vwidth = min(max(len(x.value) for x in lines), 90)
    print(f"{a.policy}")
    for x in lines:
        print(f"  {x.key:<{width}}  {x.value:<{vwidth}}  <- {x.origin}")
    return 0


def cmd_policy_diff(a: argparse.Namespace) -> int:
    from gvhc.runtime.policy_contract import diff

    rows = diff(_contract(a.a, a.config_a, a.robot), _contract(a.b, a.config_b, a.robot))
    if not rows:
        print("same contract")
        return 0
    width = max(len(k) for k, _, _ in rows)
    print(f"{'':<{width}}  A: {a.a}\n{'':<{width}}  B: {a.b}")
    for k, va, vb in rows:
        print(f"  {k:<{width}}  A {va}\n  {'':<{width}}  B {vb}")
    return 1


def add_offline_parsers(sub) -> None:
    """The offline commands' parsers on the ``gvhc`` subparsers."""
    sy = sub.add_parser("synth", help="render the synthetic benchmark (a G1 walking in a known scene) with ground truth")
    sy.add_argument("--scene", default="blocks",
                    help="blocks, steps, tiles (periodic floor and wall), stairs (stairs, ramp, pillars, a wall near "
                         "the camera) or clutter (small objects, textureless areas, the robot turning, a walking "
                         "hand-held camera, the light changing); offline/synthetic/scene.py")
    sy.add_argument("--out", type=Path, required=True)
    sy.add_argument("--frames", type=int, default=144)
    sy.add_argument("--fps", type=float, default=24.0)
    sy.add_argument("--width", type=int, default=1280)
    sy.add_argument("--height", type=int, default=720)
    sy.add_argument("--seed", type=int, default=0)
    sy.add_argument("--corrupt", action="append", metavar="SPEC",
                    help="also write a corrupted copy beside OUT (repeatable): default -> OUT-corrupt/ (depth drift, "
                         "warp, noise, invalid edges, missed limbs and frames); images -> OUT-images/ (the video: "
                         "exposure and white-balance flicker, sensor noise, motion blur, shimmer, low-bit-rate H.264); "
                         "one or more of exposure,noise,blur,shimmer,h264 -> OUT-<kinds>/ (those alone); "
                         "all -> OUT-all/ (depth, masks and video); fps=30 -> OUT-fps30/ (the clip resampled "
                         "to 30 fps by repeating or dropping frames, every per-frame file with it: its own "
                         "ground truth)")
    sy.set_defaults(func=cmd_synth)

    rc = sub.add_parser("reconstruct", help="the scene side of the pipeline over a run directory (§4.3-4.4)")
    rc.add_argument("run_dir", type=Path)
    rc.add_argument("--video", type=Path, help="a video; masks and point maps then come from --masks / --points")
    rc.add_argument("--masks", choices=["files", "sam3", "sam2"], default="files", help="robot masks back-end")
    rc.add_argument("--points", choices=["files", "moge2", "geometrycrafter"], default="files",
                    help="point-map back-end")
    rc.add_argument("--files-dir", type=Path, help="where the files back-ends read masks.npz / geometry.npz")
    rc.add_argument("--prompt", default="humanoid robot", help="SAM 3 text prompt")
    rc.add_argument("--weights", action="append", help="NAME=PATH local checkpoint of a learned back-end (repeat)")
    rc.add_argument("--box", help="SAM 2 first-frame box x0,y0,x1,y1 [px]")
    rc.add_argument("--point", help="SAM 2 first-frame point x,y [px]")
    rc.add_argument("--device", default="auto", help="learned back-ends: auto, cpu, cuda, cuda:N")
    rc.add_argument("--inputs", type=Path,
                    help="folder with video.mp4, geometry.npz, masks.npz (the files back-ends; e.g. a gvhc synth output)")
    rc.add_argument("--gaps", default="1,2,4,8,16,32,64", help="frame gaps of the registration edges")
    rc.add_argument("--flow-preset", choices=["ultrafast", "fast", "medium"], default="medium",
                    help="OpenCV DIS optical flow preset")
    rc.add_argument("--flow-width", type=int, default=640, help="flow is computed on frames at most this wide")
    rc.add_argument("--keypoints", help="manual alignment (§4.4): pixels 'u1,v1 u2,v2 u3,v3' - p1, p2 on the floor, "
                                        "p3 above their midpoint; default: automatic")
    rc.add_argument("--keypoint-distance", type=float, help="known distance from the p1-p2 midpoint to p3 [m]")
    rc.add_argument("--keypoint-frame", type=int, default=0, help="the frame the keypoint pixels are in")
    rc.add_argument("--keypoints-file", type=Path, help='JSON {"frame", "pixels": [[u,v]x3], "distance_m"}')
    rc.add_argument("--set", action="append", metavar="SECTION.FIELD=VALUE",
                    help="any parameter, e.g. mesh.poisson_depth=8, registration.scale=false, "
                         "consistency.tol_m=0.05 (repeat; defaults are the paper's)")
    rc.add_argument("--no-videos", action="store_true", help="skip the stage videos and summary page")
    rc.set_defaults(func=cmd_reconstruct)

    es = sub.add_parser("estimate-motion", help="the G1's pose in every frame of a run directory (§4.5), then "
                        "its 50 Hz reference: RUN_DIR/motion.npz, reference.npz")
    es.add_argument("run_dir", type=Path)
    es.add_argument("--fps", type=float, default=None, help="video frame rate (default: the input video's)")
    es.add_argument("--fit-scale", action="store_true", help="also fit a per-frame depth scale (monocular depth)")
    es.add_argument("--no-reference", action="store_true", help="stop after motion.npz")
    es.add_argument("--lead-in", type=float, default=0.0, metavar="S", help=LEAD_IN_HELP)
    es.set_defaults(func=cmd_estimate_motion)

    rf = sub.add_parser("reference", help="the reference motion").add_subparsers(dest="reference_cmd", required=True)
    rb = rf.add_parser("build", help="RUN_DIR/motion.npz -> reference.npz: 50 Hz, contacts, contact-aware repair")
    rb.add_argument("run_dir", type=Path)
    rb.add_argument("--lead-in", type=float, default=0.0, metavar="S", help=LEAD_IN_HELP)
    rb.set_defaults(func=cmd_reference_build)
    rr = rf.add_parser("render", help="MuJoCo render of the reference in the scene beside the input video")
    rr.add_argument("run_dir", type=Path)
    rr.add_argument("--out", type=Path, required=True, help="mp4 to write")
    rr.add_argument("--height", type=int, default=480, help="rendered height (px) at most")
    rr.set_defaults(func=cmd_reference_render)

    ev = sub.add_parser("eval", help="evaluate against ground truth").add_subparsers(dest="eval_cmd", required=True)
    er = ev.add_parser("reconstruction", help="camera ATE/RPE, gravity, scale, Chamfer, F-score at 5 cm")
    er.add_argument("run_dir", type=Path)
    er.add_argument("--gt", type=Path, required=True)
    er.add_argument("--json", type=Path, required=True)
    er.set_defaults(func=cmd_eval_reconstruction)
    emo = ev.add_parser("motion", help="joint MAE, root errors, contact F1, foot penetration of the reference")
    emo.add_argument("run_dir", type=Path)
    emo.add_argument("--gt", type=Path, required=True)
    emo.add_argument("--json", type=Path, required=True)
    emo.set_defaults(func=cmd_eval_motion)

    pol = sub.add_parser("policy", help="policy tools").add_subparsers(dest="policy_cmd", required=True)
    it = pol.add_parser("import-torchscript", help="convert a legged_gym TorchScript LSTM policy to ONNX")
    it.add_argument("torchscript", type=Path)
    it.add_argument("--config", type=Path, required=True, help="policy YAML to embed")
    it.add_argument("--out", type=Path, required=True)
    it.set_defaults(func=cmd_import_torchscript)

    ins = pol.add_parser("inspect", help="a policy's contract term by term, and where each value came from")
    ins.add_argument("policy", type=Path, help="the ONNX, or a unitree_rl_lab export directory")
    ins.add_argument("--policy-config", type=Path, help="policy YAML or unitree_rl_lab deploy.yaml (default: the "
                                                         "ONNX file's own metadata)")
    ins.add_argument("--robot", default="g1_29dof", help="robot config whose motors the policy drives")
    ins.set_defaults(func=cmd_policy_inspect)
    dif = pol.add_parser("diff", help="the differences between two policies' contracts")
    dif.add_argument("a", type=Path)
    dif.add_argument("b", type=Path)
    dif.add_argument("--config-a", type=Path, help="policy YAML of A")
    dif.add_argument("--config-b", type=Path, help="policy YAML of B")
    dif.add_argument("--robot", default="g1_29dof", help="robot config whose motors the policies drive")
    dif.set_defaults(func=cmd_policy_diff)

    gv = sub.add_parser("generate-video", help="image + instruction -> video through Veo 3.1 (GEMINI_API_KEY)")
    gv.add_argument("--image", type=Path, required=True, help="first frame: a PNG, JPEG or WebP of the G1")
    gv.add_argument("--prompt", required=True, help="the instruction, e.g. 'the robot walks to the box'")
    gv.add_argument("--out", type=Path, required=True, help="the MP4 to write")
    gv.add_argument("--model", default="veo-3.1-generate-preview")
    gv.add_argument("--timeout", type=float, default=900.0, help="seconds to wait for the operation")
    gv.add_argument("--aspect-ratio", choices=["16:9", "9:16"], default=None)
    gv.add_argument("--resolution", choices=["720p", "1080p"], default=None)
    gv.add_argument("--duration", type=int, choices=[4, 6, 8], default=None, help="seconds of video")
    gv.add_argument("--base-url", default="https://generativelanguage.googleapis.com",
                    help="the Gemini API endpoint (a proxy, or a local test server)")
    gv.set_defaults(func=cmd_generate_video)

