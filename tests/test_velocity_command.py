"""Every velocity command enters through one gate: non-finite refused (and logged), clamped per axis to
the policy's own range, rate-limited."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import numpy as np
import pytest
import zenoh

from gvhc.bridges.operator_inputs import KEY_MODE, KEY_VELOCITY
from gvhc.bridges.transport import ZenohEndpoints, zenoh_config
from gvhc.controllers.velocity_command import VelocityCommand
from gvhc.runtime.log_reader import read_log
from gvhc.runtime.records import Mode
from gvhc.deploy.wiring import RunOptions, build_run
from tests.conftest import ROOT
from tests.wire_helpers import POLICY, free_port


def test_the_gate_refuses_non_finite_clamps_asymmetric_ranges_and_limits_the_rate():
    g = VelocityCommand([-0.5, -0.3, -0.2], [1.0, 0.3, 0.2], [4.0, 4.0, 8.0])
    for bad in ((math.nan, 0, 0), (0, math.inf, 0), (0, 0, -math.inf)):
        assert not g.set(bad, "test")
    assert np.all(g.target == 0.0) and len(g.take_refusals()) == 3 and g.refused == []
    assert g.set((9.0, -9.0, 0.1), "test") and g.target.tolist() == [1.0, -0.3, 0.1] and g.clamped == 1
    assert g.set((-9.0, 0.0, 0.0), "test") and g.target[0] == -0.5  # asymmetric: vx down to -0.5 only
    g.set((1.0, 0.0, 0.0), "test")
    for _ in range(10):
        g.advance(0.002)
    assert g.value[0] == pytest.approx(10 * 0.002 * 4.0)  # 4 m/s^2: a step reaches the policy as a ramp
    for _ in range(200):
        g.advance(0.002)
    assert g.value[0] == 1.0


def test_a_nan_velocity_on_the_zenoh_key_is_refused_logged_and_the_robot_stays_up(tmp_path):
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    peer = zenoh.open(zenoh_config(ZenohEndpoints("peer", (ep,), ())))
    log = tmp_path / "run.mcap"
    try:
        run = build_run(RunOptions(policy=POLICY, schedule="", operator="zenoh", operator_zenoh=(ep,), log=log))
        try:
            time.sleep(0.5)  # the session connects
            peer.put(KEY_VELOCITY, json.dumps({"vx": 0.3}).encode())
            peer.put(KEY_MODE, b"stand")
            time.sleep(0.2)
            run.runtime.run(2.5)
            peer.put(KEY_MODE, b"run")
            time.sleep(0.2)
            run.runtime.run(1.0)
            # json.dumps writes NaN as the bare word NaN, which json.loads reads back as a float
            peer.put(KEY_VELOCITY, json.dumps({"vx": float("nan"), "wz": float("inf")}).encode())
            time.sleep(0.2)
            run.runtime.run(2.0)
            assert run.runtime.machine.mode == Mode.RUN
            np.testing.assert_allclose(run.policy_controller.command, [0.3, 0.0, 0.0])  # the last finite one
            s = run.runtime.summary()
        finally:
            run.close(run.runtime.summary())
    finally:
        peer.close()
    assert not s["fell"] and s["ok"], s["exit_reason"]
    events = [e["data"] for e in read_log(log).events if e["kind"] == "safety"]
    refused = [e for e in events if e["code"] == "velocity_command_refused"]
    assert refused and "ZenohOperator" in refused[0]["message"] and "nan" in refused[0]["message"]


@pytest.mark.parametrize("value, msg", [("nan", "not a finite number"), ("inf", "not a finite number"),
                                        ("1e9", "outside the policy's range vx [-0.8, 0.8]")])
def test_a_bad_command_flag_is_a_one_line_error(value, msg):
    p = subprocess.run([sys.executable, "-m", "gvhc.app.cli", "run", "--lockstep", "--policy", str(POLICY),
                        "--command", f"vx={value}", "--duration", "1"], cwd=ROOT, capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 2 and msg in p.stderr and "Traceback" not in p.stderr, p.stderr


def test_with_credentials_only_an_authenticated_operator_reaches_the_keys(tmp_path):
    creds = tmp_path / "operators.txt"
    creds.write_text("gvhc-runtime:rt-secret\noperator:op-secret\n")
    ep = f"tcp/127.0.0.1:{free_port()}"
    run = build_run(RunOptions(policy=POLICY, schedule="", operator="zenoh", operator_listen=(ep,),
                               operator_credentials=creds))

    def peer(auth: dict | None):
        cfg = zenoh_config(ZenohEndpoints("peer", (), (ep,)))
        if auth is not None:
            cfg.insert_json5("transport/auth/usrpwd", json.dumps(auth))
        return zenoh.open(cfg)

    inbox = run.runtime.operators[0]  # what reached the operator keys (applied on the next tick)

    def reached() -> list:
        with inbox._lock:
            return list(inbox._modes)

    try:
        for auth in (None, {"user": "operator", "password": "wrong"}):  # refused at the handshake
            stranger = peer(auth)
            time.sleep(1.0)
            stranger.put(KEY_MODE, b"stand")
            time.sleep(0.3)
            assert reached() == [], auth
            stranger.close()
        op = peer({"user": "operator", "password": "op-secret"})
        try:
            time.sleep(1.0)
            op.put(KEY_MODE, b"stand")
            time.sleep(0.3)
            assert [m for m, _ in reached()] == [Mode.STAND]
            run.runtime.run(0.1)
            assert run.runtime.machine.mode == Mode.STAND
        finally:
            op.close()
    finally:
        run.close()


def test_the_zenoh_operator_listens_on_loopback_only_by_default():
    from gvhc.deploy.wiring import OPERATOR_LISTEN

    assert OPERATOR_LISTEN.startswith("tcp/127.0.0.1:")
    run = build_run(RunOptions(policy=POLICY, schedule="", operator="zenoh"))
    try:
        import psutil

        listening = [c.laddr for c in psutil.Process().net_connections("tcp") if c.status == "LISTEN"]
        assert any(a.port == int(OPERATOR_LISTEN.rsplit(":", 1)[1]) and a.ip == "127.0.0.1" for a in listening)
        assert not any(a.ip in ("0.0.0.0", "::") for a in listening), listening
    finally:
        run.close()
