"""Error statistics and the Chamfer distance between a reconstructed and a true mesh."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np


def _clean(values: Iterable[float | None]) -> np.ndarray:
    return np.array([v for v in values if v is not None and np.isfinite(v)], float)


def mape(errors_pct: Iterable[float | None]) -> float | None:
    """Mean absolute percentage error of signed per-item errors (in %)."""
    e = _clean(errors_pct)
    return float(np.mean(np.abs(e))) if e.size else None


def error_pct(estimate: float | None, truth: float) -> float | None:
    return None if estimate is None else 100.0 * (estimate - truth) / truth


def accuracy(error: float | None) -> float | None:
    """The VolE paper's accuracy: 100 − |error %|."""
    return None if error is None else 100.0 - abs(error)


def mean_std(values: Iterable[float | None]) -> tuple[float | None, float | None]:
    """Mean and sample std (ddof 1; 0 for one value) of the finite values."""
    v = _clean(values)
    if not v.size:
        return None, None
    return float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else 0.0


def spread_pct(values: Iterable[float | None]) -> float | None:
    """(max − min) / mean in %: how far repeated runs of one scene disagree."""
    v = _clean(values)
    return float(100 * np.ptp(v) / v.mean()) if v.size > 1 else None


def per_item_errors(report: dict, gt_items: list[dict]) -> list[float | None]:
    """Signed error % of each item of a report against the scene's items (matched by label)."""
    est = {int(it["label"]): it["volume_ml"] for it in report.get("items", [])}
    return [error_pct(est.get(int(g["label"])), g["gt_volume_ml"]) for g in gt_items]


def _load(path: Path):
    import trimesh

    m = trimesh.load(path, force="mesh", process=False)
    if len(m.faces) == 0:
        raise ValueError(f"{path} has no faces")
    return m


def _directed(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    from scipy.spatial import cKDTree

    return (float(cKDTree(b).query(a, workers=1)[0].mean()) * 1000,
            float(cKDTree(a).query(b, workers=1)[0].mean()) * 1000)


def chamfer_mm(mesh_path: Path, gt_path: Path, n: int = 20000, seed: int = 0) -> dict:
    """Chamfer distance (mm) by n surface samples per mesh, nearest neighbours both ways.

    Both meshes in metres. `mean_mm` is the mean of the two directed means in the world the
    mesh is in: the AR world, which the renderer's AR drift shifts by a few mm from the true
    one, so it holds the metric registration error as well as the shape error.
    `icp_mean_mm` is the same after a rigid ICP of the reconstruction onto the truth: the
    shape error alone (`icp_shift_mm` is how far ICP moved it). `rec_to_gt_mm` measures
    surface where there is none (accuracy), `gt_to_rec_mm` surface that is missing
    (completeness).
    """
    import trimesh

    rec, gt = _load(mesh_path), _load(gt_path)
    a, _ = trimesh.sample.sample_surface(rec, n, seed=seed)
    b, _ = trimesh.sample.sample_surface(gt, n, seed=seed + 1)
    ab, ba = _directed(a, b)
    m, moved, _ = trimesh.registration.icp(a, b, max_iterations=40, reflection=False,
                                           scale=False)
    iab, iba = _directed(moved, b)
    return {"mean_mm": (ab + ba) / 2, "rec_to_gt_mm": ab, "gt_to_rec_mm": ba,
            "icp_mean_mm": (iab + iba) / 2, "icp_rec_to_gt_mm": iab, "icp_gt_to_rec_mm": iba,
            "icp_shift_mm": float(np.linalg.norm(m[:3, 3] + m[:3, :3] @ a.mean(0) - a.mean(0)))
            * 1000, "samples": n}


def chamfer_or_error(mesh: Path, truth: Path, **kw) -> dict:
    """chamfer_mm, or {"error": ...} when a run left no readable mesh (a table row, not a
    crash of the whole benchmark)."""
    try:
        return chamfer_mm(mesh, truth, **kw)
    except (OSError, ValueError) as e:
        return {"error": str(e)}
