"""The log's channels, live, on the Foxglove SDK's WebSocket server (loopback unless told otherwise).

Topics and field names are the log's (``/state``, ``/command``, ``/timing``, ``/mode``, ``/policy``,
``/ground_truth``, ``/events``; JSON here, protobuf in the file), so one Foxglove layout serves a live
run and a log file alike. For the 3D panel two more: ``/tf`` (``foxglove.FrameTransforms``: the world
pose of every link, from forward kinematics of the tick's joints and pelvis pose) and ``/robot``
(``foxglove.SceneUpdate``: the G1's collision capsules, each locked to its link's frame; sent again to
every client that subscribes). Message log times are the wall clock at publishing; ``t`` in each
message is the run's own time. Foxglove quaternions are xyzw; everything here is converted from wxyz.

Clients speak the SDK's WebSocket protocol (subprotocol ``foxglove.sdk.v1``). One ``LiveView`` serves
one process: the live feed's child during ``gvhc run --live``, or ``gvhc replay --mode state --live``.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from gvhc.runtime.errors import ConfigError
from gvhc.runtime.log_schema import PROTO_CHANNELS
from gvhc.runtime.log_writer import to_json
from gvhc.robot.config import RobotConfig
from gvhc.runtime.spatial import quat_to_matrix
from gvhc.replay.frames import Frame
from gvhc.replay.kinematics import BodyPoses

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
SUBPROTOCOL = "foxglove.sdk.v1"
SCENE_EVERY_S = 5.0  # the robot's shapes are re-sent this often (and to every new subscriber)
ROBOT_RGBA = (0.55, 0.6, 0.68, 1.0)

_NUM, _VEC = {"type": "number"}, {"type": "array", "items": {"type": "number"}}
# topic -> JSON schema properties: the log's per-tick channels (log_schema.PROTO_CHANNELS) with their field
# names, less what a viewer of the tick stream does not plot (the remote's bytes, arrays that only some
# ticks carry), plus the events
_JSON_TYPES = {"bool": {"type": "boolean"}, "string": {"type": "string"}}
JSON_CHANNELS: dict[str, dict[str, Any]] = {
    topic: {f.name: _VEC if f.repeated else _JSON_TYPES.get(f.type, _NUM) for f in fields
            if f.type != "bytes" and not (f.flag and not f.optional)}
    for topic, (_, fields) in PROTO_CHANNELS.items()
} | {"/events": {"t": _NUM, "kind": {"type": "string"}, "data": {"type": "object"}}}


def parse_endpoint(text: str, where: str = "--live") -> tuple[str, int]:
    """``"[HOST:]PORT"`` -> (host, port); host 127.0.0.1 when left out."""
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host = DEFAULT_HOST
    host = host.strip("[]") or DEFAULT_HOST
    try:
        port = int(port_text)
    except ValueError:
        raise ConfigError(f"{where} {text!r}: expected [HOST:]PORT, e.g. 8765 or 127.0.0.1:8765") from None
    if not 0 <= port <= 65535:
        raise ConfigError(f"{where} {text!r}: port {port} outside 0..65535")
    return host, port


def _xyzw(q_wxyz: np.ndarray) -> dict[str, float]:
    return {"x": float(q_wxyz[1]), "y": float(q_wxyz[2]), "z": float(q_wxyz[3]), "w": float(q_wxyz[0])}


class _Listener:
    """Marks the scene for re-sending when a client subscribes to /robot (called on the server's thread)."""

    def __init__(self) -> None:
        self.scene_due = threading.Event()
        self.subscriptions = 0

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.subscriptions += 1
        if channel.topic == "/robot":
            self.scene_due.set()

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        return None


class LiveView:
    """A Foxglove WebSocket server publishing Frames and events; ``publish`` from one thread only."""

    def __init__(self, robot: RobotConfig, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                 name: str = "gvhc") -> None:
        import foxglove
        from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel

        self._fx = foxglove
        self._ctx = foxglove.Context()
        self._listener = _Listener()
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port, context=self._ctx,
                                                 server_listener=self._listener)
        except Exception as e:  # the SDK raises RuntimeError for a port in use or an unknown host
            raise ConfigError(f"live view {host}:{port}: cannot listen: {e}") from None
        self.host = host
        self._channels = {
            topic: foxglove.Channel(topic, schema={"type": "object", "properties": props}, context=self._ctx)
            for topic, props in JSON_CHANNELS.items()
        }
        self._tf = FrameTransformsChannel("/tf", context=self._ctx)
        self._scene = SceneUpdateChannel("/robot", context=self._ctx)
        self._bodies = BodyPoses(robot)
        self._scene_sent = -1e9
        self.frames = 0

    def wait_for_client(self, timeout_s: float) -> bool:
        """Block until some client has subscribed to a channel (True) or timeout_s passed (False)."""
        deadline = time.monotonic() + timeout_s
        while self._listener.subscriptions == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        return self._listener.subscriptions > 0

    @property
    def port(self) -> int:
        return int(self._server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    # ------------------------------------------------------------------ publishing

    def _log(self, topic: str, msg: dict, now_ns: int) -> None:
        ch = self._channels[topic]
        if ch.has_sinks():  # nobody listening: no encoding either
            ch.log(to_json(msg).encode(), log_time=now_ns)

    def publish(self, f: Frame) -> None:
        """One tick on every channel, and the link poses."""
        now_ns = time.time_ns()
        head = {"t": f.t, "tick": f.tick}
        state = {**head, "q": f.q.tolist(), "dq": f.dq.tolist(), "tau_est": f.tau_est.tolist(),
                 "quat_wxyz": f.quat_wxyz.tolist(), "gyro": f.gyro.tolist(), "acc": f.acc.tolist()}
        if f.base_height_m is not None:
            state["base_height_m"] = f.base_height_m
        self._log("/state", state, now_ns)
        self._log("/command", {**head, "q": f.cmd_q.tolist(), "dq": f.cmd_dq.tolist(), "tau": f.cmd_tau.tolist(),
                               "kp": f.cmd_kp.tolist(), "kd": f.cmd_kd.tolist()}, now_ns)
        self._log("/timing", {**head, "lateness_s": f.lateness_s, "compute_s": f.compute_s,
                              "overrun": f.overrun}, now_ns)
        self._log("/mode", {**head, "mode": f.mode, "mode_name": f.mode_name, "safety_level": f.safety_level},
                  now_ns)
        if f.obs is not None and f.action is not None:
            self.publish_policy(f.t, f.tick, f.obs, f.action, now_ns)
        if f.base_pos_w is not None and f.base_quat_wxyz is not None and f.base_lin_vel_b is not None:
            self._log("/ground_truth", {**head, "pos_w": f.base_pos_w.tolist(), "quat_wxyz": f.base_quat_wxyz.tolist(),
                                        "lin_vel_b": f.base_lin_vel_b.tolist()}, now_ns)
        self._publish_poses(f, now_ns)
        self.frames += 1

    def publish_policy(self, t: float, tick: int, obs: np.ndarray, action: np.ndarray,
                       now_ns: int | None = None) -> None:
        """One policy step on /policy."""
        self._log("/policy", {"t": t, "tick": tick, "obs": obs.tolist(), "action": action.tolist()},
                  time.time_ns() if now_ns is None else now_ns)

    def event(self, ev: dict) -> None:
        """A log event ({"t", "kind", "data"}): mode changes, safety verdicts, messages."""
        self._log("/events", ev, time.time_ns())

    def _publish_poses(self, f: Frame, now_ns: int) -> None:
        m = self._fx.messages
        if self._tf.has_sinks():
            pos, quat = self._bodies.poses(f.q, f.base_pos_w, f.base_quat_wxyz, f.quat_wxyz, f.base_height_m)
            stamp = m.Timestamp(now_ns // 1_000_000_000, now_ns % 1_000_000_000)
            self._tf.log(m.FrameTransforms(transforms=[
                m.FrameTransform(timestamp=stamp, parent_frame_id="world", child_frame_id=name,
                                 translation=m.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                                 rotation=m.Quaternion(**_xyzw(q)))
                for name, p, q in zip(self._bodies.names, pos, quat, strict=True)
            ]), log_time=now_ns)  # fmt: skip
        wall = now_ns / 1e9
        if self._listener.scene_due.is_set() or wall - self._scene_sent >= SCENE_EVERY_S:
            self._listener.scene_due.clear()
            self._scene_sent = wall
            if self._scene.has_sinks():
                self._scene.log(self._scene_update(now_ns), log_time=now_ns)

    def _scene_update(self, now_ns: int) -> Any:
        """One entity per link, in the link's frame: capsules as a cylinder and two spheres."""
        m = self._fx.messages
        stamp = m.Timestamp(now_ns // 1_000_000_000, now_ns % 1_000_000_000)
        color = m.Color(r=ROBOT_RGBA[0], g=ROBOT_RGBA[1], b=ROBOT_RGBA[2], a=ROBOT_RGBA[3])
        by_body: dict[str, tuple[list, list]] = {name: ([], []) for name in self._bodies.names}
        for s in self._bodies.shapes():
            cylinders, spheres = by_body[s.body]
            R = quat_to_matrix(s.quat_wxyz)
            d = 2.0 * s.radius
            for end in ((-1.0, 1.0) if s.kind == "capsule" else (0.0,)):
                c = s.pos + R[:, 2] * (end * s.half_length)
                spheres.append(m.SpherePrimitive(pose=m.Pose(position=m.Vector3(x=c[0], y=c[1], z=c[2]),
                                                             orientation=m.Quaternion(w=1.0)),
                                                 size=m.Vector3(x=d, y=d, z=d), color=color))
            if s.kind == "capsule":  # Foxglove's cylinder axis is its z axis, as MuJoCo's capsule's
                cylinders.append(m.CylinderPrimitive(
                    pose=m.Pose(position=m.Vector3(x=s.pos[0], y=s.pos[1], z=s.pos[2]),
                                orientation=m.Quaternion(**_xyzw(s.quat_wxyz))),
                    size=m.Vector3(x=d, y=d, z=2.0 * s.half_length), bottom_scale=1.0, top_scale=1.0, color=color))
        return m.SceneUpdate(entities=[
            m.SceneEntity(timestamp=stamp, frame_id=name, id=f"g1/{name}", frame_locked=True,
                          cylinders=cyl, spheres=sph)
            for name, (cyl, sph) in by_body.items() if cyl or sph
        ])  # fmt: skip

    def close(self) -> None:
        self._server.stop()


