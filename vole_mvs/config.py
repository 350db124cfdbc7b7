"""All settings of a run, and the named presets (fast / default / accurate)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from .colmap.conf import SFM_PRESETS, SfmConf
from .errors import InputError
from .metric.conf import AlignConf
from .mvs.settings import (
    METHODS,
    REFINE_PRESETS,
    DenseSettings,
    FusionSettings,
    HullSettings,
    MeshSettings,
    RefineSettings,
)
from .scene.safety import Limits

SCALE_SOURCES = ("ar", "checkerboard", "factor")


@dataclass(frozen=True)
class FramesConf:
    every: int = 1
    """Keep every K-th frame."""
    hamming: int = 0
    """Drop a frame whose perceptual hash is within this many bits of the last kept (0 = off)."""
    blur_threshold: float | None = None
    """Drop frames sharper than this share of the median sharpness (None = off)."""
    min_frames: int = 8
    """Fewer usable frames than this is an input error."""


@dataclass(frozen=True)
class MaskConf:
    rule: str = "fraction"
    """Point-cloud masking: all (the paper: inside the mask in every view) | fraction."""
    min_fraction: float = 0.8
    """fraction rule: share of the views that see a point that must put it on the food."""


@dataclass(frozen=True)
class ReconstructConf:
    preset: str = "default"
    sfm: SfmConf = field(default_factory=SfmConf)
    align: AlignConf = field(default_factory=AlignConf)
    frames: FramesConf = field(default_factory=FramesConf)
    masks: MaskConf = field(default_factory=MaskConf)
    view_size: int = 640
    """Longest side of the undistorted images used by masking, hull and dense stages."""
    dense: DenseSettings = field(default_factory=DenseSettings)
    mesh: MeshSettings = field(default_factory=MeshSettings)
    mesh_max_points: int = 50000
    """Food points handed to the graph-cut mesher (thinned evenly, most confident kept): fewer
    lose concave detail, more cost ~1 s of mesh stage per 10k (benchmarks/README.md)."""
    refine: RefineSettings = field(default_factory=lambda: REFINE_PRESETS["default"])
    hull: HullSettings = field(default_factory=HullSettings)
    fusion: FusionSettings = field(default_factory=FusionSettings)
    method: str = "auto"
    """Volume method: graphcut (dense points, Delaunay + graph cut) | hull (visual hull) |
    fused (the graph cut, with the hull where the food faces the table) | auto (fused;
    the hull alone where no graph-cut mesh could be made)."""
    mvs: str = "builtin"
    """builtin | openmvs (run OpenMVS binaries found on PATH / VOLE_OPENMVS_BIN)."""
    limits: Limits = field(default_factory=Limits)
    """What a capture may make the run spend (frames, pixels, decoded video), checked first."""


MAX_MASK_NOISE_PX = 20.0
"""Most outline noise --mask-noise takes: beyond it the masks are not a few pixels off."""

PRESETS = {
    # fast: half the default's depth maps (benchmarks/README.md, "Fewer depth maps")
    "fast": ReconstructConf(preset="fast", sfm=SFM_PRESETS["fast"], view_size=512,
                            dense=DenseSettings(max_ref_views=24),
                            refine=REFINE_PRESETS["fast"]),
    "default": ReconstructConf(),
    "accurate": ReconstructConf(preset="accurate", sfm=SFM_PRESETS["accurate"], view_size=960,
                                refine=REFINE_PRESETS["accurate"]),
}


def build_conf(preset: str = "default", *, method: str | None = None, frame_skip: int = 1,
               hamming: int = 0, blur: float | None = None, min_frames: int = 8,
               scale_from: str = "ar", square_mm: float = 12.0, factor: float = 1.0,
               mvs: str = "builtin", max_frames: int | None = None,
               max_pixels: int | None = None, max_video_gb: float | None = None,
               mask_noise: str | None = None) -> ReconstructConf:
    if preset not in PRESETS:
        raise InputError(f"unknown preset {preset!r}", fix=f"use one of {', '.join(PRESETS)}")
    conf = PRESETS[preset]
    if method is not None:
        if method not in METHODS:
            raise InputError(f"unknown method {method!r}", fix=f"use {', '.join(METHODS)}")
        conf = replace(conf, method=method)
    if scale_from not in SCALE_SOURCES:
        raise InputError(f"unknown --scale-from {scale_from!r}",
                         fix="use ar, checkerboard or factor")
    if mvs not in ("builtin", "openmvs"):
        raise InputError(f"unknown --mvs {mvs!r}", fix="use builtin or openmvs")
    lim = conf.limits
    for key, value in (("max_frames", max_frames), ("max_pixels", max_pixels),
                       ("max_video_gb", max_video_gb)):
        if value is None:
            continue
        if not value > 0:
            raise InputError(f"--{key.replace('_', '-')} must be positive (got {value})",
                             fix="give a positive limit")
        lim = replace(lim, **{key: value})
    if mask_noise is not None:
        conf = replace(conf, hull=replace(conf.hull, edge_noise_px=_mask_noise(mask_noise)))
    return replace(
        conf,
        limits=lim,
        frames=replace(conf.frames, every=frame_skip, hamming=hamming, blur_threshold=blur,
                       min_frames=min_frames),
        align=replace(conf.align, scale_from=scale_from, square_mm=square_mm, factor=factor),
        mvs=mvs,
    )


def _mask_noise(value: str) -> float | None:
    """--mask-noise: "auto" (found from the masks, None) or the outline noise in pixels."""
    if value == "auto":
        return None
    try:
        px = float(value)
    except ValueError:
        px = -1.0
    if not 0 <= px <= MAX_MASK_NOISE_PX:
        raise InputError(f"--mask-noise must be auto or 0–{MAX_MASK_NOISE_PX:g} pixels "
                         f"(got {value!r})", fix="give --mask-noise auto, or e.g. 2")
    return px
