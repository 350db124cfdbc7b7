"""Settings of the COLMAP stages (each output folder carries the hash of these)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SfmConf:
    max_image_size: int = 800
    """Longest image side SIFT runs at (COLMAP rescales keypoints to the full image): larger
    costs extraction time at the same camera error on phone-resolution captures; low-texture
    items get few keypoints at this size, which the mapper's restarts (max_num_models)
    absorb."""
    max_num_features: int = 1024
    """SIFT features per image (COLMAP 3.8 keeps whole scale levels, so textured tables give
    1.5–2× this with two orientations); more cost sparse-stage time at the same camera error,
    and low-texture images stay under the limit either way."""
    max_num_orientations: int = 2
    """Orientations per SIFT feature (COLMAP's 2 adds a second keypoint to many features:
    1.3–1.6× ``max_num_features`` keypoints on textured tables). 1 made matching and
    mapping ~15 % faster but left the refined focal length 0.5 % off instead of 0.3 % on a
    28-frame capture."""
    first_octave: int = 0
    """SIFT first octave: -1 (COLMAP's default) doubles the image first, 5x slower here for
    fine-scale features that a food capture at phone resolution does not need."""
    matcher: str = "ar_pairs"
    """ar_pairs (pairs chosen from AR poses, matches_importer) | sequential | exhaustive."""
    pair_max_angle_deg: float = 35.0
    """ar_pairs: largest angle between two views seen from the food for them to be matched."""
    pair_max_neighbors: int = 6
    """ar_pairs: at most this many partners per image (closest by angle). On a dense orbit
    they span less than the mapper's 16° initialisation angle; the wide partners below give
    it a pair to start from."""
    match_backend: str = "numpy"
    """numpy: descriptors matched here by float32 matrix products with COLMAP's rule (ratio
    0.8, angle 0.7, mutual best), then verified by COLMAP's matches_importer (several times
    faster than COLMAP's CPU matcher); colmap: COLMAP 3.8's own CPU matcher."""
    pair_wide_angles_deg: tuple[float, ...] = (20.0, 28.0)
    """ar_pairs: each view is also matched with the view nearest each of these angles, so
    that the mapper finds a pair wide enough to start from (its init_min_tri_angle is 16°)."""
    sequential_overlap: int = 10
    """sequential matcher: how many following frames each frame is matched with."""
    retrieval_neighbors: int = 0
    """Each frame is also matched with this many frames most like it by a vocabulary tree
    built from the capture's own features (colmap vocab_tree_builder and _retriever), on top
    of the matcher's pairs; 0: no retrieval. It finds overlap the AR poses or the frame
    order do not show (a loop closed after drift, a second pass) at n·k pairs."""
    max_num_matches: int = 32768
    """SIFT matches per pair before geometric verification."""
    verify_max_trials: int = 500
    """RANSAC trials of COLMAP's geometric verification (its default 10000). LO-RANSAC finds
    the model early: 500 keep the same inliers to within 0.1 % in about half the time."""
    refine_focal: bool = True
    """Let bundle adjustment refine the focal length (AR focal lengths are ~1 % off)."""
    refine_extra: bool = True
    """Let bundle adjustment refine distortion parameters where the model has them."""
    fast_ba: bool = True
    """Fewer, shorter bundle adjustments while mapping (the settings below; False: COLMAP's
    defaults, ratios 1.1, 50 global and 25 local iterations). A model the AR positions
    contradict is mapped again with False."""
    ba_global_ratio: float = 1.4
    """fast_ba: a global bundle adjustment runs when the model has grown by this factor in
    images or points since the last one (COLMAP: 1.1)."""
    ba_global_iterations: int = 30
    """fast_ba: most iterations of a global bundle adjustment (COLMAP: 50)."""
    ba_local_iterations: int = 20
    """fast_ba: most iterations of a local bundle adjustment (COLMAP: 25)."""
    ba_max_refinements: int | None = 1
    """fast_ba: bundle adjustments re-run after filtering outlier observations, None for
    COLMAP's 2 local and 5 global."""
    ba_function_tolerance: float = 1e-3
    """fast_ba: a bundle adjustment stops when an iteration lowers the cost by less than this
    fraction (Ceres' function_tolerance; COLMAP sets 0: run to the iteration limit). It can
    let a model bend; the AR check catches that and the model is mapped again in full."""
    final_ba_tolerance: float | None = 1e-6
    """fast_ba: after mapping, one global bundle adjustment run until the cost changes by less
    than this fraction (Ceres' default); None: the mapper's model as it is."""
    init_min_num_inliers: int | None = None
    """Mapper: fewest verified matches of the pair a model starts from (None: COLMAP's 100).
    COLMAP halves it itself, but only when no model at all could be started."""
    init_min_tri_angle: float | None = None
    """Mapper: smallest angle (degrees) at which the starting pair's points meet (None:
    COLMAP's 16); COLMAP halves it after init_min_num_inliers, again only without a model."""
    abs_pose_min_num_inliers: int | None = None
    """Mapper: fewest 2D-3D inliers for an image to be registered (None: COLMAP's 30)."""
    abs_pose_min_inlier_ratio: float | None = None
    """Mapper: smallest share of an image's 2D-3D matches that must be inliers for it to be
    registered (None: COLMAP's 0.25)."""
    min_num_matches: int | None = None
    """Mapper: fewest verified matches for a pair to enter the mapper's view graph (None:
    COLMAP's 15)."""
    max_num_models: int = 2
    """Models the mapper may keep (it drops those under 10 images and starts again)."""
    num_threads: int = -1
    """COLMAP threads (-1 = all cores)."""
    verify_threads: int | None = 1
    """Threads of the geometric verification (None: num_threads). COLMAP's RANSAC draws from
    one random sequence per thread, so with several threads the inliers depend on which
    thread took which pair and fresh runs differ (the graph cut amplifies it); with 1 the run
    is repeatable."""


SFM_PRESETS = {
    "fast": SfmConf(max_image_size=640, max_num_features=1024, pair_max_neighbors=5),
    "default": SfmConf(),
    "accurate": SfmConf(max_image_size=1600, max_num_features=4096, first_octave=-1,
                        pair_max_neighbors=16, fast_ba=False),
    # What a user would script with COLMAP's defaults: the baseline in benchmarks.
    "colmap_default": SfmConf(max_image_size=3200, max_num_features=8192, first_octave=-1,
                              matcher="sequential", match_backend="colmap",
                              verify_max_trials=10000, verify_threads=None,
                              max_num_models=50, fast_ba=False),
}
