"""What the automatic masks can be tuned by (see the package's docstring for the method)."""

from __future__ import annotations

from dataclasses import dataclass

from vole_mvs.mvs.settings import HullSettings

METHOD = "sparse-seeds+grabcut+hull"


@dataclass(frozen=True)
class AutoMaskSettings:
    """How the masks are found, drawn and made to agree (the defaults suit one to a few
    items on a textured table, orbited by a phone)."""

    min_height_m: float = 0.004
    """Sparse points at least this far above the table can be food (table points scatter
    ~1 mm about the plane; the food's lowest few mm are found by GrabCut and the hull)."""
    max_height_m: float = 0.25
    """Higher than this is not food on a table (a person, a shelf)."""
    min_track: int = 3
    """Points seen in fewer images are too often wrong to seed a mask."""
    max_error_px: float = 2.0
    """Points with a larger mean reprojection error are dropped."""
    cluster_eps_m: float = 0.012
    """Footprints closer than this (on the table) belong to one item..."""
    cluster_eps_max_m: float = 0.025
    """...or than three times their typical spacing, up to this (items a few cm apart)."""
    min_cluster_points: int = 12
    """Fewer footprints than this make no cluster (and no item)."""
    item_min_share: float = 0.25
    """A cluster holding less than this share of the largest one's points is no item."""
    search_radius_frac: float = 0.8
    """Food lies within this fraction of the cameras' horizontal distance to the point their
    axes converge on."""
    dish: bool = True
    """Look for a dish under the food (see `vole_mvs.mvs.automask.dish`); the food is then
    what stands on its floor, and the dish is background."""
    dish_planes: int = 3
    """Level planes among the standing points tried as the dish's floor, most populated
    first."""
    dish_max_tilt_deg: float = 5.0
    """A dish's floor is level with the table to within this."""
    dish_reach_m: float = 0.03
    """The floor is seen beyond the food, clear of it (by `vole_mvs.mvs.contact.RING_M`) and
    within this of it: a floor reaches the food standing on it, a level ring at a rim's
    height does not..."""
    dish_min_sectors: int = 5
    """...in at least this many of 8 directions about the food..."""
    dish_min_points: int = 24
    """...by at least this many of its points (fewer are stray points of the table a few
    millimetres above it, not a floor)."""
    grabcut_max_side: int = 200
    """GrabCut runs on the item's crop shrunk to this longest side (speed), then upsampled."""
    grabcut_iterations: int = 5
    """GrabCut's iterations in the first round."""
    grabcut_iterations_refine: int = 3
    """Later rounds start from a hull's silhouette, close to the answer: fewer iterations."""
    grabcut_max_side_refine: int = 320
    """...and at a finer scale: an outline upsampled from a 200 px crop wobbles by a pixel,
    and the final hull, where every view must agree, takes the innermost wobble (a few %
    of volume at 640 px views; at 320 px the hull matches the true masks' within 1 %)."""
    refine_skip_iou: float = 0.99
    """Later rounds keep a view's mask where it already agrees this well with the hull."""
    margin_frac: float = 0.5
    """The crop extends the projected region by this share of its size (background model)."""
    seed_radius_px: float = 2.0
    """Radius, at the view's resolution, of the sure-food / sure-table disk of a seed point."""
    hull: HullSettings = HullSettings(resolution=128, min_fraction=0.9)
    """The hulls that make the views agree; the masks are the last one's silhouettes."""
    round_resolution: int = 96
    """Resolution of the intermediate hulls (their silhouettes only seed the next round)."""
    rounds: int = 2
    """GrabCut → hull rounds: the second starts GrabCut from the first hull's silhouette."""
    plane_cue: bool = True
    """Mark crop pixels whose texture agrees with two neighbours through the table's
    homography as background (see `plane_evidence`)."""
    zncc_window: int = 7
    """Side (px) of the ZNCC window of the plane sweeps."""
    zncc_min: float = 0.8
    """On the table: both neighbours match at height 0 at least this well."""
    zncc_above: float = 0.7
    """Above the table: both match best at some height at least this well..."""
    zncc_gain: float = 0.3
    """...and by this much better than at height 0 (on the table: at 0 by this much better
    than at any height of `on_table_clear_m` or more)."""
    on_table_clear_m: float = 0.006
    """Heights from this up count as clearly off the table (see `zncc_gain`)."""
    sweep_step_px: float = 1.5
    """Height steps of the sweep move the neighbours' pixels by about this much."""
    evidence_max_side: int = 200
    """The sweep runs on the items' crop shrunk to this longest side."""
    texture_var_min: float = 16.0
    """Grey-level variance (8-bit²) a window needs for its match to count."""
    colour_init: bool = True
    """Start GrabCut from a colour classification of the prior by the sure pixels."""
    colour_bins: int = 16
    """Bins per channel of the colour histograms of `colour_init`."""
    prior_footprint: bool = True
    """Add the items' points dropped onto the plane to the prior region (covers the base)."""
    strict_final: bool = True
    """Finish with the hull of the mended masks (see `_mended`) instead of the tolerant
    hull's silhouettes."""
    final_min_fraction: float = 1.0
    """Share of the views that must agree in that final hull."""
    mend_strip_frac: float = 0.5
    """A thin missed strip spanning this share of the silhouette's size (square root of its
    area) is mended too (0 = only thick pieces)."""
    find_holes: bool = True
    """Look for the table seen through holes in the items (see `interior_table`)."""
    base_band_px: int = 4
    """Pixels this close to evidence of the food are never taken as surely table (the
    item's lowest millimetres match the table's homography too)."""
    hole_margin_px: int = 4
    """A hole is looked for this far inside the silhouette's outline only."""
    hole_clear_px: float = 2.5
    """What is seen through a hole must match the table better than a plane this many pixels
    of parallax above it (close views barely see parallax)..."""
    hole_gain: float = 0.05
    """...by at least this much ZNCC."""
    hole_min_px: int = 4
    """Fewer pixels of table seen inside an item than this are no hole."""
    threads: int = 2
    """Views processed at once (OpenCV and numpy release the GIL)."""
