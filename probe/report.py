"""What the probe writes: probe.json (every check and fit), probe.html (measured vs simulated, inline SVG, no
dependency), and the robot-config delta (extends the probed config; joint_overrides and command_delay_s)."""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

from gvhc.probe.analysis import Fits, GroupRun
from gvhc.probe.checks import ImuCheck, WiringCheck
from gvhc.probe.controllers import Recording
from gvhc.robot.config import RobotConfig

MAX_FIT_RMS_FRACTION = 0.25  # a joint's dynamics go into the delta when the fit leaves less than this of its torque


def wiring_lines(robot: RobotConfig, w: WiringCheck) -> list[str]:
    names = robot.joint_names
    out = [f"SWAP: {names[a]} (slot {a}) and {names[b]} (slot {b}): each one's command moves the other's joint"
           for a, b in w.swaps]
    out += [f"ORDER: {names[a]} (slot {a}) moves {names[b]}'s joint" for a, b in w.moved]
    out += [f"SIGN: {names[s]} (slot {s}) moves the other way from its command" for s in w.flipped]
    out += [f"UNCLEAR: {names[s]} (slot {s}): its response matches no joint of the model" for s in w.unclear]
    return out


def checks_dict(robot: RobotConfig, imu: ImuCheck, w: WiringCheck) -> dict:
    names = robot.joint_names
    return {
        "imu": {"ok": imu.ok, "acc_norm": imu.acc_norm, "tilt_vs_attitude_deg": imu.tilt_vs_attitude_deg,
                "tilt_vs_model_deg": imu.tilt_vs_model_deg, "line": imu.line},
        "wiring": {"ok": w.ok, "swaps": [[names[a], names[b]] for a, b in w.swaps],
                   "moved": [[names[a], names[b]] for a, b in w.moved],
                   "flipped": [names[s] for s in w.flipped], "unclear": [names[s] for s in w.unclear],
                   "lines": wiring_lines(robot, w),
                   "slots": [{"joint": names[f.slot], "moves": None if f.moves is None else names[f.moves],
                              "sign": f.sign, "similarity": round(f.similarity, 4)} for f in w.findings]},
    }


def torque_scale(rec: Recording, a: int, b: int, slot: int) -> float:
    return float(np.sqrt(np.mean(rec.tau[a:b, slot] ** 2))) or 1.0


def fits_dict(robot: RobotConfig, fits: Fits, groups: list[GroupRun]) -> dict:
    joints = {}
    rec_of = {j.name: g.rec for g in groups for j in g.fits.joints}
    for j in fits.joints:
        a, b = j.segment
        scale = torque_scale(rec_of[j.name], a, b, j.slot)
        joints[j.name] = {
            "delay_ticks": j.delay.shift_ticks, "sim_delay_ticks": j.sim_delay.shift_ticks,
            "delay_s": (j.delay.shift_ticks - j.sim_delay.shift_ticks) * fits.tick_dt,
            "kp_scale": j.tracking.kp_scale, "kd_scale": j.tracking.kd_scale, "tracking_rms_nm": j.tracking.rms,
            "armature": j.dynamics.armature, "coulomb_friction": j.dynamics.coulomb,
            "viscous_friction": j.dynamics.viscous, "dynamics_rms_nm": j.dynamics.rms,
            "dynamics_samples": j.dynamics.samples, "torque_rms_nm": scale,
            "usable": j.dynamics.rms < MAX_FIT_RMS_FRACTION * scale,
            "nominal": {"armature": float(robot.armature[j.slot]),
                        "coulomb_friction": float(robot.coulomb_friction[j.slot]),
                        "viscous_friction": float(robot.viscous_friction[j.slot])},
            "method_on_model": {"armature": j.sim_dynamics.armature, "coulomb_friction": j.sim_dynamics.coulomb,
                                "viscous_friction": j.sim_dynamics.viscous},
        }
    return {"command_delay_s": fits.command_delay_s, "delay_ticks_beyond_model": fits.delay_ticks,
            "tick_dt": fits.tick_dt, "groups": [g.name for g in groups], "joints": joints}


def tracking_errors(groups: list[GroupRun]) -> dict[str, dict[str, float]]:
    """joint -> {"nominal", "probed": rms of the simulated q - the measured q over its segment [rad]}."""
    out = {}
    for g in groups:
        sims = {"nominal": g.sim} | ({"probed": g.probed} if g.probed is not None else {})
        for j in g.fits.joints:
            a, b = j.segment
            out[j.name] = {k: float(np.sqrt(np.mean((s.q[a:b, j.slot] - g.rec.q[a:b, j.slot]) ** 2)))
                           for k, s in sims.items()}
    return out


def config_delta(robot: RobotConfig, robot_ref: str, fits: Fits, fd: dict, name: str) -> str:
    """The YAML delta: extends the probed config, overrides what was measured of the usable joints."""
    lines = [f"# gvhc probe of {robot.name}: measured actuator dynamics and command delay (probe.json has the fits)",
             f"extends: {robot_ref}", f"name: {name}", f"command_delay_s: {fits.command_delay_s:.4f}"]
    usable = [(k, v) for k, v in fd["joints"].items() if v["usable"]]
    if usable:
        lines.append("joint_overrides:")
    for k, v in usable:
        lines.append(f"  {k}: {{armature: {v['armature']:.5f}, coulomb_friction: {v['coulomb_friction']:.4f}, "
                     f"viscous_friction: {v['viscous_friction']:.4f}}}")
    return "\n".join(lines) + "\n"


def _svg(series: list[tuple[str, str, np.ndarray]], t: np.ndarray, title: str, w: int = 640, h: int = 180) -> str:
    ys = np.concatenate([s[2] for s in series])
    lo, hi = float(np.min(ys)), float(np.max(ys))
    hi = hi if hi > lo else lo + 1.0
    t0, t1 = float(t[0]), float(t[-1]) if t[-1] > t[0] else float(t[0]) + 1.0
    step = max(1, t.shape[0] // 600)

    def pts(y: np.ndarray) -> str:
        xs = (t[::step] - t0) / (t1 - t0) * (w - 60) + 50
        yy = h - 20 - (y[::step] - lo) / (hi - lo) * (h - 40)
        return " ".join(f"{x:.1f},{v:.1f}" for x, v in zip(xs, yy))

    lines = "".join(f'<polyline fill="none" stroke="{c}" stroke-width="1.2" points="{pts(y)}"/>' for _, c, y in series)
    legend = " ".join(f'<tspan fill="{c}">{html.escape(n)}</tspan>' for n, c, _ in series)
    return (f'<svg width="{w}" height="{h}" xmlns="http://www.w3.org/2000/svg" style="background:#fafafa">'
            f'<text x="50" y="14" font-size="12">{html.escape(title)}: {legend}</text>'
            f'<text x="2" y="24" font-size="10">{hi:.3g}</text><text x="2" y="{h - 20}" font-size="10">{lo:.3g}</text>'
            f'<text x="{w - 60}" y="{h - 4}" font-size="10">{t1 - t0:.1f} s</text>{lines}</svg>')


def html_page(robot: RobotConfig, checks: dict, fd: dict, groups: list[GroupRun]) -> str:
    rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{v['delay_s'] * 1e3:.1f}</td><td>{v['kp_scale']:.3f}</td>"
                   f"<td>{v['kd_scale']:.3f}</td><td>{v['armature']:.5f} ({v['nominal']['armature']:.5f})</td>"
                   f"<td>{v['coulomb_friction']:.3f}</td><td>{v['viscous_friction']:.3f}</td>"
                   f"<td>{v['dynamics_rms_nm']:.3f}</td></tr>" for k, v in fd["joints"].items())
    plots = []
    for g, j in ((g, j) for g in groups for j in g.fits.joints):
        rec, sim, probed = g.rec, g.sim, g.probed
        a, b = j.segment
        t = rec.t[a:b]
        s = j.slot
        extra = [] if probed is None else [("probed model", "#0a0", probed.q[a:b, s])]
        extra_tau = [] if probed is None else [("probed model", "#0a0", probed.tau[a:b, s])]
        plots.append(f"<h3>{html.escape(j.name)}</h3>" + _svg(
            [("target", "#999", rec.cmd[a:b, 0, s]), ("measured", "#c00", rec.q[a:b, s]),
             ("nominal model", "#06c", sim.q[a:b, s]), *extra], t, "q [rad]") + _svg(
            [("measured", "#c00", rec.tau[a:b, s]), ("nominal model", "#06c", sim.tau[a:b, s]), *extra_tau], t,
            "torque [N m]"))
    wiring = "".join(f"<li>{html.escape(x)}</li>" for x in checks["wiring"]["lines"]) or "<li>every joint moves as commanded</li>"
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>gvhc probe: {html.escape(robot.name)}</title>"
            f"<style>body{{font-family:sans-serif}}td,th{{padding:2px 8px;text-align:right}}</style></head><body>"
            f"<h1>gvhc probe: {html.escape(robot.name)}</h1><h2>Checks</h2><p>{html.escape(checks['imu']['line'])}</p>"
            f"<ul>{wiring}</ul><h2>Fits</h2><p>command delay beyond the simulator's: "
            f"{fd['command_delay_s'] * 1e3:.1f} ms</p><table><tr><th>joint</th><th>delay ms</th><th>kp scale</th>"
            f"<th>kd scale</th><th>armature (nominal)</th><th>Coulomb N m</th><th>viscous N m s</th><th>rms N m</th>"
            f"</tr>{rows}</table><h2>Measured vs simulated (same commands, same start; the probed model: the delta below replayed)</h2>"
            f"{''.join(plots)}</body></html>")


def write_json(path: Path, data: dict) -> None:
    path.write_text(json.dumps(data, indent=2, default=float) + "\n")
