"""A Foxglove layout (JSON, the Foxglove SDK's layout model) for a GVHC log's channels.

Made per log: it plots the joints the robot has (names from the log's robot config), the policy's
actions when the log has a policy, the pelvis height from ground truth or the robot's own estimate.
Message paths use the log's field names, which the live view's channels share, so the same layout
serves the MCAP file (open it in Foxglove, then import this layout) and a live run; the 3D panel shows
the G1 from the live view's ``/tf`` and ``/robot`` (``gvhc replay --mode state --live`` for a file).
"""

from __future__ import annotations

import foxglove.layouts as fl

from gvhc.runtime.log_reader import LogData
from gvhc.replay.run_meta import RunMeta

# motor-slot groups of the G1 (SDK order): legs 0-11, waist 12-14, arms 15-28
_GROUPS = (("left leg", range(0, 6)), ("right leg", range(6, 12)), ("waist", range(12, 15)),
           ("left arm", range(15, 22)), ("right arm", range(22, 29)))  # fmt: skip


def _plot(title: str, series: list[tuple[str, str]], y_label: str | None = None) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=path, label=label) for path, label in series],
        show_legend=True, y_axis_label=y_label, is_synced=True))  # fmt: skip


def _column(*panels: fl.BasePanel) -> fl.SplitContainer:
    return fl.SplitContainer(direction="column", items=[fl.SplitItem(content=p) for p in panels])


def _row(*panels: object) -> fl.SplitContainer:
    return fl.SplitContainer(direction="row", items=[fl.SplitItem(content=p) for p in panels])  # type: ignore[arg-type]


def build_layout(log: LogData, meta: RunMeta) -> fl.Layout:
    names = list(meta.robot.joint_names) if meta.robot else [f"motor {i}" for i in range(log.state["q"].shape[1])]
    n = len(names)
    groups = [(g, [i for i in idx if i < n]) for g, idx in _GROUPS] if n == 29 else [("joints", list(range(n)))]

    def short(i: int) -> str:
        return names[i].removesuffix("_joint")

    three_d = fl.ThreeDeePanel(title="G1 (live view: /tf, /robot)", config=fl.ThreeDeeConfig(
        follow_tf=meta.robot.base_body if meta.robot else "pelvis", follow_mode="follow-position", fixed_frame="world",
        topics={"/robot": fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        layers={"grid": fl.BaseRendererGridLayerSettings(visible=True, frame_id="world", size=10, divisions=10)},
    ))  # fmt: skip
    modes = fl.StateTransitionsPanel(title="mode and safety level", config=fl.StateTransitionsConfig(paths=[
        fl.StateTransitionsSeries(value="/mode.mode_name", label="mode"),
        fl.StateTransitionsSeries(value="/mode.safety_level", label="safety level (0 ok, 1 clamped, 2 damp, 3 e-stop)"),
    ], is_synced=True))  # fmt: skip
    has_gt = len(log.ground_truth["tick"]) > 0
    height = [("/ground_truth.pos_w[2]", "pelvis z (ground truth)")] if has_gt else \
        [("/state.base_height_m", "pelvis height (estimate)")]
    base = _plot("pelvis height and rate", [*height, ("/state.gyro[0]", "gyro x"), ("/state.gyro[1]", "gyro y")])
    timing = _plot("tick timing [s]", [("/timing.compute_s", "compute"), ("/timing.lateness_s", "lateness")])
    events = fl.RawMessagesPanel(title="events: mode changes, safety verdicts",
                                 config=fl.RawMessagesConfig(topic_path="/events", expansion="all"))
    overview = _row(three_d, _column(modes, base, timing, events))

    def q_series(i: int) -> tuple[tuple[str, str], tuple[str, str]]:
        return (f"/state.q[{i}]", short(i)), (f"/command.q[{i}]", f"{short(i)} cmd")

    joint_plots = [_plot(f"{g}: q measured vs commanded [rad]", [s for i in idx for s in q_series(i)])
                   for g, idx in groups if idx]
    torque_plots = [_plot(f"{g}: motor torque [N m]", [(f"/state.tau_est[{i}]", short(i)) for i in idx])
                    for g, idx in groups if idx]
    tabs = [fl.TabItem(title="overview", content=overview),
            fl.TabItem(title="joints", content=_column(*joint_plots)),
            fl.TabItem(title="torques", content=_column(*torque_plots))]
    if meta.policy_cfg is not None:
        pj = meta.policy_cfg.joint_names
        actions = _plot("policy actions (raw)",
                        [(f"/policy.action[{k}]", j.removesuffix("_joint")) for k, j in enumerate(pj)])
        tabs.append(fl.TabItem(title="policy", content=_column(actions, fl.RawMessagesPanel(
            title="policy step", config=fl.RawMessagesConfig(topic_path="/policy")))))
    return fl.Layout(content=fl.TabContainer(tabs=tabs))


def layout_json(log: LogData, meta: RunMeta) -> str:
    return build_layout(log, meta).to_json()
