"""`make bench`: every benchmark, one after the other, figures printed (medians and percentiles).

The machine is noisy (a shared 2-core VM): compare ratios within one run, not absolute numbers across runs.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BENCHES = [
    ("runtime: tick compute, ONNX, lockstep speed vs a bare loop, start-up, memory", ["bench/bench_runtime.py"]),
    ("real time: 500 Hz quiet and beside two CPU hogs (MuJoCo wall clock, DDS, Zenoh)", ["bench/bench_realtime.py"]),
    ("safety: full check set per tick", ["bench/bench_safety.py"]),
    ("safety: OSQP filter", ["bench/bench_osqp.py"]),
    ("safety: Pinocchio model", ["bench/bench_pin.py"]),
    ("log: MCAP writer", ["bench/bench_log.py"]),
    ("replay and report: speed on a 10 s log", ["bench/bench_replay.py"]),
    ("live view: cost to the control loop", ["bench/bench_live_view.py"]),
    ("wire: encode + CRC", ["bench/bench_wire.py"]),
    ("wire: round trips and 60 s against the virtual G1", ["bench/bench_roundtrip.py"]),
    ("CAN: MIT-mode codec and virtual bus", ["bench/bench_can.py"]),
    ("check: 100 scenarios of 10 s on every core", ["bench/bench_check.py"]),
    ("motion: pose fit per frame and reference accuracy (a small synthetic benchmark)", ["bench/bench_motion.py"]),
    ("training: tracking-environment steps per second (the CPU training run: make bench-train)",
     ["bench/bench_train.py", "--speed-only"]),
]


def main() -> int:
    failed = []
    for title, args in BENCHES:
        print(f"\n### {title}", flush=True)
        rc = subprocess.run([sys.executable, *args], cwd=ROOT).returncode
        if rc != 0:
            failed.append(title)
    if failed:
        print(f"\nbenchmarks that failed: {', '.join(failed)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
