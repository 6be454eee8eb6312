"""The one entrance of every velocity command: CLI, remote, keyboard, Zenoh, path follower, scripts.

Whoever sets the command calls ``set(v, source)``; the policy reads ``value``. Non-finite input is refused
(the previous command stays, the refusal is reported as a safety event); each axis is clamped to the
policy's own range, asymmetric where the policy's is; ``value`` moves towards the accepted command at most
``max_rate`` per second, so no input can make the policy see a step larger than one tick's worth.
"""

from __future__ import annotations

import math

import numpy as np

AXES = ("vx", "vy", "wz")


class VelocityCommand:
    """lo, hi: (3,) range per axis (vx [m/s], vy [m/s], wz [rad/s]); max_rate: (3,) [unit/s] how fast
    ``value`` may change; default: (3,) the command before anyone sets one (clamped into the range)."""

    def __init__(self, lo, hi, max_rate, default=(0.0, 0.0, 0.0)) -> None:
        self.lo = np.asarray(lo, dtype=np.float64).copy()
        self.hi = np.asarray(hi, dtype=np.float64).copy()
        self.max_rate = np.asarray(max_rate, dtype=np.float64).copy()
        for name, a in (("lo", self.lo), ("hi", self.hi), ("max_rate", self.max_rate)):
            if a.shape != (3,) or not np.isfinite(a).all():
                raise ValueError(f"velocity command {name}: expected 3 finite values (vx, vy, wz), got {a}")
        if (self.lo > self.hi).any() or (self.max_rate <= 0).any():
            raise ValueError(f"velocity command: range [{self.lo}, {self.hi}] or rate {self.max_rate} is empty")
        self.target = np.clip(np.asarray(default, dtype=np.float64), self.lo, self.hi)
        self.value = self.target.copy()  # (3,) what the policy reads; updated in place by advance()
        self._step = np.zeros(3)
        self._lim = np.zeros(3)
        self._lim_dt = -1.0
        self._moving = False  # value has not reached target yet (most ticks: it has, and advance is free)
        self.refused: list[dict] = []  # refusals since the last take_refusals()
        self.clamped = 0  # accepted commands that had to be clamped into the range

    def set(self, v, source: str) -> bool:
        """Accept a new command (3,) from ``source``; False (and nothing changes) when it is not finite."""
        vx, vy, wz = (float(x) for x in v)
        if not (math.isfinite(vx) and math.isfinite(vy) and math.isfinite(wz)):
            self.refused.append({"source": source, "command": [vx, vy, wz]})
            return False
        t = self.target
        t[0], t[1], t[2] = vx, vy, wz
        self._moving = True
        if not (self.lo[0] <= vx <= self.hi[0] and self.lo[1] <= vy <= self.hi[1] and self.lo[2] <= wz <= self.hi[2]):
            np.clip(t, self.lo, self.hi, out=t)
            self.clamped += 1
        return True

    def reset(self, v=(0.0, 0.0, 0.0)) -> None:
        """Jump to v (clamped) without rate limit: only for a robot at rest (engaging a policy)."""
        np.clip(np.asarray(v, dtype=np.float64), self.lo, self.hi, out=self.target)
        self.value[:] = self.target
        self._moving = False

    def advance(self, dt: float) -> None:
        """One tick of dt [s]: value moves towards the accepted command by at most max_rate * dt per axis."""
        if not self._moving:
            return
        if dt != self._lim_dt:
            np.multiply(self.max_rate, dt, out=self._lim)
            self._lim_dt = dt
        s, lim = self._step, self._lim
        np.subtract(self.target, self.value, out=s)
        if (np.abs(s) <= lim).all():
            self.value[:] = self.target
            self._moving = False
            return
        np.clip(s, -lim, lim, out=s)
        self.value += s

    def take_refusals(self) -> list[dict]:
        out, self.refused = self.refused, []
        return out


def parse_command(items: list[str] | str | None) -> tuple[float, float, float]:
    """``["vx=0.5", "wz=0.2"]`` or ``"vx=0.5,wz=0.2"`` -> (vx, vy, wz); a value that is not a finite number
    is an error naming it."""
    from gvhc.runtime.errors import ConfigError

    if not items:
        return (0.0, 0.0, 0.0)
    if isinstance(items, str):
        items = items.split(",")
    out = {"vx": 0.0, "vy": 0.0, "wz": 0.0}
    for it in items:
        for part in it.split(","):
            key, sep, val = part.strip().partition("=")
            if not sep or key not in out:
                raise ConfigError(f"--command {part!r}: expected vx=, vy= or wz= followed by a number")
            try:
                out[key] = float(val)
            except ValueError:
                raise ConfigError(f"--command {part!r}: {val!r} is not a number") from None
            if not math.isfinite(out[key]):
                raise ConfigError(f"--command {part!r}: {val!r} is not a finite number")
    return (out["vx"], out["vy"], out["wz"])
