"""The fixed-rate runtime loop: one tick = read, check, decide, check again, write, log.

This is where a tick is computed (``Runtime.tick``). The loop receives its bridge, mode machine, safety
layer and logger; it imports none of their implementations. Any exception inside a tick's decision turns
into damping, and the reason goes into the log.
"""

from __future__ import annotations

import gc
import resource
import sys
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from gvhc.runtime.contracts import Bridge, Decision, Machine, Operator, Safety, TickLog, Verdict
from gvhc.runtime.spatial import tilt_angles
from gvhc.runtime.records import NO_STEP_INFO, JointCommand, Mode, RobotState, StepInfo


FORCING_LEVEL = 2  # a verdict at this level (DAMP) or above forces a mode: it gets a full tick even on old state
GC_EVERY = 500  # ticks between gen-0 collections (and slow bridge monitors): 1 s at 500 Hz


class VerdictTracker:
    """Turns per-tick verdicts into events: one at the onset of each reason, one when it clears (with how
    many ticks it lasted and its worst numbers), so a clamp held for 1000 ticks is two log lines, not 1000."""

    def __init__(self, emit) -> None:
        self._emit = emit
        self._active: dict[str, list] = {}  # code -> [ticks, first verdict dict]
        self.onsets = 0
        self.ticks_by_code: dict[str, int] = {}

    @property
    def active(self) -> bool:
        """Some reason is still open (an update with no verdicts will close it)."""
        return bool(self._active)

    def update(self, t: float, verdicts: tuple[Verdict, ...]) -> None:
        seen = set()
        for v in verdicts:
            code = v.code
            if code in seen:
                continue
            seen.add(code)
            self.ticks_by_code[code] = self.ticks_by_code.get(code, 0) + 1
            entry = self._active.get(code)
            if entry is None:
                d = v.to_dict()
                self._active[code] = [1, d]
                self.onsets += 1
                self._emit(t, "safety", d)
            else:
                entry[0] += 1
        if len(seen) != len(self._active):
            for code in [c for c in self._active if c not in seen]:
                ticks, first = self._active.pop(code)
                self._emit(t, "safety_cleared", {"code": code, "ticks": ticks, "level": first["level"]})


@dataclass(slots=True)
class LoopStats:
    """Per-tick arrays, sized once; the summary is computed from them at the end."""

    n: int
    t_sched: np.ndarray = field(init=False)  # scheduled time of each tick since the start [s]
    lateness_s: np.ndarray = field(init=False)
    compute_s: np.ndarray = field(init=False)
    policy_tick: np.ndarray = field(init=False)
    mode: np.ndarray = field(init=False)
    # (n, 10) per tick: the simulator's base pose pos_w (3), quat_wxyz (4), lin_vel_b (3), or only the
    # IMU's orientation (NaN elsewhere) where there is no ground truth; one copy per tick, read at the end.
    # float32: 40 bytes a tick (72 MB of locked memory an hour at 500 Hz), ample for heights and tilts
    pose: np.ndarray = field(init=False)
    ticks: int = 0
    first_tick_wall: float | None = None  # time.time() at the first tick, for start-up measurements
    wall_s: float = 0.0  # wall-clock seconds the loop ran
    overruns: int = 0
    skipped: int = 0
    fresh: int = 0  # ticks that read a new state
    max_skip: int = 0  # the most deadlines one overrun skipped
    page_faults: int = 0  # minor page faults of the process from tick page_faults_from_tick to the end
    page_faults_from_tick: int = 0

    def __post_init__(self) -> None:
        self.t_sched = np.zeros(self.n)
        self.lateness_s = np.zeros(self.n)
        self.compute_s = np.zeros(self.n)
        self.policy_tick = np.zeros(self.n, dtype=bool)
        self.mode = np.zeros(self.n, dtype=np.int8)
        self.pose = np.full((self.n, 10), np.nan, dtype=np.float32)

    @property
    def base_z(self) -> np.ndarray:
        """(n,) pelvis height [m] (NaN without ground truth)."""
        return self.pose[:, 2]

    @property
    def fwd_speed(self) -> np.ndarray:
        """(n,) pelvis forward speed in its own frame [m/s] (NaN without ground truth)."""
        return self.pose[:, 7]

    @property
    def tilt(self) -> np.ndarray:
        """(n,) angle of the pelvis (or, without ground truth, the IMU) from upright [rad]; computed over the
        whole array at each access: for the summary, not for a monitor during the run."""
        return tilt_angles(self.pose[:, 3:7])


class _Merged:
    """Two decisions of one tick seen as one, for the tracker (a controller fault beside the state's)."""

    def __init__(self, a: Decision, b: Decision) -> None:
        self.verdicts = a.verdicts + b.verdicts
        self.force = b.force
        self.reason = b.reason
        self.level = max(a.level, b.level)


def _pct_us(a: np.ndarray, q: float) -> float | None:
    return float(np.percentile(a, q) * 1e6) if a.size else None


class Runtime:
    """The fixed-rate loop over one bridge. It owns the one ``JointCommand`` every tick is written into:
    the mode machine's controller fills it, the safety gate corrects it in place, the bridge sends it
    (and keeps no reference to it), the log copies it."""

    def __init__(
        self,
        bridge: Bridge,
        machine: Machine,
        safety: Safety,
        *,
        tick_dt: float = 0.002,
        operators: list[Operator] | None = None,
        log: TickLog | None = None,
        fall_height_m: float,
        fall_tilt_rad: float,
        lost_state_s: float = 0.5,
        status: bool = False,
        monitors: list | None = None,
        checks: list[Callable[[float], Verdict | None]] | None = None,
        hold_state: bool = False,
    ) -> None:
        """hold_state: the bridge's states come slower than the tick by design (unitree_mujoco's 200 Hz
        under a 500 Hz loop): a tick with no new state still runs in full on the newest one, so the policy
        keeps its rate and the controllers their time, instead of repeating the last command."""
        self.bridge = bridge
        self.machine = machine
        self.safety = safety
        self.tick_dt = tick_dt
        self.operators = operators or []
        self.log = log
        self.fall_height_m = fall_height_m
        self.fall_tilt_rad = fall_tilt_rad
        self.status = status
        # without state for this long the robot is lost: after the damping the loop ends instead of
        # commanding blind until the duration runs out
        self.lost_state_s = lost_state_s
        self.exit_reason = "duration"  # how the loop ended; the summary's exit_reason also weighs falls and safety
        self.lost: str | None = None  # why the robot was lost (no state), if it was
        self.safety_forced: str | None = None  # the first reason safety forced DAMP/ESTOP, with its time
        self._forced_at_tick: int | None = None
        # slow checks of the bridge (e.g. another rt/lowcmd publisher): fn(t) -> alert dict or None
        self.monitors = list(monitors or [])
        # the bridge's own per-tick checks (e.g. another process commanding the robot): fn(t_run) -> Verdict
        # or None; a verdict goes to safety with the state's and is forced like them
        self.checks = list(checks or [])
        self.hold_state = hold_state
        self.alerts: list[dict] = []
        self._last_state: RobotState | None = None
        self._cmd: JointCommand | None = None  # the loop's one command buffer, sized at the first state
        self.last_info: StepInfo = NO_STEP_INFO  # what the controller said about the last full tick
        self._last_fresh = 0.0
        self.stats = LoopStats(0)
        self._tracker = VerdictTracker(self._event)

    def _buffer(self, n: int) -> JointCommand:
        if self._cmd is None or self._cmd.n != n:
            self._cmd = JointCommand.zero_torque(n)
        return self._cmd

    # -- one tick --------------------------------------------------------------------------------------
    def tick(self, state: RobotState, t_run: float = 0.0, found: tuple[Verdict, ...] = (), fresh: bool = True
             ) -> tuple[JointCommand, int]:
        """Decide and send the command for this state; returns it (the loop's buffer: valid until the next
        tick) and the worst safety level seen.

        t_run: seconds since the run started (what operator schedules count in); found: this tick's verdicts
        from outside the state (the watchdog's, the bridge's checks'); fresh: the state arrived this tick (not
        the last one repeated)."""
        m = self.machine
        cmd = self._buffer(state.n)
        try:
            checked = self.safety.check_state(state, found, fresh)
        except Exception as e:  # a check that cannot judge the state is a doubt: damping, and why
            checked = self.safety.fault(state, cmd, e, source="safety")
        if checked.force is not None:
            self._force(checked.force, checked.reason, state.t)
        for op in self.operators:
            op.poll(t_run, m, state)
        try:
            self.last_info = m.step(state, cmd)
        except Exception as e:  # the stop path must not fail: any controller error becomes damping
            self.last_info = NO_STEP_INFO
            faulted = self.safety.fault(state, cmd, e)
            self._force(faulted.force, faulted.reason, state.t)  # type: ignore[arg-type]
            checked = _Merged(checked, faulted)
        try:
            filtered = self.safety.filter(state, cmd, m.mode)
        except Exception as e:  # a rule that fails (a model rule's library, say) passes nothing: damping
            filtered = self.safety.fault(state, cmd, e, source="safety")
        if filtered.force is not None:
            self._force(filtered.force, filtered.reason, state.t)
        self.bridge.write(cmd)
        if checked.verdicts or filtered.verdicts or self._tracker.active:
            self._tracker.update(state.t, checked.verdicts + filtered.verdicts)
            return cmd, max(checked.level, filtered.level)
        return cmd, 0

    def _force(self, mode: Mode, reason: str, t: float) -> None:
        # a verdict while already damping forces nothing (a robot sinking after the operator's DAMP tilts)
        if self.safety_forced is None and self.machine.mode not in (Mode.DAMP, Mode.ESTOP):
            self.safety_forced = f"{reason} (forced {mode.name} at t={t:.3f} s)"
            self._forced_at_tick = self.stats.ticks
        self.machine.force(mode, reason)

    def reset_estop(self) -> bool:
        """Operator reset: clears the latch in safety and the mode machine; lands in DAMP."""
        self.safety.reset_estop()
        return self.machine.reset_estop("operator reset")

    def _event(self, t: float, kind: str, data: dict) -> None:
        if self.log is not None:
            self.log.event(t, kind, data)

    def _drain_transitions(self) -> None:
        for tr in self.machine.transitions:
            self._event(tr.t, "mode", {"from": tr.src.name, "to": tr.dst.name, "reason": tr.reason})
        self.machine.transitions.clear()

    # -- the fixed-rate schedule -----------------------------------------------------------------------
    def run(self, duration_s: float) -> LoopStats:
        """Tick on the bridge's clock for duration_s: tick k is due at t_start + k * period (no drift);
        a deadline missed by a whole period is skipped and counted, never run late in a burst."""
        n = int(round(duration_s / self.tick_dt))
        st = self.stats = LoopStats(n)
        clock = self.bridge.clock
        period = self.tick_dt
        perf = time.perf_counter
        # Everything a tick allocates is acyclic and freed by reference counting; the cyclic collector only
        # adds 50-150 us pauses at random ticks. It runs between ticks instead, every GC_EVERY ticks.
        gc_was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        k = 0  # index of the next deadline; ticks that ran are counted in st.ticks
        last_status = perf()
        faults0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        t_start = clock.now()
        self._last_fresh = t_start
        wall0 = perf()
        try:
            while k < n:
                deadline = t_start + k * period
                late = clock.wait_until(deadline)
                t0 = perf()
                state = self.bridge.read()
                fresh = state is not None
                stale = self.safety.check_timing(fresh, late > period)
                found = () if stale is None else (stale,)
                for check in self.checks:
                    v = check(deadline - t_start)
                    if v is not None:
                        found += (v,)
                if fresh:
                    self._last_fresh = deadline
                    st.fresh += 1
                elif self._lost(deadline):
                    break
                else:
                    state = self._last_state
                    if state is None:  # nothing heard yet: nothing to act on
                        k += 1
                        continue
                cmd, level = self._decide(state, deadline - t_start, found, fresh=fresh)
                self._record(state, cmd, level, deadline - t_start, late, perf() - t0)
                k += 1
                if st.ticks % GC_EVERY == 0:
                    gc.collect(0)
                    self._run_monitors(state.t)
                    if st.ticks == GC_EVERY:  # start-up (first plans, first inference) is behind us
                        faults0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
                        st.page_faults_from_tick = st.ticks
                behind = clock.now() - (t_start + k * period)
                if behind > period:
                    skip = min(int(behind // period), n - k)  # never count deadlines past the end
                    st.overruns += 1
                    st.skipped += skip
                    st.max_skip = max(st.max_skip, skip)
                    k += skip
                if self.status and perf() - last_status > 0.5:
                    last_status = perf()
                    self._print_status(state, st, k)
        except BaseException as e:  # Ctrl-C, a bridge or log failure: the robot still gets damping
            self.exit_reason = ("operator interrupt (Ctrl-C)" if isinstance(e, KeyboardInterrupt) else
                                f"loop stopped by {type(e).__name__}: {e}")
            self.stop_with_damping(f"loop stopped by {type(e).__name__}: {e}")
            raise
        finally:
            st.wall_s = perf() - wall0
            st.page_faults = resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults0
            gc.unfreeze()
            if gc_was_enabled:
                gc.enable()
            if self.machine.transitions:
                self._drain_transitions()
            if self.status:
                sys.stderr.write("\n")
        return st

    def _lost(self, deadline: float) -> bool:
        """True (and the loop ends) once no state has come for lost_state_s after having had one."""
        if self._last_state is None or deadline - self._last_fresh <= self.lost_state_s:
            return False
        self.lost = self.exit_reason = f"no state for {deadline - self._last_fresh:.3f} s"
        self._event(self._last_state.t, "message", {"text": f"loop ends: {self.exit_reason}"})
        # whatever the watchdog did, the last word on the wire is damping
        self.stop_with_damping(f"lost the robot: {self.exit_reason}")
        return True

    def _decide(self, state: RobotState, t_run: float, found: tuple[Verdict, ...], *, fresh: bool
                ) -> tuple[JointCommand, int]:
        """A fresh state (or a verdict: the watchdog firing) gets a full tick; a late sample within the
        watchdog's timeout repeats the last command (still in the loop's buffer) rather than acting on old
        data."""
        if self.stats.first_tick_wall is None:
            self.stats.first_tick_wall = time.time()
        if fresh or self.hold_state or any(v.level >= FORCING_LEVEL for v in found):
            self._last_state = state
            return self.tick(state, t_run, found, fresh)
        cmd = self._buffer(state.n)
        if self.stats.ticks == 0:  # nothing decided yet: the only safe repeat is damping
            self.safety.damp_into(state, cmd)
        self.last_info = NO_STEP_INFO
        self.bridge.write(cmd)
        return cmd, 0

    def _record(self, state: RobotState, cmd: JointCommand, level: int, t_run: float, late: float,
                compute: float) -> None:
        """Log the tick (off the hot path: the log only copies into its ring) and keep the summary arrays."""
        st = self.stats
        info = self.last_info
        ran = info.policy_ran and info.obs is not None and info.action is not None
        gt = self.bridge.ground_truth()
        if self.log is not None:
            if ran:
                self.log.append(state, cmd, int(self.machine.mode), lateness_s=late, compute_s=compute,
                                overrun=late > self.tick_dt, safety_level=level, obs=info.obs, action=info.action,
                                base=gt, recurrent=info.recurrent)
            else:
                self.log.append(state, cmd, int(self.machine.mode), lateness_s=late, compute_s=compute,
                                overrun=late > self.tick_dt, safety_level=level, base=gt)
        if info.event is not None:
            self._event(state.t, *info.event)
        if self.machine.transitions:
            self._drain_transitions()
        i = st.ticks
        st.t_sched[i] = t_run
        st.lateness_s[i] = late
        st.compute_s[i] = compute
        st.policy_tick[i] = ran
        st.mode[i] = int(self.machine.mode)
        if gt is not None:
            np.concatenate((gt.pos_w, gt.quat_wxyz, gt.lin_vel_b), out=st.pose[i], casting="same_kind")
        else:
            st.pose[i, 3:7] = state.quat_wxyz
        st.ticks = i + 1

    def _run_monitors(self, t: float) -> None:
        for mon in self.monitors:
            alert = mon(t)
            if alert is not None:
                self.alerts.append(alert)
                self._event(t, "alert", alert)

    def stop_with_damping(self, reason: str, ticks: int = 25) -> None:
        """Send damping for ``ticks`` ticks on the schedule (the stop path); never raises."""
        try:
            self.machine.force(Mode.DAMP, reason)
            self._event(self._last_state.t if self._last_state else 0.0, "safety",
                        {"level": "DAMP", "code": "stop", "message": reason, "joints": [], "values": {}})
            clock = self.bridge.clock
            t = clock.now()
            cmd = None
            for i in range(ticks):
                try:
                    state = self.bridge.read() or self._last_state
                except Exception:
                    state = self._last_state
                if state is not None:
                    self._last_state = state
                    cmd = self._buffer(state.n)
                    self.safety.damp_into(state, cmd)
                if cmd is not None:
                    self.bridge.write(cmd)
                clock.wait_until(t + (i + 1) * self.tick_dt)
        except Exception as e:  # the bridge itself is gone: nothing more can be sent
            sys.stderr.write(f"gvhc: stop path could not send damping: {type(e).__name__}: {e}\n")

    def _print_status(self, state: RobotState, st: LoopStats, k: int) -> None:
        i = max(st.ticks - 1, 0)
        z = st.base_z[i]
        sys.stderr.write(
            f"\rt={state.t:7.2f}s  mode={Mode(int(st.mode[i])).name:<7} base_z={z:5.3f}m  "
            f"v_fwd={st.fwd_speed[i]:+5.2f}m/s  overruns={st.overruns}  safety={self._tracker.onsets}   "
        )
        sys.stderr.flush()

    # -- summary ---------------------------------------------------------------------------------------
    def summary(self, *, startup_s: float | None = None) -> dict:
        st = self.stats
        n = st.ticks
        run = st.mode[:n] == int(Mode.RUN)
        comp = st.compute_s[:n]
        pol = st.policy_tick[:n]
        z = st.base_z[:n]
        has_gt = bool(np.isfinite(z).any())
        # a fall counts while the robot was driven (STAND, RUN) or after safety forced damping; a robot that
        # sinks in the DAMP the operator asked for has not fallen
        judged = (st.mode[:n] == int(Mode.STAND)) | run
        if self._forced_at_tick is not None:
            judged[self._forced_at_tick:] = True
        fell = bool(np.any(st.tilt[:n][judged] > self.fall_tilt_rad))  # NaN (no orientation) is no fall
        if has_gt:
            fell = fell or bool(np.any(z[judged] < self.fall_height_m))
        speed = st.fwd_speed[:n][run]
        exit_reason, ok = self.outcome(fell)
        # wall time spent in RUN, skipped ticks included (each tick lasts until the next one ran)
        run_time = float(np.sum(np.diff(np.append(st.t_sched[:n], st.t_sched[n - 1] + self.tick_dt))[run])) \
            if n else 0.0
        return {
            "duration_s": (n + st.skipped) * self.tick_dt,
            "ticks": int(n),
            "tick_dt_s": self.tick_dt,
            "overruns": int(st.overruns),
            "skipped_ticks": int(st.skipped),
            "max_skipped_in_one_overrun": int(st.max_skip),
            "page_faults_in_loop": int(st.page_faults),
            "fell": fell,
            "min_base_height_m": float(np.nanmin(z)) if has_gt else None,
            "mean_forward_speed_mps": float(np.mean(speed)) if has_gt and speed.size else None,
            "run_time_s": run_time,
            "final_mode": Mode(int(st.mode[n - 1])).name if n else None,
            "exit_reason": exit_reason,
            "ok": ok,
            "safety_forced": self.safety_forced,
            "alerts": len(self.alerts),
            "state_stream": {**self.safety.counters(),
                             "bad_crc": self._last_state.bad_crc if self._last_state is not None else None},
            # the peer's rate as this loop saw it (one per tick at most), and the policy's in RUN
            "state_rate_hz": st.fresh / st.wall_s if st.wall_s > 0 else None,
            "policy_rate_hz_in_run": float(np.sum(pol & run)) / run_time if run_time > 0 else None,
            "safety_events": int(self._tracker.onsets),
            "safety_ticks_by_code": dict(self._tracker.ticks_by_code),
            "tick_compute_us_p50": _pct_us(comp, 50),
            "tick_compute_us_p99": _pct_us(comp, 99),
            "policy_tick_compute_us_p50": _pct_us(comp[pol], 50),
            "policy_tick_compute_us_p99": _pct_us(comp[pol], 99),
            "nonpolicy_tick_compute_us_p50": _pct_us(comp[~pol], 50),
            "nonpolicy_tick_compute_us_p99": _pct_us(comp[~pol], 99),
            "lateness_us_p50": _pct_us(st.lateness_s[:n], 50),
            "lateness_us_p99": _pct_us(st.lateness_s[:n], 99),
            "lateness_us_max": _pct_us(st.lateness_s[:n], 100),
            "startup_s": startup_s,
            "wall_s": st.wall_s,
            "real_time_factor": (n + st.skipped) * self.tick_dt / st.wall_s if st.wall_s > 0 else None,
        }

    def outcome(self, fell: bool) -> tuple[str, bool]:
        """(exit_reason, ok): the robot was lost, fell, or was forced to damping by safety (not ok), or
        the run ended as asked: its duration, or the operator stopped it (ok)."""
        if self.lost is not None:
            return f"lost the robot: {self.lost}", False
        if fell:
            return "fell" + (f" after {self.safety_forced}" if self.safety_forced else ""), False
        if self.safety_forced is not None:
            return self.safety_forced, False
        if self.exit_reason.startswith("loop stopped by"):  # a bridge or log failure ended it early
            return self.exit_reason, False
        return self.exit_reason, True
