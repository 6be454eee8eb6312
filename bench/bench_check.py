"""gvhc check throughput: 100 random-combination scenarios of 10 s each, on every core (goal: < 5 minutes).

Each scenario is a full lockstep run through the runtime (build, 2 s STAND, 8 s of the unitree_rl_gym
policy, every factor perturbed as drawn). Prints figures; asserts nothing.
Run: .venv/bin/python bench/bench_check.py [--scenarios 100] [--duration 10] [--workers N]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gvhc.robustness.executor import ProcessExecutor  # noqa: E402
from gvhc.robustness.run_scenario import load_spec  # noqa: E402
from gvhc.robustness.scenarios import random_scenarios  # noqa: E402

POLICY = ROOT / "policies" / "unitree_rl_gym_g1.onnx"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenarios", type=int, default=100)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    spec = load_spec("g1_29dof", POLICY, None, None)
    scs = random_scenarios(a.scenarios, a.seed, a.duration, with_scene=False)
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    ex = ProcessExecutor(spec, a.workers)
    try:
        res = ex.run(scs)
    finally:
        ex.close()
    wall = time.perf_counter() - t0
    per = [r.wall_s for r in res]
    cpu = [r.cpu_s for r in res]
    sim = sum(r.sim_s for r in res)
    print(f"check: {len(res)} scenarios x {a.duration:g} s on {ex.workers} processes: wall {wall:.1f} s "
          f"(goal < 300 s), {60 * len(res) / wall:.1f} scenarios/min, {sim / wall:.1f}x real time overall")
    print(f"check: per scenario (build + run, in its worker) median {statistics.median(per):.2f} s, "
          f"p90 {sorted(per)[int(0.9 * (len(per) - 1))]:.2f} s, max {max(per):.2f} s")
    print(f"check: CPU per scenario median {statistics.median(cpu):.2f} s; all {len(res)} on {ex.workers} idle cores "
          f"would take {sum(cpu) / ex.workers:.0f} s plus the pool's start")
    print(f"check: {sum(r.survived for r in res)}/{len(res)} survived; load average at start {load0:.1f}, at the end "
          f"{os.getloadavg()[0]:.1f} (other processes share these cores)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
