"""Corruption models that imitate what learned estimators get wrong, applied to the benchmark's ground truth.

Depth: per-frame scale and shift drift (a monocular network's scale wanders), a smooth low-frequency warp
of the depth field, noise growing with depth, invalid pixels at depth edges. Masks: a limb missed (a
dilated band of the mask removed) on some frames, and whole frames missed. Seeded; writes the same file
formats so the pipeline reads a corrupted copy exactly as it reads estimator output.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True, slots=True)
class Corruption:
    scale_drift: float = 0.03  # std of the per-frame depth scale (random walk, relative)
    shift_drift_m: float = 0.02  # std of the per-frame depth shift [m]
    warp: float = 0.02  # amplitude of the smooth relative depth warp
    noise_per_m: float = 0.004  # depth noise std per metre of depth [m/m]
    edge_invalid_rel: float = 0.05  # pixels whose depth jumps by this fraction to a neighbour are invalid
    limb_miss_frames: float = 0.2  # fraction of frames whose mask misses a limb
    mask_miss_frames: float = 0.05  # fraction of frames with no mask at all
    seed: int = 0


DEFAULT = Corruption()
NONE = Corruption(0.0, 0.0, 0.0, 0.0, 10.0, 0.0, 0.0)


def corrupt_depth(points: np.ndarray, valid: np.ndarray, c: Corruption, rng: np.random.Generator
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(T, H, W, 3) camera-frame points -> corrupted copy (rays kept, depth changed), and validity."""
    T, H, W, _ = points.shape
    out = points.astype(np.float64).copy()
    ok = valid.copy()
    scale = 1.0 + np.cumsum(rng.normal(0.0, c.scale_drift / np.sqrt(max(T, 1)), T))
    shift = np.cumsum(rng.normal(0.0, c.shift_drift_m / np.sqrt(max(T, 1)), T))
    v, u = np.meshgrid(np.linspace(0, 1, H), np.linspace(0, 1, W), indexing="ij")
    for t in range(T):
        z = out[t, ..., 2]
        phase = rng.uniform(0, 2 * np.pi, 2)
        warp = 1.0 + c.warp * np.sin(2 * np.pi * u + phase[0]) * np.cos(np.pi * v + phase[1])
        z_new = (z * scale[t] + shift[t]) * warp + rng.normal(0.0, 1.0, z.shape) * c.noise_per_m * z
        z_new = np.maximum(z_new, 1e-3)
        out[t] *= (z_new / np.where(z > 1e-9, z, 1.0))[..., None]
        dz = np.zeros_like(z, dtype=bool)
        rel = np.abs(np.diff(z, axis=1)) / np.maximum(z[:, 1:], 1e-6) > c.edge_invalid_rel
        dz[:, 1:] |= rel
        dz[:, :-1] |= rel
        rel = np.abs(np.diff(z, axis=0)) / np.maximum(z[1:], 1e-6) > c.edge_invalid_rel
        dz[1:] |= rel
        dz[:-1] |= rel
        ok[t] &= ~dz
    return out.astype(np.float32), ok


def corrupt_masks(masks: np.ndarray, c: Corruption, rng: np.random.Generator) -> np.ndarray:
    """Masks with a limb-sized band removed on some frames and some frames empty."""
    out = masks.copy()
    T, H, W = masks.shape
    for t in range(T):
        r = rng.random()
        if r < c.mask_miss_frames:
            out[t] = False
        elif r < c.mask_miss_frames + c.limb_miss_frames and masks[t].any():
            v, u = np.nonzero(masks[t])
            lo = np.percentile(v, 55)  # the lower legs of a standing robot: a limb the mask misses
            out[t] &= ~((np.arange(H)[:, None] > lo) & (np.arange(W)[None, :] > np.median(u)))
    return out


def copy_benchmark(src: Path, out: Path, replaced: tuple[str, ...]) -> None:
    """The files of the benchmark folder src into out, but for those named (the copy writes its own);
    nothing when out is src (a copy corrupted further in place)."""
    out.mkdir(parents=True, exist_ok=True)
    if out.resolve() == src.resolve():
        return
    for f in src.iterdir():
        if f.is_file() and f.name not in replaced:
            shutil.copy2(f, out / f.name)



def write_corrupted(gt: Path, out: Path, c: Corruption = DEFAULT) -> Path:
    """A copy of the benchmark folder gt with corrupted geometry.npz and masks.npz (ground truth kept in gt)."""
    copy_benchmark(gt, out, ("geometry.npz", "masks.npz"))
    rng = np.random.default_rng(c.seed)
    g = np.load(gt / "geometry.npz")
    pts, ok = corrupt_depth(g["points"], g["valid"], c, rng)
    np.savez(out / "geometry.npz", points=pts, valid=ok)
    np.savez_compressed(out / "masks.npz", masks=corrupt_masks(np.load(gt / "masks.npz")["masks"], c, rng))
    (out / "corruption.json").write_text(json.dumps(asdict(c), indent=2))
    return out
