"""Unitree's own Python SDK (unitree_sdk2py, as published) on the other end of the G1's low-level topics.

Run in a process whose path holds the SDK; it imports nothing of gvhc, so what it sees is what any SDK
program sees. ``python sdk_g1_client.py DOMAIN SECONDS MODE``:
  listen   subscribe rt/lowstate and rt/lowcmd with the SDK's types, check every sample's CRC with its CRC
  command  the SDK's low-level example pattern: hold the pose of the first state, move the left elbow and the
           left wrist roll to new targets, 500 Hz, mode_machine echoed from the state, CRC set
  simulate publish rt/lowstate as Unitree's Python simulator (unitree_mujoco's bridge) does: the SDK's default
           LowState_ with the joints and IMU filled, crc, tick and mode_machine left 0, every 4 ms
  echo     answer every rt/lowcmd with an rt/lowstate carrying motor 0's target as its q (a round-trip peer)
Prints one JSON line of counts, rates and the final joint positions.
"""

from __future__ import annotations

import json
import sys
import threading
import time

from unitree_sdk2py.core.channel import ChannelFactoryInitialize, ChannelPublisher, ChannelSubscriber
from unitree_sdk2py.idl.default import unitree_hg_msg_dds__LowCmd_, unitree_hg_msg_dds__LowState_
from unitree_sdk2py.idl.unitree_hg.msg.dds_ import LowCmd_, LowState_
from unitree_sdk2py.utils.crc import CRC

N_MOTOR = 29
LEFT_ELBOW, LEFT_WRIST_ROLL = 18, 19  # SDK motor order
# rad from the first state's pose; arm joints: the gantry holds the G1 with its feet on the floor, where an
# ankle cannot turn freely
MOVES = {LEFT_ELBOW: 0.3, LEFT_WRIST_ROLL: 0.4}


def echo(seconds: float, crc: CRC) -> None:
    """Answer every rt/lowcmd with an rt/lowstate (CRC set, mode_machine 5) carrying motor 0's target as its q:
    the other side times the round trip."""
    pub = ChannelPublisher("rt/lowstate", LowState_)
    pub.Init()
    state = unitree_hg_msg_dds__LowState_()
    state.mode_machine = 5
    state.imu_state.quaternion = [1.0, 0.0, 0.0, 0.0]
    n = [0]

    def answer(msg: LowCmd_) -> None:
        state.motor_state[0].q = msg.motor_cmd[0].q
        state.tick = (state.tick + 1) & 0xFFFFFFFF
        state.crc = crc.Crc(state)
        pub.Write(state)
        n[0] += 1

    ChannelSubscriber("rt/lowcmd", LowCmd_).Init(answer, 10)
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        if n[0] == 0:
            state.crc = crc.Crc(state)
            pub.Write(state)  # until the first command: a state to be found by
        time.sleep(0.05)
    print(json.dumps({"echoed": n[0]}))


def main() -> None:
    domain, seconds, mode = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3]
    ChannelFactoryInitialize(domain, "lo")
    crc = CRC()
    lock = threading.Lock()
    seen = {"states": 0, "state_crc_bad": 0, "mode_machine": None, "commands": 0, "command_crc_bad": 0,
            "state_t": [], "q": None}

    def on_state(msg: LowState_) -> None:
        with lock:
            seen["states"] += 1
            seen["state_t"].append(time.monotonic())
            seen["state_crc_bad"] += crc.Crc(msg) != msg.crc
            seen["mode_machine"] = int(msg.mode_machine)
            seen["q"] = [float(m.q) for m in msg.motor_state[:N_MOTOR]]

    def on_command(msg: LowCmd_) -> None:
        with lock:
            seen["commands"] += 1
            seen["command_crc_bad"] += crc.Crc(msg) != msg.crc

    out: dict = {}
    if mode == "simulate":
        pub = ChannelPublisher("rt/lowstate", LowState_)
        pub.Init()
        msg = unitree_hg_msg_dds__LowState_()
        msg.imu_state.quaternion = [1.0, 0.0, 0.0, 0.0]
        msg.imu_state.accelerometer = [0.0, 0.0, 9.81]
        sent, t0 = 0, time.monotonic()
        while time.monotonic() - t0 < seconds:
            pub.Write(msg)
            sent += 1
            time.sleep(max(0.0, t0 + sent * 0.004 - time.monotonic()))
        print(json.dumps({"sent": sent}))
        return
    if mode == "echo":
        echo(seconds, crc)
        return
    ChannelSubscriber("rt/lowstate", LowState_).Init(on_state, 10)
    if mode == "listen":
        ChannelSubscriber("rt/lowcmd", LowCmd_).Init(on_command, 10)
        time.sleep(seconds)
    else:
        deadline = time.monotonic() + 20.0
        while seen["q"] is None and time.monotonic() < deadline:
            time.sleep(0.01)
        if seen["q"] is None:
            print(json.dumps({"error": "no rt/lowstate within 20 s"}))
            sys.exit(1)
        with lock:
            q0, mode_machine = list(seen["q"]), seen["mode_machine"]
        target = list(q0)
        for i, dq in MOVES.items():
            target[i] = q0[i] + dq
        pub = ChannelPublisher("rt/lowcmd", LowCmd_)
        pub.Init()
        cmd = unitree_hg_msg_dds__LowCmd_()
        cmd.mode_pr = 0  # PR: pitch/roll ankle motors, as the SDK's G1 example
        cmd.mode_machine = mode_machine
        sent, t0 = 0, time.monotonic()
        while time.monotonic() - t0 < seconds:
            for i in range(N_MOTOR):
                m = cmd.motor_cmd[i]
                m.mode, m.q, m.dq, m.tau, m.kp, m.kd = 1, target[i], 0.0, 0.0, 80.0, 2.0
            cmd.crc = crc.Crc(cmd)
            pub.Write(cmd)
            sent += 1
            time.sleep(max(0.0, t0 + sent * 0.002 - time.monotonic()))
        time.sleep(0.1)
        out = {"q0": q0, "target": target, "sent": sent}
    with lock:
        t = seen.pop("state_t")
        rate = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 else 0.0
        print(json.dumps({**seen, **out, "state_rate_hz": rate}))


if __name__ == "__main__":
    main()
