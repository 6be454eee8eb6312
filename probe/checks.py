"""Checks before any fit: which joint each motor slot moves and which way (from torque pulses, measured against
the same pulses in the simulator), and whether the IMU reads gravity where the kinematics says."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gvhc.probe.controllers import Recording

MIN_SIMILARITY = 0.7  # |cosine| of a slot's measured response with its best simulated match, to name it
MEASURE_LAG_S = 0.004  # velocities read this long after each window edge (the command's way to the motor)


def pulse_responses(rec: Recording, windows: list[tuple[int, float, float, float]], t0: float
                    ) -> dict[int, np.ndarray]:
    """slot -> (n,) velocity response of every joint to that slot's pulse pair: the mean velocity over the +
    pulse minus the mean over the - pulse (each read MEASURE_LAG_S late), which cancels a constant drift
    (gravity on a limp limb) and is little changed by a few ms of delay. Window times are seconds from t0 on
    the recording's clock."""
    out = {}
    for slot, a, m, b in windows:
        i, j, k = (rec.index_at(t0 + x + MEASURE_LAG_S) for x in (a, m, b))
        out[slot] = rec.dq[i:j].mean(axis=0) - rec.dq[j:k].mean(axis=0)
    return out


@dataclass(frozen=True, slots=True)
class SlotFinding:
    slot: int
    moves: int | None  # the slot whose simulated response it matches best (None: nothing clear)
    sign: int  # +1 the commanded way, -1 the other way, 0 unclear
    similarity: float  # |cosine| of that match


@dataclass(frozen=True, slots=True)
class WiringCheck:
    findings: tuple[SlotFinding, ...]
    swaps: tuple[tuple[int, int], ...]  # (a, b): a's command moves b's joint and b's moves a's
    moved: tuple[tuple[int, int], ...]  # (a, b) where a moves b but b does not move a (not a plain swap)
    flipped: tuple[int, ...]  # slots whose joint moves the other way
    unclear: tuple[int, ...]

    @property
    def ok(self) -> bool:
        return not (self.swaps or self.moved or self.flipped or self.unclear)

    def correction(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(src, sign) for probe.controllers.Rewired: what undoes the faults found."""
        src, sign = np.arange(n), np.ones(n)
        for f in self.findings:
            if f.moves is not None and f.sign != 0:
                src[f.slot], sign[f.slot] = f.moves, f.sign
        return src, sign


def wiring_from_responses(measured: dict[int, np.ndarray], simulated: dict[int, np.ndarray]) -> WiringCheck:
    """Each slot's measured response matched against every slot's simulated one (cosine similarity over all
    joints' velocity responses): it moves the joint of the best match, the commanded way when positive."""
    slots = sorted(measured)
    sims = np.array([simulated[s] for s in slots])
    norms = np.linalg.norm(sims, axis=1)
    findings = []
    for s in slots:
        m = measured[s]
        nm = np.linalg.norm(m)
        if nm == 0 or not np.isfinite(nm):
            findings.append(SlotFinding(s, None, 0, 0.0))
            continue
        cos = sims @ m / np.maximum(norms * nm, 1e-12)
        k = int(np.argmax(np.abs(cos)))
        c = float(cos[k])
        if abs(c) < MIN_SIMILARITY:
            findings.append(SlotFinding(s, None, 0, abs(c)))
        else:
            findings.append(SlotFinding(s, slots[k], 1 if c > 0 else -1, abs(c)))
    moves = {f.slot: f.moves for f in findings}
    swaps, moved = [], []
    for f in findings:
        if f.moves is None or f.moves == f.slot:
            continue
        if moves.get(f.moves) == f.slot:
            if f.slot < f.moves:
                swaps.append((f.slot, f.moves))
        else:
            moved.append((f.slot, f.moves))
    return WiringCheck(tuple(findings), tuple(swaps), tuple(moved),
                       tuple(f.slot for f in findings if f.sign < 0),
                       tuple(f.slot for f in findings if f.moves is None))


@dataclass(frozen=True, slots=True)
class ImuCheck:
    ok: bool
    acc_norm: float  # [m/s^2]
    tilt_vs_attitude_deg: float  # accelerometer vs the IMU's own attitude's gravity
    tilt_vs_model_deg: float  # accelerometer vs gravity where the model's IMU mounting puts it (base upright)
    line: str


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def up_in_frame(quat_wxyz: np.ndarray) -> np.ndarray:
    """World up (0, 0, 1) in the frame of the orientation quat_wxyz (R^T e_z)."""
    w, x, y, z = quat_wxyz / np.linalg.norm(quat_wxyz)
    return np.array([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])


def imu_check(acc: np.ndarray, quat_wxyz: np.ndarray, model_up: np.ndarray, *, max_attitude_deg: float = 5.0,
              max_model_deg: float = 5.0, g: float = 9.81) -> ImuCheck:
    """acc (N, 3), quat (N, 4): the IMU while hanging still; model_up: world up in the IMU frame with the base
    upright (the model's mounting). A hanging robot's accelerometer reads +g up: along its attitude's up
    within max_attitude_deg, along the model's within max_model_deg (a gantry that hangs the robot tilted
    by more fails it too: the line says so)."""
    a, q = np.mean(acc, axis=0), np.mean(quat_wxyz, axis=0)
    norm = float(np.linalg.norm(a))
    att, mod = _angle_deg(a, up_in_frame(q)), _angle_deg(a, model_up)
    ok = abs(norm - g) < 0.1 * g and att <= max_attitude_deg and mod <= max_model_deg
    line = (f"IMU: |acc| {norm:.2f} m/s^2, {att:.1f} deg from its attitude's up, {mod:.1f} deg from the model's "
            f"up: {'ok' if ok else 'WRONG (the IMU mounting, frame or sign differs from the model, or the robot hangs tilted)'}")
    return ImuCheck(ok, norm, att, mod, line)
