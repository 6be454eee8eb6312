"""The OSQP safety filter's problem (safety/osqp_filter.py solves it): the smallest change of the driven targets
q* that keeps the linearized limits, built without the solver so it can be tested on its own.

* :func:`build_qp` (pure construction, never solves): the QP in x = q* (n,) [rad], motor order,

      minimise   1/2 ||x - q*_controller||^2        (P = I, q = -q*_controller)
      subject to l <= A x <= u

  with the rows in this fixed order (:class:`QpLayout`):

  ======================  =====  ======================================================================
  rows (label)            count  constraint
  ======================  =====  ======================================================================
  ``limits:<joint>``      n      the intersection of three bounds on x_j (each kept separately in the
                                 problem, :meth:`QpProblem.binding` says which one holds a solution):
                                 joint limits shrunk by ``soft_limit_margin_rad``; ``torque_bounds``
                                 (kp (x - q) + kd (dq* - dq) + tau within +-effort); the rate bound
                                 |x - q_prev_target| <= ``max_target_step_rad``
  ``collision:<a>/<b>``   K      d + grad . (x - q_meas) >= ``self_collision_clearance_m`` + a margin
  ``support:edge<i>``     S      CoM ground projection inside the support polygon by ``support_margin_m``
  ======================  =====  ======================================================================

  x holds all n motor slots so that the sparsity pattern never changes (OSQP is set up once, then only
  ``update(q, l, u, Ax)`` + a warm-started ``solve``): a slot that is not driven (kp == 0) has an inactive
  row (l = -inf, u = +inf) and a zero column in the collision and support rows, so its optimum is its
  commanded value, and it is never written back. Unused collision / support rows are padded the same way
  (inactive bounds, zero coefficients). The collision and support rows are dense over the n columns
  (explicit zeros kept) because which joints a pair or the CoM depends on changes with the pair.

Linearizations, about the measured configuration and re-done every tick:

* Self-collision: ``PinModel.distance_jacobians`` at the measured joints for the pairs closer than
  clearance + ``near_m`` at the measured pose, plus any pair already below the clearance at the commanded
  pose (so one large target step towards a farther pair is still constrained, if only to first order). At
  most K rows: the pairs below the clearance at the target first, then the measured ones, closest first; the
  rest are dropped and counted (``QpProblem.n_pairs_dropped``). A pair whose gradient has no driven column
  gets no row: the command cannot change it. Which pairs are near is found without scanning all pairs every
  tick, by a rigorous distance bound (see :class:`QpContext`).
* Support, only in ``Mode.STAND`` with every foot in contact (no height estimate: the lowest foot point is the
  ground, as in ``safety.model_rules.BalanceRule``). The CoM is linearized RELATIVE to each stance foot,
  the foot held fixed in the world (the floating base moves instead), averaged over the feet:

      d(c - p_f) = (J_com - J_f,lin + [c - p_f]x J_f,ang) dq       (world axes; base orientation: the IMU)

  where ``J_com`` is ``pin.jacobianCenterOfMass`` and J_f the foot joint's LOCAL_WORLD_ALIGNED Jacobian, both
  restricted to the driven motor columns. (J_com alone, base fixed, would say the ankles do not move the
  CoM.) The polygon is the convex hull of the foot capsules' bottoms (the points of ``PinModel.foot_points``)
  at the measured pose, reduced to at most S vertices by dropping the vertex that cuts the least area,
  repeatedly: its vertices are a subset of the hull's, so it lies inside (S = 8 keeps ~98 % of the G1's
  area). Row i:
  the signed distance of the predicted CoM projection to edge i's line stays >= ``support_margin_m``; along
  an edge the measured CoM is already closer than that to, it must not get closer (the filter stops a drift,
  it does not demand a recovery within one tick).

Feasibility priority: joint limits and the rate bound are hard. Where a joint's torque interval does not meet
them at all (fast motion near a limit), its torque bound is dropped (``QpProblem.relaxed``): the motor
saturates, as with the plain clamps, rather than the whole robot being damped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
import pinocchio as pin
import scipy.sparse as sp

from gvhc.runtime.errors import GvhcError
from gvhc.runtime.records import JointCommand, Mode, RobotState
from gvhc.robot.config import RobotConfig
from gvhc.safety.command_rules import torque_bounds
from gvhc.robot.pin_model import PinModel
from gvhc.safety.support import support_polygon

__all__ = ["INF", "QpBuildError", "QpContext", "QpLayout", "QpProblem", "RowKind", "build_qp", "reduce_polygon"]

INF = math.inf


class QpBuildError(GvhcError, ValueError):
    """The inputs to :func:`build_qp` are malformed: wrong shape, non-finite values, another robot's layout."""


class RowKind(IntEnum):
    """What a constraint row is (``QpProblem.kinds``)."""

    LIMITS = 0  # joint limit & torque & rate bounds of one joint
    COLLISION = 1
    SUPPORT = 2


# ------------------------------------------------------------------------------------------ layout


@dataclass(frozen=True)
class QpLayout:
    """The fixed shape of the QP: n variables (motor slots), n limit rows, K collision rows, S support rows.

    The constraint matrix is stored column by column (CSC) with a FIXED pattern: column j holds its limit
    row (coefficient 1) then all K + S coupling rows (dense, explicit zeros kept), so OSQP's ``Ax`` is
    ``[1, C[:, j]]`` stacked over j (:meth:`ax`), C the (K + S, n) coupling block.
    """

    n: int
    n_collision: int = 12
    n_support: int = 8
    indices: np.ndarray = field(init=False, repr=False, compare=False)
    indptr: np.ndarray = field(init=False, repr=False, compare=False)
    kinds: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.n < 1 or self.n_collision < 0 or self.n_support < 0:
            raise QpBuildError(f"QpLayout: n {self.n} must be >= 1, n_collision {self.n_collision} and "
                               f"n_support {self.n_support} >= 0")
        if 0 < self.n_support < 3:
            raise QpBuildError(f"QpLayout: n_support {self.n_support}: a polygon needs at least 3 edges (or 0)")
        n, kc = self.n, self.n_coupling
        col = np.concatenate([[0], n + np.arange(kc)])
        indices = (col[None, :] + np.concatenate([np.arange(n)[:, None], np.zeros((n, kc), dtype=np.int64)],
                                                 axis=1)).ravel()
        kinds = np.concatenate([np.full(n, RowKind.LIMITS), np.full(self.n_collision, RowKind.COLLISION),
                                np.full(self.n_support, RowKind.SUPPORT)]).astype(np.int8)
        for name, arr in (("indices", indices.astype(np.int64)),
                          ("indptr", np.arange(n + 1, dtype=np.int64) * (1 + kc)), ("kinds", kinds)):
            arr.flags.writeable = False
            object.__setattr__(self, name, arr)

    @property
    def n_coupling(self) -> int:
        return self.n_collision + self.n_support

    @property
    def m(self) -> int:
        """Number of constraint rows, n + K + S."""
        return self.n + self.n_coupling

    @property
    def nnz(self) -> int:
        """Stored entries of A (fixed): n (1 + K + S)."""
        return self.n * (1 + self.n_coupling)

    def rows(self, kind: RowKind) -> slice:
        n, k = self.n, self.n_collision
        return {RowKind.LIMITS: slice(0, n), RowKind.COLLISION: slice(n, n + k),
                RowKind.SUPPORT: slice(n + k, self.m)}[kind]

    def ax(self, coupling: np.ndarray) -> np.ndarray:
        """OSQP's ``Ax`` (A's CSC data in pattern order) from the (K + S, n) coupling block."""
        data = np.empty((self.n, 1 + self.n_coupling))
        data[:, 0] = 1.0
        data[:, 1:] = coupling.T
        return data.ravel()

    def matrix(self, coupling: np.ndarray) -> sp.csc_matrix:
        """(m, n) A with the fixed pattern (explicit zeros kept)."""
        return sp.csc_matrix((self.ax(coupling), self.indices, self.indptr), shape=(self.m, self.n))


# ------------------------------------------------------------------------------------------ problem


@dataclass(frozen=True, slots=True)
class QpProblem:
    """One tick's QP (see the module docstring). n motor slots, m = n + K + S rows, angles [rad], lengths [m].

    x_ref: (n,) the controller's target q*_controller. q_meas: (n,) the measured joints (linearization point).
    driven: (n,) kp > 0. coupling: (K + S, n) collision then support coefficients (0 in non-driven columns).
    l, u: (m,) row bounds; inactive rows hold -inf / +inf. The limit rows' bounds are the intersection of
    joint_lo/hi (soft joint limits), torque_lo/hi (``torque_bounds``; +-inf where relaxed) and rate_lo/hi, all
    (n,), -inf / +inf for slots that are not driven. relaxed: (n,) torque bounds dropped (see module doc).
    pairs: the geom pairs of the first len(pairs) collision rows; pair_distance: their distance at the
    measured pose; n_pairs_dropped: near pairs that did not fit in the K rows.
    support_active: the support rows are in force; n_edges: polygon edges used (the first support rows);
    polygon: (n_edges, 2) its CCW vertices (world xy, base at the origin); com_margin: signed distance of the
    measured CoM projection to it (nan when inactive).
    """

    layout: QpLayout
    joint_names: tuple[str, ...]
    x_ref: np.ndarray
    q_meas: np.ndarray
    driven: np.ndarray
    coupling: np.ndarray
    l: np.ndarray
    u: np.ndarray
    joint_lo: np.ndarray
    joint_hi: np.ndarray
    torque_lo: np.ndarray
    torque_hi: np.ndarray
    rate_lo: np.ndarray
    rate_hi: np.ndarray
    relaxed: np.ndarray
    pairs: tuple[tuple[str, str], ...]
    pair_distance: np.ndarray
    n_pairs_dropped: int
    support_active: bool
    n_edges: int
    polygon: np.ndarray
    com_margin: float

    # -- matrices, built on demand (the filter's hot path uses coupling / Ax) ---------------------------
    @property
    def P(self) -> sp.csc_matrix:
        """(n, n) identity."""
        return sp.identity(self.layout.n, format="csc")

    @property
    def q(self) -> np.ndarray:
        """(n,) linear cost -x_ref: 1/2 x'Px + q'x = 1/2 ||x - x_ref||^2 + const."""
        return -self.x_ref

    @property
    def A(self) -> sp.csc_matrix:
        return self.layout.matrix(self.coupling)

    @property
    def Ax(self) -> np.ndarray:
        return self.layout.ax(self.coupling)

    @property
    def kinds(self) -> np.ndarray:
        """(m,) RowKind of each row."""
        return self.layout.kinds

    @property
    def box_lo(self) -> np.ndarray:
        return self.l[: self.layout.n]

    @property
    def box_hi(self) -> np.ndarray:
        return self.u[: self.layout.n]

    @property
    def labels(self) -> tuple[str, ...]:
        """(m,) which constraint each row is: ``limits:<joint>``, ``collision:<geom_a>/<geom_b>`` (or
        ``collision:unused``), ``support:edge<i>`` (or ``support:unused``)."""
        return tuple(self.label(r) for r in range(self.layout.m))

    def label(self, row: int) -> str:
        """The label of one row (see :attr:`labels`)."""
        n, k = self.layout.n, self.layout.n_collision
        if row < n:
            return f"limits:{self.joint_names[row]}"
        if row < n + k:
            r = row - n
            return f"collision:{self.pairs[r][0]}/{self.pairs[r][1]}" if r < len(self.pairs) else "collision:unused"
        r = row - n - k
        return f"support:edge{r}" if r < self.n_edges else "support:unused"

    def row_values(self, x: np.ndarray) -> np.ndarray:
        """(m,) A x for x (n,)."""
        return np.concatenate([x, self.coupling @ x])

    def violation(self, x: np.ndarray) -> np.ndarray:
        """(m,) by how much each row is violated at x (<= 0: satisfied)."""
        v = self.row_values(x)
        return np.maximum(self.l - v, v - self.u)

    def binding_masks(self, x: np.ndarray, box_tol: float = 1e-9, row_tol: float = 1e-9):
        """Which bounds hold x (n,): (joint_limit (n,), torque (n,), rate (n,)) bool over the driven joints at
        that bound within box_tol [rad], and (K + S,) bool over the coupling rows within row_tol of their
        lower bound."""
        d = self.driven
        out = [d & ((x - lo <= box_tol) | (hi - x <= box_tol)) for lo, hi in
               ((self.joint_lo, self.joint_hi), (self.torque_lo, self.torque_hi), (self.rate_lo, self.rate_hi))]
        lc = self.l[self.layout.n:]
        out.append(np.isfinite(lc) & (self.coupling @ x - lc <= row_tol))
        return tuple(out)

    def binding(self, x: np.ndarray, box_tol: float = 1e-9, row_tol: float = 1e-9) -> list[str]:
        """:meth:`binding_masks` as labels: ``joint_limit:<j>``, ``torque:<j>``, ``rate:<j>``, then the
        coupling rows' labels (``collision:<a>/<b>``, ``support:edge<i>``)."""
        jl, tq, rt, rows = self.binding_masks(x, box_tol, row_tol)
        out = []
        for name, m in (("joint_limit", jl), ("torque", tq), ("rate", rt)):
            out += [f"{name}:{self.joint_names[i]}" for i in np.flatnonzero(m)]
        n = self.layout.n
        return out + [self.label(n + r) for r in np.flatnonzero(rows)]


# ------------------------------------------------------------------------------------------ geometry


def _area2(a: tuple[float, float], b: tuple[float, float], c: tuple[float, float]) -> float:
    return abs((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))


def reduce_polygon(poly: np.ndarray, max_vertices: int) -> np.ndarray:
    """Drop vertices of the convex CCW polygon ``poly`` (m, 2) until at most ``max_vertices`` (>= 3) remain.

    Each step removes the vertex whose triangle with its two neighbours has the least area. The result's
    vertices are a subset of the input's, so it lies inside the input polygon (conservative for support).
    Plain floats: ~2 us per removed vertex.
    """
    if max_vertices < 3:
        raise ValueError(f"max_vertices {max_vertices}: expected >= 3")
    v = [tuple(p) for p in np.asarray(poly, dtype=np.float64).tolist()]
    m = len(v)
    if m <= max_vertices:
        return np.asarray(poly, dtype=np.float64)
    area = [_area2(v[i - 1], v[i], v[(i + 1) % m]) for i in range(m)]
    while len(v) > max_vertices:
        i = min(range(len(v)), key=area.__getitem__)
        del v[i], area[i]
        m = len(v)
        for j in ((i - 1) % m, i % m):
            area[j] = _area2(v[j - 1], v[j], v[(j + 1) % m])
    return np.array(v, dtype=np.float64)


def _pair_motion_bound(pm: PinModel) -> np.ndarray:
    """W (len(active_pairs), n) [m/rad]: |d(q') - d(q)| <= W @ |q' - q| for every active pair.

    For geom g and a revolute joint j that moves it, R(j, g) bounds the distance from j's origin to any point
    of g over all configurations: the joint-origin offsets down the chain from j to g's joint, plus g's
    bounding sphere (coal's local AABB sphere) about its placement. A pair's distance changes at most by the
    motion of each geom relative to the deepest body both hang from, so only the joints that move one geom
    and not the other count.
    """
    m, gm = pm.model, pm.geom_model
    n = pm.cfg.n
    slot_of_joint = {m.getJointId(name): slot for slot, name in enumerate(pm.cfg.joint_names)
                     if name not in pm.cfg.locked_joints}  # locked joints never move
    index = {name: i for i, name in enumerate(pm.geom_names)}
    reach: dict[int, dict[int, float]] = {}  # geom -> {joint: R}
    for gi, go in enumerate(gm.geometryObjects):
        geo = go.geometry
        geo.computeLocalAABB()
        r_geom = float(np.linalg.norm(go.placement.act(np.asarray(geo.aabb_center)))) + float(geo.aabb_radius)
        out: dict[int, float] = {}
        jid, acc = int(go.parentJoint), r_geom
        while jid > 0:
            out[jid] = acc
            acc += float(np.linalg.norm(m.jointPlacements[jid].translation))
            jid = int(m.parents[jid])
        reach[gi] = out
    w = np.zeros((len(pm.active_pairs), n))
    for k, (a, b) in enumerate(pm.active_pairs):
        ra, rb = reach[index[a]], reach[index[b]]
        for r_own, r_other in ((ra, rb), (rb, ra)):
            for jid, r in r_own.items():
                if jid not in r_other and jid in slot_of_joint:
                    w[k, slot_of_joint[jid]] += r
    w.flags.writeable = False
    return w


class QpContext:
    """What :func:`build_qp` needs beyond the tick's inputs: the layout, the model's index maps, and memos
    that only save time (the results stay exact, or conservative where said):

    * Collision scan. Each pair's distance is known exactly at some earlier tick (first a full scan, ~65 us:
      a Python loop over the 469 results). A rigorous bound says which pairs may have come near since:
      ``d(q) >= d(q_ref) - W |q - q_ref|`` and ``|q - q_ref|`` <= the joints' path since then, summed tick
      by tick (one (pairs, n) matvec per tick). W [m/rad] is the largest distance from each joint to the geom
      it moves relative to the other geom of the pair (joints that move both do not change their distance;
      a point at most R from a revolute joint's origin moves at most R |dq|). Only the pairs the bound
      cannot rule out are evaluated exactly (by the caller's ``distance_jacobians``, or coal ~1.5 us each
      when many) and their reference is renewed; when more than ``max_candidates`` are in doubt, a full scan.
      The commanded pose is checked the same way (from the measured distances, memoized on the target).
    * Support polygon: which foot points make the reduced polygon is remembered; while those points still
      form a strictly convex CCW polygon it is used as is (a convex polygon on a subset of the points lies
      inside their hull: conservative, exact), else, and every ``polygon_refresh`` ticks, the hull and its
      reduction are recomputed (~40 us).

    n_collision_rows, n_support_rows: K and S. clearance_margin_m [m]: the collision rows keep
    ``clearance + clearance_margin_m`` (the cfg's clearance is what ``SelfCollisionRule`` enforces on the true
    distance; the margin absorbs the first-order error, a few mm, so the two rules do not fight).
    near_m [m]: pairs closer than that + near_m at the measured pose get a row. contact_tol_m [m]: a foot
    is in contact when its lowest point is this close to the lowest foot point. polygon_refresh: ticks
    between polygon recomputations. max_candidates: default 2 K. Not thread-safe (the model's ``pin.Data``,
    the memos); one context per robot stream of ticks.
    """

    def __init__(self, model: PinModel, *, n_collision_rows: int = 12, n_support_rows: int = 8,
                 clearance_margin_m: float = 0.005, near_m: float = 0.03, contact_tol_m: float = 0.02,
                 polygon_refresh: int = 500, max_candidates: int | None = None) -> None:
        if not near_m >= 0.0 or not contact_tol_m >= 0.0:
            raise QpBuildError(f"near_m {near_m}, contact_tol_m {contact_tol_m}: expected >= 0")
        if polygon_refresh < 1:
            raise QpBuildError(f"polygon_refresh {polygon_refresh}: expected >= 1")
        if not math.isfinite(clearance_margin_m):
            raise QpBuildError(f"clearance_margin_m {clearance_margin_m}: expected a finite length [m]")
        self.model = model
        self.layout = QpLayout(model.cfg.n, n_collision_rows, n_support_rows)
        self.near_m = near_m
        self.clearance_margin_m = float(clearance_margin_m)
        self.contact_tol_m = contact_tol_m
        self.polygon_refresh = int(polygon_refresh)
        self.max_candidates = 2 * n_collision_rows if max_candidates is None else int(max_candidates)
        m = model.model
        # Feet: (joint id, capsule end points (k, 3) in the joint frame, radius), from PinModel.foot_points at
        # the neutral pose (where the feet are flat) so that the same points are used.
        q0 = model.q_pin(np.zeros(model.cfg.n))
        ends, bottoms = model.foot_points(q0, bottom=False), model.foot_points(q0, bottom=True)
        self._feet = []
        for f in model.cfg.foot_bodies:
            jid = int(m.frames[m.getFrameId(f, pin.FrameType.BODY)].parentJoint)
            omi = model.data.oMi[jid]
            local = (ends[f] - omi.translation) @ omi.rotation
            self._feet.append((jid, local, float((ends[f][:, 2] - bottoms[f][:, 2]).max())))
        self.slots = np.flatnonzero(model.v_idx >= 0)
        self.cols = model.v_idx[self.slots]
        self.motion_bound = _pair_motion_bound(model)  # W (pairs, n) [m/rad]
        self._pair_index = {p: k for k, p in enumerate(model.active_pairs)}
        self.scans = 0  # full collision scans so far
        self._d_ref: np.ndarray | None = None  # (pairs,) each pair's distance when last known exactly
        self._used = np.zeros(0)  # (pairs,) W |dq| summed over the ticks since then: d >= d_ref - used
        self._q_last = np.zeros(model.cfg.n)  # the measured joints of the last tick
        self._target_key: bytes | None = None
        self._target_below: list[tuple[str, str]] = []
        self._poly_idx: np.ndarray | None = None  # which foot points make the reduced polygon
        self._poly_nxt = np.zeros(0, dtype=np.int64)  # index of each vertex's successor
        self._poly_age = 0

    # -- collision -----------------------------------------------------------------------------------------
    def _scan(self, q: np.ndarray) -> np.ndarray:
        """Every active pair's distance at q (~65 us), which becomes every pair's reference."""
        d = self.model.pair_distances(q)
        self._d_ref = d.copy()
        self._used = np.zeros(len(d))
        self._q_last = q.copy()
        self.scans += 1
        return d

    def observe_idx(self, idx: np.ndarray, d: np.ndarray, q: np.ndarray) -> None:
        """Active pairs idx have distances d (exact) at the joint pose q of this tick: renew their references."""
        self._d_ref[idx] = d
        self._used[idx] = 0.0

    def observe(self, pairs: list[tuple[str, str]], d: np.ndarray, q: np.ndarray) -> None:
        """As :meth:`observe_idx`, by (geom_a, geom_b) in ``PinModel.active_pairs`` order."""
        if self._d_ref is not None and pairs:
            self.observe_idx(np.array([self._pair_index[p] for p in pairs]), d, q)

    def _exact(self, q: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Distances of the active pairs idx at joint pose q (base at identity, as PinModel's self-collision):
        one FK + geometry placement, then coal per pair (~5 us + ~1.5 us per pair)."""
        pm = self.model
        gm, gd = pm.geom_model, pm.geom_data
        pin.updateGeometryPlacements(pm.model, pm.data, gm, gd, pm.q_pin(q))
        return np.array([pin.computeDistance(gm, gd, k).min_distance for k in idx.tolist()])

    def near_pairs(self, q_meas: np.ndarray, x_ref: np.ndarray,
                   clearance: float) -> tuple[list[tuple[str, str]], int]:
        """(pairs, n_target) to evaluate for the collision rows: the n_target pairs below the clearance at
        x_ref, then every pair that may be closer than clearance + near_m at q_meas, by lower bound. Every pair
        that is that close is in the list; a few that are not may be (the caller evaluates them with
        ``distance_jacobians`` and reports the distances back through :meth:`observe`)."""
        window = clearance + self.near_m
        w = self.motion_bound
        if self._d_ref is None:
            lb = self._scan(q_meas)
        else:
            # |q - q_ref| <= the path length since q_ref: accumulate W |step| per tick (one matvec)
            self._used += w @ np.abs(q_meas - self._q_last)
            self._q_last[:] = q_meas
            lb = self._d_ref - self._used
            cand = np.flatnonzero(lb < window)
            if len(cand) > self.max_candidates:
                lb = self._scan(q_meas)
            elif len(cand) > self.layout.n_collision:  # many in doubt: sort them out here, cheaper than Jacobians
                d = self._exact(q_meas, cand)
                lb[cand] = d
                self.observe_idx(cand, d, q_meas)
        near = np.flatnonzero(lb < window)
        names = self.model.active_pairs
        near_pairs = [names[i] for i in near[np.argsort(lb[near], kind="stable")].tolist()]
        key = x_ref.tobytes() + np.float64(clearance).tobytes()
        if key != self._target_key:  # exact for x_ref, whatever q_meas: memoized on it
            flag = np.flatnonzero(lb - w @ np.abs(x_ref - q_meas) < clearance)  # d(x_ref) >= d(q) - W |x_ref - q|
            if len(flag) > self.max_candidates:
                self._target_below = [(a, b) for a, b, _ in self.model.self_collision(x_ref, clearance).below]
            elif len(flag):
                d = self._exact(x_ref, flag)
                hit = np.argsort(d, kind="stable")
                self._target_below = [names[flag[i]] for i in hit.tolist() if d[i] < clearance]
            else:
                self._target_below = []
            self._target_key = key
        if not self._target_below:
            return near_pairs, 0
        out = list(self._target_below)
        seen = set(out)
        out += [p for p in near_pairs if p not in seen]
        return out, len(self._target_below)

    # -- support -------------------------------------------------------------------------------------------
    def support(self, q_meas: np.ndarray, quat_wxyz: np.ndarray):
        """At the measured pose: com (3,) [m] (base at the origin), jac (2, n) d(CoM xy relative to the feet) /
        d(q_motor), and the support polygon as (vertices (E, 2) CCW, inward unit normals (E, 2)), or None when
        a foot is not in contact or the feet give no area."""
        pm = self.model
        m, d = pm.model, pm.data
        qp = pm.q_pin(q_meas, None, quat_wxyz)
        pin.computeJointJacobians(m, d, qp)  # FK + data.J
        jc = pin.jacobianCenterOfMass(m, d, False)  # from data.J
        com = np.array(d.com[0])
        acc = np.zeros((2, m.nv))
        sk = np.zeros((2, 3))  # the xy rows of [r]x
        feet = []
        low = []
        for jid, local, radius in self._feet:
            omi = d.oMi[jid]
            jf = pin.getJointJacobian(m, d, jid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            rx, ry, rz = (com - omi.translation).tolist()
            sk[0, 1], sk[0, 2], sk[1, 0], sk[1, 2] = -rz, ry, rz, -rx
            acc += sk @ jf[3:] - jf[:2]
            w = local @ omi.rotation.T + omi.translation
            w[:, 2] -= radius  # as PinModel.foot_points(bottom=True)
            feet.append(w)
            low.append(float(w[:, 2].min()))
        j_rel = jc[:2] + acc / len(self._feet)
        jac = np.zeros((2, pm.cfg.n))
        jac[:, self.slots] = j_rel[:, self.cols]
        if max(low) - min(low) > self.contact_tol_m:
            return com, jac, None
        pts = np.concatenate(feet)[:, :2]
        self._poly_age += 1
        if self._poly_idx is not None and self._poly_age < self.polygon_refresh:
            verts = pts[self._poly_idx]
            nxt = self._poly_nxt
            edge = verts[nxt] - verts
            turn = edge[:, 0] * edge[nxt, 1] - edge[:, 1] * edge[nxt, 0]
            if float(turn.min()) > 0.0:  # still strictly convex: a polygon on the points, inside their hull
                return com, jac, (verts, _inward(edge))
        hull = support_polygon(pts)
        if len(hull) < 3:
            self._poly_idx = None
            return com, jac, None
        verts = reduce_polygon(hull, self.layout.n_support)
        where = {p: i for i, p in enumerate(map(tuple, pts.tolist()))}  # hull vertices are input points, exactly
        self._poly_idx = np.array([where[v] for v in map(tuple, verts.tolist())])
        self._poly_nxt = (np.arange(len(verts)) + 1) % len(verts)
        self._poly_age = 0
        return com, jac, (verts, _inward(verts[self._poly_nxt] - verts))


_PERP = np.array([-1.0, 1.0])


def _inward(edge: np.ndarray) -> np.ndarray:
    """(E, 2) unit normals pointing into a CCW polygon, from its (E, 2) edge vectors."""
    return edge[:, ::-1] * _PERP / np.sqrt((edge * edge).sum(axis=1))[:, None]


# ------------------------------------------------------------------------------------------ build


def _vecs(n: int, **arrays: np.ndarray) -> None:
    """Each array (n,) and finite, else QpBuildError naming it."""
    for name, a in arrays.items():
        if not isinstance(a, np.ndarray) or a.shape != (n,):
            raise QpBuildError(f"{name}: expected a float array of shape ({n},), got "
                               f"{getattr(a, 'shape', type(a).__name__)}")
    if not math.isfinite(sum(float(a.sum()) for a in arrays.values())):  # one pass per array
        for name, a in arrays.items():
            bad = ~np.isfinite(a)
            if bad.any():
                raise QpBuildError(f"{name}: non-finite values at slots {np.flatnonzero(bad).tolist()}")


def build_qp(
    state: RobotState,
    cmd: JointCommand,
    mode: Mode,
    model: PinModel,
    cfg: RobotConfig,
    q_prev_target: np.ndarray,
    *,
    context: QpContext | None = None,
) -> QpProblem:
    """Build (never solve) this tick's QP; see the module docstring for the rows.

    state: measured joints / IMU quaternion (the linearization point). cmd: the command after the clamps:
    cmd.q is q*_controller [rad], kp > 0 marks the driven slots, dq / tau / kd enter the torque bounds.
    mode: the support rows are in force only in ``Mode.STAND`` with every foot in contact.
    q_prev_target: (n,) [rad] the rate bound's reference (the last sent target; the measured joint for a
    slot that was not driven). context: layout, sizes and memos (default: a fresh ``QpContext(model)``,
    K = 12, S = 8; pass the same one every tick: its memos assume consecutive ticks of one robot).

    Raises QpBuildError on a wrong shape, a non-finite input, a negative gain or a context for another model.
    """
    n = cfg.n
    ctx = context if context is not None else QpContext(model)
    if ctx.model is not model or model.cfg.n != n:
        raise QpBuildError(f"context / model do not match robot {cfg.name} ({n} motor slots)")
    lay = ctx.layout
    q_prev = q_prev_target
    _vecs(n, **{"state.q": state.q, "state.dq": state.dq, "cmd.q": cmd.q, "cmd.dq": cmd.dq, "cmd.tau": cmd.tau,
                "cmd.kp": cmd.kp, "cmd.kd": cmd.kd, "q_prev_target": q_prev})
    quat = state.quat_wxyz
    if not isinstance(quat, np.ndarray) or quat.shape != (4,) or not float(quat @ quat) > 1e-12 or \
            not math.isfinite(float(quat.sum())):
        raise QpBuildError(f"state.quat_wxyz: expected a finite non-zero (4,) quaternion, got {quat!r}")
    q_meas = state.q
    x_ref = cmd.q.copy()
    kp = cmd.kp
    if kp.min() < 0.0:
        raise QpBuildError(f"cmd.kp: negative gains at slots {np.flatnonzero(kp < 0).tolist()}")
    s = cfg.safety
    driven = kp > 0.0
    nd = ~driven

    # Limit rows: soft joint limits, torque bounds, rate bound; their intersection is the row.
    j_lo, j_hi = cfg.q_soft_lower, cfg.q_soft_upper
    t_lo, t_hi = torque_bounds(state, cmd, cfg.effort_limit)
    r_lo, r_hi = q_prev - s.max_target_step_rad, q_prev + s.max_target_step_rad
    hard_lo, hard_hi = np.maximum(j_lo, r_lo), np.minimum(j_hi, r_hi)
    relaxed = driven & ((t_lo > hard_hi) | (t_hi < hard_lo))
    if relaxed.any():
        t_lo[relaxed] = -INF
        t_hi[relaxed] = INF
    if nd.any():
        for lo_, hi_ in ((j_lo, j_hi), (t_lo, t_hi), (r_lo, r_hi)):
            lo_[nd] = -INF
            hi_[nd] = INF
    l = np.full(lay.m, -INF)
    u = np.full(lay.m, INF)
    l[:n] = np.maximum(np.maximum(j_lo, t_lo), r_lo)
    u[:n] = np.minimum(np.minimum(j_hi, t_hi), r_hi)

    coupling = np.zeros((lay.n_coupling, n))
    dmask = driven.astype(np.float64)
    no_driven = not driven.any()

    # Collision rows.
    clearance = s.self_collision_clearance_m + ctx.clearance_margin_m
    pairs: list[tuple[str, str]] = []
    dist = np.empty(0)
    dropped = 0
    if lay.n_collision and not no_driven:
        cand, n_t = ctx.near_pairs(q_meas, x_ref, clearance)
        if cand:
            dj = model.distance_jacobians(q_meas, cand)
            ctx.observe(cand[n_t:], dj.distance[n_t:], q_meas)
            keep = np.flatnonzero(dj.distance < clearance + ctx.near_m)
            keep = np.concatenate([np.arange(n_t), keep[keep >= n_t][np.argsort(dj.distance[keep[keep >= n_t]],
                                                                                kind="stable")]]).astype(np.int64)
            dropped = max(0, len(keep) - lay.n_collision)
            keep = keep[: lay.n_collision]
            pairs = [cand[i] for i in keep.tolist()]
            dist = dj.distance[keep]
            g = dj.gradient[keep] * dmask
            k = len(pairs)
            live = np.abs(g).max(axis=1) > 1e-12 if k else np.zeros(0, dtype=bool)  # driven joints cannot move it
            coupling[:k] = g * live[:, None]
            l[n:n + k] = np.where(live, clearance - dist + g @ q_meas, -INF)

    # Support rows.
    support_active = False
    n_edges = 0
    com_margin = math.nan
    polygon = np.empty((0, 2))
    if lay.n_support and mode == Mode.STAND and not no_driven:
        com, jac, poly = ctx.support(q_meas, quat)
        if poly is not None:
            verts, inward = poly
            s_e = np.einsum("ij,ij->i", inward, com[:2] - verts)  # to each edge's line, inside > 0
            com_margin = float(s_e.min())
            rows = inward @ (jac * dmask)  # (E, n)
            n_edges = len(verts)
            r0 = n + lay.n_collision
            coupling[lay.n_collision:lay.n_collision + n_edges] = rows
            l[r0:r0 + n_edges] = np.minimum(s.support_margin_m - s_e, 0.0) + rows @ q_meas
            support_active = True
            polygon = verts

    return QpProblem(lay, cfg.joint_names, x_ref, q_meas.copy(), driven, coupling, l, u, j_lo, j_hi, t_lo, t_hi,
                     r_lo, r_hi, relaxed, tuple(pairs), dist, dropped, support_active, n_edges, polygon, com_margin)


# ------------------------------------------------------------------------------------------ the filter
