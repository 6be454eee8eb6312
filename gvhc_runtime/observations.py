"""Observation terms and the builder that lays them out as a policy expects.

One definition of each term, used by deployment and by the training environment alike. Layout follows
Isaac Lab: each term is computed, clipped, scaled, then kept in its own history (oldest first); the
terms' histories are concatenated in config order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gvhc.runtime.errors import ConfigError
from gvhc.runtime.policy_config import ObsTerm, PolicyConfig
from gvhc.runtime.records import RobotState
from gvhc.runtime.spatial import quat_to_matrix


def anchor_ori_b(quat_robot_wxyz: np.ndarray, quat_ref_wxyz: np.ndarray) -> np.ndarray:
    """The reference anchor's orientation seen from the robot's anchor, as BeyondMimic observes it:
    the first two columns of R_robot^T R_ref, row by row. (..., 4), (..., 4) -> (..., 6)."""
    r = np.swapaxes(quat_to_matrix(quat_robot_wxyz), -1, -2) @ quat_to_matrix(quat_ref_wxyz)
    return r[..., :, :2].reshape(*r.shape[:-2], 6)


def gait_phase(t: float, period: float) -> np.ndarray:
    """(sin, cos) of the phase angle 2 pi (t mod period) / period."""
    a = 2.0 * np.pi * ((t % period) / period)
    return np.array([np.sin(a), np.cos(a)])


FOOT_PHASE_START = (0.0, math.pi)  # (left, right) when the feet start stepping
FOOT_PHASE_STILL = math.pi  # both feet while the command is still
STILL_BELOW = 0.01  # a command is still when |(vx, vy)| and |wz| are both below this


def advance_foot_phase(phase: np.ndarray, still: bool, command: np.ndarray, step: float) -> bool:
    """One policy step of the two feet's gait clocks (holosoma's), ``phase`` (2,) [rad] in place: advanced by
    ``step`` and wrapped into [-pi, pi); held at pi for both feet while the command is still; restarted at
    FOOT_PHASE_START on the first step that moves again. Returns whether the command is still."""
    phase += step
    np.fmod(phase + math.pi, 2.0 * math.pi, out=phase)
    phase -= math.pi
    if math.hypot(command[0], command[1]) < STILL_BELOW and abs(command[2]) < STILL_BELOW:
        phase[:] = FOOT_PHASE_STILL
        return True
    if still:
        phase[:] = FOOT_PHASE_START
    return False


@dataclass(slots=True)
class ObsContext:
    """Inputs to the observation that are not robot state.

    command: (3,) velocity command (vx [m/s], vy [m/s], wz [rad/s]); last_action: (n_action,) previous raw
    action; phase_time: seconds since the policy engaged, counted in policy steps (first step: policy_dt).
    A motion-tracking policy's reference at this step's frame: motion_joint_pos, motion_joint_vel
    (n_policy,) in the policy's joint order [rad, rad/s]; motion_anchor_quat_wxyz (4,) the reference
    anchor's world orientation, already yaw-aligned to the robot (see PolicyController);
    robot_anchor_quat_wxyz (4,) the robot's own anchor in world when the anchor is not the base body.
    """

    command: np.ndarray
    last_action: np.ndarray
    phase_time: float = 0.0
    motion_joint_pos: np.ndarray | None = None
    motion_joint_vel: np.ndarray | None = None
    motion_anchor_quat_wxyz: np.ndarray | None = None
    robot_anchor_quat_wxyz: np.ndarray | None = None  # the robot's anchor when it is not the base (the IMU's)


@dataclass(slots=True)
class _Term:
    cfg: ObsTerm
    dim: int
    scale: np.ndarray  # (dim,)
    buf: np.ndarray  # (dim,) float64 scratch the term is computed into
    history: np.ndarray  # (history, dim), oldest first
    filled: bool = False


def term_dims(cfg: PolicyConfig, n_joints: int) -> dict[str, int]:
    """The dimension of every observation term the runtime knows, for a policy over ``n_joints`` joints:
    the one registry of terms. The runtime builds them one tick at a time (ObservationBuilder); training
    computes them batched and lays them out with :func:`assemble`."""
    return {"base_ang_vel": 3, "projected_gravity": 3, "velocity_command": 3, "velocity_command_lin": 2,
            "velocity_command_yaw": 1, "joint_pos_rel": n_joints, "joint_vel": n_joints,
            "last_action": cfg.n_action, "gait_phase": 2, "foot_phase_sin": 2, "foot_phase_cos": 2,
            "motion_joint_pos": n_joints, "motion_joint_vel": n_joints, "motion_anchor_ori_b": 6,
            "base_lin_vel": 3}


def assemble(cfg: PolicyConfig, terms: dict[str, np.ndarray], n_joints: int) -> np.ndarray:
    """(N, dim) observations from batched term values ``terms`` (name -> (N, d)): cfg's terms in cfg's order,
    each clipped and scaled as ObservationBuilder does (the same operations). A term with history needs the
    runtime's circular buffer, which a batched caller does not keep: an error, not a silent mismatch."""
    dims = term_dims(cfg, n_joints)
    parts = []
    for t in cfg.observations:
        if t.history != 1:
            raise ConfigError(f"{cfg.source}: observation {t.name}: history {t.history}; batched observations "
                              f"(training) support history 1 only")
        v = terms[t.name]
        if v.shape[-1] != dims[t.name]:
            raise ConfigError(f"observation {t.name}: {v.shape[-1]} values, the term has {dims[t.name]}")
        if t.bounds is not None:
            v = np.clip(v, *t.bounds)
        parts.append(v * np.asarray(t.scale))
    return np.concatenate(parts, axis=-1)


class ObservationBuilder:
    """Builds the flat float32 observation for one policy.

    motor_ids: (n_policy,) motor slot of each policy joint; default_q: (n_policy,) the policy's default pose.
    Called at the policy rate on the hot path, so terms write into preallocated buffers.
    """

    def __init__(self, cfg: PolicyConfig, motor_ids: np.ndarray, default_q: np.ndarray) -> None:
        self._ids = np.asarray(motor_ids, dtype=np.int64)
        self._default = np.asarray(default_q, dtype=np.float64)
        dims = term_dims(cfg, len(self._ids))
        # every term's current value is a slice of one raw buffer, so clip and scale are one pass each over
        # all terms (per-element bounds: +-inf where a term has no clip) instead of two calls per term
        width = sum(dims[t.name] for t in cfg.observations)
        self._raw = np.zeros(width)
        self._scale = np.ones(width)
        self._lo = np.full(width, -np.inf)
        self._hi = np.full(width, np.inf)
        self._terms: list[_Term] = []
        at = 0
        for t in cfg.observations:
            dim = dims[t.name]
            if isinstance(t.scale, list) and len(t.scale) != dim:
                raise ConfigError(f"{cfg.source}: observation {t.name}: scale has {len(t.scale)} values, "
                                  f"the term has {dim}")
            scale = np.broadcast_to(np.asarray(t.scale, dtype=np.float64), (dim,)).copy()
            self._scale[at : at + dim] = scale
            if t.bounds is not None:
                self._lo[at : at + dim], self._hi[at : at + dim] = t.bounds
            self._terms.append(_Term(t, dim, scale, self._raw[at : at + dim], np.zeros((t.history, dim))))
            at += dim
        self._no_history = all(t.cfg.history == 1 for t in self._terms)  # then raw is laid out as the output
        feet = next((t for t in cfg.observations if t.name in ("foot_phase_sin", "foot_phase_cos")), None)
        self._foot_step = 2.0 * math.pi * cfg.policy_dt / feet.period if feet and feet.period else None
        self._foot_phase = np.array(FOOT_PHASE_START)
        self._foot_still = False
        self.dim = sum(t.dim * t.cfg.history for t in self._terms)
        self._out = np.zeros(self.dim, dtype=np.float32)

    @property
    def layout(self) -> list[tuple[str, int, int]]:
        """(term name, dim, history) in order."""
        return [(t.cfg.name, t.dim, t.cfg.history) for t in self._terms]

    def reset(self) -> None:
        for t in self._terms:
            t.history[:] = 0.0
            t.filled = False
        self._foot_phase[:] = FOOT_PHASE_START
        self._foot_still = False

    def _compute(self, t: _Term, state: RobotState, ctx: ObsContext) -> None:
        name, v = t.cfg.name, t.buf
        if name == "base_ang_vel":
            v[:] = state.gyro
        elif name == "projected_gravity":
            w, x, y, z = state.quat_wxyz.tolist()
            v[0], v[1], v[2] = 2.0 * (w * y - x * z), -2.0 * (w * x + y * z), -(w * w - x * x - y * y + z * z)
        elif name == "base_lin_vel":
            if state.base_lin_vel_b is None:
                raise ConfigError("observation base_lin_vel: this bridge gives no linear velocity (a robot cannot "
                                  "measure it; the simulator gives it with --sim-privileged)")
            v[:] = state.base_lin_vel_b
        elif name == "velocity_command":
            v[:] = ctx.command
        elif name == "velocity_command_lin":
            v[0], v[1] = ctx.command[0], ctx.command[1]
        elif name == "velocity_command_yaw":
            v[0] = ctx.command[2]
        elif name == "foot_phase_sin":
            np.sin(self._foot_phase, out=v)
        elif name == "foot_phase_cos":
            np.cos(self._foot_phase, out=v)
        elif name == "joint_pos_rel":
            np.take(state.q, self._ids, out=v)
            v -= self._default
        elif name == "joint_vel":
            np.take(state.dq, self._ids, out=v)
        elif name == "last_action":
            v[:] = ctx.last_action
        elif name == "motion_joint_pos":
            v[:] = ctx.motion_joint_pos
        elif name == "motion_joint_vel":
            v[:] = ctx.motion_joint_vel
        elif name == "motion_anchor_ori_b":
            # the robot's anchor: its base body, whose orientation the IMU measures, or a body above it
            # (mjlab's torso_link) that the controller puts in the context from the IMU and the joints
            robot = state.quat_wxyz if ctx.robot_anchor_quat_wxyz is None else ctx.robot_anchor_quat_wxyz
            v[:] = anchor_ori_b(robot, ctx.motion_anchor_quat_wxyz)
        else:  # gait_phase
            period = t.cfg.period or 1.0
            a = 2.0 * math.pi * ((ctx.phase_time % period) / period)
            v[0], v[1] = math.sin(a), math.cos(a)

    def build(self, state: RobotState, ctx: ObsContext) -> np.ndarray:
        """The (dim,) float32 observation of one policy step (the feet's clocks advance once per call); the
        returned array is reused by the next call."""
        if self._foot_step is not None:
            self._foot_still = advance_foot_phase(self._foot_phase, self._foot_still, ctx.command, self._foot_step)
        for t in self._terms:
            self._compute(t, state, ctx)
        raw, out = self._raw, self._out
        np.minimum(raw, self._hi, out=raw)
        np.maximum(raw, self._lo, out=raw)
        np.multiply(raw, self._scale, out=raw)
        if self._no_history:
            np.copyto(out, raw, casting="same_kind")
            return out
        i = 0
        for t in self._terms:
            v, h = t.buf, t.history
            if h.shape[0] == 1:
                out[i : i + t.dim] = v
                i += t.dim
                continue
            if not t.filled and t.cfg.history_start == "first":
                h[:] = v  # a fresh history starts full of the first value (Isaac Lab's circular buffer)
                t.filled = True
            else:  # zeros before the first value (holosoma's), then oldest out
                h[:-1] = h[1:]
                h[-1] = v
            n = h.size
            out[i : i + n] = h.ravel()
            i += n
        return out
