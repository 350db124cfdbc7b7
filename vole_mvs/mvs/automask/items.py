"""The food items on the table, from the sparse points: the support plane, the points
standing on it near where the cameras look, and their clusters (one per item)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vole_mvs.colmap.model import SparseModel
from vole_mvs.errors import ReconstructionError
from vole_mvs.geometry import UP, axes_convergence
from vole_mvs.mvs.automask.cluster import cluster_footprints
from vole_mvs.mvs.automask.dish import Dish, find_dish
from vole_mvs.mvs.automask.settings import AutoMaskSettings
from vole_mvs.mvs.floor import seen_floor
from vole_mvs.mvs.support import Plane, fit_support_plane
from vole_mvs.mvs.views import View


def convergence_point(views: list[View]) -> np.ndarray:
    """Least-squares point closest to all optical axes: what an orbit capture looks at."""
    centers = np.stack([v.center for v in views])
    target = axes_convergence(centers, np.stack([v.viewing_direction() for v in views]),
                              max_cond=1e8)
    if target is None:
        # all axes parallel: no convergence; fall back to below the cameras' middle
        return centers.mean(axis=0) - 0.3 * UP
    return target


def _horizontal(d: np.ndarray, n: np.ndarray) -> np.ndarray:
    return d - np.outer(d @ n, n)


@dataclass
class Items:
    plane: Plane
    """The surface the food stands on: the table, or a dish's floor."""
    target: np.ndarray
    points: list[np.ndarray]
    """Per item, indices into model.points."""
    table: np.ndarray
    """Indices of table points near the food (and of the dish's, on a dish)."""
    dish: Dish | None = None
    """The dish the food stands on, if any: `plane` is then its floor."""


def find_items(model: SparseModel, views: list[View], s: AutoMaskSettings) -> Items:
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
    try:
        plane = fit_support_plane(P[near], up=UP, cameras=cams)
    except ReconstructionError as e:  # no table: stand the food on its lowest points
        # the points around what the orbit looks at, not the clutter far below or above it
        ball = ok & (np.linalg.norm(P - target, axis=1) < radius)
        plane = seen_floor(P[ball] if ball.sum() >= 10 else P[near], UP, e.message)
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
    dish = find_dish(P, cand, plane, cams, target, hmin, s) if s.dish else None
    table_near = _table_near(P, ok, h, rad, radius, plane, hmin)
    if dish is not None:
        # the food stands on the dish's floor; the dish around it is background
        plane, cand = dish.floor, dish.food
        h = plane.signed_distance(P)
        hmin = max(s.min_height_m, 4.0 * plane.rms)
        table_near = np.union1d(table_near, dish.dish)
    lab = cluster_footprints(plane.project(P[cand]) @ plane.basis().T, s)
    ids, counts = np.unique(lab[lab >= 0], return_counts=True)
    if len(ids) == 0:
        raise ReconstructionError("the sparse points above the table form no cluster", fix=fix)
    # items: clusters comparably big to the largest and standing clear of the table (a flat
    # patch of mis-triangulated table points is neither); nearest the orbit's centre first
    tall = np.array([np.percentile(h[cand[lab == i]], 90) >= 2 * hmin for i in ids])
    big = (counts >= max(s.min_cluster_points, s.item_min_share * counts.max())) & tall
    if not big.any():
        big = counts == counts.max()
    ids, counts = ids[big], counts[big]
    items = sorted((cand[lab == i] for i in ids), key=lambda idx: float(np.median(rad[idx])))
    return Items(plane, target, items, table_near, dish)


def _table_near(P, ok, h, rad, radius, plane: Plane, hmin: float) -> np.ndarray:
    on_table = max(hmin, 3 * plane.threshold) if np.isfinite(plane.threshold) else hmin
    return np.flatnonzero(ok & (np.abs(h) < on_table) & (rad < 1.5 * radius))
