"""What each factor changes: the compiled MuJoCo model, and the bridge's sensor and actuation paths.

Model changes are made on the compiled model of a built run's MujocoBridge, then ``mj_setConst``
recomputes what the compiler derives from masses and inertias, as a recompile would. Sensor and
actuation changes are a wrapper around the bridge (like bridges/faults.py's FaultyBridge), so the
runtime cannot tell it from the simulator and every safety rule sees the perturbed signals.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import mujoco
import numpy as np

from gvhc.runtime.contracts import Clock, SimBridge
from gvhc.runtime.errors import ConfigError
from gvhc.runtime.records import BasePose, JointCommand, RobotState
from gvhc.runtime.spatial import quat_from_rotvec, quat_mul

TORSO_BODY = "torso_link"


def apply_model_factors(bridge, values: dict) -> None:
    """Change the compiled model of a MujocoBridge in place for the model factors in ``values``."""
    m, idx = bridge.model, bridge.idx
    act = idx.active
    vadr = idx.dof_adr[act]
    aid = idx.act_id[act]
    m.dof_armature[vadr] *= float(values.get("armature_scale", 1.0))
    m.dof_damping[vadr] += float(values.get("joint_damping", 0.0))
    m.dof_frictionloss[vadr] += float(values.get("joint_friction", 0.0))
    mu = float(values.get("foot_friction", 1.0))
    for name in ("floor", "terrain"):
        g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
        if g >= 0:
            m.geom_friction[g, 0] = mu
    m.body_mass[idx.base_body] += float(values.get("added_mass_kg", 0.0))
    dx = float(values.get("com_offset_m", 0.0))
    if dx:
        torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, TORSO_BODY)
        if torso < 0:
            raise ConfigError(f"com_offset_m: the robot MJCF has no body {TORSO_BODY!r}")
        m.body_ipos[torso, 0] += dx
    s = float(values.get("motor_strength", 1.0))
    if s != 1.0:
        if bridge.opts.pd_model == "explicit":
            # the explicit law's torque (clipped to the nominal limit) times s: torque and limit both scale
            m.actuator_gear[aid, 0] *= s
        else:
            # a gear would also scale the joint position in the implicit bias, so the command is scaled
            # instead (PerturbedBridge's strength) and the force range is the weaker or stronger limit
            m.actuator_forcerange[aid] *= s
    mujoco.mj_setConst(m, bridge.data)


@dataclass(frozen=True, slots=True)
class SensorNoise:
    """Per-read white noise (std) and constant biases of what the bridge reports.

    gyro_std [rad/s], quat_std [rad] (a body-frame rotation), q_std [rad], dq_std [rad/s];
    quat_bias_wxyz: (4,) body-frame rotation applied to every orientation; q_bias: (n,) [rad]."""

    gyro_std: float = 0.0
    quat_std: float = 0.0
    q_std: float = 0.0
    dq_std: float = 0.0
    quat_bias_wxyz: np.ndarray | None = None
    q_bias: np.ndarray | None = None

    @property
    def active(self) -> bool:
        return bool(self.gyro_std or self.quat_std or self.q_std or self.dq_std
                    or self.quat_bias_wxyz is not None or (self.q_bias is not None and np.any(self.q_bias)))


class PerturbedBridge:
    """The bridge contract around another bridge, with the sensor path (noise, bias, observation latency)
    and the actuation path (action latency, motor strength on the command) perturbed.

    obs_delay_ticks: a state is delivered this many reads after it was measured; act_delay_ticks: a
    command reaches the inner bridge this many writes after it was sent (the motors keep the one before).
    strength: kp, kd and tau of every command times this (the implicit PD's motor strength).
    pushes: (start_s, end_s, force_w (3,) N) on ``push_body``; overlapping pushes add up. (FaultyBridge
    applies each push in turn, so of several pushes on one body only the last in its list acts.)"""

    def __init__(self, inner: SimBridge, *, noise: SensorNoise | None = None, rng: np.random.Generator | None = None,
                 obs_delay_ticks: int = 0, act_delay_ticks: int = 0, strength: float = 1.0,
                 pushes: list[tuple[float, float, np.ndarray]] | None = None, push_body: str = "pelvis") -> None:
        self.inner = inner
        self._pushes = list(pushes or [])
        self._push_body = push_body
        self._on: tuple[int, ...] = ()  # indices of the pushes acting now
        self.pushed_at: list[float] = []  # sim times at which each push began acting
        self.noise = noise if noise is not None and noise.active else None
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self._obs: deque[RobotState] = deque()
        self._obs_delay = int(obs_delay_ticks)
        self._act: deque[JointCommand] = deque()
        self._act_delay = int(act_delay_ticks)
        self._strength = float(strength)

    @property
    def clock(self) -> Clock:
        return self.inner.clock

    def _noisy(self, s: RobotState) -> RobotState:
        """Noise and bias added in place: the simulator refills the state's arrays at every read."""
        n = self.noise
        nq = s.q.shape[0]
        z = self._rng.standard_normal(2 * nq + 6)  # one draw per read: q, dq, gyro, orientation
        s.q += n.q_std * z[:nq]
        if n.q_bias is not None:
            s.q += n.q_bias
        s.dq += n.dq_std * z[nq:2 * nq]
        s.gyro += n.gyro_std * z[2 * nq:2 * nq + 3]
        if n.quat_bias_wxyz is not None:
            s.quat_wxyz = quat_mul(s.quat_wxyz, n.quat_bias_wxyz)
        if n.quat_std:
            s.quat_wxyz = quat_mul(s.quat_wxyz, quat_from_rotvec(n.quat_std * z[2 * nq + 3:]))
        return s

    def _apply_pushes(self) -> None:
        t = self.inner.clock.now()
        on = tuple(i for i, (t0, t1, _) in enumerate(self._pushes) if t0 <= t < t1)
        if on == self._on:
            return
        f = np.zeros(3)
        for i in on:
            f += self._pushes[i][2]
            if len(self.pushed_at) <= i:
                self.pushed_at.append(t)
        self.inner.apply_force(self._push_body, f)
        self._on = on

    def read(self) -> RobotState | None:
        if self._pushes:
            self._apply_pushes()
        s = self.inner.read()
        if s is None:
            return None
        if self.noise is not None:
            s = self._noisy(s)
        if not self._obs_delay:
            return s
        self._obs.append(s.copy())  # the inner bridge refills the state it returned at its next read
        if len(self._obs) <= self._obs_delay:
            return None  # the first measurement has not arrived yet (repeating it would be a frozen stream)
        if len(self._obs) > self._obs_delay + 1:
            self._obs.popleft()
        return self._obs[0]

    def write(self, cmd: JointCommand) -> None:
        if self._strength != 1.0:
            cmd = cmd.copy()
            cmd.tau *= self._strength
            cmd.kp *= self._strength
            cmd.kd *= self._strength
        if not self._act_delay:
            self.inner.write(cmd)
            return
        self._act.append(cmd.copy())
        if len(self._act) > self._act_delay:
            self.inner.write(self._act.popleft())

    def ground_truth(self) -> BasePose | None:
        return self.inner.ground_truth()

    def close(self) -> None:
        self.inner.close()
