"""RUN: an ONNX policy at its own rate (every ``decimation`` ticks), targets held or smoothed in between.

The policy's joints are mapped to motor slots by name once, here; joints it does not drive are PD-held
as its config says, and any other motor is held at the robot's default with the stand gains.
"""

from __future__ import annotations

import numpy as np

from gvhc.controllers.smoothing import RuckigSmoother
from gvhc.controllers.velocity_command import VelocityCommand
from gvhc.runtime.errors import ConfigError
from gvhc.runtime.observations import ObsContext, ObservationBuilder
from gvhc.runtime.spatial import quat_yaw, yaw_rotate
from gvhc.runtime.onnx_policy import OnnxPolicy
from gvhc.runtime.policy_config import PolicyConfig
from gvhc.runtime.records import NO_STEP_INFO, JointCommand, RobotState, StepInfo
from gvhc.robot.anchor_chain import AnchorChain
from gvhc.robot.config import RobotConfig


def decimation_for(policy_dt: float, tick_dt: float) -> int:
    ratio = policy_dt / tick_dt
    k = round(ratio)
    if k < 1 or abs(ratio - k) > 1e-6:
        raise ConfigError(f"policy_dt {policy_dt} s is not a whole multiple of the tick period {tick_dt} s")
    return k


def min_jerk(tau: float) -> float:
    """Minimum-jerk blend 0 -> 1 for tau in [0, 1] (zero velocity and acceleration at both ends)."""
    t = min(max(tau, 0.0), 1.0)
    return t * t * t * (10.0 - 15.0 * t + 6.0 * t * t)


def stand_pose(robot: RobotConfig, cfg: PolicyConfig, first_frame_q: np.ndarray | None = None) -> np.ndarray:
    """(n,) where STAND should go before this policy engages: the robot's default pose (statically stable)
    with the policy's own joints at the policy's default — or, for a motion-tracking policy, at its
    reference's first frame (first_frame_q, policy joint order), inside the soft limits: training starts
    every episode on a reference frame, so that is the state the policy knows how to start from."""
    q = robot.q_default.copy()
    ids = motor_ids(robot, cfg.joint_names, "policy joint_names")
    q[ids] = cfg.default_joint_pos if first_frame_q is None else first_frame_q
    return np.clip(q, robot.q_soft_lower, robot.q_soft_upper)


def policy_pose(robot: RobotConfig, cfg: PolicyConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q, kp, kd), each (n,) in motor order: the pose and gains the policy expects at rest."""
    q = robot.q_default.copy()
    kp, kd = (a.copy() for a in robot.gain_arrays("stand"))
    ids = motor_ids(robot, cfg.joint_names, "policy joint_names")
    q[ids], kp[ids], kd[ids] = cfg.default_joint_pos, cfg.kp, cfg.kd
    if cfg.hold:
        hid = motor_ids(robot, cfg.hold.joint_names, "policy hold.joint_names")
        q[hid], kp[hid], kd[hid] = cfg.hold.q, cfg.hold.kp, cfg.hold.kd
    return q, kp, kd


def motor_ids(robot: RobotConfig, names: list[str], where: str) -> np.ndarray:
    return np.array([robot.index_of(n, where=where) for n in names], dtype=np.int64)


class PolicyController:
    """policy: a loaded OnnxPolicy; command: (3,) velocity command array, read at each policy step (the
    caller may change it in place, e.g. from a remote); tick_dt: runtime tick period [s].

    A motion-tracking policy (``cfg.motion``) plays its reference from frame 0 at every engage: policy
    step k (0 at the first step after engage) observes frame min(k, T-1) and feeds time_step = k to the
    ONNX; past the last frame the reference holds it. At engage the reference's anchor orientations are
    turned about world z so that frame 0 faces where the robot faces. ``motion_frame``: the frame the last
    step observed (-1 before the first); ``motion_done``: that frame was the last one."""

    def __init__(self, robot: RobotConfig, policy: OnnxPolicy, tick_dt: float, command: np.ndarray | None = None,
                 engage_s: float = 1.0) -> None:
        cfg = policy.cfg
        self.cfg = cfg
        self.policy = policy
        self._ids = motor_ids(robot, cfg.joint_names, "policy joint_names")
        self._default = np.array(cfg.default_joint_pos, dtype=np.float64)
        self.obs_builder = ObservationBuilder(cfg, self._ids, self._default)
        if policy.n_obs is not None and policy.n_obs != self.obs_builder.dim:
            raise ConfigError(
                f"{policy.path}: ONNX input {cfg.onnx.obs_input!r} takes {policy.n_obs} values, "
                f"config {cfg.source} observation terms make {self.obs_builder.dim}"
            )
        self.decimation = decimation_for(cfg.policy_dt, tick_dt)
        self._scale = np.broadcast_to(np.asarray(cfg.action.scale, dtype=np.float64), (cfg.n_action,)).copy()
        self._offset = np.array(cfg.action.offset if cfg.action.offset is not None else cfg.default_joint_pos,
                                dtype=np.float64)
        clip = cfg.action.clip
        self._clip: tuple[np.ndarray, np.ndarray] | None = None  # per-joint (lo, hi) of the raw action
        if clip is not None:
            lo, hi = (np.full(cfg.n_action, -clip), np.full(cfg.n_action, clip)) if isinstance(clip, (int, float)) \
                else np.array(clip, dtype=np.float64).T
            self._clip = (lo, hi)
        q, kp, kd = policy_pose(robot, cfg)
        self._cmd = JointCommand.from_packed(np.stack([q, np.zeros(robot.n), np.zeros(robot.n), kp, kd]))
        # motors the policy does not drive move from where they are to their hold pose over engage_s, so
        # engaging never makes a step change (a classic source of violent motion on the real robot)
        self._other = np.setdiff1d(np.arange(robot.n), self._ids)
        self._q_hold = q[self._other].copy()
        self._q_from = self._q_hold.copy()
        self._engage_ticks = max(1, int(round(engage_s / tick_dt)))
        self.velocity = VelocityCommand(cfg.command.lo, cfg.command.max, cfg.command.max_rate,
                                        cfg.command.default if command is None else command)
        self._dt = tick_dt
        self._ctx = ObsContext(self.velocity.value, np.zeros(cfg.n_action))
        self._event_info = StepInfo()  # a non-policy tick with something to log
        self._smoother = RuckigSmoother(cfg.n_action, tick_dt, cfg.smoothing) if cfg.smoothing.enabled else None
        self._k = 0
        self._steps = 0
        self.last_obs: np.ndarray | None = None
        self.last_action: np.ndarray | None = None
        self.last_recurrent: np.ndarray | None = None  # the recurrent state the last call was given
        self.ran = False  # True on ticks where the policy ran
        self._info = StepInfo()  # returned on policy ticks, refilled each time
        self.motion = policy.motion_table
        self.motion_frame = -1
        self.motion_done = False
        self.motion_ended = False  # True on the policy tick that first observed the last frame (logged once)
        self._chain: AnchorChain | None = None  # base -> anchor joints, when the anchor is above the base
        if self.motion is not None:
            assert cfg.motion is not None
            if cfg.motion.anchor_body != robot.base_body:
                try:
                    self._chain = AnchorChain.for_robot(robot, cfg.motion.anchor_body)
                except ConfigError as e:
                    raise ConfigError(f"{cfg.source}: motion.anchor_body {cfg.motion.anchor_body!r}: {e}") from None
            self._anchor_quat = self.motion.anchor_quat_wxyz.copy()  # yaw-aligned at each engage
            self._motion_k = 0

    @property
    def command(self) -> np.ndarray:
        """(3,) the velocity command the policy sees now (read-only: set it through ``velocity``)."""
        return self.velocity.value

    def reset(self, state: RobotState) -> None:
        self.policy.reset()
        self.obs_builder.reset()
        self._ctx.last_action = np.zeros(self.cfg.n_action)
        self._k = 0
        self._steps = 0
        if self.motion is not None:
            ref = self.motion.anchor_quat_wxyz
            self._anchor_quat[:] = yaw_rotate(ref, quat_yaw(self._robot_anchor(state)) - quat_yaw(ref[0]))
            self._motion_k = 0
            self.motion_frame = -1
            self.motion_done = self.motion_ended = False
        self._cmd.q[self._ids] = state.q[self._ids]
        self._q_from = state.q[self._other].copy()
        if self._smoother:
            self._smoother.reset(state.q[self._ids])

    def step(self, state: RobotState, out: JointCommand) -> StepInfo:
        ran = self._k % self.decimation == 0
        self.ran = ran
        if self._k <= self._engage_ticks:
            b = min_jerk(self._k / self._engage_ticks)
            self._cmd.q[self._other] = self._q_from + b * (self._q_hold - self._q_from)
        self._k += 1
        self.velocity.advance(self._dt)
        info = NO_STEP_INFO
        if ran:
            # set again only once the call succeeds: a step that raises must not log the previous one's
            self.last_obs = self.last_action = self.last_recurrent = None
            self._steps += 1
            self._ctx.command = self.velocity.value
            self._ctx.phase_time = self._steps * self.cfg.policy_dt
            time_step = 0
            if self.motion is not None:
                if self._chain is not None:
                    self._ctx.robot_anchor_quat_wxyz = self._robot_anchor(state)
                time_step = self._motion_k
                self._set_motion_frame(min(time_step, self.motion.n_frames - 1))
                self._motion_k += 1
            obs = self.obs_builder.build(state, self._ctx)
            recurrent = self.policy.recurrent_flat()
            action = self.policy.act(obs, time_step) if self.motion is not None else self.policy.act(obs)
            self.last_obs, self.last_action, self.last_recurrent = obs, action, recurrent
            self._ctx.last_action = action
            a = np.clip(action, *self._clip) if self._clip is not None else action
            target = self._offset + self._scale * a
            if self._smoother:
                self._smoother.set_target(target)
            else:
                self._cmd.q[self._ids] = target
            info = self._info
            info.policy_ran, info.obs, info.action, info.recurrent = True, obs, action, recurrent
            info.event = (("motion", {"text": "reference motion ended; holding its last frame",
                                      "frame": int(self.motion_frame)}) if self.motion_ended else None)
        if self._smoother:
            self._cmd.q[self._ids] = self._smoother.step()
        out.assign(self._cmd)
        if self.velocity.refused:
            info = self._refusal(info)
        return info

    def _robot_anchor(self, state: RobotState) -> np.ndarray:
        """(4,) the robot's anchor orientation in world: the IMU's, carried up the chain when needed."""
        if self._chain is None:
            return state.quat_wxyz
        return self._chain.anchor_quat_w(state.quat_wxyz, state.q)

    def _refusal(self, info: StepInfo) -> StepInfo:
        """Log the refused velocity commands as a safety event (this tick's own event, if any, goes first)."""
        refused = self.velocity.take_refusals()
        if info.event is not None:
            self.velocity.refused = refused  # next tick
            return info
        out = info if info.policy_ran else self._event_info
        out.event = ("safety", {"level": "CLAMPED", "code": "velocity_command_refused",
                                "message": f"{len(refused)} non-finite velocity command(s) refused, first from "
                                           f"{refused[0]['source']}: {refused[0]['command']}; the last finite one "
                                           f"stays", "joints": [], "values": {"refused": float(len(refused))}})
        return out

    def _set_motion_frame(self, f: int) -> None:
        m, ctx = self.motion, self._ctx
        assert m is not None
        ctx.motion_joint_pos = m.joint_pos[f]
        # past the end the reference holds its last pose, at rest (its last velocities would ask to move on)
        ctx.motion_joint_vel = m.joint_vel[f] if not self.motion_done else np.zeros_like(m.joint_vel[f])
        ctx.motion_anchor_quat_wxyz = self._anchor_quat[f]
        self.motion_ended = f == m.n_frames - 1 and not self.motion_done
        self.motion_frame = f
        self.motion_done = f == m.n_frames - 1
