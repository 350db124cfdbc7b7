"""Settings of the COLMAP stages (each output folder carries the hash of these)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SfmConf:
    max_image_size: int = 960
    """Longest image side SIFT runs at (COLMAP rescales keypoints to the full image)."""
    max_num_features: int = 1536
    """SIFT features per image (COLMAP adds a second orientation to some: ~1.6x keypoints).
    Matching cost grows with its square; the dense stage, not SIFT, gives the geometry."""
    first_octave: int = 0
    """SIFT first octave: -1 (COLMAP's default) doubles the image first, 5x slower here for
    fine-scale features that a food capture at phone resolution does not need."""
    matcher: str = "ar_pairs"
    """ar_pairs (pairs chosen from AR poses, matches_importer) | sequential | exhaustive."""
    pair_max_angle_deg: float = 35.0
    """ar_pairs: largest angle between two views seen from the food for them to be matched."""
    pair_max_neighbors: int = 8
    """ar_pairs: at most this many partners per image (closest by angle)."""
    sequential_overlap: int = 10
    """sequential matcher: how many following frames each frame is matched with."""
    max_num_matches: int = 32768
    """SIFT matches per pair before geometric verification."""
    refine_focal: bool = True
    """Let bundle adjustment refine the focal length (AR focal lengths are ~1 % off)."""
    refine_extra: bool = True
    """Let bundle adjustment refine distortion parameters where the model has them."""
    fast_ba: bool = True
    """Fewer global bundle adjustments while mapping (ratios 1.4 instead of 1.1)."""
    num_threads: int = -1
    """COLMAP threads (-1 = all cores)."""


@dataclass(frozen=True)
class AlignConf:
    scale_from: str = "ar"
    """ar (AR camera centres) | checkerboard | factor."""
    max_error_m: float = 0.03
    """RANSAC inlier threshold on camera centres (metres) for the AR alignment."""
    drift_degree: int = 0
    """Model AR drift as a polynomial in capture time of this degree (0 = no drift model)."""
    square_mm: float = 12.0
    """checkerboard: square size in millimetres."""
    factor: float = 1.0
    """factor: metres per model unit."""


SFM_PRESETS = {
    "fast": SfmConf(max_image_size=800, max_num_features=1024, pair_max_neighbors=6),
    "default": SfmConf(),
    "accurate": SfmConf(max_image_size=1600, max_num_features=4096, first_octave=-1,
                        pair_max_neighbors=16, fast_ba=False),
    # What a user would script with COLMAP's defaults: the baseline in benchmarks.
    "colmap_default": SfmConf(max_image_size=3200, max_num_features=8192, first_octave=-1,
                              matcher="sequential", fast_ba=False),
}
