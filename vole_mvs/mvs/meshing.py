"""Closed mesh from points with visibility: Delaunay + graph cut (OpenMVS ReconstructMesh).

The method of Labatut et al. (2009) as OpenMVS implements it (Jancosek & Pajdla 2011/2015,
without the weakly-supported-surface step):

1. Delaunay-tetrahedralise the points (scipy/qhull). Everything outside the convex hull is
   one virtual cell, always outside (Labatut's infinite cells); a hull facet's edge to it
   becomes a source link of the cell inside.
2. One graph node per tetrahedron. For every (point, view) pair the segment camera → point is
   walked through the tetrahedra (from the point back towards the camera, until it leaves the
   hull): each crossed facet gets a directed capacity ``α (1 - exp(-d² / 2σ²))`` from the
   cell nearer the camera to the farther one (``d`` is the distance of the crossing from the
   point, so facets right at the point cost little to cut); the cell ``σ`` behind the point
   gets an inside (sink) vote ``α``. Cells holding a camera are forced outside.
3. Each facet gets the symmetric surface-quality capacity ``λ (1 - min(cos φ1, cos φ2))``,
   φ being the angles between the facet and its two cells' circumspheres: facets with large
   empty spheres on both sides are cheap to cut, slivers through the object are expensive.
4. Min-cut → inside/outside per cell; the surface is the facets between the two labels.

Support plane: the food stands on a table no camera sees from below, so nothing closes its
underside. When a plane is given, points within ``plane_margin`` of it are taken for table
points (the masks let some through), points are added on the plane over the food's
footprint (the projection of the food points, closed morphologically and shrunk a little),
cells made only of plane points are forced outside and cells resting on the footprint get an
inside prior. Hull facets on the plane cost nothing to cut. The cut then closes the mesh with
a flat bottom exactly on the plane.

What lies under an overhang (the underside of a ball near its contact) is seen by no ray to
a food point; only rays to the *table* under it show that it is empty. Table points passed
as ``support`` are added on the plane near the footprint, and the rays to them carve free
space like any other (they get no inside vote: behind them is the table). Measured on a
ball, a dome, a box and a torus standing on the table (16 views at 18°/40° elevation,
0.5 mm noise): +0.14, −0.19, +0.06, +2.6 % volume with support; +5.0, −0.10, +0.05, +5.4 %
without (the undercuts filled, as a visual hull would).

After the cut: non-manifold edges are repaired by relabelling the cells around them,
non-manifold vertices are split (one copy per fan of faces, as OpenMVS's FixNonManifold),
enclosed cavities are filled and components smaller than ``min_component_fraction`` of the
largest are dropped, so the result is watertight, consistently wound and has positive volume.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import maxflow
import numpy as np
import trimesh
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import Delaunay, cKDTree

from vole_mvs.errors import ReconstructionError
from vole_mvs.mvs.point_noise import surface_noise
from vole_mvs.mvs.raster import disk
from vole_mvs.mvs.settings import MeshSettings
from vole_mvs.mvs.support import Plane
from vole_mvs.mvs.topology import edge_keys, nonmanifold_edges
from vole_mvs.mvs.views import View

log = logging.getLogger(__name__)


_HARD = 1e12
"""Capacity standing for infinity: far above any sum of votes, still exact in float64."""

_EDGES = np.array([(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)])
_FACET_ORDER = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])
"""Vertices of facet k of a cell: all but vertex k."""


@dataclass
class MeshStats:
    """What `graphcut_mesh` did, for logs and reports (filled in when ``stats`` is passed)."""

    points_in: int = 0
    points_used: int = 0
    plane_points: int = 0
    support_points: int = 0
    support_rays: int = 0
    rays: int = 0
    rays_dropped: int = 0
    tetrahedra: int = 0
    inside_cells: int = 0
    sigma: float = 0.0
    point_noise: float = 0.0
    """The food points' scatter across the surface (metres; 0 when not measured)."""
    nonmanifold_edges_fixed: int = 0
    nonmanifold_edges_left: int = 0
    vertices_split: int = 0
    components_dropped: int = 0
    seconds: dict | None = None


# ---------------------------------------------------------------------------- visibility


def visibility_pairs(visibility, n_points: int) -> tuple[np.ndarray, np.ndarray]:
    """(point index, view index) arrays from any accepted visibility form.

    Accepted: a sequence of N int arrays (the views that saw each point); a CSR tuple
    ``(offsets, indices)`` with ``len(offsets) == N + 1`` (must be a tuple); or an (N, V)
    boolean matrix.
    """
    if isinstance(visibility, np.ndarray) and visibility.ndim == 2 and visibility.dtype == bool:
        if visibility.shape[0] != n_points:
            raise ValueError("visibility matrix must have one row per point")
        pi, vi = np.nonzero(visibility)
        return pi.astype(np.int64), vi.astype(np.int64)
    if (
        isinstance(visibility, tuple)
        and len(visibility) == 2
        and np.ndim(visibility[0]) == 1
        and len(visibility[0]) == n_points + 1
        and np.asarray(visibility[0]).dtype.kind in "iu"
    ):
        offsets = np.asarray(visibility[0], dtype=np.int64)
        indices = np.asarray(visibility[1], dtype=np.int64)
        if offsets[0] != 0 or offsets[-1] != indices.size or np.any(np.diff(offsets) < 0):
            raise ValueError("CSR visibility: offsets must rise from 0 to len(indices)")
        pi = np.repeat(np.arange(n_points, dtype=np.int64), np.diff(offsets))
        return pi, indices
    if len(visibility) != n_points:
        raise ValueError(f"visibility has {len(visibility)} entries for {n_points} points")
    arrays = [np.asarray(v, dtype=np.int64).reshape(-1) for v in visibility]
    counts = np.fromiter((a.size for a in arrays), dtype=np.int64, count=n_points)
    pi = np.repeat(np.arange(n_points, dtype=np.int64), counts)
    vi = np.concatenate(arrays) if arrays else np.zeros(0, dtype=np.int64)
    return pi, vi


# ---------------------------------------------------------------------------- footprint


def footprint_points(
    points: np.ndarray,
    plane: Plane,
    spacing: float,
    *,
    closing: int = 2,
    shrink: float = 1.0,
    seed: int = 0,
) -> np.ndarray:
    """Points on ``plane`` filling the projection of ``points`` (the food's footprint).

    The projections are rasterised at ``spacing``, closed with a disk of ``closing`` cells,
    and the cells deeper than ``shrink`` cells inside the region each get one point,
    jittered in the plane so no four are co-circular (which would make Delaunay degenerate).
    """
    P = np.asarray(points, dtype=np.float64)
    if P.shape[0] == 0:
        return np.zeros((0, 3))
    E = plane.basis()
    centre = plane.project(P.mean(axis=0))
    uv = (P - centre) @ E.T
    pad = closing + 3
    lo = uv.min(axis=0) - pad * spacing
    ij = np.floor((uv - lo) / spacing).astype(np.int64)
    shape = ij.max(axis=0) + pad + 1
    occ = np.zeros(tuple(shape), dtype=bool)
    occ[ij[:, 0], ij[:, 1]] = True
    region = ndimage.binary_closing(occ, structure=disk(closing)) if closing > 0 else occ
    # Distance to the outside in cells; > shrink + 0.5 puts a cell's centre at least `shrink`
    # cells inside the rasterised outline, which itself extends ~half a cell past the points.
    depth = ndimage.distance_transform_edt(region)
    ci, cj = np.nonzero(depth > shrink + 0.5)
    if ci.size == 0:
        return np.zeros((0, 3))
    rng = np.random.default_rng(seed)
    jitter = rng.uniform(-0.3, 0.3, size=(ci.size, 2))
    uv_s = lo + (np.stack([ci, cj], axis=1) + 0.5 + jitter) * spacing
    return centre + uv_s @ E


# ---------------------------------------------------------------------------- geometry


def _transforms(P: np.ndarray, S: np.ndarray) -> np.ndarray:
    """Barycentric transforms in scipy's layout (M, 4, 3): T^-1 then the last vertex r.

    scipy computes these one LAPACK solve per cell, which costs seconds for 10^5 cells; the
    closed-form inverse (rows = cross products of edges / determinant) costs milliseconds.
    Cells flatter than ~1e-12 relative volume get NaN, as scipy marks degenerate cells.
    """
    r = P[S[:, 3]]
    e = P[S[:, :3]] - r[:, None, :]
    e0, e1, e2 = e[:, 0], e[:, 1], e[:, 2]
    c12 = np.cross(e1, e2)
    det = np.einsum("ij,ij->i", e0, c12)
    scale = np.linalg.norm(e, axis=2).prod(axis=1)
    flat = ~(np.abs(det) > 1e-12 * scale)
    det = np.where(flat, np.nan, det)
    inv = np.stack([c12, np.cross(e2, e0), np.cross(e0, e1)], axis=1) / det[:, None, None]
    return np.ascontiguousarray(np.concatenate([inv, r[:, None, :]], axis=1))


def _morton_order(X: np.ndarray) -> np.ndarray:
    """Indices sorting points along a Z-order curve.

    find_simplex starts each search where the previous one ended, so spatially coherent
    queries make it ~50x faster than random order.
    """
    lo = X.min(axis=0)
    span = max(float((X.max(axis=0) - lo).max()), 1e-300)
    q = np.clip(((X - lo) / span * 1023).astype(np.int64), 0, 1023)
    code = np.zeros(X.shape[0], dtype=np.int64)
    for bit in range(10):
        for axis in range(3):
            code |= ((q[:, axis] >> bit) & 1) << (3 * bit + axis)
    return np.argsort(code, kind="stable")


def _facet_cosines(T: np.ndarray, P: np.ndarray, S: np.ndarray) -> np.ndarray:
    """(M, 4) cos of the angle between each facet's plane and its cell's circumsphere.

    Signed: positive when the sphere's centre lies on the cell's side of the facet (OpenMVS's
    computePlaneSphereAngle). Uses the barycentric transform of scipy: rows of T^-1 are the
    gradients of the barycentric coordinates, i.e. inward facet normals scaled by 1/height.
    """
    Tinv = T[:, :3, :]
    # Circumcentre c - r = x with (v_k - r)·x = |v_k - r|²/2 (r = vertex 3); the matrix of
    # that system is the transpose of the edge matrix whose inverse scipy stores, so
    # x = T^-T rhs. Degenerate cells have NaN transforms and get the neutral 0.5 below.
    with np.errstate(all="ignore"):
        E = P[S[:, :3]] - P[S[:, 3]][:, None, :]
        rhs = 0.5 * np.einsum("mkj,mkj->mk", E, E)
        x = np.einsum("mji,mj->mi", Tinv, rhs)
        R = np.linalg.norm(x, axis=1)
        b = np.einsum("mij,mj->mi", Tinv, x)
        b = np.concatenate([b, 1.0 - b.sum(axis=1, keepdims=True)], axis=1)
        g = np.concatenate([Tinv, -Tinv.sum(axis=1, keepdims=True)], axis=1)
        gn = np.linalg.norm(g, axis=2)
        cos = b / (gn * R[:, None])
    return np.where(np.isfinite(cos), np.clip(cos, -1.0, 1.0), 0.5)


class _Walker:
    """Vectorised straight walk of many rays through a Delaunay tetrahedralisation.

    All rays advance one cell per iteration; per iteration the exit facet of every active ray
    comes from its barycentric coordinates b(s) = b0 + s g (linear along the ray): the facet
    whose coordinate reaches 0 first while decreasing.
    """

    def __init__(self, tri: Delaunay, T: np.ndarray, max_steps: int, eps: float):
        self.tri = tri
        self.T = T
        self.nb = tri.neighbors.astype(np.int64)
        self.max_steps = max_steps
        self.eps = eps
        self.lost = 0
        self._lock = threading.Lock()

    def walk(self, cell, o, d, s, s_end, workers: int = 2):
        """`walk_one` over `workers` contiguous slices of the rays in threads (numpy's array
        loops release the GIL: two slices took 0.75x the time of one on 2 cores)."""
        n = cell.shape[0]
        if workers <= 1 or n < 20000:
            return self.walk_one(cell, o, d, s, s_end)
        cuts = np.linspace(0, n, workers + 1).astype(int)
        with ThreadPoolExecutor(workers) as ex:
            parts = list(ex.map(lambda ab: self.walk_one(*(a[ab[0]:ab[1]] for a in
                                                           (cell, o, d, s, s_end))),
                                zip(cuts[:-1], cuts[1:], strict=True)))
        final = np.concatenate([p[0] for p in parts])
        rays = np.concatenate([p[1] + a for p, a in zip(parts, cuts[:-1], strict=True)])
        rest = tuple(np.concatenate([p[i] for p in parts]) for i in range(2, 7))
        return (final, rays, *rest)

    def walk_one(self, cell, o, d, s, s_end):
        """Walk rays o + s d (unit d) from ``cell`` (containing o + s d) until s_end.

        Returns the cell holding each ray's end (-1: it left the hull, or was lost), and the
        crossings as arrays (ray, cell left, its facet, cell entered (-1: outside the hull),
        that cell's facet, s at the crossing).
        """
        n = cell.shape[0]
        final = np.full(n, -1, dtype=np.int64)
        ids = np.flatnonzero(cell >= 0)
        c, oa, da = cell[ids], o[ids], d[ids]
        sa, ea = s[ids].astype(np.float64), s_end[ids]
        prev = np.full(ids.size, -1, dtype=np.int64)
        rec: list[tuple[np.ndarray, ...]] = []
        T, nb = self.T, self.nb
        steps = lost = 0
        while ids.size and steps < self.max_steps:
            steps += 1
            Tm = T[c]
            x = oa + sa[:, None] * da - Tm[:, 3]
            A = Tm[:, :3]
            b = np.einsum("aij,aj->ai", A, x)
            g = np.einsum("aij,aj->ai", A, da)
            b = np.concatenate([b, 1.0 - b.sum(axis=1, keepdims=True)], axis=1)
            g = np.concatenate([g, -g.sum(axis=1, keepdims=True)], axis=1)
            with np.errstate(divide="ignore", invalid="ignore"):
                ds = np.where(g < 0, -np.maximum(b, 0.0) / g, np.inf)
            # Never leave through the facet just entered: at the entry point its coordinate is
            # 0 up to rounding and would otherwise bounce the ray back.
            has_prev = np.flatnonzero(prev >= 0)
            ds[has_prev, prev[has_prev]] = np.inf
            k = ds.argmin(axis=1)
            step = ds[np.arange(ids.size), k]
            s_exit = sa + step
            done = s_exit >= ea - self.eps
            final[ids[done]] = c[done]
            stuck = ~np.isfinite(step) & ~done
            go = np.flatnonzero(~done & ~stuck)
            cg, kg = c[go], k[go]
            nxt = nb[cg, kg]
            into = nxt >= 0
            kin = np.full(go.size, -1, dtype=np.int64)
            kin[into] = (nb[nxt[into]] == cg[into, None]).argmax(axis=1)
            rec.append((ids[go], cg, kg, nxt, kin, s_exit[go]))
            keep = go[into]
            if stuck.any():
                # A flat cell has no usable transform: hop over it by locating a point a little
                # further along the ray.
                st = np.flatnonzero(stuck)
                s_new = sa[st] + 10 * self.eps
                loc = self.tri.find_simplex(oa[st] + s_new[:, None] * da[st])
                ok = (loc >= 0) & (loc != c[st])
                lost += int((~ok).sum())
                st, loc, s_new = st[ok], loc[ok], s_new[ok]
            else:
                st = np.zeros(0, dtype=np.int64)
            nxt_c = np.concatenate([nxt[into], loc]) if st.size else nxt[into]
            nxt_prev = np.concatenate([kin[into], np.full(st.size, -1)]) if st.size else kin[into]
            nxt_s = np.concatenate([s_exit[keep], s_new]) if st.size else s_exit[keep]
            sel = np.concatenate([keep, st]) if st.size else keep
            ids, oa, da, ea = ids[sel], oa[sel], da[sel], ea[sel]
            c, prev, sa = nxt_c, nxt_prev, nxt_s
        with self._lock:
            self.lost += lost + ids.size
        if rec:
            out = tuple(np.concatenate([r[i] for r in rec]) for i in range(6))
        else:
            z = np.zeros(0, dtype=np.int64)
            out = (z, z, z, z, z, np.zeros(0))
        return (final, *out)


# ---------------------------------------------------------------------------- surface


def _surface_faces(tri: Delaunay, inside: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Faces between inside and outside cells, wound outward; also each face's inside cell."""
    nb = tri.neighbors
    S = tri.simplices
    nb_in = np.where(nb >= 0, inside[np.maximum(nb, 0)], False)
    sel = inside[:, None] & ~nb_in
    cells, k = np.nonzero(sel)
    # Facet k of a cell = its vertices without vertex k, wound so the apex (vertex k, inside)
    # is behind it.
    F = S[cells[:, None], _FACET_ORDER[k]]
    P = tri.points
    a, b, c = P[F[:, 0]], P[F[:, 1]], P[F[:, 2]]
    apex = P[S[cells, k]]
    nrm = np.cross(b - a, c - a)
    flip = np.einsum("ij,ij->i", nrm, apex - a) > 0
    F[flip] = F[flip][:, [0, 2, 1]]
    return F, cells


def _drop_twin_faces(F: np.ndarray) -> np.ndarray:
    """Remove faces listed twice (once per winding): zero-thickness slivers where qhull's
    neighbour table misses a flat cell. The pair adds nothing to the volume, but its edges
    would count four faces and never become manifold."""
    if F.shape[0] == 0:
        return F
    key = np.sort(F, axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    return F[counts[inv.ravel()] == 1]


def _cells_on_edges(
    S: np.ndarray, keys: np.ndarray, n_vertices: int
) -> tuple[np.ndarray, np.ndarray]:
    """(cell, edge key) pairs for every cell having one of the edges ``keys`` (a*n + b, a < b)."""
    a = S[:, _EDGES[:, 0]]
    b = S[:, _EDGES[:, 1]]
    ck = np.minimum(a, b) * n_vertices + np.maximum(a, b)
    cell, j = np.nonzero(np.isin(ck, keys))
    return cell, ck[cell, j]


def _split_nonmanifold_vertices(F: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Give each fan of faces around a vertex its own copy of the vertex.

    Requires every edge to have exactly two faces. Corners (face, vertex) are joined across
    each edge to the corner of the same vertex in the other face; each connected set of
    corners becomes one output vertex.
    """
    F = F.astype(np.int64, copy=False)  # u * nv below overflows int32 past ~46k vertices
    nf = F.shape[0]
    nv = V.shape[0]
    corner = np.arange(3 * nf).reshape(nf, 3)
    # For each directed half-edge (u -> w) in face f, the twin is the half-edge (w -> u).
    u = F.reshape(-1)
    w = F[:, [1, 2, 0]].reshape(-1)
    cu = corner.reshape(-1)
    cw = corner[:, [1, 2, 0]].reshape(-1)
    key = u * nv + w
    twin_key = w * nv + u
    order = np.argsort(key)
    pos = np.searchsorted(key[order], twin_key)
    pos = np.minimum(pos, key.size - 1)
    t = order[pos]
    ok = key[t] == twin_key
    # Half-edge h = (u->w) in face f, twin t = (w->u) in face g: corner of u in f joins the
    # corner of u in g (which is the second corner of t), likewise for w.
    rows = np.concatenate([cu[ok], cw[ok]])
    cols = np.concatenate([cw[t[ok]], cu[t[ok]]])
    graph = coo_matrix((np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(3 * nf, 3 * nf))
    ncomp, comp = connected_components(graph, directed=False)
    # Each corner component becomes one output vertex at its original vertex's position.
    vert_of_comp = np.empty(ncomp, dtype=np.int64)
    vert_of_comp[comp] = F.reshape(-1)
    n_split = ncomp - np.unique(vert_of_comp).size
    F_new = comp.reshape(nf, 3)
    return F_new, V[vert_of_comp], int(n_split)


def _components(F: np.ndarray, n_vertices: int) -> tuple[int, np.ndarray]:
    keys = edge_keys(F, n_vertices)
    face = np.repeat(np.arange(F.shape[0]), 3)
    order = np.argsort(keys, kind="stable")
    ks = keys[order]
    same = ks[1:] == ks[:-1]
    a = face[order[:-1][same]]
    b = face[order[1:][same]]
    g = coo_matrix((np.ones(a.size, dtype=np.int8), (a, b)), shape=(F.shape[0], F.shape[0]))
    return connected_components(g, directed=False)


def _signed_volumes(F: np.ndarray, V: np.ndarray, labels: np.ndarray, n: int) -> np.ndarray:
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    # Shift to the centroid so the divergence-theorem sum does not lose digits far from 0.
    o = V.mean(axis=0)
    vol = np.einsum("ij,ij->i", a - o, np.cross(b - o, c - o)) / 6.0
    return np.bincount(labels, weights=vol, minlength=n)


def closed_surface(
    tri: Delaunay,
    inside: np.ndarray,
    fixed_outside: np.ndarray | None = None,
    *,
    vertices: np.ndarray | None = None,
    settings: MeshSettings | None = None,
    stats: MeshStats | None = None,
) -> trimesh.Trimesh:
    """Watertight, outward-wound mesh of the union of the cells labelled ``inside``.

    Non-manifold edges are repaired by relabelling the cells around them (filled, or carved
    where one of them is in ``fixed_outside``); non-manifold vertices are split; cavities are
    filled and components under ``min_component_fraction`` of the largest volume dropped.
    ``inside`` is modified in place by the repair. ``vertices`` replaces ``tri.points`` as
    the output positions (same order).
    """
    st = settings or MeshSettings()
    S = tri.simplices.astype(np.int64)
    nv = tri.points.shape[0]
    pinned = np.zeros(S.shape[0], dtype=bool) if fixed_outside is None else fixed_outside
    fixed = 0
    F = np.zeros((0, 3), dtype=np.int64)
    for it in range(st.repair_iterations + 1):
        F = _drop_twin_faces(_surface_faces(tri, inside)[0])
        bad = nonmanifold_edges(F, nv) if F.size else np.zeros(0, dtype=np.int64)
        if bad.size == 0:
            break
        if it == st.repair_iterations:
            # Relabelling can oscillate next to cells pinned outside; the few edges left are
            # cut apart by the refinement's non-manifold repair and the hole closing after it.
            log.warning("%d non-manifold edges remain after %d repair rounds", bad.size, it)
            if stats is not None:
                stats.nonmanifold_edges_left = int(bad.size)
            break
        fixed += bad.size
        cells, keys = _cells_on_edges(S, bad, nv)
        if it < st.repair_iterations // 2:
            # Fill the gaps around a pinched edge (the cells there are tiny, next to the
            # surface); where a cell around it must stay outside, carve the edge's cells out.
            carve = np.isin(keys, np.unique(keys[pinned[cells]]))
            inside[cells[~carve]] = True
            inside[cells[carve]] = False
        else:
            # Filling and carving can undo each other next to pinned cells (slivers on the
            # support plane): fill every free cell around what is left (they are slivers),
            # so the pinned cells end up on one side of one sheet.
            inside[cells[~pinned[cells]]] = True
    if F.shape[0] == 0:
        raise ReconstructionError(
            "the graph cut labelled no tetrahedron inside: the rays carve away every point",
            fix="check the visibility and camera poses, or lower MeshSettings.visibility_weight",
        )
    F, V, n_split = _split_nonmanifold_vertices(F, tri.points if vertices is None else vertices)

    ncomp, lab = _components(F, V.shape[0])
    vol = _signed_volumes(F, V, lab, ncomp)
    top = vol.max()
    if not top > 0:
        raise ReconstructionError(
            "the graph cut produced no component with positive volume",
            fix="check the visibility and camera poses",
        )
    # Negative components are cavities (an outside pocket sealed in inside cells): food is
    # solid, so they are filled by dropping their faces along with the small islands.
    keep_c = vol >= st.min_component_fraction * top
    F = F[keep_c[lab]]
    used = np.unique(F)
    remap = np.full(V.shape[0], -1, dtype=np.int64)
    remap[used] = np.arange(used.size)
    if stats is not None:
        stats.nonmanifold_edges_fixed = fixed
        stats.vertices_split = n_split
        stats.components_dropped = int(ncomp - keep_c.sum())
    # process=False: merging duplicate vertices would undo the vertex splitting.
    return trimesh.Trimesh(V[used], remap[F], process=False, validate=False)


# ---------------------------------------------------------------------------- main


def _subset_rays(keep: np.ndarray, pi: np.ndarray, vi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rays of the points where ``keep``, with point indices renumbered among them."""
    remap = np.full(keep.size, -1, dtype=np.int64)
    remap[keep] = np.arange(int(keep.sum()))
    sel = remap[pi] >= 0
    return remap[pi[sel]], vi[sel]


_FIX_POINTS = "check the dense stage and the point-cloud masking (too few food points)"


@dataclass
class _Cloud:
    """The points to mesh and the rays that saw them."""

    X: np.ndarray
    """Food points (n, 3): observed, finite and above the plane's margin."""
    pi: np.ndarray
    vi: np.ndarray
    """Rays to them: (point index, view index) pairs, grouped by point."""
    Y: np.ndarray
    """Table points: free space only, their rays carve; projected on the plane later."""
    pj: np.ndarray
    vj: np.ndarray
    """Rays to them."""
    h: float = 0.0
    """Median nearest-neighbour spacing of X."""
    diag: float = 0.0
    """Diagonal of X's bounding box."""


@dataclass
class _Tets:
    """The Delaunay tetrahedralisation of food, footprint and table points (in that order)."""

    tri: Delaunay
    S: np.ndarray
    """Cells' vertex indices (int64)."""
    nb: np.ndarray
    """Cells' neighbours across each facet (-1: outside the hull)."""
    T: np.ndarray
    """Barycentric transforms of the cells."""
    V_all: np.ndarray
    """Exact vertex positions (those of the output mesh)."""
    V_tri: np.ndarray
    """Positions as tetrahedralised: plane points lifted a little."""
    n: int
    """Food points: vertices 0 .. n - 1."""
    n_grid: int
    """Footprint points next, then table points: n_plane in all."""
    n_plane: int

    @property
    def n_cells(self) -> int:
        return self.S.shape[0]


def _table_points(X, pi, vi, finite, plane: Plane, st: MeshSettings, support, n_views: int):
    """Table points (food points within the margin, and `support`) and their rays."""
    height = plane.signed_distance(X)
    low = finite & (np.abs(height) < st.plane_margin)
    Y, (pj, vj) = X[low], _subset_rays(low, pi, vi)
    if support is not None:
        Ys = np.asarray(support[0], dtype=np.float64).reshape(-1, 3)
        ps, vs = visibility_pairs(support[1], Ys.shape[0])
        if vs.size and (vs.min() < 0 or vs.max() >= n_views):
            raise ValueError(f"support visibility refers to view {int(vs.max())}")
        ok = np.isfinite(Ys).all(axis=1) & (np.abs(plane.signed_distance(Ys)) < st.plane_margin)
        ps, vs = _subset_rays(ok, ps, vs)
        pj, vj = np.concatenate([pj, ps + Y.shape[0]]), np.concatenate([vj, vs])
        Y = np.concatenate([Y, Ys[ok]])
    return Y, pj, vj, height >= st.plane_margin


def _cloud(points, visibility, n_views: int, plane: Plane | None, st: MeshSettings, support,
           info: MeshStats) -> _Cloud:
    """The observed food points and table points, their rays, and the points' scale."""
    X = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    n_in = X.shape[0]
    info.points_in = n_in
    if n_in < 4:
        raise ReconstructionError(f"{n_in} points cannot enclose a volume (need >= 4)",
                                  fix=_FIX_POINTS)
    pi, vi = visibility_pairs(visibility, n_in)
    if vi.size and (vi.min() < 0 or vi.max() >= n_views):
        raise ValueError(f"visibility refers to view {int(vi.max())} of {n_views}")
    Y = np.zeros((0, 3))
    pj = vj = np.zeros(0, dtype=np.int64)
    finite = np.isfinite(X).all(axis=1)
    if plane is not None:
        Y, pj, vj, above = _table_points(X, pi, vi, finite, plane, st, support, n_views)
        finite &= above
    X, (pi, vi) = X[finite], _subset_rays(finite, pi, vi)
    # Only observed points carry evidence; unobserved ones would only add unlabelled cells.
    observed = np.zeros(X.shape[0], dtype=bool)
    observed[pi] = True
    X, (pi, vi) = X[observed], _subset_rays(observed, pi, vi)
    if st.max_rays_per_point is not None and pi.size:
        first = np.searchsorted(pi, pi)  # pi is grouped by point
        keep = np.arange(pi.size) - first < st.max_rays_per_point
        pi, vi = pi[keep], vi[keep]
    n = X.shape[0]
    info.points_used = n
    info.rays = int(pi.size)
    if n < 4:
        raise ReconstructionError(
            f"only {n} of {n_in} points are observed and above the support plane",
            fix=_FIX_POINTS)
    nn = cKDTree(X).query(X, k=2)[0][:, 1]
    h = float(np.median(nn[nn > 0])) if np.any(nn > 0) else 0.0
    lo, hi = X.min(axis=0), X.max(axis=0)
    diag = float(np.linalg.norm(hi - lo))
    if not diag > 0 or not h > 0:
        raise ReconstructionError("the points are all at one place", fix=_FIX_POINTS)
    return _Cloud(X, pi, vi, Y, pj, vj, h, diag)


def _near_table(c: _Cloud, plane: Plane, grid: np.ndarray, spacing: float, st: MeshSettings
                ) -> None:
    """Keep the table points that can carve the food, one per footprint cell, on the plane."""
    # Only table points near the food can carve anything of it; the rest would only
    # grow the hull. Points on top of a footprint point would make slivers.
    Y = c.Y
    E = plane.basis()
    food_uv = c.X @ E.T
    reach = st.support_reach * float(np.linalg.norm(np.ptp(food_uv, axis=0)))
    near = cKDTree(food_uv).query(Y @ E.T, distance_upper_bound=reach)[0] <= reach
    if grid.shape[0]:
        near &= cKDTree(grid).query(plane.project(Y))[0] > 0.25 * spacing
    seen = np.zeros(Y.shape[0], dtype=bool)
    seen[c.pj] = True
    near &= seen
    # At most one table point per footprint cell: denser ones only add thin cells
    # that every grazing ray has to cross.
    cell = np.floor((Y @ E.T) / spacing).astype(np.int64)
    key = (cell[:, 0] - cell[:, 0].min()) * (np.ptp(cell[:, 1]) + 1) + cell[:, 1]
    order = np.flatnonzero(near)
    first = order[np.unique(key[order], return_index=True)[1]]
    near = np.zeros_like(near)
    near[first] = True
    c.Y, (c.pj, c.vj) = plane.project(Y[near]), _subset_rays(near, c.pj, c.vj)


def _footprint(c: _Cloud, plane: Plane | None, st: MeshSettings, info: MeshStats
               ) -> tuple[np.ndarray, float]:
    """Points on the plane over the food's footprint and their spacing; trims `c`'s table
    points to those near the food (none without a plane)."""
    if plane is None:
        c.Y = np.zeros((0, 3))
        c.pj = c.vj = np.zeros(0, dtype=np.int64)
        return np.zeros((0, 3)), 0.0
    spacing = st.footprint_spacing or float(np.clip(2.0 * c.h, 5e-4, 1e-2))
    grid = footprint_points(
        c.X, plane, spacing, closing=st.footprint_closing, shrink=st.footprint_shrink
    )
    info.plane_points = grid.shape[0]
    if c.Y.shape[0]:
        _near_table(c, plane, grid, spacing, st)
    info.support_points = c.Y.shape[0]
    info.support_rays = int(c.pj.size)
    return grid, spacing


def _tetrahedralise(c: _Cloud, grid: np.ndarray, spacing: float, plane: Plane | None
                    ) -> _Tets:
    n, n_grid = c.X.shape[0], grid.shape[0]
    n_plane = n_grid + c.Y.shape[0]
    V_all = np.concatenate([c.X, grid, c.Y])
    V_tri = V_all
    if n_plane:
        # Thousands of exactly coplanar points make qhull ~15x slower (9 s instead of 0.6 s
        # for 30k points); lifting each by < 1 µm removes the degeneracy. The output mesh
        # uses the exact positions again, so the bottom is flat on the plane.
        lift = np.random.default_rng(1).uniform(0.0, 1e-4 * spacing, n_plane)
        V_tri = V_all.copy()
        V_tri[n:] += lift[:, None] * plane.normal
    try:
        tri = Delaunay(V_tri)
    except Exception as exc:  # qhull reports degenerate input through its own error type
        raise ReconstructionError(
            f"Delaunay tetrahedralisation failed: {exc}", fix=_FIX_POINTS
        ) from exc
    S = tri.simplices.astype(np.int64)
    T = _transforms(tri.points, S)
    # find_simplex reads the transforms through this private slot; filling it ourselves
    # replaces scipy's per-cell LAPACK computation, which costs seconds for 10^5 cells.
    tri._transform = T
    return _Tets(tri, S, tri.neighbors.astype(np.int64), T, V_all, V_tri, n, n_grid, n_plane)


@dataclass
class _Votes:
    """What the rays say about the cells: the graph's capacities before the quality term."""

    w_in: np.ndarray
    """w_in[c*4 + k]: capacity of the directed edge from the cell across facet k into cell c."""
    snk: np.ndarray
    """Inside votes per cell."""
    hard_out: np.ndarray
    """Cells surely outside (a camera inside)."""


def _walk_rays(c: _Cloud, tt: _Tets, centres: np.ndarray, sigma: float, st: MeshSettings,
               info: MeshStats, secs: dict[str, float]) -> _Votes:
    """Free-space votes on the facets the rays cross, inside votes σ behind the points."""
    # The space outside the convex hull is one virtual cell that is always outside (Labatut's
    # infinite cells). So the free-space walk runs from the point back towards the camera and
    # stops where it leaves the hull: only the part of the ray inside the hull can matter,
    # and most rays are only a few cells long.
    t2 = time.perf_counter()
    tri, T, n_cells = tt.tri, tt.T, tt.n_cells
    alpha = st.visibility_weight
    eps = 1e-9 * c.diag
    delta = 1e-4 * sigma
    # Rays to food points, then rays to table points (free space only).
    ray_pt = np.concatenate([c.pi, c.pj + tt.n + tt.n_grid])
    ray_view = np.concatenate([c.vi, c.vj])
    n_food_rays = c.pi.size
    Xr = tt.V_tri[ray_pt]
    dvec = Xr - centres[ray_view]
    s_p = np.linalg.norm(dvec, axis=1)
    good = s_p > 2 * delta
    d = dvec / np.where(good, s_p, 1.0)[:, None]
    walker = _Walker(tri, T, st.max_walk_steps, eps)
    inv2s2 = 0.5 / (sigma * sigma)
    w_in = np.zeros(4 * n_cells)
    snk = np.zeros(n_cells)
    hard_out = np.zeros(n_cells, dtype=bool)

    start = np.full(ray_pt.size, -1, dtype=np.int64)
    idx = np.flatnonzero(good)
    idx = idx[_morton_order(Xr[idx])]
    start[idx] = tri.find_simplex(Xr[idx] - delta * d[idx])
    cam_cell, r_a, left_a, k_a, _, _, s_a = walker.walk(
        start, Xr, -d, np.full(ray_pt.size, delta), s_p
    )
    ray_w = np.where(np.arange(ray_pt.size) < n_food_rays, alpha, alpha * st.support_weight)
    w_in += np.bincount(
        left_a * 4 + k_a,
        weights=ray_w[r_a] * (1.0 - np.exp(-(s_a**2) * inv2s2)),
        minlength=4 * n_cells,
    )
    # A camera inside the hull: its cell is free space for sure.
    hard_out[cam_cell[cam_cell >= 0]] = True
    secs["walk_front"] = time.perf_counter() - t2

    # Behind the point: walk σ further; the cell reached gets the inside vote (OpenMVS also
    # weights the facets crossed on the way, with the same near-point discount).
    t3 = time.perf_counter()
    m = n_food_rays
    start_b = np.full(m, -1, dtype=np.int64)
    idx = idx[idx < m]
    start_b[idx] = tri.find_simplex(Xr[idx] + delta * d[idx])
    end_b, _, _, _, ent_b, kin_b, s_b = walker.walk(
        start_b, Xr[:m], d[:m], np.full(m, delta), np.full(m, sigma)
    )
    into = ent_b >= 0
    w_in += np.bincount(
        ent_b[into] * 4 + kin_b[into],
        weights=alpha * (1.0 - np.exp(-(s_b[into] ** 2) * inv2s2)),
        minlength=4 * n_cells,
    )
    ok_b = end_b >= 0
    snk += alpha * np.bincount(end_b[ok_b], minlength=n_cells)
    info.rays_dropped = int(m - ok_b.sum())
    secs["walk_back"] = time.perf_counter() - t3
    return _Votes(w_in, snk, hard_out)


def _cut(tt: _Tets, votes: _Votes, centres: np.ndarray, st: MeshSettings, support
         ) -> np.ndarray:
    """Inside/outside per cell: the min cut of the cell graph."""
    S, nb, n, n_cells = tt.S, tt.nb, tt.n, tt.n_cells
    w_in, snk, hard_out = votes.w_in, votes.snk, votes.hard_out
    cos = _facet_cosines(tt.T, tt.V_tri, S)
    src = np.zeros(n_cells)
    if tt.n_plane:
        # Slivers of four plane points lie under the bottom (the lift above gives them a
        # volume): outside, so the surface is their top, on the plane.
        hard_out |= (S >= n).all(axis=1)
        # The bias goes to cells standing on the footprint grid only: table points outside
        # it mark where the food is not.
        on_grid = ((S >= n) & (S < n + tt.n_grid)).sum(axis=1) == 3
        w_fp = st.plane_inside_weight
        if w_fp is None:
            w_fp = 1.0 if support is not None else 0.1
        snk[on_grid & ~hard_out] += w_fp * st.visibility_weight
    if centres.shape[0]:
        cam = tt.tri.find_simplex(centres)
        hard_out[cam[cam >= 0]] = True

    ci, k = np.nonzero(nb >= 0)
    cj = nb[ci, k]
    half = ci < cj
    ci, k, cj = ci[half], k[half], cj[half]
    kj = (nb[cj] == ci[:, None]).argmax(axis=1)
    q = st.quality_weight * (1.0 - np.minimum(cos[ci, k], cos[cj, kj]))
    cap = w_in[cj * 4 + kj] + q
    rcap = w_in[ci * 4 + k] + q
    # Hull facets: the edge from the always-outside virtual cell becomes a source link
    # (the virtual cell's own sphere angle counts as cos = 1, as OpenMVS's infinite cells).
    hc, hk = np.nonzero(nb < 0)
    q_hull = st.quality_weight * (1.0 - cos[hc, hk])
    if tt.n_plane:
        # A hull facet on the footprint is where the surface should be: no quality cost.
        corner_ids = S[hc[:, None], _FACET_ORDER[hk]]
        q_hull[(corner_ids >= n).all(axis=1)] = 0.0
    src += np.bincount(hc, weights=w_in[hc * 4 + hk] + q_hull, minlength=n_cells)
    src[hard_out] = _HARD
    snk[hard_out] = 0.0

    g = maxflow.Graph[float](n_cells, ci.size)
    nodes = g.add_nodes(n_cells)
    g.add_edges(nodes[ci], nodes[cj], cap, rcap)
    g.add_grid_tedges(nodes, src, snk)
    g.maxflow()
    return g.get_grid_segments(nodes)


def graphcut_mesh(
    points: np.ndarray,
    visibility,
    views: Sequence[View],
    *,
    plane: Plane | None = None,
    settings: MeshSettings | None = None,
    support=None,
    stats: MeshStats | None = None,
) -> trimesh.Trimesh:
    """Closed, outward-wound mesh (metres) of the object sampled by ``points`` (N, 3).

    ``visibility``: the views (indices into ``views``) that saw each point — a list of N int
    arrays, a CSR tuple ``(offsets (N+1,), indices)``, or an (N, V) bool matrix. Only the
    camera centres of ``views`` are used. ``plane``: the support plane to close the mesh on
    (normal towards the cameras), or None for an object seen from all around.

    ``support``: optional ``(points (M, 3), visibility)`` of table points around the food
    (e.g. the support-plane inliers, in any visibility form), used with ``plane`` only. They
    are not meshed: the rays to them carve the free space under the food's overhangs, which
    no ray to a food point crosses (a ball on a table: +5 % volume without them, +0.1 %
    with). Food points within ``plane_margin`` of the plane are treated the same way.

    ``stats``, when given, is filled with counts and per-stage seconds. Raises
    ReconstructionError when the points or their visibility cannot produce a closed surface.
    """
    st = settings or MeshSettings()
    info = stats if stats is not None else MeshStats()
    secs: dict[str, float] = {}
    t0 = time.perf_counter()
    centres = np.array([v.center for v in views], dtype=np.float64).reshape(-1, 3)
    c = _cloud(points, visibility, len(views), plane, st, support, info)
    grid, spacing = _footprint(c, plane, st, info)
    secs["prepare"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    tt = _tetrahedralise(c, grid, spacing, plane)
    info.tetrahedra = tt.n_cells
    secs["delaunay"] = time.perf_counter() - t1

    # σ from the point spacing. OpenMVS takes the median Delaunay edge length, but in a cloud
    # that samples only a surface the long edges through the interior inflate that to ~3×
    # the spacing, which discounts the free space around every point so much that the cut
    # floats out to the noisy points' outer envelope: +2–4 % volume on a noisy sphere, where
    # σ = spacing gives < 0.6 % (measured for 0.5–1.5 mm noise at 1–1.5 mm spacing).
    # Never below the points' own scatter: see ``MeshSettings.noise_factor``.
    sigma = float(st.sigma) if st.sigma is not None else st.sigma_factor * c.h
    if st.sigma is None and st.noise_factor > 0:
        info.point_noise = surface_noise(c.X, st.noise_radius_m)
        sigma = max(sigma, st.noise_factor * info.point_noise)
    info.sigma = sigma

    # ---- ray walks
    votes = _walk_rays(c, tt, centres, sigma, st, info, secs)

    # ---- graph
    t4 = time.perf_counter()
    inside = _cut(tt, votes, centres, st, support)
    secs["graphcut"] = time.perf_counter() - t4

    # ---- surface
    t5 = time.perf_counter()
    info.inside_cells = int(inside.sum())
    mesh = closed_surface(tt.tri, inside, votes.hard_out, vertices=tt.V_all, settings=st,
                          stats=info)
    secs["surface"] = time.perf_counter() - t5
    secs["total"] = time.perf_counter() - t0
    info.seconds = secs
    log.info(
        "graphcut_mesh: %d points (+%d on the plane), %d rays (%d dropped), %d cells, "
        "σ=%.2f mm, %d faces, %.1f s",
        tt.n,
        tt.n_plane,
        info.rays,
        info.rays_dropped,
        tt.n_cells,
        sigma * 1e3,
        len(mesh.faces),
        secs["total"],
    )
    return mesh
