"""Food masks when the capture brings none: sparse geometry finds the food, GrabCut draws it,
the views vote through a visual hull.

No segmentation model can be shipped, so the masks come from what the reconstruction already
knows, in metric world coordinates with +y up:

1. Items. The capture orbits the food, so the optical axes converge on it. The support plane
   is fitted to the sparse points; the food is the points standing 4 mm to 25 cm above it near
   the convergence point, split into items by clustering their footprints on the table
   (several clusters well apart = several items, labels 1..k, nearest the centre first).
   Food served on a dish stands on the dish's floor, a level plane above the table seen
   around the food (module `dish`): the food is then what stands on the floor, everything
   below refers to the floor instead of the table, and the dish's points (floor, wall,
   rim) are background seeds.
2. Per view and item, GrabCut on a crop shrunk to <= 200 px, started from: the convex hull of
   the item's points and their footprints (probably food); the points this view itself
   observed (their track names it: food, or table, surely visible there); a plane sweep over
   planes parallel to the table against two neighbour views, which marks texture lying on
   the table (a cast shadow included: surely background) and texture standing above it
   (food: colour samples, and a region the points' hull may have missed); and a colour
   histogram of those sure pixels, so GrabCut's first colour models are not taught table
   colours by a prior that is a third table.
3. The views vote: a visual hull carved from the GrabCut masks, tolerating the odd wrong
   view (min_fraction 0.9), seeds a second GrabCut round from its silhouettes; the table seen
   through a hole in an item (a ring), matched by a close view through the table's
   homography, is fixed as background there, since no hull carves what few views see through.
4. Final masks: each GrabCut mask, less what the tolerant hull carved and plus the thick
   pieces it missed that the hull keeps (a failed segmentation), carved again with every view
   agreeing; its silhouettes are the masks. They agree across views by construction, which is
   what the hull, dense and point-masking stages downstream need, and they do not keep the
   outward half-pixel a tolerant hull of colour segmentations has (+2 % of volume).

Modules: `items` (step 1; its clusters in `cluster`, the dish in `dish`), `grabcut` (2),
`evidence` (the plane sweeps of 2 and 3), `generate` (the rounds, 3 and 4); triangle
rasterising is `vole_mvs.mvs.raster`. Nothing here knows the workspace: the masks stage
(`vole_mvs.stages.masks`) keeps the masks.
"""

from vole_mvs.mvs.automask.generate import generate_masks
from vole_mvs.mvs.automask.settings import METHOD, AutoMaskSettings

__all__ = ["METHOD", "AutoMaskSettings", "generate_masks"]
