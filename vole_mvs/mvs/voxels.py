"""Occupancy grids of closed meshes, and closed meshes of occupancy grids."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy import ndimage
from skimage.measure import marching_cubes

from vole_mvs.mvs.refine import signed_volume_m3


@dataclass(frozen=True)
class Grid:
    """An axis-aligned voxel grid: voxel (i, j, k) has its centre at origin + h (i, j, k)."""

    origin: np.ndarray
    h: float
    shape: tuple[int, int, int]

    @classmethod
    def around(cls, lo: np.ndarray, hi: np.ndarray, h: float, pad: int = 3) -> Grid:
        # Centres half a voxel off the box: a flat face on the box's side (a food's bottom
        # on the table) then falls between two layers instead of through one.
        lo = np.asarray(lo, float) - (pad + 0.5) * h
        n = np.ceil((np.asarray(hi, float) + pad * h - lo) / h).astype(int) + 1
        return cls(lo, float(h), (int(n[0]), int(n[1]), int(n[2])))

    def axes(self) -> list[np.ndarray]:
        return [self.origin[a] + self.h * np.arange(self.shape[a]) for a in range(3)]

    def centres(self, flat_index: np.ndarray) -> np.ndarray:
        ijk = np.stack(np.unravel_index(flat_index, self.shape), axis=1)
        return self.origin + self.h * ijk


def occupancy(mesh: trimesh.Trimesh, grid: Grid) -> np.ndarray:
    """Bool grid, True where the voxel centre is inside the closed ``mesh``.

    One ray per (x, z) column is cast along +y and the crossings are counted (even–odd rule);
    ray origins are nudged off the lattice by an irrational fraction of a voxel so no ray
    runs exactly through an edge or vertex, where a hit can be reported twice or not at all.
    """
    xs, ys, zs = grid.axes()
    X, Z = np.meshgrid(xs, zs, indexing="ij")
    nudge = grid.h * np.array([0.1234567, 0.0, 0.0765432])
    origins = np.stack([X.ravel(), np.full(X.size, ys[0] - 2 * grid.h), Z.ravel()], axis=1)
    origins = origins + nudge
    dirs = np.tile([0.0, 1.0, 0.0], (origins.shape[0], 1))
    occ = np.zeros(grid.shape, dtype=bool)
    if len(mesh.faces) == 0:
        return occ
    loc, ray, _ = mesh.ray.intersects_location(origins, dirs, multiple_hits=True)
    if ray.size == 0:
        return occ
    order = np.lexsort((loc[:, 1], ray))
    ray, y = ray[order], loc[order, 1]
    # Crossings below each voxel centre of the same column, by one sorted search over keys
    # that put every column's crossings (and voxel centres) in a block of its own.
    span = (ys[-1] - ys[0]) + 8 * grid.h
    base = ys[0] - 4 * grid.h
    hit_key = ray * span + np.clip(y - base, 0, span * (1 - 1e-12))
    col = np.arange(origins.shape[0])
    cell_key = (col[:, None] * span + (ys - base)[None, :]).ravel()
    below = np.searchsorted(hit_key, cell_key) - np.repeat(
        np.searchsorted(hit_key, col * span), ys.size)
    inside = (below % 2 == 1).reshape(xs.size, zs.size, ys.size)
    return np.ascontiguousarray(inside.transpose(0, 2, 1))


def level_set_mesh(field: np.ndarray, level: float, h: float,
                   origin: np.ndarray) -> trimesh.Trimesh:
    """Outward-wound marching-cubes mesh of ``field > level``; sample (i, j, k) lies at
    ``origin + h (i, j, k)``. The field must be below ``level`` all round its border for the
    surface to be closed."""
    f = np.asarray(field, dtype=np.float32).copy()
    # A sample on (or within rounding of) the level makes marching cubes put several
    # vertices on it: zero-area triangles that turn non-manifold once vertices are merged.
    eps = np.float32(1e-3 * max(h, 1e-12))
    near = np.abs(f - level) < eps
    f[near] = np.where(f[near] < level, level - eps, level + eps)
    verts, faces, _, _ = marching_cubes(f, level=level, spacing=(h, h, h))
    verts = verts + np.asarray(origin, dtype=np.float64)
    faces = faces.astype(np.int64)
    if signed_volume_m3(verts, faces) < 0:
        faces = faces[:, ::-1].copy()
    return trimesh.Trimesh(verts, faces, process=False)


def surface(occ: np.ndarray, grid: Grid, smooth_voxels: float = 0.7) -> trimesh.Trimesh:
    """Closed, outward-wound mesh of a bool grid (marching cubes of the lightly blurred grid,
    so the surface passes between voxel centres instead of along a staircase)."""
    field = ndimage.gaussian_filter(np.pad(occ, 2).astype(np.float32), smooth_voxels)
    return level_set_mesh(field, 0.5, grid.h, grid.origin - 2 * grid.h)


def coarse_surface(occ: np.ndarray, grid: Grid, smooth_voxels: float = 0.7) -> trimesh.Trimesh:
    """Closed mesh of a bool grid at twice its voxel size, for a quarter of the faces.

    Marching cubes of the occupied fraction of each 2×2×2 block: the block mean keeps the
    grid's volume, so a flat face (a cookie's top) stays where it was; sampling the blurred
    fine grid at every second voxel instead shifts such a face by up to half a voxel. The
    fractions are blurred as `surface` blurs (``smooth_voxels`` fine voxels), which also
    keeps samples off the level: eighths land on 0.5 exactly and make slivers there.
    """
    o = np.pad(occ, [(2, 2 + n % 2) for n in occ.shape]).astype(np.float32)
    a, b, c = (n // 2 for n in o.shape)
    frac = o.reshape(a, 2, b, 2, c, 2).mean(axis=(1, 3, 5))
    field = ndimage.gaussian_filter(np.pad(frac, 1), 0.5 * smooth_voxels)
    # block (i, j, k) is centred on fine voxel 2 (i, j, k) + 0.5 of the grid padded by 2,
    # and the block grid is padded by one block more
    return level_set_mesh(field, 0.5, 2 * grid.h, grid.origin - 3.5 * grid.h)
