"""The virtual G1: a MuJoCo G1 that behaves like the robot on the wire, for dry runs across processes.

Subscribes ``rt/lowcmd`` and publishes ``rt/lowstate`` at 500 Hz in real time (tick, IMU, motor states,
remote bytes). Applies per-motor PD from the last valid command for enabled motors; drops commands with
a bad CRC or the wrong ``mode_machine`` and counts them; goes to zero torque when commands stop for
longer than a timeout, as the robot does. The remote can be scripted or (over Zenoh) sent on a key.
Commands and states go between the transport's bytes and numpy through the codecs of
``bridges.unitree_hg`` (no IDL object per tick).
"""

from __future__ import annotations

import gc
import json
import signal
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from bridges.mujoco_bridge import MujocoBridge
from bridges.mujoco_model import SimOptions
from bridges.remote import BUTTONS, RemoteState, encode_remote
from bridges.sim_messages import KEY_REMOTE, TOPIC_GROUND_TRUTH, GroundTruth_, ground_truth_to_cdr
from bridges.transport import Transport, ZenohTransport
from bridges.unitree_hg import TOPIC_LOWCMD, TOPIC_LOWSTATE, LowCmd_, LowCmdCodec, LowState_, LowStateCodec
from gvhc_runtime.clock import WallClock
from gvhc_runtime.errors import BridgeError, ConfigError
from gvhc_runtime.records import JointCommand
from gvhc_runtime.robot_config import RobotConfig

REMOTE_HEAD = b"\x55\x51"  # a connected remote's header bytes are never both zero
PRESS_S = 0.2  # how long a scripted button is held


@dataclass(frozen=True, slots=True)
class RemoteEvent:
    t: float
    button: str | None = None  # pressed for PRESS_S
    stick: str | None = None  # lx, rx, ry, ly: set to value from t on
    value: float = 0.0


def parse_remote_script(text: str) -> list[RemoteEvent]:
    """``"start@1,a@4,ly=0.6@4.5,select@10"``: button presses and stick settings at times [s]."""
    out = []
    names = {b.lower(): b for b in BUTTONS}
    for item in filter(None, (x.strip() for x in text.split(","))):
        what, sep, at = item.partition("@")
        try:
            t = float(at)
        except ValueError:
            raise ConfigError(f"--remote item {item!r}: expected BUTTON@SECONDS or STICK=VALUE@SECONDS") from None
        if not sep:
            raise ConfigError(f"--remote item {item!r}: expected BUTTON@SECONDS or STICK=VALUE@SECONDS")
        if "=" in what:
            stick, _, v = what.partition("=")
            if stick not in ("lx", "rx", "ry", "ly"):
                raise ConfigError(f"--remote item {item!r}: stick must be lx, rx, ry or ly")
            out.append(RemoteEvent(t, stick=stick, value=float(v)))
        else:
            parts = what.split("+")
            for p in parts:
                if p.lower() not in names:
                    raise ConfigError(f"--remote item {item!r}: unknown button {p!r}; known: {', '.join(BUTTONS)}")
            for p in parts:
                out.append(RemoteEvent(t, button=names[p.lower()]))
    return sorted(out, key=lambda e: e.t)


class ScriptedRemote:
    def __init__(self, events: list[RemoteEvent]) -> None:
        self.events = events
        self.override: bytes | None = None  # 40 bytes received on the Zenoh key win over the script

    def bytes_at(self, t: float) -> bytes:
        if self.override is not None:
            return self.override
        held = {e.button for e in self.events if e.button and e.t <= t < e.t + PRESS_S}
        sticks = {"lx": 0.0, "rx": 0.0, "ry": 0.0, "ly": 0.0}
        for e in self.events:
            if e.stick and e.t <= t:
                sticks[e.stick] = e.value
        return encode_remote(RemoteState(**{b: True for b in held}, **sticks, head=REMOTE_HEAD))


@dataclass(slots=True)
class VirtualG1Stats:
    ticks: int = 0
    commands_received: int = 0
    commands_applied: int = 0
    dropped_bad_crc: int = 0  # wrong crc, or not a LowCmd_ at all
    dropped_mode_machine: int = 0
    invalid_samples: int = 0  # DDS samples without data (a commanding writer went away): skipped
    timeouts: int = 0
    zero_torque: bool = True
    last_command_t: float | None = None
    zero_torque_since_t: float | None = None
    t: float = 0.0
    max_lateness_s: float = 0.0
    stalls: int = 0  # times this process fell a whole period behind the wall clock
    stalled_s: float = 0.0
    events: list = field(default_factory=list)


class VirtualG1:
    """robot: config; transport: an opened DDS or Zenoh transport; mode_machine: what it reports and
    requires; cmd_timeout_s: commands older than this -> zero torque."""

    def __init__(self, robot: RobotConfig, transport: Transport, *, mode_machine: int | None = None,
                 cmd_timeout_s: float = 0.1, remote: ScriptedRemote | None = None, sim: SimOptions | None = None,
                 initial_pose: str = "default", status_path: Path | None = None, hang: bool = True,
                 release_after_s: float = 2.5) -> None:
        self.robot = robot
        self.sim = MujocoBridge(robot, sim or SimOptions(), lockstep=True, initial_pose=initial_pose)  # type: ignore[arg-type]
        self.mode_machine = robot.mode_machine if mode_machine is None else mode_machine
        self.cmd_timeout_s = cmd_timeout_s
        self.remote = remote or ScriptedRemote([])
        self.status_path = status_path
        self.stats = VirtualG1Stats()
        self._tr = transport
        self._pub_state = transport.publisher_bytes(TOPIC_LOWSTATE, LowState_)
        self._pub_gt = transport.publisher_bytes(TOPIC_GROUND_TRUTH, GroundTruth_)
        self._cmd = transport.subscribe_latest_bytes(TOPIC_LOWCMD, LowCmd_)
        self._cmd_codec = LowCmdCodec(robot.n)
        self._state_codec = LowStateCodec(robot.n)
        # the last command received, decoded in place; the sim's write copies it, so a command dropped
        # after decoding (wrong mode_machine) never reaches the motors
        self._rx_cmd = JointCommand.zero_torque(robot.n)
        if isinstance(transport, ZenohTransport):
            transport.subscribe_bytes(KEY_REMOTE, self._on_remote)
        self._limp = JointCommand.zero_torque(robot.n)
        self._stop = False
        # like a robot on its gantry: the base is held in its start pose until release_after_s after the
        # first command with stiffness, as an operator lowers the robot once it stands in the air
        self.hanging = hang
        self.release_after_s = release_after_s
        self._release_at: float | None = None
        self._hold = self.sim.data.qpos[:7].copy()

    def _on_remote(self, payload: bytes) -> None:
        if len(payload) == 40:
            self.remote.override = payload

    def stop(self, *_args) -> None:
        self._stop = True

    def _take_command(self, t: float) -> None:
        data = self._cmd.take()
        st = self.stats
        if data is None:
            return
        st.commands_received += 1
        cmd = self._rx_cmd
        try:
            info = self._cmd_codec.decode_into(data, cmd)
        except BridgeError:
            info = None
        if info is None or not info.crc_ok:
            st.dropped_bad_crc += 1
            return
        if info.mode_machine != self.mode_machine:
            st.dropped_mode_machine += 1
            return
        self.sim.write(cmd)
        if self.hanging and self._release_at is None and cmd.kp.max() > 0.0:
            self._release_at = t + self.release_after_s
        st.commands_applied += 1
        st.last_command_t = t
        if st.zero_torque:
            st.events.append({"t": t, "event": "commands"})
        st.zero_torque = False
        st.zero_torque_since_t = None

    def _watchdog(self, t: float) -> None:
        st = self.stats
        if st.zero_torque or st.last_command_t is None:
            return
        if t - st.last_command_t > self.cmd_timeout_s:
            self.sim.write(self._limp)
            st.zero_torque = True
            st.zero_torque_since_t = t
            st.timeouts += 1
            st.events.append({"t": t, "event": "zero_torque", "after_s": t - st.last_command_t})

    def write_status(self) -> None:
        self.stats.invalid_samples = self._cmd.invalid
        if self.status_path is not None:
            tmp = self.status_path.with_suffix(".tmp")
            tmp.write_text(json.dumps(asdict(self.stats)))
            tmp.replace(self.status_path)

    def run(self, duration_s: float | None = None, rate_hz: float = 500.0) -> VirtualG1Stats:
        """Serve in real time until duration_s (None: until SIGINT/SIGTERM or stop())."""
        signal.signal(signal.SIGTERM, self.stop)
        period = 1.0 / rate_hz
        clock = WallClock()
        st = self.stats
        k = 0  # simulated ticks; sim time is k * period
        skipped = 0  # wall-clock periods lost to stalls of this process
        next_status = 0.0
        # as in the runtime loop: no cyclic-GC pauses inside a tick (everything per tick is acyclic)
        gc.collect()
        gc.freeze()
        gc.disable()
        try:
            while not self._stop and (duration_s is None or k * period < duration_s):
                late = clock.wait_until((k + skipped) * period)
                if k > 250:  # after the first half second (imports, discovery)
                    st.max_lateness_s = max(st.max_lateness_s, late)
                t = k * period
                self._take_command(t)
                self._watchdog(t)
                self.sim.step_until(t)
                if self.hanging and self._release_at is not None and t >= self._release_at:
                    self.hanging = False
                    st.events.append({"t": t, "event": "lowered from the gantry"})
                if self.hanging:
                    d = self.sim.data
                    d.qpos[:7] = self._hold
                    d.qvel[:6] = 0.0
                state = self.sim.read()
                state.remote = self.remote.bytes_at(t)
                self._pub_state(self._state_codec.encode(state, mode_machine=self.mode_machine, tick=k & 0xFFFFFFFF))
                self._pub_gt(ground_truth_to_cdr(k & 0xFFFFFFFF, self.sim.ground_truth()))
                st.ticks = k + 1
                st.t = t
                if t >= next_status:
                    self.write_status()
                    next_status = t + 0.05
                    gc.collect(0)
                k += 1
                behind = clock.now() - (k + skipped) * period
                if behind > period:
                    # this process was stalled (on a shared VM the hypervisor does that for 10-100 ms): the
                    # simulated world stalls with it instead of jumping ahead under a stale command, so a
                    # dry run measures the runtime, not the host. The stall shows up as missing states.
                    skip = int(behind // period)
                    skipped += skip
                    st.stalls += 1
                    st.stalled_s += skip * period
        finally:
            gc.unfreeze()
            gc.enable()
            self.write_status()
        return st

    def close(self) -> None:
        self._tr.close()


def serve(robot: RobotConfig, transport: Transport, *, duration_s: float | None, **kw) -> VirtualG1Stats:
    vg = VirtualG1(robot, transport, **kw)
    signal.signal(signal.SIGINT, vg.stop)
    try:
        return vg.run(duration_s)
    finally:
        vg.close()
        time.sleep(0.01)
