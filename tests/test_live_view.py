"""The live view: a run (or a replayed log) streams its channels and the G1's link poses through the
Foxglove SDK's WebSocket server; a plain WebSocket client speaking the SDK's protocol subscribes and
receives them."""

from __future__ import annotations

import asyncio
import base64
import json
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

from gvhc.runtime.log_reader import read_log
from gvhc.replay.live_view import SUBPROTOCOL
from tests.conftest import ROOT
from tests.replay_helpers import POLICY, gvhc, run_log

JSON_TOPICS = {"/state", "/command", "/timing", "/mode", "/ground_truth", "/policy", "/events"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def _collect(port: int, seconds: float, connect_within_s: float = 90.0) -> tuple[dict, dict[str, list[bytes]]]:
    """Connect (retrying while the server starts), subscribe to every advertised channel, and gather
    message payloads for ``seconds``: (channels by topic, payloads by topic)."""
    deadline = time.monotonic() + connect_within_s
    while True:
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None)
            break
        except OSError:
            assert time.monotonic() < deadline, f"no live view on port {port}"
            await asyncio.sleep(0.2)
    channels: dict[str, dict] = {}
    topic_of: dict[int, str] = {}
    got: dict[str, list[bytes]] = {}
    async with ws:
        assert ws.subprotocol == SUBPROTOCOL
        first = json.loads(await asyncio.wait_for(ws.recv(), 30))
        assert first["op"] == "serverInfo"
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                msg = await asyncio.wait_for(ws.recv(), 0.5)
            except (asyncio.TimeoutError, websockets.ConnectionClosed):
                continue
            if isinstance(msg, str):
                d = json.loads(msg)
                if d["op"] == "advertise":
                    subs = []
                    for c in d["channels"]:
                        channels[c["topic"]] = c
                        topic_of[len(topic_of) + 1] = c["topic"]
                        subs.append({"id": len(topic_of), "channelId": c["id"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                continue
            opcode, sub_id, _log_time = struct.unpack_from("<BIQ", msg)
            assert opcode == 1  # message data
            got.setdefault(topic_of[sub_id], []).append(msg[13:])
    return channels, got


def _proto(channel: dict):
    """The message class of a protobuf channel, from the schema the server advertised."""
    assert channel["encoding"] == "protobuf" and channel["schemaEncoding"] == "protobuf"
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))


def _check_robot_channels(channels: dict, got: dict[str, list[bytes]]) -> None:
    """/tf: every link's world pose, the pelvis where a standing G1's is; /robot: its capsules."""
    FrameTransforms = _proto(channels["/tf"])
    tf = FrameTransforms.FromString(got["/tf"][-1])
    frames = {t.child_frame_id: t for t in tf.transforms}
    assert len(frames) == 30 and {"pelvis", "torso_link", "left_ankle_roll_link", "right_wrist_yaw_link"} <= set(frames)
    assert all(t.parent_frame_id == "world" for t in tf.transforms)
    pelvis = frames["pelvis"].translation
    assert 0.6 < pelvis.z < 0.85
    foot = frames["left_ankle_roll_link"].translation
    assert foot.z < 0.15 and abs(foot.y - pelvis.y) < 0.3
    q = frames["pelvis"].rotation
    assert abs(q.x**2 + q.y**2 + q.z**2 + q.w**2 - 1.0) < 1e-6
    scene = _proto(channels["/robot"]).FromString(got["/robot"][0])
    ents = {e.frame_id: e for e in scene.entities}
    assert {"pelvis", "left_knee_link", "torso_link"} <= set(ents) <= set(frames)
    assert all(e.frame_locked for e in ents.values())
    assert sum(len(e.cylinders) for e in ents.values()) == 31 and sum(len(e.spheres) for e in ents.values()) == 64


def test_gvhc_run_live_streams_to_a_websocket_client(tmp_path: Path) -> None:
    port = free_port()
    log = tmp_path / "live.mcap"
    run = subprocess.Popen(
        [sys.executable, "-m", "gvhc.app.cli", "run", "--policy", str(POLICY), "--command", "vx=0.5",
         "--duration", "6", "--schedule", "stand@0,run@2", "--live", f"127.0.0.1:{port}", "--log", str(log),
         "--no-status"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        channels, got = asyncio.run(_collect(port, seconds=4.0))
    finally:
        out, err = run.communicate(timeout=120)
    assert run.returncode == 0, err
    assert f"live view: ws://127.0.0.1:{port}" in err
    assert JSON_TOPICS | {"/tf", "/robot"} <= set(channels)
    assert all(channels[t]["encoding"] == "json" for t in JSON_TOPICS)
    assert {"/state", "/command", "/timing", "/mode", "/ground_truth", "/tf", "/robot"} <= set(got)
    states = [json.loads(b) for b in got["/state"]]
    assert len(states) >= 20 and all(len(s["q"]) == 29 for s in states)
    ticks = [s["tick"] for s in states]
    assert ticks == sorted(ticks) and len(set(ticks)) == len(ticks)
    modes = {json.loads(b)["mode_name"] for b in got["/mode"]}
    assert "STAND" in modes
    _check_robot_channels(channels, got)
    # the live view stood in front of the log: the file is whole
    data = read_log(log)
    assert not data.truncated and data.summary is not None
    # it showed the modes the run went through; a damping on a stalled host (stale state) or the
    # end-of-run stop is the runtime's to decide, and then the log says why
    assert modes <= set(data.mode["mode_name"])
    if "DAMP" in modes:
        assert any(e["kind"] == "safety" for e in data.events)
    assert len(data.state["tick"]) == data.summary["ticks"] and len(data.policy["tick"]) > 0
    assert np.isfinite(data.policy["recurrent"]).all()


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return run_log(tmp_path_factory.mktemp("live") / "sim.mcap", duration=2.0, schedule="stand@0,run@0.6")


def test_replay_state_into_the_live_view(sim_log: Path) -> None:
    """A file plays into the same live view: ticks in order, the events with their reasons, the policy."""
    port = free_port()
    play = subprocess.Popen(
        [sys.executable, "-m", "gvhc.app.cli", "replay", str(sim_log), "--mode", "state", "--live", str(port),
         "--speed", "1", "--wait-client", "60"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        channels, got = asyncio.run(_collect(port, seconds=3.5))
    finally:
        out, err = play.communicate(timeout=120)
    assert play.returncode == 0, err
    log = read_log(sim_log)
    states = [json.loads(b) for b in got["/state"]]
    assert len(states) >= 20
    logged = {int(k): i for i, k in enumerate(log.state["tick"])}
    for s in states[:: max(1, len(states) // 10)]:  # each frame is the logged tick, exactly
        assert s["q"] == log.state["q"][logged[s["tick"]]].tolist()
    events = [json.loads(b) for b in got["/events"]]
    kinds = [(e["kind"], e["data"].get("to")) for e in events]
    assert ("mode", "RUN") in kinds
    assert any(e["kind"] == "safety" and e["data"]["message"] for e in events)
    policy = [json.loads(b) for b in got.get("/policy", [])]
    assert policy and all(len(p["obs"]) == 47 and len(p["action"]) == 12 for p in policy)
    _check_robot_channels(channels, got)
    assert "state replay: 2.00 s of log" in out


def test_live_endpoint_errors_are_one_line(tmp_path: Path) -> None:
    proc = gvhc("run", "--duration", "0.1", "--lockstep", "--live", "no-port")
    assert proc.returncode == 2 and "--live 'no-port': expected [HOST:]PORT" in proc.stderr
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        proc = gvhc("run", "--duration", "0.1", "--lockstep", "--live", str(port), "--log", tmp_path / "x.mcap")
    assert proc.returncode == 2 and "cannot listen" in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr
