"""The schema of report.json, versioned: pydantic models, and the JSON Schema made from them.

Units: volumes in millilitres (cm³), lengths in millimetres where a field says ``_mm``,
seconds where it says ``seconds``. The meshes and points a run writes are in metres, in the
capture's world frame (+y up). ``python -m vole_mvs.report_schema`` prints the JSON Schema
checked in as docs/report.schema.json.
"""

from __future__ import annotations

import json
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

SCHEMA_VERSION = "1.0"


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Item(_Model):
    """One food item (mask label)."""

    label: int = Field(description="mask label of the item (1..n)")
    volume_ml: float = Field(description="volume of the item's closed mesh, mL")
    method: str = Field(description="graphcut | hull | fused | openmvs | openmvs+hull")
    watertight: bool = Field(description="the mesh the volume was taken from is closed")
    repaired: list[str] = Field(description="repairs that closed or cleaned the mesh")
    points: int = Field(description="dense points given to the mesher")
    faces: int = Field(description="faces of the item's mesh")
    volume_ml_ci: list[float] | None = Field(None, description="90 % interval of volume_ml")
    uncertainty: dict[str, Any] | None = Field(
        None, description="the interval's parts (scale, methods, plane, masks), sd in mL")
    food: str | None = Field(None, description="--food / labels.json name of the item")
    density_g_ml: float | None = None
    kcal_per_100g: float | None = None
    density_source: str | None = None
    energy_source: str | None = None
    mass_g: float | None = Field(None, description="volume × density, grams")
    energy_kcal: float | None = Field(None, description="mass × kcal per 100 g / 100")
    mass_g_ci: list[float] | None = None
    energy_kcal_ci: list[float] | None = None


class Camera(_Model):
    """A registered frame's camera in the metric world (the run's sparse/ and transforms.json
    hold the full poses)."""

    name: str = Field(description="the frame's image name as COLMAP knows it")
    center_m: list[float] = Field(description="camera centre (x, y, z), metres, +y up")


class Report(_Model):
    """Everything one run found, with what it was run on and how long it took."""

    schema_version: str = Field(SCHEMA_VERSION, description="version of this schema")
    scene: str = Field(description="the capture folder, resolved")
    scene_name: str = Field(description="scene.json's name, else the folder's")
    format: str = Field(description="capture layout the scene was read as")
    workspace: str = Field(description="the output folder (--out), resolved")
    preset: str
    volume_ml: float = Field(description="sum of the items' volumes, mL")
    items: list[Item]
    watertight: bool = Field(description="every item's mesh is closed")
    method: str = Field(description="the items' method, or mixed")
    gt_volume_ml: float | None = Field(description="scene.json's true volume, if any")
    error_pct: float | None = Field(description="100 (volume - truth) / truth")
    scale_source: str = Field(description="ar | checkerboard | factor")
    scale_rms_mm: float | None = Field(
        description="RMS distance of the scaled SfM camera centres from the AR ones, mm")
    scale: dict[str, Any] = Field(description="the scale fit's figures (source-specific)")
    images_total: int = Field(description="frames given to COLMAP after frame selection")
    images_registered: int
    points_sparse: int
    points_dense: int
    points_object: int = Field(description="dense points voted food by the masks")
    mesh_faces: int
    mask_source: str = Field(description="given | generated")
    mask_info: dict[str, Any] = Field(description="how generated masks were made")
    frames: dict[str, Any] = Field(description="frame selection: kept, dropped and why")
    sfm: dict[str, Any] = Field(description="keypoints, matched and verified pairs, seconds, "
                                "the sfm folder whose matches were mapped again "
                                "(matches_from), the ladder's rungs")
    support_plane: dict[str, Any] | None = Field(
        description="the surface the food stands on: normal, offset (m), inliers, rms_mm")
    refine_log: dict[str, Any] = Field(description="per item: mesh refinement steps")
    alternatives: dict[str, Any] = Field(
        description="per item: volumes of the other methods (hull, graph cut, fused), mL")
    mask_agreement: dict[str, Any] = Field(
        description="sparse points in the food's region and the share the masks kept")
    volume_ml_ci: list[float] | None = Field(None, description="90 % interval of volume_ml")
    uncertainty: dict[str, Any] | None = Field(
        None, description="how the interval was made: level, sd, half width, scale's SE")
    mask_check: list[dict[str, Any]] | None = Field(
        None, description="per checked frame: IoU of each item's mask and mesh outline")
    mass_g: float | None = Field(None, description="sum of the items' masses, grams")
    energy_kcal: float | None = Field(None, description="sum of the items' energy, kcal")
    mass_g_ci: list[float] | None = None
    energy_kcal_ci: list[float] | None = None
    cameras: list[Camera] = Field(description="registered cameras, metric world")
    stages: dict[str, str] = Field(description="the workspace folder of each stage")
    settings: dict[str, Any] = Field(description="every setting of the run")
    versions: dict[str, str | None] = Field(description="package and colmap versions")
    warnings: list[str] = Field(description="reasons to doubt the result")
    seconds: dict[str, float] = Field(default_factory=dict,
                                      description="wall seconds per stage and total")


def validate(report: dict) -> Report:
    """The report as the model; pydantic's ValidationError names every field that is off."""
    return Report.model_validate(report)


def json_schema() -> dict:
    return Report.model_json_schema()


if __name__ == "__main__":
    print(json.dumps(json_schema(), indent=2))
