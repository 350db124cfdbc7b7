"""Graph-cut mesh and visual hull fused: the hull decides where the food faces the table.

The graph cut is exact where the dense points are (0.2 mm on the top and sides) and guesses
where they are not. On a food standing on a table that is the band between the table and
the food's widest part: cameras 25–45° above the table see it at grazing angles in the food's
own shadow, the plane sweep finds few and noisy points there, and the cut closes the band by
its priors, with a chord (several % of the volume too little in the lowest 20 mm) or by
filling the undercut from the footprint (as much too much). The visual hull is close to
exact in that band (under 1 mL per 4 mm slab): the silhouettes from the lowest views bound
it, and a food has no concavities there for the hull to fill.

On a voxel grid (``voxel_m``):

- a voxel inside the hull, outside the cut, under the cut's surface (the cut lies above it
  along the plane's normal) and nearest a part of the hull that faces the table is added:
  that is the band the cameras see only at grazing angles. The lowest
  ``underside_min_height_m`` are left to the cut, whose rays to the table carve the wedge
  under the contact line that no silhouette sees into;
- a voxel inside the cut but outside the hull is removed when no dense food point lies
  within ``support_radius_m``: the cut filled it from its priors, and the silhouettes say it
  is empty. Cut voxels near points stay, so masks a few pixels too tight (which shrink the
  hull everywhere) do not bite into the well-observed surface;
- optionally (``fill_seen``) the other hull-only voxels are added too unless some view sees
  free space through them. Measured worse: the dense points under a food's equator, though
  confident, lie 2–3 mm inside the surface and "carve" its interior, and the tent a hull
  puts over a ring's hole survives wherever a rim hides what is behind it.

Fusing lowers the dev suite's volume error from that of the graph cut alone (MAPE 2.20 →
1.38 %), most where the masks or the texture are poor; ``fill_seen`` measured worse than
underside-only. The figures per scene are in benchmarks/README.md (design notes).

The fused grid is meshed by marching cubes (−0.03 to −0.15 % volume on true meshes at
0.5–0.75 mm voxels) and then refined like the cut's mesh. Where that mesh would exceed the
refinement's face budget, the grid is meshed at twice the voxel size instead
(`voxels.coarse_surface`): simplifying ~600k faces to 200k takes pymeshlab about 15 s, the
coarser marching a fraction of a second, and an item that large has curvature radii of
centimetres, over which the coarser mesh keeps the volume within ~0.1 %.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import trimesh
from scipy import ndimage
from scipy.spatial import cKDTree

from vole_mvs.errors import ReconstructionError
from vole_mvs.mvs.settings import FusionSettings
from vole_mvs.mvs.support import Plane
from vole_mvs.mvs.views import View
from vole_mvs.mvs.voxels import Grid, coarse_surface, occupancy, surface


@dataclass
class FusionResult:
    mesh: trimesh.Trimesh
    """The fused closed mesh (the graph-cut mesh itself when nothing changed)."""
    added_ml: float
    """Volume of the hull voxels added to the cut."""
    removed_ml: float
    """Volume of the unsupported cut voxels removed."""
    stats: dict = field(default_factory=dict)
    """Voxel size, grid shape, voxel counts per rule, seconds."""


def _plane_above(grid: Grid, plane: Plane) -> np.ndarray:
    xs, ys, zs = grid.axes()
    n = plane.normal
    d = (n[0] * xs)[:, None, None] + (n[1] * ys)[None, :, None] + (n[2] * zs)[None, None, :]
    return d + plane.offset > 0


def _seen_free(X: np.ndarray, views: list[View], points: np.ndarray, normals: np.ndarray,
               vis_offsets: np.ndarray, vis_indices: np.ndarray, margin: float, cell_px: int,
               min_cos: float) -> np.ndarray:
    """True for the voxel centres X that some view sees in front of a dense point it saw.

    The margin is along the point's normal: a point seen at a grazing angle, whose depth
    error along the ray is its normal error over the cosine, only carves voxels that far
    in front of it (the noisy points under a food's equator would otherwise carve its
    own interior)."""
    free = np.zeros(len(X), dtype=bool)
    point_of = np.repeat(np.arange(len(points)), np.diff(vis_offsets))
    by_view = np.argsort(vis_indices, kind="stable")
    starts = np.searchsorted(vis_indices[by_view], np.arange(len(views) + 1))
    for i, v in enumerate(views):
        own = point_of[by_view[starts[i]:starts[i + 1]]]
        if own.size == 0:
            continue
        gw, gh = -(-v.width // cell_px), -(-v.height // cell_px)
        P = points[own]
        uv, z = v.project(P)
        c = np.floor(uv / cell_px).astype(np.int64)
        ok = (z > 0) & (c[:, 0] >= 0) & (c[:, 0] < gw) & (c[:, 1] >= 0) & (c[:, 1] < gh)
        ray = P - v.center
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        cos = np.abs(np.sum(ray * normals[own], axis=1))
        front = z - margin / np.maximum(cos, min_cos)
        zbuf = np.full(gw * gh, np.inf)
        np.minimum.at(zbuf, c[ok, 1] * gw + c[ok, 0], front[ok])
        todo = np.flatnonzero(~free)
        if todo.size == 0:
            break
        uv, z = v.project(X[todo])
        c = np.floor(uv / cell_px).astype(np.int64)
        ok = (z > 0) & (c[:, 0] >= 0) & (c[:, 0] < gw) & (c[:, 1] >= 0) & (c[:, 1] < gh)
        hit = np.zeros(todo.size, dtype=bool)
        # An empty cell says nothing (inf): only a point seen behind the voxel carves it.
        behind = zbuf[c[ok, 1] * gw + c[ok, 0]]
        hit[ok] = np.isfinite(behind) & (z[ok] < behind)
        free[todo[hit]] = True
    return free


def _drop_small(occ: np.ndarray, fraction: float) -> np.ndarray:
    lab, n = ndimage.label(occ)
    if n <= 1:
        return occ
    size = np.bincount(lab.ravel())[1:]
    keep = np.flatnonzero(size >= fraction * size.max()) + 1
    return np.isin(lab, keep)


@dataclass(frozen=True)
class SeenPoints:
    """Every dense point, food and table: the evidence of free space for ``fill_seen``."""

    points: np.ndarray
    """(N, 3) world positions."""
    normals: np.ndarray
    """(N, 3) unit normals towards the cameras that saw each point."""
    vis_offsets: np.ndarray
    """(N + 1,) CSR offsets: point i was seen by vis_indices[vis_offsets[i]:vis_offsets[i+1]]."""
    vis_indices: np.ndarray
    """Indices into the ``views`` given to `fuse`."""


def fuse(gc: trimesh.Trimesh, hull: trimesh.Trimesh, views: list[View], plane: Plane | None,
         food_points: np.ndarray, seen: SeenPoints,
         settings: FusionSettings | None = None,
         max_faces: int | None = None) -> FusionResult:
    """Fuse the closed graph-cut mesh ``gc`` with the closed visual ``hull`` of the same item.

    ``food_points``: the points the cut was made from (its support: this item's dense points,
    or an external mesher's own); ``seen``: every dense point with its visibility. Without a
    ``plane`` nothing is under the food and only the removal applies. ``max_faces``: the
    refinement's face budget, which the fused mesh is made to fit where it can.
    """
    st = settings or FusionSettings()
    t0 = time.perf_counter()
    lo = np.minimum(gc.bounds[0], hull.bounds[0])
    hi = np.maximum(gc.bounds[1], hull.bounds[1])
    h = max(st.voxel_m, float(np.max(hi - lo)) / st.max_cells)
    grid = Grid.around(lo, hi, h)
    in_gc = occupancy(gc, grid)
    in_hull = occupancy(hull, grid)
    if plane is not None:
        in_hull &= _plane_above(grid, plane)

    cand = np.flatnonzero(in_hull & ~in_gc)
    Xc = grid.centres(cand)
    free = np.zeros(cand.size, dtype=bool)
    under = np.zeros(cand.size, dtype=bool)
    if plane is not None and cand.size:
        # Under the cut's surface (the plane is near-horizontal in the AR world, +y up)...
        below_cut = np.flip(np.logical_or.accumulate(np.flip(in_gc, 1), axis=1), 1)
        under = below_cut.ravel()[cand]
        # ...where the hull faces the table (asked of those under the cut only: a flat
        # item's loose hull puts a million voxels above it).
        iu = np.flatnonzero(under)
        hn = hull.vertex_normals @ plane.normal
        faces_table = hn[cKDTree(hull.vertices).query(Xc[iu], workers=-1)[1]] < st.underside_cos
        under[iu] = faces_table & (plane.signed_distance(Xc[iu]) > st.underside_min_height_m)
    look = np.flatnonzero(~under)
    if not st.fill_seen:
        free[look] = True
        look = look[:0]
    free[look] = _seen_free(Xc[look], views, seen.points, seen.normals, seen.vis_offsets,
                            seen.vis_indices, st.carve_margin_m, st.zbuffer_px, st.min_cos)
    add = cand[~free]

    extra = np.flatnonzero(in_gc & ~in_hull)
    if extra.size and len(food_points):
        dist = cKDTree(food_points).query(grid.centres(extra), workers=-1,
                                          distance_upper_bound=st.support_radius_m)[0]
        remove = extra[~np.isfinite(dist)]
    else:
        remove = extra[:0] if len(food_points) else extra

    v3 = h**3 * 1e6
    stats = {"voxel_mm": round(h * 1e3, 3), "grid": list(grid.shape),
             "hull_only_voxels": int(cand.size), "underside_voxels": int(under.sum()),
             "not_added": int(free.sum()),
             "cut_only_voxels": int(extra.size)}
    added, removed = add.size * v3, remove.size * v3
    if add.size == 0 and remove.size == 0:
        stats["seconds"] = round(time.perf_counter() - t0, 2)
        return FusionResult(gc, 0.0, 0.0, stats)
    occ = in_gc.ravel().copy()
    occ[add] = True
    occ[remove] = False
    occ = _drop_small(occ.reshape(grid.shape), st.min_component_fraction)
    if not occ.any():
        raise ReconstructionError("nothing of the graph-cut mesh is left inside the hull",
                                  fix="check the masks against the images")
    mesh = surface(occ, grid)
    if max_faces is not None and len(mesh.faces) > max_faces:
        # a quarter of the faces at once, instead of the refinement's slow simplification
        mesh = coarse_surface(occ, grid)
        stats["coarse_mesh"] = True
    stats["seconds"] = round(time.perf_counter() - t0, 2)
    return FusionResult(mesh, round(added, 3), round(removed, 3), stats)
