"""Rules that need the robot model (Pinocchio): self-collision of the commanded pose, balance while standing.

They flag; the layer replaces a flagged command by damping. Both skip work when nothing changed: a
policy's targets change once per policy step, not every tick.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from gvhc_runtime.records import JointCommand, Mode, RobotState
from safety.pin_model import PinModel
from safety.support import support_margin
from safety.verdict import Level, Verdict


class SelfCollisionRule:
    """The commanded configuration q* must keep every active geom pair at least ``clearance_m`` apart.

    Capsules over-approximate the links, so a small negative clearance (allowed penetration) is normal:
    with the arms held at 0 the hand capsules brush the hip capsules during walking.
    """

    def __init__(self, model: PinModel, clearance_m: float) -> None:
        self.model = model
        self.clearance_m = clearance_m
        self._last_q: np.ndarray | None = None
        self._last: Verdict | None = None

    def check(self, state: RobotState, cmd: JointCommand, mode: Mode) -> Verdict | None:
        if cmd.kp.max() <= 0.0:
            return None  # no stiffness: nothing is commanded to move anywhere
        if self._last_q is not None and np.array_equal(cmd.q, self._last_q):
            return self._last
        rep = self.model.self_collision(cmd.q, self.clearance_m)
        self._last_q = cmd.q.copy()
        self._last = None
        if not rep.ok:
            a, b, d = rep.below[0]
            bodies = tuple(sorted({self.model.geom_bodies[self.model.geom_names.index(g)] for g, _, _ in [(a, 0, 0),
                                                                                                          (b, 0, 0)]}))
            self._last = Verdict(Level.DAMP, "self_collision", f"commanded pose puts {a} and {b} {d * 100:+.1f} cm "
                                 f"apart (minimum {self.clearance_m * 100:+.1f} cm)", bodies,
                                 {"distance_m": d, "pairs": float(len(rep.below))})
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
