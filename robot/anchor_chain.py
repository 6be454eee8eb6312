"""The orientation of a body above the base (mjlab's tracking anchor, the G1's torso_link) from the joints.

A tracking policy trained in mjlab observes its reference's anchor orientation seen from the robot's own
anchor. The G1 measures the pelvis (its IMU) and the joints, so the robot's torso orientation is the
pelvis orientation times the rotation of the chain of hinges between them (waist yaw, roll, pitch):
R_base_anchor = prod_i R(body_quat_i) R(axis_i, q_i), read from the same MJCF MuJoCo simulates.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from gvhc.robot.assets import mjcf_path
from gvhc.robot.config import RobotConfig
from gvhc.runtime.errors import ConfigError
from gvhc.runtime.spatial import quat_mul


def _axis_quat(axis: np.ndarray, angle: float) -> np.ndarray:
    h = 0.5 * angle
    s = np.sin(h)
    return np.array([np.cos(h), axis[0] * s, axis[1] * s, axis[2] * s])


@dataclass(frozen=True)
class AnchorChain:
    """The bodies from the base (exclusive) down to the anchor (inclusive), each with its fixed rotation
    from its parent and at most one hinge (axis in its own frame, the motor slot that drives it; -1: a
    body without a joint)."""

    base_body: str
    anchor_body: str
    body_quat_wxyz: np.ndarray  # (k, 4) rotation parent <- body at q = 0
    axis: np.ndarray  # (k, 3) hinge axis in the body's frame (zeros: no joint)
    slot: np.ndarray  # (k,) motor slot of the hinge, -1 for none

    @classmethod
    def from_model(cls, model: mujoco.MjModel, base_body: str, anchor_body: str, joint_names: list[str]
                   ) -> AnchorChain:
        """joint_names: the motor order (slot i drives the MJCF joint joint_names[i])."""
        ids = {}
        for name in (base_body, anchor_body):
            ids[name] = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
            if ids[name] < 0:
                raise ConfigError(f"anchor chain: no body {name!r} in the robot's MJCF")
        chain = []
        b = ids[anchor_body]
        while b != ids[base_body]:
            if b == 0:
                raise ConfigError(f"anchor chain: body {anchor_body!r} is not below {base_body!r}")
            chain.append(b)
            b = int(model.body_parentid[b])
        chain.reverse()
        quats, axes, slots = [], [], []
        for b in chain:
            if model.body_jntnum[b] > 1:
                raise ConfigError(f"anchor chain: body {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b)!r} "
                                  f"has {model.body_jntnum[b]} joints; one hinge per body is supported")
            quats.append(model.body_quat[b].copy())
            if model.body_jntnum[b] == 1:
                j = int(model.body_jntadr[b])
                name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
                if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE or name not in joint_names:
                    raise ConfigError(f"anchor chain: joint {name!r} between {base_body!r} and {anchor_body!r} "
                                      f"is not a hinge driven by a motor")
                axes.append(model.jnt_axis[j].copy())
                slots.append(joint_names.index(name))
            else:
                axes.append(np.zeros(3))
                slots.append(-1)
        return cls(base_body, anchor_body, np.array(quats).reshape(-1, 4), np.array(axes).reshape(-1, 3),
                   np.array(slots, dtype=np.int64))

    @classmethod
    def for_robot(cls, cfg: RobotConfig, anchor_body: str) -> AnchorChain:
        """The chain from cfg's base body to anchor_body in cfg's MJCF (its visual meshes discarded: 6 ms
        and no memory, where compiling them costs ~0.9 s and ~390 MB)."""
        spec = mujoco.MjSpec.from_file(str(mjcf_path(cfg.mjcf)))
        spec.compiler.discardvisual = True
        return cls.from_model(spec.compile(), cfg.base_body, anchor_body, cfg.joint_names)

    def quat_base_anchor(self, q_motor: np.ndarray) -> np.ndarray:
        """(4,) wxyz rotation base <- anchor at joint angles q_motor (n,) [rad], motor order."""
        out = np.array([1.0, 0.0, 0.0, 0.0])
        for bq, ax, s in zip(self.body_quat_wxyz, self.axis, self.slot):
            out = quat_mul(out, bq)
            if s >= 0:
                out = quat_mul(out, _axis_quat(ax, float(q_motor[s])))
        return out

    def anchor_quat_w(self, quat_base_wxyz: np.ndarray, q_motor: np.ndarray) -> np.ndarray:
        """(4,) wxyz world orientation of the anchor from the base's (the IMU's) and the joints."""
        return quat_mul(np.asarray(quat_base_wxyz, dtype=np.float64), self.quat_base_anchor(q_motor))
