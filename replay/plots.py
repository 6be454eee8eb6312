"""The report's figures, each a PNG (bytes) drawn with matplotlib's Agg backend from a read log.

Every function takes plain arrays (time in seconds since the first tick, motor order) so the report
decides what to draw and these only draw it. Long runs are thinned to ``MAX_POINTS`` per line: a
report of an hour's log must not take minutes.
"""

from __future__ import annotations

import io
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402 - after the backend is chosen
import numpy as np  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from gvhc.runtime.records import Mode  # noqa: E402

MAX_POINTS = 3000
DPI = 80
MODE_COLORS = {Mode.PASSIVE: "#9e9e9e", Mode.DAMP: "#f5a623", Mode.STAND: "#4a90d9", Mode.RUN: "#3aa655",
               Mode.ESTOP: "#d0021b"}  # fmt: skip
LEVEL_COLORS = {"CLAMPED": "#f5a623", "DAMP": "#d0021b", "ESTOP": "#7b0010"}


def _thin(n: int) -> slice:
    return slice(None, None, max(1, -(-n // MAX_POINTS)))


def _png(fig: plt.Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    plt.close(fig)
    return buf.getvalue()


def _grid(n: int, cols: int = 5, w: float = 3.2, h: float = 1.9) -> tuple[plt.Figure, np.ndarray]:
    rows = -(-n // cols)
    # a fixed layout: the constrained layout engine costs seconds on 30 axes
    fig, axes = plt.subplots(rows, cols, figsize=(cols * w, rows * h), sharex=True, squeeze=False)
    fig.subplots_adjust(left=0.045, right=0.995, bottom=0.06, top=0.97, wspace=0.22, hspace=0.42)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    return fig, axes.flat


def _small(ax: plt.Axes, title: str) -> None:
    """A grid cell: short title at a fixed place (no title layout pass) and few ticks (ticks are what
    costs the time in a 30-axes figure)."""
    ax.set_title(title.removesuffix("_joint"), fontsize=8, y=1.0, pad=2)
    ax.yaxis.set_major_locator(MaxNLocator(4))
    ax.xaxis.set_major_locator(MaxNLocator(5))
    ax.tick_params(labelsize=7)


def joint_positions(t: np.ndarray, q: np.ndarray, q_cmd: np.ndarray, names: Sequence[str],
                    lower: np.ndarray, upper: np.ndarray) -> bytes:
    """Measured (line) and commanded (dashed, where a position gain was set) q per joint, with limits."""
    s = _thin(len(t))
    fig, axes = _grid(len(names))
    for j, ax in enumerate(axes[: len(names)]):
        ax.plot(t[s], q[s, j], lw=1.0, color="#1f4e8c", label="measured")
        ax.plot(t[s], q_cmd[s, j], lw=1.0, ls="--", color="#e4572e", label="commanded")
        for lim in (lower[j], upper[j]):
            ax.axhline(lim, color="#999999", lw=0.6, ls=":")
        lo, hi = np.nanmin(np.r_[q[:, j], q_cmd[:, j]]), np.nanmax(np.r_[q[:, j], q_cmd[:, j]])
        pad = max(0.05, 0.1 * (hi - lo)) if np.isfinite(lo) and np.isfinite(hi) else 0.1
        if np.isfinite(lo) and np.isfinite(hi):
            ax.set_ylim(lo - pad, hi + pad)
        _small(ax, names[j])
    axes[0].legend(fontsize=7, loc="best")
    fig.supxlabel("t [s]", fontsize=8)
    fig.supylabel("q [rad]", fontsize=8)
    return _png(fig)


def torques(t: np.ndarray, tau: np.ndarray, tau_cmd: np.ndarray, limit: np.ndarray,
            names: Sequence[str]) -> bytes:
    """Motor torque (measured/estimated) and the PD law's demand per joint, against the effort limit."""
    s = _thin(len(t))
    fig, axes = _grid(len(names))
    for j, ax in enumerate(axes[: len(names)]):
        ax.plot(t[s], tau_cmd[s, j], lw=0.8, color="#e4572e", alpha=0.6, label="PD demand")
        ax.plot(t[s], tau[s, j], lw=1.0, color="#1f4e8c", label="motor")
        for lim in (-limit[j], limit[j]):
            ax.axhline(lim, color="#d0021b", lw=0.8, ls="--")
        ax.set_ylim(-1.15 * limit[j], 1.15 * limit[j])
        _small(ax, names[j])
    axes[0].legend(fontsize=7, loc="best")
    fig.supxlabel("t [s]", fontsize=8)
    fig.supylabel("torque [N m] (limits dashed)", fontsize=8)
    return _png(fig)


def torque_usage(peak_motor: np.ndarray, peak_demand: np.ndarray, names: Sequence[str]) -> bytes:
    """Peak |torque| / effort limit per joint (1 = at the limit)."""
    fig, ax = plt.subplots(figsize=(14, 3.2), layout="constrained")
    x = np.arange(len(names))
    ax.bar(x - 0.2, peak_motor, 0.4, color="#1f4e8c", label="motor")
    ax.bar(x + 0.2, peak_demand, 0.4, color="#e4572e", alpha=0.7, label="PD demand")
    ax.axhline(1.0, color="#d0021b", ls="--", lw=1)
    ax.set_xticks(x, [n.removesuffix("_joint") for n in names], rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("peak |tau| / limit")
    ax.legend(fontsize=8)
    return _png(fig)


def velocity_tracking(t: np.ndarray, cmd: np.ndarray, measured: np.ndarray, labels: Sequence[str]) -> bytes:
    """Commanded (from the policy's observation) vs measured base velocity, one panel per component."""
    fig, axes = plt.subplots(1, len(labels), figsize=(14, 2.8), layout="constrained", squeeze=False)
    s = _thin(len(t))
    for k, ax in enumerate(axes.flat):
        ax.plot(t[s], measured[s, k], lw=1.0, color="#1f4e8c", label="measured")
        ax.step(t[s], cmd[s, k], where="post", lw=1.2, color="#e4572e", label="command")
        ax.set_title(labels[k], fontsize=9)
        ax.set_xlabel("t [s]", fontsize=8)
    axes.flat[0].legend(fontsize=7)
    return _png(fig)


def joint_tracking(t: np.ndarray, err: np.ndarray, names: Sequence[str]) -> bytes:
    """|commanded - measured| q of the policy's joints while it ran: RMS over joints in time, and per joint."""
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(14, 3.0), layout="constrained", width_ratios=(2, 1))
    s = _thin(len(t))
    a0.plot(t[s], np.sqrt(np.mean(err[s] ** 2, axis=1)), lw=1.0, color="#1f4e8c")
    a0.set_xlabel("t [s]")
    a0.set_ylabel("RMS |q* - q| [rad]")
    a1.barh(np.arange(len(names)), np.sqrt(np.mean(err**2, axis=0)), color="#1f4e8c")
    a1.set_yticks(np.arange(len(names)), [n.removesuffix("_joint") for n in names], fontsize=7)
    a1.invert_yaxis()
    a1.set_xlabel("RMS over the run [rad]")
    return _png(fig)


def base_height_tilt(t: np.ndarray, height: np.ndarray | None, tilt: np.ndarray, min_height: float,
                     max_tilt: float, height_label: str) -> bytes:
    fig, axes = plt.subplots(1, 2 if height is not None else 1, figsize=(14, 2.8), layout="constrained",
                             squeeze=False)
    s = _thin(len(t))
    ax_t = axes.flat[-1]
    if height is not None:
        ax = axes.flat[0]
        ax.plot(t[s], height[s], lw=1.0, color="#1f4e8c")
        ax.axhline(min_height, color="#d0021b", ls="--", lw=0.8, label=f"safety minimum {min_height} m")
        ax.set_ylabel(height_label)
        ax.set_xlabel("t [s]")
        ax.legend(fontsize=7)
    ax_t.plot(t[s], np.degrees(tilt[s]), lw=1.0, color="#1f4e8c")
    ax_t.axhline(np.degrees(max_tilt), color="#d0021b", ls="--", lw=0.8,
                 label=f"safety maximum {np.degrees(max_tilt):.0f} deg")
    ax_t.set_ylabel("tilt of the pelvis [deg]")
    ax_t.set_xlabel("t [s]")
    ax_t.legend(fontsize=7)
    return _png(fig)


def mode_timeline(t: np.ndarray, mode: np.ndarray, verdicts: list[dict], t_end: float) -> bytes:
    """Modes as coloured spans on top; below, one row per safety reason with a mark at each verdict
    (width: how long it held)."""
    codes = sorted({v["code"] for v in verdicts})
    fig, ax = plt.subplots(figsize=(14, 1.2 + 0.35 * (len(codes) + 1)), layout="constrained")
    if len(t):
        change = np.flatnonzero(np.diff(mode)) + 1
        starts = np.r_[0, change]
        ends = np.r_[change, len(t)]
        for a, b in zip(starts, ends, strict=True):
            m = Mode(int(mode[a])) if int(mode[a]) in Mode._value2member_map_ else None
            t1 = t[b] if b < len(t) else t_end
            ax.broken_barh([(t[a], max(t1 - t[a], 1e-6))], (len(codes) + 0.15, 0.7),
                           color=MODE_COLORS.get(m, "#cccccc"))  # type: ignore[arg-type]
    for row, code in enumerate(codes):
        spans = [(v["t0"], max(v["t1"] - v["t0"], t_end * 2e-3)) for v in verdicts if v["code"] == code]
        colors = [LEVEL_COLORS.get(v["level"], "#777777") for v in verdicts if v["code"] == code]
        ax.broken_barh(spans, (row + 0.2, 0.6), color=colors)
    ax.set_yticks([*np.arange(len(codes)) + 0.5, len(codes) + 0.5], [*codes, "mode"], fontsize=8)
    ax.set_xlim(0, max(t_end, 1e-3))
    ax.set_xlabel("t [s]")
    handles = [Patch(color=c, label=m.name) for m, c in MODE_COLORS.items()]
    handles += [Patch(color=c, label=f"verdict {lv}") for lv, c in LEVEL_COLORS.items()]
    ax.legend(handles=handles, fontsize=7, ncol=8, loc="upper center", bbox_to_anchor=(0.5, -0.35 if codes else -0.6))
    return _png(fig)


def tick_timing(compute_us: np.ndarray, lateness_us: np.ndarray, period_us: float, t: np.ndarray,
                overrun: np.ndarray) -> bytes:
    """Histograms of compute time and lateness (log counts), with the tick period; compute over time
    with the overruns marked."""
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.0), layout="constrained")
    a0, a1, a2 = axes
    c = compute_us[np.isfinite(compute_us)]
    if len(c):
        bins = np.geomspace(max(c.min(), 1.0), max(c.max(), period_us) * 1.05, 60)
        a0.hist(c, bins=bins, color="#1f4e8c")
        a0.set_xscale("log")
        for q, ls in ((50, "-"), (99, "--")):
            a0.axvline(np.percentile(c, q), color="#3aa655", ls=ls, lw=1, label=f"p{q} {np.percentile(c, q):.0f} us")
    a0.axvline(period_us, color="#d0021b", lw=1.2, label=f"tick period {period_us:.0f} us")
    a0.set_yscale("log")
    a0.set_xlabel("compute per tick [us]")
    a0.legend(fontsize=7)
    late = lateness_us[np.isfinite(lateness_us)]
    if len(late) and np.ptp(late) > 0:
        a1.hist(late, bins=60, color="#4a90d9")
        a1.set_yscale("log")
    else:  # lockstep simulation: every tick starts on time by construction
        a1.text(0.5, 0.5, f"every tick started {late[0] if len(late) else 0:.0f} us late\n(simulation time)",
                ha="center", va="center", transform=a1.transAxes)
        a1.set_xlim(0, 1.2 * period_us)
    a1.axvline(period_us, color="#d0021b", lw=1.2, label="one period late = overrun")
    a1.set_xlabel("lateness of the tick's start [us]")
    a1.legend(fontsize=7)
    s = _thin(len(t))
    a2.plot(t[s], compute_us[s], lw=0.6, color="#1f4e8c")
    if overrun.any():
        a2.plot(t[overrun], compute_us[overrun], "x", color="#d0021b", ms=5, label=f"{int(overrun.sum())} overruns")
        a2.legend(fontsize=7)
    a2.axhline(period_us, color="#d0021b", lw=0.8, ls="--")
    a2.set_yscale("log")
    a2.set_xlabel("t [s]")
    a2.set_ylabel("compute [us]")
    return _png(fig)
