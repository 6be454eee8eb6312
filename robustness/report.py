"""The check's report: ``check.json`` (everything measured) and ``check.html`` (one file, plots embedded).

The HTML leads with the verdict and the margins in words, then ranks what breaks the policy first;
the plots are matplotlib PNGs embedded as base64, so the report can be mailed or kept as a CI artifact.
"""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path

import numpy as np

from gvhc.robustness.scenarios import factor_map
from gvhc.robustness.sweep import CheckResult, result_dict


def write_report(res: CheckResult, out: Path, meta: dict) -> tuple[Path, Path]:
    out.mkdir(parents=True, exist_ok=True)
    doc = {"meta": meta, **result_dict(res)}
    jpath = out / "check.json"
    jpath.write_text(json.dumps(doc, indent=1, default=_jsonable) + "\n")
    hpath = out / "check.html"
    hpath.write_text(render_html(doc))
    return jpath, hpath


def _jsonable(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


# -- plots ------------------------------------------------------------------------------------------------
def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode()


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_sweeps(doc: dict) -> str | None:
    """One panel per numeric factor: each tested value, survived (green) or fell (red, at its fall time)."""
    with_scene = doc["plan"]["with_scene"]
    fm = factor_map(with_scene, doc["plan"].get("pd_model", "explicit"))
    by_factor: dict[str, list[dict]] = {}
    for r in doc["sweeps"]:
        if r["factor"] and not fm[r["factor"]].categorical:
            by_factor.setdefault(r["factor"], []).append(r)
    if not by_factor:
        return None
    plt = _plt()
    n = len(by_factor)
    cols = min(4, n)
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.6 * rows), squeeze=False)
    dur = doc["plan"]["duration_s"]
    bps = {(b["factor"], b["side"]): b for b in doc["breaking_points"]}
    for ax, (name, rs) in zip(axes.flat, by_factor.items()):
        f = fm[name]
        xs = [float(f.nominal)] + [float(r["values"][name]) for r in rs]
        ys = [dur] + [r["time_to_fall_s"] if r["fell"] else dur for r in rs]
        ok = [doc["nominal"]["survived"]] + [r["survived"] for r in rs]
        order = np.argsort(xs)
        ax.plot(np.array(xs)[order], np.array(ys)[order], color="0.7", lw=1, zorder=1)
        ax.scatter(xs, ys, c=["tab:green" if o else "tab:red" for o in ok], s=22, zorder=2)
        ax.axvline(float(f.nominal), color="0.4", ls=":", lw=1)
        for side in ("low", "high"):
            b = bps.get((name, side))
            if b and b["fails_at"] is not None:
                ax.axvline(0.5 * (b["survived_to"] + b["fails_at"]), color="tab:red", ls="--", lw=1)
        if f.log:
            from matplotlib.ticker import FixedLocator, NullFormatter, NullLocator

            ax.set_xscale("log")
            ticks = sorted({f.lo, float(f.nominal), f.hi})
            ax.xaxis.set_major_locator(FixedLocator(ticks))
            ax.set_xticklabels([f"{t:g}" for t in ticks])
            ax.xaxis.set_minor_locator(NullLocator())
            ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_title(f.label, fontsize=9)
        ax.set_xlabel(f.unit, fontsize=8)
        ax.set_ylabel("time up [s]", fontsize=8)
        ax.set_ylim(0, dur * 1.05)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.tight_layout()
    return _png(fig)


def plot_ranking(doc: dict) -> str | None:
    rows = [b for b in doc["breaking_points"]]
    if not rows:
        return None
    plt = _plt()
    rows = sorted(rows, key=lambda b: b["margin"])
    fig, ax = plt.subplots(figsize=(7, 0.28 * len(rows) + 0.8))  # the tested range, every swept side
    labels = [f"{b['label']} ({b['side']})" for b in rows]
    vals = [b["margin"] for b in rows]
    ax.barh(labels, vals, color=["tab:red" if b["fails_at"] is not None else "tab:green" for b in rows])
    ax.invert_yaxis()
    ax.set_xlim(0, 1.02)
    ax.set_xlabel("fraction of the tested range survived (1 = never fell)")
    ax.tick_params(labelsize=8)
    fig.tight_layout()
    return _png(fig)


def plot_traces(runs: list[dict], title: str) -> str | None:
    runs = [r for r in runs if r.get("trace", {}).get("t")]
    if not runs:
        return None
    plt = _plt()
    fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
    for r in runs:
        tr = r["trace"]
        line, = axes[0].plot(tr["t"], tr["z"], lw=1, label=r["id"])
        axes[1].plot(tr["t"], tr["vx"], lw=1, color=line.get_color())
        axes[2].plot(tr["t"], tr["wz"], lw=1, color=line.get_color())
    tr = runs[0]["trace"]
    axes[1].plot(tr["t"], tr["vx_cmd"], "k--", lw=1, label="command")
    axes[2].plot(tr["t"], tr["wz_cmd"], "k--", lw=1)
    axes[0].set_ylabel("pelvis z [m]")
    axes[1].set_ylabel("forward v [m/s]")
    axes[2].set_ylabel("yaw rate [rad/s]")
    axes[2].set_xlabel("time [s]")
    axes[0].set_title(title, fontsize=10)
    axes[0].legend(fontsize=7, loc="lower left")
    axes[1].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    return _png(fig)


def plot_random(doc: dict) -> str | None:
    rs = doc["random"]
    if not rs:
        return None
    plt = _plt()
    dur = doc["plan"]["duration_s"]
    fig, axes = plt.subplots(1, 2, figsize=(9, 2.8))
    up = [r["time_to_fall_s"] if r["fell"] else dur for r in rs]
    axes[0].hist(up, bins=20, range=(0, dur), color="tab:blue")
    axes[0].set_xlabel("time up [s] (the right edge: survived or damped)")
    axes[0].set_ylabel("combinations")
    counts = doc["random_summary"]["failed_beyond_single_factor_limit"]
    fm = factor_map(doc["plan"]["with_scene"], doc["plan"].get("pd_model", "explicit"))
    labels = [fm[k].label for k in counts] + ["gaps combined"]
    vals = list(counts.values()) + [doc["random_summary"]["failed_from_combinations"]]
    axes[1].barh(labels, vals, color="tab:red")
    axes[1].invert_yaxis()
    axes[1].set_xlabel("failed combinations with the factor beyond its own limit")
    axes[1].tick_params(labelsize=8)
    fig.tight_layout()
    return _png(fig)


# -- html ---------------------------------------------------------------------------------------------------
def _e(x) -> str:
    return html.escape(str(x))


def _num(x, fmt: str = "{:.3g}") -> str:
    return "-" if x is None else fmt.format(x)


def _table(head: list[str], rows: list[list]) -> str:
    th = "".join(f"<th>{_e(h)}</th>" for h in head)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table><tr>{th}</tr>{body}</table>"


def _img(b64: str | None, alt: str) -> str:
    return f'<img alt="{_e(alt)}" src="data:image/png;base64,{b64}"/>' if b64 else ""


def _scenario_rows(rs: list[dict]) -> list[list]:
    return [[_e(r["id"]), "yes" if r["survived"] else "<b>no</b>", _e(r["outcome"]), _num(r["vel_error_mps"]),
             _num(r["yaw_rate_error_rad_s"]), f"{r['peak_torque_ratio']:.2f} ({_e(r['peak_torque_joint'])})",
             _e(", ".join(f"{k} {v}" for k, v in sorted(r["safety_by_code"].items())) or "-")] for r in rs]


SCEN_HEAD = ["scenario", "survived", "outcome", "v error [m/s]", "yaw-rate error [rad/s]", "peak |tau| / limit",
             "safety onsets"]


def render_html(doc: dict) -> str:
    m = doc["meta"]
    verdict = "PASS" if m["passed"] else "FAIL"
    colour = "#1a7f37" if m["passed"] else "#cf222e"
    nom = doc["nominal"]
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>gvhc check</title><style>"
        "body{font-family:sans-serif;max-width:1100px;margin:1em auto;color:#222}"
        "table{border-collapse:collapse;font-size:13px;margin:.5em 0}td,th{border:1px solid #ccc;padding:2px 6px;"
        "text-align:left;vertical-align:top}th{background:#f3f3f3}img{max-width:100%}"
        ".v{font-size:22px;font-weight:bold}"
        "</style></head><body>",
        f"<h1>gvhc check: {_e(m['policy'])}</h1>",
        f"<p class='v' style='color:{colour}'>{verdict}: survival {doc['survival_rate']:.0%} "
        f"(threshold {m['min_survival']:.0%}); nominal {'survived' if nom['survived'] else 'FELL'}</p>",
        f"<p><b>Margins:</b> {_e(doc['margins'])}.</p>",
        f"<p>robot {_e(m['robot'])}, scene {_e(m['scene'] or 'flat floor')}, {doc['scenarios_run']} scenarios of "
        f"{doc['plan']['duration_s']:g} s (seed {doc['plan']['seed']}), {doc['sim_s_total']:.0f} s simulated in "
        f"{doc['wall_s']:.0f} s on {doc['workers']} {_e(doc['executor'])} worker(s).</p>",
        "<h2>What breaks it first</h2>",
        _table(["#", "factor", "survived / typical gap", "tested range survived", "in words"],
               [[i + 1, _e(r["what"]), "-" if r["vs_typical"] is None or r["side"] is None else
                 (f"<b>{r['vs_typical']:.2f}x</b>" if r["vs_typical"] < 1 else f"{r['vs_typical']:.2f}x"),
                 f"{r['margin']:.0%}", _e(r["words"])] for i, r in enumerate(doc["ranking"])])
        if doc["ranking"] else "<p>Nothing toppled the policy alone.</p>",
        "<p>Survived / typical gap: how far from nominal the policy still survived, over the size of the gap "
        "typical between simulation and robot (the random combinations' range); below 1x it breaks inside "
        "that gap.</p>" if doc["ranking"] else "",
        _img(plot_ranking(doc), "ranking"),
        "<h2>Nominal run</h2>",
        _table(SCEN_HEAD, _scenario_rows([nom])),
        _img(plot_traces([nom], "nominal"), "nominal trace"),
        "<h2>One-factor sweeps</h2>",
        _table(["factor", "side", "survived to", "fell at", "in words", "what happened"],
               [[_e(b["label"]), b["side"], _num(b["survived_to"]), _num(b["fails_at"]), _e(b["words"]),
                 _e(b["outcome"] or "-")] for b in doc["breaking_points"]]) if doc["breaking_points"] else "",
        _table(["factor", "choice", "survived", "outcome"],
               [[_e(c["label"]), _e(c["choice"]), "yes" if c["survived"] else "<b>no</b>", _e(c["outcome"])]
                for c in doc["choices"]]) if doc["choices"] else "",
        _img(plot_sweeps(doc), "sweeps"),
    ]
    first_fails = _first_failures(doc)
    if first_fails:
        parts.append(_img(plot_traces(first_fails, "the first failure of each factor that broke it"), "failures"))
    rs = doc["random_summary"]
    if doc["random"]:
        parts += ["<h2>Random combinations</h2>",
                  f"<p>{rs['survived']} of {rs['n']} survived."
                  + (f" Of the {rs['failed']} that fell or lost control, {rs['failed_from_combinations']} had no "
                     f"factor beyond its own one-factor limit (the gaps combined)." if rs["failed"] else "") + "</p>",
                  _table(["factor", "random range"], [[_e(k), _e(v)] for k, v in rs["ranges"].items()]),
                  _img(plot_random(doc), "random combinations")]
    parts += ["<h2>All scenarios</h2>", _table(SCEN_HEAD, _scenario_rows(doc["sweeps"] + doc["random"])),
              "<p>Survived: no fall (pelvis tilt beyond the robot's limit or below the fall height) and the policy "
              "still in control at the end. Velocity errors: centred 0.4 s averages of the base velocity against "
              "the command, while the policy runs, 0.5 s after each command change not scored.</p>",
              "</body></html>"]
    return "\n".join(p for p in parts if p)


def _first_failures(doc: dict, k: int = 6) -> list[dict]:
    """The run at each top-ranked breaking point (or the failing choice), for the traces plot."""
    runs = {(r["factor"], r["values"][r["factor"]]): r for r in doc["sweeps"] if r["factor"]}
    out = []
    for row in doc["ranking"][:k]:
        b = next((b for b in doc["breaking_points"] if b["factor"] == row["factor"] and b["side"] == row["side"]),
                 None)
        r = runs.get((row["factor"], b["fails_at"])) if b else next(
            (r for r in doc["sweeps"] if r["factor"] == row["factor"] and not r["survived"]), None)
        if r is not None:
            out.append(r)
    return out
