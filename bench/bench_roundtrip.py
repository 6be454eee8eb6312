"""Command-to-state round trip over DDS and Zenoh on loopback, two processes; and the runtime's tick
lateness against the virtual G1 for 60 s.

    .venv/bin/python bench/bench_roundtrip.py [--n 2000] [--lateness-s 60]

Round trip: this process publishes a LowCmd_ (with CRC) on rt/lowcmd; an echo process answers each one
with a LowState_ (with CRC) on rt/lowstate; the time from publish to receipt is measured.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def echo(kind: str, arg: str, seconds: float) -> None:
    from bridges.transport import open_transport
    from bridges.unitree_hg import TOPIC_LOWCMD, TOPIC_LOWSTATE, LowCmd_, LowState_, make_lowstate
    from gvhc_runtime.records import RobotState

    tr = open_transport(kind, domain=int(arg) if kind == "dds" else 0, listen=(arg,) if kind == "zenoh" else ())
    sub = tr.subscribe(TOPIC_LOWCMD, LowCmd_)
    pub = tr.publisher(TOPIC_LOWSTATE, LowState_)
    state = RobotState.zeros(29)
    t_end = time.time() + seconds
    tick = 0
    while time.time() < t_end:
        msg = sub.take()
        if msg is None:
            time.sleep(0.00005)  # poll, but leave the CPU to the transport's own threads (2 cores)
            continue
        tick += 1
        pub(make_lowstate(state, mode_machine=5, tick=tick))
    tr.close()


def round_trip(kind: str, n: int) -> np.ndarray:
    from bridges.transport import open_transport
    from bridges.unitree_hg import TOPIC_LOWCMD, TOPIC_LOWSTATE, LowCmd_, LowState_, make_lowcmd
    from gvhc_runtime.records import JointCommand

    with __import__("socket").socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    arg = str(60 + os.getpid() % 100) if kind == "dds" else f"tcp/127.0.0.1:{port}"
    child = subprocess.Popen([sys.executable, __file__, "--echo", kind, arg, str(n * 0.01 + 15)], cwd=ROOT)
    time.sleep(1.5)
    tr = open_transport(kind, domain=int(arg) if kind == "dds" else 0, connect=(arg,) if kind == "zenoh" else ())
    pub = tr.publisher(TOPIC_LOWCMD, LowCmd_)
    sub = tr.subscribe(TOPIC_LOWSTATE, LowState_)
    cmd = make_lowcmd(JointCommand.zero_torque(29), mode_machine=5)
    time.sleep(1.0)
    out = []
    for i in range(n + 50):
        t0 = time.perf_counter()
        pub(cmd)
        while sub.take() is None:
            if time.perf_counter() - t0 > 0.1:
                break
            time.sleep(0.00005)
        dt = time.perf_counter() - t0
        if i >= 50:
            out.append(dt)
        time.sleep(0.002)
    tr.close()
    child.terminate()
    child.wait()
    return np.array(out)


def lateness(seconds: float) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        dom = str(160 + os.getpid() % 50)
        status = Path(tmp) / "vg.json"
        server = subprocess.Popen([sys.executable, "-m", "gvhc_runtime.cli", "sim-server", "--domain", dom,
                                   "--duration", str(seconds + 15), "--status-json", str(status)], cwd=ROOT,
                                  stderr=subprocess.DEVNULL)
        time.sleep(2.0)
        summary = Path(tmp) / "s.json"
        subprocess.run([sys.executable, "-m", "gvhc_runtime.cli", "run", "--bridge", "dds", "--domain", dom, "--arm",
                        "--duration", str(seconds), "--schedule", "stand@0", "--watchdog-ticks", "50",
                        "--summary-json", str(summary), "--no-status"], cwd=ROOT, capture_output=True)
        server.terminate()
        server.wait()
        s = json.loads(summary.read_text())
        vg = json.loads(status.read_text())
    print(f"runtime at 500 Hz against the virtual G1 over DDS, {seconds:.0f} s: lateness p50 {s['lateness_us_p50']:.0f} us, "
          f"p99 {s['lateness_us_p99']:.0f} us, max {s['lateness_us_max'] / 1000:.1f} ms; overruns {s['overruns']} "
          f"({s['skipped_ticks']} ticks skipped); tick compute p50 {s['tick_compute_us_p50']:.0f} us; the virtual G1 "
          f"itself was stalled {vg['stalls']} times ({vg['stalled_s'] * 1000:.0f} ms in all)")


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--echo":
        echo(sys.argv[2], sys.argv[3], float(sys.argv[4]))
        return
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--lateness-s", type=float, default=60.0)
    a = ap.parse_args()
    for kind in ("dds", "zenoh"):
        x = round_trip(kind, a.n) * 1e6
        print(f"command -> state round trip over {kind}, two processes: p50 {np.percentile(x, 50):.0f} us  "
              f"p99 {np.percentile(x, 99):.0f} us  (goal p99 < 300)")
    lateness(a.lateness_s)


if __name__ == "__main__":
    main()
