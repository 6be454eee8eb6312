"""Keyboard and Zenoh operators drive the mode machine and the velocity command of a real run."""

from __future__ import annotations

import io
import json
import time

import numpy as np
import zenoh

from gvhc.bridges.operator_inputs import KEY_MODE, KEY_VELOCITY, KeyboardOperator
from gvhc.bridges.transport import ZenohEndpoints, zenoh_config
from gvhc.runtime.records import Mode
from gvhc.deploy.wiring import RunOptions, build_run
from tests.wire_helpers import POLICY, free_port


def test_keyboard_keys_become_modes_and_velocity():
    made = []

    def keyboard(parts):  # the operator steers RUN's velocity command, which exists only inside the build
        made.append(KeyboardOperator(parts.policy_controller.velocity, [0.8, 0.5, 1.57], stream=io.StringIO("")))
        return made[0]

    run = build_run(RunOptions(policy=POLICY, schedule=""), operators=(keyboard,))
    kb = made[0]
    cmd = run.policy_controller.command  # what the policy sees: the keys' command, rate-limited
    try:
        kb.key("s")
        run.runtime.run(2.5)
        assert run.runtime.machine.mode == Mode.STAND
        for ch in "rwwwq":
            kb.key(ch)
        run.runtime.run(0.1)
        assert run.runtime.machine.mode == Mode.RUN
        np.testing.assert_allclose(cmd, [0.3, 0.0, 0.1], atol=1e-12)
        kb.key(" ")
        run.runtime.run(0.05)
        assert run.runtime.machine.mode == Mode.DAMP
    finally:
        run.close()


def test_zenoh_keys_drive_a_run():
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    peer = zenoh.open(zenoh_config(ZenohEndpoints("peer", (ep,), ())))
    try:
        run = build_run(RunOptions(policy=POLICY, schedule="", operator="zenoh", operator_zenoh=(ep,)))
        try:
            time.sleep(0.5)  # the session connects
            peer.put(KEY_MODE, b"stand")
            time.sleep(0.2)
            run.runtime.run(2.5)
            assert run.runtime.machine.mode == Mode.STAND
            peer.put(KEY_VELOCITY, json.dumps({"vx": 0.4, "wz": 9.0}).encode())
            peer.put(KEY_MODE, b"run")
            time.sleep(0.2)
            run.runtime.run(0.3)  # wz reaches 1.57 at the command's 8 rad/s^2
            assert run.runtime.machine.mode == Mode.RUN
            np.testing.assert_allclose(run.policy_controller.command, [0.4, 0.0, 1.57])  # clipped to the policy's limit
            peer.put(KEY_MODE, b"jump")
            time.sleep(0.2)
            run.runtime.run(0.05)
            assert run.runtime.machine.mode == Mode.RUN
            assert any("jump" in r for r in run.runtime.operators[0].rejected)
        finally:
            run.close()
    finally:
        peer.close()
