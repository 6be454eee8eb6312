"""``gvhc run --live [HOST:]PORT``: the run's ticks to a Foxglove live view served by a child process.

The control loop must not feel it, so the loop's side does almost nothing: every ``every``-th tick it
copies the tick into one row of a shared-memory mailbox (the log writer's column layout, one
``np.concatenate``, ~3 us) between two bumps of a sequence counter (a seqlock), and on policy ticks the
observation and action into a second slot. Events (mode changes, safety verdicts) go down a pipe,
never blocking: if the pipe is full the event is dropped for the viewer (the log still has it). The child
polls the mailbox at ``POLL_HZ``, takes the newest consistent row and publishes it (``LiveView``: JSON
channels, forward kinematics, the Foxglove server), on its own core and its own GIL.

``LiveFeed`` also stands in front of the MCAP log (``inner``), so the loop keeps one ``TickLog``.

Mailbox (a memfd passed with ``pass_fds``): int64 [seq_row, seq_policy, stop, 0], then float64 row
(``Layout.width``), then float64 policy slot [t, tick, obs (n_obs), action (n_action)]. A counter is odd
while its slot is being written.
"""

from __future__ import annotations

import argparse
import json
import mmap
import os
import select
import signal
import subprocess
import sys
import time
from types import TracebackType
from typing import Any

import numpy as np

from gvhc.runtime.errors import ConfigError, GvhcError
from gvhc.runtime.child_process import shared_memory, spawn
from gvhc.runtime.log_schema import F_BASE, F_HEIGHT, Layout
from gvhc.runtime.log_writer import to_json
from gvhc.runtime.records import BasePose, JointCommand, RobotState

PUBLISH_HZ = 50.0  # ticks handed to the mailbox per second of run time
POLL_HZ = 60.0  # how often the child looks at the mailbox
READY_TIMEOUT_S = 60.0  # child start-up (imports, MuJoCo model, server) on a busy 2-core machine
_HEADER = 4  # int64 words before the row


def _sizes(layout: Layout) -> tuple[int, int, int]:
    """(row offset, policy slot offset, total) in bytes."""
    row_at = _HEADER * 8
    pol_at = row_at + layout.width * 8
    return row_at, pol_at, pol_at + (2 + layout.n_obs + layout.n_action) * 8


def _views(mm: mmap.mmap, layout: Layout) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    row_at, pol_at, _ = _sizes(layout)
    head = np.frombuffer(mm, dtype=np.int64, count=_HEADER)
    row = np.frombuffer(mm, dtype=np.float64, count=layout.width, offset=row_at)
    pol = np.frombuffer(mm, dtype=np.float64, count=2 + layout.n_obs + layout.n_action, offset=pol_at)
    return head, row, pol


class LiveFeed:
    """A TickLog: forwards every call to ``inner`` (the MCAP log, or None) and feeds the live-view child."""

    def __init__(self, robot: str, layout: Layout, host: str, port: int, *, tick_dt: float,
                 inner: Any = None, publish_hz: float = PUBLISH_HZ, print_fn: Any = None) -> None:
        self.inner = inner
        self._layout = layout
        self._every = max(1, int(round(1.0 / (tick_dt * publish_hz))))
        self._k = 0
        self.dropped_events = 0
        self._closed = False
        _, _, size = _sizes(layout)
        ev_r, ev_w = os.pipe()
        ready_r, ready_w = os.pipe()
        fd = -1
        try:
            fd, self._mm = shared_memory("gvhc-live-view", size)
            args = ["--mailbox-fd", str(fd), "--event-fd", str(ev_r), "--ready-fd", str(ready_w), "--robot", robot,
                    "--host", host, "--port", str(port), "--n-motor", str(layout.n_motor),
                    "--n-obs", str(layout.n_obs), "--n-action", str(layout.n_action),
                    "--n-recurrent", str(layout.n_recurrent)]
            self._proc = spawn("gvhc.replay.live_feed", args, (fd, ev_r, ready_w))
        except BaseException:
            for f in (ev_w, ready_r):
                os.close(f)
            raise
        finally:
            for f in (fd, ev_r, ready_w):
                if f >= 0:
                    os.close(f)
        os.set_blocking(ev_w, False)
        self._ev_fd = ev_w
        self._head, self._row, self._pol = _views(self._mm, layout)
        self._no_obs = np.full(layout.n_obs, np.nan)
        self._no_action = np.full(layout.n_action, np.nan)
        self._no_base = np.full(10, np.nan)
        self._no_motor = np.full(layout.n_motor, np.nan)
        self._no_rec = np.full(layout.n_recurrent, np.nan)
        self._remote_pad = np.zeros(5)
        try:
            self.port = self._wait_ready(ready_r, host, port)
        except BaseException:
            self.close()
            raise
        finally:
            os.close(ready_r)
        self.url = f"ws://{host}:{self.port}"
        if print_fn is not None:
            print_fn(f"live view: {self.url} (Foxglove: Open connection -> Foxglove WebSocket)")

    def _wait_ready(self, fd: int, host: str, port: int) -> int:
        ready, _, _ = select.select([fd], [], [], READY_TIMEOUT_S)
        line = os.read(fd, 4096).decode(errors="replace").strip() if ready else ""
        if line.startswith("ok "):
            return int(line.split()[1])
        if line.startswith("error "):
            raise ConfigError(f"--live {host}:{port}: {line[6:]}")
        raise ConfigError(f"--live {host}:{port}: the live-view process did not start within {READY_TIMEOUT_S:.0f} s"
                          f" (exit status {self._proc.poll()})")

    # ------------------------------------------------------------------ the loop's side

    def append(self, state: RobotState, cmd: JointCommand, mode: int, *, lateness_s: float, compute_s: float,
               overrun: bool, safety_level: int, obs: np.ndarray | None = None, action: np.ndarray | None = None,
               base: BasePose | None = None, recurrent: np.ndarray | None = None) -> None:
        if self.inner is not None:
            self.inner.append(state, cmd, mode, lateness_s=lateness_s, compute_s=compute_s, overrun=overrun,
                              safety_level=safety_level, obs=obs, action=action, base=base, recurrent=recurrent)
        if obs is not None and action is not None:
            head, pol = self._head, self._pol
            head[1] += 1
            np.concatenate(((state.t, state.tick), obs, action), out=pol)
            head[1] += 1
        self._k += 1
        if self._k < self._every:
            return
        self._k = 0
        # the writer's row layout (log_schema.Layout) and flag bits: a pose from the simulator, a height
        flags = 0 if base is None else F_BASE
        b = (base.pos_w, base.quat_wxyz, base.lin_vel_b) if base is not None else (self._no_base,)
        height = state.base_height_m
        if height is None:
            height = np.nan
        else:
            flags |= F_HEIGHT
        head = self._head
        head[0] += 1
        np.concatenate(
            ((state.t, state.tick, mode, lateness_s, compute_s, overrun, safety_level, flags, height),
             state.q, state.dq, state.tau_est, state.quat_wxyz, state.gyro, state.acc, self._remote_pad,
             self._no_motor, self._no_motor, cmd.q, cmd.dq, cmd.tau, cmd.kp, cmd.kd, self._no_obs,
             self._no_action, *b, self._no_rec),
            out=self._row,
        )  # fmt: skip
        head[0] += 1

    def event(self, t: float, kind: str, data: dict) -> None:
        if self.inner is not None:
            self.inner.event(t, kind, data)
        try:
            os.write(self._ev_fd, to_json({"t": float(t), "kind": str(kind), "data": data}).encode() + b"\n")
        except (BlockingIOError, BrokenPipeError, TypeError, ValueError):
            self.dropped_events += 1  # the viewer misses it; the log has it

    def close(self, summary: dict | None = None) -> None:
        """Close ``inner`` (with the summary), then stop the child; idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            if self.inner is not None:
                self.inner.close(summary)
        finally:
            if hasattr(self, "_ev_fd"):
                os.close(self._ev_fd)  # EOF: the child publishes the last row and exits
            try:
                self._proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()

    def __enter__(self) -> LiveFeed:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


# ====================================================================== child process


def _read_consistent(seq: np.ndarray, i: int, slot: np.ndarray, last: int) -> tuple[int, np.ndarray | None]:
    """(sequence, copy of the slot) if it changed since ``last`` and was not being written, else (last, None)."""
    for _ in range(100):
        s1 = int(seq[i])
        if s1 == last:
            return last, None
        if s1 & 1:
            time.sleep(0)
            continue
        data = slot.copy()
        if int(seq[i]) == s1:
            return s1, data
    return last, None


def _child_main(argv: list[str]) -> int:
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):  # the parent decides when the view ends
        signal.signal(sig, signal.SIG_IGN)
    from gvhc.runtime.realtime import leave_realtime

    leave_realtime()  # a real-time parent's CPU and priority are the tick's, not the view's
    p = argparse.ArgumentParser(prog="gvhc.replay.live_feed", description="GVHC live view (child process)")
    for name in ("mailbox-fd", "event-fd", "ready-fd", "port", "n-motor", "n-obs", "n-action", "n-recurrent"):
        p.add_argument(f"--{name}", type=int, required=True)
    p.add_argument("--robot", required=True)
    p.add_argument("--host", required=True)
    a = p.parse_args(argv)
    layout = Layout(a.n_motor, a.n_obs, a.n_action, a.n_recurrent)
    mm = mmap.mmap(a.mailbox_fd, _sizes(layout)[2])
    head, row, pol = _views(mm, layout)
    from gvhc.robot.config import load_robot_config
    from gvhc.replay.frames import frame_from_row
    from gvhc.replay.live_view import LiveView

    try:
        view = LiveView(load_robot_config(a.robot), a.host, a.port)
    except GvhcError as e:
        os.write(a.ready_fd, f"error {e}\n".encode())
        return 2
    os.write(a.ready_fd, f"ok {view.port}\n".encode())
    os.close(a.ready_fd)
    buf = b""
    seq_row = seq_pol = 0
    n_obs = layout.n_obs
    eof = False
    while not eof:
        ready, _, _ = select.select([a.event_fd], [], [], 1.0 / POLL_HZ)
        if ready:
            chunk = os.read(a.event_fd, 1 << 16)
            eof = not chunk
            buf += chunk
            *lines, buf = buf.split(b"\n")
            for line in lines:
                view.event(json.loads(line))
        seq_pol, p_data = _read_consistent(head, 1, pol, seq_pol)
        if p_data is not None:
            view.publish_policy(float(p_data[0]), int(p_data[1]), p_data[2 : 2 + n_obs], p_data[2 + n_obs :])
        seq_row, r_data = _read_consistent(head, 0, row, seq_row)
        if r_data is not None:
            view.publish(frame_from_row(layout, r_data))
    view.close()
    return 0


if __name__ == "__main__":
    sys.exit(_child_main(sys.argv[1:]))
