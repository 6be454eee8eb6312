"""One probe session: a run built by deploy.wiring.build_run (the same safety layer, pre-flight and stop path
as gvhc run) with the probe's controller for one mode, every tick recorded, any verdict an abort to damping."""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from gvhc.deploy.wiring import Parts, RunOptions, build_run
from gvhc.probe.controllers import AbortOnVerdict, Recorder, Recording, Rewired
from gvhc.robot.config import load_robot_config
from gvhc.runtime.contracts import Controller
from gvhc.runtime.records import Mode


MAX_GAP_S = 0.08  # states further apart than this inside a session: the robot may have timed out (0.1 s): redo


def largest_gap(rec: Recording, from_t: float) -> tuple[float, float]:
    """(seconds, at t) of the longest time between two recorded ticks from from_t on."""
    i = rec.index_at(from_t)
    d = np.diff(rec.t[i:])
    if d.size == 0:
        return 0.0, from_t
    k = int(np.argmax(d))
    return float(d[k]), float(rec.t[i + k])


@dataclass(frozen=True, slots=True)
class SessionResult:
    recording: Recording
    aborted: str | None  # why the probe stopped driving (a safety verdict), None: it ran to the end
    exit_reason: str
    start_t: float | None  # the runtime clock when the probe's controller was entered (None: never)

    def gap_problem(self) -> str | None:
        """Why this session's recording cannot be used (a stall longer than MAX_GAP_S), or None."""
        if self.start_t is None:
            return None
        gap, at = largest_gap(self.recording, self.start_t)
        return None if gap <= MAX_GAP_S else f"no tick for {gap * 1e3:.0f} ms at t={at:.2f} s (a stall of this host)"


def run_session(opts: RunOptions, mode: Mode, controller: Callable[[Parts], Controller], schedule: str,
                duration_s: float, *, rewire: tuple[np.ndarray, np.ndarray] | None = None,
                also: dict[Mode, Callable[[Parts], Controller]] | None = None,
                realtime: object | None = None) -> SessionResult:
    """controller: the probe's for ``mode`` (its start is the session's start_t); also: controllers for other
    modes (the fit session's hanging stand); realtime: gvhc.runtime.realtime.RealtimeOptions to enter for the
    loop (and leave after), or None."""
    opts = dataclasses.replace(opts, schedule=schedule, duration_s=duration_s, log=None, live=None,
                               operator="schedule", status=False)
    recorder = Recorder(load_robot_config(opts.robot).n, int(duration_s / opts.tick_dt) + 100)
    abort = AbortOnVerdict(recorder)
    made: dict = {}

    def make(parts: Parts) -> Controller:
        made["ctl"] = controller(parts)
        return made["ctl"]

    wrap = (lambda parts: Rewired(parts.bridge, *rewire)) if rewire is not None else None
    rt_report = None
    if realtime is not None:
        from gvhc.runtime.realtime import prepare

        rt_report = prepare(realtime, "runtime")  # type: ignore[arg-type]
        opts = dataclasses.replace(opts, realtime=rt_report.to_dict())
    run = build_run(opts, wrap_bridge=wrap, operators=(abort,), log=recorder, controllers={**(also or {}), mode: make})
    adopter = None
    try:
        if rt_report is not None:
            from gvhc.runtime.realtime import ThreadAdopter, enter_tick

            enter_tick(realtime, rt_report)  # type: ignore[arg-type]
            adopter = ThreadAdopter(rt_report)  # a Zenoh link's threads start when the robot answers
        run.runtime.run(duration_s)
        run.runtime.stop_with_damping("probe: session over")
    finally:
        if adopter is not None:
            adopter.stop()
        if rt_report is not None:
            from gvhc.runtime.realtime import leave_realtime

            leave_realtime()  # the analysis after it must not starve the machine
        run.close()
    if abort.aborted:
        print(f"gvhc probe: aborted to damping: {abort.aborted}", file=sys.stderr, flush=True)
    ctl = made.get("ctl")
    return SessionResult(recorder.recording(), abort.aborted, run.runtime.exit_reason,
                         getattr(ctl, "t0", None))
