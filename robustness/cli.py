"""``gvhc check``: its arguments and the command. Exit 0 when the policy passes, 1 when it does not."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gvhc.runtime.errors import ConfigError

MIN_DURATION_S = 4.0  # 2 s of STAND, then at least 2 s of policy


def add_check_parser(sub) -> None:
    c = sub.add_parser("check", help="pre-deployment robustness check: what topples a policy, and where the "
                                     "margins end (HTML + JSON report)")
    c.add_argument("policy", type=Path, help="ONNX policy, or a unitree_rl_lab export directory")
    c.add_argument("--policy-config", type=Path, help="policy YAML, unitree_rl_lab deploy.yaml or holosoma_inference "
                                                       "config (default: the ONNX file's own metadata)")
    c.add_argument("--robot", default="g1_29dof", help="robot config name or YAML path")
    c.add_argument("--scene", type=Path, help="MuJoCo scene XML with a mesh terrain (as gvhc reconstruct writes)")
    c.add_argument("--out", type=Path, required=True, help="report directory (check.html, check.json)")
    c.add_argument("--ray", metavar="ADDRESS", help="run on a Ray cluster: auto, ray://HOST:10001, HOST:6379, "
                                                    "or local (start one here)")
    c.add_argument("--min-survival", type=float, default=0.8,
                   help="exit 1 when fewer random combinations survive than this fraction (default 0.8)")
    c.add_argument("--scenarios", type=int, default=100, help="random combinations (default 100)")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--duration", type=float, default=10.0, help="seconds per scenario (2 s of STAND first)")
    c.add_argument("--workers", type=int, help="processes (default: every core)")
    c.add_argument("--factors", help="comma-separated factors to sweep, e.g. obs_latency_ms,foot_friction "
                                     "(default: all; an unknown name lists the valid ones)")
    c.add_argument("--points", type=int, default=4, help="grid values per side of each swept factor")
    c.add_argument("--bisect", type=int, default=3, help="bisection rounds of the breaking-point search")
    c.add_argument("--suite", choices=("sweep", "tour"), default="sweep",
                   help="sweep: the factors above (default); tour: the published disturbance tour (60 s, 12 "
                        "waypoints, punches to 600 N; robustness/tour.py), its figures beside the published ones")
    c.add_argument("--runs", type=int, default=16, help="--suite tour: tours, one seed each from --seed (default 16)")
    c.add_argument("--tour-waypoints", type=int, default=12,
                   help="--suite tour: waypoints, 5 s each (default 12, the published 60 s; fewer: a shorter tour)")
    c.set_defaults(func=cmd_check)


def _validate(a: argparse.Namespace) -> None:
    if a.duration < MIN_DURATION_S:
        raise ConfigError(f"--duration {a.duration}: expected >= {MIN_DURATION_S} s (2 s of STAND come first)")
    if not 0.0 <= a.min_survival <= 1.0:
        raise ConfigError(f"--min-survival {a.min_survival}: expected a fraction between 0 and 1")
    if a.scenarios < 0:
        raise ConfigError(f"--scenarios {a.scenarios}: expected >= 0")
    if a.workers is not None and a.workers < 1:
        raise ConfigError(f"--workers {a.workers}: expected >= 1")
    if a.points < 1 or a.bisect < 0:
        raise ConfigError(f"--points {a.points} / --bisect {a.bisect}: expected >= 1 and >= 0")
    if a.scene is not None and not a.scene.is_file():
        raise ConfigError(f"--scene {a.scene}: file not found")
    if a.ray and a.workers:
        raise ConfigError("--workers applies to local processes; with --ray the cluster decides")


def cmd_check(a: argparse.Namespace) -> int:
    from gvhc.robustness.executor import make_executor
    from gvhc.robustness.report import write_report
    from gvhc.robustness.run_scenario import load_spec
    from gvhc.robustness.scenarios import select_factors
    from gvhc.robustness.sweep import CheckPlan, run_check
    from gvhc.robustness.terrain import sample_scene

    if a.suite == "tour":
        from gvhc.robustness.tour_cli import cmd_tour

        return cmd_tour(a, _preflight)
    _validate(a)
    say = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    with_scene = a.scene is not None
    from gvhc.deploy.wiring import trained_pd_model

    pd_model = trained_pd_model(a.policy, a.policy_config)
    factors = select_factors([s.strip() for s in a.factors.split(",") if s.strip()] if a.factors else None, with_scene,
                             pd_model)
    hf = None
    if with_scene:
        say(f"sampling the terrain of {a.scene}")
        hf = sample_scene(a.scene)
    spec = load_spec(a.robot, a.policy, a.policy_config, hf)
    _preflight(spec)
    say(f"motor PD model: {pd_model} (the policy's own; the other one is swept)")
    plan = CheckPlan(factors, duration_s=a.duration, seed=a.seed, points=a.points, bisect_rounds=a.bisect,
                     random_n=a.scenarios, with_scene=with_scene, pd_model=pd_model)
    ex = make_executor(spec, ray_address=a.ray, workers=a.workers)
    try:
        res = run_check(plan, ex, say)
    finally:
        ex.close()
    passed = res.nominal.survived and res.survival_rate >= a.min_survival
    meta = {"policy": str(a.policy), "policy_config": str(a.policy_config) if a.policy_config else None,
            "robot": a.robot, "scene": str(a.scene) if a.scene else None, "min_survival": a.min_survival,
            "passed": passed}
    jpath, hpath = write_report(res, a.out, meta)
    print(f"{'PASS' if passed else 'FAIL'}: nominal {'survived' if res.nominal.survived else 'FELL'}, "
          f"survival {res.survival_rate:.0%} of {len(res.random)} random combinations "
          f"(threshold {a.min_survival:.0%})")
    print(f"margins: {res.margins_in_words()}")
    for i, r in enumerate(res.ranking[:5]):
        gap = f" [{r['vs_typical']:.2f}x the typical gap]" if r["vs_typical"] and r["side"] else ""
        print(f"  {i + 1}. {r['words']}{gap}")
    print(f"report: {hpath}  {jpath}")
    return 0 if passed else 1


def _preflight(spec) -> None:
    """Fail here, with the config's own message, rather than inside every worker."""
    from gvhc.robot.config import load_robot_config
    from gvhc.deploy.wiring import load_policy
    from gvhc.robustness.run_scenario import materialize

    policy, cfg = materialize(spec)
    load_policy(load_robot_config(spec.robot), policy, cfg)
