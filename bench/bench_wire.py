"""Cost of the G1 wire format on the hot path.

    .venv/bin/python bench/bench_wire.py [--iters 5000]

Prints p50 / p99 in microseconds of each direction through the codecs (``LowCmdCodec``, ``LowStateCodec``:
records <-> CDR bytes with the CRC, what the G1 bridge and the virtual G1 run per tick) beside the object
path they replace (the typed constructors, ``crc_ok`` and the IDL types' ``serialize`` / ``deserialize``),
then the pieces: the CRC alone, the fast and the generic (de)serialisers, and a plain pure-Python bit-loop
CRC (what public SDK code does). Prints figures; not a test.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench.timing import timeit  # noqa: E402

from gvhc.bridges import unitree_hg as hg
from gvhc.bridges.crc import crc32_words
from gvhc.runtime.records import JointCommand, RobotState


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


def _pct(t: np.ndarray) -> tuple[float, float]:
    return float(np.percentile(t, 50)), float(np.percentile(t, 99))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--iters", type=int, default=5000)
    args = ap.parse_args()
    it = args.iters
    n = 29
    rng = np.random.default_rng(0)
    cmds = [JointCommand.from_packed(rng.standard_normal((5, n))) for _ in range(16)]  # as the loop's buffer
    enabled = np.ones(n, dtype=bool)
    state = RobotState(t=0.0, tick=0, q=rng.standard_normal(n), dq=rng.standard_normal(n),
                       tau_est=rng.standard_normal(n), quat_wxyz=np.array([1.0, 0, 0, 0]), gyro=rng.standard_normal(3),
                       acc=rng.standard_normal(3), remote=rng.bytes(40), motor_temp=np.full(n, 40.0),
                       motor_fault=np.zeros(n, np.int64))  # fmt: skip
    lowstate = hg.make_lowstate(state, mode_machine=5, tick=1)
    lowstate_cdr = lowstate.serialize()
    lowcmd = hg.make_lowcmd(cmds[0], mode_machine=5)
    lowcmd_cdr = lowcmd.serialize()
    cmd_body = hg.lowcmd_bytes(lowcmd)[:-4]
    state_body = hg.lowstate_bytes(lowstate)[:-4]
    cmd_codec, state_codec = hg.LowCmdCodec(n, enabled=enabled), hg.LowStateCodec(n)  # the mask as G1Bridge's
    state_out, cmd_out = state_codec.new_state(), JointCommand.zero_torque(n)
    k = iter(range(1 << 62))

    def cmd_objects() -> bytes:
        return hg.make_lowcmd(cmds[next(k) & 15], mode_machine=5, enabled=enabled).serialize()

    def state_objects() -> RobotState | None:
        msg = hg.LowState_.deserialize(lowstate_cdr)
        return hg.lowstate_to_state(msg, n, 0.0) if hg.crc_ok(msg) else None

    def cmd_decode_objects() -> JointCommand | None:
        msg = hg.LowCmd_.deserialize(lowcmd_cdr)
        return hg.lowcmd_to_command(msg, n) if hg.crc_ok(msg) else None

    paths = [  # (what, codec, object path)
        ("JointCommand -> LowCmd_ CDR bytes with CRC",
         timeit(lambda: cmd_codec.encode(cmds[next(k) & 15], mode_machine=5), it),
         timeit(cmd_objects, it)),
        ("LowState_ CDR bytes -> RobotState, CRC checked",
         timeit(lambda: state_codec.decode_into(lowstate_cdr, state_out, 0.0), it),
         timeit(state_objects, it)),
        ("RobotState -> LowState_ CDR bytes with CRC",
         timeit(lambda: state_codec.encode(state, mode_machine=5, tick=1), it),
         timeit(lambda: hg.make_lowstate(state, mode_machine=5, tick=1).serialize(), it)),
        ("LowCmd_ CDR bytes -> JointCommand, CRC checked",
         timeit(lambda: cmd_codec.decode_into(lowcmd_cdr, cmd_out), it),
         timeit(cmd_decode_objects, it)),
    ]  # fmt: skip
    print("the codecs (records <-> bytes, what the G1 bridge and the virtual G1 run) against the object path:")
    for name, new, old in paths:
        (a50, a99), (b50, b99) = _pct(new), _pct(old)
        print(f"  {name:<47} p50 {a50:6.1f} us, p99 {a99:6.1f} us   (object path: p50 {b50:6.1f} us, "
              f"p99 {b99:6.1f} us; {b50 / a50:4.1f}x)")

    rows: list[tuple[str, np.ndarray]] = [
        ("CRC alone, LowCmd_ (250 words)", timeit(lambda: crc32_words(cmd_body), it)),
        ("CRC alone, LowState_ (522 words)", timeit(lambda: crc32_words(state_body), it)),
        ("JointCommand -> LowCmd_ + crc (make_lowcmd)", timeit(lambda: hg.make_lowcmd(cmds[next(k) & 15], mode_machine=5), it)),
        ("crc_ok(LowState_) (pack from object + CRC)", timeit(lambda: hg.crc_ok(lowstate), it)),
        ("LowState_ -> RobotState (lowstate_to_state)", timeit(lambda: hg.lowstate_to_state(lowstate, n, 0.0), it)),
        ("CDR bytes -> LowState_ (fast deserialize)", timeit(lambda: hg.LowState_.deserialize(lowstate_cdr), it)),
        ("RobotState -> LowState_ + crc (make_lowstate)", timeit(lambda: hg.make_lowstate(state, mode_machine=5, tick=1), it)),
        ("LowCmd_ -> CDR bytes (fast serialize)", timeit(lambda: lowcmd.serialize(), it)),
        ("LowCmd_ -> CDR bytes (cyclonedds generic)", timeit(lambda: hg.LowCmd_.__idl__.serialize(lowcmd), max(50, it // 20))),
        ("CDR bytes -> LowState_ (cyclonedds generic)", timeit(lambda: hg.LowState_.__idl__.deserialize(lowstate_cdr), max(50, it // 20))),
    ]  # fmt: skip
    slow = timeit(lambda: bitloop_crc(cmd_body), max(20, it // 100))
    rows.append(("pure-Python bit-loop CRC, LowCmd_", slow))

    print(f"\n{'pieces':<48} {'p50 us':>9} {'p99 us':>9}")
    for name, t in rows:
        print(f"{name:<48} {np.percentile(t, 50):9.2f} {np.percentile(t, 99):9.2f}")
    fast = np.percentile(rows[0][1], 50)
    print(f"bit-loop CRC / fast CRC (p50): {np.percentile(slow, 50) / fast:.0f}x")
    enc = np.percentile(paths[0][1], 50)
    print(f"goal: JointCommand -> LowCmd_ bytes with CRC p50 < 20 us -> {'met' if enc < 20 else 'NOT met'} ({enc:.1f} us)")


if __name__ == "__main__":
    main()
