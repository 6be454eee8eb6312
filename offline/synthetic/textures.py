"""Procedural textures of the benchmark scenes, (size, size, 3) uint8 RGB, seeded.

``blotches`` is the project's original floor: non-periodic, which optical flow cannot alias. The periodic ones
(``tiles``, ``bricks``, ``grid``) are there because real rooms have them and flow aliases them by whole
periods at large frame gaps: a match that is consistent, confident and wrong. ``plain`` is a textureless
surface (flow has nothing to hold on to there).
"""

from __future__ import annotations

import numpy as np

from gvhc.runtime.errors import ConfigError


def _rgb(lum: np.ndarray, tint: tuple[float, float, float]) -> np.ndarray:
    return np.clip(lum[..., None] * np.asarray(tint)[None, None, :] * 255, 0, 255).astype(np.uint8)


def blotches(size: int, rng: np.random.Generator) -> np.ndarray:
    """8-px blotches over fine noise: texture everywhere, no period."""
    coarse = np.kron(rng.random((size // 8, size // 8)), np.ones((8, 8)))
    return _rgb(0.35 + 0.35 * coarse + 0.15 * rng.random((size, size)), (0.9, 1.0, 1.05))


def tiles(size: int, rng: np.random.Generator, per_side: int = 4, grout_px: int = 4) -> np.ndarray:
    """A checker of two tones with grout lines: ``per_side`` tiles across, nearly identical tile to tile
    (a little glaze noise, a 2 % tone jitter), the aliasing case."""
    period = size // per_side
    v, u = np.mgrid[0:size, 0:size]
    checker = ((u // period + v // period) % 2).astype(float)
    tone = rng.normal(0.0, 0.02, (per_side, per_side))[v // period % per_side, u // period % per_side]
    lum = 0.42 + 0.3 * checker + tone + 0.03 * rng.standard_normal((size, size))
    grout = (u % period < grout_px) | (v % period < grout_px)
    lum[grout] = 0.25
    return _rgb(lum, (1.0, 0.97, 0.9))


def bricks(size: int, rng: np.random.Generator, rows: int = 16, per_row: int = 8, mortar_px: int = 3) -> np.ndarray:
    """Running-bond bricks: each row shifted half a brick, a slight colour spread, mortar joints."""
    h, w = size // rows, size // per_row
    v, u = np.mgrid[0:size, 0:size]
    row = v // h
    shifted = u + (row % 2) * (w // 2)
    col = shifted // w
    spread = rng.normal(0.0, 0.04, (rows + 1, per_row + 2))[row % (rows + 1), col % (per_row + 2)]
    lum = 0.55 + spread + 0.05 * rng.standard_normal((size, size))
    mortar = (v % h < mortar_px) | (shifted % w < mortar_px)
    lum[mortar] = 0.8
    return _rgb(lum, (0.85, 0.45, 0.35))


def grid(size: int, rng: np.random.Generator, per_side: int = 8, line_px: int = 3) -> np.ndarray:
    """Thin dark lines on a light ground, a square grid (pegboard, ceiling panels, shelving)."""
    period = size // per_side
    v, u = np.mgrid[0:size, 0:size]
    lum = 0.75 + 0.02 * rng.standard_normal((size, size))
    lum[(u % period < line_px) | (v % period < line_px)] = 0.2
    return _rgb(lum, (0.95, 0.95, 1.0))


def plain(size: int, rng: np.random.Generator) -> np.ndarray:
    """A uniform surface (painted wall, plain mat), only a trace of noise below one 8-bit level."""
    return _rgb(0.6 + 0.001 * rng.standard_normal((size, size)), (0.92, 0.92, 0.9))


TEXTURES = {"blotches": blotches, "tiles": tiles, "bricks": bricks, "grid": grid, "plain": plain}


def texture(name: str, size: int, seed: int) -> np.ndarray:
    """The named texture, (size, size, 3) uint8."""
    if name not in TEXTURES:
        raise ConfigError(f"texture {name!r}: known textures: {', '.join(TEXTURES)}")
    return TEXTURES[name](size, np.random.default_rng(seed))
