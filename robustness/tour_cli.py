"""``gvhc check --suite tour``: the standard disturbance tour, its table beside the published figures, the report.

Exit 0 when at least --min-survival of the runs complete, 1 when fewer do."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import asdict, replace

from gvhc.robustness.run_scenario import CheckSpec
from gvhc.robustness.tour import GVHC, PUBLISHED
from gvhc.robustness.tour_published import DIFFERENCES, PUBLISHED_ROWS, SOURCE
from gvhc.runtime.errors import ConfigError


def validate_tour(a: argparse.Namespace) -> None:
    if a.runs < 1:
        raise ConfigError(f"--runs {a.runs}: expected >= 1 (tours, one seed each)")
    if a.tour_waypoints < 1:
        raise ConfigError(f"--tour-waypoints {a.tour_waypoints}: expected >= 1 (the published tour has 12)")
    if a.scene is not None:
        raise ConfigError("--suite tour walks the published tour's flat floor: drop --scene")
    if a.ray:
        raise ConfigError("--suite tour runs on this machine's processes: drop --ray (use --workers)")
    if a.workers is not None and a.workers < 1:
        raise ConfigError(f"--workers {a.workers}: expected >= 1")
    if not 0.0 <= a.min_survival <= 1.0:
        raise ConfigError(f"--min-survival {a.min_survival}: expected a fraction between 0 and 1")


def cmd_tour(a: argparse.Namespace, preflight: Callable[[CheckSpec], None]) -> int:
    """preflight(spec): the check's own (robustness/cli.py), so a bad policy is refused before any run."""
    from gvhc.robustness.run_scenario import load_spec
    from gvhc.robustness.tour_report import text_table, write_tour_report
    from gvhc.robustness.tour_suite import run_suite

    validate_tour(a)
    say = lambda m: print(m, file=sys.stderr, flush=True)  # noqa: E731
    k = a.tour_waypoints
    proto = replace(GVHC, waypoints=k, walk_s=GVHC.segment_s * k)  # 5 s a waypoint, as published
    spec = load_spec(a.robot, a.policy, a.policy_config, None, run_at_s=proto.stance_s)
    preflight(spec)
    seeds = list(range(a.seed, a.seed + a.runs))
    say(f"tour: {a.runs} runs of {proto.walk_s:g} s ({k} waypoints), punches up to {proto.force_max_n:g} N")
    res = run_suite(spec, proto, seeds, a.workers,
                    lambda i, n, r: say(f"  [{i}/{n}] seed {r.score.seed}: "
                                        + ("completed" if r.score.completed else
                                           f"down at {r.score.ended_at_s:.2f} s") + f" ({r.wall_s:.1f} s)"))
    s = res.summary
    passed = s.completion_pct >= 100.0 * a.min_survival
    meta = {"suite": "tour", "policy": str(a.policy), "policy_name": a.policy.name,
            "policy_config": str(a.policy_config) if a.policy_config else None, "robot": a.robot, "seeds": seeds,
            "min_survival": a.min_survival, "passed": passed, "published_protocol": asdict(PUBLISHED)}
    doc = {"meta": meta, **res.to_dict(), "published": {"source": SOURCE, "rows": [asdict(r) for r in PUBLISHED_ROWS]},
           "differences": list(DIFFERENCES)}
    jpath, hpath = write_tour_report(doc, a.out)
    print(f"{'PASS' if passed else 'FAIL'}: completed {s.completed} of {s.runs} tours ({s.completion_pct:.0f} %, "
          f"threshold {a.min_survival:.0%}); {s.falls} fell, {s.lost_control} stopped without a fall")
    print(text_table(doc))
    print(f"report: {hpath}  {jpath}")
    return 0 if passed else 1
