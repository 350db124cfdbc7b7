"""Photo textures from images that ship inside scikit-image (never the pooch-fetched ones).

Images are read straight from ``skimage.data.data_dir`` with PIL, so nothing can reach the
network.  A `Texture` is a mirrored (seamless) tile in linear RGB with a box-filtered mip
pyramid; `Texture.sample` does trilinear look-ups, which is what keeps distant table and
grazing food surfaces from aliasing.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import skimage.data
from PIL import Image


@dataclass(frozen=True)
class _Source:
    file: str
    crop: tuple[float, float, float, float] = (0.0, 0.0, 1.0, 1.0)
    """Fractions (top, left, bottom, right) of the image kept."""


# only files present in the installed skimage/data folder
SOURCES: dict[str, _Source] = {
    "gravel": _Source("gravel.png"),
    "grass": _Source("grass.png"),
    "brick": _Source("brick.png"),
    "ihc": _Source("ihc.png"),
    "retina": _Source("retina.jpg", (0.25, 0.3, 0.75, 0.8)),
    "coins": _Source("coins.png"),
    "moon": _Source("moon.png"),
    "camera": _Source("camera.png"),
    "astronaut": _Source("astronaut.png"),
    "rocket": _Source("rocket.jpg"),
    "hubble": _Source("hubble_deep_field.jpg"),
}

FOOD_TEXTURES = ("gravel", "grass", "ihc", "brick", "coins")
"""Picked by "auto" for food: the photos with detail at every scale.  Any name of SOURCES
may still be asked for (retina and moon give smoother skins)."""
TABLE_TEXTURES = ("brick", "gravel", "coins", "grass", "ihc")
TABLE_TILE_M = {"coins": 0.32, "brick": 0.45, "ihc": 0.25}
"""Size on the table of one copy of the photo, metres (others: 0.3)."""
WALL_TEXTURES = ("astronaut", "rocket", "camera", "hubble", "coins")

# food colours in sRGB [0, 1]: what the grey photo detail is tinted with
TINTS: dict[str, tuple[float, float, float]] = {
    "ellipsoid": (0.78, 0.62, 0.40),  # potato
    "donut": (0.80, 0.52, 0.24),
    "loaf": (0.72, 0.45, 0.20),
    "banana": (0.92, 0.80, 0.30),
    "concave": (0.78, 0.20, 0.12),  # red pepper
    "apple": (0.75, 0.16, 0.14),
}
DEFAULT_TINT = (0.75, 0.55, 0.35)


def _srgb_to_linear(x: np.ndarray) -> np.ndarray:
    return np.power(np.clip(x, 0.0, 1.0), 2.2)


@functools.lru_cache(maxsize=32)
def load_photo(name: str, size: int = 512) -> np.ndarray:
    """The named photo as sRGB float32 (size, size, 3) in [0, 1], read from the skimage package."""
    if name not in SOURCES:
        raise ValueError(f"unknown texture {name!r}; choose from {', '.join(SOURCES)}")
    src = SOURCES[name]
    path = Path(skimage.data.data_dir) / src.file
    if not path.is_file():
        raise FileNotFoundError(f"{path} is not bundled with this scikit-image")
    img = Image.open(path).convert("RGB")
    w, h = img.size
    t, left, b, r = src.crop
    img = img.crop((int(left * w), int(t * h), int(r * w), int(b * h)))
    img = img.resize((size, size), Image.Resampling.LANCZOS)
    out = np.asarray(img, dtype=np.float32) / 255.0
    out.setflags(write=False)
    return out


def apply_contrast(img: np.ndarray, contrast: float) -> np.ndarray:
    """Scale the texture around its mean colour: 1 keeps it, 0.15 gives a low-texture item."""
    mean = img.reshape(-1, img.shape[-1]).mean(0)
    return np.clip(mean + contrast * (img - mean), 0.0, 1.0).astype(np.float32)


def food_albedo(name: str, tint: tuple[float, float, float], contrast: float = 1.0,
                chroma: float = 0.3, detail_std: float = 0.18) -> np.ndarray:
    """sRGB food texture: the photo's luminance detail on `tint`, a little of its own colour.

    The detail is normalised to unit mean and a relative spread of `detail_std`, so every
    photo gives a similarly textured skin of the tint's brightness (contrast = 1); then
    `contrast` scales it around the mean.
    """
    photo = load_photo(name).astype(np.float64)
    lum = photo @ np.array([0.299, 0.587, 0.114])
    rel = lum / max(lum.mean(), 1e-3) - 1.0
    detail = 1.0 + np.clip(rel * (detail_std / max(rel.std(), 1e-3)), -0.65, 0.65)
    colour = photo / np.maximum(photo.reshape(-1, 3).mean(0), 1e-3)
    colour = 1.0 + np.clip(colour - 1.0, -0.65, 0.65)
    t = np.asarray(tint)
    rgb = t * ((1 - chroma) * detail[..., None] + chroma * colour)
    return apply_contrast(np.clip(rgb, 0, 1).astype(np.float32), contrast)


class Texture:
    """A seamless tiling texture in linear RGB with a mip pyramid.

    Texture coordinates are in tiles: the source photo covers [0, 1)^2 and its mirror image
    the next tile, so the period is 2 and there is no seam.
    """

    def __init__(self, srgb: np.ndarray):
        img = np.asarray(srgb, np.float32)
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, axis=2)
        tile = np.concatenate([img, img[:, ::-1]], axis=1)
        tile = np.concatenate([tile, tile[::-1]], axis=0)
        level = _srgb_to_linear(tile).astype(np.float32)
        self.size0 = img.shape[1]
        """Texels per tile at level 0."""
        self.levels: list[np.ndarray] = []
        while True:
            self.levels.append(_wrap_pad(level))
            if min(level.shape[:2]) <= 4:
                break
            level = cv2.resize(level, (level.shape[1] // 2, level.shape[0] // 2),
                               interpolation=cv2.INTER_AREA)
        self.mean = tile.reshape(-1, 3).mean(0)

    def sample(self, u: np.ndarray, v: np.ndarray, footprint: np.ndarray | float) -> np.ndarray:
        """Linear RGB (N, 3) at tile coordinates u, v; `footprint` is the pixel's size in tiles."""
        u = np.asarray(u, np.float64).ravel()
        v = np.asarray(v, np.float64).ravel()
        fp = np.broadcast_to(np.asarray(footprint, np.float32), u.shape)
        lod = np.log2(np.maximum(fp * np.float32(self.size0), np.float32(1e-6)))
        lod = np.clip(lod, 0.0, len(self.levels) - 1.0)
        lo = lod.astype(np.int64)
        frac = (lod - lo)[:, None]
        out = np.empty((u.size, 3), np.float32)
        if u.size == 0:
            return out
        counts = np.bincount(lo, minlength=len(self.levels))
        for level in np.flatnonzero(counts):
            sel = np.flatnonzero(lo == level) if counts[level] < u.size else slice(None)
            a = self._bilinear(int(level), u[sel], v[sel])
            if level + 1 < len(self.levels):
                b = self._bilinear(int(level) + 1, u[sel], v[sel])
                a = a + (b - a) * frac[sel]
            out[sel] = a
        return out

    def sample_level(self, u: np.ndarray, v: np.ndarray, level: int) -> np.ndarray:
        """Bilinear look-up in one mip level (a fixed, coarse blur)."""
        level = int(np.clip(level, 0, len(self.levels) - 1))
        return self._bilinear(level, np.ravel(u), np.ravel(v))

    def _bilinear(self, level: int, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        tex = self.levels[level]
        h, w = tex.shape[0] - 1, tex.shape[1] - 1
        # the padded copy holds the wrapped first row/column, so coordinates only need mod
        x = np.mod(u * (w / 2.0) - 0.5, w).astype(np.float32)
        y = np.mod(v * (h / 2.0) - 0.5, h).astype(np.float32)
        return _remap(tex, x, y)


def _wrap_pad(img: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(np.pad(img, ((0, 1), (0, 1), (0, 0)), mode="wrap"))


def _remap(tex: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    n = x.size
    if n == 0:
        return np.zeros((0, 3), np.float32)
    cols = 1024
    rows = -(-n // cols)
    pad = rows * cols - n
    mx = np.pad(x, (0, pad)).reshape(rows, cols)
    my = np.pad(y, (0, pad)).reshape(rows, cols)
    out = cv2.remap(tex, mx, my, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1, 3)[:n]


@functools.lru_cache(maxsize=12)  # ~17 MB each with the pyramid
def texture(name: str, tint: tuple[float, float, float] | None = None,
            contrast: float = 1.0) -> Texture:
    """Cached `Texture`: a food texture when `tint` is given, else the plain photo."""
    if tint is None:
        return Texture(apply_contrast(load_photo(name), contrast))
    return Texture(food_albedo(name, tint, contrast))
