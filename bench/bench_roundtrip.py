"""Command-to-state round trip over DDS and Zenoh on loopback, two processes; and the runtime's tick
lateness against the virtual G1 for 60 s.

    .venv/bin/python bench/bench_roundtrip.py [--n 2000] [--lateness-s 60] [--objects]

Round trip: this process publishes a LowCmd_ (with CRC) on rt/lowcmd; an echo process answers each one
with a LowState_ (with CRC) on rt/lowstate; the time from publish to receipt is measured. Both sides go
through the codecs and the transports' bytes path (what the G1 bridge and the virtual G1 run): command
encoded, sent, decoded with its CRC checked, state encoded, sent, decoded with its CRC checked.
``--objects`` measures the object path instead (IDL objects through ``publisher`` / ``subscribe``).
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
from typing import Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def echo(kind: str, arg: str, seconds: float, objects: bool) -> None:
    from gvhc.bridges.transport import open_transport
    from gvhc.bridges.unitree_hg import TOPIC_LOWCMD, TOPIC_LOWSTATE, LowCmd_, LowCmdCodec, LowState_, LowStateCodec, \
        crc_ok, lowcmd_to_command, make_lowstate  # fmt: skip
    from gvhc.runtime.records import JointCommand, RobotState

    tr = open_transport(kind, domain=int(arg) if kind == "dds" else 0, listen=(arg,) if kind == "zenoh" else ())
    state = RobotState.zeros(29)
    if objects:
        sub, pub = tr.subscribe(TOPIC_LOWCMD, LowCmd_), tr.publisher(TOPIC_LOWSTATE, LowState_)

        def answer(msg, tick: int) -> None:
            if crc_ok(msg):
                lowcmd_to_command(msg, 29)
            pub(make_lowstate(state, mode_machine=5, tick=tick))
    else:
        sub, pub = tr.subscribe_latest_bytes(TOPIC_LOWCMD, LowCmd_), tr.publisher_bytes(TOPIC_LOWSTATE, LowState_)
        cmd_codec, state_codec, cmd = LowCmdCodec(29), LowStateCodec(29), JointCommand.zero_torque(29)

        def answer(data, tick: int) -> None:
            cmd_codec.decode_into(data, cmd)
            pub(state_codec.encode(state, mode_machine=5, tick=tick))
    t_end = time.time() + seconds
    tick = 0
    while time.time() < t_end:
        msg = sub.take()
        if msg is None:
            time.sleep(0.00005)  # poll, but leave the CPU to the transport's own threads (2 cores)
            continue
        tick += 1
        answer(msg, tick)
    tr.close()


def round_trip(kind: str, n: int, objects: bool) -> np.ndarray:
    from gvhc.bridges.transport import open_transport
    from gvhc.bridges.unitree_hg import TOPIC_LOWCMD, TOPIC_LOWSTATE, LowCmd_, LowCmdCodec, LowState_, LowStateCodec, \
        crc_ok, lowstate_to_state, make_lowcmd  # fmt: skip
    from gvhc.runtime.records import JointCommand

    with __import__("socket").socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    arg = str(60 + os.getpid() % 100) if kind == "dds" else f"tcp/127.0.0.1:{port}"
    child = subprocess.Popen([sys.executable, __file__, "--echo", kind, arg, str(n * 0.01 + 15),
                              "objects" if objects else "bytes"], cwd=ROOT)
    time.sleep(1.5)
    tr = open_transport(kind, domain=int(arg) if kind == "dds" else 0, connect=(arg,) if kind == "zenoh" else ())
    zero = JointCommand.zero_torque(29)
    if objects:
        pub, sub = tr.publisher(TOPIC_LOWCMD, LowCmd_), tr.subscribe(TOPIC_LOWSTATE, LowState_)
        send = lambda: pub(make_lowcmd(zero, mode_machine=5))  # noqa: E731

        def received() -> bool:
            msg = sub.take()
            return msg is not None and crc_ok(msg) and lowstate_to_state(msg, 29, 0.0) is not None
    else:
        pub, sub = tr.publisher_bytes(TOPIC_LOWCMD, LowCmd_), tr.subscribe_latest_bytes(TOPIC_LOWSTATE, LowState_)
        cmd_codec, state_codec = LowCmdCodec(29), LowStateCodec(29)
        state = state_codec.new_state()
        send = lambda: pub(cmd_codec.encode(zero, mode_machine=5))  # noqa: E731

        def received() -> bool:
            data = sub.take()
            return data is not None and bool(state_codec.decode_into(data, state, 0.0).crc_ok)
    time.sleep(1.0)
    out = _time_round_trips(lambda i: send(), lambda i: received(), n)
    tr.close()
    child.terminate()
    child.wait()
    return out


def _time_round_trips(send: Callable[[int], None], received: Callable[[int], bool], n: int) -> np.ndarray:
    """(n,) seconds from send(i) until received(i) says the answer is in (0.1 s at most: a lost one), after
    50 warm-up trips, 2 ms apart."""
    out = []
    for i in range(n + 50):
        t0 = time.perf_counter()
        send(i)
        while not received(i):
            if time.perf_counter() - t0 > 0.1:
                break
            time.sleep(0.00005)
        if i >= 50:
            out.append(time.perf_counter() - t0)
        time.sleep(0.002)
    return np.array(out)


def round_trip_sdk(n: int) -> np.ndarray | str:
    """The same round trip with Unitree's own Python SDK as the echo (tests/sdk_g1_client.py echo: its own
    types, its CRC, its default Cyclone configuration): this side sends motor 0's target as a marker and waits
    for the state that carries it back. Installs the SDK from the package registry into a temporary folder."""
    from gvhc.bridges.transport import open_transport
    from gvhc.bridges.unitree_hg import TOPIC_LOWCMD, TOPIC_LOWSTATE, LowCmd_, LowCmdCodec, LowState_, LowStateCodec
    from gvhc.runtime.records import JointCommand
    from tests.wire_helpers import install_sdk, sdk_env

    with tempfile.TemporaryDirectory() as sdk:
        try:
            install_sdk(Path(sdk))
        except RuntimeError as e:
            return str(e)[-300:]
        dom = 60 + (os.getpid() + 7) % 100
        child = subprocess.Popen([sys.executable, str(ROOT / "tests" / "sdk_g1_client.py"), str(dom),
                                  str(n * 0.01 + 20), "echo"], cwd=sdk, env=sdk_env(Path(sdk)),
                                 stdout=subprocess.DEVNULL)
        tr = open_transport("dds", domain=dom)
        pub, sub = tr.publisher_bytes(TOPIC_LOWCMD, LowCmd_), tr.subscribe_latest_bytes(TOPIC_LOWSTATE, LowState_)
        cmd_codec, state_codec = LowCmdCodec(29), LowStateCodec(29)
        state, cmd = state_codec.new_state(), JointCommand.zero_torque(29)
        t_wait = time.perf_counter()
        while sub.take() is None and time.perf_counter() - t_wait < 20:
            time.sleep(0.01)

        def send(i: int) -> None:
            cmd.q[0] = np.float32((i % 1000) * 1e-3 + 0.0005)  # the marker the echo carries back
            pub(cmd_codec.encode(cmd, mode_machine=5))

        def received(i: int) -> bool:
            data = sub.take()
            return data is not None and bool(state_codec.decode_into(data, state, 0.0).crc_ok) and \
                state.q[0] == cmd.q[0]

        out = _time_round_trips(send, received, n)
        tr.close()
        child.terminate()
        child.wait()
    return np.array(out)


def lateness(seconds: float) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        dom = str(160 + os.getpid() % 50)
        status = Path(tmp) / "vg.json"
        server = subprocess.Popen([sys.executable, "-m", "gvhc.app.cli", "sim-server", "--domain", dom,
                                   "--duration", str(seconds + 15), "--status-json", str(status)], cwd=ROOT,
                                  stderr=subprocess.DEVNULL)
        time.sleep(2.0)
        summary = Path(tmp) / "s.json"
        subprocess.run([sys.executable, "-m", "gvhc.app.cli", "run", "--bridge", "dds", "--domain", dom, "--arm",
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
        echo(sys.argv[2], sys.argv[3], float(sys.argv[4]), sys.argv[5] == "objects")
        return
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--lateness-s", type=float, default=60.0)
    ap.add_argument("--objects", action="store_true", help="IDL objects instead of the codecs' bytes")
    a = ap.parse_args()
    path = "IDL objects" if a.objects else "codecs, bytes"
    for kind in ("dds", "zenoh"):
        x = round_trip(kind, a.n, a.objects) * 1e6
        print(f"command -> state round trip over {kind} ({path}), two processes: p50 {np.percentile(x, 50):.0f} us  "
              f"p99 {np.percentile(x, 99):.0f} us  (goal p99 < 300)")
    x = round_trip_sdk(min(a.n, 1000))
    if isinstance(x, str):
        print(f"command -> state round trip against Unitree's Python SDK: {x}")
    else:
        x = x * 1e6
        print(f"command -> state round trip against Unitree's Python SDK (its types, CRC and default DDS "
              f"configuration; our codecs on this side), two processes: p50 {np.percentile(x, 50):.0f} us  "
              f"p99 {np.percentile(x, 99):.0f} us  ({np.mean(x >= 1e5) * 100:.1f} % lost)")
    lateness(a.lateness_s)


if __name__ == "__main__":
    main()
