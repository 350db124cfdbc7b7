"""Frame selection: every k-th frame, blur rejection, near-duplicate rejection by pHash."""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field

import cv2
import imagehash
import numpy as np
from PIL import Image

from vole_mvs.errors import InputError
from vole_mvs.scene.model import Frame, Scene

ANALYSIS_SIZE = 640
"""Long side (pixels) of the grey copy that sharpness and hashes are computed on.

Large enough that a few pixels of motion blur at phone resolution remain visible,
small enough that JPEG decoding at 1/2..1/8 scale keeps selection cheap."""

# pHash looks at a 32x32 squash of the image; shrinking to this width first with an
# area filter gives the same hash ~100x faster than PIL's Lanczos from full size.
_HASH_WIDTH = 128

_REDUCED = {1: cv2.IMREAD_GRAYSCALE, 2: cv2.IMREAD_REDUCED_GRAYSCALE_2,
            4: cv2.IMREAD_REDUCED_GRAYSCALE_4, 8: cv2.IMREAD_REDUCED_GRAYSCALE_8}


@dataclass
class SelectionReport:
    """Which frames were kept (indices into the input scene) and why the others went."""

    total: int
    kept: list[int]
    dropped_every: int = 0
    dropped_blur: int = 0
    dropped_hamming: int = 0
    every: int = 1
    hamming: int = 0
    blur_threshold: float | None = None
    median_sharpness: float | None = None
    sharpness: dict[int, float] = field(default_factory=dict)
    """Variance of the Laplacian per examined frame index (only when blur was checked)."""

    def as_dict(self) -> dict:
        d = asdict(self)
        d["sharpness"] = {str(k): v for k, v in self.sharpness.items()}
        return d

    def summary(self) -> str:
        parts = []
        if self.dropped_every:
            parts.append(f"every {self.every}: -{self.dropped_every}")
        if self.dropped_blur:
            parts.append(f"blurred: -{self.dropped_blur}")
        if self.dropped_hamming:
            parts.append(f"near-duplicates: -{self.dropped_hamming}")
        why = f" ({', '.join(parts)})" if parts else ""
        return f"kept {len(self.kept)} of {self.total} frames{why}"


def _grey_small(frame: Frame) -> np.ndarray:
    """Grey copy of a frame with its long side near ANALYSIS_SIZE."""
    p = frame.image_path
    if frame.intrinsics is not None:
        long_side = max(frame.intrinsics.width, frame.intrinsics.height)
    else:
        try:
            with Image.open(p) as im:
                long_side = max(im.size)
        except Exception:  # unreadable: let the decode below report it
            long_side = ANALYSIS_SIZE
    factor = 1
    while factor < 8 and long_side // (factor * 2) >= ANALYSIS_SIZE:
        factor *= 2
    img = cv2.imread(str(p), _REDUCED[factor] | cv2.IMREAD_IGNORE_ORIENTATION)
    if img is None:
        raise InputError(f"image of frame {frame.name} cannot be decoded", path=p,
                         fix="re-export the frame or remove it from the capture")
    h, w = img.shape
    s = ANALYSIS_SIZE / max(h, w)
    if s < 1:
        img = cv2.resize(img, (max(1, round(w * s)), max(1, round(h * s))),
                         interpolation=cv2.INTER_AREA)
    return img


def sharpness(grey: np.ndarray) -> float:
    """Variance of the Laplacian: falls steeply as an image blurs."""
    return float(cv2.Laplacian(grey, cv2.CV_64F).var())


def _analyse(frames: list[Frame], want_sharp: bool, want_hash: bool):
    def one(f: Frame):
        g = _grey_small(f)
        h = None
        if want_hash:
            hh = max(1, round(_HASH_WIDTH * g.shape[0] / g.shape[1]))
            small = cv2.resize(g, (_HASH_WIDTH, hh), interpolation=cv2.INTER_AREA)
            h = imagehash.phash(Image.fromarray(small))
        return (sharpness(g) if want_sharp else None), h

    with ThreadPoolExecutor(min(8, os.cpu_count() or 1)) as pool:
        return list(pool.map(one, frames))


def select_frames(scene: Scene, *, every: int = 1, hamming: int = 0,
                  blur_threshold: float | None = None,
                  min_frames: int = 8) -> tuple[Scene, SelectionReport]:
    """Pick the frames to reconstruct from, keeping capture order.

    Rules, applied in this order:
      every=K           keep frames 0, K, 2K, ...
      blur_threshold=t  drop frames whose sharpness is below t x the median sharpness
                        of the frames still in (None disables)
      hamming=D         drop a frame whose pHash is within D bits (<= D) of the last
                        kept frame (0 disables)
    Blur goes before the hash rule so a blurred frame never becomes the reference a
    sharp neighbour is compared with.
    """
    if every < 1:
        raise InputError(f"every must be 1 or more, got {every}",
                         fix="use --frame-skip 1 to keep all")
    if hamming < 0:
        raise InputError(f"hamming must be 0 or more, got {hamming}",
                         fix="use --hamming 0 to disable it")
    if blur_threshold is not None and blur_threshold < 0:
        raise InputError(f"blur threshold must be positive, got {blur_threshold}",
                         fix="use e.g. 0.35, or leave it unset to disable blur rejection")

    total = len(scene.frames)
    report = SelectionReport(total=total, kept=[], every=every, hamming=hamming,
                             blur_threshold=blur_threshold)
    idx = list(range(0, total, every))
    report.dropped_every = total - len(idx)

    want_sharp = blur_threshold is not None and blur_threshold > 0
    want_hash = hamming > 0
    if want_sharp or want_hash:
        stats = dict(zip(idx, _analyse([scene.frames[i] for i in idx], want_sharp, want_hash),
                         strict=True))
    else:
        stats = {}

    if want_sharp and idx:
        report.sharpness = {i: stats[i][0] for i in idx}
        med = float(np.median(list(report.sharpness.values())))
        report.median_sharpness = med
        if med <= 1e-6:
            raise InputError(f"every frame is blurred or blank (median sharpness {med:.3g})",
                             path=scene.root, fix="re-record the capture with the phone held "
                                                  "steadier, or disable blur rejection")
        sharp = [i for i in idx if stats[i][0] >= blur_threshold * med]
        report.dropped_blur = len(idx) - len(sharp)
        if not sharp:
            raise InputError(f"every frame is blurred below {blur_threshold} x the median "
                             "sharpness", path=scene.root,
                             fix="lower --blur-threshold (e.g. 0.35) or disable it")
        idx = sharp

    if want_hash:
        kept = []
        last = None
        for i in idx:
            h = stats[i][1]
            if last is not None and (h - last) <= hamming:
                report.dropped_hamming += 1
                continue
            kept.append(i)
            last = h
        idx = kept

    report.kept = idx
    if len(idx) < min_frames:
        fixes = []
        if report.dropped_every:
            fixes.append("lower --frame-skip")
        if report.dropped_blur:
            fixes.append("lower --blur-threshold")
        if report.dropped_hamming:
            fixes.append("lower --hamming")
        fix = " or ".join(fixes) if fixes else "capture more frames (or lower --min-frames)"
        raise InputError(f"frame selection leaves {len(idx)} frames, fewer than the minimum "
                         f"{min_frames}: {report.summary()}", path=scene.root, fix=fix)
    return scene.subset(idx), report
