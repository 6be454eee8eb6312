"""Cost of logging a tick: ``McapLogWriter.append`` in the loop's thread, the writer child's pace,
the file size and the reader's speed.

    .venv/bin/python bench/bench_log.py [--ticks 50000] [--rate-hz 500] [--pool 4096] [--out DIR]

Two runs of the same ticks (G1 sizes, policy every 10th tick, ground truth, motor temperatures and
faults on). The ticks cycle through --pool distinct ones of full-precision random floats: with the
default 4096 (more than one MCAP chunk of 0.5 s holds) zstd finds no repeats, the child's worst case
and the largest file; real joint data compresses better.
  * burst: append as fast as possible (lockstep simulation). Once the shared ring is full the loop
    waits for the child, so wall time until close() = the child's pace: that gives ticks/s. Then
    ``read_log`` reads the file back.
  * paced: append at --rate-hz with sleeps between ticks, as on the robot: the p50/p99 here are the
    hot-path cost the control loop sees (64 distinct ticks: their arrays stay in cache).
Prints figures; not a test.
"""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from gvhc.runtime.log_reader import read_log
from gvhc.runtime.log_writer import McapLogWriter
from gvhc.runtime.records import BasePose, JointCommand, Mode, RobotState

N_MOTOR, N_OBS, N_ACTION = 29, 47, 12
PACED_POOL = 64  # the paced run's ticks stay in cache, as a state the bridge has just written does


Tick = tuple[RobotState, JointCommand, np.ndarray, np.ndarray, BasePose]


def _pool(rng: np.random.Generator, size: int) -> list[Tick]:
    """size distinct random ticks, cycled: generating data must not be part of the timing."""

    def r(n: int) -> np.ndarray:
        return rng.standard_normal(n)

    out = []
    for _ in range(size):
        st = RobotState(
            t=0.0, tick=0, q=r(N_MOTOR), dq=r(N_MOTOR), tau_est=r(N_MOTOR), quat_wxyz=r(4), gyro=r(3),
            acc=r(3), remote=rng.bytes(40), motor_temp=rng.uniform(20, 60, N_MOTOR),
            motor_fault=np.zeros(N_MOTOR, np.int64),
        )  # fmt: skip
        cmd = JointCommand(r(N_MOTOR), r(N_MOTOR), r(N_MOTOR), r(N_MOTOR), r(N_MOTOR))
        out.append((st, cmd, r(N_OBS), r(N_ACTION), BasePose(r(3), r(4), r(3))))
    return out


def run(path: Path, ticks: int, rate_hz: float | None, pool_size: int) -> dict[str, float]:
    pool = _pool(np.random.default_rng(0), pool_size)
    lat = np.empty(ticks, dtype=np.int64)
    dt = 1.0 / rate_hz if rate_hz else 0.0
    cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t_open = time.perf_counter()
    w = McapLogWriter(path, n_motor=N_MOTOR, n_obs=N_OBS, n_action=N_ACTION, metadata={"run_args": "{}"})
    open_s = time.perf_counter() - t_open
    start = time.perf_counter()
    for k in range(ticks):
        st, cmd, obs, action, base = pool[k % pool_size]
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
    cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)  # close() has reaped the writer child
    child_cpu_s = cpu1.ru_utime - cpu0.ru_utime + cpu1.ru_stime - cpu0.ru_stime
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    messages = summary.statistics.message_count
    early = lat[: min(ticks, 3000)]  # the ring (3200 ticks) cannot have filled yet: no waits in here
    # In a burst the loop fills the ring while the child is still starting (imports, ~0.1 s) and then
    # waits for it once: without that wait the figure is the child's steady pace.
    startup_s = float(lat[: min(ticks, 4000)].max()) / 1e9 if not rate_hz else 0.0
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
        "steady_ticks_per_s": ticks / (total_s - startup_s),
        "child_cpu_us": child_cpu_s / ticks * 1e6,
        "mb": path.stat().st_size / 1e6,
    }


def baseline(ticks: int, rate_hz: float, pool_size: int) -> tuple[float, float]:
    """p50/p99 [us] of one bare np.concatenate of the same arrays, paced like the paced run: what the
    machine charges for any numpy call right after a sleep (cold caches), for comparison."""
    pool = _pool(np.random.default_rng(0), pool_size)
    out = np.empty(N_MOTOR * 10 + N_OBS + N_ACTION + 20)
    lat = np.empty(ticks, dtype=np.int64)
    start = time.perf_counter()
    for k in range(ticks):
        st, cmd, obs, action, base = pool[k % pool_size]
        a = time.perf_counter_ns()
        parts = (st.q, st.dq, st.tau_est, st.quat_wxyz, st.gyro, st.acc, st.motor_temp, st.motor_fault,
                 cmd.q, cmd.dq, cmd.tau, cmd.kp, cmd.kd, obs, action, base.pos_w, base.quat_wxyz,
                 base.lin_vel_b)  # fmt: skip
        np.concatenate(parts, out=out)
        lat[k] = time.perf_counter_ns() - a
        time.sleep(max(0.0, start + (k + 1) / rate_hz - time.perf_counter()))
    return float(np.percentile(lat, 50)) / 1e3, float(np.percentile(lat, 99)) / 1e3


def encoder_cost(slots: int = 40, slot_rows: int = 100) -> tuple[float, float]:
    """(hand, protobuf runtime) encode time [us per tick] of the per-tick channels (/state, /command,
    /timing, /policy, /ground_truth) of slots of G1 rows with every optional input present: the writer
    child's hand encoder against message classes built from the same schema (``proto_schema``), filled
    and serialised one message at a time. Both outputs are checked to decode to the same values."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    from gvhc.runtime.log_schema import F_BASE, F_FAULT, F_POLICY, F_TEMP, PROTO_CHANNELS, Layout, proto_schema
    from gvhc.runtime.log_child import _Encoder

    layout = Layout(N_MOTOR, N_OBS, N_ACTION)
    cols = layout.cols
    rng = np.random.default_rng(1)
    rows = rng.standard_normal((slot_rows, layout.width))
    rows[:, cols["flags"]] = F_POLICY | F_BASE | F_TEMP | F_FAULT
    rows[:, cols["overrun"]] = 0.0
    rows[:, cols["motor_fault"]] = 0.0
    rows[:, cols["tick"]] = np.arange(slot_rows)[:, None]
    topics = ("/state", "/command", "/timing", "/policy", "/ground_truth")
    pool = descriptor_pool.DescriptorPool()
    classes = {}
    for topic in topics:
        name, fds = proto_schema(topic)
        for fdp in descriptor_pb2.FileDescriptorSet.FromString(fds).file:
            pool.Add(fdp)
        classes[topic] = message_factory.GetMessageClass(pool.FindMessageTypeByName(name))
    enc = _Encoder(layout)
    flags = rows[:, cols["flags"].start].astype(np.int64)

    def hand() -> dict[str, list]:
        ext = enc.ext(rows, flags)
        return {topic: enc.fixed(topic, ext, flags) for topic in topics}

    def runtime() -> dict[str, list]:
        out: dict[str, list] = {topic: [] for topic in topics}
        for row, fl in zip(rows, flags.tolist()):
            for topic in topics:
                msg = classes[topic]()
                for f in PROTO_CHANNELS[topic][1]:
                    if not f.column or (f.flag and not fl & f.flag):
                        continue
                    v = row[cols[f.column]]
                    if f.type == "bytes":
                        setattr(msg, f.name, v.tobytes())
                    elif f.repeated:
                        getattr(msg, f.name).extend(v.astype(np.int64).tolist() if f.type == "sfixed64" else v.tolist())
                    else:
                        setattr(msg, f.name, bool(v[0]) if f.type == "bool" else float(v[0]))
                out[topic].append(msg.SerializeToString())
        return out

    a, b = hand(), runtime()
    for topic in topics:  # the same message, field by field (the hand bytes lack only the tick varint)
        mine, theirs = classes[topic].FromString(a[topic][0]), classes[topic].FromString(b[topic][0])
        assert mine == theirs, topic
    times = {}
    for label, fn in (("hand", hand), ("runtime", runtime)):
        t0 = time.perf_counter()
        for _ in range(slots):
            fn()
        times[label] = (time.perf_counter() - t0) / (slots * slot_rows) * 1e6
    return times["hand"], times["runtime"]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ticks", type=int, default=50000)
    p.add_argument("--rate-hz", type=float, default=500.0, help="pace of the paced run")
    p.add_argument("--paced-ticks", type=int, default=0, help="ticks of the paced run (default: 5 s worth)")
    p.add_argument("--pool", type=int, default=4096, help="distinct ticks cycled (4096: none twice a chunk)")
    p.add_argument("--out", type=Path, default=None, help="directory for the .mcap files (default: temp)")
    a = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = a.out or Path(tmp)
        burst = run(out / "burst.mcap", a.ticks, None, a.pool)
        t0 = time.perf_counter()
        n_read = len(read_log(out / "burst.mcap").state["tick"])
        read_s = time.perf_counter() - t0
        assert n_read == a.ticks, n_read
        paced_ticks = a.paced_ticks or int(5 * a.rate_hz)
        paced = run(out / "paced.mcap", paced_ticks, a.rate_hz, PACED_POOL)
    base50, base99 = baseline(paced_ticks, a.rate_hz, PACED_POOL)
    print(f"burst, {a.ticks} ticks as fast as possible (lockstep simulation):")
    print(f"  append    p50 {burst['p50_us']:.1f} us  p99 {burst['p99_us']:.1f} us  "
          f"max {burst['max_us']:.0f} us  (p99/max include waits for the child once the ring is full)")
    print(f"  append    first 3000 ticks (ring not yet full): p50 {burst['early_p50_us']:.1f} us  "
          f"p99 {burst['early_p99_us']:.1f} us")  # fmt: skip
    print(f"  loop {burst['loop_s']:.2f} s, until close() returned {burst['total_s']:.2f} s, writer start "
          f"{burst['open_ms']:.1f} ms")  # fmt: skip
    print(f"  child     {burst['ticks_per_s']:.0f} ticks/s = {burst['msgs_per_s']:.0f} messages/s "
          f"({burst['messages']} messages, {burst['mb']:.1f} MB zstd = "
          f"{burst['mb'] * 1e6 / a.ticks:.0f} bytes/tick); {burst['steady_ticks_per_s']:.0f} ticks/s "
          "without its start-up")  # fmt: skip
    print(f"  child CPU {burst['child_cpu_us']:.1f} us/tick (user + system, start-up included; what it costs "
          "when the machine is busy with other work)")  # fmt: skip
    print(f"  read_log  {read_s:.2f} s = {a.ticks / read_s:.0f} ticks/s")
    print(f"paced, {paced_ticks} ticks at {a.rate_hz:.0f} Hz (robot):")
    print(f"  append    p50 {paced['p50_us']:.1f} us  p99 {paced['p99_us']:.1f} us  "
          f"max {paced['max_us']:.0f} us")
    print(f"  baseline  one bare np.concatenate of the same arrays, same pacing: p50 {base50:.1f} us  "
          f"p99 {base99:.1f} us")  # fmt: skip
    print(f"  close() returned {paced['total_s'] - paced['loop_s']:.3f} s after the last tick")
    hand_us, runtime_us = encoder_cost()
    print(f"protobuf encoding in the writer child, per tick (5 channels, G1 sizes): hand encoder {hand_us:.1f} us, "
          f"the protobuf runtime (message classes of the same schema) {runtime_us:.1f} us: "
          f"{runtime_us / hand_us:.0f}x; the same messages either way")


if __name__ == "__main__":
    main()
