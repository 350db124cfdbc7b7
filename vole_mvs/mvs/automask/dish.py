"""A dish under the food, from the sparse points standing on the table: its floor, the food
standing on the floor, and the dish's own points (floor, wall, rim), which are no food.

Food served on a dish stands on the dish's floor, a flat surface level with the table some
millimetres above it, which a wall or rim surrounds. Seen from the table, everything the
dish holds up stands "on the table": floor, rim and food would be taken for one item. A
level plane among the standing points is the dish's floor when

- food stands on it: a cluster of points rises clearly above it near the orbit's centre
  (a flat-topped food, a cookie, has nothing standing on its top);
- it is seen beyond that food, clear of the food's footprint but reaching it, in most
  directions about it (a level slice through a curved food, its equator, lies along the
  food's own outline; a bowl's floor lies inside its wall; a level ring at a rim's height
  lies far from the food);
- it holds a fair number of points there (the table's stray points a few millimetres
  above it are level too, but few and scattered everywhere).

The lowest such plane is the floor (a higher one is a step of the rim). The clusters
standing on it all around the food, or beyond the floor seen in their direction, are the
dish's wall; the others are food.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from vole_mvs.errors import ReconstructionError
from vole_mvs.mvs.automask.cluster import cluster_footprints
from vole_mvs.mvs.automask.settings import AutoMaskSettings
from vole_mvs.mvs.contact import RING_M
from vole_mvs.mvs.support import Plane, fit_support_plane

SECTORS = 8
"""Directions about the food in which the floor and a wall are looked for."""


@dataclass(frozen=True)
class Dish:
    """What the standing points say about a dish under the food."""

    floor: Plane
    """The dish's floor (normal up, like the table's)."""
    food: np.ndarray
    """Indices (into the points given to `find_dish`) of the points standing on the floor
    inside its outline."""
    dish: np.ndarray
    """Indices of the other standing points: the dish's floor, wall and rim."""
    rise_m: float
    """Height of the floor above the table, under the food's centre."""


def _sector(d: np.ndarray, n: int = SECTORS) -> np.ndarray:
    """Which of `n` equal angular sectors each offset d (N, 2) points into."""
    a = np.arctan2(d[:, 1], d[:, 0])
    return np.floor((a + np.pi) / (2 * np.pi) * n).astype(int) % n


def _floor_beyond(food_xy: np.ndarray, floor_xy: np.ndarray, reach: float
                  ) -> tuple[int, int]:
    """In how many directions about the food (its footprint `food_xy`), and by how many of
    its points `floor_xy`, the floor is seen beyond it: clear of it by RING_M, within
    `reach` of it, and farther from its centre than most of the food in that direction (a
    bowl's wall, a ring around its own floor, has the floor inside it)."""
    gap = cKDTree(food_xy).query(floor_xy)[0]
    c = np.median(food_xy, axis=0)
    out = np.zeros(SECTORS, float)
    sf = _sector(food_xy - c)
    rf = np.linalg.norm(food_xy - c, axis=1)
    for k in range(SECTORS):
        if (sf == k).any():
            out[k] = np.percentile(rf[sf == k], 90)
    sg = _sector(floor_xy - c)
    beyond = ((gap >= RING_M) & (gap < reach)
              & (np.linalg.norm(floor_xy - c, axis=1) > out[sg]))
    return len(np.unique(sg[beyond])), int(beyond.sum())


def _beyond_floor(part_xy: np.ndarray, food_xy: np.ndarray, floor_xy: np.ndarray,
                  reach: float) -> bool:
    """Whether most of the points `part_xy` lie beyond the floor seen around the food (its
    footprint `food_xy`; the floor as in `_floor_beyond`): farther from the food's centre
    than that floor in their direction, or, where none is seen, farther than `reach` from
    the food. A piece of the dish's wall or rim: food stands on the floor, not past it."""
    c = np.median(food_xy, axis=0)
    tree = cKDTree(food_xy)
    gap = tree.query(floor_xy)[0]
    near = (gap >= RING_M) & (gap < reach)
    sf = _sector(floor_xy[near] - c)
    rf = np.linalg.norm(floor_xy[near] - c, axis=1)
    sp = _sector(part_xy - c)
    rp = np.linalg.norm(part_xy - c, axis=1)
    beyond = tree.query(part_xy)[0] > reach
    for k in np.unique(sp):
        if (sf == k).any():
            beyond[sp == k] = rp[sp == k] > np.median(rf[sf == k])
    return bool(beyond.mean() > 0.5)


def _surrounds(part_xy: np.ndarray, food_xy: np.ndarray) -> bool:
    """Whether the points `part_xy` lie all around the food's footprint `food_xy`, outside
    it: the dish's wall, seen whole (food does not stand inside a food)."""
    c = np.median(food_xy, axis=0)
    r_food = np.percentile(np.linalg.norm(food_xy - c, axis=1), 90)
    d = part_xy - c
    outside = np.linalg.norm(d, axis=1) > r_food
    return bool(outside.mean() > 0.9 and len(np.unique(_sector(d[outside]))) >= SECTORS - 1)


def _floor_test(X: np.ndarray, floor: Plane, table: Plane, target: np.ndarray,
                hmin: float, s: AutoMaskSettings) -> Dish | None:
    """The dish whose floor `floor` is, or None when the points do not show one there."""
    hf = floor.signed_distance(X)
    on = np.abs(hf) < floor.threshold
    stand = np.flatnonzero(hf > max(hmin, 4.0 * floor.rms))
    if on.sum() < s.min_cluster_points or len(stand) < s.min_cluster_points:
        return None  # nothing stands on it: a flat top, not a floor
    E = table.basis()
    foot = X @ E.T
    lab = cluster_footprints(foot[stand], s)
    ids = [i for i in np.unique(lab[lab >= 0]) if (lab == i).sum() >= s.min_cluster_points]
    if not ids:
        return None
    # the food nearest the orbit's centre; what stands around it or beyond the floor is
    # the dish's wall (seen whole, or in pieces)
    rad = np.linalg.norm(foot[stand] - target @ E.T, axis=1)
    first = min(ids, key=lambda i: float(np.median(rad[lab == i])))
    food_xy = foot[stand[lab == first]]
    sectors, near = _floor_beyond(food_xy, foot[on], s.dish_reach_m)
    if sectors < s.dish_min_sectors or near < s.dish_min_points:
        return None
    wall = [i for i in ids
            if i != first and (_surrounds(foot[stand[lab == i]], food_xy)
                               or _beyond_floor(foot[stand[lab == i]], food_xy, foot[on],
                                                s.dish_reach_m))]
    food = np.zeros(len(X), bool)
    food[stand[~np.isin(lab, wall)]] = True
    rise = float(table.signed_distance(floor.project(np.median(X[food], axis=0))))
    if rise < hmin:
        return None
    return Dish(floor, np.flatnonzero(food), np.flatnonzero(~food), rise)


def find_dish(P: np.ndarray, cand: np.ndarray, table: Plane, cams: np.ndarray,
              target: np.ndarray, hmin: float, s: AutoMaskSettings) -> Dish | None:
    """The dish the points `P[cand]` (standing on `table`) show, or None when they show none.

    `target`: the orbit's centre, where the food is; `hmin`: what counts as standing clear
    of a surface (as for the table). The level planes among the points are tried in turn,
    most populated first (a flat-topped food's top may hold more points than the floor it
    stands on), and the lowest that is a floor wins."""
    X = P[cand]
    left = np.ones(len(X), bool)
    found: list[Dish] = []
    for _ in range(s.dish_planes):
        if left.sum() < 3 * s.min_cluster_points:
            break
        try:
            floor = fit_support_plane(X[left], up=table.normal,
                                      max_tilt_deg=s.dish_max_tilt_deg, cameras=cams)
        except ReconstructionError:
            break
        d = _floor_test(X, floor, table, target, hmin, s)
        if d is not None:
            found.append(Dish(d.floor, cand[d.food], cand[d.dish], d.rise_m))
        left &= np.abs(floor.signed_distance(X)) >= floor.threshold
    # the food stands on the lowest of them (a higher one is a step of the food or the dish)
    return min(found, key=lambda d: d.rise_m) if found else None
