"""Real-time benchmark: does the runtime hold 500 Hz with the computer busy?

Runs, each quiet and with two CPU hogs (``while True: pass``, one per core here) beside it, every run with
its default options (real-time scheduling on):

* the in-process MuJoCo bridge on the wall clock (30 s, walking policy);
* ``gvhc sim-server`` + ``gvhc run --bridge dds --arm`` (and ``--bridge zenoh``): 30 s of RUN.

Prints, per run: RUN time, fall, final mode, overruns and skipped ticks (% of the ticks), lateness and tick
compute p50/p99, and the p99 ratio busy/quiet. Asserts nothing. Run: .venv/bin/python bench/bench_realtime.py
[--seconds 30] [--only mujoco,dds,zenoh]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.wire_helpers import POLICY, domain_for, free_port, gvhc, read_status, start_server, stop, \
    transport_args  # noqa: E402  # fmt: skip


@contextlib.contextmanager
def hogs(n: int):
    procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]
    try:
        time.sleep(0.5)
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()


def _runtime(args: list[str], seconds: float, tmp: Path) -> dict:
    summary = tmp / "s.json"
    summary.unlink(missing_ok=True)
    p = gvhc("run", *args, "--policy", str(POLICY), "--command", "vx=0.5", "--duration", str(seconds + 2),
             "--schedule", "stand@0,run@2", "--no-status", "--summary-json", str(summary))
    out, err = p.communicate(timeout=seconds + 120)
    if not summary.exists():
        return {"error": err.strip().splitlines()[-1] if err.strip() else f"exit {p.returncode}"}
    s = json.loads(summary.read_text())
    s["returncode"] = p.returncode
    return s


def run_mujoco(seconds: float, tmp: Path) -> tuple[dict, dict]:
    return _runtime(["--bridge", "mujoco"], seconds, tmp), {}


def run_wire(kind: str, seconds: float, tmp: Path) -> tuple[dict, dict]:
    dom, port = domain_for(f"bench-rt-{kind}-{time.time()}"), free_port()
    status = tmp / f"vg-{kind}.json"
    status.unlink(missing_ok=True)
    server = start_server(kind, dom, port, status, duration=seconds + 60)
    try:
        s = _runtime(["--bridge", kind, *transport_args(kind, dom, port, "client"), "--arm", "--sim-ground-truth"],
                     seconds, tmp)
        vg = read_status(status)
    finally:
        stop(server)
    return s, vg


def line(name: str, s: dict, vg: dict) -> str:
    if "error" in s:
        return f"{name:28s} did not run: {s['error']}"
    ticks = max(s["ticks"] + s["skipped_ticks"], 1)
    vg_txt = f"; virtual G1 stalls {vg.get('stalls')} ({vg.get('stalled_s', 0):.3f} s)" if vg else ""
    return (f"{name:28s} RUN {s['run_time_s']:5.1f} s  fell {str(s['fell']):5s} final {s['final_mode']:5s} "
            f"exit {s['returncode']}  overruns {s['overruns']} ({100 * s['overruns'] / ticks:.2f} %)  skipped "
            f"{s['skipped_ticks']} ({100 * s['skipped_ticks'] / ticks:.2f} %)  lateness p50/p99/max "
            f"{s['lateness_us_p50']:.0f}/{s['lateness_us_p99']:.0f}/{s['lateness_us_max']:.0f} us  tick p50/p99 "
            f"{s['tick_compute_us_p50']:.0f}/{s['tick_compute_us_p99']:.0f} us  [{s['realtime']['line']}]{vg_txt}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--only", default="mujoco,dds,zenoh")
    a = ap.parse_args()
    runs = {"mujoco": lambda t: run_mujoco(a.seconds, t), "dds": lambda t: run_wire("dds", a.seconds, t),
            "zenoh": lambda t: run_wire("zenoh", a.seconds, t)}
    print(f"== real time: {a.seconds:g} s of RUN (walking policy, vx 0.5), default options, quiet and beside two "
          f"CPU hogs ==")
    with tempfile.TemporaryDirectory() as tmp:
        for name in a.only.split(","):
            quiet, vq = runs[name](Path(tmp))
            print(line(f"{name}, quiet", quiet, vq), flush=True)
            with hogs(2):
                busy, vb = runs[name](Path(tmp))
            print(line(f"{name}, two CPU hogs", busy, vb), flush=True)
            if "error" not in quiet and "error" not in busy:
                print(f"{'':28s} tick compute p99 busy/quiet {busy['tick_compute_us_p99'] / quiet['tick_compute_us_p99']:.2f}x, "
                      f"lateness p99 busy/quiet {busy['lateness_us_p99'] / max(quiet['lateness_us_p99'], 1e-3):.2f}x",
                      flush=True)


if __name__ == "__main__":
    main()
