"""`make bench-reconstruct`: every benchmark scene (144 frames, 1280x720) through `gvhc reconstruct` and
`gvhc estimate-motion`, with exact inputs, with the default depth-and-mask corruption and with every image
corruption at once (the video a generated clip would be); the blocks scene also with each image corruption
alone, with everything at once and resampled to 30 fps. Prints each stage's time and peak memory, the
evaluation against ground truth (the scene in the motion's world: the scale every later stage uses), and a
table of all of them. Each scene is rendered once into runs/bench-full/<scene>/ (delete it to re-render);
about 5 min per scene and variant on 2 cores.

    python bench/bench_reconstruct.py [--frames 144 --width 1280 --height 720] [--out runs/bench-full]
                                      [--scenes blocks,tiles,...] [--only exact,corrupt,...] [--no-motion]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

from gvhc.offline.synthetic.corruption_spec import parse_corruption, write_corruption
from gvhc.offline.synthetic.scene import SCENES

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("registration", "consistency", "alignment", "mesh", "scene")
KEYS = ("ate_m", "rpe_trans_m", "rpe_rot_deg", "gravity_err_deg", "scale_err_rel", "scale_err_centres_rel",
        "chamfer_m", "accuracy_m", "completeness_m", "fscore_5cm", "chamfer_path_region_m", "fscore_5cm_path_region",
        "frames_registered")


# (name, --corrupt spec): None is the exact benchmark; each copy is runs/bench-full/gt<its suffix>
VARIANTS = (("exact", None), ("corrupt", "default"), ("exposure", "exposure"), ("noise", "noise"), ("blur", "blur"),
            ("shimmer", "shimmer"), ("h264", "h264"), ("images", "images"), ("all", "all"), ("fps30", "fps=30"))
EVERY_SCENE = ("exact", "corrupt", "images")  # the variants of the scenes other than blocks
MOTION_KEYS = ("joint_mae_deg", "root_pos_err_m", "contact_f1", "foot_penetration_max_m", "frames_trusted")


def gvhc(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "gvhc.app.cli", *args], cwd=ROOT, check=True)


def run_variant(gt: Path, out: Path, scene: str, name: str, spec: str | None, motion: bool, frames: int,
                size: str) -> tuple[dict, dict | None, dict]:
    """Reconstruct (and estimate the motion of) one variant of a scene; (scene eval, motion eval, seconds)."""
    inputs = gt
    if spec is not None:  # the corrupted copy beside gt, written once (cached with it)
        inputs = gt.with_name(gt.name + parse_corruption(spec).suffix)
        if not (inputs / "video.mp4").is_file():
            write_corruption(gt, spec, 0)
    run = out / f"run-{scene}-{name}"
    shutil.rmtree(run, ignore_errors=True)
    gvhc("reconstruct", str(run), "--inputs", str(inputs), "--no-videos")
    truth = inputs if spec is not None and spec.startswith("fps=") else gt  # a resampled clip: its own truth
    seconds = {st: json.loads((run / f"{st}.json").read_text())["seconds"] for st in STAGES}
    mo = None
    if motion:
        gvhc("estimate-motion", str(run))
        seconds["motion"] = json.loads((run / "estimate_motion.json").read_text())["work_s"]
        gvhc("eval", "motion", str(run), "--gt", str(truth), "--json", str(run / "eval_motion.json"))
        mo = json.loads((run / "eval_motion.json").read_text())
    gvhc("eval", "reconstruction", str(run), "--gt", str(truth), "--json", str(run / "eval.json"))
    ev = json.loads((run / "eval.json").read_text())
    print(f"\n{scene} {name} ({frames} frames, {size}):")
    for st, sec in seconds.items():
        mem = "" if st == "motion" else \
            f"   peak memory {json.loads((run / f'{st}.json').read_text())['peak_memory_mb'] / 1024:5.2f} GB"
        print(f"  {st:13s} {sec:7.1f} s{mem}")
    print(f"  point maps -> mesh: {sum(v for k, v in seconds.items() if k != 'motion'):.1f} s")
    print("  " + "  ".join(f"{k}={ev[k]:.4g}" for k in KEYS))
    if "motion_world" in ev:
        print("  in the motion's world: " + "  ".join(f"{k}={v:.4g}" for k, v in ev["motion_world"].items()))
    if mo is not None:
        print("  motion: " + "  ".join(f"{k}={mo[k]:.4g}" for k in MOTION_KEYS))
    return ev, mo, seconds


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=144)
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "bench-full")
    ap.add_argument("--scenes", default=",".join(SCENES), help="comma-separated: " + ",".join(SCENES))
    ap.add_argument("--only", help="comma-separated variants: " + ",".join(n for n, _ in VARIANTS))
    ap.add_argument("--no-motion", action="store_true", help="the scene side only")
    a = ap.parse_args()
    only = set(a.only.split(",")) if a.only else None
    table = []
    for scene in a.scenes.split(","):
        gt = a.out / scene / "gt"
        meta = gt / "synth.json"
        if not meta.is_file() or json.loads(meta.read_text())["frames"] != a.frames:
            shutil.rmtree(gt.parent, ignore_errors=True)
            gvhc("synth", "--scene", scene, "--out", str(gt), "--frames", str(a.frames), "--width", str(a.width),
                 "--height", str(a.height))
        for name, spec in VARIANTS:
            if (only is not None and name not in only) or (scene != "blocks" and name not in EVERY_SCENE):
                continue
            ev, mo, seconds = run_variant(gt, a.out / scene, scene, name, spec, not a.no_motion, a.frames,
                                          f"{a.width}x{a.height}")
            table.append((scene, name, ev, mo, seconds))
    print("\n| scene | inputs | ATE [cm] | gravity [deg] | scale [%] | Chamfer [cm] | F@5cm | joint MAE [deg] | "
          "root [cm] | contact F1 | penetration [cm] | frames | mesh [s] | motion [s] |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for scene, name, ev, mo, seconds in table:
        w = ev.get("motion_world", ev)  # the scale every later stage uses, where the motion ran
        m = (f"{mo['joint_mae_deg']:.2f} | {100 * mo['root_pos_err_m']:.2f} | {mo['contact_f1']:.3f} | "
             f"{100 * mo['foot_penetration_max_m']:.2f}") if mo else "- | - | - | -"
        print(f"| {scene} | {name} | {100 * w['ate_m']:.2f} | {ev['gravity_err_deg']:.3f} | "
              f"{100 * w['scale_err_rel']:.2f} | {100 * w['chamfer_m']:.2f} | {w['fscore_5cm']:.3f} | {m} | "
              f"{ev['frames_registered']}/{ev['frames']} | {sum(v for k, v in seconds.items() if k != 'motion'):.0f} | "
              f"{seconds.get('motion', float('nan')):.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
