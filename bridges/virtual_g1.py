"""The virtual G1: a MuJoCo G1 that behaves like the robot on the wire, for dry runs across processes.

Subscribes ``rt/lowcmd`` and publishes ``rt/lowstate`` at 500 Hz in real time (tick, IMU, motor states,
remote bytes). Applies per-motor PD from the last valid command; goes to zero torque when commands stop for
longer than a timeout, as the robot does. The remote can be scripted or (over Zenoh) sent on a key.
Commands and states go between the transport's bytes and numpy through the codecs of
``bridges.unitree_hg`` (no IDL object per tick).

A command is checked as careful firmware would, stricter where the real robot's behaviour is unknown, and
is applied whole or not at all (the last valid command stays in force until the command timeout):

* a bad CRC or the wrong ``mode_machine``: dropped and counted (what the G1 does);
* ``mode_pr`` other than 0 (1: AB, the ankle and waist motors A/B commanded directly): refused;
* for each enabled motor: q, dq, tau, kp, kd finite and in range (``FirmwareLimits``); a motor mode other
  than 0 or 1: refused. Refusals are counted per reason, the last one is named (motor, value, writer),
  and stderr gets the first of each reason at once and then counts every few seconds.

Several writers on ``rt/lowcmd``: only the first writer whose command was applied commands the robot,
until its commands time out (it went away or stalled: the robot goes limp then, and the next valid
command from any writer takes over); every other writer is counted and named (DDS: the writer's GUID;
Zenoh: its source info, which this project's publishers attach and Zenoh itself does not).

The gantry (``GantryMode``): "hold" keeps the base in its start pose for the whole run; "release-after"
(default, 2.5 s) lowers the robot that long after the first standing command, and only into a standing
command (every leg motor stiff), never while the command in force is limp or damping; "none": no gantry.
While held, the accelerometer reads what an IMU on a held robot reads (+g, up, in its frame); MuJoCo's
accelerometer would read free fall there (the base is put back in place after each step, not held by a
force), so that reading is replaced. In free motion MuJoCo's accelerometer is the IMU's.

The robot config's ``command_delay_s`` holds an accepted command that long before the motors take it, and its
``sim_wiring`` (a test's perturbed robot) swaps or sign-flips motors behind the wire (bridges/command_path.py)
and turns its IMU (bridges/imu_mount.py).
"""

from __future__ import annotations

import gc
import json
import math
import signal
import sys
import time
from collections.abc import Hashable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Literal, NamedTuple, TextIO

import mujoco
import numpy as np

from gvhc.bridges.command_path import CommandPath
from gvhc.bridges.imu_mount import ImuMount
from gvhc.bridges.mujoco_bridge import MujocoBridge
from gvhc.robot.mujoco_model import SimOptions
from gvhc.bridges.remote import BUTTONS, RemoteState, encode_remote
from gvhc.bridges.sim_messages import KEY_REMOTE, TOPIC_GROUND_TRUTH, GroundTruth_, ground_truth_to_cdr
from gvhc.bridges.transport import Transport, ZenohTransport
from gvhc.bridges.unitree_hg import TOPIC_LOWCMD, TOPIC_LOWSTATE, LowCmd_, LowCmdCodec, LowCmdInfo, LowState_, \
    LowStateCodec  # fmt: skip
from gvhc.runtime.clock import WallClock
from gvhc.runtime.realtime import host_steal_s
from gvhc.runtime.status_file import StatusFile
from gvhc.runtime.errors import BridgeError, ConfigError
from gvhc.runtime.records import JointCommand
from gvhc.robot.config import RobotConfig

REMOTE_HEAD = b"\x55\x51"  # a connected remote's header bytes are never both zero
PRESS_S = 0.2  # how long a scripted button is held

GantryMode = Literal["none", "hold", "release-after"]
GANTRY_MODES: tuple[str, ...] = ("none", "hold", "release-after")
REPORT_EVERY_S = 5.0  # stderr: after the first of each kind, counts at most this often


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



# -- what the firmware accepts ----------------------------------------------------------------------------

FIELDS = ("q", "dq", "tau", "kp", "kd")  # the rows of a packed JointCommand
# A target this far beyond a joint's limit is no target a careful driver follows (the runtime clamps to the
# limits; its damping sends the measured position clipped into them). 0.1 rad: the runtime's hard margin.
Q_MARGIN_RAD = 0.1
# dq and tau may sit exactly at their limit: the float32 of a limit can round up by ~1e-7; 1 % is room for that
RATE_TOLERANCE = 1.01
# Unitree documents no kp/kd range for the G1's drivers. The gains seen in Unitree's examples and in every
# configuration here stay at or below kp 300 / kd 6 (robot stand and damping gains; policies' hold gains up
# to kp 500 for stiff arms in simulation). Four times the robot config's largest (kp 1200, kd 24 for the G1)
# admits all of them with room and refuses what is plainly wrong: 1e6, a degree/radian mix-up (x57).
GAIN_CEILING_FACTOR = 4.0
# "standing" for the gantry: every leg motor at least this fraction of its stand kp. Policies' leg gains go
# down to ~10 % of it (a tracking policy's ankles: kp = armature w^2 ~ 28 against a stand kp of 300);
# limp and damping are kp 0.
STANDING_KP_FRACTION = 0.05
LEG_WORDS = ("hip", "knee", "ankle")  # joints of the legs, by name (the robot config marks no limbs)


class Refusal(NamedTuple):
    reason: str  # e.g. kp_range, q_nonfinite, mode_pr_ab, motor_mode
    motor: str  # joint name, or the message-level field (mode_pr)
    value: float


@dataclass(frozen=True, slots=True)
class FirmwareLimits:
    """(5, n) bounds per field row (q, dq, tau, kp, kd) and motor: a value outside [lo, hi], or not a
    number, is refused."""

    lo: np.ndarray
    hi: np.ndarray
    kp_max: float
    kd_max: float


def firmware_limits(robot: RobotConfig) -> FirmwareLimits:
    kp_max = GAIN_CEILING_FACTOR * max(max(g.kp) for g in robot.gains.values())
    kd_max = GAIN_CEILING_FACTOR * max([max(g.kd) for g in robot.gains.values()] + [max(robot.damping_kd)])
    n = robot.n
    vel, eff = robot.velocity_limit * RATE_TOLERANCE, robot.effort_limit * RATE_TOLERANCE
    lo = np.stack([robot.q_lower - Q_MARGIN_RAD, -vel, -eff, np.zeros(n), np.zeros(n)])
    hi = np.stack([robot.q_upper + Q_MARGIN_RAD, vel, eff, np.full(n, kp_max), np.full(n, kd_max)])
    return FirmwareLimits(lo, hi, kp_max, kd_max)


class CommandCheck:
    """The per-motor checks of a decoded command: a few numpy calls into preallocated arrays when all is
    well (the comparisons are False for NaN, so a non-finite value fails the range check too); the reasons
    are worked out only for a command that fails."""

    def __init__(self, robot: RobotConfig) -> None:
        self.limits = firmware_limits(robot)
        self._names = robot.joint_names
        n = robot.n
        self._ok = np.empty((5, n), dtype=bool)
        self._tmp = np.empty((5, n), dtype=bool)
        self._off = np.empty(n, dtype=bool)

    def refusals(self, cmd: JointCommand, info: LowCmdInfo) -> list[Refusal]:
        """Why cmd (decoded with info) must not be applied; empty when it may."""
        out: list[Refusal] = []
        if info.mode_pr != 0:
            reason = "mode_pr_ab" if info.mode_pr == 1 else "mode_pr_unknown"
            out.append(Refusal(reason, "mode_pr", float(info.mode_pr)))
        modes = info.modes
        if int(modes.max()) > 1:
            i = int(np.argmax(modes > 1))
            out.append(Refusal("motor_mode", self._names[i], float(modes[i])))
        p = _fields(cmd)
        ok, lim = self._ok, self.limits
        np.greater_equal(p, lim.lo, out=ok)
        np.less_equal(p, lim.hi, out=self._tmp)
        ok &= self._tmp
        np.equal(modes, 0, out=self._off)
        ok |= self._off  # a disabled motor's fields are not used
        if not ok.all():
            out.extend(self._explain(p, ok))
        return out

    def _explain(self, p: np.ndarray, ok: np.ndarray) -> list[Refusal]:
        out = []
        for row, name in enumerate(FIELDS):
            bad = np.flatnonzero(~ok[row])
            if bad.size == 0:
                continue
            values = p[row, bad]
            finite = np.isfinite(values)
            if not finite.all():
                k = int(np.argmin(finite))
                out.append(Refusal(f"{name}_nonfinite", self._names[bad[k]], float(values[k])))
            if finite.any():
                k = int(np.argmax(finite))
                out.append(Refusal(f"{name}_range", self._names[bad[k]], float(values[k])))
        return out

    def neutralise_disabled(self, cmd: JointCommand) -> None:
        """A disabled motor's targets as zeros: the decode zeroes its gains and torque, but the sim's PD law
        multiplies its q and dq by those zeros, and 0 * NaN is NaN. Call after refusals()."""
        np.copyto(cmd.q, 0.0, where=self._off)
        np.copyto(cmd.dq, 0.0, where=self._off)


def _fields(cmd: JointCommand) -> np.ndarray:
    if cmd.packed is not None:
        return cmd.packed
    return np.stack([cmd.q, cmd.dq, cmd.tau, cmd.kp, cmd.kd])


def _json_number(v: float) -> float | str:
    """JSON has no NaN or infinity: those as text ("nan", "inf", "-inf")."""
    return v if math.isfinite(v) else str(v)


# -- stderr, rate-limited -----------------------------------------------------------------------------

class RateLimitedReport:
    """The first event of each kind goes to the stream at once, with its detail; after that only counts,
    one line at most every period_s (at 500 Hz one line per packet would be the log)."""

    def __init__(self, stream: TextIO | None = None, period_s: float = REPORT_EVERY_S) -> None:
        self._stream = stream
        self._period = period_s
        self._seen: set[str] = set()
        self._pending: dict[str, int] = {}
        self._next_t = 0.0

    def note(self, kind: str, t: float, detail: str) -> None:
        if kind not in self._seen:
            self._seen.add(kind)
            self._say(f"t={t:.3f} s: {detail}")
            self._next_t = max(self._next_t, t + self._period)
        else:
            self._pending[kind] = self._pending.get(kind, 0) + 1

    def flush(self, t: float, force: bool = False) -> None:
        if self._pending and (force or t >= self._next_t):
            counts = ", ".join(f"{k} {v}" for k, v in sorted(self._pending.items()))
            self._say(f"t={t:.3f} s: since the last report: {counts}")
            self._pending.clear()
            self._next_t = t + self._period

    def _say(self, line: str) -> None:
        stream = self._stream if self._stream is not None else sys.stderr
        print(f"virtual G1: {line}", file=stream, flush=True)


# -- writers ----------------------------------------------------------------------------------------------

@dataclass(slots=True)
class WriterRecord:
    """One rt/lowcmd writer as the virtual G1 saw it."""

    identity: str
    first_t: float
    last_t: float
    samples: int = 0
    applied: int = 0
    refused: int = 0  # by the checks (a bad CRC or mode_machine is counted apart)
    ignored: int = 0  # not considered: another writer was commanding


# -- the gantry ---------------------------------------------------------------------------------------------

class Gantry:
    """Where the base hangs, and when it is lowered. ``standing(cmd)``: every leg motor at least
    STANDING_KP_FRACTION of its stand kp."""

    def __init__(self, robot: RobotConfig, mode: GantryMode, release_after_s: float) -> None:
        if mode not in GANTRY_MODES:
            raise ConfigError(f"gantry {mode!r}: expected one of {', '.join(GANTRY_MODES)}")
        if not release_after_s >= 0.0:
            raise ConfigError(f"gantry release after {release_after_s} s: expected >= 0")
        self.mode = mode
        self.release_after_s = release_after_s
        self.hanging = mode != "none"
        self.release_at: float | None = None  # set by the first standing command
        self.released_t: float | None = None
        legs = np.array([any(w in name for w in LEG_WORDS) for name in robot.joint_names]) & ~robot.locked_mask
        self._legs = np.flatnonzero(legs)
        self._min_kp = STANDING_KP_FRACTION * robot.gain_arrays("stand")[0][self._legs]

    def standing(self, cmd: JointCommand) -> bool:
        return bool(np.all(cmd.kp[self._legs] >= self._min_kp))

    def commanded(self, standing: bool, t: float) -> None:
        """A command was applied; standing: it stands (the release clock starts at the first that does)."""
        if standing and self.release_at is None and self.mode == "release-after" and self.hanging:
            self.release_at = t + self.release_after_s

    def waiting(self, t: float) -> bool:
        return self.hanging and self.release_at is not None and t >= self.release_at

    def lower_now(self, t: float, standing_in_force: bool) -> bool:
        """True once, when the robot is lowered: its time has come and the command in force stands."""
        if not (self.waiting(t) and standing_in_force):
            return False
        self.hanging = False
        self.released_t = t
        return True


@dataclass(slots=True)
class VirtualG1Stats:
    ticks: int = 0
    commands_received: int = 0  # samples with data, from every writer
    commands_applied: int = 0
    dropped_bad_crc: int = 0  # wrong crc, or not a LowCmd_ at all
    dropped_mode_machine: int = 0
    commands_refused: int = 0  # by the checks; each reason of a refused command counted in refused
    refused: dict = field(default_factory=dict)  # reason -> commands refused for it
    last_refusal: dict | None = None  # t, reason, motor, value, writer, reasons (all of that command)
    invalid_samples: int = 0  # DDS samples without data (a commanding writer went away): skipped
    commander: str | None = None  # the writer whose commands are applied (None: none in force)
    other_writer_samples: int = 0  # samples of other writers while one was commanding: not considered
    writers: dict = field(default_factory=dict)  # identity -> WriterRecord fields
    timeouts: int = 0
    zero_torque: bool = True
    last_command_t: float | None = None
    zero_torque_since_t: float | None = None
    gantry: str = "release-after"
    hanging: bool = True
    gantry_release_at_t: float | None = None  # when the release is due (the first standing command + S)
    gantry_released_t: float | None = None
    t: float = 0.0
    max_lateness_s: float = 0.0
    stalls: int = 0  # times this process fell a whole period behind the wall clock
    stalled_s: float = 0.0
    # seconds the hypervisor took this process's CPUs away over the run so far (/proc/stat steal; None:
    # unknown): a stall it covers was the host's, not this process's
    host_steal_s: float | None = None
    events: list = field(default_factory=list)


class VirtualG1:
    """robot: config; transport: an opened DDS or Zenoh transport; mode_machine: what it reports and
    requires; cmd_timeout_s: commands older than this -> zero torque. gantry: GantryMode (hang=False is
    "none"), release_after_s: for "release-after"; gantry_lift_m: the base hangs this much above its standing
    height (0: the feet touch the floor). stderr: where the rate-limited reports go."""

    def __init__(self, robot: RobotConfig, transport: Transport, *, mode_machine: int | None = None,
                 cmd_timeout_s: float = 0.1, remote: ScriptedRemote | None = None, sim: SimOptions | None = None,
                 initial_pose: str = "default", status_path: Path | None = None, hang: bool = True,
                 gantry: GantryMode = "release-after", release_after_s: float = 2.5,
                 gantry_lift_m: float = 0.0, stderr: TextIO | None = None) -> None:
        self.robot = robot
        self.sim = MujocoBridge(robot, sim or SimOptions(), lockstep=True, initial_pose=initial_pose)  # type: ignore[arg-type]
        self._dt = float(self.sim.model.opt.timestep)
        self.mode_machine = robot.mode_machine if mode_machine is None else mode_machine
        self.cmd_timeout_s = cmd_timeout_s
        self.remote = remote or ScriptedRemote([])
        self.status_path = status_path
        self._status_file = StatusFile(status_path) if status_path is not None else None
        self.gantry = Gantry(robot, gantry if hang else "none", release_after_s)
        self.stats = VirtualG1Stats(gantry=self.gantry.mode, hanging=self.gantry.hanging)
        self._tr = transport
        self._pub_state = transport.publisher_bytes(TOPIC_LOWSTATE, LowState_)
        self._pub_gt = transport.publisher_bytes(TOPIC_GROUND_TRUTH, GroundTruth_)
        self._cmd = transport.subscribe_writers_bytes(TOPIC_LOWCMD, LowCmd_)
        self._cmd_codec = LowCmdCodec(robot.n)
        self._state_codec = LowStateCodec(robot.n)
        self._check = CommandCheck(robot)
        self._report = RateLimitedReport(stderr)
        # the last command received, decoded in place; the sim's write copies it, so a command dropped
        # after decoding (wrong mode_machine, refused) never reaches the motors
        self._rx_cmd = JointCommand.zero_torque(robot.n)
        if isinstance(transport, ZenohTransport):
            transport.subscribe_bytes(KEY_REMOTE, self._on_remote)
        self._limp = JointCommand.zero_torque(robot.n)
        self._stop = False
        self._writers: dict[Hashable, WriterRecord] = {}
        self._commander: Hashable | None = None
        self._standing_in_force = False
        if not 0.0 <= gantry_lift_m <= 1.0:
            raise ConfigError(f"gantry lift {gantry_lift_m} m: expected 0 .. 1")
        if gantry_lift_m > 0.0 and self.gantry.hanging:
            # hung higher than standing: the feet swing free (a gantry for probing); lowered, it drops that far
            self.sim.data.qpos[2] += gantry_lift_m
            mujoco.mj_forward(self.sim.model, self.sim.data)
        self._hold = self.sim.data.qpos[:7].copy()
        # the robot config's command_delay_s and sim_wiring between an accepted command and the motors
        self._path = CommandPath(robot, 0.002)
        self._imu = ImuMount(robot)  # its sim_wiring.imu_rpy_deg
        self._acc_held = self._held_specific_force()

    def _held_specific_force(self) -> np.ndarray:
        """What the IMU reads while the base is held still: the specific force a - g with a = 0, i.e. -g
        (+9.81 up), in the IMU site's frame at the start pose (the sim is at that pose now)."""
        m, d = self.sim.model, self.sim.data
        site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, self.robot.imu_site)
        R_world_site = d.site_xmat[site].reshape(3, 3)
        return R_world_site.T @ -m.opt.gravity

    def _on_remote(self, payload: bytes) -> None:
        if len(payload) == 40:
            self.remote.override = payload

    def stop(self, *_args) -> None:
        self._stop = True

    # -- commands -------------------------------------------------------------------------------------
    def _take_commands(self, t: float) -> None:
        """Every sample since the last tick, oldest first: the commanding writer's are checked and applied
        in order (the last valid one stays in force); other writers' are counted."""
        for writer, data in self._cmd.take():
            rec = self._writer(writer, t)
            rec.samples += 1
            rec.last_t = t
            self.stats.commands_received += 1
            if self._commander is not None and writer != self._commander:
                self._ignore(rec, t)
                continue
            self._consider(writer, rec, data, t)

    def _writer(self, writer: Hashable, t: float) -> WriterRecord:
        rec = self._writers.get(writer)
        if rec is None:
            rec = self._writers[writer] = WriterRecord(self._cmd.identity(writer), t, t)
        return rec

    def _ignore(self, rec: WriterRecord, t: float) -> None:
        rec.ignored += 1
        self.stats.other_writer_samples += 1
        if rec.ignored == 1:  # each further writer named once, when first ignored
            commander = self._writers[self._commander].identity  # type: ignore[index]
            self.stats.events.append({"t": t, "event": "other writer", "writer": rec.identity})
            self._report.note(f"other_writer {rec.identity}", t, f"another writer on {TOPIC_LOWCMD}: "
                              f"{rec.identity}; its commands are ignored while {commander} commands")
        else:
            self._report.note(f"other_writer {rec.identity}", t, "")

    def _consider(self, writer: Hashable, rec: WriterRecord, data: bytes, t: float) -> None:
        st = self.stats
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
        refusals = self._check.refusals(cmd, info)
        if refusals:
            self._refuse(rec, refusals, t)
            return
        self._check.neutralise_disabled(cmd)
        if self._path.passthrough():
            self.sim.write(cmd)
        else:
            self._path.push(cmd)
        self._standing_in_force = self.gantry.standing(cmd)
        self.gantry.commanded(self._standing_in_force, t)
        rec.applied += 1
        if self._commander is None:
            self._commander = writer
            st.events.append({"t": t, "event": "commander", "writer": rec.identity})
        st.commands_applied += 1
        st.last_command_t = t
        if st.zero_torque:
            st.events.append({"t": t, "event": "commands"})
        st.zero_torque = False
        st.zero_torque_since_t = None

    def _refuse(self, rec: WriterRecord, refusals: list[Refusal], t: float) -> None:
        st = self.stats
        st.commands_refused += 1
        rec.refused += 1
        for r in refusals:
            st.refused[r.reason] = st.refused.get(r.reason, 0) + 1
        first = refusals[0]
        st.last_refusal = {"t": t, "reason": first.reason, "motor": first.motor,
                           "value": _json_number(first.value), "writer": rec.identity,
                           "reasons": [r.reason for r in refusals]}
        for r in refusals:
            self._report.note(r.reason, t, f"refused a command from {rec.identity}: {r.reason} "
                              f"({r.motor} = {r.value!r}); the last valid command stays in force")

    def _watchdog(self, t: float) -> None:
        st = self.stats
        if st.zero_torque or st.last_command_t is None:
            return
        if t - st.last_command_t > self.cmd_timeout_s:
            self.sim.write(self._limp)
            self._path.clear()
            self._standing_in_force = False
            st.zero_torque = True
            st.zero_torque_since_t = t
            st.timeouts += 1
            st.events.append({"t": t, "event": "zero_torque", "after_s": t - st.last_command_t})
            if self._commander is not None:  # it went away or stalled: the next valid command takes over
                st.events.append({"t": t, "event": "commander timed out",
                                  "writer": self._writers[self._commander].identity})
                self._commander = None

    # -- physics ----------------------------------------------------------------------------------------
    def _advance(self, t: float) -> None:
        """Physics up to t (half a step of tolerance, as MujocoBridge.step_until); a hanging base is put
        back after every step, so it never falls between two ticks."""
        sim = self.sim
        target = t - 0.5 * self._dt
        while sim.sim_time < target:
            sim.step()
            if self.gantry.hanging:
                d = sim.data
                d.qpos[:7] = self._hold
                d.qvel[:6] = 0.0

    def _lower_if_due(self, t: float) -> None:
        if self.gantry.lower_now(t, self._standing_in_force):
            self.stats.events.append({"t": t, "event": "lowered from the gantry"})

    def write_status(self) -> None:
        st = self.stats
        st.invalid_samples = self._cmd.invalid
        st.commander = None if self._commander is None else self._writers[self._commander].identity
        st.writers = {rec.identity: asdict(rec) for rec in self._writers.values()}
        g = self.gantry
        st.hanging, st.gantry_release_at_t, st.gantry_released_t = g.hanging, g.release_at, g.released_t
        if self._status_file is not None:  # written by a background thread: the loop never waits on the disk
            self._status_file.submit(json.dumps(asdict(st)))

    def run(self, duration_s: float | None = None, rate_hz: float = 500.0) -> VirtualG1Stats:
        """Serve in real time until duration_s (None: until SIGINT/SIGTERM or stop())."""
        signal.signal(signal.SIGTERM, self.stop)
        period = 1.0 / rate_hz
        st = self.stats
        k = 0  # simulated ticks; sim time is k * period
        skipped = 0  # wall-clock periods lost to stalls of this process
        next_status = 0.0
        t = 0.0
        steal0 = host_steal_s()
        # as in the runtime loop: no cyclic-GC pauses inside a tick (everything per tick is acyclic)
        gc.collect()
        gc.freeze()
        gc.disable()
        # time zero after the collection: its 10-20 ms would otherwise be the first tick's, counted as a stall
        clock = WallClock()
        try:
            while not self._stop and (duration_s is None or k * period < duration_s):
                late = clock.wait_until((k + skipped) * period)
                if k > 250:  # after the first half second (imports, discovery)
                    st.max_lateness_s = max(st.max_lateness_s, late)
                t = k * period
                self._take_commands(t)
                due = self._path.due()
                if due is not None:
                    self.sim.write(due)
                self._watchdog(t)
                self._lower_if_due(t)
                self._advance(t)
                state = self.sim.read()
                if self.gantry.hanging:
                    state.acc[:] = self._acc_held
                self._imu.apply(state)
                state.remote = self.remote.bytes_at(t)
                self._pub_state(self._state_codec.encode(state, mode_machine=self.mode_machine, tick=k & 0xFFFFFFFF))
                self._pub_gt(ground_truth_to_cdr(k & 0xFFFFFFFF, self.sim.ground_truth()))
                st.ticks = k + 1
                st.t = t
                if t >= next_status:
                    self.write_status()
                    self._report.flush(t)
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
                    steal = host_steal_s()
                    if steal is not None and steal0 is not None:
                        st.host_steal_s = steal - steal0
        finally:
            gc.unfreeze()
            gc.enable()
            steal = host_steal_s()
            if steal is not None and steal0 is not None:
                st.host_steal_s = steal - steal0
            self.write_status()
            if self._status_file is not None:
                self._status_file.close()  # the last status is on disk when run() returns
            self._report.flush(t, force=True)
        return st

    def close(self) -> None:
        if self._status_file is not None:
            self._status_file.close()
        self._tr.close()


def serve(robot: RobotConfig, transport: Transport, *, duration_s: float | None, **kw) -> VirtualG1Stats:
    vg = VirtualG1(robot, transport, **kw)
    signal.signal(signal.SIGINT, vg.stop)
    try:
        return vg.run(duration_s)
    finally:
        vg.close()
        time.sleep(0.01)


def parse_gantry(words: list[str]) -> tuple[GantryMode, float]:
    """``--gantry`` words -> (mode, release_after_s): ``hold``, ``none``, ``release-after [S]`` (S: 2.5)."""
    mode, rest = (words[0], words[1:]) if words else ("release-after", [])
    if mode not in GANTRY_MODES or (rest and mode != "release-after") or len(rest) > 1:
        raise ConfigError(f"--gantry {' '.join(words)}: expected hold, none or release-after SECONDS")
    try:
        seconds = float(rest[0]) if rest else 2.5
    except ValueError:
        raise ConfigError(f"--gantry {' '.join(words)}: {rest[0]!r} is no number of seconds") from None
    return mode, seconds  # type: ignore[return-value]
