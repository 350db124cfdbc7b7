"""CPU multi-view stereo: plane-sweep depth maps, geometric-consistency fusion, dense cloud.

COLMAP here has no CUDA patch-match and the sparse model holds only ~150–1500 points on the
food, so the dense points come from this module:

1. every (or a spread subset of) view is a reference; its neighbours are the views with a
   useful triangulation angle at the food box and a similar distance to it;
2. fronto-parallel plane sweep in inverse depth between the near/far depths of the box,
   ZNCC over a small window, mean of the best K of N neighbour costs (robust to occlusion),
   winner-take-all with parabola refinement, rejection of weak / flat / ambiguous matches;
3. an optional local re-sweep where each neighbour is re-sampled through the current depth
   map itself, so the matching window follows slanted and curved surfaces;
4. geometric consistency: a depth survives when enough other depth maps see the same point
   (relative depth and forward–backward reprojection); consistent depths are averaged into
   one point and the pixels that agreed are consumed, so a surface patch is emitted once.

Everything is vectorised with numpy / OpenCV; reference views run in a thread pool (OpenCV
and numpy release the GIL), which is what uses the second core.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import cv2
import numpy as np

from vole_mvs.errors import InputError, ReconstructionError
from vole_mvs.mvs.raster import ellipse
from vole_mvs.mvs.settings import DenseSettings
from vole_mvs.mvs.views import View
from vole_mvs.mvs.zncc import BoxMean, PlainWindow, RegionWindow

Progress = Callable[[int, int], None]


@dataclass
class DenseCloud:
    """Fused dense points (world, metres) with per-point visibility as CSR into the view list."""

    points: np.ndarray
    """(N, 3) float64 world positions."""
    normals: np.ndarray
    """(N, 3) float64 unit normals, oriented towards the cameras that saw the point."""
    colors: np.ndarray
    """(N, 3) uint8 RGB from the reference image."""
    vis_offsets: np.ndarray
    """(N + 1,) int64: views of point i are vis_indices[vis_offsets[i]:vis_offsets[i + 1]]."""
    vis_indices: np.ndarray
    """int32 indices into the `views` list given to `densify`; the reference view comes first."""
    confidence: np.ndarray
    """(N,) float32 in [0, 1]: mean ZNCC of the agreeing matches × fraction of checked maps
    that agreed."""
    labels: np.ndarray
    """(N,) int32 mask label at the reference pixel (0 = background / no mask)."""
    stats: dict = field(default_factory=dict)
    """Counts and seconds per step, for logs and reports."""

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def visibility(self, i: int) -> np.ndarray:
        return self.vis_indices[self.vis_offsets[i] : self.vis_offsets[i + 1]]

    def subset(self, keep: np.ndarray) -> DenseCloud:
        """Points where the boolean `keep` is true (visibility re-packed)."""
        keep = np.asarray(keep, bool)
        counts = np.diff(self.vis_offsets)
        sel = np.repeat(keep, counts)
        offs = np.zeros(int(keep.sum()) + 1, np.int64)
        np.cumsum(counts[keep], out=offs[1:])
        return DenseCloud(
            self.points[keep], self.normals[keep], self.colors[keep], offs,
            self.vis_indices[sel], self.confidence[keep], self.labels[keep], dict(self.stats),
        )

    def save_ply(self, path: str | Path) -> None:
        """Binary PLY (plyfile): vertex (xyz, normal, rgb, confidence, label, vis_count) and a
        `visibility` element with the view indices of all points in order. Written to a
        temporary file and renamed, so a crash never leaves a half file under `path`."""
        from plyfile import PlyData, PlyElement

        path = Path(path)
        counts = np.diff(self.vis_offsets)
        rec = np.empty(len(self), _VERTEX)
        for k, name in enumerate(("x", "y", "z")):
            rec[name] = self.points[:, k]
            rec["n" + name] = self.normals[:, k]
        for k, name in enumerate(("red", "green", "blue")):
            rec[name] = self.colors[:, k]
        rec["confidence"] = self.confidence
        rec["label"] = self.labels
        rec["vis_count"] = counts
        vis = np.empty(len(self.vis_indices), [("view", "<i4")])
        vis["view"] = self.vis_indices
        ply = PlyData([PlyElement.describe(rec, "vertex"), PlyElement.describe(vis, "visibility")],
                      text=False, byte_order="<", comments=["vole-mvs dense cloud"])
        tmp = path.with_name(path.name + ".tmp")
        path.parent.mkdir(parents=True, exist_ok=True)
        ply.write(str(tmp))
        os.replace(tmp, path)

    @classmethod
    def load_ply(cls, path: str | Path) -> DenseCloud:
        """Read a file written by `save_ply` (the stage's cached output)."""
        from plyfile import PlyData, PlyHeaderParseError

        path = Path(path)
        try:
            ply = PlyData.read(str(path))
            v, vis = ply["vertex"].data, ply["visibility"].data["view"]
            names = set(v.dtype.names)
        except (PlyHeaderParseError, KeyError, ValueError) as e:
            raise InputError(f"not a vole-mvs dense cloud ({e})", path,
                             "delete it to recompute the dense cloud") from None
        if not set(_VERTEX.names) <= names:
            raise InputError("not a vole-mvs dense cloud", path, "delete it to recompute")
        offs = np.zeros(len(v) + 1, np.int64)
        np.cumsum(v["vis_count"], out=offs[1:])

        def stack(*keys):
            return np.stack([v[k] for k in keys], axis=1)

        return cls(
            stack("x", "y", "z").astype(np.float64), stack("nx", "ny", "nz").astype(np.float64),
            stack("red", "green", "blue").astype(np.uint8), offs, vis.astype(np.int32),
            np.asarray(v["confidence"], np.float32).copy(), v["label"].astype(np.int32),
        )


_VERTEX = np.dtype([
    ("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4"),
    ("red", "u1"), ("green", "u1"), ("blue", "u1"),
    ("confidence", "<f4"), ("label", "<i4"), ("vis_count", "<u2"),
])


# ----------------------------------------------------------------------------- preparation


@dataclass
class _Frame:
    """One view at the stereo resolution, plus what matching and fusion need of it."""

    index: int
    K: np.ndarray
    Kinv: np.ndarray
    R: np.ndarray
    t: np.ndarray
    center: np.ndarray
    grey: np.ndarray  # float32 in [0, 1]
    rgb: np.ndarray
    labels: np.ndarray | None
    roi: np.ndarray  # bool, where depth is estimated
    near: float
    far: float
    depth: np.ndarray | None = None  # float32, NaN where unknown
    score: np.ndarray | None = None  # ZNCC of the chosen depth
    normals: np.ndarray | None = None  # (H, W, 3) world

    @property
    def shape(self) -> tuple[int, int]:
        return self.grey.shape


def _box_corners(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                     for z in (lo[2], hi[2])], dtype=np.float64)


def _prepare(view: View, index: int, corners: np.ndarray, s: DenseSettings) -> _Frame:
    if view.image is None:
        raise InputError(f"view {view.name} has no image loaded", fix="load images before densify")
    h0, w0 = view.image.shape[:2]
    if (h0, w0) != (view.height, view.width):
        raise InputError(f"view {view.name}: image is {w0}x{h0} but K is for "
                         f"{view.width}x{view.height}", fix="scale K with the image")
    if view.mask is not None and view.mask.shape[:2] != (h0, w0):
        raise InputError(f"view {view.name}: mask size differs from the image",
                         fix="resize masks to the working resolution")
    scale = min(1.0, s.max_resolution / max(h0, w0))
    w, h = max(1, round(w0 * scale)), max(1, round(h0 * scale))
    sx, sy = w / w0, h / h0
    K = view.K.astype(np.float64).copy()
    # Pixel-centre convention: u' + 0.5 = (u + 0.5) * sx.
    K[0, 0] *= sx
    K[0, 1] *= sx
    K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K[1, 1] *= sy
    K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    if (w, h) != (w0, h0):
        rgb = cv2.resize(view.image, (w, h), interpolation=cv2.INTER_AREA)
        labels = (None if view.mask is None
                  else cv2.resize(view.mask, (w, h), interpolation=cv2.INTER_NEAREST))
    else:
        rgb, labels = view.image, view.mask
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) * np.float32(1 / 255)
    R = view.R.astype(np.float64)
    t = view.t.astype(np.float64).reshape(3)

    Xc = corners @ R.T + t
    z = Xc[:, 2]
    zmax = float(z.max())
    if zmax <= 0:
        near = far = 0.0
        roi = np.zeros((h, w), bool)
    else:
        near = max(float(z.min()), 0.05 * zmax) * (1 - s.depth_margin)
        far = zmax * (1 + s.depth_margin)
        k = s.mask_margin_px
        kernel = ellipse(k)
        foot = np.zeros((h, w), np.uint8)
        if (z > 0).all():
            uv = Xc[:, :2] / z[:, None] @ K[:2, :2].T + K[:2, 2]
            hull = cv2.convexHull(np.round(uv).astype(np.int32))
            cv2.fillConvexPoly(foot, hull, 1)
        else:
            foot[:] = 1  # camera inside / beside the box: its footprint is unbounded
        foot = cv2.dilate(foot, kernel)
        if labels is not None:
            roi = cv2.dilate((labels > 0).astype(np.uint8), kernel) & foot
        else:
            roi = foot
        roi = roi.astype(bool)
    return _Frame(index, K, np.linalg.inv(K), R, t, -R.T @ t, grey, rgb, labels, roi, near, far)


def _select_refs(frames: list[_Frame], box_center: np.ndarray, max_refs: int) -> list[int]:
    usable = [i for i, f in enumerate(frames) if f.roi.any()]
    if max_refs <= 0 or len(usable) <= max_refs:
        return usable
    # Farthest-point sampling of viewing directions spreads the depth maps around the object.
    dirs = np.array([frames[i].center - box_center for i in usable])
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    chosen = [0]
    best = 1 - dirs @ dirs[0]
    for _ in range(max_refs - 1):
        j = int(np.argmax(best))
        chosen.append(j)
        best = np.minimum(best, 1 - dirs @ dirs[j])
    return sorted(usable[j] for j in chosen)


def _box_samples(lo: np.ndarray, hi: np.ndarray, n: int = 4) -> np.ndarray:
    g = [np.linspace(lo[k], hi[k], n) for k in range(3)]
    return np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 3)


def _visible(f: _Frame, X: np.ndarray) -> np.ndarray:
    Xc = X @ f.R.T + f.t
    z = Xc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = Xc[:, :2] / z[:, None] @ f.K[:2, :2].T + f.K[:2, 2]
    h, w = f.shape
    return (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)


def _neighbor_scores(frames: list[_Frame], box_center: np.ndarray, samples: np.ndarray,
                     s: DenseSettings) -> np.ndarray:
    """Pairwise neighbour score (0 = unusable): angle preference × box overlap × scale match."""
    n = len(frames)
    C = np.array([f.center for f in frames])
    rays = C - box_center
    dist = np.linalg.norm(rays, axis=1)
    dirs = rays / dist[:, None]
    ang = np.degrees(np.arccos(np.clip(dirs @ dirs.T, -1, 1)))
    vis = np.array([_visible(f, samples) for f in frames], np.float64)
    overlap = (vis @ vis.T) / np.maximum(vis.sum(1)[:, None], 1)
    scale = np.minimum(dist[:, None], dist[None]) / np.maximum(dist[:, None], dist[None])
    score = np.exp(-0.5 * ((ang - s.best_angle_deg) / 10.0) ** 2) * overlap * scale**2
    score[(ang < s.min_angle_deg) | (ang > s.max_angle_deg)] = 0
    score[np.arange(n), np.arange(n)] = 0
    return score


# ----------------------------------------------------------------------------- plane sweep


def _topk_mean(sims: list[np.ndarray], k: int) -> np.ndarray:
    """Mean of the k largest similarities per pixel: a small max/min insertion network, much
    faster than np.partition over a stacked axis for the 2–6 neighbours used here."""
    if k >= len(sims):
        acc = sims[0].copy()
        for a in sims[1:]:
            cv2.add(acc, a, dst=acc)
        return cv2.multiply(acc, 1.0 / len(sims))
    best = [np.zeros_like(sims[0]) for _ in range(k)]
    for a in sims:
        for j in range(k):
            hi = cv2.max(best[j], a)
            a = cv2.min(best[j], a)
            best[j] = hi
    acc = best[0]
    for b in best[1:]:
        cv2.add(acc, b, dst=acc)
    return cv2.multiply(acc, 1.0 / k)


def _coverage(H: np.ndarray, nb_shape: tuple[int, int], cw: int, ch: int) -> np.ndarray | None:
    """Float 0/1 mask of crop pixels that `H` (crop → neighbour) sends inside the neighbour
    image; None when all of them are. Rasterising the neighbour frame's pre-image (a convex
    quadrilateral) is cheaper than warping a validity image for every plane."""
    h, w = nb_shape
    pre = np.linalg.inv(H) @ np.array(
        [[0, 0, 1], [w - 1, 0, 1], [w - 1, h - 1, 1], [0, h - 1, 1]], float).T
    if not (pre[2] > 0).all():
        # The plane leaves the neighbour's view through infinity: the pre-image is no
        # quadrilateral, so sample validity directly.
        return cv2.warpPerspective(np.ones((h, w), np.float32), H, (cw, ch),
                                   flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
    f = H @ np.array([[0, 0, 1], [cw - 1, 0, 1], [cw - 1, ch - 1, 1], [0, ch - 1, 1]], float).T
    if (f[2] > 0).all():
        uv = f[:2] / f[2]
        if ((uv[0] >= 0) & (uv[0] <= w - 1) & (uv[1] >= 0) & (uv[1] <= h - 1)).all():
            return None  # a convex pre-image holding the crop's corners holds the crop
    m = np.zeros((ch, cw), np.float32)
    quad = (pre[:2] / pre[2]).T.astype(np.float32)
    rect = np.array([[-1, -1], [cw, -1], [cw, ch], [-1, ch]], np.float32)
    area, poly = cv2.intersectConvexConvex(quad, rect)
    if area > 0 and poly is not None:
        cv2.fillConvexPoly(m, np.round(poly.reshape(-1, 2) * 16).astype(np.int32), 1.0,
                           lineType=cv2.LINE_8, shift=4)
    return m


MIN_REGION_SHARE = 1 / 3
"""Fewest window pixels (fraction) on the centre's side of a mask's outline for a pixel to be
matched with region windows: a sliver of a few pixels correlates by chance."""


def _sweep_window(ref: _Frame, crop: tuple[int, int, int, int], s: DenseSettings
                  ) -> PlainWindow | RegionWindow:
    """The sweep's ZNCC window on the reference crop: split at the mask's outline when
    `s.region_window` and there is a mask."""
    y0, y1, x0, x1 = crop
    g = np.ascontiguousarray(ref.grey[y0:y1, x0:x1])
    box = BoxMean(s.window)
    if ref.labels is None or not s.region_window:
        return PlainWindow(g, box)
    return RegionWindow(g, ref.labels[y0:y1, x0:x1] > 0, box, MIN_REGION_SHARE)


def _sweep(ref: _Frame, nbs: list[_Frame], s: DenseSettings, num_depths: int, min_texture: float,
           min_zncc: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Plane-sweep depth and ZNCC for `ref`'s ROI (NaN where rejected), and the plane step in
    inverse depth."""
    h, w = ref.shape
    depth = np.full((h, w), np.nan, np.float32)
    score = np.zeros((h, w), np.float32)
    ys, xs = np.nonzero(ref.roi)
    rho = np.linspace(1.0 / ref.near, 1.0 / ref.far, num_depths)
    step = rho[0] - rho[1] if num_depths > 1 else 0.0
    if ys.size == 0 or not nbs:
        return depth, score, step
    r = s.window // 2 + 1
    y0, y1 = max(ys.min() - r, 0), min(ys.max() + r + 1, h)
    x0, x1 = max(xs.min() - r, 0), min(xs.max() + r + 1, w)
    ch, cw = y1 - y0, x1 - x0
    win = _sweep_window(ref, (y0, y1, x0, x1), s)
    roi = ref.roi[y0:y1, x0:x1] & (win.sr * 255 >= min_texture) & win.ok

    T = np.array([[1.0, 0, x0], [0, 1.0, y0], [0, 0, 1.0]])
    base = []  # per neighbour: H(d) = A + B / d
    for nb in nbs:
        Rrel = nb.R @ ref.R.T
        trel = nb.t - Rrel @ ref.t
        A = nb.K @ Rrel @ ref.Kinv @ T
        B = nb.K @ np.outer(trel, [0.0, 0.0, 1.0]) @ ref.Kinv @ T
        base.append((A, B))
    vol = np.empty((num_depths, ch, cw), np.float32)
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    for d, rd in enumerate(rho):
        sims = []
        for nb, (A, B) in zip(nbs, base, strict=True):
            H = A + B * rd
            warped = cv2.warpPerspective(nb.grey, H, (cw, ch), flags=flags,
                                         borderMode=cv2.BORDER_REPLICATE)
            ncc = win.zncc(warped)
            cv2.max(ncc, 0.0, dst=ncc)
            cover = _coverage(H, nb.shape, cw, ch)
            if cover is not None:
                cv2.multiply(ncc, cover, dst=ncc)
            sims.append(ncc)
        # Stored as cost so that argmin / parabola read naturally.
        cv2.subtract(1.0, _topk_mean(sims, s.best_k), dst=vol[d])

    idx = np.argmin(vol, axis=0)
    c0 = np.take_along_axis(vol, idx[None], 0)[0]
    im = np.clip(idx - 1, 0, num_depths - 1)
    ip = np.clip(idx + 1, 0, num_depths - 1)
    cm = np.take_along_axis(vol, im[None], 0)[0]
    cp = np.take_along_axis(vol, ip[None], 0)[0]
    # Second best away from the chosen minimum: a repeated texture or a flat cost curve.
    planes = np.arange(num_depths)[:, None, None]
    far_from = np.abs(planes - idx[None]) > 2
    c2 = np.where(far_from, vol, np.inf).min(0)
    denom = cm - 2 * c0 + cp
    with np.errstate(divide="ignore", invalid="ignore"):
        off = np.where(denom > 1e-6, 0.5 * (cm - cp) / denom, 0.0)
    off = np.clip(off, -0.5, 0.5)
    rho_px = rho[0] - (idx + off) * step
    ok = (roi & (idx > 0) & (idx < num_depths - 1) & (1 - c0 >= min_zncc)
          & (c0 <= s.max_cost_ratio * c2) & (rho_px > 0))
    dc = np.full((ch, cw), np.nan, np.float32)
    dc[ok] = 1.0 / rho_px[ok]
    depth[y0:y1, x0:x1] = dc
    score[y0:y1, x0:x1] = np.where(ok, 1 - c0, 0)
    return depth, score, step


def _refine(ref: _Frame, nbs: list[_Frame], depth: np.ndarray, step0: float, iterations: int,
            s: DenseSettings) -> tuple[np.ndarray, np.ndarray]:
    """Re-sweep offsets of ±step0 around the current map (halving each iteration), sampling
    each neighbour through the map itself: the window then follows the surface, which removes
    most of the fronto-parallel bias on the slanted table and the curved food. Also lifts a
    coarse-level map to this resolution."""
    h, w = ref.shape
    valid = np.isfinite(depth) & ref.roi
    score = np.zeros((h, w), np.float32)
    if not valid.any() or iterations <= 0:
        return np.where(valid, depth, np.nan).astype(np.float32), score
    ys, xs = np.nonzero(valid)
    r = s.window // 2 + 2
    y0, y1 = max(ys.min() - r, 0), min(ys.max() + r + 1, h)
    x0, x1 = max(xs.min() - r, 0), min(xs.max() + r + 1, w)
    box = BoxMean(s.window)
    # never split here: this window follows the surface already (splitting it as well as
    # the sweep's measured worse than the sweep's alone)
    win = PlainWindow(np.ascontiguousarray(ref.grey[y0:y1, x0:x1]), box)
    vc = valid[y0:y1, x0:x1]
    rho = np.where(vc, 1.0 / depth[y0:y1, x0:x1], 0).astype(np.float32)
    # Holes inside the window would drag the sampled surface; fill them from valid neighbours.
    wsum = box.mean(vc.astype(np.float32))
    with np.errstate(divide="ignore", invalid="ignore"):
        fill = box.mean(rho) / wsum
    rho = np.where(vc, rho, np.nan_to_num(fill, nan=0.0)).astype(np.float32)
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float64)
    rays = np.stack([xx, yy, np.ones_like(xx)], -1) @ ref.Kinv.T  # z = 1
    offsets = np.array([-1.0, -0.5, 0.0, 0.5, 1.0])
    proj = []
    for nb in nbs:
        Rrel = nb.R @ ref.R.T
        trel = nb.t - Rrel @ ref.t
        M = nb.K @ Rrel
        a = (rays @ M.T).astype(np.float32)
        # one contiguous plane per coordinate: the per-offset arithmetic reads them whole
        proj.append((tuple(np.ascontiguousarray(a[..., k]) for k in range(3)),
                     (nb.K @ trel).astype(np.float32)))
    c_ok = np.ones_like(rho, dtype=np.float32)
    vol = np.empty((len(offsets),) + rho.shape, np.float32)
    for it in range(iterations):
        step = step0 * 0.5**it
        for k, o in enumerate(offsets):
            rk = np.maximum(rho + np.float32(o * step), 1e-6)
            sims = []
            for nb, (a, b) in zip(nbs, proj, strict=True):
                # x_nb ~ K R_rel ray / rho + K t_rel  ≡  (K R_rel ray) + rho K t_rel
                hz = a[2] + rk * b[2]
                inv = 1.0 / hz
                mx = (a[0] + rk * b[0]) * inv
                my = (a[1] + rk * b[1]) * inv
                warped = cv2.remap(nb.grey, mx, my, cv2.INTER_LINEAR,
                                   borderMode=cv2.BORDER_REPLICATE)
                ncc = win.zncc(warped)
                cv2.max(ncc, 0.0, dst=ncc)
                outside = _outside(hz, mx, my, nb.shape)
                if outside is not None:
                    ncc[outside] = 0.0
                sims.append(ncc)
            cv2.subtract(1.0, _topk_mean(sims, s.best_k), dst=vol[k])
        idx = np.argmin(vol, axis=0)
        c0 = np.take_along_axis(vol, idx[None], 0)[0]
        inner = (idx > 0) & (idx < len(offsets) - 1)
        im = np.clip(idx - 1, 0, len(offsets) - 1)
        ip = np.clip(idx + 1, 0, len(offsets) - 1)
        cm = np.take_along_axis(vol, im[None], 0)[0]
        cp = np.take_along_axis(vol, ip[None], 0)[0]
        denom = cm - 2 * c0 + cp
        with np.errstate(divide="ignore", invalid="ignore"):
            off = np.where(inner & (denom > 1e-6), 0.5 * (cm - cp) / denom, 0.0)
        off = np.clip(off, -0.5, 0.5)
        delta = (offsets[idx] + off * 0.5) * step  # offsets are 0.5 apart
        rho = (rho + delta).astype(np.float32)
        c_ok = c0
    keep = vc & (1 - c_ok >= s.min_zncc) & (rho > 0) & (win.sr * 255 >= s.min_texture)
    sub = np.full(rho.shape, np.nan, np.float32)
    sub[keep] = 1.0 / rho[keep]
    out = np.full((h, w), np.nan, np.float32)
    out[y0:y1, x0:x1] = sub
    score[y0:y1, x0:x1] = np.where(keep, 1 - c_ok, 0)
    return out, score


def _outside(hz: np.ndarray, mx: np.ndarray, my: np.ndarray, shape: tuple[int, int]
             ) -> np.ndarray | None:
    """Pixels whose sample (mx, my) at depth hz is behind the neighbour or off its image;
    None when there are none (the usual case: three min/max passes instead of five compares
    over the crop)."""
    nh, nw = shape
    z0 = cv2.minMaxLoc(hz)[0]
    x0, x1 = cv2.minMaxLoc(mx)[:2]
    y0, y1 = cv2.minMaxLoc(my)[:2]
    if z0 > 0 and x0 >= 0 and x1 <= nw - 1 and y0 >= 0 and y1 <= nh - 1:
        return None
    return ~((hz > 0) & (mx >= 0) & (mx <= nw - 1) & (my >= 0) & (my <= nh - 1))


def _half(f: _Frame) -> _Frame:
    """The same view at half resolution, for the coarse sweep."""
    h, w = f.shape
    hw, hh = max(1, w // 2), max(1, h // 2)
    sx, sy = hw / w, hh / h
    K = f.K.copy()
    K[0, 0] *= sx
    K[0, 1] *= sx
    K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K[1, 1] *= sy
    K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    grey = cv2.resize(f.grey, (hw, hh), interpolation=cv2.INTER_AREA)
    roi = cv2.resize(f.roi.astype(np.uint8), (hw, hh), interpolation=cv2.INTER_AREA) > 0
    labels = (None if f.labels is None
              else cv2.resize(f.labels, (hw, hh), interpolation=cv2.INTER_NEAREST))
    return _Frame(f.index, K, np.linalg.inv(K), f.R, f.t, f.center, grey, f.rgb, labels, roi,
                  f.near, f.far)


def _upsample_depth(depth: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Inverse depth resized with the valid weights, so holes do not bleed zeros in."""
    valid = np.isfinite(depth)
    rho = np.where(valid, 1.0 / np.where(valid, depth, 1.0), 0.0).astype(np.float32)
    h, w = shape
    num = cv2.resize(rho, (w, h), interpolation=cv2.INTER_LINEAR)
    den = cv2.resize(valid.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    out = np.full((h, w), np.nan, np.float32)
    ok = den > 0.5
    out[ok] = den[ok] / num[ok]
    return out


def _normals(f: _Frame, depth: np.ndarray, step: int) -> np.ndarray:
    """World normals from central differences of the back-projected depth map, facing the camera."""
    h, w = depth.shape
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    rays = np.stack([xx, yy, np.ones_like(xx)], -1) @ f.Kinv.T.astype(np.float32)
    P = rays * depth[..., None]
    k = step
    du = np.full_like(P, np.nan)
    dv = np.full_like(P, np.nan)
    du[:, k:-k] = P[:, 2 * k:] - P[:, : -2 * k]
    dv[k:-k] = P[2 * k:] - P[: -2 * k]
    n = np.cross(du, dv)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        n = n / norm
    bad = ~np.isfinite(n).all(-1) | (norm[..., 0] == 0)
    view_dir = -rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    n[bad] = view_dir[bad]
    flip = (n * rays).sum(-1) > 0
    n[flip] *= -1
    return (n @ f.R.astype(np.float32)).astype(np.float32)  # camera → world: R.T @ n


# ----------------------------------------------------------------------------- fusion


@dataclass
class _Check:
    """Per reference depth: which other maps agree, and the agreeing evidence already averaged
    (done in the parallel step so the sequential fusion only selects and consumes)."""

    pix: np.ndarray  # (M,) flat pixel indices in the reference
    count: np.ndarray  # (M,) agreeing other maps
    X: np.ndarray  # (M, 3) world point: mean of the reference's and the agreeing maps' points
    N: np.ndarray  # (M, 3) summed world normals (not normalised)
    score: np.ndarray  # (M,) mean ZNCC over reference + agreeing
    others: list[int]  # frame indices checked
    agree: np.ndarray  # (V, M) bool
    opix: np.ndarray  # (V, M) flat pixel index in the other map


def _pixel_uv(f: _Frame, pix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    w = f.shape[1]
    v, u = np.divmod(pix, w)
    return u.astype(np.float32), v.astype(np.float32)


def _check(ref: _Frame, others: list[_Frame], s: DenseSettings) -> _Check:
    pix = np.flatnonzero(np.isfinite(ref.depth)).astype(np.int32)
    M, V = pix.size, len(others)
    z = ref.depth.ravel()[pix]
    u, v = _pixel_uv(ref, pix)
    Xr = np.stack([u * z, v * z, z], 1) @ ref.Kinv.T.astype(np.float32)  # ref camera frame
    sumX = Xr.copy()
    sumN = ref.normals.reshape(-1, 3)[pix].astype(np.float32)
    sumS = ref.score.ravel()[pix].astype(np.float32)
    count = np.zeros(M, np.int32)
    agree = np.zeros((V, M), bool)
    opix = np.zeros((V, M), np.int32)
    for k, o in enumerate(others):
        # ref pixel + depth → other pixel + depth with one 3x3 / 3-vector pair (float32 is ample:
        # the tolerances are 1 % in depth and ~1 px).
        Rro = o.R @ ref.R.T
        tro = o.t - Rro @ ref.t
        A = (o.K @ Rro @ ref.Kinv).astype(np.float32)
        b = (o.K @ tro).astype(np.float32)
        px = z * (A[0, 0] * u + A[0, 1] * v + A[0, 2]) + b[0]
        py = z * (A[1, 0] * u + A[1, 1] * v + A[1, 2]) + b[1]
        zo = z * (A[2, 0] * u + A[2, 1] * v + A[2, 2]) + b[2]
        h, w = o.shape
        with np.errstate(divide="ignore", invalid="ignore"):
            ui = np.rint(px / zo)
            vi = np.rint(py / zo)
        inside = (zo > 0) & (ui >= 0) & (ui <= w - 1) & (vi >= 0) & (vi <= h - 1)
        ii = np.flatnonzero(inside)
        q = vi[ii].astype(np.int32) * w + ui[ii].astype(np.int32)
        dq = o.depth.ravel()[q]
        rel = np.abs(zo[ii] - dq) / dq
        ok = rel <= s.max_depth_error  # NaN (no depth there) compares false
        ii, q, dq = ii[ok], q[ok], dq[ok]
        uo, vo = ui[ii], vi[ii]
        # Back: the other map's point in the reference camera, and its reprojection error.
        Ror = Rro.T
        tor = -Ror @ tro
        Mo = (Ror @ o.Kinv).astype(np.float32)
        tor = tor.astype(np.float32)
        Xb = np.stack([
            dq * (Mo[0, 0] * uo + Mo[0, 1] * vo + Mo[0, 2]) + tor[0],
            dq * (Mo[1, 0] * uo + Mo[1, 1] * vo + Mo[1, 2]) + tor[1],
            dq * (Mo[2, 0] * uo + Mo[2, 1] * vo + Mo[2, 2]) + tor[2],
        ], 1)
        Kr = ref.K
        with np.errstate(divide="ignore", invalid="ignore"):
            ub = Kr[0, 0] * Xb[:, 0] / Xb[:, 2] + Kr[0, 1] * Xb[:, 1] / Xb[:, 2] + Kr[0, 2]
            vb = Kr[1, 1] * Xb[:, 1] / Xb[:, 2] + Kr[1, 2]
        err2 = (ub - u[ii]) ** 2 + (vb - v[ii]) ** 2
        good = err2 <= s.max_reproj_error_px**2
        sel, q = ii[good], q[good]
        agree[k, sel] = True
        opix[k, sel] = q
        count[sel] += 1
        sumX[sel] += Xb[good]
        sumN[sel] += o.normals.reshape(-1, 3)[q]
        sumS[sel] += o.score.ravel()[q]
    n = (1 + count).astype(np.float32)
    Xc = sumX / n[:, None]
    X = (Xc.astype(np.float64) - ref.t) @ ref.R  # camera → world
    return _Check(pix, count, X, sumN, sumS / n, [o.index for o in others], agree, opix)


def _fuse(frames: list[_Frame], refs: list[int], checks: dict[int, _Check], s: DenseSettings
          ) -> tuple[list[np.ndarray], ...]:
    """Sequential in reference order (deterministic): emit unconsumed consistent pixels, then
    consume the pixels of the maps that agreed so the same surface patch is not emitted twice."""
    consumed = {i: np.zeros(frames[i].depth.size, bool) for i in refs}
    out_p, out_n, out_c, out_cnt, out_vis, out_conf, out_lab = ([] for _ in range(7))
    for i in refs:
        ch = checks[i]
        f = frames[i]
        keep = np.flatnonzero((ch.count >= s.min_consistent) & ~consumed[i][ch.pix])
        if keep.size == 0:
            continue
        ag = ch.agree[:, keep]
        for k, o in enumerate(ch.others):
            consumed[o][ch.opix[k, keep][ag[k]]] = True
        pix = ch.pix[keep]
        cnt = ch.count[keep]
        N = ch.N[keep].astype(np.float64)
        N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-12)
        conf = ch.score[keep] * (cnt / max(len(ch.others), 1))
        # Visibility rows: the reference, then the agreeing views in check order.
        vis = np.where(ag, np.array(ch.others)[:, None], -1).T  # (Mk, V)
        vis = np.concatenate([np.full((pix.size, 1), i), vis], 1)
        out_p.append(ch.X[keep])
        out_n.append(N)
        out_c.append(f.rgb.reshape(-1, 3)[pix])
        out_cnt.append(1 + cnt)
        out_vis.append(vis[vis >= 0])
        out_conf.append(conf)
        out_lab.append(np.zeros(pix.size, np.int32) if f.labels is None
                       else f.labels.ravel()[pix].astype(np.int32))
    return out_p, out_n, out_c, out_cnt, out_vis, out_conf, out_lab


# ----------------------------------------------------------------------------- entry point


@dataclass
class _Plan:
    """The views prepared for stereo: who is a reference and whom each one matches."""

    frames: list[_Frame]
    refs: list[int]
    """Views that get a depth map (each has neighbours)."""
    nb_of: dict[int, list[int]]
    """Matching neighbours of each reference."""
    coarse: dict[int, _Frame]
    """Half-size frames for the coarse level (empty: no coarse level)."""
    box_center: np.ndarray


def _plan(views: list[View], lo: np.ndarray, hi: np.ndarray, s: DenseSettings) -> _Plan:
    box_center = 0.5 * (lo + hi)
    corners = _box_corners(lo, hi)
    frames = [_prepare(v, i, corners, s) for i, v in enumerate(views)]
    refs = _select_refs(frames, box_center, s.max_ref_views)
    score = _neighbor_scores(frames, box_center, _box_samples(lo, hi), s)
    nb_of: dict[int, list[int]] = {}
    for i in refs:
        order = np.argsort(-score[i], kind="stable")
        nb_of[i] = [int(j) for j in order[: s.num_neighbors] if score[i, j] > 0]
    refs = [i for i in refs if nb_of[i]]
    coarse: dict[int, _Frame] = {}
    if s.coarse_to_fine:
        need = sorted({j for i in refs for j in [i, *nb_of[i]]})
        if all(min(frames[j].shape) >= s.coarse_min_size for j in need):
            coarse = {j: _half(frames[j]) for j in need}
    return _Plan(frames, refs, nb_of, coarse, box_center)


def _depth_map(plan: _Plan, s: DenseSettings, i: int) -> int:
    """Depth, score and normals of reference `i` (stored on its frame)."""
    frames, nb_of, coarse = plan.frames, plan.nb_of, plan.coarse
    ref = frames[i]
    nbs = [frames[j] for j in nb_of[i]]
    if i in coarse:
        # Coarse level: half the pixels each way and half the planes (the disparity per
        # plane is the same), lenient tests; the full-resolution refinement decides.
        d, sc, step = _sweep(coarse[i], [coarse[j] for j in nb_of[i]], s,
                             max(8, s.num_depths // 2), 0.5 * s.min_texture,
                             0.8 * s.min_zncc)
        d = _upsample_depth(d, ref.shape)
        d, sc = _refine(ref, nbs, d, step, s.refine_iterations + 1, s)
    else:
        d, sc, step = _sweep(ref, nbs, s, s.num_depths, s.min_texture, s.min_zncc)
        if s.refine_iterations > 0:
            d, sc = _refine(ref, nbs, d, step, s.refine_iterations, s)
    ref.depth, ref.score = d, sc
    ref.normals = _normals(ref, d, s.normal_step_px)
    return i


def _partners(plan: _Plan, s: DenseSettings) -> dict[int, list[int]]:
    """Fusion partners: the depth maps with the nearest viewing directions (the matching
    neighbours and a few more). Each map chose its depths on its own, so a wrong match in
    one rarely lands on the same 3-D point in two others."""
    refs = plan.refs
    C = np.array([plan.frames[i].center - plan.box_center for i in refs])
    C /= np.maximum(np.linalg.norm(C, axis=1, keepdims=True), 1e-12)
    ang = np.degrees(np.arccos(np.clip(C @ C.T, -1, 1)))
    partners: dict[int, list[int]] = {}
    for a, i in enumerate(refs):
        order = [b for b in np.argsort(ang[a], kind="stable") if b != a]
        partners[i] = [refs[b] for b in order[: s.fusion_views]
                       if ang[a, b] <= 2 * s.max_angle_deg]
    return partners


def _check_job(plan: _Plan, partners: dict[int, list[int]], s: DenseSettings, i: int
               ) -> _Check:
    return _check(plan.frames[i], [plan.frames[j] for j in partners[i]], s)


def _dense_cloud(out) -> DenseCloud:
    """The cloud of `_fuse`'s per-reference pieces."""
    out_p, out_n, out_c, out_cnt, out_vis, out_conf, out_lab = out
    if not out_p:
        return DenseCloud(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3), np.uint8),
                          np.zeros(1, np.int64), np.zeros(0, np.int32),
                          np.zeros(0, np.float32), np.zeros(0, np.int32))
    points = np.concatenate(out_p)
    counts = np.concatenate(out_cnt)
    return DenseCloud(
        points, np.concatenate(out_n), np.concatenate(out_c).astype(np.uint8),
        np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        np.concatenate(out_vis).astype(np.int32),
        np.concatenate(out_conf).astype(np.float32), np.concatenate(out_lab),
    )


def densify(views: list[View], *, bounds: tuple[np.ndarray, np.ndarray],
            settings: DenseSettings, progress: Progress | None = None) -> DenseCloud:
    """Dense, consistency-filtered points of the surfaces seen inside `bounds`.

    `views`: registered views with images (and masks when there are). `bounds`: (lo, hi) of an
    axis-aligned world box around the food (metres); it sets each view's depth range and, without
    masks, the image region matched. `progress(done, total)` is called from the calling thread
    after each depth map and each consistency check. Raises InputError / ReconstructionError.
    """
    s = settings
    if s.window < 3 or s.window % 2 == 0:
        raise InputError(f"DenseSettings.window must be odd and >= 3, got {s.window}")
    if len(views) < 2:
        raise ReconstructionError(f"dense stereo needs at least 2 views, got {len(views)}")
    lo = np.asarray(bounds[0], np.float64).reshape(3)
    hi = np.asarray(bounds[1], np.float64).reshape(3)
    if not (hi > lo).all():
        raise InputError(f"empty bounds box {lo} – {hi}")
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    plan = _plan(views, lo, hi, s)
    frames, refs = plan.frames, plan.refs
    timings["prepare_s"] = time.perf_counter() - t0
    total = 2 * len(refs)
    done = 0

    workers = s.workers if s.workers > 0 else (os.cpu_count() or 1)
    t1 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        for _ in pool.map(partial(_depth_map, plan, s), refs):
            done += 1
            if progress is not None:
                progress(done, total)
        timings["depth_s"] = time.perf_counter() - t1

        t2 = time.perf_counter()
        partners = _partners(plan, s)
        checks: dict[int, _Check] = {}
        for i, ch in zip(refs, pool.map(partial(_check_job, plan, partners, s), refs),
                         strict=True):
            checks[i] = ch
            done += 1
            if progress is not None:
                progress(done, total)
    cloud = _dense_cloud(_fuse(frames, refs, checks, s))
    timings["fuse_s"] = time.perf_counter() - t2
    timings["total_s"] = time.perf_counter() - t0
    cloud.stats = {
        "views": len(views), "ref_views": len(refs),
        "depth_pixels": int(sum(int(np.isfinite(frames[i].depth).sum()) for i in refs)),
        "points": len(cloud), **{k: round(v, 3) for k, v in timings.items()},
    }
    return cloud


__all__ = ["DenseCloud", "DenseSettings", "densify"]
