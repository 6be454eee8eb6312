"""Rules that need the robot model (Pinocchio): self-collision of the commanded pose, balance while standing.

They flag; the layer replaces a flagged command by damping. Both skip work when nothing changed: a
policy's targets change once per policy step, not every tick.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from gvhc.runtime.records import JointCommand, Mode, RobotState
from gvhc.robot.pin_model import PinModel
from gvhc.runtime.small_arrays import all_true, max_of
from gvhc.safety.support import support_margin
from gvhc.safety.verdict import Level, Verdict


class SelfCollisionRule:
    """The commanded configuration q* keeps every active geom pair at least ``clearance_m`` apart.

    Capsules over-approximate the links, so negative clearances (allowed overlap) are normal. A target
    deeper than ``hard_m`` is damped at once and never sent; one deeper than ``clearance_m`` is flagged
    (level CLAMPED, nothing changed) and damped once it persists for ``persist`` consecutive new targets:
    a walking policy's single overshooting target frame must not make the robot fall.

    A target that moved less from the last fully checked one than that check's margin allows (by
    ``PinModel.reach_bounds``: no pair can have come closer than sum_j R_j |dq_j|) is clear without a new
    check; a clamp or the rate limit nudging the target between policy steps costs ~3 us instead of ~60.
    """

    def __init__(self, model: PinModel, clearance_m: float, *, hard_m: float | None = None, persist: int = 1) -> None:
        self.model = model
        self.clearance_m = clearance_m
        self.hard_m = clearance_m if hard_m is None else min(hard_m, clearance_m)
        self.persist = persist
        self._streak = 0
        self._reach = model.reach_bounds()
        self._last_q: np.ndarray | None = None  # the last target fully checked
        self._margin = 0.0  # its closest pair's distance beyond the clearance [m] (0 when it was below)
        self._same = np.empty(self._reach.shape, dtype=bool)
        self._moved = np.empty(self._reach.shape)
        self._last: Verdict | None = None
        self.checks = 0  # full checks (Pinocchio distances), for tests and benchmarks

    def check(self, state: RobotState, cmd: JointCommand, mode: Mode) -> Verdict | None:
        if max_of(cmd.kp) <= 0.0:
            self._streak = 0
            return None  # no stiffness: nothing is commanded to move anywhere
        if self._last_q is not None:
            if all_true(np.equal(cmd.q, self._last_q, out=self._same)):
                return self._last
            if self._margin > 0.0:
                moved = self._moved
                np.subtract(cmd.q, self._last_q, out=moved)
                np.abs(moved, out=moved)
                if float(moved @ self._reach) < self._margin:  # NaN compares False: a full check
                    return None
        rep = self.model.self_collision(cmd.q, self.clearance_m)
        self.checks += 1
        if self._last_q is None:
            self._last_q = cmd.q.copy()
        else:
            np.copyto(self._last_q, cmd.q)
        self._last = None
        self._margin = max(rep.min_distance - self.clearance_m, 0.0) if rep.ok else 0.0
        if rep.ok:
            self._streak = 0
            return None
        self._streak += 1
        a, b, d = rep.below[0]
        names = self.model.geom_names
        bodies = tuple(sorted({self.model.geom_bodies[names.index(a)], self.model.geom_bodies[names.index(b)]}))
        damp = d < self.hard_m or self._streak >= self.persist
        why = (f"deeper than {self.hard_m * 100:+.1f} cm" if d < self.hard_m else
               f"for {self._streak} consecutive targets (minimum {self.clearance_m * 100:+.1f} cm)")
        self._last = Verdict(Level.DAMP if damp else Level.CLAMPED, "self_collision",
                             f"commanded pose puts {a} and {b} {d * 100:+.1f} cm apart, {why}", bodies,
                             {"distance_m": d, "pairs": float(len(rep.below)), "streak": float(self._streak)})
        return self._last


class BalanceRule:
    """While standing, the CoM's ground projection stays ``margin_m`` inside the support polygon of the
    feet in contact, from the measured joints and the IMU's orientation.

    "Standing" is STAND once its move has arrived (``standing()`` true): during the move the robot may
    still hang from its gantry with dangling legs, where a support polygon means nothing."""

    def __init__(self, model: PinModel, margin_m: float, foot_tol_m: float = 0.02, every: int = 5,
                 standing: Callable[[], bool] | None = None) -> None:
        self.model = model
        self.margin_m = margin_m
        self.foot_tol_m = foot_tol_m
        # balance changes at the rate the body moves, not the tick rate: evaluated every `every` ticks
        # (10 ms at 500 Hz), the verdict held in between. One evaluation costs ~60-120 us.
        self.every = every
        self._k = 0
        self._last: Verdict | None = None
        self._standing = standing or (lambda: True)

    def margin(self, state: RobotState) -> float:
        m = self.model
        qp = m.q_pin(state.q, base_quat_wxyz=state.quat_wxyz)
        feet = m.foot_points(qp)
        ground = min(float(p[:, 2].min()) for p in feet.values())  # no height estimate: the lowest foot is down
        return support_margin(m.com(qp), feet, self.foot_tol_m, ground)

    def check(self, state: RobotState, cmd: JointCommand, mode: Mode) -> Verdict | None:
        if mode != Mode.STAND or not self._standing():
            self._k = 0
            return None
        k, self._k = self._k, self._k + 1
        if k % self.every:
            return self._last
        margin = self.margin(state)
        if margin >= self.margin_m:
            self._last = None
            return None
        self._last = Verdict(Level.DAMP, "balance", f"CoM projection {margin * 100:+.1f} cm from the support polygon edge "
                       f"(minimum {self.margin_m * 100:+.1f} cm)", (), {"margin_m": margin})
        return self._last
