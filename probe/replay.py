"""The recorded command sequence replayed in the simulator (the robot config's MuJoCo model, the explicit motor
PD of the in-process bridge), from the recording's first state, on the gantry the probe assumes
(probe.inverse.BaseModel): "resting", the pelvis put back at rest after every step (gvhc sim-server's gantry),
or "held", the pelvis fixed to the world (its free joint removed). What the model says the robot should have
done."""

from __future__ import annotations

import mujoco
import numpy as np

from gvhc.probe.controllers import Recording
from gvhc.probe.inverse import BaseModel
from gvhc.robot.config import RobotConfig
from gvhc.robot.mujoco_model import SimOptions, build_spec


class _GantrySim:
    """The robot's model on a gantry, stepped with the explicit PD of one command (rows q*, dq*, tau, kp, kd)."""

    def __init__(self, robot: RobotConfig, base: BaseModel, dt: float) -> None:
        spec = build_spec(robot, SimOptions(dt=dt, floor=False))
        if base == "held":
            spec.delete(next(j for j in spec.joints if j.type == mujoco.mjtJoint.mjJNT_FREE))
        self.model = m = spec.compile()
        self.data = mujoco.MjData(m)
        act = ~robot.locked_mask
        self.act = act
        names = [n for n, a in zip(robot.joint_names, act) if a]
        self.qadr = np.array([m.joint(j).qposadr[0] for j in names])
        self.vadr = np.array([m.joint(j).dofadr[0] for j in names])
        self.aid = np.array([m.actuator(f"motor_{j}").id for j in names])
        self.effort = robot.effort_limit[act]
        self.resting = base == "resting"
        mujoco.mj_forward(m, self.data)
        self.hold = self.data.qpos[:7].copy()

    def start(self, q: np.ndarray, dq: np.ndarray) -> None:
        d = self.data
        d.qpos[self.qadr], d.qvel[self.vadr] = q[self.act], dq[self.act]
        mujoco.mj_forward(self.model, d)

    def step(self, cmd: np.ndarray) -> None:
        d, a = self.data, self.act
        tau = cmd[3, a] * (cmd[0, a] - d.qpos[self.qadr]) + cmd[4, a] * (cmd[1, a] - d.qvel[self.vadr]) + cmd[2, a]
        d.ctrl[self.aid] = np.clip(tau, -self.effort, self.effort)
        mujoco.mj_step(self.model, d)
        if self.resting:
            d.qpos[:7] = self.hold
            d.qvel[:6] = 0.0

    def read(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> None:
        d, a = self.data, self.act
        q[a], dq[a], tau[a] = d.qpos[self.qadr], d.qvel[self.vadr], d.actuator_force[self.aid]


def replay(robot: RobotConfig, rec: Recording, tick_dt: float = 0.002, *, with_delay: bool = False,
           base: BaseModel = "resting") -> Recording:
    """The simulated recording: state k is the simulator's at the robot tick of measured state k, after the
    commands 0 .. k-1, each held for the robot ticks between its state and the next (the robot's tick counts
    its physics steps: a tick the runtime skipped leaves the command in force longer, a stall of the robot's
    own computer stalls its physics too, and the replay follows both). with_delay: the robot's
    command_delay_s too (each command that many ticks later: a probed config's replay). No IMU (zeros): the
    gantry holds the base."""
    sim = _GantrySim(robot, base, tick_dt)
    sim.start(rec.q[0], rec.dq[0])
    N, n = rec.t.shape[0], robot.n
    out = Recording(rec.t.copy(), rec.tick.copy(), np.zeros((N, n)), np.zeros((N, n)), np.zeros((N, n)),
                    np.zeros((N, 3)), np.zeros((N, 4)), rec.cmd.copy(), rec.mode.copy(), np.zeros(N, dtype=np.int8))
    sim.read(out.q[0], out.dq[0], out.tau[0])
    out.tau[0] = rec.tau[0]
    steps = np.maximum(0, np.diff(rec.tick))
    late = int(round(robot.command_delay_s / tick_dt)) if with_delay else 0
    for k in range(N - 1):
        cmd = rec.cmd[max(k - late, 0)]
        for _ in range(steps[k]):
            sim.step(cmd)
        if steps[k] == 0:  # the same robot tick read again: the same state
            out.q[k + 1], out.dq[k + 1], out.tau[k + 1] = out.q[k], out.dq[k], out.tau[k]
        else:
            sim.read(out.q[k + 1], out.dq[k + 1], out.tau[k + 1])
    return out
