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
    shift_ticks: float  # sub-tick (parabola through the best integer shift and its neighbours)
    rms: float  # torque error at the best integer shift [N m]
    errors: tuple[float, ...]  # rms per integer shift 0 .. max_shift


def previous(x: np.ndarray) -> np.ndarray:
    """x one sample later: out[k] = x[k - 1] (out[0] = x[0])."""
    out = np.empty_like(x)
    out[1:], out[0] = x[:-1], x[0]
    return out


def _law(cmd: np.ndarray, q: np.ndarray, dq: np.ndarray, s: int) -> np.ndarray:
    """Motor torque for samples s.. with the command s ticks earlier: cmd (N, 5) rows q*, dq*, tau, kp, kd."""
    c = cmd[: cmd.shape[0] - s] if s else cmd
    return c[:, 3] * (c[:, 0] - q[s:]) + c[:, 4] * (c[:, 1] - dq[s:]) + c[:, 2]


def fit_delay(cmd: np.ndarray, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, use: np.ndarray,
              max_shift: int = 20) -> DelayFit:
    """cmd (N, 5): the command sent at each tick; q, dq, tau (N,): the state read at each tick; use (N,) bool:
    samples to count (fresh states inside the segment)."""
    q, dq = previous(q), previous(dq)
    N = q.shape[0]
    if N <= max_shift + 2:
        raise ValueError(f"fit_delay: {N} samples, need more than max_shift + 2 = {max_shift + 2}")
    errs = []
    for s in range(max_shift + 1):
        u = use[max_shift:]
        e = (tau[max_shift:] - _law(cmd, q, dq, s)[max_shift - s:])[u]
        errs.append(float(np.sqrt(np.mean(e * e))) if e.size else float("inf"))
    E = np.array(errs)
    k = int(np.argmin(E))
    shift = float(k)
    if 0 < k < max_shift:
        a, b, c = E[k - 1] ** 2, E[k] ** 2, E[k + 1] ** 2
        den = a - 2 * b + c
        if den > 0:
            shift = k + 0.5 * (a - c) / den
    return DelayFit(shift, float(E[k]), tuple(errs))


@dataclass(frozen=True, slots=True)
class TrackingFit:
    kp_scale: float  # applied kp / commanded kp
    kd_scale: float
    rms: float


def fit_tracking(cmd: np.ndarray, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, use: np.ndarray,
                 shift: int, ambiguity: float = 0.05) -> TrackingFit:
    """Least squares of tau - tau_ff on kp (q* - q) and kd (dq* - dq), the command ``shift`` ticks earlier (q, dq
    one sample before tau's, as in fit_delay). A command reaches the motors a tick earlier or later now and then
    (two clocks, a wire between): samples whose law differs between shift and shift + 1 by more than
    ``ambiguity`` x the torque's rms are left out (the ticks right after a step, the chirp's fastest ticks)."""
    q, dq = previous(q), previous(dq)
    N = q.shape[0]
    s = shift
    k = slice(s + 1, N)  # samples m with a command at shift s (cmd[m - s]) and at shift s + 1 (cmd[m - s - 1])
    c, c_late = cmd[1 : N - s], cmd[: N - s - 1]

    def law(x: np.ndarray) -> np.ndarray:
        return x[:, 3] * (x[:, 0] - q[k]) + x[:, 4] * (x[:, 1] - dq[k]) + x[:, 2]

    scale = float(np.sqrt(np.mean(tau[k][use[k]] ** 2))) or 1.0
    u = use[k] & (np.abs(law(c_late) - law(c)) <= ambiguity * scale)
    if u.sum() < 10:
        u = use[k]
    A = np.stack([c[:, 3] * (c[:, 0] - q[k]), c[:, 4] * (c[:, 1] - dq[k])], axis=1)[u]
    y = (tau[k] - c[:, 2])[u]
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
