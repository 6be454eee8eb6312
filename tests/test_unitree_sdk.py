"""Unitree's own Python SDK (unitree-sdk2py, installed from the package registry into a folder of its own,
with no dependency of its own beyond the cyclonedds and numpy already here) on the other end of the wire:
it reads the virtual G1's states and the runtime's commands with its own types and its own CRC, and it
commands the virtual G1 the way its G1 low-level example does. The SDK side runs in its own process
(tests/sdk_g1_client.py) that imports nothing of gvhc."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from tests.wire_helpers import POLICY, ROOT, domain_for, gvhc, read_status, sdk_env, start_server, stop

CLIENT = ROOT / "tests" / "sdk_g1_client.py"


def _client(sdk_path: Path, domain: int, seconds: float, mode: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, str(CLIENT), str(domain), str(seconds), mode], cwd=sdk_path,
                            env=sdk_env(sdk_path),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _result(p: subprocess.Popen, timeout: float) -> dict:
    out, err = p.communicate(timeout=timeout)
    assert p.returncode == 0, err[-3000:]
    return json.loads(out.strip().splitlines()[-1])


def test_the_sdk_commands_the_virtual_g1_as_its_own_example_does(tmp_path, sdk_path):
    dom = domain_for("sdk-command")
    status = tmp_path / "vg.json"
    server = start_server("dds", dom, 0, status, "--gantry", "hold", duration=60.0)
    try:
        res = _result(_client(sdk_path, dom, 3.0, "command"), timeout=90)
        vg = read_status(status)
    finally:
        stop(server)
    print(f"SDK side: {res['states']} states at {res['state_rate_hz']:.0f} Hz, {res['sent']} commands sent; "
          f"virtual G1: {vg.get('commands_applied')} applied")
    assert res["states"] > 100 and res["state_crc_bad"] == 0 and res["mode_machine"] == 5
    assert vg["commands_applied"] > 0.5 * res["sent"], vg
    assert vg.get("dropped_bad_crc", 0) == 0 and vg.get("dropped_mode_machine", 0) == 0, vg
    for i in (18, 19):  # the left elbow and wrist roll went where the SDK sent them
        assert abs(res["q"][i] - res["target"][i]) < 0.08, (i, res["q"][i], res["target"][i], res["q0"][i])
        assert abs(res["q"][i] - res["q0"][i]) > 0.15, (i, res["q"][i], res["q0"][i])


def test_the_sdk_reads_the_runtime_commands_and_the_states_with_its_own_crc(tmp_path, sdk_path):
    dom = domain_for("sdk-listen")
    status = tmp_path / "vg.json"
    server = start_server("dds", dom, 0, status, duration=60.0)
    listener = _client(sdk_path, dom, 8.0, "listen")
    try:
        run = gvhc("run", "--bridge", "dds", "--domain", str(dom), "--arm", "--policy", str(POLICY),
                   "--schedule", "stand@0", "--duration", "4", "--no-status",
                   "--summary-json", str(tmp_path / "s.json"))
        run.communicate(timeout=120)
        res = _result(listener, timeout=60)
    finally:
        stop(server)
        if listener.poll() is None:
            listener.kill()
    summary = json.loads((tmp_path / "s.json").read_text())
    print(f"SDK side: {res['states']} states at {res['state_rate_hz']:.0f} Hz, {res['commands']} runtime commands")
    assert res["states"] > 500 and res["state_crc_bad"] == 0 and res["mode_machine"] == 5
    # the SDK's Python handler keeps up with a few hundred samples a second (a figure, printed): every one
    # it saw must pass its CRC
    assert res["commands"] >= 200 and res["command_crc_bad"] == 0, (res, summary["ticks"])
    assert summary["final_mode"] == "STAND" and summary["ok"], summary["exit_reason"]


def test_the_pre_flight_names_a_simulator_that_leaves_crc_and_mode_machine_zero(tmp_path, sdk_path):
    """States as unitree_mujoco's bridge publishes them (the SDK's own LowState_, crc/tick/mode_machine 0, every
    4 ms): the pre-flight refuses to arm and says what it saw, instead of "robot reports None". With --peer
    unitree-mujoco the same states arm it, and the loop keeps its rates over them: 500 Hz ticks, the policy at
    50 Hz, no stale-state damping, though a new state comes only every second tick."""
    dom = domain_for("sdk-simulator")
    sim = _client(sdk_path, dom, 25.0, "simulate")
    try:
        run = gvhc("run", "--bridge", "dds", "--domain", str(dom), "--arm", "--duration", "2", "--schedule", "stand@0")
        _, err = run.communicate(timeout=60)
        summary = tmp_path / "s.json"
        peer = gvhc("run", "--bridge", "dds", "--domain", str(dom), "--arm", "--peer", "unitree-mujoco",
                    "--policy", str(POLICY), "--schedule", "stand@0,run@1", "--duration", "4", "--no-status",
                    "--summary-json", str(summary))
        _, peer_err = peer.communicate(timeout=60)
    finally:
        sim.kill()
        sim.communicate()
    assert run.returncode == 2, err[-2000:]
    assert "had crc 0" in err and "unitree_mujoco" in err and "not a G1" in err, err[-2000:]
    assert "--peer unitree-mujoco" in err and "robot reports None" not in err
    s = json.loads(summary.read_text())
    print(f"--peer unitree-mujoco over the SDK's states: {s['state_rate_hz']:.0f} Hz states, policy "
          f"{s['policy_rate_hz_in_run']:.1f} Hz over {s['run_time_s']:.2f} s of RUN; {s['exit_reason']}")
    assert "with crc 0 taken (--peer unitree-mujoco)" in peer_err, peer_err[-2000:]
    assert "stale_state" not in s["safety_ticks_by_code"] and s["state_stream"]["frozen_tick_states"] == 0, s
    assert s["state_rate_hz"] > 0.7 * 250 and s["run_time_s"] > 2.5, s
    assert 48 <= s["policy_rate_hz_in_run"] <= 52, s
