"""The probe inside a run: its two controllers (pulses at damping, the excitation), the recorder every tick
goes to, the operator that aborts to damping on any safety verdict, and the bridge wrapper that undoes a
wiring fault the checks found (so the fits see the robot as configured)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gvhc.controllers.stand import StandController
from gvhc.probe.excitation import ExcitePlan, PulsePlan
from gvhc.robot.config import RobotConfig
from gvhc.runtime.contracts import Bridge, Clock, Machine
from gvhc.runtime.records import NO_STEP_INFO, BasePose, JointCommand, Mode, RobotState, StepInfo


class PulseController:
    """STAND's controller of the checks session: damping everywhere, the plan's torque pulses."""

    def __init__(self, plan: PulsePlan, q_lower: np.ndarray, q_upper: np.ndarray) -> None:
        self.plan = plan
        self._lo, self._hi = q_lower, q_upper
        self._tau = np.zeros(plan.kd.shape[0])
        self.t0: float | None = None

    def reset(self, state: RobotState) -> None:
        self.t0 = state.t

    def step(self, state: RobotState, out: JointCommand) -> StepInfo:
        out.set_damping(state.q, self.plan.kd, self._lo, self._hi)
        self.plan.torque(state.t - (self.t0 if self.t0 is not None else state.t), self._tau)
        np.copyto(out.tau, self._tau)
        return NO_STEP_INFO


class HangingStand:
    """STAND's controller of a fit session: the run's own jerk-limited move to the stand pose, for a robot that
    hangs all along. It never says it stands (no ``done``): no support polygon, so the balance rule, which
    judges a robot on its feet, stays out of it (from the IMU's attitude it would judge a hanging robot)."""

    def __init__(self, robot: RobotConfig, tick_dt: float) -> None:
        kp, kd = robot.gain_arrays("stand")
        self._inner = StandController(robot.q_default, kp, kd, robot.stand, tick_dt)

    def reset(self, state: RobotState) -> None:
        self._inner.reset(state)

    def step(self, state: RobotState, out: JointCommand) -> StepInfo:
        return self._inner.step(state, out)


class ExciteController:
    """RUN's controller of the fit session: the plan's targets and gains, dq* 0, no feed-forward."""

    def __init__(self, plan: ExcitePlan) -> None:
        self.plan = plan
        self.t0: float | None = None

    def reset(self, state: RobotState) -> None:
        self.t0 = state.t

    def step(self, state: RobotState, out: JointCommand) -> StepInfo:
        t = state.t - (self.t0 if self.t0 is not None else state.t)
        self.plan.command(t, out.q, out.kp, out.kd)
        out.dq.fill(0.0)
        out.tau.fill(0.0)
        return NO_STEP_INFO


@dataclass(slots=True)
class Recording:
    """Every tick of a run, as the runtime saw it: state (t: the runtime's clock, tick: the robot's), the command
    sent (5, n rows q, dq, tau, kp, kd), mode and safety level; ``fresh``: a new robot tick."""

    t: np.ndarray
    tick: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    acc: np.ndarray
    quat: np.ndarray
    cmd: np.ndarray  # (N, 5, n)
    mode: np.ndarray
    level: np.ndarray
    events: list = field(default_factory=list)

    @property
    def fresh(self) -> np.ndarray:
        f = np.ones(self.t.shape[0], dtype=bool)
        f[1:] = self.tick[1:] != self.tick[:-1]
        return f

    @property
    def after_previous(self) -> np.ndarray:
        """(N,) bool: this sample is the robot tick right after the previous sample's (what a fit pairing a
        torque with the state before it needs)."""
        f = np.zeros(self.t.shape[0], dtype=bool)
        f[1:] = self.tick[1:] == self.tick[:-1] + 1
        return f

    def index_at(self, t: float) -> int:
        return int(min(np.searchsorted(self.t, t), self.t.shape[0] - 1))


def save_recordings(path: Path, rec: Recording, sim: Recording, t0: float) -> None:
    """Both recordings of a session (measured, simulated) and the controller's start into one .npz."""
    arrays = {f"{side}_{k}": getattr(r, k) for side, r in (("measured", rec), ("simulated", sim))
              for k in ("t", "tick", "q", "dq", "tau", "acc", "quat", "cmd", "mode", "level")}
    np.savez_compressed(path, start_t=t0, **arrays)


def load_recordings(path: Path) -> tuple[Recording, Recording, float]:
    z = np.load(path)
    rec = [Recording(*(z[f"{side}_{k}"] for k in ("t", "tick", "q", "dq", "tau", "acc", "quat", "cmd", "mode",
                                                  "level"))) for side in ("measured", "simulated")]
    return rec[0], rec[1], float(z["start_t"])


class Recorder:
    """The run's TickLog: copies each tick into preallocated arrays; ``verdict``: the first safety verdict."""

    def __init__(self, n: int, capacity: int) -> None:
        self.n, self.cap, self.k = n, capacity, 0
        z = np.zeros
        self._t, self._tick = z(capacity), z(capacity, dtype=np.int64)
        self._q, self._dq, self._tau = z((capacity, n)), z((capacity, n)), z((capacity, n))
        self._acc, self._quat = z((capacity, 3)), z((capacity, 4))
        self._cmd = z((capacity, 5, n))
        self._mode, self._level = z(capacity, dtype=np.int8), z(capacity, dtype=np.int8)
        self.events: list[dict] = []
        self.verdict: dict | None = None

    def append(self, state: RobotState, cmd: JointCommand, mode: int, *, lateness_s: float, compute_s: float,
               overrun: bool, safety_level: int, **_: object) -> None:
        k = self.k
        if k >= self.cap:
            return
        self._t[k], self._tick[k] = state.t, state.tick
        self._q[k], self._dq[k], self._tau[k] = state.q, state.dq, state.tau_est
        self._acc[k], self._quat[k] = state.acc, state.quat_wxyz
        c = self._cmd[k]
        c[0], c[1], c[2], c[3], c[4] = cmd.q, cmd.dq, cmd.tau, cmd.kp, cmd.kd
        self._mode[k], self._level[k] = mode, safety_level
        if safety_level > 0 and self.verdict is None:
            self.verdict = {"t": state.t, "level": int(safety_level)}
        self.k = k + 1

    def event(self, t: float, kind: str, data: dict) -> None:
        self.events.append({"t": t, "kind": kind, **data})
        if kind == "safety" and (self.verdict is None or "code" not in self.verdict):
            self.verdict = {"t": t, **data}

    def close(self, summary: dict | None = None) -> None:
        pass

    def recording(self) -> Recording:
        k = self.k
        return Recording(self._t[:k].copy(), self._tick[:k].copy(), self._q[:k].copy(), self._dq[:k].copy(),
                         self._tau[:k].copy(), self._acc[:k].copy(), self._quat[:k].copy(), self._cmd[:k].copy(),
                         self._mode[:k].copy(), self._level[:k].copy(), list(self.events))


class AbortOnVerdict:
    """An operator: any safety verdict (a clamp included) ends the probe's driving: DAMP, and why."""

    def __init__(self, recorder: Recorder) -> None:
        self.recorder = recorder
        self.aborted: str | None = None

    def poll(self, t: float, machine: Machine, state: RobotState | None = None) -> None:
        v = self.recorder.verdict
        if v is None or self.aborted is not None:
            return
        self.aborted = f"safety verdict {v.get('code', 'level ' + str(v.get('level')))} at t={v['t']:.3f} s: " \
                       f"{v.get('message', '')}".rstrip(": ")
        machine.force(Mode.DAMP, f"probe: abort: {self.aborted}")


class Rewired:
    """The bridge contract with commands rewired: slot i of what the robot receives is sign[i] * slot src[i]
    of the runtime's command (targets and torque; gains unsigned). The identity until set."""

    def __init__(self, inner: Bridge, src: np.ndarray, sign: np.ndarray) -> None:
        self.inner = inner
        self._src, self._sign = src, sign
        self._out = JointCommand.zero_torque(src.shape[0])

    @property
    def clock(self) -> Clock:
        return self.inner.clock

    def read(self) -> RobotState | None:
        return self.inner.read()

    def write(self, cmd: JointCommand) -> None:
        p = self._out.packed
        for row, field_ in enumerate((cmd.q, cmd.dq, cmd.tau, cmd.kp, cmd.kd)):
            p[row] = field_[self._src]
        p[:3] *= self._sign
        self.inner.write(self._out)

    def ground_truth(self) -> BasePose | None:
        return self.inner.ground_truth()

    def close(self) -> None:
        self.inner.close()
