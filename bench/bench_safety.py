"""Cost of the full safety check set per tick (29 DoF): check_state + filter with the model rules.

    .venv/bin/python bench/bench_safety.py [--iters 5000]

A recorded walking run (lockstep MuJoCo, the unitree_rl_gym policy) gives realistic state/command pairs;
each is then pushed through a fresh SafetyLayer in a tight loop. Prints p50/p99 in microseconds.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gvhc.runtime.records import Mode  # noqa: E402
from gvhc.deploy.wiring import RunOptions, build_run  # noqa: E402


class _Keep:
    def __init__(self) -> None:
        self.pairs = []

    def append(self, state, cmd, mode, **kw):
        self.pairs.append((state.copy(), cmd.copy(), Mode(mode)))  # both are the loop's reused buffers

    def event(self, *a):
        pass


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--iters", type=int, default=5000)
    a = ap.parse_args()
    keep = _Keep()
    run = build_run(RunOptions(policy=ROOT / "policies" / "unitree_rl_gym_g1.onnx", command=(0.5, 0, 0),
                               schedule="stand@0,run@2"), log=keep)
    run.runtime.run(2.0 + a.iters * 0.002)
    safety = run.runtime.safety
    pairs = [p for p in keep.pairs if p[2] == Mode.RUN][: a.iters]
    stand = [p for p in keep.pairs if p[2] == Mode.STAND]
    for name, sample in (("RUN (walking)", pairs), ("STAND (with balance)", stand)):
        ts = []
        for state, cmd, mode in sample:
            t = time.perf_counter()
            safety.check_timing(True, False)
            safety.check_state(state)
            safety.filter(state, cmd, mode)
            ts.append(time.perf_counter() - t)
        x = np.array(ts) * 1e6
        print(f"safety checks per tick, {name}: p50 {np.percentile(x, 50):.1f} us  p99 {np.percentile(x, 99):.1f} us "
              f"(goal p99 < 150; {len(x)} ticks)")


if __name__ == "__main__":
    main()
