"""Point-cloud masking: which 3D points belong to which food item.

Every point is projected into every view that carries a mask. A view *sees* a
point when the projection lands inside the image with positive depth (no
occlusion test: the masks, not the depth, decide). A point seen by a view is
*inside* label k there when the mask pixel under it is k.

Two rules turn the votes into labels:

- ``"all"``: the VolE paper's rule — label k in every view that sees the point.
  One bad mask, or a mask a pixel or two too tight at the silhouette, deletes
  the surface points there, which biases the volume low.
- ``"fraction"``: label k in at least ``min_fraction`` of the views that see it, where a
  view in which the point falls *just* outside the mask (within ``edge_px`` pixels of it)
  abstains instead of voting against. Tolerates a wrong mask or two and a mask a few pixels
  tight.

Why the abstention: the surface points of a convex item crowd near its silhouette in
projection. With a 180 px silhouette, 18 % of an item's points lie within 3 px of the
silhouette edge in any one view, so a 3 px tight mask would vote against each surface point
in ~2 of 12 views on average (up to 4), and ``min_fraction=0.8`` alone would delete ~30 % of
the surface. Abstaining there keeps 99 % of it, while table points next to the item — which
project clearly outside the mask in most views — are still rejected (measured: 2 % of table
points within 5 cm of the item pass, as with exact masks; lowering ``min_fraction`` to 0.6
instead lets 11 % pass).

Pixel convention: pixel (row i, column j) covers ``j <= u < j + 1`` and
``i <= v < i + 1`` (COLMAP's convention, which is where `View.K` comes from).
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial

import cv2
import numpy as np
from scipy import ndimage

from vole_mvs.errors import InputError
from vole_mvs.mvs.views import View

RULES = ("all", "fraction")


@dataclass(frozen=True, eq=False)
class MaskVotes:
    """Per-point mask votes, for labelling and for diagnostics."""

    labels: np.ndarray
    """(L,) the item labels present in the masks, ascending (0 is never one)."""
    seen: np.ndarray
    """(N,) number of masked views in which the point projects inside the image, in front."""
    inside: np.ndarray
    """(N, L) number of those views in which the mask under the point is ``labels[k]``."""
    abstain: np.ndarray
    """(N, L) number of views in which the point falls on background within ``edge_px`` of
    label k's mask (all zero when ``edge_px`` is 0)."""

    @property
    def voting(self) -> np.ndarray:
        """(N, L) views that vote on label k: seen minus abstaining."""
        return self.seen[:, None] - self.abstain

    @property
    def fraction(self) -> np.ndarray:
        """(N, L) inside / voting; 0 where no view votes."""
        with np.errstate(divide="ignore", invalid="ignore"):
            f = self.inside / self.voting
        return np.nan_to_num(f, nan=0.0, posinf=0.0)


def _grown(mask: np.ndarray, px: int) -> np.ndarray:
    """The label image with every background pixel within ``px`` of an item given that item.

    Nearest-label growth: touching items grow into each other's gaps without one overwriting
    the other (a grey dilation would let the larger label win). Computed in the items'
    bounding box only, so full-resolution frames stay cheap.
    """
    if px <= 0:
        return mask
    ys, xs = np.nonzero(mask)
    if ys.size == 0:
        return mask
    h, w = mask.shape
    y0, y1 = max(ys.min() - px - 1, 0), min(ys.max() + px + 2, h)
    x0, x1 = max(xs.min() - px - 1, 0), min(xs.max() + px + 2, w)
    crop = mask[y0:y1, x0:x1]
    background = crop == 0
    if not background.any():
        return mask
    out = mask.copy()
    one = crop.max()
    if np.all((crop == 0) | (crop == one)):
        # one item: "within px of it" is a dilation by the disk of radius px (the same
        # pixels as the distance transform's, at a fraction of its cost)
        r = np.arange(-px, px + 1)
        disk = (r[:, None] ** 2 + r[None, :] ** 2 <= px * px).astype(np.uint8)
        near = cv2.dilate((~background).astype(np.uint8), disk) > 0
        out[y0:y1, x0:x1] = np.where(background & near, one, crop)
        return out
    dist, (ri, ci) = ndimage.distance_transform_edt(background, return_indices=True)
    out[y0:y1, x0:x1] = np.where(background & (dist <= px), crop[ri, ci], crop)
    return out


def _masked_views(views: Sequence[View]) -> list[View]:
    masked = [v for v in views if v.mask is not None]
    if not masked:
        raise InputError(
            "no view carries a mask, so the points cannot be assigned to the food",
            fix="provide masks (given or generated) before point-cloud masking",
        )
    return masked


def mask_vote_stats(
    points: np.ndarray, views: Sequence[View], *, dilate_px: int = 0, edge_px: int = 0,
    threads: int = 2,
) -> MaskVotes:
    """Count, per point, the masked views that see it and how many put it inside each label.

    Views without a mask are skipped (they neither see nor vote). A mask whose size differs
    from ``(view.height, view.width)`` is sampled at the scaled pixel position (``dilate_px``
    and ``edge_px`` are in mask pixels). Masks are first grown by ``dilate_px``; then a point
    on background within ``edge_px`` of label k counts in ``abstain`` for k. ``threads``
    views are looked up at once (numpy releases the GIL); the counts do not depend on it.
    """
    X = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if dilate_px < 0 or edge_px < 0:
        raise ValueError("dilate_px and edge_px must be >= 0")
    masked = _masked_views(views)
    labels = np.unique(np.concatenate([np.unique(v.mask) for v in masked]))
    labels = labels[labels > 0].astype(np.int64)
    # Each thread counts its share of the views into counts of its own, summed at the end.
    shares = [masked[i::max(1, threads)] for i in range(max(1, threads))]
    count = partial(_share_votes, X=X, labels=labels, dilate_px=dilate_px, edge_px=edge_px)
    with ThreadPoolExecutor(len(shares)) as ex:
        parts = list(ex.map(count, shares))
    return MaskVotes(labels=labels, seen=np.sum([p[0] for p in parts], axis=0, dtype=np.int32),
                     inside=np.sum([p[1] for p in parts], axis=0, dtype=np.int32).T.copy(),
                     abstain=np.sum([p[2] for p in parts], axis=0, dtype=np.int32).T.copy())


_SLICE = 1 << 15
"""Points looked up in a view at once: the temporaries of a slice stay in the cache, those
of a whole cloud do not (a pass over all of them per view was memory bound, 1.8x slower)."""


def _share_votes(views: Sequence[View], *, X: np.ndarray, labels: np.ndarray, dilate_px: int,
                 edge_px: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The votes of `views`: (N,) seen, (L, N) inside and (L, N) abstain counts."""
    n = X.shape[0]
    seen = np.zeros(n, dtype=np.int32)
    inside = np.zeros((labels.size, n), dtype=np.int32)
    abstain = np.zeros((labels.size, n), dtype=np.int32)
    finite = np.isfinite(X).all(axis=1)
    for view in views:
        mask = _grown(np.asarray(view.mask), dilate_px)
        near = _grown(mask, edge_px) if edge_px > 0 else None
        for start in range(0, n, _SLICE):
            sl = slice(start, start + _SLICE)
            ok, lab, near_lab = _view_votes(view, X[sl], finite[sl], mask, near)
            seen[sl] += ok
            background = ok & (lab == 0)
            for j, k in enumerate(labels):
                inside[j, sl] += lab == k
                if near_lab is not None:
                    abstain[j, sl] += background & (near_lab == k)
    return seen, inside, abstain


def _view_votes(view: View, x: np.ndarray, finite: np.ndarray, mask: np.ndarray,
                near: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Per point: whether the view sees it, the label of `mask` under it and of `near` (the
    mask grown by edge_px) under it; 0 where the view does not see it."""
    mh, mw = mask.shape[:2]
    uv, z = view.project(x)
    # View.K puts pixel centres at integers: pixel c covers [c - 0.5, c + 0.5).
    u = (uv[:, 0] + 0.5) * (mw / view.width)
    v = (uv[:, 1] + 0.5) * (mh / view.height)
    ok = finite & (z > 0) & (u >= 0) & (u < mw) & (v >= 0) & (v < mh)
    idx = np.flatnonzero(ok)
    row, col = v[idx].astype(np.int64), u[idx].astype(np.int64)
    lab = np.zeros(x.shape[0], dtype=mask.dtype)
    lab[idx] = mask[row, col]
    if near is None:
        return ok, lab, None
    near_lab = np.zeros(x.shape[0], dtype=mask.dtype)
    near_lab[idx] = near[row, col]
    return ok, lab, near_lab


def labels_from_votes(
    votes: MaskVotes, *, rule: str = "fraction", min_fraction: float = 0.8, min_views: int = 2
) -> np.ndarray:
    """(N,) item label per point from precomputed votes, 0 = not food (see `mask_labels`)."""
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
    if not 0.0 < min_fraction <= 1.0:
        raise ValueError("min_fraction must be in (0, 1]")
    n = votes.seen.shape[0]
    out = np.zeros(n, dtype=np.int64)
    if votes.labels.size == 0:
        return out
    voting = votes.voting
    if rule == "all":
        ok = votes.inside == voting
    else:
        # The small slack keeps e.g. 4 of 5 views at min_fraction=0.8 from failing on rounding.
        ok = votes.inside >= min_fraction * voting - 1e-9
    ok &= voting >= max(min_views, 1)
    score = np.where(ok, votes.inside, -1)
    best = score.argmax(axis=1)
    has = ok[np.arange(n), best]
    out[has] = votes.labels[best[has]]
    return out


def mask_labels(
    points: np.ndarray,
    views: Sequence[View],
    *,
    rule: str = "fraction",
    min_fraction: float = 0.8,
    min_views: int = 2,
    dilate_px: int = 0,
    edge_px: int | None = None,
) -> np.ndarray:
    """(N,) item label per point, 0 = not food.

    ``rule="all"``: inside label k in every masked view that sees the point (VolE).
    ``rule="fraction"``: inside label k in at least ``min_fraction`` of the views that vote.
    Views where the point lands on background within ``edge_px`` of label k abstain on k
    (None: 3 px for "fraction", 0 for "all" so the paper's rule stays exact). Points with
    fewer than ``min_views`` voting views get 0. ``dilate_px`` grows every item mask by that
    many pixels first (a margin for masks known to be tight). When several labels pass (only
    possible with ``min_fraction <= 0.5``) the one with the most inside votes wins.
    """
    if edge_px is None:
        edge_px = 3 if rule == "fraction" else 0
    votes = mask_vote_stats(points, views, dilate_px=dilate_px, edge_px=edge_px)
    return labels_from_votes(votes, rule=rule, min_fraction=min_fraction, min_views=min_views)
