"""`make bench-reconstruct`: the full synthetic benchmark (144 frames, 1280x720) through `gvhc reconstruct`,
with exact inputs, with the default depth-and-mask corruption, with each image corruption alone and all of
them (the video a generated clip would be), and with everything at once; prints each stage's time and peak
memory, the evaluation against ground truth, and a table of all of them. ~15 min on 2 cores (rendering
the benchmark and its copies: ~2 min more); the benchmark is cached in runs/bench-full/ (delete it to
re-render).

    python bench/bench_reconstruct.py [--frames 144 --width 1280 --height 720] [--out runs/bench-full]
                                      [--only exact,corrupt,...]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
from pathlib import Path

from gvhc.offline.synthetic.corruption_spec import parse_corruption, write_corruption

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("registration", "consistency", "alignment", "mesh", "scene")
KEYS = ("ate_m", "rpe_trans_m", "rpe_rot_deg", "gravity_err_deg", "scale_err_rel", "scale_err_centres_rel",
        "chamfer_m", "accuracy_m", "completeness_m", "fscore_5cm", "chamfer_path_region_m", "fscore_5cm_path_region",
        "frames_registered")


# (name, --corrupt spec): None is the exact benchmark; each copy is runs/bench-full/gt<its suffix>
VARIANTS = (("exact", None), ("corrupt", "default"), ("exposure", "exposure"), ("noise", "noise"), ("blur", "blur"),
            ("shimmer", "shimmer"), ("h264", "h264"), ("images", "images"), ("all", "all"), ("fps30", "fps=30"))


def gvhc(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "gvhc.app.cli", *args], cwd=ROOT, check=True)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=144)
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=720)
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "bench-full")
    ap.add_argument("--only", help="comma-separated variants: " + ",".join(n for n, _ in VARIANTS))
    a = ap.parse_args()
    gt = a.out / "gt"
    if not (gt / "synth.json").is_file() or json.loads((gt / "synth.json").read_text())["frames"] != a.frames:
        shutil.rmtree(a.out, ignore_errors=True)
        gvhc("synth", "--scene", "blocks", "--out", str(gt), "--frames", str(a.frames), "--width", str(a.width),
             "--height", str(a.height))
    only = set(a.only.split(",")) if a.only else None
    table = []
    for name, spec in VARIANTS:
        if only is not None and name not in only:
            continue
        inputs = gt
        if spec is not None:  # the corrupted copy beside gt, written once (cached with it)
            inputs = gt.with_name(gt.name + parse_corruption(spec).suffix)
            if not (inputs / "video.mp4").is_file():
                write_corruption(gt, spec, 0)
        run = a.out / f"run-{name}"
        shutil.rmtree(run, ignore_errors=True)
        gvhc("reconstruct", str(run), "--inputs", str(inputs), "--no-videos")
        truth = inputs if spec is not None and spec.startswith("fps=") else gt  # a resampled clip: its own truth
        gvhc("eval", "reconstruction", str(run), "--gt", str(truth), "--json", str(run / "eval.json"))
        print(f"\n{name} geometry and masks ({a.frames} frames, {a.width}x{a.height}):")
        total = 0.0
        for st in STAGES:
            m = json.loads((run / f"{st}.json").read_text())
            total += m["seconds"]
            print(f"  {st:13s} {m['seconds']:7.1f} s   peak memory {m['peak_memory_mb'] / 1024:5.2f} GB")
        print(f"  point maps -> mesh: {total:.1f} s")
        ev = json.loads((run / "eval.json").read_text())
        print("  " + "  ".join(f"{k}={ev[k]:.4g}" for k in KEYS))
        table.append((name, ev, total))
    print("\n| inputs | ATE [cm] | gravity [deg] | scale [%] | Chamfer [cm] | F@5cm | frames | point maps -> mesh [s] |")
    print("|---|---|---|---|---|---|---|---|")
    for name, ev, total in table:
        print(f"| {name} | {100 * ev['ate_m']:.2f} | {ev['gravity_err_deg']:.3f} | {100 * ev['scale_err_rel']:.2f} | "
              f"{100 * ev['chamfer_m']:.2f} | {ev['fscore_5cm']:.3f} | {ev['frames_registered']}/{ev['frames']} | "
              f"{total:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
