"""In-process MuJoCo bridge: the simulated G1 behind the bridge contract.

The motor PD law of the last command is applied at every physics step, as the G1's motor drivers do.
Lockstep mode: the bridge's clock *is* simulation time, so ``wait_until(t)`` steps physics to t and the
run goes as fast as the CPU allows. Real-time mode: the loop waits on the wall clock and each ``read``
first steps physics up to the wall time.
"""

from __future__ import annotations

from typing import Literal

import mujoco
import numpy as np

from gvhc.robot.mujoco_model import SimOptions, build_model, standing_height
from gvhc.runtime.clock import WallClock
from gvhc.runtime.contracts import Clock
from gvhc.runtime.errors import ConfigError
from gvhc.runtime.records import BasePose, JointCommand, RobotState
from gvhc.robot.config import RobotConfig

InitialPose = Literal["default", "zero"]
_NO_REMOTE = bytes(40)


class _SimClock:
    """Simulation time; waiting steps the simulation."""

    def __init__(self, bridge: MujocoBridge) -> None:
        self._bridge = bridge

    def now(self) -> float:
        return self._bridge.sim_time

    def wait_until(self, t: float) -> float:
        self._bridge.step_until(t)
        return 0.0


class MujocoBridge:
    def __init__(
        self,
        cfg: RobotConfig,
        opts: SimOptions | None = None,
        *,
        lockstep: bool = True,
        initial_pose: InitialPose = "default",
        privileged: bool = False,
    ) -> None:
        """privileged: fill the state's base_lin_vel_b (the IMU's true linear velocity, IMU frame), which a
        robot cannot measure: for policies trained on it, in simulation only."""
        self.cfg = cfg
        self.opts = opts or SimOptions()
        self.model, self.idx = build_model(cfg, self.opts)
        self._dt = float(self.model.opt.timestep)
        self._explicit = self.opts.pd_model == "explicit"
        n = cfg.n
        self._n = n
        act = self.idx.active
        self._act = act
        self._qadr = self.idx.qpos_adr[act]
        self._vadr = self.idx.dof_adr[act]
        self._aid = self.idx.act_id[act]
        self._effort = cfg.effort_limit[act].copy()
        self._neg_effort = -self._effort
        # the command the motors currently apply (active joints only); starts limp
        na = int(act.sum())
        # rows q*, dq*, tau_ff, kp, kd: a packed command's layout, so write() is one copy
        self._pd: np.ndarray | None = np.zeros((5, na)) if act.all() else None
        pd = self._pd if self._pd is not None else np.zeros((5, na))
        self._q_des, self._dq_des, self._tau_ff, self._kp, self._kd = pd
        self._tick = 0
        site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, cfg.imu_site)
        if self.model.site_bodyid[site] != self.idx.base_body:
            raise ConfigError(f"imu_site {cfg.imu_site!r} must be on the base body {cfg.base_body!r}")
        self._q_base_imu = self.model.site_quat[site].copy()  # base <- imu
        R = np.empty(9)
        mujoco.mju_quat2Mat(R, self._q_base_imu)
        self._R_imu_base = R.reshape(3, 3).T.copy()
        self._imu_is_base = bool(np.allclose(self._q_base_imu, [1.0, 0.0, 0.0, 0.0], atol=1e-12))
        self._all_active = bool(act.all())
        self._acc_adr = self.idx.imu_acc_adr
        self.data = mujoco.MjData(self.model)  # after the addresses: setting it binds the views below
        # what read() and ground_truth() return, refilled in place every call (the contract: valid until the
        # next call; copy to keep)
        self._state = RobotState.packed_zeros(n)
        self.privileged = privileged
        if privileged:
            self._state.base_lin_vel_b = np.zeros(3)
            self._r_imu_b = self.model.site_pos[site].copy()  # IMU site in the base frame [m]
            self._R_base_w = np.empty(9)
            self._v_b = np.empty(3)
        self._gt = BasePose()
        self._quat_inv = np.zeros(4)
        self._tau = np.zeros(na)  # explicit PD scratch
        self._tmp = np.zeros(na)
        self._clock: Clock = _SimClock(self) if lockstep else WallClock()
        self._wall_offset: float | None = None
        self.lockstep = lockstep
        self._start = None
        if self.opts.scene is not None:
            from gvhc.robot.scene_file import load_scene

            self._start = load_scene(self.opts.scene)
        self.reset(initial_pose)

    # -- setup ---------------------------------------------------------------------------------------
    def reset(self, initial_pose: InitialPose = "default") -> None:
        if initial_pose == "default":
            q0 = self.cfg.q_default.copy()
        elif initial_pose == "zero":
            q0 = np.zeros(self._n)
        else:
            raise ConfigError(f"initial pose {initial_pose!r}: expected 'default' or 'zero'")
        d = self.data
        mujoco.mj_resetData(self.model, d)
        h = standing_height(self.model, self.idx, q0, self.cfg.foot_bodies)
        if self._start is None:
            d.qpos[0:3] = [0.0, 0.0, h]
            d.qpos[3:7] = [1.0, 0.0, 0.0, 0.0]
        else:  # the scene's start frame: its origin is the ground under the pelvis, its z axis up
            R = np.empty(9)
            mujoco.mju_quat2Mat(R, self._start.start_quat)
            d.qpos[0:3] = self._start.start_pos + R.reshape(3, 3)[:, 2] * h
            d.qpos[3:7] = self._start.start_quat
        d.qpos[self._qadr] = q0[self._act]
        mujoco.mj_forward(self.model, d)
        self._tick = 0
        self._steps = 0

    @property
    def data(self) -> mujoco.MjData:
        return self._data

    @data.setter
    def data(self, d: mujoco.MjData) -> None:
        """Bind the hot path's views of d's arrays once: ``d.qpos`` makes a new array object at each access
        (~0.3 us), and slicing it another; the buffers themselves live as long as d (a reset keeps them)."""
        self._data = d
        self._qpos, self._qvel, self._ctrl = d.qpos, d.qvel, d.ctrl
        self._act_force = d.actuator_force
        self._pos_w, self._quat_w, self._vel_w_view, self._rate_b = d.qpos[0:3], d.qpos[3:7], d.qvel[0:3], d.qvel[3:6]
        self._acc_view = d.sensordata[self._acc_adr : self._acc_adr + 3]

    # -- the contract ----------------------------------------------------------------------------------
    @property
    def clock(self) -> Clock:
        return self._clock

    @property
    def sim_time(self) -> float:
        """Steps times dt: the same float the loop's schedule computes (data.time accumulates rounding)."""
        return self._steps * self._dt

    def read(self) -> RobotState:
        """The state now (lockstep) or at the wall time (real time): one RobotState, refilled each call."""
        if not self.lockstep:
            # simulated time starts at the first read, not at construction, so set-up time is not simulated
            if self._wall_offset is None:
                self._wall_offset = self._clock.now() - self.sim_time
            self.step_until(self._clock.now() - self._wall_offset)
        st = self._state
        if self._all_active:  # one gather per array, straight into the state's arrays
            self._qpos.take(self._qadr, out=st.q)
            self._qvel.take(self._vadr, out=st.dq)
            self._act_force.take(self._aid, out=st.tau_est)
        else:
            st.q[self._act] = self._qpos[self._qadr]
            st.dq[self._act] = self._qvel[self._vadr]
            st.tau_est[self._act] = self._act_force[self._aid]
        self._tick += 1
        # MuJoCo fills sensordata before integrating, so after mj_step it is one physics step old; orientation
        # and rate are taken from the integrated state instead (the IMU site is rigid on the base body)
        if self._imu_is_base:
            np.copyto(st.quat_wxyz, self._quat_w)
            np.copyto(st.gyro, self._rate_b)
        else:
            mujoco.mju_mulQuat(st.quat_wxyz, self._quat_w, self._q_base_imu)
            np.matmul(self._R_imu_base, self._rate_b, out=st.gyro)
        np.copyto(st.acc, self._acc_view)
        if self.privileged:
            # v_imu = R_base^T v_base_w + w_b x r_imu_b, then into the IMU frame (the same state as the gyro)
            mujoco.mju_quat2Mat(self._R_base_w, self._quat_w)
            np.matmul(self._R_base_w.reshape(3, 3).T, self._vel_w_view, out=self._v_b)
            self._v_b += np.cross(self._rate_b, self._r_imu_b)
            np.matmul(self._R_imu_base, self._v_b, out=st.base_lin_vel_b)
        st.t = self.sim_time
        st.tick = self._tick
        st.remote = _NO_REMOTE
        return st

    def write(self, cmd: JointCommand) -> None:
        """Copy the command into the motors' registers (cmd is not kept)."""
        if self._all_active and self._pd is not None and cmd.packed is not None:
            np.copyto(self._pd, cmd.packed)
            if self.opts.pd_model == "implicit":
                bias = self.model.actuator_biasprm
                bias[self._aid, 1] = -self._kp
                bias[self._aid, 2] = -self._kd
            return
        a = self._act
        self._q_des[:] = cmd.q[a]
        self._dq_des[:] = cmd.dq[a]
        self._tau_ff[:] = cmd.tau[a]
        self._kp[:] = cmd.kp[a]
        self._kd[:] = cmd.kd[a]
        if self.opts.pd_model == "implicit":
            bias = self.model.actuator_biasprm
            bias[self._aid, 1] = -self._kp
            bias[self._aid, 2] = -self._kd

    def ground_truth(self) -> BasePose:
        """The pelvis pose and body-frame velocity now: one BasePose, refilled each call."""
        gt = self._gt
        np.copyto(gt.pos_w, self._pos_w)
        np.copyto(gt.quat_wxyz, self._quat_w)
        # free-joint linear velocity is in the world frame; rotate it into the pelvis frame
        mujoco.mju_negQuat(self._quat_inv, gt.quat_wxyz)
        mujoco.mju_rotVecQuat(gt.lin_vel_b, self._vel_w_view, self._quat_inv)
        return gt

    def close(self) -> None:
        pass

    # -- physics ------------------------------------------------------------------------------------------
    def step(self) -> None:
        """One physics step with the motor law of the current command."""
        if self._explicit:
            tau, tmp = self._tau, self._tmp
            self._qpos.take(self._qadr, out=tau)
            np.subtract(self._q_des, tau, out=tau)
            np.multiply(tau, self._kp, out=tau)
            self._qvel.take(self._vadr, out=tmp)
            np.subtract(self._dq_des, tmp, out=tmp)
            np.multiply(tmp, self._kd, out=tmp)
            tau += tmp
            tau += self._tau_ff
            np.clip(tau, self._neg_effort, self._effort, out=tau)
            self._ctrl[self._aid] = tau
        else:
            self._ctrl[self._aid] = self._kp * self._q_des + self._kd * self._dq_des + self._tau_ff
        mujoco.mj_step(self.model, self._data)
        self._steps += 1

    def step_until(self, t: float) -> None:
        # half a step of tolerance so float rounding never adds or drops a step
        target = t - 0.5 * self._dt
        while self._steps * self._dt < target:
            self.step()

    def apply_force(self, body: str, force_w: np.ndarray, torque_w: np.ndarray | None = None) -> None:
        """Set an external wrench on a body (world frame, N and N m) until changed; for push tests."""
        bid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, body)
        if bid < 0:
            raise ConfigError(f"apply_force: unknown body {body!r}")
        self.data.xfrc_applied[bid, :3] = force_w
        self.data.xfrc_applied[bid, 3:] = 0.0 if torque_w is None else torque_w
