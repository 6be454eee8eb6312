"""The G1 kinematic model for pose fitting: Pinocchio from the same MJCF the runtime loads, plus surface samples.

Configuration ``q`` (nq,) is Pinocchio's: root position [m] and quaternion **xyzw** in q[0:7], then the joints
in Pinocchio order; :meth:`PoseModel.q_from` / :meth:`PoseModel.split` convert from and to the project's
convention (root pos, quat **wxyz**, joints in SDK motor order). Steps live in the tangent space (nv,): the
root's linear and angular velocity in the root frame (Pinocchio's free-flyer), then one entry per joint.

Surface samples: area-weighted points on each link's visual meshes (the geometry the video shows), with
their outward face normals, expressed in the frame of the joint that carries the link.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from gvhc.robot.assets import cache_root, mjcf_path
from gvhc.runtime.errors import AssetError
from gvhc.robot.config import RobotConfig
from gvhc.robot.pin_model import PinModel

# Joint groups for per-limb confidence, by name prefix (SDK order keeps each group contiguous on the G1).
GROUPS: dict[str, tuple[str, ...]] = {
    "left_leg": ("left_hip", "left_knee", "left_ankle"),
    "right_leg": ("right_hip", "right_knee", "right_ankle"),
    "waist": ("waist",),
    "left_arm": ("left_shoulder", "left_elbow", "left_wrist"),
    "right_arm": ("right_shoulder", "right_elbow", "right_wrist"),
}
_SAMPLER_VERSION = 1  # bump when sample_visual_surface changes


@dataclass(frozen=True)
class SurfaceSamples:
    """N points on the robot's visual surface.

    p_local, n_local: (N, 3) position [m] and unit outward normal in the carrying joint's frame.
    joint: (N,) Pinocchio joint id carrying each point; link: (N,) index into ``link_names``.
    """

    p_local: np.ndarray
    n_local: np.ndarray
    joint: np.ndarray
    link: np.ndarray
    link_names: tuple[str, ...]


def cached_surface(model: pin.Model, mjcf: Path, n_points: int, seed: int = 0) -> SurfaceSamples:
    """:func:`sample_visual_surface`, cached under the asset cache (building the visual BVHs and loading the
    meshes takes seconds; the samples are a pure function of the MJCF file, n_points and seed)."""
    key = hashlib.sha256(mjcf.read_bytes() + f"{n_points}:{seed}:{_SAMPLER_VERSION}".encode()).hexdigest()[:16]
    path = cache_root() / "pose" / f"surface-{key}.npz"
    if path.is_file():
        z = np.load(path)
        return SurfaceSamples(z["p_local"], z["n_local"], z["joint"], z["link"], tuple(str(n) for n in z["link_names"]))
    s = sample_visual_surface(model, mjcf, n_points, seed=seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
    np.savez(tmp, p_local=s.p_local, n_local=s.n_local, joint=s.joint, link=s.link, link_names=np.array(s.link_names))
    os.replace(tmp, path)  # atomic: concurrent processes never read a half-written file
    return s


def sample_visual_surface(model: pin.Model, mjcf: Path, n_points: int, min_per_link: int = 30,
                          seed: int = 0) -> SurfaceSamples:
    """Area-weighted samples on every visual mesh of ``mjcf`` (at least ``min_per_link`` per link)."""
    import trimesh

    gm = pin.buildGeomFromMJCF(model, str(mjcf), pin.VISUAL)
    rng = np.random.default_rng(seed)
    meshes = []
    for g in gm.geometryObjects:
        if not g.meshPath:
            continue
        path = Path(g.meshPath)
        if not path.is_file():
            raise AssetError(f"{mjcf}: visual mesh {path} is missing; run `gvhc assets fetch`")
        mesh = trimesh.load(path, force="mesh")
        mesh.apply_scale(np.asarray(g.meshScale))
        meshes.append((g, mesh, model.frames[g.parentFrame].name))
    links = sorted({name for _, _, name in meshes}, key=[name for _, _, name in meshes].index)
    link_area = {name: sum(m.area for _, m, n in meshes if n == name) for name in links}
    total = sum(link_area.values())
    pts, nrm, jnt, lnk = [], [], [], []
    for g, mesh, name in meshes:
        n_link = max(min_per_link, int(round(n_points * link_area[name] / total)))
        k = max(1, int(round(n_link * mesh.area / link_area[name])))
        p, face = trimesh.sample.sample_surface(mesh, k, seed=int(rng.integers(1 << 31)))
        n = mesh.face_normals[face]
        R, t = g.placement.rotation, g.placement.translation
        pts.append(p @ R.T + t)
        nrm.append(n @ R.T)
        jnt.append(np.full(k, g.parentJoint, dtype=np.int64))
        lnk.append(np.full(k, links.index(name), dtype=np.int64))
    return SurfaceSamples(np.concatenate(pts), np.concatenate(nrm), np.concatenate(jnt), np.concatenate(lnk),
                          tuple(links))


class PoseModel:
    """The G1 for fitting: FK, world-frame Jacobians and surface samples, one ``pin.Data`` (not thread-safe).

    Attributes:
        cfg, pin_model: the robot config and the project's Pinocchio wrapper (motor-slot mapping, feet,
            self-collision), which :mod:`offline.reference` reuses.
        model, data: Pinocchio model and this class's own data.
        surface: :class:`SurfaceSamples`.
        v_joint: (n,) tangent index of each motor slot; lower/upper: (n,) joint limits [rad], motor order.
        support: (njoints, nv) bool: the tangent entries that move each joint's frame.
        group_of_slot: (n,) index into ``group_names`` of each motor slot.
        link_group: (n_links,) group index of each surface link (-1: pelvis, the root's own link).
    """

    def __init__(self, cfg: RobotConfig, n_points: int = 5000, seed: int = 0,
                 pin_model: PinModel | None = None) -> None:
        self.cfg = cfg
        self.pin_model = pin_model or PinModel(cfg)
        self.model: pin.Model = self.pin_model.model
        self.data: pin.Data = self.model.createData()
        self.nq, self.nv = int(self.model.nq), int(self.model.nv)
        self.surface = cached_surface(self.model, mjcf_path(cfg.mjcf), n_points, seed=seed)
        self.v_joint = self.pin_model.v_idx.copy()
        self.q_joint = self.pin_model.q_idx.copy()
        self.lower = np.asarray(cfg.q_lower, dtype=np.float64)
        self.upper = np.asarray(cfg.q_upper, dtype=np.float64)
        m = self.model
        self.support = np.zeros((m.njoints, self.nv), dtype=bool)
        for j in range(1, m.njoints):
            for s in m.supports[j]:
                if s > 0:
                    self.support[j, m.idx_vs[s]: m.idx_vs[s] + m.nvs[s]] = True
        self.group_names = tuple(GROUPS)
        self.group_of_slot = np.array([_group_of(name) for name in cfg.joint_names], dtype=np.int64)
        # a link belongs to the group of the joint that carries it
        slot_of_joint = {int(m.getJointId(name)): i for i, name in enumerate(cfg.joint_names)}
        link_joint = {int(self.surface.link[k]): int(self.surface.joint[k]) for k in range(len(self.surface.link))}
        self.link_group = np.array([self.group_of_slot[slot_of_joint[link_joint[i]]] if link_joint[i] in slot_of_joint
                                    else -1 for i in range(len(self.surface.link_names))], dtype=np.int64)

    # ------------------------------------------------------------------ configuration

    def q_from(self, root_pos_w: np.ndarray, root_quat_wxyz: np.ndarray, q_motor: np.ndarray) -> np.ndarray:
        """(nq,) Pinocchio configuration from root pose (3,), (4,) wxyz and joints (n,) in motor order."""
        return self.pin_model.q_pin(q_motor, root_pos_w, root_quat_wxyz)

    def split(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(root_pos (3,), root_quat_wxyz (4,), q_motor (n,)) of a Pinocchio configuration."""
        x, y, z, w = q[3:7]
        q_motor = np.where(self.q_joint >= 0, q[np.maximum(self.q_joint, 0)], 0.0)
        return q[0:3].copy(), np.array([w, x, y, z]) / np.linalg.norm(q[3:7]), q_motor

    def default_q(self, root_pos_w: np.ndarray | None = None, yaw: float = 0.0) -> np.ndarray:
        """The config's default pose, root at root_pos_w (default: feet on z = 0 at the origin), heading yaw."""
        quat = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
        q = self.q_from(np.zeros(3), quat, np.asarray(self.cfg.q_default))
        if root_pos_w is None:
            feet = self.pin_model.foot_points(q)
            q[2] = -min(float(f[:, 2].min()) for f in feet.values())
        else:
            q[0:3] = root_pos_w
        return q

    def clamp(self, q: np.ndarray) -> np.ndarray:
        """q with every joint inside its limits."""
        out = q.copy()
        k = self.q_joint >= 0
        out[self.q_joint[k]] = np.clip(q[self.q_joint[k]], self.lower[k], self.upper[k])
        return out

    # ------------------------------------------------------------------ kinematics

    def placements(self, q: np.ndarray, jacobians: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """(R (njoints, 3, 3), t (njoints, 3)) world placements of every joint frame at q.

        With ``jacobians`` the world-frame joint Jacobians are computed too (:meth:`point_jacobian_rows`).
        """
        m, d = self.model, self.data
        if jacobians:
            pin.computeJointJacobians(m, d, q)
        else:
            pin.forwardKinematics(m, d, q)
        R = np.empty((m.njoints, 3, 3))
        t = np.empty((m.njoints, 3))
        for j in range(m.njoints):
            R[j] = d.oMi[j].rotation
            t[j] = d.oMi[j].translation
        return R, t

    def surface_world(self, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Surface samples in the world: points (N, 3) [m] and normals (N, 3) at the placements R, t."""
        s = self.surface
        Rj = R[s.joint]
        p = np.einsum("nij,nj->ni", Rj, s.p_local) + t[s.joint]
        n = np.einsum("nij,nj->ni", Rj, s.n_local)
        return p, n

    def point_jacobian_rows(self, p_w: np.ndarray, joint: np.ndarray, direction: np.ndarray | None = None
                            ) -> np.ndarray:
        """Jacobians of world points fixed on the given joints' bodies, after ``placements(..., jacobians=True)``.

        p_w: (k, 3) points [m]; joint: (k,) carrying joint ids. With ``direction`` (k, 3): the (k, nv) rows
        ``direction . dp/dv``; without: (k, 3, nv). Uses the spatial (world-origin) Jacobian: a point's
        velocity is v_o + w x p, restricted to the joints that support its body.
        """
        J = self.data.J  # (6, nv): linear velocity of the world origin, angular velocity
        Jv, Jw = J[:3], J[3:]
        sup = self.support[joint]
        if direction is not None:
            # d . (v + w x p) = d . v + (p x d) . w
            pxd = np.cross(p_w, direction)
            return (direction @ Jv + pxd @ Jw) * sup
        # v + w x p = v - p x w: rows x, y, z
        px, py, pz = p_w[:, 0:1], p_w[:, 1:2], p_w[:, 2:3]
        out = np.empty((len(p_w), 3, self.nv))
        out[:, 0] = Jv[0] + Jw[1] * pz - Jw[2] * py
        out[:, 1] = Jv[1] + Jw[2] * px - Jw[0] * pz
        out[:, 2] = Jv[2] + Jw[0] * py - Jw[1] * px
        return out * sup[:, None, :]

    def integrate(self, q: np.ndarray, dv: np.ndarray) -> np.ndarray:
        return pin.integrate(self.model, q, dv)

    def difference(self, q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
        """(nv,) tangent vector taking q0 to q1."""
        return pin.difference(self.model, q0, q1)


def _group_of(joint_name: str) -> int:
    for i, prefixes in enumerate(GROUPS.values()):
        if joint_name.startswith(prefixes):
            return i
    return len(GROUPS) - 1  # unknown joints count with the last group (never on the G1)
