"""The tour's page and table: the summary beside the published figures, the protocol differences, each
run's outcome, and the paths walked (matplotlib, embedded). ``doc`` is what check.json holds."""

from __future__ import annotations

import json
from pathlib import Path

from gvhc.robustness.report import _e, _img, _jsonable, _plt, _png, _table
from gvhc.robustness.tour_published import DIFFERENCES, PUBLISHED_ROWS, SOURCE


def write_tour_report(doc: dict, out: Path) -> tuple[Path, Path]:
    """doc (meta, protocol, summary, runs, published, differences) as check.json, its page as check.html."""
    out.mkdir(parents=True, exist_ok=True)
    jpath, hpath = out / "check.json", out / "check.html"
    jpath.write_text(json.dumps(doc, indent=1, default=_jsonable) + "\n")
    hpath.write_text(render_tour_html(doc))
    return jpath, hpath


def _fmt(x, f: str = "{:.0f}") -> str:
    return "-" if x is None else f.format(x)


def table_rows(doc: dict) -> list[list[str]]:
    """[policy, completed %, pos err cm, yaw err deg, falls, mean survival s]: this run, then the published
    rows (completed as MuJoCo / PhysX there)."""
    s, name = doc["summary"], doc["meta"]["policy_name"]
    rows = [[f"{name} (gvhc, MuJoCo, {s['runs']} runs)", _fmt(s["completion_pct"]), _fmt(s["pos_err_cm"]),
             _fmt(s["yaw_err_deg"]), f"{s['falls']}/{s['runs']}", _fmt(s["mean_survival_s"], "{:.1f}")]]
    for r in PUBLISHED_ROWS:
        rows.append([f"{r.policy} (published)", f"{r.completed_mujoco_pct:.0f} / {r.completed_physx_pct:.0f}",
                     f"{r.pos_err_cm:.0f}", f"{r.yaw_err_deg:.0f}", "", ""])
    return rows


HEAD = ["policy", "completed %", "pos err cm", "yaw err deg", "falls", "mean survival s"]


def text_table(doc: dict) -> str:
    rows = [HEAD] + table_rows(doc)
    w = [max(len(r[i]) for r in rows) for i in range(len(HEAD))]
    line = lambda r: "  ".join(c.ljust(w[i]) if i == 0 else c.rjust(w[i]) for i, c in enumerate(r))  # noqa: E731
    return "\n".join([line(rows[0]), line(["-" * x for x in w])] + [line(r) for r in rows[1:]])


def plot_paths(doc: dict, k: int = 4) -> str | None:
    """The first k runs: the path walked, each waypoint (an arrow at its heading), the fall marked."""
    import math

    runs = doc["runs"][:k]
    if not runs:
        return None
    plt = _plt()
    fig, axes = plt.subplots(1, len(runs), figsize=(3.6 * len(runs), 3.6), squeeze=False)
    for ax, r in zip(axes[0], runs):
        tr = r["trace"]
        if tr:
            ax.plot([p[1] for p in tr], [p[2] for p in tr], lw=1.2, color="tab:blue")
        for i, (xy, yaw) in enumerate(r["goals_w"]):
            ax.annotate("", xy=(xy[0] + 0.15 * math.cos(yaw), xy[1] + 0.15 * math.sin(yaw)), xytext=xy,
                        arrowprops={"arrowstyle": "->", "color": "tab:orange"})
            ax.text(xy[0], xy[1], str(i + 1), fontsize=7)
        sc = r["score"]
        if sc["fell_at_s"] is not None and tr:
            ax.plot(tr[-1][1], tr[-1][2], "rx", ms=9)
        end = sc["fell_at_s"] if sc["fell_at_s"] is not None else sc["lost_control_at_s"]
        ax.set_title(f"seed {sc['seed']}: " + ("completed" if sc["completed"] else f"stopped at {end:.1f} s"),
                     fontsize=9)
        pts = [(q[1], q[2]) for q in tr] + [tuple(xy) for xy, _ in r["goals_w"]]
        if pts:  # limits from the data: text and arrows far outside a one-point trace would blow up the figure
            xs, ys = [q[0] for q in pts], [q[1] for q in pts]
            c = ((min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2)
            h = max(max(xs) - min(xs), max(ys) - min(ys)) / 2 + 0.3
            ax.set_xlim(c[0] - h, c[0] + h)
            ax.set_ylim(c[1] - h, c[1] + h)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x [m]")
    axes[0][0].set_ylabel("y [m]")
    return _png(fig)


def render_tour_html(doc: dict) -> str:
    s, p, meta = doc["summary"], doc["protocol"], doc["meta"]
    verdict = "PASS" if meta["passed"] else "FAIL"
    runs = []
    for r in doc["runs"]:
        sc = r["score"]
        end = "completed" if sc["completed"] else (f"fell at {sc['fell_at_s']:.2f} s" if sc["fell_at_s"] is not None
                                                   else f"policy stopped at {sc['lost_control_at_s']:.2f} s")
        runs.append([sc["seed"], end, len(sc["segments"]), _fmt(sc["pos_err_cm"]), _fmt(sc["yaw_err_deg"]),
                     f"{r['wall_s']:.1f}"])
    body = [
        f"<h1>gvhc check --suite tour: {_e(meta['policy'])}</h1>",
        f"<p><b>{verdict}</b>: completed {s['completed']} of {s['runs']} runs ({s['completion_pct']:.0f} %, threshold "
        f"{meta['min_survival']:.0%}); {s['falls']} fell, {s['lost_control']} stopped without a fall.</p>",
        f"<p>Tour: {p['stance_s']:g} s standing, then {p['walk_s']:g} s to {p['waypoints']} waypoints "
        f"({p['walk_s'] / p['waypoints']:g} s each, a {p['radius_m']:g} m disc centred {p['centre_m'][0]:g} m ahead); "
        f"one punch per waypoint {p['punch_delay_s']:g} s in, {p['punch_s']:g} s long, "
        f"{p['force_scale_min']:g}-1 x a ceiling rising from {p['ramp_floor'] * p['force_max_n']:.0f} N to "
        f"{p['force_max_n']:.0f} N over {p['ramp_s']:g} s, at a random joint in a random direction.</p>",
        "<h2>Figures beside the published ones</h2>", _table(HEAD, [[_e(c) for c in r] for r in table_rows(doc)]),
        f"<p>Published: {_e(SOURCE)}. Errors: at each waypoint's last update, position (planar) and heading, "
        "means over every waypoint scored in every run (as the published table weighs them); survival: walk "
        "time to the fall, over every run.</p>",
        "<h2>How this tour differs from the published one</h2>",
        "<ul>" + "".join(f"<li>{_e(d)}</li>" for d in DIFFERENCES) + "</ul>",
        "<h2>Paths walked</h2>", _img(plot_paths(doc), "paths"),
        "<h2>Runs</h2>", _table(["seed", "outcome", "waypoints scored", "pos err cm", "yaw err deg", "wall s"], runs),
    ]
    return "<!doctype html><meta charset='utf-8'><title>gvhc tour</title><body style='font-family:sans-serif'>" + \
        "\n".join(body) + "</body>"
