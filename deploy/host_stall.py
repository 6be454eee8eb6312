"""A run that ended in damping because the host stalled one of the processes, told apart from a failure.

On a shared VM the hypervisor takes a CPU away for 10-200 ms at times (its steal time grows): the robot's
watchdog then damps, as it must. Nothing retries or relaxes it; this names the ending and carries both
processes' figures, so a dry run (the demo, a wire test) reports it plainly instead of calling the runtime
broken.
"""

from __future__ import annotations

TIMING_CODES = ("stale_state", "overrun_streak")


def timing_report(summary: dict, vg: dict) -> str:
    """Both processes' timing figures: the runtime's summary and the virtual G1's status."""
    return (f"runtime: {summary.get('overruns')} overruns, {summary.get('skipped_ticks')} skipped ticks "
            f"(at most {summary.get('max_skipped_in_one_overrun')} in one), lateness max "
            f"{summary.get('lateness_us_max')} us; virtual G1: {vg.get('stalls')} stalls, {vg.get('stalled_s')} s "
            f"stalled, max lateness {vg.get('max_lateness_s')} s, the host took {vg.get('host_steal_s')} s of its "
            f"CPU (hypervisor steal) meanwhile")


def host_stall_ending(rc: int, summary: dict, vg: dict) -> str | None:
    """The report when the run ended safe for timing with a stall measured by either process (the runtime
    exited 1, the robot is in damping, the reason is the watchdog's); None for any other ending."""
    reason = summary.get("exit_reason") or ""
    safe = rc == 1 and summary.get("final_mode") in ("DAMP", "ESTOP")
    timing = any(code in reason for code in TIMING_CODES) or reason.startswith("lost the robot")
    measured = ((summary.get("skipped_ticks") or 0) > 0 or (vg.get("stalls") or 0) > 0
                or (summary.get("lateness_us_max") or 0) > 20_000)
    if safe and timing and measured:
        return f"host stall ended the run safely ({reason}): {timing_report(summary, vg)}"
    return None
