"""gvhc probe end to end: checks session, its replay and the checks; fit session, its replay and the fits;
probe.json, probe.html and the robot-config delta."""

from __future__ import annotations

import dataclasses
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from gvhc.deploy.wiring import RunOptions
from gvhc.probe.analysis import GroupRun, merged, run_checks, run_fits
from gvhc.probe.controllers import ExciteController, HangingStand, PulseController, save_recordings
from gvhc.probe.inverse import BASE_MODELS
from gvhc.probe.excitation import excite_plan, fit_groups, pulse_plan, select_joints
from gvhc.probe.replay import replay
from gvhc.probe.report import checks_dict, config_delta, fits_dict, html_page, tracking_errors, wiring_lines, \
    write_json  # fmt: skip
from gvhc.probe.session import SessionResult, run_session
from gvhc.robot.config import CONFIG_ROOT, RobotConfig, load_robot_config, resolve_robot_path
from gvhc.runtime.errors import ConfigError
from gvhc.runtime.records import Mode

STAND_S = 3.0  # the stand controller's move to the stand pose before the excitation (at least 2 s)


@dataclass(frozen=True, slots=True)
class ProbeOptions:
    run: RunOptions  # robot, bridge, wire (armed)
    out: Path
    joints: str = "all"
    config_out: Path | None = None  # default configs/robots/<name>_probed.yaml
    gain_fraction: float = 0.5
    amplitude_rad: float = 0.15
    stop_on_wiring_fault: bool = False
    base_model: str = "held"  # probe.inverse.BaseModel: how the gantry holds the pelvis
    realtime: object | None = None  # RealtimeOptions, or None


def _say(line: str) -> None:
    print(f"gvhc probe: {line}", file=sys.stderr, flush=True)


def _aborted(out: Path, data: dict, s: SessionResult, what: str) -> int:
    data["aborted"] = {"session": what, "reason": s.aborted or s.exit_reason}
    write_json(out / "probe.json", data)
    _say(f"stopped in the {what} session: {data['aborted']['reason']}; nothing fitted (probe.json says why)")
    return 1


def _session(o: ProbeOptions, mode: Mode, controller, schedule: str, duration_s: float, rewire, what: str,
             also: dict | None = None) -> SessionResult:
    """One session; a recording with a stall or a timing verdict that ended it is reported as the reason the
    probe stops (both are this computer's, not the robot's: it was damped or timed out to zero torque), never
    repeated."""
    s = run_session(o.run, mode, controller, schedule, duration_s, rewire=rewire, also=also, realtime=o.realtime)
    if not s.aborted:
        why = s.gap_problem()
        if why is not None:
            return SessionResult(s.recording, why, s.exit_reason, s.start_t)
    return s


def _validated(o: ProbeOptions) -> tuple[RobotConfig, tuple[int, ...], Path]:
    """Every option checked before anything moves: (robot, slots to fit, the delta's path)."""
    if o.run.bridge not in ("dds", "zenoh"):
        raise ConfigError(f"gvhc probe --bridge {o.run.bridge}: the probe measures a robot behind the wire (dds, zenoh)")
    if o.run.wire is None or not o.run.wire.arm:
        raise ConfigError("gvhc probe: commanding the robot needs an explicit --arm (and the robot hanging)")
    if not o.out.parent.is_dir():
        raise ConfigError(f"--out {o.out}: its folder {o.out.parent} does not exist")
    if o.base_model not in BASE_MODELS:
        raise ConfigError(f"--base-model {o.base_model!r}: expected one of {', '.join(BASE_MODELS)}")
    robot = load_robot_config(o.run.robot)
    slots = select_joints(robot, o.joints)
    for _, group in fit_groups(robot, slots):
        excite_plan(robot, group, gain_fraction=o.gain_fraction, amp_rad=o.amplitude_rad)
    config_out = o.config_out or CONFIG_ROOT / "robots" / f"{robot.name}_probed.yaml"
    if not config_out.parent.is_dir():
        raise ConfigError(f"--config-out {config_out}: its folder {config_out.parent} does not exist")
    return robot, slots, config_out


def _checks(o: ProbeOptions, robot: RobotConfig, data: dict) -> tuple[int | None, tuple | None]:
    """The checks session and its findings: (exit status if the probe must stop, the rewiring for the fits)."""
    pulses = pulse_plan(robot)
    _say(f"checks: torque pulses of {pulses.tau.max():.1f} N m at most on {len(pulses.slots)} joints at damping "
         f"({pulses.duration_s:.1f} s)")
    s1 = _session(o, Mode.STAND, lambda p: PulseController(pulses, robot.q_soft_lower, robot.q_soft_upper),
                  "stand@0", pulses.duration_s + 0.4, None, "checks")
    if s1.aborted or s1.start_t is None:
        return _aborted(o.out, data, s1, "checks"), None
    sim = replay(robot, s1.recording, o.run.tick_dt, base=o.base_model)  # type: ignore[arg-type]
    save_recordings(o.out / "checks.npz", s1.recording, sim, s1.start_t)
    imu, wiring = run_checks(robot, pulses, s1.recording, sim, s1.start_t)
    data["checks"] = checks_dict(robot, imu, wiring)
    _say(imu.line)
    for line in wiring_lines(robot, wiring) or ["wiring: every joint moves as commanded"]:
        _say(line)
    if wiring.unclear or wiring.moved or (not wiring.ok and o.stop_on_wiring_fault):
        data["aborted"] = {"session": "checks", "reason": "wiring faults: " + "; ".join(wiring_lines(robot, wiring))}
        write_json(o.out / "probe.json", data)
        _say("stopped before any fit: fix the wiring (or the joint map) first")
        return 1, None
    if wiring.ok:
        return None, None
    _say("the fits below run with those faults undone in the probe's own commands")
    return None, wiring.correction(robot.n)


def _fit_group(o: ProbeOptions, robot: RobotConfig, name: str, group: tuple[int, ...], rewire: tuple | None
               ) -> SessionResult | GroupRun:
    """One group's fit session, its replay and its fits (or the session, when it was aborted)."""
    excite = excite_plan(robot, group, gain_fraction=o.gain_fraction, amp_rad=o.amplitude_rad)
    _say(f"fits, {name}: {len(group)} joints, steps and a chirp of up to {excite.amp[list(group)].max():.2f} rad "
         f"at {o.gain_fraction:g} x the stand kp ({excite.duration_s:.1f} s after a {STAND_S:g} s stand)")
    s = _session(o, Mode.RUN, lambda p: ExciteController(excite), f"stand@0,run@{STAND_S}",
                 STAND_S + excite.duration_s + 0.3, rewire, f"{name} fit",
                 {Mode.STAND: lambda p: HangingStand(p.robot, o.run.tick_dt)})
    if s.aborted or s.start_t is None:
        return s
    sim = replay(robot, s.recording, o.run.tick_dt, base=o.base_model)  # type: ignore[arg-type]
    save_recordings(o.out / f"fit_{name}.npz", s.recording, sim, s.start_t)
    fits = run_fits(robot, excite, s.recording, sim, s.start_t, o.run.tick_dt, o.base_model)  # type: ignore[arg-type]
    return GroupRun(name, fits, s.recording, sim)


def _outputs(o: ProbeOptions, robot: RobotConfig, groups: list[GroupRun], config_out: Path, data: dict) -> None:
    """The delta, the probed model's replays beside the nominal one, probe.json and probe.html."""
    tick = o.run.tick_dt
    fits = merged(groups, tick)
    fd = data["fits"] = fits_dict(robot, fits, groups)
    path = resolve_robot_path(o.run.robot)
    ref = robot.name if path.parent == CONFIG_ROOT / "robots" else str(path.resolve())
    config_out.write_text(config_delta(robot, ref, fits, fd, config_out.stem))
    data["config_delta"] = str(config_out)
    probed_robot = load_robot_config(config_out)  # does the delta close the gap? each group replayed with it
    groups = [dataclasses.replace(g, probed=replay(probed_robot, g.rec, tick, with_delay=True,
                                                  base=o.base_model))  # type: ignore[arg-type]
              for g in groups]
    errors = data["q_error_rms_rad"] = tracking_errors(groups)
    write_json(o.out / "probe.json", data)
    (o.out / "probe.html").write_text(html_page(robot, data["checks"], fd, groups))
    nominal, probed = (max(e[k] for e in errors.values()) for k in ("nominal", "probed"))
    _say(f"command delay beyond the simulator's {fits.command_delay_s * 1e3:.1f} ms; the simulated q follows the "
         f"measured within {nominal * 1e3:.1f} mrad rms with the nominal model, {probed * 1e3:.1f} mrad with the "
         f"probed one (worst joint)")
    _say(f"{o.out}/probe.json, {o.out}/probe.html; robot config delta {config_out}")


def run_probe(o: ProbeOptions) -> int:
    """0: probed, outputs written; 1: stopped (a verdict, a wiring fault it cannot undo), probe.json says why."""
    robot, slots, config_out = _validated(o)
    o.out.mkdir(exist_ok=True)
    data: dict = {"robot": robot.name, "base_model": o.base_model, "joints": [robot.joint_names[i] for i in slots],
                  "tick_dt": o.run.tick_dt, "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    stop, rewire = _checks(o, robot, data)
    if stop is not None:
        return stop
    groups = []
    for name, group in fit_groups(robot, slots):
        g = _fit_group(o, robot, name, group, rewire)
        if isinstance(g, SessionResult):
            return _aborted(o.out, data, g, f"{name} fit")
        groups.append(g)
    _outputs(o, robot, groups, config_out, data)
    return 0
