"""Cost of the Pinocchio safety model's hot-path calls on the G1 (29 DoF), one thread.

    .venv/bin/python bench/bench_pin.py [--robot g1_29dof] [--iters 5000]

Each call is timed alone over --iters repetitions, cycling through 64 joint poses: the default pose plus
Gaussian noise (0.1 rad) clipped to the limits, keeping only collision-free ones, as when running. The
"colliding" row uses an arm-through-torso pose, where self_collision also lists the pairs below the clearance.
Prints p50/p99 in us. Not a test.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from gvhc.robot.config import load_robot_config
from gvhc.robot.pin_model import PinModel
from gvhc.safety.support import support_margin

POOL = 64


def _time(fn: Callable[[int], object], iters: int) -> tuple[float, float]:
    for i in range(min(200, iters)):  # warm up
        fn(i % POOL)
    ts = np.empty(iters)
    for i in range(iters):
        t0 = time.perf_counter()
        fn(i % POOL)
        ts[i] = time.perf_counter() - t0
    p50, p99 = np.percentile(ts, [50, 99]) * 1e6
    return float(p50), float(p99)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="g1_29dof")
    ap.add_argument("--iters", type=int, default=5000)
    args = ap.parse_args()

    cfg = load_robot_config(args.robot)
    t0 = time.perf_counter()
    pm = PinModel(cfg)
    build_ms = (time.perf_counter() - t0) * 1e3
    rng = np.random.default_rng(0)
    qs = [cfg.q_default.copy()]
    n_tried = 1
    while len(qs) < POOL:
        q = np.clip(cfg.q_default + rng.normal(0.0, 0.1, cfg.n), cfg.q_lower, cfg.q_upper)
        n_tried += 1
        if pm.self_collision(q).ok:
            qs.append(q)
    q_hit = cfg.q_default.copy()
    q_hit[cfg.index_of("left_shoulder_pitch_joint")] = -1.0
    q_hit[cfg.index_of("left_shoulder_roll_joint")] = -1.5
    pos = np.array([0.0, 0.0, 0.78])
    quat = np.array([0.99, 0.01, -0.02, 0.05])
    qps = [pm.q_pin(q, pos, quat) for q in qs]
    # Pairs an OSQP filter would linearise: those within 5 cm at the default pose.
    near = [(a, b) for a, b, _ in pm.self_collision(cfg.q_default, min_clearance=0.05).below]
    body_out = np.empty((len(pm.body_names), 4, 4))
    m, d = pm.model, pm.data

    rows: list[tuple[str, Callable[[int], object]]] = [
        ("q_pin (motor order -> Pinocchio, wxyz -> xyzw)", lambda i: pm.q_pin(qs[i], pos, quat)),
        ("q_pin + forwardKinematics (joint placements)",
         lambda i: pin.forwardKinematics(m, d, pm.q_pin(qs[i], pos, quat))),
        (f"body_poses: q_pin + FK + {len(pm.body_names)} body frames -> array",
         lambda i: pm.body_poses(pm.q_pin(qs[i], pos, quat), body_out)),
        ("body_placements (dict)", lambda i: pm.body_placements(qps[i])),
        ("com", lambda i: pm.com(qps[i])),
        ("foot_points", lambda i: pm.foot_points(qps[i])),
        ("q_pin + com + foot_points + support_margin",
         lambda i: support_margin(pm.com(q := pm.q_pin(qs[i], pos, quat)), pm.foot_points(q))),
        (f"self_collision, {len(pm.active_pairs)} pairs, clearance 0", lambda i: pm.self_collision(qs[i])),
        ("self_collision, clearance 0.03 m (lists near pairs)", lambda i: pm.self_collision(qs[i], 0.03)),
        ("self_collision, colliding pose (lists penetrating pairs)", lambda i: pm.self_collision(q_hit)),
        (f"distance_jacobians, {len(near)} pairs within 5 cm at default", lambda i: pm.distance_jacobians(qs[i], near)),
        (f"distance_jacobians, all {len(pm.active_pairs)} pairs", lambda i: pm.distance_jacobians(qs[i])),
    ]  # fmt: skip
    print(f"{cfg.name}: nq {pm.nq}, nv {pm.nv}, {len(pm.body_names)} bodies, {len(pm.geom_names)} collision geoms, "
          f"{len(pm.active_pairs)} active pairs ({len(pm.filtered_pairs)} filtered), model built in {build_ms:.0f} ms; "
          f"{n_tried - POOL} of {n_tried} sampled poses collided (rejected)")
    print(f"{'call':<62} {'p50 us':>8} {'p99 us':>8}")
    for name, fn in rows:
        iters = args.iters if "all" not in name else max(200, args.iters // 20)
        p50, p99 = _time(fn, iters)
        print(f"{name:<62} {p50:8.1f} {p99:8.1f}")


if __name__ == "__main__":
    main()
