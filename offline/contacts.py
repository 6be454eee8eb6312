"""Foot contacts from foot height above the terrain and foot speed.

A foot is in contact where its lowest sole point is within ``height_m`` of the terrain and its sole
moves slower than ``speed_mps``; contact runs shorter than ``min_s`` are dropped and gaps shorter than
``fill_s`` filled (a foot does not touch down for one frame). Sole points: the foot collision capsules'
end points, lowered by the capsule radius (:meth:`safety.pin_model.PinModel.foot_points`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gvhc.offline.terrain import HeightMap
from gvhc.robot.pin_model import PinModel


@dataclass(frozen=True)
class ContactConfig:
    height_m: float = 0.03
    speed_mps: float = 0.6
    smooth_s: float = 0.06  # the sole trajectory is smoothed (Gaussian, this std) before its speed is taken
    min_s: float = 0.06
    fill_s: float = 0.06


def sole_points(pin_model: PinModel, q_pin: np.ndarray) -> np.ndarray:
    """(T, F, k, 3) world sole points [m] of each foot (cfg.foot_bodies order) for configurations (T, nq)."""
    feet = pin_model.cfg.foot_bodies
    out = []
    for q in q_pin:
        fp = pin_model.foot_points(q)
        out.append(np.stack([fp[f] for f in feet]))
    return np.array(out)


def foot_clearance(soles: np.ndarray, terrain: HeightMap) -> np.ndarray:
    """(T, F) height of each foot's lowest sole point above the terrain [m] from soles (T, F, k, 3)."""
    return terrain.clearance(soles).min(axis=-1)


def foot_speed(soles: np.ndarray, fps: float, smooth_s: float = 0.0) -> np.ndarray:
    """(T, F) speed [m/s] of each foot's sole centre, central differences (one-sided at the ends).

    smooth_s: std [s] of a Gaussian smoothing of the trajectory first (estimated feet jitter from frame to
    frame, which finite differences turn into speed).
    """
    from scipy.ndimage import gaussian_filter1d

    centre = soles.mean(axis=2)
    if len(centre) < 2:
        return np.zeros(centre.shape[:2])
    if smooth_s > 0:
        centre = gaussian_filter1d(centre, smooth_s * fps, axis=0, mode="nearest")
    return np.linalg.norm(np.gradient(centre, 1.0 / fps, axis=0), axis=-1)


def _runs(x: np.ndarray) -> list[tuple[int, int, bool]]:
    """[(start, stop, value)] of the constant runs of a 1-D bool array."""
    if len(x) == 0:
        return []
    edges = np.flatnonzero(np.diff(x.astype(np.int8))) + 1
    starts = np.concatenate([[0], edges])
    stops = np.concatenate([edges, [len(x)]])
    return [(int(a), int(b), bool(x[a])) for a, b in zip(starts, stops)]


def clean_runs(x: np.ndarray, min_on: int, min_off: int) -> np.ndarray:
    """1-D bool with inner off-gaps shorter than min_off filled, then on-runs shorter than min_on dropped."""
    y = np.array(x, dtype=bool)
    for a, b, v in _runs(y):
        if not v and 0 < a and b < len(y) and b - a < min_off:
            y[a:b] = True
    for a, b, v in _runs(y):
        if v and b - a < min_on:
            y[a:b] = False
    return y


def detect_contacts(clearance: np.ndarray, speed: np.ndarray, fps: float, cfg: ContactConfig = ContactConfig()
                    ) -> np.ndarray:
    """(T, F) bool contacts from clearance (T, F) [m] and speed (T, F) [m/s] sampled at fps."""
    raw = (clearance < cfg.height_m) & (speed < cfg.speed_mps)
    min_on = max(1, int(round(cfg.min_s * fps)))
    min_off = max(1, int(round(cfg.fill_s * fps)))
    return np.stack([clean_runs(raw[:, k], min_on, min_off) for k in range(raw.shape[1])], axis=1)
