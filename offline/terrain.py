"""A height map of a scene mesh: the terrain height under any (x, y), for foot contacts and their repair.

The mesh is in the aligned world (z up, metric). Two views of it on one grid:
  * ``height(xy)``: the highest surface in each cell (cells the mesh does not cover take the nearest
    covered cell's), bilinear between cell centres: the top of whatever stands there;
  * ``surface_below(p)``: the highest surface at or below a point (plus a margin): the ground under a
    foot, which is what contacts need. A foot beside a block, or under a reconstruction artefact that
    floats above the floor, is not "on" the block or the artefact.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gvhc.runtime.errors import GvhcError


class TerrainError(GvhcError, ValueError):
    """The scene mesh is missing or empty."""


@dataclass(frozen=True)
class HeightMap:
    """Heights z (ny, nx) [m] on a grid: cell (i, j) centred at (x0 + j cell, y0 + i cell).

    layer_code (K,) sorted and layer_z (K,): every surface sample as ``cell index + fraction of its height``
    (the fraction ``(z - z_lo) / z_span`` in [0, 1)), for :meth:`surface_below`.
    """

    z: np.ndarray
    x0: float
    y0: float
    cell: float
    layer_code: np.ndarray | None = None
    layer_z: np.ndarray | None = None
    z_lo: float = 0.0
    z_span: float = 1.0
    margin_m: float = 0.1  # a sole this far below a surface still stands on it (sunk, to be repaired)

    def height(self, xy: np.ndarray) -> np.ndarray:
        """(...,) terrain height [m] at points xy (..., 2) (clamped to the grid's border beyond it)."""
        ny, nx = self.z.shape
        fx = np.clip((xy[..., 0] - self.x0) / self.cell, 0.0, nx - 1.0)
        fy = np.clip((xy[..., 1] - self.y0) / self.cell, 0.0, ny - 1.0)
        j0 = np.minimum(fx.astype(np.int64), nx - 2) if nx > 1 else np.zeros_like(fx, dtype=np.int64)
        i0 = np.minimum(fy.astype(np.int64), ny - 2) if ny > 1 else np.zeros_like(fy, dtype=np.int64)
        ax, ay = fx - j0, fy - i0
        j1, i1 = np.minimum(j0 + 1, nx - 1), np.minimum(i0 + 1, ny - 1)
        z = self.z
        return ((1 - ay) * ((1 - ax) * z[i0, j0] + ax * z[i0, j1]) + ay * ((1 - ax) * z[i1, j0] + ax * z[i1, j1]))

    def surface_below(self, p_w: np.ndarray) -> np.ndarray:
        """(...,) height [m] of the highest surface at or below each point p_w (..., 3) + margin_m.

        Looks in the point's cell, then its 8 neighbours; where none has a surface that low, the cell's top
        (:meth:`height`) is taken.
        """
        top = self.height(p_w[..., :2])
        if self.layer_code is None:
            return top
        ny, nx = self.z.shape
        flat = p_w.reshape(-1, 3)
        j = np.clip(np.rint((flat[:, 0] - self.x0) / self.cell).astype(np.int64), 0, nx - 1)
        i = np.clip(np.rint((flat[:, 1] - self.y0) / self.cell).astype(np.int64), 0, ny - 1)
        frac = np.clip((flat[:, 2] + self.margin_m - self.z_lo) / self.z_span, 0.0, 1.0 - 1e-9)
        best = np.full(len(flat), -np.inf)
        for di, dj in ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1)):
            ii, jj = i + di, j + dj
            inside = (ii >= 0) & (ii < ny) & (jj >= 0) & (jj < nx)
            key = np.where(inside, ii * nx + jj, -1)
            k = np.searchsorted(self.layer_code, key + frac, side="right") - 1
            ok = inside & (k >= 0) & (np.floor(self.layer_code[np.maximum(k, 0)]) == key)
            z = np.where(ok, self.layer_z[np.maximum(k, 0)], -np.inf)
            if di == 0 and dj == 0:
                best = z
            else:
                best = np.where(np.isfinite(best), best, np.maximum(best, z))
        best = best.reshape(p_w.shape[:-1])
        return np.where(np.isfinite(best), best, top)

    def clearance(self, p_w: np.ndarray) -> np.ndarray:
        """(...,) height of points p_w (..., 3) above the ground under them [m] (negative: sunk into it)."""
        return p_w[..., 2] - self.surface_below(p_w)


def height_map(vertices: np.ndarray, faces: np.ndarray, cell: float = 0.01,
               bounds: tuple[np.ndarray, np.ndarray] | None = None, seed: int = 0) -> HeightMap:
    """Rasterise a triangle mesh (vertices (V, 3), faces (F, 3)) into a :class:`HeightMap`.

    bounds: optional (xy_min (2,), xy_max (2,)) window [m]; default the mesh's extent. Small triangles are
    sampled at several points per cell (barycentric samples); large ones (a floor made of two triangles)
    are rasterised exactly over the cells of their bounding box.
    """
    from scipy import ndimage

    if len(faces) == 0:
        raise TerrainError("scene mesh: no triangles")
    tri = vertices[faces]  # (F, 3, 3)
    if bounds is None:
        lo, hi = vertices[:, :2].min(axis=0), vertices[:, :2].max(axis=0)
    else:
        lo, hi = np.asarray(bounds[0], dtype=np.float64), np.asarray(bounds[1], dtype=np.float64)
    nx, ny = int(np.ceil((hi[0] - lo[0]) / cell)) + 1, int(np.ceil((hi[1] - lo[1]) / cell)) + 1
    tlo, thi = tri[:, :, :2].min(axis=1), tri[:, :, :2].max(axis=1)
    inside = np.all(thi >= lo - cell, axis=1) & np.all(tlo <= hi + cell, axis=1)
    tri, tlo, thi = tri[inside], tlo[inside], thi[inside]
    z = np.full(ny * nx, -np.inf)
    layer_keys, layer_zs = [], []
    cells = np.prod(np.ceil((np.minimum(thi, hi) - np.maximum(tlo, lo)) / cell) + 1, axis=1)
    big = cells > 256
    for t in tri[big]:  # exact: the barycentric plane over the cells of the bounding box
        j0, i0 = np.floor((np.maximum(t[:, :2].min(0), lo) - lo) / cell).astype(int)
        j1, i1 = np.ceil((np.minimum(t[:, :2].max(0), hi) - lo) / cell).astype(int)
        jj, ii = np.meshgrid(np.arange(max(j0, 0), min(j1, nx - 1) + 1), np.arange(max(i0, 0), min(i1, ny - 1) + 1))
        x, y = lo[0] + jj * cell, lo[1] + ii * cell
        (ax, ay, az), (bx, by, bz), (cx, cy, cz) = t
        det = (by - cy) * (ax - cx) + (cx - bx) * (ay - cy)
        if abs(det) < 1e-12:
            continue  # vertical triangle: its edges reach the map through the small-triangle path's samples
        l1 = ((by - cy) * (x - cx) + (cx - bx) * (y - cy)) / det
        l2 = ((cy - ay) * (x - cx) + (ax - cx) * (y - cy)) / det
        l3 = 1 - l1 - l2
        eps = 0.5 * cell / max(np.ptp(t[:, 0]), np.ptp(t[:, 1]), cell)
        ok = (l1 >= -eps) & (l2 >= -eps) & (l3 >= -eps)
        kk, zz = ii[ok] * nx + jj[ok], l1[ok] * az + l2[ok] * bz + l3[ok] * cz
        np.maximum.at(z, kk, zz)
        layer_keys.append(kk)
        layer_zs.append(zz)
    small = tri[~big]
    if len(small):
        area = 0.5 * np.linalg.norm(np.cross(small[:, 1] - small[:, 0], small[:, 2] - small[:, 0]), axis=1)
        span = np.max(np.linalg.norm(small[:, :, :2] - small[:, [1, 2, 0], :2], axis=2), axis=1)
        # samples per triangle: enough for its area and its longest edge at half-cell spacing
        k = np.maximum(1, np.ceil(np.maximum(4 * area / cell ** 2, 2 * span / cell))).astype(np.int64)
        rng = np.random.default_rng(seed)
        owner = np.repeat(np.arange(len(small)), k)
        a, b = rng.random(len(owner)), rng.random(len(owner))
        flip = a + b > 1
        a[flip], b[flip] = 1 - a[flip], 1 - b[flip]
        t = small[owner]
        p = t[:, 0] + a[:, None] * (t[:, 1] - t[:, 0]) + b[:, None] * (t[:, 2] - t[:, 0])
        p = np.concatenate([p, small.reshape(-1, 3)])
        keep = np.all(p[:, :2] >= lo - 0.5 * cell, axis=1) & np.all(p[:, :2] <= hi + 0.5 * cell, axis=1)
        p = p[keep]
        j = np.clip(np.rint((p[:, 0] - lo[0]) / cell).astype(np.int64), 0, nx - 1)
        i = np.clip(np.rint((p[:, 1] - lo[1]) / cell).astype(np.int64), 0, ny - 1)
        np.maximum.at(z, i * nx + j, p[:, 2])
        layer_keys.append(i * nx + j)
        layer_zs.append(p[:, 2])
    keys = np.concatenate(layer_keys) if layer_keys else np.zeros(0, dtype=np.int64)
    zs = np.concatenate(layer_zs) if layer_zs else np.zeros(0)
    z_lo = float(zs.min()) - 1.0 if len(zs) else 0.0
    z_span = float(zs.max() - z_lo) + 2.0 if len(zs) else 1.0
    code = keys + (zs - z_lo) / z_span
    order = np.argsort(code, kind="stable")
    z = z.reshape(ny, nx)
    empty = ~np.isfinite(z)
    if empty.all():
        raise TerrainError("scene mesh: no surface inside the requested window")
    if empty.any():
        idx = ndimage.distance_transform_edt(empty, return_distances=False, return_indices=True)
        z = z[idx[0], idx[1]]
    return HeightMap(z, float(lo[0]), float(lo[1]), cell, code[order], zs[order], z_lo, z_span)


def load_height_map(path: Path, cell: float = 0.01, bounds: tuple[np.ndarray, np.ndarray] | None = None
                    ) -> HeightMap:
    """:func:`height_map` of a mesh file (STL, PLY), optionally over an (xy_min, xy_max) window."""
    import trimesh

    if not path.is_file():
        raise TerrainError(f"{path}: missing (the scene mesh; run gvhc reconstruct)")
    mesh = trimesh.load(path, force="mesh")
    return height_map(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces), cell, bounds)
