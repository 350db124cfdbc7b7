"""Masks generated when a capture brings none (vole_mvs/mvs/automask/).

The end-to-end test renders a small capture with its true masks, hides them (a copy without
masks/ and without `mask_path` entries) and reconstructs the copy with the real pipeline.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from vole_mvs.colmap.model import SparseModel
from vole_mvs.mvs import automask, raster
from vole_mvs.mvs.automask.items import find_items
from vole_mvs.mvs.views import View

# An apple, 24 frames at 400x300: small enough for a ~30 s run, large enough that every
# frame registers and the masks' outlines are a few hundred pixels long.
SPEC = dict(shapes=("apple",), frames=24, width=400, height=300, seed=21,
            food_texture="gravel", table_texture="ihc")


@pytest.fixture(scope="module")
def maskless_run(tmp_path_factory):
    from tools.render_scene import CaptureSpec, render_capture
    from tools.strip_masks import strip_masks
    from vole_mvs.config import build_conf
    from vole_mvs.pipeline import run

    base = tmp_path_factory.mktemp("automask")
    scene = render_capture(CaptureSpec(layout="transforms", **SPEC), base / "render")
    bare = strip_masks(scene, base / "bare")
    out = base / "out"
    report = run(bare, out, build_conf("default"), quiet=True)
    return scene, out, report


def test_generated_masks_match_the_truth(maskless_run):
    scene, out, report = maskless_run
    assert report["mask_source"] == "generated"
    info = report["mask_info"]
    assert info["method"] == automask.METHOD and info["items"] == 1
    truth_dir = scene / "masks"
    ious = []
    (folder,) = out.glob("masks-generated-*")
    for p in sorted(folder.glob("*.png")):
        a = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) > 0
        b = cv2.imread(str(truth_dir / p.name), cv2.IMREAD_GRAYSCALE) > 127
        assert a.shape == b.shape  # views are at the capture's size here (no undistortion)
        ious.append((a & b).sum() / (a | b).sum())
    transforms = json.loads((scene / "transforms.json").read_text())
    assert len(ious) == len(transforms["frames"])
    assert np.mean(ious) >= 0.9, ious
    assert min(ious) >= 0.8, ious


def test_volume_from_generated_masks(maskless_run):
    _, _, report = maskless_run
    assert report["gt_volume_ml"] and abs(report["error_pct"]) <= 8.0, report["error_pct"]


def test_given_masks_skip_the_automatic_path(good_run):
    # conftest's good_run reconstructs a capture that has masks
    assert good_run.report["mask_source"] == "given"
    assert good_run.report["mask_info"] == {}
    assert not list(good_run.out.glob("masks-generated-*"))
    assert len(list(good_run.out.glob("masks-given-*"))) == 1


# ------------------------------------------------------------------------- units


def _look_at(c, target):
    z = target - c
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, -1.0, 0.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    return R, -R @ c


def _orbit(n=12, radius=0.3, height=0.2, size=(200, 150), f=180.0):
    views = []
    for k in range(n):
        a = 2 * np.pi * k / n
        R, t = _look_at(np.array([radius * np.cos(a), height, radius * np.sin(a)]), np.zeros(3))
        K = np.array([[f, 0, size[0] / 2 - 0.5], [0, f, size[1] / 2 - 0.5], [0, 0, 1]])
        views.append(View(f"v{k}", K, R, t, size[0], size[1]))
    return views


def test_raster_triangles_samples_pixel_centres():
    rng = np.random.default_rng(0)
    tri = rng.uniform(-2, 22, (40, 3, 2))
    got = raster.raster_triangles(tri, (20, 20))
    yy, xx = np.mgrid[0:20, 0:20]
    want = np.zeros((20, 20), bool)
    for a, b, c in tri:
        def side(p, q):
            return (q[0] - p[0]) * (yy - p[1]) - (q[1] - p[1]) * (xx - p[0])
        e = np.stack([side(a, b), side(b, c), side(c, a)])
        want |= (e >= 0).all(0) | (e <= 0).all(0)
    assert np.array_equal(got, want)


def test_silhouette_of_a_box_is_its_projection():
    import trimesh

    box = trimesh.creation.box(extents=(0.06, 0.04, 0.05))
    v = _orbit(n=1)[0]
    sil = raster.silhouette(box, v) > 0
    uv, _ = v.project(np.asarray(box.vertices))
    hull = cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2)
    yy, xx = np.mgrid[0:v.height, 0:v.width]
    inside = np.ones(sil.shape, bool)
    for p, q in zip(hull, np.roll(hull, -1, axis=0), strict=True):
        inside &= (q[0] - p[0]) * (yy - p[1]) - (q[1] - p[1]) * (xx - p[0]) >= 0
    if not inside.any():  # the hull's winding may run the other way
        inside = np.ones(sil.shape, bool)
        for p, q in zip(hull, np.roll(hull, -1, axis=0), strict=True):
            inside &= (q[0] - p[0]) * (yy - p[1]) - (q[1] - p[1]) * (xx - p[0]) <= 0
    # a box's silhouette is the convex hull of its projected corners
    assert np.count_nonzero(sil ^ inside) <= 2


def _cloud(items, rng):
    table = np.c_[rng.uniform(-0.25, 0.25, 4000), rng.normal(0, 3e-4, 4000),
                  rng.uniform(-0.25, 0.25, 4000)]
    pts = [table]
    for centre, r in items:
        d = rng.normal(size=(400, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        blob = np.asarray(centre) + r * d
        pts.append(blob[blob[:, 1] > 0.003])
    P = np.vstack(pts)
    n = len(P)
    return SparseModel({}, {}, P, np.zeros((n, 3), np.uint8), np.zeros(n),
                       [np.arange(3)] * n, ["a", "b", "c"])


@pytest.mark.parametrize("items", [
    [((0.0, 0.03, 0.0), 0.035)],
    [((-0.05, 0.03, 0.0), 0.03), ((0.05, 0.025, 0.01), 0.028)],
])
def test_find_items_counts_the_food_on_the_table(items):
    model = _cloud(items, np.random.default_rng(1))
    found = find_items(model, _orbit(), automask.AutoMaskSettings())
    assert len(found.points) == len(items)
    assert abs(found.plane.normal[1]) > 0.999 and abs(found.plane.offset) < 1e-3
    centres = sorted(tuple(np.round(model.points[i].mean(0)[[0, 2]], 2)) for i in found.points)
    want = sorted(tuple(np.round(np.array(c)[[0, 2]], 2)) for c, _ in items)
    assert np.allclose(centres, want, atol=0.01)


def test_no_food_is_a_reconstruction_error():
    from vole_mvs.errors import ReconstructionError

    model = _cloud([], np.random.default_rng(2))
    with pytest.raises(ReconstructionError, match="no food"):
        find_items(model, _orbit(), automask.AutoMaskSettings())


def test_masks_are_written_for_inspection(tmp_path):
    from vole_mvs.scene.mask_files import infer_labels, read_label_pngs, write_label_pngs

    views = [replace(v, mask=np.full((v.height, v.width), k % 3, np.uint8))
             for k, v in enumerate(_orbit(n=3))]
    names = [v.name for v in views]
    write_label_pngs(tmp_path, names, [v.mask for v in views], 2)
    files = sorted(p.name for p in tmp_path.iterdir())
    assert files == ["v0.png", "v1.png", "v2.png"]
    # the values a given label mask would carry: readable back as masks/ by vole-mvs
    labels = infer_labels([tmp_path / f for f in files])
    assert labels.n_items == 2
    raw = cv2.imread(str(Path(tmp_path / "v1.png")), cv2.IMREAD_GRAYSCALE)
    assert np.array_equal(labels.apply(raw), np.ones_like(raw))
    back = read_label_pngs(tmp_path, names, 2, [(v.height, v.width) for v in views])
    for a, v in zip(back, views, strict=True):
        assert np.array_equal(a, v.mask)


def _model(P: np.ndarray) -> SparseModel:
    n = len(P)
    return SparseModel({}, {}, P, np.zeros((n, 3), np.uint8), np.zeros(n),
                       [np.arange(3)] * n, ["a", "b", "c"])


def _ring(rng, n, r0, r1, height):
    """n points on an annulus r0..r1 about the y axis, at heights height(r) (+0.3 mm noise)."""
    r = np.sqrt(rng.uniform(r0 ** 2, r1 ** 2, n))
    a = rng.uniform(0, 2 * np.pi, n)
    return np.c_[r * np.cos(a), height(r) + rng.normal(0, 3e-4, n), r * np.sin(a)]


def _dish_cloud(rng, food_centre=(0.0, 0.0), floor=0.008, rim_seen=1.0):
    """Table, a dish (level floor `floor` above it out to 55 mm, a rim rising to 22 mm at
    80 mm, seen over `rim_seen` of its turn in two arcs) and a ball of food on the floor;
    the food's point indices."""
    table = _ring(rng, 3000, 0.085, 0.25, lambda r: 0 * r)
    dish_floor = _ring(rng, 500, 0.0, 0.055, lambda r: floor + 0 * r)
    rim = _ring(rng, int(800 / rim_seen), 0.055, 0.08,
                lambda r: floor + (0.022 - floor) * ((r - 0.055) / 0.025) ** 2)
    turn = np.arctan2(rim[:, 2], rim[:, 0]) / np.pi % 1.0  # two arcs, opposite
    rim = rim[turn < rim_seen]
    d = rng.normal(size=(500, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    food = np.array([food_centre[0], floor + 0.022, food_centre[1]]) + 0.025 * d
    food = food[food[:, 1] > floor + 0.002]
    # the floor under the food is hidden by it
    under = np.hypot(dish_floor[:, 0] - food_centre[0], dish_floor[:, 2] - food_centre[1]) < 0.026
    P = np.vstack([table, dish_floor[~under], rim, food])
    return _model(P), np.arange(len(P) - len(food), len(P))


@pytest.mark.parametrize("centre, rim_seen", [((0.0, 0.0), 1.0), ((0.012, -0.008), 1.0),
                                              ((0.0, 0.0), 0.3)])
def test_food_on_a_dish_stands_on_its_floor(centre, rim_seen):
    model, food = _dish_cloud(np.random.default_rng(3), centre, rim_seen=rim_seen)
    found = find_items(model, _orbit(), automask.AutoMaskSettings())
    assert found.dish is not None
    assert found.dish.rise_m == pytest.approx(0.008, abs=1e-3)
    assert found.plane.signed_distance(np.zeros(3)) == pytest.approx(-0.008, abs=1e-3)
    (item,) = found.points  # the rim, whole or in pieces, is no item
    assert set(item) <= set(food) and len(item) > 0.8 * len(food)
    # the dish is background: its floor and rim seed the table's side
    assert len(np.intersect1d(found.table, food)) < 0.1 * len(food)


def _side(rng, n, r, lo, hi):
    """n points on a vertical cylinder of radius r between heights lo and hi."""
    side = _ring(rng, n, r - 1e-4, r, lambda r: 0 * r)
    side[:, 1] = rng.uniform(lo, hi, n)
    return side


@pytest.mark.parametrize("shape", ["ball", "cookie", "bowl"])
def test_no_dish_under_food_on_the_table(shape):
    rng = np.random.default_rng(4)
    table = _ring(rng, 3000, 0.055, 0.25, lambda r: 0 * r)
    if shape == "ball":  # a level slice through a ball is no floor: it lies on its outline
        model = _cloud([((0.0, 0.03, 0.0), 0.035)], rng)
    elif shape == "cookie":  # a flat top is no floor: nothing stands on it
        top = _ring(rng, 600, 0.0, 0.04, lambda r: 0.015 + 0 * r)
        model = _model(np.vstack([table, top, _side(rng, 300, 0.04, 0.004, 0.015)]))
    else:  # a bowl's floor lies inside its wall: the food stands on the table
        floor = _ring(rng, 400, 0.0, 0.03, lambda r: 0.01 + 0 * r)
        wall = _ring(rng, 500, 0.03, 0.05, lambda r: 0.01 + 0.03 * ((r - 0.03) / 0.02) ** 2)
        model = _model(np.vstack([table, floor, wall, _side(rng, 300, 0.05, 0.004, 0.04)]))
    found = find_items(model, _orbit(), automask.AutoMaskSettings())
    assert found.dish is None and len(found.points) == 1
    assert abs(found.plane.offset) < 1e-3
