"""The check's plan: a nominal run, one-factor sweeps with a breaking-point search, random combinations.

Sweeps: every factor alone, from nominal out to each end of its range on a grid; where a grid value
fails, the interval between the last value that survived and the first that failed is bisected (a few
rounds, to the factor's resolution). Every round is one batch for the executor, so all cores (or a
cluster) stay busy; the random combinations go in the first batch with the grid.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

from gvhc.robustness.executor import Executor
from gvhc.robustness.run_scenario import ScenarioResult
from gvhc.robustness.scenarios import Factor, Scenario, factor_map, nominal_values, random_scenarios, with_value


@dataclass(frozen=True, slots=True)
class CheckPlan:
    factors: list[Factor]
    duration_s: float = 10.0
    seed: int = 0
    points: int = 4  # grid values per side of a numeric factor
    bisect_rounds: int = 3
    random_n: int = 100
    with_scene: bool = False
    pd_model: str = "explicit"  # the policy's own (from its metadata): the nominal; the other one is swept


@dataclass(slots=True)
class BreakingPoint:
    """Where one factor, alone, starts to topple the policy on one side of nominal.

    survived_to: the furthest value from nominal that survived below the first failure; fails_at: the
    nearest value that failed (None: the whole range survived); margin: the fraction of the tested range
    (nominal -> range end) survived, 1.0 when nothing failed; vs_typical: the distance survived over the
    typical gap on that side (the factor's random range), so < 1 means it breaks inside that gap."""

    factor: str
    label: str
    unit: str
    side: str
    nominal: float
    range_end: float
    survived_to: float
    fails_at: float | None
    margin: float
    words: str
    outcome: str | None  # what happened at fails_at
    vs_typical: float | None = None
    tested: list[tuple[float, bool]] = field(default_factory=list)  # (value, survived), sorted outward


@dataclass(slots=True)
class ChoiceOutcome:
    factor: str
    label: str
    choice: str
    survived: bool
    outcome: str
    words: str


@dataclass(slots=True)
class CheckResult:
    nominal: ScenarioResult
    sweeps: list[ScenarioResult]
    random: list[ScenarioResult]
    breaking: list[BreakingPoint]
    choices: list[ChoiceOutcome]
    ranking: list[dict]
    survival_rate: float
    random_summary: dict
    wall_s: float
    executor: str
    workers: int
    plan: dict

    def margins_in_words(self) -> str:
        if not self.nominal.survived:  # every sweep starts from nominal: no margin means anything then
            return "none: the policy fell in the nominal scenario itself, so no factor's margin was measured"
        parts = [b.words for b in self.breaking if b.fails_at is not None]
        parts += [c.words for c in self.choices if not c.survived]
        return "; ".join(parts) if parts else "no single factor toppled the policy within the ranges tested"


def _words(f: Factor, side: str, survived_to: float, fails_at: float | None) -> str:
    if fails_at is None:
        end = f.lo if side == "low" else f.hi
        return f"survives {f.label} down to {f.fmt(end)}" if side == "low" else \
            f"survives {f.label} up to {f.fmt(end)}"
    if survived_to == float(f.nominal):  # the search found no survivor between nominal and the failure
        rel = "drops to" if side == "low" else "reaches"
        return f"falls when {f.label} {rel} {f.fmt(fails_at)} (the smallest change tested)"
    rel = "is below" if side == "low" else "exceeds"
    return f"falls when {f.label} {rel} {f.fmt(survived_to)} (fell at {f.fmt(fails_at)})"


class _Side:
    """The breaking-point search on one side of one numeric factor."""

    def __init__(self, f: Factor, side: str, grid: list[float]) -> None:
        self.f, self.side, self.grid = f, side, grid
        self.seen: dict[float, ScenarioResult] = {}
        self.lo_pass = float(f.nominal)  # survived (nominal is checked first)
        self.hi_fail: float | None = None

    def locate(self) -> None:
        """After the grid: the first failing grid value outward and the one before it."""
        prev = float(self.f.nominal)
        for v in self.grid:
            if not self.seen[v].survived:
                self.lo_pass, self.hi_fail = prev, v
                return
            prev = v
        self.lo_pass = prev

    def next_value(self) -> float | None:
        if self.hi_fail is None:
            return None
        mid = self.f.between(self.lo_pass, self.hi_fail)
        return None if mid in (self.lo_pass, self.hi_fail) else mid

    def update(self, v: float, r: ScenarioResult) -> None:
        self.seen[v] = r
        if r.survived:
            self.lo_pass = v
        else:
            self.hi_fail = v

    def result(self) -> BreakingPoint:
        f = self.f
        x0 = float(f.nominal)
        end = f.lo if self.side == "low" else f.hi
        tested = sorted(((v, r.survived) for v, r in self.seen.items()), key=lambda t: abs(t[0] - x0))
        if self.hi_fail is None:
            margin = 1.0
        else:
            margin = abs(self.lo_pass - x0) / abs(end - x0) if end != x0 else 0.0
        typical = None
        if f.random is not None:
            t_end = f.random[0] if self.side == "low" else f.random[1]
            if (t_end - x0) * (end - x0) > 0 and self.hi_fail is not None:
                typical = abs(self.lo_pass - x0) / abs(t_end - x0)
        return BreakingPoint(f.name, f.label, f.unit, self.side, x0, end, self.lo_pass, self.hi_fail, margin,
                             _words(f, self.side, self.lo_pass, self.hi_fail),
                             self.seen[self.hi_fail].outcome if self.hi_fail is not None else None, typical, tested)


def run_check(plan: CheckPlan, ex: Executor, progress: Callable[[str], None] | None = None) -> CheckResult:
    say = progress or (lambda m: None)
    wall0 = time.perf_counter()
    base = Scenario("nominal", "nominal", plan.seed, plan.duration_s, nominal_values(plan.with_scene, plan.pd_model))

    def run(batch: list[Scenario], what: str) -> list[ScenarioResult]:
        if not batch:
            return []
        say(f"{what}: {len(batch)} scenario(s) on {ex.workers} {ex.name} worker(s)")

        def tick(done: int, total: int, r: ScenarioResult) -> None:
            say(f"  [{done:>4}/{total}] {r.id}: {r.outcome}")

        return ex.run(batch, tick)

    nominal = run([base], "nominal")[0]
    sides: list[_Side] = []
    choice_runs: list[tuple[Factor, str, Scenario]] = []
    batch: list[Scenario] = []
    slots: list[tuple[_Side, float, int]] = []  # grid value -> its place in the batch
    for f in plan.factors:
        if f.categorical:
            for c in f.choices:
                if c != f.nominal:
                    sc = with_value(base, f, c, None)
                    choice_runs.append((f, c, sc))
                    batch.append(sc)
            continue
        for side in f.sides():
            s = _Side(f, side, f.grid(side, plan.points))
            sides.append(s)
            for v in s.grid:
                slots.append((s, v, len(batch)))
                batch.append(with_value(base, f, v, side))
    randoms = random_scenarios(plan.random_n, plan.seed, plan.duration_s, plan.with_scene, plan.pd_model)
    res = run(batch + randoms, "one-factor sweeps and random combinations")
    sweep_results = res[:len(batch)]
    random_results = res[len(batch):]
    by_id = {sc.id: r for sc, r in zip(batch, sweep_results)}
    for s, v, i in slots:
        s.seen[v] = sweep_results[i]
    for s in sides:
        s.locate()
    for rnd in range(plan.bisect_rounds):
        todo = [(s, v) for s in sides if (v := s.next_value()) is not None]
        if not todo:
            break
        scs = [with_value(base, s.f, v, s.side) for s, v in todo]
        for (s, v), r in zip(todo, run(scs, f"breaking-point search, round {rnd + 1}")):
            s.update(v, r)
            sweep_results.append(r)
    breaking = [s.result() for s in sides]
    choices = []
    for f, c, sc in choice_runs:
        r = by_id[sc.id]
        words = f"falls under {f.label} {c}: {r.outcome}" if not r.survived else f"survives {f.label} {c}"
        choices.append(ChoiceOutcome(f.name, f.label, c, r.survived, r.outcome, words))
    ranking = rank(breaking, choices)
    survived = [r.survived for r in random_results] or [nominal.survived]
    rate = sum(survived) / len(survived)
    return CheckResult(nominal, sweep_results, random_results, breaking, choices, ranking, rate,
                       explain_random(random_results, breaking, plan), time.perf_counter() - wall0, ex.name,
                       ex.workers, {"duration_s": plan.duration_s, "seed": plan.seed, "points": plan.points,
                                    "bisect_rounds": plan.bisect_rounds, "random_n": plan.random_n,
                                    "factors": [f.name for f in plan.factors], "with_scene": plan.with_scene,
                                    "pd_model": plan.pd_model})


def rank(breaking: list[BreakingPoint], choices: list[ChoiceOutcome]) -> list[dict]:
    """What breaks the policy first: a failing alternative model choice before any numeric factor; then
    numeric sides by how far past the typical gap they survive (vs_typical, where the factor has one),
    else by the fraction of their tested range; sides that never failed are not listed."""
    rows = [{"factor": c.factor, "what": f"{c.label} = {c.choice}", "side": None, "margin": 0.0,
             "vs_typical": 0.0, "words": c.words} for c in choices if not c.survived]
    rows += [{"factor": b.factor, "what": f"{b.label} ({b.side})", "side": b.side, "margin": round(b.margin, 4),
              "vs_typical": None if b.vs_typical is None else round(b.vs_typical, 3), "words": b.words}
             for b in breaking if b.fails_at is not None]
    rows.sort(key=lambda r: (r["vs_typical"] if r["vs_typical"] is not None else 10.0 * r["margin"], r["margin"]))
    return rows


def explain_random(results: list[ScenarioResult], breaking: list[BreakingPoint], plan: CheckPlan) -> dict:
    """For each failed combination: which factors were beyond their own one-factor breaking point. A failure
    with none such comes from factors combining (or from one that was not swept)."""
    fm = factor_map(plan.with_scene, plan.pd_model)
    limits = [(b, fm[b.factor]) for b in breaking if b.fails_at is not None]
    failed = [r for r in results if not r.survived]
    beyond_counts: dict[str, int] = {}
    combined = 0
    for r in failed:
        hit = set()
        for b, f in limits:
            x = float(r.values[f.name])
            if (b.side == "high" and x > b.survived_to) or (b.side == "low" and x < b.survived_to):
                hit.add(f.name)
        for name in hit:
            beyond_counts[name] = beyond_counts.get(name, 0) + 1
        combined += not hit
    ranges = {f.name: (list(f.random) if f.random else None) if not f.categorical else
              (list(f.choices) if f.random_choice else [f.nominal]) for f in fm.values()}
    return {"n": len(results), "survived": len(results) - len(failed), "failed": len(failed),
            "failed_beyond_single_factor_limit": dict(sorted(beyond_counts.items(), key=lambda kv: -kv[1])),
            "failed_from_combinations": combined, "ranges": ranges}


def result_dict(res: CheckResult) -> dict:
    return {
        "survival_rate": res.survival_rate,
        "margins": res.margins_in_words(),
        "ranking": res.ranking,
        "nominal": res.nominal.to_dict(),
        "breaking_points": [asdict(b) for b in res.breaking],
        "choices": [asdict(c) for c in res.choices],
        "random_summary": res.random_summary,
        "sweeps": [r.to_dict() for r in res.sweeps],
        "random": [r.to_dict() for r in res.random],
        "wall_s": res.wall_s,
        "executor": res.executor,
        "workers": res.workers,
        "plan": res.plan,
        "scenarios_run": 1 + len(res.sweeps) + len(res.random),
        "sim_s_total": res.nominal.sim_s + sum(r.sim_s for r in res.sweeps + res.random),
    }
