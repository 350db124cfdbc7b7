"""Windowed zero-mean normalised cross-correlation (ZNCC) of float32 grey images.

Two flavours, kept apart on purpose; each caller's thresholds were measured with its own:

- `BoxMean` + `zncc`: the dense stage's hot loop (every plane × neighbour of every
  reference). The reference's window mean and inverse deviation are computed once, by
  `PlainWindow` (which binds them to one reference crop); means use a separable kernel
  (~1.5x faster than cv2.boxFilter) with a reflecting border; only the neighbour's
  variance is floored. `RegionWindow` is the same statistic over the window pixels on the
  centre's side of a mask's outline.
- `Window`: the automatic masks' sweep, which also needs the neighbour's window variance
  (to gate untextured pixels) and floors the product of both variances; means use
  cv2.boxFilter's default border (reflect-101). Same statistic away from the border and the
  floors; folding one into the other would move the masks' and depths' border pixels.
"""

from __future__ import annotations

import cv2
import numpy as np


class BoxMean:
    """Window mean via a separable box kernel (measured ~1.5x faster than cv2.boxFilter)."""

    def __init__(self, win: int):
        self.k = np.full(win, 1.0 / win, np.float32)

    def mean(self, a: np.ndarray) -> np.ndarray:
        return cv2.sepFilter2D(a, cv2.CV_32F, self.k, self.k, borderType=cv2.BORDER_REFLECT)


def zncc(ref: np.ndarray, mr: np.ndarray, inv_sr: np.ndarray, img: np.ndarray,
         box: BoxMean) -> np.ndarray:
    """ZNCC of `img` against `ref`, given `ref`'s window mean `mr` and 1 / deviation `inv_sr`."""
    mn = box.mean(img)
    m2 = box.mean(cv2.multiply(img, img))
    mrn = box.mean(cv2.multiply(img, ref))
    var = cv2.subtract(m2, cv2.multiply(mn, mn))
    cv2.max(var, 1e-7, dst=var)
    cov = cv2.subtract(mrn, cv2.multiply(mr, mn))
    ncc = cv2.multiply(cov, inv_sr)
    cv2.divide(ncc, cv2.sqrt(var), dst=ncc)
    return ncc


class Window:
    """Windowed statistics of a reference image, reused against many others."""

    def __init__(self, a: np.ndarray, k: int):
        self.a, self.k = a, k
        self.ma = self._mean(a)
        self.va = self._mean(a * a) - self.ma * self.ma

    def _mean(self, x):
        return cv2.boxFilter(x, -1, (self.k, self.k))

    def zncc(self, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """ZNCC against `b`, and `b`'s window variance."""
        mb = self._mean(b)
        vb = self._mean(b * b) - mb * mb
        z = (self._mean(self.a * b) - self.ma * mb) / np.sqrt(np.maximum(self.va * vb, 1e-6))
        return z, vb


class PlainWindow:
    """`zncc` against a fixed reference crop, with the interface of `RegionWindow`."""

    def __init__(self, ref: np.ndarray, box: BoxMean):
        self.ref, self.box = ref, box
        self.mr = box.mean(ref)
        self.sr = np.sqrt(np.maximum(box.mean(ref * ref) - self.mr * self.mr, 0))
        self.inv_sr = (1.0 / np.maximum(self.sr, 1e-4)).astype(np.float32)
        self.ok = np.ones(ref.shape, bool)

    def zncc(self, img: np.ndarray) -> np.ndarray:
        """ZNCC of `img` (same crop shape) against the reference."""
        return zncc(self.ref, self.mr, self.inv_sr, img, self.box)


class RegionWindow:
    """ZNCC over only those window pixels that share the centre pixel's region.

    At a mask's outline a plain window mixes two surfaces at different depths; when the
    other one (a textured table) has the stronger texture it decides the match, and a weakly
    textured food's outline takes the table's depth. Here each pixel's window keeps the
    pixels of its own side of the mask: the food's pixels match on the food's texture alone,
    the table's on the table's. Away from the outline it is the plain ZNCC.
    """

    def __init__(self, ref: np.ndarray, region: np.ndarray, box: BoxMean, min_share: float):
        """`ref`: float32 crop; `region`: bool, the mask of the crop; `min_share`: fewest
        pixels of the window's own region (fraction) for a pixel to be matched at all."""
        c = region.astype(np.float32)
        self.box = box
        self.w = c
        # own-region window mean of x: (a·mean(w x) + b·mean(x)) / share, for either side
        self.a = 2.0 * c - 1.0
        self.b = 1.0 - c
        share = self._side(box.mean(c), None)
        self.ok = share >= min_share
        self.inv_share = (1.0 / np.maximum(share, 1e-3)).astype(np.float32)
        self.ref = ref
        self.wref = c * ref
        self.mr = self._side(box.mean(self.wref), box.mean(ref)) * self.inv_share
        m2 = self._side(box.mean(self.wref * ref), box.mean(ref * ref)) * self.inv_share
        self.sr = np.sqrt(np.maximum(m2 - self.mr * self.mr, 0.0))
        self.inv_sr = (1.0 / np.maximum(self.sr, 1e-4)).astype(np.float32)

    def _side(self, mean_w: np.ndarray, mean_all: np.ndarray | None) -> np.ndarray:
        out = cv2.multiply(mean_w, self.a)
        if mean_all is None:
            return cv2.add(out, self.b)
        return cv2.add(out, cv2.multiply(mean_all, self.b))

    def zncc(self, img: np.ndarray) -> np.ndarray:
        """ZNCC of `img` (same crop shape) against the reference."""
        box = self.box
        wimg = cv2.multiply(img, self.w)
        mn = self._side(box.mean(wimg), box.mean(img)) * self.inv_share
        m2 = self._side(box.mean(cv2.multiply(wimg, img)), box.mean(cv2.multiply(img, img)))
        mrn = self._side(box.mean(cv2.multiply(self.wref, img)),
                         box.mean(cv2.multiply(self.ref, img)))
        var = cv2.subtract(cv2.multiply(m2, self.inv_share), cv2.multiply(mn, mn))
        cv2.max(var, 1e-7, dst=var)
        cov = cv2.subtract(cv2.multiply(mrn, self.inv_share), cv2.multiply(self.mr, mn))
        ncc = cv2.multiply(cov, self.inv_sr)
        cv2.divide(ncc, cv2.sqrt(var), dst=ncc)
        return ncc
