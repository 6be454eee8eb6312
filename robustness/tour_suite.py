"""The tour over many seeds: each seed one run (in this process, or one process per core), then the summary."""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass

from gvhc.robustness.run_scenario import CheckSpec
from gvhc.robustness.tour import TourProtocol
from gvhc.robustness.tour_run import TourRun, run_tour
from gvhc.robustness.tour_score import RunScore, SegmentScore, TourSummary, summarize

Progress = Callable[[int, int, TourRun], None]


@dataclass(frozen=True, slots=True)
class TourResult:
    protocol: TourProtocol
    summary: TourSummary
    runs: tuple[TourRun, ...]

    def to_dict(self) -> dict:
        return {"protocol": asdict(self.protocol), "summary": self.summary.to_dict(),
                "runs": [r.to_dict() for r in self.runs]}


_SPEC: tuple[CheckSpec, TourProtocol] | None = None  # a pool worker's copy, set once by the initializer


def _init(spec: CheckSpec, proto: TourProtocol) -> None:
    global _SPEC
    _SPEC = (spec, proto)


def _task(seed: int) -> dict:
    assert _SPEC is not None, "pool worker without a spec"
    r = run_tour(_SPEC[0], _SPEC[1], seed)
    return {"run": r.to_dict()}


def _from_dict(d: dict) -> TourRun:
    s = dict(d["score"])
    s["segments"] = tuple(SegmentScore(**g) for g in s["segments"])
    return TourRun(RunScore(**s), d["goals_w"], d["trace"], d["punches"], d["wall_s"])


def run_suite(spec: CheckSpec, proto: TourProtocol, seeds: list[int], workers: int | None = None,
              progress: Progress | None = None) -> TourResult:
    """Every seed's tour (workers: processes, default every core; 1: this process), in seed order."""
    n = workers or os.cpu_count() or 1
    out: list[TourRun | None] = [None] * len(seeds)
    if n == 1 or len(seeds) == 1:
        for i, s in enumerate(seeds):
            out[i] = run_tour(spec, proto, s)
            if progress:
                progress(i + 1, len(seeds), out[i])  # type: ignore[arg-type]
    else:
        with ProcessPoolExecutor(max_workers=min(n, len(seeds)), mp_context=mp.get_context("spawn"),
                                 initializer=_init, initargs=(spec, proto)) as pool:
            futs = {pool.submit(_task, s): i for i, s in enumerate(seeds)}
            for done, f in enumerate(as_completed(futs), 1):
                r = _from_dict(f.result()["run"])
                out[futs[f]] = r
                if progress:
                    progress(done, len(seeds), r)
    runs = tuple(r for r in out if r is not None)
    return TourResult(proto, summarize([r.score for r in runs], proto.walk_s), runs)
