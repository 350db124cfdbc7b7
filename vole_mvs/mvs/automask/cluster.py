"""Items among points standing on a surface: clusters of their footprints on it."""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from vole_mvs.mvs.automask.settings import AutoMaskSettings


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
    for a, b in ((0, 1), (1, 0)):
        sel = ~core[pairs[:, a]] & core[pairs[:, b]]
        labels[pairs[sel, a]] = comp[pairs[sel, b]]
    return labels


def cluster_footprints(foot: np.ndarray, s: AutoMaskSettings) -> np.ndarray:
    """Cluster labels (−1 = noise) of footprints (N, 2) on the surface the points stand on."""
    # few points on an item (small or smooth) lie far apart: let the radius follow them
    nn = cKDTree(foot).query(foot, k=min(4, len(foot)))[0][:, -1]
    eps = float(np.clip(3.0 * np.median(nn), s.cluster_eps_m, s.cluster_eps_max_m))
    return _components(foot, eps, s.min_cluster_points)
