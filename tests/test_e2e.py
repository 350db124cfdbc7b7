"""Capture to volume with the real colmap on a small rendered scene (transforms.json layout).

Tolerances: camera centres within 1 cm RMS of the truth and scale within 0.5 % (issue 2);
volume within 5 % of the ground truth (issue 3). The capture is rendered with a fixed seed.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tools.gt_compare import camera_errors
from tools.render_scene import CaptureSpec, render_capture
from vole_mvs.colmap.model import read_model
from vole_mvs.config import build_conf
from vole_mvs.pipeline import run
from vole_mvs.stages.scale import load_metric_model

SPEC = CaptureSpec(shapes=("loaf",), frames=28, width=480, height=360, seed=11)


@pytest.fixture(scope="module")
def e2e(tmp_path_factory):
    base = tmp_path_factory.mktemp("e2e")
    scene = render_capture(SPEC, base)
    out = base / "out"
    report = run(scene, out, build_conf("default"), quiet=True)
    return scene, out, report


def _stage(out: Path, name: str) -> Path:
    dirs = [d for d in out.glob(f"{name}-*") if d.is_dir() and not d.name.endswith(".partial")]
    assert len(dirs) == 1, dirs
    return dirs[0]


def test_all_frames_registered_and_metric(e2e):
    scene, out, report = e2e
    assert report["images_total"] == SPEC.frames
    assert report["images_registered"] == SPEC.frames
    model, _ = load_metric_model(_stage(out, "sfm"), _stage(out, "scale"))
    err = camera_errors(model, scene.parent / "gt")
    assert err["center_rms_mm"] < 10.0, err
    assert abs(err["scale_error_pct"]) < 0.5, err
    assert report["scale_source"] == "ar"
    assert 0 < report["scale_rms_mm"] < 10


def test_refined_focal_length_close_to_truth(e2e):
    scene, out, _ = e2e
    gt = json.loads((scene.parent / "gt" / "gt.json").read_text())
    cam = next(iter(read_model(_stage(out, "sfm") / "model").cameras.values()))
    # the AR focal length is ~1 % off; bundle adjustment must pull it back
    assert cam.params[0] == pytest.approx(gt["intrinsics"]["fx"], rel=0.004)


def test_volume_within_5_percent(e2e):
    _, out, report = e2e
    gt = report["gt_volume_ml"]
    assert report["volume_ml"] == pytest.approx(gt, rel=0.05), report["alternatives"]
    assert report["watertight"] is True
    item = report["items"][0]
    assert item["method"] == "fused"
    alternatives = report["alternatives"][str(item["label"])]
    assert item["volume_ml"] == alternatives["fused_ml"]
    assert alternatives["fusion"]["voxel_mm"] > 0
    assert report["mesh_faces"] > 1000 and report["points_object"] > 1000
    for f in ("report.json", "mesh.ply", "object_points.ply", "preview.png"):
        assert (out / f).stat().st_size > 0, f
    dense = json.loads((_stage(out, "dense") / "done.json").read_text())
    assert dense["stats"]["points"] == dense["points"] and dense["stats"]["depth_s"] > 0
    logs = {p.name for p in (out / "logs").iterdir()}
    assert {"feature_extractor.log", "matcher.log", "mapper.log"} <= logs
    assert (out / "logs" / "mapper.log").read_text().startswith("$ ")


def test_rerun_reuses_every_stage(e2e):
    scene, out, report = e2e
    again = run(scene, out, build_conf("default"), quiet=True)
    assert again["volume_ml"] == report["volume_ml"]
    assert again["seconds"]["total"] < report["seconds"]["total"] / 3
