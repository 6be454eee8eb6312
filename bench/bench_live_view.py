"""What the live view (``gvhc run --live``) costs the control loop, with a Foxglove client subscribed to
every channel (so the child really encodes and publishes).

    .venv/bin/python bench/bench_live_view.py [--seconds 8] [--repeat 2]

  * append: the loop thread's cost of logging one tick, paced at 500 Hz, for the MCAP log alone and for
    the live feed in front of it (every 10th tick also copied into the mailbox; policy ticks' obs and
    action too).
  * run: the same lockstep MuJoCo run of the walking policy with --log, without and with --live:
    wall time (the child shares the 2 cores) and tick compute p50/p99.
Prints medians; not a test.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import socket
import statistics
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import websockets

from gvhc.runtime.log_schema import Layout
from gvhc.runtime.log_writer import McapLogWriter
from gvhc.runtime.records import BasePose, JointCommand, Mode, RobotState
from gvhc.deploy.wiring import RunOptions, build_run
from gvhc.replay.live_feed import LiveFeed
from gvhc.replay.live_view import SUBPROTOCOL

ROOT = Path(__file__).resolve().parents[1]
N, N_OBS, N_ACT, N_REC = 29, 47, 12, 128


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Client(threading.Thread):
    """A WebSocket client that subscribes to every channel and counts what it receives."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.port, self.messages, self.stop = port, 0, threading.Event()

    def run(self) -> None:
        asyncio.run(self._main())

    async def _main(self) -> None:
        for _ in range(300):
            try:
                ws = await websockets.connect(f"ws://127.0.0.1:{self.port}", subprotocols=[SUBPROTOCOL], max_size=None)
                break
            except OSError:
                await asyncio.sleep(0.1)
        else:
            return
        async with ws:
            n = 0
            while not self.stop.is_set():
                try:
                    m = await asyncio.wait_for(ws.recv(), 0.2)
                except (asyncio.TimeoutError, websockets.ConnectionClosed):
                    continue
                if isinstance(m, str):
                    d = json.loads(m)
                    if d["op"] == "advertise":
                        subs = [{"id": n + i + 1, "channelId": c["id"]} for i, c in enumerate(d["channels"])]
                        n += len(subs)
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                else:
                    self.messages += 1


def _append_costs(tmp: Path, ticks: int, live: bool) -> np.ndarray:
    rng = np.random.default_rng(0)
    st = RobotState(t=0.0, tick=0, q=rng.standard_normal(N), dq=rng.standard_normal(N), tau_est=rng.standard_normal(N),
                    quat_wxyz=np.array([1.0, 0, 0, 0]), gyro=np.zeros(3), acc=np.zeros(3))
    cmd = JointCommand(*(rng.standard_normal(N) for _ in range(5)))
    obs, act, rec = rng.standard_normal(N_OBS), rng.standard_normal(N_ACT), rng.standard_normal(N_REC)
    base = BasePose(np.array([0, 0, 0.78]), np.array([1.0, 0, 0, 0]), np.zeros(3))
    log = McapLogWriter(tmp / f"append_{live}.mcap", n_motor=N, n_obs=N_OBS, n_action=N_ACT, n_recurrent=N_REC)
    sink = log
    client = None
    if live:
        port = _free_port()
        client = Client(port)
        client.start()
        sink = LiveFeed("g1_29dof", Layout(N, N_OBS, N_ACT), "127.0.0.1", port, tick_dt=0.002, inner=log)
        time.sleep(1.0)  # let the client subscribe
    lat = np.empty(ticks)
    start = time.perf_counter()
    for k in range(ticks):
        st.t, st.tick = k * 0.002, k
        pol = k % 10 == 0
        a = time.perf_counter_ns()
        sink.append(st, cmd, int(Mode.RUN), lateness_s=0.0, compute_s=1e-4, overrun=False, safety_level=0,
                    obs=obs if pol else None, action=act if pol else None, recurrent=rec if pol else None, base=base)
        lat[k] = (time.perf_counter_ns() - a) / 1e3
        time.sleep(max(0.0, start + (k + 1) * 0.002 - time.perf_counter()))
    sink.close({"ticks": ticks})
    if client is not None:
        client.stop.set()
        client.join(5)
    return lat


def _feed_alone_hot(tmp: Path, ticks: int = 20000) -> np.ndarray:
    """Per-call cost [us] of LiveFeed.append with no log behind it, back to back (caches warm)."""
    st = RobotState.zeros(N)
    cmd = JointCommand.zero_torque(N)
    feed = LiveFeed("g1_29dof", Layout(N, N_OBS, N_ACT), "127.0.0.1", _free_port(), tick_dt=0.002)
    lat = np.empty(ticks)
    try:
        for k in range(ticks):
            a = time.perf_counter_ns()
            feed.append(st, cmd, 3, lateness_s=0.0, compute_s=0.0, overrun=False, safety_level=0)
            lat[k] = (time.perf_counter_ns() - a) / 1e3
    finally:
        feed.close()
    return lat


def _run(tmp: Path, seconds: float, live: bool) -> tuple[float, float, float, int]:
    port = _free_port()
    client = Client(port) if live else None
    if client:
        client.start()
    opts = RunOptions(policy=ROOT / "policies" / "unitree_rl_gym_g1.onnx", command=(0.5, 0.0, 0.0), duration_s=seconds,
                      lockstep=True, schedule="stand@0,run@2", log=tmp / f"run_{live}.mcap",
                      live=f"127.0.0.1:{port}" if live else None)
    run = build_run(opts)
    if client:
        time.sleep(1.0)
    try:
        run.runtime.run(seconds)
    finally:
        s = run.runtime.summary()
        run.close(s)
    if client:
        client.stop.set()
        client.join(5)
    return s["wall_s"], s["tick_compute_us_p50"], s["tick_compute_us_p99"], client.messages if client else 0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=8.0)
    p.add_argument("--repeat", type=int, default=2)
    a = p.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for live in (False, True):
            lat = _append_costs(tmp, 2500, live)
            what = "MCAP log + live feed" if live else "MCAP log alone     "
            print(f"append, paced 500 Hz, {what}: p50 {np.percentile(lat, 50):.1f} us  p99 "
                  f"{np.percentile(lat, 99):.1f} us  max {lat.max():.0f} us")
        hot = _feed_alone_hot(tmp)
        print(f"live feed alone (no log), hot loop: every tick p50 {np.percentile(hot, 50):.2f} us, "
              f"mailbox ticks (1 in 10) p50 {np.percentile(hot[9::10], 50):.2f} us")
        res: dict[bool, list] = {False: [], True: []}
        for _ in range(a.repeat):
            for live in (False, True):
                res[live].append(_run(tmp, a.seconds, live))
        for live in (False, True):
            wall, p50, p99, msgs = (statistics.median(x[i] for x in res[live]) for i in range(4))
            label = "with --live + client" if live else "without --live      "
            extra = f", client got {msgs:.0f} messages" if live else ""
            print(f"lockstep run {a.seconds:g} s, --log, {label}: wall {wall:.2f} s, tick compute p50 {p50:.0f} us "
                  f"p99 {p99:.0f} us{extra}")


if __name__ == "__main__":
    main()
