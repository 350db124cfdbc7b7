"""How noisy the masks' outlines are, from how well one visual hull explains all of them.

Masks of a real item are consistent: the item projects onto every one of them, so the exact
hull (the intersection of their cones) projects back onto each mask, pixel for pixel. Masks
whose outlines wander by a few pixels (a segmentation a little tight here, loose there) are
not: the intersection follows the most eroded view at every point, and its projection falls
inside most masks. `HullSettings.edge_noise_px` makes the hull average the views that agree
within the noise instead of taking their minimum; the noise is then the one at which the
hull's projections lie, in the median view, on the masks' outlines (outline offset zero):
an unbiased hull of zero-mean outline errors does. Exact masks need no noise (their hull's
offset is already about zero) and get none.

Opt-in (`--mask-noise auto`, `HullSettings.edge_noise_px` None): the averaging fills gaps
narrower than about three noise widths, and masks whose errors are not zero-mean noise
(thresholded real photographs) get a noise that fattens the hull.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from vole_mvs.errors import ReconstructionError
from vole_mvs.mvs.hull import HullResult, carve_visual_hull
from vole_mvs.mvs.raster import Faces, silhouette
from vole_mvs.mvs.settings import HullSettings
from vole_mvs.mvs.views import View


@dataclass(frozen=True)
class NoiseSearch:
    """How the outline noise is searched for."""

    max_px: float = 6.0
    """Largest noise tried (pixels): beyond it the masks are not "slightly" wrong."""
    steps: int = 4
    """Regula falsi steps inside [0, max_px] after its two ends."""
    tolerance_px: float = 0.25
    """Outline offsets within this of zero are taken as zero: the exact hull of pixel masks
    already lies 0.1–0.15 px inside them (the staircase's wobble, see `vole_mvs.mvs.hull`)."""
    max_views: int = 24
    """The offset's median is taken over at most this many views, evenly spaced."""


def outline_offset(hull: HullResult, views: list[View], label: int,
                   max_views: int = 1 << 30) -> float:
    """Median over the views of (hull silhouette area − mask area) / mask perimeter, pixels:
    how far the hull's projection lies outside (+) or inside (−) each mask's outline. Views
    whose mask of the item is empty or touches the frame are left out; of the rest every
    k-th is used, so that at most about ``max_views`` are."""
    faces = Faces(hull.mesh)
    offsets = []
    for v in views[::max(1, -(-len(views) // max_views))]:
        if v.mask is None:
            continue
        own = np.asarray(v.mask) == label
        if not own.any() or own[0].any() or own[-1].any() or own[:, 0].any() \
                or own[:, -1].any():
            continue
        contours, _ = cv2.findContours(own.astype(np.uint8), cv2.RETR_LIST,
                                       cv2.CHAIN_APPROX_NONE)
        perimeter = sum(cv2.arcLength(c, True) for c in contours)
        if perimeter <= 0:
            continue
        sil = silhouette(faces, v).astype(bool)
        offsets.append((int(sil.sum()) - int(own.sum())) / perimeter)
    return float(np.median(offsets)) if offsets else 0.0


def noisy_hull(views: list[View], *, label: int, plane=None,
               settings: HullSettings = HullSettings(),
               search: NoiseSearch = NoiseSearch()) -> HullResult:
    """The visual hull carved with the outline noise its masks show (`outline_offset` zero);
    the exact hull when that is already about zero. ``stats["edge_noise_px"]`` and
    ``stats["outline_offset_px"]`` record the noise chosen and the offset it leaves."""
    def carve(px: float) -> tuple[HullResult, float] | None:
        try:
            h = carve_visual_hull(views, label=label, plane=plane,
                                  settings=replace(settings, edge_noise_px=px))
        except ReconstructionError:
            if px == 0:
                raise
            return None  # so much noise assumed that the hull left the views' box
        return h, outline_offset(h, views, label, search.max_views)

    best, off = carve(0.0)
    chosen = 0.0
    if off < -search.tolerance_px:
        best, off, chosen = _search(carve, best, off, search)
    best.stats["edge_noise_px"] = round(chosen, 3)
    best.stats["outline_offset_px"] = round(off, 3)
    return best


def _search(carve, best: HullResult, off: float, search: NoiseSearch):
    """Regula falsi (Illinois) on [0, max_px] for the noise whose hull has outline offset
    zero; it grows with the noise assumed (the hull only grows). The carve whose offset is
    nearest zero, its offset and its noise."""
    chosen = 0.0
    a, fa = 0.0, off
    b, got = search.max_px, carve(search.max_px)
    while got is None and b > search.max_px / 8:
        b /= 2
        got = carve(b)
    if got is None:
        return best, off, chosen
    if abs(got[1]) < abs(off):
        best, off, chosen = got[0], got[1], b
    fb, last = got[1], 0
    for _ in range(search.steps if fb > 0 else 0):
        mid = b - fb * (b - a) / (fb - fa)
        got = carve(mid)
        if got is None:
            b = mid
            continue
        if abs(got[1]) < abs(off):
            best, off, chosen = got[0], got[1], mid
        if abs(got[1]) <= search.tolerance_px:
            break
        if got[1] < 0:
            a, fa = mid, got[1]
            fb, last = (fb / 2 if last < 0 else fb), -1
        else:
            b, fb = mid, got[1]
            fa, last = (fa / 2 if last > 0 else fa), 1
    return best, off, chosen
