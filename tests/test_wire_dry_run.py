"""Sim-in-the-loop across processes: the runtime drives the virtual G1 over the real wire (DDS, Zenoh).

Both processes run as a user would start them: real-time scheduling (SCHED_FIFO, pinned to different
CPUs), the robot's own 3-tick watchdog, the virtual G1's 0.1 s command timeout, the pre-flight's 500 Hz.
Nothing is retried. The shared 2-core VMs these tests run on are still paused by their hypervisor now and
then; a run such a pause ended early must have ended safe (damping, exit 1, the watchdog's reason, the
stall measured by one of the processes), and the test says so in a warning with both processes' figures.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
import warnings

import numpy as np
import pytest

from gvhc.runtime.log_reader import read_log
from gvhc.runtime.records import JointCommand
from tests.wire_helpers import POLICY, domain_for, ended_safe_on_a_measured_stall, free_port, gvhc, read_status, \
    start_server, stop, transport_args  # fmt: skip


@pytest.mark.parametrize("kind", ["dds", "zenoh"])
def test_foreign_policy_walks_20s_against_the_virtual_g1(kind, tmp_path):
    dom, port = domain_for(f"walk-{kind}"), free_port()
    status = tmp_path / "vg.json"
    server = start_server(kind, dom, port, status)
    summary = tmp_path / "s.json"
    try:
        run = gvhc("run", "--bridge", kind, *transport_args(kind, dom, port, "client"), "--arm", "--sim-ground-truth",
                   "--policy", str(POLICY), "--command", "vx=0.5", "--duration", "22",
                   "--schedule", "stand@0,run@2", "--summary-json", str(summary))
        out, err = run.communicate(timeout=120)
        vg = read_status(status)
    finally:
        stop(server)
    assert summary.exists(), err
    s = json.loads(summary.read_text())
    assert realtime_of(s), s["realtime"]
    assert vg["dropped_bad_crc"] == 0 and vg["dropped_mode_machine"] == 0
    if not s["ok"]:
        warnings.warn(ended_safe_on_a_measured_stall(run.returncode, s, vg))
        return
    assert run.returncode == 0, err
    assert s["final_mode"] == "RUN" and not s["fell"] and s["min_base_height_m"] > 0.5
    # it walks forward at roughly the commanded 0.5 m/s (the wire's latency makes this LSTM policy's gait
    # a little faster than in lockstep: 0.50-0.66 m/s measured here)
    assert 0.3 < s["mean_forward_speed_mps"] < 0.8, s
    assert s["run_time_s"] > 19.5
    # commands kept arriving all along: the robot's command timeout never fired before the runtime ended
    assert all(e["t"] > 20.0 for e in vg["events"] if e["event"] == "zero_torque"), vg["events"]


def realtime_of(summary: dict) -> bool:
    return bool(summary["realtime"]["realtime"]) and summary["realtime"]["policy"] == "SCHED_FIFO"


def test_runtime_killed_the_virtual_g1_goes_limp_within_its_timeout(tmp_path):
    dom = domain_for("kill-runtime")
    status = tmp_path / "vg.json"
    server = start_server("dds", dom, 0, status)  # the robot's 0.1 s command timeout
    try:
        run = gvhc("run", "--bridge", "dds", "--domain", str(dom), "--arm", "--duration", "30", "--schedule", "stand@0")
        deadline = time.time() + 30
        while read_status(status)["commands_applied"] < 500 and time.time() < deadline:
            time.sleep(0.1)
        before = read_status(status)
        os.kill(run.pid, signal.SIGKILL)
        run.communicate(timeout=10)
        time.sleep(0.9)
        vg = read_status(status)
    finally:
        stop(server)
    assert vg["zero_torque"] and vg["timeouts"] == before["timeouts"] + 1
    if before["timeouts"]:  # a stall of the runtime mid-run fired it earlier: measured, reported
        warnings.warn(f"the virtual G1's command timeout fired {before['timeouts']} time(s) before the kill: "
                      f"{[e for e in before['events'] if e['event'] == 'zero_torque']}")
    assert vg["zero_torque_since_t"] - vg["last_command_t"] <= 0.1 + 0.0041  # the timeout, to within two ticks


def test_virtual_g1_killed_runtime_damps_and_exits_with_the_reason(tmp_path):
    dom = domain_for("kill-g1")
    status = tmp_path / "vg.json"
    server = start_server("dds", dom, 0, status)
    log, summary = tmp_path / "run.mcap", tmp_path / "s.json"
    run = gvhc("run", "--bridge", "dds", "--domain", str(dom), "--arm", "--duration", "30", "--schedule",
               "stand@0", "--log", str(log), "--summary-json", str(summary))
    deadline = time.time() + 30
    while read_status(status)["commands_applied"] < 500 and time.time() < deadline and run.poll() is None:
        time.sleep(0.1)
    os.kill(server.pid, signal.SIGKILL)
    server.communicate(timeout=10)
    out, err = run.communicate(timeout=30)
    assert run.returncode == 1, err  # the robot was lost: the exit status says so
    s = json.loads(summary.read_text())
    assert s["exit_reason"].startswith("lost the robot: no state") and not s["ok"]
    assert "lost the robot" in err
    data = read_log(log)
    assert not data.truncated and data.summary is not None
    safety = [e["data"]["code"] for e in data.events if e["kind"] == "safety"]
    assert "stale_state" in safety
    assert np.all(data.command["kp"][-5:] == 0.0), "the last commands sent are damping"


def test_bad_crc_commands_are_dropped_and_a_second_publisher_is_detected(tmp_path):
    from gvhc.bridges.transport import DdsTransport
    from gvhc.bridges.unitree_hg import TOPIC_LOWCMD, LowCmd_, make_lowcmd

    dom = domain_for("crc")
    status = tmp_path / "vg.json"
    server = start_server("dds", dom, 0, status)
    tr = DdsTransport(dom)
    pub = tr.publisher(TOPIC_LOWCMD, LowCmd_)
    stop_flag = threading.Event()
    try:
        def inject() -> None:  # a second publisher on rt/lowcmd, and its CRCs are wrong
            bad = make_lowcmd(JointCommand.zero_torque(29), mode_machine=5)
            bad.crc ^= 0x1
            while not stop_flag.is_set():
                pub(bad)
                time.sleep(0.01)

        th = threading.Thread(target=inject, daemon=True)
        th.start()
        time.sleep(1.0)
        run = gvhc("run", "--bridge", "dds", "--domain", str(dom), "--arm", "--duration", "3", "--schedule", "stand@0")
        out, err = run.communicate(timeout=60)
        vg = read_status(status)
    finally:
        stop_flag.set()
        stop(server)
        tr.close()
    assert vg["dropped_bad_crc"] >= 50 and vg["commands_applied"] == 0
    assert run.returncode == 2 and "rt/lowcmd" in err and "another publisher" in err


def test_remote_start_a_select_walks_the_mode_machine(tmp_path):
    """Over Zenoh, with the remote's bytes sent on the virtual G1's remote key once the runtime is armed."""
    import zenoh

    from gvhc.bridges.remote import RemoteState, encode_remote
    from gvhc.bridges.sim_messages import KEY_REMOTE
    from gvhc.bridges.transport import ZenohEndpoints, zenoh_config
    from gvhc.bridges.virtual_g1 import REMOTE_HEAD

    port = free_port()
    status = tmp_path / "vg.json"
    server = start_server("zenoh", 0, port, status)
    log, summary = tmp_path / "run.mcap", tmp_path / "s.json"
    remote = zenoh.open(zenoh_config(ZenohEndpoints("peer", (), (f"tcp/127.0.0.1:{port}",))))
    try:
        def press(button: str | None) -> None:
            held = {button: True} if button else {}
            remote.put(KEY_REMOTE, encode_remote(RemoteState(**held, head=REMOTE_HEAD)))

        press(None)  # the remote is alive (pre-flight checks it)
        run = gvhc("run", "--bridge", "zenoh", "--connect", f"tcp/127.0.0.1:{port}", "--arm", "--operator", "remote",
                   "--policy", str(POLICY), "--duration", "20", "--log", str(log), "--summary-json", str(summary))
        deadline = time.time() + 30
        while read_status(status)["commands_applied"] < 100 and time.time() < deadline:
            time.sleep(0.05)
        for button, hold_s in (("Start", 3.0), ("A", 2.0), ("Select", 1.0)):
            press(button)
            time.sleep(0.2)
            press(None)
            time.sleep(hold_s)
        run.send_signal(signal.SIGINT)  # the operator stops the runtime: Ctrl-C ends in damping
        out, err = run.communicate(timeout=60)
        vg = read_status(status)
    finally:
        remote.close()
        stop(server)
    s = json.loads(summary.read_text())
    if not s["ok"]:
        warnings.warn(ended_safe_on_a_measured_stall(run.returncode, s, vg))
        return
    assert run.returncode == 0, err
    modes = [(e["data"]["from"], e["data"]["to"], e["data"]["reason"]) for e in read_log(log).events
             if e["kind"] == "mode"]
    assert [(a, b) for a, b, _ in modes[:3]] == [("PASSIVE", "STAND"), ("STAND", "RUN"), ("RUN", "DAMP")], modes
    assert [r for _, _, r in modes[:3]] == ["remote Start", "remote A", "remote Select"]


def test_preflight_refuses_wrong_mode_machine_and_stale_state(tmp_path):
    dom = domain_for("preflight")
    status = tmp_path / "vg.json"
    server = start_server("dds", dom, 0, status, "--mode-machine", "4")
    try:
        run = gvhc("run", "--bridge", "dds", "--domain", str(dom), "--arm", "--duration", "2", "--schedule", "stand@0",
                   "--log", str(tmp_path / "refused.mcap"))
        out, err = run.communicate(timeout=60)
    finally:
        stop(server)
    assert run.returncode == 2 and "mode_machine" in err and "robot reports 4" in err
    assert read_status(status)["commands_applied"] == 0
    assert not (tmp_path / "refused.mcap").exists(), "a refused run leaves no log behind"
    # nobody publishes state at all
    run = gvhc("run", "--bridge", "dds", "--domain", str(domain_for("nobody")), "--arm", "--duration", "2")
    out, err = run.communicate(timeout=60)
    assert run.returncode == 2 and "state rate" in err


@pytest.mark.parametrize("flag", ["--observe", "--shadow"])
def test_observe_and_shadow_publish_nothing(flag, tmp_path):
    from gvhc.bridges.transport import DdsTransport
    from gvhc.bridges.unitree_hg import TOPIC_LOWCMD, LowCmd_

    dom = domain_for(f"quiet{flag}")
    status = tmp_path / "vg.json"
    server = start_server("dds", dom, 0, status)
    tr = DdsTransport(dom)
    sub = tr.subscribe(TOPIC_LOWCMD, LowCmd_)
    log = tmp_path / "run.mcap"
    try:
        run = gvhc("run", "--bridge", "dds", "--domain", str(dom), flag, "--duration", "2", "--schedule", "stand@0",
                   "--log", str(log), "--summary-json", str(tmp_path / "s.json"))
        while run.poll() is None:
            sub.take()
            time.sleep(0.005)
        out, err = run.communicate()
        sub.take()
        vg = read_status(status)
    finally:
        stop(server)
        tr.close()
    s = json.loads((tmp_path / "s.json").read_text())
    if not s["ok"]:
        warnings.warn(ended_safe_on_a_measured_stall(run.returncode, s, vg))
    else:
        assert run.returncode == 0, err
    assert sub.count == 0 and vg["commands_received"] == 0
    data = read_log(log)
    assert len(data.state["t"]) > 500  # it listened and logged the whole time


@pytest.mark.parametrize("policy", ["damp", "alert"])
def test_a_second_publisher_appearing_while_armed_damps_at_once_and_is_named(policy, tmp_path):
    from gvhc.bridges.transport import DdsTransport
    from gvhc.bridges.unitree_hg import TOPIC_LOWCMD, LowCmd_, make_lowcmd

    dom = domain_for(f"late-publisher-{policy}")
    status = tmp_path / "vg.json"
    server = start_server("dds", dom, 0, status)
    log, summary = tmp_path / "run.mcap", tmp_path / "s.json"
    tr = None
    try:
        run = gvhc("run", "--bridge", "dds", "--domain", str(dom), "--arm", "--duration", "6", "--schedule", "stand@0",
                   "--foreign-publisher", policy, "--log", str(log), "--summary-json", str(summary))
        deadline = time.time() + 30
        while read_status(status)["commands_applied"] < 200 and time.time() < deadline:
            time.sleep(0.05)
        tr = DdsTransport(dom)  # now someone else starts commanding the robot
        pub = tr.publisher(TOPIC_LOWCMD, LowCmd_)
        other = make_lowcmd(JointCommand.zero_torque(29), mode_machine=5)
        while run.poll() is None:
            pub(other)
            time.sleep(0.01)
        out, err = run.communicate()
        vg = read_status(status)
    finally:
        if tr is not None:
            tr.close()
        stop(server)
    s = json.loads(summary.read_text())
    data = read_log(log)
    alerts = [e["data"] for e in data.events if e["kind"] == "alert"]
    foreign = [e for e in data.events if e["kind"] == "safety" and e["data"]["code"] == "foreign_lowcmd"]
    assert foreign and "dds:" in foreign[0]["data"]["message"], [e["data"] for e in data.events][:20]
    if policy == "damp":
        assert run.returncode == 1 and s["exit_reason"].startswith("safety: foreign_lowcmd"), (s["exit_reason"], err)
        assert s["final_mode"] == "DAMP"
        damp = [e for e in data.events if e["kind"] == "mode" and e["data"]["to"] == "DAMP"]
        assert damp and damp[0]["data"]["reason"] == "safety: foreign_lowcmd"
        assert damp[0]["t"] - foreign[0]["t"] <= 0.0021, "damped in the tick the foreign writer was seen"
    else:
        if not s["ok"]:
            warnings.warn(ended_safe_on_a_measured_stall(run.returncode, s, vg))
        else:
            assert run.returncode == 0, err
            assert s["final_mode"] == "STAND"
        assert alerts and alerts[0]["code"] == "foreign_lowcmd"
