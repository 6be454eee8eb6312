"""Jerk-limited setpoints between policy updates (ruckig, online, one update per tick)."""

from __future__ import annotations

import numpy as np
from ruckig import InputParameter, OutputParameter, Result, Ruckig

from gvhc.runtime.policy_config import SmoothingConfig


class RuckigSmoother:
    """Follows a piecewise-constant target q (n,) [rad] with bounded velocity, acceleration and jerk."""

    def __init__(self, n: int, dt: float, cfg: SmoothingConfig) -> None:
        self._otg = Ruckig(n, dt)
        self._inp = InputParameter(n)
        self._out = OutputParameter(n)
        self._inp.max_velocity = [cfg.max_velocity] * n
        self._inp.max_acceleration = [cfg.max_acceleration] * n
        self._inp.max_jerk = [cfg.max_jerk] * n
        self._inp.target_velocity = [0.0] * n
        self._inp.target_acceleration = [0.0] * n
        self._n = n
        self._q = np.zeros(n)

    def reset(self, q_now: np.ndarray) -> None:
        self._inp.current_position = q_now.tolist()
        self._inp.current_velocity = [0.0] * self._n
        self._inp.current_acceleration = [0.0] * self._n
        self._inp.target_position = q_now.tolist()

    def set_target(self, q_target: np.ndarray) -> None:
        self._inp.target_position = q_target.tolist()

    def step(self) -> np.ndarray:
        """The next setpoint (n,); the returned array is reused."""
        res = self._otg.update(self._inp, self._out)
        if res not in (Result.Working, Result.Finished):
            raise RuntimeError(f"smoother: ruckig failed ({res.name})")
        self._out.pass_to_input(self._inp)
        self._q[:] = self._out.new_position
        return self._q
