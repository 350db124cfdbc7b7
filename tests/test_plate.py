"""Food on a plate, and food with no table at all (issue 12), through the real pipeline.

Tiny rendered captures (16 frames 400x300, as tests/conftest.py) reconstructed by the real
colmap. On a plate the food must be closed on the plate's floor, not on the table under the
plate; with no table (a dark room) the run closes the food at its lowest seen points and
says so in a warning instead of failing. Without masks, the automatic masks must hold the
food only, not the plate under it.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import trimesh

from tests.conftest import run_vole
from tools.gt_compare import true_centers
from tools.render_scene import CaptureSpec, render_capture
from vole_mvs.metric.sim3 import umeyama

TINY = dict(frames=16, width=400, height=300, layout="native")
VOLUME_TOLERANCE = 0.05
"""Relative volume error allowed on the tiny plate capture (the dev-size figures are in the
report of issue 12; 16 frames at 400x300 leave the food's top and sides coarser)."""
PLANE_TOLERANCE_M = 0.003
"""The closing plane within this of the plate's floor (the table is 10 mm lower)."""


def _plane_height(plane: dict, x: np.ndarray) -> float:
    """Height (world y) of the report's support plane above the point x (3,)."""
    n = np.asarray(plane["normal"], float)
    return float(-(plane["offset"] + n[0] * x[0] + n[2] * x[2]) / n[1])


def _in_true_world(plane: dict, report: dict, gt_dir) -> dict:
    """The report's plane moved from its metric world, the AR world, into the renderer's.

    The AR world sits some millimetres off the true one (the AR noise and walk), which is
    the scale stage's error, not the closing's: the similarity from the run's cameras to
    the true ones takes it out. Measured on an AMD EPYC: the plane 3.3 mm below the floor
    in the AR world, 1.5 mm in the true one (the AR-world check had passed on a Xeon)."""
    truth = true_centers(gt_dir)
    cams = [c for c in report["cameras"] if c["name"] in truth]
    sim = umeyama(np.array([c["center_m"] for c in cams]),
                  np.array([truth[c["name"]] for c in cams]))
    n = np.asarray(plane["normal"], float)
    n2 = sim.R @ n
    q = sim.apply((-plane["offset"] * n)[None])[0]
    return {**plane, "normal": n2.tolist(), "offset": float(-n2 @ q)}


@pytest.fixture(scope="module")
def plate_run(tmp_path_factory):
    base = tmp_path_factory.mktemp("plate")
    spec = CaptureSpec(shapes=("apple",), seed=21, food_texture="gravel",
                       table_texture="brick", plate=True, plate_floor_mm=10.0, **TINY)
    scene = render_capture(spec, base)
    out = base / "out"
    p = run_vole("reconstruct", scene, "--out", out, "--json")
    assert p.returncode == 0, p.stderr[-2000:]
    gt = json.loads((base / "gt" / "gt.json").read_text())
    return (json.loads(p.stdout), gt, trimesh.load(base / "gt" / gt["items"][0]["mesh"]),
            base / "gt")


def test_food_on_a_plate_is_closed_on_the_plate_floor(plate_run):
    report, gt, _, gt_dir = plate_run
    centre = np.asarray(gt["items"][0]["translation"])
    floor, table = gt["plate"]["floor_y"], gt["table_y"]
    y = _plane_height(_in_true_world(report["support_plane"], report, gt_dir), centre)
    assert abs(y - floor) < PLANE_TOLERANCE_M, (y - floor, y - table)
    # "table" when the plate's floor dominates every non-food point near the food (as here,
    # where the dense points cover little more than the plate); "on the table" when the
    # table did and the floor was found around the food
    plane = report["support_plane"]
    assert plane["kind"] in ("table", "on the table")
    if plane["kind"] == "on the table":
        assert plane["table_rise_mm"] == pytest.approx(1000 * (floor - table),
                                                       abs=1000 * PLANE_TOLERANCE_M)


def test_food_on_a_plate_volume(plate_run):
    report, gt, food, _ = plate_run
    truth = gt["gt_volume_ml"]
    err = report["volume_ml"] / truth - 1
    # closing on the table instead would add a slab of the food's footprint under it, as
    # thick as the floor's height: the error must be well under that slab
    radius = float(np.max(np.linalg.norm(food.vertices[:, [0, 2]] - food.centroid[[0, 2]],
                                         axis=1)))
    slab = np.pi * radius ** 2 * (gt["plate"]["floor_y"] - gt["table_y"]) * 1e6 / truth
    assert abs(err) < VOLUME_TOLERANCE < 0.5 * slab, (err, slab)
    # the visual hull too is closed on the floor: it bounds the food from outside, by less
    # than the slab it would hold if closed on the table
    hull = report["alternatives"]["1"]["hull_ml"] / truth - 1
    assert -0.02 < hull < 0.5 * slab, (hull, slab)
    assert all(it["watertight"] for it in report["items"])


# The plate capture again, without its masks: 24 frames (at 16 the sparse points see too
# little of the plate's floor to find it), in-process so that the worktree's code runs.
MASKLESS = dict(shapes=("apple",), seed=21, food_texture="gravel", table_texture="brick",
                plate=True, plate_floor_mm=10.0, frames=24, width=400, height=300,
                layout="transforms")
MASK_IOU_MEAN, MASK_IOU_MIN = 0.9, 0.8
"""Generated masks against the true ones (which leave the plate out). Measured: mean 0.989,
min 0.980; masks that take the plate in (the dish not found) score 0.33 and 0.32."""
MASKLESS_VOLUME_TOLERANCE = 0.08
"""As for the automatic masks on a bare table (tests/test_automask.py). Measured: -1.7 %;
with the plate taken for food +104 %."""


@pytest.fixture(scope="module")
def maskless_plate_run(tmp_path_factory):
    from tools.strip_masks import strip_masks
    from vole_mvs.config import build_conf
    from vole_mvs.pipeline import run

    base = tmp_path_factory.mktemp("plate-maskless")
    scene = render_capture(CaptureSpec(**MASKLESS), base / "render")
    out = base / "out"
    report = run(strip_masks(scene, base / "bare"), out, build_conf("default"), quiet=True)
    return scene, out, report


def test_automatic_masks_leave_the_plate_out(maskless_plate_run):
    scene, out, report = maskless_plate_run
    assert report["mask_source"] == "generated" and report["mask_info"]["items"] == 1
    (folder,) = out.glob("masks-generated-*")
    ious = []
    for p in sorted(folder.glob("*.png")):
        a = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) > 0
        b = cv2.imread(str(scene / "masks" / p.name), cv2.IMREAD_GRAYSCALE) > 127
        ious.append((a & b).sum() / (a | b).sum())
    assert len(ious) == MASKLESS["frames"]
    assert np.mean(ious) >= MASK_IOU_MEAN and min(ious) >= MASK_IOU_MIN, ious
    assert abs(report["volume_ml"] / report["gt_volume_ml"] - 1) < MASKLESS_VOLUME_TOLERANCE


def test_no_table_closes_what_is_seen_and_warns(tmp_path):
    # nothing but the food has texture: a large item seen from close by gives SfM enough
    spec = CaptureSpec(shapes=("ellipsoid",), seed=22, food_texture="gravel", room=False,
                       radius_m=0.2, **TINY)
    scene = render_capture(spec, tmp_path)
    out = tmp_path / "out"
    p = run_vole("reconstruct", scene, "--out", out, "--json")
    assert p.returncode == 0, p.stderr[-2000:]
    report = json.loads(p.stdout)
    assert report["support_plane"]["kind"] == "seen floor"
    assert any("no table found" in w for w in report["warnings"]), report["warnings"]
    mesh = trimesh.load(out / "mesh.ply", process=False)
    assert mesh.is_watertight and mesh.volume > 0
    truth = json.loads((tmp_path / "gt" / "gt.json").read_text())["gt_volume_ml"]
    # the underside is never seen and closed flat: only a loose bound holds
    assert 0.5 < report["volume_ml"] / truth < 1.3
