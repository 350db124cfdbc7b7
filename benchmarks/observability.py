"""What no camera of a capture sees: a floor under the volume error of any estimator that
closes the unseen as food.

A point of empty space is *seen* when some camera has it in its image and the segment from
that camera to it misses the food (and the dish, on a plate). Empty space no camera sees
(under a rounded rim, a mushroom's cap, an overhang) is told apart from food by no image.
The visual hull and the graph cut both fill it, since no silhouette and no ray carves it: an
estimator exact on all it sees that closes the unseen space is high by its volume. Filling it
changes no pixel, so no estimator of the images alone tells a scene from its twin with the
hidden space filled (`twin_floor_pct`). The hull's excess
is the empty space in the food's bounding box that every silhouette covers: what masks alone
cannot carve, and stereo can where it is seen.

Measured on the renderer's truth (true meshes, poses and intrinsics of each drawn scene), with
no images and no reconstruction: `python -m benchmarks.run --suite generalisation --mode
observability --set validation`.
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh

from tools.render_scene import build_world, true_intrinsics, true_poses
from tools.scene_generator import capture_spec

from .report import fmt, table

CELLS = 128
"""Grid cells along the food box's longest side."""


def _grid(mesh: trimesh.Trimesh, floor_y: float, cells: int) -> tuple[np.ndarray, float]:
    """Cell centres over the mesh's box from the floor up to its top (+y up), two cells wider
    on each side. Not higher: nothing above the food's top is hidden, and there the hull's
    roof over a flat top would count as excess that no bounding box of the food holds."""
    lo, hi = mesh.bounds
    h = float(np.max(hi - lo)) / cells
    lo = np.array([lo[0] - 2 * h, floor_y, lo[2] - 2 * h])
    hi = np.array([hi[0] + 2 * h, hi[1], hi[2] + 2 * h])
    axes = [lo[k] + h * (np.arange(int(math.ceil((hi[k] - lo[k]) / h))) + 0.5) for k in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3), h


def _in_view(points: np.ndarray, c2w: np.ndarray, k: np.ndarray, size: tuple[int, int]
             ) -> np.ndarray:
    """Which points the camera (OpenCV axes) has in its image."""
    cam = (points - c2w[:3, 3]) @ c2w[:3, :3]
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = k[0, 0] * cam[:, 0] / z + k[0, 2]
        v = k[1, 1] * cam[:, 1] / z + k[1, 2]
    return (z > 0) & (u >= 0) & (u < size[0]) & (v >= 0) & (v < size[1])


def _unit(d: np.ndarray) -> np.ndarray:
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def hidden_space(mesh: trimesh.Trimesh, poses: np.ndarray, k: np.ndarray,
                 size: tuple[int, int], floor_y: float, *, dish: trimesh.Trimesh | None = None,
                 cells: int = CELLS) -> dict:
    """Volumes (mL) on a grid over `mesh`'s box (watertight, metres, +y up) above `floor_y`: the
    food, the empty space no camera sees, and the empty space inside every camera's silhouette.
    `poses`: (n, 4, 4) camera-to-world, OpenCV axes; `k`: 3x3 intrinsics; `size`: (w, h) px.
    `dish`: a solid that is not food (a plate): it hides what is behind it, is no empty space,
    and is left out of the silhouettes, as the masks leave it out."""
    points, h = _grid(mesh, floor_y, cells)
    inside = mesh.contains(points)
    empty = ~inside if dish is None else ~inside & ~dish.contains(points)
    scene = mesh if dish is None else trimesh.util.concatenate([mesh, dish])
    n_food = len(mesh.faces)  # concatenate keeps the food's faces first
    unseen, in_hull = empty.copy(), empty.copy()
    for c2w in poses:
        centre = c2w[:3, 3]
        idx = np.flatnonzero(unseen)
        idx = idx[_in_view(points[idx], c2w, k, size)]
        if idx.size:
            # seen: the segment from the point to the camera is clear (the cameras stand
            # well outside the food, so no hit lies past one)
            p = points[idx]
            unseen[idx[~scene.ray.intersects_any(p, _unit(centre - p))]] = False
        idx = np.flatnonzero(in_hull)
        idx = idx[_in_view(points[idx], c2w, k, size)]
        if idx.size:
            # carved: the camera's ray through the point meets no food before anything else
            c = np.ascontiguousarray(np.broadcast_to(centre, (idx.size, 3)))
            tri = scene.ray.intersects_first(c, _unit(points[idx] - centre))
            in_hull[idx[(tri < 0) | (tri >= n_food)]] = False
    cell_ml = h**3 * 1e6
    return {"grid_ml": round(float(inside.sum()) * cell_ml, 3),
            "hidden_ml": round(float(unseen.sum()) * cell_ml, 3),
            "hull_excess_ml": round(float(in_hull.sum()) * cell_ml, 3),
            "cell_mm": round(h * 1000, 3)}


def lowest_elevation_deg(poses: np.ndarray, centre: np.ndarray) -> float:
    """The lowest camera's elevation above the horizontal through `centre` (+y up)."""
    d = poses[:, :3, 3] - centre
    return float(np.degrees(np.arcsin(np.min(d[:, 1] / np.linalg.norm(d, axis=1)))))


def measure(f: dict, *, cells: int = CELLS) -> dict:
    """`hidden_space` of a drawn scene (factors `f`) from its true geometry; no images."""
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        spec = capture_spec(f, Path(tmp))
        world = build_world(spec)
    poses = true_poses(spec, world)
    mesh = trimesh.util.concatenate([it.world_mesh() for it in world.items])
    # the food rests on the table, or on the dish's floor
    rec = hidden_space(mesh, poses, true_intrinsics(spec), (spec.width, spec.height),
                       float(mesh.bounds[0][1]), dish=world.plate, cells=cells)
    true_ml = sum(it.volume_ml for it in world.items)
    rec.update(true_ml=round(true_ml, 3),
               hidden_pct=round(100 * rec["hidden_ml"] / true_ml, 3),
               hull_excess_pct=round(100 * rec["hull_excess_ml"] / true_ml, 3),
               lowest_elevation_deg=round(lowest_elevation_deg(poses, world.centre), 1),
               seconds=round(time.perf_counter() - t0, 1))
    return rec


def twin_floor_pct(hidden_pct: float) -> float:
    """The least worst-case error (%) of any estimator that sees only the images, on a scene
    and its twin: the same food with its hidden space filled, which no camera tells apart.
    With h = hidden / V, the volumes are V and V (1 + h); an estimate between them is off by
    at least h / (2 + h) on one."""
    h = hidden_pct / 100
    return 100 * h / (2 + h)


def section_lines(recs: list[dict], bar_pct: float = 1.5, worst_pct: float = 4.0
                  ) -> list[str]:
    """The floor by family and per scene, against the exact-mask bars."""
    hid = np.array([r["hidden_pct"] for r in recs])
    twin = np.array([twin_floor_pct(h) for h in hid])
    fams = sorted({r["factors"]["family"] for r in recs})
    by_family = [[fam, len(sel), fmt(np.mean(sel), 2), fmt(np.max(sel), 2)]
                 for fam in fams
                 for sel in [[r["hidden_pct"] for r in recs if r["factors"]["family"] == fam]]]
    over = [r["scene"] for r in recs if r["hidden_pct"] > worst_pct]
    over_twin = [r["scene"] for r, t in zip(recs, twin, strict=True) if t > worst_pct]
    return [
        "Hidden = empty space above the table (or the dish's floor) that no camera sees "
        "(every segment from a camera that has it in view meets the food or the dish), in % "
        "of the true volume. The hull and the graph cut both fill it: an estimator that is "
        "exact on all it sees and closes the unseen as food is high by this much. Twin floor = "
        "hidden / (2 + hidden): filling the hidden space changes no pixel, so the scene and "
        "its filled twin give one estimate, and any estimator of the images alone is off by "
        "at least this much on one of the two. Hull excess = empty space in the food's "
        "bounding box inside every silhouette, in %: what exact masks alone leave there. "
        "Truth geometry only (the renderer's meshes, poses and intrinsics), no images.", "",
        f"- Exact on all it sees, closing the unseen as food: MAPE "
        f"{fmt(float(hid.mean()), 2)} % (the exact-mask bar is ≤ {bar_pct} %); "
        f"{len(over)} of {len(recs)} scenes above "
        f"{worst_pct} % (the bar's worst scene){': ' + ', '.join(over) if over else ''}.",
        f"- Any estimator of the images alone, on the worse of each scene and its twin: MAPE "
        f"at least {fmt(float(twin.mean()), 2)} %; {len(over_twin)} scenes above {worst_pct} "
        f"% as themselves or as their twin{': ' + ', '.join(over_twin) if over_twin else ''}.",
        "",
        table(["family", "scenes", "hidden mean %", "hidden max %"], by_family), "",
        "<details><summary>Per scene</summary>", "",
        table(["scene", "true mL", "lowest camera °", "hidden %", "twin floor %",
               "hull excess %", "cell mm"],
              [[r["scene"], r["true_ml"], r["lowest_elevation_deg"], fmt(r["hidden_pct"], 2),
                fmt(t, 2), fmt(r["hull_excess_pct"], 2), r["cell_mm"]]
               for r, t in zip(recs, twin, strict=True)]),
        "", "</details>"]


def elevation_sweep(scenes: list[tuple[str, int]], elevations: list[float]) -> str:
    """Hidden % of drawn scenes with the orbit's mean elevation set to each of `elevations`
    (all else as drawn): a markdown table, a row per scene."""
    from tools.scene_generator import _capped, draw_factors, scene_name

    rows = []
    for set_name, index in scenes:
        f = _capped(draw_factors(set_name, index), 60, (640, 480))
        cells = [measure({**f, "elevation_deg": e}) for e in elevations]
        rows.append([scene_name(f), fmt(f["elevation_swing_deg"], 1)]
                    + [f"{fmt(c['hidden_pct'], 2)} ({c['lowest_elevation_deg']}°)"
                       for c in cells])
    return table(["scene", "swing ±°"] + [f"orbit at {e:g}°: hidden % (lowest camera)"
                                           for e in elevations], rows)


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m benchmarks.observability",
                                 description="Hidden space of drawn scenes against the orbit's "
                                 "elevation (the suite itself: --suite generalisation --mode "
                                 "observability).")
    ap.add_argument("--scenes", default="validation:5,validation:9,validation:4,tuning:17",
                    help="SET:INDEX,... (default %(default)s)")
    ap.add_argument("--elevations", default="15,25,35,45,55", help="degrees (default %(default)s)")
    a = ap.parse_args(argv)
    scenes = [(s.split(":")[0], int(s.split(":")[1])) for s in a.scenes.split(",")]
    print(elevation_sweep(scenes, [float(e) for e in a.elevations.split(",")]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
