"""``gvhc report LOG.mcap --out report.html``: one self-contained HTML page about a run.

The run summary first, then the plots (PNGs embedded as base64: the page needs no network and no
files beside it) and the table of every safety verdict with its reason. A Foxglove layout for the same
log is written beside it. Sections that a log cannot fill (no policy, no ground truth) say why.
"""

from __future__ import annotations

import base64
import html
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gvhc.runtime.log_reader import LogData, read_log
from gvhc.runtime.records import Mode
from gvhc.replay import plots
from gvhc.replay.foxglove_layout import layout_json
from gvhc.replay.run_meta import RunMeta, run_meta
from gvhc.runtime.spatial import tilt

_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",sans-serif;margin:24px;color:#222;max-width:1500px}
h1{font-size:22px;margin:0 0 4px}h3{font-size:14px;margin:14px 0 4px}
h2{font-size:17px;margin:28px 0 6px;border-bottom:1px solid #ddd;padding-bottom:3px}
.sub{color:#666;font-size:13px;margin-bottom:12px}
table{border-collapse:collapse;font-size:13px}
td,th{border:1px solid #ddd;padding:3px 8px;text-align:left;vertical-align:top}
th{background:#f3f3f3}.kv td:first-child{color:#555;white-space:nowrap}
.bad{color:#b00020;font-weight:600}.ok{color:#1b7f3b;font-weight:600}.note{color:#666;font-size:13px}
img{max-width:100%;display:block;margin:6px 0}.summary{display:flex;gap:24px;flex-wrap:wrap}
"""


@dataclass(frozen=True)
class ReportResult:
    html_bytes: int
    images: int
    seconds: float


def _img(png: bytes, alt: str) -> str:
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode()}">'


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if v is None:
        return "-"
    return html.escape(str(v))


def _kv_table(rows: list[tuple[str, object]]) -> str:
    cells = "".join(f"<tr><td>{html.escape(k)}</td><td>{v if isinstance(v, _Html) else _fmt(v)}</td></tr>"
                    for k, v in rows)
    return f'<table class="kv">{cells}</table>'


class _Html(str):
    """Text that is already HTML."""


def pair_verdicts(events: list[dict], t0: float, t_end: float) -> list[dict]:
    """Each safety verdict onset with its clear: {t0, t1, code, level, message, joints, ticks} (times
    since the first tick; t1 = end of the log if it never cleared)."""
    out: list[dict] = []
    open_by_code: dict[str, dict] = {}
    for e in events:
        kind, d = e.get("kind"), e.get("data") or {}
        t = e.get("t")
        t = float(t) - t0 if isinstance(t, (int, float)) else float("nan")
        if kind == "safety":
            v = {"t0": t, "t1": t_end, "code": str(d.get("code", "?")), "level": str(d.get("level", "?")),
                 "message": str(d.get("message", "")), "joints": d.get("joints") or [], "ticks": None,
                 "cleared": False}
            out.append(v)
            open_by_code[v["code"]] = v
        elif kind == "safety_cleared":
            v = open_by_code.pop(str(d.get("code", "?")), None)
            if v is not None:
                v["t1"], v["ticks"], v["cleared"] = t, d.get("ticks"), True
    return out


def _summary_section(log: LogData, meta: RunMeta, path: Path, t_end: float) -> str:
    s = log.summary or {}
    o = meta.options
    fell = s.get("fell")
    status = _Html('<span class="bad">TRUNCATED</span>: the writer was killed; everything up to its last complete '
                   'chunk is here') if log.truncated else _Html('<span class="ok">complete</span>')
    overruns = s.get("overruns", int(log.timing["overrun"].sum()))
    left = [
        ("log", f"{path.name} ({path.stat().st_size / 1e6:.2f} MB)"), ("status", status),
        ("robot", meta.robot.name if meta.robot else None), ("bridge", meta.bridge),
        ("policy", meta.policy_cfg.name if meta.policy_cfg else "none"),
        ("policy file", meta.policy_file.get("path") or o.get("policy")),
        ("duration", f"{t_end:.3f} s"), ("ticks", len(log.state["tick"])),
        ("tick rate", f"{1.0 / meta.tick_dt:.0f} Hz" + (" (lockstep simulation)" if o.get("lockstep") else "")),
        ("schedule / operator", f"{o.get('schedule')} / {o.get('operator')}" if o else None),
    ]
    right = [
        ("fell", _Html(f'<span class="{"bad" if fell else "ok"}">{"yes" if fell else "no"}</span>')
         if fell is not None else None),
        ("final mode", s.get("final_mode")
         or (Mode(int(log.mode["mode"][-1])).name if len(log.mode["mode"]) else None)),
        ("exit reason", s.get("exit_reason")), ("min base height [m]", s.get("min_base_height_m")),
        ("mean forward speed in RUN [m/s]", s.get("mean_forward_speed_mps")),
        ("safety verdicts (onsets)", sum(1 for e in log.events if e.get("kind") == "safety")),
        ("overruns / skipped ticks", f"{overruns} / {s.get('skipped_ticks', '-')}"),
        ("tick compute p50 / p99 [us]", f"{_fmt(s.get('tick_compute_us_p50'))} / {_fmt(s.get('tick_compute_us_p99'))}"),
        ("lateness p99 / max [us]", f"{_fmt(s.get('lateness_us_p99'))} / {_fmt(s.get('lateness_us_max'))}"),
        ("start-up [s], peak memory [MB]", f"{_fmt(s.get('startup_s'))}, {_fmt(s.get('rss_peak_mb'))}"),
    ]
    note = "" if log.summary else ('<p class="note">The run did not close the log: no run summary; figures here '
                                   "come from the ticks.</p>")
    return f'<div class="summary">{_kv_table(left)}{_kv_table(right)}</div>{note}'


def _verdict_table(verdicts: list[dict]) -> str:
    if not verdicts:
        return '<p class="note">No safety verdict in this run.</p>'
    def row(v: dict) -> str:
        cleared = f"{v['t1']:.3f}" if v["cleared"] else "held to the end"
        cells = (f"{v['t0']:.3f}", cleared, _fmt(v["ticks"]), html.escape(v["level"]), html.escape(v["code"]),
                 html.escape(v["message"]), html.escape(", ".join(map(str, v["joints"]))))
        return "<tr>" + "".join(f"<td>{c}</td>" for c in cells) + "</tr>"

    rows = "".join(row(v) for v in verdicts)
    return ("<table><tr><th>onset [s]</th><th>cleared [s]</th><th>ticks</th><th>level</th><th>code</th>"
            f"<th>reason</th><th>joints</th></tr>{rows}</table>")


def _mode_changes(log: LogData, t0: float) -> str:
    rows = [e for e in log.events if e.get("kind") in ("mode", "message", "alert")]
    if not rows:
        return '<p class="note">None.</p>'
    body = "".join(
        f"<tr><td>{(float(e['t']) - t0) if isinstance(e.get('t'), (int, float)) else float('nan'):.3f}</td>"
        f"<td>{html.escape(str(e['kind']))}</td><td>{html.escape(_describe(e))}</td></tr>" for e in rows)
    return f"<table><tr><th>t [s]</th><th>kind</th><th>what</th></tr>{body}</table>"


def _describe(e: dict) -> str:
    d = e.get("data") or {}
    if e.get("kind") == "mode":
        return f"{d.get('from')} -> {d.get('to')}: {d.get('reason')}"
    return str(d.get("text") or d.get("message") or json.dumps(d))[:300]


def build_report(log: LogData, meta: RunMeta, path: Path) -> tuple[str, int]:
    """(HTML text, number of embedded images)."""
    s, c = log.state, log.command
    n = min(len(s["t"]), len(c["t"]))
    t_abs0 = float(s["t"][0]) if n else 0.0
    t = s["t"][:n] - t_abs0
    t_end = float(t[-1]) if n else 0.0
    robot = meta.robot
    names = list(robot.joint_names) if robot else [f"motor {i}" for i in range(s["q"].shape[1])]
    parts = [f"<h1>GVHC run report</h1><div class='sub'>{html.escape(str(path))} - made "
             f"{time.strftime('%Y-%m-%d %H:%M:%S')} by gvhc report</div>",
             "<h2>Run summary</h2>", _summary_section(log, meta, path, t_end)]
    images = 0

    def add(title: str, png: bytes | None, note: str = "") -> None:
        nonlocal images
        parts.append(f"<h2>{html.escape(title)}</h2>")
        if note:
            parts.append(f'<p class="note">{html.escape(note)}</p>')
        if png is not None:
            parts.append(_img(png, title))
            images += 1

    if n == 0:
        parts.append('<p class="bad">The log holds no ticks.</p>')
        return _page(parts), images
    q, dq = s["q"][:n], s["dq"][:n]
    kp, kd = c["kp"][:n], c["kd"][:n]
    q_cmd = np.where(kp > 0, c["q"][:n], np.nan)  # a target without a position gain is not a target
    lower = robot.q_lower if robot else np.full(len(names), np.nan)
    upper = robot.q_upper if robot else np.full(len(names), np.nan)
    add("Joint positions: commanded vs measured", plots.joint_positions(t, q, q_cmd, names, lower, upper),
        "Measured q (solid) and the commanded target (dashed, drawn where the command had a position gain); "
        "dotted: the joint limits.")
    if robot is not None:
        limit = robot.effort_limit
        tau = s["tau_est"][:n]
        demand = kp * (c["q"][:n] - q) + kd * (c["dq"][:n] - dq) + c["tau"][:n]
        add("Torques against their limits", plots.torques(t, tau, demand, limit, names),
            "Motor torque as the bridge reports it (simulator: the applied torque; robot: the motor's estimate) "
            "and the PD law's demand kp (q* - q) + kd (dq* - dq) + tau_ff; dashed: the effort limit.")
        peak_m = np.nanmax(np.abs(tau), axis=0) / limit
        peak_d = np.nanmax(np.abs(demand), axis=0) / limit
        add("Peak torque per joint", plots.torque_usage(peak_m, peak_d, names))
    _tracking(log, meta, t_abs0, n, names, add, parts)
    _base(log, meta, t_abs0, n, t, add)
    verdicts = pair_verdicts(log.events, t_abs0, t_end)
    add("Mode timeline and safety verdicts", plots.mode_timeline(t, log.mode["mode"][:n], verdicts, t_end),
        "Top row: the mode over time. Below: one row per safety reason, a mark from each verdict's onset to "
        "its clearing, coloured by level.")
    parts.append("<h3>Safety verdicts</h3>" + _verdict_table(verdicts))
    parts.append("<h3>Mode changes and messages</h3>" + _mode_changes(log, t_abs0))
    tm = log.timing
    period_us = meta.tick_dt * 1e6
    add("Tick timing", plots.tick_timing(tm["compute_s"][:n] * 1e6, tm["lateness_s"][:n] * 1e6, period_us, t,
                                         tm["overrun"][:n].astype(bool)),
        f"{int(tm['overrun'][:n].sum())} overruns (a tick started more than one period late) in {n} ticks.")
    return _page(parts), images


def _tracking(log: LogData, meta: RunMeta, t_abs0: float, n: int, names: list[str], add, parts: list[str]) -> None:
    """Velocity-command tracking and joint-target tracking of the policy, when the log has a policy."""
    cfg = meta.policy_cfg
    pol = log.policy
    if cfg is None or not len(pol["tick"]):
        add("Tracking error", None, "No policy ran in this run: nothing to track.")
        return
    parts.append('<p class="note">This log holds no reference motion (the runtime logs none yet), so tracking '
                 "is shown against what the policy was asked and what it asked for: the velocity command in its "
                 "observation, and its joint targets.</p>")
    vc = meta.obs_slice("velocity_command")
    term = next((o for o in cfg.observations if o.name == "velocity_command"), None)
    if vc is not None and term is not None:
        sl, dim = vc
        scale = np.broadcast_to(np.asarray(term.scale, dtype=np.float64), (dim,))
        cmd_p = pol["obs"][:, sl] / np.where(scale == 0, 1.0, scale)
        # each tick holds the command of the last policy step before it
        at = np.searchsorted(pol["tick"], log.state["tick"][:n], side="right") - 1
        ok = at >= 0
        cmd = np.full((n, 3), np.nan)
        cmd[ok] = cmd_p[at[ok]]
        measured = np.full((n, 3), np.nan)
        gt = log.ground_truth
        if len(gt["tick"]) >= n:
            measured[:, :2] = gt["lin_vel_b"][:n, :2]
        measured[:, 2] = log.state["gyro"][:n, 2]
        run = log.mode["mode"][:n] == int(Mode.RUN)
        cmd[~run] = np.nan
        err = np.abs(cmd - measured)
        note = ("vx, vy from the simulator's ground truth (pelvis frame), wz from the gyro. Mean |error| in RUN: "
                + ", ".join(f"{k} {np.nanmean(err[run, i]):.3f}" for i, k in enumerate(("vx", "vy", "wz")))
                + " (m/s, m/s, rad/s)." if run.any() else "")
        add("Tracking: velocity command vs measured", plots.velocity_tracking(
            log.state["t"][:n] - t_abs0, cmd, measured, ["vx [m/s]", "vy [m/s]", "wz [rad/s]"]), note)
    robot = meta.robot
    if robot is not None:
        ids = [robot.index_of(j) for j in cfg.joint_names]
        run = log.mode["mode"][:n] == int(Mode.RUN)
        if run.any():
            err = np.abs(log.command["q"][:n][run][:, ids] - log.state["q"][:n][run][:, ids])
            add("Tracking: the policy's joint targets vs measured", plots.joint_tracking(
                log.state["t"][:n][run] - t_abs0, err, [names[i] for i in ids]),
                "|q* - q| of the joints the policy drives, while in RUN.")


def _base(log: LogData, meta: RunMeta, t_abs0: float, n: int, t: np.ndarray, add) -> None:
    gt = log.ground_truth
    has_gt = len(gt["tick"]) >= n and n > 0
    if has_gt:
        height, label, quat = gt["pos_w"][:n, 2], "pelvis z, ground truth [m]", gt["quat_wxyz"][:n]
    else:
        h = log.state["base_height_m"][:n]
        height = h if np.isfinite(h).any() else None
        label, quat = "pelvis height, the robot's estimate [m]", log.state["quat_wxyz"][:n]
    sc = meta.robot.safety if meta.robot else None
    add("Base height and tilt", plots.base_height_tilt(
        t, height, tilt(quat), sc.min_base_height_m if sc else 0.35, sc.max_tilt_rad if sc else 1.0, label),
        "" if height is not None else "The log has no pelvis height (no ground truth, no estimate): tilt only, "
        "from the IMU.")


def _page(parts: list[str]) -> str:
    return ("<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>GVHC run report</title>"
            f"<style>{_CSS}</style></head><body>{''.join(parts)}</body></html>")


def write_report(log_path: str | Path, out: str | Path, layout_path: str | Path | None = None) -> ReportResult:
    """Write the HTML report (and the Foxglove layout, if a path is given)."""
    t0 = time.perf_counter()
    log_path = Path(log_path)
    log = read_log(log_path)
    meta = run_meta(log, log_path)
    text, images = build_report(log, meta, log_path)
    Path(out).write_text(text, encoding="utf-8")
    if layout_path is not None:
        Path(layout_path).write_text(layout_json(log, meta) + "\n", encoding="utf-8")
    return ReportResult(len(text.encode()), images, time.perf_counter() - t0)
