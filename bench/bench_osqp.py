"""Cost of the OSQP safety filter's ``check()`` on the G1 (29 DoF), one thread.

    .venv/bin/python bench/bench_osqp.py [--robot g1_29dof] [--iters 3000] [--budget-us 500]

Each scenario feeds one OsqpFilter a smooth trajectory at 500 Hz, tick after tick as the loop would
(consecutive measured poses and targets close to each other: that is what the collision-scan bound and
OSQP's warm start exploit). The measured joints follow q0 + a sin(2 pi f t + phase) per joint; the command is
the measured pose plus an offset:

* feasible STAND: standing at the default pose, a = 0.02 rad, f = 0.5 Hz, 5 mrad PD error (fast path).
* feasible RUN (gait-like): hip pitch / knee / ankle pitch a = 0.25 rad at 1 Hz, other leg joints 0.04,
  arms and waist 0.1, 20 mrad PD error (fast path; as the legs move, pairs that may have come near are
  re-evaluated, with their Jacobians when they are).
* limits only, RUN: three joints commanded past their torque bound (the box projection is exact: no solve).
* collision, RUN: the left arm measured ~4.5 cm into the torso capsule and commanded further in (OSQP).
* support, STAND: both ankles commanded forward, moving the CoM past the toes (OSQP).

Prints p50 / p99 / max of the whole check() in us (build + check + solve) by the wall clock, p50 / p99 of the
same by this thread's CPU clock (``time.thread_time``: what the code costs, without the time other
processes took the core: on a shared machine the two differ), the ticks that ran OSQP and OSQP's own
update + solve time (wall), the full collision rescans, and how many solves would have exceeded the
filter's time budget (--budget-us; the run itself has no budget so every time is measured).
The garbage collector is off while timing, as in the runtime loop. The issue's goal: filter p99 < 500 us.
Not a test.
"""

from __future__ import annotations

import argparse
import gc
import time

import numpy as np

from gvhc.runtime.records import JointCommand, Mode, RobotState
from gvhc.robot.config import load_robot_config
from gvhc.safety.osqp_filter import OsqpFilter
from gvhc.robot.pin_model import PinModel
from gvhc.safety.verdict import Level

DT = 0.002


def _scenarios(cfg, rng):
    """(name, mode, q0 (n,), amplitude (n,), frequency (n,), offset (n,), pd_error [rad])."""
    n, idx = cfg.n, cfg.index_of
    gait = np.full(n, 0.1)  # arms, waist
    gait[[0, 3, 4, 6, 9, 10]] = 0.25  # hip pitch, knee, ankle pitch swing
    gait[[1, 2, 5, 7, 8, 11]] = 0.04  # hip roll / yaw, ankle roll
    out = []
    out.append(("feasible, STAND (fast path)", Mode.STAND, cfg.q_default, np.full(n, 0.02), np.full(n, 0.5),
                np.zeros(n), 0.005))
    out.append(("feasible, RUN gait-like (fast path)", Mode.RUN, cfg.q_default, gait, np.full(n, 1.0),
                np.zeros(n), 0.02))
    off = np.zeros(n)
    for j, sgn in ((idx("left_elbow_joint"), 1.0), (idx("right_wrist_pitch_joint"), -1.0),
                   (idx("waist_yaw_joint"), 1.0)):
        off[j] = sgn * 0.45  # beyond effort / kp from the measured joint, inside the 0.5 rad step
    out.append(("limits only, RUN (box projection, no solve)", Mode.RUN, cfg.q_default, np.full(n, 0.02),
                np.full(n, 0.5), off, 0.0))
    arm = cfg.q_default.copy()
    arm[idx("left_shoulder_roll_joint")] = -0.38  # the elbow capsule ~4.5 cm into the torso's
    arm[idx("left_elbow_joint")] = 0.6
    off = np.zeros(n)
    off[idx("left_shoulder_roll_joint")] = -0.15
    out.append(("collision, RUN (OSQP)", Mode.RUN, arm, np.full(n, 0.01), np.full(n, 0.5), off, 0.0))
    off = np.zeros(n)
    off[[idx("left_ankle_pitch_joint"), idx("right_ankle_pitch_joint")]] = 0.15
    off[idx("waist_pitch_joint")] = 0.1
    out.append(("support, STAND (OSQP)", Mode.STAND, cfg.q_default, np.full(n, 0.005), np.full(n, 0.5), off, 0.0))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="g1_29dof")
    ap.add_argument("--iters", type=int, default=3000)
    ap.add_argument("--budget-us", type=float, default=500.0)
    args = ap.parse_args()
    cfg = load_robot_config(args.robot)
    pm = PinModel(cfg)
    kp, kd = cfg.gain_arrays("stand")
    rng = np.random.default_rng(0)
    n = cfg.n
    print(f"{cfg.name}: {len(pm.active_pairs)} active pairs, clearance {cfg.safety.self_collision_clearance_m} m, "
          f"support margin {cfg.safety.support_margin_m} m; {args.iters} ticks per scenario after 200 warm-up")
    print(f"{'scenario':<44} {'p50 us':>7} {'p99 us':>7} {'max us':>7} {'cpu p50/p99':>12} {'solved':>6} "
          f"{'osqp p50/p99':>13} {'scans':>5} {'>budget':>7}  verdicts")
    for name, mode, q0, amp, freq, off, err in _scenarios(cfg, rng):
        filt = OsqpFilter(cfg, pm, time_budget_s=None)
        phase = rng.uniform(0, 2 * np.pi, n)
        lo, hi = cfg.q_lower + 0.02, cfg.q_upper - 0.02
        ts = np.empty(args.iters)
        cpu = np.empty(args.iters)
        osqp_t = []
        codes: dict[str, int] = {}
        st = RobotState.zeros(n)
        scans0 = 0
        gc.disable()
        for i in range(-200, args.iters):
            t = (i + 200) * DT
            st.q = np.clip(q0 + amp * np.sin(2 * np.pi * freq * t + phase), lo, hi)
            target = st.q + off + err * np.sin(2 * np.pi * 2.0 * t + phase)
            cmd = JointCommand(target, np.zeros(n), np.zeros(n), kp.copy(), kd.copy())
            if i == 0:
                scans0 = filt.context.scans
            n0 = filt.solves
            c0 = time.thread_time()
            t0 = time.perf_counter()
            v = filt.check(st, cmd, mode)
            dt = time.perf_counter() - t0
            dc = time.thread_time() - c0
            if i >= 0:
                ts[i] = dt
                cpu[i] = dc
                code = "none" if v is None else v.code
                codes[code] = codes.get(code, 0) + 1
                if filt.solves > n0:
                    osqp_t.append(filt.last_solve_s)
                if v is not None and v.level >= Level.DAMP and codes[code] == 1:
                    print(f"    {v.code}: {v.message}")
        gc.enable()
        p50, p99 = np.percentile(ts, [50, 99]) * 1e6
        c50, c99 = np.percentile(cpu, [50, 99]) * 1e6
        o = (np.percentile(osqp_t, [50, 99]) * 1e6) if osqp_t else (np.nan, np.nan)
        over = int((np.asarray(osqp_t) * 1e6 > args.budget_us).sum())
        print(f"{name:<44} {p50:7.0f} {p99:7.0f} {ts.max() * 1e6:7.0f} {c50:5.0f}/{c99:<6.0f} {len(osqp_t):6d} "
              f"{o[0]:6.0f}/{o[1]:<6.0f} {filt.context.scans - scans0:5d} {over:7d}  {codes}")


if __name__ == "__main__":
    main()
