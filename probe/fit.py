"""The fits, pure functions of arrays (unit-tested on synthetic signals without a simulator).

Per joint, over its excitation segment:
- ``fit_delay``: the command-to-state delay [ticks]: the shift of the command sequence that best explains the
  measured torque as the motor law kp (q* - q) + kd (dq* - dq) + tau_ff of the command then in force (q, dq:
  the state one sample before the torque's: a state reports the torque applied over the step that led to it,
  as the G1's tau_est and MuJoCo's actuator force do);
- ``fit_tracking``: at that shift, how much of the commanded kp and kd the motor applies (effective gains);
- ``fit_dynamics``: what the rigid-body model leaves of the motor torque, as armature * ddq + viscous * dq +
  Coulomb * sign(dq).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class DelayFit:
    shift_ticks: float  # the best integer shift plus the fraction of a tick the best mixture with a neighbour says
    rms: float  # torque error at the best integer shift [N m]
    errors: tuple[float, ...]  # rms per integer shift 0 .. max_shift


def previous(x: np.ndarray) -> np.ndarray:
    """x one sample later: out[k] = x[k - 1] (out[0] = x[0])."""
    out = np.empty_like(x)
    out[1:], out[0] = x[:-1], x[0]
    return out


def command_index(tick: np.ndarray, shift: int) -> np.ndarray:
    """(N,) for each sample k, the index of the last command computed from a state at least ``shift`` robot
    ticks older (tick: the robot tick of each sample's state, non-decreasing; a command is computed from its
    sample's state); -1 where there is none. On the robot's own clock, so the runtime's jitter (a state read
    a tick late, a tick skipped) does not blur the delay."""
    return np.searchsorted(tick, tick - shift, side="right") - 1


def _law(cmd: np.ndarray, q: np.ndarray, dq: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Motor torque of each sample under the command cmd[idx] (rows q*, dq*, tau, kp, kd)."""
    c = cmd[np.maximum(idx, 0)]
    return c[:, 3] * (c[:, 0] - q) + c[:, 4] * (c[:, 1] - dq) + c[:, 2]


def fit_delay(cmd: np.ndarray, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, use: np.ndarray,
              max_shift: int = 20, tick: np.ndarray | None = None) -> DelayFit:
    """cmd (N, 5): the command sent at each sample; q, dq, tau (N,): the state read there; use (N,) bool:
    samples to count (each the robot tick after the one before, inside the segment); tick (N,): the robot
    ticks of the states (None: one per sample). The shift is in robot ticks."""
    q, dq = previous(q), previous(dq)
    N = q.shape[0]
    if N <= max_shift + 2:
        raise ValueError(f"fit_delay: {N} samples, need more than max_shift + 2 = {max_shift + 2}")
    tick = np.arange(N) if tick is None else np.asarray(tick)
    first = np.searchsorted(tick, tick[0] + max_shift)  # every shift has a command from here on
    u = use.copy()
    u[:first] = False
    errs = []
    for s in range(max_shift + 1):
        e = (tau - _law(cmd, q, dq, command_index(tick, s)))[u]
        errs.append(float(np.sqrt(np.mean(e * e))) if e.size else float("inf"))
    E = np.array(errs)
    k = int(np.argmin(E))
    # the sub-tick part: the best mixture of the commands k and k +- 1 ticks back (a command that reaches the
    # motors a tick late a fraction f of the time is a mean delay of k + f)
    law_k = _law(cmd, q, dq, command_index(tick, k))[u]
    r = tau[u] - law_k
    shift, best = float(k), float(r @ r)
    for side in (-1, 1):
        if 0 <= k + side <= max_shift:
            delta = _law(cmd, q, dq, command_index(tick, k + side))[u] - law_k
            dd = float(delta @ delta)
            if dd > 0:
                f = min(max(float(r @ delta) / dd, 0.0), 1.0)
                left = float((r - f * delta) @ (r - f * delta))
                if left < best:
                    shift, best = k + side * f, left
    return DelayFit(shift, float(E[k]), tuple(errs))


@dataclass(frozen=True, slots=True)
class TrackingFit:
    kp_scale: float  # applied kp / commanded kp
    kd_scale: float
    rms: float


def fit_tracking(cmd: np.ndarray, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, use: np.ndarray,
                 shift: int, ambiguity: float = 0.05, tick: np.ndarray | None = None) -> TrackingFit:
    """Least squares of tau - tau_ff on kp (q* - q) and kd (dq* - dq), the command ``shift`` robot ticks
    earlier (q, dq one sample before tau's, as in fit_delay). A command reaches the motors a tick earlier or
    later now and then (two clocks, a wire between): samples whose law differs between shift and shift + 1
    by more than ``ambiguity`` x the torque's rms are left out (the ticks right after a step, the chirp's
    fastest ticks)."""
    q, dq = previous(q), previous(dq)
    N = q.shape[0]
    tick = np.arange(N) if tick is None else np.asarray(tick)
    idx, idx_late = command_index(tick, shift), command_index(tick, shift + 1)
    scale = float(np.sqrt(np.mean(tau[use] ** 2))) or 1.0
    ok = use & (idx_late >= 0)
    u = ok & (np.abs(_law(cmd, q, dq, idx_late) - _law(cmd, q, dq, idx)) <= ambiguity * scale)
    if u.sum() < 10:
        u = ok
    c = cmd[np.maximum(idx, 0)]
    A = np.stack([c[:, 3] * (c[:, 0] - q), c[:, 4] * (c[:, 1] - dq)], axis=1)[u]
    y = (tau - c[:, 2])[u]
    x, *_ = np.linalg.lstsq(A, y, rcond=None)
    r = y - A @ x
    return TrackingFit(float(x[0]), float(x[1]), float(np.sqrt(np.mean(r * r))))


@dataclass(frozen=True, slots=True)
class DynamicsFit:
    armature: float  # [kg m^2] beyond the rigid-body model's inertia
    viscous: float  # [N m s/rad]
    coulomb: float  # [N m]
    rms: float  # [N m] what the three leave
    samples: int


def fit_dynamics(residual: np.ndarray, ddq: np.ndarray, dq: np.ndarray, dq_next: np.ndarray,
                 v_min: float = 0.5) -> DynamicsFit:
    """residual = motor torque - rigid-body inverse dynamics (N,), with the joint's acceleration ddq over the
    step from velocity dq to dq_next. Samples slower than v_min are left out: stiction is no sign(dq), and a
    simulator's friction is soft near zero speed (MuJoCo's frictionloss reaches its value only beyond ~0.5 rad/s
    at these gains).
    Viscous friction against dq_next: a simulator integrates damping implicitly. Negative values clip to 0
    (each refitted without the clipped term)."""
    u = np.abs(dq) > v_min
    cols = {"armature": ddq[u], "viscous": dq_next[u], "coulomb": np.sign(dq[u])}
    y = residual[u]
    if y.size < 10:
        raise ValueError(f"fit_dynamics: {y.size} samples faster than {v_min} rad/s; need 10 (a larger excitation)")
    names = list(cols)
    while True:
        A = np.stack([cols[k] for k in names], axis=1)
        x, *_ = np.linalg.lstsq(A, y, rcond=None)
        neg = [k for k, v in zip(names, x) if v < 0]
        if not neg or len(names) == 1:
            break
        names.remove(neg[0])
    vals = dict.fromkeys(cols, 0.0) | {k: max(float(v), 0.0) for k, v in zip(names, x)}
    r = y - A @ x
    return DynamicsFit(vals["armature"], vals["viscous"], vals["coulomb"], float(np.sqrt(np.mean(r * r))), int(y.size))
