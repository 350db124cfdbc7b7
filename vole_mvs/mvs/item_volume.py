"""One food item's closed mesh and volume: graph cut, visual hull, or the two fused.

`item_volume` runs the methods the settings ask for, keeps every alternative's volume for
diagnosis, and chooses one (`choose`); a mesh refinement that opens the surface is undone.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np
import trimesh

from ..errors import ReconstructionError
from ..volume import VolumeResult, mesh_volume
from .densify import DenseCloud
from .hull import HullResult
from .hull_fusion import SeenPoints, fuse
from .meshing import MeshStats, graphcut_mesh
from .openmvs import OpenMVSMesh
from .refine import refine_mesh
from .settings import MeshSettings, RefineSettings, VolumeSettings
from .support import Plane
from .views import View

MIN_POINTS = 200
"""Fewer food points than this make no graph-cut mesh."""


@dataclass(frozen=True)
class ItemEvidence:
    """What one item's mesh is made from."""

    label: int
    food: DenseCloud
    """The item's dense points (thinned for the mesher)."""
    ring: DenseCloud
    """Table points around it (the mesher's support)."""
    hull: HullResult
    views: list[View]
    plane: Plane
    cloud: DenseCloud
    """Every dense point: the free-space evidence of the fusion."""


def thin_cloud(cloud: DenseCloud, area_m2: float, max_points: int) -> DenseCloud:
    """At most ~max_points, one per voxel (the most confident), keeping the cover even."""
    if len(cloud) <= max_points:
        return cloud
    voxel = float(np.sqrt(area_m2 / max_points))
    keys = np.floor(cloud.points / voxel).astype(np.int64)
    order = np.lexsort((-cloud.confidence, keys[:, 2], keys[:, 1], keys[:, 0]))
    k = keys[order]
    first = np.ones(len(k), bool)
    first[1:] = np.any(k[1:] != k[:-1], axis=1)
    keep = np.zeros(len(cloud), bool)
    keep[order[first]] = True
    return cloud.subset(keep)


def item_volume(ev: ItemEvidence, s: VolumeSettings, warnings: list[str],
                external: OpenMVSMesh | None = None) -> dict:
    """The item's chosen mesh and volume, with the alternatives and the refinement log.

    `external` is a mesh made elsewhere (the OpenMVS chain, closed on the plane) that takes
    the graph cut's place.
    """
    k = ev.label
    alternatives: dict = {"hull_ml": round(ev.hull.volume_ml, 3)}
    gc, refine_log = _graphcut(ev, s, warnings, alternatives, external)
    fused = None
    if gc is not None and s.method in ("fused", "auto"):
        # the cut's voxels outside the hull stay near the points its mesher was made from:
        # an external mesh's own, not our dense points, which it never saw (near the table
        # those would keep the walls close_on_plane drops down the undercut)
        support = external.points if external is not None else ev.food.points
        fused, refine_log = _fused(ev, gc, s, warnings, alternatives, support)
        if fused is None:
            gc, refine_log = refined(gc.mesh, s.refine, warnings,
                                     f"item {k}: the refined graph-cut mesh")
    method, res = choose(s.method, gc, fused, ev.hull, alternatives, warnings, k)
    if external is not None and method in ("graphcut", "fused"):
        method = "openmvs" if method == "graphcut" else "openmvs+hull"
    if method == "hull":
        res = mesh_volume(ev.hull.mesh)
    return {"label": k, "volume_ml": round(res.volume_ml, 3), "method": method,
            "watertight": bool(res.watertight), "repaired": res.repaired,
            "points": len(ev.food), "faces": int(len(res.mesh.faces)), "mesh": res.mesh,
            "alternatives": alternatives, "refine_log": refine_log}


def _graphcut(ev: ItemEvidence, s: VolumeSettings, warnings: list[str], alternatives: dict,
              external) -> tuple[VolumeResult | None, list]:
    """The graph-cut mesh (refined when it is the method), or None when it is not used."""
    k, pts = ev.label, ev.food
    if len(pts) < MIN_POINTS or s.method not in ("graphcut", "fused", "auto"):
        if s.method in ("graphcut", "fused"):
            raise ReconstructionError(f"item {k}: only {len(pts)} dense points on the food",
                                      fix="use --method hull, or capture with more "
                                          "texture/light")
        return None, []
    t0 = time.perf_counter()
    stats = MeshStats()
    try:
        raw = external.mesh if external is not None else cut_mesh(ev, s.mesh, stats)
        refine_log: list = []
        if s.method == "graphcut":
            gc, refine_log = refined(raw, s.refine, warnings,
                                     f"item {k}: the refined graph-cut mesh")
        else:
            gc = mesh_volume(raw)  # refined once, after fusing
    except ReconstructionError as e:
        if s.method == "graphcut":
            raise
        warnings.append(f"item {k}: graph-cut mesh failed ({e.message}); using the hull")
        return None, []
    mesher = "graphcut" if external is None else "openmvs"
    alternatives[f"{mesher}_ml"] = round(gc.volume_ml, 3)
    alternatives[f"{mesher}_raw_ml"] = round(abs(raw.volume) * 1e6, 3)
    # an external mesh was made before this call: its chain's seconds count too
    before = external.stats["seconds"].get("total", 0.0) if external is not None else 0.0
    alternatives[f"{mesher}_seconds"] = round(before + time.perf_counter() - t0, 2)
    # OpenMVS keeps its own record: the built-in graph cut's stats exist only when it ran
    alternatives[f"{mesher}_stats"] = external.stats if external is not None else {
        name: ({step: round(t, 2) for step, t in v.items()} if name == "seconds" else v)
        for name, v in asdict(stats).items()}
    return gc, refine_log


def cut_mesh(ev: ItemEvidence, settings: MeshSettings, stats: MeshStats | None = None
             ) -> trimesh.Trimesh:
    """The item's closed graph-cut mesh from its dense points, with the table around it."""
    pts, ring = ev.food, ev.ring
    return graphcut_mesh(pts.points, (pts.vis_offsets, pts.vis_indices), ev.views,
                         plane=ev.plane, settings=settings, stats=stats,
                         support=(ring.points, (ring.vis_offsets, ring.vis_indices)))


def refined(raw: trimesh.Trimesh, settings: RefineSettings, warnings: list[str], what: str
            ) -> tuple[VolumeResult, list]:
    """The refined mesh's volume, or the unrefined one's when refinement opened it."""
    mesh, log = refine_mesh(raw, settings)
    try:
        return mesh_volume(mesh), log
    except ReconstructionError as e:
        # A refinement step (hole closing, simplification) can leave a non-manifold edge in
        # an otherwise closed surface; the input was closed.
        warnings.append(f"{what} was not closed ({e.message}); used it unrefined")
        return mesh_volume(raw), []


def _fused(ev: ItemEvidence, gc: VolumeResult, s: VolumeSettings, warnings: list[str],
           alternatives: dict, support: np.ndarray) -> tuple[VolumeResult | None, list]:
    k, cloud = ev.label, ev.cloud
    t0 = time.perf_counter()
    try:
        seen = SeenPoints(cloud.points, cloud.normals, cloud.vis_offsets, cloud.vis_indices)
        fr = fuse(gc.mesh, ev.hull.mesh, ev.views, ev.plane, support, seen, s.fusion,
                  s.refine.target_faces)
        res, log = refined(fr.mesh, s.refine, warnings, f"item {k}: the refined fused mesh")
    except ReconstructionError as e:
        warnings.append(f"item {k}: fusing the graph cut with the hull failed ({e.message}); "
                        "using the graph cut alone")
        return None, []
    alternatives["fused_ml"] = round(res.volume_ml, 3)
    alternatives["fusion"] = {"added_ml": fr.added_ml, "removed_ml": fr.removed_ml,
                              **fr.stats, "seconds": round(time.perf_counter() - t0, 2)}
    return res, log


def choose(method: str, gc, fused, hull, alternatives: dict, warnings: list[str], k: int):
    """The method's mesh. `auto` is the fused mesh (the graph cut where its points are,
    the hull where the food faces the table, no cut voxel the silhouettes and the points
    both reject), the hull alone only when there is no cut. It never switches on how the
    volumes compare: neither bounds the other (the hull is loose on flat, concave and
    poorly seen items, the cut is short where texture is weak), and the fusion already
    takes from each what it sees."""
    if method == "hull" or gc is None:
        return "hull", None
    if method == "graphcut":
        return "graphcut", gc
    ratio = gc.volume_ml / max(hull.volume_ml, 1e-9)
    alternatives["graphcut_to_hull"] = round(ratio, 4)
    if method == "auto" and not 0.5 <= ratio <= 1.05:
        # worth a look (masks too tight or too loose, a leak), not a reason to drop the cut
        warnings.append(f"item {k}: the graph-cut volume is {ratio:.2f}× the visual hull's; "
                        "check the masks in report.html")
    return ("fused", fused) if fused is not None else ("graphcut", gc)
