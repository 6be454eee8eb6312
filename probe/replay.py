"""The recorded command sequence replayed in the in-process simulator (the robot config's MuJoCo model), from
the recording's first state, with the base held where the virtual G1's gantry holds it: what the model says
the robot should have done. One physics step per runtime tick (both 2 ms)."""

from __future__ import annotations

import numpy as np

from gvhc.bridges.mujoco_bridge import MujocoBridge
from gvhc.probe.controllers import Recording
from gvhc.robot.config import RobotConfig
from gvhc.robot.mujoco_model import SimOptions
from gvhc.runtime.records import JointCommand


def replay(robot: RobotConfig, rec: Recording, tick_dt: float = 0.002, *, with_delay: bool = False) -> Recording:
    """The simulated recording: state k is the simulator's at the robot tick of measured state k, after the
    commands 0 .. k-1, each held for the robot ticks between its state and the next (the robot's tick counts
    its physics steps: a tick the runtime skipped leaves the command in force longer, a stall of the robot's
    own computer stalls its physics too, and the replay follows both). with_delay: the robot's command_delay_s too (each command
    that many ticks later: a probed config's replay), else the command of tick k acts from tick k on."""
    sim = MujocoBridge(robot, SimOptions(dt=tick_dt, floor=False), lockstep=True)
    d = sim.data
    hold = d.qpos[:7].copy()
    act = sim.idx.active
    d.qpos[sim.idx.qpos_adr[act]] = rec.q[0, act]
    d.qvel[sim.idx.dof_adr[act]] = rec.dq[0, act]
    import mujoco

    mujoco.mj_forward(sim.model, d)
    N, n = rec.t.shape[0], robot.n
    out = Recording(rec.t.copy(), rec.tick.copy(), np.zeros((N, n)), np.zeros((N, n)),
                    np.zeros((N, n)), np.zeros((N, 3)), np.zeros((N, 4)), rec.cmd.copy(), rec.mode.copy(),
                    np.zeros(N, dtype=np.int8))
    st = sim.read()
    out.q[0], out.dq[0], out.tau[0] = st.q, st.dq, rec.tau[0]
    cmd = JointCommand.zero_torque(n)
    steps = np.maximum(0, np.diff(rec.tick))
    late = int(round(robot.command_delay_s / tick_dt)) if with_delay else 0
    for k in range(N - 1):
        np.copyto(cmd.packed, rec.cmd[max(k - late, 0)])
        sim.write(cmd)
        for _ in range(steps[k]):
            sim.step()
            d.qpos[:7] = hold
            d.qvel[:6] = 0.0
        if steps[k] == 0:  # the same robot tick read again: the same state
            out.q[k + 1], out.dq[k + 1], out.tau[k + 1] = out.q[k], out.dq[k], out.tau[k]
            out.quat[k + 1], out.acc[k + 1] = out.quat[k], out.acc[k]
            continue
        st = sim.read()
        out.q[k + 1], out.dq[k + 1], out.tau[k + 1] = st.q, st.dq, st.tau_est
        out.quat[k + 1], out.acc[k + 1] = st.quat_wxyz, st.acc
    return out
