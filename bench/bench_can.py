"""Cost of the MIT-mode CAN path.

    .venv/bin/python bench/bench_can.py [--iters 20000] [--round-trips 2000]

Prints p50 / p99 in microseconds of:
  * encode_command / decode_command / encode_reply / decode_reply (one frame each)
  * CanBridge.write for the bench rig's two motors (encode + two virtual-bus sends), CanBridge.read idle
  * a command -> reply round trip over python-can's virtual bus: CanBridge.write to one simulated motor
    (bridges/can_sim_motor.py, its own thread), until CanBridge.read returns the reply's state; polled
    with sleep(0) between reads, and busy-polled (which shows the GIL switch-interval penalty)
Prints figures; not a test.
"""

from __future__ import annotations

import argparse
import sys
import os
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from bench.timing import timeit  # noqa: E402

from gvhc.bridges import can_mit as mit
from gvhc.bridges.can_bridge import CanBridge, load_can_config
from gvhc.bridges.can_sim_motor import SimMotor
from gvhc.runtime.records import JointCommand

ROOT = Path(__file__).resolve().parents[1]
R = mit.MitRanges(-12.5, 12.5, -50.0, 50.0, 500.0, 5.0, -18.0, 18.0)


def show(name: str, us: np.ndarray) -> None:
    print(f"{name:<44} p50 {np.percentile(us, 50):8.2f} us   p99 {np.percentile(us, 99):8.2f} us   (n={us.size})")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--iters", type=int, default=20000)
    ap.add_argument("--round-trips", type=int, default=2000)
    args = ap.parse_args()

    cmd_frame = mit.encode_command(R, 0.3, -1.2, 40.0, 0.8, 2.5)
    reply_frame = mit.encode_reply(R, 1, 0.3, -1.2, 2.5, 31, 0)
    show("encode_command", timeit(lambda: mit.encode_command(R, 0.3, -1.2, 40.0, 0.8, 2.5), args.iters))
    show("decode_command", timeit(lambda: mit.decode_command(R, cmd_frame), args.iters))
    show("encode_reply (8 bytes)", timeit(lambda: mit.encode_reply(R, 1, 0.3, -1.2, 2.5, 31, 0), args.iters))
    show("decode_reply (8 bytes)", timeit(lambda: mit.decode_reply(R, reply_frame), args.iters))

    base = load_can_config(ROOT / "configs" / "can" / "bench_rig.yaml")
    chan = f"bench_can_{os.getpid()}"

    # write cost alone: after startup the simulated motors leave the bus, so nothing else wants the GIL
    cfg2 = base.model_copy(update={"channel": chan + "_w", "startup_timeout_s": 0.05})
    data = np.zeros((5, cfg2.n_slots))
    data[3, [m.slot for m in cfg2.motors]] = 20.0
    data[4, [m.slot for m in cfg2.motors]] = 0.5
    cmd = JointCommand.from_packed(data)
    motors = [SimMotor(m.can_id, m.ranges.to_ranges(), channel=cfg2.channel, record=False).start()
              for m in cfg2.motors]
    bridge = CanBridge(cfg2)
    for m in motors:  # startup done: the motors (threads and buses) go, the bridge stays
        m.stop()
    w = timeit(lambda: bridge.write(cmd), args.iters)
    show(f"CanBridge.write ({len(cfg2.motors)} motors, nobody listening)", w)
    show("CanBridge.read, nothing pending", timeit(bridge.read, args.iters))
    bridge.close()

    # round trip: one simulated motor in its own thread, same process
    cfg1 = base.model_copy(update={"channel": chan + "_rt", "motors": base.motors[:1]})
    motor = SimMotor(cfg1.motors[0].can_id, cfg1.motors[0].ranges.to_ranges(), channel=cfg1.channel,
                     record=False).start()
    perf = time.perf_counter
    with CanBridge(cfg1) as bridge:
        bridge.read()
        for label, pause in (("polling read() with sleep(0)", 0.0), ("busy-polling read()", None)):
            n = args.round_trips if pause is not None else min(args.round_trips, 200)
            rt = np.empty(n)
            for i in range(n + 50):
                t0 = perf()
                bridge.write(cmd)
                while bridge.read() is None:
                    if pause is not None:
                        time.sleep(pause)  # releases the GIL: the motor thread runs at once
                    if perf() - t0 > 1.0:
                        raise SystemExit("no reply within 1 s")
                if i >= 50:
                    rt[i - 50] = (perf() - t0) * 1e6
            show(f"round trip write -> sim motor -> read, {label}", rt)
    motor.stop()
    print("(busy polling holds the GIL, so the in-process motor thread waits for the interpreter's switch\n"
          " interval, 5 ms by default: an artefact of simulating the motor in the same process)")


if __name__ == "__main__":
    main()
