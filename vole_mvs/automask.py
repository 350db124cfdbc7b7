"""Food masks when the capture brings none: sparse geometry seeds, GrabCut refines, a hull agrees.

No segmentation model can be shipped, so the masks come from what the reconstruction already
knows. The capture orbits the food, so the cameras' optical axes converge on it; the support
plane is fitted from the sparse points, and the food is the sparse points standing above it
near that convergence point, split into items by clustering their footprints on the table.
Each item's points, projected into a view, give a region the item covers (their convex hull,
with their footprints on the plane so the base is in it) and exact seeds: a point the view
itself observed (its track names the view) is visible there, so its pixel is surely the food;
an observed table point next to the item is surely background. GrabCut on a reduced crop then
finds the outline from colour. Single views still err where food and table look alike, so a
visual hull is carved from all GrabCut masks tolerating a few disagreeing views
(``min_fraction`` 0.9) and its silhouette, reprojected, is each view's mask: masks that agree
across views by construction, which is what the hull, dense and point-masking stages need.
"""

from __future__ import annotations

import os
import shutil
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .colmap.model import SparseModel
from .errors import ReconstructionError
from .mvs.hull import HullSettings, carve_visual_hull
from .mvs.support import Plane, fit_support_plane
from .mvs.views import View

UP = np.array([0.0, 1.0, 0.0])
METHOD = "sparse-seeds+grabcut+hull"


@dataclass(frozen=True)
class AutoMaskSettings:
    min_height_m: float = 0.004
    """Sparse points at least this far above the table can be food (table points scatter
    ~1 mm about the plane; the food's lowest few mm are found by GrabCut and the hull)."""
    max_height_m: float = 0.25
    """Higher than this is not food on a table (a person, a shelf)."""
    min_track: int = 3
    """Points seen in fewer images are too often wrong to seed a mask."""
    max_error_px: float = 2.0
    """Points with a larger mean reprojection error are dropped."""
    cluster_eps_m: float = 0.012
    """Footprints closer than this (on the table) belong to one item."""
    min_cluster_points: int = 12
    item_min_share: float = 0.15
    """A cluster holding less than this share of the largest one's points is no item."""
    search_radius_frac: float = 0.8
    """Food lies within this fraction of the cameras' horizontal distance to the point their
    axes converge on."""
    grabcut_max_side: int = 200
    """GrabCut runs on the item's crop shrunk to this longest side (speed), then upsampled."""
    grabcut_iterations: int = 5
    margin_frac: float = 0.25
    """The crop extends the projected region by this share of its size (background model)."""
    seed_radius_px: float = 2.0
    """Radius, at the view's resolution, of the sure-food / sure-table disk of a seed point."""
    hull: HullSettings = HullSettings(resolution=128, min_fraction=0.9)
    rounds: int = 2
    """GrabCut → hull rounds: the second starts GrabCut from the first hull's silhouette."""
    plane_cue: bool = True
    """Mark crop pixels whose texture agrees with two neighbours through the table's
    homography as background (see `plane_evidence`)."""
    zncc_window: int = 7
    zncc_min: float = 0.8
    texture_var_min: float = 16.0
    """Grey-level variance (8-bit²) a window needs for its match to count."""
    fg_seeds_hard: bool = False
    """Food seed pixels stay fixed to the food in GrabCut (else they only teach colours)."""
    colour_init: bool = True
    """Start GrabCut from a colour classification of the prior by the sure pixels."""
    colour_k: int = 7
    prior_footprint: bool = True
    """Add the items' points dropped onto the plane to the prior region (covers the base)."""
    hull_core_px: int = 0
    """Round 2: the hull silhouette eroded by this is fixed to the food (0 = off: a hull
    fills holes and concavities no silhouette shows)."""
    strict_final: bool = True
    """Finish with `_strict_hull` instead of the tolerant hull's silhouettes."""
    threads: int = 2


# ------------------------------------------------------------------------- geometry


def convergence_point(views: list[View]) -> np.ndarray:
    """Least-squares point closest to all optical axes: what an orbit capture looks at."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for v in views:
        d = v.viewing_direction()
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ v.center
    if np.linalg.cond(A) > 1e8:
        # all axes parallel: no convergence; fall back to below the cameras' middle
        c = np.mean([v.center for v in views], axis=0)
        return c - 0.3 * UP
    return np.linalg.solve(A, b)


def _horizontal(d: np.ndarray, n: np.ndarray) -> np.ndarray:
    return d - np.outer(d @ n, n)


def _components(pts2: np.ndarray, eps: float, min_pts: int) -> np.ndarray:
    """DBSCAN-like labels (−1 = noise) of points by neighbourhoods of radius `eps`."""
    tree = cKDTree(pts2)
    pairs = tree.query_pairs(eps, output_type="ndarray")
    n = len(pts2)
    deg = np.bincount(pairs.ravel(), minlength=n) + 1
    core = deg >= min(min_pts, 4)
    # core points link to each other; border points join a neighbouring core's cluster
    cc = pairs[core[pairs[:, 0]] & core[pairs[:, 1]]]
    g = coo_matrix((np.ones(len(cc)), (cc[:, 0], cc[:, 1])), shape=(n, n))
    _, comp = connected_components(g, directed=False)
    labels = np.where(core, comp, -1)
    for a, b in pairs:
        if labels[a] < 0 and core[b]:
            labels[a] = comp[b]
        elif labels[b] < 0 and core[a]:
            labels[b] = comp[a]
    return labels


@dataclass
class _Items:
    plane: Plane
    target: np.ndarray
    points: list[np.ndarray]
    """Per item, indices into model.points."""
    table: np.ndarray
    """Indices of table points near the food."""


def find_items(model: SparseModel, views: list[View], s: AutoMaskSettings) -> _Items:
    """Support plane, and the sparse points of each food item standing on it."""
    cams = np.stack([v.center for v in views])
    target = convergence_point(views)
    P = model.points
    tracks = np.array([len(t) for t in model.tracks]) if model.tracks else np.full(len(P), 99)
    ok = np.isfinite(P).all(1) & (tracks >= s.min_track)
    if len(model.errors) == len(P):
        ok &= model.errors <= s.max_error_px
    fix = ("capture the food on a flat, textured table with the whole item in view, or "
           "provide masks (masks/<stem>.png)")
    if ok.sum() < 50:
        raise ReconstructionError(f"only {int(ok.sum())} reliable sparse points: too few to "
                                  "find the food without masks", fix=fix)
    reach = np.median(np.linalg.norm(_horizontal(cams - target, UP), axis=1))
    radius = s.search_radius_frac * max(reach, 0.05)
    near = ok & (np.linalg.norm(_horizontal(P - target, UP), axis=1) < 2.5 * radius)
    plane = fit_support_plane(P[near], up=UP, cameras=cams)
    # the convergence point may float above the table: put it on the table
    target = plane.project(target)
    h = plane.signed_distance(P)
    rad = np.linalg.norm(_horizontal(P - target, plane.normal), axis=1)
    hmin = max(s.min_height_m, 4.0 * (plane.rms if np.isfinite(plane.rms) else 0.0))
    cand = np.flatnonzero(ok & (h > hmin) & (h < s.max_height_m) & (rad < radius))
    if len(cand) < s.min_cluster_points:
        raise ReconstructionError(
            f"found only {len(cand)} sparse points standing on the table near the centre of "
            "the orbit: no food to mask", fix=fix)
    foot = plane.project(P[cand]) @ plane.basis().T
    lab = _components(foot, s.cluster_eps_m, s.min_cluster_points)
    ids, counts = np.unique(lab[lab >= 0], return_counts=True)
    if len(ids) == 0:
        raise ReconstructionError("the sparse points above the table form no cluster", fix=fix)
    # most central among the big ones first; the others are items only when comparably big
    big = counts >= max(s.min_cluster_points, s.item_min_share * counts.max())
    ids, counts = ids[big], counts[big]
    centr = np.array([np.median(rad[cand[lab == i]]) for i in ids])
    order = np.lexsort((centr, -counts))
    items = [cand[lab == ids[i]] for i in order]
    items.sort(key=lambda idx: float(np.median(rad[idx])))
    table_near = np.flatnonzero(ok & (np.abs(h) < max(hmin, 3 * plane.threshold
                                                      if np.isfinite(plane.threshold) else hmin))
                                & (rad < 1.5 * radius))
    return _Items(plane, target, items, table_near)


# ------------------------------------------------------------------------- per view


def _polygon_mask(shape, uv: np.ndarray) -> np.ndarray:
    m = np.zeros(shape, np.uint8)
    if len(uv) >= 3:
        hull = cv2.convexHull((uv - 0.5).astype(np.float32))
        cv2.fillConvexPoly(m, np.round(hull * 16).astype(np.int32), 1, cv2.LINE_8, shift=4)
    return m


def _stamp(m: np.ndarray, uv: np.ndarray, value: int, r: int) -> None:
    h, w = m.shape
    ij = np.round(uv - 0.5).astype(int)
    ij = ij[(ij[:, 0] >= 0) & (ij[:, 0] < w) & (ij[:, 1] >= 0) & (ij[:, 1] < h)]
    if len(ij) == 0:
        return
    dots = np.zeros((h, w), np.uint8)
    dots[ij[:, 1], ij[:, 0]] = 1
    if r > 0:
        dots = cv2.dilate(dots, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2))
    m[dots > 0] = value


def _project(view: View, X: np.ndarray) -> np.ndarray:
    uv, z = view.project(X)
    return uv[z > 1e-3]


def _grabcut(view: View, prior: np.ndarray, fg_seeds: np.ndarray, bg_seeds: np.ndarray,
             s: AutoMaskSettings, seed: int, core: np.ndarray | None = None,
             plane_bg=None) -> np.ndarray:
    """Binary mask of one item in one view from a prior region (1 = probably the item)."""
    H, W = prior.shape
    ys, xs = np.nonzero(prior)
    out = np.zeros((H, W), np.uint8)
    if len(xs) == 0:
        return out
    x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
    m = int(round(s.margin_frac * max(x1 - x0, y1 - y0))) + 4
    x0, x1, y0, y1 = max(0, x0 - m), min(W, x1 + m), max(0, y0 - m), min(H, y1 + m)
    crop = view.image[y0:y1, x0:x1]
    pr = prior[y0:y1, x0:x1]
    f = min(1.0, s.grabcut_max_side / max(crop.shape[:2]))
    size = (max(1, round(crop.shape[1] * f)), max(1, round(crop.shape[0] * f)))
    small = cv2.resize(crop, size, interpolation=cv2.INTER_AREA) if f < 1 else crop
    small = np.ascontiguousarray(small[..., ::-1])  # OpenCV wants BGR
    prs = cv2.resize(pr, size, interpolation=cv2.INTER_NEAREST) if f < 1 else pr
    gc = np.full(prs.shape, cv2.GC_PR_BGD, np.uint8)
    gc[prs > 0] = cv2.GC_PR_FGD
    # far outside the prior is surely background: the prior already contains the item
    k = max(3, int(round(0.6 * m * f)) | 1)
    near = cv2.dilate(prs, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    gc[near == 0] = cv2.GC_BGD
    r = max(1, int(round(s.seed_radius_px * f)))
    off = np.array([x0, y0], float)
    if core is not None:
        cs = core[y0:y1, x0:x1]
        cs = cv2.resize(cs, size, interpolation=cv2.INTER_NEAREST) if f < 1 else cs
        gc[cs > 0] = cv2.GC_FGD
    if plane_bg is not None:
        gc[plane_bg(x0, y0, f, prs.shape)] = cv2.GC_BGD
    _stamp(gc, (bg_seeds - off) * f, cv2.GC_BGD, r)
    _stamp(gc, (fg_seeds - off) * f, cv2.GC_FGD, r)
    if s.colour_init:
        _colour_init(small, gc, s.colour_k, seed)
    if not s.fg_seeds_hard:
        # one mismatched point inside a hole would otherwise pin the hole to the food
        seeds = np.zeros_like(gc)
        _stamp(seeds, (fg_seeds - off) * f, 1, r)
        gc[(seeds > 0) & (gc == cv2.GC_FGD)] = cv2.GC_PR_FGD
    if not (gc == cv2.GC_FGD).any() and not (gc == cv2.GC_PR_FGD).any():
        return out
    if not ((gc == cv2.GC_BGD) | (gc == cv2.GC_PR_BGD)).any():
        out[y0:y1, x0:x1] = pr
        return out
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(seed)
    try:
        cv2.grabCut(small, gc, None, bgd, fgd, s.grabcut_iterations, cv2.GC_INIT_WITH_MASK)
    except cv2.error:
        out[y0:y1, x0:x1] = pr
        return out
    fg = ((gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)).astype(np.float32)
    if f < 1:
        fg = cv2.resize(fg, (x1 - x0, y1 - y0), interpolation=cv2.INTER_LINEAR)
    sel = (fg > 0.5).astype(np.uint8)
    # keep the blobs holding food seeds (GrabCut may also grab look-alike table patches)
    n, comp = cv2.connectedComponents(sel, connectivity=8)
    if n > 2:
        fs = np.round(fg_seeds - off - 0.5).astype(int)
        fs = fs[(fs[:, 0] >= 0) & (fs[:, 0] < sel.shape[1]) & (fs[:, 1] >= 0)
                & (fs[:, 1] < sel.shape[0])]
        keep = np.unique(comp[fs[:, 1], fs[:, 0]]) if len(fs) else np.array([], int)
        keep = keep[keep > 0]
        if len(keep) == 0:
            sizes = np.bincount(comp.ravel())
            sizes[0] = 0
            keep = np.array([int(np.argmax(sizes))])
        sel = np.isin(comp, keep).astype(np.uint8)
    out[y0:y1, x0:x1] = sel
    return out


def raster_triangles(uv: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Pixels whose centres lie in any of the triangles `uv` (T, 3, 2), COLMAP pixel coords.

    Exact centre sampling, not cv2.fillPoly: that also fills every pixel an edge touches,
    which on a mesh of pixel-sized triangles grows the silhouette by ~half a pixel all round
    (+4 % of a 120 px item's area).
    """
    h, w = shape
    out = np.zeros(h * w, bool)
    lo = np.ceil(uv.min(1) - 0.5).astype(np.int64)
    hi = np.floor(uv.max(1) - 0.5).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [w - 1, h - 1])
    size = np.maximum(hi - lo + 1, 0).max(1)
    keep = size > 0
    uv, lo, size = uv[keep], lo[keep], size[keep]
    for n in np.unique(size):
        sel = size == n
        t = uv[sel]
        o = lo[sel]
        g = np.arange(n)
        gx, gy = np.meshgrid(g, g)
        px = o[:, 0, None] + gx.ravel() + 0.5
        py = o[:, 1, None] + gy.ravel() + 0.5
        a, b, c = t[:, 0], t[:, 1], t[:, 2]

        def edge(p, q, _px=px, _py=py):
            return ((q[:, 0] - p[:, 0])[:, None] * (_py - p[:, 1, None])
                    - (q[:, 1] - p[:, 1])[:, None] * (_px - p[:, 0, None]))

        e1, e2, e3 = edge(a, b), edge(b, c), edge(c, a)
        inside = (((e1 >= 0) & (e2 >= 0) & (e3 >= 0)) | ((e1 <= 0) & (e2 <= 0) & (e3 <= 0)))
        ix, iy = px.astype(np.int64), py.astype(np.int64)
        inside &= (ix < w) & (iy < h)
        out[(iy * w + ix)[inside]] = True
    return out.reshape(h, w)


def _colour_init(img: np.ndarray, gc: np.ndarray, k: int, seed: int) -> None:
    """Relabel the undecided pixels by their k nearest sure pixels in colour.

    GrabCut learns its first colour models from the initial labels; a prior region that is
    a third table (the convex hull of the points, a hole, a shadow) teaches the food model
    table colours, and the cut then keeps what it should drop. The sure pixels (seeds, the
    far ring, the plane-matched table) are a clean sample of both.
    """
    lab = cv2.cvtColor(img, cv2.COLOR_BGR2Lab).reshape(-1, 3).astype(np.float32)
    g = gc.reshape(-1)
    fg = np.flatnonzero(g == cv2.GC_FGD)
    bg = np.flatnonzero(g == cv2.GC_BGD)
    if len(fg) < 20 or len(bg) < 20:
        return
    rng = np.random.default_rng(seed)
    n = 3000
    fg = fg if len(fg) <= n else rng.choice(fg, n, replace=False)
    bg = bg if len(bg) <= n else rng.choice(bg, n, replace=False)
    samples = np.vstack([lab[fg], lab[bg]])
    is_fg = np.r_[np.ones(len(fg)), np.zeros(len(bg))]
    # balance the classes so the larger sample does not win by numbers alone
    w = np.r_[np.full(len(fg), 1 / len(fg)), np.full(len(bg), 1 / len(bg))]
    und = np.flatnonzero((g == cv2.GC_PR_FGD) | (g == cv2.GC_PR_BGD))
    if len(und) == 0:
        return
    _, nn = cKDTree(samples).query(lab[und], k=k)
    vote = (w[nn] * is_fg[nn]).sum(1) / w[nn].sum(1)
    g[und] = np.where(vote > 0.5, cv2.GC_PR_FGD, cv2.GC_PR_BGD)


def _plane_homography(vi: View, vj: View, plane: Plane) -> np.ndarray:
    """3x3 map of OpenCV pixel coordinates of `vi` to those of `vj` for points on `plane`."""
    ni = vi.R @ plane.normal
    di = plane.offset - ni @ vi.t
    Rij = vj.R @ vi.R.T
    tij = vj.t - Rij @ vi.t
    H = vj.K @ (Rij - np.outer(tij, ni) / di) @ np.linalg.inv(vi.K)
    shift = np.array([[1.0, 0, 0.5], [0, 1, 0.5], [0, 0, 1]])
    return np.linalg.inv(shift) @ H @ shift


def _zncc(a: np.ndarray, b: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    def mean(x):
        return cv2.boxFilter(x, -1, (k, k))

    ma, mb = mean(a), mean(b)
    va = mean(a * a) - ma * ma
    vb = mean(b * b) - mb * mb
    return (mean(a * b) - ma * mb) / np.sqrt(np.maximum(va * vb, 1e-6)), np.minimum(va, vb)


def plane_evidence(view: View, others: list[View], plane: Plane, x0: int, y0: int, f: float,
                   shape: tuple[int, int], s: AutoMaskSettings) -> np.ndarray:
    """Pixels of a crop (offset x0, y0, scale f) surely on the table: their texture matches
    every neighbour view warped through the plane's homography, over a whole window.

    Food and anything else off the table is displaced by parallax in the neighbours and does
    not match; a cast shadow or the table seen through a hole does (a table point is a table
    point, lit or not). Eroding by the window makes a window straddling the item's outline
    (mostly table, so matching) not count for its food pixels.
    """
    h, w = shape
    A = np.array([[1 / f, 0, (0.5 / f - 0.5) + x0], [0, 1 / f, (0.5 / f - 0.5) + y0],
                  [0, 0, 1.0]])
    grey = cv2.cvtColor(view.image, cv2.COLOR_RGB2GRAY)
    a = cv2.warpPerspective(grey, A, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    a = a.astype(np.float32)
    k = s.zncc_window
    ok = np.ones((h, w), bool)
    for o in others:
        M = _plane_homography(view, o, plane) @ A
        g = cv2.cvtColor(o.image, cv2.COLOR_RGB2GRAY)
        b = cv2.warpPerspective(g, M, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        inside = cv2.warpPerspective(np.ones(g.shape, np.uint8), M, (w, h),
                                     flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP) > 0
        z, var = _zncc(a, b.astype(np.float32), k)
        ok &= inside & (z > s.zncc_min) & (var > s.texture_var_min)
    if not others:
        return np.zeros((h, w), bool)
    return cv2.erode(ok.astype(np.uint8), np.ones((k, k), np.uint8)) > 0


def neighbours(views: list[View], centre: np.ndarray, lo_deg: float = 6.0,
               hi_deg: float = 35.0, best_deg: float = 15.0) -> list[list[int]]:
    """For each view, two others seeing `centre` from nearby directions on either side."""
    d = np.stack([v.center - centre for v in views])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ang = np.degrees(np.arccos(np.clip(d @ d.T, -1, 1)))
    out = []
    for i in range(len(views)):
        cand = [j for j in range(len(views)) if j != i and lo_deg <= ang[i, j] <= hi_deg]
        if not cand:
            out.append([])
            continue
        j1 = min(cand, key=lambda j: abs(ang[i, j] - best_deg))
        t1 = d[j1] - d[i]
        rest = [j for j in cand if j != j1]
        if not rest:
            out.append([j1])
            continue
        # the second on the other side, so a table point hidden by the food in one is not
        # hidden in both
        j2 = min(rest, key=lambda j: float(np.dot(d[j] - d[i], t1)) / max(
            np.linalg.norm(d[j] - d[i]), 1e-9) + abs(ang[i, j] - best_deg) / 90)
        out.append([j1, j2])
    return out


def silhouette(mesh, view: View) -> np.ndarray:
    """Binary image of where a closed mesh covers the view."""
    uv, z = view.project(np.asarray(mesh.vertices))
    F = np.asarray(mesh.faces)
    F = F[(z[F] > 1e-3).all(1)]
    if len(F) == 0:
        return np.zeros((view.height, view.width), np.uint8)
    V = np.asarray(mesh.vertices)
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    # a closed, outward-facing surface's front faces alone cover its silhouette
    front = uv[F[np.einsum("ij,ij->i", n, V[F[:, 0]] - view.center) <= 0]]
    return raster_triangles(front, (view.height, view.width)).astype(np.uint8)


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    u = np.count_nonzero(a | b)
    return 1.0 if u == 0 else np.count_nonzero(a & b) / u


# ------------------------------------------------------------------------- main


def generate_masks(views: list[View], model: SparseModel, conf, ws,
                   settings: AutoMaskSettings | None = None
                   ) -> tuple[list[View], int, dict]:
    """Label masks (1..k) for views without masks; returns the views, k and an info dict."""
    t0 = time.perf_counter()
    s = settings or AutoMaskSettings()
    found = find_items(model, views, s)
    plane = found.plane
    index = {n: i for i, n in enumerate(model.image_names)}
    vidx = [index.get(v.name, -1) for v in views]
    # which sparse points each image observed (its own keypoints: visible there for sure)
    lens = np.array([len(t) for t in model.tracks], int)
    rows = np.repeat(np.arange(len(lens)), lens)
    cols = np.concatenate(model.tracks) if len(lens) else np.empty(0, int)
    observed = coo_matrix((np.ones(len(rows), bool), (rows, cols)),
                          shape=(len(model.points), max(1, len(model.image_names)))).tocsc()

    def seeds_in(vi: int, pts: np.ndarray) -> np.ndarray:
        if vi < 0:
            return np.empty(0, int)
        col = observed.indices[observed.indptr[vi]:observed.indptr[vi + 1]]
        return pts[np.isin(pts, col, assume_unique=False)]

    masks = [np.zeros((v.height, v.width), np.uint8) for v in views]
    ious = []
    hulls = []
    rounds_used = 0
    for k, idx in enumerate(found.points, start=1):
        X = model.points[idx]
        prior_pts = np.vstack([X, plane.project(X)]) if s.prior_footprint else X
        hull = None
        per_view: list[np.ndarray] = []
        nbrs = neighbours(views, X.mean(0))
        for rnd in range(max(1, s.rounds)):

            def one(i, _hull=hull, _rnd=rnd):
                v = views[i]
                fg = seeds_in(vidx[i], idx)
                fg_uv = _project(v, model.points[fg]) if len(fg) else np.empty((0, 2))
                bg = seeds_in(vidx[i], found.table)
                bg_uv = _project(v, model.points[bg]) if len(bg) else np.empty((0, 2))
                core = None
                if _hull is None:
                    prior = _polygon_mask((v.height, v.width), _project(v, prior_pts))
                else:
                    prior = silhouette(_hull.mesh, v)
                    if s.hull_core_px > 0:
                        k = 2 * s.hull_core_px + 1
                        core = cv2.erode(prior, np.ones((k, k), np.uint8))
                pbg = None
                if s.plane_cue and nbrs[i]:
                    others = [views[j] for j in nbrs[i]]

                    def pbg(x0, y0, f, shape, _v=v, _o=others):
                        return plane_evidence(_v, _o, plane, x0, y0, f, shape, s)

                return _grabcut(v, prior, fg_uv, bg_uv, s, seed=1000 * _rnd + i, core=core,
                                plane_bg=pbg)

            with ThreadPoolExecutor(s.threads) as ex:
                per_view = list(ex.map(one, range(len(views))))
            probe = [replace(v, mask=m) for v, m in zip(views, per_view, strict=True)]
            try:
                hull = carve_visual_hull(probe, label=1, plane=plane, settings=s.hull)
            except ReconstructionError as e:
                raise ReconstructionError(
                    f"automatic masks of item {k} do not agree across views ({e.message})",
                    fix="provide masks (masks/<stem>.png), or capture the food on a plain, "
                        "contrasting table") from None
            rounds_used = rnd + 1
        with ThreadPoolExecutor(s.threads) as ex:
            sils = list(ex.map(lambda v, _h=hull: silhouette(_h.mesh, v), views))
        if s.strict_final:
            hull, sils = _strict_hull(views, per_view, sils, plane, s)
        hulls.append(hull)
        ious.append(float(np.mean([_iou(a > 0, b > 0) for a, b in
                                   zip(per_view, sils, strict=True)])))
        for m, sil in zip(masks, sils, strict=True):
            # several items: the nearer one occludes (labels are written nearest last)
            m[(sil > 0) & (m == 0)] = k
    # where items overlap in a view the one nearer the camera wins
    if len(found.points) > 1:
        cents = [model.points[idx].mean(0) for idx in found.points]
        for vi, v in enumerate(views):
            depth = [float(v.to_camera(c[None])[0, 2]) for c in cents]
            order = np.argsort(depth)[::-1]
            m = np.zeros_like(masks[vi])
            for j in order:
                m[silhouette(hulls[j].mesh, v) > 0] = j + 1
            masks[vi] = m
    out = [replace(v, mask=m) for v, m in zip(views, masks, strict=True)]
    n_items = len(found.points)
    _write_pngs(ws, out, n_items)
    info = {"method": METHOD, "items": n_items,
            "points_per_item": [int(len(i)) for i in found.points],
            "table_points": int(len(found.table)),
            "plane_rms_mm": None if not np.isfinite(plane.rms) else round(plane.rms * 1000, 3),
            "grabcut_hull_iou": [round(x, 4) for x in ious],
            "mean_iou": round(float(np.mean(ious)), 4), "rounds": rounds_used,
            "hull_ml": [round(h.volume_ml, 3) for h in hulls],
            "seconds": round(time.perf_counter() - t0, 2),
            "folder": str(ws.root / "automask")}
    return out, n_items, info


def _strict_hull(views, per_view, sils, plane, s: AutoMaskSettings):
    """The hull of the GrabCut masks with their outliers mended, every view agreeing.

    The tolerant hull sits where the tenth-percentile view puts the outline, so it keeps
    the outward half-pixel every colour segmentation has at a blurred edge (about +2 % of
    volume). Here each mask loses what the tolerant hull carved (another view's evidence)
    and gains only thick pieces it missed that the hull keeps (a failed segmentation), then
    every view must agree.
    """
    opened = []
    k3 = np.ones((3, 3), np.uint8)
    for m, S in zip(per_view, sils, strict=True):
        missed = cv2.morphologyEx(((S > 0) & (m == 0)).astype(np.uint8), cv2.MORPH_OPEN, k3)
        opened.append((((m > 0) & (S > 0)) | (missed > 0)).astype(np.uint8))
    probe = [replace(v, mask=m) for v, m in zip(views, opened, strict=True)]
    hull = carve_visual_hull(probe, label=1, plane=plane,
                             settings=replace(s.hull, min_fraction=1.0))
    with ThreadPoolExecutor(s.threads) as ex:
        sils = list(ex.map(lambda v: silhouette(hull.mesh, v), views))
    return hull, sils


def _write_pngs(ws, views: list[View], n_items: int) -> None:
    final = ws.root / "automask"
    tmp = ws.root / "automask.partial"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    # the values a given label mask would carry, so the folder can be reused as masks/
    values = np.zeros(256, np.uint8)
    for k in range(1, n_items + 1):
        values[k] = 255 if n_items == 1 else 128 + round(127 * k / n_items)
    stems: set[str] = set()
    for v in views:
        stem = os.path.splitext(os.path.basename(v.name))[0]
        if stem in stems:
            stem = os.path.splitext(v.name)[0].replace("/", "__")
        stems.add(stem)
        cv2.imwrite(str(tmp / f"{stem}.png"), values[v.mask])
    shutil.rmtree(final, ignore_errors=True)
    os.replace(tmp, final)
