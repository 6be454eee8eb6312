"""Runtime benchmark: tick compute, ONNX inference, lockstep speed against a bare loop, start-up, memory.

Prints figures; asserts nothing. Run: .venv/bin/python bench/bench_runtime.py
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.bare_loop import bare_walk  # noqa: E402
from gvhc.runtime.onnx_policy import OnnxPolicy  # noqa: E402

POLICY = ROOT / "policies" / "unitree_rl_gym_g1.onnx"


def gvhc_run(seconds: float, log: Path | None) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        summary = Path(tmp) / "s.json"
        cmd = [sys.executable, "-m", "gvhc.app.cli", "run", "--policy", str(POLICY), "--command", "vx=0.5",
               "--duration", str(seconds + 2), "--schedule", "stand@0,run@2", "--lockstep", "--no-status",
               "--summary-json", str(summary)]
        if log is not None:
            cmd += ["--log", str(log)]
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True, cwd=ROOT)
        s = json.loads(summary.read_text())
        s["process_wall_s"] = time.perf_counter() - t0
        return s


def pct(a, q) -> float:
    return float(np.percentile(np.asarray(a), q))


def main() -> None:
    print("== runtime (unitree_rl_gym G1 policy, 29 DoF, 500 Hz tick, policy 50 Hz, lockstep MuJoCo) ==")
    pol = OnnxPolicy(POLICY)
    obs = np.random.default_rng(0).normal(0, 0.5, 47).astype(np.float32)
    ts = []
    for _ in range(5000):
        t = time.perf_counter()
        pol.act(obs)
        ts.append(time.perf_counter() - t)
    print(f"ONNX inference (LSTM, one thread): p50 {pct(ts, 50) * 1e6:.1f} us  p99 {pct(ts, 99) * 1e6:.1f} us")

    ratios, runs, bares, logged = [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(3):  # alternated, so a slow spell of the host hits both sides
            b = bare_walk(POLICY, 22.0)
            r = gvhc_run(20.0, None)
            bares.append(b)
            runs.append(r)
            ratios.append(b["real_time_factor"] / r["real_time_factor"])
            logged.append(b["real_time_factor"] / gvhc_run(20.0, Path(tmp) / f"run{i}.mcap")["real_time_factor"])
    med = lambda key: statistics.median(r[key] for r in runs)  # noqa: E731
    print(f"tick compute, policy ticks:     p50 {med('policy_tick_compute_us_p50'):.1f} us  "
          f"p99 {med('policy_tick_compute_us_p99'):.1f} us   (goal p99 < 300)")
    print(f"tick compute, non-policy ticks: p50 {med('nonpolicy_tick_compute_us_p50'):.1f} us  "
          f"p99 {med('nonpolicy_tick_compute_us_p99'):.1f} us   (goal p99 < 100)")
    print(f"lockstep real-time factor: gvhc run (smooth+check, no log) {med('real_time_factor'):.1f}x, "
          f"bare loop {statistics.median(b['real_time_factor'] for b in bares):.1f}x; "
          f"slowdown median {statistics.median(ratios):.2f}x (runs: {', '.join(f'{x:.2f}' for x in ratios)}; goal <= 1.5); "
          f"with the log {statistics.median(logged):.2f}x")
    print(f"start-up, process start to first tick: {med('startup_s'):.2f} s (goal < 3)")
    print(f"peak resident memory of gvhc run: {med('rss_peak_mb'):.0f} MB (goal < 400); "
          f"torch/open3d imported: {runs[0]['heavy_modules_loaded'] or 'no'}")


if __name__ == "__main__":
    main()
