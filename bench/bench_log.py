"""Cost of logging a tick: ``McapLogWriter.append`` in the loop's thread, and the writer child's pace.

    .venv/bin/python bench/bench_log.py [--ticks 20000] [--rate-hz 500] [--out DIR]

Two runs of the same ticks (G1 sizes, full-precision random floats = the child's worst case, policy
every 10th tick, ground truth on):
  * burst: append as fast as possible (lockstep simulation). Once the shared ring is full the loop
    waits for the child, so wall time until close() = the child's pace: that gives messages/s.
  * paced: append at --rate-hz with sleeps between ticks, as on the robot: the p50/p99 here are the
    hot-path cost the control loop sees.
Prints figures; not a test.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from gvhc_runtime.log_writer import McapLogWriter
from gvhc_runtime.records import BasePose, JointCommand, Mode, RobotState

N_MOTOR, N_OBS, N_ACTION = 29, 47, 12
POOL = 64  # distinct random ticks, cycled: generating data must not be part of the timing


Tick = tuple[RobotState, JointCommand, np.ndarray, np.ndarray, BasePose]


def _pool(rng: np.random.Generator) -> list[Tick]:
    def r(n: int) -> np.ndarray:
        return rng.standard_normal(n)

    out = []
    for _ in range(POOL):
        st = RobotState(
            t=0.0, tick=0, q=r(N_MOTOR), dq=r(N_MOTOR), tau_est=r(N_MOTOR), quat_wxyz=r(4), gyro=r(3),
            acc=r(3), remote=rng.bytes(40), motor_temp=rng.uniform(20, 60, N_MOTOR),
            motor_fault=np.zeros(N_MOTOR, np.int64),
        )  # fmt: skip
        cmd = JointCommand(r(N_MOTOR), r(N_MOTOR), r(N_MOTOR), r(N_MOTOR), r(N_MOTOR))
        out.append((st, cmd, r(N_OBS), r(N_ACTION), BasePose(r(3), r(4), r(3))))
    return out


def run(path: Path, ticks: int, rate_hz: float | None) -> dict[str, float]:
    pool = _pool(np.random.default_rng(0))
    lat = np.empty(ticks, dtype=np.int64)
    dt = 1.0 / rate_hz if rate_hz else 0.0
    t_open = time.perf_counter()
    w = McapLogWriter(path, n_motor=N_MOTOR, n_obs=N_OBS, n_action=N_ACTION, metadata={"run_args": "{}"})
    open_s = time.perf_counter() - t_open
    start = time.perf_counter()
    for k in range(ticks):
        st, cmd, obs, action, base = pool[k % POOL]
        st.t, st.tick = k * 0.002, k
        policy = k % 10 == 0
        a = time.perf_counter_ns()
        w.append(st, cmd, Mode.RUN, lateness_s=1e-5, compute_s=2e-4, overrun=False, safety_level=0,
                 obs=obs if policy else None, action=action if policy else None, base=base)  # fmt: skip
        lat[k] = time.perf_counter_ns() - a
        if dt:
            time.sleep(max(0.0, start + (k + 1) * dt - time.perf_counter()))
    loop_s = time.perf_counter() - start
    w.close({"ticks": ticks})
    total_s = time.perf_counter() - start
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    messages = summary.statistics.message_count
    early = lat[: min(ticks, 3000)]  # the ring (3200 ticks) cannot have filled yet: no waits in here
    return {
        "early_p50_us": float(np.percentile(early, 50)) / 1e3,
        "early_p99_us": float(np.percentile(early, 99)) / 1e3,
        "open_ms": open_s * 1e3,
        "p50_us": float(np.percentile(lat, 50)) / 1e3,
        "p99_us": float(np.percentile(lat, 99)) / 1e3,
        "max_us": float(lat.max()) / 1e3,
        "loop_s": loop_s,
        "total_s": total_s,
        "messages": messages,
        "msgs_per_s": messages / total_s,
        "ticks_per_s": ticks / total_s,
        "mb": path.stat().st_size / 1e6,
    }


def baseline(ticks: int, rate_hz: float) -> tuple[float, float]:
    """p50/p99 [us] of one bare np.concatenate of the same arrays, paced like the paced run: what the
    machine charges for any numpy call right after a sleep (cold caches), for comparison."""
    pool = _pool(np.random.default_rng(0))
    out = np.empty(N_MOTOR * 10 + N_OBS + N_ACTION + 20)
    lat = np.empty(ticks, dtype=np.int64)
    start = time.perf_counter()
    for k in range(ticks):
        st, cmd, obs, action, base = pool[k % POOL]
        a = time.perf_counter_ns()
        parts = (st.q, st.dq, st.tau_est, st.quat_wxyz, st.gyro, st.acc, st.motor_temp, st.motor_fault,
                 cmd.q, cmd.dq, cmd.tau, cmd.kp, cmd.kd, obs, action, base.pos_w, base.quat_wxyz,
                 base.lin_vel_b)  # fmt: skip
        np.concatenate(parts, out=out)
        lat[k] = time.perf_counter_ns() - a
        time.sleep(max(0.0, start + (k + 1) / rate_hz - time.perf_counter()))
    return float(np.percentile(lat, 50)) / 1e3, float(np.percentile(lat, 99)) / 1e3


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ticks", type=int, default=20000)
    p.add_argument("--rate-hz", type=float, default=500.0, help="pace of the paced run")
    p.add_argument("--paced-ticks", type=int, default=0, help="ticks of the paced run (default: 5 s worth)")
    p.add_argument("--out", type=Path, default=None, help="directory for the .mcap files (default: temp)")
    a = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = a.out or Path(tmp)
        burst = run(out / "burst.mcap", a.ticks, None)
        paced_ticks = a.paced_ticks or int(5 * a.rate_hz)
        paced = run(out / "paced.mcap", paced_ticks, a.rate_hz)
    base50, base99 = baseline(paced_ticks, a.rate_hz)
    print(f"burst, {a.ticks} ticks as fast as possible (lockstep simulation):")
    print(f"  append    p50 {burst['p50_us']:.1f} us  p99 {burst['p99_us']:.1f} us  "
          f"max {burst['max_us']:.0f} us  (p99/max include waits for the child once the ring is full)")
    print(f"  append    first 3000 ticks (ring not yet full): p50 {burst['early_p50_us']:.1f} us  "
          f"p99 {burst['early_p99_us']:.1f} us")  # fmt: skip
    print(f"  loop {burst['loop_s']:.2f} s, until close() returned {burst['total_s']:.2f} s, writer start "
          f"{burst['open_ms']:.1f} ms")  # fmt: skip
    print(f"  child     {burst['msgs_per_s']:.0f} messages/s = {burst['ticks_per_s']:.0f} ticks/s "
          f"({burst['messages']} messages, {burst['mb']:.1f} MB zstd)")  # fmt: skip
    print(f"paced, {paced_ticks} ticks at {a.rate_hz:.0f} Hz (robot):")
    print(f"  append    p50 {paced['p50_us']:.1f} us  p99 {paced['p99_us']:.1f} us  "
          f"max {paced['max_us']:.0f} us")
    print(f"  baseline  one bare np.concatenate of the same arrays, same pacing: p50 {base50:.1f} us  "
          f"p99 {base99:.1f} us")  # fmt: skip
    print(f"  close() returned {paced['total_s'] - paced['loop_s']:.3f} s after the last tick")


if __name__ == "__main__":
    main()
