"""Replay and report speed on a real log: a lockstep MuJoCo run of the walking policy, then each replay
mode and the HTML report on it.

    .venv/bin/python bench/bench_replay.py [--seconds 10] [--repeat 3]

Prints medians over --repeat; not a test.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from gvhc.runtime.log_reader import read_log
from gvhc.replay.policy_check import check_policy
from gvhc.replay.report import write_report
from gvhc.replay.run_meta import run_meta
from gvhc.replay.sim_check import check_sim
from gvhc.replay.state_play import play_states

ROOT = Path(__file__).resolve().parents[1]


class _Count:
    frames = 0

    def on_frame(self, f) -> None:
        self.frames += 1

    def on_event(self, ev) -> None:
        pass


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=10.0, help="length of the logged run")
    p.add_argument("--repeat", type=int, default=3)
    a = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        log_path = Path(tmp) / "run.mcap"
        subprocess.run([sys.executable, "-m", "gvhc.app.cli", "run", "--lockstep", "--duration", str(a.seconds),
                        "--policy", str(ROOT / "policies" / "unitree_rl_gym_g1.onnx"), "--command", "vx=0.5",
                        "--schedule", "stand@0,run@2", "--log", str(log_path), "--no-status"],
                       cwd=ROOT, check=True, stdout=subprocess.DEVNULL)
        times: dict[str, list[float]] = {k: [] for k in ("read", "policy", "sim", "state", "report")}
        for _ in range(a.repeat):
            t0 = time.perf_counter()
            log = read_log(log_path)
            times["read"].append(time.perf_counter() - t0)
            meta = run_meta(log, log_path)
            pol = check_policy(log, meta)
            times["policy"].append(pol.replay_s)
            sim = check_sim(log, meta)
            times["sim"].append(sim.replay_s)
            st = play_states(log, _Count(), speed=1e6, rate_hz=None)
            times["state"].append(st.wall_s)
            times["report"].append(write_report(log_path, Path(tmp) / "r.html", Path(tmp) / "r.json").seconds)
        ticks, steps = len(log.state["tick"]), pol.steps
        med = {k: statistics.median(v) for k, v in times.items()}
        size = log_path.stat().st_size / 1e6
        print(f"log: {a.seconds:g} s lockstep run, {ticks} ticks, {steps} policy steps, {size:.1f} MB")
        print(f"  read_log             {med['read']:.3f} s  ({ticks / med['read']:.0f} ticks/s)")
        print(f"  replay --mode policy {med['policy']:.3f} s  ({steps / med['policy']:.0f} steps/s; identical: "
              f"{pol.identical})")
        print(f"  replay --mode sim    {med['sim']:.3f} s  ({ticks / med['sim']:.0f} ticks/s = "
              f"{a.seconds / med['sim']:.1f}x real time; max joint error {sim.max_rad:.2g} rad)")
        print(f"  replay --mode state  {med['state']:.3f} s for every tick as fast as possible "
              f"({ticks / med['state']:.0f} frames/s)")
        print(f"  report (HTML, 8 plots, read included) {med['report']:.2f} s")


if __name__ == "__main__":
    main()
