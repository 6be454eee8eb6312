"""Operator inputs for dry runs: the keyboard and a Zenoh key, as alternatives to the G1's remote.

Both feed the same two things as the remote: mode requests to the mode machine and the (3,) velocity
command the policy reads. Their input arrives on other threads and is applied in ``poll`` on the tick.

Keyboard (one character per key, stdin or any text stream): ``s`` STAND, ``r`` RUN, space or ``d`` DAMP,
``p`` PASSIVE; ``w``/``x`` vx +-step, ``a``/``z`` vy +-step, ``q``/``e`` wz +-step, ``0`` zero command.
Zenoh: ``gvhc/operator/velocity`` carries JSON ``{"vx": .., "vy": .., "wz": ..}``; ``gvhc/operator/mode``
a mode name (``stand``, ``run``, ``damp``, ``passive``).
"""

from __future__ import annotations

import json
import threading
from typing import TextIO

import numpy as np

from gvhc.controllers.velocity_command import VelocityCommand
from gvhc.runtime.contracts import Machine
from gvhc.runtime.records import Mode, RobotState

KEY_VELOCITY = "gvhc/operator/velocity"
KEY_MODE = "gvhc/operator/mode"
_MODE_KEYS = {"s": Mode.STAND, "r": Mode.RUN, "d": Mode.DAMP, " ": Mode.DAMP, "p": Mode.PASSIVE}
_STEP_KEYS = {"w": (0, 1), "x": (0, -1), "a": (1, 1), "z": (1, -1), "q": (2, 1), "e": (2, -1)}


class _Inbox:
    """Mode requests and a velocity command handed from an input thread to the tick."""

    def __init__(self, command: VelocityCommand | None, max_cmd: np.ndarray) -> None:
        self.command = command
        self.max_cmd = np.asarray(max_cmd, dtype=np.float64)
        self.source = type(self).__name__
        self._lock = threading.Lock()
        self._modes: list[tuple[Mode, str]] = []
        self._velocity: np.ndarray | None = None

    def mode(self, mode: Mode, reason: str) -> None:
        with self._lock:
            self._modes.append((mode, reason))

    def velocity(self, v: np.ndarray) -> None:
        with self._lock:  # checked and clamped on the tick, by the command itself
            self._velocity = np.asarray(v, dtype=np.float64)

    def poll(self, t: float, machine: Machine, state: RobotState | None = None) -> None:
        with self._lock:
            modes, self._modes = self._modes, []
            v, self._velocity = self._velocity, None
        for mode, reason in modes:
            if mode == Mode.DAMP:
                machine.force(Mode.DAMP, reason)
            else:
                machine.request(mode, reason)
        if v is not None and self.command is not None:
            self.command.set(v, self.source)


class KeyboardOperator(_Inbox):
    """Reads single characters from ``stream`` (default: stdin) on a daemon thread."""

    def __init__(self, command: VelocityCommand | None, max_cmd, step: float = 0.1,
                 stream: TextIO | None = None) -> None:
        super().__init__(command, max_cmd)
        import sys

        self.step = step
        self._v = np.zeros(3) if command is None else command.value.copy()
        self._lo = -self.max_cmd if command is None else command.lo
        self._hi = self.max_cmd if command is None else command.hi
        self._stream = stream or sys.stdin
        threading.Thread(target=self._read, name="gvhc-keyboard", daemon=True).start()

    def _read(self) -> None:
        while True:
            ch = self._stream.read(1)
            if not ch:
                return
            self.key(ch)

    def key(self, ch: str) -> None:
        ch = ch.lower()
        if ch in _MODE_KEYS:
            self.mode(_MODE_KEYS[ch], f"keyboard {ch!r}")
        elif ch in _STEP_KEYS:
            i, sign = _STEP_KEYS[ch]
            self._v[i] += sign * self.step
            np.clip(self._v, self._lo, self._hi, out=self._v)  # holding a key never winds up past the range
            self.velocity(self._v.copy())
        elif ch == "0":
            self._v[:] = 0.0
            self.velocity(self._v.copy())


class ZenohOperator(_Inbox):
    """Subscribes the operator keys on an open ``ZenohTransport`` (or any object with ``subscribe_bytes``)."""

    def __init__(self, transport, command: VelocityCommand | None, max_cmd) -> None:
        super().__init__(command, max_cmd)
        transport.subscribe_bytes(KEY_VELOCITY, self._on_velocity)
        transport.subscribe_bytes(KEY_MODE, self._on_mode)
        self.rejected: list[str] = []  # malformed messages, kept for the log and tests

    def _on_velocity(self, payload: bytes) -> None:
        try:
            d = json.loads(payload)
            self.velocity(np.array([float(d.get("vx", 0.0)), float(d.get("vy", 0.0)), float(d.get("wz", 0.0))]))
        except (ValueError, TypeError, AttributeError) as e:
            self.rejected.append(f"{KEY_VELOCITY}: {payload[:80]!r}: {e}")

    def _on_mode(self, payload: bytes) -> None:
        text = payload.decode(errors="replace").strip()
        name = text.upper()
        if name in Mode.__members__ and name != "ESTOP":
            self.mode(Mode[name], f"zenoh {KEY_MODE}")
        else:
            self.rejected.append(f"{KEY_MODE}: unknown mode {text!r}; valid: stand, run, damp, passive")
