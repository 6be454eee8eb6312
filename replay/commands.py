"""``gvhc replay`` and ``gvhc report``: options in, results printed (the CLI parses, this runs)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from gvhc.runtime.errors import ConfigError
from gvhc.runtime.log_reader import LogData, read_log
from gvhc.replay.frames import Frame
from gvhc.replay.run_meta import RunMeta, run_meta


def _load(path: Path) -> tuple[LogData, RunMeta]:
    log = read_log(path)
    if log.truncated:
        print(f"note: {path} ends before its footer (the writer was killed): replaying its "
              f"{len(log.state['tick'])} ticks up to the last complete chunk", file=sys.stderr)
    return log, run_meta(log, path)


def _write_json(path: Path | None, data: dict) -> None:
    if path is not None:
        if not path.parent.is_dir():
            raise ConfigError(f"--json {path}: directory {path.parent} does not exist")
        path.write_text(json.dumps(data, indent=1, allow_nan=False, default=str) + "\n")


class _StatusLine:
    """The default consumer of --mode state: one line a second on stderr."""

    def __init__(self) -> None:
        self._last = -1.0
        self.frames = 0

    def on_frame(self, f: Frame) -> None:
        self.frames += 1
        if f.t - self._last >= 1.0:
            self._last = f.t
            print(f"t={f.t:8.3f} s  tick {f.tick}  {f.mode_name:<7} q[0]={f.q[0]:+.3f}", file=sys.stderr)

    def on_event(self, ev: dict) -> None:
        print(f"t={ev.get('t')}: {ev.get('kind')} {json.dumps(ev.get('data'))[:160]}", file=sys.stderr)


class _LiveConsumer:
    def __init__(self, view) -> None:
        self.view = view

    def on_frame(self, f: Frame) -> None:
        self.view.publish(f)

    def on_event(self, ev: dict) -> None:
        self.view.event(ev)


def replay_command(a: argparse.Namespace) -> int:
    """0: done (policy: identical); 1: policy actions differ."""
    log, meta = _load(a.log)
    if a.mode == "policy":
        from gvhc.replay.policy_check import check_policy

        res = check_policy(log, meta, a.policy, tol=a.tol)
        print(res.format())
        _write_json(a.json, res.to_dict())
        return 0 if res.identical else 1
    if a.mode == "sim":
        from gvhc.replay.sim_check import check_sim

        res = check_sim(log, meta)
        print(res.format())
        _write_json(a.json, res.to_dict())
        return 0
    from gvhc.replay.state_play import play_states

    if a.live:
        from gvhc.replay.live_view import LiveView, parse_endpoint

        view = LiveView(meta.require_robot("--live"), *parse_endpoint(a.live))
        print(f"live view: {view.url} (Foxglove: Open connection -> Foxglove WebSocket)", file=sys.stderr, flush=True)
        if a.wait_client > 0 and not view.wait_for_client(a.wait_client):
            print(f"no client subscribed within {a.wait_client:g} s: playing anyway", file=sys.stderr)
        try:
            stats = play_states(log, _LiveConsumer(view), speed=a.speed, rate_hz=a.rate)
        finally:
            view.close()
    else:
        stats = play_states(log, _StatusLine(), speed=a.speed, rate_hz=a.rate)
    print(stats.format())
    _write_json(a.json, {"frames": stats.frames, "events": stats.events, "log_s": stats.log_s,
                         "wall_s": stats.wall_s, "speed": stats.speed})
    return 0


def report_command(a: argparse.Namespace) -> int:
    from gvhc.replay.report import write_report

    if not a.out.parent.is_dir():
        raise ConfigError(f"--out {a.out}: directory {a.out.parent} does not exist")
    layout = a.foxglove_layout or a.out.with_suffix(".foxglove.json")
    res = write_report(a.log, a.out, layout)
    print(f"wrote {a.out} ({res.html_bytes / 1e6:.2f} MB, {res.images} plots, {res.seconds:.1f} s) and the "
          f"Foxglove layout {layout}")
    return 0
