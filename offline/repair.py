"""Contact-aware repair of a reference motion: joints in limits, no self-collision, feet on the terrain.

Order: joint limits (clamp); self-collision (push the colliding capsule pairs apart along their distance
gradients, minimum-norm); feet, by inverse kinematics on the root translation and the leg joints:
  * in contact: the foot is pinned for the whole contact run (its horizontal position the run's median,
    optionally flat on the terrain with its own heading), and lowered or raised so that its soles touch
    the terrain and none is below it: neither sunk nor hovering;
  * out of contact: a foot whose soles are below the terrain is raised onto it;
  * the correction fades out over ``blend_s`` around each contact run, so the motion stays smooth.
The IK is a damped Gauss-Newton on the 6-D foot errors with the leg joint limits as hard bounds
(:func:`offline.pose.fit.solve_box`). Configurations are Pinocchio's (T, nq), 50 Hz or any rate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from gvhc.offline.contacts import _runs, foot_clearance, sole_points
from gvhc.offline.pose.fit import solve_box
from gvhc.offline.terrain import HeightMap
from gvhc.robot.pin_model import PinModel


@dataclass(frozen=True)
class RepairConfig:
    flatten: bool = True  # feet in contact flat on the terrain (their own heading kept)
    pin_xy: bool = True  # feet in contact do not slide
    blend_s: float = 0.1
    ik_iters: int = 6
    w_root: float = 30.0  # IK step cost per m^2 of root translation (the root is the best-observed part) ...
    w_joint: float = 1.0  # ... and per rad^2 of leg joint motion, relative to the foot errors
    self_collision_clearance_m: float = 0.0
    self_collision_iters: int = 5


@dataclass(frozen=True)
class RepairReport:
    penetration_before_m: float  # deepest sole point below the terrain, any frame
    penetration_after_m: float
    hover_in_contact_before_m: float  # highest lowest-sole-point above the terrain while in contact
    hover_in_contact_after_m: float
    frames_ik: int
    frames_self_collision_before: int
    frames_self_collision_after: int
    frames_joint_limits: int


class FootRepair:
    """Inverse kinematics of the two feet on one Pinocchio model (own data; not thread-safe)."""

    def __init__(self, pin_model: PinModel, cfg: RepairConfig = RepairConfig()) -> None:
        self.pm = pin_model
        self.cfg = cfg
        m = pin_model.model
        self.model, self.data = m, m.createData()
        self.feet = tuple(pin_model.cfg.foot_bodies)
        self.frame_ids = [m.getFrameId(f, pin.FrameType.BODY) for f in self.feet]
        names = pin_model.cfg.joint_names
        legs = [i for i, n in enumerate(names) if n.startswith(("left_hip", "left_knee", "left_ankle", "right_hip",
                                                               "right_knee", "right_ankle"))]
        self.leg_slots = np.array(legs)
        self.vars = np.concatenate([[0, 1, 2], pin_model.v_idx[self.leg_slots]])  # root translation + legs
        self.lower = np.asarray(pin_model.cfg.q_lower)[self.leg_slots]
        self.upper = np.asarray(pin_model.cfg.q_upper)[self.leg_slots]
        self.q_leg = pin_model.q_idx[self.leg_slots]
        self.reg = np.concatenate([np.full(3, cfg.w_root), np.full(len(legs), cfg.w_joint)]) * 1e-3
        # sole points in each foot's frame (constant), from the neutral pose
        q0 = pin_model.q_pin(np.zeros(pin_model.cfg.n))
        soles = sole_points(pin_model, q0[None])[0]
        self.sole_local = []
        for k, fid in enumerate(self.frame_ids):
            T = self.placement(q0, k)
            self.sole_local.append((soles[k] - T.translation) @ T.rotation)

    def placement(self, q: np.ndarray, k: int) -> pin.SE3:
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[self.frame_ids[k]]

    def foot_poses(self, q: np.ndarray) -> list[pin.SE3]:
        pin.framesForwardKinematics(self.model, self.data, q)
        return [self.data.oMf[f].copy() for f in self.frame_ids]

    def rest_on(self, T: pin.SE3, k: int, terrain: HeightMap) -> pin.SE3:
        """T moved vertically so that foot k's soles are on the terrain, none below it."""
        soles = self.sole_local[k] @ T.rotation.T + T.translation
        dz = float(np.max(terrain.surface_below(soles) - soles[:, 2]))
        return pin.SE3(T.rotation, T.translation + np.array([0.0, 0.0, dz]))

    def solve(self, q: np.ndarray, targets: list[pin.SE3 | None]) -> np.ndarray:
        """q moved (root translation and legs) so that each foot with a target reaches it."""
        m, d, cfg = self.model, self.data, self.cfg
        q = q.copy()
        for _ in range(cfg.ik_iters):
            # root translation in world axes: the free-flyer's linear tangent is in the root frame
            R = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix()
            pin.computeJointJacobians(m, d, q)
            pin.updateFramePlacements(m, d)
            rows, errs = [], []
            for k, target in enumerate(targets):
                if target is None:
                    continue
                fid = self.frame_ids[k]
                cur = d.oMf[fid]
                e_pos = target.translation - cur.translation
                e_rot = pin.log3(target.rotation @ cur.rotation.T)
                J = pin.getFrameJacobian(m, d, fid, pin.LOCAL_WORLD_ALIGNED)
                Js = J[:, self.vars]
                Js[:, 0:3] = Js[:, 0:3] @ R.T
                rows.append(Js)
                errs.append(np.concatenate([e_pos, e_rot]))
            if not rows:
                return q
            J = np.concatenate(rows)
            e = np.concatenate(errs)
            if np.abs(e).max() < 1e-5:
                break
            H = J.T @ J + np.diag(self.reg)
            g = -J.T @ e
            qj = q[self.q_leg]
            idx = np.arange(3, len(self.vars))
            dx = solve_box(H, g, idx, self.lower - qj, self.upper - qj)
            dv = np.zeros(m.nv)
            dv[self.vars] = dx
            dv[0:3] = R.T @ dx[0:3]
            q = pin.integrate(m, q, dv)
            q[self.q_leg] = np.clip(q[self.q_leg], self.lower, self.upper)
        return q


def _flat(R: np.ndarray) -> np.ndarray:
    """The rotation with R's heading (its x axis projected on the floor) and no roll or pitch."""
    x = R[:, 0].copy()
    x[2] = 0.0
    n = np.linalg.norm(x)
    x = np.array([1.0, 0.0, 0.0]) if n < 1e-9 else x / n
    return np.stack([x, np.array([-x[1], x[0], 0.0]), np.array([0.0, 0.0, 1.0])], axis=1)


def _interp_se3(a: pin.SE3, b: pin.SE3, w: float) -> pin.SE3:
    """(1 - w) a + w b on SE(3) (translation linear, rotation geodesic)."""
    R = a.rotation @ pin.exp3(w * pin.log3(a.rotation.T @ b.rotation))
    return pin.SE3(R, (1 - w) * a.translation + w * b.translation)


def repair(pin_model: PinModel, q_pin: np.ndarray, contacts: np.ndarray, terrain: HeightMap, fps: float,
           cfg: RepairConfig = RepairConfig()) -> tuple[np.ndarray, RepairReport]:
    """Repaired configurations (T, nq) and a report; contacts (T, F) bool in cfg.foot_bodies order."""
    pm = pin_model
    q = np.array(q_pin, dtype=np.float64)
    T = len(q)
    lo, hi = np.asarray(pm.cfg.q_lower), np.asarray(pm.cfg.q_upper)
    act = pm.q_idx >= 0
    qi = pm.q_idx[act]
    limits = int(np.any((q[:, qi] < lo[act] - 1e-9) | (q[:, qi] > hi[act] + 1e-9), axis=1).sum())
    q[:, qi] = np.clip(q[:, qi], lo[act], hi[act])
    # self-collision
    coll_before = 0
    for t in range(T):
        qm = _motor(pm, q[t])
        rep = pm.self_collision(qm, cfg.self_collision_clearance_m)
        if rep.ok:
            continue
        coll_before += 1
        for _ in range(cfg.self_collision_iters):
            pairs = [(a, b) for a, b, _ in rep.below]
            dj = pm.distance_jacobians(qm, pairs)
            need = cfg.self_collision_clearance_m + 0.005 - dj.distance
            qm = np.clip(qm + _separating_step(dj.gradient, need, qm, lo, hi), lo, hi)
            rep = pm.self_collision(qm, cfg.self_collision_clearance_m)
            if rep.ok:
                break
        q[t, qi] = qm[act]
    # feet
    fr = FootRepair(pm, cfg)
    soles = sole_points(pm, q)
    clear_before = foot_clearance(soles, terrain)
    pen_before = float(max(0.0, -terrain.clearance(soles).min()))
    hover_before = float(np.max(np.where(contacts, clear_before, -np.inf), initial=0.0))
    poses = [fr.foot_poses(q[t]) for t in range(T)]
    F = len(fr.feet)
    targets: list[list[pin.SE3 | None]] = [[None] * F for _ in range(T)]
    blend = max(1, int(round(cfg.blend_s * fps)))
    for k in range(F):
        weight = np.zeros(T)
        goal: list[pin.SE3 | None] = [None] * T
        for a, b, on in _runs(contacts[:, k]):
            if not on:
                continue
            xy = np.median([poses[t][k].translation[:2] for t in range(a, b)], axis=0)
            for t in range(a, b):
                P = poses[t][k]
                R = _flat(P.rotation) if cfg.flatten else P.rotation
                p = P.translation.copy()
                if cfg.pin_xy:
                    p[:2] = xy
                goal[t] = fr.rest_on(pin.SE3(R, p), k, terrain)
                weight[t] = 1.0
            # fade the run's first and last corrections in and out
            for j in range(1, blend + 1):
                w = 1.0 - j / (blend + 1)
                for t, edge in ((a - j, a), (b - 1 + j, b - 1)):
                    if 0 <= t < T and w > weight[t]:
                        E = poses[edge][k]
                        delta = goal[edge] * E.inverse()  # the correction applied at the run's edge
                        goal[t] = delta * poses[t][k]
                        weight[t] = w
        for t in range(T):
            P = poses[t][k]
            tgt = P if goal[t] is None else _interp_se3(P, goal[t], weight[t])
            low = fr.rest_on(tgt, k, terrain)  # never below the terrain
            if low.translation[2] > tgt.translation[2]:
                tgt = low
            if goal[t] is not None or low.translation[2] - P.translation[2] > 1e-6:
                targets[t][k] = tgt
    frames_ik = 0
    for t in range(T):
        if all(x is None for x in targets[t]):
            continue
        # a foot without its own target holds its pose while the root moves
        full = [targets[t][k] if targets[t][k] is not None else poses[t][k] for k in range(F)]
        q[t] = fr.solve(q[t], full)
        frames_ik += 1
    soles = sole_points(pm, q)
    clear_after = foot_clearance(soles, terrain)
    coll_after = sum(not pm.self_collision(_motor(pm, q[t]), cfg.self_collision_clearance_m).ok for t in range(T))
    report = RepairReport(
        pen_before, float(max(0.0, -terrain.clearance(soles).min())), hover_before,
        float(np.max(np.where(contacts, clear_after, -np.inf), initial=0.0)), frames_ik, coll_before, int(coll_after),
        limits)
    return q, report


def _separating_step(G: np.ndarray, need: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                     max_step: float = 0.1) -> np.ndarray:
    """Damped minimum-norm joint step (n,) with G step = need (G (k, n) distance gradients, need (k,) [m]).

    Joints at a limit that the step would push further are left out (and the step re-solved); the step
    is scaled down as a whole, not clipped per joint, so its direction is kept: at most max_step [rad].
    """
    free = np.ones(len(q), dtype=bool)
    step = np.zeros(len(q))
    for _ in range(4):
        Gf = G[:, free]
        step = np.zeros(len(q))
        step[free] = Gf.T @ np.linalg.solve(Gf @ Gf.T + 1e-4 * np.eye(len(need)), need)
        blocked = free & (((q >= hi - 1e-9) & (step > 0)) | ((q <= lo + 1e-9) & (step < 0)))
        if not blocked.any():
            break
        free &= ~blocked
    big = np.abs(step).max(initial=0.0)
    return step * (max_step / big) if big > max_step else step


def _motor(pm: PinModel, q: np.ndarray) -> np.ndarray:
    return np.where(pm.q_idx >= 0, q[np.maximum(pm.q_idx, 0)], 0.0)
