"""Stage dense: point-cloud masking, the support plane, the visual hull and dense points.

The sparse points are voted food or table by the masks; the table's plane bounds the visual
hull of each item, whose box bounds the plane sweep of the dense matcher; the dense points
are voted again and the plane refitted on every table point. Output folder
``dense-<size>px-<hash>/``: ``dense.ply`` (all dense points, float32), ``labels.npz`` (the
mask vote of the sparse and dense points), ``hull_<k>.npz`` / ``hull_<k>.ply`` per item,
and ``done.json`` (plane, hull figures, mask agreement, seconds).
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from ..config import ReconstructConf
from ..errors import ReconstructionError
from ..geometry import UP
from ..mvs.contact import (
    FOOD_LOW_QUANTILE,
    ContactPlane,
    contact_plane,
    same_surface,
    share_under,
)
from ..mvs.densify import DenseCloud, densify
from ..mvs.floor import SeenFloor, floor_warning, seen_floor
from ..mvs.hull import HullResult, carve_visual_hull
from ..mvs.hull_noise import noisy_hull
from ..mvs.point_labels import mask_labels
from ..mvs.support import Plane, fit_support_plane
from ..report_checks import mask_agreement
from ..workspace import Workspace, settings_tag
from .masks import MasksResult
from .scale import ScaleResult


@dataclass(frozen=True)
class DenseResult:
    """Dense points with their mask vote, the support plane and each item's visual hull."""

    folder: Path
    cloud: DenseCloud
    labels: np.ndarray
    """Mask vote of each dense point (0 table / background, k item k)."""
    plane: Plane
    """The surface the food stands on (fitted on the table points near it; a plate's floor
    when the food is on one)."""
    hulls: dict[int, HullResult]
    """Visual hull of each item, carved down to the plane."""
    info: dict
    """done.json: points, plane, hull figures, mask agreement, seconds per step."""

    @property
    def object_cloud(self) -> DenseCloud:
        return self.cloud.subset(self.labels > 0)


def _near_food(points: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    d = points - centre
    horiz = d - np.outer(d @ UP, UP)
    return np.linalg.norm(horiz, axis=1) < radius


def support_plane(table_pts: np.ndarray, food_pts: np.ndarray, cams: np.ndarray) -> Plane:
    """The surface under the food: the table around it (a room is not flat everywhere: stay
    near the food), or what lies on the table under the food (a plate's floor)."""
    if len(food_pts) >= 10:
        centre = np.median(food_pts, axis=0)
        extent = np.percentile(np.linalg.norm(food_pts - centre, axis=1), 95)
        radius = max(3.0 * extent, 0.08)
    else:
        centre, radius = table_pts.mean(0) if len(table_pts) else cams.mean(0), 0.3
    near = table_pts[_near_food(table_pts, centre, radius)]
    if len(near) < 50:
        near = table_pts
    try:
        table = fit_support_plane(near, up=UP, cameras=cams)
        under = share_under(table, food_pts) if len(food_pts) >= 10 else 0.0
        if under > FOOD_LOW_QUANTILE:
            # the food stands on its support: a plane with the food's body under it is
            # one through the food (its outline's points, voted non-food), not a table
            raise ReconstructionError(f"the best plane among the non-food points runs "
                                      f"through the food ({under:.0%} of its points under it)")
    except ReconstructionError as e:
        if len(food_pts) < 10:
            raise
        return seen_floor(food_pts, UP, e.message)  # no table: close what is seen
    return contact_plane(near, food_pts, table, cams)


def plane_dict(p: Plane) -> dict:
    return {"normal": p.normal.tolist(), "offset": p.offset, "inliers": p.n_inliers,
            "rms_mm": None if not np.isfinite(p.rms) else round(p.rms * 1000, 3),
            "threshold": p.threshold,
            "kind": _KINDS.get(type(p), "table"),
            **({"table_rise_mm": p.table_rise_mm} if isinstance(p, ContactPlane) else {})}


_KINDS = {SeenFloor: "seen floor", ContactPlane: "on the table"}
"""Report names of the planes other than the table itself."""


def plane_from_dict(p: dict) -> Plane:
    """The plane `plane_dict` described, of the same kind."""
    args = (np.array(p["normal"]), p["offset"], p["inliers"],
            np.nan if p["rms_mm"] is None else p["rms_mm"] / 1000, p["threshold"])
    kind = p.get("kind")
    if kind == "seen floor":
        return SeenFloor(*args)
    if kind == "on the table":
        return ContactPlane(*args, table_rise_mm=p["table_rise_mm"])
    return Plane(*args)


def _pad_bounds(lo, hi, pad: float = 0.12):
    ext = hi - lo
    return lo - pad * ext - 0.005, hi + pad * ext + 0.005


def folder_name(masks: MasksResult, conf: ReconstructConf) -> str:
    key = {"masks": masks.folder.name, "dense": conf.dense, "hull": conf.hull,
           "vote": conf.masks}
    return f"{conf.view_size}px-{settings_tag(key)}"


def main(masks: MasksResult, scale: ScaleResult, ws: Workspace, conf: ReconstructConf, *,
         progress=None) -> DenseResult:
    """Dense points, plane and hulls of the masked views (reused when done)."""
    out = ws.stage_dir("dense", folder_name(masks, conf))
    if ws.is_done(out):
        return load(out, ws)
    seconds: dict[str, float] = {}
    views, model, vote = masks.views, scale.model, conf.masks
    cams = np.stack([v.center for v in views])
    with _timed(seconds, "masking"):
        sl = mask_labels(model.points, views, rule=vote.rule, min_fraction=vote.min_fraction)
        plane = support_plane(model.points[sl == 0], model.points[sl > 0], cams)
        hull_plane = plane
    with _timed(seconds, "hull"):
        # a floor from the sparse points would cut off a bottom the dense points must see
        hulls = _hulls(masks, None if isinstance(plane, SeenFloor) else plane, conf)
    lo = np.min([h.mesh.bounds[0] for h in hulls.values()], axis=0)
    hi = np.max([h.mesh.bounds[1] for h in hulls.values()], axis=0)
    tmp = ws.begin(out)
    with _timed(seconds, "densify"):
        made = densify(views, bounds=_pad_bounds(lo, hi), settings=conf.dense,
                       progress=progress)
        made.save_ply(tmp / "dense.ply")
        # float32 on disk: a fresh run goes on with the very points a resumed run loads
        cloud = DenseCloud.load_ply(tmp / "dense.ply")
        cloud.stats = made.stats
    with _timed(seconds, "masking"):
        dl = mask_labels(cloud.points, views, rule=vote.rule, min_fraction=vote.min_fraction)
        food = cloud.points[dl > 0]
        if len(food) >= 10:
            plane = support_plane(np.vstack([cloud.points[dl == 0], model.points[sl == 0]]),
                                  food, cams)
    if isinstance(plane, SeenFloor) or (len(food) >= 10 and not same_surface(
            plane, hull_plane, np.median(food, axis=0))):
        # no table, or the dense points found the food on another surface than the sparse
        # ones did (a dish): the hulls close on what the dense points found
        with _timed(seconds, "hull"):
            hulls = _hulls(masks, plane, conf)
    info = {"stage": "dense", "points": len(cloud), "stats": cloud.stats,
            "warnings": [floor_warning(plane)] if isinstance(plane, SeenFloor) else [],
            "plane": plane_dict(plane), "seconds": seconds,
            "hulls": {str(k): _hull_info(h) for k, h in hulls.items()},
            "mask_agreement": mask_agreement(model.points, sl,
                                             [h.mesh.bounds for h in hulls.values()], plane)}
    np.savez(tmp / "labels.npz", dense=dl, sparse=sl)
    for k, h in hulls.items():
        np.savez(tmp / f"hull_{k}.npz", vertices=h.mesh.vertices, faces=h.mesh.faces)
        h.mesh.export(tmp / f"hull_{k}.ply")
    ws.commit(tmp, out, info)
    return DenseResult(out, cloud, dl, plane, hulls, info)


def _hulls(masks: MasksResult, plane: Plane | None, conf: ReconstructConf
           ) -> dict[int, HullResult]:
    carve = noisy_hull if conf.hull.edge_noise_px is None else carve_visual_hull
    return {k: carve(masks.views, label=k, plane=plane, settings=conf.hull)
            for k in range(1, masks.n_items + 1)}


def _hull_info(h: HullResult) -> dict:
    return {"volume_ml": h.volume_ml, "voxel_size_m": h.voxel_size_m,
            "bounds": [np.asarray(b).tolist() for b in h.bounds],
            "grid_shape": list(h.grid_shape), "stats": h.stats}


def load(folder: Path, ws: Workspace) -> DenseResult:
    """A finished dense stage, as `main` returned it."""
    info = ws.read_done(folder)
    cloud = DenseCloud.load_ply(folder / "dense.ply")
    labels = np.load(folder / "labels.npz")["dense"]
    plane = plane_from_dict(info["plane"])
    hulls = {}
    for key, h in info["hulls"].items():
        arrays = np.load(folder / f"hull_{key}.npz")
        mesh = trimesh.Trimesh(arrays["vertices"], arrays["faces"], process=False)
        hulls[int(key)] = HullResult(mesh, h["volume_ml"], h["voxel_size_m"],
                                     tuple(np.array(b) for b in h["bounds"]),
                                     tuple(h["grid_shape"]), h["stats"])
    return DenseResult(folder, cloud, labels, plane, hulls, info)


@contextmanager
def _timed(seconds: dict[str, float], name: str):
    """Adds the seconds of the block to seconds[name] (a step may run more than once)."""
    t0 = time.perf_counter()
    yield
    seconds[name] = round(seconds.get(name, 0.0) + time.perf_counter() - t0, 2)
