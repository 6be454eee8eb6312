"""``gvhc replay --mode state``: the logged ticks played out at real or scaled speed into a consumer.

A consumer has ``on_frame(frame)`` and ``on_event(event)`` (e.g. ``LiveView`` for Foxglove, or a test's
recorder). Playback follows the wall clock: at most ``rate_hz`` times a second the consumer gets the
newest tick due by then (ticks in between are skipped, as a viewer would drop them), and every event in
log order up to that tick. ``rate_hz=None`` hands over every tick, as fast as the speed allows.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from gvhc.runtime.errors import ConfigError
from gvhc.runtime.log_reader import LogData
from gvhc.replay.frames import Frame, frame_from_log


class Consumer(Protocol):
    def on_frame(self, frame: Frame) -> None: ...
    def on_event(self, event: dict) -> None: ...


@dataclass(frozen=True)
class PlayStats:
    frames: int  # handed to the consumer
    events: int
    log_s: float  # log time covered
    wall_s: float

    @property
    def speed(self) -> float:
        return self.log_s / self.wall_s if self.wall_s > 0 else float("inf")

    def format(self) -> str:
        return (f"state replay: {self.log_s:.2f} s of log in {self.wall_s:.2f} s (x{self.speed:.2f}); "
                f"{self.frames} frames, {self.events} events")


def play_states(log: LogData, consumer: Consumer, *, speed: float = 1.0, rate_hz: float | None = 50.0,
                start_s: float = 0.0, clock: Callable[[], float] = time.monotonic,
                sleep: Callable[[float], None] = time.sleep) -> PlayStats:
    """Play the log's ticks from ``start_s`` (seconds after its first tick) at ``speed`` times real time."""
    if not speed > 0:
        raise ConfigError(f"--speed {speed}: expected a number > 0 (1 = real time)")
    if rate_hz is not None and not rate_hz > 0:
        raise ConfigError(f"--rate {rate_hz}: expected a number > 0 (frames per second)")
    t = log.state["t"]
    n = min(len(t), len(log.command["t"]), len(log.mode["t"]), len(log.timing["t"]))
    if n == 0:
        return PlayStats(0, 0, 0.0, 0.0)
    t_rel = t[:n] - t[0]
    policy_ticks = log.policy["tick"]
    ticks = log.state["tick"][:n]
    def ev_time(e: dict) -> float:  # a NaN time was logged as the string "NaN": such events go first
        v = e.get("t")
        return float(v) if isinstance(v, (int, float)) else float("-inf")

    events = sorted(log.events, key=ev_time)
    ev_t = np.array([ev_time(e) for e in events], dtype=float)
    next_ev = 0
    i = int(np.searchsorted(t_rel, start_s, side="left"))
    frames = 0
    wall0 = clock()
    period = 1.0 / rate_hz if rate_hz else 0.0
    log0 = float(t_rel[min(i, n - 1)])
    while i < n:
        due = log0 + (clock() - wall0) * speed
        last = int(np.searchsorted(t_rel, due, side="right")) - 1 if rate_hz else i
        last = min(max(last, i), n - 1)
        upto = float(t[last])
        while next_ev < len(events) and ev_t[next_ev] <= upto:
            consumer.on_event(events[next_ev])
            next_ev += 1
        p = int(np.searchsorted(policy_ticks, ticks[last]))
        consumer.on_frame(frame_from_log(log, last, p if p < len(policy_ticks) and policy_ticks[p] == ticks[last]
                                         else None))
        frames += 1
        i = last + 1
        if i >= n:
            break
        # wait for the next frame: the publishing period, or until the next tick is due at this speed
        wake = wall0 + (float(t_rel[i]) - log0) / speed
        if period:
            wake = max(wake, clock() + period)
        delay = wake - clock()
        if delay > 0:
            sleep(delay)
    for ev in events[next_ev:]:
        consumer.on_event(ev)
    return PlayStats(frames, len(events), float(t_rel[n - 1]) - log0, clock() - wall0)
