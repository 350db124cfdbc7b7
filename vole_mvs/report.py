"""report.json, built from the stage results, and the outputs a user opens."""

from __future__ import annotations

import json
import platform
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from . import __version__
from .report_checks import doubtful_result_warnings
from .report_schema import SCHEMA_VERSION, validate
from .workspace import Workspace, json_default, write_json

if TYPE_CHECKING:
    from .config import ReconstructConf
    from .frames import SelectionReport
    from .scene.model import Scene
    from .stages.dense import DenseResult
    from .stages.masks import MasksResult
    from .stages.mesh import MeshResult
    from .stages.scale import ScaleResult
    from .stages.sfm import SfmResult


def versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    from .colmap.binary import colmap_info

    out = {"vole_mvs": __version__, "python": platform.python_version()}
    try:
        out["colmap"] = colmap_info().version
    except Exception:  # noqa: BLE001 - a report is still written when colmap is gone
        out["colmap"] = None
    for pkg in ("pycolmap", "numpy", "scipy", "opencv-python-headless", "trimesh", "pymeshlab",
                "PyMaxflow", "scikit-image"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = None
    return out


@dataclass(frozen=True)
class RunResults:
    """What the stages of one run returned, and the warnings they gave."""

    scene: Scene
    selection: SelectionReport
    conf: ReconstructConf
    sfm: SfmResult
    scale: ScaleResult
    masks: MasksResult
    dense: DenseResult
    mesh: MeshResult
    warnings: list[str]


def build_report(r: RunResults, ws: Workspace) -> dict:
    """report.json's content from the stage results (checked against its schema)."""
    scene, conf, sfm, scale, masks, dense, mesh = (r.scene, r.conf, r.sfm, r.scale, r.masks,
                                                   r.dense, r.mesh)
    gt = scene.meta.get("gt_volume_ml")
    frames = r.selection.as_dict()
    frames.pop("sharpness", None)
    info = sfm.info
    report = {
        "schema_version": SCHEMA_VERSION, "scene": str(scene.root),
        "scene_name": scene.name, "format": scene.format, "workspace": str(ws.root),
        "preset": conf.preset,
        "volume_ml": mesh.volume_ml, "items": mesh.items,
        "watertight": all(r["watertight"] for r in mesh.items), "method": mesh.method,
        "gt_volume_ml": gt,
        "error_pct": None if gt is None else round(100 * (mesh.volume_ml - gt) / gt, 3),
        "scale_source": scale.alignment["scale_source"],
        "scale_rms_mm": scale.alignment.get("scale_rms_mm"), "scale": scale.info,
        "images_total": info["images_total"], "images_registered": info["images_registered"],
        "points_sparse": info["points_sparse"], "points_dense": dense.info["points"],
        "points_object": int((dense.labels > 0).sum()),
        "mesh_faces": int(sum(len(m.faces) for m in mesh.meshes)),
        "mask_source": masks.source, "mask_info": masks.info, "frames": frames,
        "sfm": {k: info[k] for k in ("keypoints_per_image", "pairs_matched",
                                      "pairs_verified", "seconds", "matches_from", "ladder")
                if k in info},
        "support_plane": dense.info["plane"], "refine_log": mesh.refine_log,
        "alternatives": mesh.alternatives, "mask_agreement": dense.info["mask_agreement"],
        "stages": {res.folder.name.split("-")[0]: res.folder.name
                   for res in (sfm, scale, masks, dense, mesh)},
        "cameras": cameras(scale.model),
        "settings": asdict(conf), "versions": versions(),
        "warnings": [*r.warnings, *dense.info.get("warnings", []), *mesh.warnings],
    }
    report["warnings"] += doubtful_result_warnings(report)
    return report


def checked(report: dict) -> dict:
    """`report` as report.json will hold it, checked against the schema (a bug otherwise)."""
    validate(json.loads(json.dumps(report, default=json_default)))
    return report


def cameras(model) -> list[dict]:
    """Each registered frame's camera centre in the metric world (report.json's cameras)."""
    return [{"name": name, "center_m": [round(float(v), 6) for v in im.center]}
            for name, im in model.images.items()]


def write_outputs(ws: Workspace, r: RunResults) -> None:
    """frames.json, mesh.ply, object_points.ply and the metric model (sparse/, images/,
    transforms.json), written aside: the pipeline publishes them with report.json once the
    run succeeded."""
    import trimesh

    from .export import write_metric_outputs

    write_json(ws.pending(ws.root / "frames.json"), r.selection.as_dict())
    write_metric_outputs(ws, r.sfm.model_path, r.scale.alignment, Path(r.sfm.info["image_root"]))
    meshes = r.mesh.meshes
    combined = trimesh.util.concatenate(meshes) if len(meshes) > 1 else meshes[0]
    combined.export(ws.pending(ws.mesh))
    r.dense.object_cloud.save_ply(ws.pending(ws.object_points))
