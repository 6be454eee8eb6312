"""Pinocchio model of the robot for the safety checks: kinematics, CoM, feet and capsule self-collision.

Built from the SAME MJCF file the simulator loads (``gvhc.robot.assets.mjcf_path(cfg.mjcf)``):
``pin.buildModelFromMJCF`` gives the kinematic tree with the MJCF's ``freejoint`` as a free-flyer root,
``pin.buildGeomFromMJCF(..., pin.COLLISION)`` the capsule/sphere collision geoms (``*_collision``).

Conventions at this boundary:

* Motor order: every ``q_motor`` argument is ``(cfg.n,)`` [rad] in SDK motor-slot order. Pinocchio's joint
  order is NOT assumed to match; joints are mapped to slots by name once, at construction.
* Quaternions: the project uses ``[w, x, y, z]`` everywhere; Pinocchio's free-flyer configuration is
  ``[x, y, z, qx, qy, qz, qw]`` (xyzw). :meth:`PinModel.q_pin` is the one place that converts.
* Frames: "world" is Pinocchio's universe frame, identical to the MuJoCo world when the base pose passed to
  :meth:`PinModel.q_pin` is the simulator's ``qpos[0:7]``. Lengths in m, angles in rad.
* Locked joints (``cfg.locked_joints``, e.g. the 23-DoF G1): the FULL model is kept and those joints are held
  at 0 (whatever their slot of ``q_motor`` holds), which is what the simulator does by deleting them. Their
  gradient columns are 0. Keeping the full model means one index layout for every variant.

Self-collision pairs: all pairs of collision geoms, minus those filtered ONCE at load from the model's own
geometry (see :attr:`PinModel.filtered_pairs`): same rigid body, parent/child bodies, and pairs already in
contact (distance <= 0) at the neutral pose or at the config's default pose. Self-collision is computed with
the base at the identity (the base pose does not change distances between the robot's own geoms).

Not thread-safe: one ``pin.Data`` / ``pin.GeometryData`` per instance, reused by every call.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from gvhc.robot.assets import mjcf_path
from gvhc.runtime.errors import ConfigError
from gvhc.robot.config import RobotConfig

log = logging.getLogger(__name__)



def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (k, 3) arrays (np.cross costs ~15 us of overhead per call)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


@dataclass(frozen=True, slots=True)
class FilteredPair:
    """A geom pair removed from the self-collision check at load, and why.

    reason: ``"same body"``, ``"parent/child"``, or ``"touching at neutral"`` / ``"touching at default"`` /
    ``"touching at neutral and default"``; distance: the pair's signed distance [m] at the neutral pose
    (NaN for "same body" pairs, which are not measured).
    """

    geom_a: str
    geom_b: str
    reason: str
    distance: float


@dataclass(frozen=True, slots=True)
class CollisionReport:
    """Result of :meth:`PinModel.self_collision`.

    min_distance: smallest signed distance [m] over the active pairs (negative = penetration depth).
    closest: (geom_a, geom_b) of that pair.
    below: every (geom_a, geom_b, distance [m]) with distance < the requested clearance, closest first.
    """

    min_distance: float
    closest: tuple[str, str]
    below: list[tuple[str, str, float]]

    @property
    def ok(self) -> bool:
        """True when no pair is below the clearance."""
        return not self.below


@dataclass(frozen=True, slots=True)
class DistanceJacobians:
    """Distances of k geom pairs and their gradients, from :meth:`PinModel.distance_jacobians`.

    pairs: the k (geom_a, geom_b) as requested. distance: (k,) signed [m].
    gradient: (k, n) d(distance)/d(q_motor) [m/rad] in motor order (0 in locked slots).
    point_a, point_b: (k, 3) witness points on geom_a / geom_b [m], base frame (= world at identity base).
    normal: (k, 3) unit vector from geom_a towards geom_b (coal's normal), same frame.
    """

    pairs: tuple[tuple[str, str], ...]
    distance: np.ndarray
    gradient: np.ndarray
    point_a: np.ndarray
    point_b: np.ndarray
    normal: np.ndarray


class PinModel:
    """Kinematics, CoM, foot points and self-collision of ``cfg``'s robot, from its MJCF.

    Attributes:
        cfg: the robot config.
        model, data: Pinocchio model (full, free-flyer root) and its data.
        geom_model, geom_data: collision geometry; ``geom_model.collisionPairs`` holds only the active pairs.
        nq, nv: Pinocchio configuration / velocity sizes (7 + joints, 6 + joints).
        body_names: MJCF body names, in the row order of :meth:`body_poses`.
        geom_names: collision geom names; geom_bodies: the MJCF body of each, same order.
        active_pairs: (geom_a, geom_b) names of the checked pairs, in ``collisionPairs`` order.
        filtered_pairs: the removed pairs with their reason (:class:`FilteredPair`).
        q_idx: (n,) index into q_pin of each motor slot, -1 for locked joints.
        v_idx: (n,) index into the velocity/tangent vector of each motor slot, -1 for locked joints.
    """

    def __init__(self, cfg: RobotConfig) -> None:
        self.cfg = cfg
        path = str(mjcf_path(cfg.mjcf))
        self.model: pin.Model = pin.buildModelFromMJCF(path)
        m = self.model
        if m.njoints < 2 or m.joints[1].shortname() != "JointModelFreeFlyer":
            raise ConfigError(f"{path}: expected a freejoint on the root body {cfg.base_body!r}")
        self.nq, self.nv = int(m.nq), int(m.nv)

        # Motor slot -> Pinocchio joint, by name.
        n = cfg.n
        self.q_idx = np.full(n, -1, dtype=np.int64)
        self.v_idx = np.full(n, -1, dtype=np.int64)
        self._joint_of_slot = np.zeros(n, dtype=np.int64)
        for i, jc in enumerate(cfg.joints):
            if not m.existJointName(jc.name):
                raise ConfigError(f"{cfg.source}: joint {jc.name!r} is not in the MJCF {path}")
            jid = m.getJointId(jc.name)
            if m.nqs[jid] != 1 or m.nvs[jid] != 1:
                raise ConfigError(f"{path}: joint {jc.name!r} is not a 1-DoF joint")
            self._joint_of_slot[i] = jid
            if jc.name not in cfg.locked_joints:
                self.q_idx[i] = m.idx_qs[jid]
                self.v_idx[i] = m.idx_vs[jid]
        self._active_slots = np.flatnonzero(self.q_idx >= 0)
        self._active_q = self.q_idx[self._active_slots]
        self._active_v = self.v_idx[self._active_slots]
        mapped = {int(j) for j in self._joint_of_slot}
        unmapped = [m.names[j] for j in range(2, m.njoints) if j not in mapped]
        if unmapped:
            raise ConfigError(f"{cfg.source}: MJCF joints {unmapped} have no motor slot in the config")

        self.data: pin.Data = m.createData()
        self._q_base = self.q_pin(np.zeros(n))  # identity base, used for self-collision

        # Bodies: MJCF bodies are Pinocchio BODY frames with the same names.
        self._body_frames = [f for f in range(m.nframes) if m.frames[f].type == pin.FrameType.BODY]
        self.body_names: tuple[str, ...] = tuple(m.frames[f].name for f in self._body_frames)
        if cfg.base_body not in self.body_names:
            raise ConfigError(f"{cfg.source}: base_body {cfg.base_body!r} is not a body in {path}")
        if m.frames[m.getFrameId(cfg.base_body, pin.FrameType.BODY)].parentJoint != 1:
            raise ConfigError(f"{cfg.source}: base_body {cfg.base_body!r} is not the MJCF's free-floating root body")

        # Collision geometry.
        gm = pin.buildGeomFromMJCF(m, path, pin.COLLISION)
        self.geom_names: tuple[str, ...] = tuple(g.name for g in gm.geometryObjects)
        self.geom_bodies: tuple[str, ...] = tuple(m.frames[g.parentFrame].name for g in gm.geometryObjects)
        self._geom_joint = np.array([g.parentJoint for g in gm.geometryObjects], dtype=np.int64)
        self._foot_local = self._foot_geometry(gm, path)
        self.geom_model: pin.GeometryModel = gm
        self._filter_pairs()
        self.geom_data: pin.GeometryData = pin.GeometryData(gm)
        self._pair_index = {}
        for k, (a, b) in enumerate(self.active_pairs):
            self._pair_index[(a, b)] = k
            self._pair_index[(b, a)] = k
        # Per active pair: which dofs move geom a / geom b (the support of its joint), (npairs, nv) 0/1.
        support = np.zeros((m.njoints, self.nv), dtype=bool)
        for j in range(1, m.njoints):
            for s_ in m.supports[j]:
                if s_ > 0:
                    support[j, m.idx_vs[s_]: m.idx_vs[s_] + m.nvs[s_]] = True
        ga = [gm.collisionPairs[k].first for k in range(len(self.active_pairs))]
        gb = [gm.collisionPairs[k].second for k in range(len(self.active_pairs))]
        self._pair_support_a = support[self._geom_joint[ga]].astype(np.float64)
        self._pair_support_b = support[self._geom_joint[gb]].astype(np.float64)
        # References into geom_data's result vector, stable because the vector is never resized.
        self._results = [self.geom_data.distanceResults[k] for k in range(len(self.active_pairs))]

    # ---------------------------------------------------------------- configuration

    def q_pin(
        self,
        q_motor: np.ndarray,
        base_pos_w: np.ndarray | None = None,
        base_quat_wxyz: np.ndarray | None = None,
    ) -> np.ndarray:
        """Pinocchio configuration (nq,) from motor angles and a base pose.

        q_motor: (n,) joint angles [rad], motor order; locked slots are ignored (set to 0).
        base_pos_w: (3,) base-body origin in world [m]; default the origin.
        base_quat_wxyz: (4,) base orientation in world, [w, x, y, z] (need not be unit, normalised here);
            default identity. Returned as Pinocchio's [qx, qy, qz, qw] in q[3:7].
        """
        q_motor = np.asarray(q_motor, dtype=np.float64)
        if q_motor.shape != (self.cfg.n,):
            raise ValueError(f"q_motor: expected shape ({self.cfg.n},), got {q_motor.shape}")
        q = np.zeros(self.nq)
        if base_pos_w is not None:
            q[0:3] = base_pos_w
        if base_quat_wxyz is None:
            q[6] = 1.0
        else:
            w, x, y, z = np.asarray(base_quat_wxyz, dtype=np.float64)
            s = (w * w + x * x + y * y + z * z) ** 0.5
            if not s > 1e-9:
                raise ValueError(f"base_quat_wxyz {base_quat_wxyz}: zero or non-finite quaternion")
            q[3], q[4], q[5], q[6] = x / s, y / s, z / s, w / s
        q[self._active_q] = q_motor[self._active_slots]
        return q

    # ---------------------------------------------------------------- kinematics

    def body_poses(self, q_pin: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """(nb, 4, 4) T_world_body for every body, rows in :attr:`body_names` order (hot-path form).

        q_pin: (nq,) from :meth:`q_pin`. out: optional preallocated (nb, 4, 4) array, filled and returned.
        """
        m, d = self.model, self.data
        pin.framesForwardKinematics(m, d, q_pin)
        if out is None:
            out = np.empty((len(self._body_frames), 4, 4))
        for i, f in enumerate(self._body_frames):
            out[i] = d.oMf[f].homogeneous
        return out

    def body_placements(self, q_pin: np.ndarray) -> dict[str, np.ndarray]:
        """T_world_body (4, 4) per MJCF body name (translation [m] in [:3, 3]); see :meth:`body_poses`."""
        poses = self.body_poses(q_pin)
        return {name: poses[i] for i, name in enumerate(self.body_names)}

    def com(self, q_pin: np.ndarray) -> np.ndarray:
        """(3,) centre of mass of the whole robot in world [m]."""
        return pin.centerOfMass(self.model, self.data, q_pin, False).copy()

    @property
    def mass(self) -> float:
        """Total mass [kg]."""
        return float(sum(inert.mass for inert in self.model.inertias))

    def foot_points(self, q_pin: np.ndarray, bottom: bool = True) -> dict[str, np.ndarray]:
        """World positions (k, 3) [m] of the foot collision capsules' endpoints, per foot body (cfg.foot_bodies).

        Each capsule gives 2 points (its segment's ends; a sphere gives 1). With ``bottom`` (default) each point
        is moved down by the capsule radius along world z: the point of the end sphere that touches a flat
        floor, i.e. the support polygon corner. With ``bottom=False``: the segment endpoints themselves.
        """
        m, d = self.model, self.data
        pin.forwardKinematics(m, d, q_pin)
        out = {}
        for foot, (jid, pts, radius) in self._foot_local.items():
            omi = d.oMi[jid]
            w = pts @ omi.rotation.T + omi.translation
            if bottom:
                w[:, 2] -= radius
            out[foot] = w
        return out

    # ---------------------------------------------------------------- collision

    def self_collision(self, q_motor: np.ndarray, min_clearance: float = 0.0) -> CollisionReport:
        """Signed distances of all active geom pairs at joint pose ``q_motor`` (n,) [rad], base at identity.

        min_clearance [m]: pairs with distance < this are listed in ``below`` (0: only penetrations).
        Cost: one FK + coal distances of the active pairs in C++; the Python loop over the results runs only
        when the closest pair is below the clearance.
        """
        q = self._q_motor_only(q_motor)
        k = pin.computeDistances(self.model, self.data, self.geom_model, self.geom_data, q)
        dmin = self._results[k].min_distance
        below: list[tuple[str, str, float]] = []
        if dmin < min_clearance:
            dists = np.array([r.min_distance for r in self._results])
            hits = np.flatnonzero(dists < min_clearance)
            for i in hits[np.argsort(dists[hits], kind="stable")]:
                a, b = self.active_pairs[i]
                below.append((a, b, float(dists[i])))
        return CollisionReport(float(dmin), self.active_pairs[k], below)

    def reach_bounds(self) -> np.ndarray:
        """(n,) [m] per motor slot: an upper bound on how far any point of any collision geom moved by that
        joint lies from the joint's origin, over every configuration (0 for locked slots).

        A change dq of the joints moves a geom relative to any other by at most sum_j R_j |dq_j| (each joint
        rotates the geoms below it about an axis through its origin, a point at r from it by at most r |dq_j|,
        and a common ancestor moves both geoms rigidly), so no pair's signed distance changes by more. The
        bound per geom is the chain of joint offsets from joint j down to the geom's joint, plus the geom's
        offset and its bounding sphere: lengths, not angles, so no configuration can exceed it.
        """
        m, gm = self.model, self.geom_model
        reach_of_joint = np.zeros(m.njoints)
        for g in gm.geometryObjects:
            geo = g.geometry
            geo.computeLocalAABB()
            extent = (float(np.linalg.norm(g.placement.translation)) + float(np.linalg.norm(geo.aabb_center))
                      + float(geo.aabb_radius) + float(geo.getSweptSphereRadius()))
            # walk up from the geom's joint, adding each joint's offset from its parent on the way
            j, length = int(g.parentJoint), 0.0
            while j > 0:
                reach_of_joint[j] = max(reach_of_joint[j], length + extent)
                length += float(np.linalg.norm(m.jointPlacements[j].translation))
                j = int(m.parents[j])
        out = np.zeros(self.cfg.n)
        out[self._active_slots] = reach_of_joint[self._joint_of_slot[self._active_slots]]
        return out

    def distance_jacobians(
        self, q_motor: np.ndarray, pairs: Sequence[tuple[str, str]] | None = None
    ) -> DistanceJacobians:
        """Signed distance d and its gradient dd/dq_motor (n,) for each given active pair, base at identity.

        pairs: (geom_a, geom_b) names from :attr:`active_pairs` (either order); None = all active pairs.
        The gradient is ``n . (J_b(p_b) - J_a(p_a))`` with p_a, p_b coal's witness points, n its normal from
        a to b and J the world-frame linear Jacobian of the point fixed on each geom's body (the envelope
        theorem: the witness points' own motion along the surfaces does not change d to first order). For
        capsules and spheres this holds for penetrating pairs too (d < 0); the tests check it against central
        finite differences in both cases. Cost: ~2.5 us per pair plus ~10 us, Python loop over the pairs.
        """
        if pairs is None:
            pairs = self.active_pairs
        ids = []
        for a, b in pairs:
            try:
                ids.append(self._pair_index[(a, b)])
            except KeyError:
                raise ValueError(
                    f"geom pair ({a!r}, {b!r}) is not an active collision pair; see PinModel.active_pairs "
                    f"and PinModel.filtered_pairs"
                ) from None
        m, d, gm, gd = self.model, self.data, self.geom_model, self.geom_data
        q = self._q_motor_only(q_motor)
        pin.computeJointJacobians(m, d, q)  # FK + data.J: every dof's motion in the world frame
        pin.updateGeometryPlacements(m, d, gm, gd)
        k = len(ids)
        dist = np.empty(k)
        p1 = np.empty((k, 3))
        p2 = np.empty((k, 3))
        nrm = np.empty((k, 3))
        for row, pid in enumerate(ids):
            res = pin.computeDistance(gm, gd, pid)
            dist[row] = res.min_distance
            p1[row] = res.getNearestPoint1()
            p2[row] = res.getNearestPoint2()
            nrm[row] = res.normal
        # World-frame Jacobian of a point p fixed on the body of joint j: J_lin - [p]x J_ang over the dofs that
        # support j. n . J_p = n . J_lin - (n x p) . J_ang, masked by each pair's support.
        jac = d.J
        sup_a = self._pair_support_a[ids]
        sup_b = self._pair_support_b[ids]
        ang = jac[3:]
        grad_v = (nrm @ jac[:3]) * (sup_b - sup_a)
        grad_v -= (_cross(nrm, p2) @ ang) * sup_b
        grad_v += (_cross(nrm, p1) @ ang) * sup_a
        grad = np.zeros((k, self.cfg.n))
        grad[:, self._active_slots] = grad_v[:, self._active_v]
        # Report in the caller's (a, b) order.
        swap = np.array([self.active_pairs[pid][0] != pairs[row][0] for row, pid in enumerate(ids)], dtype=bool)
        pa = np.where(swap[:, None], p2, p1)
        pb = np.where(swap[:, None], p1, p2)
        nrm[swap] *= -1.0
        return DistanceJacobians(tuple((a, b) for a, b in pairs), dist, grad, pa, pb, nrm)

    def pair_distances(self, q_motor: np.ndarray) -> np.ndarray:
        """(len(active_pairs),) signed distance [m] of every active pair at ``q_motor``, base at identity."""
        q = self._q_motor_only(q_motor)
        pin.computeDistances(self.model, self.data, self.geom_model, self.geom_data, q)
        return np.array([r.min_distance for r in self._results])

    # ---------------------------------------------------------------- internals

    def _q_motor_only(self, q_motor: np.ndarray) -> np.ndarray:
        q_motor = np.asarray(q_motor, dtype=np.float64)
        if q_motor.shape != (self.cfg.n,):
            raise ValueError(f"q_motor: expected shape ({self.cfg.n},), got {q_motor.shape}")
        q = self._q_base.copy()
        q[self._active_q] = q_motor[self._active_slots]
        return q

    def _rigid_joint(self, jid: int) -> int:
        """The joint whose motion moves joint ``jid``'s body: walk up through locked joints."""
        locked = set(self.cfg.locked_joints)
        while jid > 0 and self.model.names[jid] in locked:
            jid = self.model.parents[jid]
        return int(jid)

    def _foot_geometry(self, gm: pin.GeometryModel, path: str) -> dict[str, tuple[int, np.ndarray, float]]:
        """Per foot body: (joint id, (k, 3) capsule endpoints in the joint frame, radius)."""
        m = self.model
        out = {}
        for foot in self.cfg.foot_bodies:
            if not m.existFrame(foot, pin.FrameType.BODY):
                raise ConfigError(f"{self.cfg.source}: foot body {foot!r} is not a body in {path}")
            fid = m.getFrameId(foot, pin.FrameType.BODY)
            pts, radii = [], []
            for g in gm.geometryObjects:
                if g.parentFrame != fid:
                    continue
                geo = g.geometry
                ends = [0.0] if not hasattr(geo, "halfLength") else [-geo.halfLength, geo.halfLength]
                for h in ends:
                    pts.append(g.placement.act(np.array([0.0, 0.0, h])))
                radii.append(geo.radius)
            if not pts:
                raise ConfigError(f"{path}: foot body {foot!r} has no collision geoms")
            if max(radii) - min(radii) > 1e-9:
                raise ConfigError(f"{path}: foot {foot!r} capsules have different radii {radii}")
            # Geoms are placed relative to the joint frame (g.placement is joint-relative in Pinocchio).
            out[foot] = (int(m.frames[fid].parentJoint), np.array(pts), float(radii[0]))
        return out

    def _filter_pairs(self) -> None:
        """Keep every geom pair except same body / parent-child / touching at the neutral or default pose.

        "Same body" and "parent/child" are judged on rigid bodies: bodies joined only by locked joints count
        as one. Distances are measured for every pair that is not on the same body, so each filtered
        parent/child pair records its neutral-pose distance too.
        """
        gm, m = self.geom_model, self.model
        ng = len(self.geom_names)
        eff = [self._rigid_joint(int(j)) for j in self._geom_joint]
        filtered: list[FilteredPair] = []
        measured: list[tuple[int, int, str]] = []  # (i, j, structural reason or "")
        for i in range(ng):
            for j in range(i + 1, ng):
                ji, jj = eff[i], eff[j]
                if ji == jj:
                    filtered.append(FilteredPair(self.geom_names[i], self.geom_names[j], "same body", np.nan))
                elif self._rigid_joint(int(m.parents[ji])) == jj or self._rigid_joint(int(m.parents[jj])) == ji:
                    measured.append((i, j, "parent/child"))
                else:
                    measured.append((i, j, ""))
        gm.removeAllCollisionPairs()
        for i, j, _ in measured:
            gm.addCollisionPair(pin.CollisionPair(i, j))
        gd = pin.GeometryData(gm)
        poses = {"neutral": np.zeros(self.cfg.n), "default": np.asarray(self.cfg.q_default)}
        dists = {}
        for name, qm in poses.items():
            q = self._q_motor_only(qm)
            pin.computeDistances(m, self.data, gm, gd, q)
            dists[name] = np.array([gd.distanceResults[k].min_distance for k in range(len(measured))])
        keep = []
        for k, (i, j, reason) in enumerate(measured):
            if not reason:
                touching = [name for name in poses if dists[name][k] <= 0.0]
                reason = "touching at " + " and ".join(touching) if touching else ""
            if reason:
                d0 = float(dists["neutral"][k])
                filtered.append(FilteredPair(self.geom_names[i], self.geom_names[j], reason, d0))
            else:
                keep.append((i, j))
        gm.removeAllCollisionPairs()
        for i, j in keep:
            gm.addCollisionPair(pin.CollisionPair(i, j))
        self.filtered_pairs: tuple[FilteredPair, ...] = tuple(filtered)
        self.active_pairs: tuple[tuple[str, str], ...] = tuple(
            (self.geom_names[i], self.geom_names[j]) for i, j in keep
        )
        n_total = ng * (ng - 1) // 2
        counts = ", ".join(f"{r}: {sum(f.reason == r for f in filtered)}" for r in sorted({f.reason for f in filtered}))
        log.info("self-collision: %d geoms, %d pairs, %d filtered (%s), %d active",
                 ng, n_total, len(filtered), counts, len(keep))  # fmt: skip
        for f in filtered:
            log.debug("filtered pair %s / %s: %s (d at neutral %.4f m)", f.geom_a, f.geom_b, f.reason, f.distance)
