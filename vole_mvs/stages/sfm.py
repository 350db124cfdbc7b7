"""Stage sfm: COLMAP sparse model of the selected frames (database → SIFT → matching → mapper).

Output folder ``sfm-<preset>-n<features>-<hash>/``: ``database.db``, ``model/`` (COLMAP
binary model in SfM units) and ``done.json``.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from ..colmap import sfm
from ..colmap.binary import colmap_info
from ..colmap.conf import SfmConf
from ..colmap.model import read_model
from ..colmap.reuse import import_model
from ..errors import ReconstructionError
from ..focal_check import focal_drift
from ..scene.model import Scene
from ..workspace import Workspace, settings_tag

MIN_REGISTERED = 6
"""Fewer registered images than this give no model worth scaling."""


@dataclass(frozen=True)
class SfmResult:
    """The sparse model of one capture, in SfM units."""

    folder: Path
    """The stage folder (holds ``model/`` and ``done.json``)."""
    names: list[str]
    """COLMAP image name of each frame of the scene, in frame order."""
    info: dict
    """done.json: images total / registered, sparse points, keypoints, pairs, seconds."""

    @property
    def model_path(self) -> Path:
        return self.folder / "model"


def _inputs_key(scene: Scene) -> dict:
    return {"images": [str(f.image_path) for f in scene.frames],
            "intrinsics": [None if f.intrinsics is None else
                           [f.intrinsics.fx, f.intrinsics.fy, f.intrinsics.cx, f.intrinsics.cy,
                            *f.intrinsics.dist] for f in scene.frames],
            "centers": [[round(float(v), 6) for v in f.center] for f in scene.frames]
            if scene.has_ar else None}


def folder_name(preset: str, conf: SfmConf, scene: Scene) -> str:
    key = settings_tag({"conf": conf, "inputs": _inputs_key(scene)})
    return f"{preset}-n{conf.max_num_features}-{key}"


class _Steps:
    """Times each colmap step and names it on the progress display."""

    def __init__(self, progress):
        self.progress = progress
        self.seconds: dict[str, float] = {}

    def __call__(self, name: str, fn):
        if self.progress:
            self.progress(name)
        t0 = time.perf_counter()
        r = fn()
        self.seconds[name] = round(time.perf_counter() - t0, 2)
        return r


def main(scene: Scene, ws: Workspace, conf: SfmConf, *, preset: str = "default",
         progress=None, matches_from: Path | None = None) -> SfmResult:
    """Run (or reuse) the sparse reconstruction of `scene`'s frames.

    ``matches_from``: a finished sfm stage folder whose database (features and verified
    matches) is mapped again instead of extracting and matching anew; for settings that
    differ from that folder's in the mapping only (a focal length held, a fuller bundle
    adjustment)."""
    images = sfm.image_set(scene)
    if scene.sparse_model is not None:  # the capture brings its model: nothing is run
        out = import_model(scene, ws, preset=preset, min_registered=MIN_REGISTERED)
        return SfmResult(out, images.names, ws.read_done(out))
    out = ws.stage_dir("sfm", folder_name(preset, conf, scene))
    if not ws.is_done(out):
        _reconstruct(scene, images, ws, conf, preset, out, progress, matches_from)
    return SfmResult(out, images.names, ws.read_done(out))


def _reconstruct(scene: Scene, images, ws: Workspace, conf: SfmConf, preset: str, out: Path,
                 progress, matches_from: Path | None) -> None:
    tmp = ws.begin(out)
    db = tmp / "database.db"
    step = _Steps(progress)
    if matches_from is not None:
        step("database", lambda: shutil.copyfile(matches_from / "database.db", db))
    else:
        step("database", lambda: sfm.prepare_database(scene, images, db))
        step("extract", lambda: sfm.extract_features(db, images, conf,
                                                     ws.new_log("feature_extractor")))
        if progress:
            progress("match")
        step.seconds.update(sfm.match_features(db, images, scene, conf, tmp,
                                               ws.new_log("matcher")))
    stats = sfm.check_features(db, len(images.names))
    model = step("map", lambda: sfm.map_model(db, images, conf, tmp / "sparse",
                                              ws.new_log("mapper")))
    model.rename(tmp / "model")
    # a model whose given focal length drifted is mapped again with it held (focal_check):
    # polishing this one would be thrown away
    drift = (focal_drift(read_model(tmp / "model"), scene, images.names)
             if conf.refine_focal and scene.has_intrinsics else None)
    if conf.fast_ba and conf.final_ba_tolerance is not None and drift is None:
        step("polish", lambda: sfm.polish_model(tmp / "model", conf,
                                                ws.new_log("bundle_adjuster")))
    sm = read_model(tmp / "model")
    n_reg = len(sm.images)
    if n_reg < MIN_REGISTERED:
        raise ReconstructionError(
            f"COLMAP registered only {n_reg} of {len(images.names)} images", path=tmp / "model",
            fix="capture a slower orbit with more overlap and texture around the food")
    info = {"stage": "sfm", "preset": preset, "conf": conf, "image_root": str(images.root),
            "matches_from": None if matches_from is None else matches_from.name,
            "images_total": len(images.names), "images_registered": n_reg,
            "focal_drift": drift,
            "points_sparse": int(len(sm.points)), "seconds": step.seconds,
            "colmap": colmap_info().version, **stats}
    ws.commit(tmp, out, info)
