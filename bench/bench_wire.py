"""Cost of the G1 wire format on the hot path.

    .venv/bin/python bench/bench_wire.py [--iters 5000]

Prints p50 / p99 in microseconds of:
  * JointCommand -> LowCmd_ with its crc set (``make_lowcmd``: what the command writer pays per tick)
  * the CRC alone over a LowCmd_ (1000 bytes) and a LowState_ (2088 bytes)
  * LowState_ -> RobotState (``lowstate_to_state``), and CDR bytes -> LowState_ (the fast deserialize)
  * LowCmd_ -> CDR bytes: the fast ``serialize`` against cyclonedds' generic serializer
  * a plain pure-Python bit-loop CRC (what public SDK code does), with the speed-up ratio
Prints figures; not a test.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench.timing import timeit  # noqa: E402

from bridges import unitree_hg as hg
from bridges.crc import crc32_words
from gvhc_runtime.records import JointCommand, RobotState


def bitloop_crc(data: bytes) -> int:
    crc = 0xFFFFFFFF
    for i in range(0, len(data), 4):
        word = int.from_bytes(data[i : i + 4], "little")
        for bit in range(31, -1, -1):
            fb = (crc >> 31) ^ ((word >> bit) & 1)
            crc = (crc << 1) & 0xFFFFFFFF
            if fb:
                crc ^= 0x04C11DB7
    return crc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--iters", type=int, default=5000)
    args = ap.parse_args()
    n = 29
    rng = np.random.default_rng(0)
    cmds = [JointCommand(*(rng.standard_normal(n) for _ in range(5))) for _ in range(16)]
    state = RobotState(t=0.0, tick=0, q=rng.standard_normal(n), dq=rng.standard_normal(n),
                       tau_est=rng.standard_normal(n), quat_wxyz=np.array([1.0, 0, 0, 0]), gyro=rng.standard_normal(3),
                       acc=rng.standard_normal(3), remote=rng.bytes(40), motor_temp=np.full(n, 40.0),
                       motor_fault=np.zeros(n, np.int64))  # fmt: skip
    lowstate = hg.make_lowstate(state, mode_machine=5, tick=1)
    lowstate_cdr = lowstate.serialize()
    lowcmd = hg.make_lowcmd(cmds[0], mode_machine=5)
    cmd_body = hg.lowcmd_bytes(lowcmd)[:-4]
    state_body = hg.lowstate_bytes(lowstate)[:-4]
    k = iter(range(1 << 62))

    rows: list[tuple[str, np.ndarray]] = [
        ("JointCommand -> LowCmd_ + crc (make_lowcmd)", timeit(lambda: hg.make_lowcmd(cmds[next(k) & 15], mode_machine=5), args.iters)),
        ("CRC alone, LowCmd_ (250 words)", timeit(lambda: crc32_words(cmd_body), args.iters)),
        ("CRC alone, LowState_ (522 words)", timeit(lambda: crc32_words(state_body), args.iters)),
        ("crc_ok(LowState_) (pack from object + CRC)", timeit(lambda: hg.crc_ok(lowstate), args.iters)),
        ("LowState_ -> RobotState (lowstate_to_state)", timeit(lambda: hg.lowstate_to_state(lowstate, n, 0.0), args.iters)),
        ("CDR bytes -> LowState_ (fast deserialize)", timeit(lambda: hg.LowState_.deserialize(lowstate_cdr), args.iters)),
        ("RobotState -> LowState_ + crc (make_lowstate)", timeit(lambda: hg.make_lowstate(state, mode_machine=5, tick=1), args.iters)),
        ("LowCmd_ -> CDR bytes (fast serialize)", timeit(lambda: lowcmd.serialize(), args.iters)),
        ("LowCmd_ -> CDR bytes (cyclonedds generic)", timeit(lambda: hg.LowCmd_.__idl__.serialize(lowcmd), max(50, args.iters // 20))),
        ("CDR bytes -> LowState_ (cyclonedds generic)", timeit(lambda: hg.LowState_.__idl__.deserialize(lowstate_cdr), max(50, args.iters // 20))),
    ]  # fmt: skip
    slow = timeit(lambda: bitloop_crc(cmd_body), max(20, args.iters // 100))
    rows.append(("pure-Python bit-loop CRC, LowCmd_", slow))

    print(f"{'what':<48} {'p50 us':>9} {'p99 us':>9}")
    for name, t in rows:
        print(f"{name:<48} {np.percentile(t, 50):9.2f} {np.percentile(t, 99):9.2f}")
    fast = np.percentile(rows[1][1], 50)
    print(f"bit-loop CRC / fast CRC (p50): {np.percentile(slow, 50) / fast:.0f}x")
    enc = np.percentile(rows[0][1], 50)
    print(f"goal: make_lowcmd p50 < 20 us -> {'met' if enc < 20 else 'NOT met'} ({enc:.1f} us)")


if __name__ == "__main__":
    main()
