"""Where scenarios run: this process, a pool of processes on every core, or a Ray cluster.

All three take the same CheckSpec and scenario records and return results in the order given, so the
sweep logic never knows which one it has. Scenarios travel as plain dicts and results come back as
plain dicts (pickle- and Ray-friendly, and what the JSON report stores).
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Protocol

from gvhc.runtime.errors import GvhcError
from gvhc.robustness.run_scenario import CheckSpec, ScenarioResult, run_scenario
from gvhc.robustness.scenarios import Scenario

Progress = Callable[[int, int, ScenarioResult], None]


class ExecutorError(GvhcError):
    """The executor could not start (e.g. no Ray cluster at the address given)."""


class Executor(Protocol):
    workers: int
    name: str

    def run(self, scenarios: list[Scenario], progress: Progress | None = None) -> list[ScenarioResult]: ...
    def close(self) -> None: ...


def _result(d: dict) -> ScenarioResult:
    return ScenarioResult(**d)


class SerialExecutor:
    """In this process, one after another (debugging, --workers 1)."""

    name = "serial"
    workers = 1

    def __init__(self, spec: CheckSpec) -> None:
        self.spec = spec

    def run(self, scenarios: list[Scenario], progress: Progress | None = None) -> list[ScenarioResult]:
        out = []
        for i, sc in enumerate(scenarios):
            out.append(run_scenario(self.spec, sc))
            if progress:
                progress(i + 1, len(scenarios), out[-1])
        return out

    def close(self) -> None:
        pass


# A pool worker's copy of the spec, set once by the initializer so the policy bytes cross the pipe once
# per worker rather than once per scenario. Lives only in worker processes.
_WORKER_SPEC: CheckSpec | None = None


def _init_worker(spec: CheckSpec) -> None:
    global _WORKER_SPEC
    _WORKER_SPEC = spec


def _pool_task(sc: dict) -> dict:
    assert _WORKER_SPEC is not None, "pool worker without a spec"
    return run_scenario(_WORKER_SPEC, Scenario.from_dict(sc)).to_dict()


class ProcessExecutor:
    """One process per core (or ``workers``), started fresh (spawn: no forked MuJoCo or onnxruntime state)."""

    name = "processes"

    def __init__(self, spec: CheckSpec, workers: int | None = None) -> None:
        self.workers = workers or os.cpu_count() or 1
        self._pool = ProcessPoolExecutor(max_workers=self.workers, mp_context=mp.get_context("spawn"),
                                         initializer=_init_worker, initargs=(spec,))

    def run(self, scenarios: list[Scenario], progress: Progress | None = None) -> list[ScenarioResult]:
        futs = {self._pool.submit(_pool_task, sc.to_dict()): i for i, sc in enumerate(scenarios)}
        out: list[ScenarioResult | None] = [None] * len(scenarios)
        for done, f in enumerate(as_completed(futs), 1):
            r = _result(f.result())
            out[futs[f]] = r
            if progress:
                progress(done, len(scenarios), r)
        return out  # type: ignore[return-value]

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


def _ray_task(spec: CheckSpec, sc: dict) -> dict:
    return run_scenario(spec, Scenario.from_dict(sc)).to_dict()


class RayExecutor:
    """Tasks on a Ray cluster, one CPU each. address: what ``ray.init`` takes ("auto", "ray://host:10001",
    "host:6379"), or "local" to start an instance on this machine. When Ray is already initialised in this
    process (a test's local instance), that one is used. Workers need gvhc installed and the robot assets
    fetched (``gvhc assets fetch``); the policy travels with the spec."""

    name = "ray"

    def __init__(self, spec: CheckSpec, address: str | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise ExecutorError("--ray: the ray package is not installed (see requirements.lock)") from None
        self._ray = ray
        self._owned = False
        if not ray.is_initialized():
            try:
                ray.init(address=None if address in (None, "local") else address, include_dashboard=False,
                         log_to_driver=False)
            except Exception as e:  # ConnectionError and Ray's own types: one line for the user
                raise ExecutorError(f"--ray {address}: cannot connect: {str(e).splitlines()[0][:300]}") from None
            self._owned = True
        self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._spec = ray.put(spec)
        self._task = ray.remote(num_cpus=1)(_ray_task)

    def run(self, scenarios: list[Scenario], progress: Progress | None = None) -> list[ScenarioResult]:
        ray = self._ray
        refs = [self._task.remote(self._spec, sc.to_dict()) for sc in scenarios]
        index = {r: i for i, r in enumerate(refs)}
        out: list[ScenarioResult | None] = [None] * len(refs)
        pending, done = list(refs), 0
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                r = _result(ray.get(ref))
                out[index[ref]] = r
                done += 1
                if progress:
                    progress(done, len(refs), r)
        return out  # type: ignore[return-value]

    def close(self) -> None:
        if self._owned:
            self._ray.shutdown()


def make_executor(spec: CheckSpec, *, ray_address: str | None = None, workers: int | None = None) -> Executor:
    if ray_address:
        return RayExecutor(spec, ray_address)
    if workers == 1:
        return SerialExecutor(spec)
    return ProcessExecutor(spec, workers)
