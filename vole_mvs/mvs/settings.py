"""The settings of every built-in MVS step, as frozen dataclasses with a docstring per field.

They live apart from the steps they configure (`densify`, `hull`, `hull_fusion`, `meshing`,
`refine`, `item_volume`) so that `vole_mvs.config`, and with it every check of a capture and
of the command line, loads without the mesh libraries (trimesh, pymeshlab, SciPy's
optimisers, about a second and a half): a bad capture is refused before they are loaded.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class DenseSettings:
    """Knobs of the dense stage; the defaults suit 40–80 phone frames around one food item."""

    max_resolution: int = 512
    """Longest image side (px) the stereo runs at; larger views are downscaled (K scaled)."""
    max_ref_views: int = 48
    """Most views that get a depth map; above it a spread subset (farthest viewing directions)
    is taken. Every view can still serve as a matching neighbour."""
    num_neighbors: int = 4
    """Neighbour views matched against each reference."""
    min_angle_deg: float = 4.0
    """Smallest triangulation angle (at the box centre) for a neighbour: below it depth is noisy."""
    max_angle_deg: float = 32.0
    """Largest triangulation angle: above it appearance changes too much for ZNCC windows."""
    best_angle_deg: float = 15.0
    """Triangulation angle neighbours are preferred at (Gaussian weight, 10° wide)."""
    num_depths: int = 96
    """Fronto-parallel planes, uniform in inverse depth between each view's near and far."""
    depth_margin: float = 0.02
    """Relative widening of each view's [near, far] from the box corners (box may be tight)."""
    window: int = 7
    """ZNCC window side (px, odd) at the stereo resolution."""
    region_window: bool = True
    """With masks, the plane sweep's ZNCC windows keep only the pixels on their centre's side of
    the mask's outline (`zncc.RegionWindow`), so a weakly textured food's outline is not
    matched at the textured table's depth, and its points lie less far inside the food.
    False: the plain window, as without masks. Chosen on the tuning set by the shape error,
    the volume error with the metric scale's share taken out (benchmarks/README.md, "Region
    windows by default")."""
    best_k: int = 2
    """Matching cost per plane = mean of the best `best_k` of the neighbour costs."""
    min_zncc: float = 0.5
    """Reject a pixel whose aggregated ZNCC at the chosen depth is below this."""
    min_texture: float = 1.5
    """Reject a pixel whose grey std over the window is below this (8-bit levels)."""
    max_cost_ratio: float = 0.9
    """Ambiguity test: reject when best cost > ratio × best cost away (> 2 planes) from it."""
    refine_iterations: int = 2
    """Local re-sweeps through the current depth map (window follows the surface); 0 = none."""
    coarse_to_fine: bool = True
    """Sweep at half resolution with half the planes, then refine at full resolution: about
    3x faster at 512 px for the same accuracy on the synthetic scenes."""
    coarse_min_size: int = 240
    """Shorter image side (px, stereo resolution) from which `coarse_to_fine` applies: below
    it the half-resolution windows are too coarse for small items."""
    mask_margin_px: int = 24
    """With masks: also match this band (px at stereo resolution) of table around the food,
    which later fits the support plane. Without masks the box's image footprint plus this band
    is used."""
    fusion_views: int = 6
    """Depth maps (nearest viewing directions) each depth is checked against."""
    min_consistent: int = 2
    """Other depth maps that must agree with a depth for it to become a point."""
    max_depth_error: float = 0.01
    """Relative depth difference under which two depth maps agree."""
    max_reproj_error_px: float = 1.0
    """Forward–backward reprojection error (px, stereo resolution) under which they agree."""
    normal_step_px: int = 2
    """Half-step of the central differences the normals take on the depth map."""
    workers: int = 2
    """Threads over reference views (0 = os.cpu_count())."""


@dataclass(frozen=True)
class HullSettings:
    """How the visual hull is carved."""

    resolution: int = 160
    """Finest voxels along the longest side of the bounds (the voxel size is that side / this)."""
    coarse_resolution: int = 20
    """Cells along the longest side at the first level; each level halves the cell size."""
    min_fraction: float = 1.0
    """Share of the views that see a point whose masks must contain it. 1.0 is the exact hull;
    0.95 lets a few bad masks (a missed piece of crust, a pose off by a pixel) not bite holes."""
    min_views: int = 3
    """Points seen by fewer views are empty: a cone from one or two views is not a shape."""
    other_labels_occlude: bool = True
    """Pixels of other items do not carve: they may hide this item (plates with several foods).
    False treats them as background, which is exact only when items never overlap in a view."""
    min_label_fraction: float = 0.5
    """With `other_labels_occlude`, a point must fall on this item's own pixels in at least this
    share of the views that see it, so another item's interior is not kept."""
    margin_px: float = 1.0
    """Added to the projected radius of a cell before it is decided wholly inside or outside,
    covering the distance transform's and bilinear lookup's error."""
    sdf_blur_px: float = 1.0
    """Gaussian sigma applied to each view's signed distance field. Pixel staircases make every
    silhouette wobble by a fraction of a pixel, and the hull takes the minimum over views, so
    the wobble turns into a systematic shrinkage: -1.3 % of a sphere's hull at 1.2 mm pixels
    unblurred, -0.85 % at sigma 1. Larger sigmas move smooth contours in (sigma^2 / 2r) and
    thin parts (under ~4 sigma px wide) more than they gain."""
    sdf_window_px: int = 48
    """Each view's distance field is exact this far from the item's mask and clamped beyond.
    Clamping never makes a wrong decision, but a cell whose projected radius exceeds this is
    never decided empty from that view, only split: keep it above a first-level cell's size."""
    near_m: float = 0.01
    """Depth below which a point counts as behind the camera. A view whose mask of the item
    touches no image border sees all of the item and carves everywhere (outside the frame and
    behind it); one whose mask runs off the frame says nothing beyond the frame."""
    bounds_padding: float = 0.05
    """Default bounds grow by this fraction of their extent on every side."""
    max_voxels: int = 40_000_000
    """Refuse grids larger than this at the finest level (memory: ~5 bytes a voxel)."""
    edge_noise_px: float | None = 0.0
    """Standard deviation (pixels) of the masks' outlines about the true silhouettes. Views
    whose distances at a point lie within this noise of the nearest one are averaged
    instead of taking the minimum (see `vole_mvs.mvs.hull._agree`). 0 is the exact hull;
    None: the noise the masks show (`vole_mvs.mvs.hull_noise`, `--mask-noise auto`). Not the
    default: averaging fills gaps narrower than ~3 noise widths, and on real photographs
    with thresholded masks (the templeRing's) the noise found took the hull from 111 to
    271 mL and its extents 3 % past the published box."""


@dataclass(frozen=True)
class FusionSettings:
    """How the graph-cut mesh and the visual hull are fused (see `vole_mvs.mvs.hull_fusion`)."""

    voxel_m: float = 0.0006
    """Voxel edge (metres) of the fusion grid; coarsened to keep ``max_cells`` on the longest
    side. Marching cubes then gives a mesh under the refinement's face budget for a compact
    food of up to ~300 mL; a larger or more intricate one is meshed at twice the voxel size
    (`hull_fusion.fuse`'s ``max_faces``) rather than simplified."""
    max_cells: int = 256
    """Most voxels along the longest side of the food's box."""
    carve_margin_m: float = 0.002
    """A voxel is seen free in a view when it lies at least this far in front of the nearest
    dense point at its pixel; above the noise of the grazing points near the table (~2 mm)."""
    min_cos: float = 0.25
    """Floor of the cosine between a point's normal and the ray that divides the margin, so
    a grazing point needs a voxel at most ``carve_margin_m / min_cos`` in front."""
    zbuffer_px: int = 3
    """Cell size (view pixels) of the per-view depth buffers of the dense points: large enough
    that the points cover the surfaces they sample without holes."""
    underside_cos: float = 0.0
    """Hull voxels whose nearest hull surface faces the table (its normal · the plane's normal
    below this) are added without the free-space test: cameras above the table see such
    surfaces only at grazing angles, and the few dense points there are too noisy to carve
    by (confident points 2–3 mm inside the surface have "carved" 40 % of an underside)."""
    fill_seen: bool = False
    """Also add hull voxels that are not under the cut when no view sees free space through
    them; False adds underside voxels only."""
    underside_min_height_m: float = 0.003
    """Underside voxels lower than this above the plane are left to the cut (with
    ``fill_seen`` they take the free-space test like the others): no silhouette sees into the
    wedge under the contact line, so the hull overshoots there (+0.5–1.7 mL per 4 mm slab)."""
    support_radius_m: float = 0.002
    """Cut voxels outside the hull with no food point this close are removed."""
    min_component_fraction: float = 0.05
    """Pieces of the fused solid smaller than this fraction of the largest are dropped."""


NOISE_FACTOR = 1.0
"""σ over the points' measured scatter (`MeshSettings.noise_factor`)."""


@dataclass(frozen=True)
class MeshSettings:
    """Settings of `graphcut_mesh`; defaults follow OpenMVS ReconstructMesh where it has them."""

    visibility_weight: float = 1.0
    """α: capacity one (point, view) ray adds to each facet it crosses and to the cell behind
    the point. Only its ratio to ``quality_weight`` and ``plane_inside_weight`` matters."""

    quality_weight: float = 1.0
    """λ: smoothness, the weight of the surface-quality term on every facet (OpenMVS kQual).
    Larger gives smoother surfaces that bridge more noise, and erodes thin parts."""

    sigma: float | None = None
    """σ (metres): the distance behind each point where its inside vote lands, and the scale of
    the discount on facets crossed near the point. None: ``sigma_factor`` × the median
    nearest-neighbour distance of the points. Must stay below the thinnest part of the food;
    larger values bias the surface outwards (see `graphcut_mesh`)."""

    sigma_factor: float = 1.0
    """Multiplier of the median nearest-neighbour distance when ``sigma`` is None (OpenMVS's
    thickness factor, applied to the spacing instead of the median Delaunay edge)."""

    noise_factor: float = NOISE_FACTOR
    """With ``sigma`` None, σ is at least this multiple of the points' measured scatter
    across the surface (`vole_mvs.mvs.point_noise`). Where texture is weak the dense points
    scatter 2–4× their spacing, and more of them lie inside the true surface than outside
    (measured against the true meshes of the generated scenes: median 0.8–1.2 mm inside,
    before any masking); with σ the spacing the rays to the innermost points carve the
    food's outer layer and the cut follows their inner envelope. A σ of their scatter keeps
    the free space near each point uncarved. On symmetric noise it would lift the volume
    instead (+1 % on a sphere with 2 mm noise), so it corrects a measured bias of the dense
    points; 0: the spacing alone. Chosen on the generalisation suite's tuning set
    (benchmarks/README.md)."""

    noise_radius_m: float = 0.006
    """Radius (metres) of the neighbourhoods the scatter is measured over: wider than the
    patches a weak-texture depth error spans, small against a food's curvature."""

    min_component_fraction: float = 0.1
    """Keep only closed components whose volume is at least this fraction of the largest one
    (1.0 keeps only the largest). Floating islands from outlier points fall below it."""

    plane_margin: float = 0.002
    """Points closer than this to the support plane (metres), or below it, are dropped: they
    are table points the masks let through, or noise under the table; the footprint points
    replace them."""

    footprint_spacing: float | None = None
    """Spacing (metres) of the points added on the plane under the food. None: twice the
    median nearest-neighbour distance of the input points, clamped to 0.5–10 mm."""

    footprint_closing: int = 2
    """Radius, in footprint cells, of the morphological closing that turns the scattered
    projections of the food points into a region; holes wider than ~2× this stay open
    (a ring-shaped food keeps its hole)."""

    footprint_shrink: float = 1.0
    """The footprint is shrunk by this many cells so the added plane points stay inside the
    food's outline instead of sticking out past its foot."""

    support_reach: float = 0.1
    """Table points (``support`` and food points within ``plane_margin``) farther than this
    fraction of the food's footprint diameter from the food's footprint are ignored: the
    rays that carve undercuts start under or right next to the food, and the farther ones
    only grow the hull that every ray walks through (0.1 and 0.5 gave the same volumes
    within 0.05 %, at half the walking time)."""

    support_weight: float = 1.0
    """Weight of a ray to a table point, in units of α."""

    plane_inside_weight: float | None = None
    """Inside (sink) capacity, in units of α, of every cell standing on a footprint facet: the
    prior that the footprint is food. None: 1.0 when ``support`` points are given, 0.1
    otherwise. With table points their rays carve the undercuts and a firm prior keeps the
    foot on the table (0.1 lets a ball's foot be carved: −1.6 %); without them nothing
    carves under an overhang and a weak prior lets the smoothness term round it off (1.0
    without support: ball +12 %). Volumes for the shapes in the module notes."""

    max_rays_per_point: int | None = 4
    """Walk the rays of at most this many views per point (the first ones of its visibility:
    the reference view and its best partners), None for all. The ray walk is most of the
    mesher's time and neighbouring points' rays cross the same cells: 4 of ~6.5 views per
    point changes the cut's volume by a few tenths of a % at most, in about two thirds of
    the walking time (benchmarks/README.md, design notes)."""

    max_walk_steps: int = 4096
    """Ray walks still unfinished after this many cells are dropped (a guard against cycling
    on degenerate geometry; legitimate walks cross tens of cells)."""

    repair_iterations: int = 10
    """Rounds of relabelling the cells around non-manifold edges before giving up."""


@dataclass(frozen=True)
class RefineSettings:
    """Which refinement steps run, in the fixed order they are listed here, and how."""

    remove_small_components: bool = True
    """Drop connected pieces (floaters, speckle from the dense stage) smaller than below."""
    min_component_fraction: float = 0.1
    """A piece whose bounding-box diagonal is under this fraction of the whole mesh's is removed."""
    clean: bool = True
    """Merge duplicate vertices, drop duplicate and zero-area faces and unreferenced vertices."""
    repair_non_manifold: bool = True
    """Remove faces on edges shared by more than two faces and split non-manifold vertices;
    hole closing and a trustworthy volume both need a 2-manifold."""
    close_holes: bool = True
    """Close holes (the faces removed above leave some) bounded by at most `max_hole_edges`."""
    max_hole_edges: int = 1000
    """Largest hole, in boundary edges, that is closed. A large opening is a missing surface,
    not a defect: the volume check (vole_mvs.volume) decides whether closing it is credible."""
    reorient: bool = True
    """Make face orientation coherent across each piece (volume sign depends on it)."""
    target_faces: int | None = None
    """Quadric edge-collapse simplification down to this many faces; None leaves the count."""
    remesh: bool = False
    """Isotropic explicit remeshing: even triangles, better for smoothing and for display."""
    remesh_edge_fraction: float = 0.005
    """Target edge length of the remeshing, as a fraction of the bounding-box diagonal."""
    remesh_iterations: int = 5
    """Split/collapse/flip/relax rounds of the remeshing."""
    flip_edges: bool = False
    """Flip edges where that makes triangles better shaped on near-planar regions."""
    denoise: bool = False
    """Two-step (normal-then-position) denoising, which keeps sharp edges that Taubin rounds."""
    denoise_steps: int = 3
    """Outer iterations of the two-step denoising."""
    denoise_normal_threshold_deg: float = 60.0
    """Normals differing by more than this are not averaged (feature angle)."""
    smoothing: str = "taubin"
    """"taubin" (lambda/mu, volume-preserving), "laplacian" (shrinks: test only), or "none"."""
    smoothing_steps: int = 10
    """Smoothing iterations (each Taubin step is one shrink and one inflate pass)."""
    taubin_lambda: float = 0.5
    """Taubin shrink factor."""
    taubin_mu: float = -0.51
    """Taubin inflate factor; |mu| slightly above lambda cancels the shrinkage. The textbook
    -0.53 (pass band 0.1) inflates low frequencies, a sphere included: +0.9 % volume on a
    1280-face sphere, +0.25 % at 5120; -0.51 measured +0.24 % and +0.08 % and denoises as well."""

    def __post_init__(self):
        if self.smoothing not in ("taubin", "laplacian", "none"):
            raise ValueError(f"smoothing must be taubin, laplacian or none, not {self.smoothing!r}")


REFINE_PRESETS: dict[str, RefineSettings] = {
    "fast": RefineSettings(target_faces=50_000, smoothing_steps=5),
    "default": RefineSettings(target_faces=200_000),
    "accurate": RefineSettings(remesh=True, remesh_edge_fraction=0.008, flip_edges=True,
                               denoise=True),
}
"""Named refinement settings; all keep a closed mesh's volume within 0.5 % on the test shapes."""


METHODS = ("auto", "fused", "graphcut", "hull")


@dataclass(frozen=True)
class VolumeSettings:
    method: str = "auto"
    """graphcut | hull | fused (the graph cut, with the hull where the food faces the table)
    | auto (fused; the hull alone where no graph-cut mesh could be made)."""
    mesh: MeshSettings = MeshSettings()
    refine: RefineSettings = RefineSettings()
    fusion: FusionSettings = FusionSettings()
