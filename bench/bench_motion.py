"""Motion estimation and the reference on the synthetic benchmark: per-frame fit time and the accuracy figures.

    .venv/bin/python bench/bench_motion.py --bench /path/to/bench   # gt/, gt-corrupt/ and optionally run/,
                                                                      # run-corrupt/ (reconstructed if absent)
    .venv/bin/python bench/bench_motion.py                          # a small benchmark made on the spot
                                                                      # (48 frames, 640x360, with corruption)

Each case runs `gvhc estimate-motion` and `gvhc eval motion` on a scratch copy of its run directory (the
run's own files are not touched). Printed: the fit time per frame (median wall and CPU time: the machine
is shared, so wall time includes waiting for a core), the issue's figures and their goals. The issue's
goals are for the 144-frame 1280x720 benchmark (`gvhc synth --corrupt default`).
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RUN_FILES = ("inputs.json", "registration.npz", "alignment.npz", "scene.stl", "scene.xml")
GOALS = {  # (key, bound, "<" or ">") per case kind
    "exact": [("joint_mae_deg", 4.0, "<"), ("root_pos_err_m", 0.03, "<"), ("contact_f1", 0.9, ">"),
              ("foot_penetration_max_m", 0.01, "<"), ("foot_penetration_mesh_max_m", 0.01, "<")],
    "corrupt": [("joint_mae_deg", 8.0, "<"), ("root_pos_err_m", 0.06, "<"), ("foot_penetration_max_m", 0.01, "<"),
                ("foot_penetration_mesh_max_m", 0.01, "<")],
}


def gvhc(*args: str) -> subprocess.CompletedProcess:
    p = subprocess.run([sys.executable, "-m", "gvhc.app.cli", *args], cwd=ROOT, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"gvhc {' '.join(args)} failed:\n{p.stderr[-2000:]}")
    return p


def prepare(bench: Path, scratch: Path) -> list[tuple[str, str, Path, Path]]:
    """[(name, kind, run copy, gt)] for the benchmark folder, reconstructing missing runs into scratch."""
    cases = []
    for name, kind, gt_name, run_name in (("exact geometry", "exact", "gt", "run"),
                                          ("default corruption", "corrupt", "gt-corrupt", "run-corrupt")):
        gt = bench / gt_name
        if not gt.is_dir():
            continue
        run = bench / run_name
        work = scratch / run_name
        if (run / "scene.stl").is_file():
            work.mkdir(parents=True)
            for f in RUN_FILES:
                if (run / f).is_file():
                    shutil.copy2(run / f, work / f)
        else:
            print(f"{name}: reconstructing {gt} (no {run})", flush=True)
            gvhc("reconstruct", str(work), "--inputs", str(gt), "--gaps", "1,2,4,8,16,32", "--no-videos")
        cases.append((name, kind, work, bench / "gt"))  # the truth is the uncorrupted folder's
    if not cases:
        raise SystemExit(f"{bench}: no gt/ or gt-corrupt/ benchmark folder")
    return cases


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bench", type=Path, help="folder with gt/, gt-corrupt/ (and run/, run-corrupt/)")
    ap.add_argument("--json", type=Path, help="write all figures here")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_motion_") as tmp:
        scratch = Path(tmp)
        bench = a.bench
        if bench is None:
            bench = scratch / "bench"
            print("making a small benchmark: gvhc synth --frames 48 --width 640 --height 360 --corrupt default",
                  flush=True)
            gvhc("synth", "--out", str(bench / "gt"), "--frames", "48", "--width", "640", "--height", "360",
                 "--corrupt", "default")
        results = {}
        for name, kind, run, gt in prepare(bench, scratch / "runs"):
            t0 = time.perf_counter()
            gvhc("estimate-motion", str(run))
            total = time.perf_counter() - t0
            out = run / "eval.json"
            gvhc("eval", "motion", str(run), "--gt", str(gt), "--json", str(out))
            r = json.loads(out.read_text())
            meta = json.loads((run / "estimate_motion.json").read_text())
            r.update(fit_ms_median=meta["fit_ms_median"], fit_cpu_ms_median=meta["fit_cpu_ms_median"],
                     fit_ms_first=meta["fit_ms_first"], estimate_total_s=total,
                     work_ms_per_frame=meta["work_ms_per_frame"])
            results[name] = r
            print(f"\n{name} ({r['frames']} frames, {r['frames_trusted']} trusted, world scale "
                  f"{r['world_scale']:.4f})")
            print(f"  fit per frame: median {r['fit_ms_median']:.0f} ms wall, {r['fit_cpu_ms_median']:.0f} ms CPU "
                  f"(goal < 100); frame 0 {r['fit_ms_first']:.0f} ms")
            print(f"  all of it after reading the inputs (model, extraction, fits, scale, bridging): "
                  f"{r['work_ms_per_frame']:.0f} ms per frame; estimate-motion + reference, reading included: "
                  f"{total:.1f} s")
            goals = {k: (b, op) for k, b, op in GOALS[kind]}
            for key in ("joint_mae_deg", "root_pos_err_m", "root_rot_err_deg", "contact_f1", "foot_penetration_max_m",
                        "foot_penetration_mesh_max_m", "foot_hover_contact_mesh_max_m", "motion_joint_mae_deg",
                        "motion_root_pos_err_m"):
                line = f"  {key:30s} {r[key]:.4g}"
                if key in goals:
                    b, op = goals[key]
                    ok = r[key] < b if op == "<" else r[key] > b
                    line += f"   goal {op} {b:g}: {'met' if ok else 'NOT met'}"
                print(line, flush=True)
        if a.json:
            a.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
