"""Optional OSQP safety filter (``gvhc run --osqp-filter``): the problem of safety/qp_problem.py, solved.

* :class:`OsqpFilter`: the model-rule interface ``check(state, cmd, mode) -> Verdict | None``. Returns None
  and leaves the command bit-for-bit unchanged when it already satisfies every row (no solve). Otherwise:
  when the box projection ``clip(q*, lo, hi)`` satisfies the collision and support rows, it is the QP's
  exact optimum and no solver is needed; else OSQP solves. Either way the driven slots are written back and
  the verdict is CLAMPED, code ``"osqp_filter"``. Contradictory bounds, an infeasible or unconverged QP give
  DAMP ``"osqp_infeasible"``; a solve over the time budget DAMP ``"osqp_slow"`` (the layer then replaces
  the command by damping). ``check`` never raises: a malformed input is DAMP ``"osqp_bad_input"`` (from
  :class:`QpBuildError`, which :func:`build_qp` raises), any other failure DAMP ``"osqp_error"``.

The rate bound's reference is the safety layer's (``bind_rate_reference``) in a run.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
import osqp
import scipy.sparse as sp

from gvhc.runtime.records import JointCommand, Mode, RobotState
from gvhc.robot.config import RobotConfig
from gvhc.robot.pin_model import PinModel
from gvhc.safety.qp_problem import INF, QpBuildError, QpContext, QpLayout, QpProblem, build_qp
from gvhc.safety.verdict import Level, Verdict

__all__ = ["OsqpFilter"]


class _Osqp:
    """One OSQP instance with a fixed pattern: ``run(q, l, u, Ax, x0)`` = update + warm start + solve.

    Calls the extension object behind ``osqp.OSQP`` directly when it has the expected methods (osqp 1.1.3,
    pinned in pyproject): the Python wrapper's ``update`` / ``solve`` add ~20 us of bookkeeping per tick
    (argument copies, an info namespace). Falls back to the public API otherwise.
    """

    def __init__(self, layout: QpLayout, **settings) -> None:
        self.public = osqp.OSQP()
        self.public.setup(sp.identity(layout.n, format="csc"), np.zeros(layout.n),
                          layout.matrix(np.full((layout.n_coupling, layout.n), 0.1)), np.full(layout.m, -INF),
                          np.full(layout.m, INF), **settings)
        raw = getattr(self.public, "_solver", None)
        need = ("update_data_vec", "update_data_mat", "warm_start", "solve", "info", "solution")
        self.raw = raw if raw is not None and all(hasattr(raw, a) for a in need) else None
        self.big = float(self.public.constant("OSQP_INFTY"))
        self.status = osqp.SolverStatus

    def run(self, q: np.ndarray, l: np.ndarray, u: np.ndarray, ax: np.ndarray, x0: np.ndarray):
        """(status_val, status text, iterations, x (n,) copy)."""
        if self.raw is None:
            s = self.public
            s.update(q=q, l=l, u=u, Ax=ax)
            s.warm_start(x=x0)
            res = s.solve(raise_error=False)
            return res.info.status_val, res.info.status, int(res.info.iter), np.array(res.x)
        r = self.raw
        big = self.big
        r.update_data_vec(q=q, l=np.maximum(l, -big), u=np.minimum(u, big))
        r.update_data_mat(P_x=None, P_i=None, A_x=ax, A_i=None)
        r.warm_start(x0, None)  # duals: the last solve's (its active set)
        r.solve()
        info = r.info
        return info.status_val, info.status, int(info.iter), np.array(r.solution.x)


class OsqpFilter:
    """Model rule: the smallest change of the driven targets that keeps the linearized constraints.

    Args:
        cfg: the robot config (limits; ``cfg.safety``: soft margin, step, clearance, support margin).
        model: a PinModel of the same robot; its ``pin.Data`` is reused (not thread-safe).
        time_budget_s: an OSQP update + solve slower than this gives DAMP ``"osqp_slow"``; it is OSQP's own
            time limit too. Only the solver call counts (building and checking the QP is not timed). None: no
            budget.
        n_collision_rows, n_support_rows, clearance_margin_m, near_m, contact_tol_m: see :class:`QpContext`.
        eps: OSQP eps_abs = eps_rel. tighten_m [m]: the collision and support rows are solved this much
            tighter than built, so OSQP's residual still leaves the result inside the built rows.
        feas_tol: a solution violating a built row by more than this counts as not converged (DAMP).
        snap_rad: a slot OSQP moved by less than this keeps its commanded value (solver noise).
        max_iter: OSQP iteration cap. With a time budget the budget binds first (0.5 ms is ~180 iterations
            here); without one (offline checks) a rare hard projection needs more than 200: 3 in 10,000 random
            limit-violating targets did, none of 40,000 needed more than 510.
        rate_reference: ``f(state) -> (n,)`` the rate bound's reference; give the layer's own
            (``TargetRateLimit``'s) so that both agree. Default: the filter's own memory (below).

    The rate bound's reference is, like ``TargetRateLimit``'s, the last sent target of a slot that was driven,
    else the measured joint. By default the filter remembers what it lets through (nothing driven after its
    DAMP verdict); where something after it may replace the command (a later model rule, the layer's
    non-finite-command path, which skips the model rules), call :meth:`sent` with what finally went out.
    """

    CODE = "osqp_filter"

    def __init__(
        self,
        cfg: RobotConfig,
        model: PinModel,
        *,
        time_budget_s: float | None = 0.5e-3,
        n_collision_rows: int = 12,
        n_support_rows: int = 8,
        clearance_margin_m: float = 0.005,
        near_m: float = 0.03,
        contact_tol_m: float = 0.02,
        eps: float = 1e-4,
        tighten_m: float = 1e-3,
        feas_tol: float = 1e-5,
        snap_rad: float = 1e-6,
        max_iter: int = 1000,
        rate_reference: Callable[[RobotState], np.ndarray] | None = None,
    ) -> None:
        if model.cfg.n != cfg.n:
            raise QpBuildError(f"model has {model.cfg.n} motor slots, cfg {cfg.name} has {cfg.n}")
        if time_budget_s is not None and not time_budget_s > 0:
            raise QpBuildError(f"time_budget_s {time_budget_s}: expected > 0 or None")
        if not (tighten_m >= 0 and feas_tol >= 0 and snap_rad >= 0 and eps > 0 and max_iter >= 1):
            raise QpBuildError(f"tighten_m {tighten_m}, feas_tol {feas_tol}, snap_rad {snap_rad} must be >= 0, "
                               f"eps {eps} > 0, max_iter {max_iter} >= 1")
        self.cfg = cfg
        self.model = model
        self.context = QpContext(model, n_collision_rows=n_collision_rows, n_support_rows=n_support_rows,
                                 clearance_margin_m=clearance_margin_m, near_m=near_m,
                                 contact_tol_m=contact_tol_m)
        self.layout = lay = self.context.layout
        self.time_budget_s = time_budget_s
        self.tighten_m = tighten_m
        self.eps = eps
        self.feas_tol = feas_tol
        self.snap_rad = snap_rad
        self._prev_q = np.zeros(cfg.n)
        self._prev_driven = np.zeros(cfg.n, dtype=bool)
        self._rate_reference = rate_reference
        self.last_problem: QpProblem | None = None  # the latest tick's problem, for inspection
        self.last_solve_s = 0.0  # the latest OSQP update + solve [s]
        self.solves = 0  # OSQP solves so far
        # One OSQP instance for the filter's life: the fixed pattern, set up once on a neutral problem.
        # Unscaled (rows in rad and m, coefficients <= ~1): OSQP's scaling would be frozen from that problem.
        self._osqp = _Osqp(lay, verbose=False, eps_abs=eps, eps_rel=eps, max_iter=max_iter, polishing=False,
                           warm_starting=True, check_termination=5, scaling=0,
                           time_limit=float(time_budget_s) if time_budget_s is not None else 1e10)
        self._st = osqp.SolverStatus

    # -- rate reference ------------------------------------------------------------------------------------
    def rate_reference(self, state: RobotState) -> np.ndarray:
        """(n,) [rad] the rate bound's reference for this tick."""
        if self._rate_reference is not None:
            return np.asarray(self._rate_reference(state), dtype=np.float64)
        return np.where(self._prev_driven, self._prev_q, state.q)

    def bind_rate_reference(self, fn: Callable[[RobotState], np.ndarray]) -> None:
        """Take the rate bound's reference from ``fn`` (the safety layer's, which remembers what finally went
        out after every rule) instead of this filter's own memory, which then stays unused."""
        self._rate_reference = fn

    def sent(self, cmd: JointCommand) -> None:
        """Remember the command this filter passed (the rate bound's reference next tick, used only when no
        reference is bound: the filter on its own, in tests and benchmarks)."""
        self._prev_q[:] = cmd.q
        np.greater(cmd.kp, 0.0, out=self._prev_driven)

    def reset(self) -> None:
        """Forget the last target (the next rate bound is about the measured joints)."""
        self._prev_driven[:] = False

    # -- the model-rule interface --------------------------------------------------------------------------
    def check(self, state: RobotState, cmd: JointCommand, mode: Mode) -> Verdict | None:
        """None: cmd satisfies every row, untouched. CLAMPED: cmd.q changed in place. DAMP: see module doc.

        Never raises (``SafetyLayer.filter`` runs outside the loop's exception guard): malformed input gives
        DAMP ``"osqp_bad_input"``, any other failure (solver, model) DAMP ``"osqp_error"``, cmd untouched.
        """
        if not (cmd.kp > 0.0).any():
            self.sent(cmd)
            return None
        q_in = cmd.q.copy()
        try:
            prob = build_qp(state, cmd, mode, self.model, self.cfg, self.rate_reference(state), context=self.context)
            self.last_problem = prob
            viol = prob.violation(prob.x_ref)
            if viol.max() <= 0.0:
                self.sent(cmd)
                return None
            verdict = self.apply(prob, cmd, viol)
        except QpBuildError as e:
            verdict = Verdict(Level.DAMP, "osqp_bad_input", f"OSQP filter could not build its problem: {e}")
        except Exception as e:  # noqa: BLE001 - a safety rule's own failure becomes damping, with the reason
            np.copyto(cmd.q, q_in)
            verdict = Verdict(Level.DAMP, "osqp_error", f"OSQP filter failed: {type(e).__name__}: {e}")
        if verdict is not None and verdict.level >= Level.DAMP:
            self._prev_driven[:] = False
        else:
            self.sent(cmd)
        return verdict

    def apply(self, prob: QpProblem, cmd: JointCommand, viol0: np.ndarray | None = None) -> Verdict | None:
        """Solve ``prob`` (built from ``cmd``) and write the driven slots of the result into cmd.q.

        Returns the CLAMPED or DAMP verdict (on DAMP cmd is left unchanged), or None when the solution is
        the command itself (a violation below the solver's resolution).
        """
        n = prob.layout.n
        if viol0 is None:
            viol0 = prob.violation(prob.x_ref)
        lo, hi = prob.box_lo, prob.box_hi
        empty = np.flatnonzero(lo > hi)
        if empty.size:  # the joint-limit and rate bounds of a joint contradict: no solver needed to see it
            gap = float((lo - hi)[empty].max())
            shown = ", ".join(prob.joint_names[i] for i in empty[:4]) + (" ..." if empty.size > 4 else "")
            return Verdict(Level.DAMP, "osqp_infeasible", f"OSQP filter: contradictory bounds (joint limit vs "
                           f"rate) on {shown}, empty by up to {gap:.3f} rad",
                           tuple(prob.joint_names[i] for i in empty), {"max_gap_rad": gap})
        values: dict[str, float] = {"max_violation_before": float(viol0.max())}
        x = np.clip(prob.x_ref, lo, hi)
        if prob.violation(x)[n:].max() > 0.0:
            x = self._osqp_solve(prob, values)
            if isinstance(x, Verdict):
                return x
        change = x - prob.x_ref
        moved = prob.driven & (change != 0.0)
        if not moved.any():
            return None
        np.copyto(cmd.q, x, where=moved)
        solved = "solved" in values
        jl, tq, rt, rows = prob.binding_masks(x, 1e-9 + (10.0 * self.eps if solved else 0.0),
                                              2.0 * self.tighten_m if solved else 1e-9)
        jl, tq, rt = jl & moved, tq & moved, rt & moved  # a bound counts when it moved its joint
        nc = prob.layout.n_collision
        counts = {"joint_limit": int(jl.sum()), "torque": int(tq.sum()), "rate": int(rt.sum()),
                  "collision": int(rows[:nc].sum()), "support": int(rows[nc:].sum())}
        worst = float(np.abs(change).max())
        n_act = sum(counts.values())
        values.update({"max_change_rad": worst, "n_active": float(n_act)})
        values.update({f"active_{k}": float(c) for k, c in counts.items() if c})
        shown_rows = [prob.label(n + r) for r in np.flatnonzero(rows)[:4]]
        for name, m in (("joint_limit", jl), ("torque", tq), ("rate", rt)):
            shown_rows += [f"{name}:{prob.joint_names[i]}" for i in np.flatnonzero(m)[:4]]
        act = shown_rows[:4]
        if prob.n_pairs_dropped:
            values["pairs_dropped"] = float(prob.n_pairs_dropped)
        if prob.relaxed.any():
            values["torque_relaxed"] = float(prob.relaxed.sum())
        shown = ", ".join(act) + (f" (+{n_act - len(act)} more)" if n_act > len(act) else "")
        joints = tuple(self.cfg.joint_names[i] for i in np.flatnonzero(moved))
        return Verdict(Level.CLAMPED, self.CODE, f"OSQP filter moved {len(joints)} target(s) by up to {worst:.3f} "
                       f"rad; active: {shown or 'none'}", joints, values)

    def _osqp_solve(self, prob: QpProblem, values: dict[str, float]) -> np.ndarray | Verdict:
        n = prob.layout.n
        l = prob.l.copy()
        tight = np.isfinite(l[n:])
        l[n:][tight] += self.tighten_m
        t0 = time.perf_counter()
        status, text, iters, x = self._osqp.run(-prob.x_ref, l, prob.u, prob.Ax,
                                               np.clip(prob.x_ref, prob.box_lo, prob.box_hi))
        dt = time.perf_counter() - t0
        self.last_solve_s = dt
        self.solves += 1
        st = self._st
        values.update({"solved": 1.0, "solve_us": dt * 1e6, "iterations": float(iters)})
        if self.time_budget_s is not None and (dt > self.time_budget_s or status == st.OSQP_TIME_LIMIT_REACHED):
            return Verdict(Level.DAMP, "osqp_slow", f"OSQP filter: solve took {dt * 1e6:.0f} us ({text}), "
                           f"over the budget of {self.time_budget_s * 1e6:.0f} us", (), values)
        if status not in (st.OSQP_SOLVED, st.OSQP_SOLVED_INACCURATE):
            return self._infeasible(prob, f"no feasible target ({text}, {iters} iterations)",
                                    prob.violation(prob.x_ref), 0.0, values)
        x = np.clip(x, prob.box_lo, prob.box_hi)  # limit rows exact; coupling rows have tighten_m of slack
        x = np.where(prob.driven & (np.abs(x - prob.x_ref) >= self.snap_rad), x, prob.x_ref)
        viol = prob.violation(x)
        if viol.max() > self.feas_tol:
            values["max_violation"] = float(viol.max())
            return self._infeasible(prob, f"the solution violates its rows by {viol.max():.2e} ({text})",
                                    viol, self.feas_tol, values)
        return x

    def _infeasible(self, prob: QpProblem, why: str, viol: np.ndarray, tol: float, values: dict) -> Verdict:
        rows = np.flatnonzero(viol > tol)
        names = [prob.label(i) for i in rows[:4]] + ([f"+{len(rows) - 4} more"] if len(rows) > 4 else [])
        joints = tuple(prob.joint_names[i] for i in rows if i < prob.layout.n)
        return Verdict(Level.DAMP, "osqp_infeasible", f"OSQP filter: {why}; violated rows: {', '.join(names) or '-'}",
                       joints, values)
