"""Visual hull (silhouette carving) of one labelled item, coarse to fine, with sub-voxel surfaces.

Each view's mask is turned once into a signed distance field in pixels (positive inside). A
cubic cell is then decided by a single lookup per view: if the distance at its projected centre
exceeds the radius of its projected footprint, the whole cell is on one side of that silhouette.
Only undecided cells are split, so the work follows the surface rather than the volume (a naive
dense carve of 160^3 voxels in 80 views took 75-225 s here). At the finest level the per-view
distances, converted to metres at the sample's depth, are combined into an approximate signed
distance to the hull (the minimum over views: the hull is the intersection of the cones), and
marching cubes places the surface between samples rather than on voxel faces.

Measured against the exact (continuous) hull of a sphere: -0.12 % with exact silhouettes,
-0.6 % to -0.9 % with pixel masks (0.6-1.2 mm pixels): each binary mask's outline is off by
~0.12 px rms, and the minimum over views turns that noise into a small shrinkage.

Masks whose outlines are off by a few pixels (a segmentation tight in one view, loose in
the next, ragged along its edge) break the minimum: at every point it follows the most
eroded view, so the hull shrinks by a multiple of the outline noise (much of a thin item's
volume). With `HullSettings.edge_noise_px` the views that agree within that noise are
averaged instead (`_agree`); `vole_mvs.mvs.hull_noise` finds the noise from the masks.

A visual hull can only over-estimate: concavities and the undercut of a flat-bottomed item near
the table are never outside any silhouette (a few % of volume; see benchmarks/README.md).
It is only as good as the poses: project masks with SfM-refined cameras, never raw AR poses.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np
import trimesh
from scipy import ndimage
from scipy.optimize import linprog

from vole_mvs.errors import ReconstructionError
from vole_mvs.mvs.refine import signed_volume_m3
from vole_mvs.mvs.settings import HullSettings
from vole_mvs.mvs.views import View
from vole_mvs.mvs.voxels import level_set_mesh

_EMPTY, _SPLIT, _FULL = np.int8(-1), np.int8(0), np.int8(1)


@dataclass
class HullResult:
    """A closed surface of the visual hull and what it took to carve it."""

    mesh: trimesh.Trimesh
    """Closed, outward-facing triangle mesh in world metres."""
    volume_ml: float
    """Volume enclosed by `mesh` (divergence theorem), millilitres."""
    voxel_size_m: float
    """Edge of a finest-level voxel."""
    bounds: tuple[np.ndarray, np.ndarray]
    """The world box that was carved (min corner, max corner)."""
    grid_shape: tuple[int, int, int]
    """Finest-level voxels along x, y, z."""
    stats: dict = field(default_factory=dict)
    """Cells examined and decided per level, views used and skipped, seconds, and
    `fractional_volume_ml` (sum of per-voxel fractional occupancy, a check on `volume_ml`)."""


@dataclass
class _PreparedView:
    name: str
    R: np.ndarray
    t: np.ndarray
    fx: float
    fy: float
    skew: float
    cx: float
    cy: float
    width: int
    height: int
    sdf: np.ndarray
    """Signed pixel distance to the carving boundary (label, or label plus other items)."""
    sdf_label: np.ndarray | None
    """Signed pixel distance to this label's own boundary when it differs from `sdf`."""
    bbox: tuple[float | None, float | None, float | None, float | None]
    """u0, u1, v0, v1 of the region that can hold the item; None where it touches the border."""
    far: float = 0.0
    """Value the distance fields are clamped to away from the item (negative of this)."""
    Q: np.ndarray | None = None
    """3x4 float32 projection of grid-relative coordinates to (u z, v z, z)."""

    @property
    def complete(self) -> bool:
        """The item's region does not touch the frame: the view sees all of it."""
        return all(b is not None for b in self.bbox)

    @property
    def f(self) -> float:
        return max(self.fx, self.fy)


def _signed_distance(inside: np.ndarray, blur_px: float, pad_px: int) -> np.ndarray:
    """Pixel-centre distances with the boundary half-way between inside and outside pixels.

    Computed only in a window `pad_px` beyond the region: farther out the field is held at
    -pad_px, which is all a cell's decision needs and saves most of the transform's time.
    """
    h, w = inside.shape
    rows = np.flatnonzero(inside.any(axis=1))
    cols = np.flatnonzero(inside.any(axis=0))
    r0, r1 = max(rows[0] - pad_px, 0), min(rows[-1] + pad_px + 1, h)
    c0, c1 = max(cols[0] - pad_px, 0), min(cols[-1] + pad_px + 1, w)
    m = inside[r0:r1, c0:c1].astype(np.uint8)
    d_in = cv2.distanceTransform(m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    d_out = cv2.distanceTransform(1 - m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    sdf = np.full((h, w), -float(pad_px), np.float32)
    sdf[r0:r1, c0:c1] = np.maximum(np.where(m > 0, d_in - 0.5, 0.5 - d_out), -pad_px)
    if blur_px > 0:
        sdf = cv2.GaussianBlur(sdf, (0, 0), blur_px)
    return sdf


def _bbox(region: np.ndarray) -> tuple[float | None, float | None, float | None, float | None]:
    h, w = region.shape
    rows = np.flatnonzero(region.any(axis=1))
    cols = np.flatnonzero(region.any(axis=0))
    # A region touching the border continues outside the image, where this view says nothing.
    u0 = None if cols[0] == 0 else cols[0] - 1.0
    u1 = None if cols[-1] == w - 1 else cols[-1] + 1.0
    v0 = None if rows[0] == 0 else rows[0] - 1.0
    v1 = None if rows[-1] == h - 1 else rows[-1] + 1.0
    return u0, u1, v0, v1


def _prepare(views: list[View], label: int, s: HullSettings) -> tuple[list[_PreparedView], dict]:
    prepared: list[_PreparedView] = []
    skipped: dict[str, str] = {}
    pad = int(s.sdf_window_px + 3 * s.sdf_blur_px)
    for v in views:
        if v.mask is None:
            skipped[v.name] = "no mask"
            continue
        mask = np.asarray(v.mask)
        if mask.shape[:2] != (v.height, v.width):
            raise ReconstructionError(
                f"mask of view {v.name} is {mask.shape[1]}x{mask.shape[0]}, "
                f"the view is {v.width}x{v.height}",
                fix="resize masks to the working resolution of the views",
            )
        own = mask == label
        if not own.any():
            # An empty mask is far likelier a failed segmentation or a full occlusion than
            # evidence that the item is absent, and it would carve the whole item away.
            skipped[v.name] = f"label {label} absent"
            continue
        if s.other_labels_occlude and ((mask > 0) & ~own).any():
            region = mask > 0
            # Keep only the other-item blobs touching this item: those are what may hide it.
            _, comp = cv2.connectedComponents(region.astype(np.uint8), connectivity=8)
            keep = np.unique(comp[own])
            region = np.isin(comp, keep[keep > 0])
            sdf = _signed_distance(region, s.sdf_blur_px, pad)
            sdf_label = _signed_distance(own, s.sdf_blur_px, pad)
        else:
            region = own
            sdf, sdf_label = _signed_distance(own, s.sdf_blur_px, pad), None
        K = np.asarray(v.K, dtype=np.float64)
        prepared.append(_PreparedView(
            name=v.name, R=np.asarray(v.R, np.float64), t=np.asarray(v.t, np.float64).reshape(3),
            fx=float(K[0, 0]), fy=float(K[1, 1]), skew=float(K[0, 1]),
            cx=float(K[0, 2]), cy=float(K[1, 2]), width=int(v.width), height=int(v.height),
            sdf=sdf, sdf_label=sdf_label, bbox=_bbox(region), far=float(pad),
        ))
    return prepared, skipped


_ROW = 4096  # samples per row of the packed layout; cv2.remap wants maps under 32767 a side


class _Points:
    """Points packed as a (rows, _ROW, 3) float32 image, so cv2 projects and samples them in C."""

    def __init__(self, X: np.ndarray):
        self.n = len(X)
        rows = max(1, -(-self.n // _ROW))
        packed = np.zeros((rows * _ROW, 3), np.float32)
        packed[: self.n] = X
        self.xyz = packed.reshape(rows, _ROW, 3)

    def unpack(self, a: np.ndarray) -> np.ndarray:
        return a.reshape(-1)[: self.n]


def _lookup(pv: _PreparedView, pts: _Points, near: float):
    """Pixel position, depth, whether the view votes, and the signed pixel distances (carving
    region, own label) at packed points (grid-relative; `pv.Q` holds the shift)."""
    o = cv2.transform(pts.xyz, pv.Q)
    z = o[..., 2]
    iz = 1.0 / np.maximum(z, near)
    u = o[..., 0] * iz
    v = o[..., 1] * iz
    if pv.complete:
        # The whole item is in this frame, so what falls outside the frame (or behind the
        # camera) is not the item: the view votes everywhere.
        np.clip(u, -2.0, pv.width + 1.0, out=u)
        np.clip(v, -2.0, pv.height + 1.0, out=v)
        behind = z <= near
        far = -float(pv.far)
        sd = cv2.remap(pv.sdf, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                       borderValue=far)
        sd[behind] = far
        if pv.sdf_label is None:
            sdl = sd
        else:
            sdl = cv2.remap(pv.sdf_label, u, v, cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_CONSTANT, borderValue=far)
            sdl[behind] = far
        return u, v, z, np.ones(z.shape, bool), sd, sdl
    # The item runs off this frame: beyond the frame the view says nothing.
    seen = (z > near) & (u >= -0.5) & (u <= pv.width - 0.5) & (v >= -0.5) & (v <= pv.height - 0.5)
    sd = cv2.remap(pv.sdf, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    sdl = sd if pv.sdf_label is None else cv2.remap(
        pv.sdf_label, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return u, v, z, seen, sd, sdl


def _default_bounds(views: list[_PreparedView], plane, s: HullSettings):
    """Bounding box of the intersection of the masks' bounding-rectangle frusta (linear
    programs). With `min_fraction` < 1 the views a point may fall outside of are not allowed
    to cut the box either: on each side the most constraining views are dropped in turn."""
    A, b, owner = [], [], []
    for i, pv in enumerate(views):
        K = np.array([[pv.fx, pv.skew, pv.cx], [0.0, pv.fy, pv.cy], [0.0, 0.0, 1.0]])
        e3 = np.array([0.0, 0.0, 1.0])
        u0, u1, v0, v1 = pv.bbox
        rows = [e3 * 1.0]  # in front of the camera
        rhs_near = [s.near_m]
        if u0 is not None:
            rows.append(K[0] - u0 * e3)
            rhs_near.append(0.0)
        if u1 is not None:
            rows.append(u1 * e3 - K[0])
            rhs_near.append(0.0)
        if v0 is not None:
            rows.append(K[1] - v0 * e3)
            rhs_near.append(0.0)
        if v1 is not None:
            rows.append(v1 * e3 - K[1])
            rhs_near.append(0.0)
        for a, c in zip(rows, rhs_near, strict=True):
            # a . (R X + t) >= c  <=>  -(a R) . X <= a . t - c
            A.append(-(a @ pv.R))
            b.append(a @ pv.t - c)
            owner.append(i)
    if plane is not None:
        n = np.asarray(plane.normal, dtype=np.float64)
        A.append(-n)
        b.append(float(plane.offset))
        owner.append(-1)
    A, b, owner = np.asarray(A), np.asarray(b), np.asarray(owner)
    may_drop = len(views) - math.ceil(s.min_fraction * len(views) - 1e-6)
    lo, hi = np.zeros(3), np.zeros(3)
    for axis in range(3):
        for sign, out in ((1.0, lo), (-1.0, hi)):
            c = np.zeros(3)
            c[axis] = sign
            keep = np.ones(len(b), bool)
            res = linprog(c, A_ub=A, b_ub=b, bounds=[(None, None)] * 3, method="highs")
            if res.status == 2:
                raise ReconstructionError(
                    "the masks' viewing cones do not intersect",
                    fix="the poses and masks disagree: refine poses by SfM, check the label",
                )
            if res.status != 0:
                raise ReconstructionError(
                    "the masks' viewing cones do not enclose a finite region",
                    fix="capture the item from more directions, or pass bounds explicitly",
                )
            best = res.x[axis]
            for _ in range(may_drop):
                # The view whose rows price the optimum highest is the one cutting this side.
                price = np.zeros(len(views))
                np.add.at(price, owner[keep & (owner >= 0)],
                          -res.ineqlin.marginals[owner[keep] >= 0])
                if not price.any():
                    break
                keep &= owner != int(np.argmax(price))
                res = linprog(c, A_ub=A[keep], b_ub=b[keep], bounds=[(None, None)] * 3,
                              method="highs")
                if res.status != 0:
                    break
                best = res.x[axis]
            out[axis] = best
    pad = s.bounds_padding * (hi - lo) + 1e-4
    return lo - pad, hi + pad


def _plane_height(pts: _Points, plane, origin: np.ndarray) -> np.ndarray:
    n = np.asarray(plane.normal, np.float64)
    d = float(plane.offset) + float(n @ origin)
    x = pts.xyz
    return x[..., 0] * np.float32(n[0]) + x[..., 1] * np.float32(n[1]) + (
        x[..., 2] * np.float32(n[2]) + np.float32(d))


def _classify(views, pts: _Points, half: float, plane, origin, s: HullSettings) -> np.ndarray:
    """State of cells (centres `pts`, half-edge `half`) from one lookup per view."""
    shape = pts.xyz.shape[:2]
    n_see = np.zeros(shape, np.int16)
    n_out = np.zeros(shape, np.int16)
    n_in = np.zeros(shape, np.int16)
    rho = half * math.sqrt(3.0)
    for pv in views:
        u, v, z, seen, sd, sdl = _lookup(pv, pts, s.near_m)
        # Footprint radius of the cell's bounding sphere; off-axis projection stretches it.
        off2 = ((u - pv.cx) ** 2 + (v - pv.cy) ** 2) * np.float32(1.0 / pv.f**2)
        r = np.float32(pv.f * rho) / np.maximum(z - np.float32(rho), s.near_m) * (1.0 + off2)
        r += np.float32(s.margin_px)
        n_see += seen
        # with edge noise the hull's distance may lie up to 3σ above the nearest view's
        n_out += seen & (sd < -(r + np.float32(3.0 * s.edge_noise_px)))
        n_in += seen & (sdl > r)
    need = np.maximum(np.ceil(s.min_fraction * n_see - 1e-6), 1)
    empty = (n_see - n_out < need) | (n_see < s.min_views)
    full = (n_in >= need) & (n_in >= s.min_label_fraction * n_see) & ~empty
    if plane is not None:
        h = _plane_height(pts, plane, origin)
        empty |= h < -rho
        full &= h > rho
    state = np.full(shape, _SPLIT, np.int8)
    state[full] = _FULL
    state[empty] = _EMPTY
    return pts.unpack(state)


def _signed_hull_distance(views, pts: _Points, plane, origin, s: HullSettings) -> np.ndarray:
    """Approximate signed distance (metres, positive inside) to the hull at packed points."""
    shape = pts.xyz.shape[:2]
    n_see = np.zeros(shape, np.int16)
    n_own = np.zeros(shape, np.int16)
    use_order = s.min_fraction < 1.0 or s.edge_noise_px > 0
    noise = np.empty((len(views), *shape), np.float32) if s.edge_noise_px > 0 else None
    phi = np.full(shape, np.inf, np.float32)
    per_view = np.full((len(views), *shape), np.inf, np.float32) if use_order else None
    for i, pv in enumerate(views):
        _, _, z, seen, sd, sdl = _lookup(pv, pts, s.near_m)
        # Pixels to metres at the point's depth: the scale only matters near zero, where the
        # linear interpolation of marching cubes places the surface.
        px_m = np.maximum(z, s.near_m) * np.float32(1.0 / pv.f)
        d = sd * px_m
        d[~seen] = np.inf
        if noise is not None:
            noise[i] = px_m * np.float32(s.edge_noise_px)
        n_see += seen
        n_own += seen & (sdl > 0)
        if use_order:
            per_view[i] = d
        else:
            np.minimum(phi, d, out=phi)
    if use_order:
        need = np.maximum(np.ceil(s.min_fraction * n_see - 1e-6), 1).astype(np.int64)
        k = np.clip(n_see - need, 0, len(views) - 1)
        if noise is not None:
            phi = _agree(per_view, noise, k)
        else:
            per_view.sort(axis=0)
            phi = np.take_along_axis(per_view, k[None], axis=0)[0]
    bad = (n_see < s.min_views) | (n_own < s.min_label_fraction * n_see)
    if plane is not None:
        phi = np.minimum(phi, _plane_height(pts, plane, origin))
    phi[bad] = -np.inf
    return pts.unpack(phi)


def _agree(d: np.ndarray, noise: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Per point, the mean of the views' distances ``d`` (views × points) weighted by how
    far each lies above the (k+1)-th smallest, in units of its own edge noise (Gaussian,
    cut at 3σ; the k smallest are dropped as the order statistic drops them).

    A point near the surface lies on or near the outline in several views. With exact
    outlines the nearest is the hull's distance; with noisy outlines the minimum picks the
    most eroded view there and shrinks the hull by a multiple of the noise. Views whose
    distances differ by less than their noise cannot be told apart, so their mean is the
    estimate; with no noise this is the minimum (or the order statistic)."""
    if not k.any():
        ref = d.min(axis=0, keepdims=True)
        keep = np.isfinite(d)
    else:
        ds = np.sort(d, axis=0)
        ref = np.take_along_axis(ds, k[None], axis=0)
        # the k views below the reference are dropped, ties with it kept
        keep = np.isfinite(d) & (d >= ref)
    with np.errstate(invalid="ignore"):
        x = (d - ref) / np.maximum(noise, np.float32(1e-9))
    keep &= x <= 3.0
    w = np.where(keep, np.exp(np.float32(-0.5) * np.square(np.where(keep, x, 0))),
                 np.float32(0.0))
    tot = w.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        phi = np.where(tot > 0, (w * np.where(keep, d, 0)).sum(axis=0) / tot, ref[0])
    return phi.astype(np.float32)


def _carve_grid(pvs, lo, hi, plane, s: HullSettings):
    """Coarse-to-fine carve of the box [lo, hi]: the finest-level signed distance grid."""
    extent = hi - lo
    vox = float(extent.max()) / s.resolution
    levels = max(0, round(math.log2(max(s.resolution / s.coarse_resolution, 1.0))))
    cell0 = vox * 2**levels
    dims0 = np.maximum(np.ceil(extent / cell0 - 1e-9).astype(int), 1)
    dims = dims0 * 2**levels
    if int(np.prod(dims)) > s.max_voxels:
        raise ReconstructionError(
            f"visual hull grid {tuple(dims)} exceeds {s.max_voxels} voxels",
            fix="lower HullSettings.resolution or pass tighter bounds",
        )
    for pv in pvs:
        # Grid-relative coordinates keep float32 exact to well under a micron far from the
        # AR origin; fold the shift into each view's projection.
        K = np.array([[pv.fx, pv.skew, pv.cx], [0.0, pv.fy, pv.cy], [0.0, 0.0, 1.0]])
        pv.Q = (K @ np.hstack([pv.R, (pv.R @ lo + pv.t)[:, None]])).astype(np.float32)

    level_stats = []
    state = np.full(tuple(dims0), _SPLIT, np.int8)
    for level in range(levels):
        size = cell0 / 2**level
        idx = np.argwhere(state == _SPLIT)
        st = _classify(pvs, _Points((idx + 0.5) * size), size / 2, plane, lo, s)
        state[tuple(idx.T)] = st
        level_stats.append({
            "cell_m": size, "cells": len(idx), "full": int((st == _FULL).sum()),
            "empty": int((st == _EMPTY).sum()), "split": int((st == _SPLIT).sum()),
        })
        state = state.repeat(2, 0).repeat(2, 1).repeat(2, 2)
    boundary = state == _SPLIT
    # Marching cubes interpolates along grid edges: both ends of an edge that crosses the
    # surface need true distances, and one end always lies in an undecided voxel.
    band = ndimage.binary_dilation(boundary, structure=ndimage.generate_binary_structure(3, 1))
    idx = np.argwhere(band)
    clip = np.float32(2.0 * vox)
    phi = np.where(state == _FULL, clip, -clip).astype(np.float32)
    band_phi = np.empty(len(idx), np.float32)
    # The order statistic (min_fraction < 1) holds every view's distance at once: bound it
    # to about 64 MB by carving the band in chunks.
    chunk = (len(idx) if s.min_fraction >= 1.0 and s.edge_noise_px <= 0
             else max(_ROW, (1 << 24) // len(pvs)))
    for a in range(0, len(idx), chunk):
        pts = _Points((idx[a:a + chunk] + 0.5) * vox)
        band_phi[a:a + chunk] = _signed_hull_distance(pvs, pts, plane, lo, s)
    phi[tuple(idx.T)] = np.clip(band_phi, -clip, clip)
    level_stats.append({"cell_m": vox, "cells": len(idx), "boundary": int(boundary.sum())})
    return phi, vox, level_stats


def _touches(phi: np.ndarray) -> bool:
    return bool((phi[0] > 0).any() or (phi[-1] > 0).any() or (phi[:, 0] > 0).any()
                or (phi[:, -1] > 0).any() or (phi[:, :, 0] > 0).any()
                or (phi[:, :, -1] > 0).any())


def carve_visual_hull(
    views: list[View],
    *,
    label: int,
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
    plane=None,
    settings: HullSettings = HullSettings(),
) -> HullResult:
    """Visual hull of item `label`: kept where it projects inside its mask in the views seeing it.

    `plane` (``.normal`` unit and up, ``.offset`` d, n.x + d = 0) is the table: everything below
    it is empty and the hull is closed on it. `bounds` (min, max corners, metres) default to the
    box around the intersection of the masks' bounding-rectangle frusta; given bounds cut the
    hull where it reaches them (``stats["touches_bounds"]`` says so).
    """
    s = settings
    t0 = time.perf_counter()
    if s.resolution < 2 or s.coarse_resolution < 1:
        raise ValueError("resolution must be >= 2 and coarse_resolution >= 1")
    if not 0.0 < s.min_fraction <= 1.0:
        raise ValueError("min_fraction must be in (0, 1]")
    pvs, skipped = _prepare(views, label, s)
    if len(pvs) < max(s.min_views, 2):
        raise ReconstructionError(
            f"only {len(pvs)} views have a mask of label {label} (need {max(s.min_views, 2)})",
            fix="provide masks for the item in more views, or check the label number",
        )
    if bounds is None:
        lo, hi = _default_bounds(pvs, plane, s)
    else:
        lo, hi = (np.asarray(b, dtype=np.float64).reshape(3) for b in bounds)
        if np.any(hi <= lo):
            raise ValueError("bounds must be (min corner, max corner) with max > min")
    t_prep = time.perf_counter() - t0

    phi, vox, level_stats = _carve_grid(pvs, lo, hi, plane, s)
    if bounds is None and _touches(phi):
        # The frusta box should contain the hull; it may not where a view's mask runs off the
        # frame or min_fraction dropped a view from it. Look once in a box twice as large.
        mid, half = (lo + hi) / 2, (hi - lo)
        lo, hi = mid - half, mid + half
        phi, vox, level_stats = _carve_grid(pvs, lo, hi, plane, s)
        if _touches(phi):
            raise ReconstructionError(
                f"the visual hull of label {label} is not enclosed by the views",
                fix="keep the whole item inside the frame in most views, or pass bounds",
            )
    t_carve = time.perf_counter() - t0 - t_prep

    if not (phi > 0).any():
        raise ReconstructionError(
            f"the visual hull of label {label} is empty",
            fix="the silhouettes do not agree: refine poses by SfM, check masks and label, "
            "or lower HullSettings.min_fraction",
        )
    clip = np.float32(2.0 * vox)
    fractional = float(np.clip(phi / vox + 0.5, 0.0, 1.0).sum()) * vox**3 * 1e6
    # A layer of empty voxels all round closes the surface where the item meets the bounds.
    padded = np.pad(phi, 1, constant_values=-clip)
    mesh = level_set_mesh(padded, 0.0, vox, lo - 0.5 * vox)
    volume = signed_volume_m3(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    stats = {
        "levels": level_stats,
        "views_used": len(pvs),
        "views_complete": sum(pv.complete for pv in pvs),
        "views_skipped": skipped,
        "occupied_voxels": int((phi > 0).sum()),
        "fractional_volume_ml": fractional,
        "touches_bounds": _touches(phi),
        "seconds": {"prepare": t_prep, "carve": t_carve,
                    "mesh": time.perf_counter() - t0 - t_prep - t_carve,
                    "total": time.perf_counter() - t0},
    }
    return HullResult(mesh=mesh, volume_ml=volume * 1e6, voxel_size_m=vox, bounds=(lo, hi),
                      grid_shape=tuple(int(d) for d in phi.shape), stats=stats)
