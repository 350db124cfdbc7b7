"""Label masks for views without any: items, GrabCut, hull rounds (the package's steps)."""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from functools import partial

import cv2
import numpy as np
from scipy.sparse import coo_matrix, csc_matrix

from vole_mvs.colmap.model import SparseModel
from vole_mvs.errors import ReconstructionError
from vole_mvs.mvs.automask.evidence import (
    close_views,
    grey_image,
    interior_table,
    neighbours,
    view_evidence,
)
from vole_mvs.mvs.automask.grabcut import grabcut
from vole_mvs.mvs.automask.items import Items, find_items
from vole_mvs.mvs.automask.settings import METHOD, AutoMaskSettings
from vole_mvs.mvs.hull import HullResult, carve_visual_hull
from vole_mvs.mvs.raster import Faces, ellipse, polygon_mask, silhouette
from vole_mvs.mvs.views import View

PerItem = list[list[np.ndarray]]
"""Per item, per view: a binary (0/1) image."""


def _map(fn, items, threads: int) -> list:
    if threads <= 1:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(threads) as ex:
        return list(ex.map(fn, items))


def _project(view: View, X: np.ndarray) -> np.ndarray:
    uv, z = view.project(X)
    return uv[z > 1e-3]


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    u = np.count_nonzero(a | b)
    return 1.0 if u == 0 else np.count_nonzero(a & b) / u


@dataclass(frozen=True)
class _Context:
    """What every step of one run shares: the inputs and what the sparse model says."""

    views: list[View]
    model: SparseModel
    s: AutoMaskSettings
    found: Items
    vidx: list[int]
    """Per view, its image's index in the model (-1: none)."""
    observed: csc_matrix
    """(point, image): the image observed the point (its own keypoint: visible there)."""
    greys: dict[str, np.ndarray]
    """Grey images by view name (plane cue only)."""

    @property
    def n_items(self) -> int:
        return len(self.found.points)

    @property
    def centres(self) -> list[np.ndarray]:
        return [self.model.points[i].mean(0) for i in self.found.points]

    def grey(self, v: View) -> np.ndarray:
        return self.greys[v.name]

    def split(self, flat: list) -> PerItem:
        """A flat list of per-(item, view) results, item-major, as PerItem."""
        n = len(self.views)
        return [flat[k * n:(k + 1) * n] for k in range(self.n_items)]

    def jobs(self) -> list[tuple[int, int]]:
        return [(k, i) for k in range(self.n_items) for i in range(len(self.views))]


def _context(views: list[View], model: SparseModel, s: AutoMaskSettings) -> _Context:
    found = find_items(model, views, s)
    index = {n: i for i, n in enumerate(model.image_names)}
    vidx = [index.get(v.name, -1) for v in views]
    lens = np.array([len(t) for t in model.tracks], int)
    rows = np.repeat(np.arange(len(lens)), lens)
    cols = np.concatenate(model.tracks) if len(lens) else np.empty(0, int)
    observed = coo_matrix((np.ones(len(rows), bool), (rows, cols)),
                          shape=(len(model.points), max(1, len(model.image_names)))).tocsc()
    greys = {v.name: grey_image(v) for v in views} if s.plane_cue else {}
    return _Context(views, model, s, found, vidx, observed, greys)


def _seeds_uv(c: _Context, i: int, pts: np.ndarray) -> np.ndarray:
    """Where view `i` sees those of the points `pts` it observed itself."""
    if c.vidx[i] < 0 or len(pts) == 0:
        return np.empty((0, 2))
    col = c.observed.indices[c.observed.indptr[c.vidx[i]]:c.observed.indptr[c.vidx[i] + 1]]
    return _project(c.views[i], c.model.points[pts[np.isin(pts, col)]])


def _combine(c: _Context, i: int, per_item: list[np.ndarray]) -> np.ndarray:
    """One label image from per-item masks; where they overlap the nearer item wins."""
    v = c.views[i]
    depth = [float(v.to_camera(x[None])[0, 2]) for x in c.centres]
    lab = np.zeros((v.height, v.width), np.uint8)
    for k in np.argsort(depth)[::-1]:
        lab[per_item[k] > 0] = k + 1
    return lab


def _point_priors(c: _Context) -> PerItem:
    """Per item and view, the convex hull of the item's points (and their footprints)."""
    priors = []
    for idx in c.found.points:
        X = c.model.points[idx]
        pts = np.vstack([X, c.found.plane.project(X)]) if c.s.prior_footprint else X
        priors.append([polygon_mask((v.height, v.width), _project(v, pts)) for v in c.views])
    return priors


def _evidence(c: _Context, priors: PerItem) -> list[tuple[np.ndarray, np.ndarray] | None]:
    """Per view, the plane sweep's (on the table, above it) maps around the items."""
    if not c.s.plane_cue:
        return [None] * len(c.views)
    items, plane, views = c.found.points, c.found.plane, c.views
    nbrs = neighbours(views, np.mean([c.model.points[i].mean(0) for i in items], axis=0))
    heights = plane.signed_distance(np.concatenate([c.model.points[i] for i in items]))
    top = min(c.s.max_height_m, 1.15 * float(np.percentile(heights, 99)) + 0.005)

    def one(i):
        return view_evidence(views[i], [views[j] for j in nbrs[i]], plane, top,
                             np.any([p[i] for p in priors], axis=0), c.s, c.grey)

    return _map(one, range(len(views)), c.s.threads)


def _segment_one(c: _Context, priors: PerItem, rnd: int, holes, evidence, last,
                 job: tuple[int, int]) -> np.ndarray:
    k, i = job
    s = c.s
    if last is not None and (holes is None or holes[k][i] is None) and _iou(
            last[k][i] > 0, priors[k][i] > 0) >= s.refine_skip_iou:
        # the views already agree here: another GrabCut would redraw the same line
        return last[k][i]
    others = [priors[j][i] for j in range(c.n_items) if j != k]
    exclude = np.any(others, axis=0) if others else None
    return grabcut(c.views[i], priors[k][i], _seeds_uv(c, i, c.found.points[k]),
                   _seeds_uv(c, i, c.found.table),
                   s if rnd == 0 else replace(
                       s, grabcut_iterations=s.grabcut_iterations_refine,
                       grabcut_max_side=s.grabcut_max_side_refine),
                   seed=(rnd * c.n_items + k) * 10007 + i,
                   evidence=evidence[i], exclude=exclude,
                   table=None if holes is None else holes[k][i])


def _segment(c: _Context, priors: PerItem, rnd: int, holes, evidence,
             last: PerItem | None = None) -> PerItem:
    """GrabCut of every item in every view, started from `priors`."""
    one = partial(_segment_one, c, priors, rnd, holes, evidence, last)
    return c.split(_map(one, c.jobs(), c.s.threads))


def _carve(c: _Context, per_item: PerItem, min_fraction: float, final: bool = False
           ) -> list[HullResult]:
    """Per item, the visual hull of its masks with `min_fraction` of the views agreeing."""
    n_items = c.n_items
    labels = [_combine(c, i, [per_item[k][i] for k in range(n_items)])
              for i in range(len(c.views))]
    probe = [replace(v, mask=m) for v, m in zip(c.views, labels, strict=True)]
    hs = replace(c.s.hull, min_fraction=min_fraction,
                 resolution=c.s.hull.resolution if final else c.s.round_resolution)
    out = []
    for k in range(n_items):
        try:
            out.append(carve_visual_hull(probe, label=k + 1, plane=c.found.plane, settings=hs))
        except ReconstructionError as e:
            raise ReconstructionError(
                f"automatic masks of item {k + 1} of {n_items} do not agree across views "
                f"({e.message})",
                fix="provide masks (masks/<stem>.png), or capture the food on a plain, "
                    "contrasting table") from None
    return out


def _silhouettes(c: _Context, hulls: list[HullResult]) -> PerItem:
    faces = [Faces(h.mesh) for h in hulls]
    return c.split(_map(lambda job: silhouette(faces[job[0]], c.views[job[1]]), c.jobs(),
                        c.s.threads))


def _holes(c: _Context, sils: PerItem, close: list[list[int]]) -> list[list]:
    """Per item and view, the table seen through a hole in the item's silhouette, or None."""
    views, plane = c.views, c.found.plane

    def one(sil, i):
        return interior_table(views[i], [views[j] for j in close[i]], plane, sil[i] > 0, c.s,
                              c.grey)

    return [_map(partial(one, sils[k]), range(len(views)), c.s.threads)
            for k in range(c.n_items)]


def _info(c: _Context, ious: list[float], rounds: int, hulls: list[HullResult]) -> dict:
    plane = c.found.plane
    return {"method": METHOD, "items": c.n_items,
            "points_per_item": [int(len(i)) for i in c.found.points],
            "table_points": int(len(c.found.table)),
            "plane_rms_mm": None if not np.isfinite(plane.rms) else round(plane.rms * 1000, 3),
            "dish_floor_mm": None if c.found.dish is None else round(
                c.found.dish.rise_m * 1000, 1),
            "grabcut_hull_iou": [round(x, 4) for x in ious],
            "mean_iou": round(float(np.mean(ious)), 4), "rounds": rounds,
            "hull_ml": [round(h.volume_ml, 3) for h in hulls]}


def generate_masks(views: list[View], model: SparseModel,
                   settings: AutoMaskSettings | None = None
                   ) -> tuple[list[View], int, dict]:
    """Label masks (1..k) for views without masks; returns the views, k and an info dict.

    Keeping them is the caller's (the masks stage): this only computes.
    """
    t0 = time.perf_counter()
    s = settings or AutoMaskSettings()
    c = _context(views, model, s)
    priors = _point_priors(c)
    evidence = _evidence(c, priors)
    close = close_views(views, np.mean(c.centres, axis=0))
    holes = None
    rounds = max(1, s.rounds)
    per_view = None
    for rnd in range(rounds):
        per_view = _segment(c, priors, rnd, holes, evidence, per_view)
        hulls = _carve(c, per_view, s.hull.min_fraction)
        priors = _silhouettes(c, hulls)
        if s.plane_cue and s.find_holes:
            holes = _holes(c, priors, close)
    ious = [float(np.mean([_iou(a > 0, b > 0) for a, b in zip(per_view[k], priors[k],
                                                              strict=True)]))
            for k in range(c.n_items)]
    if s.strict_final:
        hulls = _carve(c, _mended(per_view, priors, evidence, holes, s.mend_strip_frac,
                                  s.base_band_px), s.final_min_fraction, final=True)
        priors = _silhouettes(c, hulls)
    masks = [_combine(c, i, [priors[k][i] for k in range(c.n_items)])
             for i in range(len(views))]
    out = [replace(v, mask=m) for v, m in zip(views, masks, strict=True)]
    info = {**_info(c, ious, rounds, hulls), "seconds": round(time.perf_counter() - t0, 2)}
    return out, c.n_items, info


def _mended(per_view, sils, evidence, holes, long_px: float = 0.0, base_px: int = 4):
    """Each GrabCut mask less what the tolerant hull carved (other views' evidence), plus
    the thick pieces it missed that the hull keeps (a failed segmentation) unless this view
    sees the table there (a hole or a gap the hull cannot carve: no view but a few sees
    through it).

    The tolerant hull sits where the tenth-percentile view puts the outline, so it keeps
    the outward half-pixel a colour segmentation has at a blurred edge (about +2 % of
    volume); the hull of the mended masks, with every view agreeing, does not.
    """
    k3 = np.ones((3, 3), np.uint8)
    out = []
    for k, (ms, ss) in enumerate(zip(per_view, sils, strict=True)):
        item = []
        for i, (m, S) in enumerate(zip(ms, ss, strict=True)):
            gap = ((S > 0) & (m == 0)).astype(np.uint8)
            missed = cv2.morphologyEx(gap, cv2.MORPH_OPEN, k3)
            if long_px > 0 and gap.any():
                # a thin strip missed along much of the outline (a dark underside taken for
                # its shadow) is a failure too, not the scatter of a blurred edge
                n, comp, st, _ = cv2.connectedComponentsWithStats(gap, connectivity=8)
                span = np.maximum(st[:, cv2.CC_STAT_WIDTH], st[:, cv2.CC_STAT_HEIGHT])
                big = (span >= long_px * np.sqrt(max(int((S > 0).sum()), 1))) & (
                    np.arange(n) > 0)
                missed |= big[comp].astype(np.uint8)
            if missed.any():
                n, comp = cv2.connectedComponents(missed, connectivity=8)
                table = evidence[i][0] if evidence[i] is not None else None
                if table is not None:
                    table = table & ~(cv2.dilate(m.astype(np.uint8), ellipse(base_px)) > 0)
                if holes is not None and holes[k][i] is not None:
                    table = holes[k][i] if table is None else table | holes[k][i]
                if table is not None and n > 1:
                    hits = np.bincount(comp[table], minlength=n)
                    area = np.bincount(comp.ravel(), minlength=n)
                    seen_table = hits >= np.maximum(3, 0.02 * area)
                    seen_table[0] = True
                    missed = (~seen_table[comp]).astype(np.uint8)
            item.append((((m > 0) & (S > 0)) | (missed > 0)).astype(np.uint8))
        out.append(item)
    return out

