"""Every contract of the runtime in one place: what the loop assumes of a clock, a bridge (and of a
simulator's extras), a controller, the mode machine, an operator, the safety gate and the tick log.

The loop receives implementations of these and imports none of them. Ownership of buffers is part of each
contract: a bridge may refill one state in place, a controller fills the loop's one command buffer, safety
corrects that buffer in place, a bridge and a log copy what they need and keep no reference.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from gvhc.runtime.records import BasePose, JointCommand, Mode, RobotState, StepInfo


class Clock(Protocol):
    """Seconds since the clock started; scheduling against it is absolute (t_k = t_0 + k period)."""

    def now(self) -> float:
        ...

    def wait_until(self, t: float) -> float:
        """Block until time t; return how late [s] it returned (>= 0)."""
        ...


@runtime_checkable
class Bridge(Protocol):
    """How the runtime reaches a robot, real or simulated: these few members and nothing else."""

    @property
    def clock(self) -> Clock:
        """The clock the loop schedules against: simulation time in lockstep, wall time otherwise."""
        ...

    def read(self) -> RobotState | None:
        """The latest state, or None when no fresh state arrived since the last read.

        A bridge may return the same RobotState object at every read, refilled in place (the hot path
        allocates nothing): it is valid until the next read that returns a state; copy it to keep it."""
        ...

    def write(self, cmd: JointCommand) -> None:
        """Send one command; the motors apply it until the next one (or their own timeout).

        ``cmd`` is the caller's buffer, reused next tick: the bridge copies or encodes what it needs now
        and keeps no reference to it."""
        ...

    def ground_truth(self) -> BasePose | None:
        """Base pose from a simulator, for evaluation only; None on a real robot. Like read(), the
        returned object may be refilled at the next call."""
        ...

    def close(self) -> None:
        ...


@runtime_checkable
class SimBridge(Bridge, Protocol):
    """A simulated robot's extras, for tools that perturb or inspect the simulation (fault injection,
    ``gvhc check``, the synthetic renderer): never used by the loop. The MuJoCo bridge has them; a
    wrapper that needs them says so by taking a SimBridge."""

    model: object  # mujoco.MjModel
    data: object  # mujoco.MjData
    idx: object  # bridges.mujoco_model.ModelIndex: addresses of the motors' joints and actuators

    @property
    def sim_time(self) -> float:
        ...

    def reset(self, initial_pose: str = "default") -> None:
        ...

    def apply_force(self, body: str, force_w: np.ndarray, torque_w: np.ndarray | None = None) -> None:
        """An external wrench on a body (world frame, N and N m) until changed."""
        ...


class Controller(Protocol):
    """What decides the next command in one mode."""

    def reset(self, state: RobotState) -> None:
        """Called on entering the controller's mode, with the state at that tick."""
        ...

    def step(self, state: RobotState, out: JointCommand) -> StepInfo:
        """Fill every field of ``out`` (the loop's one command buffer, owned by the loop: safety may change
        it afterwards, so write all of it each tick and keep no reference to it) with this tick's command.
        Returns what the log needs to know (``NO_STEP_INFO`` when no policy ran)."""
        ...


class Machine(Protocol):
    """The mode machine: operators request, safety forces, the active controller fills the command."""

    mode: Mode
    transitions: list

    def request(self, mode: Mode, reason: str) -> bool:
        ...

    def force(self, mode: Mode, reason: str) -> None:
        ...

    def reset_estop(self, reason: str = ...) -> bool:
        ...

    def step(self, state: RobotState, out: JointCommand) -> StepInfo:
        ...


class Operator(Protocol):
    """Operator input (schedule, remote, keyboard, topic): polled once per tick with the fresh state.
    It requests modes of the machine and sets velocities through a VelocityCommand; it never writes a
    controller's arrays."""

    def poll(self, t: float, machine: Machine, state: RobotState | None = None) -> None:
        ...


class Verdict(Protocol):
    level: int
    code: str
    message: str

    def to_dict(self) -> dict:
        ...


class Decision(Protocol):
    """Safety's answer: what it found, and the mode the machine must take now (None: carry on)."""

    verdicts: tuple[Verdict, ...]
    force: Mode | None
    reason: str

    @property
    def level(self) -> int:
        ...


class Safety(Protocol):
    """The safety gate. It works in place on the loop's one command buffer and decides which mode to force."""

    def check_timing(self, fresh: bool, late: bool) -> Verdict | None:
        ...

    def check_state(self, state: RobotState, found: tuple[Verdict, ...] = (), fresh: bool = True) -> Decision:
        ...

    def filter(self, state: RobotState, cmd: JointCommand, mode: Mode) -> Decision:
        ...

    def fault(self, state: RobotState, cmd: JointCommand, error: BaseException, source: str = "controller"
              ) -> Decision:
        """``source`` ("controller" or "safety") raised: ``cmd`` becomes damping and the machine must damp."""
        ...

    def damp_into(self, state: RobotState | None, out: JointCommand) -> None:
        ...

    def reset_estop(self) -> None:
        ...

    def counters(self) -> dict:
        ...


class TickLog(Protocol):
    """Where every tick goes (the MCAP writer, the live feed, a test's recorder): it copies what it keeps."""

    def append(self, state: RobotState, cmd: JointCommand, mode: int, *, lateness_s: float, compute_s: float,
               overrun: bool, safety_level: int, obs: np.ndarray | None = None, action: np.ndarray | None = None,
               base: BasePose | None = None, recurrent: np.ndarray | None = None) -> None:
        ...

    def event(self, t: float, kind: str, data: dict) -> None:
        ...
